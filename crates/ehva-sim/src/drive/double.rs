//! The double-acting valve drive of seed 001 (MODEL.md 3.4, device kind `valve_drive_double`):
//! the 4-way valve of section 2 feeds chamber A above the piston (area `A`, opening side) and
//! chamber B below it (annulus `A_B`, closing side); piston and valve are one body.
//!
//! It is the single-acting drive of this module with a second chamber: the coil, the spool
//! (reduced or two-stage), the edge law, the mode machine, the event location and the
//! integrator are the same code ([`super::integrate_run`]), so the effects of 4.1 act the same
//! way. The drive's A side uses the 4-way edges PA and AT (`K_PA`, `x_PA`, `K_AT`, `x_AT`) in
//! place of the 3-way `K_QS`, `x0S`, `K_QT`, `x0T`; this file adds chamber B with the edges PB
//! and BT and its force on the piston.
//!
//! # Readings of MODEL.md 3.4 (also in docs/READINGS.md, "## drive/double")
//! - Modes: `seated`, `moving`, `at_stop`. The output names `moving` as [`Mode::Together`]
//!   (piston and valve together, which in 3.4 they always are); `separated` never occurs: the
//!   stop impact is plastic whatever the speed.
//! - Chamber B's volume uses the piston position of the mode (`y = 0` seated, `y_pmax` at the
//!   stop), as chamber A's does.
//! - `spool_flow_force`: `dp_v = p_Sv - p_V` for `x_e >= 0` and `p_Sv - p_B` otherwise (the
//!   valve-port pressures, as the single-acting drive reads 4.1), clamped at 0.
//! - Initial pressures ([`initial_pressures`]): "inlet edge open at the input at `t = 0`" is
//!   judged at the steady spool without flow-force stiffening (`dp_v = 0`). That is always a
//!   self-consistent choice: an open inlet fills its chamber to `p_S`, so its drop, and with it
//!   the stiffening, is zero; a closed one stays closed when the spool is stiffened further.
//! - Vapour floor, `v_e`, `p_num`: exactly as the single-acting drive (3.2), for both chambers.

use super::model::Drive;
use super::{integrate_run, validate, LiftOutput, LiftRun, Mode, SimOptions};
use crate::effects::{Effect, EffectSet, Target};
use crate::params::{finite, positive, Params};
use crate::servovalve;
use crate::{Input, ServovalveModel, SimError};

/// Chamber B and its edges (MODEL.md 3.4), resolved for the right-hand side.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Double {
    k_pb: f64,
    k_bt: f64,
    x_pb: f64,
    x_bt: f64,
    pub a_b: f64,
    v0b: f64,
    /// Initial chamber B pressure.
    pub pb0: f64,
}

/// Physical scale of the chamber B pressure (tolerances, Jacobian increments) [Pa].
const PB_SCALE_PA: f64 = 1e6;

impl Double {
    /// Edge flows `(Q_PB, Q_BT)` at spool opening `x_e`, valve supply `p_sv` and chamber
    /// pressure `p_b` (MODEL.md 2: `s_PB = -x - x_PB`, `s_BT = x - x_BT`).
    #[inline]
    pub fn flows(&self, d: &Drive, x_e: f64, p_sv: f64, p_b: f64) -> (f64, f64) {
        (
            d.law.flow(self.k_pb, -x_e - self.x_pb, p_sv, p_b),
            d.law.flow(self.k_bt, x_e - self.x_bt, p_b, d.p_t),
        )
    }

    /// MODEL.md 3.4: `(V0B + A_B (y_pmax - y_p))/E dp_B/dt = Q_PB - Q_BT + A_B y_p' - k_v p_B`,
    /// held at or above `p_min`; `E_eff` from `p_B` (4.1 air_entrainment).
    #[inline]
    pub fn chamber_rate(
        &self,
        d: &Drive,
        (q_pb, q_bt): (f64, f64),
        y_p: f64,
        v_p: f64,
        p_b: f64,
    ) -> f64 {
        let vol = self.v0b + self.a_b * (d.y_pmax - y_p);
        let rate = d.e_eff(p_b) / vol * (q_pb - q_bt + self.a_b * v_p - d.k_v * p_b);
        d.floor(p_b, rate)
    }
}

/// The single-acting drive turned into the double-acting one: 4-way edges on the A side and
/// chamber B as one more state.
fn make_double(d: &mut Drive, p: &Params, pb0_pa: f64) -> Result<(), SimError> {
    d.k_qs = finite("K_PA", p.K_PA)?;
    d.x0s = finite("x_PA", p.x_PA)?;
    d.k_qt = finite("K_AT", p.K_AT)?;
    d.x0t = finite("x_AT", p.x_AT)?;
    d.dbl = Some(Double {
        k_pb: finite("K_PB", p.K_PB)?,
        k_bt: finite("K_BT", p.K_BT)?,
        x_pb: finite("x_PB", p.x_PB)?,
        x_bt: finite("x_BT", p.x_BT)?,
        a_b: positive("A_B", p.A_B)?,
        v0b: positive("V0B", p.V0B)?,
        pb0: pb0_pa,
    });
    let k = d.lay.n;
    if k >= crate::integrate::NMAX {
        return Err(SimError::InvalidInput(
            "too many states for the double-acting drive with these effects".into(),
        ));
    }
    d.lay.pb = Some(k);
    d.lay.n = k + 1;
    d.scales[k] = PB_SCALE_PA;
    Ok(())
}

/// Simulates one lift run of the double-acting drive (MODEL.md 3.4 with the effects of 4.1
/// it lists). `run.pa0_pa` and `pb0_pa` are the initial chamber pressures (see
/// [`initial_pressures`]). `seat_compliance` is not defined for this drive and static-only
/// effects do not apply: both give [`SimError::EffectNotApplicable`]. The output's `pb_pa`
/// holds `p_B`.
pub fn simulate_lift_double(
    p: &Params,
    effects: EffectSet,
    run: &LiftRun,
    pb0_pa: f64,
    opts: &SimOptions,
) -> Result<LiftOutput, SimError> {
    validate(run, opts)?;
    if !pb0_pa.is_finite() {
        return Err(SimError::InvalidInput(format!(
            "pB0_Pa = {pb0_pa} is not finite"
        )));
    }
    // the lift-trace effects MODEL.md 3.4 leaves out; the others are refused by Drive::new
    let missing = |e: &Effect| e.acts_on(Target::Drive) && !e.acts_on(Target::DriveDouble);
    if let Some(e) = effects.iter().find(missing) {
        return Err(SimError::EffectNotApplicable {
            effect: e.name().to_string(),
            what: "the double-acting drive (MODEL.md 3.4 does not define it)".to_string(),
        });
    }
    let mut drive = Drive::new(p, effects, run, opts)?;
    make_double(&mut drive, p, pb0_pa)?;
    let s0 = drive.initial_state(p, run.t_s[0]);
    integrate_run(&drive, run, opts, s0, Mode::Seated)
}

/// Initial chamber pressures `(p_A, p_B)` of MODEL.md 3.4: a chamber's measured value where
/// the run has one (`pa_pa`, `pb_pa`), else `p_S` when its inlet edge (PA, PB) is open at the
/// steady spool of the input's first sample (the input at `t = 0`), else 0.
pub fn initial_pressures(
    p: &Params,
    model: ServovalveModel,
    input: Input,
    supply_pressure_pa: f64,
    pa_pa: Option<f64>,
    pb_pa: Option<f64>,
) -> (f64, f64) {
    let u0 = input.samples().first().copied().unwrap_or(0.0);
    let i0 = match input {
        Input::Voltage(_) => servovalve::steady_current(p, u0),
        Input::Current(_) => u0,
    };
    let x_e = servovalve::steady_spool(p, model, i0, 0.0, 0.0).clamp(-p.x_max, p.x_max);
    let fill = |open: bool| if open { supply_pressure_pa } else { 0.0 };
    (
        pa_pa.unwrap_or_else(|| fill(x_e - p.x_PA > 0.0)),
        pb_pa.unwrap_or_else(|| fill(-x_e - p.x_PB > 0.0)),
    )
}

#[cfg(test)]
#[path = "double_tests.rs"]
mod tests;
