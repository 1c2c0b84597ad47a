//! Recovery on virtual-stand data with known truth: the project's own simulator plus seeded
//! Gaussian noise, fitted back.

use super::*;
use ehva_data::{Column, Device, DeviceKind, Edge3, Meta, Run, Table, TestKind};
use ehva_estimate::multistart::MultiStartOptions;
use ehva_estimate::rng::Rng;
use ehva_sim::EffectSet;
use std::collections::BTreeSet;

/// A 3-way no-load flow dataset (PA and AT at each supply pressure), input swept
/// -10 V .. 10 V .. -10 V in `rows` samples, measured `q_m3s` = truth + N(0, sigma).
fn flow_dataset(
    truth: &Params,
    pressures_mpa: &[f64],
    rows: usize,
    sigma: f64,
    seed: u64,
) -> Dataset {
    let mut device = Device::new(DeviceKind::ServovalveThreeWay);
    for s in ["R", "k_x", "i_0", "x_max"] {
        device.params.insert(s.into(), truth.get(s).unwrap());
    }
    let half = rows / 2;
    let u: Vec<f64> = (0..rows)
        .map(|i| {
            let f = if i <= half {
                i as f64 / half as f64
            } else {
                (rows - 1 - i) as f64 / (rows - 1 - half) as f64
            };
            -10.0 + 20.0 * f
        })
        .collect();
    let mut ds = Dataset {
        meta: Meta::new("virtual-flow"),
        device,
        runs: Vec::new(),
    };
    for edge in [Edge3::PA, Edge3::AT] {
        for &p in pressures_mpa {
            let table = Table::new()
                .with("u_V", u.clone())
                .with("q_m3s", vec![0.0; rows]);
            let mut run = Run::new(format!("{edge}_{p}MPa"), TestKind::NoLoadFlow, table);
            run.edge = Some(edge);
            run.conditions.insert("supply_pressure_Pa".into(), p * 1e6);
            run.conditions.insert("tank_pressure_Pa".into(), 0.0);
            ds.runs.push(run);
        }
    }
    measure(&mut ds, truth, EffectSet::NONE, &[("q_m3s", sigma)], seed);
    ds
}

/// Replaces the measured channels of every run by the model at `truth` plus noise.
fn measure(
    ds: &mut Dataset,
    truth: &Params,
    effects: EffectSet,
    sigmas: &[(&str, f64)],
    seed: u64,
) {
    let mut model = Model::new(truth.clone(), effects);
    model.sim.rtol = 1e-8;
    let preds = crate::runmodel::predict_dataset(&model, ds).expect("truth simulates");
    let mut rng = Rng::seed(seed);
    for (run, pred) in ds.runs.iter_mut().zip(&preds) {
        for &(ch, s) in sigmas {
            let Some(m) = pred.channel(ch) else { continue };
            let noisy: Vec<f64> = m.iter().map(|v| v + s * rng.normal()).collect();
            run.table.columns.retain(|c| c.name != ch);
            run.table.columns.push(Column::new(ch, noisy));
        }
    }
}

fn flow_truth() -> Params {
    Params {
        x0S: 2.2e-5,
        x0T: 1.1e-5,
        K_QS: 7.5e-4,
        K_QT: 6.6e-4,
        ..Params::default()
    }
}

fn quick(ds: &Dataset, free: &[&str], opts: &DataFitOptions) -> DatasetFit {
    let base = crate::runmodel::device_params(ds, &Params::default()).unwrap();
    let model = Model::new(base, EffectSet::NONE);
    let free: Vec<String> = free.iter().map(|s| s.to_string()).collect();
    let all: Vec<usize> = (0..ds.runs.len()).collect();
    let set = param_set(&model, ds, &free, &[], &all, &BTreeMap::new()).unwrap();
    fit_dataset(&model, ds, &set, &all, opts, &|_| {}).unwrap()
}

#[test]
fn flow_fit_recovers_laps_within_1um_and_coefficients_within_2_percent() {
    let truth = flow_truth();
    // bench-like: 2-6 MPa, 801 samples, 0.2 mL/s noise
    let ds = flow_dataset(&truth, &[2.0, 3.0, 4.0, 5.0, 6.0], 801, 2.0e-7, 42);
    let mut opts =
        DataFitOptions::for_dataset(&ds, &Model::new(Params::default(), EffectSet::NONE)).0;
    opts.fit.multistart = Some(MultiStartOptions {
        n_starts: 6,
        seed: 3,
        // every start to convergence (checked below), not screened
        polish: None,
        ..MultiStartOptions::default()
    });
    let fit = quick(&ds, &["x0S", "x0T", "K_QS", "K_QT"], &opts);
    let r = &fit.result;
    assert!(r.converged, "{}", r.status);
    for s in ["x0S", "x0T"] {
        let e = (r.parameters[s] - truth.get(s).unwrap()).abs();
        assert!(e < 1e-6, "{s}: error {e:e} m");
    }
    for s in ["K_QS", "K_QT"] {
        let t = truth.get(s).unwrap();
        let e = (r.parameters[s] - t).abs() / t;
        assert!(e < 0.02, "{s}: relative error {e}");
    }
    // the noise estimate from second differences is right, so s^2 ~ 1 and weighted RMS ~ 1
    assert!((r.s2 - 1.0).abs() < 0.1, "s2 {}", r.s2);
    // (the MAD of 800 second differences scatters by ~7 % per run: 25 % per run is 3.5 sd)
    let mut mean_sigma = 0.0;
    for (id, rr) in &fit.runs {
        let c = &rr.channels["q_m3s"];
        assert_eq!(c.sigma_method, SigmaMethod::SecondDifferences);
        assert!(
            (c.sigma / 2e-7 - 1.0).abs() < 0.25,
            "{id}: sigma {}",
            c.sigma
        );
        assert!((c.rms / 2e-7 - 1.0).abs() < 0.15, "{id}: rms {}", c.rms);
        assert!(rr.training && rr.error.is_none());
        mean_sigma += c.sigma / fit.runs.len() as f64;
    }
    assert!(
        (mean_sigma / 2e-7 - 1.0).abs() < 0.05,
        "mean sigma {mean_sigma}"
    );
    // multi-start: every start converges to the same minimum
    let ms = r.multistart.as_ref().unwrap();
    assert_eq!(ms.n_converged, 7);
    assert_eq!(ms.clusters.len(), 1, "{:?}", ms.clusters);
    // laps and coefficients of one edge correlate; the two edges are independent
    let c = &r.correlation;
    let idx = |s: &str| c.symbols.iter().position(|x| x == s).unwrap();
    assert!(c.matrix[idx("x0S")][idx("K_QS")].unwrap() > 0.5);
    assert!(c.matrix[idx("x0S")][idx("x0T")].unwrap().abs() < 0.05);
    assert!(r.flags.is_empty(), "{:?}", r.flags);
}

/// The coverage of the profile intervals: 40 seeded repeats of a small 2-6 MPa flow set
/// (3 pressures, 201 samples a run), 4 free parameters: at least 90 % of the 160 intervals
/// cover the truth, and at least 80 % per parameter.
#[test]
fn profile_intervals_cover_the_truth() {
    let truth = flow_truth();
    let free = ["x0S", "x0T", "K_QS", "K_QT"];
    let repeats = 40;
    let mut covered = BTreeMap::<&str, usize>::new();
    let opts = DataFitOptions::for_dataset(
        &flow_dataset(&truth, &[2.0], 11, 1e-7, 0),
        &Model::new(Params::default(), EffectSet::NONE),
    )
    .0;
    for seed in 0..repeats {
        let ds = flow_dataset(&truth, &[2.0, 4.0, 6.0], 201, 1.0e-6, 1000 + seed);
        let fit = quick(&ds, &free, &opts);
        assert!(fit.result.converged);
        for s in free {
            let [lo, hi] = fit.result.ci95[s];
            let (lo, hi) = (lo.expect("closed interval"), hi.expect("closed interval"));
            let t = truth.get(s).unwrap();
            if lo <= t && t <= hi {
                *covered.entry(s).or_default() += 1;
            }
        }
    }
    let total: usize = covered.values().sum();
    eprintln!("coverage {covered:?}");
    assert!(
        total * 10 >= 9 * 4 * repeats as usize,
        "covered {total} of {}: {covered:?}",
        4 * repeats
    );
    for s in free {
        assert!(
            covered.get(s).copied().unwrap_or(0) * 10 >= 8 * repeats as usize,
            "{s}: {covered:?}"
        );
    }
}

#[test]
fn default_free_sets_bounds_and_start_values() {
    let truth = flow_truth();
    let ds = flow_dataset(&truth, &[2.0], 21, 1e-7, 1);
    let none = BTreeSet::new();
    let f = free_symbols(&ds, None, EffectSet::NONE, &none).unwrap();
    assert_eq!(f, vec!["x0S", "x0T", "K_QS", "K_QT"]);
    // fixed by a file: dropped from the default; explicit free of a fixed symbol refused
    let fixed: BTreeSet<String> = ["K_QT".to_string()].into();
    let f = free_symbols(&ds, None, EffectSet::NONE, &fixed).unwrap();
    assert_eq!(f, vec!["x0S", "x0T", "K_QS"]);
    assert_eq!(
        free_symbols(&ds, Some(&["K_QT".into()]), EffectSet::NONE, &fixed),
        Err(SetupError::FreeAndFixed("K_QT".into()))
    );
    assert!(matches!(
        free_symbols(&ds, Some(&["nope".into()]), EffectSet::NONE, &none),
        Err(SetupError::UnknownSymbol(_))
    ));
    // effects add their parameters; the [device] symbols are never in the default
    let eff = EffectSet::NONE
        .with(ehva_sim::Effect::Hysteresis)
        .with(ehva_sim::Effect::ClearanceLeakage);
    let f = free_symbols(&ds, None, eff, &none).unwrap();
    assert_eq!(f, vec!["x0S", "x0T", "K_QS", "K_QT", "c_r", "h"]);
    // every parameter has bounds; a null (0) log parameter starts at the geometric midpoint
    let model = Model::new(Params::default(), eff);
    let set = param_set(&model, &ds, &f, &[], &[0, 1], &BTreeMap::new()).unwrap();
    let cr = set.get("c_r").unwrap();
    assert_eq!(cr.scale, ehva_estimate::Scale::Log);
    assert!((cr.value - (1e-7f64 * 2e-5).sqrt()).abs() < 1e-15);
    assert_eq!(set.get("x0S").unwrap().value, Params::default().x0S);
    for s in DEFAULT_BOUNDS {
        assert!(
            s.lower < s.upper && Params::is_symbol(s.symbol),
            "{}",
            s.symbol
        );
        assert!(
            s.scale == ehva_estimate::Scale::Linear || s.lower > 0.0,
            "{}",
            s.symbol
        );
        assert!(default_bounds(s.symbol).is_some());
    }
    // per-run copies
    let set = param_set(
        &model,
        &ds,
        &["x0S".into()],
        &["K_QS".into()],
        &[0, 1],
        &BTreeMap::new(),
    )
    .unwrap();
    assert_eq!(set.free_keys(), vec!["x0S", "K_QS@PA_2MPa", "K_QS@AT_2MPa"]);
    // a shared parameter a run sets itself is refused
    let mut lift = ds.clone();
    lift.runs[0]
        .conditions
        .insert("spring_preload_N".into(), 200.0);
    assert!(matches!(
        param_set(&model, &lift, &["F_0".into()], &[], &[0], &BTreeMap::new()),
        Err(SetupError::SetPerRun { .. })
    ));
    // nothing free
    let mut all_known = ds.clone();
    for s in ["x0S", "x0T", "K_QS", "K_QT"] {
        all_known.device.params.insert(s.into(), 1e-5);
    }
    assert!(matches!(
        free_symbols(&all_known, None, EffectSet::NONE, &none),
        Err(SetupError::NothingFree { .. })
    ));
}

#[test]
fn held_out_runs_are_predicted_and_per_run_parameters_fit_each_run() {
    let truth = flow_truth();
    let ds = flow_dataset(&truth, &[2.0, 4.0, 6.0], 201, 5e-7, 9);
    let base = crate::runmodel::device_params(&ds, &Params::default()).unwrap();
    let model = Model::new(base, EffectSet::NONE);
    let free: Vec<String> = ["x0S", "x0T", "K_QS", "K_QT"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    // leave out the 4 MPa runs (indices 1 and 4)
    let training = [0, 2, 3, 5];
    let set = param_set(&model, &ds, &free, &[], &training, &BTreeMap::new()).unwrap();
    let (opts, _) = DataFitOptions::for_dataset(&ds, &model);
    let fit = fit_dataset(&model, &ds, &set, &training, &opts, &|_| {}).unwrap();
    assert_eq!(
        fit.training,
        vec!["PA_2MPa", "PA_6MPa", "AT_2MPa", "AT_6MPa"]
    );
    assert_eq!(fit.result.n_data, 4 * 201);
    let held = &fit.runs["PA_4MPa"];
    assert!(!held.training);
    // the truth model generalises: held-out RMS at the noise level
    assert!(
        (held.channels["q_m3s"].rms / 5e-7 - 1.0).abs() < 0.25,
        "{}",
        held.channels["q_m3s"].rms
    );
    assert_eq!(held.channels["q_m3s"].residuals.len(), 201);
    // info criteria inputs
    assert_eq!(fit.info.k, 4);
    assert_eq!(fit.info.n, 804);
    assert!(fit.info.bic > fit.info.aic);
    // per-run K_QS: one per training PA run, each near the truth
    let set = param_set(
        &model,
        &ds,
        &["x0S".into()],
        &["K_QS".into()],
        &[0, 2],
        &BTreeMap::new(),
    )
    .unwrap();
    let fit = fit_dataset(&model, &ds, &set, &[0, 2], &opts, &|_| {}).unwrap();
    for k in ["K_QS@PA_2MPa", "K_QS@PA_6MPa"] {
        let v = fit.result.parameters[k];
        assert!((v / truth.K_QS - 1.0).abs() < 0.02, "{k} = {v}");
    }
}

#[test]
fn non_identifiable_parameters_are_flagged_not_given_errors() {
    // i_0 with both laps free is exactly confounded with them below the travel limit (setup
    // docs); at +-10 V the spool reaches x_max = 250 um, so the limit is moved out of reach
    let mut truth = flow_truth();
    truth.x_max = 1e-3;
    let ds = flow_dataset(&truth, &[2.0, 6.0], 201, 5e-7, 4);
    let (mut opts, _) =
        DataFitOptions::for_dataset(&ds, &Model::new(Params::default(), EffectSet::NONE));
    opts.fit.profile.enabled = false;
    let fit = quick(&ds, &["x0S", "x0T", "K_QS", "K_QT", "i_0"], &opts);
    let r = &fit.result;
    let sing: Vec<&Vec<String>> = r
        .flags
        .iter()
        .filter_map(|f| match f {
            ehva_estimate::fit::Flag::SingularDirection { symbols, .. } => Some(symbols),
            _ => None,
        })
        .collect();
    assert_eq!(sing.len(), 1, "{:?}", r.flags);
    for s in ["x0S", "x0T", "i_0"] {
        assert!(sing[0].contains(&s.to_string()), "{sing:?}");
        assert_eq!(r.stderr[s], None, "{s}");
        assert!(!r.detail(s).unwrap().identifiable);
    }
    assert!(
        fit.warnings.iter().any(|w| w.contains("non-identifiable")),
        "{:?}",
        fit.warnings
    );
    // a parameter with no influence on the data at all (a drive parameter on a flow set)
    let fit = quick(&ds, &["x0S", "K_QS", "C"], &opts);
    assert_eq!(fit.result.stderr["C"], None);
    assert!(!fit.result.detail("C").unwrap().identifiable);
    assert!(fit.result.stderr["x0S"].is_some());
}

#[test]
fn reweighting_uses_the_first_pass_residuals() {
    // data noise 4x what the sigma override claims: the second pass finds the real level
    let truth = flow_truth();
    let ds = flow_dataset(&truth, &[2.0, 6.0], 201, 8e-7, 5);
    let (mut opts, _) =
        DataFitOptions::for_dataset(&ds, &Model::new(Params::default(), EffectSet::NONE));
    opts.sigma.insert("q_m3s".into(), 2e-7);
    opts.fit.profile.enabled = false;
    let one = quick(&ds, &["x0S", "x0T", "K_QS", "K_QT"], &opts);
    assert!(
        (one.result.s2 / 16.0 - 1.0).abs() < 0.25,
        "{}",
        one.result.s2
    );
    opts.reweight = true;
    let two = quick(&ds, &["x0S", "x0T", "K_QS", "K_QT"], &opts);
    assert_eq!(two.passes, 2);
    assert!((two.result.s2 - 1.0).abs() < 0.1, "{}", two.result.s2);
    for rr in two.runs.values() {
        let c = &rr.channels["q_m3s"];
        assert_eq!(c.sigma_method, SigmaMethod::Residuals);
        assert!((c.sigma / 8e-7 - 1.0).abs() < 0.2, "{}", c.sigma);
    }
    // same estimate either way (weights only rescale equal-noise runs here)
    for s in ["x0S", "K_QS"] {
        let (a, b) = (one.result.parameters[s], two.result.parameters[s]);
        assert!((a - b).abs() <= 1e-3 * a.abs(), "{s}: {a} {b}");
    }
}

#[test]
fn outputs_carry_what_the_cli_promises() {
    let truth = flow_truth();
    let ds = flow_dataset(&truth, &[2.0, 6.0], 101, 5e-7, 6);
    let (opts, _) =
        DataFitOptions::for_dataset(&ds, &Model::new(Params::default(), EffectSet::NONE));
    let fit = quick(&ds, &["x0S", "K_QS"], &opts);
    let fixed: BTreeMap<String, f64> =
        [("K_QT".to_string(), 6.6e-4), ("x0T".to_string(), 1.1e-5)].into();
    let text = output::param_toml(&fit, &fixed, "fitted by a test\nsecond line");
    let t: toml::Table = text.parse().expect("valid TOML");
    for s in ["x0S", "K_QS", "K_QT", "x0T"] {
        assert!(t[s].as_float().is_some(), "{s} in\n{text}");
    }
    assert_eq!(t["x0S"].as_float().unwrap(), fit.result.parameters["x0S"]);
    assert_eq!(t["K_QT"].as_float().unwrap(), 6.6e-4);
    assert!(t["stderr"]["x0S"].as_float().unwrap() > 0.0);
    assert_eq!(t["ci95"]["K_QS"].as_array().unwrap().len(), 2);
    assert!(
        t.get("stderr").unwrap().get("K_QT").is_none(),
        "fixed values have no error"
    );
    let j = serde_json::to_value(output::fit_json(&fit, &fixed)).unwrap();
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
        assert!(j.get(k).is_some(), "{k}");
    }
    assert!(j["runs"]["PA_2MPa"]["rms"]["q_m3s"].as_f64().unwrap() > 0.0);
    assert_eq!(j["parameters"]["K_QT"].as_f64().unwrap(), 6.6e-4);
    let report = output::report_text(&fit, &fixed);
    for w in [
        "x0S",
        "K_QS",
        "95 %",
        "PA_2MPa",
        "q_m3s",
        "cost",
        "correlations",
    ] {
        assert!(report.contains(w), "{w} missing in\n{report}");
    }
}

/// Lift traces like bench-lift's (50 kHz, 0 -> 10 V at 2 ms -> `u_close` at 14 ms).
fn lift_dataset(truth: &Params, runs: &[(&str, f64, f64)], len_s: f64, seed: u64) -> Dataset {
    let mut device = Device::new(DeviceKind::ValveDrive);
    for s in [
        "R", "L", "k_x", "i_0", "x_max", "w_v", "z_v", "A", "m_p", "m_v", "k", "y_pmax", "D_vs",
        "K_QS", "K_QT", "x0S", "x0T",
    ] {
        device.params.insert(s.into(), truth.get(s).unwrap());
    }
    let n = (len_s / 2e-5).round() as usize;
    let t: Vec<f64> = (0..=n).map(|k| k as f64 * 2e-5).collect();
    let mut ds = Dataset {
        meta: Meta::new("virtual-lift"),
        device,
        runs: Vec::new(),
    };
    for &(id, supply_mpa, u_close) in runs {
        let u: Vec<f64> = t
            .iter()
            .map(|&ti| {
                if ti < 0.002 {
                    0.0
                } else if ti < 0.014 {
                    10.0
                } else {
                    u_close
                }
            })
            .collect();
        let table = Table::new()
            .with("t_s", t.clone())
            .with("u_V", u)
            .with("y_m", vec![0.0; t.len()])
            .with("pA_Pa", vec![0.0; t.len()]);
        let mut run = Run::new(id, TestKind::LiftTrace, table);
        run.conditions
            .insert("supply_pressure_Pa".into(), supply_mpa * 1e6);
        run.conditions.insert("tank_pressure_Pa".into(), 0.0);
        run.conditions.insert("spring_preload_N".into(), truth.F_0);
        ds.runs.push(run);
    }
    measure(
        &mut ds,
        truth,
        EffectSet::NONE,
        &[("y_m", 3e-6), ("pA_Pa", 3e4)],
        seed,
    );
    ds
}

/// Lift-trace recovery: two runs (10 MPa full return opening, 8 MPa return at the overlap),
/// truth = defaults with other friction, leakage and dead volume; fit C, F_t, k_v, V0 from
/// 30 % off, six seeded noise draws. Every estimate lies within 3.5 standard errors of the
/// truth (a 99.95 % level), at least 20 of the 24 profile intervals cover it, and the weighted
/// residuals are white (s^2 near 1, residual RMS at the noise level).
#[test]
fn lift_fit_recovers_drive_parameters() {
    let truth = Params {
        C: 35.0,
        F_t: 12.0,
        k_v: 3.0e-12,
        V0: 4.0e-6,
        ..Params::default()
    };
    let free: Vec<String> = ["C", "F_t", "k_v", "V0"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let mut covered = 0;
    let seeds = 1..=6u64;
    let n_intervals = 4 * seeds.clone().count();
    for seed in seeds {
        let ds = lift_dataset(
            &truth,
            &[("p10_B", 10.0, -10.0), ("p08_A", 8.0, -1.2)],
            0.06,
            seed,
        );
        let mut start = crate::runmodel::device_params(&ds, &Params::default()).unwrap();
        start.C = 1.3 * truth.C;
        start.F_t = 0.7 * truth.F_t;
        start.k_v = 1.3 * truth.k_v;
        start.V0 = 0.7 * truth.V0;
        let model = Model::new(start, EffectSet::NONE);
        let set = param_set(&model, &ds, &free, &[], &[0, 1], &BTreeMap::new()).unwrap();
        let (opts, model) = DataFitOptions::for_dataset(&ds, &model);
        assert_eq!(model.sim.rtol, LIFT_FIT_RTOL);
        let fit = fit_dataset(&model, &ds, &set, &[0, 1], &opts, &|_| {}).unwrap();
        let r = &fit.result;
        assert!(r.converged, "{}", r.status);
        assert!((r.s2 - 1.0).abs() < 0.1, "s2 {}", r.s2);
        for s in &free {
            let t = truth.get(s).unwrap();
            let v = r.parameters[s];
            let se = r.stderr[s].expect("identifiable");
            assert!(
                (v - t).abs() < 3.5 * se,
                "seed {seed} {s}: {v:e} vs truth {t:e}, se {se:e}"
            );
            let [lo, hi] = r.ci95[s];
            let (lo, hi) = (lo.expect("closed"), hi.expect("closed"));
            if lo <= t && t <= hi {
                covered += 1;
            }
            eprintln!(
                "seed {seed} {s}: {v:.4e} (truth {t:.4e}) se {se:.2e} ci [{lo:.4e}, {hi:.4e}]"
            );
        }
        for rr in fit.runs.values() {
            assert!((rr.channels["y_m"].rms / 3e-6 - 1.0).abs() < 0.1);
            assert!((rr.channels["pA_Pa"].rms / 3e4 - 1.0).abs() < 0.1);
        }
    }
    // 95 % intervals: expected 22.8 of 24; fewer than 20 has a probability of about 3 %
    assert!(
        covered >= 20,
        "{covered} of {n_intervals} intervals cover the truth"
    );
}

/// The one dataset problem: a fit's (`DatasetProblem::new`) and a diagnosis' options lay out
/// and evaluate an undecimated static dataset identically; decimation takes every k-th row
/// of the data while the weights stay those of every row.
#[test]
fn fit_and_diagnosis_options_share_layout_residuals_and_weights() {
    let truth = flow_truth();
    let ds = flow_dataset(&truth, &[2.0, 4.0], 201, 2.0e-7, 9);
    let base = crate::runmodel::device_params(&ds, &Params::default()).unwrap();
    let model = Model::new(base, EffectSet::NONE);
    let free: Vec<String> = ["x0S", "K_QS"].iter().map(|s| s.to_string()).collect();
    let all: Vec<usize> = (0..ds.runs.len()).collect();
    let set = param_set(&model, &ds, &free, &[], &all, &BTreeMap::new()).unwrap();
    let weights = data_weights(&ds, &all, &BTreeMap::new()).unwrap();
    // runs are taken in dataset order, once each
    let fit = DatasetProblem::new(&model, &ds, &set, &[3, 1, 0, 2, 1], &weights).unwrap();
    assert_eq!(fit.runs(), &[0, 1, 2, 3]);
    assert!(fit
        .data()
        .fit_runs
        .iter()
        .all(|r| matches!(r, std::borrow::Cow::Borrowed(_))));
    let diag = ProblemData::new(
        &ds,
        model.clone(),
        weights.clone(),
        ProblemOptions::diagnosis(1000),
    );
    let lay = diag.layout(&all).unwrap();
    assert_eq!(lay.n, fit.n_residuals());
    assert_eq!(lay.blocks, fit.blocks());
    assert_eq!(lay.blocks[1].name, format!("{}/q_m3s", ds.runs[1].id));
    let theta = vec![1.5e-5, 8e-4];
    let mut r_fit = vec![0.0; fit.n_residuals()];
    fit.residuals(&theta, &mut r_fit).unwrap();
    let r_diag = diag.residuals(&lay, EffectSet::NONE, &set, &theta).unwrap();
    assert_eq!(r_fit, r_diag);
    assert_eq!(lay.n_eff(&r_diag), fit.layout().n_eff(&r_fit));
    assert!(lay.n_eff(&r_diag) <= lay.n as f64);
    // a subset in the order given
    let sub = diag.layout(&[2, 0]).unwrap();
    assert_eq!(sub.runs, vec![2, 0]);
    assert_eq!(sub.starts, vec![0, 201]);
    assert_eq!(
        sub.slots[1][0].y,
        ds.runs[0].table.get("q_m3s").unwrap().to_vec()
    );

    // decimated: every 3rd row of 201 (ceil(201 / 70) = 3), weights from every row
    let dec = ProblemData::new(
        &ds,
        model.clone(),
        weights.clone(),
        ProblemOptions::diagnosis(70),
    );
    assert_eq!(dec.decimation, vec![3; 4]);
    assert_eq!(dec.fit_runs[0].table.n_rows(), 67);
    let lay = dec.layout(&[0]).unwrap();
    let q = ds.runs[0].table.get("q_m3s").unwrap();
    let every_third: Vec<f64> = q.iter().step_by(3).copied().collect();
    assert_eq!(lay.slots[0][0].y, every_third);
    assert_eq!(
        lay.slots[0][0].sigma,
        weights.get(&ds.runs[0].id, "q_m3s").unwrap().sigma
    );
    // predictions on every row when asked
    let full = dec
        .predict_run(EffectSet::NONE, &set, &theta, 0, true)
        .unwrap();
    assert_eq!(full.channel("q_m3s").unwrap().len(), 201);
    let short = dec
        .predict_run(EffectSet::NONE, &set, &theta, 0, false)
        .unwrap();
    assert_eq!(short.channel("q_m3s").unwrap().len(), 67);

    // a channel without a weight is bad input naming run and channel
    let mut w = weights.clone();
    w.channels.remove(&ds.runs[2].id);
    let err = DatasetProblem::new(&model, &ds, &set, &all, &w)
        .err()
        .unwrap();
    assert_eq!(
        err.to_string(),
        format!("run `{}`: no weight for channel `q_m3s`", ds.runs[2].id)
    );
    assert!(DatasetProblem::new(&model, &ds, &set, &[], &weights).is_err());
    assert!(DatasetProblem::new(&model, &ds, &set, &[7], &weights).is_err());
}

/// Parameter mapping: shared free values, then the run's own settings, then its per-run
/// values; the initial-pressure nuisance is no model parameter.
#[test]
fn parameters_apply_shared_values_then_run_settings_then_per_run_values() {
    use ehva_estimate::params::ParamSpec;
    let truth = flow_truth();
    let mut ds = flow_dataset(&truth, &[2.0], 21, 2.0e-7, 1);
    ds.runs[0]
        .conditions
        .insert("spring_preload_N".into(), 150.0);
    let id0 = ds.runs[0].id.clone();
    let id1 = ds.runs[1].id.clone();
    let set = ParamSet::new(vec![
        ParamSpec::bounded("F_0", 100.0, 0.0, 2000.0),
        ParamSpec::bounded("C", 10.0, 0.0, 1000.0),
        ParamSpec::bounded("C", 20.0, 0.0, 1000.0).in_group(&id0),
        ParamSpec::bounded("F_t", 30.0, 0.0, 300.0).in_group(&id1),
        ParamSpec::bounded(INITIAL_PRESSURE, 1e5, 0.0, 2e5).in_group(&id0),
    ])
    .unwrap();
    let theta = set.free_values();
    let base = Params::default();
    let p0 = params_at(&base, &ds.runs[0], &set, &theta).unwrap();
    // the run's preload overrides the shared F_0; its own C overrides the shared one
    assert_eq!(p0.F_0, 150.0);
    assert_eq!(p0.C, 20.0);
    assert_eq!(p0.F_t, base.F_t);
    let p1 = params_at(&base, &ds.runs[1], &set, &theta).unwrap();
    assert_eq!(p1.F_0, 100.0);
    assert_eq!(p1.C, 10.0);
    assert_eq!(p1.F_t, 30.0);
}

/// Lift traces: a diagnosis writes the rest mean into the fitting copy's first row and starts
/// from it; a fit leaves the run alone and the simulation reads the rest mean itself. The
/// residuals agree to the bit, and compare with the recorded first sample in both.
#[test]
fn settled_initial_pressure_starts_lift_traces_where_a_fit_does() {
    let truth = Params::default();
    let ds = lift_dataset(&truth, &[("p10", 10.0, -10.0)], 0.02, 3);
    let model = Model::new(
        crate::runmodel::device_params(&ds, &Params::default()).unwrap(),
        EffectSet::NONE,
    );
    let all = vec![0];
    let set = param_set(&model, &ds, &["C".to_string()], &[], &all, &BTreeMap::new()).unwrap();
    let weights = data_weights(&ds, &all, &BTreeMap::new()).unwrap();
    let fit = DatasetProblem::new(&model, &ds, &set, &all, &weights).unwrap();
    assert_eq!(fit.data().rest_rows, vec![0]);
    let diag = ProblemData::new(
        &ds,
        model.clone(),
        weights.clone(),
        ProblemOptions::diagnosis(10),
    );
    // never decimated; 2 ms at rest at 50 kHz
    assert_eq!(diag.decimation, vec![1]);
    assert_eq!(diag.rest_rows, vec![100]);
    let pa = ds.runs[0].table.get("pA_Pa").unwrap();
    let mean = pa[..100].iter().sum::<f64>() / 100.0;
    assert_eq!(diag.initial_pressure(0), Some(mean));
    assert_eq!(fit.data().initial_pressure(0), Some(pa[0]));
    let lay = diag.layout(&all).unwrap();
    let theta = set.free_values();
    let r_diag = diag.residuals(&lay, EffectSet::NONE, &set, &theta).unwrap();
    let mut r_fit = vec![0.0; fit.n_residuals()];
    fit.residuals(&theta, &mut r_fit).unwrap();
    assert_eq!(r_fit, r_diag);
    let y_pa = &lay.slots[0]
        .iter()
        .find(|s| s.channel == "pA_Pa")
        .unwrap()
        .y;
    assert_eq!(y_pa[0], pa[0]);
    // the nuisance starts at the settled value
    let specs = diag.initial_pressure_specs();
    assert_eq!(specs.len(), 1);
    assert_eq!(specs[0].value, mean);
}

/// Per-run effects: a diagnosis drops `sensor_lag` on an untimed static run; a fit keeps the
/// model's effects on every run (and a run that cannot carry one fails to simulate).
#[test]
fn per_run_effects_only_with_the_option() {
    let ds = flow_dataset(&flow_truth(), &[2.0], 21, 2.0e-7, 1);
    let model = Model::new(Params::default(), EffectSet::NONE);
    let w = Weights::default();
    let fit = ProblemData::new(&ds, model.clone(), w.clone(), ProblemOptions::FIT);
    let diag = ProblemData::new(&ds, model, w, ProblemOptions::diagnosis(100));
    let lag = EffectSet::NONE.with(ehva_sim::Effect::SensorLag);
    assert_eq!(fit.run_effects(lag, 0), lag);
    assert_eq!(diag.run_effects(lag, 0), EffectSet::NONE);
    let hyst = EffectSet::NONE.with(ehva_sim::Effect::Hysteresis);
    assert_eq!(diag.run_effects(hyst, 0), hyst);
}

/// Issue 13: the lift fit with the Jacobian from forward sensitivities (the default) lands on
/// the finite-difference fit's estimate within 0.1 of its standard errors, with its standard
/// errors within 2 %, and takes far fewer simulations (so the sensitivity path is the one
/// taken). Two runs with every kind of event (seating, piston stop, separation, rejoin).
#[test]
fn lift_fit_with_sensitivities_agrees_with_finite_differences() {
    let truth = Params {
        C: 35.0,
        F_t: 12.0,
        k_v: 3.0e-12,
        V0: 4.0e-6,
        ..Params::default()
    };
    let ds = lift_dataset(
        &truth,
        &[("p10_B", 10.0, -10.0), ("p08_A", 8.0, -1.2)],
        0.04,
        11,
    );
    let mut start = crate::runmodel::device_params(&ds, &Params::default()).unwrap();
    start.C = 1.3 * truth.C;
    start.F_t = 0.7 * truth.F_t;
    start.k_v = 1.3 * truth.k_v;
    start.V0 = 0.7 * truth.V0;
    let model = Model::new(start, EffectSet::NONE);
    let free: Vec<String> = ["C", "F_t", "k_v", "V0", "E"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let set = param_set(&model, &ds, &free, &[], &[0, 1], &BTreeMap::new()).unwrap();
    let (mut opts, model) = DataFitOptions::for_dataset(&ds, &model);
    opts.fit.profile.enabled = false;
    assert!(opts.fit.lm.fd.analytic);
    let sens = fit_dataset(&model, &ds, &set, &[0, 1], &opts, &|_| {}).unwrap();
    opts.fit.lm.fd.analytic = false;
    let fd = fit_dataset(&model, &ds, &set, &[0, 1], &opts, &|_| {}).unwrap();
    let (a, b) = (&sens.result, &fd.result);
    assert!(a.converged && b.converged, "{} / {}", a.status, b.status);
    for s in &free {
        let se = b.stderr[s].expect("identifiable");
        let d = (a.parameters[s] - b.parameters[s]) / se;
        let se_ratio = a.stderr[s].unwrap() / se;
        eprintln!(
            "{s}: {:e} vs {:e}: {d:.4} se; se ratio {se_ratio:.4}",
            a.parameters[s], b.parameters[s]
        );
        assert!(d.abs() < 0.1, "{s}: {d} standard errors apart");
        assert!((se_ratio - 1.0).abs() < 0.02, "{s}: se ratio {se_ratio}");
    }
    eprintln!(
        "evaluations: {} (sensitivities) vs {} (FD)",
        a.evaluations, b.evaluations
    );
    assert!(2 * a.evaluations < b.evaluations);
}
