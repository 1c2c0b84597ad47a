//! # ehva-diagnosis: what the model gets wrong, which effect explains it, and the gain
//!
//! [`diagnose`] takes a dataset and a base model (workbench defaults, the dataset's
//! `[device]`, the caller's fixed parameters) and:
//!
//! 1. **Fits the baseline**: the default free set of the device kind
//!    ([`ehva_model::datafit::free_symbols`]) minus everything fixed, bounded LM (optionally
//!    multi-start) on weighted residuals `(model - data) / sigma`, sigma per run and channel
//!    from the data ([`context`]).
//! 2. **Shows what it gets wrong** ([`analysis`]): per run and channel, on every row, RMS and
//!    bias, residual autocorrelation with its white-noise band and the Ljung-Box test,
//!    cross-correlation with the input and the model's states, and the error per phase of the
//!    cycle (lift: rest, opening, overshoot, hold, closing, seating; static: null, flow,
//!    saturation).
//! 3. **Names the cause** by forward selection over the MODEL.md section 4 catalogue. Each step:
//!    * *screen* every applicable effect cheaply ([`screen`]: probes over the effect's range,
//!      residual signature projected off the current Jacobian, approximate likelihood ratio);
//!    * *refit* the most promising: the `max_refits` best by screening statistic whose
//!      screening p-value, Bonferroni-corrected over the effect's probes (each estimate is a
//!      maximum over them), is below `screen_level` (0.05), plus any whose corrected screening
//!      p-value already passes the step's level. The screening p-value is the chord
//!      estimate's (real simulations); the linearised estimate, which can scale a signature
//!      onto any structured misfit, ranks the probes and triggers at most one more refit per
//!      step (the best by it, when its p-value is 10^6 times below `screen_level`). A refit
//!      also needs the screen's cost reduction to promise at least half the
//!      minimum gain. Each refit starts from the best probe (current parameters
//!      chord-corrected) and, when that refit shows evidence (p below the level) without
//!      reaching the noise (weighted RMS > 1.05), from the baseline's start values; static refits add a Latin-hypercube multi-start
//!      (8 points) over the whole box;
//!    * the physical partners ([`separate::PAIRS`]) of every significant refit are refitted
//!      too when their linearised screen shows any signal (Bonferroni-corrected p below
//!      `screen_level`), so that an ambiguity is seen even when one of a pair screens weakly;
//!    * *decide by evidence* (the rules below), add the winner, repeat until nothing more is
//!      significant.
//! 4. **Eliminates backward** (`backward.rs`): with two or more selected, each is tested against
//!    the model holding all the others with the same LRT, AIC, BIC and held-out rules; what
//!    no longer earns its place is dropped (reported in `backward` and `dropped`).
//! 5. **Bounds what it did not find** ([`detect`]): for every screened effect not in the final
//!    model, the smallest magnitude this dataset would have revealed with 80 % power
//!    (`detectability`; with "no discrepancy found" also the one-sentence `detection_bound`).
//! 6. **Extends and measures**: the final model's parameters with standard errors (and profile
//!    intervals on request), train and held-out RMS of baseline and final, and how far the
//!    baseline parameters moved (`|shift| > 2` baseline standard errors = biased estimate).
//!
//! ## Decision rules (one step, current model `M` with cost `S_M`)
//! For a refitted candidate `e` with `k` free parameters, cost `S_e`, residuals `r_e`:
//! * `n_eff` = sum over run x channel blocks of the AR(1) effective sample size of `r_e`
//!   (`n (1 - rho1)/(1 + rho1)`), used for *both* models, so autocorrelated misfit that the
//!   effect does not whiten counts as few independent samples;
//! * `LR = n_eff ln(S_M / S_e)` (the profiled Gaussian likelihood of
//!   [`ehva_estimate::gaussian_loglik`] with that `n_eff`);
//! * `S_M` is the lower of the current model's cost and that of the current model refitted
//!   from `e`'s estimate with `e` switched off (one local fit, for refits that would pass the
//!   level, taken when it lowers the current deviance by more than 0.5): a likelihood ratio
//!   compares maxima, and a refit's fresh and Latin-hypercube starts can find a better basin
//!   of the *current* model's parameters (the laps of a 4-way pressure gain), which must not
//!   be credited to `e`; the held-out check then compares against that refitted model too;
//! * `p = 0.5 P(chi2_{k-1} > LR) + 0.5 P(chi2_k > LR)` (chi-bar-square: the primary null is on
//!   a bound; `P(chi2_k > LR)` for `stribeck_friction`, whose null `F_s = F_t` is interior);
//! * `dAIC = -LR + 2k`, `dBIC = -LR + k ln(n_eff)`;
//! * **significant** when `p < alpha / m` (`alpha = 0.01`, `m` = candidates screened at this
//!   step with any sensitivity: Bonferroni), `dAIC < 0` and `dBIC < 0`;
//! * **validated** when the held-out deviance improves by more than the AIC penalty:
//!   `n_eff,H ln(H_M / H_e) > 2k`, `H` the weighted SSR of leave-one-run-out predictions (each
//!   run predicted by the model refitted without it), `n_eff,H` the effective sample size of
//!   the extended model's held-out residuals, *and* the held-out gain `1 - sqrt(H_e / H_M)`
//!   (relative reduction of the held-out weighted RMS) is at least `min_gain` = 1 %: with
//!   tens of thousands of residuals a nearly-null effect can be "significant" by fitting
//!   model-form error at the noise level (0.02 % gains on the bench lift traces); that is no
//!   discrepancy worth naming;
//!   with a single run there is no held-out check (a warning says so). Held-out fits are
//!   costly, so they run lazily: significant candidates in `dAIC` order until one validates,
//!   then only those whose residual change is collinear with the winner's;
//! * the **winner** is the significant, validated candidate of lowest `dAIC`; another such
//!   candidate is **ambiguous** with it when the correlation (cosine) of their residual
//!   changes `r_e - r_M` exceeds 0.9 and either their `dAIC` differ by less than 2 or their
//!   held-out weighted RMS differ by less than 2 %. An ambiguity ends the selection (the
//!   remaining misfit cannot be attributed); the separating experiment comes from
//!   [`separate`];
//! * no significant validated candidate: stop. Nothing selected: "no discrepancy found".
//!
//! Known effects: an effect whose primary parameter is fixed (by the caller or `[device]`) off
//! its null is switched on from the start and not a candidate; fixed at its null, it is not
//! screened.

pub mod analysis;
mod backward;
pub mod context;
pub mod detect;
pub mod report;
pub mod screen;
pub mod separate;
pub mod stand;
pub mod stats;

use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

use ehva_data::{Dataset, DeviceKind, TestKind};
use ehva_estimate::{FitError, FitResult, MultiStartOptions, ParamSet};
use ehva_model::datafit::{explain_flags, free_symbols, param_set, DataFitOptions, SetupError};
use ehva_model::runmodel::{self, Model, ModelError};
use ehva_sim::{Effect, EffectSet, ServovalveModel};

pub use report::{
    Ambiguity, BackwardTest, Candidate, Diagnosis, Gain, ModelReport, ParamShift, Step,
};

use context::{n_eff, Context, Fitted, HeldOut, Layout};
use screen::{extend_set, free_effect_params, null_on_bound, screen, Linearization, Screening};
use stats::{chibar_p, cosine};

/// Static refits add the Latin-hypercube multi-start only up to this many residuals (a virtual
/// 4-way set has 1000; the real servovalve's 20 000 would take minutes per refit).
const LHS_MAX_RESIDUALS: usize = 5000;

/// How much stronger (in p-value) the linearised screening estimate must be than the chord
/// estimate's threshold to trigger a refit on its own.
const LINEAR_MARGIN: f64 = 1e6;

/// A refit also starts from the baseline's start values unless the refits from the current
/// estimate already bring the weighted RMS down to this (the noise level, within 5 %).
const FRESH_START_ABOVE: f64 = 1.05;

/// A refit's null projection ([`Selector::null_projection`]) replaces the current model as the
/// reference of its tests when it lowers the current model's deviance by more than this (half
/// a unit, a small fraction of any critical value at the step's level): below it the two are
/// the same optimum to the solver's tolerance.
const NULL_BASIN_DEVIANCE: f64 = 0.5;

/// Errors of a diagnosis.
#[derive(Debug, thiserror::Error)]
pub enum DiagnoseError {
    #[error("{0}")]
    Input(String),
    #[error(transparent)]
    Setup(#[from] SetupError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{what}: {source}")]
    Fit { what: String, source: FitError },
}

impl DiagnoseError {
    /// Whether the fault is in the user's input (CLI exit 2) rather than a failed computation.
    pub fn is_bad_input(&self) -> bool {
        match self {
            DiagnoseError::Input(_) | DiagnoseError::Setup(_) => true,
            DiagnoseError::Model(m) => m.is_bad_input(),
            DiagnoseError::Fit { source, .. } => matches!(
                source,
                FitError::InvalidParam { .. }
                    | FitError::DuplicateParam(_)
                    | FitError::UnknownParam(_)
                    | FitError::NoFreeParams
                    | FitError::NotEnoughData { .. }
            ),
        }
    }
}

/// Options of [`diagnose`].
#[derive(Debug, Clone, PartialEq)]
pub struct DiagnoseOptions {
    /// Family-wise level of one step's likelihood-ratio tests (Bonferroni over the screened
    /// candidates).
    pub alpha: f64,
    pub ambiguity_delta_aic: f64,
    pub ambiguity_correlation: f64,
    /// Held-out weighted RMS closer than this fraction count as indistinguishable.
    pub heldout_tolerance: f64,
    /// Smallest relative reduction of the held-out weighted RMS that names an effect: with
    /// tens of thousands of residuals, an extension that gains less than this is fitting
    /// model-form error at the noise level, not a discrepancy worth naming.
    pub min_gain: f64,
    /// Candidates refitted per step (by screening statistic); any whose screening p-value
    /// passes the level is refitted too.
    pub max_refits: usize,
    /// Uncorrected screening p-value below which a top candidate is refitted (liberal: the
    /// screen only decides what is worth a refit, never what is selected).
    pub screen_level: f64,
    /// Static datasets: Latin-hypercube multi-start points of every refit (0 = none).
    pub refit_lhs_starts: usize,
    /// Refit starts per candidate from the current estimate (its best probes with distinct
    /// primary values); one more starts from the baseline's start values.
    pub refit_starts: usize,
    pub max_steps: usize,
    /// Static runs longer than this are fitted on every k-th row.
    pub max_rows: usize,
    /// Latin-hypercube starts of the baseline fit on top of the start values (0 = one local
    /// run).
    pub baseline_starts: usize,
    pub seed: u64,
    /// Profile-likelihood intervals for the baseline and final parameters (slow on lift
    /// traces).
    pub profiles: bool,
    /// Integrator tolerance override (lift traces); `None` = the fitting default (1e-7).
    pub rtol: Option<f64>,
    /// Restrict the candidates (`None` = every applicable effect).
    pub candidates: Option<EffectSet>,
    pub threads: Option<usize>,
}

impl Default for DiagnoseOptions {
    fn default() -> Self {
        DiagnoseOptions {
            alpha: 0.01,
            ambiguity_delta_aic: 2.0,
            ambiguity_correlation: 0.9,
            heldout_tolerance: 0.02,
            min_gain: 0.01,
            max_refits: 3,
            screen_level: 0.05,
            refit_starts: 1,
            refit_lhs_starts: 8,
            max_steps: 6,
            max_rows: 2500,
            baseline_starts: 0,
            seed: 1,
            profiles: false,
            rtol: None,
            candidates: None,
            threads: None,
        }
    }
}

/// A progress message (stage and what is being done), for stderr.
pub type ProgressFn<'a> = &'a (dyn Fn(&str) + Sync);

/// Whether the refitted effect's primary parameter sits on the bound next to its null (the
/// floor of a log-scale parameter whose null is 0, the ceiling of `k_st`, whose null is the
/// rigid seat): the effect is then off in all but name.
fn primary_at_null(e: Effect, set: &ParamSet) -> bool {
    let Some(pp) = e.params().iter().find(|x| x.primary) else {
        return false;
    };
    let Some(spec) = set.get(pp.symbol) else {
        return false;
    };
    let tol = |b: f64| (spec.value - b).abs() <= 1e-6 * b.abs().max(f64::MIN_POSITIVE);
    match pp.null {
        Some(0.0) => tol(spec.lower),
        Some(n) if n.is_infinite() => tol(spec.upper),
        _ => false,
    }
}

fn primary_null(e: Effect, p: &ehva_sim::Params) -> Option<f64> {
    let pp = e.params().iter().find(|x| x.primary)?;
    match pp.null {
        Some(v) => Some(v),
        None if e == Effect::StribeckFriction => Some(p.F_t),
        None => None,
    }
}

/// Diagnoses `ds` with the base model `base` (parameters resolved from defaults, `[device]`
/// and the caller's file; servovalve level and integrator settings). `fixed` lists the
/// caller's fixed symbols (with `[device]` they are never fitted).
pub fn diagnose(
    ds: &Dataset,
    base: &Model,
    fixed: &BTreeMap<String, f64>,
    opts: &DiagnoseOptions,
    progress: ProgressFn,
) -> Result<Diagnosis, DiagnoseError> {
    match opts.threads {
        Some(t) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t.max(1))
                .build()
                .map_err(|e| DiagnoseError::Input(format!("thread pool: {e}")))?;
            pool.install(|| run(ds, base, fixed, opts, progress))
        }
        None => run(ds, base, fixed, opts, progress),
    }
}

struct Refit {
    effect: Effect,
    /// Parameters the effect adds (with nuisances).
    k: usize,
    fitted: Fitted,
    /// The current model refitted from this refit's estimate with the effect switched off,
    /// when that fits better than the current model: the null of this refit's LRT and
    /// held-out check ([`Selector::null_projection`]).
    reference: Option<Fitted>,
    heldout_lr: Option<f64>,
    delta_aic: f64,
    heldout: Option<HeldOut>,
    gain: Option<f64>,
}

fn fit_err(what: &str) -> impl Fn(FitError) -> DiagnoseError + '_ {
    move |source| DiagnoseError::Fit {
        what: what.to_string(),
        source,
    }
}

fn model_report(
    ctx: &Context,
    layout: &Layout,
    effects: EffectSet,
    fit: &FitResult,
    set: &ParamSet,
) -> ModelReport {
    let theta = set.free_values();
    let runs = analysis::analyse(ctx, effects, set, &theta);
    let k = set.n_free();
    let r = ctx
        .residuals(layout, effects, set, &theta)
        .unwrap_or_default();
    let cost: f64 = r.iter().map(|x| x * x).sum();
    let ne = if r.is_empty() {
        fit.n_eff
    } else {
        n_eff(layout, &r)
    };
    ModelReport {
        effects: effects.iter().map(|e| e.name().to_string()).collect(),
        parameters: fit
            .free
            .iter()
            .map(|key| (key.clone(), fit.parameters[key]))
            .collect(),
        free: fit.free.clone(),
        stderr: fit.stderr.clone(),
        ci95: fit.ci95.clone(),
        warnings: explain_flags(fit),
        cost,
        n: layout.n,
        n_eff: ne,
        aic: ehva_estimate::aic(cost, layout.n, ne, k),
        bic: ehva_estimate::bic(cost, layout.n, ne, k),
        converged: fit.converged,
        runs,
    }
}

fn set_from_fit(set: &ParamSet, fit: &FitResult) -> ParamSet {
    let theta: Vec<f64> = set.free_keys().iter().map(|k| fit.parameters[k]).collect();
    set.with_free_values(&theta)
}

fn run(
    ds: &Dataset,
    base_model: &Model,
    fixed: &BTreeMap<String, f64>,
    opts: &DiagnoseOptions,
    progress: ProgressFn,
) -> Result<Diagnosis, DiagnoseError> {
    let t0 = Instant::now();
    if ds.meta.inputs_only() {
        return Err(DiagnoseError::Input(format!(
            "dataset `{}` is an input set (inputs_only = true): nothing measured to diagnose",
            ds.meta.name
        )));
    }
    // every run must carry what the model needs (named with its run and key) before any fit
    runmodel::check_dataset(ds)?;
    let kind = ds.device.kind;
    let mut warnings = Vec::new();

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
    let is_fixed = |s: &str| fixed.contains_key(s) || ds.device.params.contains_key(s);
    let (known, mut not_screened) = classify_effects(kind, &model, &is_fixed);
    model.effects = known;
    let ctx = Context::new(
        ds,
        model.clone(),
        lm,
        fit_opts.clone(),
        fd_rel,
        opts.max_rows,
    )?;
    let nr = ds.runs.len();
    let is_lift = ds.runs.iter().any(|r| r.test == TestKind::LiftTrace);
    let all: Vec<usize> = (0..nr).collect();
    let layout = ctx.layout(&all)?;
    if ctx.decimation.iter().any(|&k| k > 1) {
        warnings.push(format!(
            "runs longer than {} rows are fitted on every k-th row (k per run in settings.decimation); RMS and residual analysis use every row",
            opts.max_rows
        ));
    }
    if nr < 2 {
        warnings.push("one run: no held-out (leave-one-run-out) validation; decisions rest on the LRT, AIC and BIC".into());
    }

    let mut candidates_all: Vec<Effect> = Vec::new();
    for e in Effect::ALL {
        if not_screened.contains_key(e.name()) {
            continue;
        }
        if opts.candidates.is_some_and(|c| !c.has(e)) {
            not_screened.insert(
                e.name().to_string(),
                "not among the requested candidates".into(),
            );
            continue;
        }
        if !(0..nr).any(|ri| ctx.run_ok[ri].has(e)) {
            not_screened.insert(
                e.name().to_string(),
                "cannot act on these runs (sensor_lag needs t_s)".into(),
            );
            continue;
        }
        candidates_all.push(e);
    }

    // 1. Baseline.
    let fixed_keys: BTreeSet<String> = fixed.keys().cloned().collect();
    let free0 = free_symbols(ds, None, EffectSet::NONE, &fixed_keys)?;
    let set0 = param_set(&model, ds, &free0, &[], &all, &BTreeMap::new())?;
    progress(&format!(
        "baseline fit: {} free ({}) on {} runs, {} residuals",
        set0.n_free(),
        free0.join(", "),
        nr,
        layout.n
    ));
    let mut bopts = fit_opts.clone();
    if opts.baseline_starts > 0 {
        bopts.multistart = Some(MultiStartOptions {
            n_starts: opts.baseline_starts,
            seed: opts.seed,
            ..MultiStartOptions::default()
        });
    }
    let base_ctx_fit = {
        let c = Context {
            fit: bopts,
            ..ctx_clone(&ctx)
        };
        c.full_fit(&layout, EffectSet::NONE, &set0)
            .map_err(fit_err("baseline fit"))?
    };
    let base_set = set_from_fit(&set0, &base_ctx_fit);
    let base_r = ctx
        .residuals(&layout, EffectSet::NONE, &base_set, &base_set.free_values())
        .map_err(|e| DiagnoseError::Fit {
            what: "baseline".into(),
            source: FitError::JacobianAtOptimum(e),
        })?;
    let baseline = Fitted {
        cost: base_r.iter().map(|x| x * x).sum(),
        set: base_set.clone(),
        r: base_r,
        converged: base_ctx_fit.converged,
        evaluations: base_ctx_fit.evaluations,
    };
    progress("baseline held-out (leave one run out)");
    let base_ho = ctx.held_out(EffectSet::NONE, &baseline.set);

    // 2-3. Forward selection.
    let mut current = baseline.clone();
    let mut current_effects = EffectSet::NONE;
    let mut current_ho = base_ho.clone();
    let mut selected: Vec<Effect> = Vec::new();
    let mut levels: Vec<f64> = Vec::new();
    let mut steps: Vec<Step> = Vec::new();
    let mut ambiguities: Vec<Ambiguity> = Vec::new();
    let mut last_rows: BTreeMap<String, Candidate> = BTreeMap::new();
    let mut selected_rows: BTreeMap<String, Candidate> = BTreeMap::new();
    let rcond = fit_opts.rank_rcond.max(1e-10);

    for step in 1..=opts.max_steps {
        let cands: Vec<Effect> = candidates_all
            .iter()
            .copied()
            .filter(|e| !current_effects.has(*e))
            .collect();
        if cands.is_empty() {
            break;
        }
        let against: Vec<String> = selected.iter().map(|e| e.name().to_string()).collect();
        progress(&format!("step {step}: screening {} effects", cands.len()));
        let jac = ctx.jacobian(&layout, current_effects, &current.set, &current.r);
        let lin = Linearization::new(&jac, rcond);
        let f_t = current
            .set
            .get("F_t")
            .filter(|s| s.free)
            .map(|s| s.value)
            .unwrap_or(ctx.base.params.F_t);
        let screens: Vec<(Effect, Vec<&'static str>, Screening)> = cands
            .iter()
            .map(|&e| {
                let syms = free_effect_params(e, &|s| is_fixed(s));
                let sc = screen(
                    &ctx,
                    &layout,
                    current_effects,
                    &current,
                    &lin,
                    e,
                    &syms,
                    f_t,
                );
                (e, syms, sc)
            })
            .collect();
        let m = screens
            .iter()
            .filter(|s| s.2.n_sensitive > 0)
            .count()
            .max(1);
        let level = opts.alpha / m as f64;
        let step_cost = current.cost;
        let step_n_eff = n_eff(&layout, &current.r);
        let make_step = |candidates: Vec<Candidate>, decision: String| Step {
            index: step,
            model: against.clone(),
            cost: step_cost,
            n_eff: step_n_eff,
            screened: m,
            level,
            candidates,
            decision,
        };
        let mut order: Vec<usize> = (0..screens.len())
            .filter(|&i| screens[i].2.n_sensitive > 0 && screens[i].2.statistic > 0.0)
            .collect();
        order.sort_by(|&a, &b| screens[b].2.statistic.total_cmp(&screens[a].2.statistic));
        // the chord estimate (real simulations at the probe values) is a maximum over the
        // probes: Bonferroni over them; the cost the screen removes must also promise at
        // least half the minimum gain (a refit cannot be worth it otherwise)
        let promising = |i: usize| -> (f64, f64, bool) {
            let sc = &screens[i].2;
            let (k, b) = (sc.probe.len(), null_on_bound(screens[i].0));
            let np = sc.n_sensitive.max(1) as f64;
            let p_chord = (chibar_p(sc.chord, k, b) * np).min(1.0);
            let p_lin = (chibar_p(sc.linear, k, b) * np).min(1.0);
            let promise = 1.0 - (1.0 - sc.delta_cost / current.cost).max(0.0).sqrt();
            (p_chord, p_lin, promise >= 0.5 * opts.min_gain)
        };
        let mut to_refit: Vec<usize> = order
            .iter()
            .enumerate()
            .filter(|(rank, &i)| {
                let (p, _, worth) = promising(i);
                worth && ((*rank < opts.max_refits && p < opts.screen_level) || p < level)
            })
            .map(|(_, &i)| i)
            .collect();
        // The linearised estimate can scale a signature onto part of any structured misfit,
        // so it triggers at most one more refit per step, and only when far beyond the level
        // (`LINEAR_MARGIN`): the chord estimate misses effects whose right magnitude lies
        // between the probes or that need large moves of two shape parameters at once.
        let mut by_lin: Vec<usize> = order.clone();
        by_lin.sort_by(|&a, &b| screens[b].2.linear.total_cmp(&screens[a].2.linear));
        if let Some(&i) = by_lin.iter().find(|&&i| !to_refit.contains(&i)) {
            let (_, p_lin, worth) = promising(i);
            if worth && p_lin * LINEAR_MARGIN < opts.screen_level {
                to_refit.push(i);
            }
        }

        // Refits: the chosen ones, then the physical partners (separate::PAIRS) of every
        // significant refit that show some screening signal, so that an ambiguity can be
        // seen even when one of the pair screens weakly.
        let sel = Selector {
            ctx: &ctx,
            layout: &layout,
            opts,
            progress,
            set0: &set0,
            is_lift,
        };
        let sm = StepModel {
            step,
            against: &against,
            current: &current,
            effects: current_effects,
            level,
        };
        let refit_one = |i: usize| {
            let (e, syms, sc) = &screens[i];
            sel.refit(&sm, *e, syms, sc)
        };
        let mut rows: Vec<Candidate> = screens
            .iter()
            .map(|(e, syms, sc)| Candidate::unrefitted(*e, step, &against, syms, sc))
            .collect();
        let mut refits: Vec<Refit> = Vec::new();
        let mut queue: std::collections::VecDeque<usize> = to_refit.iter().copied().collect();
        let mut done: Vec<usize> = Vec::new();
        while let Some(i) = queue.pop_front() {
            if done.contains(&i) {
                continue;
            }
            done.push(i);
            let (row, rf) = refit_one(i);
            rows[i] = row;
            if let Some(rf) = rf {
                for pair in separate::PAIRS {
                    let partner = if pair.a == rf.effect {
                        pair.b
                    } else if pair.b == rf.effect {
                        pair.a
                    } else {
                        continue;
                    };
                    let Some(j) = screens.iter().position(|x| x.0 == partner) else {
                        continue;
                    };
                    let (_, p_lin, worth) = promising(j);
                    if !done.contains(&j)
                        && !queue.contains(&j)
                        && worth
                        && p_lin < opts.screen_level
                    {
                        queue.push_back(j);
                    }
                }
                refits.push(rf);
            }
        }

        refits.sort_by(|a, b| a.delta_aic.total_cmp(&b.delta_aic));
        let Pick {
            best: best_i,
            ties,
            corr_with_best,
        } = sel.pick(&sm, &mut refits, &mut current_ho);
        sel.annotate(&mut rows, &refits, best_i, &corr_with_best);
        let decision;
        let Some(bi) = best_i else {
            decision = if selected.is_empty() {
                "no effect is significant and validated: no discrepancy found".to_string()
            } else {
                "nothing more is significant and validated: selection ends".to_string()
            };
            record_step(&mut steps, &mut last_rows, make_step(rows, decision));
            break;
        };
        if !ties.is_empty() {
            let amb = ambiguity(&refits, bi, &ties, step);
            for r in rows.iter_mut() {
                if amb.effects.contains(&r.effect) {
                    r.note = "ambiguous".into();
                }
            }
            decision = format!(
                "ambiguous: {} explain the misfit equally well (signature correlation {}); selection ends. Separate them by: {}",
                amb.effects.join(" / "),
                amb.signature_correlation[1..]
                    .iter()
                    .map(|c| format!("{c:.2}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                amb.separating_experiment.join("; ")
            );
            ambiguities.push(amb);
            record_step(&mut steps, &mut last_rows, make_step(rows, decision));
            break;
        }
        let win = refits.swap_remove(bi);
        decision = format!(
            "add {} (dAIC {:.1}, held-out gain {})",
            win.effect,
            win.delta_aic,
            win.gain
                .map(|g| format!("{:+.1} %", 100.0 * g))
                .unwrap_or_else(|| "n/a".into())
        );
        for r in rows.iter_mut() {
            if r.effect == win.effect.name() {
                r.selected = true;
                r.note = "selected".into();
                selected_rows.insert(r.effect.clone(), r.clone());
            }
        }
        record_step(&mut steps, &mut last_rows, make_step(rows, decision));
        selected.push(win.effect);
        levels.push(level);
        current_effects.insert(win.effect);
        // polish the new model with the full LM tolerances, so that the next step's
        // candidates are not credited with what is left of this step's convergence
        current = match ctx.local_fit_with(&layout, current_effects, &win.fitted.set, &ctx.lm) {
            Ok(f) if f.cost < win.fitted.cost => f,
            _ => win.fitted,
        };
        current_ho = win.heldout;
    }

    // 4. Backward elimination.
    let mut sm = backward::SelectedModel {
        selected: selected.iter().copied().zip(levels).collect(),
        effects: current_effects,
        fitted: current,
        heldout: current_ho,
    };
    let backward_tests = backward::eliminate(&ctx, &layout, opts, progress, &mut sm);
    let dropped: Vec<String> = selected
        .iter()
        .filter(|e| !sm.effects.has(**e))
        .map(|e| e.name().to_string())
        .collect();
    selected.retain(|e| sm.effects.has(*e));
    let (current_effects, current) = (sm.effects, sm.fitted);
    let mut current_ho = sm.heldout;
    if !dropped.is_empty() && current_ho.is_none() && !current_effects.is_empty() {
        current_ho = ctx.held_out(current_effects, &current.set);
    }
    for d in &dropped {
        if let Some(r) = selected_rows.get_mut(d) {
            r.selected = false;
            r.note = "selected, then dropped by backward elimination".into();
        }
    }

    // 5. Final model, reports, gain.
    progress("final fit and residual analysis");
    let final_fit = ctx
        .full_fit(&layout, current_effects, &current.set)
        .map_err(fit_err("final fit"))?;
    let final_set = set_from_fit(&current.set, &final_fit);
    progress("detectability limits of the effects not selected");
    let undetected: Vec<Effect> = candidates_all
        .iter()
        .copied()
        .filter(|e| !current_effects.has(*e))
        .collect();
    let detectability = detectability(
        &ctx,
        &layout,
        (current_effects, &final_set),
        &undetected,
        steps.last().map_or(opts.alpha, |s| s.level),
        opts.min_gain,
        &is_fixed,
        rcond,
    );
    let base_report = model_report(&ctx, &layout, EffectSet::NONE, &base_ctx_fit, &baseline.set);
    let final_report = model_report(&ctx, &layout, current_effects, &final_fit, &final_set);
    let final_ho = if current_effects.is_empty() {
        base_ho.clone()
    } else {
        current_ho.clone()
    };
    let gain = gain_report(
        &ctx,
        &base_report,
        &final_report,
        (&baseline.set, EffectSet::NONE, base_ho.as_ref()),
        (&final_set, current_effects, final_ho.as_ref()),
    );
    let parameter_shift: Vec<ParamShift> = base_ctx_fit
        .free
        .iter()
        .map(|k| {
            let b = base_ctx_fit.parameters[k];
            let f = final_fit.parameters.get(k).copied().unwrap_or(b);
            let sb = base_ctx_fit.stderr.get(k).copied().flatten();
            let sf = final_fit.stderr.get(k).copied().flatten();
            let z = sb.filter(|s| *s > 0.0).map(|s| (f - b) / s);
            // a baseline estimate on its bound has no standard error: biased when it moved
            // by more than 5 %
            let at_bound = base_ctx_fit.detail(k).is_some_and(|d| d.at_bound.is_some());
            let moved = (f - b).abs() > 0.05 * b.abs().max(f.abs());
            ParamShift {
                symbol: k.clone(),
                baseline: b,
                final_value: f,
                baseline_stderr: sb,
                final_stderr: sf,
                z,
                baseline_at_bound: at_bound,
                biased: z.is_some_and(|z| z.abs() > 2.0) || (at_bound && moved),
            }
        })
        .collect();

    let mut candidates = last_rows;
    for (k, v) in selected_rows {
        candidates.insert(k, v);
    }
    let names: Vec<String> = selected.iter().map(|e| e.name().to_string()).collect();
    let ambiguous: Vec<Vec<String>> = ambiguities.iter().map(|a| a.effects.clone()).collect();
    let base_wrms = (baseline.cost / layout.n.max(1) as f64).sqrt();
    let verdict = if names.is_empty() && ambiguous.is_empty() {
        let v = if base_wrms > 2.0 {
            format!("no discrepancy found: no catalogue effect improves the baseline significantly (it still misses by {base_wrms:.1} x the noise, which none of the screened effects explains)")
        } else {
            "no discrepancy found: the baseline explains the data to the noise".to_string()
        };
        // A null verdict says what came close: significant in the training runs but not
        // validated on held-out runs (the evidence a richer experiment would settle).
        let near: Vec<String> = candidates
            .values()
            .filter(|r| r.significant && !r.selected)
            .map(|r| format!("{} ({})", r.effect, r.note))
            .collect();
        if near.is_empty() {
            v
        } else {
            format!("{v}; short of the rules: {}", near.join("; "))
        }
    } else {
        let mut v = if names.is_empty() {
            String::new()
        } else {
            format!("found {}", names.join(", then "))
        };
        if !dropped.is_empty() {
            if !v.is_empty() {
                v.push_str("; ");
            }
            v.push_str(&format!(
                "dropped {} (no longer earns its place given the others: backward elimination)",
                dropped.join(", ")
            ));
        }
        for a in &ambiguous {
            if !v.is_empty() {
                v.push_str("; ");
            }
            v.push_str(&format!("ambiguous between {}", a.join(" and ")));
        }
        v
    };
    let detection_bound = if names.is_empty() && ambiguous.is_empty() {
        detect::bound_clause(&detectability)
    } else {
        None
    };
    let mut decimation = BTreeMap::new();
    for (r, k) in ds.runs.iter().zip(&ctx.decimation) {
        decimation.insert(r.id.clone(), *k);
    }
    Ok(Diagnosis {
        dataset: ds.meta.name.clone(),
        kind: kind.to_string(),
        verdict,
        selected: names,
        ambiguous,
        ambiguities,
        candidates,
        not_screened,
        steps,
        backward: backward_tests,
        dropped,
        detection_bound,
        detectability,
        baseline: base_report,
        final_model: final_report,
        gain,
        parameter_shift,
        known_effects: known.iter().map(|e| e.name().to_string()).collect(),
        fixed: fixed.clone(),
        settings: report::Settings {
            alpha: opts.alpha,
            ambiguity_delta_aic: opts.ambiguity_delta_aic,
            ambiguity_correlation: opts.ambiguity_correlation,
            heldout_tolerance: opts.heldout_tolerance,
            min_gain: opts.min_gain,
            max_refits: opts.max_refits,
            max_steps: opts.max_steps,
            decimation,
            integrator_rtol: ctx.base.sim.rtol,
            baseline_starts: opts.baseline_starts,
        },
        warnings,
        elapsed_s: t0.elapsed().as_secs_f64(),
    })
}

/// What one forward-selection step refits against.
struct StepModel<'s> {
    step: usize,
    against: &'s [String],
    current: &'s Fitted,
    effects: EffectSet,
    level: f64,
}

/// The fixed context of the forward selection.
struct Selector<'s, 'a> {
    ctx: &'s Context<'a>,
    layout: &'s Layout,
    opts: &'s DiagnoseOptions,
    progress: ProgressFn<'s>,
    /// The baseline's start values (the fresh start of a refit).
    set0: &'s ParamSet,
    is_lift: bool,
}

impl Selector<'_, '_> {
    /// Refits the model extended by `e` from its best screening probes (and, when those stay
    /// above the noise with evidence, from the baseline's start values; static stands add a
    /// Latin-hypercube multi-start) and scores it: LRT, dAIC, dBIC, significance.
    fn refit(
        &self,
        m: &StepModel,
        e: Effect,
        syms: &[&'static str],
        sc: &Screening,
    ) -> (Candidate, Option<Refit>) {
        let mut out_refit = None;
        let mut row = Candidate::unrefitted(e, m.step, m.against, syms, sc);
        (self.progress)(&format!("step {}: refit {e}", m.step));
        let mut starts: Vec<&(Vec<f64>, Vec<f64>)> = Vec::new();
        for v in &sc.ranked {
            if starts.len() >= self.opts.refit_starts.max(1) {
                break;
            }
            if !starts.iter().any(|s| s.0[0] == v.0[0]) {
                starts.push(v);
            }
        }
        // plus a fresh start: the best probe with the current model's parameters at
        // their start values (a baseline that compensated the missing effect may sit
        // in another basin than the extended model's optimum)
        let fresh: Option<(Vec<f64>, Vec<f64>)> = sc.ranked.first().map(|(ev, _)| {
            let th: Vec<f64> = m
                .current
                .set
                .free_specs()
                .map(|sp| self.set0.get(&sp.key()).map_or(sp.value, |s0| s0.value))
                .collect();
            (ev.clone(), th)
        });
        let eff = m.effects.with(e);
        let mut best: Option<Fitted> = None;
        let mut err = None;
        let n_from_current = starts.len();
        for (si, (ev, th)) in starts.into_iter().chain(fresh.as_ref()).enumerate() {
            // the fresh start only when the refits from the current estimate leave
            // the fit above the noise (it cannot do better than that)
            if si == n_from_current {
                let Some(b) = &best else { break };
                let at_noise = b.cost <= FRESH_START_ABOVE.powi(2) * self.layout.n as f64;
                let lr = n_eff(self.layout, &b.r) * (m.current.cost / b.cost).ln();
                let kk = b.set.n_free() - m.current.set.n_free();
                let evidence = chibar_p(lr.max(0.0), kk, null_on_bound(e)) < m.level;
                if at_noise || !evidence {
                    break;
                }
            }
            let base_set = m.current.set.with_free_values(th);
            let Some(set) = extend_set(&base_set, syms, ev) else {
                continue;
            };
            let set = with_nuisance(self.ctx, e, set);
            match self.ctx.local_fit(self.layout, eff, &set) {
                Ok(f) => {
                    if best.as_ref().is_none_or(|b| f.cost < b.cost) {
                        best = Some(f);
                    }
                }
                Err(x) => err = Some(x.to_string()),
            }
        }
        // static stands are cheap: a Latin-hypercube multi-start over the whole box
        // guards against the local minima of lap and pressure-gain fits
        if self.opts.refit_lhs_starts > 0 && !self.is_lift && self.layout.n <= LHS_MAX_RESIDUALS {
            if let Some(b) = &best {
                let mut fo = self.ctx.fit.clone();
                fo.profile.enabled = false;
                fo.lm = self.ctx.lm_quick.clone();
                fo.multistart = Some(MultiStartOptions {
                    n_starts: self.opts.refit_lhs_starts,
                    seed: self.opts.seed,
                    ..MultiStartOptions::default()
                });
                let c = Context {
                    fit: fo,
                    ..ctx_clone(self.ctx)
                };
                if let Ok(fr) = c.full_fit(self.layout, eff, &b.set) {
                    let set = set_from_fit(&b.set, &fr);
                    if let Ok(f) = self.ctx.local_fit(self.layout, eff, &set) {
                        if f.cost < b.cost {
                            best = Some(f);
                        }
                    }
                }
            }
        }
        match best {
            None => {
                row.note = format!(
                    "refit failed: {}",
                    err.unwrap_or_else(|| "no valid start".into())
                );
            }
            Some(f) => {
                let k = f.set.n_free() - m.current.set.n_free();
                let ne = n_eff(self.layout, &f.r);
                let lr_of = |s_m: f64| (ne * (s_m / f.cost).ln()).max(0.0);
                let mut lr = lr_of(m.current.cost);
                let mut reference = None;
                if chibar_p(lr, k, null_on_bound(e)) < m.level {
                    reference = self.null_projection(m, &f);
                    if let Some(g) = &reference {
                        lr = lr_of(g.cost);
                    }
                }
                let p = chibar_p(lr, k, null_on_bound(e));
                let daic = -lr + 2.0 * k as f64;
                let dbic = -lr + k as f64 * ne.ln();
                row.refitted = true;
                row.lr = Some(lr);
                row.lrt_p = Some(p);
                row.delta_aic = Some(daic);
                row.delta_bic = Some(dbic);
                row.n_eff = Some(ne);
                row.parameters = f.set.free_specs().map(|s| (s.key(), s.value)).collect();
                let at_null = primary_at_null(e, &f.set);
                row.significant = p < m.level && daic < 0.0 && dbic < 0.0 && !at_null;
                row.note = if at_null {
                    "the refit ends with the effect at its null bound: no evidence (the cost fell by re-optimising the other parameters)".into()
                } else if row.significant {
                    "significant".into()
                } else if p >= m.level {
                    format!("LRT p {p:.1e} above the level {:.1e}", m.level)
                } else {
                    "penalised by BIC".into()
                };
                if let Some(g) = &reference {
                    row.note += &format!(
                        " (against the current model refitted from this estimate with the effect off: weighted RMS {:.3} -> {:.3})",
                        (m.current.cost / self.layout.n.max(1) as f64).sqrt(),
                        (g.cost / self.layout.n.max(1) as f64).sqrt()
                    );
                }
                if row.significant {
                    out_refit = Some(Refit {
                        effect: e,
                        k,
                        fitted: f,
                        reference,
                        heldout_lr: None,
                        delta_aic: daic,
                        heldout: None,
                        gain: None,
                    });
                }
            }
        }
        (row, out_refit)
    }
    /// The current model refitted (one local fit) from the extended refit `f`'s estimate with
    /// the effect switched off, when that lowers the current cost. A likelihood ratio compares
    /// maxima: a refit's fresh and Latin-hypercube starts search further than the current
    /// model's own fit did, and a basin they find for the current model's parameters (the
    /// laps of a 4-way pressure gain) must not be credited to the effect, which can sit at its
    /// null while the cost falls (experiments/DIAGNOSIS.md 6.3).
    fn null_projection(&self, m: &StepModel, f: &Fitted) -> Option<Fitted> {
        let th: Vec<f64> = m
            .current
            .set
            .free_specs()
            .map(|sp| f.set.get(&sp.key()).map_or(sp.value, |s| s.value))
            .collect();
        let set = m.current.set.with_free_values(&th);
        let g = self.ctx.local_fit(self.layout, m.effects, &set).ok()?;
        // another basin, not the same optimum to the solver's tolerance: the null deviance
        // must fall by more than `NULL_BASIN_DEVIANCE`
        let dev = n_eff(self.layout, &m.current.r) * (m.current.cost / g.cost).ln();
        (dev > NULL_BASIN_DEVIANCE).then_some(g)
    }

    /// Leave-one-run-out check of a refit against the current model (computed once per step),
    /// or against its own null reference ([`Selector::null_projection`]) when it has one.
    fn validate(&self, m: &StepModel, rf: &mut Refit, current_ho: &mut Option<HeldOut>) {
        if self.ctx.ds.runs.len() < 2 {
            return;
        }
        let own_ho;
        let reference_ho = match &rf.reference {
            Some(g) => {
                own_ho = self.ctx.held_out(m.effects, &g.set);
                &own_ho
            }
            None => {
                if current_ho.is_none() {
                    *current_ho = self.ctx.held_out(m.effects, &m.current.set);
                }
                &*current_ho
            }
        };
        (self.progress)(&format!("step {}: held-out check of {}", m.step, rf.effect));
        rf.heldout = self.ctx.held_out(m.effects.with(rf.effect), &rf.fitted.set);
        rf.gain = match (&rf.heldout, reference_ho) {
            (Some(h), Some(c)) if c.ssr > 0.0 => Some(1.0 - (h.ssr / c.ssr).sqrt()),
            _ => None,
        };
        rf.heldout_lr = match (&rf.heldout, reference_ho) {
            (Some(h), Some(c)) if h.ssr > 0.0 => Some(h.n_eff * (c.ssr / h.ssr).ln()),
            _ => None,
        };
    }

    /// Validated: the held-out deviance improves by more than the AIC penalty 2k, and the
    /// held-out weighted RMS by at least `min_gain` (always, with a single run).
    fn valid(&self, rf: &Refit) -> bool {
        self.ctx.ds.runs.len() < 2
            || (rf.heldout_lr.is_some_and(|l| l > 2.0 * rf.k as f64)
                && rf.gain.is_some_and(|g| g >= self.opts.min_gain))
    }

    /// The winner among significant refits sorted by dAIC, validated lazily: in dAIC order
    /// until one validates, then only those whose residual change is collinear with the
    /// winner's (the only ones that can be ambiguous with it); ties are those as good by dAIC
    /// or held-out RMS.
    fn pick(&self, m: &StepModel, refits: &mut [Refit], current_ho: &mut Option<HeldOut>) -> Pick {
        let mut pick = Pick {
            best: None,
            ties: Vec::new(),
            corr_with_best: BTreeMap::new(),
        };
        for (i, rf) in refits.iter_mut().enumerate() {
            self.validate(m, rf, current_ho);
            if self.valid(rf) {
                pick.best = Some(i);
                break;
            }
        }
        let Some(bi) = pick.best else { return pick };
        let delta_r = |rf: &Refit| -> Vec<f64> {
            let r0 = rf.reference.as_ref().map_or(&m.current.r, |g| &g.r);
            rf.fitted.r.iter().zip(r0).map(|(a, b)| a - b).collect()
        };
        let ho_rms = |rf: &Refit| {
            rf.heldout
                .as_ref()
                .map(|h| (h.ssr / h.n.max(1) as f64).sqrt())
        };
        let best_dr = delta_r(&refits[bi]);
        for oi in bi + 1..refits.len() {
            let corr = cosine(&best_dr, &delta_r(&refits[oi]));
            pick.corr_with_best.insert(oi, corr);
            if corr <= self.opts.ambiguity_correlation {
                continue;
            }
            self.validate(m, &mut refits[oi], current_ho);
            if !self.valid(&refits[oi]) {
                continue;
            }
            let close_aic =
                refits[oi].delta_aic - refits[bi].delta_aic < self.opts.ambiguity_delta_aic;
            let close_ho = match (ho_rms(&refits[bi]), ho_rms(&refits[oi])) {
                (Some(a), Some(b)) => (b - a).abs() <= self.opts.heldout_tolerance * a,
                _ => false,
            };
            if close_aic || close_ho {
                pick.ties.push((oi, corr));
            }
        }
        pick
    }

    /// The notes of refitted candidates that were not selected: why not.
    fn annotate(
        &self,
        rows: &mut [Candidate],
        refits: &[Refit],
        best_i: Option<usize>,
        corr_with_best: &BTreeMap<usize, f64>,
    ) {
        let nr = self.ctx.ds.runs.len();
        for (i, rf) in refits.iter().enumerate() {
            let row = rows
                .iter_mut()
                .find(|r| r.effect == rf.effect.name())
                .expect("row");
            row.heldout_gain = rf.gain;
            if Some(i) == best_i {
                continue;
            }
            if let Some(c) = corr_with_best.get(&i) {
                if rf.heldout.is_none() && nr >= 2 {
                    row.note = format!(
                        "significant, but explains less than the winner and differently (signature correlation {c:.2}); not validated"
                    );
                    continue;
                }
            }
            if nr >= 2 && !self.valid(rf) {
                row.note = match rf.heldout_lr {
                    Some(l) if l > 2.0 * rf.k as f64 => format!(
                        "significant, but the held-out gain {:.2} % is below the minimum {:.0} %",
                        100.0 * rf.gain.unwrap_or(0.0),
                        100.0 * self.opts.min_gain
                    ),
                    Some(l) if l > 0.0 => format!(
                        "significant in training, but the held-out gain is within the noise (held-out LR {l:.1} <= 2k)"
                    ),
                    Some(_) => "significant in training, but predicts held-out runs worse".into(),
                    None => "significant in training; held-out fit failed".into(),
                };
            }
        }
    }
}

/// The outcome of [`Selector::pick`]: indices into the sorted refits.
struct Pick {
    best: Option<usize>,
    /// Refits as good as the winner, with their signature correlation.
    ties: Vec<(usize, f64)>,
    /// Signature correlation with the winner of every refit after it.
    corr_with_best: BTreeMap<usize, f64>,
}

/// The winner `bi` and its ties as one ambiguity, each with the experiment that separates it
/// from the winner.
fn ambiguity(refits: &[Refit], bi: usize, ties: &[(usize, f64)], step: usize) -> Ambiguity {
    let best_e = refits[bi].effect;
    let mut a = Ambiguity {
        effects: vec![best_e.name().to_string()],
        step,
        delta_aic: vec![refits[bi].delta_aic],
        heldout_gain: vec![refits[bi].gain],
        signature_correlation: vec![1.0],
        separating_experiment: Vec::new(),
    };
    for &(oi, c) in ties {
        let o = &refits[oi];
        a.effects.push(o.effect.name().to_string());
        a.delta_aic.push(o.delta_aic);
        a.heldout_gain.push(o.gain);
        a.signature_correlation.push(c);
        a.separating_experiment
            .push(separate::separating_experiment(best_e, o.effect));
    }
    a
}

/// Appends a finished step; its candidate rows become the latest row of each effect.
fn record_step(steps: &mut Vec<Step>, last_rows: &mut BTreeMap<String, Candidate>, step: Step) {
    for r in &step.candidates {
        last_rows.insert(r.effect.clone(), r.clone());
    }
    steps.push(step);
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
        if model.servovalve == ServovalveModel::TwoStage
            && matches!(e, Effect::FlowForce | Effect::SpoolFlowForce)
        {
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

/// The extended parameter set with the nuisance parameters the effect needs: the initial
/// chamber pressures for `air_entrainment` (see [`context`]); they count among the effect's
/// parameters in the test.
fn with_nuisance(ctx: &Context, e: Effect, set: ParamSet) -> ParamSet {
    if e != Effect::AirEntrainment {
        return set;
    }
    let mut specs = set.specs().to_vec();
    for sp in ctx.initial_pressure_specs() {
        if !specs.iter().any(|s| s.key() == sp.key()) {
            specs.push(sp);
        }
    }
    ParamSet::new(specs).unwrap_or(set)
}

/// [`detect::limits`] at the final model: its residuals, cost and effective sample size.
#[allow(clippy::too_many_arguments)]
fn detectability(
    ctx: &Context,
    layout: &Layout,
    (effects, set): (EffectSet, &ParamSet),
    undetected: &[Effect],
    level: f64,
    min_gain: f64,
    is_fixed: &dyn Fn(&str) -> bool,
    rcond: f64,
) -> Vec<detect::Detectability> {
    let Ok(r) = ctx.residuals(layout, effects, set, &set.free_values()) else {
        return Vec::new();
    };
    let footing = detect::Footing {
        cost: r.iter().map(|x| x * x).sum(),
        n_eff: n_eff(layout, &r),
        level,
        min_gain,
        runs: ctx.ds.runs.len(),
    };
    detect::limits(
        ctx, layout, effects, set, &r, &footing, undetected, is_fixed, rcond,
    )
}

fn ctx_clone<'a>(c: &Context<'a>) -> Context<'a> {
    Context {
        ds: c.ds,
        fit_runs: c.fit_runs.clone(),
        decimation: c.decimation.clone(),
        base: c.base.clone(),
        weights: c.weights.clone(),
        run_ok: c.run_ok.clone(),
        rest_rows: c.rest_rows.clone(),
        lm: c.lm.clone(),
        lm_quick: c.lm_quick.clone(),
        fit: c.fit.clone(),
        fd_rel: c.fd_rel,
    }
}

fn gain_report(
    ctx: &Context,
    base: &ModelReport,
    fin: &ModelReport,
    b: (&ParamSet, EffectSet, Option<&HeldOut>),
    f: (&ParamSet, EffectSet, Option<&HeldOut>),
) -> Gain {
    let ho_rms =
        |m: (&ParamSet, EffectSet, Option<&HeldOut>)| -> BTreeMap<usize, BTreeMap<String, f64>> {
            let mut out = BTreeMap::new();
            if let Some(h) = m.2 {
                for hr in &h.runs {
                    if let Some(r) = analysis::run_rms(ctx, m.1, m.0, &hr.theta, hr.run) {
                        out.insert(hr.run, r);
                    }
                }
            }
            out
        };
    let hb = ho_rms(b);
    let hf = ho_rms(f);
    let mut runs = BTreeMap::new();
    for (ri, run) in ctx.ds.runs.iter().enumerate() {
        let (Some(rb), Some(rf)) = (base.runs.get(&run.id), fin.runs.get(&run.id)) else {
            continue;
        };
        let mut chans = BTreeMap::new();
        for (ch, v) in &rb.rms {
            chans.insert(
                ch.clone(),
                report::ChannelGain {
                    train_rms_baseline: *v,
                    train_rms_final: rf.rms.get(ch).copied().unwrap_or(f64::NAN),
                    heldout_rms_baseline: hb.get(&ri).and_then(|m| m.get(ch)).copied(),
                    heldout_rms_final: hf.get(&ri).and_then(|m| m.get(ch)).copied(),
                },
            );
        }
        runs.insert(run.id.clone(), chans);
    }
    let dk = fin.free.len() as f64 - base.free.len() as f64;
    let lr = if fin.cost > 0.0 {
        (fin.n_eff * (base.cost / fin.cost).ln()).max(0.0)
    } else {
        0.0
    };
    let tw = |m: &ModelReport| (m.cost / m.n.max(1) as f64).sqrt();
    let hw = |h: Option<&HeldOut>| h.map(|h| (h.ssr / h.n.max(1) as f64).sqrt());
    let (tb, tf) = (tw(base), tw(fin));
    let (hwb, hwf) = (hw(b.2), hw(f.2));
    Gain {
        runs,
        train_weighted_rms_baseline: tb,
        train_weighted_rms_final: tf,
        heldout_weighted_rms_baseline: hwb,
        heldout_weighted_rms_final: hwf,
        train_improvement: if tb > 0.0 { 1.0 - tf / tb } else { 0.0 },
        heldout_improvement: match (hwb, hwf) {
            (Some(a), Some(b)) if a > 0.0 => Some(1.0 - b / a),
            _ => None,
        },
        lr,
        delta_aic: -lr + 2.0 * dk,
        delta_bic: -lr + dk * fin.n_eff.max(1.0).ln(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stand::{draw_3way, static_dataset, FlowDesign, Sensors, KNOWN_3WAY};
    use ehva_estimate::rng::Rng;
    use ehva_estimate::ParamSpec;
    use ehva_model::runmodel::device_params;
    use ehva_sim::Params;

    fn flow(seed: u64, effects: &str, set: impl Fn(&mut Params)) -> Dataset {
        let mut rng = Rng::seed(seed);
        let mut truth = draw_3way(&mut rng);
        set(&mut truth);
        let design = FlowDesign {
            pressures: vec![2e6, 6e6],
            points: 120,
            ..FlowDesign::default()
        };
        static_dataset(
            "unit",
            DeviceKind::ServovalveThreeWay,
            &truth,
            EffectSet::parse_list(effects).unwrap(),
            KNOWN_3WAY,
            &design.runs(),
            &Sensors::default(),
            seed,
        )
        .unwrap()
    }

    fn run_diagnosis(ds: &Dataset, fixed: &BTreeMap<String, f64>) -> Diagnosis {
        let mut p = device_params(ds, &Params::default()).unwrap();
        for (k, v) in fixed {
            p.set(k, *v).unwrap();
        }
        let model = Model::new(p, EffectSet::NONE);
        diagnose(ds, &model, fixed, &DiagnoseOptions::default(), &|_| {}).unwrap()
    }

    #[test]
    fn null_dataset_gives_no_discrepancy_and_a_full_candidate_table() {
        let d = run_diagnosis(&flow(1, "", |_| {}), &BTreeMap::new());
        assert!(d.selected.is_empty() && d.ambiguous.is_empty());
        assert!(
            d.verdict.starts_with("no discrepancy found"),
            "{}",
            d.verdict
        );
        // every static effect is screened or says why not
        for e in Effect::ALL.into_iter().filter(|e| e.domain().static_()) {
            assert!(
                d.candidates.contains_key(e.name()) || d.not_screened.contains_key(e.name()),
                "{e}"
            );
        }
        assert!(d.not_screened["sensor_lag"].contains("t_s"));
        assert!(d.not_screened["seat_compliance"].contains("dynamic"));
        assert_eq!(d.steps.len(), 1);
        assert_eq!(d.final_model.parameters, d.baseline.parameters);
        assert!(d.gain.train_weighted_rms_final < 1.2);
        // "no discrepancy found" carries a bound for every screened effect
        assert!(d.backward.is_empty() && d.dropped.is_empty());
        let bound = d.detection_bound.as_deref().unwrap_or_default();
        assert!(bound.contains("hysteresis at h >="), "{bound}");
        assert!(d.summary().contains("bound: with 80 % power"));
        for (name, c) in &d.candidates {
            if c.screening.n_sensitive == 0 {
                continue;
            }
            let lim = d.detectability.iter().find(|x| &x.effect == name);
            assert!(lim.is_some(), "{name} has no detectability limit");
        }
        // the hysteresis hidden at 4e-4 A in the next test is well above this design's limit
        let h = d
            .detectability
            .iter()
            .find(|x| x.effect == "hysteresis")
            .unwrap();
        assert!(h.limit.is_some_and(|v| v < 2e-4), "{h:?}");
    }

    #[test]
    fn hidden_hysteresis_is_selected_and_the_baseline_bias_reported() {
        let d = run_diagnosis(&flow(2, "hysteresis", |p| p.h = 4e-4), &BTreeMap::new());
        assert_eq!(d.selected, vec!["hysteresis"]);
        let h = d.final_model.parameters["h"];
        assert!((h / 4e-4 - 1.0).abs() < 0.1, "h {h}");
        let c = &d.candidates["hysteresis"];
        assert!(c.selected && c.significant);
        assert!(c.lrt_p.unwrap() < 1e-10 && c.delta_bic.unwrap() < 0.0);
        assert!(c.heldout_gain.unwrap() > 0.3);
        // the second step found nothing more: the last step's rows are against the final model
        assert_eq!(d.steps.len(), 2);
        assert_eq!(d.steps[1].model, vec!["hysteresis"]);
        assert!(d.gain.heldout_improvement.unwrap() > 0.3);
        assert_eq!(d.parameter_shift.len(), 4);
        let md = d.markdown();
        assert!(md.contains("## Step 1") && md.contains("hysteresis"));
        let s = d.summary();
        assert!(s.contains("verdict: found hysteresis"), "{s}");
    }

    /// Backward elimination drops an effect that forward selection would carry only by
    /// order: hysteresis hidden alone, the model handed to it holds hysteresis and a
    /// redundant supply-line loss (fitted, at whatever the data let it take).
    #[test]
    fn backward_elimination_drops_a_redundant_effect_and_keeps_the_real_one() {
        let ds = flow(5, "hysteresis", |p| p.h = 4e-4);
        let p = device_params(&ds, &Params::default()).unwrap();
        let (dfo, model) = DataFitOptions::for_dataset(&ds, &Model::new(p, EffectSet::NONE));
        let ctx = Context::new(
            &ds,
            model.clone(),
            dfo.fit.lm.clone(),
            dfo.fit.clone(),
            1e-6,
            2500,
        )
        .unwrap();
        let all: Vec<usize> = (0..ds.runs.len()).collect();
        let layout = ctx.layout(&all).unwrap();
        let free0 = free_symbols(&ds, None, EffectSet::NONE, &BTreeSet::new()).unwrap();
        let set0 = param_set(&model, &ds, &free0, &[], &all, &BTreeMap::new()).unwrap();
        let set = extend_set(&set0, &["h", "R_q"], &[3e-4, 1e10]).unwrap();
        let effects = EffectSet::parse_list("hysteresis,supply_line_loss").unwrap();
        let fitted = ctx.local_fit_with(&layout, effects, &set, &ctx.lm).unwrap();
        let mut m = backward::SelectedModel {
            selected: vec![(Effect::Hysteresis, 0.002), (Effect::SupplyLineLoss, 0.002)],
            effects,
            heldout: ctx.held_out(effects, &fitted.set),
            fitted,
        };
        let tests =
            backward::eliminate(&ctx, &layout, &DiagnoseOptions::default(), &|_| {}, &mut m);
        let sel: Vec<Effect> = m.selected.iter().map(|x| x.0).collect();
        assert_eq!(sel, vec![Effect::Hysteresis], "{tests:#?}");
        let drop = tests
            .iter()
            .find(|t| t.effect == "supply_line_loss")
            .unwrap();
        assert!(!drop.kept && drop.note.starts_with("dropped"), "{drop:?}");
        assert_eq!(drop.against, vec!["hysteresis"]);
        // the real effect was tested against the others and again alone, and kept
        let keep: Vec<_> = tests.iter().filter(|t| t.effect == "hysteresis").collect();
        assert!(keep.iter().all(|t| t.kept && t.significant), "{keep:#?}");
        assert!(keep.iter().any(|t| t.against.is_empty()), "{keep:#?}");
        assert!(m.fitted.set.get("R_q").is_none());
    }

    #[test]
    fn a_fixed_effect_parameter_makes_the_effect_known_or_excluded() {
        let ds = flow(3, "hysteresis", |p| p.h = 4e-4);
        let mut fixed = BTreeMap::new();
        fixed.insert("h".to_string(), 4e-4);
        let d = run_diagnosis(&ds, &fixed);
        assert_eq!(d.known_effects, vec!["hysteresis"]);
        assert!(d.selected.is_empty(), "{}", d.verdict);
        fixed.insert("h".to_string(), 0.0);
        let d = run_diagnosis(&ds, &fixed);
        assert!(d.known_effects.is_empty());
        assert!(d.not_screened["hysteresis"].contains("null"));
    }

    #[test]
    fn primary_at_null_reads_the_bound_next_to_the_null() {
        let set = |sym: &str, v: f64, lo: f64, hi: f64| {
            ParamSet::new(vec![ParamSpec::bounded(sym, v, lo, hi).log()]).unwrap()
        };
        assert!(primary_at_null(
            Effect::ClearanceLeakage,
            &set("c_r", 1e-7, 1e-7, 2e-5)
        ));
        assert!(!primary_at_null(
            Effect::ClearanceLeakage,
            &set("c_r", 3e-6, 1e-7, 2e-5)
        ));
        assert!(primary_at_null(
            Effect::SeatCompliance,
            &set("k_st", 1e9, 1e5, 1e9)
        ));
        assert!(!primary_at_null(
            Effect::SeatCompliance,
            &set("k_st", 1e5, 1e5, 1e9)
        ));
        let fs = ParamSet::new(vec![ParamSpec::bounded("F_s", 0.0, 0.0, 200.0)]).unwrap();
        assert!(!primary_at_null(Effect::StribeckFriction, &fs));
    }
}
