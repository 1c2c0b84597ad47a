//! Bounded Levenberg-Marquardt in the internal coordinates.
//!
//! * Cost: `S = sum r_i^2` (no factor 1/2), gradient `g = J^T r` (that of `S/2`).
//! * Marquardt scaling: `D_j` = the largest column norm `||J_j||` seen so far (MINPACK). The
//!   step solves `min ||r + J d||^2 + lambda ||D d||^2` through the SVD of the scaled Jacobian
//!   `J D^-1 = U S V^T`: `D d = -V diag(s / (s^2 + lambda)) U^T r`, which stays defined for
//!   rank-deficient problems. `lambda` is dimensionless (scaled columns have norm <= 1),
//!   starts at `lambda_init`, and follows Nielsen's rule: on acceptance
//!   `lambda *= max(1/3, 1 - (2 rho - 1)^3)`, on rejection `lambda *= nu, nu *= 2`, with
//!   `rho` = actual / predicted reduction of `S`. The step is scaled down so that no
//!   coordinate moves more than `max_step_fraction` of its box width per iteration.
//! * Bounds: projected active-set steps. A coordinate at a bound whose gradient points out of
//!   the box is held for the iteration; the others take the LM step, and the trial point is
//!   projected onto the box. The predicted reduction is that of the projected step. So a
//!   parameter that wants to leave the box ends *exactly* on its bound, where the fit reports
//!   it. (A reflective or sine transform was rejected: it hides the bound from the covariance
//!   and flattens the cost near it.)
//! * A failed evaluation at a trial point rejects the step (damping up); at the start it is an
//!   error.
//! * Stops (`converged`): gradient `max_j |g_j| / (||J_j|| ||r||) <= gtol` over the
//!   non-held coordinates (the cosine between residual and column, scale-free); step
//!   `||D d|| <= xtol (||D z|| + xtol)`; cost: actual and predicted relative reductions both
//!   `<= ftol`, and the undamped Gauss-Newton step of the same iteration would gain at most
//!   `10 ftol` of the cost (`||U^T r||^2` over the retained singular directions: without this a
//!   heavily damped crawl along a curved valley, each step gaining little, stops short of the
//!   minimum); zero residual. Not converged: iteration limit, Jacobian failure, damping
//!   overflow.

use crate::error::EvalError;
use crate::fd::{self, FdOptions};
use crate::params::Space;
use crate::problem::{sum_sq, Residuals};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// Options of one local Levenberg-Marquardt run.
#[derive(Debug, Clone, PartialEq)]
pub struct LmOptions {
    /// Maximum Jacobian evaluations (outer iterations).
    pub max_iterations: usize,
    pub gtol: f64,
    pub xtol: f64,
    pub ftol: f64,
    pub lambda_init: f64,
    /// Largest move of any coordinate in one step, as a fraction of its internal box width
    /// (for an infinite box: of `10 max(|z|, typ)`, or of 10 ln-units for log parameters).
    /// The whole step is scaled down to respect it, keeping its direction. This keeps a
    /// near-Gauss-Newton step from an insensitive start from leaping onto a plateau at a bound.
    /// `f64::INFINITY` disables it.
    pub max_step_fraction: f64,
    pub fd: FdOptions,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            max_iterations: 200,
            gtol: 1e-8,
            xtol: 1e-10,
            ftol: 1e-12,
            lambda_init: 1e-3,
            max_step_fraction: 0.25,
            fd: FdOptions::default(),
        }
    }
}

/// Why a local run stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LmStatus {
    GradientTolerance,
    StepTolerance,
    CostTolerance,
    ZeroResidual,
    MaxIterations,
    JacobianFailed,
    DampingOverflow,
}

impl LmStatus {
    pub fn converged(self) -> bool {
        matches!(
            self,
            LmStatus::GradientTolerance
                | LmStatus::StepTolerance
                | LmStatus::CostTolerance
                | LmStatus::ZeroResidual
        )
    }

    pub fn message(self) -> &'static str {
        match self {
            LmStatus::GradientTolerance => "converged: gradient below tolerance",
            LmStatus::StepTolerance => "converged: step below tolerance",
            LmStatus::CostTolerance => "converged: cost reduction below tolerance",
            LmStatus::ZeroResidual => "converged: zero residual",
            LmStatus::MaxIterations => "not converged: iteration limit",
            LmStatus::JacobianFailed => "not converged: Jacobian evaluation failed",
            LmStatus::DampingOverflow => "not converged: no downhill step found",
        }
    }
}

/// Result of one local run (internal coordinates).
#[derive(Debug, Clone)]
pub(crate) struct LmOutcome {
    pub z: Vec<f64>,
    pub r: Vec<f64>,
    pub cost: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub status: LmStatus,
}

const LAMBDA_MIN: f64 = 1e-16;
const LAMBDA_MAX: f64 = 1e16;

/// Minimise `sum r^2` from `z0` (projected into the box), holding coordinates with
/// `fixed[j]`. Errors only if the residuals cannot be evaluated at the (projected) start.
pub(crate) fn minimize(
    obj: &dyn Residuals,
    space: &Space,
    z0: &[f64],
    fixed: &[bool],
    opts: &LmOptions,
) -> Result<LmOutcome, EvalError> {
    let m = z0.len();
    let n = obj.n_res();
    let mut z = z0.to_vec();
    space.clamp(&mut z);
    let mut r = vec![0.0; n];
    obj.eval(&z, &mut r)?;
    let mut cost = sum_sq(&r);
    let mut evaluations = 1;
    let cols: Vec<usize> = (0..m).filter(|&j| !fixed[j]).collect();
    let mut diag = vec![0.0f64; m];
    let mut lambda = opts.lambda_init.max(LAMBDA_MIN);
    let mut nu = 2.0;
    let mut iterations = 0;
    let mut rt = vec![0.0; n];

    let status = 'outer: loop {
        if cost <= f64::MIN_POSITIVE {
            break LmStatus::ZeroResidual;
        }
        if cols.is_empty() {
            break LmStatus::GradientTolerance;
        }
        if iterations >= opts.max_iterations {
            break LmStatus::MaxIterations;
        }
        let jac = match fd::jacobian(obj, space, &z, &r, &cols, &opts.fd) {
            Ok(j) => j,
            Err(_) => break LmStatus::JacobianFailed,
        };
        evaluations += jac.evaluations;
        iterations += 1;
        let jm = jac.matrix;
        let k = cols.len();
        let cn: Vec<f64> = (0..k).map(|c| jm.column(c).norm()).collect();
        for c in 0..k {
            diag[cols[c]] = diag[cols[c]].max(cn[c]);
        }
        let rv = DVector::from_column_slice(&r);
        let g = jm.tr_mul(&rv);
        let rnorm = cost.sqrt();
        // Active set: at a bound with the descent direction -g pointing out of the box.
        let act: Vec<usize> = (0..k)
            .filter(|&c| {
                let j = cols[c];
                let out_lo = z[j] <= space.lo[j] && g[c] > 0.0;
                let out_hi = z[j] >= space.hi[j] && g[c] < 0.0;
                !(out_lo || out_hi)
            })
            .collect();
        let gcos = act
            .iter()
            .map(|&c| {
                if cn[c] > 0.0 {
                    g[c].abs() / (cn[c] * rnorm)
                } else {
                    0.0
                }
            })
            .fold(0.0, f64::max);
        if act.is_empty() || gcos <= opts.gtol {
            break LmStatus::GradientTolerance;
        }
        let d: Vec<f64> = act
            .iter()
            .map(|&c| {
                let dj = diag[cols[c]];
                if dj > 0.0 {
                    dj
                } else {
                    1.0
                }
            })
            .collect();
        let js = DMatrix::from_fn(n, act.len(), |i, a| jm[(i, act[a])] / d[a]);
        let svd = js.svd(true, true);
        let (u, vt) = match (svd.u, svd.v_t) {
            (Some(u), Some(vt)) => (u, vt),
            _ => break LmStatus::JacobianFailed,
        };
        let s = svd.singular_values;
        let utr = u.tr_mul(&rv);
        // what the undamped Gauss-Newton step would gain (linear model)
        let smax = s.iter().cloned().fold(0.0, f64::max);
        let gn_gain: f64 = (0..s.len())
            .filter(|&i| s[i] > 1e-12 * smax)
            .map(|i| utr[i] * utr[i])
            .sum();
        let caps: Vec<f64> = (0..m)
            .map(|j| {
                let w = space.hi[j] - space.lo[j];
                let w = if w.is_finite() {
                    w
                } else if space.log[j] {
                    10.0
                } else {
                    10.0 * space.fd_scale(j, z[j])
                };
                opts.max_step_fraction * w
            })
            .collect();
        let xnorm = act
            .iter()
            .enumerate()
            .map(|(a, &c)| (d[a] * z[cols[c]]).powi(2))
            .sum::<f64>()
            .sqrt();

        loop {
            let w = DVector::from_fn(s.len(), |i, _| s[i] / (s[i] * s[i] + lambda) * utr[i]);
            let step = -(vt.tr_mul(&w));
            let dz: Vec<f64> = (0..act.len()).map(|a| step[a] / d[a]).collect();
            let over = act
                .iter()
                .enumerate()
                .map(|(a, &c)| dz[a].abs() / caps[cols[c]])
                .fold(0.0, f64::max);
            let shrink = if over > 1.0 { 1.0 / over } else { 1.0 };
            let mut zt = z.clone();
            for (a, &c) in act.iter().enumerate() {
                zt[cols[c]] += shrink * dz[a];
            }
            space.clamp(&mut zt);
            let p: Vec<f64> = act.iter().map(|&c| zt[cols[c]] - z[cols[c]]).collect();
            let pnorm = p
                .iter()
                .zip(&d)
                .map(|(pa, da)| (pa * da).powi(2))
                .sum::<f64>()
                .sqrt();
            let mut lin = rv.clone();
            for (a, &c) in act.iter().enumerate() {
                lin.axpy(p[a], &jm.column(c), 1.0);
            }
            let pred = cost - lin.norm_squared();
            evaluations += 1;
            if obj.eval(&zt, &mut rt).is_ok() {
                let cost_t = sum_sq(&rt);
                let rho = if pred > 0.0 {
                    (cost - cost_t) / pred
                } else {
                    -1.0
                };
                if rho > 1e-4 && cost_t < cost {
                    let actred = cost - cost_t;
                    let cost_old = cost;
                    z = zt;
                    std::mem::swap(&mut r, &mut rt);
                    cost = cost_t;
                    lambda = (lambda * (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3)))
                        .max(LAMBDA_MIN);
                    nu = 2.0;
                    if actred <= opts.ftol * cost_old
                        && pred <= opts.ftol * cost_old
                        && gn_gain <= 10.0 * opts.ftol * cost_old
                    {
                        break 'outer LmStatus::CostTolerance;
                    }
                    if pnorm <= opts.xtol * (xnorm + opts.xtol) {
                        break 'outer LmStatus::StepTolerance;
                    }
                    continue 'outer;
                }
            }
            lambda *= nu;
            nu *= 2.0;
            if pnorm <= opts.xtol * (xnorm + opts.xtol) {
                break 'outer LmStatus::StepTolerance;
            }
            if lambda > LAMBDA_MAX {
                break 'outer LmStatus::DampingOverflow;
            }
        }
    };
    Ok(LmOutcome {
        z,
        r,
        cost,
        iterations,
        evaluations,
        status,
    })
}
