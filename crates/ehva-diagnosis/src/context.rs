//! The dataset as the diagnosis sees it: a thin owner of the one dataset problem
//! ([`ehva_model::datafit::problem`]: fitting copies of the runs, weights, which effects each
//! run can carry, the least-squares problem of any model on any subset of runs), with the LM
//! options of the diagnosis' fits.
//!
//! * **Weights**: per run and channel from the full-resolution data
//!   ([`ehva_model::datafit::data_weights`]: MAD of second differences, quantisation
//!   floor), fixed for every model compared, so costs are comparable.
//! * **Decimation**: a static run longer than `max_rows` is fitted on every `k`-th row
//!   (`k = ceil(rows / max_rows)`); lift traces are never decimated
//!   ([`ProblemOptions::diagnosis`]). Residual summaries are always computed on every row.
//! * **Initial chamber pressure** of lift traces: the mean of the samples at rest before the
//!   input moves (settled into the fitting copy's first row); models with `air_entrainment`
//!   also fit it per run ([`ProblemData::initial_pressure_specs`], nuisance parameters
//!   `pA0@run`), because soft oil at low pressure makes the opening sensitive to a few kPa of
//!   initial pressure.
//! * **Per-run effects**: `sensor_lag` on a static run needs `t_s`; a run without it carries
//!   the model without that effect (instead of refusing the whole dataset).
//!
//! [`Context`] dereferences to its [`ProblemData`], so `ctx.ds`, `ctx.base`, `ctx.weights`,
//! `ctx.run_ok`, `ctx.decimation`, `ctx.residuals(..)`, `ctx.params_at(..)`,
//! `ctx.predict_run(..)` and `ctx.initial_pressure_specs()` read it directly.

use std::collections::BTreeMap;
use std::ops::Deref;

use ehva_data::Dataset;
use ehva_estimate::{least_squares, FitError, FitOptions, FitResult, LmOptions, ParamSet};
use ehva_model::datafit::{data_weights, DatasetProblem, LayoutError, ProblemData, ProblemOptions};
use ehva_model::runmodel::Model;
use ehva_sim::EffectSet;
use nalgebra::DMatrix;
use rayon::prelude::*;

use crate::DiagnoseError;

pub use ehva_model::datafit::{Layout, Slot, INITIAL_PRESSURE};
/// Whether effect `e` can be simulated on `run` (the one rule of `ehva-model`).
pub use ehva_model::runmodel::effect_applies_to_run as applies_to_run;

/// The dataset prepared for diagnosis: the dataset problem and the LM options of its fits.
#[derive(Debug, Clone)]
pub struct Context<'a> {
    pub data: ProblemData<'a>,
    pub lm: LmOptions,
    /// Looser options of refits and held-out fits (decisions need the cost to ~1e-7).
    pub lm_quick: LmOptions,
    pub fit: FitOptions,
    /// Relative finite-difference step of the screening Jacobian.
    pub fd_rel: f64,
}

impl<'a> Deref for Context<'a> {
    type Target = ProblemData<'a>;

    fn deref(&self) -> &ProblemData<'a> {
        &self.data
    }
}

/// A model's least-squares problem on a layout (the one dataset problem).
pub type DiagProblem<'c> = DatasetProblem<'c>;

/// LM options of refits and held-out fits: relative cost and step tolerances of 1e-7 (the
/// decisions compare costs to ~0.1 on tens of thousands of residuals), at most 50
/// iterations.
fn quick(lm: &LmOptions) -> LmOptions {
    let mut q = lm.clone();
    q.ftol = q.ftol.max(1e-7);
    q.xtol = q.xtol.max(1e-7);
    q.max_iterations = q.max_iterations.min(50);
    q
}

impl<'a> Context<'a> {
    pub fn new(
        ds: &'a Dataset,
        base: Model,
        lm: LmOptions,
        fit: FitOptions,
        fd_rel: f64,
        max_rows: usize,
    ) -> Result<Self, DiagnoseError> {
        let all: Vec<usize> = (0..ds.runs.len()).collect();
        let weights = data_weights(ds, &all, &BTreeMap::new())
            .map_err(|e| DiagnoseError::Input(e.to_string()))?;
        Ok(Context {
            data: ProblemData::new(ds, base, weights, ProblemOptions::diagnosis(max_rows)),
            lm_quick: quick(&lm),
            lm,
            fit,
            fd_rel,
        })
    }

    /// The residual layout of `runs` (dataset indices) on the fitting copies.
    pub fn layout(&self, runs: &[usize]) -> Result<Layout, DiagnoseError> {
        self.data.layout(runs).map_err(|e| {
            DiagnoseError::Input(match &e {
                LayoutError::NoChannel { run, .. } => {
                    format!("run `{run}`: no measured channel the model predicts")
                }
                LayoutError::NoWeight { run, channel }
                | LayoutError::BadSigma { run, channel, .. } => {
                    format!("run `{run}`/{channel}: no noise estimate")
                }
            })
        })
    }
}

/// A model fitted on a layout (no uncertainty).
#[derive(Debug, Clone)]
pub struct Fitted {
    /// The parameter set with the free values at the estimate.
    pub set: ParamSet,
    pub cost: f64,
    pub r: Vec<f64>,
    pub converged: bool,
    pub evaluations: usize,
}

impl Fitted {
    pub fn theta(&self) -> Vec<f64> {
        self.set.free_values()
    }
}

/// Total AR(1) effective sample size of `r` over the blocks of `layout` ([`Layout::n_eff`]).
pub fn n_eff(layout: &Layout, r: &[f64]) -> f64 {
    layout.n_eff(r)
}

impl Context<'_> {
    /// One bounded LM run from `set`'s values (the quick options of refits).
    pub fn local_fit(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
    ) -> Result<Fitted, FitError> {
        self.local_fit_with(layout, effects, set, &self.lm_quick)
    }

    /// One bounded LM run from `set`'s values with the given options.
    pub fn local_fit_with(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
        lm: &LmOptions,
    ) -> Result<Fitted, FitError> {
        let problem = self.data.problem(layout, effects, set);
        let lf = least_squares(&problem, set, lm)?;
        let fitted = set.with_free_values(&lf.values);
        let r = self
            .residuals(layout, effects, &fitted, &lf.values)
            .map_err(FitError::JacobianAtOptimum)?;
        Ok(Fitted {
            cost: r.iter().map(|x| x * x).sum(),
            set: fitted,
            r,
            converged: lf.converged,
            evaluations: lf.evaluations,
        })
    }

    /// The estimation core's full fit (covariance, flags; profiles per the options).
    pub fn full_fit(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
    ) -> Result<FitResult, FitError> {
        let problem = self.data.problem(layout, effects, set);
        ehva_estimate::fit(&problem, set, &self.fit)
    }

    /// Forward-difference Jacobian of the weighted residuals in the internal coordinates
    /// (`ln v` for log parameters) at `set`'s values; `r0` the residuals there. Steps point
    /// into the box. Columns that cannot be evaluated are zero.
    pub fn jacobian(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
        r0: &[f64],
    ) -> DMatrix<f64> {
        let theta = set.free_values();
        let z = set.to_internal(&theta);
        let (lo, hi) = set.internal_bounds();
        let specs: Vec<_> = set.free_specs().cloned().collect();
        let cols: Vec<Vec<f64>> = (0..z.len())
            .into_par_iter()
            .map(|j| {
                let log = specs[j].scale == ehva_estimate::Scale::Log;
                let width = hi[j] - lo[j];
                let mut h = if log {
                    self.fd_rel
                } else {
                    let typ = if width.is_finite() { 1e-3 * width } else { 0.0 };
                    self.fd_rel * z[j].abs().max(typ).max(f64::MIN_POSITIVE)
                };
                if z[j] + h > hi[j] {
                    h = -h;
                }
                let mut zz = z.clone();
                zz[j] += h;
                let h = zz[j] - z[j];
                let th = set.to_external(&zz);
                match self.residuals(layout, effects, set, &th) {
                    Ok(r) => r.iter().zip(r0).map(|(a, b)| (a - b) / h).collect(),
                    Err(_) => vec![0.0; r0.len()],
                }
            })
            .collect();
        DMatrix::from_fn(r0.len(), z.len(), |i, j| cols[j][i])
    }
}

/// One run predicted by the model fitted without it.
#[derive(Debug, Clone)]
pub struct HeldOutRun {
    /// Dataset index.
    pub run: usize,
    /// Weighted SSR on its fitting rows.
    pub ssr: f64,
    pub n: usize,
    pub n_eff: f64,
    /// The free values fitted without it.
    pub theta: Vec<f64>,
}

/// Held-out (leave-one-run-out) predictions of one model.
#[derive(Debug, Clone)]
pub struct HeldOut {
    pub runs: Vec<HeldOutRun>,
    pub ssr: f64,
    pub n: usize,
    /// Effective sample size of the held-out residuals.
    pub n_eff: f64,
}

impl Context<'_> {
    /// Leave-one-run-out: for each run, refit `set` (warm start from its values) on the other
    /// runs and predict the left-out one. `None` with fewer than two runs or when a fit or a
    /// prediction fails.
    pub fn held_out(&self, effects: EffectSet, set: &ParamSet) -> Option<HeldOut> {
        let nr = self.ds.runs.len();
        if nr < 2 {
            return None;
        }
        let per: Vec<Option<HeldOutRun>> = (0..nr)
            .into_par_iter()
            .map(|j| {
                let train: Vec<usize> = (0..nr).filter(|&i| i != j).collect();
                let lt = self.layout(&train).ok()?;
                let f = self.local_fit(&lt, effects, set).ok()?;
                let lj = self.layout(&[j]).ok()?;
                // the held-out run's own nuisance (initial pressure) is not fitted from it:
                // back to its rest mean
                let mut th = f.theta();
                let id = &self.ds.runs[j].id;
                for (k, sp) in f.set.free_specs().enumerate() {
                    if sp.symbol == INITIAL_PRESSURE && sp.group.as_deref() == Some(id.as_str()) {
                        if let Some(v) = self.initial_pressure(j) {
                            th[k] = v;
                        }
                    }
                }
                let r = self.residuals(&lj, effects, &f.set, &th).ok()?;
                Some(HeldOutRun {
                    run: j,
                    ssr: r.iter().map(|x| x * x).sum(),
                    n: r.len(),
                    n_eff: n_eff(&lj, &r),
                    theta: th,
                })
            })
            .collect();
        let runs: Vec<HeldOutRun> = per.into_iter().collect::<Option<_>>()?;
        Some(HeldOut {
            ssr: runs.iter().map(|r| r.ssr).sum(),
            n: runs.iter().map(|r| r.n).sum(),
            n_eff: runs.iter().map(|r| r.n_eff).sum(),
            runs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stand::{draw_drive, lift_dataset, LiftDesign, Sensors, KNOWN_DRIVE};
    use ehva_data::{DeviceKind, TestKind};
    use ehva_estimate::rng::Rng;
    use ehva_model::runmodel::device_params;

    /// The diagnosis context of `ds` on the device's parameters, no effects.
    fn context_of(ds: &Dataset, fd_rel: f64, max_rows: usize) -> Context<'_> {
        let model = Model::new(
            device_params(ds, &ehva_sim::Params::default()).unwrap(),
            EffectSet::NONE,
        );
        Context::new(
            ds,
            model,
            LmOptions::default(),
            FitOptions::default(),
            fd_rel,
            max_rows,
        )
        .unwrap()
    }
    use ehva_sim::Effect;

    #[test]
    fn lift_runs_start_from_the_rest_mean_and_carry_initial_pressure_nuisances() {
        let truth = draw_drive(&mut Rng::seed(4));
        let design = LiftDesign {
            runs: vec![(10e6, -10.0), (6e6, -1.2)],
            duration_s: 0.02,
            ..LiftDesign::default()
        };
        let ds = lift_dataset(
            "unit",
            &truth,
            EffectSet::NONE,
            KNOWN_DRIVE,
            &design.runs(),
            &Sensors::default(),
            4,
        )
        .unwrap();
        let ctx = context_of(&ds, 1e-4, 100);
        for (ri, run) in ds.runs.iter().enumerate() {
            // 2 ms at rest at 20 kHz: 40 samples averaged into the simulation's first row
            assert_eq!(ctx.rest_rows[ri], 40);
            let pa = run.table.get("pA_Pa").unwrap();
            let mean = pa[..40].iter().sum::<f64>() / 40.0;
            assert_eq!(ctx.fit_runs[ri].table.get("pA_Pa").unwrap()[0], mean);
            assert_eq!(ctx.fit_runs[ri].table.get("pA_Pa").unwrap()[1], pa[1]);
            // lift traces are never decimated
            assert_eq!(ctx.decimation[ri], 1);
        }
        let specs = ctx.initial_pressure_specs();
        assert_eq!(specs.len(), 2);
        assert_eq!(specs[0].key(), format!("pA0@{}", ds.runs[0].id));
        assert!(specs[0].upper - specs[0].lower >= 2e3);
        // the layout compares with the recorded data, not the settled value
        let lay = ctx.layout(&[0]).unwrap();
        let y_pa = &lay.slots[0]
            .iter()
            .find(|s| s.channel == "pA_Pa")
            .unwrap()
            .y;
        assert_eq!(y_pa[0], ds.runs[0].table.get("pA_Pa").unwrap()[0]);
    }

    #[test]
    fn long_static_runs_are_decimated_for_fitting_only() {
        use crate::stand::{draw_3way, static_dataset, sweep, StaticRunSpec, KNOWN_3WAY};
        use ehva_data::Edge3;
        let truth = draw_3way(&mut Rng::seed(5));
        let runs = [StaticRunSpec::voltage(
            "PA",
            TestKind::NoLoadFlow,
            4e6,
            sweep(-10.0, 10.0, 1000, true),
        )
        .with_edge(Edge3::PA)];
        let ds = static_dataset(
            "unit",
            DeviceKind::ServovalveThreeWay,
            &truth,
            EffectSet::NONE,
            KNOWN_3WAY,
            &runs,
            &crate::stand::Sensors::default(),
            5,
        )
        .unwrap();
        let ctx = context_of(&ds, 1e-6, 300);
        assert_eq!(ctx.decimation[0], 4);
        assert_eq!(ctx.fit_runs[0].table.n_rows(), 250);
        assert_eq!(ctx.layout(&[0]).unwrap().n, 250);
        // sensor_lag cannot act on an untimed static run
        assert!(!ctx.run_ok[0].has(Effect::SensorLag));
        assert!(ctx.run_ok[0].has(Effect::Hysteresis));
        assert!(!ctx.run_ok[0].has(Effect::SeatCompliance));
    }
}
