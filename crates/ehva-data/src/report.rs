//! What a load did: rows read, kept and skipped, columns, conditions and unit conversions.
//! Its `Display` is the summary `ehva validate` prints.

use std::fmt;

use serde::Serialize;

use crate::model::{DeviceKind, TestKind};
use crate::units::Conversion;

/// How many rows of one run were read and kept, and why the others were skipped.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoadReport {
    pub name: String,
    pub kind: DeviceKind,
    pub synthetic: bool,
    /// The known `[device]` parameters (fixed in a fit).
    pub params: Vec<String>,
    pub runs: Vec<RunReport>,
}

/// One run's share of a [`LoadReport`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunReport {
    pub id: String,
    pub test: TestKind,
    /// The CSV path relative to the dataset folder.
    pub file: String,
    /// Data rows in the file (the header not counted).
    pub rows_read: usize,
    pub rows_kept: usize,
    /// Rows skipped for a missing required value, grouped by the first such column of the row.
    pub skipped: Vec<Skipped>,
    /// Canonical column names in file order.
    pub columns: Vec<String>,
    /// Numeric conditions, canonical names.
    pub conditions: Vec<(String, f64)>,
    /// Unit conversions applied to this run (columns, conditions, command).
    pub conversions: Vec<ConversionNote>,
}

impl RunReport {
    pub fn rows_skipped(&self) -> usize {
        self.rows_read - self.rows_kept
    }
}

/// Rows skipped because `column` (required) was empty.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Skipped {
    pub column: String,
    pub count: usize,
    /// The first few line numbers (1-based, header = 1).
    pub first_rows: Vec<usize>,
}

/// How many skipped line numbers a [`Skipped`] keeps.
pub const SKIPPED_ROWS_KEPT: usize = 5;

/// Where a converted name was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Site {
    Column,
    Condition,
    Command,
}

/// One unit conversion: `from` (as written) became `to`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConversionNote {
    pub site: Site,
    pub from: String,
    pub to: String,
    pub conversion: Conversion,
}

impl LoadReport {
    pub fn rows_read(&self) -> usize {
        self.runs.iter().map(|r| r.rows_read).sum()
    }

    pub fn rows_kept(&self) -> usize {
        self.runs.iter().map(|r| r.rows_kept).sum()
    }

    pub fn rows_skipped(&self) -> usize {
        self.runs.iter().map(RunReport::rows_skipped).sum()
    }

    pub fn conversions(&self) -> usize {
        self.runs.iter().map(|r| r.conversions.len()).sum()
    }

    /// Runs per test, in [`TestKind::ALL`] order, tests without runs left out.
    pub fn tests(&self) -> Vec<(TestKind, usize)> {
        TestKind::ALL
            .into_iter()
            .map(|t| (t, self.runs.iter().filter(|r| r.test == t).count()))
            .filter(|(_, n)| *n > 0)
            .collect()
    }
}

/// Plain for everyday magnitudes (`210`, `0.025`), exponent otherwise (`2.0684e7`).
fn short(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 || (1e-3..1e6).contains(&a) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

fn plural(n: usize, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

impl fmt::Display for LoadReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let tests: Vec<String> = self
            .tests()
            .iter()
            .map(|(t, n)| format!("{t} x{n}"))
            .collect();
        writeln!(
            f,
            "dataset {} ({}, {}): {}; {}",
            self.name,
            self.kind,
            if self.synthetic {
                "synthetic"
            } else {
                "measured"
            },
            plural(self.runs.len(), "run", "runs"),
            tests.join(", ")
        )?;
        writeln!(
            f,
            "rows: {} read, {} kept, {} skipped; {}",
            self.rows_read(),
            self.rows_kept(),
            self.rows_skipped(),
            plural(self.conversions(), "unit conversion", "unit conversions")
        )?;
        if self.params.is_empty() {
            writeln!(f, "known [device] parameters: none")?;
        } else {
            writeln!(
                f,
                "known [device] parameters ({}): {}",
                self.params.len(),
                self.params.join(", ")
            )?;
        }
        let wid = self
            .runs
            .iter()
            .map(|r| r.id.chars().count())
            .max()
            .unwrap_or(0);
        let wtest = self
            .runs
            .iter()
            .map(|r| r.test.as_str().len())
            .max()
            .unwrap_or(0);
        let wrows = self
            .runs
            .iter()
            .map(|r| r.rows_kept.to_string().len())
            .max()
            .unwrap_or(0);
        for r in &self.runs {
            let conds: Vec<String> = r
                .conditions
                .iter()
                .map(|(k, v)| format!("{k}={}", short(*v)))
                .collect();
            write!(
                f,
                "  {:wid$}  {:wtest$}  {:>wrows$} rows  [{}]",
                r.id,
                r.test.as_str(),
                r.rows_kept,
                r.columns.join(" ")
            )?;
            if !conds.is_empty() {
                write!(f, "  {}", conds.join(" "))?;
            }
            writeln!(f)?;
            if !r.skipped.is_empty() {
                let parts: Vec<String> = r
                    .skipped
                    .iter()
                    .map(|s| {
                        let rows: Vec<String> = s.first_rows.iter().map(usize::to_string).collect();
                        let more = if s.count > s.first_rows.len() {
                            ", ..."
                        } else {
                            ""
                        };
                        format!(
                            "{} with an empty {} ({} {}{more})",
                            plural(s.count, "row", "rows"),
                            s.column,
                            if s.first_rows.len() == 1 {
                                "line"
                            } else {
                                "lines"
                            },
                            rows.join(", ")
                        )
                    })
                    .collect();
                writeln!(f, "    skipped: {}", parts.join("; "))?;
            }
            if !r.conversions.is_empty() {
                let parts: Vec<String> = r
                    .conversions
                    .iter()
                    .map(|c| {
                        let site = match c.site {
                            Site::Column => "",
                            Site::Condition => "[run] ",
                            Site::Command => "[run.command] ",
                        };
                        format!("{site}{} -> {} (x {:e})", c.from, c.to, c.conversion.factor)
                    })
                    .collect();
                writeln!(f, "    units: {}", parts.join(", "))?;
            }
        }
        Ok(())
    }
}
