//! Multi-start: a Latin hypercube of starting points over the internal box, local
//! Levenberg-Marquardt runs from them (in parallel), and a summary of the local optima.
//!
//! **Screen, then polish** ([`MultiStartOptions::polish`]): most starts of a wide box lie far
//! from the minimum and spend most of a full run's iterations getting near it. So every start
//! first runs at most [`MultiStartOptions::screen_iterations`] iterations on the problem's
//! cheap screening objective ([`crate::Problem::screening`]: e.g. a coarser integrator
//! tolerance; the problem itself with only that iteration budget where it has none). Only the
//! `polish` lowest screened costs (ties by start index) then run to convergence on the full
//! problem, each from where its screening ended. A screening run on the full problem that
//! already converged is its own polished run (running it again would stop at once). The
//! start points are those of the unscreened multi-start, so the design (and its determinism)
//! does not depend on the screening.

use crate::error::EvalError;
use crate::lm::{LmOptions, LmOutcome};
use crate::params::{ParamSet, Space};
use crate::plateau;
use crate::problem::Residuals;
use crate::rng::Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;

/// Multi-start options.
#[derive(Debug, Clone, PartialEq)]
pub struct MultiStartOptions {
    /// Latin-hypercube points (the initial point comes on top when `include_initial`).
    pub n_starts: usize,
    pub seed: u64,
    /// Also start from the parameter set's values (as start 0).
    pub include_initial: bool,
    /// Two optima are the same minimum when every internal coordinate differs by at most
    /// this fraction of its box width.
    pub cluster_tol: f64,
    /// `Some(k)`: screen every start, polish the `k` best (module docs). `None`: every start
    /// runs to convergence on the full problem.
    pub polish: Option<usize>,
    /// LM iterations of each screening run.
    pub screen_iterations: usize,
}

impl Default for MultiStartOptions {
    fn default() -> Self {
        MultiStartOptions {
            n_starts: 16,
            seed: 1,
            include_initial: true,
            cluster_tol: 1e-3,
            polish: Some(1),
            screen_iterations: 8,
        }
    }
}

/// `n` points of a Latin hypercube in `[0, 1)^dim`: in every dimension each of the `n` strata
/// `[k/n, (k+1)/n)` holds exactly one point (random permutation per dimension, uniform within
/// the stratum).
pub fn latin_hypercube(n: usize, dim: usize, rng: &mut Rng) -> Vec<Vec<f64>> {
    let mut pts = vec![vec![0.0; dim]; n];
    for d in 0..dim {
        let mut perm: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            let k = rng.below(i + 1);
            perm.swap(i, k);
        }
        for (i, p) in pts.iter_mut().enumerate() {
            p[d] = (perm[i] as f64 + rng.uniform()) / n as f64;
        }
    }
    pts
}

/// One start of a multi-start run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StartRecord {
    pub index: usize,
    /// External starting values of the free parameters.
    pub start: Vec<f64>,
    /// Final cost `sum r^2`; `None` when the start point could not be evaluated.
    pub cost: Option<f64>,
    pub converged: bool,
    pub iterations: usize,
    pub status: String,
    /// The start's screening run (screened multi-starts only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub screen: Option<ScreenRecord>,
}

/// The screening run of one start.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScreenRecord {
    /// Final cost on the screening objective; `None` when the start could not be evaluated.
    pub cost: Option<f64>,
    /// Whether the screening run converged within its iteration budget.
    pub converged: bool,
    pub iterations: usize,
    /// Polished afterwards (its polished run is the start's `cost`, `converged`, ...).
    pub polished: bool,
}

/// The screening stage of a multi-start.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScreeningSummary {
    /// The problem's own cheap objective (`true`) or the full problem on the iteration budget.
    pub cheap_objective: bool,
    /// Iteration budget of each screening run.
    pub iterations: usize,
    pub n_screened: usize,
    /// Screening runs that converged within the budget.
    pub n_converged: usize,
    /// Starts whose starting point could not be evaluated on the screening objective.
    pub n_failed: usize,
    /// The polished starts, best screened cost first.
    pub polished: Vec<usize>,
    /// Distinct minima of the converged screening runs (screening-objective costs), best
    /// first.
    pub clusters: Vec<OptimumCluster>,
}

/// Starts that ended in the same minimum.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OptimumCluster {
    /// Lowest cost in the cluster.
    pub cost: f64,
    pub count: usize,
    pub starts: Vec<usize>,
    /// External values at the cluster's best member.
    pub parameters: BTreeMap<String, f64>,
}

/// The spread of the local optima of a multi-start run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MultiStartSummary {
    pub n_starts: usize,
    pub n_converged: usize,
    /// Starts whose starting point could not be evaluated.
    pub n_failed: usize,
    pub best_start: usize,
    /// Cost range over converged starts.
    pub cost_min: f64,
    pub cost_max: f64,
    /// Cost difference within which optima are statistically equivalent (the profile
    /// threshold).
    pub threshold: f64,
    /// Converged starts within `threshold` of the best cost.
    pub n_equivalent: usize,
    /// Distinct minima of converged (polished, when screened) starts, best first.
    pub clusters: Vec<OptimumCluster>,
    /// Per free parameter `[min, max]` over converged optima.
    pub spread: BTreeMap<String, [f64; 2]>,
    /// Per free parameter `[min, max]` over the equivalent optima: a wide range here is a
    /// non-identifiable parameter seen from the data side.
    pub equivalent_spread: BTreeMap<String, [f64; 2]>,
    pub starts: Vec<StartRecord>,
    /// The screening stage (screened multi-starts only); `n_converged`, `clusters` and the
    /// spreads above then describe the polished runs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub screening: Option<ScreeningSummary>,
}

/// Internal starting points: the initial point (optionally) and a Latin hypercube over the
/// (finite) box.
pub(crate) fn start_points(z0: &[f64], space: &Space, opts: &MultiStartOptions) -> Vec<Vec<f64>> {
    let mut rng = Rng::seed(opts.seed);
    let mut pts = Vec::with_capacity(opts.n_starts + 1);
    if opts.include_initial {
        pts.push(z0.to_vec());
    }
    for u in latin_hypercube(opts.n_starts, space.dim(), &mut rng) {
        pts.push(
            u.iter()
                .enumerate()
                .map(|(j, &uj)| space.lo[j] + uj * (space.hi[j] - space.lo[j]))
                .collect(),
        );
    }
    pts
}

/// The local run of every start that ran on the full problem (`None`: screened, not
/// polished), and the screening runs of a screened multi-start.
pub(crate) struct StartRuns {
    pub runs: Vec<Option<Result<LmOutcome, EvalError>>>,
    pub screened: Option<Screened>,
}

/// The screening runs of every start, and on which objective they ran.
pub(crate) struct Screened {
    pub runs: Vec<Result<LmOutcome, EvalError>>,
    pub cheap_objective: bool,
    pub iterations: usize,
}

/// Whether a screening run is its own polished run: converged on the full problem.
pub(crate) fn is_reused(cheap_objective: bool, o: &LmOutcome) -> bool {
    !cheap_objective && o.status.converged()
}

impl StartRuns {
    /// Residual evaluations of every run (screening evaluations of the cheap objective count
    /// one each too; a reused screening run only once).
    pub fn evaluations(&self) -> usize {
        let full: usize = self
            .runs
            .iter()
            .flatten()
            .flatten()
            .map(|o| o.evaluations)
            .sum();
        let screen: usize = match &self.screened {
            Some(sc) => sc
                .runs
                .iter()
                .enumerate()
                .filter_map(|(i, r)| r.as_ref().ok().map(|o| (i, o)))
                .filter(|(i, o)| !is_reused(sc.cheap_objective, o) || self.runs[*i].is_none())
                .map(|(_, o)| o.evaluations)
                .sum(),
            None => 0,
        };
        full + screen
    }
}

/// Runs every start (in parallel) on `obj` with `lm_opts` (at most `rounds` plateau rounds
/// each, [`plateau::minimize_observed`]); `on_iteration` is called after each LM iteration,
/// `on_done(iterations)` after each run.
pub(crate) fn run_starts(
    obj: &dyn Residuals,
    space: &Space,
    starts: &[Vec<f64>],
    lm_opts: &LmOptions,
    rounds: plateau::Rounds,
    on_iteration: &(dyn Fn() + Sync),
    on_done: &(dyn Fn(usize) + Sync),
) -> Vec<Result<LmOutcome, EvalError>> {
    starts
        .par_iter()
        .map(|z| {
            let out = plateau::minimize_observed(obj, space, z, lm_opts, rounds, on_iteration);
            on_done(out.as_ref().map_or(0, |o| o.iterations));
            out
        })
        .collect()
}

/// The `k` screening runs to polish: the lowest screened costs, ties by start index.
pub(crate) fn polish_order(screened: &[Result<LmOutcome, EvalError>], k: usize) -> Vec<usize> {
    let mut ok: Vec<(usize, f64)> = screened
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.as_ref().ok().map(|o| (i, o.cost)))
        .collect();
    ok.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    ok.into_iter().take(k).map(|(i, _)| i).collect()
}

/// Distinct minima of `conv` (sorted best first): an optimum joins the first cluster whose
/// representative is within `cluster_tol` of the box width in every coordinate.
fn clusters(
    set: &ParamSet,
    space: &Space,
    conv: &[(usize, &LmOutcome)],
    cluster_tol: f64,
) -> Vec<OptimumCluster> {
    let keys = set.free_keys();
    let mut out: Vec<(Vec<f64>, OptimumCluster)> = Vec::new();
    for &(i, o) in conv {
        let same = out.iter_mut().find(|(rep, _)| {
            rep.iter().enumerate().all(|(j, &zr)| {
                let w = space.hi[j] - space.lo[j];
                (o.z[j] - zr).abs() <= cluster_tol * w
            })
        });
        match same {
            Some((_, c)) => {
                c.count += 1;
                c.starts.push(i);
            }
            None => {
                let x = set.to_external(&o.z);
                out.push((
                    o.z.clone(),
                    OptimumCluster {
                        cost: o.cost,
                        count: 1,
                        starts: vec![i],
                        parameters: keys.iter().cloned().zip(x).collect(),
                    },
                ));
            }
        }
    }
    out.into_iter().map(|(_, c)| c).collect()
}

/// Converged runs of `runs` (`None` entries skipped), best cost first, ties by index.
fn converged<'a>(
    runs: impl Iterator<Item = Option<&'a Result<LmOutcome, EvalError>>>,
) -> Vec<(usize, &'a LmOutcome)> {
    let mut conv: Vec<(usize, &LmOutcome)> = runs
        .enumerate()
        .filter_map(|(i, r)| {
            r.and_then(|r| r.as_ref().ok())
                .filter(|o| o.status.converged())
                .map(|o| (i, o))
        })
        .collect();
    conv.sort_by(|a, b| a.1.cost.total_cmp(&b.1.cost).then(a.0.cmp(&b.0)));
    conv
}

/// The record of start `i`.
fn start_record(set: &ParamSet, start: &[f64], i: usize, sr: &StartRuns) -> StartRecord {
    let screen = sr.screened.as_ref().map(|sc| {
        let r = sc.runs[i].as_ref().ok();
        ScreenRecord {
            cost: r.map(|o| o.cost),
            converged: r.is_some_and(|o| o.status.converged()),
            iterations: r.map_or(0, |o| o.iterations),
            polished: sr.runs[i].is_some(),
        }
    });
    let (cost, converged, iterations, status) = match &sr.runs[i] {
        Some(Ok(o)) => (
            Some(o.cost),
            o.status.converged(),
            o.iterations,
            o.status.message().to_string(),
        ),
        Some(Err(e)) => (None, false, 0, format!("start point failed: {e}")),
        None => match sr.screened.as_ref().map(|sc| &sc.runs[i]) {
            Some(Err(e)) => (
                None,
                false,
                0,
                format!("start point failed in screening: {e}"),
            ),
            _ => (None, false, 0, "screened, not polished".to_string()),
        },
    };
    StartRecord {
        index: i,
        start: set.to_external(start),
        cost,
        converged,
        iterations,
        status,
        screen,
    }
}

/// The screening stage's summary.
fn screening_summary(
    set: &ParamSet,
    space: &Space,
    sr: &StartRuns,
    cluster_tol: f64,
) -> Option<ScreeningSummary> {
    let sc = sr.screened.as_ref()?;
    let conv = converged(sc.runs.iter().map(Some));
    let mut polished: Vec<usize> = (0..sr.runs.len())
        .filter(|&i| sr.runs[i].is_some())
        .collect();
    let cost = |i: usize| sc.runs[i].as_ref().map_or(f64::INFINITY, |o| o.cost);
    polished.sort_by(|&a, &b| cost(a).total_cmp(&cost(b)).then(a.cmp(&b)));
    Some(ScreeningSummary {
        cheap_objective: sc.cheap_objective,
        iterations: sc.iterations,
        n_screened: sc.runs.len(),
        n_converged: conv.len(),
        n_failed: sc.runs.iter().filter(|r| r.is_err()).count(),
        polished,
        clusters: clusters(set, space, &conv, cluster_tol),
    })
}

/// Summary of the runs (`best` = index of the chosen optimum).
pub(crate) fn summarise(
    set: &ParamSet,
    space: &Space,
    starts: &[Vec<f64>],
    sr: &StartRuns,
    best: usize,
    threshold: f64,
    cluster_tol: f64,
) -> MultiStartSummary {
    let keys = set.free_keys();
    let runs = &sr.runs;
    let records: Vec<StartRecord> = (0..runs.len())
        .map(|i| start_record(set, &starts[i], i, sr))
        .collect();
    let conv = converged(runs.iter().map(|r| r.as_ref()));
    let best_cost = match &runs[best] {
        Some(Ok(o)) => o.cost,
        _ => f64::NAN,
    };
    let range = |sel: &[&LmOutcome]| -> BTreeMap<String, [f64; 2]> {
        let mut out = BTreeMap::new();
        if sel.is_empty() {
            return out;
        }
        for (j, key) in keys.iter().enumerate() {
            let vals: Vec<f64> = sel.iter().map(|o| set.to_external(&o.z)[j]).collect();
            let lo = vals.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = vals.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            out.insert(key.clone(), [lo, hi]);
        }
        out
    };
    let all: Vec<&LmOutcome> = conv.iter().map(|&(_, o)| o).collect();
    let equiv: Vec<&LmOutcome> = all
        .iter()
        .cloned()
        .filter(|o| o.cost - best_cost <= threshold)
        .collect();
    let failed = |i: usize| {
        matches!(runs[i], Some(Err(_)))
            || sr.screened.as_ref().is_some_and(|sc| sc.runs[i].is_err())
    };
    MultiStartSummary {
        n_starts: runs.len(),
        n_converged: conv.len(),
        n_failed: (0..runs.len()).filter(|&i| failed(i)).count(),
        best_start: best,
        cost_min: all.first().map(|o| o.cost).unwrap_or(f64::NAN),
        cost_max: all.last().map(|o| o.cost).unwrap_or(f64::NAN),
        threshold,
        n_equivalent: equiv.len(),
        clusters: clusters(set, space, &conv, cluster_tol),
        spread: range(&all),
        equivalent_spread: range(&equiv),
        starts: records,
        screening: screening_summary(set, space, sr, cluster_tol),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latin_hypercube_fills_every_stratum_once() {
        let mut rng = Rng::seed(3);
        let n = 13;
        let pts = latin_hypercube(n, 4, &mut rng);
        for d in 0..4 {
            let mut seen = vec![false; n];
            for p in &pts {
                assert!((0.0..1.0).contains(&p[d]));
                let k = (p[d] * n as f64) as usize;
                assert!(!seen[k], "stratum {k} twice in dimension {d}");
                seen[k] = true;
            }
        }
        let again = latin_hypercube(n, 4, &mut Rng::seed(3));
        assert_eq!(pts, again);
    }
}
