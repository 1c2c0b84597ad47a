//! The writer: a [`Dataset`] to a folder that [`crate::load`] reads back equal.
//!
//! The folder is written into a temporary sibling, read back and compared, and only then put
//! in place, so a failure leaves whatever was at the target untouched.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::DataError;
use crate::model::{Dataset, DeviceKind, Run, FORMAT};
use crate::read::{check_file_path, has_non_finite, is_safe_name, load, META_KEYS, RUN_KEYS};
use crate::units::is_canonical;

/// Writes `ds` to `dir` (created if needed). An existing `dir` must be empty or a dataset
/// folder (holding a `dataset.toml`); it is replaced whole.
pub fn write(ds: &Dataset, dir: impl AsRef<Path>) -> Result<(), DataError> {
    let dir = dir.as_ref();
    check(ds, dir)?;
    let refuse = |reason: String| DataError::WriteRefused {
        path: dir.to_path_buf(),
        reason,
    };
    let exists = match fs::symlink_metadata(dir) {
        Ok(m) if m.is_dir() => true,
        Ok(_) => return Err(refuse("it exists and is not a folder".into())),
        Err(_) => false,
    };
    if exists && !dir.join("dataset.toml").is_file() {
        let empty = fs::read_dir(dir)
            .map_err(|source| io(dir, "cannot list the folder", source))?
            .next()
            .is_none();
        if !empty {
            return Err(refuse(
                "the folder exists and holds no dataset.toml: not a dataset folder".into(),
            ));
        }
    }
    let leaf = dir
        .file_name()
        .ok_or_else(|| refuse("the path names no folder".into()))?
        .to_string_lossy()
        .into_owned();
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    fs::create_dir_all(&parent)
        .map_err(|source| io(&parent, "cannot create the folder", source))?;

    let tmp = sibling(&parent, &leaf, "tmp");
    let result = write_into(ds, &tmp).and_then(|()| verify(ds, &tmp, dir));
    if let Err(e) = result {
        let _ = fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if exists {
        let old = sibling(&parent, &leaf, "old");
        if let Err(source) = fs::rename(dir, &old) {
            let _ = fs::remove_dir_all(&tmp);
            return Err(io(dir, "cannot move the old dataset aside", source));
        }
        if let Err(source) = fs::rename(&tmp, dir) {
            let _ = fs::rename(&old, dir);
            let _ = fs::remove_dir_all(&tmp);
            return Err(io(dir, "cannot put the new dataset in place", source));
        }
        // the new dataset is in place; a left-over hidden folder is untidy but harmless
        let _ = fs::remove_dir_all(&old);
    } else if let Err(source) = fs::rename(&tmp, dir) {
        let _ = fs::remove_dir_all(&tmp);
        return Err(io(dir, "cannot put the new dataset in place", source));
    }
    Ok(())
}

fn io(path: &Path, action: &'static str, source: std::io::Error) -> DataError {
    DataError::Io {
        path: path.to_path_buf(),
        action,
        source,
    }
}

fn sibling(parent: &Path, leaf: &str, what: &str) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    parent.join(format!(".{leaf}.{what}-{}-{n}-{nanos}", std::process::id()))
}

/// What the reader would refuse or change, said in terms of the in-memory dataset.
fn check(ds: &Dataset, dir: &Path) -> Result<(), DataError> {
    let bad = |reason: String| DataError::WriteRefused {
        path: dir.to_path_buf(),
        reason,
    };
    if ds.meta.format != FORMAT {
        return Err(bad(format!(
            "format {:?} is not {FORMAT:?}",
            ds.meta.format
        )));
    }
    if !is_safe_name(&ds.meta.name) {
        return Err(bad(format!(
            "name {:?} is not a folder-safe identifier",
            ds.meta.name
        )));
    }
    if let Some(k) = ds
        .meta
        .extra
        .keys()
        .find(|k| META_KEYS.contains(&k.as_str()))
    {
        return Err(bad(format!("meta.extra holds the reserved key {k}")));
    }
    if let Some(k) = ds
        .meta
        .extra
        .iter()
        .find(|(_, v)| has_non_finite(v))
        .map(|(k, _)| k)
    {
        return Err(bad(format!("meta.extra key {k} holds a non-finite number")));
    }
    if let Some(k) = ds
        .device
        .params
        .keys()
        .find(|k| *k == "kind" || *k == "notes" || *k == "pilot_model")
    {
        return Err(bad(format!(
            "[device] parameter {k} clashes with the key of that name"
        )));
    }
    if let Some((k, v)) = ds.device.params.iter().find(|(_, v)| !v.is_finite()) {
        return Err(bad(format!("[device] parameter {k} = {v} is not finite")));
    }
    if ds.runs.is_empty() {
        return Err(bad("the dataset has no runs".into()));
    }
    let mut files = BTreeSet::new();
    for r in &ds.runs {
        let w = |m: String| bad(format!("run '{}': {m}", r.id));
        if !is_safe_name(&r.id) {
            return Err(w("the id is not a folder-safe identifier".into()));
        }
        let file = check_file_path(&r.file_path()).map_err(|m| w(format!("file: {m}")))?;
        if !files.insert(file.clone()) {
            return Err(w(format!("file {file} is used by another run")));
        }
        for (k, v) in &r.conditions {
            if !is_canonical(k) {
                return Err(w(format!("condition {k} is not a canonical SI name")));
            }
            if !v.is_finite() {
                return Err(w(format!("condition {k} = {v} is not finite")));
            }
        }
        for (k, v) in &r.extra {
            if RUN_KEYS.contains(&k.as_str()) || r.conditions.contains_key(k) {
                return Err(w(format!("extra key {k} is reserved or also a condition")));
            }
            if matches!(v, toml::Value::Integer(_) | toml::Value::Float(_)) {
                return Err(w(format!(
                    "extra key {k} is a number: numbers belong in conditions"
                )));
            }
            if has_non_finite(v) {
                return Err(w(format!("extra key {k} holds a non-finite number")));
            }
        }
        check_table(r, ds.device.kind, ds.meta.inputs_only()).map_err(w)?;
    }
    Ok(())
}

fn check_table(r: &Run, kind: DeviceKind, inputs_only: bool) -> Result<(), String> {
    let n = r.table.n_rows();
    if n == 0 {
        return Err("the table has no rows".into());
    }
    let mut names = BTreeSet::new();
    for c in &r.table.columns {
        if c.name.trim() != c.name || !is_canonical(&c.name) {
            return Err(format!("column {:?} is not a canonical SI name", c.name));
        }
        if !names.insert(c.name.as_str()) {
            return Err(format!("column {} appears twice", c.name));
        }
        if c.values.len() != n {
            return Err(format!(
                "column {} has {} values, the table {n} rows",
                c.name,
                c.values.len()
            ));
        }
        if let Some(i) = c.values.iter().position(|v| v.is_infinite()) {
            return Err(format!("column {} row {i} is infinite", c.name));
        }
    }
    let mut required: Vec<&str> = r.test.required_columns_for(kind).to_vec();
    if inputs_only {
        required.retain(|c| !r.test.measured_columns().contains(c));
    }
    if r.test.needs_input_column() {
        if let Some((kind, _)) = r.input() {
            required.push(kind.column());
        }
    }
    for name in required {
        if let Some(i) = r
            .table
            .get(name)
            .and_then(|v| v.iter().position(|x| x.is_nan()))
        {
            return Err(format!(
                "required column {name} is missing a value in row {i} (the reader would skip the row)"
            ));
        }
    }
    Ok(())
}

/// Reads `tmp` back and compares; errors name the target `dir`, not the temporary folder.
fn verify(ds: &Dataset, tmp: &Path, dir: &Path) -> Result<(), DataError> {
    let readback = |message: String| DataError::ReadBack {
        path: dir.to_path_buf(),
        message: message.replace(&tmp.display().to_string(), &dir.display().to_string()),
    };
    let (back, _) = load(tmp).map_err(|e| readback(e.to_string()))?;
    if back == *ds {
        Ok(())
    } else {
        Err(readback(first_difference(ds, &back)))
    }
}

fn first_difference(a: &Dataset, b: &Dataset) -> String {
    if a.meta != b.meta {
        return "the top-level keys differ".into();
    }
    if a.device != b.device {
        return "[device] differs".into();
    }
    if a.runs.len() != b.runs.len() {
        return format!("{} runs written, {} read", a.runs.len(), b.runs.len());
    }
    for (ra, rb) in a.runs.iter().zip(&b.runs) {
        if ra.table != rb.table {
            for (ca, cb) in ra.table.columns.iter().zip(&rb.table.columns) {
                if ca != cb {
                    return format!("run '{}': column {} differs", ra.id, ca.name);
                }
            }
            return format!("run '{}': the columns differ", ra.id);
        }
        if ra != rb {
            return format!("run '{}': the [[run]] table differs", ra.id);
        }
    }
    "the datasets differ".into()
}

fn write_into(ds: &Dataset, tmp: &Path) -> Result<(), DataError> {
    fs::create_dir(tmp).map_err(|source| io(tmp, "cannot create the temporary folder", source))?;
    let toml_path = tmp.join("dataset.toml");
    fs::write(&toml_path, toml_text(ds))
        .map_err(|source| io(&toml_path, "cannot write", source))?;
    for r in &ds.runs {
        let path = tmp.join(r.file_path());
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent)
                .map_err(|source| io(parent, "cannot create the folder", source))?;
        }
        write_csv(r, &path)?;
    }
    Ok(())
}

fn write_csv(r: &Run, path: &Path) -> Result<(), DataError> {
    let file = fs::File::create(path).map_err(|source| io(path, "cannot create", source))?;
    let mut w = csv::WriterBuilder::new().from_writer(std::io::BufWriter::new(file));
    let err = |e: csv::Error| DataError::Csv {
        path: path.to_path_buf(),
        row: None,
        message: format!("cannot write: {e}"),
    };
    w.write_record(r.table.columns.iter().map(|c| c.name.as_str()))
        .map_err(err)?;
    let mut fields: Vec<String> = vec![String::new(); r.table.columns.len()];
    for i in 0..r.table.n_rows() {
        for (f, c) in fields.iter_mut().zip(&r.table.columns) {
            f.clear();
            let v = c.values[i];
            if !v.is_nan() {
                f.push_str(&csv_number(v));
            }
        }
        w.write_record(&fields).map_err(err)?;
    }
    let mut inner = w
        .into_inner()
        .map_err(|e| io(path, "cannot write", e.into_error()))?;
    inner
        .flush()
        .map_err(|source| io(path, "cannot write", source))
}

/// Shortest round-trip form, without a trailing `.0`: `-10`, `1e-6`, `0.0002129956`.
pub(crate) fn csv_number(v: f64) -> String {
    let s = format!("{v:?}");
    match s.strip_suffix(".0") {
        Some(t) => t.to_string(),
        None => s,
    }
}

/// A TOML float: Rust's shortest round-trip form (always has `.` or an exponent). Finite only.
fn toml_float(v: f64) -> String {
    format!("{v:?}")
}

fn toml_key(k: &str) -> String {
    if !k.is_empty()
        && k.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        k.to_string()
    } else {
        toml_basic_string(k)
    }
}

fn escape_into(out: &mut String, s: &str, multiline: bool) {
    for ch in s.chars() {
        match ch {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' if multiline => out.push('\n'),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20 || c as u32 == 0x7f => {
                let _ = write!(out, "\\u{:04X}", c as u32);
            }
            c => out.push(c),
        }
    }
}

fn toml_basic_string(s: &str) -> String {
    let mut out = String::from("\"");
    escape_into(&mut out, s, false);
    out.push('"');
    out
}

/// Multi-line text stays readable as a `"""` string.
fn toml_string(s: &str) -> String {
    if !s.contains('\n') {
        return toml_basic_string(s);
    }
    let mut out = String::from("\"\"\"\n");
    escape_into(&mut out, s, true);
    out.push_str("\"\"\"");
    out
}

/// An arbitrary kept value (`extra`), inline.
fn toml_value(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => toml_string(s),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(x) if x.is_nan() => "nan".into(),
        toml::Value::Float(x) if x.is_infinite() => (if *x > 0.0 { "inf" } else { "-inf" }).into(),
        toml::Value::Float(x) => toml_float(*x),
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::Datetime(d) => d.to_string(),
        toml::Value::Array(a) => {
            let items: Vec<String> = a.iter().map(toml_value).collect();
            format!("[{}]", items.join(", "))
        }
        toml::Value::Table(t) => {
            if t.is_empty() {
                return "{}".into();
            }
            let items: Vec<String> = t
                .iter()
                .map(|(k, v)| format!("{} = {}", toml_key(k), toml_value(v)))
                .collect();
            format!("{{ {} }}", items.join(", "))
        }
    }
}

fn toml_floats(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| toml_float(*x)).collect();
    format!("[{}]", items.join(", "))
}

/// `dataset.toml`: format first, then name, title, source, synthetic, other top-level keys,
/// `[device]`, `[device.notes]`, and each `[[run]]` with its `[run.command]`.
pub(crate) fn toml_text(ds: &Dataset) -> String {
    let mut s = String::new();
    let m = &ds.meta;
    let _ = writeln!(s, "format = {}", toml_string(&m.format));
    let _ = writeln!(s, "name = {}", toml_string(&m.name));
    if let Some(t) = &m.title {
        let _ = writeln!(s, "title = {}", toml_string(t));
    }
    if let Some(t) = &m.source {
        let _ = writeln!(s, "source = {}", toml_string(t));
    }
    let _ = writeln!(s, "synthetic = {}", m.synthetic);
    for (k, v) in &m.extra {
        let _ = writeln!(s, "{} = {}", toml_key(k), toml_value(v));
    }
    let _ = writeln!(
        s,
        "\n[device]\nkind = {}",
        toml_string(ds.device.kind.as_str())
    );
    if let Some(pm) = &ds.device.pilot_model {
        let _ = writeln!(s, "pilot_model = {}", toml_string(pm));
    }
    for (k, v) in &ds.device.params {
        let _ = writeln!(s, "{} = {}", toml_key(k), toml_float(*v));
    }
    if !ds.device.notes.is_empty() {
        s.push_str("[device.notes]\n");
        for (k, v) in &ds.device.notes {
            let _ = writeln!(s, "{} = {}", toml_key(k), toml_string(v));
        }
    }
    for r in &ds.runs {
        let _ = writeln!(
            s,
            "\n[[run]]\nid = {}\ntest = {}",
            toml_string(&r.id),
            toml_string(r.test.as_str())
        );
        if let Some(f) = &r.file {
            let _ = writeln!(s, "file = {}", toml_string(f));
        }
        if let Some(e) = r.edge {
            let _ = writeln!(s, "edge = {}", toml_string(e.as_str()));
        }
        for (k, v) in &r.conditions {
            let _ = writeln!(s, "{} = {}", toml_key(k), toml_float(*v));
        }
        for (k, v) in &r.extra {
            let _ = writeln!(s, "{} = {}", toml_key(k), toml_value(v));
        }
        if let Some(c) = &r.command {
            let _ = writeln!(
                s,
                "[run.command]\nt_s = {}\n{} = {}",
                toml_floats(&c.t_s),
                c.kind.column(),
                toml_floats(&c.values)
            );
        }
    }
    s
}
