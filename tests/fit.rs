//! `ehva fit`: outputs, the --fix chain from a flow fit to a lift fit, held-out runs, exit codes,
//! and that a failed or refused fit writes nothing.

use std::path::Path;

use crate::common::*;

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn flow_fit_writes_report_parameters_and_json() {
    let d = tmp("fit-flow");
    let (p, j) = (d.join("valve.toml"), d.join("fit.json"));
    let o = ehva([
        "fit",
        "datasets/bench-flow-3way",
        "--out",
        &s(&p),
        "--json",
        &s(&j),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    for w in [
        "x0S",
        "x0T",
        "K_QS",
        "K_QT",
        "95 % interval",
        "correlations |r| > 0.5",
        "cost",
        "PA_2MPa",
        "q_m3s",
        "multi-start",
    ] {
        assert!(out.contains(w), "`{w}` missing in\n{out}");
    }
    // progress on stderr, not in the report
    assert!(stderr(&o).contains("fit: multi-start"), "{}", stderr(&o));
    assert!(!out.contains("fit: multi-start"));

    // P.toml: flat fitted values readable as a parameter file, [stderr] and [ci95] tables
    let text = std::fs::read_to_string(&p).unwrap();
    let t: toml::Table = text.parse().unwrap();
    for k in ["x0S", "x0T", "K_QS", "K_QT"] {
        let v = t[k].as_float().unwrap();
        assert!(v.is_finite(), "{k}");
        assert!(t["stderr"][k].as_float().unwrap() > 0.0, "{k}");
        let ci = t["ci95"][k].as_array().unwrap();
        let (lo, hi) = (ci[0].as_float().unwrap(), ci[1].as_float().unwrap());
        assert!(lo < v && v < hi, "{k}: {lo} {v} {hi}");
    }
    // laps in micrometres, coefficients near the ported-circumference estimate
    assert!((0.0..5e-5).contains(&t["x0S"].as_float().unwrap()));
    assert!((1e-4..3e-3).contains(&t["K_QS"].as_float().unwrap()));

    let v = json(&j);
    for k in [
        "parameters",
        "stderr",
        "ci95",
        "correlation",
        "runs",
        "converged",
        "cost",
        "n_data",
    ] {
        assert!(v.get(k).is_some(), "{k} missing");
    }
    assert_eq!(v["converged"], true);
    assert_eq!(v["n_data"], 8010);
    assert_eq!(
        v["parameters"]["x0S"].as_f64().unwrap(),
        t["x0S"].as_float().unwrap()
    );
    for run in ["PA_2MPa", "AT_6MPa"] {
        let rms = v["runs"][run]["rms"]["q_m3s"].as_f64().unwrap();
        // the bench's flow-meter noise is ~2e-7 m^3/s; the RMS is at least that
        assert!((1e-7..1e-5).contains(&rms), "{run}: {rms}");
    }
    assert_eq!(v["correlation"]["symbols"].as_array().unwrap().len(), 4);
}

/// A lift dataset with only the runs `keep` of bench-lift (fast in debug builds).
fn lift_subset(dst: &Path, keep: &[&str]) {
    let (mut ds, _) = ehva_data::load(root().join("datasets/bench-lift")).unwrap();
    ds.runs.retain(|r| keep.contains(&r.id.as_str()));
    ds.meta.name = "bench-lift-subset".into();
    ehva_data::write(&ds, dst).unwrap();
}

#[test]
fn fixed_valve_from_a_flow_fit_carries_into_a_lift_fit_and_its_output() {
    let d = tmp("fit-chain");
    let valve = d.join("valve.toml");
    let o = ehva([
        "fit",
        "datasets/bench-flow-3way",
        "--quiet",
        "--out",
        &s(&valve),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let lift = d.join("lift");
    lift_subset(&lift, &["p10_F210_modeB"]);
    let (p, j) = (d.join("drive.toml"), d.join("drive.json"));
    let o = ehva([
        "fit",
        &s(&lift),
        "--fix",
        &s(&valve),
        "--free",
        "C,V0",
        "--starts",
        "0",
        "--quiet",
        "--out",
        &s(&p),
        "--json",
        &s(&j),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    assert!(
        stdout(&o).contains("fixed from file: K_QS, K_QT, x0S, x0T"),
        "{}",
        stdout(&o)
    );
    let t: toml::Table = std::fs::read_to_string(&p).unwrap().parse().unwrap();
    let valve_t: toml::Table = std::fs::read_to_string(&valve).unwrap().parse().unwrap();
    // the fitted drive values and the fixed valve, so the file can be passed on as --fix
    for k in ["C", "V0"] {
        assert!(t[k].as_float().is_some(), "{k}");
        assert!(t["stderr"].get(k).is_some(), "{k}");
    }
    for k in ["x0S", "x0T", "K_QS", "K_QT"] {
        assert_eq!(t[k].as_float(), valve_t[k].as_float(), "{k}");
        assert!(t["stderr"].get(k).is_none(), "fixed {k} has no error");
    }
    let v = json(&j);
    for ch in ["y_m", "pA_Pa"] {
        assert!(
            v["runs"]["p10_F210_modeB"]["rms"][ch].as_f64().unwrap() > 0.0,
            "{ch}"
        );
    }
    assert_eq!(v["fixed"]["x0S"].as_f64(), valve_t["x0S"].as_float());
    // passing the output on as --fix fixes everything it holds: C is then refused as free
    let o = ehva(["fit", &s(&lift), "--fix", &s(&p), "--free", "C", "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`C`"), "{}", stderr(&o));
}

#[test]
fn held_out_runs_are_reported_but_not_fitted() {
    let d = tmp("fit-held");
    let j = d.join("fit.json");
    let o = ehva([
        "fit",
        "datasets/bench-flow-3way",
        "--runs",
        "PA_2MPa,PA_6MPa,AT_2MPa,AT_6MPa",
        "--starts",
        "0",
        "--quiet",
        "--json",
        &s(&j),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stdout(&o).contains("PA_4MPa (held out)"), "{}", stdout(&o));
    let v = json(&j);
    assert_eq!(v["n_data"], 4 * 801);
    assert_eq!(v["runs"]["PA_4MPa"]["training"], false);
    assert_eq!(v["runs"]["PA_2MPa"]["training"], true);
    assert!(v["runs"]["PA_4MPa"]["rms"]["q_m3s"].as_f64().unwrap() > 0.0);
}

#[test]
fn bad_input_exits_2_and_writes_nothing() {
    let d = tmp("fit-bad");
    let p = d.join("p.toml");
    let fix = d.join("fix.toml");
    std::fs::write(&fix, "x0S = 2e-5\n").unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--free".into(), "x0S,nope".into()], "nope"),
        (
            vec!["--free".into(), "x0S".into(), "--fix".into(), s(&fix)],
            "x0S",
        ),
        (
            vec!["--effects".into(), "seat_compliance".into()],
            "seat_compliance",
        ),
        (vec!["--runs".into(), "PA_9MPa".into()], "PA_9MPa"),
        (vec!["--bounds".into(), "x0S=1e-5:-1e-5".into()], "x0S"),
        (vec!["--sigma".into(), "q_m3s=-1".into()], "q_m3s"),
        (vec!["--threads".into(), "0".into()], "threads"),
    ];
    for (extra, needle) in cases {
        let mut args = vec![
            "fit".to_string(),
            "datasets/bench-flow-3way".into(),
            "--quiet".into(),
            "--out".into(),
            s(&p),
        ];
        args.extend(extra.clone());
        let o = ehva(&args);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{extra:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
        assert!(!p.exists(), "{extra:?} wrote {}", p.display());
    }
    // an input set has nothing to fit
    let o = ehva(["fit", "datasets/seed000-fig7", "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("inputs-only"), "{}", stderr(&o));
    // a dataset kind's default set fully fixed
    let all = d.join("all.toml");
    std::fs::write(&all, "x0S = 2e-5\nx0T = 1e-5\nK_QS = 6e-4\nK_QT = 6e-4\n").unwrap();
    let o = ehva([
        "fit",
        "datasets/bench-flow-3way",
        "--quiet",
        "--fix",
        &s(&all),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("nothing to fit"), "{}", stderr(&o));
}

#[test]
fn a_fit_that_does_not_converge_exits_1_and_leaves_earlier_output_alone() {
    let d = tmp("fit-fail");
    let (p, j) = (d.join("p.toml"), d.join("fit.json"));
    std::fs::write(&p, "# earlier\nx0S = 1e-5\n").unwrap();
    let o = ehva([
        "fit",
        "datasets/bench-flow-3way",
        "--starts",
        "0",
        "--max-iterations",
        "1",
        "--quiet",
        "--out",
        &s(&p),
        "--json",
        &s(&j),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}{}", stdout(&o), stderr(&o));
    assert!(
        stderr(&o).contains("did not converge") && stderr(&o).contains("nothing written"),
        "{}",
        stderr(&o)
    );
    assert_eq!(
        std::fs::read_to_string(&p).unwrap(),
        "# earlier\nx0S = 1e-5\n"
    );
    assert!(!j.exists());
}

#[test]
fn same_result_with_any_thread_count() {
    let d = tmp("fit-threads");
    let mut docs = Vec::new();
    for t in ["1", "2"] {
        let j = d.join(format!("t{t}.json"));
        let o = ehva([
            "fit",
            "datasets/bench-flow-3way",
            "--starts",
            "4",
            "--quiet",
            "--threads",
            t,
            "--json",
            &s(&j),
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        // no timings in the document: the whole documents must agree
        docs.push(json(&j));
    }
    assert_eq!(docs[0], docs[1]);
}

/// The forward-sensitivity Jacobian (the default for static stands and the single drive)
/// and the finite-difference one it falls back to give the same fit: within 0.1 standard
/// errors (issue 13), with standard errors within 1 %.
#[test]
fn sensitivity_and_finite_difference_jacobians_give_the_same_fit() {
    let d = tmp("fit-jacobians");
    let mut fits = Vec::new();
    for extra in [None, Some("--finite-differences")] {
        let p = d.join(format!("{}.toml", fits.len()));
        let mut args = vec![
            "fit",
            "datasets/bench-flow-3way",
            "--starts",
            "2",
            "--no-profile",
            "--quiet",
        ];
        args.extend(extra);
        let (ps, js) = (s(&p), s(&p.with_extension("json")));
        args.extend(["--out", ps.as_str(), "--json", js.as_str()]);
        let o = ehva(&args);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let t: toml::Table = std::fs::read_to_string(&p).unwrap().parse().unwrap();
        fits.push((t, json(&p.with_extension("json"))["evaluations"].clone()));
    }
    // the switch takes the other path: finite differences cost more residual evaluations
    let evals = |k: usize| fits[k].1.as_u64().unwrap();
    assert!(evals(1) > evals(0), "{} vs {}", evals(0), evals(1));
    let (a, b) = (&fits[0].0, &fits[1].0);
    for k in ["x0S", "x0T", "K_QS", "K_QT"] {
        let (va, vb) = (a[k].as_float().unwrap(), b[k].as_float().unwrap());
        let (sa, sb) = (
            a["stderr"][k].as_float().unwrap(),
            b["stderr"][k].as_float().unwrap(),
        );
        assert!((va - vb).abs() < 0.1 * sa, "{k}: {va} vs {vb} (se {sa})");
        assert!((sa / sb - 1.0).abs() < 0.01, "{k}: se {sa} vs {sb}");
    }
}

/// `--polish all` runs every start to convergence unscreened (the old multi-start, to see
/// whether all starts reach one minimum); the default screens and polishes the best one.
#[test]
fn polish_all_runs_every_start_and_the_default_screens() {
    let d = tmp("fit-polish");
    let mut docs = Vec::new();
    for polish in [None, Some("all")] {
        let j = d.join(format!("{}.json", docs.len()));
        let mut args = vec!["fit", "datasets/bench-flow-3way", "--starts", "3"];
        args.extend(["--no-profile", "--quiet"]);
        if let Some(p) = polish {
            args.extend(["--polish", p]);
        }
        let js = s(&j);
        args.extend(["--json", js.as_str()]);
        let o = ehva(&args);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        docs.push(json(&j)["multistart"].clone());
    }
    assert_eq!(
        docs[0]["screening"]["polished"].as_array().unwrap().len(),
        1
    );
    assert!(docs[1].get("screening").is_none(), "{}", docs[1]);
    assert_eq!(docs[1]["n_converged"], 4, "{}", docs[1]);
    let o = ehva([
        "fit",
        "datasets/bench-flow-3way",
        "--polish",
        "0",
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--polish"), "{}", stderr(&o));
}
