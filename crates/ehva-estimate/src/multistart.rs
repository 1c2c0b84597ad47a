//! Multi-start: a Latin hypercube of starting points over the internal box, one local
//! Levenberg-Marquardt run per point (in parallel), and a summary of the local optima.

use crate::error::EvalError;
use crate::lm::{self, LmOptions, LmOutcome};
use crate::params::{ParamSet, Space};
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
}

impl Default for MultiStartOptions {
    fn default() -> Self {
        MultiStartOptions {
            n_starts: 16,
            seed: 1,
            include_initial: true,
            cluster_tol: 1e-3,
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
    /// Distinct minima of converged starts, best first.
    pub clusters: Vec<OptimumCluster>,
    /// Per free parameter `[min, max]` over converged optima.
    pub spread: BTreeMap<String, [f64; 2]>,
    /// Per free parameter `[min, max]` over the equivalent optima: a wide range here is a
    /// non-identifiable parameter seen from the data side.
    pub equivalent_spread: BTreeMap<String, [f64; 2]>,
    pub starts: Vec<StartRecord>,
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

/// Runs every start (in parallel); `tick` is called after each.
pub(crate) fn run_starts(
    obj: &dyn Residuals,
    space: &Space,
    starts: &[Vec<f64>],
    lm_opts: &LmOptions,
    tick: &(dyn Fn() + Sync),
) -> Vec<Result<LmOutcome, EvalError>> {
    let fixed = vec![false; space.dim()];
    starts
        .par_iter()
        .map(|z| {
            let out = lm::minimize(obj, space, z, &fixed, lm_opts);
            tick();
            out
        })
        .collect()
}

/// Summary of the runs (`best` = index of the chosen optimum).
pub(crate) fn summarise(
    set: &ParamSet,
    space: &Space,
    starts: &[Vec<f64>],
    runs: &[Result<LmOutcome, EvalError>],
    best: usize,
    threshold: f64,
    cluster_tol: f64,
) -> MultiStartSummary {
    let keys = set.free_keys();
    let records: Vec<StartRecord> = runs
        .iter()
        .enumerate()
        .map(|(i, r)| match r {
            Ok(o) => StartRecord {
                index: i,
                start: set.to_external(&starts[i]),
                cost: Some(o.cost),
                converged: o.status.converged(),
                iterations: o.iterations,
                status: o.status.message().to_string(),
            },
            Err(e) => StartRecord {
                index: i,
                start: set.to_external(&starts[i]),
                cost: None,
                converged: false,
                iterations: 0,
                status: format!("start point failed: {e}"),
            },
        })
        .collect();
    let mut conv: Vec<(usize, &LmOutcome)> = runs
        .iter()
        .enumerate()
        .filter_map(|(i, r)| {
            r.as_ref()
                .ok()
                .filter(|o| o.status.converged())
                .map(|o| (i, o))
        })
        .collect();
    conv.sort_by(|a, b| a.1.cost.total_cmp(&b.1.cost).then(a.0.cmp(&b.0)));
    let best_cost = runs[best].as_ref().map(|o| o.cost).unwrap_or(f64::NAN);
    let mut clusters: Vec<(Vec<f64>, OptimumCluster)> = Vec::new();
    for &(i, o) in &conv {
        let same = clusters.iter_mut().find(|(rep, _)| {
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
                clusters.push((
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
    MultiStartSummary {
        n_starts: runs.len(),
        n_converged: conv.len(),
        n_failed: runs.iter().filter(|r| r.is_err()).count(),
        best_start: best,
        cost_min: all.first().map(|o| o.cost).unwrap_or(f64::NAN),
        cost_max: all.last().map(|o| o.cost).unwrap_or(f64::NAN),
        threshold,
        n_equivalent: equiv.len(),
        clusters: clusters.into_iter().map(|(_, c)| c).collect(),
        spread: range(&all),
        equivalent_spread: range(&equiv),
        starts: records,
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
