//! Deterministic robustness test: seeded mutations of small copies of the bundled datasets
//! (and of the full-feature one). `load` must return, never panic; every error must name a
//! file of the dataset; every dataset that loads must survive a write and read back equal.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use crate::tests::{bundled, full_feature, TempDir};
use crate::{load, write, DataError};

/// SplitMix64: tiny, seeded, good enough to pick mutations.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }

    fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }
}

/// A dataset held in memory as (relative path, bytes), CSVs cut to a few rows.
struct Base {
    files: Vec<(String, Vec<u8>)>,
}

fn collect(dir: &Path, rel: &str, out: &mut Vec<(String, Vec<u8>)>, keep_lines: usize) {
    let mut entries: Vec<_> = std::fs::read_dir(dir.join(rel))
        .unwrap()
        .map(|e| e.unwrap())
        .collect();
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let name = e.file_name().to_string_lossy().into_owned();
        let r = if rel.is_empty() {
            name.clone()
        } else {
            format!("{rel}/{name}")
        };
        if e.file_type().unwrap().is_dir() {
            collect(dir, &r, out, keep_lines);
            continue;
        }
        let bytes = std::fs::read(e.path()).unwrap();
        let bytes = if name.ends_with(".csv") {
            let text = String::from_utf8(bytes).unwrap();
            let mut cut: String = text.split_inclusive('\n').take(keep_lines).collect();
            if !cut.ends_with('\n') {
                cut.push('\n');
            }
            cut.into_bytes()
        } else {
            bytes
        };
        out.push((r, bytes));
    }
}

fn base_of(dir: &Path, keep_lines: usize) -> Base {
    let mut files = Vec::new();
    collect(dir, "", &mut files, keep_lines);
    Base { files }
}

const NASTY: &[&str] = &[
    "é",
    "\u{feff}",
    "\u{0}",
    "😀",
    "\r",
    "\n",
    "\"",
    ",",
    ",,",
    "=",
    "[[run]]\n",
    "[device]\n",
    "[run.command]\n",
    "\\",
    "\"\"\"",
    "'",
    "#",
    "\t",
    "\u{2028}",
    "𝕏",
    "\u{7f}",
    "[",
    "{",
    "id = \"a\"\n",
];

const NUMBERS: &[&str] = &[
    "1e999",
    "-1e999",
    "1e308",
    "-1e308",
    "1e-320",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "+inf",
    "infinity",
    "-0",
    "0x10",
    "1_000",
    "+5",
    "",
    " ",
    "1e",
    ".",
    "-",
    "9999999999999999999999",
    "1.7976931348623157e309",
    "0.0.0",
    "1,5",
    "٣",
];

const HEADERS: &[&str] = &[
    "t_s",
    "t_ms",
    "u_V",
    "i_A",
    "i_mA",
    "q_m3s",
    "q_lpm",
    "q_gpm",
    "dp_bar",
    "pl_psi",
    "y_m",
    "y_mm",
    "sample",
    "x_um",
    "q_cfm",
    "T_C",
    "",
    "_s",
    "s_",
    "a_b_c_Pa",
    "pA_MPa",
    "y_m",
    "\"quoted\"",
];

fn lines(b: &[u8]) -> Vec<Vec<u8>> {
    b.split_inclusive(|&c| c == b'\n')
        .map(|l| l.to_vec())
        .collect()
}

/// Byte offsets of runs of number-like characters.
fn number_spans(b: &[u8]) -> Vec<(usize, usize)> {
    let is_num = |c: u8| c.is_ascii_digit() || matches!(c, b'.' | b'e' | b'-' | b'+');
    let mut spans = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_digit() {
            let mut s = i;
            while s > 0 && is_num(b[s - 1]) {
                s -= 1;
            }
            let mut e = i;
            while e < b.len() && is_num(b[e]) {
                e += 1;
            }
            spans.push((s, e));
            i = e;
        } else {
            i += 1;
        }
    }
    spans
}

fn mutate_once(rng: &mut SplitMix64, data: &mut Vec<u8>, is_toml: bool) {
    match rng.below(11) {
        0 => {
            // byte flip
            if !data.is_empty() {
                let i = rng.below(data.len());
                data[i] = rng.next() as u8;
            }
        }
        1 | 2 => {
            // delete or duplicate a line
            let mut ls = lines(data);
            if !ls.is_empty() {
                let i = rng.below(ls.len());
                if rng.below(2) == 0 {
                    ls.remove(i);
                } else {
                    let l = ls[i].clone();
                    ls.insert(i, l);
                }
            }
            *data = ls.concat();
        }
        3 => {
            // truncate
            let n = rng.below(data.len() + 1);
            data.truncate(n);
        }
        4 => {
            // insert random unicode
            let i = rng.below(data.len() + 1);
            let s = rng.pick(NASTY).as_bytes().to_vec();
            data.splice(i..i, s);
        }
        5 | 6 => {
            // replace a number with huge / NaN / inf / junk text
            let spans = number_spans(data);
            if !spans.is_empty() {
                let (s, e) = *rng.pick(&spans);
                let with = rng.pick(NUMBERS).as_bytes().to_vec();
                data.splice(s..e, with);
            }
        }
        7 => {
            // swap two lines (TOML) or two header names (CSV)
            let mut ls = lines(data);
            if ls.len() >= 2 {
                if is_toml {
                    let (i, j) = (rng.below(ls.len()), rng.below(ls.len()));
                    ls.swap(i, j);
                } else {
                    let head = String::from_utf8_lossy(&ls[0]).trim_end().to_string();
                    let mut names: Vec<&str> = head.split(',').collect();
                    let (i, j) = (rng.below(names.len()), rng.below(names.len()));
                    names.swap(i, j);
                    ls[0] = format!("{}\n", names.join(",")).into_bytes();
                }
            }
            *data = ls.concat();
        }
        8 => {
            // remove a key (TOML) or rename a header field (CSV)
            let mut ls = lines(data);
            if is_toml {
                let keys: Vec<usize> = (0..ls.len()).filter(|&i| ls[i].contains(&b'=')).collect();
                if !keys.is_empty() {
                    ls.remove(*rng.pick(&keys));
                }
            } else if !ls.is_empty() {
                let head = String::from_utf8_lossy(&ls[0]).trim_end().to_string();
                let mut names: Vec<String> = head.split(',').map(str::to_string).collect();
                let i = rng.below(names.len());
                names[i] = rng.pick(HEADERS).to_string();
                ls[0] = format!("{}\n", names.join(",")).into_bytes();
            }
            *data = ls.concat();
        }
        9 => {
            // an empty field or an extra/missing comma somewhere
            let i = rng.below(data.len() + 1);
            let s = *rng.pick(&[",", "", ",,\n", "\n,"]);
            data.splice(i..i, s.bytes());
        }
        _ => {
            // random bytes
            let i = rng.below(data.len() + 1);
            let n = 1 + rng.below(8);
            let junk: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
            data.splice(i..i, junk);
        }
    }
}

/// Loads `dir` without letting a panic escape; checks what an error says.
fn check_load(dir: &Path, case: &str) -> Option<crate::Dataset> {
    let result = catch_unwind(AssertUnwindSafe(|| load(dir)));
    let result = result.unwrap_or_else(|_| panic!("load panicked on {case}"));
    match result {
        Ok((ds, _)) => Some(ds),
        Err(e) => {
            check_error(&e, dir, case);
            None
        }
    }
}

fn check_error(e: &DataError, dir: &Path, case: &str) {
    let m = e.to_string();
    let p = e.path();
    assert!(
        p.starts_with(dir) && p != dir,
        "{case}: error names no file of the dataset: {m}"
    );
    assert!(
        m.starts_with(&p.display().to_string()),
        "{case}: message does not start with the file: {m}"
    );
}

fn materialise(dir: &Path, files: &[(String, Vec<u8>)]) {
    for (rel, bytes) in files {
        let p = dir.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
}

#[test]
fn seeded_mutations_never_panic() {
    let full = full_feature();
    let bases = [
        base_of(&bundled().join("bench-flow-3way"), 8),
        base_of(&bundled().join("bench-lift"), 8),
        base_of(&bundled().join("real-servovalve-5329"), 8),
        base_of(full.path(), 100),
    ];
    let work = TempDir::new("fuzz");
    let dirs: Vec<PathBuf> = (0..bases.len())
        .map(|i| work.path().join(format!("d{i}")))
        .collect();
    for (d, b) in dirs.iter().zip(&bases) {
        materialise(d, &b.files);
        assert!(
            load(d).is_ok(),
            "the unmutated base {} must load",
            d.display()
        );
    }
    let out = work.path().join("out");
    let mut rng = SplitMix64(0x5EED_DA7A);
    let (mut ok, mut err) = (0usize, 0usize);
    const CASES: usize = 3000;
    for case in 0..CASES {
        let bi = rng.below(bases.len());
        let (base, dir) = (&bases[bi], &dirs[bi]);
        // dataset.toml a third of the time, else one of the CSVs
        let toml_i = base
            .files
            .iter()
            .position(|(r, _)| r == "dataset.toml")
            .unwrap();
        let fi = if rng.below(3) == 0 {
            toml_i
        } else {
            rng.below(base.files.len())
        };
        let (rel, orig) = &base.files[fi];
        let mut data = orig.clone();
        let n = 1 + if rng.below(4) == 0 { rng.below(4) } else { 0 };
        for _ in 0..n {
            mutate_once(&mut rng, &mut data, fi == toml_i);
        }
        let path = dir.join(rel);
        let removed = rng.below(50) == 0;
        if removed {
            std::fs::remove_file(&path).unwrap();
        } else {
            std::fs::write(&path, &data).unwrap();
        }
        let label = format!("case {case} ({} {rel}, {n} mutations)", dir.display());
        if let Some(ds) = check_load(dir, &label) {
            ok += 1;
            let w = catch_unwind(AssertUnwindSafe(|| write(&ds, &out)));
            match w.unwrap_or_else(|_| panic!("write panicked on {label}")) {
                Ok(()) => {
                    let back = check_load(&out, &label)
                        .unwrap_or_else(|| panic!("{label}: written copy does not load"));
                    assert!(back == ds, "{label}: written copy differs");
                }
                Err(e) => panic!("{label}: a loaded dataset cannot be written: {e}"),
            }
        } else {
            err += 1;
        }
        std::fs::write(&path, orig).unwrap();
    }
    // the mix must exercise both outcomes
    assert!(ok > CASES / 20 && err > CASES / 4, "ok {ok}, err {err}");
}

/// Found by the fuzz run (seed 1, case 12322): `checked = nan` inside a kept top-level table
/// loaded, and then could not read back equal (NaN != NaN in a `toml::Value`). Non-finite
/// numbers in kept values are now refused like any other.
#[test]
fn regression_nan_inside_a_kept_table() {
    let toml = "format = \"ehva-dataset/1\"\nname = \"t\"\n[calibration]\nchecked = nan\n\
                [device]\nkind = \"servovalve_4way\"\n[[run]]\nid = \"a\"\ntest = \"internal_leakage\"\n\
                supply_pressure_Pa = 1e6\nlimits = [1.0, inf]\n";
    let d = TempDir::new("reg-nan").files(&[
        ("dataset.toml", toml),
        ("runs/a.csv", "i_A,q_m3s\n0,1e-6\n"),
    ]);
    let e = load(d.path()).unwrap_err();
    assert!(
        e.to_string()
            .ends_with("dataset.toml: top level: key `calibration`: holds a non-finite number"),
        "{e}"
    );
    let fixed = toml.replace("checked = nan", "checked = 1.0");
    let d = TempDir::new("reg-nan").files(&[
        ("dataset.toml", &fixed),
        ("runs/a.csv", "i_A,q_m3s\n0,1e-6\n"),
    ]);
    let e = load(d.path()).unwrap_err();
    assert!(
        e.to_string()
            .ends_with("dataset.toml: run 'a': key `limits`: holds a non-finite number"),
        "{e}"
    );
    // and the writer refuses to produce one
    let fixed = fixed.replace("limits = [1.0, inf]", "limits = [1.0, 2.0]");
    let d = TempDir::new("reg-nan").files(&[
        ("dataset.toml", &fixed),
        ("runs/a.csv", "i_A,q_m3s\n0,1e-6\n"),
    ]);
    let (mut ds, _) = load(d.path()).unwrap();
    ds.meta.extra.insert(
        "x".into(),
        toml::Value::Array(vec![toml::Value::Float(f64::NAN)]),
    );
    let e = write(&ds, d.path().join("out")).unwrap_err();
    assert!(
        e.to_string()
            .contains("meta.extra key x holds a non-finite number"),
        "{e}"
    );
}

/// Deeply nested arrays and inline tables must be refused by the TOML parser, not overflow
/// the stack (an abort `catch_unwind` could not catch).
#[test]
fn regression_deep_nesting_is_refused() {
    for (open, close) in [("[", "]"), ("{a=", "}")] {
        let deep = format!(
            "format = \"ehva-dataset/1\"\nname = \"t\"\nx = {}1{}\n",
            open.repeat(100_000),
            close.repeat(100_000)
        );
        let d = TempDir::new("deep").files(&[("dataset.toml", &deep)]);
        let e = load(d.path()).unwrap_err();
        assert!(matches!(e, DataError::Toml { line: 3, .. }), "{e}");
    }
}
