//! Finite-difference Jacobians in the internal coordinates, one column per rayon task, and
//! the seam for a problem's own Jacobian.
//!
//! [`jacobian`] first asks the problem for its analytic Jacobian ([`crate::problem::Problem::jacobian`],
//! e.g. from forward sensitivities; chained to the internal coordinates by
//! [`crate::problem::Objective`]) when [`FdOptions::analytic`] is set, and falls back to
//! finite differences when the problem has none or its evaluation fails (the checked
//! fallback: a wrong-sized or non-finite analytic Jacobian is an error, never used).
//!
//! Step for coordinate `j`: `h = rel * max(|z_j|, typ_j)` (linear) or `h = rel` (log, i.e. a
//! relative step of the external value), rounded so that `z_j + h` is exact in floating
//! point. `rel` defaults to `eps^(1/3) ~ 6e-6` for central differences (truncation `O(h^2)`
//! balanced against rounding `eps/h`) and `eps^(1/2) ~ 1.5e-8` for forward ones. Models with
//! their own numerical noise (adaptive ODE solvers) need a larger `rel_step`, above that noise.
//!
//! Steps never leave the box: near a bound, central differences become the second-order
//! one-sided stencil `(-3 f(z) + 4 f(z+h) - f(z+2h)) / 2h` pointing inwards; a failed
//! evaluation falls back to the next stencil before the column is declared failed.

use crate::error::EvalError;
use crate::params::Space;
use crate::problem::Residuals;
use nalgebra::DMatrix;
use rayon::prelude::*;
use serde::Serialize;

/// Finite-difference scheme.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FdScheme {
    /// `n` extra evaluations per Jacobian, error `O(h)`.
    Forward,
    /// `2n` extra evaluations per Jacobian, error `O(h^2)`.
    Central,
}

/// Finite-difference options.
#[derive(Debug, Clone, PartialEq)]
pub struct FdOptions {
    pub scheme: FdScheme,
    /// Relative step; `None` = `eps^(1/3)` (central) or `eps^(1/2)` (forward).
    pub rel_step: Option<f64>,
    /// Use the problem's own Jacobian where it has one (finite differences otherwise);
    /// `false` forces finite differences.
    pub analytic: bool,
}

impl Default for FdOptions {
    fn default() -> Self {
        FdOptions {
            scheme: FdScheme::Central,
            rel_step: None,
            analytic: true,
        }
    }
}

impl FdOptions {
    pub(crate) fn rel(&self) -> f64 {
        self.rel_step.unwrap_or(match self.scheme {
            FdScheme::Central => f64::EPSILON.cbrt(),
            FdScheme::Forward => f64::EPSILON.sqrt(),
        })
    }
}

/// A Jacobian `n_res x cols.len()` and the residual evaluations it took.
pub(crate) struct Jacobian {
    pub matrix: DMatrix<f64>,
    pub evaluations: usize,
}

#[derive(Clone, Copy)]
enum Stencil {
    Central(f64),
    Forward3(f64),
    Backward3(f64),
    Forward1(f64),
    Backward1(f64),
}

/// Jacobian columns `cols` at `z` (`r0` = residuals at `z`).
pub(crate) fn jacobian(
    obj: &dyn Residuals,
    space: &Space,
    z: &[f64],
    r0: &[f64],
    cols: &[usize],
    opts: &FdOptions,
) -> Result<Jacobian, EvalError> {
    if opts.analytic {
        if let Some(Ok(matrix)) = obj.jacobian(z, r0, cols) {
            // one evaluation of the model with its sensitivities
            return Ok(Jacobian {
                matrix,
                evaluations: 1,
            });
        }
    }
    let n = obj.n_res();
    let rel = opts.rel();
    let results: Vec<(Result<Vec<f64>, EvalError>, usize)> = cols
        .par_iter()
        .map(|&j| column(obj, space, z, r0, j, rel, opts.scheme))
        .collect();
    let mut matrix = DMatrix::zeros(n, cols.len());
    let mut evaluations = 0;
    for (c, (res, evals)) in results.into_iter().enumerate() {
        evaluations += evals;
        let col = res?;
        matrix.column_mut(c).copy_from_slice(&col);
    }
    Ok(Jacobian {
        matrix,
        evaluations,
    })
}

fn column(
    obj: &dyn Residuals,
    space: &Space,
    z: &[f64],
    r0: &[f64],
    j: usize,
    rel: f64,
    scheme: FdScheme,
) -> (Result<Vec<f64>, EvalError>, usize) {
    let zj = z[j];
    let mut h = rel * space.fd_scale(j, zj);
    h = (zj + h) - zj;
    if h <= 0.0 {
        h = f64::EPSILON * zj.abs().max(1.0);
    }
    let up = space.hi[j] - zj;
    let dn = zj - space.lo[j];
    let mut stencils = Vec::with_capacity(5);
    match scheme {
        FdScheme::Central => {
            if up >= h && dn >= h {
                stencils.push(Stencil::Central(h));
            }
            if up >= 2.0 * h {
                stencils.push(Stencil::Forward3(h));
            }
            if dn >= 2.0 * h {
                stencils.push(Stencil::Backward3(h));
            }
        }
        FdScheme::Forward => {
            if up >= h {
                stencils.push(Stencil::Forward1(h));
            }
            if dn >= h {
                stencils.push(Stencil::Backward1(h));
            }
        }
    }
    if stencils.is_empty() {
        // box narrower than the step: the largest one-sided step that fits
        if up >= dn && up > 0.0 {
            stencils.push(Stencil::Forward1(up));
        } else if dn > 0.0 {
            stencils.push(Stencil::Backward1(dn));
        }
    }
    let n = r0.len();
    let mut evals = 0;
    let mut zz = z.to_vec();
    let mut at = |zval: f64, buf: &mut Vec<f64>, evals: &mut usize| {
        zz[j] = zval;
        *evals += 1;
        buf.resize(n, 0.0);
        obj.eval(&zz, buf)
    };
    let mut last_err = EvalError::Failed(format!("no feasible difference step for coordinate {j}"));
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for st in stencils {
        let out: Result<Vec<f64>, EvalError> = (|| match st {
            Stencil::Central(h) => {
                at(zj + h, &mut a, &mut evals)?;
                at(zj - h, &mut b, &mut evals)?;
                let d = (zj + h) - (zj - h);
                Ok((0..n).map(|i| (a[i] - b[i]) / d).collect())
            }
            Stencil::Forward3(h) | Stencil::Backward3(h) => {
                let s = if matches!(st, Stencil::Forward3(_)) {
                    1.0
                } else {
                    -1.0
                };
                at(zj + s * h, &mut a, &mut evals)?;
                at(zj + s * 2.0 * h, &mut b, &mut evals)?;
                Ok((0..n)
                    .map(|i| s * (-3.0 * r0[i] + 4.0 * a[i] - b[i]) / (2.0 * h))
                    .collect())
            }
            Stencil::Forward1(h) | Stencil::Backward1(h) => {
                let s = if matches!(st, Stencil::Forward1(_)) {
                    1.0
                } else {
                    -1.0
                };
                at(zj + s * h, &mut a, &mut evals)?;
                let d = (zj + s * h) - zj;
                Ok((0..n).map(|i| (a[i] - r0[i]) / d).collect())
            }
        })();
        match out {
            Ok(col) => return (Ok(col), evals),
            Err(e) => last_err = e,
        }
    }
    (Err(last_err), evals)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// r_i = exp(-k t_i) * a - y_i, with z = (a, ln k).
    struct Exp;
    impl Residuals for Exp {
        fn n_res(&self) -> usize {
            5
        }
        fn eval(&self, z: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
            if z[0] > 10.0 {
                return Err(EvalError::Failed("a too large".into()));
            }
            let k = z[1].exp();
            for (i, o) in out.iter_mut().enumerate() {
                *o = z[0] * (-k * i as f64 * 0.3).exp() - 1.0;
            }
            Ok(())
        }
    }

    fn analytic(z: &[f64]) -> DMatrix<f64> {
        let k = z[1].exp();
        DMatrix::from_fn(5, 2, |i, c| {
            let t = i as f64 * 0.3;
            let e = (-k * t).exp();
            if c == 0 {
                e
            } else {
                -z[0] * t * k * e
            }
        })
    }

    #[test]
    fn central_forward_and_at_bounds_match_analytic() {
        let space = Space {
            lo: vec![0.0, -5.0],
            hi: vec![10.0, 5.0],
            typ: vec![1.0, 1.0],
            log: vec![false, true],
        };
        for z in [[2.0, 0.1], [10.0, 0.1], [0.0, 5.0], [9.999999, -5.0]] {
            let mut r0 = vec![0.0; 5];
            Exp.eval(&z, &mut r0).unwrap();
            let exact = analytic(&z);
            for (scheme, tol) in [(FdScheme::Central, 1e-8), (FdScheme::Forward, 1e-6)] {
                let opts = FdOptions {
                    scheme,
                    rel_step: None,
                    analytic: true,
                };
                let j = jacobian(&Exp, &space, &z, &r0, &[0, 1], &opts).unwrap();
                let err = (&j.matrix - &exact).abs().max();
                assert!(
                    err < tol * (1.0 + exact.abs().max()),
                    "{z:?} {scheme:?}: {err}"
                );
            }
        }
        // only the requested columns
        let z = [2.0, 0.1];
        let mut r0 = vec![0.0; 5];
        Exp.eval(&z, &mut r0).unwrap();
        let j = jacobian(&Exp, &space, &z, &r0, &[1], &FdOptions::default()).unwrap();
        assert_eq!(j.matrix.ncols(), 1);
        assert_eq!(j.evaluations, 2);
    }

    /// The [`Exp`] model as a [`Problem`] in external values `(a, k)` with its own Jacobian;
    /// `mode` 0: correct, 1: fails, 2: wrong number of columns, 3: wrong sign (to show that
    /// the analytic path is the one taken).
    struct ExpProblem {
        mode: u8,
    }
    impl crate::problem::Problem for ExpProblem {
        fn n_residuals(&self) -> usize {
            5
        }
        fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
            Exp.eval(&[theta[0], theta[1].ln()], out)
        }
        fn jacobian(
            &self,
            theta: &[f64],
            _r: &[f64],
            cols: &[usize],
        ) -> Option<Result<Vec<Vec<f64>>, EvalError>> {
            let (a, k) = (theta[0], theta[1]);
            let col = |j: usize| -> Vec<f64> {
                (0..5)
                    .map(|i| {
                        let t = i as f64 * 0.3;
                        let e = (-k * t).exp();
                        let d = if j == 0 { e } else { -a * t * e };
                        if self.mode == 3 {
                            -d
                        } else {
                            d
                        }
                    })
                    .collect()
            };
            Some(match self.mode {
                1 => Err(EvalError::Failed("no sensitivities".into())),
                2 => Ok(vec![col(0)]),
                _ => Ok(cols.iter().map(|&j| col(j)).collect()),
            })
        }
    }

    #[test]
    fn the_problem_s_own_jacobian_is_chained_to_internal_coordinates_or_falls_back() {
        use crate::params::{ParamSet, ParamSpec};
        use crate::problem::Objective;
        let set = ParamSet::new(vec![
            ParamSpec::bounded("a", 2.0, 0.0, 10.0),
            ParamSpec::bounded("k", 1.1, 0.01, 100.0).log(),
        ])
        .unwrap();
        let z = set.to_internal(&set.free_values());
        let space = set.space();
        let exact = analytic(&z);
        let fd_only = FdOptions {
            analytic: false,
            ..FdOptions::default()
        };
        for mode in 0..4 {
            let problem = ExpProblem { mode };
            let obj = Objective {
                problem: &problem,
                set: &set,
            };
            let mut r0 = vec![0.0; 5];
            obj.eval(&z, &mut r0).unwrap();
            let with = jacobian(&obj, &space, &z, &r0, &[0, 1], &FdOptions::default()).unwrap();
            let fd = jacobian(&obj, &space, &z, &r0, &[0, 1], &fd_only).unwrap();
            assert_eq!(fd.evaluations, 4);
            assert!((&fd.matrix - &exact).abs().max() < 1e-8);
            let err = (&with.matrix - &exact).abs().max();
            match mode {
                0 => assert!(with.evaluations == 1 && err < 1e-14, "{err}"),
                1 | 2 => assert!(with.evaluations == 4 && err < 1e-8, "{mode}: {err}"),
                _ => assert!(with.evaluations == 1 && err > 0.1, "{err}"),
            }
        }
        // a subset of columns, in the order asked
        let problem = ExpProblem { mode: 0 };
        let obj = Objective {
            problem: &problem,
            set: &set,
        };
        let mut r0 = vec![0.0; 5];
        obj.eval(&z, &mut r0).unwrap();
        let j = jacobian(&obj, &space, &z, &r0, &[1], &FdOptions::default()).unwrap();
        assert!((j.matrix.column(0) - exact.column(1)).abs().max() < 1e-14);
    }

    #[test]
    fn failing_side_falls_back_to_the_other_stencil() {
        // a = 10 - h/2 is inside the box [0, 20], but a + h fails: the backward stencil is used
        let space = Space {
            lo: vec![0.0, -5.0],
            hi: vec![20.0, 5.0],
            typ: vec![1.0, 1.0],
            log: vec![false, true],
        };
        let z = [10.0 - 1e-6, 0.1];
        let mut r0 = vec![0.0; 5];
        Exp.eval(&z, &mut r0).unwrap();
        let j = jacobian(&Exp, &space, &z, &r0, &[0, 1], &FdOptions::default()).unwrap();
        let err = (&j.matrix - analytic(&z)).abs().max();
        assert!(err < 1e-7, "{err}");
    }
}
