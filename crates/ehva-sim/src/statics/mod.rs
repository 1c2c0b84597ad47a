//! Static test stands (MODEL.md 2.1) with every static effect of MODEL.md 4.2.
//!
//! Each row of a run is one steady state: the spool sits at its steady position for the row's
//! current (MODEL.md 1.2/1.3, travel clamped), the metering edges follow
//! [`EdgeLaw`](crate::edges::EdgeLaw) (so `laminar_transition` and `clearance_leakage` act on
//! every edge), and the port pressures solve the stand's flow continuity. Then, along the
//! sample order, `hysteresis` shapes the current before the spool and `sensor_lag` shapes the
//! measured channel after the stand.
//!
//! Readings of MODEL.md (also in `docs/READINGS.md`, section "statics"):
//! - Undefined pressures: a port whose every edge is closed (no flow at any pressure) has no
//!   defined pressure. The solver then returns the midpoint of the pressure bracket
//!   (`(p_Sv + p_T)/2` for a blocked or joined port). This keeps the output finite and
//!   deterministic and keeps MODEL.md's point: the baseline has no finite pressure gain
//!   (the blocked-load pressure steps from `-dP` through 0 to `+dP`) and no null leakage.
//!   A continuous convention cannot do that: any continuous `p_A` across an overlap is a
//!   finite pressure gain that the baseline would then fit by its laps.
//! - `pressure_flow`: `dp` is the valve drop measured at the valve, the sum of the drops of
//!   the active path: 4-way `dp = p_Sv - p_T - sign(x) p_L`, so the load pressure is
//!   `p_L = sign(x) (p_Sv - p_T - dp)`; 3-way `dp` is the drop of the active edge
//!   (`p_Sv - p_A` for `x >= 0`, else `p_A - p_T`). The measured `q` is the load flow into port
//!   A (4-way `Q_L`), signed positive for positive input.
//! - `sign(x)` is the sign of the commanded spool (at zero drop; `+` at exactly zero): flow
//!   force scales the travel but never reverses it.
//!
//! Files by job: `validate.rs` checks the run, the effects and the parameters; `signal.rs`
//! holds the signal-chain effects along the sample order (`hysteresis`, `sensor_lag`);
//! `stand.rs` solves one row's steady state, with the node pressures of `node.rs` and the
//! crate's one root finder ([`crate::roots`]); `sens.rs` differentiates the rows and the
//! signal chain ([`simulate_static_with_sensitivities`]).

use crate::effects::{Effect, EffectSet};
use crate::params::Params;
use crate::servovalve::steady_current;
use crate::{Input, ServovalveModel, SimError};

mod node;
mod sens;
mod signal;
mod stand;
mod validate;

pub use sens::{simulate_static_with_sensitivities, static_sensitivities};
pub use signal::{first_order_lag, play_operator};
use stand::Stand;
use validate::{validate_effects, validate_params, validate_run};

/// Which valve the stand tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValveKind {
    /// Servovalve used as a 3-way valve (port B plugged): edges PA (`K_QS`, `x0S`) and AT
    /// (`K_QT`, `x0T`).
    ThreeWay,
    /// 4-way servovalve: edges PA, AT, PB, BT (`K_PA`.., `x_PA`..).
    FourWay,
}

/// The tested edge of a 3-way no-load flow run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Edge3 {
    /// Inlet: supply to A, A to the flow meter at tank pressure.
    PA,
    /// Return: A fed at supply pressure, A to tank.
    AT,
}

impl Edge3 {
    /// The dataset spelling (`edge = "PA"`).
    pub fn name(self) -> &'static str {
        match self {
            Edge3::PA => "PA",
            Edge3::AT => "AT",
        }
    }
    /// Parses the dataset spelling.
    pub fn from_name(name: &str) -> Result<Edge3, SimError> {
        match name {
            "PA" => Ok(Edge3::PA),
            "AT" => Ok(Edge3::AT),
            _ => Err(SimError::InvalidInput(format!(
                "unknown 3-way edge `{name}` (expected `PA` or `AT`)"
            ))),
        }
    }
}

/// The static tests of MODEL.md 2.1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StaticTest {
    /// `no_load_flow`; `edge` is `Some` on a 3-way valve and `None` on a 4-way valve.
    NoLoadFlow { edge: Option<Edge3> },
    /// `blocked_load_pressure` (4-way).
    BlockedLoadPressure,
    /// `internal_leakage`.
    InternalLeakage,
    /// `pressure_flow`: fixed input, flow against the measured valve drop.
    PressureFlow,
}

impl StaticTest {
    /// The dataset name of the test (`test = "..."`).
    pub fn name(self) -> &'static str {
        match self {
            StaticTest::NoLoadFlow { .. } => "no_load_flow",
            StaticTest::BlockedLoadPressure => "blocked_load_pressure",
            StaticTest::InternalLeakage => "internal_leakage",
            StaticTest::PressureFlow => "pressure_flow",
        }
    }
}

/// The measured column the test predicts (DATA.md): `"pl_Pa"` for the blocked-load
/// pressure, `"q_m3s"` for the others.
pub fn static_channel(test: StaticTest) -> &'static str {
    match test {
        StaticTest::BlockedLoadPressure => "pl_Pa",
        _ => "q_m3s",
    }
}

/// One static run: conditions and per-row arrays.
#[derive(Debug, Clone, Copy)]
pub struct StaticRun<'a> {
    pub valve: ValveKind,
    pub test: StaticTest,
    /// Supply pressure at the pump [Pa]. For `no_load_flow` it is the valve-drop condition
    /// (`p_S - p_T` is the drop over the tested edge, 3-way, or over both edges, 4-way).
    pub supply_pressure_pa: f64,
    pub tank_pressure_pa: f64,
    /// Input per row. For `pressure_flow` a single sample is broadcast to every row of `dp_pa`.
    pub input: Input<'a>,
    /// `pressure_flow` (required): measured valve drop per row. `no_load_flow` (optional): the
    /// valve drop per row, replacing `supply_pressure_pa - tank_pressure_pa`. Refused otherwise.
    pub dp_pa: Option<&'a [f64]>,
    /// Sample times [s], strictly increasing; needed only by `sensor_lag`.
    pub t_s: Option<&'a [f64]>,
}

/// The stand's prediction, one entry per row.
#[derive(Debug, Clone, PartialEq)]
pub struct StaticOutput {
    /// Measured flow (`no_load_flow`, `internal_leakage`, `pressure_flow`), after `sensor_lag`.
    pub q_m3s: Option<Vec<f64>>,
    /// Measured load pressure `p_A - p_B` (`blocked_load_pressure`), after `sensor_lag`.
    pub pl_pa: Option<Vec<f64>>,
    /// Spool opening the edges see (clamped travel).
    pub x_m: Vec<f64>,
    /// Port A pressure.
    pub pa_pa: Vec<f64>,
    /// Port B pressure (4-way only; B is plugged and not modelled on a 3-way valve).
    pub pb_pa: Option<Vec<f64>>,
    /// Supply pressure at the valve (below the pump pressure with `supply_line_loss`).
    pub ps_valve_pa: Vec<f64>,
    /// Current seen by the spool (after `hysteresis`).
    pub i_spool_a: Vec<f64>,
}

impl StaticOutput {
    /// The predicted measured channel ([`static_channel`]).
    pub fn measured(&self) -> &[f64] {
        self.q_m3s
            .as_deref()
            .or(self.pl_pa.as_deref())
            .unwrap_or(&[])
    }
}

/// Simulates a static run row by row (MODEL.md 2.1, effects of 4.2).
///
/// Errors: inconsistent run (lengths, valve/test combination, non-finite values),
/// non-finite or out-of-range parameters, effects that do not act on a static stand
/// ([`crate::Target::StaticStand`]: those of MODEL.md 4.1 only, of 1.4.2 and the ER valve's
/// of 6.4), `flow_force` with the two-stage model (its flow-force stiffness is intrinsic,
/// MODEL.md 1.3), `sensor_lag` without `t_s`.
pub fn simulate_static(
    p: &Params,
    model: ServovalveModel,
    effects: EffectSet,
    run: &StaticRun,
) -> Result<StaticOutput, SimError> {
    let n = validate_run(run)?;
    validate_effects(model, effects, run)?;
    validate_params(p, model, effects, run)?;

    // Current per row (MODEL.md 1.1 steady state), then the play operator (4.2 hysteresis).
    let raw = run.input.samples();
    let mut i_spool: Vec<f64> = (0..n)
        .map(|k| {
            let v = raw[if raw.len() == 1 { 0 } else { k }];
            match run.input {
                Input::Voltage(_) => steady_current(p, v),
                Input::Current(_) => v,
            }
        })
        .collect();
    if effects.has(Effect::Hysteresis) {
        play_operator(&mut i_spool, p.h);
    }

    let stand = Stand::new(p, model, effects, run);
    let mut y = Vec::with_capacity(n);
    let mut x_m = Vec::with_capacity(n);
    let mut pa = Vec::with_capacity(n);
    let mut pb = Vec::with_capacity(if stand.four_way { n } else { 0 });
    let mut pv = Vec::with_capacity(n);
    for (k, &i_a) in i_spool.iter().enumerate() {
        let (p_s, dp) = row_conditions(run, k);
        let r = stand.row(i_a, p_s, dp);
        y.push(r.y);
        x_m.push(r.x);
        pa.push(r.pa);
        if stand.four_way {
            pb.push(r.pb);
        }
        pv.push(r.pv);
    }

    if effects.has(Effect::SensorLag) {
        // validated: t_s present and strictly increasing
        let t = run.t_s.unwrap_or(&[]);
        first_order_lag(t, &mut y, p.tau_m);
    }

    let (q_m3s, pl_pa) = match run.test {
        StaticTest::BlockedLoadPressure => (None, Some(y)),
        _ => (Some(y), None),
    };
    Ok(StaticOutput {
        q_m3s,
        pl_pa,
        x_m,
        pa_pa: pa,
        pb_pa: stand.four_way.then_some(pb),
        ps_valve_pa: pv,
        i_spool_a: i_spool,
    })
}

/// The values of lap `symbol` at which the measured channel of `run` steps, one per row
/// (`NaN`: the row does not step in it), with the undefined-pressure reading of the module
/// docs (MODEL.md 2.1). On a 4-way blocked-load run whose edges seal when closed, a port
/// whose other edge is closed at a row sits at the midpoint while the edge is closed and at
/// its rail once it opens: the row's pressure jumps at `s = 0`, i.e. at `x_PA = x`,
/// `x_BT = x` (`s_PA`, `s_BT` rise with `x`), `x_AT = -x`, `x_PB = -x`, with `x` the row's
/// spool (`out.x_m`), and does not depend on the lap on either side of it. (With the other
/// edge open the pressure moves continuously as the edge closes: no step.) So the cost of a
/// fit is piecewise constant in the lap there, and its derivative says nothing of where the
/// steps belong. `None`: another test, a 3-way valve, a leaking edge, not a lap, or a port
/// that no row seals at `p` (then the steps are not where the fit is).
pub fn lap_breakpoints(
    p: &Params,
    effects: EffectSet,
    run: &StaticRun,
    out: &StaticOutput,
    symbol: &str,
) -> Option<Vec<f64>> {
    let stepped = run.valve == ValveKind::FourWay
        && run.test == StaticTest::BlockedLoadPressure
        && crate::edges::EdgeLaw::new(p, effects).seals_when_closed();
    if !stepped {
        return None;
    }
    // each lap's step sits at sign * x (its opening rises with sign * x), where the port's
    // other edge is closed; indices into `stand::openings_4way` (PA, AT, PB, BT)
    let (sign, own_edge, other_edge) = match symbol {
        "x_PA" => (1.0, 0, 1),
        "x_AT" => (-1.0, 1, 0),
        "x_PB" => (-1.0, 2, 3),
        "x_BT" => (1.0, 3, 2),
        _ => return None,
    };
    let own = |x: f64| stand::openings_4way(p, x)[own_edge];
    let other = |x: f64| stand::openings_4way(p, x)[other_edge];
    // only while some row has the port sealed (both its edges closed, the pressure at the
    // midpoint): otherwise the port's pressure is continuous around the current laps
    // (an underlapped port), and the steps lie where the lap would have to cross the other
    // edge's whole underlap first
    if !out.x_m.iter().any(|&x| own(x) <= 0.0 && other(x) <= 0.0) {
        return None;
    }
    let b: Vec<f64> = out
        .x_m
        .iter()
        .map(|&x| if other(x) <= 0.0 { sign * x } else { f64::NAN })
        .collect();
    b.iter().any(|v| v.is_finite()).then_some(b)
}

/// The pump pressure and the valve drop (`pressure_flow`) of row `k` of a validated run.
fn row_conditions(run: &StaticRun, k: usize) -> (f64, f64) {
    match (run.test, run.dp_pa) {
        (StaticTest::PressureFlow, Some(d)) => (run.supply_pressure_pa, d[k]),
        (_, Some(d)) => (run.tank_pressure_pa + d[k], 0.0),
        (_, None) => (run.supply_pressure_pa, 0.0),
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop, clippy::type_complexity)]
mod tests;
