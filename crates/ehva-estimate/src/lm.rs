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
//!   the box is held for the iteration, and so is one whose Gauss-Newton step points out of it
//!   (with correlated columns the two can disagree, and the step cap would otherwise shrink
//!   every other coordinate's step to a crawl); the others take the LM step, and the trial
//!   point is projected onto the box. The predicted reduction is that of the projected step; a
//!   trial it does not predict to lower the cost is rejected without an evaluation. So a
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
//!   minimum); stalled: the last [`STALL_WINDOW`] accepted steps together gained less than
//!   [`STALL_GAIN`] residual variances; zero residual. Not converged: iteration limit,
//!   Jacobian failure, damping overflow.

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
    /// Whether a run on a problem with plateau parameters follows the plain run with the
    /// plateau rounds of [`crate::plateau`] (default). Off: the plain run alone, e.g. for a
    /// run from an optimum that already sits on its plateaus and only needs refining.
    pub plateau_rounds: bool,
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
            plateau_rounds: true,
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
    /// The last [`STALL_WINDOW`] accepted steps together lowered the cost by less than
    /// [`STALL_GAIN`] residual variances.
    Stalled,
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
                | LmStatus::Stalled
                | LmStatus::ZeroResidual
        )
    }

    pub fn message(self) -> &'static str {
        match self {
            LmStatus::GradientTolerance => "converged: gradient below tolerance",
            LmStatus::StepTolerance => "converged: step below tolerance",
            LmStatus::CostTolerance => "converged: cost reduction below tolerance",
            LmStatus::Stalled => "converged: cost stalled below the residual variance's resolution",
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
    /// What the plateau moves did, when the run made any ([`crate::plateau`]).
    pub plateaus: Option<crate::plateau::PlateauSummary>,
}

/// Accepted steps over which a crawl is measured ([`LmStatus::Stalled`]).
pub const STALL_WINDOW: usize = 10;
/// A run whose last [`STALL_WINDOW`] accepted steps together lowered the cost by less than this
/// many residual variances `s^2 = cost / (n - p)` has stalled: the cost it could still lose
/// at that rate moves the estimates by about `sqrt(1e-4) = 0.01` standard errors
/// (`delta cost / s^2 = delta chi^2`). Without it a run along an ill-conditioned or kinked
/// valley (the real servovalve's laminar edge) crawls to the iteration limit at 1e-10 of the
/// cost per step, where the relative cost tolerance (`ftol = 1e-12` by default) never stops it.
pub const STALL_GAIN: f64 = 1e-4;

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
    minimize_observed(obj, space, z0, fixed, opts, &|| {})
}

/// [`minimize`], calling `on_iteration` after every outer iteration (a Jacobian and its
/// damped steps), for progress reports.
pub(crate) fn minimize_observed(
    obj: &dyn Residuals,
    space: &Space,
    z0: &[f64],
    fixed: &[bool],
    opts: &LmOptions,
    on_iteration: &dyn Fn(),
) -> Result<LmOutcome, EvalError> {
    run_from(obj, space, z0, None, fixed, opts, on_iteration)
}

/// [`minimize_observed`] from `z0` whose residuals `r0` the caller has already evaluated
/// (used when `z0` lies in the box; a point outside it is projected and evaluated again).
pub(crate) fn minimize_observed_from(
    obj: &dyn Residuals,
    space: &Space,
    z0: &[f64],
    r0: Vec<f64>,
    fixed: &[bool],
    opts: &LmOptions,
    on_iteration: &dyn Fn(),
) -> Result<LmOutcome, EvalError> {
    run_from(obj, space, z0, Some(r0), fixed, opts, on_iteration)
}

fn run_from(
    obj: &dyn Residuals,
    space: &Space,
    z0: &[f64],
    r0: Option<Vec<f64>>,
    fixed: &[bool],
    opts: &LmOptions,
    on_iteration: &dyn Fn(),
) -> Result<LmOutcome, EvalError> {
    let mut run = Run::start(obj, space, z0, r0, fixed, opts)?;
    let status = loop {
        let before = run.iterations;
        let stop = run.iterate();
        if run.iterations > before {
            on_iteration();
        }
        if let Some(status) = stop {
            break status;
        }
    };
    Ok(LmOutcome {
        z: run.z,
        r: run.r,
        cost: run.cost,
        iterations: run.iterations,
        evaluations: run.evaluations,
        status,
        plateaus: None,
    })
}

/// A local run between iterations: the current point, its residuals, and the damping state.
struct Run<'a> {
    obj: &'a dyn Residuals,
    space: &'a Space,
    opts: &'a LmOptions,
    z: Vec<f64>,
    r: Vec<f64>,
    cost: f64,
    evaluations: usize,
    iterations: usize,
    /// The coordinates that move (not `fixed`).
    cols: Vec<usize>,
    /// Marquardt scaling: the largest column norm seen so far, per coordinate.
    diag: Vec<f64>,
    lambda: f64,
    nu: f64,
    /// Residuals at the trial point.
    rt: Vec<f64>,
    /// The cost before each accepted step, the latest [`STALL_WINDOW`].
    accepted: std::collections::VecDeque<f64>,
}

/// The linear model of one iteration: the Jacobian, the coordinates that take the step, and
/// the SVD of the scaled Jacobian that gives the damped step for any `lambda`.
struct Linear {
    jm: DMatrix<f64>,
    rv: DVector<f64>,
    /// Indices into `cols` of the coordinates not held by the active set.
    act: Vec<usize>,
    /// Their Marquardt scales.
    d: Vec<f64>,
    s: DVector<f64>,
    vt: DMatrix<f64>,
    utr: DVector<f64>,
    /// What the undamped Gauss-Newton step would gain (linear model).
    gn_gain: f64,
    /// Largest move per coordinate.
    caps: Vec<f64>,
    xnorm: f64,
}

/// The scaled Jacobian's SVD on the active coordinates.
struct Decomposed {
    /// The coordinates' Marquardt scales.
    d: Vec<f64>,
    s: DVector<f64>,
    vt: DMatrix<f64>,
    /// `U^T r`.
    utr: DVector<f64>,
}

impl Decomposed {
    /// The undamped (Gauss-Newton) step per active coordinate, unscaled; singular values
    /// below `1e-12` of the largest are left out.
    fn gauss_newton(&self) -> Vec<f64> {
        let (s, utr) = (&self.s, &self.utr);
        let smax = s.iter().cloned().fold(0.0, f64::max);
        let w = DVector::from_fn(s.len(), |i, _| {
            if s[i] > 1e-12 * smax {
                utr[i] / s[i]
            } else {
                0.0
            }
        });
        let step = -(self.vt.tr_mul(&w));
        (0..self.d.len()).map(|a| step[a] / self.d[a]).collect()
    }
}

/// A projected trial step.
struct Trial {
    z: Vec<f64>,
    /// Scaled length of the projected step.
    pnorm: f64,
    /// Predicted reduction of the cost.
    pred: f64,
}

impl<'a> Run<'a> {
    fn start(
        obj: &'a dyn Residuals,
        space: &'a Space,
        z0: &[f64],
        r0: Option<Vec<f64>>,
        fixed: &[bool],
        opts: &'a LmOptions,
    ) -> Result<Self, EvalError> {
        let m = z0.len();
        let n = obj.n_res();
        let mut z = z0.to_vec();
        space.clamp(&mut z);
        let (r, evaluations) = match r0 {
            Some(r) if z == z0 && r.len() == n => (r, 0),
            _ => {
                let mut r = vec![0.0; n];
                obj.eval(&z, &mut r)?;
                (r, 1)
            }
        };
        let cost = sum_sq(&r);
        Ok(Run {
            obj,
            space,
            opts,
            z,
            r,
            cost,
            evaluations,
            iterations: 0,
            cols: (0..m).filter(|&j| !fixed[j]).collect(),
            diag: vec![0.0f64; m],
            lambda: opts.lambda_init.max(LAMBDA_MIN),
            nu: 2.0,
            rt: vec![0.0; n],
            accepted: std::collections::VecDeque::with_capacity(STALL_WINDOW + 1),
        })
    }

    /// One outer iteration (a Jacobian and the damped steps from it); `Some` when the run
    /// stops.
    fn iterate(&mut self) -> Option<LmStatus> {
        if self.cost <= f64::MIN_POSITIVE {
            return Some(LmStatus::ZeroResidual);
        }
        if self.cols.is_empty() {
            return Some(LmStatus::GradientTolerance);
        }
        if self.iterations >= self.opts.max_iterations {
            return Some(LmStatus::MaxIterations);
        }
        let jac = match fd::jacobian(
            self.obj,
            self.space,
            &self.z,
            &self.r,
            &self.cols,
            &self.opts.fd,
        ) {
            Ok(j) => j,
            Err(_) => return Some(LmStatus::JacobianFailed),
        };
        self.evaluations += jac.evaluations;
        self.iterations += 1;
        match self.linearise(jac.matrix) {
            Ok(lin) => self.damped_steps(&lin),
            Err(status) => Some(status),
        }
    }

    /// The linear model at the current point: updates the scaling, applies the active set
    /// and the gradient test (`Err` = the run stops), and decomposes the scaled Jacobian
    /// ([`Run::decompose_active`]).
    fn linearise(&mut self, jm: DMatrix<f64>) -> Result<Linear, LmStatus> {
        let (space, opts, z, cols) = (self.space, self.opts, &self.z, &self.cols);
        let k = cols.len();
        let cn: Vec<f64> = (0..k).map(|c| jm.column(c).norm()).collect();
        for c in 0..k {
            self.diag[cols[c]] = self.diag[cols[c]].max(cn[c]);
        }
        let rv = DVector::from_column_slice(&self.r);
        let g = jm.tr_mul(&rv);
        let rnorm = self.cost.sqrt();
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
            return Err(LmStatus::GradientTolerance);
        }
        let (act, dec) = self.decompose_active(&jm, &rv, act);
        let Some(Decomposed { d, s, vt, utr }) = dec else {
            return Err(LmStatus::JacobianFailed);
        };
        let smax = s.iter().cloned().fold(0.0, f64::max);
        let gn_gain: f64 = (0..s.len())
            .filter(|&i| s[i] > 1e-12 * smax)
            .map(|i| utr[i] * utr[i])
            .sum();
        let caps: Vec<f64> = (0..z.len())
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
        Ok(Linear {
            jm,
            rv,
            act,
            d,
            s,
            vt,
            utr,
            gn_gain,
            caps,
            xnorm,
        })
    }

    /// The SVD of the scaled Jacobian on the active coordinates `act` (indices into `cols`),
    /// less those at a bound that the Gauss-Newton step pushes out of the box: the gradient
    /// test keeps a coordinate whose descent points inwards, but with correlated columns the
    /// Gauss-Newton step can still point out, and the cap on the step's largest move would
    /// then shrink every other coordinate's step to a crawl (each trial projected back onto
    /// the bound). Such coordinates are held for the iteration, one decomposition at a time
    /// (when every active coordinate is pushed, none is held: the step is projected as before).
    fn decompose_active(
        &self,
        jm: &DMatrix<f64>,
        rv: &DVector<f64>,
        mut act: Vec<usize>,
    ) -> (Vec<usize>, Option<Decomposed>) {
        loop {
            let Some(dec) = self.decompose(jm, rv, &act) else {
                return (act, None);
            };
            let gn = dec.gauss_newton();
            let (z, lo, hi) = (&self.z, &self.space.lo, &self.space.hi);
            let pushed: Vec<usize> = act
                .iter()
                .zip(&gn)
                .filter(|(&c, &dz)| {
                    let j = self.cols[c];
                    (z[j] <= lo[j] && dz < 0.0) || (z[j] >= hi[j] && dz > 0.0)
                })
                .map(|(&c, _)| c)
                .collect();
            if pushed.is_empty() || pushed.len() == act.len() {
                return (act, Some(dec));
            }
            act.retain(|c| !pushed.contains(c));
        }
    }

    /// The SVD of the Jacobian's columns `act` scaled by their Marquardt scales.
    fn decompose(&self, jm: &DMatrix<f64>, rv: &DVector<f64>, act: &[usize]) -> Option<Decomposed> {
        let cols = &self.cols;
        let d: Vec<f64> = act
            .iter()
            .map(|&c| {
                let dj = self.diag[cols[c]];
                if dj > 0.0 {
                    dj
                } else {
                    1.0
                }
            })
            .collect();
        let js = DMatrix::from_fn(jm.nrows(), act.len(), |i, a| jm[(i, act[a])] / d[a]);
        let svd = js.svd(true, true);
        let (u, vt) = (svd.u?, svd.v_t?);
        let utr = u.tr_mul(rv);
        Some(Decomposed {
            d,
            s: svd.singular_values,
            vt,
            utr,
        })
    }

    /// The damped step at the current `lambda`, capped per coordinate and projected onto the
    /// box, with its predicted reduction.
    fn trial(&self, lin: &Linear) -> Trial {
        let (z, cols, lambda) = (&self.z, &self.cols, self.lambda);
        let (s, utr, act, d) = (&lin.s, &lin.utr, &lin.act, &lin.d);
        let w = DVector::from_fn(s.len(), |i, _| s[i] / (s[i] * s[i] + lambda) * utr[i]);
        let step = -(lin.vt.tr_mul(&w));
        let dz: Vec<f64> = (0..act.len()).map(|a| step[a] / d[a]).collect();
        let over = act
            .iter()
            .enumerate()
            .map(|(a, &c)| dz[a].abs() / lin.caps[cols[c]])
            .fold(0.0, f64::max);
        let shrink = if over > 1.0 { 1.0 / over } else { 1.0 };
        let mut zt = z.clone();
        for (a, &c) in act.iter().enumerate() {
            zt[cols[c]] += shrink * dz[a];
        }
        self.space.clamp(&mut zt);
        let p: Vec<f64> = act.iter().map(|&c| zt[cols[c]] - z[cols[c]]).collect();
        let pnorm = p
            .iter()
            .zip(d)
            .map(|(pa, da)| (pa * da).powi(2))
            .sum::<f64>()
            .sqrt();
        let mut linear = lin.rv.clone();
        for (a, &c) in act.iter().enumerate() {
            linear.axpy(p[a], &lin.jm.column(c), 1.0);
        }
        Trial {
            z: zt,
            pnorm,
            pred: self.cost - linear.norm_squared(),
        }
    }

    /// Trial steps with rising damping until one is accepted (`None`: next iteration) or the
    /// run stops.
    fn damped_steps(&mut self, lin: &Linear) -> Option<LmStatus> {
        let opts = self.opts;
        loop {
            let trial = self.trial(lin);
            // A step the linear model says does not lower the cost (the box projection can make
            // one) could only be rejected: it is, without a simulation.
            if trial.pred > 0.0 {
                self.evaluations += 1;
                if self.obj.eval(&trial.z, &mut self.rt).is_ok() {
                    let cost_t = sum_sq(&self.rt);
                    let rho = (self.cost - cost_t) / trial.pred;
                    if rho > 1e-4 && cost_t < self.cost {
                        return self.accept(trial, cost_t, rho, lin);
                    }
                }
            }
            self.lambda *= self.nu;
            self.nu *= 2.0;
            if trial.pnorm <= opts.xtol * (lin.xnorm + opts.xtol) {
                return Some(LmStatus::StepTolerance);
            }
            if self.lambda > LAMBDA_MAX {
                return Some(LmStatus::DampingOverflow);
            }
        }
    }

    /// Moves to an accepted trial point (its residuals are in `rt`), relaxes the damping
    /// (Nielsen) and applies the cost and step tests.
    fn accept(&mut self, trial: Trial, cost_t: f64, rho: f64, lin: &Linear) -> Option<LmStatus> {
        let opts = self.opts;
        let actred = self.cost - cost_t;
        let cost_old = self.cost;
        self.z = trial.z;
        std::mem::swap(&mut self.r, &mut self.rt);
        self.cost = cost_t;
        self.lambda =
            (self.lambda * (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3))).max(LAMBDA_MIN);
        self.nu = 2.0;
        if actred <= opts.ftol * cost_old
            && trial.pred <= opts.ftol * cost_old
            && lin.gn_gain <= 10.0 * opts.ftol * cost_old
        {
            return Some(LmStatus::CostTolerance);
        }
        if trial.pnorm <= opts.xtol * (lin.xnorm + opts.xtol) {
            return Some(LmStatus::StepTolerance);
        }
        self.stalled(cost_old).then_some(LmStatus::Stalled)
    }

    /// Records the cost before an accepted step; whether the window's steps have stalled.
    fn stalled(&mut self, cost_before: f64) -> bool {
        self.accepted.push_back(cost_before);
        if self.accepted.len() > STALL_WINDOW {
            self.accepted.pop_front();
        }
        let dof = self.r.len().saturating_sub(self.cols.len()).max(1) as f64;
        let s2 = self.cost / dof;
        self.accepted.len() == STALL_WINDOW
            && self
                .accepted
                .front()
                .is_some_and(|c0| c0 - self.cost < STALL_GAIN * s2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` residuals of one coordinate, constant (only the bookkeeping of a run is tested).
    struct Flat(usize);

    impl Residuals for Flat {
        fn n_res(&self) -> usize {
            self.0
        }
        fn eval(&self, _z: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
            out.fill(1.0);
            Ok(())
        }
    }

    /// Feeds `steps` accepted steps, each lowering the cost by `gain` residual variances;
    /// whether the run has stalled after each.
    fn stall_after(gain: f64, steps: usize) -> Vec<bool> {
        let obj = Flat(1001);
        let space = Space {
            lo: vec![f64::NEG_INFINITY],
            hi: vec![f64::INFINITY],
            typ: vec![1.0],
            log: vec![false],
        };
        let opts = LmOptions::default();
        let mut run = Run::start(&obj, &space, &[0.0], None, &[false], &opts).unwrap();
        // s^2 = cost / (n - p) = 1
        run.cost = 1000.0;
        (0..steps)
            .map(|_| {
                let before = run.cost;
                run.cost -= gain;
                run.stalled(before)
            })
            .collect()
    }

    #[test]
    fn a_crawl_stalls_after_the_window_and_a_descent_does_not() {
        let crawl = stall_after(0.1 * STALL_GAIN / STALL_WINDOW as f64, STALL_WINDOW + 2);
        assert!(crawl[..STALL_WINDOW - 1].iter().all(|s| !s), "{crawl:?}");
        assert!(crawl[STALL_WINDOW - 1..].iter().all(|s| *s), "{crawl:?}");
        let descent = stall_after(2.0 * STALL_GAIN / STALL_WINDOW as f64, 3 * STALL_WINDOW);
        assert!(descent.iter().all(|s| !s), "{descent:?}");
    }
}
