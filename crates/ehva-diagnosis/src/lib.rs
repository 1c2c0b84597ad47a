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
//!
//! ## Reading the code
//! [`diagnose`] runs the stages in order, one file each: `setup.rs` (the problem: solver
//! settings, known and excluded effects, candidates), `baseline.rs` (step 1), `step.rs` (one
//! forward-selection step: screen, choose the refits, refit with partners, decide), with
//! `refit.rs` (the refit starts) and `decide.rs` (the decision rules above), then
//! `final_model.rs` (backward elimination, the final fit, detectability, the gain) and
//! `verdict.rs` (the sentence and the [`Diagnosis`]).

pub mod analysis;
mod backward;
mod baseline;
pub mod context;
mod decide;
pub mod detect;
mod final_model;
mod refit;
pub mod report;
pub mod screen;
pub mod separate;
mod setup;
pub mod stand;
pub mod stats;
mod step;
#[cfg(test)]
mod tests;
mod verdict;

use std::collections::BTreeMap;
use std::time::Instant;

use ehva_data::Dataset;
use ehva_estimate::{FitError, FitOptions, FitResult, ParamSet};
use ehva_model::datafit::SetupError;
use ehva_model::runmodel::{Model, ModelError};
use ehva_sim::EffectSet;

pub use report::{
    Ambiguity, BackwardTest, Candidate, Diagnosis, Gain, ModelReport, ParamShift, Step,
};

use context::Context;
use setup::Setup;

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
    /// Static runs longer than this are decimated for fitting by the Fisher information of
    /// their rows, to at most this many rows each (`ehva_model::datafit::decimate`).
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

/// The stages of [`diagnose`], in order (the crate docs' steps 1 to 6).
fn run(
    ds: &Dataset,
    base_model: &Model,
    fixed: &BTreeMap<String, f64>,
    opts: &DiagnoseOptions,
    progress: ProgressFn,
) -> Result<Diagnosis, DiagnoseError> {
    let t0 = Instant::now();
    let setup = Setup::new(ds, base_model, fixed, opts)?;
    let baseline = baseline::fit(&setup, progress)?;
    let mut selection = step::forward_selection(&setup, &baseline, progress);
    let final_model = final_model::finish(&setup, &baseline, &mut selection, progress)?;
    Ok(verdict::diagnosis(
        setup,
        &baseline,
        selection,
        final_model,
        t0,
    ))
}

// Shared by the stages.

fn fit_err(what: &str) -> impl Fn(FitError) -> DiagnoseError + '_ {
    move |source| DiagnoseError::Fit {
        what: what.to_string(),
        source,
    }
}

/// `set` at the fitted values of `fit`.
fn set_from_fit(set: &ParamSet, fit: &FitResult) -> ParamSet {
    let theta: Vec<f64> = set.free_keys().iter().map(|k| fit.parameters[k]).collect();
    set.with_free_values(&theta)
}

/// The context `c` with other fit options (the baseline's multi-start, a refit's
/// Latin-hypercube starts).
fn with_fit_options<'a>(c: &Context<'a>, fit: FitOptions) -> Context<'a> {
    Context { fit, ..c.clone() }
}
