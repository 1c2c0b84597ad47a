//! The seed figures (MODEL.md 3.3) reproduced by `ehva simulate` on the bundled input sets,
//! and the nominal parameters that do it.

use crate::common::*;
use serde_json::Value;

fn simulate(dataset: &str, name: &str) -> Value {
    let out = tmp(name).join("out");
    let o = ehva([
        "simulate".to_string(),
        format!("datasets/{dataset}"),
        "--out".into(),
        out.display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    let text = std::fs::read_to_string(out.join("metrics.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn metric(m: &Value, run: &str, key: &str) -> f64 {
    m["runs"][run][key]
        .as_f64()
        .unwrap_or_else(|| panic!("{run}.{key} missing: {m}"))
}

#[test]
fn defaults_are_the_fitted_nominal_parameters() {
    let text = std::fs::read_to_string(root().join("experiments/nominal/nominal.toml")).unwrap();
    let table: toml::Table = text.parse().unwrap();
    let p = ehva_sim::Params::default();
    assert!(!table.is_empty());
    for (k, v) in table {
        let v = v.as_float().unwrap();
        assert_eq!(
            p.get(&k),
            Some(v),
            "Params::default().{k} differs from experiments/nominal/nominal.toml"
        );
    }
}

#[test]
fn seed000_fig7_closing_modes() {
    let m = simulate("seed000-fig7", "fig7");
    let (a, b) = ("p10_modeA_overlap", "p10_modeB_full_return");
    // Opening delay 2.5-5 ms (spool 1-2 ms + pressure rise 1.5-3 ms).
    for run in [a, b] {
        let d = metric(&m, run, "opening_delay_s");
        assert!((2.5e-3..=5e-3).contains(&d), "{run} opening delay {d}");
        assert!((metric(&m, run, "max_lift_m") - 8e-3).abs() < 1.2e-3);
    }
    // Mode A: about 0.26 m/s and 30 ms; the orifice law cannot keep the speed constant over the
    // stroke, so the closing is faster (README: within 25 %).
    let v = metric(&m, a, "seating_velocity_m_s");
    assert!((v - 0.26).abs() < 0.1 * 0.26, "mode A seating {v}");
    let t = metric(&m, a, "closing_time_s");
    assert!((t - 30e-3).abs() < 0.25 * 30e-3, "mode A closing {t}");
    // Mode B: about 3 m/s and 3 ms.
    let v = metric(&m, b, "seating_velocity_m_s");
    assert!((v - 3.0).abs() < 0.1 * 3.0, "mode B seating {v}");
    let t = metric(&m, b, "closing_time_s");
    assert!((t - 3e-3).abs() < 0.15 * 3e-3, "mode B closing {t}");
}

#[test]
fn seed001_table2_angle_cross_sections() {
    let m = simulate("seed001-table2", "table2");
    let table2 = [
        ("tial_classic", 554.96),
        ("tial_machined", 554.41),
        ("steel_classic", 587.45),
        ("steel_machined", 571.99),
    ];
    let acs: Vec<f64> = table2
        .iter()
        .map(|(r, _)| metric(&m, r, "angle_cross_section_deg_mm"))
        .collect();
    // steel + classic is the calibration point
    assert!((acs[2] / 587.45 - 1.0).abs() < 0.005, "{acs:?}");
    // The others are predictions from the masses alone; the seed's 5.6 % mass effect is not
    // reproduced (README: all within 7 %, ratios within 6 %).
    for ((run, seed), sim) in table2.iter().zip(&acs) {
        assert!((sim / seed - 1.0).abs() < 0.07, "{run}: {sim} vs {seed}");
        let ratio_seed = seed / 587.45;
        let ratio_sim = sim / acs[2];
        assert!(
            (ratio_sim - ratio_seed).abs() < 0.06,
            "{run}: ratio {ratio_sim} vs {ratio_seed}"
        );
    }
}
