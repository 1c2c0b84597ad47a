//! # ehva-diagnosis: what the model gets wrong, which effect explains it, and the gain
//!
//! [`diagnose`] takes a dataset and a base model (workbench defaults, the dataset's
//! `[device]`, the caller's fixed parameters) and:
//!
//! 1. **Fits the baseline**: the default free set of the device kind
//!    ([`ehva_estimate::datafit::free_symbols`]) minus everything fixed, bounded LM (optionally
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
//!      p-value already passes the step's level. The screening p-value is the smaller of the
//!      chord estimate's and 1000 times the linearised estimate's (which fits noise more
//!      easily). Each refit starts from the best probe (current parameters chord-corrected)
//!      and from the baseline's start values;
//!    * *decide by evidence* (the rules below), add the winner, repeat until nothing more is
//!      significant.
//! 4. **Extends and measures**: the final model's parameters with standard errors (and profile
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
//! * `p = 0.5 P(chi2_{k-1} > LR) + 0.5 P(chi2_k > LR)` (chi-bar-square: the primary null is on
//!   a bound; `P(chi2_k > LR)` for `stribeck_friction`, whose null `F_s = F_t` is interior);
//! * `dAIC = -LR + 2k`, `dBIC = -LR + k ln(n_eff)`;
//! * **significant** when `p < alpha / m` (`alpha = 0.01`, `m` = candidates screened at this
//!   step with any sensitivity: Bonferroni), `dAIC < 0` and `dBIC < 0`;
//! * **validated** when the held-out gain `1 - sqrt(H_e / H_M) > 0`, `H` the weighted SSR of
//!   leave-one-run-out predictions (each run predicted by the model refitted without it);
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
pub mod context;
pub mod report;
pub mod screen;
pub mod separate;
pub mod stand;
pub mod stats;

use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

use ehva_data::{Dataset, DeviceKind};
use ehva_estimate::datafit::{explain_flags, free_symbols, param_set, DataFitOptions, SetupError};
use ehva_estimate::runmodel::{Model, ModelError};
use ehva_estimate::{FitError, FitResult, MultiStartOptions, ParamSet};
use ehva_sim::{Effect, EffectSet, ServovalveModel};

pub use report::{Ambiguity, Candidate, Diagnosis, Gain, ModelReport, ParamShift, Step};

use context::{n_eff, Context, Fitted, HeldOut, Layout};
use screen::{extend_set, free_effect_params, null_on_bound, screen, Linearization, Screening};
use stats::{chibar_p, cosine};

/// How much stronger (in p-value) the linearised screening estimate must be than the
/// chord-corrected one to trigger a refit: projecting pure noise onto a scaled signature
/// yields `LR` of 10-15 over a probe grid where the chord estimate (real simulations at the
/// probe values) stays near 0.
const LINEAR_MARGIN: f64 = 1e3;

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
    /// Candidates refitted per step (by screening statistic); any whose screening p-value
    /// passes the level is refitted too.
    pub max_refits: usize,
    /// Uncorrected screening p-value below which a top candidate is refitted (liberal: the
    /// screen only decides what is worth a refit, never what is selected).
    pub screen_level: f64,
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
            max_refits: 3,
            screen_level: 0.05,
            refit_starts: 1,
            max_steps: 4,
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
    fitted: Fitted,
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
    let r = ctx.residuals(layout, effects, set, &theta).unwrap_or_default();
    let cost: f64 = r.iter().map(|x| x * x).sum();
    let ne = if r.is_empty() { fit.n_eff } else { n_eff(layout, &r) };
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
    let mut known = EffectSet::NONE;
    let mut not_screened = BTreeMap::new();
    for e in Effect::ALL {
        let domain_ok = if kind == DeviceKind::ValveDrive {
            e.domain().dynamic()
        } else {
            e.domain().static_()
        };
        if !domain_ok {
            not_screened.insert(
                e.name().to_string(),
                format!(
                    "{} effect; the dataset is a {kind} dataset",
                    if kind == DeviceKind::ValveDrive { "static" } else { "dynamic" }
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
                    format!("known: `{}` = {v:e} fixed, effect on from the start", pp.symbol),
                );
            }
        }
    }
    model.effects = known;
    let ctx = Context::new(ds, model.clone(), lm, fit_opts.clone(), fd_rel, opts.max_rows)?;
    let nr = ds.runs.len();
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
            not_screened.insert(e.name().to_string(), "not among the requested candidates".into());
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
        let c = Context { fit: bopts, ..ctx_clone(&ctx) };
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
                let sc = screen(&ctx, &layout, current_effects, &current, &lin, e, &syms, f_t);
                (e, syms, sc)
            })
            .collect();
        let m = screens.iter().filter(|s| s.2.n_sensitive > 0).count().max(1);
        let level = opts.alpha / m as f64;
        let mut order: Vec<usize> = (0..screens.len())
            .filter(|&i| screens[i].2.n_sensitive > 0 && screens[i].2.statistic > 0.0)
            .collect();
        order.sort_by(|&a, &b| screens[b].2.statistic.total_cmp(&screens[a].2.statistic));
        let to_refit: Vec<usize> = order
            .iter()
            .enumerate()
            .filter(|(rank, &i)| {
                // each estimate is a maximum over the probes: Bonferroni over them; the
                // linearised one can scale any signature onto the noise, so it must be far
                // stronger (`LINEAR_MARGIN`) to count
                let sc = &screens[i].2;
                let (k, b) = (sc.probe.len(), null_on_bound(screens[i].0));
                let np = sc.n_sensitive.max(1) as f64;
                let p_chord = (chibar_p(sc.chord, k, b) * np).min(1.0);
                let p_lin = (chibar_p(sc.linear, k, b) * np).min(1.0);
                let p = p_chord.min(p_lin / LINEAR_MARGIN);
                (*rank < opts.max_refits && p < opts.screen_level) || p < level
            })
            .map(|(_, &i)| i)
            .collect();

        // Refits.
        let mut rows: Vec<Candidate> = Vec::new();
        let mut refits: Vec<Refit> = Vec::new();
        for (i, (e, syms, sc)) in screens.iter().enumerate() {
            let mut row = Candidate {
                effect: e.name().to_string(),
                step,
                against: against.clone(),
                free: syms.iter().map(|s| s.to_string()).collect(),
                screening: sc.clone(),
                refitted: false,
                lr: None,
                lrt_p: None,
                delta_aic: None,
                delta_bic: None,
                n_eff: None,
                heldout_gain: None,
                parameters: BTreeMap::new(),
                significant: false,
                selected: false,
                note: if sc.n_sensitive == 0 {
                    "no effect on these runs".into()
                } else {
                    "not refitted (weak screening signal)".into()
                },
            };
            if to_refit.contains(&i) {
                progress(&format!("step {step}: refit {e}"));
                let mut starts: Vec<&(Vec<f64>, Vec<f64>)> = Vec::new();
                for v in &sc.ranked {
                    if starts.len() >= opts.refit_starts.max(1) {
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
                    let th: Vec<f64> = current
                        .set
                        .free_specs()
                        .map(|sp| set0.get(&sp.key()).map_or(sp.value, |s0| s0.value))
                        .collect();
                    (ev.clone(), th)
                });
                let eff = current_effects.with(*e);
                let mut best: Option<Fitted> = None;
                let mut err = None;
                for (ev, th) in starts.into_iter().chain(fresh.as_ref()) {
                    let base_set = current.set.with_free_values(th);
                    let Some(set) = extend_set(&base_set, syms, ev) else {
                        continue;
                    };
                    let set = with_nuisance(&ctx, *e, set);
                    match ctx.local_fit(&layout, eff, &set) {
                        Ok(f) => {
                            if best.as_ref().is_none_or(|b| f.cost < b.cost) {
                                best = Some(f);
                            }
                        }
                        Err(x) => err = Some(x.to_string()),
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
                        let k = f.set.n_free() - current.set.n_free();
                        let ne = n_eff(&layout, &f.r);
                        let lr = (ne * (current.cost / f.cost).ln()).max(0.0);
                        let p = chibar_p(lr, k, null_on_bound(*e));
                        let daic = -lr + 2.0 * k as f64;
                        let dbic = -lr + k as f64 * ne.ln();
                        row.refitted = true;
                        row.lr = Some(lr);
                        row.lrt_p = Some(p);
                        row.delta_aic = Some(daic);
                        row.delta_bic = Some(dbic);
                        row.n_eff = Some(ne);
                        row.parameters = f
                            .set
                            .free_specs()
                            .map(|s| (s.key(), s.value))
                            .collect();
                        row.significant = p < level && daic < 0.0 && dbic < 0.0;
                        row.note = if row.significant {
                            "significant".into()
                        } else if p >= level {
                            format!("LRT p {p:.1e} above the level {level:.1e}")
                        } else {
                            "penalised by BIC".into()
                        };
                        if row.significant {
                            refits.push(Refit {
                                effect: *e,
                                fitted: f,
                                delta_aic: daic,
                                heldout: None,
                                gain: None,
                            });
                        }
                    }
                }
            }
            rows.push(row);
        }

        // Held-out validation, lazily: in dAIC order until one validates (the winner), then
        // only the candidates whose residual change is collinear with the winner's (the only
        // ones that can be ambiguous with it).
        refits.sort_by(|a, b| a.delta_aic.total_cmp(&b.delta_aic));
        let validate = |rf: &mut Refit, current_ho: &mut Option<HeldOut>| {
            if nr < 2 {
                return;
            }
            if current_ho.is_none() {
                *current_ho = ctx.held_out(current_effects, &current.set);
            }
            progress(&format!("step {step}: held-out check of {}", rf.effect));
            rf.heldout = ctx.held_out(current_effects.with(rf.effect), &rf.fitted.set);
            rf.gain = match (&rf.heldout, &*current_ho) {
                (Some(h), Some(c)) if c.ssr > 0.0 => Some(1.0 - (h.ssr / c.ssr).sqrt()),
                _ => None,
            };
        };
        let valid = |rf: &Refit| nr < 2 || rf.gain.is_some_and(|g| g > 0.0);
        let mut best_i = None;
        for i in 0..refits.len() {
            validate(&mut refits[i], &mut current_ho);
            if valid(&refits[i]) {
                best_i = Some(i);
                break;
            }
        }
        let delta_r = |rf: &Refit| -> Vec<f64> {
            rf.fitted
                .r
                .iter()
                .zip(&current.r)
                .map(|(a, b)| a - b)
                .collect()
        };
        let mut ties: Vec<(usize, f64)> = Vec::new();
        let mut corr_with_best: BTreeMap<usize, f64> = BTreeMap::new();
        if let Some(bi) = best_i {
            let best_dr = delta_r(&refits[bi]);
            let ho_rms =
                |rf: &Refit| rf.heldout.as_ref().map(|h| (h.ssr / h.n.max(1) as f64).sqrt());
            for oi in bi + 1..refits.len() {
                let corr = cosine(&best_dr, &delta_r(&refits[oi]));
                corr_with_best.insert(oi, corr);
                if corr <= opts.ambiguity_correlation {
                    continue;
                }
                validate(&mut refits[oi], &mut current_ho);
                if !valid(&refits[oi]) {
                    continue;
                }
                let close_aic =
                    refits[oi].delta_aic - refits[bi].delta_aic < opts.ambiguity_delta_aic;
                let close_ho = match (ho_rms(&refits[bi]), ho_rms(&refits[oi])) {
                    (Some(a), Some(b)) => (b - a).abs() <= opts.heldout_tolerance * a,
                    _ => false,
                };
                if close_aic || close_ho {
                    ties.push((oi, corr));
                }
            }
        }
        for (i, rf) in refits.iter().enumerate() {
            let row = rows.iter_mut().find(|r| r.effect == rf.effect.name()).expect("row");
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
            if nr >= 2 && !valid(rf) {
                row.note = match rf.gain {
                    Some(_) => "significant in training, but predicts held-out runs worse".into(),
                    None => "significant in training; held-out fit failed".into(),
                };
            }
        }
        let decision;
        let Some(bi) = best_i else {
            decision = if selected.is_empty() {
                "no effect is significant and validated: no discrepancy found".to_string()
            } else {
                "nothing more is significant and validated: selection ends".to_string()
            };
            steps.push(Step {
                index: step,
                model: against,
                cost: current.cost,
                n_eff: n_eff(&layout, &current.r),
                screened: m,
                level,
                candidates: rows.clone(),
                decision,
            });
            for r in rows {
                last_rows.insert(r.effect.clone(), r);
            }
            break;
        };
        if !ties.is_empty() {
            let best_e = refits[bi].effect;
            let mut effects = vec![best_e.name().to_string()];
            let mut daic = vec![refits[bi].delta_aic];
            let mut gains = vec![refits[bi].gain];
            let mut corr = vec![1.0];
            let mut sep = Vec::new();
            for (oi, c) in &ties {
                let o = &refits[*oi];
                effects.push(o.effect.name().to_string());
                daic.push(o.delta_aic);
                gains.push(o.gain);
                corr.push(*c);
                sep.push(separate::separating_experiment(best_e, o.effect));
            }
            for r in rows.iter_mut() {
                if effects.contains(&r.effect) {
                    r.note = "ambiguous".into();
                }
            }
            decision = format!(
                "ambiguous: {} explain the misfit equally well (signature correlation {}); selection ends. Separate them by: {}",
                effects.join(" / "),
                corr[1..].iter().map(|c| format!("{c:.2}")).collect::<Vec<_>>().join(", "),
                sep.join("; ")
            );
            ambiguities.push(Ambiguity {
                effects,
                step,
                delta_aic: daic,
                heldout_gain: gains,
                signature_correlation: corr,
                separating_experiment: sep,
            });
            steps.push(Step {
                index: step,
                model: against,
                cost: current.cost,
                n_eff: n_eff(&layout, &current.r),
                screened: m,
                level,
                candidates: rows.clone(),
                decision,
            });
            for r in rows {
                last_rows.insert(r.effect.clone(), r);
            }
            break;
        }
        let win = refits.swap_remove(bi);
        decision = format!(
            "add {} (dAIC {:.1}, held-out gain {})",
            win.effect,
            win.delta_aic,
            win.gain.map(|g| format!("{:+.1} %", 100.0 * g)).unwrap_or_else(|| "n/a".into())
        );
        for r in rows.iter_mut() {
            if r.effect == win.effect.name() {
                r.selected = true;
                r.note = "selected".into();
                selected_rows.insert(r.effect.clone(), r.clone());
            }
        }
        steps.push(Step {
            index: step,
            model: against,
            cost: current.cost,
            n_eff: n_eff(&layout, &current.r),
            screened: m,
            level,
            candidates: rows.clone(),
            decision,
        });
        for r in rows {
            last_rows.insert(r.effect.clone(), r);
        }
        selected.push(win.effect);
        current_effects.insert(win.effect);
        current = win.fitted;
        current_ho = win.heldout;
    }

    // 4. Final model, reports, gain.
    progress("final fit and residual analysis");
    let final_fit = ctx
        .full_fit(&layout, current_effects, &current.set)
        .map_err(fit_err("final fit"))?;
    let final_set = set_from_fit(&current.set, &final_fit);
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
            ParamShift {
                symbol: k.clone(),
                baseline: b,
                final_value: f,
                baseline_stderr: sb,
                final_stderr: sf,
                z,
                biased: z.is_some_and(|z| z.abs() > 2.0),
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
        if base_wrms > 2.0 {
            format!("no discrepancy found: no catalogue effect improves the baseline significantly (it still misses by {base_wrms:.1} x the noise, which none of the screened effects explains)")
        } else {
            "no discrepancy found: the baseline explains the data to the noise".to_string()
        }
    } else {
        let mut v = if names.is_empty() {
            String::new()
        } else {
            format!("found {}", names.join(", then "))
        };
        for a in &ambiguous {
            if !v.is_empty() {
                v.push_str("; ");
            }
            v.push_str(&format!("ambiguous between {}", a.join(" and ")));
        }
        v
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
    let ho_rms = |m: (&ParamSet, EffectSet, Option<&HeldOut>)| -> BTreeMap<usize, BTreeMap<String, f64>> {
        let mut out = BTreeMap::new();
        if let Some(h) = m.2 {
            for (j, _, _, th) in &h.runs {
                if let Some(r) = analysis::run_rms(ctx, m.1, m.0, th, *j) {
                    out.insert(*j, r);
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
    }
}
