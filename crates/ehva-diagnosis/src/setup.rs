//! Stage 0 of [`crate::diagnose`]: the problem every later stage works on.
//!
//! The dataset fit's solver settings, the effects known and excluded from the fixed
//! parameters, the [`Context`] and residual layout over every run, the warnings the data call
//! for, and the candidates forward selection screens.
//!
//! Long static runs are decimated by the Fisher information of their rows
//! ([`Context::by_information`], `ehva_model::datafit::decimate`) about the model the
//! diagnosis will explore: the baseline's free parameters at their start values, and every
//! effect that may be screened at its first probe (`probe_model`), so that rows where only a
//! candidate acts (leakage and pilot flow at the null) count too; the default target is
//! [`InformationTarget::new`] of `max_rows`.

use std::collections::{BTreeMap, BTreeSet};

use ehva_data::{Dataset, DeviceKind, TestKind};
use ehva_estimate::{FitOptions, ParamSet};
use ehva_model::datafit::decimate::InformationTarget;
use ehva_model::datafit::{free_symbols, param_set, DataFitOptions};
use ehva_model::runmodel::{self, Model};
use ehva_sim::{Effect, EffectSet};

use crate::context::{Context, Layout};
use crate::screen;
use crate::{DiagnoseError, DiagnoseOptions};

/// The diagnosis problem, fixed for the whole run.
pub(crate) struct Setup<'a> {
    pub ds: &'a Dataset,
    /// The caller's fixed symbols (with `[device]` they are never fitted).
    pub fixed: &'a BTreeMap<String, f64>,
    pub opts: &'a DiagnoseOptions,
    /// The base model with the dataset fit's solver settings and the known effects on.
    pub model: Model,
    /// The dataset fit's options (profiles as requested, no thread pool of its own).
    pub fit_opts: FitOptions,
    pub ctx: Context<'a>,
    /// Every run's index, and the residual layout over them.
    pub all: Vec<usize>,
    pub layout: Layout,
    /// Effects on from the start (primary parameter fixed off its null).
    pub known: EffectSet,
    /// Effects not screened, with why.
    pub not_screened: BTreeMap<String, String>,
    /// Effects forward selection screens, in catalogue order.
    pub candidates: Vec<Effect>,
    pub warnings: Vec<String>,
    pub is_lift: bool,
    /// Rank tolerance of the linearisations (screening, detectability).
    pub rcond: f64,
    /// What decimation by information aims at.
    pub target: InformationTarget,
}

impl<'a> Setup<'a> {
    pub fn new(
        ds: &'a Dataset,
        base_model: &Model,
        fixed: &'a BTreeMap<String, f64>,
        opts: &'a DiagnoseOptions,
    ) -> Result<Self, DiagnoseError> {
        if ds.meta.inputs_only() {
            return Err(DiagnoseError::Input(format!(
                "dataset `{}` is an input set (inputs_only = true): nothing measured to diagnose",
                ds.meta.name
            )));
        }
        // every run must carry what the model needs (named with its run and key) before any fit
        runmodel::check_dataset(ds)?;
        let kind = ds.device.kind;

        // Solver settings of the dataset fit (lift traces: rtol 1e-7, steps 1e-4).
        let (dfo, mut model) = DataFitOptions::for_dataset(ds, base_model);
        if let Some(rtol) = opts.rtol {
            model.sim.rtol = rtol;
        }
        let mut fit_opts = dfo.fit.clone();
        fit_opts.profile.enabled = opts.profiles;
        fit_opts.threads = None;
        let lm = fit_opts.lm.clone();
        let fd_rel = lm.fd.rel_step.unwrap_or(1e-6);

        // Known and excluded effects from fixed parameters.
        let is_fixed = |s: &str| symbol_fixed(ds, fixed, s);
        let (known, not_screened) = classify_effects(kind, &model, &is_fixed);
        model.effects = known;
        // Long static runs keep the rows informative about the baseline's free parameters at
        // their start values and about the candidates' at a probe (module docs).
        let fixed_keys: BTreeSet<String> = fixed.keys().cloned().collect();
        let free0 = free_symbols(ds, None, EffectSet::NONE, &fixed_keys)?;
        let every: Vec<usize> = (0..ds.runs.len()).collect();
        let set0 = param_set(&model, ds, &free0, &[], &every, &BTreeMap::new())?;
        let (probe_effects, probe_set) =
            probe_model(&set0, &not_screened, opts, &model.params, &is_fixed);
        let target = InformationTarget::new(opts.max_rows);
        let (ctx, unstated) = Context::by_information(
            ds,
            model.clone(),
            lm,
            fit_opts.clone(),
            fd_rel,
            &target,
            (probe_effects, &probe_set),
        )?;
        let all: Vec<usize> = (0..ds.runs.len()).collect();
        let layout = ctx.layout(&all)?;
        let rcond = fit_opts.rank_rcond.max(1e-10);
        let mut setup = Setup {
            ds,
            fixed,
            opts,
            model,
            fit_opts,
            ctx,
            all,
            layout,
            known,
            not_screened,
            candidates: Vec::new(),
            warnings: Vec::new(),
            is_lift: ds.runs.iter().any(|r| r.test == TestKind::LiftTrace),
            rcond,
            target,
        };
        setup.warn_about_the_data(&unstated);
        setup.choose_candidates();
        Ok(setup)
    }

    /// Whether `symbol` is fixed (by the caller or the dataset's `[device]`).
    pub fn is_fixed(&self, symbol: &str) -> bool {
        symbol_fixed(self.ds, self.fixed, symbol)
    }

    pub fn n_runs(&self) -> usize {
        self.ds.runs.len()
    }

    /// `unstated`: runs decimated to every k-th row because their sensitivities could not be
    /// evaluated.
    fn warn_about_the_data(&mut self, unstated: &[String]) {
        if self.ctx.decimation.iter().any(|&k| k > 1) {
            self.warnings.push(format!(
                "runs longer than {} rows are fitted on a subset of their rows (at least one in every ceil(rows / {}), more where their Fisher information calls for it; rows and information kept per run in settings.decimation_by_information); RMS and residual analysis use every row",
                self.opts.max_rows, self.target.floor_rows
            ));
        }
        if !unstated.is_empty() {
            self.warnings.push(format!(
                "the residuals at the start values cannot be evaluated: {} fitted on every k-th row, the information kept not stated",
                unstated.join(", ")
            ));
        }
        let missed: Vec<String> = self
            .ds
            .runs
            .iter()
            .zip(&self.ctx.selections)
            .filter_map(|(run, sel)| {
                let sel = sel.as_ref()?;
                let loss = sel.loss()?;
                (!sel.met).then(|| format!("{} ({:.1} %)", run.id, 100.0 * loss))
            })
            .collect();
        if !missed.is_empty() {
            self.warnings.push(format!(
                "the rows kept miss the {:.1} % information target (loss per run; information concentrated in rows closer than the decimation's spacing): {}",
                100.0 * self.target.loss,
                missed.join(", ")
            ));
        }
        if self.n_runs() < 2 {
            self.warnings.push("one run: no held-out (leave-one-run-out) validation; decisions rest on the LRT, AIC and BIC".into());
        }
    }

    /// The screened candidates: every effect not excluded already, among the requested ones,
    /// that can act on at least one run.
    fn choose_candidates(&mut self) {
        let nr = self.n_runs();
        for e in Effect::ALL {
            if self.not_screened.contains_key(e.name()) {
                continue;
            }
            if self.opts.candidates.is_some_and(|c| !c.has(e)) {
                self.not_screened.insert(
                    e.name().to_string(),
                    "not among the requested candidates".into(),
                );
                continue;
            }
            if !(0..nr).any(|ri| self.ctx.run_ok[ri].has(e)) {
                self.not_screened.insert(
                    e.name().to_string(),
                    "cannot act on these runs (sensor_lag needs t_s)".into(),
                );
                continue;
            }
            self.candidates.push(e);
        }
    }
}

/// The model whose information decimation keeps: the baseline's free parameters at their
/// start values and every effect that may be screened with its free parameters at its first
/// probe (`crate::screen::probes`: the weakest primary value), so that the rows where only a
/// candidate acts (leakage and pilot flow at the null, say) count as well.
fn probe_model(
    set0: &ParamSet,
    not_screened: &BTreeMap<String, String>,
    opts: &DiagnoseOptions,
    p: &ehva_sim::Params,
    is_fixed: &dyn Fn(&str) -> bool,
) -> (EffectSet, ParamSet) {
    let mut effects = EffectSet::NONE;
    let mut set = set0.clone();
    for e in Effect::ALL {
        if not_screened.contains_key(e.name()) || opts.candidates.is_some_and(|c| !c.has(e)) {
            continue;
        }
        let symbols = screen::free_effect_params(e, is_fixed);
        let Some(values) = screen::probes(e, &symbols, p.F_t).into_iter().next() else {
            continue;
        };
        if symbols.iter().any(|s| set.get(s).is_some()) {
            continue;
        }
        if let Some(next) = screen::extend_set(&set, &symbols, &values) {
            set = next;
            effects.insert(e);
        }
    }
    (effects, set)
}

fn symbol_fixed(ds: &Dataset, fixed: &BTreeMap<String, f64>, symbol: &str) -> bool {
    fixed.contains_key(symbol) || ds.device.params.contains_key(symbol)
}

/// Effects known from the start (primary parameter fixed off its null) and those not screened
/// (wrong domain, carried by the two-stage valve, fixed at the null), with the reason.
fn classify_effects(
    kind: DeviceKind,
    model: &Model,
    is_fixed: &dyn Fn(&str) -> bool,
) -> (EffectSet, BTreeMap<String, String>) {
    let mut known = EffectSet::NONE;
    let mut not_screened = BTreeMap::new();
    for e in Effect::ALL {
        if !runmodel::effect_applies(e, kind) {
            not_screened.insert(
                e.name().to_string(),
                format!(
                    "{} effect; the dataset is a {kind} dataset",
                    runmodel::foreign_domain(e)
                ),
            );
            continue;
        }
        if runmodel::carried_by_servovalve(e, model.servovalve) {
            not_screened.insert(
                e.name().to_string(),
                "the two-stage servovalve carries its flow-force stiffness itself".into(),
            );
            continue;
        }
        let Some(pp) = e.params().iter().find(|p| p.primary) else {
            continue;
        };
        if is_fixed(pp.symbol) {
            let v = model.params.get(pp.symbol).unwrap_or(f64::NAN);
            let null = primary_null(e, &model.params);
            if null.is_some_and(|n| n == v) {
                not_screened.insert(
                    e.name().to_string(),
                    format!("`{}` fixed at its null", pp.symbol),
                );
            } else {
                known.insert(e);
                not_screened.insert(
                    e.name().to_string(),
                    format!(
                        "known: `{}` = {v:e} fixed, effect on from the start",
                        pp.symbol
                    ),
                );
            }
        }
    }
    (known, not_screened)
}

/// The value of `e`'s primary parameter that switches it off (`F_s = F_t` for Stribeck).
fn primary_null(e: Effect, p: &ehva_sim::Params) -> Option<f64> {
    let pp = e.params().iter().find(|x| x.primary)?;
    match pp.null {
        Some(v) => Some(v),
        None if e == Effect::StribeckFriction => Some(p.F_t),
        None => None,
    }
}
