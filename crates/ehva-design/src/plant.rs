//! What a closing command does: the [`Plant`] seam (the lift model of a dataset run, or a toy
//! with a closed-form answer in the tests) and the seeded parameter draws from a fit's
//! uncertainty.

use std::collections::BTreeMap;

use ehva_data::{DeviceKind, Run, TestKind};
use ehva_estimate::rng::Rng;
use ehva_model::runmodel::{self, Model};
use ehva_sim::drive::{EventKind, LiftOutput, LiftRun, SimOptions};
use ehva_sim::{EffectSet, Input, Params, ServovalveModel};

use crate::command::{breakpoints_of, ClosingCommand, Zoh};
use crate::DesignError;

/// What one command did on one parameter draw, from the closing edge on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Closing edge to the first seat contact [s]; `None` when the valve did not seat within
    /// the simulated window.
    pub closing_time_s: Option<f64>,
    /// Valve speed at the first seat contact [m/s], positive.
    pub seating_velocity_m_s: Option<f64>,
    /// Full lift reached and held until the closing edge.
    pub lift_held: bool,
    /// The valve left the seat again, or struck it a second time, after the first contact.
    pub reopened: bool,
    /// Lift left at the end of the window as a fraction of the stroke (0 when seated).
    pub remaining: f64,
}

/// A plant the search can play a closing command on, per parameter draw.
pub trait Plant: Sync {
    /// Number of parameter draws (draw 0 is the nominal model).
    fn n_draws(&self) -> usize;
    /// Sample interval of the command grid [s].
    fn dt_s(&self) -> f64;
    /// Plays `cmd` on draw `draw`, judging `window_s` after the closing edge.
    fn outcome(
        &self,
        cmd: &ClosingCommand,
        draw: usize,
        window_s: f64,
    ) -> Result<Outcome, DesignError>;
}

/// Standard deviations of parameters (SI), from a fit's `[stderr]` or, where a symbol has
/// none, its `[ci95]` half-width / 1.96.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Uncertainty {
    pub sd: BTreeMap<String, f64>,
}

impl Uncertainty {
    /// From a fit's tables; later sources do not override a symbol already given.
    pub fn add_tables(
        &mut self,
        stderr: &BTreeMap<String, f64>,
        ci95: &BTreeMap<String, (f64, f64)>,
    ) {
        for (k, v) in stderr {
            if v.is_finite() && *v > 0.0 {
                self.sd.entry(k.clone()).or_insert(*v);
            }
        }
        for (k, (lo, hi)) in ci95 {
            let half = 0.5 * (hi - lo) / 1.96;
            if half.is_finite() && half > 0.0 {
                self.sd.entry(k.clone()).or_insert(half);
            }
        }
    }

    /// The standard deviations scaled by `scale`, each at least `floor_rel` of `|value|` in
    /// `base`: the fit's statistics know nothing of model error, so a design meant for a
    /// real plant asks for a floor.
    pub fn widened(&self, base: &Params, scale: f64, floor_rel: f64) -> Uncertainty {
        let sd = self
            .sd
            .iter()
            .map(|(k, s)| {
                let x = base.get(k).unwrap_or(0.0).abs();
                (k.clone(), (s * scale).max(floor_rel * x))
            })
            .collect();
        Uncertainty { sd }
    }

    /// `n` parameter sets: `base` first, then `n - 1` seeded draws. Every symbol is drawn
    /// log-normally about its value (relative sd `sd/|x|`), so positive parameters stay
    /// positive; a symbol at 0 is drawn normally and clipped at 0.
    pub fn draws(&self, base: &Params, n: usize, seed: u64) -> Result<Vec<Params>, DesignError> {
        let mut rng = Rng::seed(seed);
        let mut out = vec![base.clone()];
        for _ in 1..n {
            let mut p = base.clone();
            for (k, s) in &self.sd {
                let x0 = base.get(k).ok_or_else(|| {
                    DesignError::BadInput(format!(
                        "uncertainty of `{k}`: not a MODEL.md section 5 symbol"
                    ))
                })?;
                let z = rng.normal();
                let x = if x0 > 0.0 {
                    x0 * (z * s / x0).exp()
                } else if x0 < 0.0 {
                    x0 * (-z * s / x0).exp()
                } else {
                    (z * s).max(0.0)
                };
                p.set(k, x)
                    .map_err(|e| DesignError::BadInput(format!("draw of `{k}`: {e}")))?;
            }
            out.push(p);
        }
        Ok(out)
    }
}

/// One lift run as a design problem: its grid, its recorded opening, its operating point and
/// the parameter draws it is judged on.
#[derive(Debug, Clone)]
pub struct LiftCase {
    pub id: String,
    /// The run's sample times, extended at the same interval to at least `t_end_s`.
    pub grid: Vec<f64>,
    pub dt_s: f64,
    /// Index in `grid` of the closing edge (the first sample of the closing level).
    pub i_close: usize,
    /// The recorded command before the closing edge (zero-order hold breakpoints).
    pub opening: Vec<(f64, f64)>,
    /// The recorded closing level (mode A or B of the dataset).
    pub recorded_closing_v: f64,
    pub supply_pressure_pa: f64,
    pub tank_pressure_pa: f64,
    pub spring_preload_n: Option<f64>,
    pub pa0_pa: f64,
    /// Parameters per draw, the run's overrides applied (draw 0 nominal).
    pub params: Vec<Params>,
    pub effects: EffectSet,
    pub servovalve: ServovalveModel,
    pub sim: SimOptions,
    /// The run's conditions and overrides (its table dropped), for [`LiftCase::with_draws`].
    run: Run,
}

/// Relative deviation from a uniform grid the design accepts.
const GRID_TOL: f64 = 1e-6;

impl LiftCase {
    /// The design problem of `run` (a voltage-driven lift trace) for parameter sets `draws`
    /// (draw 0 nominal; the run's `spring_preload_N` and `[run.params]` are applied here).
    /// The grid is extended to at least `min_after_close_s` after the closing edge.
    pub fn new(
        model: &Model,
        draws: &[Params],
        kind: DeviceKind,
        run: &Run,
        min_after_close_s: f64,
    ) -> Result<Self, DesignError> {
        let bad = |m: String| DesignError::BadInput(format!("run `{}`: {m}", run.id));
        if kind != DeviceKind::ValveDrive || run.test != TestKind::LiftTrace {
            return Err(bad("not a valve_drive lift_trace run".into()));
        }
        if run.table.get("pcyl_Pa").is_some() {
            return Err(bad(
                "has a `pcyl_Pa` column: the design holds the cylinder pressure at 0".into(),
            ));
        }
        let t = run
            .t_s()
            .ok_or_else(|| bad("a lift trace needs `t_s`".into()))?;
        let u = run
            .table
            .get("u_V")
            .ok_or_else(|| bad("the design needs a voltage input `u_V`".into()))?;
        if t.len() < 3 {
            return Err(bad("fewer than 3 rows".into()));
        }
        let dt_s = t[1] - t[0];
        let uniform = t
            .windows(2)
            .all(|w| ((w[1] - w[0]) - dt_s).abs() <= GRID_TOL * dt_s.abs().max(1e-12));
        if !(dt_s > 0.0 && uniform) {
            return Err(bad(
                "the design needs a uniform sample grid (the bench's DAC rate)".into(),
            ));
        }
        let i_close = closing_edge(u)
            .ok_or_else(|| bad("the command does not open and then close the valve".into()))?;
        let mut grid = t.to_vec();
        let t_end = t[i_close] + min_after_close_s;
        while *grid.last().unwrap() < t_end - 0.5 * dt_s {
            let k = grid.len() - t.len() + 1;
            grid.push(t[t.len() - 1] + k as f64 * dt_s);
        }
        let supply_pressure_pa = run
            .supply_pressure_pa()
            .ok_or_else(|| bad("needs `supply_pressure_Pa`".into()))?;
        let params = draws
            .iter()
            .map(|p| runmodel::run_params(p, run))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(LiftCase {
            id: run.id.clone(),
            opening: breakpoints_of(&t[..i_close], &u[..i_close]),
            recorded_closing_v: u[i_close],
            grid,
            dt_s,
            i_close,
            supply_pressure_pa,
            tank_pressure_pa: run.tank_pressure_pa().unwrap_or(0.0),
            spring_preload_n: run.spring_preload_n(),
            // A design starts from the chamber at tank pressure: the recorded rest pressure
            // is sensor noise about it (tens of kPa against a 6-10 MPa opening) and would
            // make runs of one operating point differ by noise alone.
            pa0_pa: run.tank_pressure_pa().unwrap_or(0.0),
            params,
            effects: model.effects,
            servovalve: model.servovalve,
            sim: model.sim,
            run: Run {
                table: Default::default(),
                ..run.clone()
            },
        })
    }

    /// The same case judged on other parameter sets (draw 0 nominal).
    pub fn with_draws(&self, draws: &[Params]) -> Result<Self, DesignError> {
        let params = draws
            .iter()
            .map(|p| runmodel::run_params(p, &self.run))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(LiftCase {
            params,
            ..self.clone()
        })
    }

    /// The closing edge [s].
    pub fn t_close(&self) -> f64 {
        self.grid[self.i_close]
    }

    /// The time of the sample `k` intervals after the closing edge (on the grid).
    pub fn time_after_close(&self, k: usize) -> f64 {
        self.grid
            .get(self.i_close + k)
            .copied()
            .unwrap_or_else(|| self.t_close() + k as f64 * self.dt_s)
    }

    /// The whole command: the recorded opening, then `cmd` from the closing edge.
    pub fn zoh(&self, cmd: &ClosingCommand) -> Zoh {
        let mut points = self.opening.clone();
        for (k, level) in cmd.switch_offsets() {
            points.push((self.time_after_close(k), level));
        }
        Zoh { points }
    }

    /// The command's rows up to `t_end_s` (the whole grid for `None`) and the simulation of
    /// draw `draw` at them.
    pub fn simulate(
        &self,
        cmd: &ClosingCommand,
        draw: usize,
        t_end_s: Option<f64>,
    ) -> Result<(Vec<f64>, Vec<f64>, LiftOutput), DesignError> {
        let n = match t_end_s {
            Some(te) => self.grid.partition_point(|&g| g <= te + 1e-12).max(2),
            None => self.grid.len(),
        };
        let (t, u) = self.zoh(cmd).rows(&self.grid[..n]);
        let lr = LiftRun {
            t_s: &t,
            input: Input::Voltage(&u),
            supply_pressure_pa: self.supply_pressure_pa,
            tank_pressure_pa: self.tank_pressure_pa,
            spring_preload_n: self.spring_preload_n,
            pcyl_pa: None,
            pa0_pa: self.pa0_pa,
        };
        let mut opts = self.sim;
        opts.servovalve = self.servovalve;
        let out = ehva_sim::drive::simulate_lift(&self.params[draw], self.effects, &lr, &opts)
            .map_err(|source| DesignError::Sim {
                run: self.id.clone(),
                source,
            })?;
        Ok((t, u, out))
    }

    /// The outcome of a simulated trace (see [`Outcome`]).
    pub fn judge(&self, out: &LiftOutput, draw: usize) -> Outcome {
        judge_lift(out, self.t_close(), self.params[draw].y_pmax)
    }
}

impl Plant for LiftCase {
    fn n_draws(&self) -> usize {
        self.params.len()
    }

    fn dt_s(&self) -> f64 {
        self.dt_s
    }

    fn outcome(
        &self,
        cmd: &ClosingCommand,
        draw: usize,
        window_s: f64,
    ) -> Result<Outcome, DesignError> {
        let (_, _, out) = self.simulate(cmd, draw, Some(self.t_close() + window_s))?;
        Ok(self.judge(&out, draw))
    }
}

/// Lift above which the valve counts as at full stroke, as a fraction of `y_pmax`.
const FULL_LIFT_FRACTION: f64 = 0.95;

/// Judges a lift trace closed at `t_close` (MODEL.md 3.2 events): first seat contact after the
/// edge, the full stroke held before it, no contact lost or made again after it.
pub fn judge_lift(out: &LiftOutput, t_close: f64, stroke_m: f64) -> Outcome {
    let seat = out
        .events
        .iter()
        .find(|e| e.kind == EventKind::Seating && e.t_s > t_close);
    let reopened = seat.is_some_and(|s| {
        out.events
            .iter()
            .any(|e| e.t_s > s.t_s && matches!(e.kind, EventKind::Opening | EventKind::Seating))
    });
    let reached_stop = out
        .events
        .iter()
        .any(|e| e.kind == EventKind::PistonStop && e.t_s < t_close);
    let k_close = out.t_s.partition_point(|&t| t < t_close).saturating_sub(1);
    let lift_held =
        reached_stop && out.y_true_m[k_close] >= FULL_LIFT_FRACTION * stroke_m && stroke_m > 0.0;
    let remaining = if seat.is_some() {
        0.0
    } else {
        (out.y_true_m.last().copied().unwrap_or(0.0) / stroke_m).clamp(0.0, 2.0)
    };
    Outcome {
        closing_time_s: seat.map(|s| s.t_s - t_close),
        seating_velocity_m_s: seat.map(|s| s.velocity_m_s.abs()),
        lift_held,
        reopened,
        remaining,
    }
}

/// The first sample of the closing level: after the input first rises half-way to its
/// maximum, the first sample back below half-way.
fn closing_edge(u: &[f64]) -> Option<usize> {
    let u0 = *u.first()?;
    let umax = u.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let half = u0 + 0.5 * (umax - u0);
    if umax <= u0 {
        return None;
    }
    let open = u.iter().position(|&v| v >= half)?;
    u[open..].iter().position(|&v| v < half).map(|k| open + k)
}
