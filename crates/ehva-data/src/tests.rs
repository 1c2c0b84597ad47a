//! Reader, writer and error tests over small hand-made datasets and the bundled ones.

use std::path::{Path, PathBuf};

use crate::*;

/// A temporary folder removed on drop (no `tempfile` dependency).
pub(crate) struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        use std::sync::atomic::{AtomicU64, Ordering};
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let p =
            std::env::temp_dir().join(format!("ehva-data-test-{}-{tag}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    /// Writes files given relative to the folder.
    pub fn files(self, files: &[(&str, &str)]) -> Self {
        for (rel, text) in files {
            let p = self.0.join(rel);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
        }
        self
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub(crate) fn bundled() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

const HEAD_4WAY: &str = r#"format = "ehva-dataset/1"
name = "t"
[device]
kind = "servovalve_4way"
"#;

const RUN_A: &str = r#"
[[run]]
id = "a"
test = "no_load_flow"
supply_pressure_Pa = 1e6
tank_pressure_Pa = 0.0
"#;

/// A 4-way dataset with one no-load-flow run `a` whose CSV is `csv`.
fn one_run(csv: &str) -> TempDir {
    let toml = format!("{HEAD_4WAY}{RUN_A}");
    TempDir::new("one").files(&[("dataset.toml", &toml), ("runs/a.csv", csv)])
}

fn with_toml(toml: &str, csvs: &[(&str, &str)]) -> TempDir {
    let d = TempDir::new("t").files(&[("dataset.toml", toml)]);
    d.files(csvs)
}

fn err_of(d: &TempDir) -> DataError {
    match load(d.path()) {
        Ok(_) => panic!("expected an error for {}", d.path().display()),
        Err(e) => e,
    }
}

fn msg(d: &TempDir) -> String {
    let e = err_of(d);
    let m = e.to_string();
    assert!(
        m.starts_with(&e.path().display().to_string()),
        "message does not start with its file: {m}"
    );
    m.replace(&d.path().display().to_string(), "D")
}

/// The synthetic dataset with every feature: notes, command, lab units in columns,
/// conditions and command, NaNs, skipped rows, extra columns and keys, `file`.
pub(crate) fn full_feature() -> TempDir {
    let toml = r#"format = "ehva-dataset/1"
name = "full-feature"
title = "Every feature of the layout"
source = """
line one, with "quotes" and a \\ backslash
line two	tabbed, unicode: µ ° é 😀
"""
synthetic = true
operator = "A. N. Other"
tags = ["x", "y"]
[calibration]
sensor = "LVDT-7"
checked = 2024-05-01

[device]
kind = "valve_drive"
A = 7.854e-5
k = 20000
"weird key" = 1.5
[device.notes]
A = "piston bore 10 mm, drawing 12-03"
k = "spring \"210 N\" closed"

[[run]]
id = "lift_1"
test = "lift_trace"
file = "traces/lift one.csv"
supply_pressure_MPa = 10.0
tank_pressure_Pa = -0.0
spring_preload_N = 210
engine_speed_rpm = 3000
closed_loop = false
operator_note = "cold oil"
[run.command]
t_ms = [0.0, 2.0, 12.0, 50.0]
u_V = [0.0, 10.0, -1.2, 0.0]

[[run]]
id = "lift_2"
test = "lift_trace"
supply_pressure_Pa = 8e6
spring_preload_N = 250.0
[run.command]
t_s = [0.0, 0.5]
i_mA = [0, 40]
"#;
    let lift1 = "\u{feff}t_ms,u_V, y_mm ,pA_bar,i_mA,note\r\n\
                 0,0,0,1.5,0,7\r\n\
                 1,10,,2.0,50,\r\n\
                 2,10,0.5,,50,1e-300\r\n\
                 \"3\",10,1.25,40,51,-0\r\n\
                 4,,1.5,41,52,3\r\n";
    let lift2 = "t_s,i_A,y_um,x_um,pcyl_psi,dp_kPa\n0,0.01,0,1,0,0\n0.001,0.02,10,2,100,5\n0.002,0.03,20,3,,6\n";
    TempDir::new("full").files(&[
        ("dataset.toml", toml),
        ("traces/lift one.csv", lift1),
        ("runs/lift_2.csv", lift2),
    ])
}

#[test]
fn full_feature_loads_with_conversions_nans_and_skips() {
    let d = full_feature();
    let (ds, rep) = load(d.path()).unwrap();
    assert_eq!(ds.meta.name, "full-feature");
    assert!(ds.meta.synthetic);
    assert!(ds.meta.source.as_deref().unwrap().contains("😀"));
    assert_eq!(ds.meta.extra["operator"].as_str(), Some("A. N. Other"));
    assert!(ds.meta.extra["calibration"].is_table());
    assert_eq!(ds.device.kind, DeviceKind::ValveDrive);
    assert_eq!(ds.device.params["k"], 20000.0);
    assert_eq!(ds.device.params["weird key"], 1.5);
    assert_eq!(ds.device.notes["k"], "spring \"210 N\" closed");

    let r1 = ds.run("lift_1").unwrap();
    assert_eq!(r1.file.as_deref(), Some("traces/lift one.csv"));
    assert_eq!(r1.supply_pressure_pa(), Some(10.0e6));
    assert_eq!(
        r1.condition("tank_pressure_Pa").unwrap().to_bits(),
        (-0.0f64).to_bits()
    );
    assert_eq!(r1.spring_preload_n(), Some(210.0));
    assert_eq!(r1.condition("engine_speed_rpm"), Some(3000.0));
    assert_eq!(r1.extra["closed_loop"].as_bool(), Some(false));
    let c = r1.command.as_ref().unwrap();
    assert_eq!(c.kind, InputKind::Voltage);
    assert_eq!(c.t_s, vec![0.0, 2.0 * 1e-3, 12.0 * 1e-3, 50.0 * 1e-3]);
    assert_eq!(c.value_at(0.013), Some(-1.2));
    // line 3 has an empty y (required): skipped; line 6 has an empty u_V (the input): skipped
    assert_eq!(r1.table.n_rows(), 3);
    assert_eq!(r1.t_s().unwrap(), &[0.0, 2.0 * 1e-3, 3.0 * 1e-3]);
    assert_eq!(
        r1.table.get("y_m").unwrap(),
        &[0.0, 0.5 * 1e-3, 1.25 * 1e-3]
    );
    let p = r1.table.get("pA_Pa").unwrap();
    assert_eq!(p[0], 1.5e5);
    assert!(p[1].is_nan(), "an empty optional field is NaN");
    assert_eq!(p[2], 40e5);
    assert_eq!(
        r1.table.get("i_A").unwrap(),
        &[0.0, 50.0 * 1e-3, 51.0 * 1e-3]
    );
    assert_eq!(r1.table.get("note").unwrap()[1], 1e-300);
    assert_eq!(
        r1.table.get("note").unwrap()[2].to_bits(),
        (-0.0f64).to_bits()
    );
    let (kind, u) = r1.input().unwrap();
    assert_eq!(kind, InputKind::Voltage);
    assert_eq!(u, &[0.0, 10.0, 10.0]);
    let y = r1.table.column("y_m").unwrap();
    assert_eq!(y.source_name, "y_mm");
    assert_eq!(y.conversion.as_ref().unwrap().factor, 1e-3);

    let r2 = ds.run("lift_2").unwrap();
    assert_eq!(r2.command.as_ref().unwrap().kind, InputKind::Current);
    assert_eq!(r2.command.as_ref().unwrap().values, vec![0.0, 40.0 * 1e-3]);
    assert_eq!(r2.input().unwrap().0, InputKind::Current);
    assert_eq!(
        r2.table.get("y_m").unwrap(),
        &[0.0, 10.0 * 1e-6, 20.0 * 1e-6]
    );
    assert_eq!(r2.table.get("pcyl_Pa").unwrap()[1], 100.0 * 6894.757293168);
    assert_eq!(r2.table.get("dp_Pa").unwrap()[2], 6e3);
    assert_eq!(r2.tank_pressure_pa(), None);

    let rr = &rep.runs[0];
    assert_eq!((rr.rows_read, rr.rows_kept, rr.rows_skipped()), (5, 3, 2));
    assert_eq!(rr.skipped.len(), 2);
    assert_eq!(
        (
            rr.skipped[0].column.as_str(),
            rr.skipped[0].first_rows.as_slice()
        ),
        ("y_mm", &[3][..])
    );
    assert_eq!(
        (
            rr.skipped[1].column.as_str(),
            rr.skipped[1].first_rows.as_slice()
        ),
        ("u_V", &[6][..])
    );
    // t_ms, y_mm, pA_bar, i_mA columns; supply_pressure_MPa; the command's t_ms
    assert_eq!(rr.conversions.len(), 6);
    // lift_2: y_um, x_um, pcyl_psi, dp_kPa columns; the command's i_mA
    assert_eq!(rep.conversions(), 6 + 5);
    assert_eq!(rep.rows_skipped(), 2);
    let text = rep.to_string();
    for want in [
        "dataset full-feature (valve_drive, synthetic): 2 runs; lift_trace x2",
        "rows: 8 read, 6 kept, 2 skipped; 11 unit conversions",
        "known [device] parameters (3): A, k, weird key",
        "    skipped: 1 row with an empty y_mm (line 3); 1 row with an empty u_V (line 6)",
        "    units: [run.command] t_ms -> t_s (x 1e-3), [run] supply_pressure_MPa -> supply_pressure_Pa (x 1e6), \
         t_ms -> t_s (x 1e-3), y_mm -> y_m (x 1e-3), pA_bar -> pA_Pa (x 1e5), i_mA -> i_A (x 1e-3)\n",
        "engine_speed_rpm=3000 spring_preload_N=210 supply_pressure_Pa=1e7 tank_pressure_Pa=-0\n",
        "[t_s u_V y_m pA_Pa i_A note]",
    ] {
        assert!(text.contains(want), "report lacks {want:?}:\n{text}");
    }
}

#[test]
fn full_feature_round_trips() {
    let d = full_feature();
    let (ds, _) = load(d.path()).unwrap();
    let out = TempDir::new("full-out");
    let target = out.path().join("copy");
    write(&ds, &target).unwrap();
    let (back, rep) = load(&target).unwrap();
    assert_eq!(back, ds);
    assert_eq!(rep.conversions(), 0, "the writer writes SI names");
    assert_eq!(rep.rows_skipped(), 0);
    assert!(target.join("traces/lift one.csv").is_file());
    let csv = std::fs::read_to_string(target.join("traces/lift one.csv")).unwrap();
    assert!(
        csv.starts_with(
            "t_s,u_V,y_m,pA_Pa,i_A,note\n0,0,0,150000,0,7\n0.002,10,0.0005,,0.05,1e-300\n"
        ),
        "{csv}"
    );
    let toml = std::fs::read_to_string(target.join("dataset.toml")).unwrap();
    assert!(
        toml.starts_with("format = \"ehva-dataset/1\"\nname = \"full-feature\"\ntitle = "),
        "{toml}"
    );
    assert!(toml.contains("tank_pressure_Pa = -0.0"));
    assert!(toml
        .contains("[run.command]\nt_s = [0.0, 0.002, 0.012, 0.05]\nu_V = [0.0, 10.0, -1.2, 0.0]"));
    // writing what was read back gives the same bytes
    let target2 = out.path().join("copy2");
    write(&back, &target2).unwrap();
    assert_eq!(
        std::fs::read(target.join("dataset.toml")).unwrap(),
        std::fs::read(target2.join("dataset.toml")).unwrap()
    );
}

#[test]
fn bundled_datasets_load() {
    let (flow, rep) = load(bundled().join("bench-flow-3way")).unwrap();
    assert_eq!(flow.device.kind, DeviceKind::ServovalveThreeWay);
    assert_eq!(flow.runs.len(), 10);
    assert_eq!(flow.run("AT_4MPa").unwrap().edge, Some(Edge3::AT));
    assert_eq!(flow.run("PA_2MPa").unwrap().supply_pressure_pa(), Some(2e6));
    assert_eq!(flow.device.params["x_max"], 0.00025);
    assert_eq!(rep.rows_kept(), 10 * 801);
    assert_eq!(flow.runs[0].table.get("q_m3s").unwrap()[0], -1.471293e-07);
    assert_eq!(flow.runs[0].input().unwrap().0, InputKind::Voltage);

    let (lift, rep) = load(bundled().join("bench-lift")).unwrap();
    assert_eq!(lift.runs.len(), 8);
    assert_eq!(rep.rows_kept(), 8 * 3001);
    assert_eq!(lift.device.notes.len(), 3);
    let c = lift.runs[1].command.as_ref().unwrap();
    assert_eq!(c.values, vec![0.0, 10.0, -10.0]);
    assert_eq!(lift.runs[0].t_s().unwrap()[1], 2e-5);

    let (real, rep) = load(bundled().join("real-servovalve-5329").join("dataset.toml")).unwrap();
    assert!(!real.meta.synthetic);
    assert!(real.device.params.is_empty());
    assert_eq!(real.tests().len(), 4);
    let perf = real.run("performance").unwrap();
    assert_eq!(perf.fixed_input(), Some((InputKind::Current, 0.025)));
    assert_eq!(perf.input(), None);
    assert_eq!(rep.rows_skipped(), 0);
    let text = rep.to_string();
    assert!(text.contains("internal_leakage x6"), "{text}");
}

#[test]
fn bundled_datasets_round_trip() {
    let out = TempDir::new("bundled");
    for name in ["bench-flow-3way", "bench-lift", "real-servovalve-5329"] {
        let (ds, rep) = load(bundled().join(name)).unwrap();
        let target = out.path().join(name);
        write(&ds, &target).unwrap();
        let (back, rep2) = load(&target).unwrap();
        assert!(back == ds, "{name} does not read back equal");
        assert_eq!(rep2.rows_kept(), rep.rows_kept());
        // bitwise, column by column (== already is; this makes the claim explicit)
        for (a, b) in ds.runs.iter().zip(&back.runs) {
            for (ca, cb) in a.table.columns.iter().zip(&b.table.columns) {
                assert!(ca
                    .values
                    .iter()
                    .zip(&cb.values)
                    .all(|(x, y)| x.to_bits() == y.to_bits()));
            }
        }
    }
}

#[test]
fn writer_replaces_a_dataset_and_refuses_other_folders() {
    let d = one_run("i_A,q_m3s\n0.1,1e-4\n0.2,2e-4\n");
    let (mut ds, _) = load(d.path()).unwrap();
    let out = TempDir::new("w");

    // a folder that is not a dataset is left alone
    let other = out.path().join("photos");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("cat.jpg"), "meow").unwrap();
    let e = write(&ds, &other).unwrap_err();
    assert!(matches!(e, DataError::WriteRefused { .. }), "{e}");
    assert!(e.to_string().contains("not a dataset folder"), "{e}");
    assert_eq!(
        std::fs::read_to_string(other.join("cat.jpg")).unwrap(),
        "meow"
    );
    let file = out.path().join("plain-file");
    std::fs::write(&file, "x").unwrap();
    assert!(matches!(
        write(&ds, &file),
        Err(DataError::WriteRefused { .. })
    ));

    // an empty folder and an existing dataset are fine
    let target = out.path().join("ds");
    std::fs::create_dir_all(&target).unwrap();
    write(&ds, &target).unwrap();
    ds.meta.title = Some("second".into());
    write(&ds, &target).unwrap();
    assert_eq!(
        load(&target).unwrap().0.meta.title.as_deref(),
        Some("second")
    );

    // a failing write leaves the old dataset as it was
    let before = std::fs::read(target.join("dataset.toml")).unwrap();
    let mut bad = ds.clone();
    bad.runs[0].table.columns[1].values[1] = f64::NAN; // required q_m3s
    let e = write(&bad, &target).unwrap_err();
    assert!(e.to_string().contains("required column q_m3s"), "{e}");
    let mut bad2 = ds.clone();
    bad2.runs[0].table.columns[0].values = vec![0.1]; // ragged
    assert!(write(&bad2, &target).is_err());
    let mut bad3 = ds.clone();
    bad3.runs[0].table.columns[0].name = "i_mA".into();
    assert!(write(&bad3, &target)
        .unwrap_err()
        .to_string()
        .contains("not a canonical SI name"));
    let mut bad_dev = ds.clone();
    bad_dev.device.params.insert("kind".into(), 1.0);
    assert!(write(&bad_dev, &target)
        .unwrap_err()
        .to_string()
        .contains("clashes"));
    let mut bad_cond = ds.clone();
    bad_cond.runs[0]
        .conditions
        .insert("supply_pressure_Pa".into(), f64::INFINITY);
    assert!(write(&bad_cond, &target)
        .unwrap_err()
        .to_string()
        .contains("is not finite"));
    let mut bad4 = ds.clone();
    bad4.runs[0].id = "../escape".into();
    assert!(write(&bad4, &target).is_err());
    assert_eq!(std::fs::read(target.join("dataset.toml")).unwrap(), before);

    // a failure found only by reading back (t_s decreasing) also leaves it untouched
    let mut bad5 = ds.clone();
    bad5.runs[0]
        .table
        .columns
        .push(Column::new("t_s", vec![1.0, 0.5]));
    let e = write(&bad5, &target).unwrap_err();
    assert!(matches!(e, DataError::ReadBack { .. }), "{e}");
    assert!(e.to_string().contains("t_s"), "{e}");
    assert!(
        !e.to_string().contains(".tmp-"),
        "names the temporary folder: {e}"
    );
    assert_eq!(std::fs::read(target.join("dataset.toml")).unwrap(), before);

    // no temporary siblings are left behind
    let leftovers: Vec<_> = std::fs::read_dir(out.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn writer_builds_from_code() {
    let mut ds = Dataset {
        meta: Meta::new("from-code"),
        device: Device::new(DeviceKind::ServovalveThreeWay),
        runs: vec![Run::new(
            "PA_1",
            TestKind::NoLoadFlow,
            Table::new()
                .with("u_V", vec![-1.0, 0.0, 1.0])
                .with("q_m3s", vec![0.0, 1e-6, 2e-6])
                .with("dp_Pa", vec![f64::NAN, 1e6, f64::NAN]),
        )],
    };
    ds.device.params.insert("k_x".into(), 0.0025);
    ds.runs[0].edge = Some(Edge3::PA);
    ds.runs[0]
        .conditions
        .insert("supply_pressure_Pa".into(), 2e6);
    ds.runs[0].conditions.insert("tank_pressure_Pa".into(), 0.0);
    let out = TempDir::new("code");
    write(&ds, out.path().join("x")).unwrap();
    assert_eq!(load(out.path().join("x")).unwrap().0, ds);
    let csv = std::fs::read_to_string(out.path().join("x/runs/PA_1.csv")).unwrap();
    assert_eq!(csv, "u_V,q_m3s,dp_Pa\n-1,0,\n0,1e-6,1000000\n1,2e-6,\n");
    // a 3-way no-load-flow run without its edge is refused by the read-back
    ds.runs[0].edge = None;
    let e = write(&ds, out.path().join("y")).unwrap_err();
    assert!(e.to_string().contains("edge"), "{e}");
    assert!(!out.path().join("y").exists());
}

#[test]
fn strings_survive_the_writer() {
    let nasty = [
        "plain",
        "",
        "with \"quotes\" and \\backslashes\\",
        "ends with a quote\"",
        "ends with three \"\"\"",
        "multi\nline\n",
        "\nleading newline",
        "cr\r\nlf",
        "ctrl \u{1} \u{7f} \u{1f} tab\t",
        "unicode µ ° 😀 \u{feff}",
        "'''single'''",
    ];
    for s in nasty {
        let mut ds = Dataset {
            meta: Meta::new("s"),
            device: Device::new(DeviceKind::ValveDrive),
            runs: vec![Run::new(
                "r",
                TestKind::LiftTrace,
                Table::new()
                    .with("t_s", vec![0.0])
                    .with("u_V", vec![1.0])
                    .with("y_m", vec![0.0]),
            )],
        };
        ds.runs[0]
            .conditions
            .insert("supply_pressure_Pa".into(), 1e7);
        ds.runs[0]
            .conditions
            .insert("spring_preload_N".into(), 210.0);
        ds.meta.title = Some(s.into());
        ds.meta.source = Some(s.into());
        ds.device.notes.insert(s.into(), s.into());
        ds.runs[0]
            .extra
            .insert("comment".into(), toml::Value::String(s.into()));
        ds.meta.extra.insert(
            format!("k{}", s.len()),
            toml::Value::Array(vec![toml::Value::String(s.into())]),
        );
        let text = write::toml_text(&ds);
        let parsed: toml::Table = text
            .parse()
            .unwrap_or_else(|e| panic!("{s:?}: {e}\n{text}"));
        assert_eq!(parsed["title"].as_str(), Some(s), "{text}");
        let out = TempDir::new("str");
        write(&ds, out.path().join("d")).unwrap_or_else(|e| panic!("{s:?}: {e}"));
    }
}

#[test]
fn csv_numbers_are_shortest_round_trip() {
    for (v, s) in [
        (0.0, "0"),
        (-0.0, "-0"),
        (-10.0, "-10"),
        (1e-6, "1e-6"),
        (0.0002129956, "0.0002129956"),
        (2e6, "2000000"),
        (1e16, "1e16"),
        (f64::MAX, "1.7976931348623157e308"),
        (5e-324, "5e-324"),
        (0.1 + 0.2, "0.30000000000000004"),
    ] {
        assert_eq!(write::csv_number(v), s);
        assert_eq!(s.parse::<f64>().unwrap().to_bits(), v.to_bits());
    }
}

// ---- errors ----

#[test]
fn error_not_a_number_names_file_row_column() {
    let mut csv = String::from("i_A,q_lpm\n");
    for i in 0..15 {
        csv.push_str(&format!("{i},1\n"));
    }
    csv.push_str("0.5,abc\n"); // line 17
    let d = one_run(&csv);
    let e = err_of(&d);
    assert!(matches!(&e, DataError::NotANumber { row: 17, column, .. } if column == "q_lpm"));
    assert_eq!(e.row(), Some(17));
    assert_eq!(
        msg(&d),
        "D/runs/a.csv: row 17, column q_lpm: \"abc\" is not a number"
    );
}

#[test]
fn error_non_finite_values() {
    for bad in ["inf", "-inf", "NaN", "nan", "infinity", "1e999"] {
        let d = one_run(&format!("i_A,q_m3s\n0.1,1\n0.2,{bad}\n"));
        assert_eq!(
            msg(&d),
            format!("D/runs/a.csv: row 3, column q_m3s: \"{bad}\" is not finite")
        );
    }
    let d = one_run("i_A,q_m3s,p_psi\n0.1,1,1e300\n0.1,1,1e308\n");
    assert_eq!(
        msg(&d),
        "D/runs/a.csv: row 3, column p_psi: \"1e308\" overflows when converted to p_Pa"
    );
    assert!(matches!(
        err_of(&d),
        DataError::ConversionOverflow { row: 3, .. }
    ));
}

#[test]
fn error_unknown_format() {
    let d = with_toml(
        &format!(
            "{}{RUN_A}",
            HEAD_4WAY.replace("ehva-dataset/1", "ehva-dataset/2")
        ),
        &[],
    );
    assert_eq!(
        msg(&d),
        "D/dataset.toml: unknown format \"ehva-dataset/2\" (this reader knows \"ehva-dataset/1\")"
    );
    let d = with_toml("format = 1\n", &[]);
    assert!(matches!(err_of(&d), DataError::UnknownFormat { .. }));
    let d = with_toml("name = \"x\"\n", &[]);
    assert_eq!(
        msg(&d),
        "D/dataset.toml: top level: missing required key `format`"
    );
}

#[test]
fn error_missing_csv() {
    let d = with_toml(&format!("{HEAD_4WAY}{RUN_A}"), &[]);
    let e = err_of(&d);
    assert!(matches!(e, DataError::MissingRunFile { .. }));
    assert_eq!(
        msg(&d),
        "D/runs/a.csv: missing: the CSV of run 'a' (declared in D/dataset.toml)"
    );
}

#[test]
fn error_missing_required_columns() {
    let d = one_run("i_A,q_lpmx\n");
    assert!(msg(&d).starts_with(
        "D/runs/a.csv: column q_lpmx: unknown unit suffix \"lpmx\" (known: s, A, V, m3s, Pa, m, N,"
    ));
    let d = one_run("i_A,dp_Pa\n1,2\n");
    assert_eq!(
        msg(&d),
        "D/runs/a.csv: run 'a' (no_load_flow) needs a column q_m3s (found: i_A, dp_Pa)"
    );
    let d = one_run("sample,q_m3s\n1,2\n");
    assert!(msg(&d).contains("needs a column i_A or u_V"));
    // the input of pressure_flow is a condition, not a column
    let toml =
        format!("{HEAD_4WAY}[[run]]\nid = \"pf\"\ntest = \"pressure_flow\"\ninput_mA = 25\n");
    let d = with_toml(&toml, &[("runs/pf.csv", "dp_bar,q_lpm\n10,1\n")]);
    let (ds, rep) = load(d.path()).unwrap();
    assert_eq!(ds.runs[0].fixed_input(), Some((InputKind::Current, 0.025)));
    assert_eq!(ds.runs[0].table.get("dp_Pa").unwrap(), &[1e6]);
    assert_eq!(rep.runs[0].conversions.len(), 3);
    let toml = format!("{HEAD_4WAY}[[run]]\nid = \"pf\"\ntest = \"pressure_flow\"\n");
    let d = with_toml(&toml, &[("runs/pf.csv", "dp_bar,q_lpm\n10,1\n")]);
    assert_eq!(
        msg(&d),
        "D/dataset.toml: run 'pf' (pressure_flow) needs the condition input_A or input_V (the fixed input)"
    );
    let toml = format!(
        "{HEAD_4WAY}[[run]]\nid = \"a\"\ntest = \"no_load_flow\"\nsupply_pressure_Pa = 1\n"
    );
    let d = with_toml(&toml, &[("runs/a.csv", "i_A,q_m3s\n1,2\n")]);
    assert!(msg(&d).ends_with("needs the condition tank_pressure_Pa"));
}

#[test]
fn error_t_s_not_increasing() {
    let toml = r#"format = "ehva-dataset/1"
name = "t"
[device]
kind = "valve_drive"
[[run]]
id = "l"
test = "lift_trace"
supply_pressure_Pa = 1e7
spring_preload_N = 210
"#;
    let d = with_toml(
        toml,
        &[("runs/l.csv", "t_ms,u_V,y_m\n0,0,0\n1,0,0\n1,0,0\n")],
    );
    assert_eq!(
        msg(&d),
        "D/runs/l.csv: row 4, column t_ms: 0.001 does not increase on 0.001 (row 3)"
    );
    // an empty t_s row is skipped (t_s is required here), the check runs over kept rows
    let d = with_toml(toml, &[("runs/l.csv", "t_s,u_V,y_m\n0,0,0\n,0,0\n1,0,0\n")]);
    let (ds, rep) = load(d.path()).unwrap();
    assert_eq!(ds.runs[0].t_s().unwrap(), &[0.0, 1.0]);
    assert_eq!(rep.runs[0].skipped[0].first_rows, vec![3]);
    // all rows skipped
    let d = with_toml(toml, &[("runs/l.csv", "t_s,u_V,y_m\n0,,0\n")]);
    assert_eq!(
        msg(&d),
        "D/runs/l.csv: no usable data rows (1 read, all skipped or none)"
    );
    // optional t_s in a static test is checked too
    let d = one_run("t_s,i_A,q_m3s\n0,0,0\n,0,0\n-1,0,0\n");
    assert!(matches!(
        err_of(&d),
        DataError::NotIncreasing {
            row: 4,
            previous_row: 2,
            ..
        }
    ));
}

#[test]
fn error_duplicate_run_ids_and_files() {
    let d = with_toml(
        &format!("{HEAD_4WAY}{RUN_A}{RUN_A}"),
        &[("runs/a.csv", "i_A,q_m3s\n1,2\n")],
    );
    assert_eq!(msg(&d), "D/dataset.toml: duplicate run id 'a'");
    let b = RUN_A.replace("id = \"a\"", "id = \"b\"\nfile = \"./runs/a.csv\"");
    let d = with_toml(
        &format!("{HEAD_4WAY}{RUN_A}{b}"),
        &[("runs/a.csv", "i_A,q_m3s\n1,2\n")],
    );
    assert_eq!(
        msg(&d),
        "D/dataset.toml: runs 'a' and 'b' both use the file runs/a.csv"
    );
}

#[test]
fn error_test_the_device_cannot_perform() {
    let cases = [
        ("servovalve_3way", "blocked_load_pressure"),
        ("servovalve_3way", "lift_trace"),
        ("servovalve_4way", "lift_trace"),
        ("valve_drive", "no_load_flow"),
        ("valve_drive", "internal_leakage"),
    ];
    for (kind, test) in cases {
        let toml = format!(
            "format = \"ehva-dataset/1\"\nname = \"t\"\n[device]\nkind = \"{kind}\"\n[[run]]\nid = \"a\"\ntest = \"{test}\"\n"
        );
        let d = with_toml(&toml, &[]);
        let m = msg(&d);
        assert!(
            m.starts_with(&format!(
                "D/dataset.toml: run 'a': a {kind} cannot perform test {test} (it can: "
            )),
            "{m}"
        );
    }
    let toml = format!("{HEAD_4WAY}[[run]]\nid = \"a\"\ntest = \"lift\"\n");
    assert!(msg(&with_toml(&toml, &[]))
        .contains("key `test`: unknown test \"lift\" (known: no_load_flow,"));
    let toml = HEAD_4WAY.replace("servovalve_4way", "servovalve_5way");
    assert!(msg(&with_toml(&toml, &[]))
        .contains("[device]: key `kind`: unknown device kind \"servovalve_5way\""));
}

#[test]
fn error_edges_of_3way_runs() {
    let head = "format = \"ehva-dataset/1\"\nname = \"t\"\n[device]\nkind = \"servovalve_3way\"\n";
    let d = with_toml(
        &format!("{head}{RUN_A}"),
        &[("runs/a.csv", "u_V,q_m3s\n1,2\n")],
    );
    assert_eq!(
        msg(&d),
        "D/dataset.toml: run 'a' (no_load_flow on a servovalve_3way: \"PA\" or \"AT\"): missing required key `edge`"
    );
    let run = RUN_A.replace("test =", "edge = \"PB\"\ntest =");
    let d = with_toml(
        &format!("{head}{run}"),
        &[("runs/a.csv", "u_V,q_m3s\n1,2\n")],
    );
    assert!(msg(&d).contains("key `edge`: unknown edge \"PB\" (known: PA, AT)"));
    let run = RUN_A.replace("test =", "edge = \"PA\"\ntest =");
    let d = with_toml(
        &format!("{HEAD_4WAY}{run}"),
        &[("runs/a.csv", "u_V,q_m3s\n1,2\n")],
    );
    assert!(msg(&d).contains("only a servovalve_3way has a tested edge"));
    let d = with_toml(
        &format!("{head}{run}"),
        &[("runs/a.csv", "u_V,q_m3s\n1,2\n")],
    );
    assert_eq!(load(d.path()).unwrap().0.runs[0].edge, Some(Edge3::PA));
}

#[test]
fn error_malformed_toml_has_line_and_column() {
    let d = with_toml(
        "format = \"ehva-dataset/1\"\nname = \"t\"\n[device\nkind = 1\n",
        &[],
    );
    let e = err_of(&d);
    assert!(matches!(e, DataError::Toml { line: 3, .. }), "{e:?}");
    assert!(
        msg(&d).starts_with("D/dataset.toml: line 3, column 8: malformed TOML: "),
        "{}",
        msg(&d)
    );
    let d = with_toml("format = \"ehva-dataset/1\"\nformat = \"x\"\n", &[]);
    assert!(
        msg(&d).starts_with("D/dataset.toml: line 2, column 1: malformed TOML"),
        "{}",
        msg(&d)
    );
    let d = TempDir::new("utf8");
    std::fs::write(d.path().join("dataset.toml"), b"format = \"ehva\xff\"\n").unwrap();
    assert_eq!(
        msg(&d),
        "D/dataset.toml: line 1, column 15: malformed TOML: not valid UTF-8"
    );
    let d = TempDir::new("none");
    assert!(msg(&d).starts_with("D/dataset.toml: cannot read the dataset description: "));
}

#[test]
fn error_missing_keys_and_wrong_types() {
    let base = format!("{HEAD_4WAY}{RUN_A}");
    let csv = [("runs/a.csv", "i_A,q_m3s\n1,2\n")];
    let cases = [
        (
            base.replace("name = \"t\"\n", ""),
            "top level: missing required key `name`",
        ),
        (
            base.replace("kind = \"servovalve_4way\"\n", ""),
            "[device]: missing required key `kind`",
        ),
        (
            base.replace("id = \"a\"\n", ""),
            "run #1: missing required key `id`",
        ),
        (
            base.replace("test = \"no_load_flow\"\n", ""),
            "run 'a': missing required key `test`",
        ),
        (
            base.replace("[device]\nkind = \"servovalve_4way\"\n", ""),
            "top level: missing required key `device`",
        ),
        (HEAD_4WAY.to_string(), "the dataset has no [[run]]"),
        (
            base.replace("name = \"t\"", "name = 5"),
            "top level: key `name` must be a string, found an integer 5",
        ),
        (
            base.replace("name = \"t\"", "name = \"a/b\""),
            "key `name`: \"a/b\" is not a folder-safe identifier",
        ),
        (
            base.replace("id = \"a\"", "id = \"../a\""),
            "run #1: key `id`: \"../a\" is not a folder-safe",
        ),
        (
            base.replace("id = \"a\"", "id = \"a\"\nfile = \"/etc/passwd\""),
            "key `file`: must be a relative path",
        ),
        (
            base.replace("id = \"a\"", "id = \"a\"\nfile = \"../x.csv\""),
            "key `file`: must be a relative path",
        ),
        (
            format!("{base}synthetic = \"yes\"\n"),
            "run 'a': key `synthetic`",
        ), // a run key, kept as extra -> no error
        (
            base.replace("name = \"t\"", "name = \"t\"\nsynthetic = \"yes\""),
            "key `synthetic` must be a boolean",
        ),
        (
            base.replace(
                "kind = \"servovalve_4way\"",
                "kind = \"servovalve_4way\"\nR = \"100\"",
            ),
            "[device]: key `R` must be a number (a parameter in SI units), found a string \"100\"",
        ),
        (
            base.replace(
                "kind = \"servovalve_4way\"",
                "kind = \"servovalve_4way\"\nR = nan",
            ),
            "[device]: key `R`: NaN is not finite",
        ),
        (
            base.replace(
                "kind = \"servovalve_4way\"",
                "kind = \"servovalve_4way\"\nnotes = 1",
            ),
            "key `notes` must be a table",
        ),
        (
            base.replace(
                "kind = \"servovalve_4way\"",
                "kind = \"servovalve_4way\"\n[device.notes]\nR = 1",
            ),
            "[device.notes]: key `R` must be a string",
        ),
        (
            base.replace("tank_pressure_Pa = 0.0", "tank_pressure_Pa = inf"),
            "run 'a': key `tank_pressure_Pa`: inf is not finite",
        ),
        (
            base.replace("tank_pressure_Pa = 0.0", "tank_pressure_C = 0.0"),
            "run 'a', key tank_pressure_C: unknown unit suffix \"C\"",
        ),
        (
            base.replace(
                "tank_pressure_Pa = 0.0",
                "tank_pressure_Pa = 0.0\ntank_pressure_bar = 0.0",
            ),
            "run 'a': tank_pressure_Pa and tank_pressure_bar both give tank_pressure_Pa",
        ),
        (
            base.replace("tank_pressure_Pa = 0.0", "tank_pressure_Pa = 0.0\n_Pa = 1"),
            "bad name \"_Pa\": no quantity before the unit",
        ),
        (
            base.replace("supply_pressure_Pa = 1e6", "supply_pressure_psi = 1e305"),
            "overflows when converted to supply_pressure_Pa",
        ),
        (
            HEAD_4WAY.replace("[device]", "run = 3\n[device]"),
            "key `run` must be an array of tables",
        ),
        (
            HEAD_4WAY.replace("[device]", "run = [3]\n[device]"),
            "run #1: key `run` must be a table",
        ),
        (
            HEAD_4WAY.replace("[device]", "run = []\n[device]"),
            "the dataset has no [[run]]",
        ),
        (
            format!("{base}command = 3\n"),
            "key `command` must be a table",
        ),
    ];
    for (toml, want) in cases {
        let d = with_toml(&toml, &csv);
        if want.ends_with("key `synthetic`") {
            assert!(load(d.path()).is_ok());
            continue;
        }
        let m = msg(&d);
        assert!(m.starts_with("D/dataset.toml: "), "{m}");
        assert!(m.contains(want), "{m}\n  lacks {want}");
    }
}

#[test]
fn error_bad_commands() {
    let toml = |cmd: &str| {
        format!(
            "format = \"ehva-dataset/1\"\nname = \"t\"\n[device]\nkind = \"valve_drive\"\n[[run]]\nid = \"l\"\ntest = \"lift_trace\"\nsupply_pressure_Pa = 1e7\nspring_preload_N = 210\n[run.command]\n{cmd}\n"
        )
    };
    let csv = [("runs/l.csv", "t_s,u_V,y_m\n0,0,0\n")];
    let cases = [
        ("u_V = [1.0]", "missing required key `t_s`"),
        ("t_s = [0.0]", "missing required key `u_V or i_A`"),
        (
            "t_s = [0.0, 1.0]\nu_V = [1.0]",
            "t_s has 2 values, u_V has 1",
        ),
        (
            "t_s = [0.0, 0.0]\nu_V = [1.0, 2.0]",
            "t_s is not strictly increasing: t_s[1] = 0 after 0",
        ),
        (
            "t_s = [0.0]\nu_V = [1.0]\ni_A = [1.0]",
            "more than one input vector",
        ),
        ("t_s = [0.0]\nt_ms = [0.0]\nu_V = [1.0]", "t_s given twice"),
        (
            "t_s = [0.0]\nu_V = [\"a\"]",
            "u_V[0] is a string \"a\", not a number",
        ),
        (
            "t_s = [0.0]\nu_V = [nan]",
            "u_V[0] = NaN is not finite in u_V",
        ),
        ("t_s = []\nu_V = []", "t_s is empty"),
        (
            "t_s = 0.0\nu_V = [1.0]",
            "key `t_s` must be an array of numbers",
        ),
        ("t_s = [0.0]\ny_m = [1.0]", "unexpected key y_m"),
        (
            "t_s = [0.0]\nu_X = [1.0]",
            "key u_X: unknown unit suffix \"X\"",
        ),
    ];
    for (cmd, want) in cases {
        let d = with_toml(&toml(cmd), &csv);
        let m = msg(&d);
        assert!(m.starts_with("D/dataset.toml: "), "{m}");
        assert!(m.contains(want), "{m}\n  lacks {want}");
    }
}

#[test]
fn error_csv_shapes() {
    let d = one_run("i_A,q_m3s\n1,2\n3\n");
    assert_eq!(msg(&d), "D/runs/a.csv: row 3: 1 fields, the header has 2");
    let d = one_run("i_A,q_m3s\n1,2\n3,4,5\n");
    assert!(matches!(
        err_of(&d),
        DataError::RaggedRow {
            row: 3,
            found: 3,
            ..
        }
    ));
    let d = one_run("");
    assert_eq!(msg(&d), "D/runs/a.csv: empty file: no header");
    let d = one_run("i_A,q_m3s\n");
    assert_eq!(
        msg(&d),
        "D/runs/a.csv: no usable data rows (0 read, all skipped or none)"
    );
    let d = one_run("i_A,q_m3s,\n1,2,3\n");
    assert_eq!(
        msg(&d),
        "D/runs/a.csv: header, column 3: bad name \"\": empty column name"
    );
    let d = one_run("i_A,q_m3s,q_lpm\n1,2,3\n");
    assert_eq!(
        msg(&d),
        "D/runs/a.csv: header: q_m3s and q_lpm both give q_m3s"
    );
    let long = "x".repeat(1000);
    let d = one_run(&format!("i_A,q_m3s\n1,{long}\n"));
    assert_eq!(
        msg(&d),
        format!(
            "D/runs/a.csv: row 2, column q_m3s: \"{}...\" is not a number",
            &long[..40]
        )
    );
    let d = one_run("i_A,q_m3s,comment\n1,2,hello\n");
    assert_eq!(
        msg(&d),
        "D/runs/a.csv: row 2, column comment: \"hello\" is not a number"
    );
    let d = one_run("");
    std::fs::write(d.path().join("runs/a.csv"), b"i_A,q_m3s\n1,\xff\n").unwrap();
    assert_eq!(
        msg(&d),
        "D/runs/a.csv: row 2, column q_m3s: \"\u{fffd}\" is not a number"
    );
}

#[test]
fn csv_tolerances() {
    // blank lines, CRLF, quotes, spaces and a BOM are fine; line numbers stay file lines
    let d = one_run("\u{feff}\"i_A\" , q_m3s\r\n\r\n 1 , 2 \r\n\"3\",\r\n5,6\r\n");
    let (ds, rep) = load(d.path()).unwrap();
    assert_eq!(ds.runs[0].table.get("i_A").unwrap(), &[1.0, 5.0]);
    assert_eq!(rep.runs[0].skipped[0].first_rows, vec![4]);
    assert_eq!(rep.runs[0].rows_read, 3);
}

#[test]
fn known_param_hook_rejects_unknown_symbols() {
    let toml = format!("{}R = 100\nbogus = 1\n{RUN_A}", HEAD_4WAY);
    let d = with_toml(&toml, &[("runs/a.csv", "i_A,q_m3s\n1,2\n")]);
    let known = |s: &str| matches!(s, "R" | "k_x");
    let opts = LoadOptions {
        known_param: Some(&known),
    };
    let e = load_with(d.path(), &opts).unwrap_err();
    assert!(matches!(&e, DataError::UnknownParam { key, .. } if key == "bogus"));
    assert!(e.to_string().ends_with(
        "dataset.toml: [device]: unknown parameter symbol `bogus` (see MODEL.md section 5)"
    ));
    let all = |_: &str| true;
    assert!(load_with(
        d.path(),
        &LoadOptions {
            known_param: Some(&all)
        }
    )
    .is_ok());
    assert!(load(d.path()).is_ok());
}

#[test]
fn inputs_only_datasets_may_omit_measured_columns() {
    let toml = |flag: &str| {
        format!(
            "format = \"ehva-dataset/1\"\nname = \"inputs\"\n{flag}\n[device]\nkind = \"valve_drive\"\n\n\
             [[run]]\nid = \"a\"\ntest = \"lift_trace\"\nsupply_pressure_Pa = 1e7\nspring_preload_N = 210.0\n"
        )
    };
    let csv = "t_s,u_V\n0,0\n0.001,10\n";
    // Without the declaration a lift trace needs y_m (DATA.md table).
    let strict = with_toml(&toml(""), &[("runs/a.csv", csv)]);
    assert!(
        matches!(err_of(&strict), DataError::MissingColumn { .. }),
        "{}",
        msg(&strict)
    );
    let d = with_toml(&toml("inputs_only = true"), &[("runs/a.csv", csv)]);
    let (ds, _) = load(d.path()).unwrap();
    assert!(ds.meta.inputs_only());
    assert!(ds.runs[0].table.get("y_m").is_none());
    // The input stays required.
    let no_input = with_toml(
        &toml("inputs_only = true"),
        &[("runs/a.csv", "t_s\n0\n0.001\n")],
    );
    assert!(matches!(err_of(&no_input), DataError::MissingColumn { .. }));
    // And it round-trips.
    let out = d.path().join("copy");
    write(&ds, &out).unwrap();
    assert_eq!(load(&out).unwrap().0, ds);
}

const FREQ_RUN: &str = r#"format = "ehva-dataset/1"
name = "fr"
[device]
kind = "servovalve_4way"
pilot_model = "flapper_nozzle_seed003"
[[run]]
id = "sweep"
test = "frequency_response"
supply_pressure_Pa = 2.1e7
tank_pressure_Pa = 1e5
output = "q"
input_A = 0.002
bias_A = 0.0
reference_frequency_Hz = 5.0
"#;

#[test]
fn frequency_responses_are_ordered_by_f_hz_and_round_trip_with_the_pilot_model() {
    let csv = "f_Hz,amplitude_dB,phase_deg\n5,0,-2\n50,-0.4,-20\n500,-9,-200\n";
    let d = with_toml(FREQ_RUN, &[("runs/sweep.csv", csv)]);
    let (ds, _) = load(d.path()).unwrap();
    assert_eq!(
        ds.device.pilot_model.as_deref(),
        Some("flapper_nozzle_seed003")
    );
    assert_eq!(ds.runs[0].test, TestKind::FrequencyResponse);
    assert_eq!(ds.runs[0].table.get("phase_deg").unwrap()[2], -200.0);
    let out = TempDir::new("fr-out");
    let target = out.path().join("copy");
    write(&ds, &target).unwrap();
    let (back, _) = load(&target).unwrap();
    assert_eq!(back, ds);
    // f_Hz must increase strictly and be positive; the row is named
    let d = with_toml(
        FREQ_RUN,
        &[(
            "runs/sweep.csv",
            "f_Hz,amplitude_dB,phase_deg\n5,0,0\n5,0,0\n",
        )],
    );
    assert!(
        matches!(err_of(&d), DataError::NotIncreasing { row: 3, .. }),
        "{}",
        msg(&d)
    );
    let d = with_toml(
        FREQ_RUN,
        &[(
            "runs/sweep.csv",
            "f_Hz,amplitude_dB,phase_deg\n0,0,0\n5,0,0\n",
        )],
    );
    let m = msg(&d);
    assert!(
        m.contains("row 2") && m.contains("f_Hz") && m.contains("not positive"),
        "{m}"
    );
    // the measured columns are required unless the dataset is inputs-only
    let d = with_toml(FREQ_RUN, &[("runs/sweep.csv", "f_Hz,amplitude_dB\n5,0\n")]);
    assert!(
        matches!(err_of(&d), DataError::MissingColumn { .. }),
        "{}",
        msg(&d)
    );
    // a frequency response is a servovalve test: a valve drive cannot perform it
    let toml = FREQ_RUN.replace("servovalve_4way", "valve_drive");
    let d = with_toml(&toml, &[("runs/sweep.csv", csv)]);
    assert!(
        matches!(err_of(&d), DataError::TestNotSupported { .. }),
        "{}",
        msg(&d)
    );
}
