//! The ER pilot-stage servovalve of seed 002 (MODEL.md 6, device kind `servovalve_er`):
//! the ER valve's static law (6.1), the half-bridge pressure build-up with the fluid's
//! electrical lag (6.2, [`dynamics`]) and the main stage with springs, flow-force stiffness,
//! orifices and the spool-flow feedback on the half-bridges (6.3, [`stage`]).
//!
//! Field strengths `e` are in kV/mm throughout (the law's coefficients were fitted in kV/mm);
//! everything else is SI. The readings this module makes beyond MODEL.md are in
//! `docs/READINGS.md`, section "er": the gap's mean diameter `D_er = 16.9 mm` (inner electrode
//! 15.9 mm plus the 1 mm gap) in both the shear rate and the slit width, and the yield stress
//! `tau_y = k_ty e^2` of the effect `er_yield_stress`.

pub mod dynamics;
pub mod stage;

#[cfg(test)]
mod tests;

use crate::{Effect, EffectSet, Params, SimError};
use std::f64::consts::PI;

/// The static law of one ER valve (MODEL.md 6.1), with the yield stress of `er_yield_stress`
/// when that effect is on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErLaw {
    pub eta_0: f64,
    pub k_eta: f64,
    pub m_eta: f64,
    pub k_lam: f64,
    pub m_lam: f64,
    pub n: f64,
    pub a: f64,
    /// Gap mean diameter [m].
    pub d_m: f64,
    /// Gap height [m].
    pub h_m: f64,
    /// Gap length [m].
    pub l_m: f64,
    /// Yield stress per (kV/mm)^2 [Pa]; 0 = the Carreau law alone.
    pub k_ty: f64,
}

impl ErLaw {
    /// The law of `p`; the yield stress counts only when `er_yield_stress` is in `effects`.
    pub fn new(p: &Params, effects: EffectSet) -> Result<Self, SimError> {
        for (s, v) in [
            ("D_er", p.D_er),
            ("h_er", p.h_er),
            ("l_er", p.l_er),
            ("eta_0", p.eta_0),
            ("a_cy", p.a_cy),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(SimError::BadParameter {
                    symbol: s.into(),
                    value: v,
                });
            }
        }
        if !(p.k_ty >= 0.0 && p.k_ty.is_finite()) {
            return Err(SimError::BadParameter {
                symbol: "k_ty".into(),
                value: p.k_ty,
            });
        }
        Ok(ErLaw {
            eta_0: p.eta_0,
            k_eta: p.k_eta,
            m_eta: p.m_eta,
            k_lam: p.k_lam,
            m_lam: p.m_lam,
            n: p.n_cy,
            a: p.a_cy,
            d_m: p.D_er,
            h_m: p.h_er,
            l_m: p.l_er,
            k_ty: if effects.has(Effect::ErYieldStress) {
                p.k_ty
            } else {
                0.0
            },
        })
    }

    /// Scaled (Newtonian slit wall) shear rate `g_s = 6 |Q| / (pi D h^2)` [1/s] (MODEL.md 6.1).
    pub fn shear_rate(&self, q_m3s: f64) -> f64 {
        6.0 * q_m3s.abs() / (PI * self.d_m * self.h_m * self.h_m)
    }

    /// Modified Carreau-Yasuda viscosity `eta(g, e)` [Pa s] (MODEL.md 6.1); `e` in kV/mm, its
    /// sign does not matter (the ER effect is even in the field).
    pub fn viscosity(&self, g: f64, e_kvmm: f64) -> f64 {
        let e = e_kvmm.abs();
        if e == 0.0 {
            return self.eta_0;
        }
        let lam = self.k_lam * e.powf(self.m_lam);
        let shape = (1.0 + (lam * g).powf(self.a)).powf((self.n - 1.0) / self.a);
        self.eta_0 + self.k_eta * e.powf(self.m_eta) * shape
    }

    /// Yield stress `tau_y = k_ty e^2` [Pa] (effect `er_yield_stress`; exactly 0 at its null).
    pub fn yield_stress(&self, e_kvmm: f64) -> f64 {
        self.k_ty * e_kvmm * e_kvmm
    }

    /// Pressure drop across the valve at flow `q_m3s` and field `e_kvmm` [Pa], signed with the
    /// flow (MODEL.md 6.1): `dp = (2 l / h) (eta(g_s, e) g_s + tau_y)`. The yield term is the
    /// Bingham wall stress added to the Carreau stress (the plateau at low flow, MODEL.md 6.4).
    pub fn dp(&self, q_m3s: f64, e_kvmm: f64) -> f64 {
        if q_m3s == 0.0 {
            return 0.0;
        }
        let g = self.shear_rate(q_m3s);
        let tau = self.viscosity(g, e_kvmm) * g + self.yield_stress(e_kvmm);
        (2.0 * self.l_m / self.h_m) * tau * q_m3s.signum()
    }

    /// Zero-field resistance `R_0 = 12 eta_0 l / (pi D h^3)` [Pa s/m^3] (MODEL.md 6.1).
    pub fn zero_field_resistance(&self) -> f64 {
        12.0 * self.eta_0 * self.l_m / (PI * self.d_m * self.h_m.powi(3))
    }
}

/// The drive of the full bridge (MODEL.md 6.2): lower valve of half-bridge A at `e_b + e_a`,
/// of half-bridge B at `e_b - e_a` (the upper valves carry the reciprocal fields; with an
/// ideal flow source their drops do not reach the control pressures).
pub fn bridge_fields(e_b: f64, e_a: f64) -> (f64, f64) {
    (e_b + e_a, e_b - e_a)
}

/// The static control pressures `(p_A, p_B)` [Pa] at half-bridge flow `q0_m3s` and the fields
/// `e_b +- e_a` (MODEL.md 6.2, static: `p_A = dp_ER(Q_0, e_b + e_a)`).
pub fn control_pressures(law: &ErLaw, q0_m3s: f64, e_b: f64, e_a: f64) -> (f64, f64) {
    let (ea, eb) = bridge_fields(e_b, e_a);
    (law.dp(q0_m3s, ea), law.dp(q0_m3s, eb))
}
