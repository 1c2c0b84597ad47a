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
        assert!(stdout(&o).contains("runs"), "{}", stdout(&o));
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
