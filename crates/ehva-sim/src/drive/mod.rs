//! The hybrid single-acting valve drive (MODEL.md 3) with the servovalve of 1.1-1.3 and every
//! dynamic effect of 4.1: [`simulate_lift`] turns a run (times, input, supply) into a lift
//! trace. The double-acting drive of 3.4 is this drive with a second chamber: [`double`].
//!
//! # Model
//! States: coil current `i` (voltage input only), spool `x, x'` (reduced, 1.2) or armature and
//! spool `phi, phi', x, x'` (two-stage, 1.3), chamber pressure `p_A`, valve `y, y'`; plus,
//! only when the effect is on and off its null, `p_Sv` (supply_dynamics), `p_V`
//! (line_dynamics), measured lift `y_m` (sensor_lag), spring node `y_sp, y_sp'`
//! (spring_surge). At most 13 states: a fixed-size stack vector.
//!
//! Modes (3.2): `seated`, `together`, `at_stop`, `separated`, with explicit release
//! conditions and located events; resets at events are the model's impacts (seat and piston
//! stop plastic; rejoin `y' <- m_v y'/m`). There is no hard stop with restitution anywhere, so
//! nothing chatters; the event count is bounded by [`MAX_EVENTS`] as a guard. With
//! `seat_compliance` the `seated` mode is replaced by a one-sided spring-damper below `y = 0`.
//!
//! # Readings of MODEL.md (also in docs/READINGS.md, "## drive")
//! - Two-stage armature drive uses `k_i (i - i_0)` (the null bias of 1.2, as
//!   `servovalve::steady_spool` does); the Coulomb term of the spool is regularised like the
//!   valve's, `F_ts tanh(x'/v_e)`. `spool_flow_force` does not apply to the two-stage model
//!   (its flow-force stiffness is intrinsic): `EffectNotApplicable`.
//! - The flow-force drop `dp_v` is taken at the valve ports (`p_Sv`, `p_V`) and clamped at 0,
//!   as in `steady_spool`.
//! - `p_min` is a non-chattering state constraint: an outflow is faded out linearly over the
//!   last 1 kPa above the floor (numerics, like `p_num`); with `line_dynamics` the same floor
//!   holds `p_V`.
//! - `line_dynamics` uses the plain `E` in the line (as written), the chamber `E_eff`.
//! - `seat_compliance`: the chamber sees `y_p = max(y, 0)` and, consistently, `y_p' = y'` only
//!   for `y > 0`. Within `together` the contact has three smooth sub-regimes (free; pressed,
//!   force `-k_st y - c_st y'`; released, `y < 0` but the damper would pull), switched at
//!   located events, so the kinks of `max(0, ...)` and `max(y, 0)` never fall inside a step.
//!   The sensor zero `y_rest` is the closed rest position with `p_A = 0` and no gas force,
//!   `(m g - F_0)/(k + k_st)`; the run starts at rest at its own initial `p_A`. Every loss and
//!   gain of seat contact is an event (`Opening`, `Seating`), so the bounces are listed.
//! - The input (and `p_cyl`) is linear between rows; the integrator stops at rows where its
//!   slope changes by more than 2 % of its span per sample and restarts with a small step; if
//!   most rows bend it a little (a noisy measured input), every row ends a step.
//! - `spring_surge` does not change `m_v` (which already holds one third of the spring): a
//!   user modelling the spring mass as the node should reduce `m_v` accordingly.
//! - A rejoin slower than `v_rest` after the impact ends at the stop (`at_stop`) rather than
//!   in `together`, the same rule the piston stop uses.
//! - The output `x_m` is the opening the edges see, `x_e = clamp(x)`.

pub mod double;
mod events;
mod model;
pub mod sens;
mod servo;
#[cfg(test)]
mod tests;

pub use crate::integrate::SolverStats;

use crate::effects::EffectSet;
use crate::integrate::{Factor, Rodas4, Step, StepError, Tolerance, Vector, NMAX};
use crate::params::Params;
use crate::{Input, ServovalveModel, SimError};
use model::{corners, Drive, InMode, Regime};

/// Guard against runaway switching (a sensible lift has a few dozen events).
pub const MAX_EVENTS: usize = 10_000;
/// First step after an event [s].
const H_AFTER_EVENT_S: f64 = 1e-6;
/// First step after a sharp input corner [s].
const H_AFTER_CORNER_S: f64 = 1e-5;

/// Guard against an integration that stalls.
pub const MAX_STEPS: usize = 2_000_000;

/// One lift run: output times (the run's rows), the input sampled at them, and conditions.
#[derive(Debug, Clone, Copy)]
pub struct LiftRun<'a> {
    /// Output times [s], strictly increasing; the simulation spans `t_s[0]..=t_s[last]`.
    pub t_s: &'a [f64],
    /// Input at `t_s`, linearly interpolated between rows.
    pub input: Input<'a>,
    pub supply_pressure_pa: f64,
    pub tank_pressure_pa: f64,
    /// Overrides `F_0` (the run's `spring_preload_N`).
    pub spring_preload_n: Option<f64>,
    /// Cylinder gas pressure at `t_s` (gas force `A_z p_cyl`); `None` = 0 (the stand).
    pub pcyl_pa: Option<&'a [f64]>,
    /// Initial `p_A` (the run's first `pA_Pa` sample, else 0).
    pub pa0_pa: f64,
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Relative tolerance of the local error.
    pub rtol: f64,
    /// Absolute tolerances are `atol_scale * rtol * scale` with the physical scale of each
    /// state: 1 mm (lifts), 1 m/s (valve speeds), 1 MPa (pressures), 10 mA (current),
    /// 0.1 mm and 0.1 m/s (spool), 1 mrad and 1 rad/s (armature).
    pub atol_scale: f64,
    pub servovalve: ServovalveModel,
    /// Largest integration step [s].
    pub max_step_s: f64,
}

impl Default for SimOptions {
    /// `rtol = 1e-5` (absolute: 10 nm, 10 um/s, 10 Pa, 0.1 uA): the lift of a 60 ms trace is
    /// then within about 0.01 um RMS of a 1e-9 reference, and halving the tolerance moves it by
    /// far less than the 0.5 um the tests allow; `max_step_s = 0.5 ms`.
    fn default() -> Self {
        SimOptions {
            rtol: 1e-5,
            atol_scale: 1.0,
            servovalve: ServovalveModel::Reduced,
            max_step_s: 5e-4,
        }
    }
}

/// The four modes of MODEL.md 3.2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// `y = 0, y' = 0` (rigid seat only).
    Seated,
    /// `0 < y < y_pmax`, piston on the stem.
    Together,
    /// `y = y_pmax, y' = 0`, piston on its stop.
    AtStop,
    /// `y > y_pmax`, piston on its stop, valve alone.
    Separated,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Seated => "seated",
            Mode::Together => "together",
            Mode::AtStop => "at_stop",
            Mode::Separated => "separated",
        }
    }
}

/// What happened at an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EventKind {
    /// The valve leaves the seat (`seated -> together`, or seat contact lost).
    Opening,
    /// The piston reaches its stop (`together -> at_stop` or `separated`).
    PistonStop,
    /// The valve goes on alone past the stop.
    Separation,
    /// The valve returns onto the resting piston (plastic impact).
    Rejoin,
    /// Valve and piston leave the stop together (`at_stop -> together`).
    StopRelease,
    /// The valve reaches the seat (`together -> seated`, or seat contact made).
    Seating,
}

/// A located event; `velocity_m_s` is the valve velocity just before it (positive = opening).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    pub t_s: f64,
    pub kind: EventKind,
    pub velocity_m_s: f64,
}

/// A simulated lift trace at the run's rows.
#[derive(Debug, Clone, PartialEq)]
pub struct LiftOutput {
    pub t_s: Vec<f64>,
    /// Measured lift: through `sensor_lag`, zeroed at `y_rest` (seat_compliance).
    pub y_m: Vec<f64>,
    /// True valve position `y`.
    pub y_true_m: Vec<f64>,
    pub v_m_s: Vec<f64>,
    pub pa_pa: Vec<f64>,
    /// Chamber B pressure of the double-acting drive (MODEL.md 3.4); empty for the
    /// single-acting drive.
    pub pb_pa: Vec<f64>,
    /// Coil current (the state, or the given current input).
    pub i_a: Vec<f64>,
    /// Spool opening seen by the edges, `x_e`.
    pub x_m: Vec<f64>,
    pub mode: Vec<Mode>,
    pub events: Vec<Event>,
    pub stats: SolverStats,
    /// Sensor zero: closed rest position (0 for a rigid seat).
    pub y_rest_m: f64,
}

impl LiftOutput {
    /// The first event of `kind`.
    pub fn first_event(&self, kind: EventKind) -> Option<&Event> {
        self.events.iter().find(|e| e.kind == kind)
    }
}

pub(crate) fn validate(run: &LiftRun, opts: &SimOptions) -> Result<(), SimError> {
    let t = run.t_s;
    if t.len() < 2 {
        return Err(SimError::InvalidInput(format!(
            "a lift run needs at least 2 rows, got {}",
            t.len()
        )));
    }
    for (k, w) in t.windows(2).enumerate() {
        if !w[0].is_finite() || !w[1].is_finite() || w[1] <= w[0] {
            return Err(SimError::InvalidInput(format!(
                "t_s must be finite and strictly increasing (row {})",
                k + 1
            )));
        }
    }
    let check = |name: &str, v: &[f64]| -> Result<(), SimError> {
        if v.len() != t.len() {
            return Err(SimError::InvalidInput(format!(
                "{name} has {} rows, t_s has {}",
                v.len(),
                t.len()
            )));
        }
        if let Some(k) = v.iter().position(|x| !x.is_finite()) {
            return Err(SimError::InvalidInput(format!(
                "{name} is not finite at row {k}"
            )));
        }
        Ok(())
    };
    check(
        match run.input {
            Input::Voltage(_) => "u_V",
            Input::Current(_) => "i_A",
        },
        run.input.samples(),
    )?;
    if let Some(pc) = run.pcyl_pa {
        check("pcyl_Pa", pc)?;
    }
    for (name, v) in [
        ("supply_pressure_Pa", run.supply_pressure_pa),
        ("tank_pressure_Pa", run.tank_pressure_pa),
        ("pA0_Pa", run.pa0_pa),
    ] {
        if !v.is_finite() {
            return Err(SimError::InvalidInput(format!(
                "{name} = {v} is not finite"
            )));
        }
    }
    let ok = opts.rtol > 0.0 && opts.rtol < 1.0 && opts.atol_scale > 0.0 && opts.max_step_s > 0.0;
    if !ok {
        return Err(SimError::InvalidInput(format!(
            "solver options need 0 < rtol < 1, atol_scale > 0, max_step_s > 0 (got {opts:?})"
        )));
    }
    if !opts.atol_scale.is_finite() || !opts.max_step_s.is_finite() {
        return Err(SimError::InvalidInput(format!(
            "solver options must be finite (got {opts:?})"
        )));
    }
    Ok(())
}

/// Simulates one lift run (MODEL.md 3 with the effects of 4.1; static-only effects are
/// refused with [`SimError::EffectNotApplicable`]).
pub fn simulate_lift(
    p: &Params,
    effects: EffectSet,
    run: &LiftRun,
    opts: &SimOptions,
) -> Result<LiftOutput, SimError> {
    validate(run, opts)?;
    let drive = Drive::new(p, effects, run, opts)?;
    let s0 = drive.initial_state(p, run.t_s[0]);
    let mode = if drive.rigid_seat() {
        Mode::Seated
    } else {
        Mode::Together
    };
    integrate_run(&drive, run, opts, s0, mode)
}

/// What follows the nominal integration step by step (the forward sensitivities of
/// [`sens`]); `()` follows nothing, and then the loop is the nominal one, bit for bit. The
/// hooks see every accepted step, every recorded row, every event and every projection.
pub(crate) trait Tracker {
    /// Whether the tracker runs (the stepper then keeps its factorisations).
    const ON: bool;
    /// At the start, after the entry rules: state `s` in regime `r` at `t`.
    fn start(&mut self, d: &Drive, r: Regime, t: f64, s: &Vector) -> Result<(), SimError>;
    /// After each accepted step in regime `r` (its factorisation in `f`).
    fn step(&mut self, d: &Drive, r: Regime, step: &Step, f: &Factor);
    /// A recorded row at `t` (state `st`, pinned to `mode`).
    fn record(&mut self, d: &Drive, t: f64, mode: Mode, st: &Vector);
    /// The step ended without an event.
    fn advance(&mut self);
    /// An event of `tr` at `te`: state `minus` in regime `r0` before, `plus` in `r1` after.
    #[allow(clippy::too_many_arguments)]
    fn event(
        &mut self,
        d: &Drive,
        tr: events::Trigger,
        te: f64,
        r0: Regime,
        minus: &Vector,
        r1: Regime,
        plus: &Vector,
    ) -> Result<(), SimError>;
    /// After the pin of the resting modes and the vapour-floor projection of the state `s`
    /// (`floored`: `p_A` was lifted onto the floor).
    fn project(&mut self, d: &Drive, mode: Mode, s: &Vector, floored: bool);
}

impl Tracker for () {
    const ON: bool = false;
    fn start(&mut self, _: &Drive, _: Regime, _: f64, _: &Vector) -> Result<(), SimError> {
        Ok(())
    }
    fn step(&mut self, _: &Drive, _: Regime, _: &Step, _: &Factor) {}
    fn record(&mut self, _: &Drive, _: f64, _: Mode, _: &Vector) {}
    fn advance(&mut self) {}
    fn event(
        &mut self,
        _: &Drive,
        _: events::Trigger,
        _: f64,
        _: Regime,
        _: &Vector,
        _: Regime,
        _: &Vector,
    ) -> Result<(), SimError> {
        Ok(())
    }
    fn project(&mut self, _: &Drive, _: Mode, _: &Vector, _: bool) {}
}

/// Integrates from a given state and mode (tests start free oscillations this way).
pub(crate) fn integrate_run(
    drive: &Drive,
    run: &LiftRun,
    opts: &SimOptions,
    s: crate::integrate::Vector,
    mode: Mode,
) -> Result<LiftOutput, SimError> {
    integrate_tracked(drive, run, opts, s, mode, &mut ())
}

/// [`integrate_run`] followed by `tracker`.
pub(crate) fn integrate_tracked<T: Tracker>(
    drive: &Drive,
    run: &LiftRun,
    opts: &SimOptions,
    mut s: crate::integrate::Vector,
    mode: Mode,
    tracker: &mut T,
) -> Result<LiftOutput, SimError> {
    let t_s = run.t_s;
    let n_out = t_s.len();
    let (t_start, t_end) = (t_s[0], t_s[n_out - 1]);
    let (bps, rough) = stop_points(run);
    let mut out = empty_output(drive, t_s);
    let mut regime = start_run(drive, mode, t_start, &mut s, &mut out, tracker)?;
    let mut next_out = 1;

    let tol = tolerance(drive, opts, t_end);
    let mut stepper = Rodas4::new(1e-6_f64.min(opts.max_step_s));
    if T::ON {
        stepper.keep_factor();
    }
    let mut t = t_start;
    let mut bp = 0;
    let mut row = 1;
    let mut fired = None;
    let mut same_time_events = 0usize;

    while t < t_end {
        if stepper.stats.steps >= MAX_STEPS {
            return Err(SimError::Integration {
                t_s: t,
                reason: format!("more than {MAX_STEPS} steps"),
            });
        }
        // Limits closer than `near` count as reached (an event may land a hair before one).
        let near = tol.h_min * 100.0;
        let mut t_limit = next_limit(&bps, &mut bp, t + near, t_end);
        if rough {
            t_limit = next_row_limit(t_s, &mut row, t + near, t_limit);
        }
        if t_end - t <= near {
            break;
        }
        let sys = InMode { drive, regime };
        let mode = regime.mode;
        let step = stepper
            .step(&sys, t, &s, t_limit, &tol)
            .map_err(|e| step_error(e, mode))?;
        if bp < bps.len() && step.t1 == bps[bp] {
            // at a sharp input corner: the next step starts on a new slope
            stepper.h = stepper.h.min(H_AFTER_CORNER_S);
        }
        if T::ON {
            if let Some(f) = stepper.factor() {
                tracker.step(drive, regime, &step, f);
            }
        }
        let hit = events::detect(drive, regime, &step, fired);
        let t_seg = hit.map_or(step.t1, |(_, te)| te);
        next_out = record_rows(
            drive,
            &step,
            mode,
            t_s,
            (next_out, t_seg),
            &mut out,
            tracker,
        );
        match hit {
            None => {
                s = step.y1;
                t = step.t1;
                if T::ON {
                    tracker.advance();
                }
                fired = None;
                same_time_events = 0;
            }
            Some((tr, te)) => {
                step.eval(te, &mut s);
                same_time_events = if te == t { same_time_events + 1 } else { 0 };
                t = te;
                let (r0, minus) = (regime, s);
                regime = events::apply(drive, tr, te, &mut s, &mut out.events);
                if T::ON {
                    tracker.event(drive, tr, te, r0, &minus, regime, &s)?;
                }
                fired = Some(tr);
                // An impact or mode change excites the stiff pressure dynamics: restart small
                // (the controller grows the step 6x per step) rather than be rejected repeatedly.
                stepper.restart();
                stepper.h = stepper.h.min(H_AFTER_EVENT_S);
                check_settles(out.events.len(), same_time_events, t)?;
            }
        }
        let floored = pin_and_floor(drive, regime.mode, &mut s);
        if T::ON {
            tracker.project(drive, regime.mode, &s, floored);
        }
    }
    // Rows not yet recorded can only lie within `near` of the end: the state is final there.
    while next_out < n_out {
        if T::ON {
            tracker.record(drive, t_s[next_out], regime.mode, &s);
        }
        record_row(drive, &mut out, t_s[next_out], &s, regime.mode);
        next_out += 1;
    }
    out.stats = stepper.stats;
    Ok(out)
}

/// The regime the run starts in from state `s` in `mode` at `t_start` (the entry events
/// applied to `s`), with the first row recorded.
fn start_run<T: Tracker>(
    drive: &Drive,
    mode: Mode,
    t_start: f64,
    s: &mut crate::integrate::Vector,
    out: &mut LiftOutput,
    tracker: &mut T,
) -> Result<Regime, SimError> {
    let regime = Regime {
        mode,
        // only the mode `together` has a contact state to start from
        contact: match mode {
            Mode::Together => drive.contact_of(s),
            _ => model::Contact::Free,
        },
    };
    let regime = events::entry(drive, regime, t_start, s, &mut out.events);
    if T::ON {
        tracker.start(drive, regime, t_start, s)?;
        tracker.record(drive, t_start, regime.mode, s);
    }
    record_row(drive, out, t_start, s, regime.mode);
    Ok(regime)
}

/// Where the stepper must stop: the sharp corners of the input and of `p_cyl`; `true` when
/// they are rough (then at every row).
fn stop_points(run: &LiftRun) -> (Vec<f64>, bool) {
    let t_s = run.t_s;
    let mut c = corners(t_s, run.input.samples());
    if let Some(pc) = run.pcyl_pa {
        let cp = corners(t_s, pc);
        c.major.extend(cp.major);
        c.major.sort_by(f64::total_cmp);
        c.major.dedup();
        c.rough |= cp.rough;
    }
    (c.major, c.rough)
}

/// The output of a run at rows `t_s`, no row recorded yet.
fn empty_output(drive: &Drive, t_s: &[f64]) -> LiftOutput {
    let n_out = t_s.len();
    LiftOutput {
        t_s: t_s.to_vec(),
        y_m: Vec::with_capacity(n_out),
        y_true_m: Vec::with_capacity(n_out),
        v_m_s: Vec::with_capacity(n_out),
        pa_pa: Vec::with_capacity(n_out),
        pb_pa: Vec::new(),
        i_a: Vec::with_capacity(n_out),
        x_m: Vec::with_capacity(n_out),
        mode: Vec::with_capacity(n_out),
        events: Vec::new(),
        stats: SolverStats::default(),
        y_rest_m: drive.y_rest,
    }
}

/// Appends the row at `t` with state `st` in `mode` to `out`.
fn record_row(
    drive: &Drive,
    out: &mut LiftOutput,
    t: f64,
    st: &crate::integrate::Vector,
    mode: Mode,
) {
    let lay = drive.lay;
    out.y_m.push(drive.measured_lift(st));
    out.y_true_m.push(st[lay.y]);
    out.v_m_s.push(st[lay.v]);
    out.pa_pa.push(st[lay.pa]);
    if let Some(k) = lay.pb {
        out.pb_pa.push(st[k]);
    }
    out.i_a.push(drive.current(t, st));
    out.x_m.push(drive.x_e(st));
    out.mode.push(mode);
}

/// Records the rows from `next_out` up to `t_seg` from `step`'s dense output (pinned to
/// `mode`'s resting states); returns the next row to record.
fn record_rows<T: Tracker>(
    drive: &Drive,
    step: &Step,
    mode: Mode,
    t_s: &[f64],
    (mut next_out, t_seg): (usize, f64),
    out: &mut LiftOutput,
    tracker: &mut T,
) -> usize {
    let mut buf = [0.0; NMAX];
    while next_out < t_s.len() && t_s[next_out] <= t_seg {
        let to = t_s[next_out];
        step.eval(to, &mut buf);
        events::pin(drive, mode, &mut buf);
        if T::ON {
            tracker.record(drive, to, mode, &buf);
        }
        record_row(drive, out, to, &buf, mode);
        next_out += 1;
    }
    next_out
}

/// The stepper's tolerances for a run ending at `t_end`.
fn tolerance(drive: &Drive, opts: &SimOptions, t_end: f64) -> Tolerance {
    let mut atol = [0.0; NMAX];
    for (k, a) in atol.iter_mut().enumerate().take(drive.lay.n) {
        *a = opts.atol_scale * opts.rtol * drive.scale(k);
    }
    Tolerance {
        rtol: opts.rtol,
        atol,
        h_max: opts.max_step_s,
        h_min: 1e-14 * (1.0 + t_end.abs()),
    }
}

/// The next stop point after `reached` (points up to it count as passed; `bp` moves on to
/// it), or `t_end` when it comes first.
fn next_limit(bps: &[f64], bp: &mut usize, reached: f64, t_end: f64) -> f64 {
    while *bp < bps.len() && bps[*bp] <= reached {
        *bp += 1;
    }
    if *bp < bps.len() {
        bps[*bp].min(t_end)
    } else {
        t_end
    }
}

/// Refuses a run whose mode switching does not settle: too many events, or more than 20 at
/// one instant (a chattering contact).
fn check_settles(n_events: usize, same_time_events: usize, t: f64) -> Result<(), SimError> {
    if n_events > MAX_EVENTS || same_time_events > 20 {
        return Err(SimError::Integration {
            t_s: t,
            reason: format!("mode switching does not settle ({n_events} events)"),
        });
    }
    Ok(())
}

/// `t_limit`, or the next row after `reached` (rows up to `reached` count as passed) when it
/// comes first; `row` moves on to that row.
fn next_row_limit(t_s: &[f64], row: &mut usize, reached: f64, t_limit: f64) -> f64 {
    while *row < t_s.len() && t_s[*row] <= reached {
        *row += 1;
    }
    if *row < t_s.len() {
        t_limit.min(t_s[*row])
    } else {
        t_limit
    }
}

/// A failed step as the simulation's error, naming the mode.
fn step_error(e: StepError, mode: Mode) -> SimError {
    match e {
        StepError::StepTooSmall { t, h } => SimError::Integration {
            t_s: t,
            reason: format!("step size {h:e} s below the minimum (mode {})", mode.name()),
        },
        StepError::NonFinite { t } => SimError::Integration {
            t_s: t,
            reason: format!("non-finite right-hand side (mode {})", mode.name()),
        },
    }
}

/// Pins the resting modes' states and projects onto the vapour floor (the band keeps `p`
/// above it up to rounding); `true` when `p_A` was lifted onto the floor.
fn pin_and_floor(drive: &Drive, mode: Mode, s: &mut crate::integrate::Vector) -> bool {
    events::pin(drive, mode, s);
    let lay = drive.lay;
    let floored = s[lay.pa] < drive.p_min;
    if floored {
        s[lay.pa] = drive.p_min;
    }
    if let Some(k) = lay.pb {
        s[k] = s[k].max(drive.p_min);
    }
    floored
}
