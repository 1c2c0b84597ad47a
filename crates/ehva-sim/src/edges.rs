//! Metering edges (MODEL.md 2) with the edge-level effects `laminar_transition` and
//! `clearance_leakage` (MODEL.md 4.1/4.2).

use crate::effects::{Effect, EffectSet};
use crate::params::Params;

/// Smoothed signed square root `d / (d^2 + p^2)^(1/4)` (MODEL.md 2, numerics only).
/// With `p = 0` it is exactly `sign(d) sqrt(|d|)`.
#[inline]
pub fn ssqrt(d: f64, p_smooth: f64) -> f64 {
    if p_smooth == 0.0 {
        d.signum() * d.abs().sqrt()
    } else {
        d / (d * d + p_smooth * p_smooth).sqrt().sqrt()
    }
}

/// The edge law shared by every edge of one valve: which edge effects are on, and their
/// parameters, read once from [`Params`].
#[derive(Debug, Clone, Copy)]
pub struct EdgeLaw {
    p_num: f64,
    /// `laminar_transition`: p_c0 [Pa]; 0 = off.
    p_c0: f64,
    /// `clearance_leakage`: pi d_s c_r^3 / (12 mu) [m^4/(s Pa)] and c_r [m]; 0 = off.
    leak_coeff: f64,
    c_r: f64,
}

/// Reference opening of the laminar transition law, 10 um (MODEL.md 4.1).
const S_REF_M: f64 = 10.0e-6;

impl EdgeLaw {
    /// The law of `p` with the effects of `effects` that act on edges (`Target::Edges`); the
    /// others do not change it.
    pub fn new(p: &Params, effects: EffectSet) -> Self {
        let p_c0 = if effects.has(Effect::LaminarTransition) {
            p.p_c0
        } else {
            0.0
        };
        let c_r = if effects.has(Effect::ClearanceLeakage) {
            p.c_r
        } else {
            0.0
        };
        let leak_coeff = std::f64::consts::PI * p.d_s * c_r.powi(3) / (12.0 * p.mu);
        EdgeLaw {
            p_num: p.p_num,
            p_c0,
            leak_coeff,
            c_r,
        }
    }

    /// Whether a closed edge (`s <= 0`) passes no flow at any drop: no `clearance_leakage`
    /// conductance. Then a node whose edges all close has no defined pressure, and one with a
    /// single open edge sits at that edge's rail (see the `statics` module docs).
    pub fn seals_when_closed(&self) -> bool {
        self.leak_coeff == 0.0
    }

    /// Flow through one edge of coefficient `k_q` and signed opening `s` [m], from `p_hi` to
    /// `p_lo` (negative when the drop reverses). MODEL.md 2 with 4.1 laminar_transition and
    /// clearance_leakage.
    #[inline]
    pub fn flow(&self, k_q: f64, s: f64, p_hi: f64, p_lo: f64) -> f64 {
        let d = p_hi - p_lo;
        let s_pos = s.max(0.0);
        let turbulent = if s_pos > 0.0 {
            if self.p_c0 > 0.0 {
                // p_cr = p_c0 (10 um / s)^2; p_num keeps the law identical to the baseline at p_c0 = 0.
                let r = S_REF_M / s_pos;
                let p_cr = self.p_c0 * r * r;
                let p2 = p_cr * p_cr + self.p_num * self.p_num;
                k_q * s_pos * d / (d * d + p2).sqrt().sqrt()
            } else {
                k_q * s_pos * ssqrt(d, self.p_num)
            }
        } else {
            0.0
        };
        if self.leak_coeff > 0.0 {
            // Laminar flow through the radial clearance along the covered land length max(-s, 0).
            turbulent + self.leak_coeff * d / ((-s).max(0.0) + self.c_r)
        } else {
            turbulent
        }
    }

    /// d(flow)/d(p_hi) (= -d/d(p_lo)): the conductance used by root solvers and Jacobians.
    #[inline]
    pub fn conductance(&self, k_q: f64, s: f64, p_hi: f64, p_lo: f64) -> f64 {
        let d = p_hi - p_lo;
        let s_pos = s.max(0.0);
        let mut g = 0.0;
        if s_pos > 0.0 {
            let p2 = if self.p_c0 > 0.0 {
                let r = S_REF_M / s_pos;
                let p_cr = self.p_c0 * r * r;
                p_cr * p_cr + self.p_num * self.p_num
            } else {
                self.p_num * self.p_num
            };
            if p2 == 0.0 {
                g = if d == 0.0 {
                    f64::INFINITY
                } else {
                    k_q * s_pos * 0.5 / d.abs().sqrt()
                };
            } else {
                // d/dd [d (d^2+p2)^(-1/4)] = (d^2+p2)^(-5/4) (d^2/2 + p2)
                let q = d * d + p2;
                g = k_q * s_pos * (0.5 * d * d + p2) / (q * q.sqrt().sqrt());
            }
        }
        if self.leak_coeff > 0.0 {
            g += self.leak_coeff / ((-s).max(0.0) + self.c_r);
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> Params {
        Params::default()
    }

    #[test]
    fn orifice_law_scales_with_root_of_drop_and_opening() {
        let p = Params {
            p_num: 0.0,
            ..base()
        };
        let law = EdgeLaw::new(&p, EffectSet::NONE);
        let q1 = law.flow(6e-4, 1e-4, 4e6, 0.0);
        assert!((q1 - 6e-4 * 1e-4 * 2000.0).abs() < 1e-15);
        assert!((law.flow(6e-4, 1e-4, 16e6, 0.0) / q1 - 2.0).abs() < 1e-12);
        assert!((law.flow(6e-4, 2e-4, 4e6, 0.0) / q1 - 2.0).abs() < 1e-12);
        // reversed drop reverses the flow
        assert_eq!(law.flow(6e-4, 1e-4, 0.0, 4e6), -q1);
        // closed or lapped edge: no flow
        assert_eq!(law.flow(6e-4, 0.0, 4e6, 0.0), 0.0);
        assert_eq!(law.flow(6e-4, -1e-5, 4e6, 0.0), 0.0);
    }

    #[test]
    fn laps_shift_the_opening() {
        // s_PA = x - x_PA: with 20 um overlap the edge opens only past 20 um.
        let p = base();
        let law = EdgeLaw::new(&p, EffectSet::NONE);
        let lap = 20e-6;
        assert_eq!(law.flow(6e-4, 15e-6 - lap, 5e6, 0.0), 0.0);
        assert!(law.flow(6e-4, 25e-6 - lap, 5e6, 0.0) > 0.0);
        // underlap (negative lap) flows at x = 0
        assert!(law.flow(6e-4, 0.0 + 5e-6, 5e6, 0.0) > 0.0);
    }

    #[test]
    fn smoothing_is_negligible_at_measured_drops_and_finite_at_zero() {
        let law = EdgeLaw::new(&base(), EffectSet::NONE);
        let exact = 6e-4 * 1e-4 * (1e5f64).sqrt();
        let q = law.flow(6e-4, 1e-4, 1e5, 0.0);
        assert!((q / exact - 1.0).abs() < 1e-4);
        assert!(law.conductance(6e-4, 1e-4, 0.0, 0.0).is_finite());
    }

    #[test]
    fn edge_effects_at_null_equal_baseline_exactly() {
        let all = EffectSet::NONE
            .with(Effect::LaminarTransition)
            .with(Effect::ClearanceLeakage);
        let b = EdgeLaw::new(&base(), EffectSet::NONE);
        let e = EdgeLaw::new(&base(), all);
        for &(s, d) in &[(1e-4, 3e6), (-2e-5, 3e6), (3e-6, -1e5), (0.0, 0.0)] {
            assert_eq!(b.flow(6e-4, s, d, 0.0), e.flow(6e-4, s, d, 0.0));
        }
    }

    #[test]
    fn exactly_the_edge_effects_change_the_law() {
        use crate::effects::Target;
        // every edge effect off its null
        let p = Params {
            p_c0: 1e6,
            c_r: 3e-6,
            ..base()
        };
        let b = EdgeLaw::new(&p, EffectSet::NONE);
        let points = [(1e-4, 3e6), (-2e-5, 3e6), (3e-6, -1e5), (2e-6, 1e5)];
        for e in Effect::ALL {
            let l = EdgeLaw::new(&p, EffectSet::NONE.with(e));
            let same = points
                .iter()
                .all(|&(s, d)| b.flow(6e-4, s, d, 0.0) == l.flow(6e-4, s, d, 0.0));
            assert_eq!(same, !e.acts_on(Target::Edges), "{e}");
        }
    }

    #[test]
    fn laminar_transition_reduces_small_opening_flow_only() {
        let p = Params {
            p_c0: 1e6,
            ..base()
        };
        let b = EdgeLaw::new(&p, EffectSet::NONE);
        let l = EdgeLaw::new(&p, EffectSet::NONE.with(Effect::LaminarTransition));
        let small = l.flow(6e-4, 2e-6, 5e6, 0.0) / b.flow(6e-4, 2e-6, 5e6, 0.0);
        let large = l.flow(6e-4, 2e-4, 5e6, 0.0) / b.flow(6e-4, 2e-4, 5e6, 0.0);
        assert!(small < 0.5, "{small}");
        assert!(large > 0.999, "{large}");
    }

    #[test]
    fn clearance_leakage_flows_through_overlap_and_falls_with_land_length() {
        let p = Params {
            c_r: 5e-6,
            ..base()
        };
        let l = EdgeLaw::new(&p, EffectSet::NONE.with(Effect::ClearanceLeakage));
        let q10 = l.flow(6e-4, -10e-6, 5e6, 0.0);
        let q50 = l.flow(6e-4, -50e-6, 5e6, 0.0);
        assert!(q10 > q50 && q50 > 0.0);
        let expect = std::f64::consts::PI * p.d_s * 5e-6f64.powi(3) * 5e6 / (12.0 * p.mu * 15e-6);
        assert!((q10 / expect - 1.0).abs() < 1e-12);
    }

    #[test]
    fn conductance_matches_finite_difference() {
        let p = Params {
            p_c0: 2e5,
            c_r: 3e-6,
            ..base()
        };
        let all = EffectSet::NONE
            .with(Effect::LaminarTransition)
            .with(Effect::ClearanceLeakage);
        for effects in [EffectSet::NONE, all] {
            let law = EdgeLaw::new(&p, effects);
            for &(s, d) in &[(1e-4, 3e6), (5e-6, 2e4), (-1e-5, 1e6), (2e-5, -3e5)] {
                let h = 1.0;
                let fd =
                    (law.flow(6e-4, s, d + h, 0.0) - law.flow(6e-4, s, d - h, 0.0)) / (2.0 * h);
                let g = law.conductance(6e-4, s, d, 0.0);
                assert!(
                    (fd - g).abs() <= 1e-6 * g.abs() + 1e-18,
                    "{s} {d}: {fd} vs {g}"
                );
            }
        }
    }
}
