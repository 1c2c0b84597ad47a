//! The full identification pipeline: (multi-start) LM, uncertainty at the optimum, profiles,
//! identifiability flags, and the serialisable [`FitResult`].

use crate::error::{EvalError, FitError};
use crate::fd::{self, FdOptions, FdScheme};
use crate::lm::{self, LmOptions, LmOutcome};
use crate::multistart::{self, MultiStartOptions, MultiStartSummary, Screened, StartRuns};
use crate::params::{ParamSet, ParamSpec, Scale, Space};
use crate::plateau::{self, PlateauSummary};
use crate::problem::{Block, Objective, Problem, Residuals};
use crate::profile::{Profile, ProfileEnd, ProfileJob, ProfileOptions, Threshold};
use crate::stats::{normal_quantile, student_t_quantile};
use crate::uncertainty::{self, BlockReport, CovAnalysis};
use nalgebra::DMatrix;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Options of [`fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    pub lm: LmOptions,
    /// `None`: one local run from the parameter set's values.
    pub multistart: Option<MultiStartOptions>,
    /// Worker threads (a dedicated rayon pool); `None` = rayon's global pool.
    pub threads: Option<usize>,
    /// Widen errors and profile thresholds by the AR(1) effective sample size.
    pub ess_correction: bool,
    pub profile: ProfileOptions,
    /// `|correlation|` above which a pair is flagged.
    pub corr_threshold: f64,
    /// Relative singular value (of the column-equilibrated Jacobian) below which a direction
    /// counts as singular. Set it near the relative accuracy of the Jacobian for noisy models.
    pub rank_rcond: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            lm: LmOptions::default(),
            multistart: None,
            threads: None,
            ess_correction: true,
            profile: ProfileOptions::default(),
            corr_threshold: 0.95,
            rank_rcond: 1e-8,
        }
    }
}

/// Pipeline stage reported to a progress callback, and what its units count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// The single local run: LM iterations out of its iteration limit.
    LocalFit,
    /// The screening runs of a screened multi-start: LM iterations, each run budgeted at the
    /// screening iteration limit.
    Screening,
    /// The multi-start's full runs (the polished ones, when screened): LM iterations, each
    /// run budgeted at the iteration limit.
    MultiStart,
    /// Parameters profiled.
    Profile,
}

/// Progress: `done` of `total` units of `phase` finished (calls may come from any thread).
/// In the LM phases a run that stops before its iteration limit is counted in full as it
/// stops, so `done` reaches `total` when the phase ends and the rate gives an upper bound of
/// the time left.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    pub phase: Phase,
    pub done: usize,
    pub total: usize,
}

/// A side of a bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Lower,
    Upper,
}

/// Warnings a careful engineer wants before trusting a number.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Flag {
    /// The best local run did not converge.
    NotConverged { status: String },
    /// The estimate sits on its bound (no standard error; the others' covariance is
    /// conditional on it).
    AtBound {
        symbol: String,
        side: Side,
        value: f64,
    },
    /// A (near-)null direction of the Jacobian: these parameters cannot be told apart.
    SingularDirection {
        symbols: Vec<String>,
        singular_value_ratio: f64,
    },
    HighCorrelation {
        symbol: String,
        partner: String,
        correlation: f64,
    },
    /// The profile never rose above the threshold on either side.
    FlatProfile { symbol: String },
    /// One side of the interval is open (not explained by the estimate being at that bound).
    OpenInterval { symbol: String, side: Side },
    /// Profiling found a lower cost than the optimum: the fit is not at a minimum.
    ProfileLowerCost { symbol: String, delta_cost: f64 },
    /// All residuals are zero: no noise to scale uncertainties by.
    ZeroResidual,
}

/// Everything about one free parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamReport {
    pub key: String,
    pub symbol: String,
    pub group: Option<String>,
    pub value: f64,
    pub scale: Scale,
    pub lower: f64,
    pub upper: f64,
    pub at_bound: Option<Side>,
    /// Delta-method standard error (external units), ESS-widened; `None` when meaningless
    /// (at bound, singular direction, flat profile).
    pub stderr: Option<f64>,
    /// Profile-likelihood 95 % interval; an end is `None` where open.
    pub ci95: [Option<f64>; 2],
    pub identifiable: bool,
    pub profile: Option<Profile>,
}

/// A symmetric matrix over the free parameters (in `symbols` order); `None` where undefined.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SymMatrix {
    pub symbols: Vec<String>,
    pub matrix: Vec<Vec<Option<f64>>>,
}

/// The result of [`fit`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FitResult {
    /// All parameters (free at their estimates, fixed at their values), by key.
    pub parameters: BTreeMap<String, f64>,
    /// Free parameter keys in parameter-set order.
    pub free: Vec<String>,
    pub stderr: BTreeMap<String, Option<f64>>,
    pub ci95: BTreeMap<String, [Option<f64>; 2]>,
    /// Correlation of the free, interior, non-singular parameters (external = internal).
    pub correlation: SymMatrix,
    /// Covariance in external units (ESS-widened, scaled by `s2`).
    pub covariance: SymMatrix,
    pub flags: Vec<Flag>,
    pub details: Vec<ParamReport>,
    /// `sum r_i^2` of the weighted residuals at the optimum (no factor 1/2).
    pub cost: f64,
    pub n_data: usize,
    /// Total effective sample size (sum over blocks); equals `n_data` without ESS correction.
    pub n_eff: f64,
    /// Numerical rank of the interior Jacobian.
    pub rank: usize,
    /// `n_data - rank`.
    pub dof: f64,
    /// `cost / dof`: the residual variance (1 when the weights are right).
    pub s2: f64,
    /// Variance inflation `n_data / n_eff` (1 without ESS correction).
    pub inflation: f64,
    /// Quantile `q` of the threshold (3.84 for chi-square).
    pub quantile: f64,
    /// Profile threshold `q * inflation * s2` in cost units.
    pub profile_threshold: f64,
    pub converged: bool,
    pub iterations: usize,
    pub status: String,
    /// Residual evaluations of the whole fit (all starts, their screening on the cheap
    /// objective included, final Jacobian, profiles).
    pub evaluations: usize,
    pub blocks: Vec<BlockReport>,
    pub multistart: Option<MultiStartSummary>,
    /// The plateau scans after the local runs ([`crate::plateau`]); `None` (and not
    /// serialised) when the problem declares no plateau parameters.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plateaus: Option<PlateauSummary>,
    /// Weighted residuals at the optimum (not serialised).
    #[serde(skip)]
    pub residuals: Vec<f64>,
}

impl FitResult {
    /// Estimate (or fixed value) of a parameter.
    pub fn value(&self, key: &str) -> Option<f64> {
        self.parameters.get(key).copied()
    }

    pub fn detail(&self, key: &str) -> Option<&ParamReport> {
        self.details.iter().find(|d| d.key == key)
    }
}

/// A local fit without the uncertainty machinery (for quick refits).
#[derive(Debug, Clone, PartialEq)]
pub struct LocalFit {
    /// External values of the free parameters.
    pub values: Vec<f64>,
    pub cost: f64,
    pub converged: bool,
    pub iterations: usize,
    pub evaluations: usize,
    pub status: lm::LmStatus,
    /// The residuals at `values` (the run's last accepted evaluation).
    pub residuals: Vec<f64>,
}

/// One bounded LM run from the parameter set's values.
pub fn least_squares(
    problem: &dyn Problem,
    params: &ParamSet,
    opts: &LmOptions,
) -> Result<LocalFit, FitError> {
    let obj = Objective {
        problem,
        set: params,
    };
    let space = params.space();
    let z0 = params.to_internal(&params.free_values());
    let out = plateau::minimize_observed(&obj, &space, &z0, opts, plateau::Rounds::FULL, &|| {})
        .map_err(FitError::InitialEval)?;
    Ok(LocalFit {
        values: params.to_external(&out.z),
        cost: out.cost,
        converged: out.status.converged(),
        iterations: out.iterations,
        evaluations: out.evaluations,
        status: out.status,
        residuals: out.r,
    })
}

/// Fit without progress reporting.
pub fn fit(
    problem: &dyn Problem,
    params: &ParamSet,
    opts: &FitOptions,
) -> Result<FitResult, FitError> {
    fit_with_progress(problem, params, opts, &|_| {})
}

/// Fit, reporting progress to `progress` (the library itself prints nothing).
pub fn fit_with_progress(
    problem: &dyn Problem,
    params: &ParamSet,
    opts: &FitOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<FitResult, FitError> {
    check_options(opts)?;
    match opts.threads {
        Some(t) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map_err(|e| FitError::ThreadPool(e.to_string()))?;
            pool.install(|| fit_inner(problem, params, opts, progress))
        }
        None => fit_inner(problem, params, opts, progress),
    }
}

/// The error of a multi-start in which no start could be evaluated, carrying the first
/// start's failure (whatever the problem's [`EvalError`] names), not only the count.
fn all_starts_failed(sr: &StartRuns) -> FitError {
    let runs = &sr.runs;
    let screen_err = |i: usize| {
        sr.screened
            .as_ref()
            .and_then(|sc| sc.runs[i].as_ref().err())
    };
    let (first_start, first) = (0..runs.len())
        .find_map(|i| match &runs[i] {
            Some(Err(e)) => Some((i, e.clone())),
            _ => screen_err(i).map(|e| (i, e.clone())),
        })
        .unwrap_or((0, EvalError::Failed("no start point".into())));
    FitError::AllStartsFailed {
        n: runs.len(),
        first_start,
        first,
    }
}

fn check_options(o: &FitOptions) -> Result<(), FitError> {
    let bad = |s: &str| Err(FitError::InvalidOption(s.to_string()));
    if o.threads == Some(0) {
        return bad("threads must be >= 1");
    }
    if !(o.corr_threshold > 0.0 && o.corr_threshold <= 1.0) {
        return bad("corr_threshold must be in (0, 1]");
    }
    if !(o.rank_rcond > 0.0 && o.rank_rcond < 1.0) {
        return bad("rank_rcond must be in (0, 1)");
    }
    if o.lm.fd.rel_step.is_some_and(|h| !(h > 0.0 && h < 1.0)) {
        return bad("fd.rel_step must be in (0, 1)");
    }
    if let Some(ms) = &o.multistart {
        if ms.n_starts == 0 && !ms.include_initial {
            return bad("multi-start without any start");
        }
        if ms.cluster_tol.is_nan() || ms.cluster_tol <= 0.0 {
            return bad("cluster_tol must be positive");
        }
        if ms.polish == Some(0) {
            return bad("multi-start polishing no start");
        }
    }
    Ok(())
}

/// The pipeline of [`fit`]: local runs (one, or a multi-start), the Jacobian at the optimum,
/// noise scale and covariance, profiles, flags, and the assembled result. Each stage is a
/// function of the ones before it; the order of their floating-point work is fixed.
fn fit_inner(
    problem: &dyn Problem,
    params: &ParamSet,
    opts: &FitOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<FitResult, FitError> {
    let setup = Setup::new(problem, params)?;
    let local = local_runs(&setup, opts, progress)?;
    let opt = match &local.runs.runs[local.best] {
        Some(Ok(o)) => o.clone(),
        _ => unreachable!("the best run is a full run that could be evaluated"),
    };
    let mut evaluations = local.runs.evaluations();
    let plateaus = opt.plateaus.clone();
    let at_opt = AtOptimum::new(&setup, &opt, &opts.lm)?;
    evaluations += at_opt.evaluations;
    let unc = Uncertainty::new(&setup, &opt, &at_opt, opts);
    let mut flags = convergence_flags(&opt);
    let zero_residual = flags.contains(&Flag::ZeroResidual);
    let profiles = if opts.profile.enabled && !zero_residual {
        profiles(&setup, &opt, &unc, opts, progress)
    } else {
        vec![None; setup.p]
    };
    evaluations += profiles.iter().flatten().map(|(_, e)| e).sum::<usize>();
    let profiles: Vec<Option<Profile>> =
        profiles.into_iter().map(|o| o.map(|(pr, _)| pr)).collect();
    let values = params.to_external(&opt.z);
    let dvdz = params.dexternal_dinternal(&opt.z);
    flags.extend(structure_flags(&setup, &at_opt, &unc, &values, opts));
    let details = param_reports(&setup, &at_opt, &unc, &profiles, &values, &dvdz, &mut flags);
    let multistart = opts.multistart.as_ref().map(|ms| {
        multistart::summarise(
            params,
            &setup.space,
            &local.starts,
            &local.runs,
            local.best,
            unc.threshold,
            ms.cluster_tol,
        )
    });
    Ok(assemble(
        &setup,
        opt,
        unc,
        Assembly {
            values,
            dvdz,
            flags,
            details,
            evaluations,
            multistart,
            plateaus,
        },
    ))
}

/// The problem as the optimiser sees it: the objective in internal coordinates, its box, the
/// free parameters and the start.
struct Setup<'a> {
    params: &'a ParamSet,
    obj: Objective<'a>,
    space: Space,
    keys: Vec<String>,
    specs: Vec<ParamSpec>,
    z0: Vec<f64>,
    blocks: Vec<Block>,
    /// Residuals.
    n: usize,
    /// Free parameters.
    p: usize,
}

impl<'a> Setup<'a> {
    /// Refuses a problem without free parameters, with no more residuals than parameters, or
    /// with overlapping blocks.
    fn new(problem: &'a dyn Problem, params: &'a ParamSet) -> Result<Self, FitError> {
        let p = params.n_free();
        if p == 0 {
            return Err(FitError::NoFreeParams);
        }
        let n = problem.n_residuals();
        if n <= p {
            return Err(FitError::NotEnoughData { n, p });
        }
        let blocks = uncertainty::check_blocks(problem.blocks(), n)?;
        Ok(Setup {
            params,
            obj: Objective {
                problem,
                set: params,
            },
            space: params.space(),
            keys: params.free_keys(),
            specs: params.free_specs().cloned().collect(),
            z0: params.to_internal(&params.free_values()),
            blocks,
            n,
            p,
        })
    }
}

/// Stage 1: the local runs, from their start points, and the index of the best.
struct LocalRuns {
    starts: Vec<Vec<f64>>,
    runs: StartRuns,
    best: usize,
}

fn local_runs(
    s: &Setup,
    opts: &FitOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<LocalRuns, FitError> {
    let (starts, runs) = match &opts.multistart {
        None => single_start(s, &opts.lm, progress)?,
        Some(ms) => multi_start(s, ms, &opts.lm, progress)?,
    };
    let best = best_run(&runs)?;
    Ok(LocalRuns { starts, runs, best })
}

type Starts = (Vec<Vec<f64>>, StartRuns);

/// Reports LM iterations of a phase in which every run is budgeted `budget` iterations.
struct IterationTicker<'a> {
    phase: Phase,
    budget: usize,
    total: usize,
    done: AtomicUsize,
    progress: &'a (dyn Fn(Progress) + Sync),
}

impl<'a> IterationTicker<'a> {
    /// Announces the phase (`done = 0`) of `runs` runs.
    fn start(
        phase: Phase,
        runs: usize,
        budget: usize,
        progress: &'a (dyn Fn(Progress) + Sync),
    ) -> Self {
        let t = IterationTicker {
            phase,
            budget,
            total: runs * budget,
            done: AtomicUsize::new(0),
            progress,
        };
        t.add(0);
        t
    }

    fn add(&self, n: usize) {
        let d = self.done.fetch_add(n, Ordering::Relaxed) + n;
        (self.progress)(Progress {
            phase: self.phase,
            done: d.min(self.total),
            total: self.total,
        });
    }

    fn iteration(&self) {
        self.add(1);
    }

    /// A run stopped after `iterations`: the rest of its budget counts as done.
    fn run_done(&self, iterations: usize) {
        self.add(self.budget.saturating_sub(iterations));
    }
}

/// One run from the parameter set's values; a failure at the start is the fit's error.
fn single_start(
    s: &Setup,
    lm_opts: &LmOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Starts, FitError> {
    let ticker = IterationTicker::start(Phase::LocalFit, 1, lm_opts.max_iterations, progress);
    let out = plateau::minimize_observed(
        &s.obj,
        &s.space,
        &s.z0,
        lm_opts,
        plateau::Rounds::FULL,
        &|| ticker.iteration(),
    )
    .map_err(FitError::InitialEval)?;
    ticker.run_done(out.iterations);
    let runs = StartRuns {
        runs: vec![Some(Ok(out))],
        screened: None,
    };
    Ok((vec![s.z0.clone()], runs))
}

/// The multi-start (the box must be bounded to sample it): every start to convergence, or
/// screened and the best polished ([`multistart`] module docs).
fn multi_start(
    s: &Setup,
    ms: &MultiStartOptions,
    lm_opts: &LmOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Starts, FitError> {
    for (j, key) in s.keys.iter().enumerate() {
        if !(s.space.lo[j].is_finite() && s.space.hi[j].is_finite()) {
            return Err(FitError::UnboundedMultiStart(key.clone()));
        }
    }
    let starts = multistart::start_points(&s.z0, &s.space, ms);
    let runs = match ms.polish {
        None => {
            let t = IterationTicker::start(
                Phase::MultiStart,
                starts.len(),
                lm_opts.max_iterations,
                progress,
            );
            let runs = multistart::run_starts(
                &s.obj,
                &s.space,
                &starts,
                lm_opts,
                plateau::Rounds::FULL,
                &|| t.iteration(),
                &|it| t.run_done(it),
            );
            StartRuns {
                runs: runs.into_iter().map(Some).collect(),
                screened: None,
            }
        }
        Some(k) => screen_and_polish(s, ms, k, &starts, lm_opts, progress),
    };
    Ok((starts, runs))
}

/// Screens every start on the problem's screening objective, then polishes the `k` best on
/// the full problem from where their screening ended.
fn screen_and_polish(
    s: &Setup,
    ms: &MultiStartOptions,
    k: usize,
    starts: &[Vec<f64>],
    lm_opts: &LmOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> StartRuns {
    let cheap = s.obj.problem.screening();
    let cheap_obj = cheap.as_deref().map(|problem| Objective {
        problem,
        set: s.params,
    });
    let screen_obj: &dyn Residuals = match &cheap_obj {
        Some(o) => o,
        None => &s.obj,
    };
    let screen_opts = LmOptions {
        max_iterations: ms.screen_iterations,
        ..lm_opts.clone()
    };
    let t = IterationTicker::start(
        Phase::Screening,
        starts.len(),
        ms.screen_iterations,
        progress,
    );
    let screened = multistart::run_starts(
        screen_obj,
        &s.space,
        starts,
        &screen_opts,
        plateau::Rounds::SCREEN,
        &|| t.iteration(),
        &|it| t.run_done(it),
    );
    // the best `k` first; while the best polished run has not converged (an iteration
    // limit on a slow valley), the next `k` in screened order, until one has or all are
    let order = multistart::polish_order(&screened, usize::MAX);
    let mut runs: Vec<Option<Result<LmOutcome, EvalError>>> = vec![None; starts.len()];
    for batch in order.chunks(k) {
        let reused = cheap_obj.is_some();
        for (i, out) in polish(s, &screened, batch, reused, lm_opts, progress) {
            runs[i] = Some(out);
        }
        if best_polished_converged(&runs) {
            break;
        }
    }
    StartRuns {
        runs,
        screened: Some(Screened {
            runs: screened,
            cheap_objective: cheap_obj.is_some(),
            iterations: ms.screen_iterations,
        }),
    }
}

/// Polishes the screened starts `batch` on the full problem from where their screening
/// ended (in parallel); a screening run already converged on the full problem is its own.
fn polish(
    s: &Setup,
    screened: &[Result<LmOutcome, EvalError>],
    batch: &[usize],
    cheap_objective: bool,
    lm_opts: &LmOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Vec<(usize, Result<LmOutcome, EvalError>)> {
    let t = IterationTicker::start(
        Phase::MultiStart,
        batch.len(),
        lm_opts.max_iterations,
        progress,
    );
    batch
        .par_iter()
        .map(|&i| {
            let sc = screened[i].as_ref().expect("polished runs screened");
            if multistart::is_reused(cheap_objective, sc) {
                t.run_done(0);
                return (i, Ok(sc.clone()));
            }
            let out = plateau::minimize_observed(
                &s.obj,
                &s.space,
                &sc.z,
                lm_opts,
                plateau::Rounds::FULL,
                &|| t.iteration(),
            );
            t.run_done(out.as_ref().map_or(0, |o| o.iterations));
            (i, out)
        })
        .collect()
}

/// Whether the lowest-cost polished run (the one [`best_run`] takes) has converged.
fn best_polished_converged(runs: &[Option<Result<LmOutcome, EvalError>>]) -> bool {
    runs.iter()
        .filter_map(|r| match r {
            Some(Ok(o)) => Some(o),
            _ => None,
        })
        .fold(None, |acc: Option<&LmOutcome>, o| match acc {
            Some(b) if b.cost <= o.cost => acc,
            _ => Some(o),
        })
        .is_some_and(|o| o.status.converged())
}

/// The lowest-cost full run (the first of equal costs).
fn best_run(sr: &StartRuns) -> Result<usize, FitError> {
    sr.runs
        .iter()
        .enumerate()
        .filter_map(|(i, r)| match r {
            Some(Ok(o)) => Some((i, o.cost)),
            _ => None,
        })
        .fold(None, |acc: Option<(usize, f64)>, (i, c)| match acc {
            Some((_, bc)) if bc <= c => acc,
            _ => Some((i, c)),
        })
        .map(|(i, _)| i)
        .ok_or_else(|| all_starts_failed(sr))
}

/// Stage 2: the Jacobian at the optimum (central differences, all free columns) and which
/// coordinates sit on a bound.
struct AtOptimum {
    jac: DMatrix<f64>,
    evaluations: usize,
    at_bound: Vec<Option<Side>>,
    /// Free coordinates not on a bound.
    interior: Vec<usize>,
}

impl AtOptimum {
    fn new(s: &Setup, opt: &LmOutcome, lm_opts: &LmOptions) -> Result<Self, FitError> {
        let p = s.p;
        let z = &opt.z;
        let all: Vec<usize> = (0..p).collect();
        let fd_final = FdOptions {
            scheme: FdScheme::Central,
            rel_step: lm_opts.fd.rel_step,
            analytic: lm_opts.fd.analytic,
        };
        let jac = fd::jacobian(&s.obj, &s.space, z, &opt.r, &all, &fd_final)
            .map_err(FitError::JacobianAtOptimum)?;
        let at_bound: Vec<Option<Side>> = (0..p)
            .map(|j| {
                s.space
                    .at_bound(j, z[j])
                    .map(|upper| if upper { Side::Upper } else { Side::Lower })
            })
            .collect();
        let interior: Vec<usize> = (0..p).filter(|&j| at_bound[j].is_none()).collect();
        Ok(AtOptimum {
            jac: jac.matrix,
            evaluations: jac.evaluations,
            at_bound,
            interior,
        })
    }
}

/// Stage 3: noise scale, effective sample size, covariance and the profile threshold.
struct Uncertainty {
    block_reports: Vec<BlockReport>,
    n_eff: f64,
    inflation: f64,
    /// Covariance analysis of the interior columns.
    ana: CovAnalysis,
    /// Covariance analysis of all free columns (profile step sizes, singularity at a bound).
    probe: CovAnalysis,
    dof: f64,
    s2: f64,
    /// Internal covariance over all free parameters (NaN where undefined).
    cov: Vec<Vec<f64>>,
    /// Interior, non-singular, positive variance.
    valid: Vec<bool>,
    /// Standard errors for the first profile steps (NaN where unknown).
    probe_se: Vec<f64>,
    quantile: f64,
    threshold: f64,
}

impl Uncertainty {
    fn new(s: &Setup, opt: &LmOutcome, at: &AtOptimum, opts: &FitOptions) -> Self {
        let (n, p) = (s.n, s.p);
        let (block_reports, n_eff_blocks) = uncertainty::block_reports(&opt.r, &s.blocks);
        let n_eff = if opts.ess_correction {
            n_eff_blocks
        } else {
            n as f64
        };
        let inflation = n as f64 / n_eff;
        let j_int = at.jac.select_columns(&at.interior);
        let ana = uncertainty::covariance(&j_int, 1.0, opts.rank_rcond);
        let rank = ana.rank;
        let dof = (n - rank) as f64;
        let s2 = opt.cost / dof;
        let var_scale = inflation * s2;
        let mut cov = vec![vec![f64::NAN; p]; p];
        let mut valid = vec![false; p];
        for (a, &ja) in at.interior.iter().enumerate() {
            valid[ja] = !ana.singular[a] && ana.cov[(a, a)] > 0.0;
            for (b, &jb) in at.interior.iter().enumerate() {
                cov[ja][jb] = ana.cov[(a, b)] * var_scale;
            }
        }
        let probe = uncertainty::covariance(&at.jac, var_scale, opts.rank_rcond);
        let probe_se = probe_stderr(&cov, &valid, &probe);
        let nu = (n_eff - rank as f64).max(1.0);
        let quantile = match opts.profile.threshold {
            Threshold::ChiSquare => normal_quantile(0.975).powi(2),
            Threshold::StudentT => student_t_quantile(0.975, nu).powi(2),
        };
        Uncertainty {
            block_reports,
            n_eff,
            inflation,
            ana,
            probe,
            dof,
            s2,
            cov,
            valid,
            probe_se,
            quantile,
            threshold: quantile * var_scale,
        }
    }

    /// Correlation of free parameters `a` and `b` (both valid).
    fn corr(&self, a: usize, b: usize) -> Option<f64> {
        let cov = &self.cov;
        (self.valid[a] && self.valid[b])
            .then(|| (cov[a][b] / (cov[a][a] * cov[b][b]).sqrt()).clamp(-1.0, 1.0))
    }

    /// Profile-path tangent `dz_k/dz_j = Cov_kj / Cov_jj` (interior, valid only; 0 elsewhere).
    fn tangent(&self, j: usize) -> Vec<f64> {
        let (cov, valid) = (&self.cov, &self.valid);
        (0..cov.len())
            .map(|k| {
                let t = if valid[j] && valid[k] {
                    cov[k][j] / cov[j][j]
                } else {
                    0.0
                };
                if t.is_finite() {
                    t
                } else {
                    0.0
                }
            })
            .collect()
    }
}

/// Standard errors (internal units) for profile step sizes: the interior covariance where
/// valid, else the all-column probe's where not singular; NaN where neither is positive.
fn probe_stderr(cov: &[Vec<f64>], valid: &[bool], probe: &CovAnalysis) -> Vec<f64> {
    (0..valid.len())
        .map(|j| {
            let v = if valid[j] {
                cov[j][j]
            } else if probe.singular[j] {
                f64::NAN
            } else {
                probe.cov[(j, j)]
            };
            if v.is_finite() && v > 0.0 {
                v.sqrt()
            } else {
                f64::NAN
            }
        })
        .collect()
}

/// The flags of the best run itself: not converged, zero residual.
fn convergence_flags(opt: &LmOutcome) -> Vec<Flag> {
    let mut flags = Vec::new();
    if !opt.status.converged() {
        flags.push(Flag::NotConverged {
            status: opt.status.message().to_string(),
        });
    }
    if opt.cost <= f64::MIN_POSITIVE {
        flags.push(Flag::ZeroResidual);
    }
    flags
}

/// Stage 4: the profile of every free parameter (in parallel across parameters), with the
/// residual evaluations each took.
fn profiles(
    s: &Setup,
    opt: &LmOutcome,
    unc: &Uncertainty,
    opts: &FitOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Vec<Option<(Profile, usize)>> {
    let p = s.p;
    progress(Progress {
        phase: Phase::Profile,
        done: 0,
        total: p,
    });
    let done = AtomicUsize::new(0);
    (0..p)
        .into_par_iter()
        .map(|j| {
            let job = ProfileJob {
                obj: &s.obj,
                space: &s.space,
                spec: &s.specs[j],
                z_hat: &opt.z,
                cost_hat: opt.cost,
                threshold: unc.threshold,
                lm: &opts.lm,
                opts: &opts.profile,
                tangent: unc.tangent(j),
                // the crossing of the local quadratic model: sqrt(q) standard errors
                predicted: unc.probe_se[j]
                    .is_finite()
                    .then(|| unc.probe_se[j] * unc.quantile.sqrt()),
            };
            let h0 = if unc.probe_se[j].is_finite() {
                unc.probe_se[j]
            } else {
                0.1 * s.space.typ[j]
            };
            let out = job.run(j, h0);
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress(Progress {
                phase: Phase::Profile,
                done: d,
                total: p,
            });
            Some(out)
        })
        .collect()
}

/// Stage 5a: flags of the estimate's structure: parameters at a bound, singular directions,
/// highly correlated pairs.
fn structure_flags(
    s: &Setup,
    at: &AtOptimum,
    unc: &Uncertainty,
    values: &[f64],
    opts: &FitOptions,
) -> Vec<Flag> {
    let (p, keys) = (s.p, &s.keys);
    let mut flags = Vec::new();
    for j in 0..p {
        if let Some(side) = at.at_bound[j] {
            flags.push(Flag::AtBound {
                symbol: keys[j].clone(),
                side,
                value: values[j],
            });
        }
    }
    for (cols, ratio) in &unc.ana.directions {
        flags.push(Flag::SingularDirection {
            symbols: cols.iter().map(|&a| keys[at.interior[a]].clone()).collect(),
            singular_value_ratio: *ratio,
        });
    }
    for a in 0..p {
        for b in a + 1..p {
            if let Some(c) = unc.corr(a, b) {
                if c.abs() > opts.corr_threshold {
                    flags.push(Flag::HighCorrelation {
                        symbol: keys[a].clone(),
                        partner: keys[b].clone(),
                        correlation: c,
                    });
                }
            }
        }
    }
    flags
}

/// The flags of one parameter's profile (flat, open sides not explained by a bound, a lower
/// cost than the optimum); whether it is flat.
fn profile_flags(
    key: &str,
    pr: &Profile,
    at_bound: Option<Side>,
    threshold: f64,
    flags: &mut Vec<Flag>,
) -> bool {
    let flat = pr.lower.crossed().is_none() && pr.upper.crossed().is_none();
    if flat {
        flags.push(Flag::FlatProfile {
            symbol: key.to_string(),
        });
    } else {
        for (side, end) in [(Side::Lower, &pr.lower), (Side::Upper, &pr.upper)] {
            let explained = at_bound == Some(side) && matches!(end, ProfileEnd::Bound { .. });
            if end.crossed().is_none() && !explained {
                flags.push(Flag::OpenInterval {
                    symbol: key.to_string(),
                    side,
                });
            }
        }
    }
    if pr.min_delta_cost < -1e-3 * threshold {
        flags.push(Flag::ProfileLowerCost {
            symbol: key.to_string(),
            delta_cost: pr.min_delta_cost,
        });
    }
    flat
}

/// Stage 5b: the report of every free parameter, adding its profile's flags.
fn param_reports(
    s: &Setup,
    at: &AtOptimum,
    unc: &Uncertainty,
    profiles: &[Option<Profile>],
    values: &[f64],
    dvdz: &[f64],
    flags: &mut Vec<Flag>,
) -> Vec<ParamReport> {
    let mut details = Vec::with_capacity(s.p);
    for j in 0..s.p {
        let prof = &profiles[j];
        let ci = match prof {
            Some(pr) => [pr.lower.crossed(), pr.upper.crossed()],
            None => [None, None],
        };
        let flat = match prof {
            Some(pr) => profile_flags(&s.keys[j], pr, at.at_bound[j], unc.threshold, flags),
            None => false,
        };
        let singular = match at.interior.iter().position(|&i| i == j) {
            Some(a) => unc.ana.singular[a],
            None => unc.probe.singular[j],
        };
        let stderr = (unc.valid[j] && !flat).then(|| unc.cov[j][j].sqrt() * dvdz[j].abs());
        let spec = &s.specs[j];
        details.push(ParamReport {
            key: s.keys[j].clone(),
            symbol: spec.symbol.clone(),
            group: spec.group.clone(),
            value: values[j],
            scale: spec.scale,
            lower: spec.lower,
            upper: spec.upper,
            at_bound: at.at_bound[j],
            stderr,
            ci95: ci,
            identifiable: !singular && !flat,
            profile: prof.clone(),
        });
    }
    details
}

/// What stage 5 produced, for [`assemble`].
struct Assembly {
    values: Vec<f64>,
    dvdz: Vec<f64>,
    flags: Vec<Flag>,
    details: Vec<ParamReport>,
    evaluations: usize,
    multistart: Option<MultiStartSummary>,
    plateaus: Option<PlateauSummary>,
}

/// Stage 6: the serialisable result.
fn assemble(s: &Setup, opt: LmOutcome, unc: Uncertainty, a: Assembly) -> FitResult {
    let p = s.p;
    let keys = &s.keys;
    let mut parameters = BTreeMap::new();
    for spec in s.params.specs() {
        parameters.insert(spec.key(), spec.value);
    }
    for (k, v) in keys.iter().zip(&a.values) {
        parameters.insert(k.clone(), *v);
    }
    let correlation = SymMatrix {
        symbols: keys.clone(),
        matrix: (0..p)
            .map(|i| (0..p).map(|j| unc.corr(i, j)).collect())
            .collect(),
    };
    let (valid, cov, dvdz) = (&unc.valid, &unc.cov, &a.dvdz);
    let covariance = SymMatrix {
        symbols: keys.clone(),
        matrix: (0..p)
            .map(|i| {
                (0..p)
                    .map(|j| (valid[i] && valid[j]).then(|| cov[i][j] * dvdz[i] * dvdz[j]))
                    .collect()
            })
            .collect(),
    };
    FitResult {
        stderr: a
            .details
            .iter()
            .map(|d| (d.key.clone(), d.stderr))
            .collect(),
        ci95: a.details.iter().map(|d| (d.key.clone(), d.ci95)).collect(),
        parameters,
        free: keys.clone(),
        correlation,
        covariance,
        flags: a.flags,
        details: a.details,
        cost: opt.cost,
        n_data: s.n,
        n_eff: unc.n_eff,
        rank: unc.ana.rank,
        dof: unc.dof,
        s2: unc.s2,
        inflation: unc.inflation,
        quantile: unc.quantile,
        profile_threshold: unc.threshold,
        converged: opt.status.converged(),
        iterations: opt.iterations,
        status: opt.status.message().to_string(),
        evaluations: a.evaluations,
        blocks: unc.block_reports,
        multistart: a.multistart,
        plateaus: a.plateaus,
        residuals: opt.r,
    }
}

#[cfg(test)]
#[path = "fit_tests.rs"]
mod tests;
