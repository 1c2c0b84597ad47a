//! The drive's right-hand side per mode (MODEL.md 2, 3.1, 3.2 and the dynamic effects of 4.1,
//! with the servovalve stage of 1.1-1.3 from `servo.rs`), its state layout, initial state and
//! the forces the switching rules test.
//!
//! Every effect is resolved once, in [`Drive::new`], to `Option<...>`: `None` when the effect is
//! off *or at its null*, and then the code takes exactly the baseline path (no extra state, no
//! extra arithmetic), so a null effect reproduces the baseline bit for bit.

use super::double::Double;
use super::servo::ServoStage;
use super::{LiftRun, Mode, SimOptions};
use crate::edges::EdgeLaw;
use crate::effects::{Effect, EffectSet, Target};
use crate::integrate::{System, Vector, NMAX};
use crate::params::{finite, need, non_negative, positive, Params};
use crate::servovalve;
use crate::{Input, ServovalveModel, SimError};
use std::cell::Cell;

/// Atmospheric pressure of the air-entrainment law [Pa] (MODEL.md 4.1).
pub(crate) const P_ATM: f64 = 101_325.0;
/// Width of the band above `p_min` over which an outflow is faded out [Pa]. Numerics only, like
/// `p_num`: the floor is a state constraint `p >= p_min` that does not chatter (the outflow rate
/// is scaled by `(p - p_min)/band` inside the band, so `p` approaches the floor smoothly and
/// never crosses it); it differs from a hard clamp by less than 1 kPa.
pub(crate) const FLOOR_BAND_PA: f64 = 1.0e3;

/// Seat contact within the `together` mode when the seat is compliant (rigid seat: always
/// `Free`). Each sub-regime has a smooth right-hand side; the switches between them are located
/// events, so no step straddles the kinks of `max(0, -k_st y - c_st y')` and `max(y, 0)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Contact {
    /// `y >= 0`: no contact force; the piston follows the valve.
    Free,
    /// `y < 0` and pressing: contact force `-k_st y - c_st y'`; the chamber sees `y_p = 0`.
    Pressed,
    /// `y < 0` but the contact force would pull (rebound faster than the damper allows): no
    /// contact force; `y_p = 0`.
    Released,
}

/// Mode of MODEL.md 3.2 with the seat-contact sub-regime.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Regime {
    pub mode: Mode,
    pub contact: Contact,
}

/// Where each state lives in the state vector; extension states exist only when their effect
/// is active.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Layout {
    /// Coil current (voltage input only).
    pub i: Option<usize>,
    /// Two-stage armature angle and rate.
    pub phi: Option<usize>,
    pub phid: Option<usize>,
    pub x: usize,
    pub xd: usize,
    pub pa: usize,
    pub y: usize,
    pub v: usize,
    /// `supply_dynamics`: supply pressure at the valve.
    pub psv: Option<usize>,
    /// `line_dynamics`: valve-port pressure.
    pub pv: Option<usize>,
    /// `sensor_lag`: measured lift.
    pub ym: Option<usize>,
    /// `spring_surge`: mid-coil node position and velocity.
    pub ysp: Option<usize>,
    pub vsp: Option<usize>,
    /// Double-acting drive (MODEL.md 3.4): chamber B pressure.
    pub pb: Option<usize>,
    pub n: usize,
}

/// A sampled signal, linearly interpolated between rows (DATA.md: inputs are taken as
/// measured). Outside the rows it is held at the end values.
#[derive(Debug)]
pub(crate) struct Series<'a> {
    t: &'a [f64],
    v: &'a [f64],
    hint: Cell<usize>,
}

impl<'a> Series<'a> {
    pub fn new(t: &'a [f64], v: &'a [f64]) -> Self {
        Series {
            t,
            v,
            hint: Cell::new(0),
        }
    }

    /// Index `k` of the segment `[t_k, t_{k+1})` holding `t` (clamped to the first/last).
    #[inline]
    fn segment(&self, t: f64) -> usize {
        let n = self.t.len();
        let last = n - 2;
        let mut k = self.hint.get().min(last);
        if t >= self.t[k] && (k == last || t < self.t[k + 1]) {
            return k;
        }
        // Nearby first (the integrator moves forward in small steps), then bisection.
        if t >= self.t[k] {
            for _ in 0..4 {
                if k == last || t < self.t[k + 1] {
                    self.hint.set(k);
                    return k;
                }
                k += 1;
            }
        }
        k = match self.t.binary_search_by(|x| x.total_cmp(&t)) {
            Ok(j) => j.min(last),
            Err(0) => 0,
            Err(j) => (j - 1).min(last),
        };
        self.hint.set(k);
        k
    }

    #[inline]
    pub fn at(&self, t: f64) -> f64 {
        let k = self.segment(t);
        let (t0, t1) = (self.t[k], self.t[k + 1]);
        if t <= t0 {
            return self.v[k];
        }
        if t >= t1 {
            return self.v[k + 1];
        }
        self.v[k] + (self.v[k + 1] - self.v[k]) * ((t - t0) / (t1 - t0))
    }

    /// Slope of the segment the step starting at `t` runs on (right derivative; zero outside).
    #[inline]
    pub fn slope_right(&self, t: f64) -> f64 {
        let k = self.segment(t);
        if t < self.t[0] || t >= self.t[self.t.len() - 1] {
            return 0.0;
        }
        (self.v[k + 1] - self.v[k]) / (self.t[k + 1] - self.t[k])
    }
}

/// Corners of a signal that is linear between rows.
#[derive(Debug, Clone, Default)]
pub(crate) struct Corners {
    /// Rows where the slope changes by a lot: the integrator stops there instead of stepping
    /// across the corner, and restarts with a small step. "A lot" = the corner bends the signal
    /// by more than 2 % of its span within one sample interval (a step of the command).
    pub major: Vec<f64>,
    /// Whether the signal bends noticeably (by more than 1e-4 of its span) at most rows, as a
    /// noisy measured input does: then every row is a step end, so that no step straddles a
    /// corner (stepping over many small corners costs more in rejected steps).
    pub rough: bool,
}

pub(crate) fn corners(t: &[f64], v: &[f64]) -> Corners {
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let span = hi - lo;
    let mut out = Corners::default();
    if span.is_nan() || span <= 0.0 {
        return out;
    }
    let mut minor = 0usize;
    for k in 1..t.len().saturating_sub(1) {
        let (dl, dr) = (t[k] - t[k - 1], t[k + 1] - t[k]);
        let sl = (v[k] - v[k - 1]) / dl;
        let sr = (v[k + 1] - v[k]) / dr;
        let bend = (sr - sl).abs() * dl.min(dr);
        if bend > 2e-2 * span {
            out.major.push(t[k]);
        } else if bend > 1e-4 * span {
            minor += 1;
        }
    }
    out.rough = minor > 20.max(t.len() / 20);
    out
}

/// Refuses the effects and servovalve models a lift trace does not define.
fn check_applicable(effects: EffectSet, model: ServovalveModel) -> Result<(), SimError> {
    for e in effects.iter() {
        if !e.acts_on(Target::Drive) {
            return Err(SimError::EffectNotApplicable {
                effect: e.name().to_string(),
                what: "lift traces (dynamic drive simulation, MODEL.md 4.1)".to_string(),
            });
        }
    }
    if model == ServovalveModel::FlapperNozzle {
        return Err(SimError::InvalidInput(
            "the flapper-nozzle servovalve (MODEL.md 1.4) runs the dynamic servovalve tests, \
             not a valve drive"
                .to_string(),
        ));
    }
    if model == ServovalveModel::TwoStage && effects.has(Effect::SpoolFlowForce) {
        return Err(SimError::EffectNotApplicable {
            effect: Effect::SpoolFlowForce.name().to_string(),
            what: "the two-stage servovalve (its flow-force stiffness k_ff dp_v is intrinsic, MODEL.md 1.3)"
                .to_string(),
        });
    }
    Ok(())
}

/// The dynamic effects of MODEL.md 4.1, resolved once per run: `None` when the effect is off
/// or at its null.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Extensions {
    supply: Option<(f64, f64)>,   // (1/R_s, 1/C_s)
    air: Option<f64>,             // a
    seat: Option<(f64, f64)>,     // (k_st, c_st)
    stribeck: Option<(f64, f64)>, // (F_s, v_s)
    inv_tau_m: Option<f64>,
    line: Option<(f64, f64)>, // (1/R_l, E/V_l)
    kappa: Option<f64>,
    surge: Option<(f64, f64, f64)>, // (2k, 1/m_sp, c_sp)
}

impl Extensions {
    fn resolve(p: &Params, effects: EffectSet) -> Result<Self, SimError> {
        let on = |e: Effect| effects.has(e);
        let supply = if on(Effect::SupplyDynamics) && non_negative("R_s", p.R_s)? > 0.0 {
            Some((1.0 / p.R_s, 1.0 / positive("C_s", p.C_s)?))
        } else {
            None
        };
        let air = if on(Effect::AirEntrainment) && non_negative("a", p.a)? > 0.0 {
            need(
                "p_min",
                p.p_min,
                p.p_min > -P_ATM,
                "above -101325 Pa (absolute vacuum) with air_entrainment",
            )?;
            Some(p.a)
        } else {
            None
        };
        let seat = if on(Effect::SeatCompliance) && !(p.k_st.is_infinite() && p.k_st > 0.0) {
            Some((positive("k_st", p.k_st)?, non_negative("c_st", p.c_st)?))
        } else {
            None
        };
        let stribeck = if on(Effect::StribeckFriction) && finite("F_s", p.F_s)? != p.F_t {
            Some((p.F_s, positive("v_s", p.v_s)?))
        } else {
            None
        };
        let inv_tau_m = if on(Effect::SensorLag) && non_negative("tau_m", p.tau_m)? > 0.0 {
            Some(1.0 / p.tau_m)
        } else {
            None
        };
        let line = if on(Effect::LineDynamics) && non_negative("R_l", p.R_l)? > 0.0 {
            Some((1.0 / p.R_l, positive("E", p.E)? / positive("V_l", p.V_l)?))
        } else {
            None
        };
        let kappa = if on(Effect::SpoolFlowForce) && non_negative("kappa", p.kappa)? > 0.0 {
            Some(p.kappa)
        } else {
            None
        };
        let surge = if on(Effect::SpringSurge) && non_negative("m_sp", p.m_sp)? > 0.0 {
            Some((2.0 * p.k, 1.0 / p.m_sp, non_negative("c_sp", p.c_sp)?))
        } else {
            None
        };
        Ok(Extensions {
            supply,
            air,
            seat,
            stribeck,
            inv_tau_m,
            line,
            kappa,
            surge,
        })
    }
}

impl Layout {
    /// Core states, then the extension states of the active effects.
    fn new(voltage: bool, model: ServovalveModel, ext: &Extensions) -> Self {
        let mut n = 0;
        let mut next = || {
            n += 1;
            n - 1
        };
        let i = voltage.then(&mut next);
        let (phi, phid) = if model == ServovalveModel::TwoStage {
            (Some(next()), Some(next()))
        } else {
            (None, None)
        };
        let x = next();
        let xd = next();
        let pa = next();
        let y = next();
        let v = next();
        let psv = ext.supply.map(|_| next());
        let pv = ext.line.map(|_| next());
        let ym = ext.inv_tau_m.map(|_| next());
        let (ysp, vsp) = if ext.surge.is_some() {
            (Some(next()), Some(next()))
        } else {
            (None, None)
        };
        debug_assert!(n <= NMAX);
        Layout {
            i,
            phi,
            phid,
            x,
            xd,
            pa,
            y,
            v,
            psv,
            pv,
            ym,
            ysp,
            vsp,
            pb: None,
            n,
        }
    }

    /// Physical magnitudes of the states: Jacobian increments and (times rtol) absolute
    /// tolerances.
    fn scales(&self) -> Vector {
        let mut scales = [1.0; NMAX];
        if let Some(k) = self.i {
            scales[k] = 1e-2; // A
        }
        if let (Some(a), Some(b)) = (self.phi, self.phid) {
            scales[a] = 1e-3; // rad
            scales[b] = 1.0; // rad/s
        }
        scales[self.x] = 1e-4; // m
        scales[self.xd] = 0.1; // m/s
        scales[self.pa] = 1e6; // Pa
        scales[self.y] = 1e-3; // m
        scales[self.v] = 1.0; // m/s
        for k in [self.psv, self.pv].into_iter().flatten() {
            scales[k] = 1e6;
        }
        for k in [self.ym, self.ysp].into_iter().flatten() {
            scales[k] = 1e-3;
        }
        if let Some(k) = self.vsp {
            scales[k] = 1.0;
        }
        scales
    }
}

/// The moving body of MODEL.md 3.2: masses, gravity, spring, and the closed rest position.
struct Body {
    m_v: f64,
    m: f64,
    g: f64,
    k: f64,
    f0: f64,
    a_z: f64,
    y_rest: f64,
}

impl Body {
    fn new(p: &Params, run: &LiftRun, seat: Option<(f64, f64)>) -> Result<Self, SimError> {
        let m_v = positive("m_v", p.m_v)?;
        let m = non_negative("m_p", p.m_p)? + m_v;
        let g = finite("g", p.g)?;
        let k = non_negative("k", p.k)?;
        let f0 = finite("F_0", run.spring_preload_n.unwrap_or(p.F_0))?;
        let a_z = p.seat_area();

        // seat_compliance: the sensor is zeroed at the closed rest position with the chamber
        // and cylinder at gauge zero (a property of the stand, not of the run's noise).
        let y_rest = match seat {
            Some((k_st, _)) => ((m * g - f0) / (k + k_st)).min(0.0),
            None => 0.0,
        };
        Ok(Body {
            m_v,
            m,
            g,
            k,
            f0,
            a_z,
            y_rest,
        })
    }
}

/// All parameters of one run, resolved for the right-hand side.
#[derive(Debug)]
pub(crate) struct Drive<'a> {
    pub lay: Layout,
    pub model: ServovalveModel,
    pub input: Series<'a>,
    pub voltage: bool,
    pub pcyl: Option<Series<'a>>,
    /// 1.1-1.3: coil and servovalve spool.
    pub sv: ServoStage,
    // 2 edges
    pub law: EdgeLaw,
    pub k_qs: f64,
    pub k_qt: f64,
    pub x0s: f64,
    pub x0t: f64,
    pub p_s: f64,
    pub p_t: f64,
    // 3.1 chamber
    pub v0: f64,
    pub e: f64,
    pub k_v: f64,
    pub p_min: f64,
    pub a: f64,
    // 3.2 mechanics
    pub y_pmax: f64,
    pub m: f64,
    inv_m: f64,
    pub m_v: f64,
    inv_mv: f64,
    m_g: f64,
    m_v_g: f64,
    pub k: f64,
    pub f0: f64,
    c: f64,
    f_t: f64,
    c_v: f64,
    f_tv: f64,
    a_z: f64,
    v_e: f64,
    pub v_rest: f64,
    /// 4.1 effects (None = off or at null).
    ext: Extensions,
    /// Closed rest position the lift sensor is zeroed at (0 for a rigid seat).
    pub y_rest: f64,
    pa0: f64,
    pub(super) scales: Vector,
    /// Double-acting drive (MODEL.md 3.4): chamber B and its edges; `None` = single-acting.
    pub dbl: Option<Double>,
}

impl<'a> Drive<'a> {
    /// The drive of one run: the effects that apply, resolved at their nulls; the state
    /// layout; then the parts (mechanics, servovalve stage, edges, chamber), each validated,
    /// in the order their parameter errors are reported.
    pub fn new(
        p: &Params,
        effects: EffectSet,
        run: &LiftRun<'a>,
        opts: &SimOptions,
    ) -> Result<Self, SimError> {
        let model = opts.servovalve;
        check_applicable(effects, model)?;
        let voltage = matches!(run.input, Input::Voltage(_));
        let ext = Extensions::resolve(p, effects)?;
        let lay = Layout::new(voltage, model, &ext);
        let body = Body::new(p, run, ext.seat)?;
        let sv = ServoStage::new(p, model, voltage, ext.kappa)?;
        let samples: &'a [f64] = match run.input {
            Input::Voltage(v) | Input::Current(v) => v,
        };
        Ok(Drive {
            lay,
            model,
            input: Series::new(run.t_s, samples),
            voltage,
            pcyl: run.pcyl_pa.map(|pc| Series::new(run.t_s, pc)),
            sv,
            law: EdgeLaw::new(p, effects),
            k_qs: finite("K_QS", p.K_QS)?,
            k_qt: finite("K_QT", p.K_QT)?,
            x0s: finite("x0S", p.x0S)?,
            x0t: finite("x0T", p.x0T)?,
            p_s: run.supply_pressure_pa,
            p_t: run.tank_pressure_pa,
            v0: positive("V0", p.V0)?,
            e: positive("E", p.E)?,
            k_v: non_negative("k_v", p.k_v)?,
            p_min: finite("p_min", p.p_min)?,
            a: positive("A", p.A)?,
            y_pmax: positive("y_pmax", p.y_pmax)?,
            m: body.m,
            inv_m: 1.0 / body.m,
            m_v: body.m_v,
            inv_mv: 1.0 / body.m_v,
            m_g: body.m * body.g,
            m_v_g: body.m_v * body.g,
            k: body.k,
            f0: body.f0,
            c: non_negative("C", p.C)?,
            f_t: non_negative("F_t", p.F_t)?,
            c_v: non_negative("C_v", p.C_v)?,
            f_tv: non_negative("F_tv", p.F_tv)?,
            a_z: body.a_z,
            v_e: positive("v_e", p.v_e)?,
            v_rest: non_negative("v_rest", p.v_rest)?,
            ext,
            y_rest: body.y_rest,
            pa0: run.pa0_pa,
            scales: lay.scales(),
            dbl: None,
        })
    }

    pub fn scale(&self, i: usize) -> f64 {
        self.scales[i]
    }

    /// Whether the seat is rigid (the `seated` mode exists).
    pub fn rigid_seat(&self) -> bool {
        self.ext.seat.is_none()
    }

    #[inline]
    pub fn pcyl_at(&self, t: f64) -> f64 {
        self.pcyl.as_ref().map_or(0.0, |s| s.at(t))
    }

    /// Coil current at `t` for state `s` (state or given input).
    pub fn current(&self, t: f64, s: &Vector) -> f64 {
        match self.lay.i {
            Some(k) => s[k],
            None => self.input.at(t),
        }
    }

    /// Spool opening the edges see (MODEL.md 1.2: travel saturates).
    #[inline]
    pub fn x_e(&self, s: &Vector) -> f64 {
        s[self.lay.x].clamp(-self.sv.x_max, self.sv.x_max)
    }

    /// Valve-port pressures `(p_Sv, p_V)`: supply at the valve and port A side of the edges.
    #[inline]
    pub fn port_pressures(&self, s: &Vector) -> (f64, f64) {
        let p_a = s[self.lay.pa];
        (
            self.lay.psv.map_or(self.p_s, |k| s[k]),
            self.lay.pv.map_or(p_a, |k| s[k]),
        )
    }

    /// Drop across the active edge for the flow force (MODEL.md 1.3, 4.1 spool_flow_force):
    /// `p_Sv - p_V` for `x_e >= 0`, else `p_V - p_T` (double-acting, 3.4: `p_Sv - p_B`), taken
    /// as >= 0 like `steady_spool`.
    #[inline]
    fn active_drop(&self, x_e: f64, p_sv: f64, p_v: f64, s: &Vector) -> f64 {
        let d = if x_e >= 0.0 {
            p_sv - p_v
        } else {
            match self.lay.pb {
                Some(k) => p_sv - s[k],
                None => p_v - self.p_t,
            }
        };
        d.max(0.0)
    }

    /// Piston position and velocity (MODEL.md 3.1-3.2; with seat_compliance the chamber sees
    /// `max(y, 0)`: the piston rests while the valve is below 0).
    #[inline]
    pub fn piston(&self, r: Regime, y: f64, v: f64) -> (f64, f64) {
        match r.mode {
            Mode::Seated => (0.0, 0.0),
            Mode::AtStop | Mode::Separated => (self.y_pmax, 0.0),
            Mode::Together => match r.contact {
                Contact::Free => (y, v),
                Contact::Pressed | Contact::Released => (0.0, 0.0),
            },
        }
    }

    /// Seat contact force `-k_st y - c_st y'` (positive = pushing open), `None` for a rigid
    /// seat.
    #[inline]
    pub fn contact_force(&self, y: f64, v: f64) -> Option<f64> {
        self.ext.seat.map(|(k_st, c_st)| -k_st * y - c_st * v)
    }

    /// The contact sub-regime a state at rest or entering `together` is in.
    pub fn contact_of(&self, s: &Vector) -> Contact {
        let y = s[self.lay.y];
        match self.contact_force(y, s[self.lay.v]) {
            Some(f) if y < 0.0 => {
                if f >= 0.0 {
                    Contact::Pressed
                } else {
                    Contact::Released
                }
            }
            _ => Contact::Free,
        }
    }

    /// Spring force on the valve, `F_0 + k y`, or with spring_surge `F_0 + 2k (y - y_sp)`.
    #[inline]
    fn spring(&self, y: f64, s: &Vector) -> f64 {
        match (self.ext.surge, self.lay.ysp) {
            (Some((two_k, _, _)), Some(k)) => self.f0 + two_k * (y - s[k]),
            _ => self.f0 + self.k * y,
        }
    }

    /// Net force on valve and piston at rest at position `y` (the `seated` and `at_stop`
    /// release tests of MODEL.md 3.2): `A p_A + m g - F_spring(y) - F_g`.
    #[inline]
    pub fn rest_force(&self, s: &Vector, y: f64, pcyl: f64) -> f64 {
        let f = self.a * s[self.lay.pa] + self.m_g - self.spring(y, s) - self.a_z * pcyl;
        // 3.4: the annulus pressure pushes towards the seat
        match (&self.dbl, self.lay.pb) {
            (Some(d), Some(k)) => f - d.a_b * s[k],
            _ => f,
        }
    }

    /// Effective bulk modulus (4.1 air_entrainment) or `E`.
    #[inline]
    pub fn e_eff(&self, p: f64) -> f64 {
        match self.ext.air {
            None => self.e,
            Some(a) => {
                let pabs = P_ATM + p;
                let r = a * P_ATM / pabs;
                (1.0 + r) / (1.0 / self.e + r / pabs)
            }
        }
    }

    /// The vapour floor as a non-chattering state constraint (see [`FLOOR_BAND_PA`]).
    #[inline]
    pub(super) fn floor(&self, p: f64, rate: f64) -> f64 {
        if rate < 0.0 {
            let w = (p - self.p_min) * (1.0 / FLOOR_BAND_PA);
            if w < 1.0 {
                return rate * w.max(0.0);
            }
        }
        rate
    }

    /// `ds = f(s)` in `mode` with the input value `u` (V or A) and cylinder pressure `pcyl`:
    /// servovalve stage, edge flows and lines, valve and piston, chambers, extension states.
    pub fn rhs_with(&self, r: Regime, u: f64, pcyl: f64, s: &Vector, ds: &mut Vector) {
        let (p_sv, p_v) = self.port_pressures(s);
        let x_e = self.x_e(s);
        self.sv
            .rates(&self.lay, u, s, ds, || self.active_drop(x_e, p_sv, p_v, s));
        let (q_in, q_b) = self.flow_rates(x_e, p_sv, p_v, s, ds);
        self.body_rates(r, pcyl, s, ds);
        self.chamber_rates(r, q_in, q_b, s, ds);
        self.extension_rates(s, ds);
    }

    /// 2 / 3.1 edge flows at the valve-port pressures, with the rates of the supply and line
    /// states (4.1). Returns the flow into chamber A and, double-acting, `(Q_PB, Q_BT)`.
    #[inline]
    fn flow_rates(
        &self,
        x_e: f64,
        p_sv: f64,
        p_v: f64,
        s: &Vector,
        ds: &mut Vector,
    ) -> (f64, Option<(f64, f64)>) {
        let lay = &self.lay;
        let p_a = s[lay.pa];
        let q_s = self.law.flow(self.k_qs, x_e - self.x0s, p_sv, p_v);
        let q_t = self.law.flow(self.k_qt, -x_e - self.x0t, p_v, self.p_t);
        // 3.4 edges PB and BT of the double-acting drive
        let q_b = self
            .dbl
            .as_ref()
            .zip(lay.pb)
            .map(|(d, k)| d.flows(self, x_e, p_sv, s[k]));
        // 4.1 supply_dynamics: C_s dp_Sv/dt = (p_S - p_Sv)/R_s - Q_S (3.4: Q_S = Q_PA + Q_PB)
        if let (Some((inv_rs, inv_cs)), Some(k)) = (self.ext.supply, lay.psv) {
            let q_sup = match q_b {
                Some((q_pb, _)) => q_s + q_pb,
                None => q_s,
            };
            ds[k] = ((self.p_s - p_sv) * inv_rs - q_sup) * inv_cs;
        }
        // 4.1 line_dynamics: V_l/E dp_V/dt = Q_S - Q_T - q_l; the chamber receives q_l
        let q_in = match (self.ext.line, lay.pv) {
            (Some((inv_rl, e_vl)), Some(k)) => {
                let q_l = (p_v - p_a) * inv_rl;
                ds[k] = self.floor(p_v, e_vl * (q_s - q_t - q_l));
                q_l
            }
            _ => q_s - q_t,
        };
        (q_in, q_b)
    }

    /// 3.2 valve and piston in mode `r`.
    #[inline]
    fn body_rates(&self, r: Regime, pcyl: f64, s: &Vector, ds: &mut Vector) {
        let lay = &self.lay;
        let p_a = s[lay.pa];
        let y = s[lay.y];
        let v = s[lay.v];
        let f_g = self.a_z * pcyl;
        match r.mode {
            Mode::Seated | Mode::AtStop => {
                ds[lay.y] = 0.0;
                ds[lay.v] = 0.0;
            }
            Mode::Together => {
                let th = (v / self.v_e).tanh();
                let fric = match self.ext.stribeck {
                    None => self.f_t * th,
                    Some((f_s, v_s)) => {
                        let r = v / v_s;
                        (self.f_t + (f_s - self.f_t) * (-(r * r)).exp()) * th
                    }
                };
                let mut force =
                    self.a * p_a + self.m_g - self.spring(y, s) - self.c * v - fric - f_g;
                if let (Some(d), Some(k)) = (&self.dbl, lay.pb) {
                    force -= d.a_b * s[k]; // 3.4: annulus pressure
                }
                if r.contact == Contact::Pressed {
                    if let Some((k_st, c_st)) = self.ext.seat {
                        // 4.1 seat_compliance: one-sided spring-damper below y = 0
                        force += -k_st * y - c_st * v;
                    }
                }
                ds[lay.y] = v;
                ds[lay.v] = force * self.inv_m;
            }
            Mode::Separated => {
                let th = (v / self.v_e).tanh();
                let force = self.m_v_g - self.spring(y, s) - self.c_v * v - self.f_tv * th - f_g;
                ds[lay.y] = v;
                ds[lay.v] = force * self.inv_mv;
            }
        }
    }

    /// 3.1 chamber A (and 3.4 chamber B) receiving `q_in` (and `q_b`).
    #[inline]
    fn chamber_rates(
        &self,
        r: Regime,
        q_in: f64,
        q_b: Option<(f64, f64)>,
        s: &Vector,
        ds: &mut Vector,
    ) {
        let lay = &self.lay;
        let p_a = s[lay.pa];
        // 3.1: (V0 + A y_p)/E dp_A/dt = Q_in - A y_p' - k_v p_A, held >= p_min
        let (y_p, v_p) = self.piston(r, s[lay.y], s[lay.v]);
        let vol = self.v0 + self.a * y_p;
        let rate = self.e_eff(p_a) / vol * (q_in - self.a * v_p - self.k_v * p_a);
        ds[lay.pa] = self.floor(p_a, rate);
        if let (Some(d), Some(k), Some(q)) = (&self.dbl, lay.pb, q_b) {
            ds[k] = d.chamber_rate(self, q, y_p, v_p, s[k]);
        }
    }

    /// The extension states of 4.1 `spring_surge` and `sensor_lag`.
    #[inline]
    fn extension_rates(&self, s: &Vector, ds: &mut Vector) {
        let lay = &self.lay;
        let y = s[lay.y];
        // 4.1 spring_surge: m_sp y_sp'' = 2k (y - y_sp) - 2k y_sp - c_sp y_sp'
        if let (Some((two_k, inv_msp, c_sp)), Some(ky), Some(kv)) =
            (self.ext.surge, lay.ysp, lay.vsp)
        {
            let ysp = s[ky];
            let vsp = s[kv];
            ds[ky] = vsp;
            ds[kv] = (two_k * (y - ysp) - two_k * ysp - c_sp * vsp) * inv_msp;
        }
        // 4.1 sensor_lag: tau_m y_m' = (y - y_rest) - y_m
        if let (Some(inv_tau), Some(k)) = (self.ext.inv_tau_m, lay.ym) {
            ds[k] = ((y - self.y_rest) - s[k]) * inv_tau;
        }
    }

    /// Initial state (MODEL.md 3.2): valve closed at rest, coil and spool at the steady state of
    /// the input at `t0`, `p_A = pa0`, extension states at rest. Returns the state and the
    /// initial mode (`Seated`, or `Together` with a compliant seat).
    pub fn initial_state(&self, p: &Params, t0: f64) -> Vector {
        let lay = &self.lay;
        let mut s = [0.0; NMAX];
        let u0 = self.input.at(t0);
        let i0 = if self.voltage {
            servovalve::steady_current(p, u0)
        } else {
            u0
        };
        if let Some(k) = lay.i {
            s[k] = i0;
        }
        let p_a = self.pa0;
        let di = i0 - self.sv.i_0;
        // Drop across the edge the steady spool opens (the sign of x is that of its gain * di).
        let gain = match self.model {
            ServovalveModel::Reduced => self.sv.k_x,
            ServovalveModel::TwoStage | ServovalveModel::FlapperNozzle => {
                self.sv.g_arm * self.sv.k_i
            }
        };
        let dp = if gain * di >= 0.0 {
            self.p_s - p_a
        } else {
            match &self.dbl {
                Some(d) => self.p_s - d.pb0, // 3.4: edge PB is the active one
                None => p_a - self.p_t,
            }
        };
        let x = servovalve::steady_spool(p, self.model, i0, dp, self.sv.kappa.unwrap_or(0.0));
        s[lay.x] = x;
        if let Some(kp) = lay.phi {
            // armature balance K_a phi = k_i (i - i_0) - k_s l_s x
            s[kp] = (self.sv.k_i * di - self.sv.ksls * x) / self.sv.k_a;
        }
        s[lay.pa] = p_a;
        let y0 = match self.ext.seat {
            Some((k_st, _)) => {
                let f = self.a * p_a + self.m_g - self.f0 - self.a_z * self.pcyl_at(t0);
                (f / (self.k + k_st)).min(0.0)
            }
            None => 0.0,
        };
        s[lay.y] = y0;
        if let Some(k) = lay.psv {
            s[k] = self.p_s;
        }
        if let Some(k) = lay.pv {
            s[k] = p_a;
        }
        if let Some(k) = lay.ym {
            s[k] = y0 - self.y_rest;
        }
        if let Some(k) = lay.ysp {
            s[k] = 0.5 * y0;
        }
        if let (Some(d), Some(k)) = (&self.dbl, lay.pb) {
            s[k] = d.pb0;
        }
        s
    }

    /// Measured lift for state `s` (MODEL.md 4.1 sensor_lag and seat_compliance zero).
    #[inline]
    pub fn measured_lift(&self, s: &Vector) -> f64 {
        match self.lay.ym {
            Some(k) => s[k],
            None => s[self.lay.y] - self.y_rest,
        }
    }
}

/// The drive in one regime, as the integrator sees it.
pub(crate) struct InMode<'d, 'a> {
    pub drive: &'d Drive<'a>,
    pub regime: Regime,
}

/// Time increment for the explicit time derivative (the model is linear in the input and in
/// `p_cyl`, so the difference quotient is exact up to rounding).
const DT_INPUT: f64 = 1e-7;

impl System for InMode<'_, '_> {
    fn dim(&self) -> usize {
        self.drive.lay.n
    }

    #[inline]
    fn rhs(&self, t: f64, y: &Vector, dy: &mut Vector) {
        let d = self.drive;
        d.rhs_with(self.regime, d.input.at(t), d.pcyl_at(t), y, dy);
    }

    fn rhs_t(&self, t: f64, y: &Vector, f0: &Vector, ft: &mut Vector) -> bool {
        let d = self.drive;
        let du = d.input.slope_right(t);
        let dpc = d.pcyl.as_ref().map_or(0.0, |s| s.slope_right(t));
        if du == 0.0 && dpc == 0.0 {
            return false;
        }
        let mut f1 = [0.0; NMAX];
        d.rhs_with(
            self.regime,
            d.input.at(t) + du * DT_INPUT,
            d.pcyl_at(t) + dpc * DT_INPUT,
            y,
            &mut f1,
        );
        for i in 0..d.lay.n {
            ft[i] = (f1[i] - f0[i]) / DT_INPUT;
        }
        true
    }

    fn scale(&self, i: usize) -> f64 {
        self.drive.scale(i)
    }
}
