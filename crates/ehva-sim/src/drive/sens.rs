//! Forward sensitivities of a lift trace (issue 13): the derivatives of the recorded channels
//! with respect to model parameters and the initial chamber pressure, integrated alongside the
//! state by the staggered direct method ([`simulate_lift_sens`]).
//!
//! # Method
//! - **Between events** (CVODES/AMICI's staggered scheme on RODAS4): after each accepted
//!   nominal step the sensitivity `s = dy/dtheta` takes the same step with the same LU
//!   factorisation ([`Factor::tangents`]); each stage's right-hand side `f_y S_i + f_theta` is
//!   one right-hand side of the drive built at `theta + eps` and evaluated at
//!   `Y_i + eps S_i`, less the nominal stage value. The terms of `dJ/dtheta` are dropped (a
//!   W-method of the sensitivity equations); the tests below measure the result against
//!   central finite differences of whole simulations. The dense output of `s` uses the
//!   stepper's interpolant, so rows are sampled exactly as the state is.
//! - **Events** (mode switches, stops, seating, plastic impacts of MODEL.md 3.2): at a located
//!   event `tau` with event function `g` and reset `R` ([`events::g`], [`events::apply`]),
//!   `dtau/dtheta = -(g_y s^- + g_theta) / (g_y f^- + g_t)` and
//!   `s^+ = R_y s^- + R_theta + (R_y f^- - f^+) dtau/dtheta`; `g` and `R` are differenced
//!   (directional, at `theta + eps` along `s^-`; in time along `f^-`). An event that holds from
//!   the start of a step that began at an earlier event at the same instant inherits that
//!   event's `dtau/dtheta`.
//! - **Initial state**: the difference of the initial states of the perturbed and nominal
//!   drives (the steady spool, the compliant-seat rest position and `p_A0`).
//! - **Projections**: a resting mode pins `y, y'` (their sensitivities are 0); a chamber
//!   pressure lifted onto the vapour floor has sensitivity 0 there.
//! - **Outputs**: `y_m` (through `sensor_lag` and the `seat_compliance` zero `y_rest`, both
//!   functions of the parameters) and `x_m` (the clamped spool) are differenced along `s` like
//!   the stages; `pA_Pa`, `y` and the current state are components of `s`.
//!
//! A direction whose perturbation changes the state layout (an effect parameter at its null,
//! e.g. `tau_m = 0`, which adds the sensor state when moved) has no sensitivity here:
//! [`SimError::InvalidInput`], and callers fall back to finite differences.
//!
//! **Cost and accuracy** (measured, release build, a 60 ms bench-like trace at `rtol = 1e-7`):
//! a simulation with 5 directions costs 4.0 plain simulations (forward differences: 5); each
//! direction adds 6 right-hand sides and 6 solves per accepted step, against about 13
//! right-hand sides and one LU of the nominal step. Against central differences of whole
//! simulations at `rtol = 1e-9`, columns agree to 0.2-0.3 % of their norm for the main
//! parameters and to 1-2 % for the sharpest effect parameters (tests below).
//!
//! The increments `eps` are the caller's ([`Direction`]): small against the parameter, so that
//! `Y_i + eps S_i` stays within the linear range of the right-hand side, large against the
//! rounding of the state (1e-7 relative is both for the drive's parameters).

use super::events::{self, Trigger};
use super::model::{Drive, InMode, Regime};
use super::{integrate_tracked, validate, LiftOutput, LiftRun, Mode, SimOptions, Tracker};
use crate::effects::EffectSet;
use crate::integrate::{Factor, Step, System, TangentDir, Vector, NMAX};
use crate::params::Params;
use crate::SimError;

/// What a sensitivity is taken with respect to, with the increment of its directional
/// differences (in the unit of the parameter).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Direction<'s> {
    /// A parameter of MODEL.md 5 by symbol ([`Params::get`]).
    Param { symbol: &'s str, step: f64 },
    /// The initial chamber pressure `pa0_pa` of the run [Pa].
    InitialPressure { step_pa: f64 },
}

/// The derivatives of the recorded channels of a [`LiftOutput`] with respect to one
/// [`Direction`], one value per row (SI per SI).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LiftSensitivity {
    pub y_m: Vec<f64>,
    pub y_true_m: Vec<f64>,
    pub pa_pa: Vec<f64>,
    pub x_m: Vec<f64>,
    pub i_a: Vec<f64>,
}

/// Time increment of the differences of `g` and `R` along the flow [s]: far below the
/// fastest motion of interest, far above the rounding of the event time.
const DT_FLOW_S: f64 = 1e-9;

/// [`super::simulate_lift`] with the forward sensitivities of its channels in each of `dirs`
/// (module docs).
pub fn simulate_lift_sens(
    p: &Params,
    effects: EffectSet,
    run: &LiftRun,
    opts: &SimOptions,
    dirs: &[Direction],
) -> Result<(LiftOutput, Vec<LiftSensitivity>), SimError> {
    validate(run, opts)?;
    let drive = Drive::new(p, effects, run, opts)?;
    let mut tangents = Vec::with_capacity(dirs.len());
    for dir in dirs {
        let (mut q, mut r) = (p.clone(), *run);
        let eps = match *dir {
            Direction::Param { symbol, step } => {
                let v = p
                    .get(symbol)
                    .ok_or_else(|| SimError::UnknownParameter(symbol.to_string()))?;
                q.set(symbol, v + step)?;
                (v + step) - v
            }
            Direction::InitialPressure { step_pa } => {
                r.pa0_pa = run.pa0_pa + step_pa;
                r.pa0_pa - run.pa0_pa
            }
        };
        if !(eps.is_finite() && eps != 0.0) {
            return Err(SimError::InvalidInput(format!(
                "sensitivity {dir:?}: the increment is zero or not finite"
            )));
        }
        let dp = Drive::new(&q, effects, &r, opts)?;
        if dp.lay != drive.lay {
            return Err(SimError::InvalidInput(format!(
                "no sensitivity for {dir:?}: the increment changes the state layout (an \
                 effect leaves its null)"
            )));
        }
        tangents.push(Tangent {
            drive: dp,
            params: q,
            eps,
            s: [0.0; NMAX],
            step: None,
            last_event: None,
            out: LiftSensitivity::default(),
        });
    }
    let s0 = drive.initial_state(p, run.t_s[0]);
    let mode = if drive.rigid_seat() {
        Mode::Seated
    } else {
        Mode::Together
    };
    let mut sens = Sens { tangents };
    let out = integrate_tracked(&drive, run, opts, s0, mode, &mut sens)?;
    Ok((out, sens.tangents.into_iter().map(|t| t.out).collect()))
}

/// One direction's sensitivity as it is integrated.
struct Tangent<'a> {
    /// The drive at `theta + eps`.
    drive: Drive<'a>,
    params: Params,
    eps: f64,
    /// The sensitivity at the current time (the start of the next step).
    s: Vector,
    /// The tangent of the step just taken (dense output), until the loop moves on.
    step: Option<Step>,
    /// `(tau, dtau/dtheta)` of the last event.
    last_event: Option<(f64, f64)>,
    out: LiftSensitivity,
}

impl Tangent<'_> {
    /// The sensitivity at `t`: on the current step's dense output, else the current one.
    fn at(&self, t: f64) -> Vector {
        match &self.step {
            Some(st) if t >= st.t0 && t <= st.t1 => {
                let mut v = [0.0; NMAX];
                st.eval(t, &mut v);
                v
            }
            _ => self.s,
        }
    }

    /// Directional difference of a function of the drive and state along `s` at `y`.
    fn along<F: Fn(&Drive, &Vector) -> f64>(&self, d: &Drive, y: &Vector, s: &Vector, f: F) -> f64 {
        let n = d.lay.n;
        let mut yp = *y;
        for k in 0..n {
            yp[k] += self.eps * s[k];
        }
        (f(&self.drive, &yp) - f(d, y)) / self.eps
    }
}

/// Pins the sensitivities of the frozen coordinates of a resting mode.
fn pin(d: &Drive, mode: Mode, s: &mut Vector) {
    if matches!(mode, Mode::Seated | Mode::AtStop) {
        s[d.lay.y] = 0.0;
        s[d.lay.v] = 0.0;
    }
}

struct Sens<'a> {
    tangents: Vec<Tangent<'a>>,
}

fn rhs_in(d: &Drive, r: Regime, t: f64, y: &Vector) -> Vector {
    let mut f = [0.0; NMAX];
    InMode {
        drive: d,
        regime: r,
    }
    .rhs(t, y, &mut f);
    f
}

/// `R(y)`: the reset of `tr` at `t` applied to `y` by drive `d`; refused when it lands in
/// another regime than the nominal one (the event sequence must not change).
fn reset(d: &Drive, tr: Trigger, t: f64, y: &Vector, r1: Regime) -> Result<Vector, SimError> {
    let mut out = *y;
    let mut scratch = Vec::new();
    let r = events::apply(d, tr, t, &mut out, &mut scratch);
    if r != r1 {
        return Err(SimError::Integration {
            t_s: t,
            reason: format!("sensitivity: a perturbed reset of {tr:?} lands in {r:?}, not {r1:?}"),
        });
    }
    Ok(out)
}

impl Tracker for Sens<'_> {
    const ON: bool = true;

    fn start(&mut self, d: &Drive, r: Regime, t: f64, s: &Vector) -> Result<(), SimError> {
        let n = d.lay.n;
        for tg in &mut self.tangents {
            let sp = tg.drive.initial_state(&tg.params, t);
            for k in 0..n {
                tg.s[k] = (sp[k] - s[k]) / tg.eps;
            }
            pin(d, r.mode, &mut tg.s);
        }
        Ok(())
    }

    fn step(&mut self, _d: &Drive, r: Regime, _step: &Step, f: &Factor) {
        let dirs: Vec<TangentDir<InMode>> = self
            .tangents
            .iter()
            .map(|tg| TangentDir {
                sys: InMode {
                    drive: &tg.drive,
                    regime: r,
                },
                eps: tg.eps,
                s0: &tg.s,
            })
            .collect();
        let steps = f.tangents(&dirs);
        for (tg, st) in self.tangents.iter_mut().zip(steps) {
            tg.step = Some(st);
        }
    }

    fn record(&mut self, d: &Drive, t: f64, mode: Mode, st: &Vector) {
        let lay = d.lay;
        for tg in &mut self.tangents {
            let mut sv = tg.at(t);
            pin(d, mode, &mut sv);
            let y_m = tg.along(d, st, &sv, |dr, y| dr.measured_lift(y));
            let x_m = tg.along(d, st, &sv, |dr, y| dr.x_e(y));
            let o = &mut tg.out;
            o.y_m.push(y_m);
            o.x_m.push(x_m);
            o.y_true_m.push(sv[lay.y]);
            o.pa_pa.push(sv[lay.pa]);
            o.i_a.push(lay.i.map_or(0.0, |k| sv[k]));
        }
    }

    fn advance(&mut self) {
        for tg in &mut self.tangents {
            if let Some(st) = tg.step.take() {
                tg.s = st.y1;
            }
        }
    }

    fn event(
        &mut self,
        d: &Drive,
        tr: Trigger,
        te: f64,
        r0: Regime,
        minus: &Vector,
        r1: Regime,
        plus: &Vector,
    ) -> Result<(), SimError> {
        let n = d.lay.n;
        let dt = DT_FLOW_S;
        // g_y f^- + g_t, and R_y f^-, differenced along the flow before the event
        let fm = rhs_in(d, r0, te, minus);
        let (mut ya, mut yb) = (*minus, *minus);
        for k in 0..n {
            ya[k] += dt * fm[k];
            yb[k] -= dt * fm[k];
        }
        let g_dot = (events::g(d, tr, te + dt, &ya) - events::g(d, tr, te - dt, &yb)) / (2.0 * dt);
        let ra = reset(d, tr, te, &ya, r1)?;
        let fp = rhs_in(d, r1, te, plus);
        let mut jump = [0.0; NMAX]; // R_y f^- - f^+
        for k in 0..n {
            jump[k] = (ra[k] - plus[k]) / dt - fp[k];
        }
        let g0 = events::g(d, tr, te, minus);
        for tg in &mut self.tangents {
            let t0 = tg.step.as_ref().map_or(te, |s| s.t0);
            let mut sm = tg.at(te);
            pin(d, r0.mode, &mut sm);
            let mut yq = *minus;
            for k in 0..n {
                yq[k] += tg.eps * sm[k];
            }
            let dtau = match tg.last_event {
                // held from the start of a step that began at an event at this instant
                Some((tl, dl)) if tl == te && t0 == te => dl,
                _ => -((events::g(&tg.drive, tr, te, &yq) - g0) / tg.eps) / g_dot,
            };
            if !dtau.is_finite() {
                return Err(SimError::Integration {
                    t_s: te,
                    reason: format!("sensitivity: the event {tr:?} is grazing (g' = {g_dot:e})"),
                });
            }
            let rq = reset(&tg.drive, tr, te, &yq, r1)?;
            for k in 0..n {
                tg.s[k] = (rq[k] - plus[k]) / tg.eps + jump[k] * dtau;
            }
            tg.step = None;
            tg.last_event = Some((te, dtau));
        }
        Ok(())
    }

    fn project(&mut self, d: &Drive, mode: Mode, _s: &Vector, floored: bool) {
        for tg in &mut self.tangents {
            pin(d, mode, &mut tg.s);
            if floored {
                tg.s[d.lay.pa] = 0.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::effects::{Effect, Scale, Target};
    use crate::Input;

    /// `n` rows at 50 kHz of u 0 -> 10 V at 2 ms -> `u_close` at 14 ms (the bench's
    /// rectangular command; -10 V closes with the full return opening).
    fn input(n: usize, u_close: f64) -> (Vec<f64>, Vec<f64>) {
        let t: Vec<f64> = (0..n).map(|k| k as f64 * 2e-5).collect();
        let u = t
            .iter()
            .map(|&t| match t {
                t if t < 0.002 - 1e-9 => 0.0,
                t if t < 0.014 - 1e-9 => 10.0,
                _ => u_close,
            })
            .collect();
        (t, u)
    }

    fn lift_run<'a>(t: &'a [f64], u: &'a [f64]) -> LiftRun<'a> {
        LiftRun {
            t_s: t,
            input: Input::Voltage(u),
            supply_pressure_pa: 10e6,
            tank_pressure_pa: 0.0,
            spring_preload_n: None,
            pcyl_pa: None,
            pa0_pa: 2e5,
        }
    }

    fn base() -> Params {
        Params {
            V0: 2e-6,
            k_v: 1e-12,
            F_t: 20.0,
            C: 15.0,
            ..Params::default()
        }
    }

    /// An effect's parameters away from their nulls: the middle of their ranges.
    fn switch_on(p: &mut Params, e: Effect) {
        for q in e.params() {
            let v = match q.scale {
                Scale::Log => (q.lower * q.upper).sqrt(),
                Scale::Linear => 0.5 * (q.lower + q.upper),
            };
            p.set(q.symbol, v).unwrap();
        }
    }

    const REL: f64 = 1e-7;

    fn direction(p: &Params, symbol: &str) -> Direction<'static> {
        let symbol: &'static str = Box::leak(symbol.to_string().into_boxed_str());
        Direction::Param {
            symbol,
            step: REL * p.get(symbol).unwrap().abs(),
        }
    }

    /// Relative error of each sensitivity column (rows of `y_m` and `pA_Pa` weighted as in a
    /// bench fit) against central differences of whole simulations at a tight tolerance.
    fn errors(p: &Params, eff: EffectSet, u_close: f64, symbols: &[&str]) -> Vec<(String, f64)> {
        let (t, u) = input(1501, u_close);
        let run = lift_run(&t, &u);
        // the sensitivities at a lift fit's tolerance, the differences of an oracle 100x tighter
        let opts = SimOptions {
            rtol: 1e-7,
            ..SimOptions::default()
        };
        let fd_opts = SimOptions {
            rtol: 1e-9,
            ..SimOptions::default()
        };
        let hrel = 1e-4;
        let mut dirs: Vec<Direction> = symbols.iter().map(|s| direction(p, s)).collect();
        dirs.push(Direction::InitialPressure { step_pa: 0.1 });
        let (nominal, sens) = simulate_lift_sens(p, eff, &run, &opts, &dirs).unwrap();
        // the nominal trajectory is the plain simulation's, bit for bit
        assert!(nominal == super::super::simulate_lift(p, eff, &run, &opts).unwrap());
        let mut out = Vec::new();
        for (dir, s) in dirs.iter().zip(&sens) {
            let (name, fd) = match *dir {
                Direction::Param { symbol, .. } => {
                    let v = p.get(symbol).unwrap();
                    let h = hrel * v.abs();
                    let at = |x: f64| {
                        let mut q = p.clone();
                        q.set(symbol, x).unwrap();
                        super::super::simulate_lift(&q, eff, &run, &fd_opts).unwrap()
                    };
                    (symbol.to_string(), (at(v + h), at(v - h), 2.0 * h))
                }
                Direction::InitialPressure { .. } => {
                    let at = |x: f64| {
                        let r = LiftRun { pa0_pa: x, ..run };
                        super::super::simulate_lift(p, eff, &r, &fd_opts).unwrap()
                    };
                    ("pA0".to_string(), (at(2e5 + 1e3), at(2e5 - 1e3), 2e3))
                }
            };
            let (a, b, d) = fd;
            // In the weighted residual space of a bench fit (1 um, 10 kPa). Central
            // differences are not derivatives at rows the two perturbed times of an event
            // straddle (there they difference across the jump of the rates): those rows are
            // left out.
            let straddled = |tk: f64| {
                a.events.len() != b.events.len()
                    || a.events
                        .iter()
                        .zip(&b.events)
                        .any(|(ea, eb)| tk >= ea.t_s.min(eb.t_s) && tk <= ea.t_s.max(eb.t_s))
            };
            let (mut num, mut den) = (0.0, 0.0);
            for (k, &tk) in t.iter().enumerate() {
                if straddled(tk) {
                    continue;
                }
                let fy = (a.y_m[k] - b.y_m[k]) / d / 1e-6;
                let fp = (a.pa_pa[k] - b.pa_pa[k]) / d / 1e4;
                num += (s.y_m[k] / 1e-6 - fy).powi(2) + (s.pa_pa[k] / 1e4 - fp).powi(2);
                den += fy * fy + fp * fp;
            }
            let e = (num / den).sqrt();
            out.push((name, e));
        }
        out
    }

    const MAIN: [&str; 9] = ["C", "F_t", "k_v", "E", "V0", "K_QS", "K_QT", "x0S", "x0T"];

    /// Tolerances (relative to the column norm in weighted residual space). Measured at the
    /// fit tolerance: the main parameters and `pA0` agree to 0.2-0.3 %, the shape parameters
    /// of the sharper effects (seat stiffness, Stribeck, laminar transition) to 1-2 %; the
    /// error shrinks with `rtol` (to ~0.05 % and <= 1 % at 1e-9): the W-method tangent's
    /// truncation, not a missing term (a dropped event correction or initial sensitivity
    /// gives errors of order 1). A 1 % error of a Jacobian column moves a Gauss-Newton step
    /// and a standard error by about 1 %.
    const TOL_MAIN: f64 = 5e-3;
    const TOL_EFFECT: f64 = 3e-2;

    fn check(e: &[(String, f64)], effect_params: &[&str], what: &str) {
        for (name, err) in e {
            let tol = if effect_params.contains(&name.as_str()) {
                TOL_EFFECT
            } else {
                TOL_MAIN
            };
            eprintln!("{what}: {name}: {err:.2e}");
            assert!(
                *err < tol,
                "{what}: {name}: error {err:e} of the column norm"
            );
        }
    }

    #[test]
    fn sens_baseline_matches_central_differences() {
        // mode A (return at the overlap) and B (full return opening): opening, piston stop,
        // separation, rejoins, stop release and seating
        for u_close in [-1.2, -10.0] {
            let e = errors(&base(), EffectSet::NONE, u_close, &MAIN);
            check(&e, &[], &format!("baseline, u_close {u_close}"));
        }
    }

    #[test]
    fn sens_each_dynamic_effect_matches_central_differences() {
        for eff in Effect::ALL.into_iter().filter(|e| e.acts_on(Target::Drive)) {
            let mut p = base();
            switch_on(&mut p, eff);
            let own: Vec<&str> = eff.params().iter().map(|q| q.symbol).collect();
            let mut symbols: Vec<&str> = vec!["C", "F_t", "E", "K_QS"];
            symbols.extend(own.iter().filter(|s| p.get(s).unwrap() != 0.0));
            let e = errors(&p, EffectSet::NONE.with(eff), -10.0, &symbols);
            check(&e, &own, eff.name());
        }
    }

    #[test]
    fn sens_refuses_a_direction_that_switches_an_effect_on() {
        let (t, u) = input(200, -10.0);
        let p = base(); // tau_m = 0: sensor_lag at its null, no sensor state
        let dirs = [Direction::Param {
            symbol: "tau_m",
            step: 1e-9,
        }];
        let eff = EffectSet::NONE.with(Effect::SensorLag);
        let r = simulate_lift_sens(&p, eff, &lift_run(&t, &u), &SimOptions::default(), &dirs);
        assert!(matches!(r, Err(SimError::InvalidInput(_))), "{r:?}");
    }
}
