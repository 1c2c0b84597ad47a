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
//! up to two *chord* iterations: Gauss-Newton steps of the current parameters from the
//! current Jacobian (not re-evaluated), with the effect held at the probe; the cost reached
//! gives a second estimate `LR = n_eff ln(S / S_chord)` from real simulations.
//!
//! The screening statistic is the largest estimate over the probes; the best probes, with
//! their corrected parameters, start the refits. This approximates the profile likelihood
//! over a grid at the price of one simulation of the dataset per probe, up to five more for
//! the few probes that get chord iterations, and one
//! Jacobian per step.

use std::collections::BTreeMap;

use ehva_estimate::{ParamSet, ParamSpec, Scale};
use ehva_model::datafit::default_bounds;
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
const CHORD_ITERATIONS: usize = 2;
/// Probes that get chord iterations: the best by the linearised estimate and the best by the
/// raw cost at the probe, then two refinements halfway to the best probe's neighbours on the
/// primary axis.
const CHORD_BY_LINEAR: usize = 3;
const CHORD_BY_COST: usize = 3;

/// First pass over one probe.
struct Linear {
    values: Vec<f64>,
    r: Vec<f64>,
    cost: f64,
    lr: f64,
    delta_cost: f64,
    alpha: f64,
    novelty: f64,
    sensitive: bool,
}

/// One probe after the chord iterations.
struct Chord {
    lr: f64,
    delta_cost: f64,
    theta: Vec<f64>,
}

struct Probing<'c, 'a> {
    ctx: &'c Context<'a>,
    layout: &'c Layout,
    with: EffectSet,
    current: &'c Fitted,
    lin: &'c Linearization,
    symbols: &'c [&'static str],
}

impl Probing<'_, '_> {
    /// Probes halfway (geometric mean on a log axis) between the best probe and its
    /// neighbours on the primary axis, each with its chord iterations.
    fn refine(&self, probed: &mut Probed, current_f_t: f64) {
        let Some(best) =
            (0..probed.lins.len()).max_by(|&a, &b| probed.score(a).total_cmp(&probed.score(b)))
        else {
            return;
        };
        let symbols = self.symbols;
        let axis = axis(symbols[0], true, current_f_t);
        let v = probed.lins[best].values[0];
        let Some(pos) = axis
            .iter()
            .position(|x| *x == v)
            .filter(|_| probed.lins[best].sensitive)
        else {
            return;
        };
        let log = default_bounds(symbols[0]).is_some_and(|b| b.2 == Scale::Log);
        let mid = |a: f64, b: f64| if log { (a * b).sqrt() } else { 0.5 * (a + b) };
        let mut extra = Vec::new();
        if pos > 0 {
            extra.push(mid(axis[pos - 1], v));
        }
        if pos + 1 < axis.len() {
            extra.push(mid(v, axis[pos + 1]));
        }
        let refined: Vec<(Linear, Chord)> = extra
            .par_iter()
            .filter_map(|m| {
                let mut vals = probed.lins[best].values.clone();
                vals[0] = *m;
                let l = self.linear(&vals)?;
                let c = self.chord(&l);
                Some((l, c))
            })
            .collect();
        for (l, c) in refined {
            probed.lins.push(l);
            probed.chords.push((probed.lins.len() - 1, c));
        }
    }

    fn linear(&self, values: &[f64]) -> Option<Linear> {
        let cur = self.current;
        let s0 = cur.cost;
        let set = extend_set(&cur.set, self.symbols, values)?;
        let th = set.free_values();
        let r = self.ctx.residuals(self.layout, self.with, &set, &th).ok()?;
        let d: Vec<f64> = r.iter().zip(&cur.r).map(|(a, b)| a - b).collect();
        let dd: f64 = d.iter().map(|x| x * x).sum();
        let cost: f64 = r.iter().map(|x| x * x).sum();
        let mut out = Linear {
            values: values.to_vec(),
            r,
            cost,
            lr: 0.0,
            delta_cost: 0.0,
            alpha: 0.0,
            novelty: 0.0,
            sensitive: dd > 1e-12 * s0.max(f64::MIN_POSITIVE),
        };
        if !out.sensitive {
            return Some(out);
        }
        // the best multiple of the signature, the current parameters re-adjusted
        let dp = self.lin.project_out(&d);
        let b: f64 = dp.iter().map(|x| x * x).sum();
        let a: f64 = cur.r.iter().zip(&dp).map(|(x, y)| x * y).sum();
        out.novelty = (b / dd).sqrt();
        if b > 0.0 {
            let al = (-a / b).clamp(0.0, 2.0);
            let ds = -(2.0 * al * a + al * al * b);
            if ds > 0.0 {
                let r1: Vec<f64> = cur.r.iter().zip(&dp).map(|(x, y)| x + al * y).collect();
                out.lr = n_eff(self.layout, &r1) * (s0 / (s0 - ds).max(1e-300)).ln();
                out.delta_cost = ds;
                out.alpha = al;
            }
        }
        Some(out)
    }

    fn chord(&self, l: &Linear) -> Chord {
        let cur = self.current;
        let s0 = cur.cost;
        let theta0 = cur.theta();
        let z0 = cur.set.to_internal(&theta0);
        let (lo, hi) = cur.set.internal_bounds();
        let p = z0.len();
        let fallback = Chord {
            lr: 0.0,
            delta_cost: 0.0,
            theta: theta0.clone(),
        };
        let Some(set) = extend_set(&cur.set, self.symbols, &l.values) else {
            return fallback;
        };
        let mut z = z0;
        let mut rr = l.r.clone();
        let mut sc = l.cost;
        for _ in 0..CHORD_ITERATIONS {
            let dz = self.lin.step(&rr);
            let mut improved = false;
            for shrink in [1.0, 0.5] {
                let zt: Vec<f64> = (0..p)
                    .map(|j| {
                        let w = hi[j] - lo[j];
                        let cap = if w.is_finite() {
                            0.25 * w
                        } else {
                            f64::INFINITY
                        };
                        (z[j] + (shrink * dz[j]).clamp(-cap, cap)).clamp(lo[j], hi[j])
                    })
                    .collect();
                let mut tv = set.free_values();
                tv[..p].copy_from_slice(&cur.set.to_external(&zt));
                if let Ok(rt) = self.ctx.residuals(self.layout, self.with, &set, &tv) {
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
        if sc < s0 {
            Chord {
                lr: n_eff(self.layout, &rr) * (s0 / sc).ln(),
                delta_cost: s0 - sc,
                theta: cur.set.to_external(&z),
            }
        } else {
            Chord {
                theta: cur.set.to_external(&z),
                ..fallback
            }
        }
    }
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
    let pr = Probing {
        ctx,
        layout,
        with: effects.with(e),
        current,
        lin,
        symbols,
    };
    // 1. every probe: simulation, linearised estimate
    let lins: Vec<Linear> = grid.par_iter().filter_map(|v| pr.linear(v)).collect();
    let n_sensitive = lins.iter().filter(|l| l.sensitive).count();
    // 2. chord iterations on the promising probes
    let first = chord_candidates(&lins);
    let chords: Vec<(usize, Chord)> = first.par_iter().map(|&i| (i, pr.chord(&lins[i]))).collect();
    let mut probed = Probed { lins, chords };
    // 3. refine halfway to the best probe's neighbours on the primary axis
    pr.refine(&mut probed, current_f_t);
    // 4. the statistic, the best probe and the refit starts
    probed.screening(e, symbols, current, n_sensitive)
}

/// The probes that get chord iterations: the best `CHORD_BY_LINEAR` by the linearised
/// estimate, then the best `CHORD_BY_COST` by the raw cost at the probe.
fn chord_candidates(lins: &[Linear]) -> Vec<usize> {
    let mut by_lin: Vec<usize> = (0..lins.len()).filter(|&i| lins[i].sensitive).collect();
    by_lin.sort_by(|&a, &b| lins[b].lr.total_cmp(&lins[a].lr));
    let mut by_cost = by_lin.clone();
    by_cost.sort_by(|&a, &b| lins[a].cost.total_cmp(&lins[b].cost));
    let mut out: Vec<usize> = Vec::new();
    for i in by_lin
        .into_iter()
        .take(CHORD_BY_LINEAR)
        .chain(by_cost.into_iter().take(CHORD_BY_COST))
    {
        if !out.contains(&i) {
            out.push(i);
        }
    }
    out
}

/// Every probe's first pass, and the chord iterations of some (index into `lins`).
struct Probed {
    lins: Vec<Linear>,
    chords: Vec<(usize, Chord)>,
}

impl Probed {
    fn chord(&self, i: usize) -> Option<&Chord> {
        self.chords.iter().find(|(j, _)| *j == i).map(|(_, c)| c)
    }

    /// A probe's rank: its chord estimate, or its linearised one `LINEAR_WEIGHT` times
    /// discounted, whichever is larger.
    fn score(&self, i: usize) -> f64 {
        let c = self.chord(i).map_or(0.0, |c| c.lr);
        c.max(self.lins[i].lr / LINEAR_WEIGHT)
    }

    /// The screening of `e` from its probes: the statistic (the largest estimate), the best
    /// probe's values and cost reduction, and the sensitive probes ranked as refit starts.
    fn screening(
        &self,
        e: Effect,
        symbols: &[&'static str],
        current: &Fitted,
        n_sensitive: usize,
    ) -> Screening {
        let lins = &self.lins;
        let mut order: Vec<usize> = (0..lins.len()).collect();
        order.sort_by(|&a, &b| self.score(b).total_cmp(&self.score(a)));
        let best = order.first().copied();
        let linear = lins.iter().map(|l| l.lr).fold(0.0, f64::max);
        let chord = self.chords.iter().map(|(_, c)| c.lr).fold(0.0, f64::max);
        let statistic = chord.max(linear);
        let (delta_cost, alpha, novelty, probe) = match best {
            Some(i) => {
                let (ds, al) = match self.chord(i) {
                    Some(c) if c.lr >= lins[i].lr / LINEAR_WEIGHT => (c.delta_cost, 1.0),
                    _ => (lins[i].delta_cost, lins[i].alpha),
                };
                (
                    ds,
                    al,
                    lins[i].novelty,
                    symbols
                        .iter()
                        .zip(&lins[i].values)
                        .map(|(s, v)| (s.to_string(), *v))
                        .collect(),
                )
            }
            None => (0.0, 0.0, 0.0, BTreeMap::new()),
        };
        let theta0 = current.theta();
        Screening {
            statistic,
            linear,
            chord,
            p_approx: chibar_p(statistic, symbols.len(), null_on_bound(e)),
            delta_cost,
            probe,
            alpha,
            n_probes: lins.len(),
            n_sensitive,
            novelty,
            ranked: order
                .iter()
                .filter(|&&i| lins[i].sensitive)
                .map(|&i| {
                    let th = self
                        .chord(i)
                        .map_or_else(|| theta0.clone(), |c| c.theta.clone());
                    (lins[i].values.clone(), th)
                })
                .collect(),
        }
    }
}

/// The linearised estimate can scale any signature onto the noise; when ranking probes it
/// counts this many times less than the chord estimate (real simulations at the probe).
pub const LINEAR_WEIGHT: f64 = 4.0;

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
