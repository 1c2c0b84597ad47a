//! Lift metrics: the figures of MODEL.md 3.3 computed from a lift trace, simulated or measured.
//!
//! Every metric works on raw arrays (`t_s`, measured lift `y_m`, input samples) so that a
//! measured trace is scored exactly like a simulated one; [`LiftMetrics::from_output`] adds the
//! exact seating velocity a simulation knows from its events. A metric is `None` when it is not
//! defined for the trace (the valve never opens, never seats, no engine speed, ...).
//!
//! Definitions (levels are crossed by linear interpolation between samples):
//! - *opening input edge*: the first time the input crosses half-way from its initial value
//!   `input[0]` to its maximum (the first rise). Half-way is insensitive to noise, to the units
//!   of the input (V or A) and to the 1-sample ramp a sampled step has; `None` if the input
//!   never rises.
//! - *stroke* `S`: the lift the valve is held at: the 75th percentile of the lift samples at or
//!   above half the maximum lift. For a flat-topped trace this is the maximum lift; unlike the
//!   maximum it ignores the overshoot past the piston stop while the valve is separated (seen
//!   on the bench at 10 MPa: 8.8 mm against the 8 mm stop), which would otherwise put the
//!   95 % level above the stop and date the closing from the overshoot.
//! - `opening_delay_s`: input edge to the first time the lift reaches [`OPENING_LIFT_M`]
//!   (0.1 mm) after it.
//! - `opening_time_s`: first time at 5 % of `S` to the first time at 95 % of `S` after it.
//! - *seating*: the first time the lift comes down to 0 after the last time it was at or above
//!   95 % of `S`.
//! - `closing_time_s`: last time at or above 95 % of `S` to seating.
//! - `seating_velocity_m_s`: the closing speed at seating (positive), from a quadratic
//!   least-squares fit of the lift over the samples before seating that lie below 10 % of `S`
//!   (at most [`SEAT_FIT_SAMPLES`], at least 3), differentiated at the seating time.
//! - `angle_cross_section_deg_mm`: the lift in mm integrated over camshaft angle in degrees
//!   (the camshaft turns at `3 * rpm` deg/s), trapezoidal, lift clipped at 0, from the last
//!   time at 0 before the opening to seating (or the end of the trace), as seed 001 Table 2.

use crate::drive::{EventKind, LiftOutput};
use crate::SimError;

/// Lift that marks "the valve has opened" [m].
pub const OPENING_LIFT_M: f64 = 1.0e-4;
/// Most samples used for the seating-velocity fit.
pub const SEAT_FIT_SAMPLES: usize = 50;

/// The lift metrics of one trace.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LiftMetrics {
    pub opening_delay_s: Option<f64>,
    pub opening_time_s: Option<f64>,
    pub closing_time_s: Option<f64>,
    pub seating_velocity_m_s: Option<f64>,
    pub max_lift_m: Option<f64>,
    pub angle_cross_section_deg_mm: Option<f64>,
}

impl LiftMetrics {
    /// Metrics of a raw trace (measured or simulated). `engine_rpm` enables the
    /// angle-cross-section. Arrays must have equal lengths.
    pub fn from_trace(
        t_s: &[f64],
        y_m: &[f64],
        input: &[f64],
        engine_rpm: Option<f64>,
    ) -> Result<Self, SimError> {
        if y_m.len() != t_s.len() || input.len() != t_s.len() {
            return Err(SimError::InvalidInput(format!(
                "metrics need equal lengths: t_s {}, y_m {}, input {}",
                t_s.len(),
                y_m.len(),
                input.len()
            )));
        }
        if let Some(rpm) = engine_rpm {
            if !(rpm > 0.0 && rpm.is_finite()) {
                return Err(SimError::InvalidInput(format!(
                    "engine speed must be > 0 rpm, got {rpm}"
                )));
            }
        }
        Ok(LiftMetrics {
            opening_delay_s: opening_delay_s(t_s, y_m, input),
            opening_time_s: opening_time_s(t_s, y_m),
            closing_time_s: closing_time_s(t_s, y_m),
            seating_velocity_m_s: seating_velocity_m_s(t_s, y_m),
            max_lift_m: max_lift_m(y_m),
            angle_cross_section_deg_mm: engine_rpm
                .and_then(|rpm| angle_cross_section_deg_mm(t_s, y_m, rpm)),
        })
    }

    /// Metrics of a simulated trace (its measured lift `y_m`); the seating velocity is the
    /// exact valve speed at the first `Seating` event when the valve opened and seated.
    pub fn from_output(
        out: &LiftOutput,
        input: &[f64],
        engine_rpm: Option<f64>,
    ) -> Result<Self, SimError> {
        let mut m = Self::from_trace(&out.t_s, &out.y_m, input, engine_rpm)?;
        if let Some(open) = out.first_event(EventKind::Opening) {
            if let Some(seat) = out
                .events
                .iter()
                .find(|e| e.kind == EventKind::Seating && e.t_s >= open.t_s)
            {
                m.seating_velocity_m_s = Some(seat.velocity_m_s.abs());
            }
        }
        Ok(m)
    }
}

/// Time at which `y` first reaches `level` from below at or after sample `from` (linear
/// interpolation), with the sample index just after the crossing.
fn first_rise(t: &[f64], y: &[f64], level: f64, from: usize) -> Option<(f64, usize)> {
    let n = t.len().min(y.len());
    if from < n && from == 0 && y[0] >= level {
        return Some((t[0], 0));
    }
    for k in from.max(1)..n {
        if y[k] >= level && y[k - 1] < level {
            let f = (level - y[k - 1]) / (y[k] - y[k - 1]);
            return Some((t[k - 1] + f * (t[k] - t[k - 1]), k));
        }
    }
    None
}

/// The opening input edge (see the module doc).
pub fn opening_edge_s(t_s: &[f64], input: &[f64]) -> Option<f64> {
    let n = t_s.len().min(input.len());
    if n < 2 {
        return None;
    }
    let u0 = input[0];
    let umax = input[..n].iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let rise = umax - u0;
    if rise.is_nan() || rise <= 0.0 {
        return None;
    }
    first_rise(t_s, input, u0 + 0.5 * rise, 1).map(|(t, _)| t)
}

/// Maximum lift (the stroke reached).
pub fn max_lift_m(y_m: &[f64]) -> Option<f64> {
    let m = y_m.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    m.is_finite().then_some(m)
}

/// Stroke (held lift, see the module doc) if the valve opened at all (reached
/// [`OPENING_LIFT_M`]).
pub fn stroke_m(y_m: &[f64]) -> Option<f64> {
    let max = max_lift_m(y_m).filter(|&s| s >= OPENING_LIFT_M)?;
    let mut upper: Vec<f64> = y_m.iter().copied().filter(|&y| y >= 0.5 * max).collect();
    upper.sort_by(f64::total_cmp);
    let k = ((upper.len() - 1) as f64 * 0.75).round() as usize;
    Some(upper[k])
}

/// Opening input edge to 0.1 mm lift.
pub fn opening_delay_s(t_s: &[f64], y_m: &[f64], input: &[f64]) -> Option<f64> {
    let te = opening_edge_s(t_s, input)?;
    let from = t_s.partition_point(|&t| t < te);
    // the crossing may lie in the interval that holds the edge
    let (t_open, _) = first_rise(t_s, y_m, OPENING_LIFT_M, from.max(1))?;
    (t_open >= te).then_some(t_open - te)
}

/// 5 % to 95 % of the stroke.
pub fn opening_time_s(t_s: &[f64], y_m: &[f64]) -> Option<f64> {
    let s = stroke_m(y_m)?;
    let (t5, k5) = first_rise(t_s, y_m, 0.05 * s, 0)?;
    let (t95, _) = first_rise(t_s, y_m, 0.95 * s, k5)?;
    Some(t95 - t5)
}

/// Last time at or above 95 % of the stroke and the seating time after it.
fn closing_window(t: &[f64], y: &[f64]) -> Option<(f64, f64, usize)> {
    let n = t.len().min(y.len());
    let s = stroke_m(&y[..n])?;
    let hi = 0.95 * s;
    let j = (0..n).rev().find(|&k| y[k] >= hi)?;
    if j + 1 >= n {
        return None;
    }
    let f = (y[j] - hi) / (y[j] - y[j + 1]);
    let t_hi = t[j] + f * (t[j + 1] - t[j]);
    let k = (j + 1..n).find(|&k| y[k] <= 0.0)?;
    let t_seat = if y[k - 1] > 0.0 {
        t[k - 1] + y[k - 1] / (y[k - 1] - y[k]) * (t[k] - t[k - 1])
    } else {
        t[k]
    };
    Some((t_hi, t_seat, k))
}

/// Seating time (first return to 0 after the last time at 95 % of the stroke).
pub fn seating_time_s(t_s: &[f64], y_m: &[f64]) -> Option<f64> {
    closing_window(t_s, y_m).map(|(_, ts, _)| ts)
}

/// Last time at or above 95 % of the stroke to seating.
pub fn closing_time_s(t_s: &[f64], y_m: &[f64]) -> Option<f64> {
    closing_window(t_s, y_m).map(|(th, ts, _)| ts - th)
}

/// Closing speed at the first seating (positive), by a local quadratic fit.
pub fn seating_velocity_m_s(t_s: &[f64], y_m: &[f64]) -> Option<f64> {
    let (_, t_seat, k) = closing_window(t_s, y_m)?;
    let s = stroke_m(y_m)?;
    // samples before seating, below 10 % of the stroke
    let mut lo = k;
    while lo > 0 && k - lo < SEAT_FIT_SAMPLES && y_m[lo - 1] > 0.0 && y_m[lo - 1] < 0.1 * s {
        lo -= 1;
    }
    let idx: Vec<usize> = (lo..k).collect();
    let slope = match idx.len() {
        0 => return None,
        1 | 2 => {
            // too few for a curve: the line from the last sample to the seating point
            let j = k - 1;
            (0.0 - y_m[j]) / (t_seat - t_s[j])
        }
        _ => quadratic_slope_at(t_s, y_m, &idx, t_seat)?,
    };
    (slope.is_finite()).then_some(-slope)
}

/// Least-squares `y = a + b tau + c tau^2`, `tau = t - t0`, over the samples `idx`; returns `b`.
fn quadratic_slope_at(t: &[f64], y: &[f64], idx: &[usize], t0: f64) -> Option<f64> {
    // scale tau for conditioning
    let span = idx.iter().map(|&k| (t[k] - t0).abs()).fold(0.0, f64::max);
    if span.is_nan() || span <= 0.0 {
        return None;
    }
    let mut ata = [[0.0f64; 3]; 3];
    let mut atb = [0.0f64; 3];
    for &k in idx {
        let tau = (t[k] - t0) / span;
        let row = [1.0, tau, tau * tau];
        for i in 0..3 {
            for j in 0..3 {
                ata[i][j] += row[i] * row[j];
            }
            atb[i] += row[i] * y[k];
        }
    }
    let x = solve3(ata, atb)?;
    Some(x[1] / span)
}

/// Gaussian elimination with partial pivoting for a 3x3 system.
#[allow(clippy::needless_range_loop)]
fn solve3(mut a: [[f64; 3]; 3], mut b: [f64; 3]) -> Option<[f64; 3]> {
    for c in 0..3 {
        let p = (c..3).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        let pivot = a[p][c].abs();
        if pivot.is_nan() || pivot <= 1e-300 {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..3 {
            let f = a[r][c] / a[c][c];
            for k in c..3 {
                a[r][k] -= f * a[c][k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; 3];
    for r in (0..3).rev() {
        let mut s = b[r];
        for k in r + 1..3 {
            s -= a[r][k] * x[k];
        }
        x[r] = s / a[r][r];
    }
    Some(x)
}

/// Lift (mm) integrated over camshaft angle (deg) at `engine_rpm` (see the module doc).
pub fn angle_cross_section_deg_mm(t_s: &[f64], y_m: &[f64], engine_rpm: f64) -> Option<f64> {
    let n = t_s.len().min(y_m.len());
    if engine_rpm.is_nan() || engine_rpm <= 0.0 || n < 2 {
        return None;
    }
    let (_, k_open) = first_rise(t_s, y_m, OPENING_LIFT_M, 0)?;
    let a = (0..k_open).rev().find(|&k| y_m[k] <= 0.0).unwrap_or(0);
    let b = closing_window(t_s, y_m).map_or(n - 1, |(_, _, k)| k);
    let deg_per_s = 3.0 * engine_rpm;
    let mut sum = 0.0;
    for k in a..b {
        let (y0, y1) = (y_m[k].max(0.0), y_m[k + 1].max(0.0));
        sum += 0.5 * (y0 + y1) * 1e3 * (t_s[k + 1] - t_s[k]) * deg_per_s;
    }
    Some(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Trapezoidal lift: 0 until 3 ms, linear to 8 mm at 7 ms, held to 20 ms, linear down to 0
    /// at 50 ms; input 0 -> 10 V at 2 ms (sampled, so a one-sample ramp 1.98-2.00 ms).
    fn trapezoid() -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let t: Vec<f64> = (0..3001).map(|k| k as f64 * 2e-5).collect();
        let y = t
            .iter()
            .map(|&t| {
                if t < 3e-3 {
                    0.0
                } else if t < 7e-3 {
                    8e-3 * (t - 3e-3) / 4e-3
                } else if t < 20e-3 {
                    8e-3
                } else if t < 50e-3 {
                    8e-3 * (50e-3 - t) / 30e-3
                } else {
                    0.0
                }
            })
            .collect();
        let u = t
            .iter()
            .map(|&t| if t < 2e-3 - 1e-9 { 0.0 } else { 10.0 })
            .collect();
        (t, y, u)
    }

    #[test]
    fn trapezoid_has_its_analytic_metrics() {
        let (t, y, u) = trapezoid();
        let m = LiftMetrics::from_trace(&t, &y, &u, Some(3000.0)).unwrap();
        let close = |a: Option<f64>, b: f64, tol: f64| {
            let a = a.unwrap();
            assert!((a - b).abs() <= tol, "{a} vs {b}");
        };
        // edge half-way through the 1.98-2.00 ms ramp; 0.1 mm at 3 ms + 0.05 ms
        close(opening_edge_s(&t, &u), 1.99e-3, 1e-12);
        close(m.opening_delay_s, 3.05e-3 - 1.99e-3, 1e-9);
        close(m.opening_time_s, 0.9 * 4e-3, 1e-9);
        close(m.closing_time_s, 50e-3 - (20e-3 + 0.05 * 30e-3), 1e-9);
        close(m.seating_velocity_m_s, 8e-3 / 30e-3, 1e-9);
        close(m.max_lift_m, 8e-3, 1e-15);
        // 8 mm * (2 + 13 + 15) ms * 9000 deg/s
        close(m.angle_cross_section_deg_mm, 8.0 * 30e-3 * 9000.0, 1e-6);
    }

    #[test]
    fn seating_velocity_fit_takes_the_speed_at_the_seat() {
        // decelerating approach y = v0 tau + c tau^2 (tau < 0 before the seat at 40 ms)
        let t: Vec<f64> = (0..3001).map(|k| k as f64 * 2e-5).collect();
        let (v0, c) = (0.3, 20.0);
        let y: Vec<f64> = t
            .iter()
            .map(|&t| {
                let tau = t - 40e-3;
                if t < 5e-3 {
                    8e-3 * t / 5e-3
                } else if tau < 0.0 {
                    (-v0 * tau + c * tau * tau).min(8e-3)
                } else {
                    0.0
                }
            })
            .collect();
        let v = seating_velocity_m_s(&t, &y).unwrap();
        assert!((v - v0).abs() < 1e-6, "{v}");
        assert!((seating_time_s(&t, &y).unwrap() - 40e-3).abs() < 1e-9);
    }

    #[test]
    fn undefined_metrics_are_none() {
        let t: Vec<f64> = (0..100).map(|k| k as f64 * 1e-4).collect();
        let flat = vec![0.0; 100];
        let m = LiftMetrics::from_trace(&t, &flat, &flat, Some(3000.0)).unwrap();
        assert_eq!(m.max_lift_m, Some(0.0));
        assert_eq!(m.opening_delay_s, None);
        assert_eq!(m.opening_time_s, None);
        assert_eq!(m.closing_time_s, None);
        assert_eq!(m.seating_velocity_m_s, None);
        assert_eq!(m.angle_cross_section_deg_mm, None);
        // opened but never seated within the trace: no closing time, integral to the end
        let (t, y, u) = trapezoid();
        let n = 2000; // cut at 40 ms
        let m = LiftMetrics::from_trace(&t[..n], &y[..n], &u[..n], None).unwrap();
        assert!(m.opening_time_s.is_some());
        assert_eq!(m.closing_time_s, None);
        assert_eq!(m.seating_velocity_m_s, None);
        assert_eq!(m.angle_cross_section_deg_mm, None);
        assert!(angle_cross_section_deg_mm(&t[..n], &y[..n], 3000.0).unwrap() > 0.0);
        assert!(LiftMetrics::from_trace(&t, &y[..10], &u, None).is_err());
        assert!(LiftMetrics::from_trace(&t, &y, &u, Some(-1.0)).is_err());
        assert_eq!(max_lift_m(&[]), None);
    }

    #[test]
    fn noise_does_not_move_the_metrics_much() {
        // +-3 um deterministic pseudo-noise, like the bench sensor
        let (t, y, u) = trapezoid();
        let mut rng = ehva_estimate::rng::Rng::seed(7);
        let yn: Vec<f64> = y.iter().map(|&y| y + rng.range(-3e-6, 3e-6)).collect();
        let a = LiftMetrics::from_trace(&t, &y, &u, Some(3000.0)).unwrap();
        let b = LiftMetrics::from_trace(&t, &yn, &u, Some(3000.0)).unwrap();
        assert!((a.opening_delay_s.unwrap() - b.opening_delay_s.unwrap()).abs() < 2e-5);
        assert!((a.closing_time_s.unwrap() - b.closing_time_s.unwrap()).abs() < 1e-4);
        let (va, vb) = (
            a.seating_velocity_m_s.unwrap(),
            b.seating_velocity_m_s.unwrap(),
        );
        assert!((va - vb).abs() < 0.05 * va, "{va} {vb}");
        let (sa, sb) = (
            a.angle_cross_section_deg_mm.unwrap(),
            b.angle_cross_section_deg_mm.unwrap(),
        );
        assert!((sa - sb).abs() < 0.01 * sa, "{sa} {sb}");
    }
}
