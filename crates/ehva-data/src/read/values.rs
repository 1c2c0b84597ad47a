//! Value checks and error builders shared by the `dataset.toml` readers.

use std::path::Path;

use crate::error::DataError;
use crate::units::{known_suffixes, parse_name, NameError, ParsedName};

/// 1-based line and column (in characters) of byte `byte` of `text`.
pub(super) fn line_col(text: &str, byte: usize) -> (usize, usize) {
    let byte = byte.min(text.len());
    let before = &text.as_bytes()[..byte];
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let start = before
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |i| i + 1);
    let column = String::from_utf8_lossy(&before[start..]).chars().count() + 1;
    (line, column)
}

/// Values quoted in messages are cut to 40 characters.
pub(super) fn clip(s: &str) -> String {
    match s.char_indices().nth(40) {
        Some((i, _)) => format!("{}...", &s[..i]),
        None => s.to_string(),
    }
}

pub(super) fn type_of(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("a string {:?}", clip(s)),
        toml::Value::Integer(i) => format!("an integer {i}"),
        toml::Value::Float(x) => format!("a float {x}"),
        toml::Value::Boolean(b) => format!("a boolean {b}"),
        toml::Value::Datetime(d) => format!("a datetime {d}"),
        toml::Value::Array(_) => "an array".into(),
        toml::Value::Table(_) => "a table".into(),
    }
}

/// True when a kept value holds `nan` or `inf` anywhere: refused like any non-finite value
/// (and a NaN could not compare equal after a write).
pub(crate) fn has_non_finite(v: &toml::Value) -> bool {
    match v {
        toml::Value::Float(x) => !x.is_finite(),
        toml::Value::Array(a) => a.iter().any(has_non_finite),
        toml::Value::Table(t) => t.values().any(has_non_finite),
        _ => false,
    }
}

pub(super) fn as_number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(x) => Some(*x),
        _ => None,
    }
}

pub(super) fn missing(path: &Path, place: &str, key: &str) -> DataError {
    DataError::MissingKey {
        path: path.to_path_buf(),
        place: place.into(),
        key: key.into(),
    }
}

pub(super) fn wrong(
    path: &Path,
    place: &str,
    key: &str,
    expected: &'static str,
    found: &toml::Value,
) -> DataError {
    DataError::WrongType {
        path: path.to_path_buf(),
        place: place.into(),
        key: key.into(),
        expected,
        found: type_of(found),
    }
}

pub(super) fn invalid(path: &Path, place: &str, key: &str, message: String) -> DataError {
    DataError::InvalidValue {
        path: path.to_path_buf(),
        place: place.into(),
        key: key.into(),
        message,
    }
}

pub(super) fn take_string(
    t: &mut toml::Table,
    path: &Path,
    place: &str,
    key: &str,
) -> Result<Option<String>, DataError> {
    match t.remove(key) {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s)),
        Some(v) => Err(wrong(path, place, key, "a string", &v)),
    }
}

/// Applies the unit rules to a `[[run]]` or `[run.command]` key.
pub(super) fn convert_key(path: &Path, place: &str, key: &str) -> Result<ParsedName, DataError> {
    parse_name(key).map_err(|e| match e {
        NameError::UnknownUnit(unit) => DataError::UnknownUnit {
            path: path.to_path_buf(),
            place: format!("{place}, key {key}"),
            unit,
            known: known_suffixes(),
        },
        NameError::Empty => DataError::BadName {
            path: path.to_path_buf(),
            place: place.into(),
            name: key.into(),
            message: "empty key".into(),
        },
        NameError::EmptyQuantity => DataError::BadName {
            path: path.to_path_buf(),
            place: place.into(),
            name: key.into(),
            message: "no quantity before the unit".into(),
        },
    })
}
