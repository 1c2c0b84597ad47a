//! The smoothing differentiator for measured lift.
//!
//! Measured lift (an optical sensor at tens of kHz with micrometre noise) cannot be
//! differentiated by finite differences: the noise of the second difference grows as
//! `sigma / dt^2`. Velocity and acceleration are therefore taken from a **local cubic
//! least-squares fit** (a Savitzky-Golay filter when the sampling is uniform):
//!
//! - for each sample `i`, the samples with `|t_j - t_i| <= window_s / 2` are fitted by
//!   `y ~ c0 + c1 tau + c2 tau^2 + c3 tau^3`, `tau = (t_j - t_i) / h`, unweighted, with `h`
//!   the largest `|t_j - t_i|` of the window (so `|tau| <= 1`: well conditioned); then
//!   `y_s = c0`, `v = c1 / h`, `a = 2 c2 / h^2`;
//! - near the ends the window keeps its width and is shifted inside the record (the fit is
//!   evaluated off-centre there, as Savitzky-Golay end handling does), so the output has the
//!   input's length and no edge transient;
//! - a window holds at least 5 samples (widened if the sampling is too coarse for
//!   `window_s`); non-finite `y` are left out of the fits (a window with fewer than 4 finite
//!   samples gives NaN at that point); sampling may be non-uniform.
//!
//! Why cubic: for a symmetric window the cubic and the quadratic give the same smoothed value
//! and acceleration, but the cubic's velocity has no third-order bias, so one fit serves all
//! three traces. It reproduces any cubic exactly (tested, edges included).
//!
//! Bandwidth (uniform sampling, tests `frequency_response_*`): the smoothed lift keeps 98 % of
//! a sine's amplitude at `0.5 / window_s` and is 3 dB down near `1 / window_s`; the velocity
//! is 3 dB down near `1.2 / window_s`; the acceleration, the most smoothed, keeps 97 % at
//! `0.2 / window_s`, 83 % at `0.5 / window_s`, and is 3 dB down near `0.7 / window_s`; above
//! `2 / window_s` all three stay below about 20 %. So sharp events (the seating impact)
//! show with reduced peaks: choose the window for the events to be resolved. Noise: the
//! interior acceleration's standard deviation is `2 sigma / (dt^2 sqrt(S))`,
//! `S = M (M+1) (2M+1) (2M-1) (2M+3) / 45`, `M = window_s / (2 dt)`: for 5 um noise at 50 kHz
//! and a 1 ms window about 18 m/s², against valve accelerations of thousands of m/s².
//! [`default_window_s`] picks 1 ms (at least 9 samples): it resolves the 3-30 ms events of
//! seed 000 Fig. 7 while keeping the acceleration noise small.

use crate::ReportError;

/// `(y_s, v, a)`: smoothed signal, its first and its second derivative.
pub type Kinematics = (Vec<f64>, Vec<f64>, Vec<f64>);

/// Minimum samples in a fitting window.
const MIN_WINDOW_POINTS: usize = 5;

/// Default differentiator window for a record sampled at `t_s`: 1 ms, and at least 9
/// samples (8 median sample intervals).
pub fn default_window_s(t_s: &[f64]) -> f64 {
    let mut dts: Vec<f64> = t_s
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    if dts.is_empty() {
        return 1e-3;
    }
    let mid = dts.len() / 2;
    let (_, med, _) = dts.select_nth_unstable_by(mid, f64::total_cmp);
    (8.0 * *med).max(1e-3)
}

/// Smoothed lift, velocity and acceleration of `y(t)` by a local cubic least-squares fit over
/// `window_s` seconds (see the module documentation). Returns `(y_s, v, a)` in the units of
/// `y`, `y/s`, `y/s^2`, each as long as the input.
///
/// Errors: lengths differ, fewer than 4 samples, `t_s` not finite and strictly increasing,
/// `window_s` not positive.
pub fn smooth_derivatives(
    t_s: &[f64],
    y: &[f64],
    window_s: f64,
) -> Result<Kinematics, ReportError> {
    let n = t_s.len();
    if y.len() != n {
        return Err(ReportError::LengthMismatch {
            what: "smooth_derivatives: y against t_s".into(),
            expected: n,
            got: y.len(),
        });
    }
    let invalid = |reason: String| ReportError::Invalid {
        what: "smooth_derivatives".into(),
        reason,
    };
    if n < 4 {
        return Err(invalid(format!("needs at least 4 samples, got {n}")));
    }
    if !(window_s.is_finite() && window_s > 0.0) {
        return Err(invalid(format!(
            "window_s must be positive, got {window_s}"
        )));
    }
    if let Some(k) = (0..n).find(|&k| !t_s[k].is_finite() || (k > 0 && t_s[k] <= t_s[k - 1])) {
        return Err(invalid(format!(
            "t_s must be finite and strictly increasing (sample {k}: {})",
            t_s[k]
        )));
    }

    let half = window_s / 2.0;
    let (t0, tn) = (t_s[0], t_s[n - 1]);
    let mut ys = vec![f64::NAN; n];
    let mut vs = vec![f64::NAN; n];
    let mut acc = vec![f64::NAN; n];
    for i in 0..n {
        // Window of width 2h around t_i, shifted inside the record at the ends.
        let a = (t_s[i] - half).min(tn - window_s).max(t0);
        let b = a + window_s;
        let mut lo = t_s.partition_point(|&t| t < a);
        let mut hi = t_s.partition_point(|&t| t <= b); // exclusive
        lo = lo.min(i);
        hi = hi.max(i + 1);
        while hi - lo < MIN_WINDOW_POINTS.min(n) {
            // Widen towards the nearer missing neighbour.
            let left = if lo > 0 {
                t_s[i] - t_s[lo - 1]
            } else {
                f64::INFINITY
            };
            let right = if hi < n {
                t_s[hi] - t_s[i]
            } else {
                f64::INFINITY
            };
            if left <= right {
                lo -= 1;
            } else {
                hi += 1;
            }
        }
        // Normal equations of the cubic in tau = (t - t_i)/h, h the window's reach.
        let h = (t_s[i] - t_s[lo]).max(t_s[hi - 1] - t_s[i]);
        if h <= 0.0 {
            continue;
        }
        let mut s = [0.0f64; 7];
        let mut r = [0.0f64; 4];
        let mut count = 0usize;
        for j in lo..hi {
            let yj = y[j];
            if !yj.is_finite() {
                continue;
            }
            count += 1;
            let tau = (t_s[j] - t_s[i]) / h;
            let mut p = 1.0;
            for (k, sk) in s.iter_mut().enumerate() {
                *sk += p;
                if k < 4 {
                    r[k] += p * yj;
                }
                p *= tau;
            }
        }
        if count < 4 {
            continue;
        }
        let mut m = [[0.0f64; 4]; 4];
        for (row, mr) in m.iter_mut().enumerate() {
            for (col, v) in mr.iter_mut().enumerate() {
                *v = s[row + col];
            }
        }
        if let Some(c) = solve4(m, r) {
            ys[i] = c[0];
            vs[i] = c[1] / h;
            acc[i] = 2.0 * c[2] / (h * h);
        }
    }
    Ok((ys, vs, acc))
}

/// Gaussian elimination with partial pivoting; `None` when (nearly) singular.
fn solve4(mut m: [[f64; 4]; 4], mut r: [f64; 4]) -> Option<[f64; 4]> {
    let scale = m
        .iter()
        .flat_map(|row| row.iter())
        .fold(0.0f64, |a, v| a.max(v.abs()));
    if scale == 0.0 || !scale.is_finite() {
        return None;
    }
    for col in 0..4 {
        let piv = (col..4).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        if m[piv][col].abs() <= 1e-13 * scale {
            return None;
        }
        m.swap(col, piv);
        r.swap(col, piv);
        let pivot = m[col];
        for row in col + 1..4 {
            let f = m[row][col] / pivot[col];
            for (a, b) in m[row][col..].iter_mut().zip(&pivot[col..]) {
                *a -= f * b;
            }
            r[row] -= f * r[col];
        }
    }
    let mut x = [0.0f64; 4];
    for row in (0..4).rev() {
        let mut acc = r[row];
        for k in row + 1..4 {
            acc -= m[row][k] * x[k];
        }
        x[row] = acc / m[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic standard normal draws (splitmix64 + Box-Muller), seeded.
    struct Noise(u64);
    impl Noise {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn normal(&mut self) -> f64 {
            let (u1, u2) = (self.uniform(), self.uniform());
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        }
    }

    fn uniform_t(fs: f64, dur: f64) -> Vec<f64> {
        (0..=(dur * fs).round() as usize)
            .map(|k| k as f64 / fs)
            .collect()
    }

    fn rms(a: &[f64], b: &[f64]) -> f64 {
        (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64).sqrt()
    }

    #[test]
    fn a_cubic_is_reproduced_exactly_including_the_edges() {
        let t = uniform_t(50e3, 0.01);
        let f = |t: f64| 1e-3 + 2.0 * t - 300.0 * t * t + 4e4 * t * t * t;
        let df = |t: f64| 2.0 - 600.0 * t + 1.2e5 * t * t;
        let ddf = |t: f64| -600.0 + 2.4e5 * t;
        let y: Vec<f64> = t.iter().map(|&t| f(t)).collect();
        let (ys, v, a) = smooth_derivatives(&t, &y, 1e-3).unwrap();
        for i in 0..t.len() {
            assert!((ys[i] - f(t[i])).abs() < 1e-12, "y at {i}");
            assert!(
                (v[i] - df(t[i])).abs() < 1e-7,
                "v at {i}: {} vs {}",
                v[i],
                df(t[i])
            );
            assert!(
                (a[i] - ddf(t[i])).abs() < 1e-3,
                "a at {i}: {} vs {}",
                a[i],
                ddf(t[i])
            );
        }
    }

    #[test]
    fn non_uniform_sampling_and_gaps_are_handled() {
        // Jittered times, some NaN samples: still exact on a cubic.
        let mut rng = Noise(7);
        let mut t = vec![0.0];
        for _ in 0..800 {
            let last = *t.last().unwrap();
            t.push(last + 1e-5 * (0.5 + rng.uniform()));
        }
        let f = |t: f64| 0.5 - 20.0 * t + 3e3 * t * t - 1e5 * t * t * t;
        let df = |t: f64| -20.0 + 6e3 * t - 3e5 * t * t;
        let mut y: Vec<f64> = t.iter().map(|&t| f(t)).collect();
        for k in (50..800).step_by(97) {
            y[k] = f64::NAN;
        }
        let (ys, v, _) = smooth_derivatives(&t, &y, 0.4e-3).unwrap();
        for i in 0..t.len() {
            assert!((ys[i] - f(t[i])).abs() < 1e-10, "y at {i}");
            assert!((v[i] - df(t[i])).abs() < 1e-6, "v at {i}");
        }
    }

    #[test]
    fn noisy_sine_gives_velocity_and_acceleration_within_the_noise_bound() {
        // 4 mm, 50 Hz lift-like sine sampled at 50 kHz with 5 um sensor noise.
        let (fs, amp, f, sigma, window) = (50e3, 4e-3, 50.0, 5e-6, 1e-3);
        let w = 2.0 * std::f64::consts::PI * f;
        let t = uniform_t(fs, 0.06);
        let mut rng = Noise(2024);
        let y: Vec<f64> = t
            .iter()
            .map(|&t| amp * (w * t).sin() + sigma * rng.normal())
            .collect();
        let (ys, v, a) = smooth_derivatives(&t, &y, window).unwrap();
        let m = (window * fs / 2.0).round();
        let s = m * (m + 1.0) * (2.0 * m + 1.0) * (2.0 * m - 1.0) * (2.0 * m + 3.0) / 45.0;
        let dt = 1.0 / fs;
        let sigma_a = 2.0 * sigma / (dt * dt * s.sqrt()); // about 18 m/s^2
        let interior = 50..t.len() - 50;
        let exact_y: Vec<f64> = t[interior.clone()]
            .iter()
            .map(|&t| amp * (w * t).sin())
            .collect();
        let exact_v: Vec<f64> = t[interior.clone()]
            .iter()
            .map(|&t| amp * w * (w * t).cos())
            .collect();
        let exact_a: Vec<f64> = t[interior.clone()]
            .iter()
            .map(|&t| -amp * w * w * (w * t).sin())
            .collect();
        let ey = rms(&ys[interior.clone()], &exact_y);
        let ev = rms(&v[interior.clone()], &exact_v);
        let ea = rms(&a[interior.clone()], &exact_a);
        assert!(ey < 0.5 * sigma, "smoothing reduces the noise: {ey}");
        assert!(ev < 0.01 * amp * w, "velocity error {ev} m/s");
        assert!(
            ea < 1.3 * sigma_a && ea > 0.7 * sigma_a,
            "acceleration error {ea} vs theory {sigma_a}"
        );
        // The ends stay usable (shifted windows): within a few noise sigmas.
        let ea_end = (a[0] - 0.0).abs();
        assert!(ea_end < 20.0 * sigma_a, "acceleration at t=0: {}", a[0]);
        // Finite differences of the same data would be useless.
        let fd: Vec<f64> = (1..t.len() - 1)
            .map(|i| (y[i + 1] - 2.0 * y[i] + y[i - 1]) / (dt * dt))
            .collect();
        let exact_fd: Vec<f64> = t[1..t.len() - 1]
            .iter()
            .map(|&t| -amp * w * w * (w * t).sin())
            .collect();
        assert!(rms(&fd, &exact_fd) > 50.0 * ea);
    }

    /// Amplitude gain of the smoothed value and of the acceleration for a sine of frequency f.
    fn gains(f: f64, window: f64) -> (f64, f64) {
        let fs = 50e3;
        let w = 2.0 * std::f64::consts::PI * f;
        let t = uniform_t(fs, 0.2);
        let y: Vec<f64> = t.iter().map(|&t| (w * t).sin()).collect();
        let (ys, _, a) = smooth_derivatives(&t, &y, window).unwrap();
        let interior = (window * fs) as usize + 1..t.len() - (window * fs) as usize - 1;
        let gy = ys[interior.clone()]
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let ga = a[interior].iter().fold(0.0f64, |m, v| m.max(v.abs())) / (w * w);
        (gy, ga)
    }

    #[test]
    fn frequency_response_passes_slow_motion() {
        let window = 1e-3;
        let (gy, ga) = gains(0.2 / window, window);
        assert!(gy > 0.99 && gy < 1.01, "{gy}");
        assert!(ga > 0.95 && ga < 1.0, "{ga}");
        let (gy, ga) = gains(0.5 / window, window);
        assert!(gy > 0.97 && gy < 1.0, "{gy}");
        assert!(ga > 0.78 && ga < 0.88, "{ga}");
        let (gy, ga) = gains(0.7 / window, window);
        assert!(
            ga > 0.63 && ga < 0.75,
            "acceleration -3 dB near 0.7/window: {ga}"
        );
        assert!(gy > 0.9, "{gy}");
        let (gy, _) = gains(1.0 / window, window);
        assert!(gy > 0.65 && gy < 0.8, "lift -3 dB near 1/window: {gy}");
    }

    #[test]
    fn frequency_response_suppresses_fast_noise() {
        let window = 1e-3;
        for f in [2.0, 2.5, 3.0] {
            let (gy, ga) = gains(f / window, window);
            assert!(gy < 0.22, "{f}: {gy}");
            assert!(ga < 0.05, "{f}: {ga}");
        }
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0];
        assert!(smooth_derivatives(&t, &[1.0; 4], 1.0).is_err());
        assert!(smooth_derivatives(&t[..3], &[1.0; 3], 1.0).is_err());
        assert!(smooth_derivatives(&t, &[1.0; 5], 0.0).is_err());
        assert!(smooth_derivatives(&t, &[1.0; 5], f64::NAN).is_err());
        assert!(smooth_derivatives(&[0.0, 1.0, 1.0, 2.0, 3.0], &[1.0; 5], 1.0).is_err());
        assert!(smooth_derivatives(&[0.0, 1.0, f64::NAN, 2.0, 3.0], &[1.0; 5], 1.0).is_err());
        // All-NaN lift: NaN out, no panic.
        let (ys, v, a) = smooth_derivatives(&t, &[f64::NAN; 5], 1.0).unwrap();
        assert!(ys.iter().chain(&v).chain(&a).all(|x| x.is_nan()));
        // Window far shorter than the sampling: widened to 5 samples, still exact on a line.
        let (_, v, a) = smooth_derivatives(&t, &[0.0, 2.0, 4.0, 6.0, 8.0], 1e-9).unwrap();
        assert!(v.iter().all(|v| (v - 2.0).abs() < 1e-9), "{v:?}");
        assert!(a.iter().all(|a| a.abs() < 1e-9));
    }

    #[test]
    fn default_window_follows_the_sample_rate() {
        assert_eq!(default_window_s(&uniform_t(50e3, 0.01)), 1e-3);
        let slow = uniform_t(2e3, 0.1); // 0.5 ms sampling: 8 intervals = 4 ms
        assert!((default_window_s(&slow) - 4e-3).abs() < 1e-12);
        assert_eq!(default_window_s(&[0.0]), 1e-3);
    }
}
