//! The stand solver: one row's steady state (MODEL.md 2.1 with the effects of 4.2). The spool
//! sits at its steady position for the row's current and the drop that loads it, the metering
//! edges follow [`EdgeLaw`], and the port pressures solve the stand's flow continuity.

use super::node::{balance, Bal};
use super::{Edge3, StaticRun, StaticTest, ValveKind};
use crate::edges::EdgeLaw;
use crate::effects::{Effect, EffectSet};
use crate::params::Params;
use crate::roots::{illinois, Illinois, Pick};
use crate::servovalve::{clamp_travel, steady_spool};
use crate::ServovalveModel;

/// The 4-way edges' signed openings at spool `x`, in the order PA, AT, PB, BT (MODEL.md 2:
/// `s_PA = x - x_PA`, `s_AT = -x - x_AT`, `s_PB = -x - x_PB`, `s_BT = x - x_BT`).
pub(super) fn openings_4way(p: &Params, x: f64) -> [f64; 4] {
    [x - p.x_PA, -x - p.x_AT, -x - p.x_PB, x - p.x_BT]
}

/// The stands' stopping rule for [`illinois`]: on the residual alone, with the last iterate.
fn on_residual(tol_f: f64) -> Illinois {
    Illinois {
        tol_x: 0.0,
        tol_f,
        pick: Pick::Latest,
    }
}

/// Per-run constants. Effect parameters are zero when their effect is off, so an effect at its
/// null runs exactly the baseline arithmetic.
pub(super) struct Stand<'a> {
    pub(super) p: &'a Params,
    model: ServovalveModel,
    law: EdgeLaw,
    test: StaticTest,
    pub(super) four_way: bool,
    pub(super) p_t: f64,
    /// `flow_force` kappa [1/Pa] (MODEL.md 4.2); 0 = off.
    kappa: f64,
    /// `supply_line_loss` R_q [Pa s^2/m^6]; 0 = off.
    pub(super) r_q: f64,
    /// `pilot_flow` G_p [m^3/(s Pa^0.5)]; 0 = off.
    g_p: f64,
    /// The flow-force drop depends on the solved port pressures (blocked ports).
    coupled: bool,
}

/// The state of the stand at a given opening and supply pressure at the valve.
#[derive(Debug, Clone, Copy)]
pub(super) struct Point {
    pa: f64,
    pb: f64,
    /// Measured channel before the sensor.
    pub(super) y: f64,
    /// Flow drawn from the supply line (edges fed from P plus pilot).
    pub(super) q_s: f64,
    /// Drop across the open path that loads the spool (MODEL.md 4.2 `flow_force`).
    pub(super) dpv: f64,
}

/// The equation of one port pressure at a given opening and supply pressure at the valve.
#[derive(Debug, Clone, Copy)]
pub(super) enum PortEq {
    /// Set by the test (a port joined to a rail, or held at the measured valve drop).
    Given(f64),
    /// A blocked port fed by an inlet edge from the supply and drained by a return edge to
    /// tank: `Q_in = Q_out` on `[p_T, p_Sv]`.
    Port {
        k_in: f64,
        s_in: f64,
        k_out: f64,
        s_out: f64,
    },
    /// Port A of the 4-way valve with B at `p_A - pl`: the summed balance of both ports;
    /// `s` = the openings of PA, AT, PB, BT.
    Joined { s: (f64, f64, f64, f64), pl: f64 },
    /// Port B at `p_A - pl`.
    Follows { pl: f64 },
    /// No such port (B of the 3-way valve, plugged).
    Absent,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Row {
    pub(super) x: f64,
    pub(super) pa: f64,
    pub(super) pb: f64,
    pub(super) y: f64,
    pub(super) pv: f64,
}

impl<'a> Stand<'a> {
    pub(super) fn new(
        p: &'a Params,
        model: ServovalveModel,
        effects: EffectSet,
        run: &StaticRun,
    ) -> Self {
        let on = |e: Effect, v: f64| if effects.has(e) { v } else { 0.0 };
        let four_way = run.valve == ValveKind::FourWay;
        let blocked = matches!(
            run.test,
            StaticTest::BlockedLoadPressure | StaticTest::InternalLeakage
        );
        Stand {
            p,
            model,
            law: EdgeLaw::new(p, effects),
            test: run.test,
            four_way,
            p_t: run.tank_pressure_pa,
            kappa: on(Effect::FlowForce, p.kappa),
            r_q: on(Effect::SupplyLineLoss, p.R_q),
            g_p: on(Effect::PilotFlow, p.G_p),
            coupled: blocked,
        }
    }

    /// Spool target for a drop `dpv` across the open path (MODEL.md 1.2 / 1.3 / 4.2).
    #[inline]
    pub(super) fn spool(&self, i_a: f64, dpv: f64) -> f64 {
        steady_spool(self.p, self.model, i_a, dpv, self.kappa)
    }

    /// One row: pump pressure `p_s`, valve drop `dp` (pressure_flow), spool current `i_a`.
    pub(super) fn row(&self, i_a: f64, p_s: f64, dp: f64) -> Row {
        let x_free = self.spool(i_a, 0.0);
        let sgn = if x_free >= 0.0 { 1.0 } else { -1.0 };
        // supply_line_loss (MODEL.md 4.2): p_Sv = p_S - R_q Q_S^2, Q_S the drawn flow (a pump
        // cannot take flow back, so Q_S is clipped at 0). Root of G(p_Sv) = p_Sv - p_S + R_q Q_S^2
        // in [p_T, p_S]: G(p_T) < 0 (nothing flows at p_Sv = p_T) and G(p_S) >= 0.
        let at = |pv: f64| {
            let (x, pt) = self.at_supply(i_a, x_free, sgn, pv, dp);
            let g = pv - p_s + self.r_q * pt.q_s.max(0.0).powi(2);
            (
                g,
                Row {
                    x,
                    pa: pt.pa,
                    pb: pt.pb,
                    y: pt.y,
                    pv,
                },
            )
        };
        let (g_top, top) = at(p_s);
        if g_top == 0.0 {
            return top;
        }
        // Q_S normally rises with p_Sv, so the root lies in [p_S - R_q Q_S(p_S)^2, p_S]: a tight
        // bracket (leakage flows barely load the line). Strong flow force can make Q_S fall
        // with p_Sv; then the rest of [p_T, p_S] is searched.
        let tol_f = 1e-12 * (p_s - self.p_t);
        let p1 = (p_s - g_top).max(self.p_t);
        let (g1, mid) = at(p1);
        if g1.abs() <= tol_f {
            return mid;
        }
        if g1 < 0.0 {
            return illinois(at, (p1, g1, mid), (p_s, g_top, top), &on_residual(tol_f)).1;
        }
        let (g_bottom, bottom) = at(self.p_t);
        if g_bottom >= 0.0 {
            // The line cannot deliver the flow even with the valve at tank pressure (only a
            // pressure_flow condition can ask that): the supply collapses to tank.
            return bottom;
        }
        illinois(
            at,
            (self.p_t, g_bottom, bottom),
            (p1, g1, mid),
            &on_residual(tol_f),
        )
        .1
    }

    /// Spool and pressures at a given supply pressure at the valve `pv`.
    fn at_supply(&self, i_a: f64, x_free: f64, sgn: f64, pv: f64, dp: f64) -> (f64, Point) {
        let clamp = |x: f64| clamp_travel(self.p, x);
        if !self.coupled {
            let dpv = match self.test {
                StaticTest::PressureFlow => dp,
                // no_load: the tested edge's drop (3-way), p_S - p_T with p_L = 0 (4-way)
                _ => pv - self.p_t,
            };
            let x = clamp(self.spool(i_a, dpv));
            return (x, self.point(x, pv, dp, sgn));
        }
        // Blocked ports: the drop that loads the spool depends on the pressures the opening
        // produces. Solve F(x) = x - T(x) = 0, T(x) = X(dp_v(x)), on the bracket X spans for
        // dp_v in [0, 2 dP]: F(X(0)) and F(X(2 dP)) have opposite signs (or vanish).
        let x_loaded = self.spool(i_a, 2.0 * (pv - self.p_t).max(0.0));
        if x_loaded == x_free {
            let x = clamp(x_free);
            return (x, self.point(x, pv, dp, sgn));
        }
        let eval = |x: f64| {
            let pt = self.point(clamp(x), pv, dp, sgn);
            (x - self.spool(i_a, pt.dpv), pt)
        };
        let tol = 1e-12 * x_free.abs();
        // Fixed-point steps from the unloaded spool first: T is monotone (opening towards a
        // port raises its pressure and unloads the edge), so the iterates approach the
        // equilibrium from the unloaded side, and where the pressures have saturated T is
        // flat and one step lands on it.
        let (mut x, (mut fx, mut st)) = (x_free, eval(x_free));
        let s0 = fx > 0.0;
        let mut far = None;
        for _ in 0..4 {
            if fx.abs() <= tol {
                return (clamp(x), st);
            }
            let xn = x - fx;
            let (fn_, stn) = eval(xn);
            if (fn_ > 0.0) != s0 && fn_ != 0.0 {
                far = Some((xn, fn_, stn));
                break;
            }
            let slow = fn_.abs() > 0.25 * fx.abs();
            (x, fx, st) = (xn, fn_, stn);
            if slow {
                break;
            }
        }
        if fx.abs() <= tol {
            return (clamp(x), st);
        }
        let far = far.unwrap_or_else(|| {
            let (f, s) = eval(x_loaded);
            (x_loaded, f, s)
        });
        if far.1 == 0.0 {
            return (clamp(far.0), far.2);
        }
        let (x, st) = illinois(eval, (x, fx, st), far, &on_residual(tol));
        (clamp(x), st)
    }

    /// Pressures and flows of the stand at opening `x` (clamped) and supply `pv` at the valve:
    /// the port pressures solve their node equations ([`Stand::port_equations`]), then the
    /// flows follow ([`Stand::point_at`]).
    fn point(&self, x: f64, pv: f64, dp: f64, sgn: f64) -> Point {
        let [ea, eb] = self.port_equations(x, pv, dp, sgn);
        let pa = self.solve_port(&ea, pv, f64::NAN);
        let pb = self.solve_port(&eb, pv, pa);
        self.point_at(x, pv, dp, sgn, pa, pb)
    }

    /// The equations of the port pressures (A, B) at opening `x` and supply `pv` at the valve.
    pub(super) fn port_equations(&self, x: f64, pv: f64, dp: f64, sgn: f64) -> [PortEq; 2] {
        let (p, pt) = (self.p, self.p_t);
        if !self.four_way {
            // MODEL.md 2, 3-way: s_PA = x - x0S, s_AT = -x - x0T; port B plugged.
            let (s_pa, s_at) = (x - p.x0S, -x - p.x0T);
            let a = match self.test {
                StaticTest::NoLoadFlow {
                    edge: Some(Edge3::AT),
                } => PortEq::Given(pv),
                StaticTest::NoLoadFlow { .. } => PortEq::Given(pt),
                StaticTest::PressureFlow => {
                    PortEq::Given(if sgn >= 0.0 { pv - dp } else { pt + dp })
                }
                // internal_leakage (blocked_load_pressure is refused for 3-way): A blocked.
                _ => PortEq::Port {
                    k_in: p.K_QS,
                    s_in: s_pa,
                    k_out: p.K_QT,
                    s_out: s_at,
                },
            };
            return [a, PortEq::Absent];
        }
        let [s_pa, s_at, s_pb, s_bt] = openings_4way(p, x);
        let s = (s_pa, s_at, s_pb, s_bt);
        match self.test {
            // Load p_L = p_A - p_B: 0 with A and B joined; from the valve drop in pressure_flow.
            StaticTest::NoLoadFlow { .. } | StaticTest::PressureFlow => {
                let pl = match self.test {
                    StaticTest::PressureFlow => sgn * (pv - pt - dp),
                    _ => 0.0,
                };
                [PortEq::Joined { s, pl }, PortEq::Follows { pl }]
            }
            // Q_L = 0: Q_PA = Q_AT and Q_PB = Q_BT, two independent roots.
            _ => [
                PortEq::Port {
                    k_in: p.K_PA,
                    s_in: s.0,
                    k_out: p.K_AT,
                    s_out: s.1,
                },
                PortEq::Port {
                    k_in: p.K_PB,
                    s_in: s.2,
                    k_out: p.K_BT,
                    s_out: s.3,
                },
            ],
        }
    }

    /// The bracket of a node equation's pressure at supply `pv` (`None`: not a node).
    pub(super) fn bracket(&self, eq: &PortEq, pv: f64) -> Option<(f64, f64)> {
        let pt = self.p_t;
        match *eq {
            PortEq::Port { .. } => Some((pt, pv)),
            PortEq::Joined { pl, .. } => Some(((pt + pl).min(pt), (pv + pl).max(pv))),
            _ => None,
        }
    }

    /// The flow balance of a node equation at trial pressure `pp` (port A's for joined ports).
    #[inline]
    pub(super) fn bal(&self, eq: &PortEq, pv: f64, pp: f64) -> Bal {
        let (qin, qout) = self.node_flows(eq, pv, pp, EdgeLaw::flow);
        let (gin, gout) = self.node_flows(eq, pv, pp, EdgeLaw::conductance);
        Bal {
            qin,
            gin,
            qout,
            gout,
        }
    }

    /// The inflow and outflow of a node equation at trial pressure `pp`, edge by edge through
    /// `edge` (the edge law's flow, or its conductance `d/dp_hi`); zero for a port that is no
    /// node.
    #[inline]
    pub(super) fn node_flows(
        &self,
        eq: &PortEq,
        pv: f64,
        pp: f64,
        edge: impl Fn(&EdgeLaw, f64, f64, f64, f64) -> f64,
    ) -> (f64, f64) {
        let (p, law, pt) = (self.p, &self.law, self.p_t);
        match *eq {
            PortEq::Joined {
                s: (s_pa, s_at, s_pb, s_bt),
                pl,
            } => {
                let (pa, pb) = (pp, pp - pl);
                (
                    edge(law, p.K_PA, s_pa, pv, pa) + edge(law, p.K_PB, s_pb, pv, pb),
                    edge(law, p.K_AT, s_at, pa, pt) + edge(law, p.K_BT, s_bt, pb, pt),
                )
            }
            // A blocked port fed by an inlet edge from `pv` and drained by a return edge to `p_T`.
            PortEq::Port {
                k_in,
                s_in,
                k_out,
                s_out,
            } => (
                edge(law, k_in, s_in, pv, pp),
                edge(law, k_out, s_out, pp, pt),
            ),
            _ => (0.0, 0.0),
        }
    }

    /// The pressure a port equation gives (`pa`: port A's, for a port that follows it).
    fn solve_port(&self, eq: &PortEq, pv: f64, pa: f64) -> f64 {
        match (*eq, self.bracket(eq, pv)) {
            (_, Some((lo, hi))) => balance(|pp| self.bal(eq, pv, pp), lo, hi),
            (PortEq::Given(v), _) => v,
            (PortEq::Follows { pl }, _) => pa - pl,
            _ => f64::NAN,
        }
    }

    /// Flows of the stand at opening `x` (clamped), supply `pv` at the valve and port
    /// pressures `pa`, `pb` (`pb` unused on a 3-way valve).
    pub(super) fn point_at(&self, x: f64, pv: f64, dp: f64, sgn: f64, pa: f64, pb: f64) -> Point {
        let (p, law, pt) = (self.p, &self.law, self.p_t);
        // pilot_flow (MODEL.md 4.2): Q_p = G_p sqrt(p_Sv - p_T) drawn by the pilot stage
        let pilot = self.g_p * (pv - pt).max(0.0).sqrt();
        if !self.four_way {
            return self.point_three_way(x, pv, dp, sgn, pilot, pa);
        }
        let [s_pa, s_at, s_pb, s_bt] = openings_4way(p, x);
        let (q_pa, q_pb) = (
            law.flow(p.K_PA, s_pa, pv, pa),
            law.flow(p.K_PB, s_pb, pv, pb),
        );
        let q_s = q_pa + q_pb + pilot;
        match self.test {
            StaticTest::NoLoadFlow { .. } | StaticTest::PressureFlow => {
                let q_at = law.flow(p.K_AT, s_at, pa, pt);
                let q_bt = law.flow(p.K_BT, s_bt, pb, pt);
                // Q_L = Q_PA - Q_AT = Q_BT - Q_PB: both sides, averaged at the solved pressure.
                let q_l = 0.5 * ((q_pa - q_at) + (q_bt - q_pb));
                let dpv = match self.test {
                    StaticTest::PressureFlow => dp,
                    _ => pv - pt,
                };
                Point {
                    pa,
                    pb,
                    y: q_l,
                    q_s,
                    dpv,
                }
            }
            // both ports blocked (`blocked_load_pressure`, `internal_leakage`)
            _ => {
                let pl = pa - pb;
                let y = match self.test {
                    StaticTest::BlockedLoadPressure => pl,
                    _ => law.flow(p.K_AT, s_at, pa, pt) + law.flow(p.K_BT, s_bt, pb, pt) + pilot,
                };
                Point {
                    pa,
                    pb,
                    y,
                    q_s,
                    dpv: pv - pt - sgn * pl,
                }
            }
        }
    }

    /// [`Stand::point_at`] of the 3-way valve (port B plugged).
    fn point_three_way(&self, x: f64, pv: f64, dp: f64, sgn: f64, pilot: f64, pa: f64) -> Point {
        let (p, law, pt) = (self.p, &self.law, self.p_t);
        let (s_pa, s_at) = (x - p.x0S, -x - p.x0T);
        let q_pa = |pa: f64| law.flow(p.K_QS, s_pa, pv, pa);
        let q_at = |pa: f64| law.flow(p.K_QT, s_at, pa, pt);
        let (y, q_s, dpv) = match self.test {
            StaticTest::NoLoadFlow {
                edge: Some(Edge3::AT),
            } => {
                let q = q_at(pa);
                (q, q + pilot, pv - pt)
            }
            StaticTest::NoLoadFlow { .. } => {
                let q = q_pa(pa);
                (q, q + pilot, pv - pt)
            }
            StaticTest::PressureFlow => {
                let q_in = q_pa(pa);
                (q_in - q_at(pa), q_in + pilot, dp)
            }
            _ => {
                let dpv = if sgn >= 0.0 { pv - pa } else { pa - pt };
                let q = q_at(pa);
                (q + pilot, q_pa(pa) + pilot, dpv)
            }
        };
        Point {
            pa,
            pb: f64::NAN,
            y,
            q_s,
            dpv,
        }
    }
}
