//! The double-acting drive (MODEL.md 3.4, `valve_drive_double`) through the command line:
//! simulate writes both chamber pressures, a fit recovers known parameters from synthetic
//! double-drive data, and the seed 001 Table 2 input set answers the valve-mass question.

use std::collections::BTreeMap;
use std::path::Path;

use ehva_data::{Column, Dataset, Device, DeviceKind, Meta, Run, Table, TestKind};
use ehva_estimate::rng::Rng;

use crate::common::*;

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// Two 30 ms runs at 20 kHz, 10 MPa: open at 2 ms, close at 14 ms with -2 V (return opened a
/// little) and -10 V (fully).
fn inputs_only(dir: &Path) {
    let t: Vec<f64> = (0..601).map(|k| k as f64 * 5e-5).collect();
    let mut device = Device::new(DeviceKind::ValveDriveDouble);
    for (k, v) in [
        ("x_PA", 18e-6),
        ("x_AT", 15e-6),
        ("x_PB", 17e-6),
        ("x_BT", 16e-6),
        ("K_PA", 7.2e-4),
        ("K_AT", 6.8e-4),
        ("K_PB", 7.0e-4),
        ("K_BT", 6.6e-4),
        ("A_B", 4.712e-5),
    ] {
        device.params.insert(k.to_string(), v);
    }
    let runs = [("modeA", -2.0), ("modeB", -10.0)]
        .iter()
        .map(|(id, u_close)| {
            let u: Vec<f64> = t
                .iter()
                .map(|&t| match t {
                    t if t < 0.002 - 1e-9 => 0.0,
                    t if t < 0.014 - 1e-9 => 10.0,
                    _ => *u_close,
                })
                .collect();
            let mut run = Run::new(
                id.to_string(),
                TestKind::LiftTrace,
                Table::new().with("t_s", t.clone()).with("u_V", u),
            );
            run.conditions
                .insert("supply_pressure_Pa".to_string(), 10e6);
            run.conditions.insert("tank_pressure_Pa".to_string(), 0.0);
            run.conditions.insert("spring_preload_N".to_string(), 210.0);
            run
        })
        .collect();
    let mut extra = BTreeMap::new();
    extra.insert("inputs_only".to_string(), toml::Value::Boolean(true));
    let ds = Dataset {
        meta: Meta {
            format: ehva_data::FORMAT.to_string(),
            name: "double-inputs".to_string(),
            title: None,
            source: None,
            synthetic: true,
            extra,
        },
        device,
        runs,
    };
    ehva_data::write(&ds, dir).unwrap();
}

#[test]
fn simulate_writes_both_chambers_and_a_fit_recovers_friction_and_bulk_modulus() {
    let root = tmp("double-fit");
    let inputs = root.join("inputs");
    inputs_only(&inputs);
    let truth = root.join("truth.toml");
    std::fs::write(&truth, "C = 35.0\nE = 1.1e9\n").unwrap();
    let sim = root.join("sim");
    let o = ehva([
        "simulate",
        &s(&inputs),
        "--params",
        &s(&truth),
        "--out",
        &s(&sim),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (mut ds, _) = ehva_data::load(&sim).unwrap();
    // measurement noise of a bench: 2 um lift, 20 kPa per chamber (seeded)
    let mut rng = Rng::seed(9);
    for run in &mut ds.runs {
        for (ch, sigma) in [("y_m", 2e-6), ("pA_Pa", 2e4), ("pB_Pa", 2e4)] {
            let c: &mut Column = run
                .table
                .columns
                .iter_mut()
                .find(|c| c.name == ch)
                .unwrap_or_else(|| panic!("simulate did not write {ch}"));
            for v in &mut c.values {
                *v += sigma * rng.normal();
            }
        }
        let pb = run.table.get("pB_Pa").unwrap();
        let pb_max = pb.iter().copied().fold(f64::MIN, f64::max);
        // (the default chamber leakage k_v holds it below p_S at -2 V)
        assert!(pb_max > 5e6, "{}: chamber B never fills ({pb_max})", run.id);
    }
    ds.meta.extra.remove("inputs_only");
    let noisy = root.join("noisy");
    ehva_data::write(&ds, &noisy).unwrap();
    let fit_json = root.join("fit.json");
    let o = ehva([
        "fit",
        &s(&noisy),
        "--free",
        "C,E",
        "--json",
        &s(&fit_json),
        "--no-profile",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j = json(&fit_json);
    let est = &j["parameters"];
    let se = &j["stderr"];
    for (sym, value) in [("C", 35.0), ("E", 1.1e9)] {
        let e = est[sym].as_f64().unwrap();
        let sd = se[sym].as_f64().unwrap();
        assert!(
            (e - value).abs() < 4.0 * sd && (e - value).abs() < 0.05 * value,
            "{sym}: {e} +- {sd}, truth {value}"
        );
    }
}

#[test]
fn table2_masses_move_the_double_drive_less_than_a_percent() {
    // The study's answer (experiments/seed001-double.toml): with chamber B the
    // angle-cross-section is still insensitive to the 14-20 g of mass between the seed's
    // configurations, where Table 2 reports 2.6-5.6 %.
    let out = tmp("double-table2");
    let o = ehva([
        "simulate",
        &s(&root().join("datasets/seed001-double")),
        "--out",
        &s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m = json(&out.join("metrics.json"));
    let acs = |id: &str| {
        m["runs"][id]["angle_cross_section_deg_mm"]
            .as_f64()
            .unwrap_or_else(|| panic!("{id}: {m}"))
    };
    let base = acs("steel_classic");
    assert!((base - 587.45).abs() < 2.0, "calibration: {base}");
    for id in ["steel_machined", "tial_classic", "tial_machined"] {
        let change = acs(id) / base - 1.0;
        assert!(change.abs() < 0.01, "{id}: {change}");
    }
    // and it seats hard (MODEL.md 3.4: 4-5 m/s at -10 V)
    let v = m["runs"]["steel_classic"]["seating_velocity_m_s"]
        .as_f64()
        .unwrap();
    assert!(v > 3.0 && v < 6.0, "seating at {v} m/s");
}
