//! Fitting a dataset: the least-squares [`Problem`] over a [`Dataset`]'s runs and channels,
//! its weights, default free sets and bounds, and the result with per-run, per-channel
//! residuals.
//!
//! * **Residuals**: [`problem`], the one dataset problem `fit` and `diagnose` share
//!   ([`DatasetProblem`] on a [`ProblemData`]): for every training run and every channel the
//!   model predicts and the run measures ([`crate::runmodel::fitted_channels`]: `y_m`, `pA_Pa`
//!   of lift traces, `q_m3s`, `pl_Pa` of static tests), every row with a finite measurement
//!   gives `r = (model - data) / sigma_{run,channel}`. Blocks are run x channel
//!   (`run/channel`), the unit of the effective-sample-size correction. A fit uses
//!   [`ProblemOptions::FIT`]: every row, no nuisances, the model's effects on every run.
//! * **Weights**: [`weights`] (noise from second differences, quantisation floor, optional
//!   second pass from the first fit's residuals).
//! * **Parameters**: [`setup`] (default free sets per device kind, the bounds table, start
//!   values, per-run copies `symbol@run`). A shared free value is applied to the model's base
//!   parameters before the run's own settings (`spring_preload_N`, `[run.params]`), which is
//!   why [`setup::param_set`] refuses a shared free symbol a run sets itself; a per-run value
//!   is applied after them.
//! * **Solver and uncertainty**: [`ehva_estimate::fit()`] (bounded LM, multi-start, covariance, profile
//!   likelihood, flags). Simulation of a residual vector runs the training runs in parallel
//!   (rayon), inside the parallel Jacobian columns and multi-start runs.
//! * **Result** ([`DatasetFit`]): the core [`FitResult`], per-run/channel residuals in SI for
//!   every run of the dataset (held-out runs evaluated at the estimate: leave-one-run-out),
//!   and the inputs of information criteria ([`InfoCriteria`]).
//!
//! The residual Jacobian comes from the model's forward sensitivities where the device has
//! them (the single-acting drive and the static stands: [`problem::DatasetProblem`]'s
//! `Problem::jacobian`), else from finite differences. Lift traces come from an adaptive
//! integrator whose output moves by about its tolerance when a parameter moves (the step
//! sequence changes), so finite differences (the double drive, the fallback) need a step well
//! above that noise: [`DataFitOptions::for_dataset`] tightens the integrator to `rtol = 1e-7`
//! and uses relative steps of `1e-3` for lift-trace datasets (see its doc).

pub mod decimate;
pub mod output;
pub mod problem;
pub mod setup;
pub mod weights;

use std::collections::BTreeMap;

use ehva_data::{Dataset, TestKind};
use ehva_sim::Params;
use rayon::prelude::*;
use serde::Serialize;

use crate::runmodel::{fitted_channels, predict, Model, ModelError, Prediction};
use ehva_estimate::error::FitError;
use ehva_estimate::fit::{fit_with_progress, FitOptions, FitResult, Progress};
use ehva_estimate::params::ParamSet;
use ehva_estimate::problem::Problem;
use ehva_estimate::stats::{
    aic, bic, effective_sample_size, gaussian_loglik, lag1_autocorrelation,
};

pub use problem::{
    params_at, DatasetProblem, Layout, LayoutError, ProblemData, ProblemOptions, Slot,
    INITIAL_PRESSURE,
};
pub use setup::{
    default_bounds, default_free, free_symbols, param_set, SetupError, DEFAULT_BOUNDS,
};
pub use weights::{data_weights, estimate_sigma, ChannelNoise, SigmaMethod, Weights};

/// Errors of a dataset fit.
#[derive(Debug, thiserror::Error)]
pub enum DataFitError {
    #[error(transparent)]
    Setup(#[from] SetupError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Fit(#[from] FitError),
}

impl DataFitError {
    /// Whether the fault is in the user's input (CLI exit 2) rather than a failed computation.
    pub fn is_bad_input(&self) -> bool {
        match self {
            DataFitError::Setup(_) => true,
            DataFitError::Model(m) => m.is_bad_input(),
            DataFitError::Fit(f) => matches!(
                f,
                FitError::InvalidParam { .. }
                    | FitError::DuplicateParam(_)
                    | FitError::UnknownParam(_)
                    | FitError::NoFreeParams
                    | FitError::NotEnoughData { .. }
                    | FitError::InvalidOption(_)
                    | FitError::UnboundedMultiStart(_)
            ),
        }
    }
}

/// Options of [`fit_dataset`].
#[derive(Debug, Clone, PartialEq)]
pub struct DataFitOptions {
    pub fit: FitOptions,
    /// Second pass: refit with per-channel sigmas from the first pass's residuals
    /// ([`weights`] module docs). The first pass runs the multi-start without profiles; the
    /// second starts from its optimum, with profiles.
    pub reweight: bool,
    /// Use these weights instead of estimating them from the data (e.g. the baseline's, when
    /// comparing models on the same data). Must cover every training run's channels.
    pub weights: Option<Weights>,
    /// Per channel name: a given sigma for every run (overrides the data estimate).
    pub sigma: BTreeMap<String, f64>,
}

impl DataFitOptions {
    /// Defaults suited to the dataset. Static datasets keep the core defaults (their model is
    /// smooth to rounding). For lift traces:
    /// * the integrator runs at `rtol = 1e-7` ([`LIFT_FIT_RTOL`]; unless the model asks for
    ///   tighter). The simulated trace moves by about the tolerance when a parameter moves (the
    ///   adaptive step sequence changes), so the cost is noisy: on bench-lift (48k residuals)
    ///   about +-0.15 at `rtol = 1e-6` and ten times less at `1e-7`. At `1e-6` a well-fitting
    ///   model (s^2 ~ 1, profile threshold ~4) stalled 1.2 cost units above its minimum (the
    ///   profiles found lower costs) and needed 4x the evaluations; at `1e-7` it converged, at
    ///   1.45x the cost per simulation;
    /// * finite differences (where the device has no sensitivities, or as the fallback when
    ///   they fail) take relative steps of `1e-3` ([`LIFT_FIT_REL_STEP`]). Measured on
    ///   bench-lift (C, F_t, V0) at `rtol = 1e-7`: the derivatives then agree with those of
    ///   `1e-4` steps and of `rtol = 1e-8` to ~1e-3 relative; `1e-5` steps are dominated by
    ///   integrator noise (errors of 2-20 %), and at the default `rtol = 1e-5` even `1e-3`
    ///   steps err by ~2 %;
    /// * forward differences inside LM iterations (half the simulations; the Jacobian at the
    ///   optimum, which sets the covariance, stays central);
    /// * `ftol = 1e-6`: with the Gauss-Newton-gain condition of [`ehva_estimate::lm`] the optimum is
    ///   then within ~1e-5 of the cost of the minimum by the linear model; measured on
    ///   bench-lift with `supply_dynamics` (s^2 ~ 1, profile threshold ~4.3), `ftol = 1e-7`
    ///   lowered the cost by only 0.02 more at twice the evaluations;
    /// * `rank_rcond = 1e-3`, about the Jacobian's relative accuracy: directions with a singular
    ///   value below it (pairs correlated beyond ~0.999998) count as singular. A degenerate
    ///   direction whose noisy singular value lands above it is still caught by the
    ///   correlation flag (|r| > 0.95) and its flat profile.
    ///
    /// Returns the options and the model with the integrator setting applied.
    pub fn for_dataset(ds: &Dataset, model: &Model) -> (DataFitOptions, Model) {
        let mut opts = DataFitOptions {
            fit: FitOptions::default(),
            reweight: false,
            weights: None,
            sigma: BTreeMap::new(),
        };
        let mut m = model.clone();
        if ds.runs.iter().any(|r| r.test == TestKind::LiftTrace) {
            m.sim.rtol = m.sim.rtol.min(LIFT_FIT_RTOL);
            opts.fit.lm.fd.rel_step = Some(LIFT_FIT_REL_STEP);
            opts.fit.lm.fd.scheme = ehva_estimate::fd::FdScheme::Forward;
            opts.fit.lm.max_iterations = 100;
            opts.fit.lm.ftol = 1e-6;
            opts.fit.rank_rcond = 1e-3;
        }
        (opts, m)
    }
}

/// Integrator tolerance of lift-trace fits (see [`DataFitOptions::for_dataset`]).
pub const LIFT_FIT_RTOL: f64 = 1e-7;
/// Relative finite-difference step of lift-trace fits (see [`DataFitOptions::for_dataset`]).
pub const LIFT_FIT_REL_STEP: f64 = 1e-3;

/// Residuals of one run's channel at the estimate (SI, `model - data`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelResiduals {
    pub n: usize,
    pub sigma: f64,
    #[serde(flatten)]
    pub sigma_method: SigmaMethod,
    /// RMS of `model - data` (SI units of the channel).
    pub rms: f64,
    /// Mean of `model - data` (bias).
    pub mean: f64,
    pub max_abs: f64,
    /// RMS of the weighted residuals `(model - data) / sigma` (about 1 for a good fit).
    pub weighted_rms: f64,
    /// Lag-1 autocorrelation of the residuals (about 0 for white, > 0.5 for structured misfit).
    pub rho1: f64,
    /// AR(1) effective sample size of the channel.
    pub n_eff: f64,
    /// Rows of the run with a finite measurement.
    #[serde(skip)]
    pub rows: Vec<usize>,
    /// `model - data` at `rows` (SI).
    #[serde(skip)]
    pub residuals: Vec<f64>,
    /// The model at `rows` (SI).
    #[serde(skip)]
    pub model: Vec<f64>,
}

/// One run at the estimate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunResiduals {
    /// Whether the run was in the training set.
    pub training: bool,
    /// The simulation failed at the estimate (held-out runs only; training runs cannot fail).
    pub error: Option<String>,
    pub channels: BTreeMap<String, ChannelResiduals>,
}

/// Inputs and values of information criteria over the training residuals (weighted), with the
/// formulas of [`ehva_estimate::stats`]: `ln L = -(n_eff/2)(ln(2 pi S/n) + 1)`, `AIC = -2 ln L + 2k`,
/// `BIC = -2 ln L + k ln n_eff`. Compare models on the same data with the same weights.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InfoCriteria {
    pub n: usize,
    pub n_eff: f64,
    /// Free parameters.
    pub k: usize,
    /// Weighted sum of squares `S`.
    pub cost: f64,
    pub loglik: f64,
    pub aic: f64,
    pub bic: f64,
}

impl InfoCriteria {
    pub fn new(cost: f64, n: usize, n_eff: f64, k: usize) -> Self {
        InfoCriteria {
            n,
            n_eff,
            k,
            cost,
            loglik: gaussian_loglik(cost, n, n_eff),
            aic: aic(cost, n, n_eff, k),
            bic: bic(cost, n, n_eff, k),
        }
    }
}

/// The result of [`fit_dataset`].
#[derive(Debug, Clone, Serialize)]
pub struct DatasetFit {
    pub dataset: String,
    pub kind: String,
    pub effects: Vec<String>,
    /// Training run ids.
    pub training: Vec<String>,
    /// The estimation core's result (weighted residuals of the training runs).
    pub result: FitResult,
    /// Every run of the dataset at the estimate, by id.
    pub runs: BTreeMap<String, RunResiduals>,
    /// The weights of the final pass.
    pub weights: Weights,
    pub info: InfoCriteria,
    /// 1, or 2 with [`DataFitOptions::reweight`].
    pub passes: usize,
    /// Plain-language warnings (flags explained, weighting caveats).
    pub warnings: Vec<String>,
    /// The parameter set at the estimate (free values updated).
    #[serde(skip)]
    pub params: ParamSet,
}

impl DatasetFit {
    /// Free values at the estimate, in parameter-set order.
    pub fn theta(&self) -> Vec<f64> {
        self.params.free_values()
    }

    /// `model`'s parameters with the shared free values applied (what `--fix` would pass on).
    pub fn shared_params(&self, model: &Model) -> Result<Params, ehva_sim::SimError> {
        let mut p = model.params.clone();
        for s in self.params.free_specs() {
            if s.group.is_none() {
                p.set(&s.symbol, s.value)?;
            }
        }
        Ok(p)
    }
}

/// Residuals of every run of `ds` at the free values `theta` of `set` (training flag from
/// `training`), with `weights` where they cover the channel (else the data estimate).
pub fn evaluate(
    model: &Model,
    ds: &Dataset,
    set: &ParamSet,
    theta: &[f64],
    training: &[usize],
    weights: &Weights,
) -> BTreeMap<String, RunResiduals> {
    let per_run: Vec<RunResiduals> = (0..ds.runs.len())
        .into_par_iter()
        .map(|ri| {
            let run = &ds.runs[ri];
            let is_training = training.contains(&ri);
            let fail = |e: String| RunResiduals {
                training: is_training,
                error: Some(e),
                channels: BTreeMap::new(),
            };
            let pred = match params_at(&model.params, run, set, theta)
                .and_then(|p| predict(model, &p, ds.device.kind, run))
            {
                Ok(p) => p,
                Err(e) => return fail(e.to_string()),
            };
            let mut channels = BTreeMap::new();
            for ch in fitted_channels(run) {
                let col = run.table.get(ch).expect("measured");
                let Some(m) = pred.channel(ch) else {
                    return fail(format!("the model does not predict `{ch}`"));
                };
                let rows: Vec<usize> = (0..col.len()).filter(|&i| col[i].is_finite()).collect();
                let res: Vec<f64> = rows.iter().map(|&i| m[i] - col[i]).collect();
                let noise = weights
                    .get(&run.id, ch)
                    .or_else(|| estimate_sigma(col))
                    .unwrap_or(ChannelNoise {
                        sigma: f64::NAN,
                        method: SigmaMethod::Given,
                    });
                let n = res.len();
                let nf = n.max(1) as f64;
                let rms = (res.iter().map(|r| r * r).sum::<f64>() / nf).sqrt();
                let rho1 = lag1_autocorrelation(&res);
                channels.insert(
                    ch.to_string(),
                    ChannelResiduals {
                        n,
                        sigma: noise.sigma,
                        sigma_method: noise.method,
                        rms,
                        mean: res.iter().sum::<f64>() / nf,
                        max_abs: res.iter().fold(0.0, |a: f64, r| a.max(r.abs())),
                        weighted_rms: rms / noise.sigma,
                        rho1,
                        n_eff: effective_sample_size(n, rho1),
                        model: rows.iter().map(|&i| m[i]).collect(),
                        rows,
                        residuals: res,
                    },
                );
            }
            RunResiduals {
                training: is_training,
                error: None,
                channels,
            }
        })
        .collect();
    ds.runs.iter().map(|r| r.id.clone()).zip(per_run).collect()
}

/// Fits the free parameters `params` of `model` to the runs `training` (dataset indices) of
/// `ds`. `progress` receives the core's progress (multi-start, profiles), across both passes.
pub fn fit_dataset(
    model: &Model,
    ds: &Dataset,
    params: &ParamSet,
    training: &[usize],
    opts: &DataFitOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<DatasetFit, DataFitError> {
    let all: Vec<usize> = (0..ds.runs.len()).collect();
    let mut warnings = Vec::new();
    let weights = match &opts.weights {
        Some(w) => w.clone(),
        None => data_weights(ds, &all, &opts.sigma)?,
    };
    let problem = DatasetProblem::new(model, ds, params, training, &weights)?;
    // A typed error (bad input vs failed computation) for a model that cannot run at the start.
    let theta0 = params.free_values();
    let checks: Vec<Result<Prediction, ModelError>> = problem
        .runs()
        .par_iter()
        .map(|&ri| problem.simulate(&theta0, ri))
        .collect();
    for c in checks {
        let pred = c?;
        drop(pred);
    }
    for (run, chans) in &weights.channels {
        for (ch, w) in chans {
            if w.method == SigmaMethod::RelativeFallback {
                warnings.push(format!("{run}/{ch}: no noise in the data; weighted at 1e-3 of its largest value (a convention, not a noise estimate)"));
            }
        }
    }

    let (result, weights, problem_set, passes) = if opts.reweight {
        let mut o1 = opts.fit.clone();
        o1.profile.enabled = false;
        let first = fit_with_progress(&problem, params, &o1, progress)?;
        let set1 = params.with_free_values(&free_values(&first, params));
        // second-pass sigmas from the first pass's unweighted residuals
        let res = evaluate(
            model,
            ds,
            &set1,
            &set1.free_values(),
            problem.runs(),
            &weights,
        );
        let n = problem.n_residuals() as f64;
        let p = params.n_free() as f64;
        let mut w2 = weights.clone();
        for &ri in problem.runs() {
            let id = &ds.runs[ri].id;
            for (ch, c) in &res[id].channels {
                let prev = weights.get(id, ch).expect("weighted");
                w2.set(
                    id,
                    ch,
                    weights::sigma_from_fit(&c.residuals, p * c.n as f64 / n, prev),
                );
            }
        }
        let problem2 = DatasetProblem::new(model, ds, &set1, training, &w2)?;
        let mut o2 = opts.fit.clone();
        o2.multistart = None;
        let mut second = fit_with_progress(&problem2, &set1, &o2, progress)?;
        if let Some(ms) = first.multistart {
            warnings.push(
                "multi-start summary from the first pass (costs in first-pass weights)".into(),
            );
            second.multistart = Some(ms);
        }
        second.evaluations += first.evaluations;
        (second, w2, set1, 2)
    } else {
        (
            fit_with_progress(&problem, params, &opts.fit, progress)?,
            weights,
            params.clone(),
            1,
        )
    };
    let fitted = problem_set.with_free_values(&free_values(&result, &problem_set));
    let theta = fitted.free_values();
    let runs = evaluate(model, ds, &fitted, &theta, problem.runs(), &weights);
    warnings.extend(explain_flags(&result));
    let info = InfoCriteria::new(result.cost, result.n_data, result.n_eff, fitted.n_free());
    Ok(DatasetFit {
        dataset: ds.meta.name.clone(),
        kind: ds.device.kind.to_string(),
        effects: model.effects.iter().map(|e| e.name().to_string()).collect(),
        training: problem
            .runs()
            .iter()
            .map(|&ri| ds.runs[ri].id.clone())
            .collect(),
        result,
        runs,
        weights,
        info,
        passes,
        warnings,
        params: fitted,
    })
}

fn free_values(r: &FitResult, set: &ParamSet) -> Vec<f64> {
    set.free_keys().iter().map(|k| r.parameters[k]).collect()
}

/// The core's flags in plain words.
pub fn explain_flags(r: &FitResult) -> Vec<String> {
    use ehva_estimate::fit::{Flag, Side};
    let side = |s: &Side| if *s == Side::Lower { "lower" } else { "upper" };
    r.flags
        .iter()
        .map(|f| match f {
            Flag::NotConverged { status } => format!("not converged: {status}"),
            Flag::AtBound { symbol, side: s, value } => format!("{symbol} = {value:.4e} sits on its {} bound: no standard error; the others' are conditional on it", side(s)),
            Flag::SingularDirection { symbols, singular_value_ratio } => format!(
                "non-identifiable combination of {} (singular value ratio {singular_value_ratio:.1e}): the data cannot tell them apart; fix some of them",
                symbols.join(", ")
            ),
            Flag::HighCorrelation { symbol, partner, correlation } => format!("{symbol} and {partner} are correlated {correlation:+.3}: their individual errors are large, their combination is well determined"),
            Flag::FlatProfile { symbol } => format!("{symbol}: flat profile, not identifiable from these data (no interval)"),
            Flag::OpenInterval { symbol, side: s } => format!("{symbol}: 95 % interval open on the {} side", side(s)),
            Flag::ProfileLowerCost { symbol, delta_cost } => format!("{symbol}: profiling found a cost {delta_cost:.3e} below the optimum: the fit is not at a minimum"),
            Flag::ZeroResidual => "all residuals are zero: no noise to scale uncertainties by".into(),
        })
        .collect()
}

#[cfg(test)]
mod tests;
