//! The residual function a fit minimises.

use crate::error::EvalError;
use crate::params::ParamSet;
use std::ops::Range;

/// A contiguous block of residuals (one run's channel, typically): the unit of per-block RMS
/// and of the autocorrelation / effective-sample-size correction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Block {
    pub name: String,
    pub range: Range<usize>,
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
}

/// Residuals as a function of the internal coordinates: what the optimiser sees.
pub(crate) trait Residuals: Sync {
    fn n_res(&self) -> usize;
    fn eval(&self, z: &[f64], out: &mut [f64]) -> Result<(), EvalError>;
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
}

pub(crate) fn sum_sq(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}
