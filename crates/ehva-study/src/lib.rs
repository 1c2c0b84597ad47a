//! Studies of the ehva workbench: study files, the execution of their stages, the residual
//! gate, the report pages and figures, and the work behind `ehva simulate`, `fit`,
//! `diagnose` and `design` that is neither argument parsing nor printing.
//!
//! `ehva run STUDY.toml` runs a study's stages (fits, simulations, diagnoses; a later stage
//! may fix parameters from an earlier one) and writes its report; `ehva check` is the
//! residual gate over the studies' fits. The file format is in `docs/STUDIES.md` and
//! [`spec`]; [`exec`] runs one stage, [`run`] a study and the gate, [`figs`] maps results to
//! the report crate's figures, [`page`] assembles the report and `results.json`, [`gate`]
//! evaluates thresholds and suggests new ones, [`er`] holds the ER valve's figures and the
//! `[[claim]]` table.
//!
//! Output: `reports/<study>/` (or `--out`) with `index.html` (self-contained: CSS inline,
//! figures as inline SVG, nothing fetched), `summary.md`, one `.svg` per figure,
//! `manifest.json` and `results.json`, written through [`outdir`]: a failed run overwrites
//! nothing. No timestamps or timings go into the files, so the same study gives the same
//! bytes.
//!
//! The command line (`ehva-cli`) parses arguments, calls into this crate, prints, and maps
//! [`Error::is_bad_input`] to exit code 2. Progress goes through [`Progress`]; this crate
//! draws nothing on a terminal.

pub mod design;
pub mod diagnose;
pub mod er;
pub mod exec;
pub mod figs;
pub mod fit;
pub mod gate;
pub mod outdir;
pub mod page;
pub mod run;
pub mod simulate;
pub mod spec;

use std::path::PathBuf;

/// Errors of studies and of the commands' work.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Input the workbench refuses (an option, a study or design-study key), said in full.
    #[error("{0}")]
    Input(String),
    /// A study file or stage the workbench refuses (the file and key named).
    #[error(transparent)]
    Spec(#[from] spec::StudyError),
    #[error(transparent)]
    Data(Box<ehva_data::DataError>),
    #[error(transparent)]
    Build(Box<ehva_model::builder::BuildError>),
    #[error(transparent)]
    ParamFile(Box<ehva_model::paramfile::ParamFileError>),
    #[error(transparent)]
    Model(Box<ehva_model::runmodel::ModelError>),
    #[error(transparent)]
    Sim(Box<ehva_sim::SimError>),
    #[error(transparent)]
    Report(Box<ehva_report::ReportError>),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// A file or folder that cannot be read, written or moved.
    #[error("{}: {what}", path.display())]
    Io {
        path: PathBuf,
        what: &'static str,
        source: std::io::Error,
    },
    /// Writing output failed without a path to name (inside a staging folder).
    #[error(transparent)]
    Write(#[from] std::io::Error),
    /// A computation that failed on valid input (`context` says which).
    #[error("{context}")]
    Failed {
        context: String,
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A computation that did not reach a result (a fit that did not converge, say).
    #[error("{0}")]
    Unfinished(String),
}

impl Error {
    /// Whether the input is at fault (exit code 2) rather than the computation (1).
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Input(_)
            | Error::Spec(_)
            | Error::Data(_)
            | Error::Build(_)
            | Error::ParamFile(_) => true,
            Error::Model(m) => m.is_bad_input(),
            Error::Sim(s) => !matches!(**s, ehva_sim::SimError::Integration { .. }),
            Error::Report(_)
            | Error::Json(_)
            | Error::Io { .. }
            | Error::Write(_)
            | Error::Failed { .. }
            | Error::Unfinished(_) => false,
        }
    }

    /// A computation's failure with what was being done.
    pub fn failed(
        context: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Error {
        Error::Failed {
            context: context.into(),
            source: Box::new(source),
        }
    }
}

/// The layers' errors, boxed (they are large and rare).
macro_rules! boxed_from {
    ($($variant:ident: $t:ty),* $(,)?) => {
        $(impl From<$t> for Error {
            fn from(e: $t) -> Error {
                Error::$variant(Box::new(e))
            }
        })*
    };
}

boxed_from!(
    Data: ehva_data::DataError,
    Build: ehva_model::builder::BuildError,
    ParamFile: ehva_model::paramfile::ParamFileError,
    Model: ehva_model::runmodel::ModelError,
    Sim: ehva_sim::SimError,
    Report: ehva_report::ReportError,
);

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// An error and its causes on one line, each cause once: library errors often repeat their
/// source in their own message.
pub fn chain_text(e: &(dyn std::error::Error + 'static)) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let s = c.to_string();
        if !text.contains(&s) {
            text.push_str(": ");
            text.push_str(&s);
        }
        cause = c.source();
    }
    text
}

/// Where the work reports progress. The command line shows it on stderr (bars on a
/// terminal); tests and quiet runs drop it ([`Silent`]).
pub trait Progress: Sync {
    /// One line of progress: a stage begins or ends, a diagnosis or design step.
    fn line(&self, text: &str);
    /// The estimation core of the fit `label` reports where it is.
    fn fit(&self, label: &str, p: ehva_estimate::Progress);
    /// The fit `label` is over (its bars can close).
    fn fit_done(&self, label: &str);
}

/// Progress nobody sees.
pub struct Silent;

impl Progress for Silent {
    fn line(&self, _: &str) {}
    fn fit(&self, _: &str, _: ehva_estimate::Progress) {}
    fn fit_done(&self, _: &str) {}
}
