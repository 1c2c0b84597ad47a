//! The pressure of one hydraulic node of a static stand, where the inflow through its inlet
//! edges meets the outflow through its return edges (a safeguarded Newton solve).

use crate::roots::MAX_IT;

/// Flow balance of one node at a trial pressure: the inflow `qin` falls with the pressure
/// (`gin = -dqin/dp >= 0`), the outflow `qout` rises (`gout = dqout/dp >= 0`).
#[derive(Debug, Clone, Copy)]
pub(super) struct Bal {
    pub(super) qin: f64,
    pub(super) gin: f64,
    pub(super) qout: f64,
    pub(super) gout: f64,
}

/// Where [`balance`] ends without a root: the balance's sign at the bracket ends decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum End {
    /// Every edge of the node closed: the pressure is undefined, the midpoint is returned.
    Mid,
    /// The outflow wins even at the bottom of the bracket: the node sits at `lo`.
    Lo,
    /// The inflow wins even at the top of the bracket: the node sits at `hi`.
    Hi,
}

/// The [`End`] of a node from its net inflows `rl`, `rh` at the bracket ends; `None`: an
/// interior root.
pub(super) fn end(rl: f64, rh: f64) -> Option<End> {
    if rl <= 0.0 && rh >= 0.0 {
        Some(End::Mid)
    } else if rl <= 0.0 {
        Some(End::Lo)
    } else if rh >= 0.0 {
        Some(End::Hi)
    } else {
        None
    }
}

/// The [`End`] of [`balance`] on `[lo, hi]` (`None`: an interior root); `net` = the node's
/// inflow minus outflow at a pressure, as [`Bal`]'s.
pub(super) fn classify(net: impl Fn(f64) -> f64, lo: f64, hi: f64) -> Option<End> {
    if hi <= lo || hi.is_nan() || lo.is_nan() {
        return Some(End::Lo);
    }
    end(net(lo), net(hi))
}

/// The node pressure in `[lo, hi]` at which inflow equals outflow. `qin - qout` is monotone
/// decreasing and non-negative at `lo`, non-positive at `hi`.
///
/// Newton on the signed-square residual `h = qout|qout| - qin|qin|` (linear in the pressure for
/// pure orifices, so the first regula-falsi guess is already the root there), safeguarded by
/// bisection on the bracket (rtsafe). When the balance vanishes at both ends it vanishes on the
/// whole bracket (every edge of the node is closed): the pressure is undefined and the
/// midpoint is returned (see the `statics` module docs).
pub(super) fn balance(f: impl Fn(f64) -> Bal, lo: f64, hi: f64) -> f64 {
    if hi <= lo || hi.is_nan() || lo.is_nan() {
        return lo;
    }
    let h_of = |b: &Bal| b.qout * b.qout.abs() - b.qin * b.qin.abs();
    let (fl, fh) = (f(lo), f(hi));
    match end(fl.qin - fl.qout, fh.qin - fh.qout) {
        Some(End::Mid) => return 0.5 * (lo + hi),
        Some(End::Lo) => return lo,
        Some(End::Hi) => return hi,
        None => {}
    }
    let (mut a, mut b) = (lo, hi); // h(a) < 0 < h(b)
    let (hl, hh) = (h_of(&fl), h_of(&fh));
    let mut x = a - hl * (b - a) / (hh - hl);
    if !(x > a && x < b) {
        x = 0.5 * (a + b);
    }
    let tol = 4.0 * f64::EPSILON * lo.abs().max(hi.abs()).max(hi - lo);
    let mut dx_old = b - a;
    let mut dx = dx_old;
    let mut e = f(x);
    for _ in 0..MAX_IT {
        let r = e.qin - e.qout;
        if r == 0.0 {
            return x;
        }
        if r > 0.0 {
            a = x;
        } else {
            b = x;
        }
        // Newton on psi(qout) - psi(qin), psi(q) = q |q|^(m-1), with m = 1/n from the local
        // flow exponent n = d q'/q of the side nearer its rail (the side whose drop changes
        // most): m = 2 linearises an orifice (n = 1/2), m = 1 a laminar or smoothed edge.
        let (qs, gs, ds) = if hi - x < x - lo {
            (e.qin, e.gin, hi - x)
        } else {
            (e.qout, e.gout, x - lo)
        };
        let m = (qs.abs() / (ds * gs)).clamp(1.0, 2.0);
        let m = if m.is_nan() { 2.0 } else { m };
        let (wi, wo) = (e.qin.abs().powf(m - 1.0), e.qout.abs().powf(m - 1.0));
        let h = e.qout * wo - e.qin * wi;
        let dh = m * (wi * e.gin + wo * e.gout);
        let outside = ((x - b) * dh - h) * ((x - a) * dh - h) >= 0.0;
        let slow = (2.0 * h).abs() > (dx_old * dh).abs();
        if !dh.is_finite() || dh <= 0.0 || outside || slow {
            dx_old = dx;
            dx = 0.5 * (b - a);
            x = a + dx;
        } else {
            dx_old = dx;
            dx = h / dh;
            x -= dx;
        }
        if dx.abs() <= tol || b - a <= tol {
            return x;
        }
        e = f(x);
    }
    x
}
