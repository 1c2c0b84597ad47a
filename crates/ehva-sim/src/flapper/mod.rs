//! The flapper-nozzle two-stage servovalve of MODEL.md 1.4 (seed 003), and the spool-only
//! dynamics of the reduced (1.2) and two-stage (1.3) models, for the dynamic servovalve tests of
//! DATA.md (`step_response`, `frequency_response`) at no load (`p_L = 0`).
//!
//! # Model (MODEL.md 1.4)
//! States `theta, theta', p_1L, p_1D, x, x'`. Torque motor with jet torque and feedback spring
//! (seed eq. 1), two nozzle / spool-end chambers with end-to-end leakage (eqs. 3a, 3b), spool
//! with steady and transient flow forces (eq. 4), critical-centre main stage `Q_SV = K_q x`
//! (eq. 5). Integrated with [`crate::integrate::Rodas4`] (stiff: the chamber time constant is
//! about 0.2 ms and the spool rings near 5 kHz on the chamber stiffness), stopping at every row
//! of the (piecewise linear) current input, from the rest state at the first row.
//!
//! # Effects (MODEL.md 1.4.2), each switched off = exactly its null
//! - `spool_friction`: `F_ts sgn_e(x')`, `sgn_e(v) = tanh(v / 1e-4 m/s)`; `F_ts` is used only
//!   when the effect is on (the baseline is Table 1's `F_str = 0`).
//! - `hysteresis`: the torque is `k_i i_e`, `i_e` the current through the play operator of
//!   half-width `h` in time order, starting centred on the first row's current. The input is
//!   linear between rows, hence monotone on each segment, so the play state at a row and the
//!   clamp `i_e = clamp(e_k, i - h, i + h)` inside the segment are the exact continuous-time
//!   operator. With `h = 0` the clamp returns `i` bit for bit.
//! - `flapper_null_bias`: `x_f = r_f theta + x_fb` in the gaps (and so in `T_j`).
//!
//! # Readings (also in docs/READINGS.md, "## flapper")
//! - The tank pressure `p_T` is the run's `tank_pressure_Pa`; the load pressure is 0 (DATA.md:
//!   A and B joined through a flow meter).
//! - `ssqrt` is the exact signed root: the pilot drops stay far from 0 (no `p_num` smoothing).
//! - The spool has no travel stop in 1.4 (`x_max` is not used); `Q_SV = K_q x` for both signs.

mod spool;
#[cfg(test)]
mod tests;

pub use spool::{simulate_spool, SpoolOutput};

use crate::effects::{Effect, EffectSet, Target};
use crate::integrate::{Rodas4, StepError, System, Tolerance, Vector, NMAX};
use crate::params::{finite, non_negative, positive, Params};
use crate::{ServovalveModel, SimError};
use std::f64::consts::PI;

/// Regularisation speed of the spool's Coulomb sign (MODEL.md 1.4: `v_e = 1e-4 m/s`).
pub const V_E_SPOOL: f64 = 1.0e-4;

/// A run of a dynamic servovalve test: current samples (linear in between) and pressures.
#[derive(Debug, Clone, Copy)]
pub struct ServoRun<'a> {
    /// Sample times [s], strictly increasing (at least two).
    pub t_s: &'a [f64],
    /// Coil current per sample [A] (the amplifier is current driven).
    pub i_a: &'a [f64],
    pub supply_pressure_pa: f64,
    pub tank_pressure_pa: f64,
}

/// Integrator settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoOptions {
    /// Relative tolerance; the absolute one is `rtol` times each state's physical scale.
    pub rtol: f64,
    /// Largest step [s].
    pub max_step_s: f64,
}

impl Default for ServoOptions {
    fn default() -> Self {
        ServoOptions {
            rtol: 1e-7,
            max_step_s: 1e-3,
        }
    }
}

/// The simulated flapper-nozzle valve at the run's rows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FlapperOutput {
    pub theta_rad: Vec<f64>,
    pub theta_rate_rad_s: Vec<f64>,
    pub p1l_pa: Vec<f64>,
    pub p1d_pa: Vec<f64>,
    pub x_m: Vec<f64>,
    pub x_rate_m_s: Vec<f64>,
    /// No-load flow `Q_SV = K_q x`.
    pub q_m3s: Vec<f64>,
    /// Current the torque motor acts on (after `hysteresis`).
    pub i_e_a: Vec<f64>,
    pub stats: crate::integrate::SolverStats,
}

impl FlapperOutput {
    /// `p_d = p_1L - p_1D` per row.
    pub fn pd_pa(&self) -> Vec<f64> {
        self.p1l_pa
            .iter()
            .zip(&self.p1d_pa)
            .map(|(a, b)| a - b)
            .collect()
    }
}

/// Signed square root (MODEL.md 1.4 `ssqrt`).
#[inline]
fn ssqrt(d: f64) -> f64 {
    d.signum() * d.abs().sqrt()
}

/// Refuses the effects that do not act on the spool of `model` (MODEL.md 1.4.2).
pub(crate) fn check_effects(
    effects: EffectSet,
    model: ServovalveModel,
    what: &str,
) -> Result<(), SimError> {
    for e in effects.iter() {
        if !e.acts_on(Target::Spool(model)) {
            return Err(SimError::EffectNotApplicable {
                effect: e.name().to_string(),
                what: what.to_string(),
            });
        }
    }
    Ok(())
}

/// Validates the run's arrays and pressures.
pub(crate) fn check_run(run: &ServoRun) -> Result<(), SimError> {
    let bad = |m: &str| Err(SimError::InvalidInput(m.to_string()));
    if run.t_s.len() < 2 || run.t_s.len() != run.i_a.len() {
        return bad(
            "a dynamic servovalve run needs at least two rows of t_s and i_A, equally long",
        );
    }
    if run.t_s.iter().chain(run.i_a).any(|v| !v.is_finite()) {
        return bad("non-finite t_s or i_A");
    }
    if run.t_s.windows(2).any(|w| w[1] <= w[0]) {
        return bad("t_s must be strictly increasing");
    }
    let (ps, pt) = (run.supply_pressure_pa, run.tank_pressure_pa);
    if !(ps.is_finite() && pt.is_finite() && ps > pt) {
        return bad("the supply pressure must be finite and above the tank pressure");
    }
    Ok(())
}

/// The current the torque motor acts on: the input, linear between rows, through the play
/// operator of half-width `h` (MODEL.md 1.4.2 `hysteresis`; `h = 0`: the input itself).
#[derive(Debug)]
pub(crate) struct PlayInput<'a> {
    t: &'a [f64],
    i: &'a [f64],
    /// Play state at each row.
    e: Vec<f64>,
    h: f64,
}

impl<'a> PlayInput<'a> {
    pub fn new(t: &'a [f64], i: &'a [f64], h: f64) -> Self {
        let mut e = Vec::with_capacity(i.len());
        let mut s = i[0];
        for &v in i {
            s = s.clamp(v - h, v + h);
            e.push(s);
        }
        PlayInput { t, i, e, h }
    }

    /// Segment `k` with `t` in `[t_k, t_{k+1}]` (clamped to the ends).
    #[inline]
    fn segment(&self, t: f64) -> usize {
        let n = self.t.len();
        self.t
            .partition_point(|&x| x <= t)
            .saturating_sub(1)
            .min(n - 2)
    }

    /// `(i_e, di_e/dt)` at `t` for a step starting at `t` (right derivative).
    pub fn at(&self, t: f64) -> (f64, f64) {
        let k = self.segment(t);
        let (t0, t1) = (self.t[k], self.t[k + 1]);
        let slope = (self.i[k + 1] - self.i[k]) / (t1 - t0);
        let (i, di) = if t <= t0 {
            (self.i[k], if t < t0 { 0.0 } else { slope })
        } else if t >= t1 {
            (self.i[k + 1], 0.0)
        } else {
            (self.i[k] + slope * (t - t0), slope)
        };
        let ie = self.e[k].clamp(i - self.h, i + self.h);
        // the play moves with the input once the input pushes on either end of it
        let engaged = self.h == 0.0
            || (di > 0.0 && i - self.h >= self.e[k])
            || (di < 0.0 && i + self.h <= self.e[k]);
        (ie, if engaged { di } else { 0.0 })
    }

    /// The play output at the first row.
    pub fn first(&self) -> f64 {
        self.e[0]
    }
}

/// Per-run constants of MODEL.md 1.4 (pressures and effects folded in).
#[derive(Debug, Clone)]
pub struct Flapper {
    j: f64,
    c_phi: f64,
    k_a: f64,
    k_i: f64,
    r_f: f64,
    /// Feedback-spring lever `l_fb = r_f + b_f`.
    pub l_fb: f64,
    k_s: f64,
    a_n: f64,
    c_j: f64,
    x_f0: f64,
    x_fb: f64,
    c_c: f64,
    g_o: f64,
    g_n: f64,
    k_lp: f64,
    a_s: f64,
    m_s: f64,
    /// `c_s + c_tr`.
    c_sp: f64,
    f_ts: f64,
    /// `k_s + k_ff`.
    k_sp: f64,
    /// Flow gain `K_q` [m^2/s].
    pub k_q: f64,
    pub p_s: f64,
    pub p_t: f64,
    /// Play half-width (0 when `hysteresis` is off).
    pub h: f64,
}

/// A rest state (all derivatives zero) of the flapper valve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlapperRest {
    pub theta_rad: f64,
    pub p1l_pa: f64,
    pub p1d_pa: f64,
    pub x_m: f64,
}

impl Flapper {
    /// The valve of `p` at supply `p_s` and tank `p_t`, with the effects of 1.4.2 switched on in
    /// `effects` (others are refused).
    pub fn new(p: &Params, effects: EffectSet, p_s: f64, p_t: f64) -> Result<Self, SimError> {
        check_effects(
            effects,
            ServovalveModel::FlapperNozzle,
            "the flapper-nozzle servovalve (MODEL.md 1.4.2 lists spool_friction, hysteresis, \
             flapper_null_bias)",
        )?;
        if !(p_s.is_finite() && p_t.is_finite() && p_s > p_t) {
            return Err(SimError::InvalidInput(
                "the supply pressure must be finite and above the tank pressure".into(),
            ));
        }
        let on = |e: Effect, v: f64| if effects.has(e) { v } else { 0.0 };
        let rho = positive("rho", p.rho)?;
        let c_dn = positive("c_dn", p.c_dn)?;
        let d_n = positive("d_n", p.d_n)?;
        let d_o = positive("d_o", p.d_o)?;
        let d_s = positive("d_s", p.d_s)?;
        let c_dm = positive("c_dm", p.c_dm)?;
        let w = positive("w", p.w)?;
        let r_f = positive("r_f", p.r_f)?;
        let b_f = non_negative("b_f", p.b_f)?;
        let (l_d1, l_d2) = (finite("l_d1", p.l_d1)?, finite("l_d2", p.l_d2)?);
        let alpha = finite("alpha_j", p.alpha_j)?;
        let n_ff = non_negative("n_ff", p.n_ff)?;
        // MODEL.md 1.4, p_L = 0
        let dp = p_s - p_t;
        let c_tr = (l_d2 - l_d1) * c_dm * w * (rho * dp).sqrt();
        let k_ff = n_ff * c_dm * w * alpha.cos() * dp;
        let k_s = positive("k_s", p.k_s)?;
        let f = Flapper {
            j: positive("J", p.J)?,
            c_phi: non_negative("c_phi", p.c_phi)?,
            k_a: finite("k_a", p.k_a)?,
            k_i: finite("k_i", p.k_i)?,
            r_f,
            l_fb: r_f + b_f,
            k_s,
            a_n: PI * d_n * d_n / 4.0,
            c_j: 4.0 * PI * c_dn * c_dn,
            x_f0: positive("x_f0", p.x_f0)?,
            x_fb: finite("x_fb", on(Effect::FlapperNullBias, p.x_fb))?,
            c_c: positive("V_c", p.V_c)? / (2.0 * positive("E", p.E)?),
            g_o: c_dn * (PI * d_o * d_o / 4.0) * (2.0 / rho).sqrt(),
            g_n: c_dn * PI * d_n * (2.0 / rho).sqrt(),
            k_lp: non_negative("k_lp", p.k_lp)?,
            a_s: PI * d_s * d_s / 4.0,
            m_s: positive("m_s", p.m_s)?,
            c_sp: non_negative("c_s", p.c_s)? + c_tr,
            f_ts: non_negative("F_ts", on(Effect::SpoolFriction, p.F_ts))?,
            k_sp: k_s + k_ff,
            k_q: c_dm * w * (dp / rho).sqrt(),
            p_s,
            p_t,
            h: non_negative("h", on(Effect::Hysteresis, p.h))?,
        };
        if f.c_sp < 0.0 || f.k_sp <= 0.0 {
            return Err(SimError::BadParameter {
                symbol: if f.c_sp < 0.0 { "l_d1" } else { "n_ff" }.into(),
                value: if f.c_sp < 0.0 { p.l_d1 } else { p.n_ff },
            });
        }
        Ok(f)
    }

    /// Curtain gaps `(g_L, g_D)` at armature angle `theta` (MODEL.md 1.4, with `x_fb`).
    #[inline]
    pub fn gaps(&self, theta: f64) -> (f64, f64) {
        let x_f = self.r_f * theta + self.x_fb;
        ((self.x_f0 - x_f).max(0.0), (self.x_f0 + x_f).max(0.0))
    }

    /// Jet and nozzle-pressure torque `T_j` (MODEL.md 1.4, seed eq. 1).
    #[inline]
    pub fn jet_torque(&self, theta: f64, p1l: f64, p1d: f64) -> f64 {
        let (gl, gd) = self.gaps(theta);
        self.r_f
            * ((p1l - self.p_t) * (self.a_n + self.c_j * gl * gl)
                - (p1d - self.p_t) * (self.a_n + self.c_j * gd * gd))
    }

    /// Net flows into the two chambers `(Q_L, Q_D)` at rest of the spool (`x' = 0`), without
    /// the volume term (MODEL.md 1.4, eqs. 3a, 3b).
    #[inline]
    pub fn chamber_flows(&self, theta: f64, p1l: f64, p1d: f64) -> (f64, f64) {
        let (gl, gd) = self.gaps(theta);
        let leak = self.k_lp * (p1l - p1d);
        (
            self.g_o * ssqrt(self.p_s - p1l) - self.g_n * gl * ssqrt(p1l - self.p_t) - leak,
            self.g_o * ssqrt(self.p_s - p1d) - self.g_n * gd * ssqrt(p1d - self.p_t) + leak,
        )
    }

    /// Inlet-orifice flow into a chamber at pressure `p1`.
    pub fn orifice_flow(&self, p1: f64) -> f64 {
        self.g_o * ssqrt(self.p_s - p1)
    }

    /// Nozzle flow out of a chamber at pressure `p1` through gap `g`.
    pub fn nozzle_flow(&self, g: f64, p1: f64) -> f64 {
        self.g_n * g * ssqrt(p1 - self.p_t)
    }

    /// Chamber capacitance `C_c = V_c / (2 E)`, spool end area `A_s` and leakage `k_lp`.
    pub fn chamber(&self) -> (f64, f64, f64) {
        (self.c_c, self.a_s, self.k_lp)
    }

    /// The orifice-nozzle divider: the pressure at which the inlet orifice and a nozzle of gap
    /// `g` pass the same flow, `(G_o^2 p_S + (G_n g)^2 p_T) / (G_o^2 + (G_n g)^2)`.
    pub fn divider(&self, g: f64) -> f64 {
        let (a, b) = (self.g_o * self.g_o, (self.g_n * g).powi(2));
        (a * self.p_s + b * self.p_t) / (a + b)
    }

    /// Right-hand side of MODEL.md 1.4 at torque-motor current `i_e`.
    pub fn rhs(&self, i_e: f64, y: &Vector, dy: &mut Vector) {
        let (th, thd, pl, pd, x, xd) = (y[0], y[1], y[2], y[3], y[4], y[5]);
        let spring_tip = self.l_fb * th + x;
        dy[0] = thd;
        dy[1] = (self.k_i * i_e
            - self.c_phi * thd
            - self.k_a * th
            - self.k_s * self.l_fb * spring_tip
            - self.jet_torque(th, pl, pd))
            / self.j;
        let (ql, qd) = self.chamber_flows(th, pl, pd);
        dy[2] = (ql - self.a_s * xd) / self.c_c;
        dy[3] = (qd + self.a_s * xd) / self.c_c;
        dy[4] = xd;
        let friction = if self.f_ts == 0.0 {
            0.0
        } else {
            self.f_ts * (xd / V_E_SPOOL).tanh()
        };
        dy[5] = (self.a_s * (pl - pd)
            - self.c_sp * xd
            - friction
            - self.k_sp * x
            - self.k_s * self.l_fb * th)
            / self.m_s;
    }

    /// Nozzle pressures at rest for a fixed `theta` (flows balanced, `x' = 0`): 2-D Newton from
    /// the two uncoupled dividers, kept inside `(p_T, p_S)`.
    pub fn rest_pressures(&self, theta: f64) -> (f64, f64) {
        let (gl, gd) = self.gaps(theta);
        let (mut pl, mut pd) = (self.divider(gl), self.divider(gd));
        let half_root = |d: f64| 0.5 / d.abs().max(1e-300).sqrt();
        for _ in 0..100 {
            let (fl, fd) = self.chamber_flows(theta, pl, pd);
            let a11 = -self.g_o * half_root(self.p_s - pl)
                - self.g_n * gl * half_root(pl - self.p_t)
                - self.k_lp;
            let a22 = -self.g_o * half_root(self.p_s - pd)
                - self.g_n * gd * half_root(pd - self.p_t)
                - self.k_lp;
            let a12 = self.k_lp;
            let det = a11 * a22 - a12 * a12;
            let dl = -(fl * a22 - a12 * fd) / det;
            let dd = -(a11 * fd - a12 * fl) / det;
            let inside = |p: f64, d: f64| {
                let q = p + d;
                if q >= self.p_s {
                    0.5 * (p + self.p_s)
                } else if q <= self.p_t {
                    0.5 * (p + self.p_t)
                } else {
                    q
                }
            };
            let (nl, nd) = (inside(pl, dl), inside(pd, dd));
            let done = (nl - pl).abs().max((nd - pd).abs()) <= 1e-12 * self.p_s;
            pl = nl;
            pd = nd;
            if done {
                break;
            }
        }
        (pl, pd)
    }

    /// Spool position at rest for `theta` and the pressures (MODEL.md 1.4 eq. 4, `x' = 0`).
    #[inline]
    fn rest_spool(&self, theta: f64, pl: f64, pd: f64) -> f64 {
        (self.a_s * (pl - pd) - self.k_s * self.l_fb * theta) / self.k_sp
    }

    /// Residual of the armature torque balance at rest.
    fn torque_residual(&self, i_e: f64, theta: f64) -> f64 {
        let (pl, pd) = self.rest_pressures(theta);
        let x = self.rest_spool(theta, pl, pd);
        self.k_i * i_e
            - self.k_a * theta
            - self.k_s * self.l_fb * (self.l_fb * theta + x)
            - self.jet_torque(theta, pl, pd)
    }

    /// The rest state at torque-motor current `i_e` (all flows balanced, all rates zero): the
    /// armature angle is the root of the torque balance, bracketed by twice the null gap either
    /// way, found by the Illinois method; pressures and spool follow.
    pub fn rest(&self, i_e: f64) -> Result<FlapperRest, SimError> {
        let span = 2.0 * self.x_f0 / self.r_f;
        let centre = -self.x_fb / self.r_f;
        let (mut a, mut b) = (centre - span, centre + span);
        let (mut fa, mut fb) = (self.torque_residual(i_e, a), self.torque_residual(i_e, b));
        if !(fa > 0.0 && fb < 0.0) {
            return Err(SimError::NoSteadyState(format!(
                "the flapper cannot balance i = {i_e} A within twice its null gap (torque \
                 residuals {fa:e}, {fb:e} N m)"
            )));
        }
        let mut side = 0i8;
        let tol = 1e-15 * span;
        let mut c = centre;
        for _ in 0..300 {
            c = (a * fb - b * fa) / (fb - fa);
            let fc = self.torque_residual(i_e, c);
            if fc == 0.0 || (b - a).abs() <= tol {
                break;
            }
            if fc > 0.0 {
                a = c;
                fa = fc;
                if side == 1 {
                    fb *= 0.5;
                }
                side = 1;
            } else {
                b = c;
                fb = fc;
                if side == -1 {
                    fa *= 0.5;
                }
                side = -1;
            }
        }
        let (pl, pd) = self.rest_pressures(c);
        Ok(FlapperRest {
            theta_rad: c,
            p1l_pa: pl,
            p1d_pa: pd,
            x_m: self.rest_spool(c, pl, pd),
        })
    }

    /// Physical scale of each state (Jacobian increments, absolute tolerances).
    pub fn scale(&self, i: usize) -> f64 {
        let theta = self.x_f0 / self.r_f;
        let omega = 2.0 * PI * 1.0e3;
        match i {
            0 => theta,
            1 => theta * omega,
            2 | 3 => 1e-3 * self.p_s,
            4 => 1e-4,
            _ => 1e-4 * omega,
        }
    }
}

struct FlapperSystem<'a> {
    valve: &'a Flapper,
    input: &'a PlayInput<'a>,
}

impl System for FlapperSystem<'_> {
    fn dim(&self) -> usize {
        6
    }
    fn rhs(&self, t: f64, y: &Vector, dy: &mut Vector) {
        self.valve.rhs(self.input.at(t).0, y, dy);
    }
    fn rhs_t(&self, t: f64, _y: &Vector, _f0: &Vector, ft: &mut Vector) -> bool {
        let di = self.input.at(t).1;
        if di == 0.0 {
            return false;
        }
        *ft = [0.0; NMAX];
        ft[1] = self.valve.k_i * di / self.valve.j;
        true
    }
    fn scale(&self, i: usize) -> f64 {
        self.valve.scale(i)
    }
}

/// Integrates `sys` from `y0` over the rows `t_s`, landing on every row (the input bends
/// there), and calls `record` with each row's state (the first with `y0`).
pub(crate) fn integrate_rows<S: System>(
    sys: &S,
    t_s: &[f64],
    mut y: Vector,
    opts: &ServoOptions,
    mut record: impl FnMut(usize, &Vector),
) -> Result<crate::integrate::SolverStats, SimError> {
    if !(opts.rtol.is_finite() && opts.rtol > 0.0 && opts.max_step_s > 0.0) {
        return Err(SimError::InvalidInput(
            "rtol and max_step_s must be positive".into(),
        ));
    }
    let mut atol = [0.0; NMAX];
    for (k, a) in atol.iter_mut().enumerate().take(sys.dim()) {
        *a = opts.rtol * sys.scale(k);
    }
    let t_end = t_s[t_s.len() - 1];
    let tol = Tolerance {
        rtol: opts.rtol,
        atol,
        h_max: opts.max_step_s,
        h_min: 1e-14 * (1.0 + t_end.abs()),
    };
    let mut stepper = Rodas4::new(1e-7_f64.min(opts.max_step_s));
    record(0, &y);
    let mut t = t_s[0];
    for (k, &t_row) in t_s.iter().enumerate().skip(1) {
        while t < t_row {
            let step = stepper.step(sys, t, &y, t_row, &tol).map_err(|e| match e {
                StepError::StepTooSmall { t, h } => SimError::Integration {
                    t_s: t,
                    reason: format!("step size {h:e} s below the minimum"),
                },
                StepError::NonFinite { t } => SimError::Integration {
                    t_s: t,
                    reason: "non-finite right-hand side".into(),
                },
            })?;
            y = step.y1;
            t = step.t1;
        }
        record(k, &y);
    }
    Ok(stepper.stats)
}

/// Simulates a dynamic run of the flapper-nozzle servovalve (MODEL.md 1.4) from rest at the
/// first row's current.
pub fn simulate_flapper(
    p: &Params,
    effects: EffectSet,
    run: &ServoRun,
    opts: &ServoOptions,
) -> Result<FlapperOutput, SimError> {
    check_run(run)?;
    let valve = Flapper::new(p, effects, run.supply_pressure_pa, run.tank_pressure_pa)?;
    let input = PlayInput::new(run.t_s, run.i_a, valve.h);
    let rest = valve.rest(input.first())?;
    let mut y0 = [0.0; NMAX];
    y0[0] = rest.theta_rad;
    y0[2] = rest.p1l_pa;
    y0[3] = rest.p1d_pa;
    y0[4] = rest.x_m;
    let n = run.t_s.len();
    let mut out = FlapperOutput {
        theta_rad: Vec::with_capacity(n),
        theta_rate_rad_s: Vec::with_capacity(n),
        p1l_pa: Vec::with_capacity(n),
        p1d_pa: Vec::with_capacity(n),
        x_m: Vec::with_capacity(n),
        x_rate_m_s: Vec::with_capacity(n),
        q_m3s: Vec::with_capacity(n),
        i_e_a: Vec::with_capacity(n),
        stats: Default::default(),
    };
    let sys = FlapperSystem {
        valve: &valve,
        input: &input,
    };
    let stats = integrate_rows(&sys, run.t_s, y0, opts, |k, y| {
        out.theta_rad.push(y[0]);
        out.theta_rate_rad_s.push(y[1]);
        out.p1l_pa.push(y[2]);
        out.p1d_pa.push(y[3]);
        out.x_m.push(y[4]);
        out.x_rate_m_s.push(y[5]);
        out.q_m3s.push(valve.k_q * y[4]);
        out.i_e_a.push(input.at(run.t_s[k]).0);
    })?;
    out.stats = stats;
    Ok(out)
}
