//! Closing-command design for the single-acting valve drive (MODEL.md 3): the piecewise-constant
//! voltage that lands the valve softly within a closing-time limit, robust over parameter draws
//! from a fit's uncertainty.
//!
//! - [`command`]: the command a bench can play (zero-order hold, switches on the sample grid).
//! - [`plant`]: what a candidate command does on one parameter draw ([`Plant`]); the lift
//!   plant of a dataset run ([`LiftCase`]) and the seeded draws ([`Uncertainty`]).
//! - [`search`]: the seeded robust search (random screen, argmin Nelder-Mead in a bounded
//!   transform, a grid polish), worst case over the draws with penalties for the constraints.
//! - [`assess`]: bands over independent draws, traces and the tolerance sweep for the report.
//!
//! No I/O: the CLI (`ehva design`) reads files and writes the outputs.

pub mod assess;
pub mod command;
pub mod plant;
pub mod search;

pub use command::{ClosingCommand, Step};
pub use plant::{LiftCase, Outcome, Plant, Uncertainty};
pub use search::{optimise, Design, DesignSpec};

/// Why a design cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    /// The user's data or options cannot define a design problem (CLI exit 2).
    #[error("{0}")]
    BadInput(String),
    /// The model cannot drive the run (bad input when `bad_input`).
    #[error(transparent)]
    Model(#[from] ehva_model::runmodel::ModelError),
    /// A simulation failed.
    #[error("run `{run}`: {source}")]
    Sim {
        run: String,
        source: ehva_sim::SimError,
    },
    #[error("optimiser: {0}")]
    Optimiser(String),
}

impl DesignError {
    /// Whether the fault lies in the user's input (exit code 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            DesignError::BadInput(_) => true,
            DesignError::Model(e) => e.is_bad_input(),
            DesignError::Sim { source, .. } => {
                !matches!(source, ehva_sim::SimError::Integration { .. })
            }
            DesignError::Optimiser(_) => false,
        }
    }
}
