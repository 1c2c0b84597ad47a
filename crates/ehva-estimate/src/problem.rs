//! The residual function a fit minimises.

use crate::error::EvalError;
use crate::params::{ParamSet, Space};
use nalgebra::DMatrix;
use std::ops::Range;

/// A contiguous block of residuals (one run's channel, typically): the unit of per-block RMS
/// and of the autocorrelation / effective-sample-size correction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Block {
    pub name: String,
    pub range: Range<usize>,
}

/// A free parameter in which some residuals are piecewise constant: they step where it
/// crosses one of `breakpoints` (external values, any order, repeats allowed, non-finite
/// ones ignored) and do not depend on it between them; the other residuals may depend on it
/// smoothly (the Jacobian sees those). Declared by [`Problem::plateaus`]; see
/// [`crate::plateau`].
#[derive(Debug, Clone, PartialEq)]
pub struct Plateaus {
    /// Index into `theta`.
    pub col: usize,
    pub breakpoints: Vec<f64>,
}

/// A least-squares problem: weighted residuals `r_i = (model_i - data_i) / sigma_i` as a
/// function of the free parameters.
///
/// `Sync` because finite-difference columns, multi-start runs and profiles evaluate it from
/// several threads at once; `residuals` must therefore not mutate shared state (use per-call
/// buffers or thread-local caches).
pub trait Problem: Sync {
    /// Number of residuals (fixed for the problem).
    fn n_residuals(&self) -> usize;

    /// Fill `out` (length [`Problem::n_residuals`]) with the weighted residuals at `theta`: the
    /// external values of the free parameters in [`ParamSet`] order.
    fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError>;

    /// Contiguous residual blocks (run/channel). Residuals outside every block are treated as
    /// independent. The default is one block of all residuals.
    fn blocks(&self) -> Vec<Block> {
        vec![Block {
            name: "all".to_string(),
            range: 0..self.n_residuals(),
        }]
    }

    /// A cheaper stand-in on which a screened multi-start ranks its starts
    /// ([`crate::multistart`]): the same parameters, residuals that rank points like these
    /// (e.g. a coarser integrator tolerance, a subset of rows); their number may differ. Only
    /// the ranking and the screening runs' end points are taken from it. `None` (the
    /// default): screen on this problem with the screening iteration budget.
    fn screening(&self) -> Option<Box<dyn Problem + '_>> {
        None
    }

    /// The free parameters at `theta` in which the residuals step ([`Plateaus`]); a fit
    /// scans them ([`crate::plateau`]). Empty (the default): the residuals are continuous in
    /// every parameter.
    fn plateaus(&self, _theta: &[f64]) -> Vec<Plateaus> {
        Vec::new()
    }

    /// The problem's own Jacobian `d r / d theta` (external values) at `theta`, for the free
    /// parameters `cols` (indices into `theta`): one column of [`Problem::n_residuals`] values
    /// per entry of `cols`, in order. `r` are the residuals at `theta`. `None` (the default):
    /// the problem has none, and finite differences are used; an error also falls back to
    /// them (see [`crate::fd`]).
    fn jacobian(
        &self,
        _theta: &[f64],
        _r: &[f64],
        _cols: &[usize],
    ) -> Option<Result<Vec<Vec<f64>>, EvalError>> {
        None
    }
}

/// Residuals as a function of the internal coordinates: what the optimiser sees.
pub(crate) trait Residuals: Sync {
    fn n_res(&self) -> usize;
    fn eval(&self, z: &[f64], out: &mut [f64]) -> Result<(), EvalError>;
    /// The plateau coordinates at `z` inside `space` ([`crate::plateau`]); none by default.
    fn plateau_columns(&self, _space: &Space, _z: &[f64]) -> Vec<crate::plateau::Column> {
        Vec::new()
    }
    /// The keys of the coordinates, for reports (empty when unknown).
    fn keys(&self) -> Vec<String> {
        Vec::new()
    }
    /// The analytic Jacobian columns `cols` at `z` (internal coordinates), if any.
    fn jacobian(
        &self,
        _z: &[f64],
        _r0: &[f64],
        _cols: &[usize],
    ) -> Option<Result<DMatrix<f64>, EvalError>> {
        None
    }
}

/// A [`Problem`] seen through a [`ParamSet`]'s internal coordinates, with finiteness checks.
pub(crate) struct Objective<'a> {
    pub problem: &'a dyn Problem,
    pub set: &'a ParamSet,
}

impl Residuals for Objective<'_> {
    fn n_res(&self) -> usize {
        self.problem.n_residuals()
    }

    fn eval(&self, z: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        let n = self.problem.n_residuals();
        if out.len() != n {
            return Err(EvalError::Length {
                expected: n,
                got: out.len(),
            });
        }
        let theta = self.set.to_external(z);
        self.problem.residuals(&theta, out)?;
        if let Some(index) = out.iter().position(|r| !r.is_finite()) {
            return Err(EvalError::NonFinite { index });
        }
        Ok(())
    }

    fn plateau_columns(&self, space: &Space, z: &[f64]) -> Vec<crate::plateau::Column> {
        crate::plateau::columns(self.problem, self.set, space, z)
    }

    fn keys(&self) -> Vec<String> {
        self.set.free_keys()
    }

    /// The problem's Jacobian in external values ([`checked_jacobian`]), chained to the
    /// internal coordinates (`dr/dz_j = dr/dtheta_j dtheta_j/dz_j`,
    /// [`ParamSet::dexternal_dinternal`]).
    fn jacobian(
        &self,
        z: &[f64],
        r0: &[f64],
        cols: &[usize],
    ) -> Option<Result<DMatrix<f64>, EvalError>> {
        let theta = self.set.to_external(z);
        let mut m = match checked_jacobian(self.problem, &theta, r0, cols)? {
            Ok(m) => m,
            Err(e) => return Some(Err(e)),
        };
        let dv = self.set.dexternal_dinternal(z);
        for (c, &j) in cols.iter().enumerate() {
            for x in m.column_mut(c).iter_mut() {
                *x *= dv[j];
            }
        }
        Some(Ok(m))
    }
}

/// The problem's own Jacobian ([`Problem::jacobian`]) at the external values `theta` as a
/// matrix (residuals x `cols`), checked: a wrong number of columns or rows, or a non-finite
/// entry, is an error (the callers then fall back to finite differences). `None`: the
/// problem has none.
pub fn checked_jacobian(
    problem: &dyn Problem,
    theta: &[f64],
    r0: &[f64],
    cols: &[usize],
) -> Option<Result<DMatrix<f64>, EvalError>> {
    let columns = match problem.jacobian(theta, r0, cols)? {
        Ok(c) => c,
        Err(e) => return Some(Err(e)),
    };
    let n = problem.n_residuals();
    if columns.len() != cols.len() {
        return Some(Err(EvalError::Length {
            expected: cols.len(),
            got: columns.len(),
        }));
    }
    let mut m = DMatrix::zeros(n, cols.len());
    for (c, col) in columns.iter().enumerate() {
        if col.len() != n {
            return Some(Err(EvalError::Length {
                expected: n,
                got: col.len(),
            }));
        }
        if let Some(index) = col.iter().position(|x| !x.is_finite()) {
            return Some(Err(EvalError::NonFinite { index }));
        }
        m.column_mut(c).copy_from_slice(col);
    }
    Some(Ok(m))
}

pub(crate) fn sum_sq(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}
