//! The main stage of the ER servovalve (MODEL.md 6.3): a 4/3 spool between two preloaded
//! springs, driven by the control pressures on its end faces, stiffened by the steady flow
//! force, metering through four matched orifices.

use crate::{Params, SimError};

/// The main stage's constants at one supply pressure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MainStage {
    /// Area the control pressures act on and that displaces pilot flow [m^2] (`A_d`,
    /// reading 12: the spool face `A_s`).
    pub area_m2: f64,
    pub mass_kg: f64,
    pub damping_ns_m: f64,
    /// Total stiffness `c = 2 k_sp + k_ff p_S` [N/m] (MODEL.md 6.3).
    pub stiffness_n_m: f64,
    pub c_q: f64,
    pub width_m: f64,
    pub lap_m: f64,
    pub rho: f64,
}

impl MainStage {
    /// The stage of `p` at supply `p_s` [Pa] (the flow-force stiffness grows with `p_S`).
    pub fn new(p: &Params, p_s: f64) -> Result<Self, SimError> {
        let pos = |s: &str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(v)
            } else {
                Err(SimError::BadParameter {
                    symbol: s.into(),
                    value: v,
                })
            }
        };
        let nonneg = |s: &str, v: f64| {
            if v >= 0.0 && v.is_finite() {
                Ok(v)
            } else {
                Err(SimError::BadParameter {
                    symbol: s.into(),
                    value: v,
                })
            }
        };
        if !(p_s >= 0.0 && p_s.is_finite()) {
            return Err(SimError::InvalidInput(format!(
                "supply pressure {p_s} Pa must be finite and >= 0"
            )));
        }
        let k_sp = pos("k_sp", p.k_sp)?;
        let k_ff = nonneg("k_ff_er", p.k_ff_er)?;
        Ok(MainStage {
            area_m2: pos("A_d", p.A_d)?,
            mass_kg: pos("m_s", p.m_s)?,
            damping_ns_m: nonneg("c_s", p.c_s)?,
            // MODEL.md 6.3: both springs preloaded, flow force k_ff p_S x (seed eqs. 15-16)
            stiffness_n_m: 2.0 * k_sp + k_ff * p_s,
            c_q: pos("c_q_er", p.c_q_er)?,
            width_m: nonneg("w_er", p.w_er)?,
            lap_m: p.x_lap,
            rho: pos("rho", p.rho)?,
        })
    }

    /// Control force `F_c = A (p_A - p_B)` [N] (MODEL.md 6.3).
    pub fn control_force(&self, pd_pa: f64) -> f64 {
        self.area_m2 * pd_pa
    }

    /// Static stroke `x = A (p_A - p_B) / c` [m] (seed eq. 18).
    pub fn stroke(&self, pd_pa: f64) -> f64 {
        self.control_force(pd_pa) / self.stiffness_n_m
    }

    /// Metering opening of an edge at stroke `x`: `max(|x| - x_lap, 0)` [m].
    pub fn opening(&self, x_m: f64) -> f64 {
        (x_m.abs() - self.lap_m).max(0.0)
    }

    /// One edge's flow `c_q w max(|x| - x_lap, 0) sqrt(2 dp / rho)` [m^3/s] (seed eq. 17).
    pub fn edge_flow(&self, x_m: f64, dp_pa: f64) -> f64 {
        self.c_q * self.width_m * self.opening(x_m) * (2.0 * dp_pa.max(0.0) / self.rho).sqrt()
    }

    /// Load flow at stroke `x` and load pressure `p_L` [m^3/s], signed with `x`: the inlet and
    /// return edges in series share `p_S - p_T - sign(x) p_L` (seed eq. 19 at no load).
    pub fn load_flow(&self, x_m: f64, p_s: f64, p_t: f64, p_l: f64) -> f64 {
        let drop = p_s - p_t - x_m.signum() * p_l;
        x_m.signum() * self.edge_flow(x_m, 0.5 * drop)
    }

    /// Spool natural frequency `w_0 = sqrt(c / m_s)` [rad/s] (seed eq. 21).
    pub fn natural_frequency(&self) -> f64 {
        (self.stiffness_n_m / self.mass_kg).sqrt()
    }

    /// Spool damping ratio `z_0 = c_s / (2 sqrt(c m_s))` (seed eq. 21).
    pub fn damping_ratio(&self) -> f64 {
        self.damping_ns_m / (2.0 * (self.stiffness_n_m * self.mass_kg).sqrt())
    }
}
