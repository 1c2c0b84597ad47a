//! One run's CSV: header names and units, the columns the test needs, the rows.

use std::fs;
use std::path::Path;

use super::values::clip;
use crate::error::DataError;
use crate::model::{Column, DeviceKind, Run, Table};
use crate::report::{Skipped, SKIPPED_ROWS_KEPT};
use crate::units::{known_suffixes, parse_name, NameError};

/// Reads one run's CSV: the table (rows with a missing required value skipped), the number of
/// data rows in the file, and the skipped rows grouped by column. Steps: the file, the header
/// (names to SI columns), the required columns, the rows (parsed, skipped or checked along
/// the axis), and at least one row kept.
pub(super) fn read_csv(
    path: &Path,
    toml_path: &Path,
    run: &Run,
    kind: DeviceKind,
    inputs_only: bool,
) -> Result<(Table, usize, Vec<Skipped>), DataError> {
    let bytes = read_bytes(path, toml_path, run)?;
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_reader(bytes.as_slice());
    let mut rec = csv::ByteRecord::new();
    if !rdr
        .read_byte_record(&mut rec)
        .map_err(|e| csv_error(path, &bytes, e))?
    {
        return Err(DataError::Csv {
            path: path.to_path_buf(),
            row: None,
            message: "empty file: no header".into(),
        });
    }
    let (mut columns, factors) = read_header(&rec, path)?;
    let required = required_columns(&columns, run, kind, inputs_only, path)?;
    // The row axis: `t_s` (time series) or `f_Hz` (frequency response), strictly increasing.
    let axis_name = run.test.axis_column();
    let mut axis = RowAxis {
        col: columns.iter().position(|c| c.name == axis_name),
        frequency: axis_name == "f_Hz",
        last: None,
    };
    let mut rows = Rows {
        path,
        bytes: &bytes,
        factors: &factors,
        required: &required,
        read: 0,
        skipped: Vec::new(),
    };
    rows.read_all(&mut rdr, &mut rec, &mut columns, &mut axis)?;
    if columns[0].values.is_empty() {
        return Err(DataError::NoRows {
            path: path.to_path_buf(),
            read: rows.read,
        });
    }
    Ok((Table { columns }, rows.read, rows.skipped))
}

fn read_bytes(path: &Path, toml_path: &Path, run: &Run) -> Result<Vec<u8>, DataError> {
    match fs::read(path) {
        Ok(b) => Ok(b),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(DataError::MissingRunFile {
            path: path.to_path_buf(),
            run: run.id.clone(),
            toml: toml_path.to_path_buf(),
        }),
        Err(source) => Err(DataError::Io {
            path: path.to_path_buf(),
            action: "cannot read the run's CSV",
            source,
        }),
    }
}

fn csv_error(path: &Path, bytes: &[u8], e: csv::Error) -> DataError {
    DataError::Csv {
        path: path.to_path_buf(),
        row: e
            .position()
            .map(|pos| LineCounter::new(bytes).line_of(pos.byte() as usize)),
        message: e.to_string(),
    }
}

/// The header: one empty SI column per name, with the factor that converts its unit.
fn read_header(
    rec: &csv::ByteRecord,
    path: &Path,
) -> Result<(Vec<Column>, Vec<Option<f64>>), DataError> {
    let p = || path.to_path_buf();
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
        let bad_name = |message: &str| DataError::BadName {
            path: p(),
            place: format!("header, column {}", j + 1),
            name: name.into(),
            message: message.into(),
        };
        let parsed = parse_name(name).map_err(|e| match e {
            NameError::UnknownUnit(unit) => DataError::UnknownUnit {
                path: p(),
                place: format!("column {name}"),
                unit,
                known: known_suffixes(),
            },
            NameError::Empty => bad_name("empty column name"),
            NameError::EmptyQuantity => bad_name("no quantity before the unit"),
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
    Ok((columns, factors))
}

/// Indices of the columns a row needs (DATA.md table); the input is u_V, else i_A
/// (`Run::input`). An input set may leave out the measured columns.
fn required_columns(
    columns: &[Column],
    run: &Run,
    kind: DeviceKind,
    inputs_only: bool,
    path: &Path,
) -> Result<Vec<usize>, DataError> {
    let index = |n: &str| columns.iter().position(|c| c.name == n);
    let found = || {
        columns
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let missing_col = |column: &str| DataError::MissingColumn {
        path: path.to_path_buf(),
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
    Ok(required)
}

/// The row axis column, if present: positive for a frequency, strictly increasing over the
/// kept rows (empty fields left out).
struct RowAxis {
    col: Option<usize>,
    frequency: bool,
    last: Option<(f64, usize)>,
}

impl RowAxis {
    fn check(
        &mut self,
        row: &[f64],
        line: usize,
        columns: &[Column],
        path: &Path,
    ) -> Result<(), DataError> {
        let Some(tj) = self.col else {
            return Ok(());
        };
        let t = row[tj];
        if t.is_nan() {
            return Ok(());
        }
        if self.frequency && t <= 0.0 {
            return Err(DataError::NotPositive {
                path: path.to_path_buf(),
                row: line,
                column: columns[tj].source_name.clone(),
                value: t,
            });
        }
        if let Some((prev, prev_line)) = self.last {
            if t <= prev {
                return Err(DataError::NotIncreasing {
                    path: path.to_path_buf(),
                    row: line,
                    column: columns[tj].source_name.clone(),
                    value: t,
                    previous: prev,
                    previous_row: prev_line,
                });
            }
        }
        self.last = Some((t, line));
        Ok(())
    }
}

/// The data rows of one CSV and what became of them.
struct Rows<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    factors: &'a [Option<f64>],
    required: &'a [usize],
    /// Data rows in the file.
    read: usize,
    skipped: Vec<Skipped>,
}

impl Rows<'_> {
    /// Every record after the header: parsed, then skipped when a required value is empty,
    /// else checked along the axis and appended to the columns.
    fn read_all(
        &mut self,
        rdr: &mut csv::Reader<&[u8]>,
        rec: &mut csv::ByteRecord,
        columns: &mut [Column],
        axis: &mut RowAxis,
    ) -> Result<(), DataError> {
        let mut lines = LineCounter::new(self.bytes);
        let mut row = vec![f64::NAN; columns.len()];
        while rdr
            .read_byte_record(rec)
            .map_err(|e| csv_error(self.path, self.bytes, e))?
        {
            let line = lines.line_of(rec.position().map_or(0, |pos| pos.byte() as usize));
            self.read += 1;
            self.parse_record(rec, line, columns, &mut row)?;
            if let Some(&j) = self.required.iter().find(|&&j| row[j].is_nan()) {
                self.skip(&columns[j].source_name, line);
                continue;
            }
            axis.check(&row, line, columns, self.path)?;
            for (c, v) in columns.iter_mut().zip(&row) {
                c.values.push(*v);
            }
        }
        Ok(())
    }

    /// One record into `row` (SI), or the error naming its line and column.
    fn parse_record(
        &self,
        rec: &csv::ByteRecord,
        line: usize,
        columns: &[Column],
        row: &mut [f64],
    ) -> Result<(), DataError> {
        let p = || self.path.to_path_buf();
        if rec.len() != columns.len() {
            return Err(DataError::RaggedRow {
                path: p(),
                row: line,
                expected: columns.len(),
                found: rec.len(),
            });
        }
        for (j, raw) in rec.iter().enumerate() {
            row[j] = parse_field(raw, self.factors[j]).map_err(|e| {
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
        Ok(())
    }

    /// Counts a skipped row under the first required column it lacks.
    fn skip(&mut self, name: &str, line: usize) {
        match self.skipped.iter_mut().find(|s| s.column == name) {
            Some(s) => {
                s.count += 1;
                if s.first_rows.len() < SKIPPED_ROWS_KEPT {
                    s.first_rows.push(line);
                }
            }
            None => self.skipped.push(Skipped {
                column: name.to_string(),
                count: 1,
                first_rows: vec![line],
            }),
        }
    }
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
