//! Cheap screening of every applicable effect against the current model.
//!
//! An effect's null sits on a bound and many effects are flat there (`Q ~ c_r^3`, the
//! laminar edge is even in `p_cr`), so a score test at the exact null sees nothing. Instead
//! each effect is *probed*: switched on at a grid of values spanning its plausible range
//! (primary parameter about two points per decade, shape parameters at three values), with the
//! current model's parameters held at their estimates. For each probe `v`:
//!
//! * signature `d = r(v) - r_hat` (weighted residuals), projected off the column space of the
//!   current model's Jacobian `J`: `d_perp = (I - U U^T) d` (`U` from the SVD of the
//!   column-equilibrated `J`), so what the current parameters can absorb does not count;
//! * the best step along it, `alpha = clamp(-r_hat.d_perp / |d_perp|^2, 0, 2)` (an effect
//!   only acts one way from its null), and the cost it would remove,
//!   `dS = -(2 alpha r_hat.d_perp + alpha^2 |d_perp|^2)`;
//! * the approximate likelihood ratio `LR = n_eff ln(S / (S - dS))`, `n_eff` of the
//!   approximate new residuals `r_hat + alpha d_perp` (as in the refit decision).
//!
//! Linearisation fails when the effect needs the current parameters to move far (a baseline
//! that compensated a soft oil with an extreme `E` and `V0`, say), so each probe also gets
//! up to three *chord* iterations: Gauss-Newton steps of the current parameters from the
//! current Jacobian (not re-evaluated), with the effect held at the probe; the cost reached
//! gives a second estimate `LR = n_eff ln(S / S_chord)` from real simulations.
//!
//! The screening statistic is the largest estimate over the probes; the best probes, with
//! their corrected parameters, start the refits. This approximates the profile likelihood
//! over a grid at the price of one to seven simulations of the dataset per probe and one
//! Jacobian per step.

use std::collections::BTreeMap;

use ehva_estimate::datafit::default_bounds;
use ehva_estimate::{ParamSet, ParamSpec, Scale};
use ehva_sim::effects::Scale as EScale;
use ehva_sim::{Effect, EffectSet};
use nalgebra::DMatrix;
use rayon::prelude::*;
use serde::Serialize;

use crate::context::{n_eff, Context, Fitted, Layout};
use crate::stats::chibar_p;

/// One effect parameter's values to probe.
fn axis(symbol: &str, primary: bool, current_f_t: f64) -> Vec<f64> {
    let Some((lo, hi, scale)) = default_bounds(symbol) else {
        return Vec::new();
    };
    if symbol == "F_s" {
        // null F_s = F_t: probe breakaway levels above the fitted Coulomb friction
        return [5.0, 15.0, 40.0, 100.0]
            .iter()
            .map(|d| (current_f_t + d).clamp(lo, hi))
            .collect();
    }
    match (scale, primary) {
        (Scale::Log, true) => {
            let decades = (hi / lo).log10();
            let n = ((2.0 * decades).ceil() as usize).clamp(4, 10);
            (0..n)
                .map(|k| lo * (hi / lo).powf((k as f64 + 0.5) / n as f64))
                .collect()
        }
        (Scale::Log, false) => [0.2, 0.5, 0.8]
            .iter()
            .map(|f| lo * (hi / lo).powf(*f))
            .collect(),
        (Scale::Linear, true) => [0.1, 0.3, 0.6, 0.9]
            .iter()
            .map(|f| lo + f * (hi - lo))
            .collect(),
        (Scale::Linear, false) => [0.05, 0.2, 0.6]
            .iter()
            .map(|f| lo + f * (hi - lo))
            .collect(),
    }
}

/// The free parameters of effect `e` (not fixed), in catalogue order.
pub fn free_effect_params(e: Effect, fixed: &dyn Fn(&str) -> bool) -> Vec<&'static str> {
    e.params()
        .iter()
        .map(|p| p.symbol)
        .filter(|s| !fixed(s))
        .collect()
}

/// The probe grid of `e`: one vector of values per probe, over `symbols`.
pub fn probes(e: Effect, symbols: &[&'static str], current_f_t: f64) -> Vec<Vec<f64>> {
    let mut grid: Vec<Vec<f64>> = vec![Vec::new()];
    for s in symbols {
        let primary = e
            .params()
            .iter()
            .find(|p| p.symbol == *s)
            .is_some_and(|p| p.primary);
        let ax = axis(s, primary, current_f_t);
        let mut next = Vec::new();
        for g in &grid {
            for v in &ax {
                let mut h = g.clone();
                h.push(*v);
                next.push(h);
            }
        }
        grid = next;
    }
    grid
}

/// Whether the effect's null sits on a bound of its parameter space (chi-bar-square LRT).
pub fn null_on_bound(e: Effect) -> bool {
    e != Effect::StribeckFriction
}

/// The parameter set of `current` extended by `symbols` of an effect at `values`.
pub fn extend_set(
    current: &ParamSet,
    symbols: &[&'static str],
    values: &[f64],
) -> Option<ParamSet> {
    let mut specs = current.specs().to_vec();
    for (s, v) in symbols.iter().zip(values) {
        let (lo, hi, scale) = default_bounds(s)?;
        let mut spec = ParamSpec::bounded(s, v.clamp(lo, hi), lo, hi);
        if scale == Scale::Log {
            spec = spec.log();
        }
        specs.push(spec);
    }
    ParamSet::new(specs).ok()
}

/// The screening of one effect.
#[derive(Debug, Clone, Serialize)]
pub struct Screening {
    /// Approximate likelihood ratio (the screening statistic): the larger of the linearised
    /// and the chord-corrected estimate over the probes.
    pub statistic: f64,
    /// The best linearised and the best chord-corrected estimates (their maximum is the
    /// statistic).
    pub linear: f64,
    pub chord: f64,
    /// Its chi-bar-square p-value (not corrected for multiplicity).
    pub p_approx: f64,
    /// Cost the best probe removes (weighted SSR units).
    pub delta_cost: f64,
    /// The best probe's values.
    pub probe: BTreeMap<String, f64>,
    /// Step along the best probe's linear signature (1 = the probe itself).
    pub alpha: f64,
    pub n_probes: usize,
    /// Probes that could be simulated and moved the prediction.
    pub n_sensitive: usize,
    /// `|d_perp| / |d|` of the best probe: the share of the signature the current
    /// parameters cannot absorb linearly.
    pub novelty: f64,
    /// Refit starts, best first: effect values and the current model's free values after the
    /// chord correction.
    #[serde(skip)]
    pub ranked: Vec<(Vec<f64>, Vec<f64>)>,
}

/// The linearisation of the current model: thin SVD of the column-equilibrated Jacobian in
/// internal coordinates.
pub struct Linearization {
    /// Orthonormal basis of the column space (rank-truncated).
    pub u: DMatrix<f64>,
    /// `V S^-1` per kept singular value, mapped back to unscaled internal coordinates.
    pinv_cols: DMatrix<f64>,
}

impl Linearization {
    pub fn new(j: &DMatrix<f64>, rcond: f64) -> Self {
        let p = j.ncols();
        let mut jj = j.clone();
        let mut scale = vec![0.0; p];
        let keep: Vec<usize> = (0..p)
            .filter(|&c| {
                let n = jj.column(c).norm();
                if n > 0.0 && n.is_finite() {
                    jj.column_mut(c).scale_mut(1.0 / n);
                    scale[c] = n;
                    true
                } else {
                    false
                }
            })
            .collect();
        if keep.is_empty() {
            return Linearization {
                u: DMatrix::zeros(j.nrows(), 0),
                pinv_cols: DMatrix::zeros(p, 0),
            };
        }
        let jk = jj.select_columns(&keep);
        let svd = jk.svd(true, true);
        let u = svd.u.expect("requested U");
        let vt = svd.v_t.expect("requested V");
        let smax = svd.singular_values.iter().cloned().fold(0.0, f64::max);
        let cols: Vec<usize> = (0..svd.singular_values.len())
            .filter(|&i| svd.singular_values[i] > rcond * smax)
            .collect();
        // dz = -sum_i v_i (u_i . r) / s_i, unscaled by the column norms
        let mut pinv = DMatrix::zeros(p, cols.len());
        for (k, &i) in cols.iter().enumerate() {
            for (a, &c) in keep.iter().enumerate() {
                pinv[(c, k)] = vt[(i, a)] / svd.singular_values[i] / scale[c];
            }
        }
        Linearization {
            u: u.select_columns(&cols),
            pinv_cols: pinv,
        }
    }

    /// The Gauss-Newton step `dz = -J^+ r` (internal coordinates).
    pub fn step(&self, r: &[f64]) -> Vec<f64> {
        if self.u.ncols() == 0 {
            return vec![0.0; self.pinv_cols.nrows()];
        }
        let rv = nalgebra::DVector::from_column_slice(r);
        let c = self.u.transpose() * rv;
        (-(&self.pinv_cols * c)).as_slice().to_vec()
    }

    /// `(I - U U^T) d`.
    pub fn project_out(&self, d: &[f64]) -> Vec<f64> {
        project_out(&self.u, d)
    }
}

/// Orthonormal basis of the column space of `j` (column-equilibrated, rank by `rcond`).
pub fn column_basis(j: &DMatrix<f64>, rcond: f64) -> DMatrix<f64> {
    Linearization::new(j, rcond).u
}

fn project_out(u: &DMatrix<f64>, d: &[f64]) -> Vec<f64> {
    if u.ncols() == 0 {
        return d.to_vec();
    }
    let dv = nalgebra::DVector::from_column_slice(d);
    let c = u.transpose() * &dv;
    let p = dv - u * c;
    p.as_slice().to_vec()
}

/// Chord iterations of the current model's parameters with the effect held at a probe: the
/// Gauss-Newton step from the current Jacobian (not re-evaluated), clamped to the box and to a
/// quarter of the box width per coordinate, halved once when it does not lower the cost.
const CHORD_ITERATIONS: usize = 3;

struct ProbeEval {
    lr: f64,
    lr_lin: f64,
    lr_chord: f64,
    delta_cost: f64,
    alpha: f64,
    novelty: f64,
    sensitive: bool,
    theta: Vec<f64>,
}

/// Screens `e` against the fitted `current` model (`effects`) on `layout`, given the
/// linearisation `lin` of its Jacobian.
#[allow(clippy::too_many_arguments)]
pub fn screen(
    ctx: &Context,
    layout: &Layout,
    effects: EffectSet,
    current: &Fitted,
    lin: &Linearization,
    e: Effect,
    symbols: &[&'static str],
    current_f_t: f64,
) -> Screening {
    let grid = probes(e, symbols, current_f_t);
    let k = symbols.len();
    let s0 = current.cost;
    let with = effects.with(e);
    let theta0 = current.theta();
    let z0 = current.set.to_internal(&theta0);
    let (lo, hi) = current.set.internal_bounds();
    let p = z0.len();
    let evals: Vec<Option<ProbeEval>> = grid
        .par_iter()
        .map(|values| {
            let set = extend_set(&current.set, symbols, values)?;
            let th = set.free_values();
            let r = ctx.residuals(layout, with, &set, &th).ok()?;
            let d: Vec<f64> = r.iter().zip(&current.r).map(|(a, b)| a - b).collect();
            let dd: f64 = d.iter().map(|x| x * x).sum();
            if !(dd > 1e-12 * s0.max(f64::MIN_POSITIVE)) {
                return Some(ProbeEval {
                    lr: 0.0,
                    lr_lin: 0.0,
                    lr_chord: 0.0,
                    delta_cost: 0.0,
                    alpha: 0.0,
                    novelty: 0.0,
                    sensitive: false,
                    theta: theta0.clone(),
                });
            }
            // linearised: the best multiple of the signature, current parameters re-adjusted
            let dp = lin.project_out(&d);
            let b: f64 = dp.iter().map(|x| x * x).sum();
            let a: f64 = current.r.iter().zip(&dp).map(|(x, y)| x * y).sum();
            let (mut lr, mut ds, mut alpha) = (0.0, 0.0, 0.0);
            if b > 0.0 {
                let al = (-a / b).clamp(0.0, 2.0);
                let dsl = -(2.0 * al * a + al * al * b);
                if dsl > 0.0 {
                    let r1: Vec<f64> =
                        current.r.iter().zip(&dp).map(|(x, y)| x + al * y).collect();
                    lr = n_eff(layout, &r1) * (s0 / (s0 - dsl).max(1e-300)).ln();
                    ds = dsl;
                    alpha = al;
                }
            }
            // chord-corrected: the probe itself with the current parameters moved
            let mut z = z0.clone();
            let mut rr = r;
            let mut sc: f64 = rr.iter().map(|x| x * x).sum();
            for _ in 0..CHORD_ITERATIONS {
                let dz = lin.step(&rr);
                let mut improved = false;
                for shrink in [1.0, 0.5] {
                    let zt: Vec<f64> = (0..p)
                        .map(|j| {
                            let w = hi[j] - lo[j];
                            let cap = if w.is_finite() { 0.25 * w } else { f64::INFINITY };
                            (z[j] + (shrink * dz[j]).clamp(-cap, cap)).clamp(lo[j], hi[j])
                        })
                        .collect();
                    let mut tv = set.free_values();
                    let te = current.set.to_external(&zt);
                    tv[..p].copy_from_slice(&te);
                    if let Ok(rt) = ctx.residuals(layout, with, &set, &tv) {
                        let st: f64 = rt.iter().map(|x| x * x).sum();
                        if st < sc {
                            z = zt;
                            rr = rt;
                            sc = st;
                            improved = true;
                            break;
                        }
                    }
                }
                if !improved {
                    break;
                }
            }
            let lr_lin = lr;
            let mut lr_chord = 0.0;
            if sc < s0 {
                let lrc = n_eff(layout, &rr) * (s0 / sc).ln();
                lr_chord = lrc;
                if lrc > lr {
                    lr = lrc;
                    ds = s0 - sc;
                    alpha = 1.0;
                }
            }
            Some(ProbeEval {
                lr,
                lr_lin,
                lr_chord,
                delta_cost: ds,
                alpha,
                novelty: (b / dd).sqrt(),
                sensitive: true,
                theta: current.set.to_external(&z),
            })
        })
        .collect();
    let mut order: Vec<usize> = (0..grid.len()).filter(|&i| evals[i].is_some()).collect();
    let lr_of = |i: usize| evals[i].as_ref().map_or(0.0, |e| e.lr);
    order.sort_by(|&a, &b| lr_of(b).total_cmp(&lr_of(a)));
    let n_sensitive = evals.iter().flatten().filter(|e| e.sensitive).count();
    let best = order.first().and_then(|&i| evals[i].as_ref().map(|e| (i, e)));
    let (statistic, delta_cost, alpha, novelty, probe) = match best {
        Some((i, ev)) => (
            ev.lr,
            ev.delta_cost,
            ev.alpha,
            ev.novelty,
            symbols
                .iter()
                .zip(&grid[i])
                .map(|(s, v)| (s.to_string(), *v))
                .collect(),
        ),
        None => (0.0, 0.0, 0.0, 0.0, BTreeMap::new()),
    };
    let linear = evals.iter().flatten().map(|e| e.lr_lin).fold(0.0, f64::max);
    let chord = evals.iter().flatten().map(|e| e.lr_chord).fold(0.0, f64::max);
    Screening {
        statistic,
        linear,
        chord,
        p_approx: chibar_p(statistic, k, null_on_bound(e)),
        delta_cost,
        probe,
        alpha,
        n_probes: grid.len(),
        n_sensitive,
        novelty,
        ranked: order
            .iter()
            .map(|&i| (grid[i].clone(), evals[i].as_ref().expect("ordered").theta.clone()))
            .collect(),
    }
}

/// The catalogue scale of an effect parameter (for docs and reports).
pub fn is_log(symbol: &str) -> bool {
    Effect::ALL
        .iter()
        .flat_map(|e| e.params())
        .find(|p| p.symbol == symbol)
        .is_some_and(|p| p.scale == EScale::Log)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probe_grids_span_the_ranges() {
        let g = probes(Effect::ClearanceLeakage, &["c_r"], 0.0);
        assert!(g.len() >= 4);
        assert!(g.iter().all(|v| v[0] > 1e-7 && v[0] < 2e-5));
        assert!(g.windows(2).all(|w| w[1][0] > w[0][0]));
        let g = probes(Effect::SupplyDynamics, &["R_s", "C_s"], 0.0);
        assert_eq!(g.len(), 8 * 3);
        let g = probes(Effect::StribeckFriction, &["F_s", "v_s"], 5.0);
        assert_eq!(g[0][0], 10.0);
        // a fixed shape parameter drops out of the grid
        let g = probes(Effect::SpringSurge, &["m_sp"], 0.0);
        assert!(g.iter().all(|v| v.len() == 1));
        assert!(null_on_bound(Effect::SeatCompliance));
        assert!(!null_on_bound(Effect::StribeckFriction));
    }

    #[test]
    fn basis_projects_out_the_columns() {
        let j = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0]);
        let u = column_basis(&j, 1e-10);
        assert_eq!(u.ncols(), 2);
        let d = [1.0, 1.0, 0.0, 0.0]; // first column: fully absorbed
        let p = project_out(&u, &d);
        assert!(p.iter().all(|x| x.abs() < 1e-12), "{p:?}");
        let p = project_out(&u, &[0.0, 0.0, 0.0, 2.0]);
        assert!((p[3] - 2.0).abs() < 1e-12);
    }
}
