//! Coordinates a gradient cannot see: a free parameter in which some residuals step at known
//! values and do not depend on it between them ([`Problem::plateaus`]; e.g. a valve lap
//! whose edge seals, so that a blocked port's pressure jumps where the edge opens and
//! depends on nothing else). The Jacobian column of such a parameter carries only the smooth
//! part of the cost (the data that depend on it continuously); the steps are invisible to
//! it, so a local run ends on whichever plateaus it happened to reach.
//!
//! Every local run of a fit on such a problem ([`minimize_observed`]: the single start, each
//! multi-start run and screening run, each refit) is therefore a plain LM run followed by
//! rounds of three moves, until a round gains nothing:
//! - a coordinate scan sets each plateau parameter in turn, the others held, to the
//!   representative of its plateau with the lowest cost (every plateau between adjacent
//!   breakpoints is tried, since the step cost is not monotone in the parameter): a
//!   deterministic global search along each such coordinate, one evaluation per plateau;
//! - a local LM run from there, each plateau parameter held to its plateau (where the cost is
//!   smooth; an unbounded run is rejected at every step that crosses an invisible step, and
//!   crawls);
//! - for each pair of plateau parameters with the same breakpoints ([`twins`]), their values
//!   exchanged and a local run from there, kept when it is better.
//!
//! The plain run comes first so that the smooth parameters are near their values when the
//! scan ranks plateaus by the whole cost. A run on a problem without plateau parameters is
//! the plain run alone, with the same floating-point work as before this module.
//!
//! [`Problem::plateaus`]: crate::Problem::plateaus

use rayon::prelude::*;

use crate::error::EvalError;
use crate::lm::{self, LmOptions, LmOutcome};
use crate::params::{ParamSet, Space};
use crate::problem::{sum_sq, Problem, Residuals};

/// How much plateau work a local run does ([`minimize_observed`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Rounds {
    /// Rounds at most (a round that gains nothing ends it sooner); 0: the plain run alone.
    pub max: usize,
    /// Whether rounds try the exchanges of twin columns.
    pub twins: bool,
}

impl Rounds {
    /// A run to convergence.
    pub const FULL: Rounds = Rounds {
        max: 4,
        twins: true,
    };
    /// A multi-start's screening run, which only ranks its start: one scan and its held run.
    pub const SCREEN: Rounds = Rounds {
        max: 1,
        twins: false,
    };
}

/// LM iterations an exchange of twins is probed with before it is run to convergence: a
/// good exchange shows at once (the smooth parameters follow in a few steps), a bad one is
/// off by the smooth part's whole misfit.
pub const TWIN_PROBE_ITERATIONS: usize = 8;

/// A scan moves only for a gain above this many residual variances `s^2 = cost / (n - p)`:
/// 0.01 chi-square units, far below any step of data (a row flipping costs `~(step/sigma)^2`)
/// and above the local run's own resolution ([`lm::STALL_GAIN`]), so that a scan never moves
/// to another point of the plateau the local run has just optimised.
pub const SCAN_GAIN: f64 = 1e-2;

/// What [`descend`] did, for the fit report.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PlateauSummary {
    /// The parameters scanned (keys), in scan order.
    pub parameters: Vec<String>,
    /// Scans run (the last one moved nothing unless [`Rounds::max`] were run).
    pub scans: usize,
    /// Coordinate moves the scans made, over all rounds.
    pub moves: usize,
    /// Cost of the local run before the first scan, and at the end.
    pub cost_before: f64,
    pub cost_after: f64,
    /// Residual evaluations of the scans and the local runs after them.
    pub evaluations: usize,
}

/// The plateau representatives of one parameter: one value inside each interval between
/// adjacent distinct `breakpoints` (its midpoint), and one beyond each outer breakpoint (half
/// the neighbouring gap out), all within `[lo, hi]` (external values).
pub(crate) fn representatives(breakpoints: &[f64], lo: f64, hi: f64) -> Vec<f64> {
    let mut b: Vec<f64> = breakpoints
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    b.sort_by(f64::total_cmp);
    b.dedup();
    let mut out = Vec::with_capacity(b.len() + 1);
    if let [first, second, ..] = b[..] {
        out.push(first - 0.5 * (second - first));
    }
    out.extend(b.windows(2).map(|w| 0.5 * (w[0] + w[1])));
    if let [.., before, last] = b[..] {
        out.push(last + 0.5 * (last - before));
    }
    out.retain(|v| *v >= lo && *v <= hi);
    out
}

/// A plateau coordinate at a point: its index, the sorted distinct breakpoints and the
/// plateau representatives, all internal.
pub(crate) struct Column {
    j: usize,
    breakpoints: Vec<f64>,
    candidates: Vec<f64>,
}

impl Column {
    /// The plateau holding `z` (between adjacent breakpoints, each end pulled in by a
    /// thousandth of the gap, so that neither a row on its step nor a finite-difference step
    /// from the end crosses it), clipped to `[lo, hi]`.
    fn interval(&self, z: f64, lo: f64, hi: f64) -> (f64, f64) {
        let b = &self.breakpoints;
        let k = b.partition_point(|&v| v <= z);
        let below = if k == 0 { lo } else { b[k - 1] };
        let above = if k == b.len() { hi } else { b[k] };
        let margin = 1e-3 * (above - below);
        let (a, c) = (below + margin, above - margin);
        (a.max(lo).min(z), c.min(hi).max(z))
    }
}

/// The plateau coordinates of `problem` at the internal point `z` of `set`, for the
/// parameters that have candidates inside the box `space`.
pub(crate) fn columns(
    problem: &dyn Problem,
    set: &ParamSet,
    space: &Space,
    z: &[f64],
) -> Vec<Column> {
    let theta = set.to_external(z);
    let specs: Vec<_> = set.free_specs().collect();
    let mut out: Vec<Column> = Vec::new();
    for pl in problem.plateaus(&theta) {
        let j = pl.col;
        if j >= specs.len() || out.iter().any(|c| c.j == j) {
            continue;
        }
        let internal = |v: f64| Some(specs[j].to_internal(v)).filter(|z| z.is_finite());
        let (lo, hi) = (
            specs[j].to_external(space.lo[j]),
            specs[j].to_external(space.hi[j]),
        );
        let (lo, hi) = (lo.min(hi), lo.max(hi));
        let all: Vec<f64> = representatives(&pl.breakpoints, lo, hi)
            .into_iter()
            .filter_map(internal)
            .map(|z| z.clamp(space.lo[j], space.hi[j]))
            .collect();
        let candidates = thin(all, z[j]);
        let mut breakpoints: Vec<f64> =
            pl.breakpoints.iter().filter_map(|&v| internal(v)).collect();
        breakpoints.sort_by(f64::total_cmp);
        breakpoints.dedup();
        if !candidates.is_empty() {
            out.push(Column {
                j,
                breakpoints,
                candidates,
            });
        }
    }
    out
}

/// Candidates a scan tries per column at most: the [`NEAR`] plateaus on either side of the
/// current value, and the rest of the budget spread evenly over all (a scan round costs one
/// evaluation per candidate; a long run has a plateau per distinct spool position).
pub const MAX_CANDIDATES: usize = 96;
/// Plateaus on either side of the current value a thinned scan always tries.
pub const NEAR: usize = 24;

/// At most [`MAX_CANDIDATES`] of the sorted candidates `all`, around the current value `at`
/// ([`NEAR`] on either side) and evenly over the rest; all of them when they are few. The
/// next round, from wherever this one moved, tries the plateaus near there.
fn thin(all: Vec<f64>, at: f64) -> Vec<f64> {
    if all.len() <= MAX_CANDIDATES {
        return all;
    }
    let k = all.partition_point(|&v| v < at);
    let near = k.saturating_sub(NEAR)..(k + NEAR).min(all.len());
    let spread = MAX_CANDIDATES - near.len();
    let step = all.len() as f64 / spread as f64;
    let mut keep: Vec<usize> = (0..spread)
        .map(|i| ((i as f64 + 0.5) * step) as usize)
        .chain(near)
        .collect();
    keep.sort_unstable();
    keep.dedup();
    keep.into_iter().map(|i| all[i]).collect()
}

fn residuals_at(obj: &dyn Residuals, z: &[f64]) -> Option<Vec<f64>> {
    let mut r = vec![0.0; obj.n_res()];
    obj.eval(z, &mut r).ok()?;
    Some(r)
}

/// One Gauss-Seidel pass from `(z, r)`: each column in turn goes to its cheapest candidate
/// when that gains more than `min_gain`. Returns the point, its residuals, the moves and the
/// evaluations.
fn scan(
    obj: &dyn Residuals,
    (mut z, mut r): (Vec<f64>, Vec<f64>),
    cols: &[Column],
    min_gain: f64,
) -> (Vec<f64>, Vec<f64>, usize, usize) {
    let (mut moves, mut evaluations) = (0, 0);
    let mut now = sum_sq(&r);
    for col in cols {
        let trial = |v: f64| {
            let mut zc = z.clone();
            zc[col.j] = v;
            zc
        };
        let costs: Vec<Option<f64>> = col
            .candidates
            .par_iter()
            .map(|&v| residuals_at(obj, &trial(v)).map(|r| sum_sq(&r)))
            .collect();
        evaluations += costs.len();
        // the first of equal costs: deterministic whatever the threads did
        let best = costs
            .iter()
            .enumerate()
            .filter_map(|(k, c)| c.map(|c| (k, c)))
            .fold(None, |acc: Option<(usize, f64)>, (k, c)| match acc {
                Some((_, b)) if b <= c => acc,
                _ => Some((k, c)),
            });
        let Some((k, c)) = best else { continue };
        if c < now - min_gain {
            let zc = trial(col.candidates[k]);
            evaluations += 1;
            if let Some(rc) = residuals_at(obj, &zc) {
                now = sum_sq(&rc);
                (z, r) = (zc, rc);
                moves += 1;
            }
        }
    }
    (z, r, moves, evaluations)
}

/// The box of a local run from `z`: `space` with each plateau column held to its plateau,
/// where the cost is smooth.
fn plateau_box(space: &Space, cols: &[Column], z: &[f64]) -> Space {
    let mut b = space.clone();
    for c in cols {
        (b.lo[c.j], b.hi[c.j]) = c.interval(z[c.j], space.lo[c.j], space.hi[c.j]);
    }
    b
}

/// Pairs of plateau columns with the same breakpoints: their steps sit at the same values, so
/// exchanging their values leaves the step part of the cost as it is (a 4-way valve's `x_PA`
/// and `x_BT` both step the blocked-load pressure where the spool reaches them). A coordinate
/// scan cannot find such an exchange (moving one alone merges two steps); a local run after
/// it, which lets the smooth part and the parameters that go with each follow, shows whether
/// it is better.
fn twins(cols: &[Column]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for (i, a) in cols.iter().enumerate() {
        for b in &cols[i + 1..] {
            if a.breakpoints == b.breakpoints {
                out.push((a.j, b.j));
            }
        }
    }
    out
}

/// A local run from `z0` (module docs): plain LM ([`lm::minimize_observed`]), then, when
/// `obj` has plateau coordinates where it ends, rounds of scan, held local run and twin
/// exchanges, at most `rounds.max` of them, while each lowers the cost. Without plateau
/// coordinates the outcome is the plain run's, bit for bit; with them it carries the
/// rounds' work and their summary, and its cost is never above the plain run's.
pub(crate) fn minimize_observed(
    obj: &dyn Residuals,
    space: &Space,
    z0: &[f64],
    opts: &LmOptions,
    rounds: Rounds,
    on_iteration: &dyn Fn(),
) -> Result<LmOutcome, EvalError> {
    let fixed = vec![false; z0.len()];
    // the plain run first: it brings the smooth parameters near their values, without which
    // the scan would rank plateaus by the smooth part's misfit
    let first = lm::minimize_observed(obj, space, z0, &fixed, opts, on_iteration)?;
    if !opts.plateau_rounds || rounds.max == 0 {
        return Ok(first);
    }
    let cols = obj.plateau_columns(space, &first.z);
    if cols.is_empty() {
        return Ok(first);
    }
    let keys = obj.keys();
    let mut d = Descent {
        obj,
        space,
        opts,
        probe_opts: LmOptions {
            max_iterations: opts.max_iterations.min(TWIN_PROBE_ITERATIONS),
            ..opts.clone()
        },
        fixed,
        on_iteration,
        summary: PlateauSummary {
            parameters: cols.iter().filter_map(|c| keys.get(c.j).cloned()).collect(),
            scans: 0,
            moves: 0,
            cost_before: first.cost,
            cost_after: first.cost,
            evaluations: first.evaluations,
        },
        iterations: first.iterations,
    };
    let best = d.rounds(&first, cols, rounds)?;
    let best = match best {
        Some(b) if b.cost <= first.cost => b,
        _ => first,
    };
    d.summary.cost_after = best.cost;
    Ok(LmOutcome {
        evaluations: d.summary.evaluations,
        iterations: d.iterations,
        plateaus: Some(d.summary),
        ..best
    })
}

/// The rounds of [`minimize_observed`] after its plain run, and the work they did.
struct Descent<'a> {
    obj: &'a dyn Residuals,
    space: &'a Space,
    opts: &'a LmOptions,
    /// The options of a twin exchange's probe ([`TWIN_PROBE_ITERATIONS`]).
    probe_opts: LmOptions,
    fixed: Vec<bool>,
    on_iteration: &'a dyn Fn(),
    summary: PlateauSummary,
    /// LM iterations, over every run.
    iterations: usize,
}

impl Descent<'_> {
    /// Rounds from the plain run `first` while each gains more than [`SCAN_GAIN`] residual
    /// variances; the last improving round's run (`None`: none ran).
    fn rounds(
        &mut self,
        first: &LmOutcome,
        mut cols: Vec<Column>,
        rounds: Rounds,
    ) -> Result<Option<LmOutcome>, EvalError> {
        let dof = (self.obj.n_res().saturating_sub(first.z.len())).max(1) as f64;
        let (mut z, mut r) = (first.z.clone(), first.r.clone());
        let mut best: Option<LmOutcome> = None;
        while self.summary.scans < rounds.max {
            let round_start = best.as_ref().map_or(first.cost, |b| b.cost);
            let min_gain = SCAN_GAIN * round_start / dof;
            let (zs, rs, moves, evals) = scan(self.obj, (z.clone(), r.clone()), &cols, min_gain);
            self.summary.scans += 1;
            self.summary.moves += moves;
            self.summary.evaluations += evals;
            let mut next = self.local(&zs, rs, &cols, false)?;
            if rounds.twins {
                next = self.exchange_twins(next, &cols, min_gain)?;
            }
            let gained = round_start - next.cost;
            if best.is_none() || gained > 0.0 {
                (z, r) = (next.z.clone(), next.r.clone());
                best = Some(next);
            }
            if gained <= min_gain {
                break;
            }
            cols = self.obj.plateau_columns(self.space, &z);
            if cols.is_empty() {
                break;
            }
        }
        Ok(best)
    }

    /// A local run from `(z, r)` held to the plateaus of `cols` (a twin probe's short one
    /// with `probe`), counted.
    fn local(
        &mut self,
        z: &[f64],
        r: Vec<f64>,
        cols: &[Column],
        probe: bool,
    ) -> Result<LmOutcome, EvalError> {
        let held = plateau_box(self.space, cols, z);
        let opts = if probe { &self.probe_opts } else { self.opts };
        let out = lm::minimize_observed_from(
            self.obj,
            &held,
            z,
            r,
            &self.fixed,
            opts,
            self.on_iteration,
        )?;
        self.summary.evaluations += out.evaluations;
        self.iterations += out.iterations;
        Ok(out)
    }

    /// `next`, or the better run after exchanging a pair of twin columns ([`twins`]): each
    /// exchange is probed with a short held run and run on only when the probe already gains.
    fn exchange_twins(
        &mut self,
        mut next: LmOutcome,
        cols: &[Column],
        min_gain: f64,
    ) -> Result<LmOutcome, EvalError> {
        for (a, b) in twins(cols) {
            let mut zt = next.z.clone();
            zt.swap(a, b);
            let Some(rt) = residuals_at(self.obj, &zt) else {
                continue;
            };
            self.summary.evaluations += 1;
            let probe = self.local(&zt, rt, cols, true)?;
            if probe.cost >= next.cost - min_gain {
                continue;
            }
            let swapped = self.local(&probe.z, probe.r, cols, false)?;
            if swapped.cost < next.cost - min_gain {
                self.summary.moves += 1;
                next = swapped;
            }
        }
        Ok(next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::{fit, FitOptions};
    use crate::params::{ParamSet, ParamSpec};
    use crate::problem::{Plateaus, Problem};

    /// Two steps, at `a` and at `b`, seen on a grid of rows (`x = -1, -0.9, .., 1`), with
    /// truth `a = 0.35`, `b = -0.45`: the step rows cannot tell `a` from `b`; two weak smooth
    /// residuals can (they want `a` near 0.2 and `b` near -0.3, so the step rows decide the
    /// plateaus and the smooth ones the assignment).
    struct Stairs {
        declare: bool,
    }

    fn grid() -> Vec<f64> {
        (0..21).map(|k| -1.0 + 0.1 * k as f64).collect()
    }

    impl Problem for Stairs {
        fn n_residuals(&self) -> usize {
            23
        }
        fn residuals(&self, th: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
            let step = |x: f64, at: f64| if x > at { 1.0 } else { 0.0 };
            for (k, x) in grid().into_iter().enumerate() {
                let y = step(x, 0.35) + step(x, -0.45);
                out[k] = (step(x, th[0]) + step(x, th[1]) - y) / 0.1;
            }
            out[21] = th[0] - 0.2;
            out[22] = th[1] + 0.3;
            Ok(())
        }
        fn plateaus(&self, _theta: &[f64]) -> Vec<Plateaus> {
            if !self.declare {
                return Vec::new();
            }
            (0..2)
                .map(|col| Plateaus {
                    col,
                    breakpoints: grid(),
                })
                .collect()
        }
    }

    fn fit_stairs(declare: bool, start: [f64; 2]) -> crate::fit::FitResult {
        let set = ParamSet::new(vec![
            ParamSpec::bounded("a", start[0], -2.0, 2.0),
            ParamSpec::bounded("b", start[1], -2.0, 2.0),
        ])
        .unwrap();
        let mut opts = FitOptions::default();
        opts.profile.enabled = false;
        fit(&Stairs { declare }, &set, &opts).unwrap()
    }

    #[test]
    fn a_scan_finds_the_plateaus_a_local_run_cannot_see() {
        // from far off: the local run follows the smooth residuals only and stops between
        // the steps; the scan puts each step on its plateau
        let blind = fit_stairs(false, [-0.95, 0.95]);
        assert!(blind.cost > 100.0, "cost {}", blind.cost);
        let r = fit_stairs(true, [-0.95, 0.95]);
        let (a, b) = (r.parameters["a"], r.parameters["b"]);
        assert!(
            (0.3..0.4).contains(&a) && (-0.5..-0.4).contains(&b),
            "a {a}, b {b}"
        );
        let pl = r.plateaus.as_ref().unwrap();
        assert_eq!(pl.parameters, vec!["a".to_string(), "b".to_string()]);
        assert!(pl.moves > 0 && pl.cost_after < 0.1 && pl.cost_before > 100.0);
    }

    #[test]
    fn twin_steps_are_exchanged_when_the_smooth_part_prefers_it() {
        // on the right plateaus but the wrong way round: no step cost, the smooth part 0.845;
        // no single-coordinate move helps, the exchange gives 0.045
        let blind = fit_stairs(false, [-0.45, 0.35]);
        assert!((-0.5..-0.4).contains(&blind.parameters["a"]));
        let r = fit_stairs(true, [-0.45, 0.35]);
        let (a, b) = (r.parameters["a"], r.parameters["b"]);
        assert!(
            (0.3..0.4).contains(&a) && (-0.5..-0.4).contains(&b),
            "a {a}, b {b}"
        );
        // held to its plateau, each ends at the plateau's end nearest the smooth optimum
        assert!(
            (a - 0.3).abs() < 1e-3 && (b + 0.4).abs() < 1e-3,
            "a {a}, b {b}"
        );
    }

    #[test]
    fn representatives_sit_inside_each_plateau_and_beyond_the_ends() {
        let r = representatives(&[3.0, 1.0, 2.0, 2.0, f64::NAN], -10.0, 10.0);
        assert_eq!(r, vec![0.5, 1.5, 2.5, 3.5]);
        // the box cuts the outer ones
        assert_eq!(representatives(&[1.0, 2.0, 3.0], 1.0, 3.0), vec![1.5, 2.5]);
        // one breakpoint: no gap to measure the outer plateaus by
        assert!(representatives(&[1.0], -1.0, 3.0).is_empty());
    }

    #[test]
    fn a_long_candidate_list_is_thinned_around_the_current_value() {
        let all: Vec<f64> = (0..1000).map(|k| k as f64).collect();
        let t = thin(all.clone(), 500.2);
        assert!(t.len() <= MAX_CANDIDATES && t.windows(2).all(|w| w[0] < w[1]));
        // every plateau within NEAR of the current value, and both ends of the range covered
        assert!((477..525).all(|k| t.contains(&(k as f64))));
        assert!(t[0] <= 11.0 && *t.last().unwrap() >= 989.0);
        assert_eq!(thin(all[..50].to_vec(), 3.0), all[..50].to_vec());
    }
}
