//! Covariance from the Jacobian at the optimum, with rank detection; residual blocks and
//! their effective sample sizes.

use crate::error::FitError;
use crate::problem::Block;
use crate::stats::{effective_sample_size, lag1_autocorrelation};
use nalgebra::DMatrix;
use serde::Serialize;

/// Residual summary of one block at the optimum.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BlockReport {
    pub name: String,
    pub n: usize,
    /// RMS of the weighted residuals (about 1 when the noise estimate is right and the model
    /// fits).
    pub rms: f64,
    /// Lag-1 autocorrelation of the residuals (about the block mean).
    pub rho1: f64,
    /// AR(1) effective sample size `n (1 - rho1)/(1 + rho1)` clamped to `[1, n]`.
    pub n_eff: f64,
}

/// Validates blocks (inside `0..n`, non-empty, non-overlapping) and returns them sorted.
pub(crate) fn check_blocks(mut blocks: Vec<Block>, n: usize) -> Result<Vec<Block>, FitError> {
    blocks.sort_by_key(|b| (b.range.start, b.range.end));
    let mut end = 0;
    for b in &blocks {
        let bad = |reason: String| FitError::InvalidBlock {
            name: b.name.clone(),
            reason,
        };
        if b.range.is_empty() {
            return Err(bad("empty range".into()));
        }
        if b.range.end > n {
            return Err(bad(format!("range {:?} beyond {n} residuals", b.range)));
        }
        if b.range.start < end {
            return Err(bad(format!("range {:?} overlaps another block", b.range)));
        }
        end = b.range.end;
    }
    Ok(blocks)
}

/// Per-block reports and the total effective sample size (residuals outside every block
/// count as independent).
pub(crate) fn block_reports(r: &[f64], blocks: &[Block]) -> (Vec<BlockReport>, f64) {
    let mut covered = 0;
    let mut total = 0.0;
    let reports = blocks
        .iter()
        .map(|b| {
            let x = &r[b.range.clone()];
            let n = x.len();
            covered += n;
            let rms = (x.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
            let rho1 = lag1_autocorrelation(x);
            let n_eff = effective_sample_size(n, rho1);
            total += n_eff;
            BlockReport {
                name: b.name.clone(),
                n,
                rms,
                rho1,
                n_eff,
            }
        })
        .collect();
    total += (r.len() - covered) as f64;
    (reports, total)
}

/// Covariance analysis of a Jacobian's columns.
pub(crate) struct CovAnalysis {
    /// Numerical rank.
    pub rank: usize,
    /// `scale * (J^T J)^+` (internal units), over the retained directions.
    pub cov: DMatrix<f64>,
    /// Per column: involved in a dropped (singular) direction or without any influence.
    pub singular: Vec<bool>,
    /// Dropped directions: the columns loading on them (|v| >= 0.1) and `s / s_max`.
    pub directions: Vec<(Vec<usize>, f64)>,
}

/// `scale * (J^T J)^+` via the SVD of the column-equilibrated Jacobian `J D^-1` (so rank
/// detection does not depend on units): singular values below `rcond * s_max` are dropped and
/// the columns loading on their right singular vectors are marked singular.
pub(crate) fn covariance(j: &DMatrix<f64>, scale: f64, rcond: f64) -> CovAnalysis {
    let k = j.ncols();
    let norms: Vec<f64> = (0..k).map(|c| j.column(c).norm()).collect();
    let live: Vec<usize> = (0..k).filter(|&c| norms[c] > 0.0).collect();
    let mut singular = vec![true; k];
    let mut cov = DMatrix::from_element(k, k, f64::NAN);
    let mut directions = Vec::new();
    let dead: Vec<usize> = (0..k).filter(|&c| norms[c] == 0.0).collect();
    if !dead.is_empty() {
        directions.push((dead, 0.0));
    }
    if live.is_empty() {
        return CovAnalysis {
            rank: 0,
            cov,
            singular,
            directions,
        };
    }
    let js = DMatrix::from_fn(j.nrows(), live.len(), |i, a| {
        j[(i, live[a])] / norms[live[a]]
    });
    let svd = js.svd(false, true);
    let s = &svd.singular_values;
    let vt = match &svd.v_t {
        Some(vt) => vt,
        None => {
            return CovAnalysis {
                rank: 0,
                cov,
                singular,
                directions,
            }
        }
    };
    let smax = s.iter().cloned().fold(0.0, f64::max);
    let keep: Vec<usize> = (0..s.len()).filter(|&i| s[i] > rcond * smax).collect();
    let mut live_singular = vec![false; live.len()];
    // directions beyond min(n, k) (more columns than rows) are null directions too
    let mut dropped_rows: Vec<(Vec<f64>, f64)> = (0..s.len())
        .filter(|i| !keep.contains(i))
        .map(|i| (vt.row(i).iter().cloned().collect(), s[i] / smax))
        .collect();
    if s.len() < live.len() {
        // complete the null space: columns not spanned by the rows of V^T
        let v = vt.transpose();
        let proj = DMatrix::identity(live.len(), live.len()) - &v * v.transpose();
        let load: Vec<f64> = (0..live.len())
            .map(|a| proj[(a, a)].max(0.0).sqrt())
            .collect();
        dropped_rows.push((load, 0.0));
    }
    for (row, ratio) in dropped_rows {
        let involved: Vec<usize> = (0..live.len()).filter(|&a| row[a].abs() >= 0.1).collect();
        for &a in &involved {
            live_singular[a] = true;
        }
        directions.push((involved.iter().map(|&a| live[a]).collect(), ratio));
    }
    for (a, &c) in live.iter().enumerate() {
        singular[c] = live_singular[a];
    }
    // pseudo-inverse over the kept directions, then undo the equilibration
    for (a, &ca) in live.iter().enumerate() {
        for (b, &cb) in live.iter().enumerate() {
            let mut acc = 0.0;
            for &i in &keep {
                acc += vt[(i, a)] * vt[(i, b)] / (s[i] * s[i]);
            }
            cov[(ca, cb)] = scale * acc / (norms[ca] * norms[cb]);
        }
    }
    CovAnalysis {
        rank: keep.len(),
        cov,
        singular,
        directions,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariance_of_a_full_rank_and_a_singular_jacobian() {
        let j = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 1.0, 1.0, 1.0, 2.0, 1.0, 3.0]);
        let a = covariance(&j, 2.0, 1e-10);
        let exact = (j.transpose() * &j).try_inverse().unwrap() * 2.0;
        assert_eq!(a.rank, 2);
        assert!((&a.cov - exact).abs().max() < 1e-12);
        assert!(a.directions.is_empty() && !a.singular.iter().any(|&s| s));

        // third column = 1e3 * first: a singular pair, whatever the units
        let j3 = DMatrix::from_fn(4, 3, |i, c| match c {
            0 => 1.0,
            1 => i as f64,
            _ => 1e3,
        });
        let a = covariance(&j3, 1.0, 1e-10);
        assert_eq!(a.rank, 2);
        assert_eq!(a.singular, vec![true, false, true]);
        assert_eq!(a.directions.len(), 1);
        assert_eq!(a.directions[0].0, vec![0, 2]);

        let zero = DMatrix::from_fn(4, 2, |i, c| if c == 0 { i as f64 } else { 0.0 });
        let a = covariance(&zero, 1.0, 1e-10);
        assert_eq!(a.singular, vec![false, true]);
        assert!(a.cov[(1, 1)].is_nan());
    }

    #[test]
    fn blocks_are_checked_and_summarised() {
        let b = |name: &str, r: std::ops::Range<usize>| Block {
            name: name.into(),
            range: r,
        };
        assert!(check_blocks(vec![b("a", 0..3), b("b", 2..5)], 5).is_err());
        assert!(check_blocks(vec![b("a", 0..6)], 5).is_err());
        assert!(check_blocks(vec![b("a", 2..2)], 5).is_err());
        let blocks = check_blocks(vec![b("b", 3..6), b("a", 0..3)], 8).unwrap();
        assert_eq!(blocks[0].name, "a");
        let r = [1.0, 1.0, 1.0, 2.0, -2.0, 2.0, 5.0, 5.0];
        let (rep, total) = block_reports(&r, &blocks);
        assert_eq!(rep[0].rms, 1.0);
        assert_eq!(rep[1].rms, 2.0);
        // constant block: rho 0; alternating block: rho < 0, clamped to n; 2 uncovered
        assert_eq!(total, 3.0 + 3.0 + 2.0);
    }
}
