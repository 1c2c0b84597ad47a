//! Distribution quantiles and tails, autocorrelation and effective sample size, information
//! criteria.
//!
//! * [`chi2_sf`]: `P(chi2_k > x)` from the regularised upper incomplete gamma function
//!   [`gamma_q`] `Q(k/2, x/2)` (series below `a + 1`, Lentz continued fraction above; ~1e-14).
//! * [`chibar_p`]: the p-value of a likelihood ratio whose null sits on a bound of the
//!   parameter space (Self and Liang 1987).
//! * [`student_t_quantile`] from the incomplete beta function, [`normal_quantile`] (Acklam).

/// Lag-1 autocorrelation of `x` about its mean,
/// `rho = sum (x_t - m)(x_{t+1} - m) / sum (x_t - m)^2`; 0 for fewer than 3 samples or a
/// constant series.
pub fn lag1_autocorrelation(x: &[f64]) -> f64 {
    let n = x.len();
    if n < 3 {
        return 0.0;
    }
    let m = x.iter().sum::<f64>() / n as f64;
    let den: f64 = x.iter().map(|v| (v - m).powi(2)).sum();
    if den <= 0.0 {
        return 0.0;
    }
    let num: f64 = x.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum();
    (num / den).clamp(-1.0, 1.0)
}

/// AR(1) effective sample size `n (1 - rho) / (1 + rho)`, clamped to `[1, n]` (negative
/// correlation never *narrows* the errors).
///
/// For AR(1) noise of marginal variance `sigma^2`, `sum_{s,t} cov(e_s, e_t) ~ n sigma^2
/// (1 + rho)/(1 - rho)`, so a least-squares estimate whose sensitivity varies slowly over the
/// correlation length has `(1 + rho)/(1 - rho)` times the white-noise variance: the data are
/// worth `n_eff` independent samples.
pub fn effective_sample_size(n: usize, rho: f64) -> f64 {
    let n = n as f64;
    if n < 1.0 {
        return 0.0;
    }
    let rho = rho.clamp(-1.0, 1.0);
    if rho >= 1.0 {
        return 1.0;
    }
    (n * (1.0 - rho) / (1.0 + rho)).clamp(1.0, n)
}

/// Gaussian log-likelihood with the variance profiled out (`sigma^2 = SSR/n`, the MLE of the
/// residuals' marginal variance) and the sample count replaced by the effective one:
///
/// `ln L = -(n_eff / 2) (ln(2 pi SSR / n) + 1)`.
///
/// With `n_eff = n` this is the textbook value. Scaling by `n_eff / n` treats autocorrelated
/// data as worth `n_eff` independent samples. Compare models on the same data with the same
/// `n_eff` (e.g. the baseline's): a better model has less correlated residuals and so a larger
/// `n_eff`, which would otherwise change the likelihood's weight between models.
pub fn gaussian_loglik(ssr: f64, n: usize, n_eff: f64) -> f64 {
    let n = n as f64;
    -0.5 * n_eff * ((2.0 * std::f64::consts::PI * ssr / n).ln() + 1.0)
}

/// Akaike: `-2 ln L + 2 k` with [`gaussian_loglik`]; `k` counts the fitted parameters.
pub fn aic(ssr: f64, n: usize, n_eff: f64, k: usize) -> f64 {
    -2.0 * gaussian_loglik(ssr, n, n_eff) + 2.0 * k as f64
}

/// Schwarz: `-2 ln L + k ln(n_eff)` with [`gaussian_loglik`].
pub fn bic(ssr: f64, n: usize, n_eff: f64, k: usize) -> f64 {
    -2.0 * gaussian_loglik(ssr, n, n_eff) + k as f64 * n_eff.ln()
}

/// Standard normal quantile (Acklam's rational approximation, relative error < 1.2e-9), for
/// `p` in (0, 1).
pub fn normal_quantile(p: f64) -> f64 {
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let pl = 0.02425;
    if p < pl {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - pl {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        let q = (-2.0 * (1.0 - p).ln()).sqrt();
        -(((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    }
}

/// `ln Gamma(x)` for `x > 0` (Lanczos, g = 7, 9 terms; ~1e-15).
pub fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = G[0];
    let t = x + 7.5;
    for (i, g) in G.iter().enumerate().skip(1) {
        a += g / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Continued fraction of the incomplete beta function (modified Lentz).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    let tiny = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < tiny {
        d = tiny;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=2000 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < tiny {
            d = tiny;
        }
        c = 1.0 + aa / c;
        if c.abs() < tiny {
            c = tiny;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < tiny {
            d = tiny;
        }
        c = 1.0 + aa / c;
        if c.abs() < tiny {
            c = tiny;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// Regularised incomplete beta `I_x(a, b)`.
fn inc_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_bt = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    let bt = ln_bt.exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        bt * beta_cf(a, b, x) / a
    } else {
        1.0 - bt * beta_cf(b, a, 1.0 - x) / b
    }
}

/// Student-t CDF with `nu > 0` degrees of freedom.
pub fn student_t_cdf(t: f64, nu: f64) -> f64 {
    let tail = 0.5 * inc_beta(0.5 * nu, 0.5, nu / (nu + t * t));
    if t > 0.0 {
        1.0 - tail
    } else {
        tail
    }
}

/// Student-t quantile for `p` in (0, 1) and `nu >= 1` (smaller `nu` is raised to 1). Bisection
/// on [`student_t_cdf`] (to ~1e-13) for `nu < 1000`; above, the Cornish-Fisher expansion in
/// `1/nu` about [`normal_quantile`] (error ~1e-9).
pub fn student_t_quantile(p: f64, nu: f64) -> f64 {
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    if p < 0.5 {
        return -student_t_quantile(1.0 - p, nu);
    }
    let nu = if nu.is_nan() { 1.0 } else { nu.max(1.0) };
    let z = normal_quantile(p);
    if nu >= 1000.0 {
        let (z3, z5) = (z.powi(3), z.powi(5));
        return z
            + (z3 + z) / (4.0 * nu)
            + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * nu * nu)
            + (3.0 * z.powi(7) + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * nu.powi(3));
    }
    let (mut lo, mut hi) = (0.0, z.max(1.0));
    while student_t_cdf(hi, nu) < p {
        lo = hi;
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if student_t_cdf(mid, nu) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-14 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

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

/// p-value of a likelihood ratio `lr` for a nested model with `k` extra parameters.
///
/// `boundary`: the primary parameter's null sits on a bound of the parameter space (Self and
/// Liang 1987). Then the chi-bar-square mixture `0.5 P(chi2_{k-1} > LR) + 0.5 P(chi2_k > LR)`
/// (`chi2_0` is the point mass at 0; for `k = 1` that is `0.5 P(chi2_1 > LR)`); otherwise
/// `P(chi2_k > LR)`. Shape parameters that vanish with the primary one (Davies' problem) are
/// counted as ordinary degrees of freedom: an approximation on the conservative side of the
/// naive `0.5 chi2_1`.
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn quantiles_match_tables() {
        assert!((normal_quantile(0.975) - 1.959_963_984_540_054).abs() < 3e-9);
        assert!((normal_quantile(0.001) + 3.090_232_306_167_813_5).abs() < 5e-9);
        assert!((student_t_quantile(0.975, 1.0) - 12.706_204_736_174_7).abs() < 1e-9);
        assert!((student_t_quantile(0.975, 10.0) - 2.228_138_851_986_27).abs() < 1e-10);
        assert!((student_t_quantile(0.975, 100.0) - 1.983_971_518_523_55).abs() < 1e-10);
        assert!((student_t_quantile(0.975, 5000.0) - 1.960_438_911_608_9).abs() < 1e-6);
        assert!((student_t_quantile(0.025, 10.0) + 2.228_138_851_986_27).abs() < 1e-10);
        // continuity at the switch
        let below = student_t_quantile(0.975, 999.999);
        let above = student_t_quantile(0.975, 1000.0);
        assert!((below - above).abs() < 1e-9, "{below} {above}");
        assert!((student_t_cdf(2.228_138_851_986_27, 10.0) - 0.975).abs() < 1e-12);
    }

    #[test]
    fn ar1_effective_sample_size() {
        let mut rng = Rng::seed(5);
        let phi = 0.5;
        let mut e = 0.0;
        let x: Vec<f64> = (0..20000)
            .map(|_| {
                e = phi * e + rng.normal();
                e
            })
            .collect();
        let rho = lag1_autocorrelation(&x);
        assert!((rho - phi).abs() < 0.02, "rho {rho}");
        let ne = effective_sample_size(x.len(), rho);
        assert!((ne / (20000.0 / 3.0) - 1.0).abs() < 0.06, "n_eff {ne}");
        assert_eq!(effective_sample_size(100, -0.5), 100.0);
        assert_eq!(effective_sample_size(100, 1.0), 1.0);
        assert_eq!(lag1_autocorrelation(&[1.0, 1.0, 1.0, 1.0]), 0.0);
    }

    #[test]
    fn information_criteria() {
        let (ssr, n) = (12.0, 100);
        let l = gaussian_loglik(ssr, n, 100.0);
        let expected = -50.0 * ((2.0 * std::f64::consts::PI * 0.12f64).ln() + 1.0);
        assert!((l - expected).abs() < 1e-12);
        assert!((aic(ssr, n, 100.0, 3) - (-2.0 * l + 6.0)).abs() < 1e-12);
        assert!((bic(ssr, n, 100.0, 3) - (-2.0 * l + 3.0 * 100f64.ln())).abs() < 1e-12);
        // half the effective samples: half the log-likelihood
        assert!((gaussian_loglik(ssr, n, 50.0) - 0.5 * l).abs() < 1e-12);
    }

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
}
