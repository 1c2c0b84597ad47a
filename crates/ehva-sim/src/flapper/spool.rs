//! Spool-only dynamics of the reduced (MODEL.md 1.2) and two-stage (1.3) servovalve models, for
//! the dynamic servovalve tests (step and frequency response at no load), so that the three
//! models can be fitted to the same dynamic data.
//!
//! Readings (docs/READINGS.md, "## flapper"): at no load the 4-way valve's active edge drops
//! half the valve drop, so the two-stage flow-force stiffness is `k_ff (p_S - p_T)/2`;
//! `spool_friction` on the two-stage spool uses the 1.4 regularisation `v_e = 1e-4 m/s`; the
//! reduced model has no spool force balance, so `spool_friction` does not apply to it.

use super::{check_effects, check_run, integrate_rows, PlayInput, ServoOptions, ServoRun};
use crate::effects::{Effect, EffectSet};
use crate::integrate::{SolverStats, System, Vector, NMAX};
use crate::params::Params;
use crate::servovalve::{k_ff, steady_spool};
use crate::{ServovalveModel, SimError};
use std::f64::consts::PI;

/// Spool position per row (before travel saturation) and the current the valve acts on.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SpoolOutput {
    pub x_m: Vec<f64>,
    pub i_e_a: Vec<f64>,
    pub stats: SolverStats,
}

/// Constants of one run.
struct Spool<'a> {
    model: ServovalveModel,
    p: &'a Params,
    input: PlayInput<'a>,
    /// Two-stage: armature stiffness `K_a`, spool drive `G = k_phi A_s - k_s l_s`, spool
    /// stiffness `k_s + k_ff dp_v`, Coulomb force.
    k_arm: f64,
    g_arm: f64,
    k_spool: f64,
    f_ts: f64,
    dp_v: f64,
}

impl Spool<'_> {
    fn rest(&self, i_e: f64) -> Vector {
        let p = self.p;
        let mut y = [0.0; NMAX];
        let x = steady_spool(p, self.model, i_e, self.dp_v, 0.0);
        match self.model {
            ServovalveModel::TwoStage => {
                y[0] = (p.k_i * (i_e - p.i_0) - p.k_s * p.l_s * x) / self.k_arm;
                y[2] = x;
            }
            _ => y[0] = x,
        }
        y
    }
}

impl System for Spool<'_> {
    fn dim(&self) -> usize {
        match self.model {
            ServovalveModel::TwoStage => 4,
            _ => 2,
        }
    }
    fn rhs(&self, t: f64, y: &Vector, dy: &mut Vector) {
        let p = self.p;
        let i_e = self.input.at(t).0;
        match self.model {
            // MODEL.md 1.3, seed 000 eqs. 1 and 3
            ServovalveModel::TwoStage => {
                dy[0] = y[1];
                dy[1] = (p.k_i * (i_e - p.i_0)
                    - p.c_phi * y[1]
                    - self.k_arm * y[0]
                    - p.k_s * p.l_s * y[2])
                    / p.J;
                dy[2] = y[3];
                let friction = if self.f_ts == 0.0 {
                    0.0
                } else {
                    self.f_ts * (y[3] / super::V_E_SPOOL).tanh()
                };
                dy[3] = (self.g_arm * y[0] - p.c_s * y[3] - friction - self.k_spool * y[2]) / p.m_s;
            }
            // MODEL.md 1.2
            _ => {
                let w = p.w_v;
                dy[0] = y[1];
                dy[1] = w * w * (p.k_x * (i_e - p.i_0) - y[0]) - 2.0 * p.z_v * w * y[1];
            }
        }
    }
    fn rhs_t(&self, t: f64, _y: &Vector, _f0: &Vector, ft: &mut Vector) -> bool {
        let di = self.input.at(t).1;
        if di == 0.0 {
            return false;
        }
        let p = self.p;
        *ft = [0.0; NMAX];
        ft[1] = match self.model {
            ServovalveModel::TwoStage => p.k_i * di / p.J,
            _ => p.w_v * p.w_v * p.k_x * di,
        };
        true
    }
    fn scale(&self, i: usize) -> f64 {
        let omega = match self.model {
            ServovalveModel::TwoStage => 2.0 * PI * 1.0e3,
            _ => self.p.w_v.abs().max(1.0),
        };
        let x = 1e-4;
        match (self.model, i) {
            (ServovalveModel::TwoStage, 0) => 1e-3,
            (ServovalveModel::TwoStage, 1) => 1e-3 * omega,
            (ServovalveModel::TwoStage, 2) | (_, 0) => x,
            _ => x * omega,
        }
    }
}

/// Simulates the spool of the reduced (1.2) or two-stage (1.3) model on a dynamic servovalve
/// run, from rest at the first row's current. Effects: `hysteresis` (both), `spool_friction`
/// (two-stage); the flow through the edges is the caller's (the static edge law at each `x`).
pub fn simulate_spool(
    p: &Params,
    model: ServovalveModel,
    effects: EffectSet,
    run: &ServoRun,
    opts: &ServoOptions,
) -> Result<SpoolOutput, SimError> {
    check_run(run)?;
    let what = match model {
        ServovalveModel::Reduced => {
            "the reduced servovalve dynamics (MODEL.md 1.2 has no spool force balance)"
        }
        ServovalveModel::TwoStage => "the two-stage servovalve dynamics (MODEL.md 1.3)",
        ServovalveModel::FlapperNozzle => {
            return Err(SimError::InvalidInput(
                "the flapper-nozzle model is simulated by flapper::simulate_flapper".into(),
            ))
        }
    };
    check_effects(effects, model, what)?;
    let h = if effects.has(Effect::Hysteresis) {
        p.h
    } else {
        0.0
    };
    if !(h.is_finite() && h >= 0.0) {
        return Err(SimError::BadParameter {
            symbol: "h".into(),
            value: h,
        });
    }
    let dp_v = 0.5 * (run.supply_pressure_pa - run.tank_pressure_pa);
    let a_s = PI * p.d_s * p.d_s / 4.0;
    let sys = Spool {
        model,
        p,
        input: PlayInput::new(run.t_s, run.i_a, h),
        k_arm: p.k_s * p.l_s * p.l_s + p.chi * (PI * p.d_d * p.d_d / 4.0) * p.l_h * p.k_phi,
        g_arm: p.k_phi * a_s - p.k_s * p.l_s,
        k_spool: p.k_s + k_ff(p) * dp_v,
        f_ts: if effects.has(Effect::SpoolFriction) {
            p.F_ts
        } else {
            0.0
        },
        dp_v,
    };
    let bad = [
        ("J", p.J),
        ("m_s", p.m_s),
        ("w_v", p.w_v),
        ("k_x", p.k_x.abs() + 1.0),
    ];
    for (s, v) in bad {
        if !(v.is_finite() && v > 0.0) {
            return Err(SimError::BadParameter {
                symbol: s.into(),
                value: v,
            });
        }
    }
    let y0 = sys.rest(sys.input.first());
    let n = run.t_s.len();
    let mut out = SpoolOutput {
        x_m: Vec::with_capacity(n),
        i_e_a: Vec::with_capacity(n),
        stats: SolverStats::default(),
    };
    let xi = if model == ServovalveModel::TwoStage {
        2
    } else {
        0
    };
    let stats = integrate_rows(&sys, run.t_s, y0, opts, |k, y| {
        out.x_m.push(y[xi]);
        out.i_e_a.push(sys.input.at(run.t_s[k]).0);
    })?;
    out.stats = stats;
    Ok(out)
}
