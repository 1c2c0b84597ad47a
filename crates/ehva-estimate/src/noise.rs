//! Per-channel noise estimates, used by callers to weight residuals (`r = (model - y) / sigma`)
//! so that channels in different units combine honestly.
//!
//! * [`sigma_from_differences`] (before any fit): the robust scale of the **second
//!   differences** `d_i = y_{i+1} - 2 y_i + y_{i-1}`. A signal that is smooth on the sample
//!   scale (locally linear) cancels in `d`, while white noise of standard deviation `sigma`
//!   gives `var d = (1 + 4 + 1) sigma^2 = 6 sigma^2`. The scale of `d` is taken as
//!   `1.4826 * MAD(d)` (median absolute deviation from the median, scaled to a Gaussian
//!   sigma), which ignores the few large differences at steps and edges of the signal. Hence
//!   `sigma = 1.4826 MAD(d) / sqrt(6)`. [`sigma_from_first_differences`] is the same with
//!   `d_i = y_{i+1} - y_i` and `sqrt(2)`; it removes only constant signals and is biased up
//!   by slopes, so prefer second differences. Caveats: correlated (coloured or filtered)
//!   noise is underestimated, because neighbouring samples then cancel too; heavily
//!   quantised data (MAD = 0) falls back to the RMS of `d`.
//! * [`sigma_from_residuals`] (after a preliminary fit): `sqrt(SSR / (n - p))` of one
//!   channel's *unweighted* residuals, `p` being the parameters attributed to the channel
//!   (e.g. `p_total * n_channel / n_total`). Refit with these sigmas for a two-pass estimate
//!   that also counts model error as noise.

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Gaussian-consistent MAD: `1.4826 * median(|x - median(x)|)`, or the RMS about the median
/// when the MAD is zero. `None` when empty or identically zero.
fn robust_scale(mut d: Vec<f64>) -> Option<f64> {
    if d.is_empty() {
        return None;
    }
    let med = median(&mut d);
    let mut dev: Vec<f64> = d.iter().map(|x| (x - med).abs()).collect();
    let mad = 1.482_602_218_505_602 * median(&mut dev);
    if mad > 0.0 {
        return Some(mad);
    }
    let rms = (d.iter().map(|x| (x - med).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
    (rms > 0.0).then_some(rms)
}

/// White-noise sigma of a sampled signal from the MAD of its second differences (see the
/// module docs). Differences touching a non-finite sample are skipped. `None` for fewer than
/// three usable samples or a noiseless signal.
pub fn sigma_from_differences(y: &[f64]) -> Option<f64> {
    let d: Vec<f64> = y
        .windows(3)
        .map(|w| w[2] - 2.0 * w[1] + w[0])
        .filter(|d| d.is_finite())
        .collect();
    robust_scale(d).map(|s| s / 6f64.sqrt())
}

/// As [`sigma_from_differences`] with first differences (`var d = 2 sigma^2`).
pub fn sigma_from_first_differences(y: &[f64]) -> Option<f64> {
    let d: Vec<f64> = y
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| d.is_finite())
        .collect();
    robust_scale(d).map(|s| s / 2f64.sqrt())
}

/// Refit-based sigma of one channel: `sqrt(sum r^2 / (n - n_params))` of its unweighted
/// residuals (`n_params` may be fractional). `None` when `n <= n_params`, a residual is not
/// finite, or the residuals are all zero.
pub fn sigma_from_residuals(residuals: &[f64], n_params: f64) -> Option<f64> {
    let dof = residuals.len() as f64 - n_params;
    if dof <= 0.0 || residuals.iter().any(|r| !r.is_finite()) {
        return None;
    }
    let s = (residuals.iter().map(|r| r * r).sum::<f64>() / dof).sqrt();
    (s > 0.0).then_some(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn differences_recover_white_noise_under_a_smooth_signal_with_steps() {
        let mut rng = Rng::seed(11);
        let sigma = 0.05;
        let n = 4000;
        let y: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / n as f64;
                // smooth signal with two steps (a measured trace may have edges)
                let step = if (0.3..0.6).contains(&t) { 5.0 } else { 0.0 };
                10.0 * (6.0 * t).sin() + step + sigma * rng.normal()
            })
            .collect();
        let s2 = sigma_from_differences(&y).unwrap();
        let s1 = sigma_from_first_differences(&y).unwrap();
        assert!((s2 / sigma - 1.0).abs() < 0.06, "second differences: {s2}");
        assert!((s1 / sigma - 1.0).abs() < 0.10, "first differences: {s1}");
        // the plain standard deviation of the signal is useless as a noise estimate
        let mean = y.iter().sum::<f64>() / n as f64;
        let sd = (y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(sd > 50.0 * sigma);
    }

    #[test]
    fn degenerate_inputs() {
        assert_eq!(sigma_from_differences(&[1.0, 2.0]), None);
        assert_eq!(sigma_from_differences(&[3.0; 10]), None);
        let ramp: Vec<f64> = (0..10).map(|i| i as f64).collect();
        assert_eq!(sigma_from_differences(&ramp), None);
        // quantised: MAD 0 falls back to RMS
        let mut q = vec![0.0; 20];
        q[10] = 1.0;
        assert!(sigma_from_differences(&q).unwrap() > 0.0);
        assert!(sigma_from_differences(&[0.0, f64::NAN, 1.0, 0.0, 2.0, 0.5]).is_some());
    }

    #[test]
    fn residual_sigma() {
        let r = [1.0, -1.0, 1.0, -1.0];
        assert!((sigma_from_residuals(&r, 0.0).unwrap() - 1.0).abs() < 1e-15);
        assert!((sigma_from_residuals(&r, 2.0).unwrap() - 2f64.sqrt()).abs() < 1e-15);
        assert_eq!(sigma_from_residuals(&r, 4.0), None);
        assert_eq!(sigma_from_residuals(&[0.0, f64::INFINITY], 0.0), None);
    }
}
