//! Per run x channel noise estimates: the weights that let channels in different units
//! (`y_m` in metres, `pA_Pa` in pascals, `q_m3s`, `pl_Pa`) combine in one cost.
//!
//! **Method** ([`estimate_sigma`]), before any fit, from the measured column alone:
//! 1. `sigma_d` = [`ehva_estimate::noise::sigma_from_differences`]: the MAD of the second differences
//!    divided by `sqrt 6`. Why: the residual weights must be the measurement noise, not the
//!    signal, and no model is available yet; a signal that is smooth on the sample scale
//!    cancels in second differences while white noise does not, and the MAD ignores the few
//!    samples at steps, seating impacts and lap corners. The same estimate is used for every
//!    channel kind, so the weighting is one documented rule, not a per-unit guess.
//! 2. Quantisation floor. A sensor with resolution `q` (the bench lift sensor reads whole
//!    micrometres) carries at least its rounding noise `q / sqrt 12`; when the values lie on a
//!    grid `q` (detected from the smallest gap between distinct values) and `sigma_d` is below
//!    that floor, or undefined (MAD zero on a coarse grid), the floor is used.
//! 3. Last resort: `1e-3` of the channel's largest magnitude (a noiseless, e.g. simulated,
//!    channel), with a warning: the weights are then a relative-error convention only.
//!
//! **Failure modes** of step 1: coloured or filtered noise (neighbouring samples correlated)
//! cancels in the differences too, so `sigma` is underestimated and the cost's scale `s^2`
//! comes out above 1 (the covariance is scaled by `s^2`, so standard errors stay honest; the
//! relative weight of channels is what suffers). A signal with curvature on the sample scale
//! (coarse sampling of a fast transient) is overestimated. Quantised data: see step 2.
//!
//! **Second pass** ([`sigma_from_fit`]): after a first fit, `sigma = sqrt(SSR_c / (n_c - p_c))`
//! of the channel's unweighted residuals, `p_c = p n_c / n`. It counts model error as noise,
//! so a channel the model cannot follow stops dominating the cost; use it when the residual
//! RMS of the first pass is far above the noise estimate.

use std::collections::BTreeMap;

use ehva_data::Dataset;
use serde::Serialize;

use crate::runmodel::fitted_channels;
use ehva_estimate::noise::{sigma_from_differences, sigma_from_residuals};

/// How a channel's sigma was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum SigmaMethod {
    /// MAD of second differences.
    SecondDifferences,
    /// The rounding noise `q / sqrt 12` of a sensor with resolution `q`.
    QuantisationFloor { step: f64 },
    /// `1e-3` of the channel's largest magnitude (noiseless channel).
    RelativeFallback,
    /// From a previous fit's residuals.
    Residuals,
    /// Given by the caller.
    Given,
}

/// The weight of one run's channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ChannelNoise {
    pub sigma: f64,
    #[serde(flatten)]
    pub method: SigmaMethod,
}

/// Sigmas by run id and channel.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Weights {
    pub channels: BTreeMap<String, BTreeMap<String, ChannelNoise>>,
}

impl Weights {
    pub fn get(&self, run: &str, channel: &str) -> Option<ChannelNoise> {
        self.channels.get(run).and_then(|m| m.get(channel)).copied()
    }

    pub fn set(&mut self, run: &str, channel: &str, noise: ChannelNoise) {
        self.channels
            .entry(run.to_string())
            .or_default()
            .insert(channel.to_string(), noise);
    }
}

/// The grid step of quantised data: the smallest gap between distinct finite values, when
/// every value is an integer multiple of it (to 1e-3 of a step) and at least 8 distinct levels
/// exist. `None` for continuous data.
pub fn quantisation_step(y: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = y.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(|a, b| a.total_cmp(b));
    v.dedup();
    if v.len() < 8 {
        return None;
    }
    let q = v
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min);
    if !(q > 0.0 && q.is_finite()) {
        return None;
    }
    // relative to the step, allowing the representation error of decimal CSV values
    let on_grid = v.iter().all(|x| {
        let k = x / q;
        (k - k.round()).abs() <= 1e-3
    });
    on_grid.then_some(q)
}

/// The noise estimate of one measured column (see the module docs); `None` only for an
/// all-zero or empty column.
pub fn estimate_sigma(y: &[f64]) -> Option<ChannelNoise> {
    let d = sigma_from_differences(y);
    if let Some(q) = quantisation_step(y) {
        let floor = q / 12f64.sqrt();
        match d {
            Some(s) if s >= floor => {}
            _ => {
                return Some(ChannelNoise {
                    sigma: floor,
                    method: SigmaMethod::QuantisationFloor { step: q },
                })
            }
        }
    }
    if let Some(s) = d {
        return Some(ChannelNoise {
            sigma: s,
            method: SigmaMethod::SecondDifferences,
        });
    }
    let m = y
        .iter()
        .filter(|x| x.is_finite())
        .fold(0.0f64, |a, x| a.max(x.abs()));
    (m > 0.0).then_some(ChannelNoise {
        sigma: 1e-3 * m,
        method: SigmaMethod::RelativeFallback,
    })
}

/// Weights of every fitted channel of the runs `runs` from the data (see the module docs);
/// `given` (channel name -> sigma) overrides the estimate for that channel in every run.
/// A channel with no usable estimate is an error naming run and channel.
pub fn data_weights(
    ds: &Dataset,
    runs: &[usize],
    given: &BTreeMap<String, f64>,
) -> Result<Weights, super::SetupError> {
    let mut w = Weights::default();
    for &ri in runs {
        let run = &ds.runs[ri];
        for ch in fitted_channels(run) {
            let noise = match given.get(ch) {
                Some(&s) => ChannelNoise {
                    sigma: s,
                    method: SigmaMethod::Given,
                },
                None => {
                    let y = run.table.get(ch).expect("fitted channel is measured");
                    estimate_sigma(y).ok_or_else(|| super::SetupError::Run {
                        run: run.id.clone(),
                        reason: format!("channel `{ch}` is identically zero: no noise estimate; give its sigma explicitly"),
                    })?
                }
            };
            w.set(&run.id, ch, noise);
        }
    }
    for (ch, s) in given {
        if !(s.is_finite() && *s > 0.0) {
            return Err(super::SetupError::Channel {
                channel: ch.clone(),
                reason: format!("sigma {s} must be a positive number"),
            });
        }
    }
    Ok(w)
}

/// Second-pass sigma of one channel from its unweighted residuals, `n_params` being its share
/// of the free parameters; falls back to `previous` when undefined (e.g. a perfect fit).
pub fn sigma_from_fit(residuals: &[f64], n_params: f64, previous: ChannelNoise) -> ChannelNoise {
    match sigma_from_residuals(residuals, n_params) {
        Some(s) => ChannelNoise {
            sigma: s,
            method: SigmaMethod::Residuals,
        },
        None => previous,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ehva_estimate::rng::Rng;

    #[test]
    fn quantised_lift_like_signal_gets_a_sensible_sigma() {
        let mut rng = Rng::seed(5);
        let q = 1e-6;
        // smooth 8 mm trace, 3 um noise, read in whole micrometres
        let y: Vec<f64> = (0..3000)
            .map(|i| {
                let t = i as f64 / 3000.0;
                let clean = 8e-3 * (std::f64::consts::PI * t).sin().powi(2);
                ((clean + 3e-6 * rng.normal()) / q).round() * q
            })
            .collect();
        assert!((quantisation_step(&y).unwrap() / q - 1.0).abs() < 1e-6);
        let n = estimate_sigma(&y).unwrap();
        assert_eq!(n.method, SigmaMethod::SecondDifferences);
        assert!((n.sigma / 3e-6 - 1.0).abs() < 0.12, "{}", n.sigma);
        // a slow ramp read without noise: the differences see only rare steps, the floor
        // q/sqrt(12) applies
        let coarse: Vec<f64> = (0..3000)
            .map(|i| (i as f64 * 1e-8 / q).round() * q)
            .collect();
        let n = estimate_sigma(&coarse).unwrap();
        assert!(
            matches!(n.method, SigmaMethod::QuantisationFloor { .. }),
            "{n:?}"
        );
        assert!((n.sigma - q / 12f64.sqrt()).abs() < 1e-12);
        // continuous data is not mistaken for a grid
        let cont: Vec<f64> = (0..100).map(|_| rng.normal()).collect();
        assert_eq!(quantisation_step(&cont), None);
        // a constant (noiseless) channel: relative fallback; all zero: none
        let flat = estimate_sigma(&[3.0; 20]).unwrap();
        assert_eq!(flat.method, SigmaMethod::RelativeFallback);
        assert!((flat.sigma - 3e-3).abs() < 1e-15);
        assert_eq!(estimate_sigma(&[0.0; 20]), None);
    }
}
