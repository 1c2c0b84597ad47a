//! The reader: `dataset.toml` and the run CSVs to a validated [`Dataset`] plus a
//! [`LoadReport`]. The first problem found is returned; nothing is read past it.
//!
//! One file per job: `description` reads `dataset.toml` (top level, `[device]`), `run` one
//! `[[run]]` table with its conditions and command, `table` one run's CSV, and `values` holds
//! the value checks and error builders they share.

mod description;
mod run;
mod table;
mod values;

use std::path::{Component, Path};

use crate::error::DataError;
use crate::model::{Dataset, Run};
use crate::report::{ConversionNote, LoadReport, RunReport, Site};

pub(crate) use values::has_non_finite;

/// Options of [`load_with`].
#[derive(Default, Clone, Copy)]
pub struct LoadOptions<'a> {
    /// When set, every numeric `[device]` key must satisfy it (the caller knows the MODEL.md
    /// section 5 symbols); a key it rejects is a [`DataError::UnknownParam`].
    pub known_param: Option<&'a dyn Fn(&str) -> bool>,
}

impl std::fmt::Debug for LoadOptions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadOptions")
            .field("known_param", &self.known_param.map(|_| "Fn(&str) -> bool"))
            .finish()
    }
}

/// Top-level keys with a meaning; any other is kept in [`crate::Meta::extra`].
pub(crate) const META_KEYS: [&str; 7] = [
    "format",
    "name",
    "title",
    "source",
    "synthetic",
    "device",
    "run",
];
/// `[[run]]` keys with a meaning besides the numeric conditions.
pub(crate) const RUN_KEYS: [&str; 5] = ["id", "test", "file", "edge", "command"];

/// Reads and validates the dataset in `dir` (or `dir/dataset.toml` given directly).
pub fn load(dir: impl AsRef<Path>) -> Result<(Dataset, LoadReport), DataError> {
    load_with(dir, &LoadOptions::default())
}

/// [`load`] with options.
pub fn load_with(
    dir: impl AsRef<Path>,
    opts: &LoadOptions<'_>,
) -> Result<(Dataset, LoadReport), DataError> {
    let mut dir = dir.as_ref().to_path_buf();
    if dir.file_name().is_some_and(|n| n == "dataset.toml") && dir.is_file() {
        dir.pop();
    }
    let toml_path = dir.join("dataset.toml");
    let (meta, device, heads) = description::read_toml(&toml_path, opts)?;

    let mut runs = Vec::with_capacity(heads.len());
    let mut reports = Vec::with_capacity(heads.len());
    for head in heads {
        let csv_path = dir.join(head.run.file_path());
        let (table, rows_read, skipped) = table::read_csv(
            &csv_path,
            &toml_path,
            &head.run,
            device.kind,
            meta.inputs_only(),
        )?;
        let mut conversions = head.conversions;
        for c in &table.columns {
            if let Some(conv) = &c.conversion {
                conversions.push(ConversionNote {
                    site: Site::Column,
                    from: c.source_name.clone(),
                    to: c.name.clone(),
                    conversion: conv.clone(),
                });
            }
        }
        let mut run = head.run;
        reports.push(RunReport {
            id: run.id.clone(),
            test: run.test,
            file: run.file_path(),
            rows_read,
            rows_kept: table.n_rows(),
            skipped,
            columns: table.columns.iter().map(|c| c.name.clone()).collect(),
            conditions: run
                .conditions
                .iter()
                .map(|(k, v)| (k.clone(), *v))
                .collect(),
            conversions,
        });
        run.table = table;
        runs.push(run);
    }
    let report = LoadReport {
        name: meta.name.clone(),
        kind: device.kind,
        synthetic: meta.synthetic,
        params: device.params.keys().cloned().collect(),
        runs: reports,
    };
    Ok((Dataset { meta, device, runs }, report))
}

/// A run as declared in `dataset.toml`, before its CSV is read.
struct RunHead {
    run: Run,
    conversions: Vec<ConversionNote>,
}

/// True for a folder-safe identifier: `[A-Za-z0-9._-]+`, not starting with a dot.
pub(crate) fn is_safe_name(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 200
        && !s.starts_with('.')
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// `file` must stay inside the dataset folder: a relative path of plain components.
pub(crate) fn check_file_path(file: &str) -> Result<String, String> {
    let p = Path::new(file);
    if file.is_empty() {
        return Err("empty path".into());
    }
    let mut parts = Vec::new();
    for c in p.components() {
        match c {
            Component::Normal(s) => parts.push(s.to_string_lossy().into_owned()),
            Component::CurDir => {}
            _ => {
                return Err(
                    "must be a relative path inside the dataset folder, without `..`".into(),
                )
            }
        }
    }
    if parts.is_empty() {
        return Err("names no file".into());
    }
    let norm = parts.join("/");
    if norm == "dataset.toml" {
        return Err("cannot be dataset.toml".into());
    }
    Ok(norm)
}
