//! End-to-end diagnoses of synthetic static stands: a null dataset, a hidden effect, a
//! redundant effect dropped by backward elimination, fixed effect parameters.

use std::collections::{BTreeMap, BTreeSet};

use ehva_data::{Dataset, DeviceKind};
use ehva_model::datafit::{free_symbols, param_set, DataFitOptions};
use ehva_model::runmodel::Model;
use ehva_sim::{Effect, EffectSet};

use crate::context::Context;
use crate::screen::extend_set;
use crate::stand::{draw_3way, static_dataset, FlowDesign, Sensors, KNOWN_3WAY};
use crate::{backward, diagnose, DiagnoseOptions, Diagnosis};
use ehva_estimate::rng::Rng;
use ehva_model::runmodel::device_params;
use ehva_sim::Params;

fn flow(seed: u64, effects: &str, set: impl Fn(&mut Params)) -> Dataset {
    let mut rng = Rng::seed(seed);
    let mut truth = draw_3way(&mut rng);
    set(&mut truth);
    let design = FlowDesign {
        pressures: vec![2e6, 6e6],
        points: 120,
        ..FlowDesign::default()
    };
    static_dataset(
        "unit",
        DeviceKind::ServovalveThreeWay,
        &truth,
        EffectSet::parse_list(effects).unwrap(),
        KNOWN_3WAY,
        &design.runs(),
        &Sensors::default(),
        seed,
    )
    .unwrap()
}

fn run_diagnosis(ds: &Dataset, fixed: &BTreeMap<String, f64>) -> Diagnosis {
    let mut p = device_params(ds, &Params::default()).unwrap();
    for (k, v) in fixed {
        p.set(k, *v).unwrap();
    }
    let model = Model::new(p, EffectSet::NONE);
    diagnose(ds, &model, fixed, &DiagnoseOptions::default(), &|_| {}).unwrap()
}

#[test]
fn null_dataset_gives_no_discrepancy_and_a_full_candidate_table() {
    let d = run_diagnosis(&flow(1, "", |_| {}), &BTreeMap::new());
    assert!(d.selected.is_empty() && d.ambiguous.is_empty());
    assert!(
        d.verdict.starts_with("no discrepancy found"),
        "{}",
        d.verdict
    );
    // every static effect is screened or says why not
    for e in Effect::ALL.into_iter().filter(|e| e.domain().static_()) {
        assert!(
            d.candidates.contains_key(e.name()) || d.not_screened.contains_key(e.name()),
            "{e}"
        );
    }
    assert!(d.not_screened["sensor_lag"].contains("t_s"));
    assert!(d.not_screened["seat_compliance"].contains("dynamic"));
    assert_eq!(d.steps.len(), 1);
    assert_eq!(d.final_model.parameters, d.baseline.parameters);
    assert!(d.gain.train_weighted_rms_final < 1.2);
    // "no discrepancy found" carries a bound for every screened effect
    assert!(d.backward.is_empty() && d.dropped.is_empty());
    let bound = d.detection_bound.as_deref().unwrap_or_default();
    assert!(bound.contains("hysteresis at h >="), "{bound}");
    assert!(d.summary().contains("bound: with 80 % power"));
    for (name, c) in &d.candidates {
        if c.screening.n_sensitive == 0 {
            continue;
        }
        let lim = d.detectability.iter().find(|x| &x.effect == name);
        assert!(lim.is_some(), "{name} has no detectability limit");
    }
    // the hysteresis hidden at 4e-4 A in the next test is well above this design's limit
    let h = d
        .detectability
        .iter()
        .find(|x| x.effect == "hysteresis")
        .unwrap();
    assert!(h.limit.is_some_and(|v| v < 2e-4), "{h:?}");
}

#[test]
fn hidden_hysteresis_is_selected_and_the_baseline_bias_reported() {
    let d = run_diagnosis(&flow(2, "hysteresis", |p| p.h = 4e-4), &BTreeMap::new());
    assert_eq!(d.selected, vec!["hysteresis"]);
    let h = d.final_model.parameters["h"];
    assert!((h / 4e-4 - 1.0).abs() < 0.1, "h {h}");
    let c = &d.candidates["hysteresis"];
    assert!(c.selected && c.significant);
    assert!(c.lrt_p.unwrap() < 1e-10 && c.delta_bic.unwrap() < 0.0);
    assert!(c.heldout_gain.unwrap() > 0.3);
    // the second step found nothing more: the last step's rows are against the final model
    assert_eq!(d.steps.len(), 2);
    assert_eq!(d.steps[1].model, vec!["hysteresis"]);
    assert!(d.gain.heldout_improvement.unwrap() > 0.3);
    assert_eq!(d.parameter_shift.len(), 4);
    let md = d.markdown();
    assert!(md.contains("## Step 1") && md.contains("hysteresis"));
    let s = d.summary();
    assert!(s.contains("verdict: found hysteresis"), "{s}");
}

/// Backward elimination drops an effect that forward selection would carry only by
/// order: hysteresis hidden alone, the model handed to it holds hysteresis and a
/// redundant supply-line loss (fitted, at whatever the data let it take).
#[test]
fn backward_elimination_drops_a_redundant_effect_and_keeps_the_real_one() {
    let ds = flow(5, "hysteresis", |p| p.h = 4e-4);
    let p = device_params(&ds, &Params::default()).unwrap();
    let (dfo, model) = DataFitOptions::for_dataset(&ds, &Model::new(p, EffectSet::NONE));
    let ctx = Context::new(
        &ds,
        model.clone(),
        dfo.fit.lm.clone(),
        dfo.fit.clone(),
        1e-6,
        2500,
    )
    .unwrap();
    let all: Vec<usize> = (0..ds.runs.len()).collect();
    let layout = ctx.layout(&all).unwrap();
    let free0 = free_symbols(&ds, None, EffectSet::NONE, &BTreeSet::new()).unwrap();
    let set0 = param_set(&model, &ds, &free0, &[], &all, &BTreeMap::new()).unwrap();
    let set = extend_set(&set0, &["h", "R_q"], &[3e-4, 1e10]).unwrap();
    let effects = EffectSet::parse_list("hysteresis,supply_line_loss").unwrap();
    let fitted = ctx.local_fit_with(&layout, effects, &set, &ctx.lm).unwrap();
    let mut m = backward::SelectedModel {
        selected: vec![(Effect::Hysteresis, 0.002), (Effect::SupplyLineLoss, 0.002)],
        effects,
        heldout: ctx.held_out(effects, &fitted.set),
        fitted,
    };
    let tests = backward::eliminate(&ctx, &layout, &DiagnoseOptions::default(), &|_| {}, &mut m);
    let sel: Vec<Effect> = m.selected.iter().map(|x| x.0).collect();
    assert_eq!(sel, vec![Effect::Hysteresis], "{tests:#?}");
    let drop = tests
        .iter()
        .find(|t| t.effect == "supply_line_loss")
        .unwrap();
    assert!(!drop.kept && drop.note.starts_with("dropped"), "{drop:?}");
    assert_eq!(drop.against, vec!["hysteresis"]);
    // the real effect was tested against the others and again alone, and kept
    let keep: Vec<_> = tests.iter().filter(|t| t.effect == "hysteresis").collect();
    assert!(keep.iter().all(|t| t.kept && t.significant), "{keep:#?}");
    assert!(keep.iter().any(|t| t.against.is_empty()), "{keep:#?}");
    assert!(m.fitted.set.get("R_q").is_none());
}

#[test]
fn a_fixed_effect_parameter_makes_the_effect_known_or_excluded() {
    let ds = flow(3, "hysteresis", |p| p.h = 4e-4);
    let mut fixed = BTreeMap::new();
    fixed.insert("h".to_string(), 4e-4);
    let d = run_diagnosis(&ds, &fixed);
    assert_eq!(d.known_effects, vec!["hysteresis"]);
    assert!(d.selected.is_empty(), "{}", d.verdict);
    fixed.insert("h".to_string(), 0.0);
    let d = run_diagnosis(&ds, &fixed);
    assert!(d.known_effects.is_empty());
    assert!(d.not_screened["hysteresis"].contains("null"));
}
