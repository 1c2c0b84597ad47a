//! The robust search: a seeded random screen of the command box, argmin's Nelder-Mead from the
//! best screened points (bounds by a logistic transform), then a polish on the sample grid.
//!
//! Objective, per command: the worst case over the draws of the seating velocity, each draw
//! penalised when it breaks a constraint (closing time over `T`, no seat contact, re-opening
//! or a second impact, full lift not held), plus 5 % of the mean as a tie-break so that among
//! commands with the same worst draw the one that is softer on the others wins. The objective
//! has switches and events in it and is piecewise constant in the switch times, hence a
//! derivative-free method.

use std::sync::atomic::{AtomicUsize, Ordering};

use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use nalgebra::DVector;
use rayon::prelude::*;
use serde::Serialize;

use crate::command::{quantise_level, ClosingCommand, Step};
use crate::plant::{Outcome, Plant};
use crate::DesignError;

/// What the search may choose and how hard it looks.
#[derive(Debug, Clone, PartialEq)]
pub struct DesignSpec {
    /// Closing edge to first seat contact, at most [s].
    pub max_closing_time_s: f64,
    /// Level of the first step (full return) [V].
    pub fast_v: f64,
    /// Range of the braking level [V].
    pub brake_v: (f64, f64),
    /// Range of the landing and hold level [V].
    pub hold_v: (f64, f64),
    /// Random commands screened before the local searches.
    pub screen: usize,
    /// Nelder-Mead searches, from the best screened commands.
    pub starts: usize,
    /// Iterations of each Nelder-Mead search.
    pub max_iters: u64,
    /// Rounds of the grid polish.
    pub polish_rounds: usize,
    pub seed: u64,
    /// Simulated past `max_closing_time_s` to see late seating and re-opening [s].
    pub settle_s: f64,
    /// The search holds every draw this much inside the limit [s]: a guard for what the draws
    /// do not cover (the plant is not the model).
    pub closing_margin_s: f64,
}

impl DesignSpec {
    /// Defaults for a limit `t_max_s` and a +-10 V amplifier.
    pub fn new(t_max_s: f64) -> Self {
        DesignSpec {
            max_closing_time_s: t_max_s,
            fast_v: -10.0,
            brake_v: (-10.0, 10.0),
            hold_v: (-10.0, 0.0),
            screen: 96,
            starts: 4,
            max_iters: 120,
            polish_rounds: 30,
            seed: 1,
            settle_s: 3e-3,
            closing_margin_s: 1e-4,
        }
    }

    fn window_s(&self) -> f64 {
        self.max_closing_time_s + self.settle_s
    }

    /// The closing time the search allows a draw.
    pub fn search_limit_s(&self) -> f64 {
        self.max_closing_time_s - self.closing_margin_s
    }
}

/// The worst and the nominal result of a command over a set of draws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Score {
    pub cost: f64,
    /// Every draw seats within the search's limit, holds the lift and does not re-open.
    pub feasible: bool,
    pub worst_seating_velocity_m_s: Option<f64>,
    pub worst_closing_time_s: Option<f64>,
}

/// A designed command with its score on the draws it was designed for.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Design {
    pub command: ClosingCommand,
    pub score: Score,
    pub evaluations: usize,
}

/// Penalty of a draw that lost the full lift before the closing edge [m/s].
const PENALTY_LIFT: f64 = 100.0;
/// Penalty of a draw that did not seat in the window, plus as much per stroke left [m/s].
const PENALTY_UNSEATED: f64 = 10.0;
/// Penalty of closing later than the limit [m/s], plus as much per relative excess times
/// [`PENALTY_LATE`]: the step keeps the search off the wrong side of the limit.
const PENALTY_LATE_STEP: f64 = 1.0;
/// Penalty per closing time over the limit, relative to the limit [m/s].
const PENALTY_LATE: f64 = 20.0;
/// Penalty of re-opening or a second impact [m/s].
const PENALTY_REOPEN: f64 = 5.0;
/// Weight of the mean in the objective (tie-break).
const MEAN_WEIGHT: f64 = 0.05;

/// The cost of one draw's outcome (m/s, the seating velocity when every constraint holds).
pub fn draw_cost(o: &Outcome, t_max_s: f64) -> f64 {
    if !o.lift_held {
        return PENALTY_LIFT;
    }
    match (o.closing_time_s, o.seating_velocity_m_s) {
        (Some(ct), Some(v)) => {
            let late = if ct > t_max_s {
                PENALTY_LATE_STEP + PENALTY_LATE * (ct - t_max_s) / t_max_s
            } else {
                0.0
            };
            v + late + if o.reopened { PENALTY_REOPEN } else { 0.0 }
        }
        _ => PENALTY_UNSEATED * (1.0 + o.remaining),
    }
}

/// Whether an outcome meets every constraint.
pub fn meets(o: &Outcome, t_max_s: f64) -> bool {
    o.lift_held && !o.reopened && o.closing_time_s.is_some_and(|ct| ct <= t_max_s)
}

/// Scores `cmd` over `draws` of `plant` against the search's limit (the margin inside `T`), in
/// parallel; the result does not depend on the order.
pub fn score<P: Plant>(
    plant: &P,
    draws: &[usize],
    cmd: &ClosingCommand,
    spec: &DesignSpec,
) -> Result<Score, DesignError> {
    let outs: Vec<Outcome> = draws
        .par_iter()
        .map(|&d| plant.outcome(cmd, d, spec.window_s()))
        .collect::<Result<_, _>>()?;
    let t = spec.search_limit_s();
    let costs: Vec<f64> = outs.iter().map(|o| draw_cost(o, t)).collect();
    let worst = costs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mean = costs.iter().sum::<f64>() / costs.len().max(1) as f64;
    let opt_max = |f: &dyn Fn(&Outcome) -> Option<f64>| {
        outs.iter()
            .map(f)
            .try_fold(f64::NEG_INFINITY, |a, v| v.map(|v| a.max(v)))
    };
    Ok(Score {
        cost: worst + MEAN_WEIGHT * mean,
        feasible: outs.iter().all(|o| meets(o, t)),
        worst_seating_velocity_m_s: opt_max(&|o| o.seating_velocity_m_s),
        worst_closing_time_s: opt_max(&|o| o.closing_time_s),
    })
}

/// The command of a point of the unit box `[0, 1]^4`: fast-step duration, braking level,
/// braking duration, hold level; durations up to the limit, on the grid.
pub fn command_of(x: &[f64], spec: &DesignSpec, dt_s: f64) -> ClosingCommand {
    let c = |v: f64| v.clamp(0.0, 1.0);
    let n_max = (spec.max_closing_time_s / dt_s).round();
    let lerp = |(lo, hi): (f64, f64), v: f64| lo + c(v) * (hi - lo);
    ClosingCommand {
        steps: vec![
            Step {
                samples: (c(x[0]) * n_max).round() as usize,
                level_v: quantise_level(spec.fast_v),
            },
            Step {
                samples: (c(x[2]) * n_max).round() as usize,
                level_v: quantise_level(lerp(spec.brake_v, x[1])),
            },
        ],
        hold_v: quantise_level(lerp(spec.hold_v, x[3])),
    }
}

fn logistic(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

fn logit(x: f64) -> f64 {
    let x = x.clamp(1e-4, 1.0 - 1e-4);
    (x / (1.0 - x)).ln()
}

/// The Nelder-Mead problem: cost of the command of `logistic(z)`.
struct Problem<'a, P: Plant> {
    plant: &'a P,
    draws: &'a [usize],
    spec: &'a DesignSpec,
    evals: &'a AtomicUsize,
}

impl<P: Plant> CostFunction for Problem<'_, P> {
    type Param = DVector<f64>;
    type Output = f64;

    fn cost(&self, z: &Self::Param) -> Result<f64, argmin::core::Error> {
        let x: Vec<f64> = z.iter().map(|v| logistic(*v)).collect();
        let cmd = command_of(&x, self.spec, self.plant.dt_s());
        self.evals.fetch_add(1, Ordering::Relaxed);
        score(self.plant, self.draws, &cmd, self.spec)
            .map(|s| s.cost)
            .map_err(|e| argmin::core::Error::msg(e.to_string()))
    }
}

/// Checks that the limit can be met at all: the fastest command (the full-return level from
/// the edge) must seat within it on the nominal draw.
pub fn check_reachable<P: Plant>(plant: &P, spec: &DesignSpec) -> Result<f64, DesignError> {
    let t = spec.max_closing_time_s;
    if !(t.is_finite() && t > 0.0) {
        return Err(DesignError::BadInput(format!(
            "the closing-time limit {t} s must be a positive number"
        )));
    }
    let fastest = ClosingCommand::constant(quantise_level(spec.fast_v));
    let o = plant.outcome(&fastest, 0, spec.window_s())?;
    if !o.lift_held {
        return Err(DesignError::BadInput(
            "the model does not reach and hold full lift with the recorded opening".into(),
        ));
    }
    match o.closing_time_s {
        Some(ct) if ct <= t => Ok(ct),
        Some(ct) => Err(DesignError::BadInput(format!(
            "a closing time of at most {:.3} ms is shorter than physically possible: the \
             fastest closing (full return, {} V from the edge) takes {:.3} ms on the model",
            t * 1e3,
            spec.fast_v,
            ct * 1e3
        ))),
        None => Err(DesignError::BadInput(format!(
            "a closing time of at most {:.3} ms is shorter than physically possible: the \
             valve does not seat within it even at full return ({} V)",
            t * 1e3,
            spec.fast_v
        ))),
    }
}

/// The point of the unit box of a command (the inverse of [`command_of`], clamped).
pub fn point_of(c: &ClosingCommand, spec: &DesignSpec, dt_s: f64) -> Vec<f64> {
    let n_max = (spec.max_closing_time_s / dt_s).round().max(1.0);
    let frac = |(lo, hi): (f64, f64), v: f64| {
        if hi > lo {
            (v - lo) / (hi - lo)
        } else {
            0.5
        }
    };
    let step = |i: usize| c.steps.get(i).copied();
    let x = [
        step(0).map_or(0.0, |s| s.samples as f64 / n_max),
        step(1).map_or(0.5, |s| frac(spec.brake_v, s.level_v)),
        step(1).map_or(0.0, |s| s.samples as f64 / n_max),
        frac(spec.hold_v, c.hold_v),
    ];
    x.iter().map(|v| v.clamp(0.0, 1.0)).collect()
}

/// Designs the closing command of `plant` over `draws` (indices; `[0]` is the nominal design).
pub fn optimise<P: Plant>(
    plant: &P,
    draws: &[usize],
    spec: &DesignSpec,
) -> Result<Design, DesignError> {
    optimise_from(plant, draws, spec, &[])
}

/// [`optimise`] with further starting commands (a nominal design to make robust, the design
/// of a neighbouring limit), each searched from besides the best screened ones.
pub fn optimise_from<P: Plant>(
    plant: &P,
    draws: &[usize],
    spec: &DesignSpec,
    seeds: &[ClosingCommand],
) -> Result<Design, DesignError> {
    check_reachable(plant, spec)?;
    let evals = AtomicUsize::new(0);
    let dt = plant.dt_s();
    // 1. seeded screen of the unit box
    let mut rng = ehva_estimate::rng::Rng::seed(spec.seed);
    let points: Vec<Vec<f64>> = (0..spec.screen.max(spec.starts))
        .map(|_| (0..4).map(|_| rng.uniform()).collect())
        .collect();
    let screened: Vec<(f64, Vec<f64>)> = points
        .into_par_iter()
        .map(|x| {
            evals.fetch_add(1, Ordering::Relaxed);
            score(plant, draws, &command_of(&x, spec, dt), spec).map(|s| (s.cost, x))
        })
        .collect::<Result<_, _>>()?;
    let mut ranked = screened;
    ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
    // 2. Nelder-Mead from the best distinct commands
    let mut starts: Vec<Vec<f64>> = Vec::new();
    let seeded: Vec<Vec<f64>> = seeds.iter().map(|c| point_of(c, spec, dt)).collect();
    for (_, x) in &ranked {
        let cmd = command_of(x, spec, dt);
        if !starts.iter().any(|s| command_of(s, spec, dt) == cmd) {
            starts.push(x.clone());
        }
        if starts.len() == spec.starts {
            break;
        }
    }
    starts.extend(seeded);
    let problem = |_: ()| Problem {
        plant,
        draws,
        spec,
        evals: &evals,
    };
    let found: Vec<(f64, Vec<f64>)> = starts
        .par_iter()
        .map(|x0| {
            // one restart from the result: Nelder-Mead's simplex collapses early on the
            // plateaus the sample grid makes
            let (_, x1) = nelder_mead(problem(()), x0, spec.max_iters)?;
            nelder_mead(problem(()), &x1, spec.max_iters / 2 + 1)
        })
        .collect::<Result<_, _>>()?;
    let best = found
        .iter()
        .chain(ranked.iter().take(1))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, x)| command_of(x, spec, dt))
        .ok_or_else(|| DesignError::Optimiser("nothing screened".into()))?;
    // 3. polish on the grid
    let (command, score) = polish(plant, draws, spec, best, &evals)?;
    Ok(Design {
        command,
        score,
        evaluations: evals.load(Ordering::Relaxed),
    })
}

/// One Nelder-Mead search from `x0` (unit box), in the logistic transform.
fn nelder_mead<P: Plant>(
    problem: Problem<'_, P>,
    x0: &[f64],
    iters: u64,
) -> Result<(f64, Vec<f64>), DesignError> {
    let z0: Vec<f64> = x0.iter().map(|&v| logit(v)).collect();
    let mut simplex = vec![DVector::from_vec(z0.clone())];
    for i in 0..z0.len() {
        let mut z = z0.clone();
        // a step of about 0.1 of the box at the centre, away from the nearer bound
        z[i] += if x0[i] < 0.5 { 0.4 } else { -0.4 };
        simplex.push(DVector::from_vec(z));
    }
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-6)
        .map_err(|e| DesignError::Optimiser(e.to_string()))?;
    let res = Executor::new(problem, solver)
        .configure(|s| s.max_iters(iters))
        .run()
        .map_err(|e| DesignError::Optimiser(e.to_string()))?;
    let st = res.state();
    let z = st
        .get_best_param()
        .ok_or_else(|| DesignError::Optimiser("no best point".into()))?;
    Ok((st.get_best_cost(), z.iter().map(|v| logistic(*v)).collect()))
}

/// First-improvement coordinate search on the grid and the level resolution.
fn polish<P: Plant>(
    plant: &P,
    draws: &[usize],
    spec: &DesignSpec,
    start: ClosingCommand,
    evals: &AtomicUsize,
) -> Result<(ClosingCommand, Score), DesignError> {
    let mut best = start;
    let mut best_score = score(plant, draws, &best, spec)?;
    let n_max = (spec.max_closing_time_s / plant.dt_s()).round() as i64;
    for _ in 0..spec.polish_rounds {
        let mut improved = false;
        for cand in neighbours(&best, spec, n_max) {
            evals.fetch_add(1, Ordering::Relaxed);
            let s = score(plant, draws, &cand, spec)?;
            if s.cost < best_score.cost {
                best = cand;
                best_score = s;
                improved = true;
                break;
            }
        }
        if !improved {
            break;
        }
    }
    Ok((best, best_score))
}

/// Commands one move away: a step one to five samples longer or shorter, a level a little
/// higher or lower (inside the bounds).
fn neighbours(c: &ClosingCommand, spec: &DesignSpec, n_max: i64) -> Vec<ClosingCommand> {
    let mut out = Vec::new();
    for i in 0..c.steps.len() {
        for dn in [1i64, -1, 2, -2, 5, -5] {
            let n = c.steps[i].samples as i64 + dn;
            if (0..=n_max).contains(&n) {
                let mut d = c.clone();
                d.steps[i].samples = n as usize;
                out.push(d);
            }
        }
    }
    let clamp = |(lo, hi): (f64, f64), v: f64| quantise_level(v.clamp(lo, hi));
    for dv in [0.01, -0.01, 0.05, -0.05, 0.2, -0.2] {
        if c.steps.len() > 1 {
            let mut d = c.clone();
            d.steps[1].level_v = clamp(spec.brake_v, d.steps[1].level_v + dv);
            if d != *c {
                out.push(d);
            }
        }
        let mut d = c.clone();
        d.hold_v = clamp(spec.hold_v, d.hold_v + dv);
        if d != *c {
            out.push(d);
        }
    }
    out
}

#[cfg(test)]
#[path = "search_tests.rs"]
mod tests;
