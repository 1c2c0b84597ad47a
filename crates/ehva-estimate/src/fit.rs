//! The full identification pipeline: (multi-start) LM, uncertainty at the optimum, profiles,
//! identifiability flags, and the serialisable [`FitResult`].

use crate::error::{EvalError, FitError};
use crate::fd::{self, FdOptions, FdScheme};
use crate::lm::{self, LmOptions, LmOutcome};
use crate::multistart::{self, MultiStartOptions, MultiStartSummary};
use crate::params::{ParamSet, Scale};
use crate::problem::{Objective, Problem};
use crate::profile::{Profile, ProfileEnd, ProfileJob, ProfileOptions, Threshold};
use crate::stats::{normal_quantile, student_t_quantile};
use crate::uncertainty::{self, BlockReport};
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

/// Pipeline stage reported to a progress callback.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    LocalFit,
    MultiStart,
    Profile,
}

/// Progress: `done` of `total` units of `phase` finished (calls may come from any thread).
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
    /// Residual evaluations of the whole fit (all starts, final Jacobian, profiles).
    pub evaluations: usize,
    pub blocks: Vec<BlockReport>,
    pub multistart: Option<MultiStartSummary>,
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
    let out = lm::minimize(&obj, &space, &z0, &vec![false; z0.len()], opts)
        .map_err(FitError::InitialEval)?;
    Ok(LocalFit {
        values: params.to_external(&out.z),
        cost: out.cost,
        converged: out.status.converged(),
        iterations: out.iterations,
        evaluations: out.evaluations,
        status: out.status,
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
/// start's failure (its run, condition or parameter), not only the count.
fn all_starts_failed(runs: &[Result<LmOutcome, EvalError>]) -> FitError {
    let (first_start, first) = runs
        .iter()
        .enumerate()
        .find_map(|(i, r)| r.as_ref().err().map(|e| (i, e.clone())))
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
    }
    Ok(())
}

fn fit_inner(
    problem: &dyn Problem,
    params: &ParamSet,
    opts: &FitOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<FitResult, FitError> {
    let p = params.n_free();
    if p == 0 {
        return Err(FitError::NoFreeParams);
    }
    let n = problem.n_residuals();
    if n <= p {
        return Err(FitError::NotEnoughData { n, p });
    }
    let blocks = uncertainty::check_blocks(problem.blocks(), n)?;
    let obj = Objective {
        problem,
        set: params,
    };
    let space = params.space();
    let keys = params.free_keys();
    let specs: Vec<_> = params.free_specs().cloned().collect();
    let z0 = params.to_internal(&params.free_values());

    // 1. Local runs.
    let (starts, runs): (Vec<Vec<f64>>, Vec<Result<LmOutcome, _>>) = match &opts.multistart {
        None => {
            progress(Progress {
                phase: Phase::LocalFit,
                done: 0,
                total: 1,
            });
            let out = lm::minimize(&obj, &space, &z0, &vec![false; p], &opts.lm)
                .map_err(FitError::InitialEval)?;
            progress(Progress {
                phase: Phase::LocalFit,
                done: 1,
                total: 1,
            });
            (vec![z0.clone()], vec![Ok(out)])
        }
        Some(ms) => {
            for (j, key) in keys.iter().enumerate() {
                if !(space.lo[j].is_finite() && space.hi[j].is_finite()) {
                    return Err(FitError::UnboundedMultiStart(key.clone()));
                }
            }
            let starts = multistart::start_points(&z0, &space, ms);
            let total = starts.len();
            progress(Progress {
                phase: Phase::MultiStart,
                done: 0,
                total,
            });
            let done = AtomicUsize::new(0);
            let tick = || {
                let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                progress(Progress {
                    phase: Phase::MultiStart,
                    done: d,
                    total,
                });
            };
            let runs = multistart::run_starts(&obj, &space, &starts, &opts.lm, &tick);
            (starts, runs)
        }
    };
    let mut evaluations: usize = runs.iter().flatten().map(|o| o.evaluations).sum();
    let best = runs
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.as_ref().ok().map(|o| (i, o.cost)))
        .fold(None, |acc: Option<(usize, f64)>, (i, c)| match acc {
            Some((_, bc)) if bc <= c => acc,
            _ => Some((i, c)),
        })
        .map(|(i, _)| i)
        .ok_or_else(|| all_starts_failed(&runs))?;
    let opt = runs[best].as_ref().expect("best run is Ok").clone();
    let z = opt.z.clone();

    // 2. Jacobian at the optimum (central differences, all free columns).
    let all: Vec<usize> = (0..p).collect();
    let fd_final = FdOptions {
        scheme: FdScheme::Central,
        rel_step: opts.lm.fd.rel_step,
    };
    let jac = fd::jacobian(&obj, &space, &z, &opt.r, &all, &fd_final)
        .map_err(FitError::JacobianAtOptimum)?;
    evaluations += jac.evaluations;
    let at_bound: Vec<Option<Side>> = (0..p)
        .map(|j| {
            space
                .at_bound(j, z[j])
                .map(|upper| if upper { Side::Upper } else { Side::Lower })
        })
        .collect();
    let interior: Vec<usize> = (0..p).filter(|&j| at_bound[j].is_none()).collect();

    // 3. Noise scale, effective sample size, covariance.
    let (block_reports, n_eff_blocks) = uncertainty::block_reports(&opt.r, &blocks);
    let n_eff = if opts.ess_correction {
        n_eff_blocks
    } else {
        n as f64
    };
    let inflation = n as f64 / n_eff;
    let j_int = jac.matrix.select_columns(&interior);
    let ana = uncertainty::covariance(&j_int, 1.0, opts.rank_rcond);
    let rank = ana.rank;
    let dof = (n - rank) as f64;
    let s2 = opt.cost / dof;
    let var_scale = inflation * s2;
    // internal covariance over all free params (NaN where undefined)
    let mut cov = vec![vec![f64::NAN; p]; p];
    let mut valid = vec![false; p];
    for (a, &ja) in interior.iter().enumerate() {
        valid[ja] = !ana.singular[a] && ana.cov[(a, a)] > 0.0;
        for (b, &jb) in interior.iter().enumerate() {
            cov[ja][jb] = ana.cov[(a, b)] * var_scale;
        }
    }
    // probe standard errors (all free columns) for profile step sizes
    let probe = uncertainty::covariance(&jac.matrix, var_scale, opts.rank_rcond);
    let probe_se: Vec<f64> = (0..p)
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
        .collect();
    let nu = (n_eff - rank as f64).max(1.0);
    let quantile = match opts.profile.threshold {
        Threshold::ChiSquare => normal_quantile(0.975).powi(2),
        Threshold::StudentT => student_t_quantile(0.975, nu).powi(2),
    };
    let threshold = quantile * var_scale;

    // 4. Profiles, in parallel across parameters.
    let mut flags = Vec::new();
    if !opt.status.converged() {
        flags.push(Flag::NotConverged {
            status: opt.status.message().to_string(),
        });
    }
    let zero_residual = opt.cost <= f64::MIN_POSITIVE;
    if zero_residual {
        flags.push(Flag::ZeroResidual);
    }
    let profiles: Vec<Option<(Profile, usize)>> = if opts.profile.enabled && !zero_residual {
        progress(Progress {
            phase: Phase::Profile,
            done: 0,
            total: p,
        });
        let done = AtomicUsize::new(0);
        (0..p)
            .into_par_iter()
            .map(|j| {
                // profile-path tangent dz_k/dz_j = Cov_kj / Cov_jj (interior, valid only)
                let tangent: Vec<f64> = (0..p)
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
                    .collect();
                let job = ProfileJob {
                    obj: &obj,
                    space: &space,
                    spec: &specs[j],
                    z_hat: &z,
                    cost_hat: opt.cost,
                    threshold,
                    lm: &opts.lm,
                    opts: &opts.profile,
                    tangent,
                };
                let h0 = if probe_se[j].is_finite() {
                    probe_se[j]
                } else {
                    0.1 * space.typ[j]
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
    } else {
        vec![None; p]
    };
    evaluations += profiles.iter().flatten().map(|(_, e)| e).sum::<usize>();
    let profiles: Vec<Option<Profile>> =
        profiles.into_iter().map(|o| o.map(|(pr, _)| pr)).collect();

    // 5. Flags and per-parameter reports.
    let values = params.to_external(&z);
    let dvdz = params.dexternal_dinternal(&z);
    for j in 0..p {
        if let Some(side) = at_bound[j] {
            flags.push(Flag::AtBound {
                symbol: keys[j].clone(),
                side,
                value: values[j],
            });
        }
    }
    for (cols, ratio) in &ana.directions {
        flags.push(Flag::SingularDirection {
            symbols: cols.iter().map(|&a| keys[interior[a]].clone()).collect(),
            singular_value_ratio: *ratio,
        });
    }
    let corr = |a: usize, b: usize| -> Option<f64> {
        (valid[a] && valid[b])
            .then(|| (cov[a][b] / (cov[a][a] * cov[b][b]).sqrt()).clamp(-1.0, 1.0))
    };
    for a in 0..p {
        for b in a + 1..p {
            if let Some(c) = corr(a, b) {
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
    let mut details = Vec::with_capacity(p);
    for j in 0..p {
        let prof = &profiles[j];
        let ci = match prof {
            Some(pr) => [pr.lower.crossed(), pr.upper.crossed()],
            None => [None, None],
        };
        let flat = prof
            .as_ref()
            .is_some_and(|_| ci[0].is_none() && ci[1].is_none());
        if let Some(pr) = prof {
            if flat {
                flags.push(Flag::FlatProfile {
                    symbol: keys[j].clone(),
                });
            } else {
                for (side, end) in [(Side::Lower, &pr.lower), (Side::Upper, &pr.upper)] {
                    let explained =
                        at_bound[j] == Some(side) && matches!(end, ProfileEnd::Bound { .. });
                    if end.crossed().is_none() && !explained {
                        flags.push(Flag::OpenInterval {
                            symbol: keys[j].clone(),
                            side,
                        });
                    }
                }
            }
            if pr.min_delta_cost < -1e-3 * threshold {
                flags.push(Flag::ProfileLowerCost {
                    symbol: keys[j].clone(),
                    delta_cost: pr.min_delta_cost,
                });
            }
        }
        let singular = match interior.iter().position(|&i| i == j) {
            Some(a) => ana.singular[a],
            None => probe.singular[j],
        };
        let stderr = (valid[j] && !flat).then(|| cov[j][j].sqrt() * dvdz[j].abs());
        let s = &specs[j];
        details.push(ParamReport {
            key: keys[j].clone(),
            symbol: s.symbol.clone(),
            group: s.group.clone(),
            value: values[j],
            scale: s.scale,
            lower: s.lower,
            upper: s.upper,
            at_bound: at_bound[j],
            stderr,
            ci95: ci,
            identifiable: !singular && !flat,
            profile: prof.clone(),
        });
    }

    // 6. Assemble.
    let mut parameters = BTreeMap::new();
    for s in params.specs() {
        parameters.insert(s.key(), s.value);
    }
    for (k, v) in keys.iter().zip(&values) {
        parameters.insert(k.clone(), *v);
    }
    let correlation = SymMatrix {
        symbols: keys.clone(),
        matrix: (0..p)
            .map(|a| (0..p).map(|b| corr(a, b)).collect())
            .collect(),
    };
    let covariance = SymMatrix {
        symbols: keys.clone(),
        matrix: (0..p)
            .map(|a| {
                (0..p)
                    .map(|b| (valid[a] && valid[b]).then(|| cov[a][b] * dvdz[a] * dvdz[b]))
                    .collect()
            })
            .collect(),
    };
    let multistart = opts.multistart.as_ref().map(|ms| {
        multistart::summarise(
            params,
            &space,
            &starts,
            &runs,
            best,
            threshold,
            ms.cluster_tol,
        )
    });
    Ok(FitResult {
        stderr: details.iter().map(|d| (d.key.clone(), d.stderr)).collect(),
        ci95: details.iter().map(|d| (d.key.clone(), d.ci95)).collect(),
        parameters,
        free: keys,
        correlation,
        covariance,
        flags,
        details,
        cost: opt.cost,
        n_data: n,
        n_eff,
        rank,
        dof,
        s2,
        inflation,
        quantile,
        profile_threshold: threshold,
        converged: opt.status.converged(),
        iterations: opt.iterations,
        status: opt.status.message().to_string(),
        evaluations,
        blocks: block_reports,
        multistart,
        residuals: opt.r,
    })
}

#[cfg(test)]
#[path = "fit_tests.rs"]
mod tests;
