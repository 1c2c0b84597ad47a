//! One `[[run]]` table: id, test, file, edge, command, then the numeric conditions.

use std::collections::BTreeMap;
use std::path::Path;

use super::values::{
    as_number, convert_key, has_non_finite, invalid, missing, take_string, type_of, wrong,
};
use super::{is_safe_name, RunHead};
use crate::error::DataError;
use crate::model::{Command, DeviceKind, Edge3, InputKind, Run, Table, TestKind};
use crate::report::{ConversionNote, Site};

/// The non-numeric `[[run]]` keys without a meaning, kept as written ([`Run::extra`]).
type Extra = BTreeMap<String, toml::Value>;

/// Reads one `[[run]]` (`place0` names it before its id is known): the named keys first, then
/// every numeric key as a condition through the unit rules, then the conditions its test needs.
pub(super) fn read_run(
    mut t: toml::Table,
    place0: &str,
    kind: DeviceKind,
    path: &Path,
) -> Result<RunHead, DataError> {
    let id = take_id(&mut t, place0, path)?;
    let place = format!("run '{id}'");
    let test = take_test(&mut t, &place, &id, kind, path)?;
    let file = take_string(&mut t, path, &place, "file")?;
    let edge = take_edge(&mut t, &place, kind, test, path)?;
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
    let (conditions, extra) = read_conditions(t, &place, path, &mut conversions)?;
    check_conditions(&conditions, &id, test, kind, path)?;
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

fn take_id(t: &mut toml::Table, place0: &str, path: &Path) -> Result<String, DataError> {
    let id = take_string(t, path, place0, "id")?.ok_or_else(|| missing(path, place0, "id"))?;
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
    Ok(id)
}

/// `test`, which the device kind must support.
fn take_test(
    t: &mut toml::Table,
    place: &str,
    id: &str,
    kind: DeviceKind,
    path: &Path,
) -> Result<TestKind, DataError> {
    let test_s =
        take_string(t, path, place, "test")?.ok_or_else(|| missing(path, place, "test"))?;
    let test: TestKind = test_s
        .parse()
        .map_err(|m| invalid(path, place, "test", m))?;
    if !kind.supports(test) {
        return Err(DataError::TestNotSupported {
            path: path.to_path_buf(),
            run: id.to_string(),
            test: test.to_string(),
            kind: kind.to_string(),
            supported: kind.supported_tests(),
        });
    }
    Ok(test)
}

/// `edge`: only on a servovalve_3way, where a `no_load_flow` needs it.
fn take_edge(
    t: &mut toml::Table,
    place: &str,
    kind: DeviceKind,
    test: TestKind,
    path: &Path,
) -> Result<Option<Edge3>, DataError> {
    let edge = match take_string(t, path, place, "edge")? {
        None => None,
        Some(s) => {
            if kind != DeviceKind::ServovalveThreeWay {
                return Err(invalid(
                    path,
                    place,
                    "edge",
                    format!("only a servovalve_3way has a tested edge, this is a {kind}"),
                ));
            }
            Some(
                s.parse::<Edge3>()
                    .map_err(|m| invalid(path, place, "edge", m))?,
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
    Ok(edge)
}

/// The keys left: numbers are conditions (converted to SI, each canonical name once), the
/// rest is kept as written.
fn read_conditions(
    t: toml::Table,
    place: &str,
    path: &Path,
    conversions: &mut Vec<ConversionNote>,
) -> Result<(BTreeMap<String, f64>, Extra), DataError> {
    let mut conditions = BTreeMap::new();
    let mut sources: BTreeMap<String, String> = BTreeMap::new();
    let mut extra = BTreeMap::new();
    for (k, v) in t {
        let Some(x) = as_number(&v) else {
            if has_non_finite(&v) {
                return Err(invalid(path, place, &k, "holds a non-finite number".into()));
            }
            extra.insert(k, v);
            continue;
        };
        let parsed = convert_key(path, place, &k)?;
        if !x.is_finite() {
            return Err(invalid(path, place, &k, format!("{x} is not finite")));
        }
        let value = match &parsed.conversion {
            Some(c) => x * c.factor,
            None => x,
        };
        if !value.is_finite() {
            return Err(invalid(
                path,
                place,
                &k,
                format!("{x} overflows when converted to {}", parsed.canonical),
            ));
        }
        if let Some(first) = sources.insert(parsed.canonical.clone(), k.clone()) {
            return Err(DataError::DuplicateName {
                path: path.to_path_buf(),
                place: place.to_string(),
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
            place,
            k,
            "given both as a number and as a non-number".into(),
        ));
    }
    Ok((conditions, extra))
}

/// The conditions the DATA.md test table lists for this test on this device.
fn check_conditions(
    conditions: &BTreeMap<String, f64>,
    id: &str,
    test: TestKind,
    kind: DeviceKind,
    path: &Path,
) -> Result<(), DataError> {
    let missing_condition = |condition: String| DataError::MissingCondition {
        path: path.to_path_buf(),
        run: id.to_string(),
        test: test.to_string(),
        condition,
    };
    for c in test.required_conditions_for(kind) {
        if !conditions.contains_key(*c) {
            return Err(missing_condition((*c).into()));
        }
    }
    if test == TestKind::PressureFlow
        && !conditions.contains_key("input_A")
        && !conditions.contains_key("input_V")
    {
        return Err(missing_condition(
            "input_A or input_V (the fixed input)".into(),
        ));
    }
    Ok(())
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
