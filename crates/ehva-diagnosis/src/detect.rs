//! Detectability limits: for each effect the diagnosis did not select, the smallest magnitude
//! this dataset (its runs, design and noise) would have revealed.
//!
//! At the final model (weighted residuals `r`, cost `S`, effective sample size `n_eff`), the
//! effect is switched on along its primary parameter, from near its null to the far end of
//! its plausible range (MODEL.md 4 ranges; shape parameters at the workbench values). For each
//! magnitude `v` the signature `d(v) = r(v) - r` is projected off the final model's Jacobian
//! (what the fitted parameters could absorb does not count): `d_perp`. Were the effect present
//! at `v`, adding it would remove `|d_perp|^2` from the cost, so the likelihood ratio of the
//! forward test would have the non-centrality (linearised Fisher information along the
//! magnitude, with the AR(1) effective-sample-size correction the LRT uses)
//!
//! `lambda(v) = n_eff |d_perp(v)|^2 / S`.
//!
//! The forward rules need (i) `LR` above the chi-bar-square critical value `c_p` at the last
//! step's level (`k` parameters), above `k ln n_eff` (BIC) and `2k` (AIC): `c = max(...)`; with
//! 80 % power the signed root `sqrt(LR) ~ N(sqrt(lambda), 1)` clears `sqrt(c)` when
//! `sqrt(lambda) >= sqrt(c) + z_0.8`; and (ii), with two or more runs, a held-out gain of at
//! least `min_gain`, read on the training cost: `|d_perp|^2 / S >= (1 - g)^-2 - 1`, i.e.
//! `lambda >= n_eff ((1 - g)^-2 - 1)` (deterministic). The limit is the smallest `v` at which
//! `lambda(v)` reaches the larger of the two, interpolated log-log between grid points.
//!
//! It is a linearised bound: an effect that needs the fitted parameters to move far (beyond
//! the linear absorption) is detected somewhat later; the power curves of
//! experiments/DIAGNOSIS.md (full diagnoses of seeded stand datasets) check it.

use std::collections::BTreeMap;

use ehva_estimate::stats::normal_quantile;
use ehva_estimate::ParamSet;
use ehva_sim::effects::Scale as EScale;
use ehva_sim::{Effect, EffectSet};
use rayon::prelude::*;
use serde::Serialize;

use crate::context::{Context, Layout};
use crate::screen::{extend_set, free_effect_params, null_on_bound, Linearization};
use crate::stats::chibar_p;

/// Power at which the limit is stated.
pub const POWER: f64 = 0.8;

/// Magnitudes evaluated per effect (log-spaced in the distance from the null).
const GRID: usize = 9;

/// The detection limit of one effect.
#[derive(Debug, Clone, Serialize)]
pub struct Detectability {
    pub effect: String,
    /// The primary parameter and its null (`None`: `F_s = F_t`, the fitted Coulomb level).
    pub symbol: String,
    pub null: Option<f64>,
    /// Smallest value of `symbol` (nearest the null) detected with [`POWER`]; `None` when no
    /// value in the plausible range reaches it.
    pub limit: Option<f64>,
    /// `limit` lies below the grid's value nearest the null (the plausible range's near
    /// end): extrapolated along the first segment's log-log slope (at most a decade, and
    /// only where the signature grows at least linearly), else that value.
    pub below_grid: bool,
    /// Shape parameters' values used.
    pub shape: BTreeMap<String, f64>,
    /// Non-centrality the limit needs, and what the far end of the range gives.
    pub lambda_required: f64,
    pub lambda_max: f64,
    /// The grid: values of `symbol` and their non-centrality (the dataset's sensitivity).
    pub grid: Vec<[f64; 2]>,
}

impl Detectability {
    /// `c_r >= 1.2e-6` (or the reason there is no limit), for the renderings.
    pub fn limit_text(&self) -> String {
        let (op, far) = match self.null {
            Some(n) if n.is_infinite() => ("<=", "stiffer than the range's softest"),
            _ => (">=", "beyond the plausible range"),
        };
        match self.limit {
            _ if self.lambda_max <= 0.0 => "invisible in these runs (no sensitivity)".into(),
            Some(v) if self.below_grid => format!(
                "{} {op} {v:.3e} (already at the plausible range's near end; extrapolated at most a decade)",
                self.symbol
            ),
            Some(v) => format!("{} {op} {v:.3e}", self.symbol),
            None => format!(
                "not detectable within the plausible range (non-centrality {:.1} at its end, {:.1} needed; {far})",
                self.lambda_max, self.lambda_required
            ),
        }
    }
}

/// The bound "no discrepancy found" carries: each effect's limit, shortly.
pub fn bound_clause(limits: &[Detectability]) -> Option<String> {
    let parts: Vec<String> = limits
        .iter()
        .filter(|d| d.lambda_max > 0.0)
        .map(|d| match d.limit {
            Some(v) => {
                let op = if d.null.is_some_and(f64::is_infinite) {
                    "<="
                } else {
                    ">="
                };
                format!("{} at {} {op} {v:.2e}", d.effect, d.symbol)
            }
            None => format!("{} not within its range", d.effect),
        })
        .collect();
    (!parts.is_empty()).then(|| {
        format!(
            "with {:.0} % power this dataset would have revealed {}",
            100.0 * POWER,
            parts.join(", ")
        )
    })
}

/// The statistics of the final model the limits are read against.
#[derive(Debug, Clone, Copy)]
pub struct Footing {
    pub cost: f64,
    pub n_eff: f64,
    /// Per-test level of the forward step that would have admitted it.
    pub level: f64,
    pub min_gain: f64,
    pub runs: usize,
}

/// Non-centrality needed for [`POWER`] by the forward rules for an effect of `k` parameters.
pub fn lambda_required(f: &Footing, k: usize, boundary: bool) -> f64 {
    let k = k.max(1);
    // chi-bar-square critical value by bisection on the p-value (monotone in LR)
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while chibar_p(hi, k, boundary) > f.level && hi < 1e6 {
        hi *= 2.0;
    }
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if chibar_p(mid, k, boundary) > f.level {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let c = hi.max(k as f64 * f.n_eff.max(1.0).ln()).max(2.0 * k as f64);
    let test = (c.sqrt() + normal_quantile(POWER)).powi(2);
    let gain = if f.runs >= 2 {
        f.n_eff * ((1.0 - f.min_gain).powi(-2) - 1.0)
    } else {
        0.0
    };
    test.max(gain)
}

/// The primary parameter, its null and its grid: `(value, distance from the null)`.
type Magnitudes = (&'static str, Option<f64>, Vec<(f64, f64)>);

/// Values of the primary parameter from near its null outwards, and the distance from the
/// null each stands for.
fn magnitudes(e: Effect, f_t: f64) -> Option<Magnitudes> {
    let pp = e.params().iter().find(|p| p.primary)?;
    let (lo, hi) = (pp.lower, pp.upper);
    let logspace = |a: f64, b: f64| -> Vec<f64> {
        (0..GRID)
            .map(|i| a * (b / a).powf(i as f64 / (GRID - 1) as f64))
            .collect()
    };
    let out: Vec<(f64, f64)> = match pp.null {
        // a rigid seat (null at +inf): the compliance 1/v is the magnitude
        Some(n) if n.is_infinite() => logspace(hi, lo).into_iter().map(|v| (v, 1.0 / v)).collect(),
        Some(n) => {
            let far = if (hi - n).abs() >= (lo - n).abs() {
                hi
            } else {
                lo
            };
            let span = (far - n).abs();
            let near = if pp.scale == EScale::Log && n == 0.0 {
                lo.max(span * 1e-4)
            } else {
                span * 1e-3
            };
            logspace(near, span)
                .into_iter()
                .map(|m| (n + m * (far - n).signum(), m))
                .collect()
        }
        // F_s = F_t: breakaway above the fitted Coulomb level
        None => {
            let span = (hi - f_t).max(1.0);
            logspace(0.5f64.min(span), span)
                .into_iter()
                .map(|m| (f_t + m, m))
                .collect()
        }
    };
    Some((pp.symbol, pp.null, out))
}

/// Interpolates the magnitude at which `lambda` reaches `need` (log-log between grid points).
fn crossing(grid: &[(f64, f64, f64)], need: f64) -> Option<(f64, bool)> {
    let i = grid.iter().position(|g| g.2 >= need)?;
    if i == 0 {
        // below the range's near end: extrapolated along the first segment's log-log slope
        // (lambda grows about as the square of a small magnitude), at most one decade; a
        // segment flatter than linear does not vanish at the null and is not extrapolated
        let (a, b) = (grid[0], grid.get(1).copied().unwrap_or(grid[0]));
        let slope = if a.2 > 0.0 && b.2 > a.2 && b.1 > a.1 {
            (b.2 / a.2).ln() / (b.1 / a.1).ln()
        } else {
            0.0
        };
        if slope < 1.0 {
            return Some((a.1, true));
        }
        return Some(((a.1 * (need / a.2).powf(1.0 / slope)).max(0.1 * a.1), true));
    }
    let (a, b) = (grid[i - 1], grid[i]);
    let m = if a.2 > 0.0 {
        let t = (need.ln() - a.2.ln()) / (b.2.ln() - a.2.ln());
        (a.1.ln() + t * (b.1.ln() - a.1.ln())).exp()
    } else {
        b.1
    };
    Some((m, false))
}

/// The limits of `effects` against the final model `set` (`effects_on` switched on) with
/// residuals `r`.
#[allow(clippy::too_many_arguments)]
pub fn limits(
    ctx: &Context,
    layout: &Layout,
    effects_on: EffectSet,
    set: &ParamSet,
    r: &[f64],
    footing: &Footing,
    candidates: &[Effect],
    fixed: &dyn Fn(&str) -> bool,
    rcond: f64,
) -> Vec<Detectability> {
    if candidates.is_empty() || r.is_empty() {
        return Vec::new();
    }
    let jac = ctx.jacobian(layout, effects_on, set, r);
    let lin = Linearization::new(&jac, rcond);
    let f_t = set
        .get("F_t")
        .filter(|s| s.free)
        .map(|s| s.value)
        .unwrap_or(ctx.base.params.F_t);
    let s = footing.cost.max(f64::MIN_POSITIVE);
    let ne = footing.n_eff;
    candidates
        .iter()
        .filter_map(|&e| {
            let (symbol, null, mags) = magnitudes(e, f_t)?;
            let syms = free_effect_params(e, fixed);
            if !syms.contains(&symbol) {
                return None;
            }
            let shape: BTreeMap<String, f64> = e
                .params()
                .iter()
                .filter(|p| !p.primary && syms.contains(&p.symbol))
                .map(|p| {
                    let v = ctx.base.params.get(p.symbol).unwrap_or(f64::NAN);
                    let mid = if p.scale == EScale::Log {
                        (p.lower * p.upper).sqrt()
                    } else {
                        0.5 * (p.lower + p.upper)
                    };
                    let ok = v.is_finite() && v >= p.lower && v <= p.upper && v != 0.0;
                    (p.symbol.to_string(), if ok { v } else { mid })
                })
                .collect();
            let grid: Vec<(f64, f64, f64)> = mags
                .par_iter()
                .map(|&(v, m)| {
                    let values: Vec<f64> = syms
                        .iter()
                        .map(|s| if *s == symbol { v } else { shape[*s] })
                        .collect();
                    let lam = extend_set(set, &syms, &values)
                        .and_then(|es| {
                            ctx.residuals(layout, effects_on.with(e), &es, &es.free_values())
                                .ok()
                        })
                        .map(|rv| {
                            let d: Vec<f64> = rv.iter().zip(r).map(|(a, b)| a - b).collect();
                            let dp = lin.project_out(&d);
                            ne * dp.iter().map(|x| x * x).sum::<f64>() / s
                        })
                        .unwrap_or(0.0);
                    (v, m, lam)
                })
                .collect();
            let need = lambda_required(footing, syms.len(), null_on_bound(e));
            let cross = crossing(&grid, need);
            let limit = cross.map(|(m, _)| {
                // back from the distance to the parameter's value
                let (v0, m0) = (mags[0].0, mags[0].1);
                match null {
                    Some(n) if n.is_infinite() => 1.0 / m,
                    Some(n) => n + m * (v0 - n).signum(),
                    None => v0 - m0 + m,
                }
            });
            Some(Detectability {
                effect: e.name().to_string(),
                symbol: symbol.to_string(),
                null,
                limit,
                below_grid: cross.is_some_and(|c| c.1),
                shape,
                lambda_required: need,
                lambda_max: grid.iter().map(|g| g.2).fold(0.0, f64::max),
                grid: grid.iter().map(|g| [g.0, g.2]).collect(),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn footing(n_eff: f64, runs: usize) -> Footing {
        Footing {
            cost: 1000.0,
            n_eff,
            level: 0.01 / 7.0,
            min_gain: 0.01,
            runs,
        }
    }

    #[test]
    fn the_required_noncentrality_follows_level_power_bic_and_gain() {
        // one parameter, one run: the one-sided normal test at level 1.4e-3 plus z_0.8
        let f = footing(20.0, 1);
        let need = lambda_required(&f, 1, true);
        let z = normal_quantile(1.0 - f.level) + normal_quantile(POWER);
        assert!((need - z * z).abs() < 1e-3 * z * z, "{need} vs {}", z * z);
        // many effective samples: BIC's k ln n_eff, then the 1 % gain dominate
        let big = footing(1e4, 1);
        let c = 9.21f64.max(1e4f64.ln());
        assert!(lambda_required(&big, 1, true) > c);
        let big2 = footing(1e4, 2);
        let gain = 1e4 * (0.99f64.powi(-2) - 1.0);
        assert!((lambda_required(&big2, 1, true) - gain).abs() < 1e-9 * gain);
        // more parameters need more
        assert!(lambda_required(&f, 3, true) > need);
    }

    #[test]
    fn the_crossing_interpolates_log_log_and_flags_the_ends() {
        // lambda = 100 m^2: reaches 25 at m = 0.5
        let grid: Vec<(f64, f64, f64)> = [0.1, 0.2, 0.4, 0.8, 1.6]
            .iter()
            .map(|&m| (m, m, 100.0 * m * m))
            .collect();
        let (m, below) = crossing(&grid, 25.0).unwrap();
        assert!((m - 0.5).abs() < 1e-9 && !below, "{m}");
        let (m, below) = crossing(&grid, 0.25).unwrap();
        assert!((m - 0.05).abs() < 1e-9 && below, "{m}");
        // at most a decade below the grid, and no extrapolation of a flat signature
        let (m, below) = crossing(&grid, 1e-6).unwrap();
        assert!((m - 0.01).abs() < 1e-12 && below, "{m}");
        let flat: Vec<(f64, f64, f64)> = grid.iter().map(|g| (g.0, g.1, 50.0 + g.1)).collect();
        assert_eq!(crossing(&flat, 25.0), Some((0.1, true)));
        assert_eq!(crossing(&grid, 1e4), None);
    }

    #[test]
    fn magnitudes_run_outwards_from_the_null() {
        let (sym, null, m) = magnitudes(Effect::ClearanceLeakage, 0.0).unwrap();
        assert_eq!((sym, null), ("c_r", Some(0.0)));
        assert!(m.windows(2).all(|w| w[1].1 > w[0].1 && w[1].0 > w[0].0));
        let (sym, _, m) = magnitudes(Effect::SeatCompliance, 0.0).unwrap();
        assert_eq!(sym, "k_st");
        assert!(m.windows(2).all(|w| w[1].0 < w[0].0 && w[1].1 > w[0].1));
        let (_, null, m) = magnitudes(Effect::StribeckFriction, 10.0).unwrap();
        assert!(null.is_none() && m.iter().all(|x| x.0 > 10.0));
    }
}
