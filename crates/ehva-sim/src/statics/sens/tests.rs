//! The sensitivities against central differences of [`simulate_static`] (the oracle), on
//! every static test of both valves, for the edge parameters, the spool gain, the travel
//! limit, and each static effect's parameters with that effect alone on.
//!
//! Tolerance: per parameter, `|s - fd| <= 1e-5 * max_k |fd_k| + noise` on every row, `noise`
//! the oracle's own round-off: the row solvers' tolerance on the output (4 eps for the node
//! solves, 1e-12 with the supply and flow-force roots) over its step. The oracle's error is
//! that, about 1e-7 of the scale at its relative step 1e-5, plus a truncation of
//! step^2 = 1e-10; the
//! sensitivities' differences of the explicit residual (relative step 1e-7 of pressure and
//! travel scales, 1e-6 of the parameters) err by about 1e-8. A missing or wrong term of the
//! chain (a branch, the current's derivative, the sensor's) is an error of order 1 of the
//! scale on the rows it touches, four decades above the tolerance.

use super::*;
use crate::effects::Target;
use crate::statics::{Edge3, StaticTest, ValveKind};

const FOUR_WAY_EDGES: [&str; 8] = [
    "K_PA", "K_AT", "K_PB", "K_BT", "x_PA", "x_AT", "x_PB", "x_BT",
];
const THREE_WAY_EDGES: [&str; 4] = ["K_QS", "K_QT", "x0S", "x0T"];
const SPOOL: [&str; 3] = ["k_x", "i_0", "x_max"];

/// The real-like valve of the stand tests (rated +-25 mA, saturation at 30 mA) with the 3-way
/// edges, and every effect parameter off its null (active only with its effect).
fn params() -> Params {
    Params {
        K_QS: 3.4e-4,
        K_QT: 3.2e-4,
        x0S: 1.5e-6,
        x0T: -1.0e-6,
        c_r: 3.0e-6,
        p_c0: 1.0e5,
        kappa: 1.0e-8,
        R_q: 2.0e14,
        h: 2.0e-4,
        tau_m: 0.05,
        G_p: 2.3e-9,
        ..crate::statics::tests::real_like()
    }
}

/// The parameters of each static effect.
fn effect_params(e: Effect) -> &'static [&'static str] {
    match e {
        Effect::LaminarTransition => &["p_c0"],
        Effect::ClearanceLeakage => &["c_r"],
        Effect::FlowForce => &["kappa"],
        Effect::SupplyLineLoss => &["R_q"],
        Effect::PilotFlow => &["G_p"],
        Effect::Hysteresis => &["h"],
        Effect::SensorLag => &["tau_m"],
        _ => &[],
    }
}

/// The oracle's step: 1e-5 of the value or of a floor for parameters near zero.
fn oracle_step(sym: &str, v: f64) -> f64 {
    let floor = match sym {
        s if s.starts_with("x_") || s.starts_with("x0") || s == "c_r" => 1e-5,
        "i_0" | "h" => 1e-3,
        "kappa" => 1e-9,
        "R_q" => 1e12,
        "G_p" => 1e-10,
        "p_c0" => 1e5,
        "tau_m" => 1e-2,
        _ => 0.0,
    };
    1e-5 * v.abs().max(floor)
}

/// Current sweep up and down through saturation (+-35 mA), then a fine sweep across the null
/// where the edges open and close (the laps are 0.5-2 um, 50-200 uA of current): rows off
/// every lap transition by more than the oracle's steps.
fn currents() -> Vec<f64> {
    let mut i: Vec<f64> = (0..=120)
        .map(|k| -0.035137 + 0.070291 * (60 - (k as i64 - 60).abs()) as f64 / 60.0)
        .collect();
    i.extend((0..=80).map(|k| -8.03e-4 + 2.0e-5 * k as f64));
    i
}

struct Case<'a> {
    valve: ValveKind,
    test: StaticTest,
    input: &'a [f64],
    dp: Option<&'a [f64]>,
}

impl Case<'_> {
    /// The static test of `case`'s valve with a current sweep.
    fn sweep(valve: ValveKind, test: StaticTest, input: &[f64]) -> Case<'_> {
        Case {
            valve,
            test,
            input,
            dp: None,
        }
    }
}

/// Checks every parameter of `wrt` on `case` with `effects`; returns the worst error in
/// units of each parameter's scale.
fn check(p: &Params, effects: EffectSet, case: &Case, wrt: &[&str], t: &[f64]) -> f64 {
    check_model(p, ServovalveModel::Reduced, false, effects, case, wrt, t)
}

/// [`check`] with the servovalve `model`, the input a coil voltage where `voltage`.
fn check_model(
    p: &Params,
    model: ServovalveModel,
    voltage: bool,
    effects: EffectSet,
    case: &Case,
    wrt: &[&str],
    t: &[f64],
) -> f64 {
    let run = StaticRun {
        valve: case.valve,
        test: case.test,
        supply_pressure_pa: 2.0684e7,
        tank_pressure_pa: 0.0,
        input: if voltage {
            Input::Voltage(case.input)
        } else {
            Input::Current(case.input)
        },
        dp_pa: case.dp,
        t_s: Some(&t[..case.dp.map_or(case.input.len(), <[f64]>::len)]),
    };
    let (out, sens) = simulate_static_with_sensitivities(p, model, effects, &run, wrt).unwrap();
    assert_eq!(out, simulate_static(p, model, effects, &run).unwrap());
    let mut worst = 0.0_f64;
    for (sym, s) in wrt.iter().zip(&sens) {
        let v = p.get(sym).unwrap();
        let h = oracle_step(sym, v);
        let at = |x: f64| {
            let mut q = p.clone();
            q.set(sym, x).unwrap();
            simulate_static(&q, model, effects, &run)
                .unwrap()
                .measured()
                .to_vec()
        };
        let (up, down) = (at(v + h), at(v - h));
        let fd: Vec<f64> = up
            .iter()
            .zip(&down)
            .map(|(a, b)| (a - b) / (2.0 * h))
            .collect();
        let scale = fd.iter().fold(0.0_f64, |m, d| m.max(d.abs()));
        // the oracle's own noise: the row solvers' tolerance on the output over its step
        // (4 eps for the node solves alone, 1e-12 for the supply and flow-force roots)
        let iterated = effects.has(Effect::SupplyLineLoss) || effects.has(Effect::FlowForce);
        let solver = if iterated { 1e-12 } else { 64.0 * f64::EPSILON };
        let y_scale = out.measured().iter().fold(0.0_f64, |m, y| m.max(y.abs()));
        let noise = solver * y_scale / h;
        for k in 0..fd.len() {
            let err = ((s[k] - fd[k]).abs() - noise).max(0.0) / scale.max(f64::MIN_POSITIVE);
            let ctx = format!(
                "{:?} {} {effects:?} d/d{sym} row {k} (i {:?}): {} vs fd {} (scale {scale:e})",
                case.valve,
                case.test.name(),
                case.input.get(k),
                s[k],
                fd[k]
            );
            assert!(s[k].is_finite(), "{ctx}");
            if scale == 0.0 {
                assert!(s[k].abs() <= noise, "{ctx}");
                continue;
            }
            assert!(err <= 1e-5, "{ctx}: error {err:e} of the scale");
            worst = worst.max(err);
        }
    }
    worst
}

/// Every static test of `valve`, baseline and each static effect alone.
fn check_valve(valve: ValveKind, edges: &[&str]) {
    let p = params();
    let i = currents();
    let dp: Vec<f64> = (0..=100)
        .map(|k| 3.0e5 + 2.0e7 * k as f64 / 100.0)
        .collect();
    let t: Vec<f64> = (0..i.len().max(dp.len()))
        .map(|k| 0.01 * k as f64)
        .collect();
    let (pos, neg) = ([0.02], [-0.015]);
    let mut cases = vec![
        (StaticTest::InternalLeakage, &i[..], None),
        (StaticTest::PressureFlow, &pos[..], Some(&dp[..])),
        (StaticTest::PressureFlow, &neg[..], Some(&dp[..])),
    ];
    match valve {
        ValveKind::ThreeWay => {
            for edge in [Edge3::PA, Edge3::AT] {
                let test = StaticTest::NoLoadFlow { edge: Some(edge) };
                cases.push((test, &i[..], None));
            }
        }
        ValveKind::FourWay => {
            cases.push((StaticTest::NoLoadFlow { edge: None }, &i[..], None));
            cases.push((StaticTest::BlockedLoadPressure, &i[..], None));
        }
    }
    let mut sets = vec![(EffectSet::NONE, &[][..])];
    for e in Effect::ALL {
        if e.acts_on(Target::StaticStand) {
            sets.push((EffectSet::NONE.with(e), effect_params(e)));
        }
    }
    let mut worst = 0.0_f64;
    for (test, input, dp) in cases {
        let case = Case {
            valve,
            test,
            input,
            dp,
        };
        for (effects, own) in &sets {
            let wrt: Vec<&str> = edges
                .iter()
                .chain(&SPOOL)
                .chain(own.iter())
                .copied()
                .collect();
            worst = worst.max(check(&p, *effects, &case, &wrt, &t));
        }
    }
    eprintln!("{valve:?}: worst error {worst:e} of the scale");
}

#[test]
fn three_way_sensitivities_match_finite_differences_of_every_test_and_effect() {
    check_valve(ValveKind::ThreeWay, &THREE_WAY_EDGES);
}

#[test]
fn four_way_sensitivities_match_finite_differences_of_every_test_and_effect() {
    check_valve(ValveKind::FourWay, &FOUR_WAY_EDGES);
}

#[test]
fn an_undefined_pressure_moves_with_the_midpoint_of_its_bracket() {
    // B overlapped on both edges (closed across the null: p_B is the midpoint of
    // [p_T, p_Sv]), A underlapped so the null leaks and the supply line drops p_Sv: the
    // blocked-load pressure's derivative then carries -1/2 dp_Sv/dtheta from B.
    let p = Params {
        x_PA: -3.0e-6,
        x_AT: -3.0e-6,
        x_PB: 2.0e-6,
        x_BT: 2.0e-6,
        i_0: 0.0,
        R_q: 1.0e17,
        ..params()
    };
    let i: Vec<f64> = (0..=40).map(|k| -1.53e-4 + 0.77e-5 * k as f64).collect();
    let t: Vec<f64> = (0..i.len()).map(|k| 0.01 * k as f64).collect();
    let case = Case {
        valve: ValveKind::FourWay,
        test: StaticTest::BlockedLoadPressure,
        input: &i,
        dp: None,
    };
    let effects = EffectSet::NONE.with(Effect::SupplyLineLoss);
    let wrt: Vec<&str> = FOUR_WAY_EDGES
        .iter()
        .chain(&["R_q", "k_x"])
        .copied()
        .collect();
    check(&p, effects, &case, &wrt, &t);
    // the rows are the midpoint rows, and the line does load the supply there
    let run = StaticRun {
        valve: ValveKind::FourWay,
        test: StaticTest::BlockedLoadPressure,
        supply_pressure_pa: 2.0684e7,
        tank_pressure_pa: 0.0,
        input: Input::Current(&i),
        dp_pa: None,
        t_s: None,
    };
    let out = simulate_static(&p, ServovalveModel::Reduced, effects, &run).unwrap();
    let (pb, pv) = (out.pb_pa.unwrap(), out.ps_valve_pa);
    assert!(pb.iter().zip(&pv).all(|(b, v)| *b == 0.5 * v), "{pb:?}");
    assert!(pv.iter().all(|v| *v < 0.99 * 2.0684e7), "{pv:?}");
}

#[test]
fn the_two_stage_spool_and_a_voltage_input_are_differentiated_too() {
    // MODEL.md 1.3: the two-stage spool's own parameters, its intrinsic flow-force stiffness
    // (d_s) loading the blocked ports, and the coil resistance R of a voltage input (1.1)
    let p = Params {
        x_PA: 1.0e-6,
        x_AT: -0.5e-6,
        c_r: 3.0e-6,
        h: 2.0e-4,
        ..Params::default()
    };
    let gain = crate::servovalve::two_stage_gain(&p);
    // +-1.2 x the current that saturates the travel, then across the null
    let i_sat = p.x_max / gain;
    let mut i: Vec<f64> = (0..=60)
        .map(|k| i_sat * (-1.2137 + 2.4291 * (30 - (k as i64 - 30).abs()) as f64 / 30.0))
        .collect();
    i.extend((0..=40).map(|k| i_sat * (-0.0213 + 1.07e-3 * k as f64)));
    let u: Vec<f64> = i.iter().map(|a| a * p.R).collect();
    let t: Vec<f64> = (0..i.len()).map(|k| 0.01 * k as f64).collect();
    let wrt = [
        "k_i", "k_s", "l_s", "k_phi", "d_s", "i_0", "x_max", "x_PA", "K_AT", "R", "h", "c_r",
    ];
    let effects = EffectSet::NONE
        .with(Effect::Hysteresis)
        .with(Effect::ClearanceLeakage);
    for test in [
        StaticTest::BlockedLoadPressure,
        StaticTest::InternalLeakage,
        StaticTest::NoLoadFlow { edge: None },
    ] {
        let case = Case::sweep(ValveKind::FourWay, test, &u);
        check_model(
            &p,
            ServovalveModel::TwoStage,
            true,
            effects,
            &case,
            &wrt,
            &t,
        );
    }
}

#[test]
fn sensitivities_from_a_given_nominal_solution_are_the_same_and_refuse_another_run_s() {
    let p = params();
    let i = currents();
    fn run(input: &[f64]) -> StaticRun<'_> {
        StaticRun {
            valve: ValveKind::FourWay,
            test: StaticTest::InternalLeakage,
            supply_pressure_pa: 2.0546e7,
            tank_pressure_pa: 0.0,
            input: Input::Current(input),
            dp_pa: None,
            t_s: None,
        }
    }
    let i = &i[..];
    let (model, effects) = (
        ServovalveModel::Reduced,
        EffectSet::NONE.with(Effect::FlowForce),
    );
    let wrt = ["K_PA", "x_PA", "kappa"];
    let (out, d) = simulate_static_with_sensitivities(&p, model, effects, &run(i), &wrt).unwrap();
    let again = static_sensitivities(&p, model, effects, &run(i), &out, &wrt).unwrap();
    assert_eq!(d, again);
    let e = static_sensitivities(&p, model, effects, &run(&i[1..]), &out, &wrt).unwrap_err();
    assert!(e.to_string().contains("nominal solution"), "{e}");
    let e = static_sensitivities(&p, model, effects, &run(i), &out, &["K_XY"]).unwrap_err();
    assert!(e.to_string().contains("K_XY"), "{e}");
}
