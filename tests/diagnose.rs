//! `ehva diagnose` finds what the virtual stand hides, and nothing when nothing is hidden.
//!
//! Every dataset comes from the project's virtual stand (`ehva_diagnosis::stand`): the
//! baseline drawn from realistic ranges, the hidden effect at a magnitude drawn from what a
//! real bench shows, the bench's sensor noise; it is written with `ehva_data::write` to a
//! temporary folder and the `ehva` binary diagnoses the folder. The dataset names nothing of
//! the truth (checked). Experiments: static effects on static stands (3-way flow sets with
//! up-and-down sweeps; timed sweeps at two rates for `sensor_lag`; blocked-port leakage at two
//! pressures for `pilot_flow`; the 4-way set with pressure gain and leakage for
//! `clearance_leakage`), dynamic effects on three short lift traces (mode B at 10 MPa, mode A
//! at 6 and 10 MPa; 40 ms at 20 kHz).

use std::path::Path;

use ehva_data::{Dataset, DeviceKind};
use ehva_diagnosis::stand::*;
use ehva_estimate::rng::Rng;
use ehva_sim::{Effect, EffectSet, Params};
use serde_json::Value;

use crate::common::*;

fn log_uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    rng.range(lo.ln(), hi.ln()).exp()
}

/// Asserts that the dataset folder names nothing of the truth.
fn assert_no_hint(ds: &Dataset, dir: &Path) {
    let text = std::fs::read_to_string(dir.join("dataset.toml")).unwrap();
    for e in Effect::ALL {
        assert!(!text.contains(e.name()), "dataset.toml mentions {e}");
        for p in e.params() {
            assert!(
                !ds.device.params.contains_key(p.symbol),
                "[device] gives the effect parameter {}",
                p.symbol
            );
        }
    }
    for word in ["hidden", "truth", "effect"] {
        assert!(
            !text.to_lowercase().contains(word),
            "dataset.toml says `{word}`"
        );
    }
}

/// Writes `ds`, runs `ehva diagnose` on the folder and returns the JSON document.
fn diagnose(ds: &Dataset, name: &str, extra: &[&str]) -> Value {
    let root = tmp(&format!("diagnose-{name}"));
    let dir = root.join("data");
    ehva_data::write(ds, &dir).unwrap();
    assert_no_hint(ds, &dir);
    let json = root.join("diagnosis.json");
    let mut args = vec![
        "diagnose".to_string(),
        dir.display().to_string(),
        "--json".into(),
        json.display().to_string(),
        "--quiet".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let o = ehva(&args);
    assert_eq!(o.status.code(), Some(0), "{}\n{}", stdout(&o), stderr(&o));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // EHVA_KEEP_DATA=DIR keeps each dataset as DIR/<name> (the speed benchmarks of
    // BENCHMARKS.md diagnose these folders with the release binary)
    if let Some(keep) = std::env::var_os("EHVA_KEEP_DATA") {
        let to = Path::new(&keep).join(name);
        let _ = std::fs::remove_dir_all(&to);
        std::fs::create_dir_all(Path::new(&keep)).unwrap();
        std::fs::rename(&dir, &to).unwrap();
    }
    let _ = std::fs::remove_dir_all(&root);
    v
}

fn names(v: &Value) -> Vec<String> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap().to_string())
        .collect()
}

/// Diagnoses and requires exactly `expected` (in any order) to be selected, nothing ambiguous.
fn expect_selected(ds: &Dataset, name: &str, expected: &[&str]) -> Value {
    let v = diagnose(ds, name, &[]);
    let mut sel = names(&v["selected"]);
    sel.sort();
    let mut exp: Vec<String> = expected.iter().map(|s| s.to_string()).collect();
    exp.sort();
    assert_eq!(
        sel, exp,
        "{name}: selected {sel:?}, expected {exp:?}; verdict: {}",
        v["verdict"]
    );
    assert!(
        v["ambiguous"].as_array().unwrap().is_empty(),
        "{name}: ambiguous {}",
        v["ambiguous"]
    );
    // the extended model fits to about the noise, better than the baseline on unseen runs
    if !expected.is_empty() {
        let g = &v["gain"];
        let tr = g["train_weighted_rms_final"].as_f64().unwrap();
        assert!(tr < 1.15, "{name}: final weighted RMS {tr}");
        let hb = g["heldout_weighted_rms_baseline"].as_f64().unwrap();
        let hf = g["heldout_weighted_rms_final"].as_f64().unwrap();
        assert!(
            hf < hb,
            "{name}: held-out {hf} not below the baseline's {hb}"
        );
    }
    v
}

// --- static stands ------------------------------------------------------------------------

fn flow_set(
    seed: u64,
    effects: &str,
    set: impl Fn(&mut Params, &mut Rng),
    design: &FlowDesign,
) -> Dataset {
    flow_set_with(seed, effects, set, design, &Sensors::default())
}

fn flow_set_with(
    seed: u64,
    effects: &str,
    set: impl Fn(&mut Params, &mut Rng),
    design: &FlowDesign,
    sensors: &Sensors,
) -> Dataset {
    let mut rng = Rng::seed(seed);
    let mut truth = draw_3way(&mut rng);
    set(&mut truth, &mut rng);
    static_dataset(
        &format!("stand-flow-{seed}"),
        DeviceKind::ServovalveThreeWay,
        &truth,
        EffectSet::parse_list(effects).unwrap(),
        KNOWN_3WAY,
        &design.runs(),
        sensors,
        seed,
    )
    .unwrap()
}

fn valve_set(
    seed: u64,
    effects: &str,
    set: impl Fn(&mut Params, &mut Rng),
    design: &ValveDesign,
) -> Dataset {
    let mut rng = Rng::seed(seed);
    let mut truth = draw_4way(&mut rng);
    set(&mut truth, &mut rng);
    static_dataset(
        &format!("stand-valve-{seed}"),
        DeviceKind::ServovalveFourWay,
        &truth,
        EffectSet::parse_list(effects).unwrap(),
        KNOWN_4WAY,
        &design.runs(),
        &Sensors::default(),
        seed,
    )
    .unwrap()
}

/// Timed sweeps at two rates (1 s and 4 s per up-and-down sweep).
fn two_rates() -> FlowDesign {
    FlowDesign {
        periods: vec![1.0, 4.0],
        ..FlowDesign::default()
    }
}

#[test]
fn finds_hidden_clearance_leakage_on_a_4way_valve() {
    let ds = valve_set(
        201,
        "clearance_leakage",
        |p, r| p.c_r = r.range(1.5e-6, 3e-6),
        &ValveDesign::default(),
    );
    let v = expect_selected(&ds, "clearance", &["clearance_leakage"]);
    // the baseline has no finite pressure gain: it misses that run by far
    let pg = v["baseline"]["runs"]["pgain_14MPa"]["rms"]["pl_Pa"]
        .as_f64()
        .unwrap();
    let pf = v["final"]["runs"]["pgain_14MPa"]["rms"]["pl_Pa"]
        .as_f64()
        .unwrap();
    assert!(pf < 0.1 * pg, "pressure-gain RMS {pg} -> {pf}");
}

/// The default 4-way design with its pressure-gain runs and nothing hidden: the ideal valve's
/// blocked-load pressure is a staircase in the laps (flat between the rows' spool positions),
/// which a gradient cannot see. These two draws are the false alarms of the session-6
/// harness (`flow_force` and `clearance_leakage` absorbed a baseline stuck on the wrong
/// steps); the baseline must now find the steps and fit every run to the noise.
#[test]
fn null_4way_valve_with_its_pressure_gain_runs_selects_nothing() {
    let sigma = Sensors::default().load_pressure_sigma_pa;
    for seed in [3001, 3009] {
        let ds = valve_set(seed, "", |_, _| {}, &ValveDesign::default());
        let v = expect_selected(&ds, &format!("null-4way-pgain-{seed}"), &[]);
        for run in ["pgain_7MPa", "pgain_14MPa"] {
            let rms = v["baseline"]["runs"][run]["rms"]["pl_Pa"].as_f64().unwrap();
            assert!(
                rms < 1.3 * sigma,
                "seed {seed}: {run} RMS {rms} Pa, noise {sigma} Pa"
            );
        }
        let w = v["gain"]["train_weighted_rms_baseline"].as_f64().unwrap();
        assert!(w < 1.1, "seed {seed}: baseline weighted RMS {w}");
    }
}

#[test]
fn finds_hidden_laminar_transition() {
    let ds = flow_set(
        202,
        "laminar_transition",
        |p, r| p.p_c0 = log_uniform(r, 1e6, 3e6),
        &FlowDesign::default(),
    );
    expect_selected(&ds, "laminar", &["laminar_transition"]);
}

#[test]
fn finds_hidden_flow_force() {
    let ds = flow_set(
        203,
        "flow_force",
        |p, r| p.kappa = log_uniform(r, 8e-9, 2e-8),
        &FlowDesign::default(),
    );
    let v = expect_selected(&ds, "flow-force", &["flow_force"]);
    let kappa = v["final"]["parameters"]["kappa"].as_f64().unwrap();
    assert!((5e-9..3e-8).contains(&kappa), "kappa {kappa}");
}

#[test]
fn finds_hidden_supply_line_loss() {
    let ds = flow_set(
        204,
        "supply_line_loss",
        |p, r| p.R_q = log_uniform(r, 2e12, 6e12),
        &FlowDesign::default(),
    );
    expect_selected(&ds, "line-loss", &["supply_line_loss"]);
}

#[test]
fn finds_hidden_hysteresis() {
    let ds = flow_set(
        205,
        "hysteresis",
        |p, r| p.h = r.range(2e-4, 6e-4),
        &FlowDesign::default(),
    );
    expect_selected(&ds, "hysteresis", &["hysteresis"]);
}

#[test]
fn finds_hidden_static_sensor_lag_with_two_sweep_rates() {
    let ds = flow_set(
        206,
        "sensor_lag",
        |p, r| p.tau_m = r.range(2e-3, 4e-3),
        &two_rates(),
    );
    expect_selected(&ds, "static-lag", &["sensor_lag"]);
}

#[test]
fn finds_hidden_pilot_flow_in_leakage_runs() {
    let design = FlowDesign {
        leakage_pressures: vec![2e6, 6e6],
        ..FlowDesign::default()
    };
    let ds = flow_set(
        207,
        "pilot_flow",
        |p, r| p.G_p = log_uniform(r, 5e-10, 1.5e-9),
        &design,
    );
    expect_selected(&ds, "pilot", &["pilot_flow"]);
}

#[test]
fn static_null_datasets_select_nothing() {
    // 3-way flow set, the same timed at two rates (sensor lag and hysteresis screened), and
    // with leakage runs (pilot flow screened)
    let cases = [
        (
            "null-flow",
            flow_set(211, "", |_, _| {}, &FlowDesign::default()),
        ),
        ("null-timed", flow_set(212, "", |_, _| {}, &two_rates())),
        (
            "null-leak",
            flow_set(
                213,
                "",
                |_, _| {},
                &FlowDesign {
                    leakage_pressures: vec![2e6, 6e6],
                    ..FlowDesign::default()
                },
            ),
        ),
    ];
    for (name, ds) in &cases {
        let v = expect_selected(ds, name, &[]);
        assert!(v["verdict"]
            .as_str()
            .unwrap()
            .starts_with("no discrepancy found"));
    }
}

/// The false-alarm rate: null flow sets over a range of seeds (each its own baseline valve
/// and noise draw) must all come back "no discrepancy found". At the family-wise level 0.01
/// per step, ten nulls all pass with probability about 0.9 even if the test were exactly at
/// its level; the held-out minimum gain makes a false selection far rarer still.
#[test]
fn null_flow_sets_over_ten_seeds_select_nothing() {
    for seed in 230..240 {
        let ds = flow_set(seed, "", |_, _| {}, &FlowDesign::default());
        let v = diagnose(&ds, &format!("null-seed-{seed}"), &[]);
        assert!(
            names(&v["selected"]).is_empty() && v["ambiguous"].as_array().unwrap().is_empty(),
            "seed {seed}: selected {}, ambiguous {}",
            v["selected"],
            v["ambiguous"]
        );
    }
}

#[test]
fn null_4way_valve_selects_nothing() {
    // a valve without clearance leakage has no defined pressure gain: flow and leakage only
    let design = ValveDesign {
        blocked_load: false,
        ..ValveDesign::default()
    };
    let ds = valve_set(214, "", |_, _| {}, &design);
    let v = expect_selected(&ds, "null-4way", &[]);
    assert!(v["verdict"]
        .as_str()
        .unwrap()
        .starts_with("no discrepancy found"));
}

#[test]
fn finds_two_hidden_static_effects() {
    let ds = flow_set(
        215,
        "flow_force,hysteresis",
        |p, r| {
            p.kappa = log_uniform(r, 8e-9, 2e-8);
            p.h = r.range(2e-4, 5e-4);
        },
        &FlowDesign::default(),
    );
    expect_selected(&ds, "two-static", &["flow_force", "hysteresis"]);
}

/// One sweep rate and a coarse flow meter (1e-6 m^3/s, five times the bench's): a lag of the
/// meter and hysteresis of the valve both shift the up and down branches apart, and the data
/// cannot tell them apart. With two rates (`finds_hidden_hysteresis_...`) they can.
#[test]
fn confounded_lag_and_hysteresis_are_reported_as_ambiguous() {
    let design = FlowDesign {
        periods: vec![2.0],
        ..FlowDesign::default()
    };
    let sensors = Sensors {
        flow_sigma_m3s: 1e-6,
        ..Sensors::default()
    };
    let ds = flow_set_with(
        216,
        "hysteresis",
        |p, r| p.h = r.range(2.5e-4, 4e-4),
        &design,
        &sensors,
    );
    let v = diagnose(&ds, "ambiguous", &[]);
    assert!(
        names(&v["selected"]).is_empty(),
        "selected {}",
        v["selected"]
    );
    let amb: Vec<Vec<String>> = v["ambiguous"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            let mut n = names(a);
            n.sort();
            n
        })
        .collect();
    assert_eq!(
        amb,
        vec![vec!["hysteresis".to_string(), "sensor_lag".to_string()]]
    );
    let sep = v["ambiguities"][0]["separating_experiment"][0]
        .as_str()
        .unwrap();
    assert!(sep.contains("two rates"), "{sep}");
    // richer experiment: two sweep rates name the hysteresis
    let ds = flow_set_with(
        216,
        "hysteresis",
        |p, r| p.h = r.range(2.5e-4, 4e-4),
        &two_rates(),
        &sensors,
    );
    expect_selected(&ds, "ambiguity-resolved", &["hysteresis"]);
}

// --- lift traces --------------------------------------------------------------------------

fn lift_set(seed: u64, effects: &str, set: impl Fn(&mut Params, &mut Rng)) -> Dataset {
    let mut rng = Rng::seed(seed);
    let mut truth = draw_drive(&mut rng);
    set(&mut truth, &mut rng);
    lift_dataset(
        &format!("stand-lift-{seed}"),
        &truth,
        EffectSet::parse_list(effects).unwrap(),
        KNOWN_DRIVE,
        &LiftDesign::default().runs(),
        &Sensors::default(),
        seed,
    )
    .unwrap()
}

#[test]
fn finds_hidden_supply_dynamics() {
    let ds = lift_set(301, "supply_dynamics", |p, r| {
        p.R_s = log_uniform(r, 2e9, 6e9);
        p.C_s = log_uniform(r, 5e-14, 2e-13);
    });
    expect_selected(&ds, "supply", &["supply_dynamics"]);
}

#[test]
fn finds_hidden_air_entrainment() {
    let ds = lift_set(302, "air_entrainment", |p, r| {
        p.a = log_uniform(r, 1e-3, 4e-3)
    });
    expect_selected(&ds, "air", &["air_entrainment"]);
}

#[test]
fn finds_hidden_dynamic_laminar_transition() {
    let ds = lift_set(303, "laminar_transition", |p, r| {
        p.p_c0 = log_uniform(r, 1e6, 3e6)
    });
    expect_selected(&ds, "lift-laminar", &["laminar_transition"]);
}

#[test]
fn finds_hidden_dynamic_clearance_leakage() {
    let ds = lift_set(304, "clearance_leakage", |p, r| {
        p.c_r = r.range(2.5e-6, 4e-6)
    });
    expect_selected(&ds, "lift-clearance", &["clearance_leakage"]);
}

#[test]
fn finds_hidden_seat_compliance() {
    let ds = lift_set(305, "seat_compliance", |p, r| {
        p.k_st = log_uniform(r, 1e7, 5e7);
        p.c_st = r.range(50.0, 200.0);
    });
    expect_selected(&ds, "seat", &["seat_compliance"]);
}

#[test]
fn finds_hidden_stribeck_friction() {
    let ds = lift_set(306, "stribeck_friction", |p, r| {
        p.F_s = p.F_t + r.range(25.0, 50.0);
        p.v_s = log_uniform(r, 0.01, 0.05);
    });
    expect_selected(&ds, "stribeck", &["stribeck_friction"]);
}

#[test]
fn finds_hidden_lift_sensor_lag() {
    let ds = lift_set(307, "sensor_lag", |p, r| {
        p.tau_m = log_uniform(r, 1e-4, 4e-4)
    });
    let v = expect_selected(&ds, "lift-lag", &["sensor_lag"]);
    // the lag delays the lift, not the pressure: the baseline's lift error sits at the edges
    let c = &v["baseline"]["runs"]["r1_p10_modeB"]["channels"]["y_m"];
    assert_eq!(c["whiteness"]["white"], Value::Bool(false));
}

#[test]
fn finds_hidden_line_dynamics() {
    let ds = lift_set(308, "line_dynamics", |p, r| {
        p.R_l = log_uniform(r, 2e9, 6e9);
        p.V_l = log_uniform(r, 1e-6, 4e-6);
    });
    expect_selected(&ds, "line", &["line_dynamics"]);
}

#[test]
fn finds_hidden_spool_flow_force() {
    let ds = lift_set(309, "spool_flow_force", |p, r| {
        p.kappa = log_uniform(r, 1e-8, 3e-8)
    });
    expect_selected(&ds, "spool-ff", &["spool_flow_force"]);
}

#[test]
fn finds_hidden_spring_surge() {
    let ds = lift_set(310, "spring_surge", |p, r| {
        p.m_sp = r.range(0.01, 0.02);
        p.c_sp = r.range(0.5, 2.0);
    });
    expect_selected(&ds, "surge", &["spring_surge"]);
}

#[test]
fn lift_null_dataset_selects_nothing() {
    let ds = lift_set(311, "", |_, _| {});
    let v = expect_selected(&ds, "lift-null", &[]);
    assert_eq!(
        v["verdict"].as_str().unwrap(),
        "no discrepancy found: the baseline explains the data to the noise"
    );
}

/// More null lift sets (other seeds, so other baseline drives and noise): no false alarm.
#[test]
fn null_lift_sets_over_three_more_seeds_select_nothing() {
    for seed in 320..323 {
        let ds = lift_set(seed, "", |_, _| {});
        let v = diagnose(&ds, &format!("lift-null-seed-{seed}"), &[]);
        assert!(
            names(&v["selected"]).is_empty() && v["ambiguous"].as_array().unwrap().is_empty(),
            "seed {seed}: selected {}, ambiguous {}; verdict {}",
            v["selected"],
            v["ambiguous"],
            v["verdict"]
        );
        let w = v["gain"]["train_weighted_rms_baseline"].as_f64().unwrap();
        assert!(
            w < 1.1,
            "seed {seed}: baseline weighted RMS {w} on a null set"
        );
    }
}

#[test]
fn finds_two_hidden_lift_effects() {
    let ds = lift_set(312, "sensor_lag,clearance_leakage", |p, r| {
        p.tau_m = log_uniform(r, 1e-4, 3e-4);
        p.c_r = r.range(2.5e-6, 4e-6);
    });
    expect_selected(&ds, "two-lift", &["sensor_lag", "clearance_leakage"]);
}

// --- the command ----------------------------------------------------------------------------

/// The JSON carries what the issue asks for, `--report` writes the JSON, a Markdown summary
/// and the final parameters, and `--fix` holds parameters (a fixed primary switches the
/// effect on as known).
#[test]
fn diagnose_json_report_and_fix() {
    let ds = flow_set(
        221,
        "hysteresis",
        |p, r| p.h = r.range(2e-4, 6e-4),
        &FlowDesign::default(),
    );
    let root = tmp("diagnose-cli");
    let dir = root.join("data");
    ehva_data::write(&ds, &dir).unwrap();
    let rep = root.join("report");
    let fin = root.join("final.toml");
    let o = ehva([
        "diagnose",
        dir.to_str().unwrap(),
        "--report",
        rep.to_str().unwrap(),
        "--out",
        fin.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("verdict: found hysteresis"), "{out}");
    assert!(
        stderr(&o).contains("step 1: screening"),
        "progress on stderr"
    );
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(rep.join("diagnosis.json")).unwrap())
            .unwrap();
    assert_eq!(names(&v["selected"]), vec!["hysteresis"]);
    assert!(v["ambiguous"].as_array().unwrap().is_empty());
    for (e, c) in v["candidates"].as_object().unwrap() {
        for key in [
            "screening",
            "delta_aic",
            "delta_bic",
            "lrt_p",
            "heldout_gain",
            "parameters",
        ] {
            assert!(c.get(key).is_some(), "candidate {e} lacks {key}");
        }
    }
    let h = &v["candidates"]["hysteresis"];
    assert!(h["lrt_p"].as_f64().unwrap() < 1e-6);
    assert!(h["delta_aic"].as_f64().unwrap() < -10.0);
    assert!(h["heldout_gain"].as_f64().unwrap() > 0.0);
    assert!(h["screening"]["statistic"].as_f64().unwrap() > 0.0);
    for m in ["baseline", "final"] {
        assert!(v[m]["parameters"]["x0S"].is_f64(), "{m} parameters");
        assert!(
            v[m]["runs"]["PA_4MPa"]["rms"]["q_m3s"].is_f64(),
            "{m} runs.<id>.rms"
        );
    }
    assert!(v["final"]["parameters"]["h"].is_f64());
    assert!(v["gain"]["runs"]["AT_2MPa"]["q_m3s"]["heldout_rms_final"].is_f64());
    let md = std::fs::read_to_string(rep.join("summary.md")).unwrap();
    assert!(md.contains("# Diagnosis of") && md.contains("hysteresis"));
    // the HTML page carries the diagnosis's figures inline and beside it
    let html = std::fs::read_to_string(rep.join("index.html")).unwrap();
    assert!(
        html.contains("Verdict: found hysteresis"),
        "index.html verdict"
    );
    for f in [
        "diagnosis-candidates-step1.svg",
        "diagnosis-flow-characteristics.svg",
    ] {
        assert!(rep.join(f).is_file(), "{f} missing");
    }
    assert!(html.matches("<svg").count() >= 4, "figures inline");
    // deterministic: the same command writes the same bytes (no timings in files)
    let again = root.join("again.json");
    let o = ehva([
        "diagnose",
        dir.to_str().unwrap(),
        "--json",
        again.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(&again).unwrap(),
        std::fs::read(rep.join("diagnosis.json")).unwrap(),
        "diagnosis JSON differs between two identical runs"
    );
    // the final parameters hold the hysteresis; fixing its width makes it known, and then
    // nothing is left to find
    let toml = std::fs::read_to_string(&fin).unwrap();
    let h_line = toml
        .lines()
        .find(|l| l.starts_with("h = "))
        .expect("h in final.toml");
    let fix = root.join("fix.toml");
    std::fs::write(&fix, format!("{h_line}\n")).unwrap();
    let fixed_json = root.join("fixed.json");
    let o = ehva([
        "diagnose",
        dir.to_str().unwrap(),
        "--fix",
        fix.to_str().unwrap(),
        "--json",
        fixed_json.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&fixed_json).unwrap()).unwrap();
    assert_eq!(names(&v["known_effects"]), vec!["hysteresis"]);
    assert!(names(&v["selected"]).is_empty(), "{}", v["verdict"]);
    assert!(v["not_screened"]["hysteresis"]
        .as_str()
        .unwrap()
        .starts_with("known"));
    // everything of the default free set fixed: nothing to fit is bad input
    let o = ehva([
        "diagnose",
        dir.to_str().unwrap(),
        "--fix",
        fin.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("nothing to fit"), "{}", stderr(&o));
    // bad input: an unknown effect, an inputs-only dataset
    let o = ehva(["diagnose", dir.to_str().unwrap(), "--effects", "stiction"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // a dynamic effect cannot act on a flow stand; a report over a foreign file is refused
    // before any work, and the file is left alone
    let o = ehva([
        "diagnose",
        dir.to_str().unwrap(),
        "--effects",
        "supply_dynamics",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("supply_dynamics cannot act"),
        "{}",
        stderr(&o)
    );
    let foreign = root.join("notes.txt");
    std::fs::write(&foreign, "mine").unwrap();
    let o = ehva([
        "diagnose",
        dir.to_str().unwrap(),
        "--report",
        foreign.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(!stderr(&o).contains("screening"), "refused before the work");
    assert_eq!(std::fs::read_to_string(&foreign).unwrap(), "mine");
    let o = ehva(["diagnose", "datasets/seed000-fig7"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&root);
}

/// The real valve as shared (`../shared`): its pressure-flow run states no supply. `validate`,
/// `fit` and `diagnose` refuse it up front (exit 2) naming the run and the key, never only
/// "all multi-start runs failed".
#[test]
fn a_run_without_a_condition_the_model_needs_is_refused_naming_run_and_key() {
    let d = tmp("no-supply").join("data");
    copy_dataset(&root().join("datasets/real-servovalve-5329"), &d);
    let toml = d.join("dataset.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    let (head, tail) = text.split_at(text.find("id = \"performance\"").unwrap());
    let tail = tail.replace("supply_pressure_Pa = 2.0684e7\n", "");
    assert!(!tail.contains("supply_pressure_Pa"));
    std::fs::write(&toml, format!("{head}{tail}")).unwrap();
    let out = d.parent().unwrap().join("out");
    for cmd in [
        vec!["validate".to_string(), d.display().to_string()],
        vec![
            "fit".into(),
            d.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ],
        vec!["diagnose".into(), d.display().to_string(), "--quiet".into()],
    ] {
        let o = ehva(&cmd);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{cmd:?}: {}{err}", stdout(&o));
        assert!(
            err.contains("`performance`") && err.contains("supply_pressure_Pa"),
            "{cmd:?}: {err}"
        );
        assert!(!err.contains("multi-start"), "{cmd:?}: {err}");
    }
    assert!(!out.exists(), "a refused fit writes nothing");
}

/// Clearance leakage hidden alone in lift traces, larger than in the single-effect suite: the
/// chamber's pressure-dependent stiffness (`air_entrainment`) can mop up the rest of its
/// signature once it is in, but no second effect may be kept; backward elimination drops any
/// that forward selection added (and says so).
#[test]
fn clearance_leakage_alone_keeps_no_redundant_second_effect() {
    let ds = lift_set(321, "clearance_leakage", |p, r| {
        p.c_r = r.range(4.5e-6, 6e-6)
    });
    let v = expect_selected(&ds, "lift-clearance-alone", &["clearance_leakage"]);
    if let Some(b) = v["backward"].as_array() {
        for t in b {
            let kept = t["kept"].as_bool().unwrap();
            assert_eq!(
                kept,
                t["effect"] == "clearance_leakage"
                    || !t["note"].as_str().unwrap().starts_with("dropped"),
                "{t}"
            );
        }
        assert!(!names(&v["dropped"]).contains(&"clearance_leakage".to_string()));
        assert!(
            v["verdict"].as_str().unwrap().contains("dropped"),
            "{}",
            v["verdict"]
        );
    }
}
