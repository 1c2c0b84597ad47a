//! Typed errors of the estimation core.

/// A residual evaluation that could not be completed (model failure, non-finite output).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    #[error("model evaluation failed: {0}")]
    Failed(String),
    #[error("residual {index} is not finite")]
    NonFinite { index: usize },
    #[error("residual buffer has length {got}, expected {expected}")]
    Length { expected: usize, got: usize },
}

/// Errors of a fit: bad inputs, or a problem that cannot be evaluated where it must be.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("parameter `{symbol}`: {reason}")]
    InvalidParam { symbol: String, reason: String },
    #[error("parameter `{0}` appears twice")]
    DuplicateParam(String),
    #[error("unknown parameter `{0}`")]
    UnknownParam(String),
    #[error("no free parameters to fit")]
    NoFreeParams,
    #[error("{n} residuals cannot determine {p} free parameters (need n > p)")]
    NotEnoughData { n: usize, p: usize },
    #[error("residual block `{name}`: {reason}")]
    InvalidBlock { name: String, reason: String },
    #[error("residuals cannot be evaluated at the initial point: {0}")]
    InitialEval(EvalError),
    #[error("multi-start needs finite bounds (in the optimisation space); `{0}` has none")]
    UnboundedMultiStart(String),
    /// Every start failed; the first failure (start index, its error) names the cause.
    #[error("all {n} multi-start runs failed to evaluate at their start point; start {first_start} failed with: {first}")]
    AllStartsFailed {
        n: usize,
        first_start: usize,
        first: EvalError,
    },
    #[error("the Jacobian cannot be evaluated at the optimum: {0}")]
    JacobianAtOptimum(EvalError),
    #[error("invalid option: {0}")]
    InvalidOption(String),
    #[error("thread pool: {0}")]
    ThreadPool(String),
}
