//! Frequency-response evaluation the way a bench does it (DATA.md `frequency_response`,
//! ISO 10770-1 practice): a sine about a bias, applied from rest and held until the response is
//! periodic; the fundamental of the output over whole periods, against the input sine.
//!
//! The pieces are independent of any device: a caller simulates its own model on the sample
//! times this module asks for ([`periodic_fundamental`]), and turns fundamentals into DATA.md's
//! `amplitude_dB` and `phase_deg` rows ([`bode_rows`]).

use std::f64::consts::PI;

/// The fundamental of a periodic signal: `y(t) ~ mean + amplitude sin(2 pi f t + phase_rad)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fundamental {
    pub amplitude: f64,
    /// Phase against `sin(2 pi f t)`, in (-pi, pi].
    pub phase_rad: f64,
}

impl Fundamental {
    fn complex(self) -> (f64, f64) {
        (
            self.amplitude * self.phase_rad.cos(),
            self.amplitude * self.phase_rad.sin(),
        )
    }
}

/// The fundamental at `f_hz` of the samples `(t, y)` by projection on `sin` and `cos` over the
/// whole periods that end at the last sample (trapezoidal rule; exact for a sinusoid sampled
/// uniformly with more than two points per period). `t` must be increasing and span at least
/// one period; samples before the first whole period are ignored.
pub fn fundamental(t: &[f64], y: &[f64], f_hz: f64) -> Fundamental {
    assert_eq!(t.len(), y.len(), "fundamental: t and y differ in length");
    let n = t.len();
    assert!(n >= 3 && f_hz > 0.0, "fundamental: need samples and f > 0");
    let period = 1.0 / f_hz;
    let t_end = t[n - 1];
    let whole = ((t_end - t[0]) / period + 1e-9).floor();
    assert!(whole >= 1.0, "fundamental: less than one period of samples");
    let t_start = t_end - whole * period;
    // first sample at or after t_start (within rounding)
    let k0 = t.partition_point(|&ti| ti < t_start - 1e-9 * period);
    let w = 2.0 * PI * f_hz;
    let (mut s, mut c) = (0.0, 0.0);
    for k in k0..n - 1 {
        let dt = t[k + 1] - t[k];
        let (a, b) = (w * t[k], w * t[k + 1]);
        s += 0.5 * dt * (y[k] * a.sin() + y[k + 1] * b.sin());
        c += 0.5 * dt * (y[k] * a.cos() + y[k + 1] * b.cos());
    }
    let span = t_end - t[k0];
    let (bs, bc) = (2.0 * s / span, 2.0 * c / span);
    // y = A sin(wt + phi) = A cos(phi) sin(wt) + A sin(phi) cos(wt)
    Fundamental {
        amplitude: bs.hypot(bc),
        phase_rad: bc.atan2(bs),
    }
}

/// How long a sine is held before its fundamental is taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodicOptions {
    /// Samples per period of the output grid (uniform).
    pub samples_per_period: usize,
    /// Periods simulated at least.
    pub min_periods: usize,
    /// Time the slowest transient needs to die out [s]: at least this much is simulated.
    pub settle_s: f64,
    /// Give up doubling beyond this many periods.
    pub max_periods: usize,
    /// The last two periods' fundamentals must agree to this relative (complex) difference.
    pub rel_tol: f64,
}

impl Default for PeriodicOptions {
    fn default() -> Self {
        PeriodicOptions {
            samples_per_period: 64,
            min_periods: 6,
            settle_s: 0.05,
            max_periods: 4096,
            rel_tol: 1e-4,
        }
    }
}

/// Uniform sample times `0, T/n, ..., periods * T` of `periods` periods at `f_hz`.
pub fn sine_times(f_hz: f64, periods: usize, samples_per_period: usize) -> Vec<f64> {
    let n = periods * samples_per_period;
    let dt = 1.0 / (f_hz * samples_per_period as f64);
    (0..=n).map(|k| k as f64 * dt).collect()
}

/// Why [`periodic_fundamental`] gave up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PeriodicError<E> {
    #[error("{0}")]
    Simulation(E),
    #[error(
        "the response at {f_hz} Hz is not periodic after {periods} periods (last two periods differ by {rel_diff:.2e})"
    )]
    NotPeriodic {
        f_hz: f64,
        periods: usize,
        rel_diff: f64,
    },
}

/// The fundamental of the periodic steady state at `f_hz`. `simulate(times)` runs the model from
/// rest at the bias with the sine input `bias + amp sin(2 pi f t)` and returns the output at
/// `times`. The horizon starts at `max(min_periods, settle_s f)` periods and doubles until the
/// last two periods agree to `rel_tol`; the last period's fundamental is returned.
pub fn periodic_fundamental<E>(
    f_hz: f64,
    opts: &PeriodicOptions,
    mut simulate: impl FnMut(&[f64]) -> Result<Vec<f64>, E>,
) -> Result<Fundamental, PeriodicError<E>> {
    let m = opts.samples_per_period.max(8);
    let mut periods = opts
        .min_periods
        .max(2)
        .max((opts.settle_s * f_hz).ceil() as usize);
    loop {
        let t = sine_times(f_hz, periods, m);
        let y = simulate(&t).map_err(PeriodicError::Simulation)?;
        let n = t.len();
        let last = fundamental(&t[n - 1 - m..], &y[n - 1 - m..], f_hz);
        let prev = fundamental(&t[n - 1 - 2 * m..n - m], &y[n - 1 - 2 * m..n - m], f_hz);
        let (a, b) = (last.complex(), prev.complex());
        let scale = last.amplitude.max(prev.amplitude).max(f64::MIN_POSITIVE);
        let rel_diff = (a.0 - b.0).hypot(a.1 - b.1) / scale;
        if rel_diff <= opts.rel_tol {
            return Ok(last);
        }
        if periods >= opts.max_periods {
            return Err(PeriodicError::NotPeriodic {
                f_hz,
                periods,
                rel_diff,
            });
        }
        periods = (2 * periods).min(opts.max_periods);
    }
}

/// Unwraps phases [rad] continuously from the first (kept in (-180, 180]) and returns degrees.
pub fn unwrap_deg(phases_rad: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(phases_rad.len());
    let mut prev: Option<f64> = None;
    for &p in phases_rad {
        let d = p.to_degrees();
        let v = match prev {
            None => d,
            Some(q) => d + 360.0 * ((q - d) / 360.0).round(),
        };
        out.push(v);
        prev = Some(v);
    }
    out
}

/// DATA.md rows from fundamentals at increasing `f_hz`: `amplitude_dB` relative to the ratio
/// at `reference` (the fundamental at the reference frequency) and `phase_deg` unwrapped from
/// the lowest frequency. The input amplitude cancels in the ratio.
pub fn bode_rows(fund: &[Fundamental], reference: Fundamental) -> (Vec<f64>, Vec<f64>) {
    let amp = fund
        .iter()
        .map(|f| 20.0 * (f.amplitude / reference.amplitude).log10())
        .collect();
    let phases: Vec<f64> = fund.iter().map(|f| f.phase_rad).collect();
    (amp, unwrap_deg(&phases))
}

/// The first frequency at which `values` falls to `level` or below (interpolated linearly in
/// `log f`); `None` if it never does.
pub fn first_crossing_hz(f_hz: &[f64], values: &[f64], level: f64) -> Option<f64> {
    let k = values.iter().position(|&v| v <= level)?;
    if k == 0 {
        return Some(f_hz[0]);
    }
    let (f0, f1) = (f_hz[k - 1].ln(), f_hz[k].ln());
    let (v0, v1) = (values[k - 1], values[k]);
    let s = if v1 == v0 {
        1.0
    } else {
        (level - v0) / (v1 - v0)
    };
    Some((f0 + s * (f1 - f0)).exp())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The response of `y'' = w^2 (u - y) - 2 z w y'` to `u = sin(2 pi f t)` from rest,
    /// by RK4 with 64 sub-steps per output sample.
    fn second_order(t: &[f64], f_hz: f64, wn: f64, z: f64) -> Vec<f64> {
        let u = |t: f64| (2.0 * PI * f_hz * t).sin();
        let rhs = |t: f64, s: [f64; 2]| [s[1], wn * wn * (u(t) - s[0]) - 2.0 * z * wn * s[1]];
        let mut s = [0.0, 0.0];
        let mut out = vec![0.0];
        for w in t.windows(2) {
            let h = (w[1] - w[0]) / 64.0;
            let mut tt = w[0];
            for _ in 0..64 {
                let k1 = rhs(tt, s);
                let k2 = rhs(
                    tt + h / 2.0,
                    [s[0] + h / 2.0 * k1[0], s[1] + h / 2.0 * k1[1]],
                );
                let k3 = rhs(
                    tt + h / 2.0,
                    [s[0] + h / 2.0 * k2[0], s[1] + h / 2.0 * k2[1]],
                );
                let k4 = rhs(tt + h, [s[0] + h * k3[0], s[1] + h * k3[1]]);
                for i in 0..2 {
                    s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                }
                tt += h;
            }
            out.push(s[0]);
        }
        out
    }

    fn exact(f_hz: f64, wn: f64, z: f64) -> (f64, f64) {
        let r = 2.0 * PI * f_hz / wn;
        let (re, im) = (1.0 - r * r, 2.0 * z * r);
        (1.0 / re.hypot(im), -im.atan2(re))
    }

    #[test]
    fn fundamental_of_a_sampled_sinusoid_is_exact() {
        let f = 37.0;
        let t = sine_times(f, 3, 16);
        let y: Vec<f64> = t
            .iter()
            .map(|&t| 0.3 + 2.5 * (2.0 * PI * f * t - 1.1).sin())
            .collect();
        let g = fundamental(&t, &y, f);
        assert!((g.amplitude - 2.5).abs() < 1e-12, "{g:?}");
        assert!((g.phase_rad + 1.1).abs() < 1e-12, "{g:?}");
    }

    #[test]
    fn recovers_a_known_second_order() {
        let (wn, z) = (2.0 * PI * 100.0, 0.3);
        let freqs = [5.0, 50.0, 100.0, 150.0, 400.0];
        let opts = PeriodicOptions {
            settle_s: 0.08,
            rel_tol: 1e-7,
            ..PeriodicOptions::default()
        };
        let fund: Vec<Fundamental> = freqs
            .iter()
            .map(|&f| {
                periodic_fundamental(f, &opts, |t| Ok::<_, ()>(second_order(t, f, wn, z))).unwrap()
            })
            .collect();
        for (g, &f) in fund.iter().zip(&freqs) {
            let (a, ph) = exact(f, wn, z);
            assert!((g.amplitude / a - 1.0).abs() < 1e-6, "{f} Hz: {g:?} vs {a}");
            assert!((g.phase_rad - ph).abs() < 1e-6, "{f} Hz: {g:?} vs {ph}");
        }
        let (db, deg) = bode_rows(&fund, fund[0]);
        assert!(db[0].abs() < 1e-12);
        // phase passes -90 at the natural frequency, unwrapped and monotone
        assert!((deg[2] + 90.0).abs() < 1e-4, "{deg:?}");
        assert!(deg.windows(2).all(|w| w[1] < w[0]));
        let f90 = first_crossing_hz(&freqs, &deg, -90.0).unwrap();
        assert!((f90 - 100.0).abs() < 1e-3, "{f90}");
    }

    #[test]
    fn unwrap_passes_below_minus_180() {
        let d = unwrap_deg(&[-0.1, -3.0, 3.0, 2.0]);
        assert!((d[2] - (3.0f64.to_degrees() - 360.0)).abs() < 1e-9, "{d:?}");
        assert!(d[3] < -200.0);
    }

    #[test]
    fn a_growing_response_is_not_periodic() {
        let opts = PeriodicOptions {
            max_periods: 16,
            ..PeriodicOptions::default()
        };
        let r = periodic_fundamental(10.0, &opts, |t| {
            Ok::<_, ()>(t.iter().map(|&t| t * (20.0 * PI * t).sin()).collect())
        });
        assert!(matches!(r, Err(PeriodicError::NotPeriodic { .. })), "{r:?}");
    }
}
