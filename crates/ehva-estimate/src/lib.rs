//! # ehva-estimate: least-squares identification with honest uncertainty
//!
//! Generic over a residual function ([`Problem`]): the caller supplies weighted residuals
//! `r_i = (model_i - data_i) / sigma_i` for the free parameters of a [`ParamSet`], grouped
//! in contiguous [`Block`]s (e.g. experiment x measured channel). The crate then does what a
//! careful system-identification engineer would do, and prints nothing (progress goes to a
//! callback). It reads like `lmfit` or `argmin`: a solver that knows nothing of the model
//! behind the residuals.
//!
//! ## Methods and formulas
//! * **Weights** ([`noise`]): per-channel `sigma` from the MAD of second differences,
//!   `sigma = 1.4826 MAD(y_{i+1} - 2 y_i + y_{i-1}) / sqrt 6` (the smooth signal cancels), or
//!   from a preliminary fit's residuals, `sqrt(SSR_c / (n_c - p_c))`.
//! * **Parameters** ([`ParamSpec`]): value, bounds, free/fixed, [`Scale::Linear`] or
//!   [`Scale::Log`] (optimised as `ln v`), optional group tag for parameters estimated once
//!   per group of data (key `symbol@group`).
//! * **Cost**: `S = sum r_i^2` (no factor 1/2) everywhere: `FitResult::cost`, profiles,
//!   multi-start.
//! * **Solver** ([`lm`]): Levenberg-Marquardt with Marquardt (MINPACK) scaling, SVD step,
//!   Nielsen damping update, projected active-set bounds (a parameter that wants out ends
//!   exactly on its bound and is reported as such), steps capped at a quarter of the box width
//!   per coordinate, failed trial evaluations rejected (damping up).
//!   Jacobians ([`fd`]) by central (or forward) differences with relative steps, columns in
//!   parallel (rayon), never stepping outside the box.
//! * **Multi-start** ([`multistart`]): Latin hypercube over the internal box (log parameters
//!   sampled log-uniformly), seeded by `ehva_estimate::rng::Rng`, starts in parallel; by
//!   default screened (a few iterations each on the problem's cheap objective,
//!   [`Problem::screening`]) and only the best polished; the best optimum plus clusters of
//!   distinct minima (screened and polished), cost range and parameter spread.
//! * **Effective sample size**: per block, the lag-1 autocorrelation `rho` of the residuals at
//!   the optimum gives `n_eff,b = n_b (1 - rho)/(1 + rho)` clamped to `[1, n_b]` (AR(1)
//!   variance inflation); `n_eff = sum_b n_eff,b` (residuals outside blocks count 1 each).
//!   The variance inflation `kappa = n / n_eff` widens all errors by `sqrt(kappa)` and scales
//!   the profile threshold by `kappa`. (One global `kappa`, not a per-block sandwich.)
//! * **Covariance**: `s^2 = S / (n - rank)` (the residuals' marginal variance; scaling by it
//!   keeps errors honest when the noise estimate is off. `n`, not `n_eff`, is used here: the
//!   correlation is accounted for once, by `kappa`; using `n_eff` in both places would count it
//!   twice.) `Cov_z = kappa s^2 (J^T J)^+` from the SVD of the column-equilibrated Jacobian at
//!   the optimum (central differences), directions with `s_i < rank_rcond * s_max` dropped.
//!   Parameters at a bound are excluded: the covariance of the interior ones is conditional
//!   on them. External standard errors by the delta method (`se_v = v se_z` for log
//!   parameters). Correlations are the same in both spaces.
//! * **Profile likelihood** ([`profile`]): for each free parameter (in parallel), step it in
//!   internal space in both directions, re-optimise the others (warm-started LM) and find
//!   where `S_prof - S_min` crosses `Delta = q kappa s^2`, `q = t^2_{0.975}(n_eff - rank)`
//!   (default) or `chi^2_1(0.95) = 3.84`; the crossing is interpolated on the signed root.
//!   An end not reached before the bound or the step limit is open (`None`).
//! * **Identifiability flags** ([`Flag`]): at bound, singular direction, `|corr| > 0.95` with
//!   its partner, flat profile (no crossing on either side), open interval side, profile
//!   below the optimum, not converged. Standard errors are withheld (`None`) at bounds, in
//!   singular directions and for flat profiles.
//! * **Information criteria** ([`stats`]): `ln L = -(n_eff/2)(ln(2 pi S/n) + 1)`,
//!   `AIC = -2 ln L + 2k`, `BIC = -2 ln L + k ln n_eff`; likelihood-ratio tails (`chi^2` from
//!   the incomplete gamma function, the chi-bar-square mixture of a null on a bound).
//! * **Pipeline** ([`fit()`]): validate the options, local run(s), the Jacobian at the
//!   optimum, covariance, profiles, flags, the assembled [`FitResult`]; each a named stage in
//!   `fit.rs`.
//!
//! The crate depends on no other ehva crate and on nothing of the models it fits: in the
//! workbench, `ehva-model` builds the problem (a dataset's runs and channels, their weights and
//! bounds) and hands it over as a [`Problem`].
//!
//! Deterministic: the same inputs and seed give bitwise the same result with any thread count
//! (parallel work is only ever mapped and collected in order, never reduced in parallel).

pub mod error;
pub mod fd;
pub mod fit;
pub mod lm;
pub mod multistart;
pub mod noise;
pub mod params;
pub mod plateau;
pub mod problem;
pub mod profile;
pub mod rng;
pub mod stats;
pub mod uncertainty;

pub use error::{EvalError, FitError};
pub use fd::{FdOptions, FdScheme};
pub use fit::{
    fit, fit_with_progress, least_squares, FitOptions, FitResult, Flag, LocalFit, ParamReport,
    Phase, Progress, Side, SymMatrix,
};
pub use lm::{LmOptions, LmStatus};
pub use multistart::{
    MultiStartOptions, MultiStartSummary, OptimumCluster, ScreenRecord, ScreeningSummary,
    StartRecord,
};
pub use params::{ParamSet, ParamSpec, Scale};
pub use plateau::PlateauSummary;
pub use problem::{Block, Plateaus, Problem};
pub use profile::{Profile, ProfileEnd, ProfileOptions, ProfilePoint, Threshold};
pub use stats::{aic, bic, effective_sample_size, gaussian_loglik, lag1_autocorrelation};
pub use uncertainty::BlockReport;
