//! The reader: `dataset.toml` and the run CSVs to a validated [`Dataset`] plus a
//! [`LoadReport`]. The first problem found is returned; nothing is read past it.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Component, Path};

use crate::error::DataError;
use crate::model::{
    Column, Command, Dataset, Device, DeviceKind, Edge3, InputKind, Meta, Run, Table, TestKind,
    FORMAT,
};
use crate::report::{ConversionNote, LoadReport, RunReport, Site, Skipped, SKIPPED_ROWS_KEPT};
use crate::units::{known_suffixes, parse_name, NameError};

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

/// Top-level keys with a meaning; any other is kept in [`Meta::extra`].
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
    let (meta, device, heads) = read_toml(&toml_path, opts)?;

    let mut runs = Vec::with_capacity(heads.len());
    let mut reports = Vec::with_capacity(heads.len());
    for head in heads {
        let csv_path = dir.join(head.run.file_path());
        let (table, rows_read, skipped) = read_csv(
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

fn line_col(text: &str, byte: usize) -> (usize, usize) {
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
fn clip(s: &str) -> String {
    match s.char_indices().nth(40) {
        Some((i, _)) => format!("{}...", &s[..i]),
        None => s.to_string(),
    }
}

fn type_of(v: &toml::Value) -> String {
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

fn as_number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(x) => Some(*x),
        _ => None,
    }
}

/// Reads a `dataset.toml` into its parts.
fn read_toml(
    path: &Path,
    opts: &LoadOptions<'_>,
) -> Result<(Meta, Device, Vec<RunHead>), DataError> {
    let bytes = fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        action: "cannot read the dataset description",
        source,
    })?;
    let text = match String::from_utf8(bytes) {
        Ok(t) => t,
        Err(e) => {
            let good = e.utf8_error().valid_up_to();
            let text = String::from_utf8_lossy(e.as_bytes()).into_owned();
            let (line, column) = line_col(&text[..text.len().min(good)], good);
            return Err(DataError::Toml {
                path: path.to_path_buf(),
                line,
                column,
                message: "not valid UTF-8".into(),
            });
        }
    };
    let mut top: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        let (line, column) = e.span().map_or((0, 0), |s| line_col(&text, s.start));
        DataError::Toml {
            path: path.to_path_buf(),
            line,
            column,
            message: e.message().trim().to_string(),
        }
    })?;
    let p = || path.to_path_buf();
    let top_place = "top level";

    // format first, so a future format is named as such and not as a pile of other errors
    match top.get("format") {
        None => return Err(missing(path, top_place, "format")),
        Some(toml::Value::String(s)) if s == FORMAT => {}
        Some(other) => {
            return Err(DataError::UnknownFormat {
                path: p(),
                found: match other {
                    toml::Value::String(s) => format!("{:?}", clip(s)),
                    v => type_of(v),
                },
            })
        }
    }
    let name = take_string(&mut top, path, top_place, "name")?
        .ok_or_else(|| missing(path, top_place, "name"))?;
    if !is_safe_name(&name) {
        return Err(DataError::InvalidValue {
            path: p(),
            place: top_place.into(),
            key: "name".into(),
            message: format!("{name:?} is not a folder-safe identifier ([A-Za-z0-9._-], not starting with a dot)"),
        });
    }
    let title = take_string(&mut top, path, top_place, "title")?;
    let source = take_string(&mut top, path, top_place, "source")?;
    let synthetic = match top.remove("synthetic") {
        None => false,
        Some(toml::Value::Boolean(b)) => b,
        Some(v) => return Err(wrong(path, top_place, "synthetic", "a boolean", &v)),
    };
    let device = match top.remove("device") {
        None => return Err(missing(path, top_place, "device")),
        Some(toml::Value::Table(t)) => read_device(t, path, opts)?,
        Some(v) => return Err(wrong(path, top_place, "device", "a table ([device])", &v)),
    };
    let run_values = match top.remove("run") {
        None => return Err(DataError::NoRuns { path: p() }),
        Some(toml::Value::Array(a)) => a,
        Some(v) => {
            return Err(wrong(
                path,
                top_place,
                "run",
                "an array of tables ([[run]])",
                &v,
            ))
        }
    };
    top.remove("format");
    for (k, v) in &top {
        if has_non_finite(v) {
            return Err(invalid(
                path,
                top_place,
                k,
                "holds a non-finite number".into(),
            ));
        }
    }
    let meta = Meta {
        format: FORMAT.to_string(),
        name,
        title,
        source,
        synthetic,
        extra: top.into_iter().collect(),
    };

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
        let head = read_run(t, &place, device.kind, path)?;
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
    Ok((meta, device, heads))
}

fn missing(path: &Path, place: &str, key: &str) -> DataError {
    DataError::MissingKey {
        path: path.to_path_buf(),
        place: place.into(),
        key: key.into(),
    }
}

fn wrong(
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

fn invalid(path: &Path, place: &str, key: &str, message: String) -> DataError {
    DataError::InvalidValue {
        path: path.to_path_buf(),
        place: place.into(),
        key: key.into(),
        message,
    }
}

fn take_string(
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

/// Applies the unit rules to a `[[run]]` or `[run.command]` key.
fn convert_key(path: &Path, place: &str, key: &str) -> Result<crate::units::ParsedName, DataError> {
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

fn read_run(
    mut t: toml::Table,
    place0: &str,
    kind: DeviceKind,
    path: &Path,
) -> Result<RunHead, DataError> {
    let id = take_string(&mut t, path, place0, "id")?.ok_or_else(|| missing(path, place0, "id"))?;
    if !is_safe_name(&id) {
        return Err(invalid(
            path,
            place0,
            "id",
            format!(
                "{id:?} is not a folder-safe identifier ([A-Za-z0-9._-], not starting with a dot)"
            ),
        ));
    }
    let place = format!("run '{id}'");
    let test_s =
        take_string(&mut t, path, &place, "test")?.ok_or_else(|| missing(path, &place, "test"))?;
    let test: TestKind = test_s
        .parse()
        .map_err(|m| invalid(path, &place, "test", m))?;
    if !kind.supports(test) {
        return Err(DataError::TestNotSupported {
            path: path.to_path_buf(),
            run: id,
            test: test.to_string(),
            kind: kind.to_string(),
            supported: kind.supported_tests(),
        });
    }
    let file = take_string(&mut t, path, &place, "file")?;
    let edge = match take_string(&mut t, path, &place, "edge")? {
        None => None,
        Some(s) => {
            if kind != DeviceKind::ServovalveThreeWay {
                return Err(invalid(
                    path,
                    &place,
                    "edge",
                    format!("only a servovalve_3way has a tested edge, this is a {kind}"),
                ));
            }
            Some(
                s.parse::<Edge3>()
                    .map_err(|m| invalid(path, &place, "edge", m))?,
            )
        }
    };
    if kind == DeviceKind::ServovalveThreeWay && test == TestKind::NoLoadFlow && edge.is_none() {
        return Err(missing(
            path,
            &format!("{place} (no_load_flow on a servovalve_3way: \"PA\" or \"AT\")"),
            "edge",
        ));
    }
    let mut conversions = Vec::new();
    let command = match t.remove("command") {
        None => None,
        Some(toml::Value::Table(c)) => Some(read_command(c, path, &id, &mut conversions)?),
        Some(v) => {
            return Err(wrong(
                path,
                &place,
                "command",
                "a table ([run.command])",
                &v,
            ))
        }
    };
    let mut conditions = BTreeMap::new();
    let mut sources: BTreeMap<String, String> = BTreeMap::new();
    let mut extra = BTreeMap::new();
    for (k, v) in t {
        let Some(x) = as_number(&v) else {
            if has_non_finite(&v) {
                return Err(invalid(
                    path,
                    &place,
                    &k,
                    "holds a non-finite number".into(),
                ));
            }
            extra.insert(k, v);
            continue;
        };
        let parsed = convert_key(path, &place, &k)?;
        if !x.is_finite() {
            return Err(invalid(path, &place, &k, format!("{x} is not finite")));
        }
        let value = match &parsed.conversion {
            Some(c) => x * c.factor,
            None => x,
        };
        if !value.is_finite() {
            return Err(invalid(
                path,
                &place,
                &k,
                format!("{x} overflows when converted to {}", parsed.canonical),
            ));
        }
        if let Some(first) = sources.insert(parsed.canonical.clone(), k.clone()) {
            return Err(DataError::DuplicateName {
                path: path.to_path_buf(),
                place,
                first,
                second: k,
                canonical: parsed.canonical,
            });
        }
        if let Some(c) = parsed.conversion {
            conversions.push(ConversionNote {
                site: Site::Condition,
                from: k,
                to: parsed.canonical.clone(),
                conversion: c,
            });
        }
        conditions.insert(parsed.canonical, value);
    }
    if let Some(k) = extra.keys().find(|k| conditions.contains_key(*k)) {
        return Err(invalid(
            path,
            &place,
            k,
            "given both as a number and as a non-number".into(),
        ));
    }
    for c in test.required_conditions_for(kind) {
        if !conditions.contains_key(*c) {
            return Err(DataError::MissingCondition {
                path: path.to_path_buf(),
                run: id,
                test: test.to_string(),
                condition: (*c).into(),
            });
        }
    }
    if test == TestKind::PressureFlow
        && !conditions.contains_key("input_A")
        && !conditions.contains_key("input_V")
    {
        return Err(DataError::MissingCondition {
            path: path.to_path_buf(),
            run: id,
            test: test.to_string(),
            condition: "input_A or input_V (the fixed input)".into(),
        });
    }
    let run = Run {
        id,
        test,
        file,
        edge,
        conditions,
        extra,
        command,
        table: Table::new(),
    };
    Ok(RunHead { run, conversions })
}

fn read_command(
    t: toml::Table,
    path: &Path,
    id: &str,
    notes: &mut Vec<ConversionNote>,
) -> Result<Command, DataError> {
    let bad = |message: String| DataError::BadCommand {
        path: path.to_path_buf(),
        run: id.to_string(),
        message,
    };
    let place = format!("[run.command] of run '{id}'");
    let mut t_s: Option<Vec<f64>> = None;
    let mut input: Option<(InputKind, Vec<f64>)> = None;
    for (k, v) in t {
        let parsed = convert_key(path, &place, &k)?;
        let toml::Value::Array(items) = &v else {
            return Err(wrong(path, &place, &k, "an array of numbers", &v));
        };
        let factor = parsed.conversion.as_ref().map_or(1.0, |c| c.factor);
        let mut values = Vec::with_capacity(items.len());
        for (j, item) in items.iter().enumerate() {
            let x = as_number(item)
                .ok_or_else(|| bad(format!("{k}[{j}] is {}, not a number", type_of(item))))?;
            let y = x * factor;
            if !y.is_finite() {
                return Err(bad(format!(
                    "{k}[{j}] = {x} is not finite in {}",
                    parsed.canonical
                )));
            }
            values.push(y);
        }
        let slot_kind = match parsed.canonical.as_str() {
            "t_s" => None,
            "u_V" => Some(InputKind::Voltage),
            "i_A" => Some(InputKind::Current),
            other => {
                return Err(bad(format!(
                    "unexpected key {k} ({other}); expected t_s and one of u_V, i_A"
                )))
            }
        };
        if let Some(c) = parsed.conversion {
            notes.push(ConversionNote {
                site: Site::Command,
                from: k.clone(),
                to: parsed.canonical.clone(),
                conversion: c,
            });
        }
        match slot_kind {
            None if t_s.is_some() => return Err(bad("t_s given twice".into())),
            None => t_s = Some(values),
            Some(_) if input.is_some() => {
                return Err(bad("more than one input vector (u_V, i_A)".into()))
            }
            Some(kind) => input = Some((kind, values)),
        }
    }
    let t_s = t_s.ok_or_else(|| missing(path, &place, "t_s"))?;
    let (kind, values) = input.ok_or_else(|| missing(path, &place, "u_V or i_A"))?;
    if t_s.is_empty() {
        return Err(bad("t_s is empty".into()));
    }
    if t_s.len() != values.len() {
        return Err(bad(format!(
            "t_s has {} values, {} has {}",
            t_s.len(),
            kind.column(),
            values.len()
        )));
    }
    if let Some(j) = (1..t_s.len()).find(|&j| t_s[j] <= t_s[j - 1]) {
        return Err(bad(format!(
            "t_s is not strictly increasing: t_s[{j}] = {} after {}",
            t_s[j],
            t_s[j - 1]
        )));
    }
    Ok(Command { t_s, kind, values })
}

/// Reads one run's CSV: the table (rows with a missing required value skipped), the number of
/// data rows in the file, and the skipped rows grouped by column.
fn read_csv(
    path: &Path,
    toml_path: &Path,
    run: &Run,
    kind: DeviceKind,
    inputs_only: bool,
) -> Result<(Table, usize, Vec<Skipped>), DataError> {
    let p = || path.to_path_buf();
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(DataError::MissingRunFile {
                path: p(),
                run: run.id.clone(),
                toml: toml_path.to_path_buf(),
            })
        }
        Err(source) => {
            return Err(DataError::Io {
                path: p(),
                action: "cannot read the run's CSV",
                source,
            })
        }
    };
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_reader(bytes.as_slice());
    let csv_err = |e: csv::Error| DataError::Csv {
        path: p(),
        row: e
            .position()
            .map(|pos| LineCounter::new(&bytes).line_of(pos.byte() as usize)),
        message: e.to_string(),
    };
    let mut lines = LineCounter::new(&bytes);
    let mut rec = csv::ByteRecord::new();
    if !rdr.read_byte_record(&mut rec).map_err(csv_err)? {
        return Err(DataError::Csv {
            path: p(),
            row: None,
            message: "empty file: no header".into(),
        });
    }

    // header
    let mut columns: Vec<Column> = Vec::with_capacity(rec.len());
    let mut factors = Vec::with_capacity(rec.len());
    for (j, raw) in rec.iter().enumerate() {
        let raw = if j == 0 {
            raw.strip_prefix("\u{feff}".as_bytes()).unwrap_or(raw)
        } else {
            raw
        };
        let Ok(name) = std::str::from_utf8(raw) else {
            return Err(DataError::BadName {
                path: p(),
                place: format!("header, column {}", j + 1),
                name: String::from_utf8_lossy(raw).into_owned(),
                message: "not valid UTF-8".into(),
            });
        };
        let name = name.trim();
        let parsed = parse_name(name).map_err(|e| match e {
            NameError::UnknownUnit(unit) => DataError::UnknownUnit {
                path: p(),
                place: format!("column {name}"),
                unit,
                known: known_suffixes(),
            },
            NameError::Empty => DataError::BadName {
                path: p(),
                place: format!("header, column {}", j + 1),
                name: name.into(),
                message: "empty column name".into(),
            },
            NameError::EmptyQuantity => DataError::BadName {
                path: p(),
                place: format!("header, column {}", j + 1),
                name: name.into(),
                message: "no quantity before the unit".into(),
            },
        })?;
        if let Some(first) = columns.iter().find(|c| c.name == parsed.canonical) {
            return Err(DataError::DuplicateName {
                path: p(),
                place: "header".into(),
                first: first.source_name.clone(),
                second: name.into(),
                canonical: parsed.canonical,
            });
        }
        factors.push(parsed.conversion.as_ref().map(|c| c.factor));
        columns.push(Column {
            name: parsed.canonical,
            values: Vec::new(),
            source_name: name.to_string(),
            conversion: parsed.conversion,
        });
    }
    let ncols = columns.len();
    let index = |n: &str| columns.iter().position(|c| c.name == n);

    // required columns (DATA.md table); the input is u_V, else i_A (Run::input)
    let found = || {
        columns
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let missing_col = |column: &str| DataError::MissingColumn {
        path: p(),
        run: run.id.clone(),
        test: run.test.to_string(),
        column: column.into(),
        found: found(),
    };
    let mut required = Vec::new();
    for c in run.test.required_columns_for(kind) {
        if inputs_only && run.test.measured_columns().contains(c) {
            continue;
        }
        required.push(index(c).ok_or_else(|| missing_col(c))?);
    }
    if run.test.needs_input_column() {
        let i = index("u_V")
            .or_else(|| index("i_A"))
            .ok_or_else(|| missing_col("i_A or u_V"))?;
        required.push(i);
    }
    // The row axis: `t_s` (time series) or `f_Hz` (frequency response), strictly increasing.
    let axis = run.test.axis_column();
    let t_col = index(axis);

    let mut rows_read = 0usize;
    let mut skipped: Vec<Skipped> = Vec::new();
    let mut row = vec![f64::NAN; ncols];
    let mut last_t: Option<(f64, usize)> = None;
    while rdr.read_byte_record(&mut rec).map_err(csv_err)? {
        let line = lines.line_of(rec.position().map_or(0, |pos| pos.byte() as usize));
        rows_read += 1;
        if rec.len() != ncols {
            return Err(DataError::RaggedRow {
                path: p(),
                row: line,
                expected: ncols,
                found: rec.len(),
            });
        }
        for (j, raw) in rec.iter().enumerate() {
            row[j] = parse_field(raw, factors[j]).map_err(|e| {
                let column = columns[j].source_name.clone();
                let value = clip(String::from_utf8_lossy(raw).trim());
                match e {
                    FieldError::NotANumber => DataError::NotANumber {
                        path: p(),
                        row: line,
                        column,
                        value,
                    },
                    FieldError::NonFinite => DataError::NonFinite {
                        path: p(),
                        row: line,
                        column,
                        value,
                    },
                    FieldError::Overflow => DataError::ConversionOverflow {
                        path: p(),
                        row: line,
                        column,
                        value,
                        unit: columns[j].name.clone(),
                    },
                }
            })?;
        }
        if let Some(&j) = required.iter().find(|&&j| row[j].is_nan()) {
            let name = &columns[j].source_name;
            match skipped.iter_mut().find(|s| &s.column == name) {
                Some(s) => {
                    s.count += 1;
                    if s.first_rows.len() < SKIPPED_ROWS_KEPT {
                        s.first_rows.push(line);
                    }
                }
                None => skipped.push(Skipped {
                    column: name.clone(),
                    count: 1,
                    first_rows: vec![line],
                }),
            }
            continue;
        }
        if let Some(tj) = t_col {
            let t = row[tj];
            if !t.is_nan() {
                if axis == "f_Hz" && t <= 0.0 {
                    return Err(DataError::NotPositive {
                        path: p(),
                        row: line,
                        column: columns[tj].source_name.clone(),
                        value: t,
                    });
                }
                if let Some((prev, prev_line)) = last_t {
                    if t <= prev {
                        return Err(DataError::NotIncreasing {
                            path: p(),
                            row: line,
                            column: columns[tj].source_name.clone(),
                            value: t,
                            previous: prev,
                            previous_row: prev_line,
                        });
                    }
                }
                last_t = Some((t, line));
            }
        }
        for (c, v) in columns.iter_mut().zip(&row) {
            c.values.push(*v);
        }
    }
    if columns[0].values.is_empty() {
        return Err(DataError::NoRows {
            path: p(),
            read: rows_read,
        });
    }
    Ok((Table { columns }, rows_read, skipped))
}

/// 1-based line numbers from the byte offsets csv reports (its own line count is off after
/// CRLF line ends and blank lines). Queries must come in increasing order.
struct LineCounter<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> LineCounter<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        LineCounter {
            bytes,
            pos: 0,
            line: 1,
        }
    }

    /// The line of the record that csv says starts at `start`: csv points at the end of the
    /// previous terminator, so blank lines and the `\n` of a `\r\n` are skipped first.
    fn line_of(&mut self, start: usize) -> usize {
        let b = self.bytes;
        let mut s = start.min(b.len()).max(self.pos);
        while s < b.len() && matches!(b[s], b'\n' | b'\r') {
            s += 1;
        }
        for i in self.pos..s {
            if b[i] == b'\n' || (b[i] == b'\r' && b.get(i + 1) != Some(&b'\n')) {
                self.line += 1;
            }
        }
        self.pos = s;
        self.line
    }
}

enum FieldError {
    NotANumber,
    NonFinite,
    Overflow,
}

/// One CSV field: empty is missing (NaN); anything else must be a finite number.
fn parse_field(raw: &[u8], factor: Option<f64>) -> Result<f64, FieldError> {
    let s = std::str::from_utf8(raw)
        .map_err(|_| FieldError::NotANumber)?
        .trim();
    if s.is_empty() {
        return Ok(f64::NAN);
    }
    let x: f64 = s.parse().map_err(|_| FieldError::NotANumber)?;
    if !x.is_finite() {
        return Err(FieldError::NonFinite);
    }
    match factor {
        None => Ok(x),
        Some(f) => {
            let y = x * f;
            if y.is_finite() {
                Ok(y)
            } else {
                Err(FieldError::Overflow)
            }
        }
    }
}
