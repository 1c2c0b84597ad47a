//! Decimation of long static runs by the Fisher information of their rows (issue 13).
//!
//! A static sweep of tens of thousands of rows is highly redundant: most rows lie on flat
//! parts of the characteristic and say nearly the same thing, while the null and the
//! saturation corners carry most of what the parameters are identified from. Decimation keeps
//! the rows that carry the information, in sample order, and states what it dropped.
//!
//! **Row information.** `J` holds the weighted residual sensitivities (one row per residual,
//! one column per parameter, internal coordinates: `ln v` for log parameters, which changes
//! none of the ratios below). The reference information is `F = J^T J` over every row of the
//! runs fitted together (the diagnosis: every static run, the sensitivities measured on a
//! pool of every `m`-th row of a long run, each pool row standing for `m` rows); a run's rows
//! contribute `F_i` (the row's channels summed). In the reference's whitened coordinates
//! ([`Whitening`]: unit-diagonal scaling, then `F = V L V^T` over the directions with
//! `l_k > RANK_RCOND l_max`, `u = L^{-1/2} V^T j`) a row's leverage is `h_i = |u_i|^2`; the
//! leverages of all rows sum to the rank `r`, those of one run to its share of it.
//!
//! **Selection** ([`select_rows`]): the first and last rows are kept; walking in sample order,
//! a row is kept when the leverage accumulated since the last kept row (its own included)
//! reaches a quantum `q` and at least `min_gap` rows have passed, or when `max_gap` rows have
//! passed without one (the floor: no stretch of the sweep goes unseen, so hysteresis and
//! sensor lag, which act along the sample order, still see the whole sweep, and effects whose
//! parameters are not in `J` still find rows everywhere). `min_gap`
//! ([`InformationTarget::min_gap`]) keeps kept rows no denser than decimation by row count
//! would: clusters of adjacent rows would carry the same information twice over (their
//! residuals are near-perfectly correlated) and pull the lag-1 correlation, hence the AR(1)
//! effective sample size of the diagnosis statistics, towards that of the dense cluster.
//!
//! **Stated loss** ([`Selection::info_min`], [`Selection::info_max`]): each kept row stands
//! for the rows up to half way to its kept neighbours (`m_j` rows, summing to the run's rows).
//! The reference with the run's rows replaced by the kept ones, `F_rep = F - F_run + sum_j m_j
//! F_{k_j}`, against the reference: the eigenvalues of `F^{-1/2} F_rep F^{-1/2}` (1 in every
//! direction when nothing is lost). `info_min` is the share of the information kept in the
//! worst-kept direction, `info_max` the most any direction is over-represented; the loss is
//! the larger of `1 - info_min` and `info_max - 1`. A direction whose information sits in a
//! few rows closer together than `min_gap` (a steep null crossing) cannot be represented by
//! kept rows that far apart: the loss states it. (Keeping such rows however close, `h_i >=
//! q`, brings the real valve's losses within 1 % but, measured, loses the fourth effect of its
//! verdict, so the spacing holds.) The first quantum is the run's leverage over
//! `info_rows`; smaller quanta (a geometric grid) follow while the loss misses the target
//! and the rows stay within `max_rows` ([`select_by_information`]); [`Selection::met`] says
//! whether the target was met.
//!
//! **Weights of the kept rows.** The fit sees the kept rows unweighted: each residual stays
//! one measurement over its noise sigma, so the costs remain chi-square-like sums the
//! likelihood-ratio tests, AIC/BIC and the AR(1) effective sample size per block (which the
//! diagnosis statistics use) read as they are. Weighting a kept row by `m_j` would make the
//! cost mimic the full run's, but the full run's rows are not independent measurements (its
//! residuals are near-perfectly autocorrelated along the sweep), and a weighted residual
//! sequence would feed the effective sample size jumps in scale that are not in the data.
//! [`Selection::fitted_share`] states how much of the run's leverage the kept rows carry as
//! fitted (`sum_kept h_i / sum_i h_i`).

/// Directions of a run's information below this fraction of its largest eigenvalue are not
/// counted (not informed by the run: another run, or nothing, identifies them).
pub const RANK_RCOND: f64 = 1e-9;

/// Ratio of successive quanta of the search ([`select_by_information`]).
const QUANTUM_STEP: f64 = 0.9;

/// What information decimation aims at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InformationTarget {
    /// Largest stated loss accepted (see the module docs): `0.01` keeps every direction's
    /// represented information within 1 % of the full run's.
    pub loss: f64,
    /// Runs no longer than this are not decimated; a decimated run keeps at most this many
    /// rows.
    pub max_rows: usize,
    /// The floor: a decimated run keeps at least one row in every `ceil(rows / floor_rows)`.
    pub floor_rows: usize,
    /// About this many rows more by information: the first quantum is the run's leverage over
    /// `info_rows` (smaller quanta follow while the loss misses the target).
    pub info_rows: usize,
}

impl InformationTarget {
    /// Default loss: 1 % of the information in the worst direction.
    pub const DEFAULT_LOSS: f64 = 0.01;

    /// The default target for runs longer than `max_rows`: a loss of at most
    /// [`Self::DEFAULT_LOSS`], a floor of one row in every `ceil(rows / max_rows)` (the
    /// density of decimation by row count) and `max_rows / 4` rows by information.
    ///
    /// Why the floor is that dense: on `real-servovalve-5329` (issue 13, measured) sparser
    /// selections (floors of `max_rows / 8` to `max_rows / 2` with up to `max_rows / 2` rows
    /// by information, 4,000 to 16,000 rows instead of 19,000) keep the first three effects
    /// of its verdict in order but lose the fourth, `laminar_transition` (step 4: LRT p
    /// 2.8e-4, dAIC -9.9 with every 21st row), whose screening signal falls from LR 13 to 2-8.
    /// With this floor the rows by information only fill where `min_gap` allows, and the
    /// selection's value is the stated loss; a caller that accepts a weaker verdict passes a
    /// sparser target.
    pub fn new(max_rows: usize) -> Self {
        InformationTarget {
            loss: Self::DEFAULT_LOSS,
            max_rows,
            floor_rows: max_rows.max(2),
            info_rows: (max_rows / 4).max(1),
        }
    }

    /// The smallest gap between rows kept for their information in a run of `rows` rows:
    /// never denser than every `ceil(rows / max_rows)`-th row, so that neighbouring kept rows
    /// are as far apart as with decimation by row count (the AR(1) effective sample size of
    /// the diagnosis reads the lag-1 correlation of the residuals along the kept rows).
    pub fn min_gap(&self, rows: usize) -> usize {
        rows.div_ceil(self.max_rows.max(1)).max(1)
    }

    /// The largest gap between kept rows of a run of `rows` rows.
    pub fn max_gap(&self, rows: usize) -> usize {
        rows.div_ceil(self.floor_rows.clamp(2, self.max_rows.max(2)))
            .max(1)
    }
}

/// The rows kept of one run and the information they represent (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    /// Rows of the full run.
    pub rows: usize,
    /// Rows kept, in sample order.
    pub kept: Vec<usize>,
    /// Rank of the reference information (parameter directions it informs).
    pub rank: usize,
    /// The run's share of the reference information (its leverage over the rank; 1 when the
    /// reference is the run's own).
    pub share: Option<f64>,
    /// Smallest eigenvalue of the represented information relative to the full run's
    /// (`None` without information).
    pub info_min: Option<f64>,
    /// Largest such eigenvalue.
    pub info_max: Option<f64>,
    /// Leverage of the kept rows as fitted (unweighted), over the rank.
    pub fitted_share: Option<f64>,
    /// The floor's largest gap between kept rows.
    pub max_gap: usize,
    /// The leverage quantum of the selection (0: the floor alone, no information).
    pub quantum: f64,
    /// Whether the stated loss meets the target.
    pub met: bool,
    /// The information was measured on every `pool_stride`-th row (1: every row).
    pub pool_stride: usize,
}

impl Selection {
    /// Every `k`-th row (`k = ceil(rows / max_rows)`) without a statement of information: the
    /// fallback where the sensitivities cannot be evaluated.
    pub fn every_kth(rows: usize, max_rows: usize) -> Selection {
        let k = rows.div_ceil(max_rows.max(1)).max(1);
        Selection {
            rows,
            kept: (0..rows).step_by(k).collect(),
            rank: 0,
            share: None,
            info_min: None,
            info_max: None,
            fitted_share: None,
            max_gap: k,
            quantum: 0.0,
            met: false,
            pool_stride: 1,
        }
    }

    /// This selection of the rows of a pool (every `stride`-th row of a run of `rows` rows)
    /// as rows of the run.
    pub fn of_pool(mut self, stride: usize, rows: usize) -> Selection {
        for k in &mut self.kept {
            *k *= stride;
        }
        self.rows = rows;
        self.max_gap *= stride;
        self.pool_stride = stride;
        self
    }

    /// The stated loss: `max(1 - info_min, info_max - 1)` (`None` without information).
    pub fn loss(&self) -> Option<f64> {
        Some((1.0 - self.info_min?).max(self.info_max? - 1.0))
    }
}

/// The run's rows in its own whitened coordinates (module docs).
struct Whitened {
    /// Rank (columns of `u`).
    r: usize,
    /// `u` of every residual, row-major (residuals x r).
    u: Vec<f64>,
    /// Residuals of each run row (CSR: `start[i]..start[i + 1]` into `res`).
    start: Vec<usize>,
    res: Vec<usize>,
    /// Leverage per run row.
    h: Vec<f64>,
    /// The run's information in these coordinates (r x r).
    full: Vec<f64>,
}

/// `m += w x x^T` (row-major, `x.len()` square).
fn add_outer(m: &mut [f64], x: &[f64], w: f64) {
    let r = x.len();
    for a in 0..r {
        for b in 0..r {
            m[a * r + b] += w * x[a] * x[b];
        }
    }
}

/// The information of residual sensitivities `jac` (row-major, `p` columns): `J^T J`,
/// row-major `p x p`.
pub fn information(jac: &[f64], p: usize) -> Vec<f64> {
    let mut f = vec![0.0; p * p];
    for j in jac.chunks_exact(p.max(1)) {
        add_outer(&mut f, j, 1.0);
    }
    f
}

/// The coordinates the information is measured in (module docs): `W = V_r L_r^{-1/2}` of
/// the reference information `F = V L V^T`, directions with `l_k > RANK_RCOND l_max`.
#[derive(Debug, Clone, PartialEq)]
pub struct Whitening {
    /// Parameters.
    pub p: usize,
    /// Rank of the reference information.
    pub r: usize,
    /// `p x r`, row-major.
    w: Vec<f64>,
}

impl Whitening {
    /// From the reference information `f` (row-major `p x p`, symmetric).
    pub fn new(f: &[f64], p: usize) -> Whitening {
        // scaled to unit diagonal first, so that the rank cut does not depend on the units
        // (or log coordinates) of the parameters; parameters without information drop out
        let d: Vec<f64> = (0..p)
            .map(|a| {
                let faa = f[a * p + a];
                if faa > 0.0 && faa.is_finite() {
                    1.0 / faa.sqrt()
                } else {
                    0.0
                }
            })
            .collect();
        let scaled: Vec<f64> = (0..p * p).map(|k| f[k] * d[k / p] * d[k % p]).collect();
        let (l, v) = symmetric_eigen(&scaled, p);
        let l_max = l.iter().copied().fold(0.0, f64::max);
        let dirs: Vec<usize> = (0..p)
            .filter(|&k| l_max > 0.0 && l[k] > RANK_RCOND * l_max)
            .collect();
        let r = dirs.len();
        let mut w = vec![0.0; p * r];
        for a in 0..p {
            for (c, &k) in dirs.iter().enumerate() {
                w[a * r + c] = d[a] * v[a * p + k] / l[k].sqrt();
            }
        }
        Whitening { p, r, w }
    }
}

impl Whitened {
    fn new(rows: usize, row_of: &[usize], jac: &[f64], white: &Whitening) -> Whitened {
        let (n, p, r) = (row_of.len(), white.p, white.r);
        let mut u = vec![0.0; n * r];
        for i in 0..n {
            let j = &jac[i * p..(i + 1) * p];
            for c in 0..r {
                u[i * r + c] = (0..p).map(|a| white.w[a * r + c] * j[a]).sum();
            }
        }
        let mut full = vec![0.0; r * r];
        for i in 0..n {
            add_outer(&mut full, &u[i * r..(i + 1) * r], 1.0);
        }
        let mut start = vec![0usize; rows + 1];
        for &ri in row_of {
            start[ri + 1] += 1;
        }
        for i in 0..rows {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut res = vec![0usize; n];
        for (k, &ri) in row_of.iter().enumerate() {
            res[fill[ri]] = k;
            fill[ri] += 1;
        }
        let h = (0..rows)
            .map(|i| {
                res[start[i]..start[i + 1]]
                    .iter()
                    .map(|&k| u[k * r..(k + 1) * r].iter().map(|x| x * x).sum::<f64>())
                    .sum()
            })
            .collect();
        Whitened {
            r,
            u,
            full,
            start,
            res,
            h,
        }
    }

    /// Eigenvalue range of the information `kept` represents, relative to the full run's.
    fn represented(&self, kept: &[usize]) -> (f64, f64) {
        let r = self.r;
        let rows = self.h.len();
        // the reference (identity) with the run's rows replaced by the kept ones
        let mut m: Vec<f64> = (0..r * r)
            .map(|k| f64::from(u8::from(k % (r + 1) == 0)) - self.full[k])
            .collect();
        for (j, &k) in kept.iter().enumerate() {
            let lo = if j == 0 {
                -0.5
            } else {
                0.5 * (kept[j - 1] + k) as f64
            };
            let hi = if j + 1 == kept.len() {
                rows as f64 - 0.5
            } else {
                0.5 * (k + kept[j + 1]) as f64
            };
            let w = hi - lo;
            for &q in &self.res[self.start[k]..self.start[k + 1]] {
                add_outer(&mut m, &self.u[q * r..(q + 1) * r], w);
            }
        }
        let (mu, _) = symmetric_eigen(&m, r);
        let lo = mu.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = mu.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    }

    fn fitted_share(&self, kept: &[usize]) -> f64 {
        kept.iter().map(|&k| self.h[k]).sum::<f64>() / self.total()
    }

    /// The run's leverage (its share of the reference's rank).
    fn total(&self) -> f64 {
        self.h.iter().sum()
    }
}

/// The rows kept with leverage quantum `q` and gaps `(min_gap, max_gap)` (module docs): the
/// first and last rows, every row where the leverage accumulated since the last kept row
/// reaches `q` at least `min_gap` rows after it, and a row wherever `max_gap` rows passed
/// without one.
pub fn select_rows(h: &[f64], q: f64, (min_gap, max_gap): (usize, usize)) -> Vec<usize> {
    let rows = h.len();
    if rows == 0 {
        return Vec::new();
    }
    let max_gap = max_gap.max(1);
    let mut kept = vec![0];
    let (mut acc, mut last) = (0.0, 0);
    for (i, &hi) in h.iter().enumerate().skip(1) {
        acc += hi;
        if (acc >= q && i - last >= min_gap) || i - last >= max_gap || i + 1 == rows {
            kept.push(i);
            last = i;
            acc = 0.0;
        }
    }
    kept
}

/// The rows of a run of `rows` rows to keep by information (module docs), measured against
/// the reference information `white` was made from (the run's own, or that of every run it
/// is fitted with). `jac` holds the run's weighted residual sensitivities row-major
/// (`row_of.len()` residuals x `white.p` parameters), `row_of` the run row of each residual.
/// Deterministic.
pub fn select_by_information(
    rows: usize,
    row_of: &[usize],
    jac: &[f64],
    white: &Whitening,
    target: &InformationTarget,
) -> Selection {
    let max_gap = target.max_gap(rows);
    let gaps = (target.min_gap(rows).min(max_gap), max_gap);
    let w = Whitened::new(rows, row_of, jac, white);
    let total = w.total();
    let judge = |q: f64| {
        let kept = select_rows(&w.h, q, gaps);
        if total.is_nan() || total <= 0.0 {
            return Selection {
                rows,
                kept,
                rank: w.r,
                share: None,
                info_min: None,
                info_max: None,
                fitted_share: None,
                max_gap,
                quantum: 0.0,
                met: false,
                pool_stride: 1,
            };
        }
        let (lo, hi) = w.represented(&kept);
        Selection {
            rows,
            share: Some(total / w.r as f64),
            info_min: Some(lo),
            info_max: Some(hi),
            fitted_share: Some(w.fitted_share(&kept)),
            kept,
            rank: w.r,
            max_gap,
            quantum: q,
            met: (1.0 - lo).max(hi - 1.0) <= target.loss,
            pool_stride: 1,
        }
    };
    let mut q = total / target.info_rows.max(1) as f64;
    let mut best = judge(if total > 0.0 { q } else { f64::INFINITY });
    while total > 0.0 && !best.met && q > 1e-12 * total {
        q *= QUANTUM_STEP;
        let next = judge(q);
        if next.kept.len() > target.max_rows {
            break;
        }
        best = next;
    }
    best
}

/// Eigenvalues and eigenvectors (columns of the row-major `n x n` result) of the symmetric
/// row-major matrix `a`, by cyclic Jacobi rotations (small `n`: a run's free parameters).
fn symmetric_eigen(a: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut a = a.to_vec();
    let mut v = vec![0.0; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let norm: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j] * a[i * n + j])
            .sum::<f64>()
            .sqrt();
        if off <= 1e-15 * norm || norm == 0.0 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sweep of `rows` rows of a valve-like characteristic: a steep null region (where the
    /// laps and leakage act) and flat wings, two parameters: a gain (every row) and a null
    /// parameter (only near the null).
    fn sweep(rows: usize) -> (Vec<usize>, Vec<f64>) {
        let mut jac = Vec::new();
        for i in 0..rows {
            let x = -1.0 + 2.0 * i as f64 / (rows - 1) as f64;
            let null = (-(x / 0.02).powi(2)).exp();
            jac.push(0.2 + 0.1 * x);
            jac.push(30.0 * null);
        }
        ((0..rows).collect(), jac)
    }

    /// The run's own information as the reference (two parameters).
    fn own(jac: &[f64]) -> Whitening {
        Whitening::new(&information(jac, 2), 2)
    }

    #[test]
    fn against_a_richer_reference_the_same_rows_lose_less() {
        let rows = 20_000;
        let (row_of, jac) = sweep(rows);
        let target = InformationTarget {
            loss: 1e-9,
            max_rows: 400,
            floor_rows: 100,
            info_rows: 100,
        };
        let alone = select_by_information(rows, &row_of, &jac, &own(&jac), &target);
        assert_eq!(alone.share.map(|x| (x - 1.0).abs() < 1e-9), Some(true));
        // the reference holds as much information again from other runs
        let mut f = information(&jac, 2);
        f.iter_mut().for_each(|x| *x *= 2.0);
        let rich = select_by_information(rows, &row_of, &jac, &Whitening::new(&f, 2), &target);
        assert!((rich.share.unwrap() - 0.5).abs() < 1e-9);
        let (la, lr) = (alone.loss().unwrap(), rich.loss().unwrap());
        assert!(lr < 0.75 * la && lr > 0.0, "{la} {lr}");
    }

    #[test]
    fn eigen_of_a_small_symmetric_matrix() {
        let a = [4.0, 1.0, 0.0, 1.0, 3.0, 1.0, 0.0, 1.0, 2.0];
        let (l, v) = symmetric_eigen(&a, 3);
        for k in 0..3 {
            for i in 0..3 {
                let av: f64 = (0..3).map(|j| a[i * 3 + j] * v[j * 3 + k]).sum();
                assert!((av - l[k] * v[i * 3 + k]).abs() < 1e-12);
            }
        }
        let mut s = l.clone();
        s.sort_by(f64::total_cmp);
        assert!((s.iter().sum::<f64>() - 9.0).abs() < 1e-12);
        assert!((s[0] - (3.0 - 3f64.sqrt())).abs() < 1e-12);
    }

    #[test]
    fn rows_concentrate_at_the_null_within_the_stated_loss_and_the_floor() {
        let rows = 20_000;
        let (row_of, jac) = sweep(rows);
        let target = InformationTarget {
            loss: 0.01,
            max_rows: 2500,
            floor_rows: 100,
            info_rows: 100,
        };
        let sel = select_by_information(rows, &row_of, &jac, &own(&jac), &target);
        assert!(sel.met, "{sel:?}");
        assert_eq!(sel.rank, 2);
        assert!(sel.loss().unwrap() <= 0.01, "{sel:?}");
        assert!(sel.info_min.unwrap() >= 0.99 && sel.info_max.unwrap() <= 1.01);
        assert!(sel.kept.len() < 2500, "{}", sel.kept.len());
        // the null region (|x| < 0.05: 2.5 % of the sweep) holds a large share of the rows
        let near = |i: usize| (-1.0 + 2.0 * i as f64 / (rows - 1) as f64).abs() < 0.05;
        let at_null = sel.kept.iter().filter(|&&i| near(i)).count();
        assert!(
            at_null as f64 > 0.25 * sel.kept.len() as f64,
            "{at_null} of {}",
            sel.kept.len()
        );
        // the floor: no gap over rows / 100; first and last row; in sample order
        assert_eq!(sel.max_gap, 200);
        assert!(sel
            .kept
            .windows(2)
            .all(|w| w[0] < w[1] && w[1] - w[0] <= 200));
        assert_eq!((sel.kept[0], *sel.kept.last().unwrap()), (0, rows - 1));
        // never denser than every ceil(20000 / 2500) = 8th row (but for the last row)
        assert_eq!(target.min_gap(rows), 8);
        let n = sel.kept.len();
        assert!(sel.kept[..n - 1].windows(2).all(|w| w[1] - w[0] >= 8));
        // the fitted (unweighted) rows carry more leverage than as many uniform rows would
        let uniform = sel.kept.len() as f64 / rows as f64;
        assert!(sel.fitted_share.unwrap() > 5.0 * uniform, "{sel:?}");
        // deterministic
        assert_eq!(
            select_by_information(rows, &row_of, &jac, &own(&jac), &target),
            sel
        );
    }

    #[test]
    fn a_tighter_loss_keeps_more_rows_and_the_floor_alone_loses_the_null() {
        let rows = 20_000;
        let (row_of, jac) = sweep(rows);
        let t = |loss| InformationTarget {
            loss,
            max_rows: 5000,
            floor_rows: 100,
            info_rows: 100,
        };
        let loose = select_by_information(rows, &row_of, &jac, &own(&jac), &t(0.05));
        let tight = select_by_information(rows, &row_of, &jac, &own(&jac), &t(0.002));
        assert!(loose.met && tight.met);
        assert!(tight.kept.len() > loose.kept.len());
        assert!(tight.loss().unwrap() <= 0.002);
        // a cap too small for the target: the densest selection within it, flagged unmet
        let capped = select_by_information(
            rows,
            &row_of,
            &jac,
            &own(&jac),
            &InformationTarget {
                loss: 1e-6,
                max_rows: 300,
                floor_rows: 100,
                info_rows: 100,
            },
        );
        assert!(!capped.met && capped.kept.len() <= 300);
        assert!(capped.loss().unwrap() > 1e-6);
    }

    #[test]
    fn a_run_without_information_keeps_the_floor() {
        let rows = 1000;
        let jac = vec![0.0; rows * 3];
        let sel = select_by_information(
            rows,
            &(0..rows).collect::<Vec<_>>(),
            &jac,
            &Whitening::new(&information(&jac, 3), 3),
            &InformationTarget {
                loss: 0.01,
                max_rows: 100,
                floor_rows: 10,
                info_rows: 10,
            },
        );
        assert_eq!(sel.rank, 0);
        assert_eq!(sel.loss(), None);
        assert_eq!(sel.max_gap, 100);
        assert_eq!(sel.kept.len(), 11);
        assert!(!sel.met);
    }
}
