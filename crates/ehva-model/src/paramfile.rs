//! Parameter files: flat TOML, `symbol = value`, SI units (MODEL.md section 5 symbols).
//! Tables (`[stderr]`, `[ci95]`, ...) written by `ehva fit` are ignored on read. The one
//! reader and writer of parameter files: `ehva fit --out`, `diagnose --out`, the studies and
//! `--params`/`--fix` all go through it.

use std::collections::BTreeMap;
use std::path::Path;

use ehva_sim::Params;

/// A parameter file's problem, naming the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum ParamFileError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not valid TOML: {message}")]
    Toml { path: String, message: String },
    #[error("{path}: key `{key}`: {message}")]
    Key {
        path: String,
        key: String,
        message: String,
    },
}

/// Reads `symbol = value` pairs, in file order of the symbols (sorted), checking each symbol.
pub fn read(path: &Path) -> Result<BTreeMap<String, f64>, ParamFileError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ParamFileError::Io {
        path: p.clone(),
        source,
    })?;
    parse(&text, &p)
}

/// Parses the text of a parameter file; `origin` names it in errors.
pub fn parse(text: &str, origin: &str) -> Result<BTreeMap<String, f64>, ParamFileError> {
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ParamFileError::Toml {
            path: origin.to_string(),
            message: e.to_string().trim().replace('\n', " "),
        })?;
    let mut out = BTreeMap::new();
    for (key, value) in table {
        let v = match value {
            toml::Value::Table(_) => continue,
            toml::Value::Float(f) => f,
            toml::Value::Integer(i) => i as f64,
            toml::Value::String(s) if s == "inf" => f64::INFINITY,
            other => {
                return Err(ParamFileError::Key {
                    path: origin.to_string(),
                    key,
                    message: format!("expected a number in SI units, found {}", other.type_str()),
                })
            }
        };
        if !Params::is_symbol(&key) {
            return Err(ParamFileError::Key {
                path: origin.to_string(),
                message: format!(
                    "not a MODEL.md section 5 symbol (run `ehva params` for the list){}",
                    suggest(&key)
                        .map(|s| format!("; did you mean `{s}`?"))
                        .unwrap_or_default()
                ),
                key,
            });
        }
        if v.is_nan() || (v.is_infinite() && key != "k_st") {
            return Err(ParamFileError::Key {
                path: origin.to_string(),
                key,
                message: "not a finite number".into(),
            });
        }
        out.insert(key, v);
    }
    Ok(out)
}

/// Applies pairs to a parameter set (symbols were checked on read).
pub fn apply(params: &mut Params, pairs: &BTreeMap<String, f64>) {
    for (k, v) in pairs {
        params
            .set(k, *v)
            .expect("symbols and values checked on read");
    }
}

/// Formats a flat parameter file, one `symbol = value` a line with the unit as a comment.
pub fn format(pairs: &BTreeMap<String, f64>, header: &str) -> String {
    let mut s = String::new();
    for line in header.lines() {
        s.push_str("# ");
        s.push_str(line);
        s.push('\n');
    }
    for (k, v) in pairs {
        let unit = Params::unit(k).unwrap_or("");
        s.push_str(&format!("{k} = {}  # {unit}\n", fmt_f64(*v)));
    }
    s
}

/// A value as every parameter file writes it: the shortest round-trip form that TOML reads as
/// a float; an infinite value (a rigid seat, `k_st`) as the string `"inf"`, which [`parse`]
/// reads back (`"-inf"` is written for completeness and refused on read, like every
/// non-finite value but `k_st = inf`).
pub fn fmt_f64(v: f64) -> String {
    if v.is_infinite() {
        return if v > 0.0 { "\"inf\"" } else { "\"-inf\"" }.into();
    }
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'E']) || s.contains("NaN") {
        s
    } else {
        format!("{s}.0")
    }
}

fn suggest(key: &str) -> Option<&'static str> {
    let lower = key.to_ascii_lowercase();
    ehva_sim::SYMBOLS
        .iter()
        .map(|p| p.symbol)
        .find(|s| s.to_ascii_lowercase() == lower)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_flat_symbols_and_skips_tables() {
        let m = parse(
            "k = 20000\nF_0 = 210.5\nk_st = \"inf\"\n[stderr]\nk = 3.0\n",
            "p.toml",
        )
        .unwrap();
        assert_eq!(m["k"], 20000.0);
        assert_eq!(m["F_0"], 210.5);
        assert!(m["k_st"].is_infinite());
        assert_eq!(m.len(), 3);
    }

    #[test]
    fn unknown_symbol_names_file_key_and_suggests() {
        let e = parse("f_0 = 1.0\n", "my.toml").unwrap_err().to_string();
        assert!(
            e.contains("my.toml") && e.contains("f_0") && e.contains("F_0"),
            "{e}"
        );
        let e = parse("k = \"x\"\n", "my.toml").unwrap_err().to_string();
        assert!(e.contains("expected a number"), "{e}");
        let e = parse("k = = 1\n", "my.toml").unwrap_err().to_string();
        assert!(e.contains("my.toml") && e.contains("TOML"), "{e}");
    }

    #[test]
    fn format_reads_back_identically() {
        let mut m = BTreeMap::new();
        m.insert("k".to_string(), 20000.0);
        m.insert("V0".to_string(), 1.234_567_890_123e-6);
        m.insert("k_st".to_string(), f64::INFINITY);
        let text = format(&m, "fitted by ehva");
        assert_eq!(parse(&text, "x").unwrap(), m);
    }
}
