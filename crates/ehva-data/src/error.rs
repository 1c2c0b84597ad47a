//! Typed errors. Every variant names the file it is about, first, so a message reads like
//! `datasets/x/runs/a.csv: row 17, column q_lpm: "abc" is not a number`. CSV rows are the
//! 1-based line numbers of the file (the header is line 1).

use std::path::{Path, PathBuf};

/// Everything that can go wrong reading or writing a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{}: {action}: {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        source: std::io::Error,
    },

    #[error("{}: line {line}, column {column}: malformed TOML: {message}", path.display())]
    Toml {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },

    #[error("{}: unknown format {found} (this reader knows \"{}\")", path.display(), crate::FORMAT)]
    UnknownFormat { path: PathBuf, found: String },

    /// `place` is `top level`, `[device]`, `run 'x'`, `run #3`, `[run.command] of run 'x'`...
    #[error("{}: {place}: missing required key `{key}`", path.display())]
    MissingKey {
        path: PathBuf,
        place: String,
        key: String,
    },

    #[error("{}: {place}: key `{key}` must be {expected}, found {found}", path.display())]
    WrongType {
        path: PathBuf,
        place: String,
        key: String,
        expected: &'static str,
        found: String,
    },

    #[error("{}: {place}: key `{key}`: {message}", path.display())]
    InvalidValue {
        path: PathBuf,
        place: String,
        key: String,
        message: String,
    },

    #[error("{}: [device]: unknown parameter symbol `{key}` (see MODEL.md section 5)", path.display())]
    UnknownParam { path: PathBuf, key: String },

    #[error("{}: run '{run}': a {kind} cannot perform test {test} (it can: {supported})", path.display())]
    TestNotSupported {
        path: PathBuf,
        run: String,
        test: String,
        kind: String,
        supported: String,
    },

    #[error("{}: duplicate run id '{id}'", path.display())]
    DuplicateRunId { path: PathBuf, id: String },

    #[error("{}: runs '{first}' and '{second}' both use the file {file}", path.display())]
    DuplicateRunFile {
        path: PathBuf,
        first: String,
        second: String,
        file: String,
    },

    #[error("{}: the dataset has no [[run]]", path.display())]
    NoRuns { path: PathBuf },

    #[error("{}: missing: the CSV of run '{run}' (declared in {})", path.display(), toml.display())]
    MissingRunFile {
        path: PathBuf,
        run: String,
        toml: PathBuf,
    },

    #[error("{}: {}{message}", path.display(), row.map(|r| format!("row {r}: ")).unwrap_or_default())]
    Csv {
        path: PathBuf,
        row: Option<usize>,
        message: String,
    },

    #[error("{}: row {row}: {found} fields, the header has {expected}", path.display())]
    RaggedRow {
        path: PathBuf,
        row: usize,
        expected: usize,
        found: usize,
    },

    #[error("{}: row {row}, column {column}: {value:?} is not a number", path.display())]
    NotANumber {
        path: PathBuf,
        row: usize,
        column: String,
        value: String,
    },

    #[error("{}: row {row}, column {column}: {value:?} is not finite", path.display())]
    NonFinite {
        path: PathBuf,
        row: usize,
        column: String,
        value: String,
    },

    #[error("{}: row {row}, column {column}: {value:?} overflows when converted to {unit}", path.display())]
    ConversionOverflow {
        path: PathBuf,
        row: usize,
        column: String,
        value: String,
        unit: String,
    },

    /// `place` is `column q_lpx` (CSV header) or `run 'x', key foo_C` (dataset.toml).
    #[error("{}: {place}: unknown unit suffix {unit:?} (known: {known})", path.display())]
    UnknownUnit {
        path: PathBuf,
        place: String,
        unit: String,
        known: String,
    },

    #[error("{}: {place}: bad name {name:?}: {message}", path.display())]
    BadName {
        path: PathBuf,
        place: String,
        name: String,
        message: String,
    },

    #[error("{}: {place}: {first} and {second} both give {canonical}", path.display())]
    DuplicateName {
        path: PathBuf,
        place: String,
        first: String,
        second: String,
        canonical: String,
    },

    #[error("{}: run '{run}' ({test}) needs a column {column} (found: {found})", path.display())]
    MissingColumn {
        path: PathBuf,
        run: String,
        test: String,
        column: String,
        found: String,
    },

    #[error("{}: run '{run}' ({test}) needs the condition {condition}", path.display())]
    MissingCondition {
        path: PathBuf,
        run: String,
        test: String,
        condition: String,
    },

    #[error("{}: row {row}, column {column}: {value} does not increase on {previous} (row {previous_row})", path.display())]
    NotIncreasing {
        path: PathBuf,
        row: usize,
        column: String,
        value: f64,
        previous: f64,
        previous_row: usize,
    },

    #[error("{}: row {row}, column {column}: {value} is not positive (a frequency response's f_Hz must be > 0)", path.display())]
    NotPositive {
        path: PathBuf,
        row: usize,
        column: String,
        value: f64,
    },

    #[error("{}: no usable data rows ({read} read, all skipped or none)", path.display())]
    NoRows { path: PathBuf, read: usize },

    #[error("{}: run '{run}': [run.command]: {message}", path.display())]
    BadCommand {
        path: PathBuf,
        run: String,
        message: String,
    },

    #[error("{}: refusing to write: {reason}", path.display())]
    WriteRefused { path: PathBuf, reason: String },

    #[error("{}: the written dataset does not read back identically: {message}", path.display())]
    ReadBack { path: PathBuf, message: String },
}

impl DataError {
    /// The file (or folder) the error is about.
    pub fn path(&self) -> &Path {
        use DataError::*;
        match self {
            Io { path, .. }
            | Toml { path, .. }
            | UnknownFormat { path, .. }
            | MissingKey { path, .. }
            | WrongType { path, .. }
            | InvalidValue { path, .. }
            | UnknownParam { path, .. }
            | TestNotSupported { path, .. }
            | DuplicateRunId { path, .. }
            | DuplicateRunFile { path, .. }
            | NoRuns { path }
            | MissingRunFile { path, .. }
            | Csv { path, .. }
            | RaggedRow { path, .. }
            | NotANumber { path, .. }
            | NonFinite { path, .. }
            | ConversionOverflow { path, .. }
            | UnknownUnit { path, .. }
            | BadName { path, .. }
            | DuplicateName { path, .. }
            | MissingColumn { path, .. }
            | MissingCondition { path, .. }
            | NotIncreasing { path, .. }
            | NotPositive { path, .. }
            | NoRows { path, .. }
            | BadCommand { path, .. }
            | WriteRefused { path, .. }
            | ReadBack { path, .. } => path,
        }
    }

    /// The 1-based CSV line the error is about, where there is one.
    pub fn row(&self) -> Option<usize> {
        use DataError::*;
        match self {
            RaggedRow { row, .. }
            | NotANumber { row, .. }
            | NonFinite { row, .. }
            | ConversionOverflow { row, .. }
            | NotIncreasing { row, .. }
            | NotPositive { row, .. } => Some(*row),
            Csv { row, .. } => *row,
            _ => None,
        }
    }
}
