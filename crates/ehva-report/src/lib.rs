//! Figures and reports for electrohydraulic valve studies.
//!
//! Rendering only: every function takes plain Rust data (SI values, names, numbers) and
//! returns SVG or HTML text, so the fitting and diagnosis crates can feed it without this
//! crate depending on them. Drawing is plotters' SVG backend only (no fonts, no system
//! libraries): text is written as SVG `<text>` elements with a generic `sans-serif` family and
//! the browser lays it out.
//!
//! - [`figures`]: what a hydraulics engineer expects to see: flow characteristics per supply
//!   pressure (seed 000 Fig. 6), lift / velocity / acceleration against time, simulation
//!   against experiment (Fig. 7/8), residuals with whiteness bands, a diagnosis's candidate
//!   ranking, baseline against extended model, correlation matrix, profile likelihoods, 4-way
//!   pressure gain and leakage.
//! - [`plot`]: the generic multi-panel x-y figure they are built from.
//! - [`smooth`]: the smoothing differentiator for measured lift.
//! - [`table`]: tables, the parameter table with intervals.
//! - [`html`]: the self-contained HTML page and the Markdown summary of a study.
//! - [`demo`]: a sample report with every figure kind on synthetic data (the `gallery`
//!   example and the browser test in `tests/browser.rs` use it).
//!
//! Display units (mm, ms, L/min, bar or MPa, mA, m/s, m/s²) are chosen per axis by
//! [`units::Axis`]; inputs are always SI.

mod compact;
pub mod demo;
pub mod figures;
pub mod html;
pub mod plot;
pub mod series;
pub mod smooth;
pub mod table;
pub mod ticks;
pub mod units;

pub use figures::*;
pub use html::{HtmlReport, ReportFiles};
pub use plot::{Figure, Panel};
pub use series::{Band, Color, Glyph, LegendEntry, RefLine, Series, SeriesStyle, PALETTE};
pub use smooth::{default_window_s, smooth_derivatives, Kinematics};
pub use table::{parameter_table_html, parameter_table_markdown, Cell, ParameterRow, Table};
pub use units::{Axis, PressureUnit, Unit};

use std::path::PathBuf;

/// Errors of the report layer.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Two sequences that must pair up have different lengths.
    #[error("{what}: expected {expected} values, got {got}")]
    LengthMismatch {
        /// Which data.
        what: String,
        /// Length of the reference sequence.
        expected: usize,
        /// Length found.
        got: usize,
    },
    /// Input that cannot be drawn or computed.
    #[error("{what}: {reason}")]
    Invalid {
        /// Which data.
        what: String,
        /// Why.
        reason: String,
    },
    /// plotters failed (should not happen with the in-memory SVG backend).
    #[error("drawing failed: {0}")]
    Draw(String),
    /// Writing a file failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Serialising the report manifest failed.
    #[error("serialising the manifest: {0}")]
    Json(#[from] serde_json::Error),
}

/// Writes an SVG document to `path` (the folder must exist).
pub fn write_svg(path: impl AsRef<std::path::Path>, svg: &str) -> Result<(), ReportError> {
    let path = path.as_ref();
    std::fs::write(path, svg).map_err(|source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    })
}
