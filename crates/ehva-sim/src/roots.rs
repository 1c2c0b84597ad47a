//! The one bracketing root finder of the crate: the Illinois variant of regula falsi.
//!
//! Two callers with two stopping rules use it: the static stands (`statics`) stop on the
//! residual and take the last iterate; the event location of the drive (`drive::events`) stops
//! on the width of the bracket and takes the end on the trigger side. [`Illinois`] says which.

/// Iteration limit of [`illinois`] (and of the node solver of the static stands).
pub const MAX_IT: usize = 200;

/// The point [`illinois`] returns when it stops on the bracket width or on [`MAX_IT`]. A
/// residual within `tol_f` always returns the point that met it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pick {
    /// The last point evaluated (before the first evaluation: the end with the smaller `|f|`).
    Latest,
    /// The current end on the side of the starting `b` (the side whose sign `f(b)` has, with
    /// `f = 0` counted as positive): an event placed on its trigger side.
    SideOfB,
}

/// Stopping rule of [`illinois`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Illinois {
    /// Stop when the bracket is no wider than this.
    pub tol_x: f64,
    /// Stop when `|f| <= tol_f` at the new point (0 stops on an exact zero only).
    pub tol_f: f64,
    pub pick: Pick,
}

/// Root of `f` on the bracket `(a, b)` (`f(a)`, `f(b)` of opposite signs, `f(b) = 0` counted
/// as positive; the ends may come in either order) by the Illinois variant of regula falsi:
/// superlinear on smooth functions and never leaves the bracket. `f` returns the residual and
/// a state at that point (the bracket ends come with theirs); the state of the returned point
/// comes back with it.
pub fn illinois<S: Copy>(
    mut f: impl FnMut(f64) -> (f64, S),
    (mut a, mut fa, sa): (f64, f64, S),
    (mut b, mut fb, mut sb): (f64, f64, S),
    rule: &Illinois,
) -> (f64, S) {
    let (mut best_x, mut best) = if fa.abs() < fb.abs() {
        (a, sa)
    } else {
        (b, sb)
    };
    // which end the last two steps replaced: -1 the b side, 1 the a side
    let mut side = 0i8;
    for _ in 0..MAX_IT {
        if (b - a).abs() <= rule.tol_x {
            break;
        }
        let mut c = (a * fb - b * fa) / (fb - fa);
        if !(c > a.min(b) && c < a.max(b)) {
            c = 0.5 * (a + b);
        }
        let (fc, sc) = f(c);
        (best_x, best) = (c, sc);
        if fc.abs() <= rule.tol_f {
            return (c, sc);
        }
        if (fc >= 0.0) == (fb >= 0.0) {
            (b, fb, sb) = (c, fc, sc);
            if side == -1 {
                fa *= 0.5;
            }
            side = -1;
        } else {
            (a, fa) = (c, fc);
            if side == 1 {
                fb *= 0.5;
            }
            side = 1;
        }
    }
    match rule.pick {
        Pick::Latest => (best_x, best),
        Pick::SideOfB => (b, sb),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LATEST: Illinois = Illinois {
        tol_x: 0.0,
        tol_f: 1e-14,
        pick: Pick::Latest,
    };

    #[test]
    fn finds_a_smooth_root_from_either_orientation() {
        let f = |x: f64| (x * x * x - 2.0, ());
        let r1 = illinois(f, (0.0, -2.0, ()), (2.0, 6.0, ()), &LATEST).0;
        let r2 = illinois(f, (2.0, 6.0, ()), (0.0, -2.0, ()), &LATEST).0;
        for r in [r1, r2] {
            assert!((r - 2f64.cbrt()).abs() < 1e-14, "{r}");
        }
    }

    #[test]
    fn side_of_b_returns_a_point_on_the_non_negative_side_within_tol_x() {
        let rule = Illinois {
            tol_x: 1e-13,
            tol_f: 0.0,
            pick: Pick::SideOfB,
        };
        // a step: no point has f = 0, the bracket must close on the jump from the right
        let f = |x: f64| (if x >= 0.3 { 1.0 } else { -1.0 }, x);
        let (r, s) = illinois(f, (0.0, -1.0, 0.0), (1.0, 1.0, 1.0), &rule);
        assert!(r >= 0.3 && r - 0.3 <= 1e-13, "{r}");
        assert_eq!(r, s, "the state of the returned end");
    }

    #[test]
    fn an_exact_zero_stops_at_once_with_its_state() {
        let f = |x: f64| (x - 0.5, 7u8);
        let rule = Illinois {
            pick: Pick::SideOfB,
            ..LATEST
        };
        assert_eq!(illinois(f, (0.0, -0.5, 0), (1.0, 0.5, 0), &rule), (0.5, 7));
    }
}
