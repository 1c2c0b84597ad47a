//! The ER pilot-stage servovalve (seed 002, MODEL.md 6) through the `ehva` binary: the
//! diagnosis names the ER fluid's yield stress when synthetic Fig. 6-range data hide one, and
//! finds nothing on the null; the study `seed002-er` writes its claims table.
//!
//! The Fig. 6 sets come from the physics module (`ehva_sim::er::ErLaw`, the effect
//! `er_yield_stress`) with a yield coefficient drawn by seed from a realistic range and seeded
//! sensor noise; the folder written for the diagnosis names nothing of the truth.

use ehva_data::{Dataset, Device, DeviceKind, Meta, Run, Table, TestKind};
use ehva_estimate::rng::Rng;
use ehva_sim::er::ErLaw;
use ehva_sim::{EffectSet, Params};
use serde_json::Value;

use crate::common::*;

const LPM: f64 = 1.0e-3 / 60.0;

/// Fig. 6 design (11 fields 0:0.5:5 kV/mm, 12 flows 1.5-7 L/min), the truth `truth` with
/// `effects`, noise 0.05 bar + 0.5 % of reading; the ER law's field coefficients drawn
/// within 5 % of seed 002's so that the baseline must fit them.
fn fig6_set(seed: u64, effects: EffectSet, k_ty: f64) -> Dataset {
    let mut rng = Rng::seed(seed);
    let truth = Params {
        k_eta: 30.25 * rng.range(0.95, 1.05),
        m_eta: 1.431 * rng.range(0.97, 1.03),
        k_ty,
        ..Params::default()
    };
    let law = ErLaw::new(&truth, effects).unwrap();
    let mut ds = Dataset {
        meta: Meta::new(format!("er-fig6-{seed}")),
        device: Device::new(DeviceKind::ServovalveEr),
        runs: Vec::new(),
    };
    ds.meta.synthetic = true;
    for k in 0..=10 {
        let e = 0.5 * k as f64;
        let q: Vec<f64> = (0..12).map(|j| (1.5 + 0.5 * j as f64) * LPM).collect();
        let dp: Vec<f64> = q
            .iter()
            .map(|&q| {
                let v = law.dp(q, e);
                v + (5e3 + 0.005 * v.abs()) * rng.normal()
            })
            .collect();
        let table = Table::new()
            .with("q_m3s", q)
            .with("e_kVmm", vec![e; 12])
            .with("dp_Pa", dp);
        ds.runs
            .push(Run::new(format!("e{k}"), TestKind::ErPressureDrop, table));
    }
    ds
}

/// Writes `ds`, checks that it names nothing of the truth, diagnoses it.
fn diagnose(ds: &Dataset, name: &str) -> Value {
    let root = tmp(&format!("er-diagnose-{name}"));
    let dir = root.join("data");
    ehva_data::write(ds, &dir).unwrap();
    let text = std::fs::read_to_string(dir.join("dataset.toml")).unwrap();
    for word in ["yield", "k_ty", "effect", "truth"] {
        assert!(!text.contains(word), "dataset.toml says `{word}`");
    }
    let json = root.join("diagnosis.json");
    let o = ehva([
        "diagnose",
        &dir.display().to_string(),
        "--json",
        &json.display().to_string(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}\n{}", stdout(&o), stderr(&o));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let _ = std::fs::remove_dir_all(&root);
    v
}

fn selected(v: &Value) -> Vec<String> {
    v["selected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap().to_string())
        .collect()
}

#[test]
fn diagnose_names_a_hidden_yield_stress_in_fig6_data() {
    for seed in [11u64, 12] {
        // 40..150 Pa/(kV/mm)^2: a plateau of 1.6..6 bar at 5 kV/mm
        let k_ty = Rng::seed(1000 + seed).range(40.0, 150.0);
        let on = EffectSet::parse_list("er_yield_stress").unwrap();
        let v = diagnose(&fig6_set(seed, on, k_ty), &format!("yield-{seed}"));
        assert_eq!(
            selected(&v),
            vec!["er_yield_stress".to_string()],
            "seed {seed}: {}",
            v["verdict"]
        );
        // the baseline's misfit grows with the field: worst at 5 kV/mm, small at 0
        let rms = |run: &str| v["baseline"]["runs"][run]["rms"]["dp_Pa"].as_f64().unwrap();
        assert!(
            rms("e10") > 3.0 * rms("e0"),
            "{} vs {}",
            rms("e10"),
            rms("e0")
        );
        let est = v["final"]["parameters"]["k_ty"].as_f64().unwrap();
        assert!((est / k_ty - 1.0).abs() < 0.15, "k_ty {est} vs {k_ty}");
    }
}

#[test]
fn diagnose_finds_nothing_on_null_fig6_data() {
    for seed in [21u64, 22] {
        let v = diagnose(
            &fig6_set(seed, EffectSet::NONE, 0.0),
            &format!("null-{seed}"),
        );
        assert!(
            selected(&v).is_empty(),
            "seed {seed}: selected {:?}",
            selected(&v)
        );
    }
}

#[test]
fn the_seed002_study_writes_its_claims_table() {
    let out = tmp("er-study");
    let _ = std::fs::remove_dir_all(&out);
    let study = root().join("experiments/seed002-er.toml");
    let o = ehva([
        "run",
        &study.display().to_string(),
        "--out",
        &out.display().to_string(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}\n{}", stdout(&o), stderr(&o));
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    for name in [
        "rated_flow_lpm",
        "pilot_flat_to_hz",
        "valve_bandwidth_hz",
        "er_dp_bar_q3p5_e5",
    ] {
        let c = &v["claims"][name];
        let (paper, model) = (c["paper"].as_f64().unwrap(), c["model"].as_f64().unwrap());
        assert!(c["unit"].is_string(), "{name}");
        // every claim within 10 % of the paper, or ">= paper" for the pilot
        if name == "pilot_flat_to_hz" {
            assert!(model >= paper, "{name}: {model} vs {paper}");
        } else {
            assert!(
                (model / paper - 1.0).abs() <= 0.10,
                "{name}: {model} vs {paper}"
            );
        }
        assert_eq!(c["holds"], Value::Bool(true), "{name}");
    }
    // the pilot's flatness is predicted from Appendix 1 alone: near MODEL.md's 1.1 kHz
    let f = v["claims"]["pilot_flat_to_hz"]["model"].as_f64().unwrap();
    assert!((1050.0..1200.0).contains(&f), "{f}");
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("Claims: the paper against the model"));
    assert!(out.join("figures-er-static-law.svg").is_file());
    assert!(out
        .join("figures-bode-fig17-valve-depressurised.svg")
        .is_file());
    let _ = std::fs::remove_dir_all(&out);
}
