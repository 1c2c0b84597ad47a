//! The figures a hydraulics engineer expects, each returning an SVG document.
//!
//! All inputs are SI; each figure picks engineering display units (mm, ms, L/min, bar or
//! MPa, mA, m/s, m/s²) and prints them on every axis. Non-finite values are skipped (they
//! break lines), empty inputs draw a panel saying "no data", mismatched lengths are a
//! [`ReportError::LengthMismatch`]; nothing here panics on data.
//!
//! One file per figure kind: flow characteristics ([`flow_characteristics`]), lift
//! kinematics ([`lift_kinematics`]), residuals ([`residuals`]), candidate ranking
//! ([`candidate_ranking`]), baseline against extended model ([`baseline_vs_extended`]),
//! correlation matrix ([`correlation_matrix`]), profile likelihoods ([`profile_likelihood`])
//! and the 4-way static curves ([`pressure_gain`], [`leakage`]).

mod comparison;
mod correlation;
mod flow;
mod fourway;
mod lift;
mod profile;
mod ranking;
mod residual;

pub use comparison::*;
pub use correlation::*;
pub use flow::*;
pub use fourway::*;
pub use lift::*;
pub use profile::*;
pub use ranking::*;
pub use residual::*;

use crate::ReportError;

fn check_len(what: impl Into<String>, expected: usize, got: usize) -> Result<(), ReportError> {
    if expected != got {
        return Err(ReportError::LengthMismatch {
            what: what.into(),
            expected,
            got,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests;
