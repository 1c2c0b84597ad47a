//! Tail probabilities and residual correlation statistics of the diagnosis.
//!
//! * [`chi2_sf`]: `P(chi2_k > x)` from the regularised upper incomplete gamma function
//!   `Q(k/2, x/2)` (series below `a + 1`, Lentz continued fraction above; ~1e-14).
//! * [`chibar_p`]: the p-value of a likelihood ratio whose null sits on a bound of the
//!   parameter space (Self and Liang 1987): for an effect with `k` parameters of which the
//!   primary one is on its bound under the null, `0.5 P(chi2_{k-1} > LR) + 0.5 P(chi2_k > LR)`
//!   (`chi2_0` is the point mass at 0); for `k = 1` that is `0.5 P(chi2_1 > LR)`.
//! * [`acf`], [`ccf`], [`ljung_box`]: sample autocorrelation, cross-correlation and the
//!   portmanteau whiteness test.

pub use ehva_estimate::stats::ln_gamma;

/// Regularised upper incomplete gamma `Q(a, x) = Gamma(a, x) / Gamma(a)`, `a > 0`, `x >= 0`.
pub fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let ln_pre = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        // series for P(a, x)
        let mut sum = 1.0 / a;
        let mut term = sum;
        let mut ap = a;
        for _ in 0..10_000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (1.0 - sum * ln_pre.exp()).clamp(0.0, 1.0)
    } else {
        // continued fraction for Q(a, x) (modified Lentz)
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        (ln_pre.exp() * h).clamp(0.0, 1.0)
    }
}

/// `P(chi2_k > x)`; `k = 0` is the point mass at zero (0 for `x > 0`, 1 otherwise).
pub fn chi2_sf(x: f64, k: usize) -> f64 {
    if k == 0 {
        return if x > 0.0 { 0.0 } else { 1.0 };
    }
    if x.is_nan() {
        return f64::NAN;
    }
    gamma_q(0.5 * k as f64, 0.5 * x.max(0.0))
}

/// p-value of a likelihood ratio `lr` for an effect of `k` parameters.
///
/// `boundary`: the primary parameter's null sits on a bound of the parameter space (every
/// catalogue effect except `stribeck_friction`, whose null `F_s = F_t` is interior). Then the
/// chi-bar-square mixture `0.5 P(chi2_{k-1} > LR) + 0.5 P(chi2_k > LR)`; otherwise
/// `P(chi2_k > LR)`. Shape parameters that vanish with the primary one (Davies' problem) are
/// counted as ordinary degrees of freedom: an approximation on the conservative side of the
/// naive `0.5 chi2_1`, which the held-out check and BIC guard further.
pub fn chibar_p(lr: f64, k: usize, boundary: bool) -> f64 {
    if lr.is_nan() {
        return f64::NAN;
    }
    if lr <= 0.0 {
        return 1.0;
    }
    if boundary {
        0.5 * chi2_sf(lr, k.saturating_sub(1)) + 0.5 * chi2_sf(lr, k)
    } else {
        chi2_sf(lr, k)
    }
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len().max(1) as f64
}

/// Sample autocorrelation `rho_k`, `k = 1..=max_lag`, about the mean (biased estimator,
/// denominator `sum (x - m)^2`, as in the Ljung-Box statistic). Zeros for a constant series.
pub fn acf(x: &[f64], max_lag: usize) -> Vec<f64> {
    let n = x.len();
    let m = mean(x);
    let c0: f64 = x.iter().map(|v| (v - m).powi(2)).sum();
    (1..=max_lag)
        .map(|k| {
            if c0 <= 0.0 || k >= n {
                return 0.0;
            }
            let ck: f64 = (0..n - k).map(|t| (x[t] - m) * (x[t + k] - m)).sum();
            ck / c0
        })
        .collect()
}

/// Ljung-Box `Q = n (n + 2) sum_k rho_k^2 / (n - k)` over the given autocorrelations
/// (lags 1..), and its p-value `P(chi2_L > Q)`.
pub fn ljung_box(rho: &[f64], n: usize) -> (f64, f64) {
    let nf = n as f64;
    let q = nf
        * (nf + 2.0)
        * rho
            .iter()
            .enumerate()
            .map(|(i, r)| r * r / (nf - (i + 1) as f64).max(1.0))
            .sum::<f64>();
    (q, chi2_sf(q, rho.len()))
}

/// Normalised cross-correlation of `e` with `s` at lags `-max_lag..=max_lag`:
/// `r(k) = sum_t (e_t - e_m)(s_{t-k} - s_m) / (n sd_e sd_s)`; a positive lag means the signal
/// leads the residual. Returns `(lag, r)` of the largest `|r|` and `r(0)`; `None` for a
/// constant signal or residual.
pub fn ccf_peak(e: &[f64], s: &[f64], max_lag: usize) -> Option<(i64, f64, f64)> {
    let n = e.len().min(s.len());
    if n < 3 {
        return None;
    }
    let (me, ms) = (mean(&e[..n]), mean(&s[..n]));
    let ve: f64 = e[..n].iter().map(|v| (v - me).powi(2)).sum();
    let vs: f64 = s[..n].iter().map(|v| (v - ms).powi(2)).sum();
    if ve <= 0.0 || vs <= 0.0 || !ve.is_finite() || !vs.is_finite() {
        return None;
    }
    let den = (ve * vs).sqrt();
    let at = |k: i64| -> f64 {
        let mut acc = 0.0;
        for t in 0..n as i64 {
            let u = t - k;
            if u >= 0 && u < n as i64 {
                acc += (e[t as usize] - me) * (s[u as usize] - ms);
            }
        }
        acc / den
    };
    let l = max_lag.min(n / 2) as i64;
    let mut best = (0i64, at(0));
    let r0 = best.1;
    for k in 1..=l {
        for kk in [k, -k] {
            let r = at(kk);
            if r.abs() > best.1.abs() {
                best = (kk, r);
            }
        }
    }
    Some((best.0, best.1, r0))
}

/// Correlation of two vectors about zero (cosine of the angle): `a.b / (|a| |b|)`; 0 when
/// either is zero.
pub fn cosine(a: &[f64], b: &[f64]) -> f64 {
    let ab: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let aa: f64 = a.iter().map(|x| x * x).sum();
    let bb: f64 = b.iter().map(|x| x * x).sum();
    if aa <= 0.0 || bb <= 0.0 {
        0.0
    } else {
        ab / (aa * bb).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ehva_estimate::rng::Rng;

    #[test]
    fn chi2_tail_matches_tables() {
        // chi2_1: 3.841 -> 0.05, 6.635 -> 0.01; chi2_2: 5.991 -> 0.05; chi2_10: 18.307 -> 0.05
        assert!((chi2_sf(3.841_458_820_694_124, 1) - 0.05).abs() < 1e-9);
        assert!((chi2_sf(6.634_896_601_021_214, 1) - 0.01).abs() < 1e-9);
        assert!((chi2_sf(5.991_464_547_107_979, 2) - 0.05).abs() < 1e-9);
        assert!((chi2_sf(18.307_038_053_275_146, 10) - 0.05).abs() < 1e-9);
        assert!((chi2_sf(2.0, 2) - (-1.0f64).exp()).abs() < 1e-14);
        assert_eq!(chi2_sf(0.0, 3), 1.0);
        assert_eq!(chi2_sf(1.0, 0), 0.0);
        assert!(chi2_sf(400.0, 1) < 1e-80);
    }

    #[test]
    fn chibar_halves_the_one_parameter_tail() {
        let lr = 3.841_458_820_694_124;
        assert!((chibar_p(lr, 1, true) - 0.025).abs() < 1e-9);
        assert!((chibar_p(lr, 1, false) - 0.05).abs() < 1e-9);
        // k = 2: mixture of chi2_1 and chi2_2
        let p = chibar_p(5.0, 2, true);
        assert!((p - 0.5 * (chi2_sf(5.0, 1) + chi2_sf(5.0, 2))).abs() < 1e-15);
        assert_eq!(chibar_p(0.0, 1, true), 1.0);
        assert_eq!(chibar_p(-1e-9, 2, true), 1.0);
    }

    /// Under the null of a bound-constrained one-parameter effect, `LR = max(0, z)^2` for
    /// `z ~ N(0, 1)`: the chi-bar p-value is then uniform on (0, 0.5] plus mass 1/2 at 1.
    #[test]
    fn chibar_is_calibrated_for_a_bounded_mean() {
        let mut rng = Rng::seed(3);
        let trials = 20_000;
        let mut rejections = 0;
        for _ in 0..trials {
            let z: f64 = rng.normal();
            let lr = z.max(0.0).powi(2);
            if chibar_p(lr, 1, true) < 0.05 {
                rejections += 1;
            }
        }
        let rate = rejections as f64 / trials as f64;
        assert!((rate - 0.05).abs() < 0.006, "rejection rate {rate}");
    }

    #[test]
    fn whiteness_statistics() {
        let mut rng = Rng::seed(9);
        let white: Vec<f64> = (0..4000).map(|_| rng.normal()).collect();
        let r = acf(&white, 20);
        assert!(r.iter().all(|v| v.abs() < 4.0 / 4000f64.sqrt()));
        let (_, p) = ljung_box(&r, white.len());
        assert!(p > 0.01, "white noise rejected: p = {p}");
        let mut e = 0.0;
        let ar: Vec<f64> = (0..4000)
            .map(|_| {
                e = 0.8 * e + rng.normal();
                e
            })
            .collect();
        let r = acf(&ar, 20);
        assert!((r[0] - 0.8).abs() < 0.03, "{}", r[0]);
        assert!(ljung_box(&r, ar.len()).1 < 1e-10);
    }

    #[test]
    fn cross_correlation_finds_the_lag() {
        let mut rng = Rng::seed(4);
        let s: Vec<f64> = (0..2000).map(|_| rng.normal()).collect();
        // residual = signal delayed by 3 samples plus noise
        let e: Vec<f64> = (0..2000)
            .map(|t| if t >= 3 { s[t - 3] } else { 0.0 } + 0.3 * rng.normal())
            .collect();
        let (lag, r, r0) = ccf_peak(&e, &s, 10).unwrap();
        assert_eq!(lag, 3);
        assert!(r > 0.9 && r0.abs() < 0.1, "{r} {r0}");
        assert!(ccf_peak(&e, &[1.0; 2000], 5).is_none());
        assert!((cosine(&[1.0, 0.0], &[2.0, 0.0]) - 1.0).abs() < 1e-15);
        assert_eq!(cosine(&[0.0, 0.0], &[1.0, 0.0]), 0.0);
    }
}
