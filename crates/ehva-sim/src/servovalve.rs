//! Servovalve steady states (MODEL.md 1): static stands and initial conditions use these.
//! The dynamic equations of the same section: the drive's servovalve stage (1.1-1.3,
//! `drive/servo.rs`), the spool-only dynamics of the dynamic servovalve tests (1.2-1.3,
//! `flapper/spool.rs`) and the flapper-nozzle valve (1.4, `flapper`).
//!
//! Two-stage defaults (MODEL.md 1.3) from seed 003 Table 1: `J` = Jk, `c_phi` = bk,
//! `k_s` = Kops, `l_s` = b, `d_d` = dm, `l_h` = r, `k_i`, `m_s` = mk, `c_s` = kvtr,
//! `F_ts` = Fstr. The table has no counterpart of `chi`, `k_phi` and `xi`: `k_phi = 1e8`,
//! `chi = 8.75` (static gain equal to the reduced `k_x`, stable armature-spool loop) and
//! `xi = 1000` (about 20 % less travel at 10 MPa); see docs/READINGS.md, "## drive".

use crate::params::Params;
use crate::ServovalveModel;
use std::f64::consts::PI;

/// Steady coil current for a voltage (MODEL.md 1.1 with di/dt = 0).
#[inline]
pub fn steady_current(p: &Params, u_v: f64) -> f64 {
    u_v / p.R
}

/// Flow-force stiffness of the two-stage spool per pascal of the active edge drop,
/// `k_ff = (0.72 / sqrt(xi)) pi d_s` [N/(m Pa)] (MODEL.md 1.3).
#[inline]
pub fn k_ff(p: &Params) -> f64 {
    0.72 / p.xi.sqrt() * PI * p.d_s
}

/// Steady spool position [m] (before travel saturation) for current `i_a` with a drop `dp_v_pa`
/// across the active edge.
///
/// - Reduced (MODEL.md 1.2, 4.2 `flow_force`): `x = k_x (i - i_0) / (1 + kappa dp_v)`; pass
///   `kappa = 0` when the effect is off.
/// - Two-stage (MODEL.md 1.3 with all derivatives zero): the armature balance
///   `K_a phi = k_i (i - i_0) - k_s l_s x`, `K_a = k_s l_s^2 + chi (pi d_d^2/4) l_h k_phi`, and the
///   spool balance `(k_s + k_ff dp_v) x = (k_phi A_s - k_s l_s) phi` solved together:
///   `x = G k_i (i - i_0) / (K_a (k_s + k_ff dp_v) + G k_s l_s)`, `G = k_phi A_s - k_s l_s`.
///   The flow-force stiffness is intrinsic here, so `kappa` is not used.
pub fn steady_spool(p: &Params, model: ServovalveModel, i_a: f64, dp_v_pa: f64, kappa: f64) -> f64 {
    let di = i_a - p.i_0;
    match model {
        ServovalveModel::Reduced => p.k_x * di / (1.0 + kappa * dp_v_pa.max(0.0)),
        ServovalveModel::TwoStage => {
            let a_s = PI * p.d_s * p.d_s / 4.0;
            let k_a = p.k_s * p.l_s * p.l_s + p.chi * (PI * p.d_d * p.d_d / 4.0) * p.l_h * p.k_phi;
            let g = p.k_phi * a_s - p.k_s * p.l_s;
            let den = k_a * (p.k_s + k_ff(p) * dp_v_pa.max(0.0)) + g * p.k_s * p.l_s;
            g * p.k_i * di / den
        }
        // MODEL.md 1.4 in the limit of infinite pilot gain (flapper centred, no jet torque):
        // `k_i i = k_s l_fb x`. The exact rest state needs the pressures: `flapper::Flapper::rest`.
        ServovalveModel::FlapperNozzle => p.k_i * i_a / (p.k_s * (p.r_f + p.b_f)),
    }
}

/// The opening the edges see: the spool travel saturates at `+-x_max` (MODEL.md 1.2).
#[inline]
pub fn clamp_travel(p: &Params, x: f64) -> f64 {
    x.clamp(-p.x_max, p.x_max)
}

/// Static spool gain [m/A] of the two-stage model at zero drop: lets a user check that a
/// two-stage parameter set matches a datasheet's `k_x`.
pub fn two_stage_gain(p: &Params) -> f64 {
    steady_spool(p, ServovalveModel::TwoStage, p.i_0 + 1.0, 0.0, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reduced_steady_state_is_k_x_times_current() {
        let p = Params {
            i_0: 1e-3,
            ..Params::default()
        };
        let x = steady_spool(&p, ServovalveModel::Reduced, 0.041, 5e6, 0.0);
        assert!((x - p.k_x * 0.040).abs() < 1e-15);
        // flow force shortens the travel at high drop
        let xf = steady_spool(&p, ServovalveModel::Reduced, 0.041, 5e6, 1e-8);
        assert!((xf - x / 1.05).abs() < 1e-15);
        assert_eq!(clamp_travel(&p, 1.0), p.x_max);
        assert_eq!(clamp_travel(&p, -1.0), -p.x_max);
    }

    #[test]
    fn two_stage_balance_satisfies_both_equations() {
        let p = Params::default();
        let (i, dp) = (0.02, 3e6);
        let x = steady_spool(&p, ServovalveModel::TwoStage, i, dp, 0.0);
        let a_s = PI * p.d_s * p.d_s / 4.0;
        let k_a = p.k_s * p.l_s * p.l_s + p.chi * (PI * p.d_d * p.d_d / 4.0) * p.l_h * p.k_phi;
        let phi = (p.k_i * i - p.k_s * p.l_s * x) / k_a;
        let lhs = (p.k_s + k_ff(&p) * dp) * x;
        let rhs = (p.k_phi * a_s - p.k_s * p.l_s) * phi;
        assert!((lhs - rhs).abs() <= 1e-9 * rhs.abs(), "{lhs} {rhs}");
        // flow-force stiffness reduces the travel
        assert!(steady_spool(&p, ServovalveModel::TwoStage, i, 0.0, 0.0).abs() > x.abs());
        assert!(two_stage_gain(&p) > 0.0);
    }
}
