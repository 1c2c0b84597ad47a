//! `dataset.toml`: the top level, `[device]`, and the list of `[[run]]` tables.

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

use super::run::read_run;
use super::values::{
    as_number, clip, has_non_finite, invalid, line_col, missing, take_string, type_of, wrong,
};
use super::{check_file_path, is_safe_name, LoadOptions, RunHead};
use crate::error::DataError;
use crate::model::{Device, DeviceKind, Meta, FORMAT};

const TOP_PLACE: &str = "top level";

/// Reads a `dataset.toml` into its parts: text, TOML, format, metadata, `[device]`, the
/// `[[run]]` values, the kept extra keys, then each run. The order fixes which error a file
/// with several problems reports.
pub(super) fn read_toml(
    path: &Path,
    opts: &LoadOptions<'_>,
) -> Result<(Meta, Device, Vec<RunHead>), DataError> {
    let text = read_text(path)?;
    let mut top = parse_top(path, &text)?;
    check_format(path, &top)?;
    let mut meta = take_meta(&mut top, path)?;
    let device = match top.remove("device") {
        None => return Err(missing(path, TOP_PLACE, "device")),
        Some(toml::Value::Table(t)) => read_device(t, path, opts)?,
        Some(v) => return Err(wrong(path, TOP_PLACE, "device", "a table ([device])", &v)),
    };
    let run_values = take_run_values(&mut top, path)?;
    meta.extra = take_extra(top, path)?;
    let heads = read_heads(run_values, device.kind, path)?;
    Ok((meta, device, heads))
}

/// The file as UTF-8; invalid bytes are a TOML error at their line and column.
fn read_text(path: &Path) -> Result<String, DataError> {
    let bytes = fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        action: "cannot read the dataset description",
        source,
    })?;
    match String::from_utf8(bytes) {
        Ok(t) => Ok(t),
        Err(e) => {
            let good = e.utf8_error().valid_up_to();
            let text = String::from_utf8_lossy(e.as_bytes()).into_owned();
            let (line, column) = line_col(&text[..text.len().min(good)], good);
            Err(DataError::Toml {
                path: path.to_path_buf(),
                line,
                column,
                message: "not valid UTF-8".into(),
            })
        }
    }
}

fn parse_top(path: &Path, text: &str) -> Result<toml::Table, DataError> {
    text.parse().map_err(|e: toml::de::Error| {
        let (line, column) = e.span().map_or((0, 0), |s| line_col(text, s.start));
        DataError::Toml {
            path: path.to_path_buf(),
            line,
            column,
            message: e.message().trim().to_string(),
        }
    })
}

/// `format` first, so a future format is named as such and not as a pile of other errors.
fn check_format(path: &Path, top: &toml::Table) -> Result<(), DataError> {
    match top.get("format") {
        None => Err(missing(path, TOP_PLACE, "format")),
        Some(toml::Value::String(s)) if s == FORMAT => Ok(()),
        Some(other) => Err(DataError::UnknownFormat {
            path: path.to_path_buf(),
            found: match other {
                toml::Value::String(s) => format!("{:?}", clip(s)),
                v => type_of(v),
            },
        }),
    }
}

/// `name`, `title`, `source`, `synthetic`; the extra keys are filled in last.
fn take_meta(top: &mut toml::Table, path: &Path) -> Result<Meta, DataError> {
    let name = take_string(top, path, TOP_PLACE, "name")?
        .ok_or_else(|| missing(path, TOP_PLACE, "name"))?;
    if !is_safe_name(&name) {
        return Err(DataError::InvalidValue {
            path: path.to_path_buf(),
            place: TOP_PLACE.into(),
            key: "name".into(),
            message: format!("{name:?} is not a folder-safe identifier ([A-Za-z0-9._-], not starting with a dot)"),
        });
    }
    let title = take_string(top, path, TOP_PLACE, "title")?;
    let source = take_string(top, path, TOP_PLACE, "source")?;
    let synthetic = match top.remove("synthetic") {
        None => false,
        Some(toml::Value::Boolean(b)) => b,
        Some(v) => return Err(wrong(path, TOP_PLACE, "synthetic", "a boolean", &v)),
    };
    Ok(Meta {
        format: FORMAT.to_string(),
        name,
        title,
        source,
        synthetic,
        extra: BTreeMap::new(),
    })
}

fn take_run_values(top: &mut toml::Table, path: &Path) -> Result<Vec<toml::Value>, DataError> {
    match top.remove("run") {
        None => Err(DataError::NoRuns {
            path: path.to_path_buf(),
        }),
        Some(toml::Value::Array(a)) => Ok(a),
        Some(v) => Err(wrong(
            path,
            TOP_PLACE,
            "run",
            "an array of tables ([[run]])",
            &v,
        )),
    }
}

/// The top-level keys left once the known ones are taken, kept as written when finite.
fn take_extra(
    mut top: toml::Table,
    path: &Path,
) -> Result<BTreeMap<String, toml::Value>, DataError> {
    top.remove("format");
    for (k, v) in &top {
        if has_non_finite(v) {
            return Err(invalid(
                path,
                TOP_PLACE,
                k,
                "holds a non-finite number".into(),
            ));
        }
    }
    Ok(top.into_iter().collect())
}

fn read_device(
    mut t: toml::Table,
    path: &Path,
    opts: &LoadOptions<'_>,
) -> Result<Device, DataError> {
    let place = "[device]";
    let kind_s =
        take_string(&mut t, path, place, "kind")?.ok_or_else(|| missing(path, place, "kind"))?;
    let kind: DeviceKind = kind_s
        .parse()
        .map_err(|m| invalid(path, place, "kind", m))?;
    let mut device = Device::new(kind);
    device.pilot_model = take_string(&mut t, path, place, "pilot_model")?;
    match t.remove("notes") {
        None => {}
        Some(toml::Value::Table(notes)) => {
            for (k, v) in notes {
                match v {
                    toml::Value::String(s) => {
                        device.notes.insert(k, s);
                    }
                    v => return Err(wrong(path, "[device.notes]", &k, "a string", &v)),
                }
            }
        }
        Some(v) => return Err(wrong(path, place, "notes", "a table ([device.notes])", &v)),
    }
    for (k, v) in t {
        let Some(x) = as_number(&v) else {
            return Err(wrong(
                path,
                place,
                &k,
                "a number (a parameter in SI units)",
                &v,
            ));
        };
        if !x.is_finite() {
            return Err(invalid(path, place, &k, format!("{x} is not finite")));
        }
        if let Some(known) = opts.known_param {
            if !known(&k) {
                return Err(DataError::UnknownParam {
                    path: path.to_path_buf(),
                    key: k,
                });
            }
        }
        device.params.insert(k, x);
    }
    Ok(device)
}

/// Each `[[run]]` in order; run ids and (normalised) CSV paths must be unique.
fn read_heads(
    run_values: Vec<toml::Value>,
    kind: DeviceKind,
    path: &Path,
) -> Result<Vec<RunHead>, DataError> {
    let p = || path.to_path_buf();
    if run_values.is_empty() {
        return Err(DataError::NoRuns { path: p() });
    }
    let mut heads: Vec<RunHead> = Vec::with_capacity(run_values.len());
    let mut files: BTreeMap<String, String> = BTreeMap::new();
    for (i, v) in run_values.into_iter().enumerate() {
        let place = format!("run #{}", i + 1);
        let toml::Value::Table(t) = v else {
            return Err(wrong(path, &place, "run", "a table ([[run]])", &v));
        };
        let head = read_run(t, &place, kind, path)?;
        if heads.iter().any(|h| h.run.id == head.run.id) {
            return Err(DataError::DuplicateRunId {
                path: p(),
                id: head.run.id,
            });
        }
        let norm =
            check_file_path(&head.run.file_path()).map_err(|message| DataError::InvalidValue {
                path: p(),
                place: format!("run '{}'", head.run.id),
                key: "file".into(),
                message,
            })?;
        if let Some(first) = files.insert(norm.clone(), head.run.id.clone()) {
            return Err(DataError::DuplicateRunFile {
                path: p(),
                first,
                second: head.run.id,
                file: norm,
            });
        }
        heads.push(head);
    }
    Ok(heads)
}
