//! The dynamic servovalve tests (DATA.md `step_response`, `frequency_response`) and the
//! flapper-nozzle servovalve of MODEL.md 1.4 through the `ehva` binary: seed 003's conditions
//! fitted from the figure readings, step and Bode metrics in `metrics.json`, and each
//! servovalve-dynamics effect (MODEL.md 1.4.2) found alone when hidden in step data, nothing
//! when nothing is hidden.
//!
//! The step datasets are simulated here with `ehva_sim::flapper` at a drawn Table 1 variant, the
//! hidden effect at a bench-like magnitude, and LVDT/flow-meter noise; the folder names nothing
//! of the truth (checked).

use std::path::Path;

use ehva_data::{Column, Dataset, Device, DeviceKind, Meta, Run, Table, TestKind};
use ehva_estimate::rng::Rng;
use ehva_sim::flapper::{simulate_flapper, ServoOptions, ServoRun};
use ehva_sim::{Effect, EffectSet, Params};
use serde_json::Value;

use crate::common::*;

fn run_ok(args: &[String]) -> String {
    let o = ehva(args);
    assert_eq!(o.status.code(), Some(0), "{}\n{}", stdout(&o), stderr(&o));
    stdout(&o)
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Reads a flat `symbol = value` parameter file.
fn read_params(path: &Path) -> toml::Table {
    let text = std::fs::read_to_string(path).unwrap();
    let flat: String = text
        .lines()
        .take_while(|l| !l.starts_with('['))
        .collect::<Vec<_>>()
        .join("\n");
    flat.parse().unwrap()
}

#[test]
fn seed003_conditions_come_from_the_figure_readings() {
    let root = tmp("dynamic-seed003");
    let cond = root.join("conditions.toml");
    run_ok(&[
        "fit".into(),
        "datasets/seed003-readings".into(),
        "--free".into(),
        "p_S,i_step".into(),
        "--sigma".into(),
        "p1L_Pa=200,p1D_Pa=200,x_m=1e-6,q_m3s=2e-6".into(),
        "--no-profile".into(),
        "--quiet".into(),
        "--out".into(),
        s(&cond),
    ]);
    let t = read_params(&cond);
    let p_s = t["p_S"].as_float().unwrap();
    // the neutral nozzle pressure 7.69e5 Pa is the orifice-nozzle divider of p_S (Table 1):
    // p_S = p_n + (G_n x_f0 / G_o)^2 (p_n - p_T), with G_n / G_o = 4 d_n / d_o^2
    let ratio = (4.0 * 2.5e-3 * 76.2e-6 / (0.71e-3f64).powi(2)).powi(2);
    let expect = 7.69e5 + ratio * (7.69e5 - 1e5);
    assert!((p_s / expect - 1.0).abs() < 2e-3, "p_S {p_s} vs {expect}");
    // the fitted current puts the simulated final spool of seed003-step on Fig. 5's reading
    let sim = root.join("sim");
    run_ok(&[
        "simulate".into(),
        "datasets/seed003-step".into(),
        "--params".into(),
        s(&cond),
        "--out".into(),
        s(&sim),
    ]);
    let m: Value =
        serde_json::from_str(&std::fs::read_to_string(sim.join("metrics.json")).unwrap()).unwrap();
    let step = &m["runs"]["step"]["step"];
    let x_final = step["x_m"]["final"].as_f64().unwrap();
    assert!((x_final / 3.4e-5 - 1.0).abs() < 0.01, "{x_final}");
    for sig in ["theta_rel", "pd_Pa", "p1L_Pa", "p1D_Pa", "x_m", "q_m3s"] {
        for k in ["max", "min", "final", "t_max_s"] {
            assert!(step[sig][k].is_f64(), "{sig}.{k} missing: {step}");
        }
    }
    // Fig. 4: both nozzle pressures start at the reading and part symmetrically
    let p1l = &step["p1L_Pa"];
    assert!((p1l["min"].as_f64().unwrap() - 7.69e5).abs() < 300.0);
    let pd = step["pd_Pa"]["final"].as_f64().unwrap();
    assert!((1000.0..6000.0).contains(&pd), "{pd}");
}

#[test]
fn bench_metrics_carry_step_extremes_and_bode_crossings() {
    let root = tmp("dynamic-bench-sim");
    let out = root.join("sim");
    run_ok(&[
        "simulate".into(),
        "datasets/bench-servovalve-dynamics".into(),
        "--out".into(),
        s(&out),
    ]);
    let m: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let runs = &m["runs"];
    for id in ["fr_p30_a005", "fr_p30_a025"] {
        let f3 = runs[id]["f_3db_hz"].as_f64().unwrap();
        let f90 = runs[id]["f_90deg_hz"].as_f64().unwrap();
        // a two-stage servovalve of this size: -90 deg below the -3 dB bandwidth, 50-500 Hz
        assert!(f90 < f3 && (50.0..500.0).contains(&f90), "{id}: {f3} {f90}");
    }
    let q = &runs["p30_i100"]["step"]["q_m3s"];
    assert!(q["max"].as_f64().unwrap() > q["final"].as_f64().unwrap());
    // the simulated dataset reads back with the frequency axis and the Bode channels
    let ds = ehva_data::load(&out).unwrap().0;
    let fr = ds.run("fr_p30_a025").unwrap();
    assert!(fr.table.get("f_Hz").is_some() && fr.table.get("phase_deg").is_some());
}

// --- effect selection on step data --------------------------------------------------------

/// Seed 003 Table 1 with the drawn unknowns of a bench valve.
fn truth(rng: &mut Rng) -> Params {
    Params {
        d_s: 0.016,
        E: 1.1e9,
        rho: 850.0,
        c_dm: rng.range(0.6, 0.72),
        c_phi: 1e-2 * rng.range(0.7, 1.4),
        ..Params::default()
    }
}

/// What the datasheet gives (the rest is fitted: `c_dm`, `c_phi`, `k_a`).
const KNOWN: &[&str] = &[
    "J", "k_i", "r_f", "b_f", "k_s", "d_n", "d_o", "x_f0", "c_dn", "V_c", "E", "rho", "k_lp",
    "d_s", "m_s", "c_s", "w", "alpha_j", "l_d1", "l_d2", "n_ff",
];

/// Three current steps at 1 ms (25 %, 100 % of 15 mA at 3 MPa; 50 % at 5 MPa), 20 ms at 20 kHz,
/// with LVDT and flow-meter noise.
fn step_dataset(name: &str, p: &Params, effects: EffectSet, seed: u64) -> Dataset {
    let mut rng = Rng::seed(seed);
    let mut device = Device::new(DeviceKind::ServovalveFourWay);
    device.pilot_model = Some("flapper_nozzle_seed003".into());
    for k in KNOWN {
        device.params.insert(k.to_string(), p.get(k).unwrap());
    }
    let mut ds = Dataset {
        meta: Meta::new(name),
        device,
        runs: Vec::new(),
    };
    let t: Vec<f64> = (0..=400).map(|k| k as f64 * 5e-5).collect();
    for (id, p_s, i1) in [("a", 3e6, 0.00375), ("b", 3e6, 0.015), ("c", 5e6, 0.0075)] {
        let i: Vec<f64> = t
            .iter()
            .map(|&t| if t >= 1e-3 { i1 } else { 0.0 })
            .collect();
        let run = ServoRun {
            t_s: &t,
            i_a: &i,
            supply_pressure_pa: p_s,
            tank_pressure_pa: 0.0,
        };
        let o = simulate_flapper(p, effects, &run, &ServoOptions::default()).unwrap();
        let q: Vec<f64> = o.q_m3s.iter().map(|v| v + 3e-7 * rng.normal()).collect();
        let x: Vec<f64> = o.x_m.iter().map(|v| v + 1.5e-7 * rng.normal()).collect();
        let mut r = Run::new(id, TestKind::StepResponse, Table::new());
        r.table.columns = vec![
            Column::new("t_s", t.clone()),
            Column::new("i_A", i),
            Column::new("q_m3s", q),
            Column::new("x_m", x),
        ];
        r.conditions.insert("supply_pressure_Pa".into(), p_s);
        r.conditions.insert("tank_pressure_Pa".into(), 0.0);
        ds.runs.push(r);
    }
    ds
}

fn diagnose_steps(ds: &Dataset, name: &str) -> Vec<String> {
    let root = tmp(&format!("dynamic-diagnose-{name}"));
    let dir = root.join("data");
    ehva_data::write(ds, &dir).unwrap();
    let text = std::fs::read_to_string(dir.join("dataset.toml")).unwrap();
    for e in Effect::ALL {
        assert!(!text.contains(e.name()), "dataset.toml mentions {e}");
        for p in e.params() {
            assert!(!ds.device.params.contains_key(p.symbol), "{}", p.symbol);
        }
    }
    let json = root.join("d.json");
    run_ok(&[
        "diagnose".into(),
        s(&dir),
        "--effects".into(),
        "spool_friction,hysteresis,flapper_null_bias".into(),
        "--json".into(),
        s(&json),
        "--quiet".into(),
    ]);
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(
        v["ambiguous"].as_array().unwrap().is_empty(),
        "{name}: {}",
        v["ambiguous"]
    );
    v["selected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap().to_string())
        .collect()
}

/// An effect hidden in the data: the effect, its primary parameter and the value.
type Hidden = (Effect, &'static str, f64);

#[test]
fn each_servovalve_dynamics_effect_hidden_in_steps_is_selected_alone() {
    let cases: [(&str, Option<Hidden>); 4] = [
        ("null", None),
        ("hysteresis", Some((Effect::Hysteresis, "h", 2.0e-4))),
        ("bias", Some((Effect::FlapperNullBias, "x_fb", 1.0e-6))),
        ("friction", Some((Effect::SpoolFriction, "F_ts", 0.3))),
    ];
    for (k, (name, hidden)) in cases.into_iter().enumerate() {
        let mut rng = Rng::seed(100 + k as u64);
        let mut p = truth(&mut rng);
        let mut effects = EffectSet::NONE;
        if let Some((e, sym, v)) = hidden {
            p.set(sym, v).unwrap();
            effects.insert(e);
        }
        let ds = step_dataset(&format!("stand-steps-{k}"), &p, effects, 7 + k as u64);
        let sel = diagnose_steps(&ds, name);
        let expect: Vec<String> = hidden
            .iter()
            .map(|(e, _, _)| e.name().to_string())
            .collect();
        assert_eq!(sel, expect, "{name}");
    }
}
