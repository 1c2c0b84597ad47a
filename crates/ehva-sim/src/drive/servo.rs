//! The servovalve stage of the drive (MODEL.md 1.1 coil, 1.2 reduced spool, 1.3 two-stage
//! armature and spool): its constants, resolved once per run, and its rates. The steady states
//! of the same equations are in `crate::servovalve`.

use super::model::Layout;
use crate::integrate::Vector;
use crate::params::{finite, non_negative, positive, Params};
use crate::servovalve::k_ff;
use crate::{ServovalveModel, SimError};
use std::f64::consts::PI;

/// Coil and spool constants of one run.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ServoStage {
    // 1.1 coil
    r: f64,
    inv_l: f64,
    // 1.2 reduced spool
    pub k_x: f64,
    pub i_0: f64,
    pub x_max: f64,
    w2: f64,
    two_zw: f64,
    // 1.3 two-stage
    inv_j: f64,
    c_phi: f64,
    pub k_a: f64,
    pub k_i: f64,
    pub ksls: f64,
    inv_ms: f64,
    c_s: f64,
    f_ts: f64,
    k_s: f64,
    k_ff: f64,
    pub g_arm: f64,
    /// 4.1 `spool_flow_force` kappa (reduced spool); `None` = off or at its null.
    pub kappa: Option<f64>,
    /// Regularisation speed of the Coulomb sign (the drive's `v_e`, 3.2).
    v_e: f64,
}

impl ServoStage {
    /// Validates the parameters `model` and the input kind need, then resolves the constants;
    /// `kappa` is the resolved `spool_flow_force`.
    pub fn new(
        p: &Params,
        model: ServovalveModel,
        voltage: bool,
        kappa: Option<f64>,
    ) -> Result<Self, SimError> {
        // Two-stage constants exactly as servovalve::steady_spool forms them.
        let a_s = PI * p.d_s * p.d_s / 4.0;
        let k_a = p.k_s * p.l_s * p.l_s + p.chi * (PI * p.d_d * p.d_d / 4.0) * p.l_h * p.k_phi;
        let g_arm = p.k_phi * a_s - p.k_s * p.l_s;
        let (inv_j, inv_ms) = if model == ServovalveModel::TwoStage {
            check_two_stage(p)?;
            (1.0 / positive("J", p.J)?, 1.0 / positive("m_s", p.m_s)?)
        } else {
            (0.0, 0.0)
        };
        let inv_l = if voltage {
            1.0 / positive("L", p.L)?
        } else {
            0.0
        };
        if voltage || model == ServovalveModel::TwoStage {
            positive("R", p.R)?;
        }
        if model == ServovalveModel::Reduced {
            positive("w_v", p.w_v)?;
            non_negative("z_v", p.z_v)?;
        }
        Ok(ServoStage {
            r: p.R,
            inv_l,
            k_x: finite("k_x", p.k_x)?,
            i_0: finite("i_0", p.i_0)?,
            x_max: positive("x_max", p.x_max)?,
            w2: p.w_v * p.w_v,
            two_zw: 2.0 * p.z_v * p.w_v,
            inv_j,
            c_phi: p.c_phi,
            k_a,
            k_i: p.k_i,
            ksls: p.k_s * p.l_s,
            inv_ms,
            c_s: p.c_s,
            f_ts: p.F_ts,
            k_s: p.k_s,
            k_ff: k_ff(p),
            g_arm,
            kappa,
            // validated with the mechanics (Drive::new)
            v_e: p.v_e,
        })
    }

    /// Writes the coil and spool rates of state `s` into `ds` for the input value `u` (a
    /// voltage, or for a current input the coil current). `dp` gives the drop across the active
    /// edge, for the flow force of 1.3 or of 4.1 `spool_flow_force`.
    #[inline]
    pub fn rates(
        &self,
        lay: &Layout,
        u: f64,
        s: &Vector,
        ds: &mut Vector,
        dp: impl FnOnce() -> f64,
    ) {
        // 1.1 coil: L di/dt = U - R i (skipped for a current input)
        let i = match lay.i {
            Some(k) => {
                ds[k] = (u - self.r * s[k]) * self.inv_l;
                s[k]
            }
            None => u,
        };
        let x = s[lay.x];
        let xd = s[lay.xd];
        ds[lay.x] = xd;
        match (lay.phi, lay.phid) {
            (Some(kp), Some(kd)) => {
                // 1.3 armature (lever-corrected feedback torque k_s l_s x) and spool
                let phi = s[kp];
                let phid = s[kd];
                ds[kp] = phid;
                ds[kd] = (self.k_i * (i - self.i_0)
                    - self.ksls * x
                    - self.c_phi * phid
                    - self.k_a * phi)
                    * self.inv_j;
                let dp = dp();
                ds[lay.xd] = (self.g_arm * phi
                    - self.c_s * xd
                    - self.f_ts * (xd / self.v_e).tanh()
                    - (self.k_s + self.k_ff * dp) * x)
                    * self.inv_ms;
            }
            _ => {
                // 1.2 reduced spool; 4.1 spool_flow_force divides the target
                let mut target = self.k_x * (i - self.i_0);
                if let Some(kappa) = self.kappa {
                    target /= 1.0 + kappa * dp();
                }
                ds[lay.xd] = self.w2 * (target - x) - self.two_zw * xd;
            }
        }
    }
}

/// The parameters of MODEL.md 1.3 that must be finite (and where the physics needs it, not
/// negative or positive).
fn check_two_stage(p: &Params) -> Result<(), SimError> {
    for (sym, v) in [
        ("c_phi", p.c_phi),
        ("k_s", p.k_s),
        ("l_s", p.l_s),
        ("chi", p.chi),
    ] {
        non_negative(sym, v)?;
    }
    for (sym, v) in [
        ("d_d", p.d_d),
        ("l_h", p.l_h),
        ("k_phi", p.k_phi),
        ("k_i", p.k_i),
    ] {
        finite(sym, v)?;
    }
    for (sym, v) in [("c_s", p.c_s), ("F_ts", p.F_ts)] {
        non_negative(sym, v)?;
    }
    positive("xi", p.xi)?;
    positive("d_s", p.d_s)?;
    Ok(())
}
