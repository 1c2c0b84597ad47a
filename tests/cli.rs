//! The CLI: exit codes, messages, validate and simulate on bundled data.

use crate::common::*;

#[test]
fn validate_every_bundled_dataset() {
    for e in std::fs::read_dir(root().join("datasets")).unwrap() {
        let dir = e.unwrap().path();
        if !dir.join("dataset.toml").exists() {
            continue;
        }
        let o = ehva(["validate".as_ref(), dir.as_os_str()]);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{}: {}{}",
            dir.display(),
            stdout(&o),
            stderr(&o)
        );
        // "1 run;" or "N runs;" (seed003-step and seed003-readings have one run each)
        assert!(stdout(&o).contains(" run"), "{}", stdout(&o));
    }
}

#[test]
fn bad_dataset_exits_2_naming_file_row_and_column() {
    let d = tmp("badcsv");
    copy_dataset(&root().join("datasets/bench-flow-3way"), &d);
    let f = d.join("runs/PA_2MPa.csv");
    let mut text = std::fs::read_to_string(&f).unwrap();
    text = text.replacen("\n3,", "\n3,abc", 1);
    std::fs::write(&f, text).unwrap();
    let o = ehva(["validate".as_ref(), d.as_os_str()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("PA_2MPa.csv") && err.contains("row 5"),
        "{err}"
    );
    assert!(
        !err.contains("panicked") && !err.contains("RUST_BACKTRACE"),
        "{err}"
    );
}

#[test]
fn unknown_effect_and_param_file_errors_exit_2() {
    let out = tmp("unk");
    let o = ehva(
        [
            "simulate",
            "datasets/bench-lift",
            "--effects",
            "stiction",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([out.join("o").display().to_string()]),
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("stribeck_friction"), "{}", stderr(&o));
    let p = out.join("p.toml");
    std::fs::write(&p, "f_0 = 200.0\n").unwrap();
    let o = ehva([
        "simulate".to_string(),
        "datasets/bench-lift".into(),
        "--params".into(),
        p.display().to_string(),
        "--out".into(),
        out.join("o").display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("p.toml") && stderr(&o).contains("F_0"),
        "{}",
        stderr(&o)
    );
    assert!(!out.join("o").exists(), "a failed run writes nothing");
}

#[test]
fn static_effect_on_lift_data_is_refused() {
    let out = tmp("static-on-lift");
    let o = ehva([
        "simulate".to_string(),
        "datasets/bench-lift".into(),
        "--effects".into(),
        "pilot_flow".into(),
        "--out".into(),
        out.join("o").display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("pilot_flow"), "{}", stderr(&o));
}

#[test]
fn help_teaches() {
    let o = ehva(["--help"]);
    assert_eq!(o.status.code(), Some(0));
    let h = stdout(&o);
    for w in [
        "validate", "simulate", "effects", "params", "DATA.md", "MODEL.md",
    ] {
        assert!(h.contains(w), "--help lacks {w}: {h}");
    }
    let o = ehva(["effects"]);
    for e in ehva_sim::Effect::ALL {
        assert!(stdout(&o).contains(e.name()));
    }
}

fn files_of(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn simulate_writes_a_valid_synthetic_dataset_deterministically() {
    let d = tmp("sim-det");
    let (a, b) = (d.join("a"), d.join("b"));
    for out in [&a, &b] {
        let o = ehva([
            "simulate".to_string(),
            "datasets/bench-lift".into(),
            "--out".into(),
            out.display().to_string(),
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        assert!(stdout(&o).contains("p10_F210_modeA"), "{}", stdout(&o));
    }
    assert_eq!(
        files_of(&a),
        files_of(&b),
        "the same command gives the same bytes"
    );
    // The output is a dataset in the same layout: it validates and carries the simulated channels.
    let o = ehva(["validate".as_ref(), a.as_os_str()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let (sim, _) = ehva_data::load(&a).unwrap();
    let (orig, _) = ehva_data::load(root().join("datasets/bench-lift")).unwrap();
    assert!(sim.meta.synthetic);
    assert_eq!(sim.runs.len(), orig.runs.len());
    for (s, o) in sim.runs.iter().zip(&orig.runs) {
        assert_eq!(s.id, o.id);
        assert_eq!(s.conditions, o.conditions);
        assert_eq!(s.table.get("t_s"), o.table.get("t_s"));
        assert_eq!(s.table.get("u_V"), o.table.get("u_V"));
        for c in ["y_m", "pA_Pa", "x_m", "i_A"] {
            let v = s
                .table
                .get(c)
                .unwrap_or_else(|| panic!("{} lacks {c}", s.id));
            assert!(v.iter().all(|x| x.is_finite()));
        }
        // A physically sensible trace: opens to about the stroke and closes again.
        let y = s.table.get("y_m").unwrap();
        let max = y.iter().cloned().fold(f64::MIN, f64::max);
        assert!(max > 7.5e-3 && max < 9.5e-3, "{}: max lift {max}", s.id);
        assert!(y.last().unwrap().abs() < 1e-4, "{} has not closed", s.id);
    }
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("metrics.json")).unwrap()).unwrap();
    for r in &orig.runs {
        for k in [
            "opening_delay_s",
            "opening_time_s",
            "closing_time_s",
            "seating_velocity_m_s",
            "max_lift_m",
        ] {
            assert!(
                m["runs"][&r.id][k].as_f64().is_some_and(|v| v > 0.0),
                "{}.{k}: {}",
                r.id,
                m["runs"][&r.id]
            );
        }
        assert!(
            m["runs"][&r.id]["angle_cross_section_deg_mm"].is_null(),
            "no engine speed given"
        );
    }
}

#[test]
fn simulate_every_bundled_dataset() {
    for e in std::fs::read_dir(root().join("datasets")).unwrap() {
        let dir = e.unwrap().path();
        if !dir.join("dataset.toml").exists() {
            continue;
        }
        let name = dir.file_name().unwrap().to_string_lossy().into_owned();
        let out = tmp(&format!("simall-{name}")).join("o");
        let o = ehva([
            "simulate".as_ref(),
            dir.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ]);
        assert_eq!(o.status.code(), Some(0), "{name}: {}", stderr(&o));
        let (sim, _) = ehva_data::load(&out).unwrap();
        for run in &sim.runs {
            // the test's first measured channel (pl_Pa, y_m, q_m3s, amplitude_dB, dp_Pa)
            let ch = run.test.measured_columns()[0];
            let v = run
                .table
                .get(ch)
                .unwrap_or_else(|| panic!("{name}/{}: no {ch}", run.id));
            assert!(v.iter().all(|x| x.is_finite()), "{name}/{}", run.id);
        }
    }
}

#[test]
fn simulate_refuses_to_replace_a_foreign_folder() {
    let d = tmp("foreign-out");
    std::fs::write(d.join("notes.txt"), "mine").unwrap();
    let o = ehva([
        "simulate".as_ref(),
        "datasets/seed000-fig7".as_ref(),
        "--out".as_ref(),
        d.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(d.join("notes.txt")).unwrap(),
        "mine"
    );
}
