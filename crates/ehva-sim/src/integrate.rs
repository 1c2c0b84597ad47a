//! A small stiff ODE integrator for the drive: RODAS4, a 6-stage Rosenbrock method of order 4
//! with an embedded order-3 error estimate and a continuous (dense) output of order 3
//! (Hairer & Wanner, *Solving ODEs II*, section IV.7; coefficients of `rodas.f`, method 1).
//!
//! # Why a Rosenbrock method, and why our own
//! The chamber pressure is very stiff: near a fully open edge with a vanishing drop the
//! eigenvalue `-(E/V) dQ/dp` reaches 1e9-1e10 1/s, while the motion of interest is in the
//! kHz range. The method must be L-stable (so such modes are damped, not ringing), cheap per
//! step for a system of about 6-13 states, and must give dense output for locating mode
//! switches (valve seating, piston stop, ...) and for sampling the trace at 50 kHz.
//! RODAS4 is L-stable and stiffly accurate, needs one LU factorisation per step and no Newton
//! iteration (so no convergence failures to manage), and its embedded estimate and
//! interpolant come with the same stages.
//!
//! General-purpose crates (`diffsol`, `differential-equations`, ...) would bring a large
//! dependency tree (and build time) for what is here ~300 lines, and they expect one fixed
//! state vector per problem: the drive is hybrid, with per-mode right-hand sides, located
//! events and state resets (plastic impacts) between steps. Driving our own stepper one step
//! at a time keeps that logic in the drive, with fixed-size stack arrays (no allocation in the
//! step loop).
//!
//! # Error control
//! Per-component weights `sk_i = atol_i + rtol max(|y0_i|, |y1_i|)`; the step is accepted when
//! the RMS of `err_i / sk_i` is at most 1. Step size with the predictive (Gustafsson)
//! controller of `rodas.f`: safety 0.9, growth limited to 6x, shrink to 0.2x; no growth right
//! after a rejection.
//!
//! # Jacobian
//! Forward differences, one right-hand side per column, with increment
//! `sqrt(eps) max(|y_j|, scale_j)` where `scale_j` is the component's physical magnitude
//! (supplied by the system), so that components of very different units (m, Pa) are perturbed
//! sensibly. The explicit time derivative `df/dt` (the piecewise linear input) is supplied by
//! the system.
//!
//! # Forward sensitivities
//! [`Rodas4::keep_factor`] keeps the LU factorisation and the stage points of every accepted
//! step ([`Factor`]), and [`Factor::tangents`] takes the same step for a sensitivity with them
//! (the staggered direct method; see [`Factor`]). The nominal stages are the same code
//! (`stages` with the right-hand side as a closure), so the nominal arithmetic does not change.

/// Largest state dimension the stepper handles (the drive needs at most 13).
pub const NMAX: usize = 14;

/// A state vector (only the first `dim()` entries are used).
pub type Vector = [f64; NMAX];

type Matrix = [[f64; NMAX]; NMAX];

/// An ODE system `y' = f(t, y)` as the stepper sees it.
pub trait System {
    /// Number of states in use (<= [`NMAX`]).
    fn dim(&self) -> usize;
    /// `dy = f(t, y)`.
    fn rhs(&self, t: f64, y: &Vector, dy: &mut Vector);
    /// Explicit time derivative `ft = df/dt (t, y)` for the step starting at `t` (right
    /// derivative). `f0` is `f(t, y)`. Returns `false` (and may leave `ft` untouched) when the
    /// system does not depend on `t` explicitly there.
    fn rhs_t(&self, t: f64, y: &Vector, f0: &Vector, ft: &mut Vector) -> bool;
    /// Physical magnitude of component `i` (Jacobian increments).
    fn scale(&self, i: usize) -> f64;
}

/// Counters over a whole integration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SolverStats {
    /// Accepted steps.
    pub steps: usize,
    /// Rejected step attempts (error too large, singular matrix or non-finite stage).
    pub rejected: usize,
    /// Right-hand side evaluations (including those for the Jacobian).
    pub rhs_evals: usize,
    /// Jacobian evaluations.
    pub jacobians: usize,
}

/// Tolerances and step limits.
#[derive(Debug, Clone, Copy)]
pub struct Tolerance {
    pub rtol: f64,
    /// Absolute tolerance per component.
    pub atol: Vector,
    /// Largest step [s].
    pub h_max: f64,
    /// Smallest step before giving up [s].
    pub h_min: f64,
}

/// Why a step could not be taken.
#[derive(Debug, Clone, PartialEq)]
pub enum StepError {
    /// The step size fell below `h_min` (too stiff or discontinuous for the tolerance).
    StepTooSmall { t: f64, h: f64 },
    /// The right-hand side gave non-finite values even for tiny steps.
    NonFinite { t: f64 },
}

/// One accepted step with its continuous extension.
#[derive(Debug, Clone)]
pub struct Step {
    pub t0: f64,
    pub t1: f64,
    n: usize,
    y0: Vector,
    pub y1: Vector,
    d2: Vector,
    d3: Vector,
}

impl Step {
    /// Component `i` of the dense output at `t` in `[t0, t1]`:
    /// `y(s) = (1-s) y0 + s (y1 + (1-s)(d2 + s d3))`, `s = (t - t0)/(t1 - t0)`.
    #[inline]
    pub fn eval_one(&self, t: f64, i: usize) -> f64 {
        let s = (t - self.t0) / (self.t1 - self.t0);
        let s1 = 1.0 - s;
        self.y0[i] * s1 + s * (self.y1[i] + s1 * (self.d2[i] + s * self.d3[i]))
    }

    /// The whole dense state at `t` (exact end points at `t0` and `t1`).
    #[allow(clippy::needless_range_loop)]
    pub fn eval(&self, t: f64, out: &mut Vector) {
        if t == self.t1 {
            *out = self.y1;
            return;
        }
        if t == self.t0 {
            *out = self.y0;
            return;
        }
        let s = (t - self.t0) / (self.t1 - self.t0);
        let s1 = 1.0 - s;
        for i in 0..self.n {
            out[i] = self.y0[i] * s1 + s * (self.y1[i] + s1 * (self.d2[i] + s * self.d3[i]));
        }
    }
}

/// What an accepted step leaves for a tangent (forward-sensitivity) integration: the LU
/// factorisation of `E = I/(h gamma) - J`, and the stage points `Y_i` with the right-hand side
/// `f(t_i, Y_i)` there (stage 1: the step's start and `f0`).
///
/// # The staggered tangent step
/// A sensitivity `s = dy/dtheta` obeys `s' = f_y s + f_theta`. [`Factor::tangents`] runs the
/// RODAS4 recurrences of the accepted step on it with the *same* factorisation (no new LU):
/// stage `i` needs `f_y(t_i, Y_i) S_i + f_theta(t_i, Y_i)` at the tangent stage point
/// `S_i = s + sum_j a_ij sigma_j`, which one right-hand side of the perturbed system gives,
/// `(f_{theta + eps}(t_i, Y_i + eps S_i) - f(t_i, Y_i)) / eps`, and likewise the explicit-`t`
/// term from `rhs_t`. The exact derivative of the discrete step would also carry the terms
/// `(dJ/dtheta) k_i` of the frozen Jacobian; without them the tangent is a W-method of the
/// sensitivity equations on the nominal step sequence (its accuracy against finite differences
/// is measured in the drive's tests, `drive/sens.rs`).
#[derive(Debug, Clone)]
pub struct Factor {
    lu: Matrix,
    piv: [usize; NMAX],
    n: usize,
    t: f64,
    t1: f64,
    h: f64,
    has_t: bool,
    ft: Vector,
    ys: [Vector; 6],
    fs: [Vector; 6],
}

impl Default for Factor {
    fn default() -> Self {
        Factor {
            lu: [[0.0; NMAX]; NMAX],
            piv: [0; NMAX],
            n: 0,
            t: 0.0,
            t1: 0.0,
            h: 0.0,
            has_t: false,
            ft: [0.0; NMAX],
            ys: [[0.0; NMAX]; 6],
            fs: [[0.0; NMAX]; 6],
        }
    }
}

/// One direction of a batched tangent step ([`Factor::tangents`]): the system built at
/// `theta + eps` in that direction, the increment `eps`, and the sensitivity `s0` at the
/// step's start.
pub struct TangentDir<'a, S> {
    pub sys: S,
    pub eps: f64,
    pub s0: &'a Vector,
}

impl Factor {
    /// The tangent steps of every direction in `dirs`, as dense outputs over the step
    /// (`y0 = s0`, `y1` = the sensitivity at its end). Per direction 6 right-hand sides of its
    /// perturbed system (7 with an explicit time dependence) and 6 solves; the solves of all
    /// directions go in lockstep ([`lu_solve_many`]), each with exactly the arithmetic it
    /// would have alone.
    pub fn tangents<S: System>(&self, dirs: &[TangentDir<'_, S>]) -> Vec<Step> {
        let n = self.n;
        // stage 1 by hand: its perturbed right-hand side also serves the explicit-t term
        let firsts: Vec<(Vector, Vector)> = dirs.iter().map(|d| self.first_stage(d)).collect();
        let starts: Vec<StageStart> = dirs
            .iter()
            .zip(&firsts)
            .map(|(d, (df0, dft))| StageStart {
                y: d.s0,
                f0: df0,
                ft: dft,
            })
            .collect();
        let mut out = vec![Stages::default(); dirs.len()];
        let (t, t1) = (self.t, self.t1);
        let step = StageMatrix {
            lu: &self.lu,
            piv: &self.piv,
            n,
            t,
            t1,
            h: self.h,
            has_t: self.has_t,
        };
        stages(&step, &starts, &mut out, |m, i, ti, si, o| {
            let d = &dirs[m];
            let mut yp = [0.0; NMAX];
            let mut fp = [0.0; NMAX];
            for k in 0..n {
                yp[k] = self.ys[i][k] + d.eps * si[k];
            }
            d.sys.rhs(ti, &yp, &mut fp);
            let inv_eps = 1.0 / d.eps;
            for k in 0..n {
                o[k] = (fp[k] - self.fs[i][k]) * inv_eps;
            }
        });
        out.iter()
            .zip(dirs)
            .map(|(st, d)| {
                let (d2, d3) = st.dense(n);
                Step {
                    t0: t,
                    t1,
                    n,
                    y0: *d.s0,
                    y1: st.y1,
                    d2,
                    d3,
                }
            })
            .collect()
    }

    /// The directional difference of `f` at the step's start, and that of the explicit time
    /// derivative (zero without one).
    #[allow(clippy::needless_range_loop)] // the index form mirrors the stage formulas
    fn first_stage<S: System>(&self, d: &TangentDir<'_, S>) -> (Vector, Vector) {
        let n = self.n;
        let inv_eps = 1.0 / d.eps;
        let mut yp = [0.0; NMAX];
        let mut f0p = [0.0; NMAX];
        for k in 0..n {
            yp[k] = self.ys[0][k] + d.eps * d.s0[k];
        }
        d.sys.rhs(self.t, &yp, &mut f0p);
        let mut df0 = [0.0; NMAX];
        for k in 0..n {
            df0[k] = (f0p[k] - self.fs[0][k]) * inv_eps;
        }
        let mut dft = [0.0; NMAX];
        let mut ftp = [0.0; NMAX];
        if self.has_t && d.sys.rhs_t(self.t, &yp, &f0p, &mut ftp) {
            for k in 0..n {
                dft[k] = (ftp[k] - self.ft[k]) * inv_eps;
            }
        }
        (df0, dft)
    }
}

// RODAS4 coefficients (rodas.f, ROCOE method 1; the same as OrdinaryDiffEq's Rodas4Tableau).
const GAMMA: f64 = 0.25;
const C2: f64 = 0.386;
const C3: f64 = 0.21;
const C4: f64 = 0.63;
const D1: f64 = 0.25;
const D2: f64 = -0.1043;
const D3: f64 = 0.1035;
const D4: f64 = -0.036_200_000_000_000_23;
const A21: f64 = 1.544;
const A31: f64 = 0.946_678_528_081_582_6;
const A32: f64 = 0.255_701_169_898_328_4;
const A41: f64 = 3.314_825_187_068_521;
const A42: f64 = 2.896_124_015_972_201;
const A43: f64 = 0.998_641_913_997_781_7;
const A51: f64 = 1.221_224_509_226_641;
const A52: f64 = 6.019_134_481_288_629;
const A53: f64 = 12.537_083_329_320_87;
const A54: f64 = -0.687_886_036_105_895;
const CC21: f64 = -5.6688;
const CC31: f64 = -2.430_093_356_833_875;
const CC32: f64 = -0.206_359_915_709_191_5;
const CC41: f64 = -0.107_352_905_815_137_5;
const CC42: f64 = -9.594_562_251_023_355;
const CC43: f64 = -20.470_286_148_096_16;
const CC51: f64 = 7.496_443_313_967_647;
const CC52: f64 = -10.246_804_314_643_52;
const CC53: f64 = -33.999_903_528_199_05;
const CC54: f64 = 11.708_908_932_061_6;
const CC61: f64 = 8.083_246_795_921_522;
const CC62: f64 = -7.981_132_988_064_893;
const CC63: f64 = -31.521_594_328_743_71;
const CC64: f64 = 16.319_305_431_231_36;
const CC65: f64 = -6.058_818_238_834_054;
const H21: f64 = 10.126_235_083_445_86;
const H22: f64 = -7.487_995_877_610_167;
const H23: f64 = -34.800_918_615_557_47;
const H24: f64 = -7.992_771_707_568_823;
const H25: f64 = 1.025_137_723_295_662;
const H31: f64 = -0.676_280_339_280_125_3;
const H32: f64 = 6.087_714_651_680_015;
const H33: f64 = 16.430_843_208_924_78;
const H34: f64 = 24.767_225_114_183_86;
const H35: f64 = -6.594_389_125_716_872;

const SAFE: f64 = 0.9;
/// Bounds of h_new / h.
const FAC_MIN: f64 = 0.2;
const FAC_MAX: f64 = 6.0;

/// The RODAS4 stepper: holds the step-size controller state and the counters.
#[derive(Debug, Clone)]
pub struct Rodas4 {
    /// Proposed size of the next step.
    pub h: f64,
    pub stats: SolverStats,
    h_acc: f64,
    err_acc: f64,
    /// Whether the controller has a previous accepted step to predict from.
    have_history: bool,
    /// The factorisation and stage points of the last accepted step, kept only when a tangent
    /// (sensitivity) integration asked for them ([`Rodas4::keep_factor`]).
    factor: Option<Box<Factor>>,
}

impl Rodas4 {
    pub fn new(h_init: f64) -> Self {
        Rodas4 {
            h: h_init,
            stats: SolverStats::default(),
            h_acc: 0.0,
            err_acc: 0.0,
            have_history: false,
            factor: None,
        }
    }

    /// Keep the factorisation and stage points of every accepted step from now on, for
    /// [`Factor::tangents`].
    pub fn keep_factor(&mut self) {
        if self.factor.is_none() {
            self.factor = Some(Box::default());
        }
    }

    /// What the last accepted step left for a tangent integration (after
    /// [`Rodas4::keep_factor`]).
    pub fn factor(&self) -> Option<&Factor> {
        self.factor.as_deref()
    }

    /// Forget the controller history (after a state reset at an event); keeps `h`.
    pub fn restart(&mut self) {
        self.have_history = false;
    }

    /// Takes one accepted step from `(t, y)`, never beyond `t_limit` (lands on it exactly when
    /// it is reached). Rejected attempts are retried with smaller steps.
    pub fn step<S: System>(
        &mut self,
        sys: &S,
        t: f64,
        y: &Vector,
        t_limit: f64,
        tol: &Tolerance,
    ) -> Result<Step, StepError> {
        let n = sys.dim();
        let mut f0 = [0.0; NMAX];
        sys.rhs(t, y, &mut f0);
        self.stats.rhs_evals += 1;

        // Jacobian by forward differences.
        let mut jac: Matrix = [[0.0; NMAX]; NMAX];
        let mut yp = *y;
        let mut fp = [0.0; NMAX];
        let sq_eps = f64::EPSILON.sqrt();
        for j in 0..n {
            let yj = y[j];
            let del = sq_eps * yj.abs().max(sys.scale(j));
            yp[j] = yj + del;
            let del = yp[j] - yj; // exactly representable increment
            sys.rhs(t, &yp, &mut fp);
            for i in 0..n {
                jac[i][j] = (fp[i] - f0[i]) / del;
            }
            yp[j] = yj;
        }
        self.stats.rhs_evals += n;
        self.stats.jacobians += 1;

        let mut ft = [0.0; NMAX];
        let has_t = sys.rhs_t(t, y, &f0, &mut ft);
        if has_t {
            self.stats.rhs_evals += 1;
        }

        let mut rejected_last = false;
        loop {
            let remaining = t_limit - t;
            let mut h = self.h.min(tol.h_max);
            let mut t1 = t + h;
            // Land on t_limit exactly; stretch by up to 10 % rather than leave a sliver.
            if h >= remaining || (t + 1.1 * h >= t_limit && remaining <= tol.h_max) {
                h = remaining;
                t1 = t_limit;
            }
            if h.is_nan() || h < tol.h_min {
                return Err(StepError::StepTooSmall { t, h });
            }

            match self.attempt(sys, t, t1, h, y, &f0, &jac, has_t, &ft, tol) {
                Attempt::Accepted { step, err } => {
                    self.stats.steps += 1;
                    let mut fac = (err.powf(0.25) / SAFE).clamp(1.0 / FAC_MAX, 1.0 / FAC_MIN);
                    if self.have_history {
                        let gus = (self.h_acc / h) * (err * err / self.err_acc).powf(0.25) / SAFE;
                        fac = fac.max(gus.clamp(1.0 / FAC_MAX, 1.0 / FAC_MIN));
                    }
                    self.h_acc = h;
                    self.err_acc = err.max(1e-2);
                    self.have_history = true;
                    let mut h_new = h / fac;
                    if rejected_last {
                        h_new = h_new.min(h);
                    }
                    // A step shortened to land on t_limit says little about the next one.
                    if t1 == t_limit && h < self.h {
                        h_new = h_new.max(self.h);
                    }
                    self.h = h_new.min(tol.h_max);
                    return Ok(step);
                }
                Attempt::Rejected { err } => {
                    self.stats.rejected += 1;
                    rejected_last = true;
                    let fac = (err.powf(0.25) / SAFE).clamp(1.0 / FAC_MAX, 1.0 / FAC_MIN);
                    self.h = h / fac;
                }
                Attempt::Failed => {
                    self.stats.rejected += 1;
                    rejected_last = true;
                    self.h = 0.1 * h;
                    if self.h.is_nan() || self.h < tol.h_min {
                        return Err(StepError::NonFinite { t });
                    }
                }
            }
        }
    }

    /// One attempt of a step of size `h` from `(t, y)` to `t1`: the iteration matrix, the six
    /// stages, the error estimate, and for an accepted step its dense output.
    #[allow(clippy::too_many_arguments)]
    fn attempt<S: System>(
        &mut self,
        sys: &S,
        t: f64,
        t1: f64,
        h: f64,
        y: &Vector,
        f0: &Vector,
        jac: &Matrix,
        has_t: bool,
        ft: &Vector,
        tol: &Tolerance,
    ) -> Attempt {
        let n = sys.dim();
        let Some((lu, piv)) = iteration_matrix(jac, h, n) else {
            return Attempt::Failed;
        };
        let start = StageStart { y, f0, ft };
        let mut sts = [Stages::default()];
        let step = StageMatrix {
            lu: &lu,
            piv: &piv,
            n,
            t,
            t1,
            h,
            has_t,
        };
        let one = std::slice::from_ref(&start);
        match self.factor.as_deref_mut() {
            None => stages(&step, one, &mut sts, |_, _, ti, ys, fs| sys.rhs(ti, ys, fs)),
            Some(keep) => stages(&step, one, &mut sts, |_, i, ti, ys, fs| {
                sys.rhs(ti, ys, fs);
                keep.ys[i] = *ys;
                keep.fs[i] = *fs;
            }),
        }
        let [st] = sts;
        self.stats.rhs_evals += 5;
        let err = error_norm(tol, y, &st.y1, &st.k[5], n);
        if !err.is_finite() {
            return Attempt::Failed;
        }
        if err > 1.0 {
            return Attempt::Rejected { err };
        }
        if let Some(keep) = self.factor.as_deref_mut() {
            keep.lu = lu;
            keep.piv = piv;
            keep.n = n;
            keep.t = t;
            keep.t1 = t1;
            keep.h = h;
            keep.has_t = has_t;
            keep.ft = *ft;
            keep.ys[0] = *y;
            keep.fs[0] = *f0;
        }
        let (d2, d3) = st.dense(n);
        Attempt::Accepted {
            step: Step {
                t0: t,
                t1,
                n,
                y0: *y,
                y1: st.y1,
                d2,
                d3,
            },
            err,
        }
    }
}

/// `E = I/(h gamma) - J`, LU-factored with its pivots; `None` when it is singular.
fn iteration_matrix(jac: &Matrix, h: f64, n: usize) -> Option<(Matrix, [usize; NMAX])> {
    let mut lu: Matrix = [[0.0; NMAX]; NMAX];
    let fac = 1.0 / (h * GAMMA);
    for i in 0..n {
        for j in 0..n {
            lu[i][j] = -jac[i][j];
        }
        lu[i][i] += fac;
    }
    let mut piv = [0usize; NMAX];
    lu_factor(&mut lu, &mut piv, n).then_some((lu, piv))
}

/// The stage increments of one attempt and the solution at its end.
#[derive(Clone, Default)]
struct Stages {
    /// `k[0..5]`: the stage increments; `k[5]`, the correction of the embedded solution, is
    /// the error estimate.
    k: [Vector; 6],
    y1: Vector,
}

impl Stages {
    /// Dense-output coefficients of an accepted step.
    fn dense(&self, n: usize) -> (Vector, Vector) {
        let [k1, k2, k3, k4, k5, _] = &self.k;
        let mut d2 = [0.0; NMAX];
        let mut d3 = [0.0; NMAX];
        for i in 0..n {
            d2[i] = H21 * k1[i] + H22 * k2[i] + H23 * k3[i] + H24 * k4[i] + H25 * k5[i];
            d3[i] = H31 * k1[i] + H32 * k2[i] + H33 * k3[i] + H34 * k4[i] + H35 * k5[i];
        }
        (d2, d3)
    }
}

/// What every recurrence of one step's stages shares: the factored iteration matrix with its
/// pivots, the dimension, the step `(t, t1, h)` and whether the system depends on `t`.
#[derive(Clone, Copy)]
struct StageMatrix<'a> {
    lu: &'a Matrix,
    piv: &'a [usize; NMAX],
    n: usize,
    t: f64,
    t1: f64,
    h: f64,
    has_t: bool,
}

/// Where one recurrence of a batch starts: the state, `f` there and the explicit time
/// derivative (read only when `has_t`).
struct StageStart<'a> {
    y: &'a Vector,
    f0: &'a Vector,
    ft: &'a Vector,
}

/// The six RODAS4 stages over `(t, t1, h)` with the factored iteration matrix, for each
/// start in `starts` (into `out`, one per start): the nominal step is a batch of one, the
/// tangent steps of all directions one batch. `eval(m, i, t_i, Y_i, out)` gives start `m`'s
/// right-hand side at stage point `i` (1..=5, 0-based: stages 2..6; 5 evaluations each).
/// Every stage's solves run in lockstep; each recurrence sees the arithmetic it would alone.
#[allow(clippy::needless_range_loop)]
fn stages<F: FnMut(usize, usize, f64, &Vector, &mut Vector)>(
    step: &StageMatrix,
    starts: &[StageStart],
    out: &mut [Stages],
    mut eval: F,
) {
    let StageMatrix {
        lu,
        piv,
        n,
        t,
        t1,
        h,
        has_t,
    } = *step;
    let inv_h = 1.0 / h;
    let tt = |d: f64, ft: &Vector, i: usize| if has_t { h * d * ft[i] } else { 0.0 };
    let mut ys = [0.0; NMAX];
    let mut fs = [0.0; NMAX];
    let solve = |out: &mut [Stages], s: usize| {
        if out.len() == 1 {
            lu_solve(lu, piv, &mut out[0].k[s], n);
        } else {
            lu_solve_many(lu, piv, n, out, |o| &mut o.k[s]);
        }
    };

    // Stage 1
    for (s, o) in starts.iter().zip(out.iter_mut()) {
        for i in 0..n {
            o.k[0][i] = s.f0[i] + tt(D1, s.ft, i);
        }
    }
    solve(out, 0);
    // Stage 2
    for (m, (s, o)) in starts.iter().zip(out.iter_mut()).enumerate() {
        let [k1, k2, ..] = &mut o.k;
        for i in 0..n {
            ys[i] = s.y[i] + A21 * k1[i];
        }
        eval(m, 1, t + C2 * h, &ys, &mut fs);
        for i in 0..n {
            k2[i] = fs[i] + inv_h * CC21 * k1[i] + tt(D2, s.ft, i);
        }
    }
    solve(out, 1);
    // Stage 3
    for (m, (s, o)) in starts.iter().zip(out.iter_mut()).enumerate() {
        let [k1, k2, k3, ..] = &mut o.k;
        for i in 0..n {
            ys[i] = s.y[i] + A31 * k1[i] + A32 * k2[i];
        }
        eval(m, 2, t + C3 * h, &ys, &mut fs);
        for i in 0..n {
            k3[i] = fs[i] + inv_h * (CC31 * k1[i] + CC32 * k2[i]) + tt(D3, s.ft, i);
        }
    }
    solve(out, 2);
    // Stage 4
    for (m, (s, o)) in starts.iter().zip(out.iter_mut()).enumerate() {
        let [k1, k2, k3, k4, ..] = &mut o.k;
        for i in 0..n {
            ys[i] = s.y[i] + A41 * k1[i] + A42 * k2[i] + A43 * k3[i];
        }
        eval(m, 3, t + C4 * h, &ys, &mut fs);
        for i in 0..n {
            k4[i] = fs[i] + inv_h * (CC41 * k1[i] + CC42 * k2[i] + CC43 * k3[i]) + tt(D4, s.ft, i);
        }
    }
    solve(out, 3);
    // Stage 5 (at t + h; d5 = 0); its stage point waits in y1 for the embedded solution
    for (m, (s, o)) in starts.iter().zip(out.iter_mut()).enumerate() {
        let [k1, k2, k3, k4, k5, _] = &mut o.k;
        for i in 0..n {
            o.y1[i] = s.y[i] + A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i];
        }
        eval(m, 4, t1, &o.y1, &mut fs);
        for i in 0..n {
            k5[i] = fs[i] + inv_h * (CC51 * k1[i] + CC52 * k2[i] + CC53 * k3[i] + CC54 * k4[i]);
        }
    }
    solve(out, 4);
    // Embedded (order 3) solution, then stage 6: its correction is the error estimate.
    for (m, o) in out.iter_mut().enumerate() {
        let [k1, k2, k3, k4, k5, k6] = &mut o.k;
        for i in 0..n {
            o.y1[i] += k5[i];
        }
        eval(m, 5, t1, &o.y1, &mut fs);
        for i in 0..n {
            k6[i] = fs[i]
                + inv_h
                    * (CC61 * k1[i] + CC62 * k2[i] + CC63 * k3[i] + CC64 * k4[i] + CC65 * k5[i]);
        }
    }
    solve(out, 5);
    for o in out.iter_mut() {
        for i in 0..n {
            o.y1[i] += o.k[5][i];
        }
    }
}

/// RMS of the error estimate `k6` scaled by `atol + rtol max(|y|, |y1|)`.
fn error_norm(tol: &Tolerance, y: &Vector, y1: &Vector, k6: &Vector, n: usize) -> f64 {
    let mut sum = 0.0;
    for i in 0..n {
        let sk = tol.atol[i] + tol.rtol * y[i].abs().max(y1[i].abs());
        let e = k6[i] / sk;
        sum += e * e;
    }
    (sum / n as f64).sqrt()
}

// A transient return value on the stack: boxing the step would allocate on every step.
#[allow(clippy::large_enum_variant)]
enum Attempt {
    Accepted { step: Step, err: f64 },
    Rejected { err: f64 },
    Failed,
}

/// In-place LU factorisation with partial pivoting of the leading `n x n` block.
/// Returns false when the matrix is singular (or not finite).
#[allow(clippy::needless_range_loop)] // the index form mirrors the textbook kernel
fn lu_factor(a: &mut Matrix, piv: &mut [usize; NMAX], n: usize) -> bool {
    for k in 0..n {
        let mut p = k;
        let mut best = a[k][k].abs();
        for (i, row) in a.iter().enumerate().take(n).skip(k + 1) {
            let v = row[k].abs();
            if v > best {
                best = v;
                p = i;
            }
        }
        if !best.is_finite() || best <= 0.0 {
            return false;
        }
        piv[k] = p;
        if p != k {
            a.swap(p, k);
        }
        let inv = 1.0 / a[k][k];
        for i in k + 1..n {
            let l = a[i][k] * inv;
            a[i][k] = l;
            if l != 0.0 {
                for j in k + 1..n {
                    a[i][j] -= l * a[k][j];
                }
            }
        }
    }
    true
}

/// Solves `LU x = b` in place (b -> x) with the pivots of [`lu_factor`].
fn lu_solve(a: &Matrix, piv: &[usize; NMAX], b: &mut Vector, n: usize) {
    assert!(n <= NMAX);
    for (k, &p) in piv.iter().enumerate().take(n) {
        b.swap(k, p);
    }
    for i in 0..n {
        let mut s = b[i];
        for (aij, bj) in a[i][..i].iter().zip(&b[..i]) {
            s -= aij * bj;
        }
        b[i] = s;
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for (aij, bj) in a[i][i + 1..n].iter().zip(&b[i + 1..n]) {
            s -= aij * bj;
        }
        b[i] = s / a[i][i];
    }
}

/// Right-hand sides [`lu_solve_many`] carries side by side.
const LANES: usize = 4;

/// [`lu_solve`] for the vector `vec(item)` of every item, `LANES` at a time side by side: each
/// sees the same operations in the same order as alone (the same bits), while their
/// independent substitution chains overlap instead of waiting on each other.
#[allow(clippy::needless_range_loop)] // the index form mirrors lu_solve's kernel
fn lu_solve_many<T>(
    a: &Matrix,
    piv: &[usize; NMAX],
    n: usize,
    items: &mut [T],
    vec: impl Fn(&mut T) -> &mut Vector,
) {
    assert!(n <= NMAX);
    for chunk in items.chunks_mut(LANES) {
        // x[i][m]: component i of the chunk's m-th vector (unused lanes stay zero)
        let mut x = [[0.0; LANES]; NMAX];
        for (m, it) in chunk.iter_mut().enumerate() {
            let b = vec(it);
            for k in 0..n {
                b.swap(k, piv[k]);
            }
            for k in 0..n {
                x[k][m] = b[k];
            }
        }
        for i in 0..n {
            for j in 0..i {
                let (l, xj) = (a[i][j], x[j]);
                for m in 0..LANES {
                    x[i][m] -= l * xj[m];
                }
            }
        }
        for i in (0..n).rev() {
            for j in i + 1..n {
                let (u, xj) = (a[i][j], x[j]);
                for m in 0..LANES {
                    x[i][m] -= u * xj[m];
                }
            }
            let d = a[i][i];
            for m in 0..LANES {
                x[i][m] /= d;
            }
        }
        for (m, it) in chunk.iter_mut().enumerate() {
            let b = vec(it);
            for k in 0..n {
                b[k] = x[k][m];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn side_by_side_solves_give_each_right_hand_side_the_bits_it_gets_alone() {
        // a non-symmetric, pivoting 7x7 system and 6 right-hand sides (two LANES chunks)
        let n = 7;
        let mut a: Matrix = [[0.0; NMAX]; NMAX];
        for (i, row) in a.iter_mut().take(n).enumerate() {
            for (j, x) in row.iter_mut().take(n).enumerate() {
                *x = ((i * 7 + j * 3) % 11) as f64 / 3.0 - 1.1 + if i == j { 0.3 } else { 0.0 };
            }
        }
        let mut piv = [0usize; NMAX];
        assert!(lu_factor(&mut a, &mut piv, n));
        assert!(
            piv[..n].iter().enumerate().any(|(k, &p)| p != k),
            "no pivoting: {piv:?}"
        );
        let rhs: Vec<Vector> = (0..6)
            .map(|m| {
                let mut b = [0.0; NMAX];
                for (k, x) in b.iter_mut().take(n).enumerate() {
                    *x = ((m + 1) as f64 * 0.37 + k as f64).sin();
                }
                b
            })
            .collect();
        let alone: Vec<Vector> = rhs
            .iter()
            .map(|b| {
                let mut x = *b;
                lu_solve(&a, &piv, &mut x, n);
                x
            })
            .collect();
        let mut together = rhs.clone();
        lu_solve_many(&a, &piv, n, &mut together, |b| b);
        assert_eq!(alone, together);
    }

    /// Prothero-Robinson: y' = lam (y - g(t)) + g'(t), y = g(t) = sin(t); plus a mild
    /// nonlinear oscillator component to exercise coupling.
    struct Pr {
        lam: f64,
    }
    impl System for Pr {
        fn dim(&self) -> usize {
            3
        }
        fn rhs(&self, t: f64, y: &Vector, dy: &mut Vector) {
            dy[0] = self.lam * (y[0] - t.sin()) + t.cos();
            // harmonic oscillator (energy-conserving), exact solution cos/sin
            dy[1] = y[2];
            dy[2] = -y[1];
        }
        fn rhs_t(&self, t: f64, _y: &Vector, _f0: &Vector, ft: &mut Vector) -> bool {
            ft[0] = -self.lam * t.cos() - t.sin();
            ft[1] = 0.0;
            ft[2] = 0.0;
            true
        }
        fn scale(&self, _i: usize) -> f64 {
            1.0
        }
    }

    fn run_fixed(sys: &Pr, h: f64, t_end: f64) -> Vector {
        // Fixed steps: loose tolerance so every step is accepted, h_max = h.
        let tol = Tolerance {
            rtol: 1e3,
            atol: [1e3; NMAX],
            h_max: h,
            h_min: 1e-14,
        };
        let mut st = Rodas4::new(h);
        let mut t = 0.0;
        let mut y = [0.0; NMAX];
        y[1] = 1.0;
        while t < t_end {
            let s = st.step(sys, t, &y, t_end, &tol).unwrap();
            t = s.t1;
            y = s.y1;
            st.h = h;
        }
        y
    }

    #[test]
    fn fourth_order_on_nonstiff_oscillator() {
        let sys = Pr { lam: -1.0 };
        let e = |h: f64| {
            let y = run_fixed(&sys, h, 2.0);
            ((y[1] - 2f64.cos()).powi(2) + (y[2] + 2f64.sin()).powi(2)).sqrt()
        };
        let (e1, e2) = (e(0.1), e(0.05));
        let order = (e1 / e2).log2();
        assert!(
            order > 3.7 && order < 4.5,
            "observed order {order} ({e1} {e2})"
        );
    }

    #[test]
    fn dense_output_is_third_order() {
        let sys = Pr { lam: -1.0 };
        let e = |h: f64| {
            let tol = Tolerance {
                rtol: 1e3,
                atol: [1e3; NMAX],
                h_max: h,
                h_min: 1e-14,
            };
            let mut st = Rodas4::new(h);
            let mut y = [0.0; NMAX];
            y[1] = 1.0;
            let s = st.step(&sys, 0.0, &y, 10.0, &tol).unwrap();
            let mut worst: f64 = 0.0;
            for k in 1..10 {
                let tm = s.t1 * k as f64 / 10.0;
                worst = worst.max((s.eval_one(tm, 1) - tm.cos()).abs());
            }
            worst
        };
        let (e1, e2) = (e(0.2), e(0.1));
        let order = (e1 / e2).log2();
        assert!(order > 3.5, "dense local order {order} ({e1} {e2})");
    }

    #[test]
    fn stiff_component_is_damped_and_accurate() {
        // lam = -1e10 with steps of 0.1: L-stability keeps y0 on sin(t) to high accuracy.
        let sys = Pr { lam: -1e10 };
        let y = run_fixed(&sys, 0.1, 2.0);
        assert!((y[0] - 2f64.sin()).abs() < 1e-9, "{}", y[0] - 2f64.sin());
    }

    #[test]
    fn adaptive_meets_tolerance_and_dense_output_is_accurate() {
        let sys = Pr { lam: -1e6 };
        // The interpolant is of order 3 (local error O(h^4)) against the step's O(h^5): between
        // steps the error is larger than at the step ends (about 1.35 rtol^0.75 here).
        for rtol in [1e-4, 1e-6, 1e-8] {
            let tol = Tolerance {
                rtol,
                atol: [rtol; NMAX],
                h_max: 1.0,
                h_min: 1e-14,
            };
            let mut st = Rodas4::new(1e-6);
            let mut t = 0.0;
            let mut y = [0.0; NMAX];
            y[1] = 1.0;
            let mut worst_dense: f64 = 0.0;
            while t < 5.0 {
                let s = st.step(&sys, t, &y, 5.0, &tol).unwrap();
                for k in 1..4 {
                    let tm = s.t0 + (s.t1 - s.t0) * k as f64 / 4.0;
                    worst_dense = worst_dense.max((s.eval_one(tm, 1) - tm.cos()).abs());
                    worst_dense = worst_dense.max((s.eval_one(tm, 0) - tm.sin()).abs());
                }
                t = s.t1;
                y = s.y1;
            }
            assert_eq!(t, 5.0);
            let err = (y[1] - 5f64.cos()).abs().max((y[0] - 5f64.sin()).abs());
            assert!(err < 20.0 * rtol, "rtol {rtol}: end error {err}");
            assert!(
                worst_dense < 3.0 * rtol.powf(0.75),
                "rtol {rtol}: dense error {worst_dense}"
            );
            assert!(st.stats.steps > 5 && st.stats.jacobians == st.stats.steps);
        }
    }

    #[test]
    fn lu_solves_pivoted_system() {
        let mut a: Matrix = [[0.0; NMAX]; NMAX];
        a[0] = {
            let mut r = [0.0; NMAX];
            r[0] = 0.0;
            r[1] = 2.0;
            r[2] = 1.0;
            r
        };
        a[1][0] = 1.0;
        a[1][1] = 1.0;
        a[2][0] = 3.0;
        a[2][2] = 4.0;
        let orig = a;
        let mut piv = [0; NMAX];
        assert!(lu_factor(&mut a, &mut piv, 3));
        let mut b = [0.0; NMAX];
        b[0] = 1.0;
        b[1] = 2.0;
        b[2] = 3.0;
        let rhs = b;
        lu_solve(&a, &piv, &mut b, 3);
        for i in 0..3 {
            let r: f64 = (0..3).map(|j| orig[i][j] * b[j]).sum();
            assert!((r - rhs[i]).abs() < 1e-12);
        }
        let mut sing: Matrix = [[0.0; NMAX]; NMAX];
        sing[0][0] = 1.0;
        assert!(!lu_factor(&mut sing, &mut piv, 2));
    }
}
