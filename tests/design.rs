//! `ehva design`: the designed commands honour the constraints on the diagnosed bench-lift
//! model, play back through `ehva simulate` as predicted, are the same bytes for the same seed,
//! and bad input exits 2. The budgets are tiny (a few draws, one Nelder-Mead start, one run
//! cut to 30 ms): what is tested is the chain, not the quality of the optimum (the
//! closed-form optimum is tested in ehva-design).

use std::path::{Path, PathBuf};

use crate::common::*;

/// bench-lift with only `runs`, their rows cut at 30 ms (the design extends the grid).
fn some_runs(name: &str, runs: &[&str]) -> PathBuf {
    let d = tmp(name);
    let src = root().join("datasets/bench-lift");
    let text = std::fs::read_to_string(src.join("dataset.toml")).unwrap();
    let mut parts = text.split("\n[[run]]");
    let mut out = parts.next().unwrap().to_string();
    for p in parts.filter(|p| runs.iter().any(|r| p.contains(&format!("id = \"{r}\"")))) {
        out.push_str("\n[[run]]");
        out.push_str(p);
    }
    std::fs::create_dir_all(d.join("runs")).unwrap();
    std::fs::write(d.join("dataset.toml"), out).unwrap();
    for run in runs {
        cut_csv(&src, &d, run);
    }
    d
}

fn cut_csv(src: &Path, d: &Path, run: &str) {
    let csv = std::fs::read_to_string(src.join(format!("runs/{run}.csv"))).unwrap();
    let kept: Vec<&str> = csv
        .lines()
        .enumerate()
        .filter(|(k, l)| *k == 0 || l.split(',').next().unwrap().parse::<f64>().unwrap() <= 0.03)
        .map(|(_, l)| l)
        .collect();
    std::fs::write(d.join(format!("runs/{run}.csv")), kept.join("\n") + "\n").unwrap();
}

const FIX: &str = "experiments/bench-lift/fit-supply_dynamics.toml";

fn design(dir: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args: Vec<String> = [
        "design",
        dir.to_str().unwrap(),
        "--fix",
        FIX,
        "--effects",
        "supply_dynamics",
        "--out",
        out.to_str().unwrap(),
        "--draws",
        "3",
        "--band-draws",
        "4",
        "--screen",
        "12",
        "--starts",
        "1",
        "--iters",
        "25",
        "--polish",
        "3",
        "--tradeoff-s",
        "none",
        "--tolerance",
        "0.01",
        "--tolerance-draws",
        "2",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(extra.iter().map(|s| s.to_string()));
    ehva(args)
}

#[test]
fn design_honours_the_constraints_and_plays_back_through_simulate() {
    // both modes: they share the design, and give the baselines A and B
    let dir = some_runs("design-in", &["p10_F210_modeA", "p10_F210_modeB"]);
    let base = tmp("design-out");
    let out = base.join("out");
    let o = design(&dir, &out, &[]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("design.json")).unwrap()).unwrap();
    let r = &doc["runs"]["p10_F210_modeB"];
    let t_max = 8e-3;
    assert_eq!(r["design_feasible"], true, "{r:#}");
    let ct = r["closing_time_s"].as_f64().unwrap();
    let sv = r["seating_velocity_m_s"].as_f64().unwrap();
    assert!(ct <= t_max, "{ct}");
    for k in ["seating_velocity_m_s", "closing_time_s"] {
        let (lo, hi) = (
            r[format!("{k}_p2_5")].as_f64().unwrap(),
            r[format!("{k}_p97_5")].as_f64().unwrap(),
        );
        assert!(lo <= hi, "{k}: {lo} {hi}");
    }
    assert!(r["design_worst_closing_time_s"].as_f64().unwrap() <= t_max);
    // softer than the full return, faster than the overlap opening
    assert!(sv < r["mode_B"]["seating_velocity_m_s"].as_f64().unwrap());
    // (mode A may not seat at all within the cut trace)
    assert!(r["mode_A"]["closing_time_s"]
        .as_f64()
        .is_none_or(|a| ct < a));
    assert_eq!(r["mode_A"]["level_V"], -1.2);
    // switch times on the 20 us grid; the first levels are the recorded opening
    let ts: Vec<f64> = r["switch_times_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let us: Vec<f64> = r["levels_V"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(&us[..2], &[0.0, 10.0]);
    for t in &ts {
        let k = t / 2e-5;
        assert!((k - k.round()).abs() < 1e-6, "{t} off the grid");
    }
    // the inputs-only dataset validates and simulates to the predicted seating
    let v = ehva(["validate", out.to_str().unwrap()]);
    assert_eq!(v.status.code(), Some(0), "{}{}", stdout(&v), stderr(&v));
    let sim = base.join("sim");
    let s = ehva([
        "simulate",
        out.to_str().unwrap(),
        "--params",
        FIX,
        "--effects",
        "supply_dynamics",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert_eq!(s.status.code(), Some(0), "{}{}", stdout(&s), stderr(&s));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sim.join("metrics.json")).unwrap()).unwrap();
    let sim_sv = m["runs"]["p10_F210_modeB"]["seating_velocity_m_s"]
        .as_f64()
        .unwrap();
    assert!(
        (sim_sv - sv).abs() <= 1e-3 + 0.02 * sv,
        "simulate {sim_sv}, design {sv}"
    );
    let events = m["runs"]["p10_F210_modeB"]["events"].as_array().unwrap();
    let seatings = events.iter().filter(|e| e["kind"] == "Seating").count();
    assert_eq!(seatings, 1, "no second impact: {events:?}");
}

#[test]
fn same_seed_gives_the_same_bytes() {
    let dir = some_runs("design-seed-in", &["p10_F210_modeA"]);
    let base = tmp("design-seed");
    let (a, b) = (base.join("a"), base.join("b"));
    for o in [
        design(&dir, &a, &["--seed", "7"]),
        design(&dir, &b, &["--seed", "7"]),
    ] {
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    }
    for f in ["design.json", "dataset.toml", "runs/p10_F210_modeA.csv"] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between two runs with the same seed");
    }
}

#[test]
fn bad_input_exits_2_with_a_clear_message() {
    let base = tmp("design-bad");
    // no lift runs
    let o = design(
        &root().join("datasets/bench-flow-3way"),
        &base.join("a"),
        &[],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no lift_trace runs"), "{}", stderr(&o));
    // a limit below the fastest closing the model allows
    let dir = some_runs("design-bad-in", &["p10_F210_modeB"]);
    let o = design(&dir, &base.join("b"), &["--max-closing-time-s", "0.003"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("shorter than physically possible"),
        "{}",
        stderr(&o)
    );
    assert!(!base.join("b").exists(), "a failed design wrote output");
}

#[test]
fn design_studies_are_run_by_ehva_run_and_passed_over_by_check() {
    let study = root().join("experiments/soft-seating.toml");
    let o = ehva(["check", study.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("soft-seating: a design study"),
        "{}",
        stdout(&o)
    );
    // `ehva run` hands it to `ehva design`; the file names its folders, so --out is refused
    // before any work
    let o = ehva([
        "run",
        study.to_str().unwrap(),
        "--out",
        tmp("design-run-out").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--out does not apply"),
        "{}",
        stderr(&o)
    );
}
