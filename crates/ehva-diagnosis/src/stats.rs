//! Tail probabilities and residual correlation statistics of the diagnosis.
//!
//! * [`chi2_sf`], [`gamma_q`], [`chibar_p`]: the solver core's ([`ehva_estimate::stats`]),
//!   re-exported. A catalogue effect's likelihood ratio is read with `boundary = true` for
//!   every effect except `stribeck_friction`, whose null `F_s = F_t` is interior; the held-out
//!   check and BIC guard the chi-bar approximation further.
//! * [`acf`], [`ccf_peak`], [`ljung_box`]: sample autocorrelation, cross-correlation and the
//!   portmanteau whiteness test.

pub use ehva_estimate::stats::{chi2_sf, chibar_p, gamma_q, ln_gamma};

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
