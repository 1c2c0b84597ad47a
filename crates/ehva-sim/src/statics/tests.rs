use super::*;
use crate::edges::EdgeLaw;
use crate::effects::Target;
use crate::servovalve::{clamp_travel, steady_spool};

const MPA: f64 = 1.0e6;

fn linspace(a: f64, b: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| a + (b - a) * k as f64 / (n - 1) as f64)
        .collect()
}

/// Up-and-down sweep a -> b -> a with `n` points (n odd).
fn updown(a: f64, b: f64, n: usize) -> Vec<f64> {
    let h = n / 2;
    (0..n)
        .map(|k| a + (b - a) * (h - k.abs_diff(h)) as f64 / h as f64)
        .collect()
}

fn run<'a>(
    valve: ValveKind,
    test: StaticTest,
    ps: f64,
    input: Input<'a>,
    dp: Option<&'a [f64]>,
    t: Option<&'a [f64]>,
) -> StaticRun<'a> {
    StaticRun {
        valve,
        test,
        supply_pressure_pa: ps,
        tank_pressure_pa: 0.0,
        input,
        dp_pa: dp,
        t_s: t,
    }
}

const PA3: StaticTest = StaticTest::NoLoadFlow {
    edge: Some(Edge3::PA),
};
const AT3: StaticTest = StaticTest::NoLoadFlow {
    edge: Some(Edge3::AT),
};
const NL4: StaticTest = StaticTest::NoLoadFlow { edge: None };
const BL: StaticTest = StaticTest::BlockedLoadPressure;
const LK: StaticTest = StaticTest::InternalLeakage;
const PF: StaticTest = StaticTest::PressureFlow;

fn sim(p: &Params, e: EffectSet, r: &StaticRun) -> StaticOutput {
    simulate_static(p, ServovalveModel::Reduced, e, r).unwrap()
}

/// A plausible parameter set for the rated +-25 mA, 3000 psi valve of real-servovalve-5329,
/// with small asymmetric laps.
pub(super) fn real_like() -> Params {
    Params {
        k_x: 0.01,
        x_max: 3.0e-4,
        K_PA: 3.4e-4,
        K_AT: 3.3e-4,
        K_PB: 3.5e-4,
        K_BT: 3.4e-4,
        x_PA: 1.0e-6,
        x_AT: -0.5e-6,
        x_PB: 2.0e-6,
        x_BT: 0.0,
        i_0: 2.0e-4,
        ..Params::default()
    }
}

/// Effect parameters away from their nulls (for the real-like valve).
fn with_effects(p: Params) -> Params {
    Params {
        c_r: 3.0e-6,
        p_c0: 1.0e5,
        kappa: 1.0e-8,
        R_q: 1.0e13,
        h: 2.0e-4,
        tau_m: 0.05,
        G_p: 2.3e-9,
        ..p
    }
}

fn static_effects() -> Vec<Effect> {
    Effect::ALL
        .into_iter()
        .filter(|e| e.acts_on(Target::StaticStand))
        .collect()
}

fn edge_flows4(p: &Params, e: EffectSet, x: f64, pv: f64, pa: f64, pb: f64) -> [f64; 4] {
    let law = EdgeLaw::new(p, e);
    [
        law.flow(p.K_PA, x - p.x_PA, pv, pa),
        law.flow(p.K_AT, -x - p.x_AT, pa, 0.0),
        law.flow(p.K_PB, -x - p.x_PB, pv, pb),
        law.flow(p.K_BT, x - p.x_BT, pb, 0.0),
    ]
}

#[test]
fn channels_and_names() {
    assert_eq!(static_channel(PA3), "q_m3s");
    assert_eq!(static_channel(NL4), "q_m3s");
    assert_eq!(static_channel(BL), "pl_Pa");
    assert_eq!(static_channel(LK), "q_m3s");
    assert_eq!(static_channel(PF), "q_m3s");
    assert_eq!(BL.name(), "blocked_load_pressure");
    assert_eq!(Edge3::from_name("AT").unwrap(), Edge3::AT);
    assert!(Edge3::from_name("BT").is_err());
}

#[test]
fn three_way_orifice_law_laps_and_root_scaling() {
    // MODEL.md 2: Q = K max(s, 0) sqrt(dp); exact with the smoothing off.
    let p = Params {
        p_num: 0.0,
        x0S: 3e-5,
        x0T: 2e-5,
        K_QS: 6e-4,
        K_QT: 5e-4,
        ..Params::default()
    };
    let u = linspace(-10.0, 10.0, 401);
    for (edge, k, lap, sgn) in [
        (Edge3::PA, p.K_QS, p.x0S, 1.0),
        (Edge3::AT, p.K_QT, p.x0T, -1.0),
    ] {
        let test = StaticTest::NoLoadFlow { edge: Some(edge) };
        let lo = sim(
            &p,
            EffectSet::NONE,
            &run(
                ValveKind::ThreeWay,
                test,
                2.0 * MPA,
                Input::Voltage(&u),
                None,
                None,
            ),
        );
        let hi = sim(
            &p,
            EffectSet::NONE,
            &run(
                ValveKind::ThreeWay,
                test,
                8.0 * MPA,
                Input::Voltage(&u),
                None,
                None,
            ),
        );
        let (ql, qh) = (lo.q_m3s.unwrap(), hi.q_m3s.unwrap());
        let mut opened = 0;
        for kk in 0..u.len() {
            let x = clamp_travel(&p, p.k_x * (u[kk] / p.R));
            assert_eq!(lo.x_m[kk], x);
            let s = sgn * x - lap;
            if s <= 0.0 {
                // inside the overlap (and on the other side): no flow at all
                assert_eq!(ql[kk], 0.0, "{edge:?} u = {}", u[kk]);
                assert_eq!(qh[kk], 0.0);
            } else {
                opened += 1;
                let expect = k * s * (2.0 * MPA).sqrt();
                assert!(
                    (ql[kk] / expect - 1.0).abs() < 1e-12,
                    "{edge:?} {} {expect}",
                    ql[kk]
                );
                assert!((qh[kk] / ql[kk] - 2.0).abs() < 1e-12, "sqrt(p) scaling");
            }
        }
        assert!(opened > 100);
        // port A sits at tank (PA, flow meter) or at supply (AT, fed)
        let pa_expect = if edge == Edge3::PA { 0.0 } else { 2.0 * MPA };
        assert!(lo.pa_pa.iter().all(|&v| v == pa_expect));
        assert!(lo.pb_pa.is_none());
    }
    // with the default smoothing the law is the same to 1e-4 at measured drops
    let ps = Params {
        p_num: 1e3,
        ..p.clone()
    };
    let a = sim(
        &p,
        EffectSet::NONE,
        &run(
            ValveKind::ThreeWay,
            PA3,
            2.0 * MPA,
            Input::Voltage(&u),
            None,
            None,
        ),
    );
    let b = sim(
        &ps,
        EffectSet::NONE,
        &run(
            ValveKind::ThreeWay,
            PA3,
            2.0 * MPA,
            Input::Voltage(&u),
            None,
            None,
        ),
    );
    for (qa, qb) in a.q_m3s.unwrap().iter().zip(b.q_m3s.unwrap()) {
        assert!((qa - qb).abs() <= 1e-6 * qa.abs());
    }
}

#[test]
fn voltage_and_current_inputs_agree() {
    let p = Params::default();
    let u = linspace(-10.0, 10.0, 41);
    let i: Vec<f64> = u.iter().map(|v| v / p.R).collect();
    let a = sim(
        &p,
        EffectSet::NONE,
        &run(
            ValveKind::ThreeWay,
            PA3,
            5.0 * MPA,
            Input::Voltage(&u),
            None,
            None,
        ),
    );
    let b = sim(
        &p,
        EffectSet::NONE,
        &run(
            ValveKind::ThreeWay,
            PA3,
            5.0 * MPA,
            Input::Current(&i),
            None,
            None,
        ),
    );
    assert_eq!(a, b);
}

#[test]
fn four_way_no_load_symmetric_valve() {
    // Symmetric edges: the joined port sits at p_S/2, Q_L = K x sqrt(dP/2), odd in the input.
    for lap in [0.0, -5e-6, 5e-6] {
        let p = Params {
            p_num: 0.0,
            x_PA: lap,
            x_AT: lap,
            x_PB: lap,
            x_BT: lap,
            ..Params::default()
        };
        let i = linspace(-0.1, 0.1, 201);
        let o = sim(
            &p,
            EffectSet::NONE,
            &run(
                ValveKind::FourWay,
                NL4,
                7.0 * MPA,
                Input::Current(&i),
                None,
                None,
            ),
        );
        let q = o.q_m3s.as_ref().unwrap();
        let pa = &o.pa_pa;
        for k in 0..i.len() {
            assert!(
                (pa[k] - 3.5 * MPA).abs() <= 1e-9 * 7.0 * MPA,
                "lap {lap} i {} pc {}",
                i[k],
                pa[k]
            );
            assert_eq!(pa[k], o.pb_pa.as_ref().unwrap()[k]);
            let kk = i.len() - 1 - k;
            assert!(
                (q[k] + q[kk]).abs() <= 1e-12 * q[k].abs() + 1e-20,
                "odd: {} {}",
                q[k],
                q[kk]
            );
            if lap == 0.0 {
                let expect = p.K_PA * o.x_m[k] * (3.5 * MPA).sqrt();
                assert!(
                    (q[k] - expect).abs() <= 1e-12 * expect.abs() + 1e-20,
                    "{} {expect}",
                    q[k]
                );
            }
        }
    }
}

#[test]
fn four_way_all_closed_port_takes_the_midpoint() {
    // 10 um overlap on every edge, no leakage: at |x| < 10 um nothing flows and p_c is
    // undefined; the documented convention is the bracket midpoint.
    let p = Params {
        x_PA: 1e-5,
        x_AT: 1e-5,
        x_PB: 1e-5,
        x_BT: 1e-5,
        ..Params::default()
    };
    let i = [0.0, 0.002, -0.003];
    for test in [NL4, BL, LK] {
        let o = sim(
            &p,
            EffectSet::NONE,
            &run(
                ValveKind::FourWay,
                test,
                6.0 * MPA,
                Input::Current(&i),
                None,
                None,
            ),
        );
        for k in 0..i.len() {
            assert_eq!(o.pa_pa[k], 3.0 * MPA);
            assert_eq!(o.pb_pa.as_ref().unwrap()[k], 3.0 * MPA);
            assert_eq!(o.measured()[k], 0.0, "{test:?}");
        }
    }
}

#[test]
fn baseline_blocked_load_has_no_finite_pressure_gain() {
    // MODEL.md 2.1: ideal edges, positive laps: pl is -dP, 0 (undefined, midpoint) or +dP.
    let lap = 2e-6;
    let p = Params {
        x_PA: lap,
        x_AT: lap,
        x_PB: lap,
        x_BT: lap,
        ..Params::default()
    };
    let i = linspace(-0.004, 0.004, 801);
    let o = sim(
        &p,
        EffectSet::NONE,
        &run(
            ValveKind::FourWay,
            BL,
            20.0 * MPA,
            Input::Current(&i),
            None,
            None,
        ),
    );
    let pl = o.pl_pa.unwrap();
    for k in 0..i.len() {
        let x = o.x_m[k];
        let expect = if x > lap {
            20.0 * MPA
        } else if x < -lap {
            -20.0 * MPA
        } else {
            0.0
        };
        assert!(
            (pl[k] - expect).abs() <= 1e-6 * 20.0 * MPA,
            "x {x}: {} vs {expect}",
            pl[k]
        );
    }
    // and no null leakage
    let o = sim(
        &p,
        EffectSet::NONE,
        &run(
            ValveKind::FourWay,
            LK,
            20.0 * MPA,
            Input::Current(&i),
            None,
            None,
        ),
    );
    assert!(o.q_m3s.unwrap().iter().all(|&q| q.abs() < 1e-15));
}

#[test]
fn blocked_ports_lie_between_tank_and_supply_with_continuity() {
    let effects_all: EffectSet = [Effect::ClearanceLeakage, Effect::LaminarTransition]
        .into_iter()
        .collect();
    let sets = [
        (Params::default(), EffectSet::NONE),
        (
            Params {
                x_PA: -3e-6,
                x_AT: -2e-6,
                x_PB: -4e-6,
                x_BT: -1e-6,
                ..Params::default()
            },
            EffectSet::NONE,
        ),
        (with_effects(real_like()), effects_all),
        (
            Params {
                c_r: 1e-5,
                ..real_like()
            },
            EffectSet::NONE.with(Effect::ClearanceLeakage),
        ),
        (
            Params {
                K_AT: 1e-4,
                K_PB: 9e-4,
                p_num: 0.0,
                x_PA: -1e-5,
                ..Params::default()
            },
            EffectSet::NONE,
        ),
    ];
    let i = linspace(-0.03, 0.03, 601);
    for (p, e) in &sets {
        let ps = 20.0 * MPA;
        let o = sim(
            p,
            *e,
            &run(ValveKind::FourWay, BL, ps, Input::Current(&i), None, None),
        );
        let pb = o.pb_pa.as_ref().unwrap();
        for k in 0..i.len() {
            let (pa, pb) = (o.pa_pa[k], pb[k]);
            assert!(
                (0.0..=ps).contains(&pa) && (0.0..=ps).contains(&pb),
                "{pa} {pb}"
            );
            let [qpa, qat, qpb, qbt] = edge_flows4(p, *e, o.x_m[k], ps, pa, pb);
            let scale_a = qpa.abs().max(qat.abs());
            let scale_b = qpb.abs().max(qbt.abs());
            // continuity to 1e-9, or the root sits within a few ulp (a port pinned at a rail
            // by a wide-open edge against a tiny leak cannot resolve the open edge's drop)
            let ok = |qi: f64, qo: f64, pp: f64, kin: f64, sin: f64, kout: f64, sout: f64| {
                if (qi - qo).abs() <= 1e-9 * qi.abs().max(qo.abs()) {
                    return true;
                }
                let law = EdgeLaw::new(p, *e);
                let r = |x: f64| law.flow(kin, sin, ps, x) - law.flow(kout, sout, x, 0.0);
                let u = 4.0 * f64::EPSILON * ps;
                r(pp - u) >= 0.0 && r(pp + u) <= 0.0
            };
            let x = o.x_m[k];
            assert!(
                ok(qpa, qat, pa, p.K_PA, x - p.x_PA, p.K_AT, -x - p.x_AT),
                "A: {qpa} {qat} {scale_a}"
            );
            assert!(
                ok(qpb, qbt, pb, p.K_PB, -x - p.x_PB, p.K_BT, x - p.x_BT),
                "B: {qpb} {qbt} {scale_b}"
            );
        }
        // no-load continuity Q_PA - Q_AT = Q_BT - Q_PB at the joined pressure
        let o = sim(
            p,
            *e,
            &run(ValveKind::FourWay, NL4, ps, Input::Current(&i), None, None),
        );
        for k in 0..i.len() {
            let pc = o.pa_pa[k];
            assert!((0.0..=ps).contains(&pc));
            let [qpa, qat, qpb, qbt] = edge_flows4(p, *e, o.x_m[k], ps, pc, pc);
            let scale = qpa.abs().max(qat.abs()).max(qpb.abs()).max(qbt.abs());
            let r = (qpa - qat) - (qbt - qpb);
            assert!(r.abs() <= 1e-9 * scale, "{r} {scale}");
            assert!((o.q_m3s.as_ref().unwrap()[k] - (qpa - qat)).abs() <= 1e-9 * scale);
        }
    }
}

#[test]
fn symmetric_valve_pressure_gain_is_odd() {
    let p = Params {
        c_r: 2e-6,
        x_PA: 1e-6,
        x_AT: 1e-6,
        x_PB: 1e-6,
        x_BT: 1e-6,
        ..Params::default()
    };
    let e = EffectSet::NONE.with(Effect::ClearanceLeakage);
    let i = linspace(-0.002, 0.002, 401);
    let o = sim(
        &p,
        e,
        &run(
            ValveKind::FourWay,
            BL,
            20.0 * MPA,
            Input::Current(&i),
            None,
            None,
        ),
    );
    let pl = o.pl_pa.unwrap();
    let n = i.len();
    assert!(pl[n / 2].abs() < 1e-6 * 20.0 * MPA, "null {}", pl[n / 2]);
    assert!((o.pa_pa[n / 2] - 10.0 * MPA).abs() < 1e-6 * 20.0 * MPA);
    for k in 0..n {
        assert!(
            (pl[k] + pl[n - 1 - k]).abs() <= 1e-6 * 20.0 * MPA,
            "{} {}",
            pl[k],
            pl[n - 1 - k]
        );
    }
}

#[test]
fn every_static_effect_at_null_equals_baseline_bitwise() {
    let p = real_like();
    for e in static_effects() {
        for ep in e.params() {
            assert_eq!(p.get(ep.symbol), ep.null, "{e}: test needs the null");
        }
    }
    let i = updown(-0.03, 0.03, 301);
    let t = linspace(0.0, 3.0, 301);
    let dp = linspace(0.0, 21.0 * MPA, 301);
    let u: Vec<f64> = i.iter().map(|v| v * 400.0).collect();
    let p3 = Params {
        x0S: 1e-6,
        x0T: -1e-6,
        k_x: 0.01,
        x_max: 3e-4,
        ..Params::default()
    };
    let cases: Vec<(ValveKind, StaticTest, Input, Option<&[f64]>)> = vec![
        (ValveKind::ThreeWay, PA3, Input::Voltage(&u), None),
        (ValveKind::ThreeWay, AT3, Input::Current(&i), None),
        (ValveKind::ThreeWay, LK, Input::Current(&i), None),
        (ValveKind::ThreeWay, PF, Input::Current(&i[..1]), Some(&dp)),
        (ValveKind::FourWay, NL4, Input::Current(&i), None),
        (ValveKind::FourWay, NL4, Input::Current(&i), Some(&dp)),
        (ValveKind::FourWay, BL, Input::Current(&i), None),
        (ValveKind::FourWay, LK, Input::Current(&i), None),
        (ValveKind::FourWay, PF, Input::Current(&[0.025]), Some(&dp)),
        (ValveKind::FourWay, PF, Input::Current(&i), Some(&dp)),
    ];
    for (valve, test, input, dp) in cases {
        let pp = if valve == ValveKind::ThreeWay {
            &p3
        } else {
            &p
        };
        let r = StaticRun {
            t_s: Some(&t),
            ..run(valve, test, 20.0 * MPA, input, dp, None)
        };
        let base = sim(pp, EffectSet::NONE, &r);
        let bits = |o: &StaticOutput| -> Vec<u64> {
            let mut v: Vec<u64> = o.measured().iter().map(|x| x.to_bits()).collect();
            v.extend(
                o.x_m
                    .iter()
                    .chain(&o.pa_pa)
                    .chain(&o.ps_valve_pa)
                    .map(|x| x.to_bits()),
            );
            v.extend(o.pb_pa.iter().flatten().map(|x| x.to_bits()));
            v
        };
        let mut all = EffectSet::NONE;
        for e in static_effects() {
            all.insert(e);
            let o = sim(pp, EffectSet::NONE.with(e), &r);
            assert_eq!(bits(&o), bits(&base), "{e} on {valve:?} {test:?}");
        }
        let o = sim(pp, all, &r);
        assert_eq!(
            bits(&o),
            bits(&base),
            "all static effects on {valve:?} {test:?}"
        );
    }
}

#[test]
fn dynamic_only_effects_are_refused() {
    let p = Params::default();
    let i = [0.0, 0.01];
    let r = run(
        ValveKind::FourWay,
        NL4,
        5.0 * MPA,
        Input::Current(&i),
        None,
        None,
    );
    for e in Effect::ALL {
        let res = simulate_static(&p, ServovalveModel::Reduced, EffectSet::NONE.with(e), &r);
        // nor are the servovalve-dynamics effects of MODEL.md 1.4.2 and the ER valve's (6.4)
        if !e.acts_on(Target::StaticStand) {
            assert!(
                matches!(res, Err(SimError::EffectNotApplicable { ref effect, .. }) if effect == e.name()),
                "{e}"
            );
        } else if e != Effect::SensorLag {
            assert!(res.is_ok(), "{e}: {res:?}");
        }
    }
    // sensor_lag needs t_s
    let res = simulate_static(
        &p,
        ServovalveModel::Reduced,
        EffectSet::NONE.with(Effect::SensorLag),
        &r,
    );
    assert!(
        matches!(res, Err(SimError::EffectNotApplicable { ref effect, .. }) if effect == "sensor_lag")
    );
    // flow_force is intrinsic to the two-stage model
    let res = simulate_static(
        &p,
        ServovalveModel::TwoStage,
        EffectSet::NONE.with(Effect::FlowForce),
        &r,
    );
    assert!(
        matches!(res, Err(SimError::EffectNotApplicable { ref effect, .. }) if effect == "flow_force")
    );
}

#[test]
fn invalid_runs_are_refused() {
    let p = Params::default();
    let i = [0.0, 0.01, 0.02];
    let bad = |r: StaticRun| {
        let res = simulate_static(&p, ServovalveModel::Reduced, EffectSet::NONE, &r);
        assert!(matches!(res, Err(SimError::InvalidInput(_))), "{res:?}");
    };
    let ci = Input::Current(&i);
    bad(run(ValveKind::ThreeWay, NL4, 5e6, ci, None, None));
    bad(run(ValveKind::FourWay, PA3, 5e6, ci, None, None));
    bad(run(ValveKind::ThreeWay, BL, 5e6, ci, None, None));
    bad(run(ValveKind::FourWay, PF, 5e6, ci, None, None));
    bad(run(
        ValveKind::FourWay,
        PF,
        5e6,
        ci,
        Some(&[1e6, 2e6]),
        None,
    ));
    bad(run(
        ValveKind::FourWay,
        BL,
        5e6,
        ci,
        Some(&[1e6, 2e6, 3e6]),
        None,
    ));
    bad(run(
        ValveKind::FourWay,
        NL4,
        5e6,
        ci,
        Some(&[1e6, -2e6, 3e6]),
        None,
    ));
    bad(run(
        ValveKind::FourWay,
        NL4,
        5e6,
        ci,
        None,
        Some(&[0.0, 1.0]),
    ));
    bad(run(ValveKind::FourWay, NL4, f64::NAN, ci, None, None));
    bad(run(ValveKind::FourWay, NL4, -1.0, ci, None, None));
    bad(run(
        ValveKind::FourWay,
        NL4,
        5e6,
        Input::Current(&[]),
        None,
        None,
    ));
    bad(run(
        ValveKind::FourWay,
        NL4,
        5e6,
        Input::Current(&[0.0, f64::INFINITY]),
        None,
        None,
    ));
    let t = [0.0, 1.0, 1.0];
    let r = run(ValveKind::FourWay, NL4, 5e6, ci, None, Some(&t));
    let res = simulate_static(
        &p,
        ServovalveModel::Reduced,
        EffectSet::NONE.with(Effect::SensorLag),
        &r,
    );
    assert!(matches!(res, Err(SimError::InvalidInput(_))), "{res:?}");
    // parameters
    let r = run(ValveKind::FourWay, NL4, 5e6, ci, None, None);
    for (sym, v) in [("x_max", -1e-4), ("K_PA", -1.0), ("k_x", f64::NAN)] {
        let mut q = p.clone();
        match sym {
            "x_max" => q.x_max = v,
            "K_PA" => q.K_PA = v,
            _ => q.k_x = v,
        }
        let res = simulate_static(&q, ServovalveModel::Reduced, EffectSet::NONE, &r);
        assert!(
            matches!(res, Err(SimError::BadParameter { ref symbol, .. }) if symbol == sym),
            "{res:?}"
        );
    }
    let q = Params {
        kappa: -1e-8,
        ..p.clone()
    };
    let res = simulate_static(
        &q,
        ServovalveModel::Reduced,
        EffectSet::NONE.with(Effect::FlowForce),
        &r,
    );
    assert!(matches!(res, Err(SimError::BadParameter { .. })));
}

#[test]
fn clearance_leakage_gives_null_leakage_and_finite_pressure_gain() {
    let lap = 2e-6;
    let p = Params {
        x_PA: lap,
        x_AT: lap,
        x_PB: lap,
        x_BT: lap,
        c_r: 3e-6,
        ..real_like()
    };
    let e = EffectSet::NONE.with(Effect::ClearanceLeakage);
    let i = linspace(-0.002, 0.002, 801);
    let ps = 20.0 * MPA;
    let lk = |e| {
        sim(
            &p,
            e,
            &run(ValveKind::FourWay, LK, ps, Input::Current(&i), None, None),
        )
        .q_m3s
        .unwrap()
    };
    let (q0, q1) = (lk(EffectSet::NONE), lk(e));
    let null = q1.iter().cloned().fold(0.0, f64::max);
    assert!(q0.iter().all(|&q| q.abs() < 1e-15));
    assert!(null > 1e-8, "null leakage {null}");
    // the leakage peaks near the null and falls away from it
    let kmax = q1.iter().position(|&q| q == null).unwrap();
    let x_peak = clamp_travel(&p, p.k_x * (i[kmax] - p.i_0));
    assert!(x_peak.abs() < 5e-6, "peak at x = {x_peak}");
    assert!(q1[0] < 0.5 * null && q1[800] < 0.5 * null);
    // the blocked-load pressure passes continuously through zero with a finite slope
    let o = sim(
        &p,
        e,
        &run(ValveKind::FourWay, BL, ps, Input::Current(&i), None, None),
    );
    let pl = o.pl_pa.unwrap();
    let mid = pl.iter().filter(|v| v.abs() < 0.8 * ps).count();
    assert!(mid > 10, "only {mid} rows inside +-0.8 dP");
    for k in 1..pl.len() {
        assert!(pl[k] >= pl[k - 1] - 1e-6 * ps, "monotone at {k}");
        assert!(
            pl[k] - pl[k - 1] < 0.2 * ps,
            "jump at {k}: {} -> {}",
            pl[k - 1],
            pl[k]
        );
    }
}

#[test]
fn laminar_transition_lowers_small_opening_flow() {
    let p = Params {
        p_c0: 1e6,
        x0S: 0.0,
        ..Params::default()
    };
    let u = linspace(0.0, 10.0, 101);
    let q = |e| {
        sim(
            &p,
            e,
            &run(
                ValveKind::ThreeWay,
                PA3,
                4.0 * MPA,
                Input::Voltage(&u),
                None,
                None,
            ),
        )
        .q_m3s
        .unwrap()
    };
    let (b, l) = (
        q(EffectSet::NONE),
        q(EffectSet::NONE.with(Effect::LaminarTransition)),
    );
    // u = 0.1 V: x = 2.5 um -> p_cr = 16 MPa > dp: strongly laminar
    assert!(l[1] < 0.6 * b[1], "{} {}", l[1], b[1]);
    assert!(l[100] > 0.999 * b[100]);
    for k in 1..u.len() {
        assert!(l[k] <= b[k] && l[k] > 0.0);
    }
    // 4-way no-load likewise
    let i = [0.001, 0.1];
    let q4 = |e| {
        sim(
            &p,
            e,
            &run(
                ValveKind::FourWay,
                NL4,
                4.0 * MPA,
                Input::Current(&i),
                None,
                None,
            ),
        )
        .q_m3s
        .unwrap()
    };
    let (b, l) = (
        q4(EffectSet::NONE),
        q4(EffectSet::NONE.with(Effect::LaminarTransition)),
    );
    assert!(l[0] < 0.6 * b[0] && l[1] > 0.999 * b[1]);
}

#[test]
fn flow_force_lowers_full_travel_flow_more_at_high_drop() {
    let p = Params {
        kappa: 2e-8,
        p_num: 0.0,
        ..Params::default()
    };
    let e = EffectSet::NONE.with(Effect::FlowForce);
    let u = [10.0];
    for ps in [2.0 * MPA, 6.0 * MPA] {
        let r = run(ValveKind::ThreeWay, PA3, ps, Input::Voltage(&u), None, None);
        let (b, f) = (sim(&p, EffectSet::NONE, &r), sim(&p, e, &r));
        // x = k_x i / (1 + kappa dp): the open edge sees 25 um less the lap
        let x = p.k_x * 0.1 / (1.0 + p.kappa * ps);
        assert!((f.x_m[0] - x).abs() < 1e-18);
        let ratio = f.q_m3s.unwrap()[0] / b.q_m3s.unwrap()[0];
        let expect = (x - p.x0S) / (p.x_max - p.x0S);
        assert!((ratio - expect).abs() < 1e-12, "{ps}: {ratio} {expect}");
    }
    // 4-way: the joined load sees dp_v = p_S - p_T, the blocked load solves x with p_L.
    let q = |e, test, i: &[f64]| {
        sim(
            &p,
            e,
            &run(
                ValveKind::FourWay,
                test,
                20.0 * MPA,
                Input::Current(i),
                None,
                None,
            ),
        )
    };
    let i = [0.1];
    let (b, f) = (q(EffectSet::NONE, NL4, &i), q(e, NL4, &i));
    assert!(f.q_m3s.unwrap()[0] < 0.75 * b.q_m3s.unwrap()[0]);
    // blocked load, underlapped valve: the solved x satisfies x = k_x i/(1 + kappa dp_v)
    let p = Params {
        x_PA: -3e-6,
        x_AT: -3e-6,
        x_PB: -3e-6,
        x_BT: -3e-6,
        ..p
    };
    let i = linspace(-0.004, 0.004, 81);
    let o = sim(
        &p,
        e,
        &run(
            ValveKind::FourWay,
            BL,
            20.0 * MPA,
            Input::Current(&i),
            None,
            None,
        ),
    );
    let pl = o.pl_pa.as_ref().unwrap();
    for k in 0..i.len() {
        let dpv = 20.0 * MPA - pl[k] * if i[k] >= 0.0 { 1.0 } else { -1.0 };
        let x = p.k_x * i[k] / (1.0 + p.kappa * dpv);
        assert!(
            (o.x_m[k] - x).abs() <= 1e-12 * x.abs() + 1e-18,
            "{} {x}",
            o.x_m[k]
        );
    }
}

#[test]
fn supply_line_loss_lowers_high_flows() {
    // closed form with the smoothing off: q^2 = (K s)^2 dP / (1 + R_q (K s)^2)
    let p = Params {
        R_q: 5e13,
        p_num: 0.0,
        ..Params::default()
    };
    let e = EffectSet::NONE.with(Effect::SupplyLineLoss);
    let u = linspace(0.0, 10.0, 51);
    let r = run(
        ValveKind::ThreeWay,
        PA3,
        6.0 * MPA,
        Input::Voltage(&u),
        None,
        None,
    );
    let (b, l) = (sim(&p, EffectSet::NONE, &r), sim(&p, e, &r));
    let (qb, ql) = (b.q_m3s.unwrap(), l.q_m3s.unwrap());
    for k in 0..u.len() {
        let ks = p.K_QS * (l.x_m[k] - p.x0S).max(0.0);
        let expect = (ks * ks * 6.0 * MPA / (1.0 + p.R_q * ks * ks)).sqrt();
        assert!(
            (ql[k] - expect).abs() <= 1e-10 * expect + 1e-20,
            "{} {expect}",
            ql[k]
        );
        let pv = 6.0 * MPA - p.R_q * ql[k] * ql[k];
        assert!((l.ps_valve_pa[k] - pv).abs() <= 1e-6 * MPA);
    }
    let rel = |k: usize| ql[k] / qb[k];
    assert!(
        rel(50) < rel(20) && rel(20) < 1.0,
        "{} {}",
        rel(50),
        rel(20)
    );
    assert!(rel(50) < 0.9);
    // 4-way, all effects: the valve pressure sags with the drawn flow and stays in range
    let p4 = Params {
        R_q: 1e14,
        ..real_like()
    };
    let i = linspace(-0.025, 0.025, 51);
    for test in [NL4, BL, LK] {
        let r = run(
            ValveKind::FourWay,
            test,
            20.0 * MPA,
            Input::Current(&i),
            None,
            None,
        );
        let o = sim(&p4, e, &r);
        assert!(o.ps_valve_pa.iter().all(|&v| v > 0.0 && v <= 20.0 * MPA));
        if test == NL4 {
            let ob = sim(&p4, EffectSet::NONE, &r);
            let (ql, qb) = (o.q_m3s.unwrap(), ob.q_m3s.unwrap());
            assert!(ql[50] / qb[50] < ql[30] / qb[30]);
            assert!(o.ps_valve_pa[50] < 0.9 * 20.0 * MPA);
        }
    }
}

#[test]
fn hysteresis_separates_up_and_down_sweeps() {
    let p = Params {
        h: 0.005,
        ..Params::default()
    };
    let e = EffectSet::NONE.with(Effect::Hysteresis);
    let u = updown(-10.0, 10.0, 801);
    let r = run(
        ValveKind::ThreeWay,
        PA3,
        4.0 * MPA,
        Input::Voltage(&u),
        None,
        None,
    );
    let (b, hy) = (sim(&p, EffectSet::NONE, &r), sim(&p, e, &r));
    let (qb, qh) = (b.q_m3s.unwrap(), hy.q_m3s.unwrap());
    // baseline: the down sweep retraces the up sweep exactly
    for k in 0..400 {
        assert_eq!(qb[k], qb[800 - k]);
    }
    // with play: same input, the up sweep lags below the down sweep
    let mut separated = 0;
    for k in 1..400 {
        assert!(qh[k] <= qh[800 - k], "{k}");
        if qh[k] < qh[800 - k] - 1e-9 {
            separated += 1;
        }
    }
    assert!(separated > 100);
    // the play is 2h wide in current
    let i = &hy.i_spool_a;
    assert_eq!(i[0], -0.1);
    assert!(
        (i[600] - (u[600] / p.R + p.h)).abs() < 1e-15,
        "down sweep leads by h"
    );
    assert!(
        (i[300] - (u[300] / p.R - p.h)).abs() < 1e-15,
        "up sweep lags by h"
    );
}

#[test]
fn sensor_lag_delays_the_measured_channel() {
    let p = Params {
        tau_m: 0.2,
        ..Params::default()
    };
    let e = EffectSet::NONE.with(Effect::SensorLag);
    let t = linspace(0.0, 2.0, 201);
    let i: Vec<f64> = t
        .iter()
        .map(|&t| if t < 0.5 { 0.0 } else { 0.08 })
        .collect();
    let r = run(
        ValveKind::FourWay,
        NL4,
        5.0 * MPA,
        Input::Current(&i),
        None,
        Some(&t),
    );
    let (b, l) = (sim(&p, EffectSet::NONE, &r), sim(&p, e, &r));
    let (qb, ql) = (b.q_m3s.unwrap(), l.q_m3s.unwrap());
    let q_end = qb[200];
    // between samples the input is taken as linear, so the step ramps over [0.49, 0.5]
    for k in 0..t.len() {
        if t[k] < 0.5 - 1e-12 {
            assert_eq!(ql[k], qb[k]);
        } else {
            assert!(ql[k] < qb[k] && ql[k] > 0.0);
            // exact response to a ramp of one sample then hold
            let dt = 0.01;
            let after_ramp = q_end * (1.0 - p.tau_m / dt * (1.0 - (-dt / p.tau_m).exp()));
            let expect = q_end - (q_end - after_ramp) * (-(t[k] - 0.5) / p.tau_m).exp();
            assert!(
                (ql[k] - expect).abs() < 1e-9 * q_end,
                "t {} {} {expect}",
                t[k],
                ql[k]
            );
        }
    }
    // the spool and pressures are not lagged
    assert_eq!(b.x_m, l.x_m);
}

#[test]
fn pilot_flow_adds_a_constant_to_leakage_only() {
    let p = Params {
        G_p: 2.3e-9,
        c_r: 2e-6,
        ..real_like()
    };
    let e0 = EffectSet::NONE.with(Effect::ClearanceLeakage);
    let e1 = e0.with(Effect::PilotFlow);
    let i = linspace(-0.025, 0.025, 101);
    let ps: f64 = 2.0546e7;
    let expect = p.G_p * ps.sqrt();
    for valve in [ValveKind::ThreeWay, ValveKind::FourWay] {
        let r = run(valve, LK, ps, Input::Current(&i), None, None);
        let (a, b) = (
            sim(&p, e0, &r).q_m3s.unwrap(),
            sim(&p, e1, &r).q_m3s.unwrap(),
        );
        for k in 0..i.len() {
            assert!((b[k] - a[k] - expect).abs() <= 1e-12 * expect, "{valve:?}");
        }
    }
    let r = run(ValveKind::FourWay, NL4, ps, Input::Current(&i), None, None);
    assert_eq!(sim(&p, e0, &r), sim(&p, e1, &r));
}

#[test]
fn pressure_flow_follows_the_valve_drop() {
    // Symmetric zero-lap valve at fixed input: Q_L = K x sqrt(dp / 2), dp = p_S - p_T - p_L.
    let p = Params {
        p_num: 0.0,
        k_x: 0.01,
        x_max: 3e-4,
        ..Params::default()
    };
    let dp = linspace(0.0, 20.684e6, 101);
    let ps = 20.684e6;
    for (i, sgn) in [(0.025, 1.0), (-0.025, -1.0)] {
        let ii = [i];
        let r = run(
            ValveKind::FourWay,
            PF,
            ps,
            Input::Current(&ii),
            Some(&dp),
            None,
        );
        let o = sim(&p, EffectSet::NONE, &r);
        let q = o.q_m3s.unwrap();
        let pb = o.pb_pa.unwrap();
        for k in 0..dp.len() {
            let expect = sgn * p.K_PA * 2.5e-4 * (dp[k] / 2.0).sqrt();
            assert!(
                (q[k] - expect).abs() <= 1e-9 * expect.abs() + 1e-18,
                "{} {expect}",
                q[k]
            );
            let pl = o.pa_pa[k] - pb[k];
            assert!((pl - sgn * (ps - dp[k])).abs() <= 1e-6 * ps);
        }
    }
    // 3-way: the active edge sees dp
    let p3 = Params {
        p_num: 0.0,
        ..Params::default()
    };
    let r = run(
        ValveKind::ThreeWay,
        PF,
        10e6,
        Input::Voltage(&[10.0]),
        Some(&dp[..50]),
        None,
    );
    let q = sim(&p3, EffectSet::NONE, &r).q_m3s.unwrap();
    for k in 0..50 {
        let expect = p3.K_QS * (p3.x_max - p3.x0S) * dp[k].sqrt();
        assert!((q[k] - expect).abs() <= 1e-12 * expect + 1e-20);
    }
    let r = run(
        ValveKind::ThreeWay,
        PF,
        10e6,
        Input::Voltage(&[-10.0]),
        Some(&dp[..50]),
        None,
    );
    let q = sim(&p3, EffectSet::NONE, &r).q_m3s.unwrap();
    for k in 0..50 {
        let expect = -p3.K_QT * (p3.x_max - p3.x0T) * dp[k].sqrt();
        assert!((q[k] - expect).abs() <= 1e-12 * expect.abs() + 1e-20);
    }
}

#[test]
fn per_row_valve_drop_replaces_the_supply_in_no_load_flow() {
    let p = Params::default();
    let i = [0.05, 0.05, 0.08];
    let dp = [2e6, 5e6, 5e6];
    let o = sim(
        &p,
        EffectSet::NONE,
        &run(
            ValveKind::FourWay,
            NL4,
            f64::NAN,
            Input::Current(&i),
            Some(&dp),
            None,
        ),
    );
    for k in 0..3 {
        let r = run(
            ValveKind::FourWay,
            NL4,
            dp[k],
            Input::Current(&i[k..k + 1]),
            None,
            None,
        );
        assert_eq!(
            o.q_m3s.as_ref().unwrap()[k],
            sim(&p, EffectSet::NONE, &r).q_m3s.unwrap()[0]
        );
    }
}

#[test]
fn robust_over_the_rated_range_with_every_static_effect() {
    // real-servovalve-5329: +-25 mA, 1000 psi flow gain, 3000 psi pressure gain and leakage.
    let all: EffectSet = static_effects().into_iter().collect();
    let i = updown(-0.0253, 0.0253, 2001);
    let t = linspace(0.0, 20.0, 2001);
    let dp = linspace(1.3e6, 2.07e7, 2001);
    let params = [
        real_like(),
        with_effects(real_like()),
        Params {
            kappa: 1e-6,
            R_q: 1e15,
            c_r: 2e-5,
            p_c0: 1e7,
            ..with_effects(real_like())
        },
    ];
    for p in &params {
        for (test, ps, dpp) in [
            (NL4, 6.894757e6, None),
            (BL, 2.0684e7, None),
            (LK, 2.0546e7, None),
            (PF, 2.0684e7, Some(&dp[..])),
        ] {
            for (model, e) in [
                (ServovalveModel::Reduced, all),
                (
                    ServovalveModel::TwoStage,
                    all.iter().filter(|&e| e != Effect::FlowForce).collect(),
                ),
            ] {
                let r = StaticRun {
                    t_s: Some(&t),
                    ..run(ValveKind::FourWay, test, ps, Input::Current(&i), dpp, None)
                };
                let o = simulate_static(p, model, e, &r).unwrap();
                let y = o.measured();
                assert_eq!(y.len(), i.len());
                assert!(y.iter().all(|v| v.is_finite()), "{test:?} {model:?}");
                assert!(o.x_m.iter().all(|x| x.abs() <= p.x_max));
                if test != PF {
                    for pp in o.pa_pa.iter().chain(o.pb_pa.as_ref().unwrap()) {
                        assert!(*pp >= 0.0 && *pp <= ps, "{test:?} {pp}");
                    }
                } else {
                    assert!(o.pa_pa.iter().all(|v| v.is_finite()));
                }
                if test == BL {
                    assert!(y.iter().all(|v| v.abs() <= ps));
                }
            }
        }
    }
}

#[test]
fn two_stage_blocked_load_couples_spool_and_pressure() {
    // The two-stage balance always carries the flow-force stiffness (MODEL.md 1.3).
    let p = Params {
        c_r: 3e-6,
        x_PA: 1e-6,
        x_AT: 1e-6,
        x_PB: 1e-6,
        x_BT: 1e-6,
        ..Params::default()
    };
    let e = EffectSet::NONE.with(Effect::ClearanceLeakage);
    let i = linspace(-0.003, 0.003, 61);
    let r = run(
        ValveKind::FourWay,
        BL,
        20.0 * MPA,
        Input::Current(&i),
        None,
        None,
    );
    let o = simulate_static(&p, ServovalveModel::TwoStage, e, &r).unwrap();
    let pl = o.pl_pa.unwrap();
    for k in 0..i.len() {
        let sgn = if i[k] >= 0.0 { 1.0 } else { -1.0 };
        let x = steady_spool(
            &p,
            ServovalveModel::TwoStage,
            i[k],
            20.0 * MPA - sgn * pl[k],
            0.0,
        );
        assert!((o.x_m[k] - clamp_travel(&p, x)).abs() <= 1e-12 * x.abs() + 1e-18);
    }
}

/// Timing of 801-point sweeps; run with
/// `cargo test --release -p ehva-sim statics::tests::timing -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing_of_801_point_sweeps() {
    let all: EffectSet = static_effects().into_iter().collect();
    let u = updown(-10.0, 10.0, 801);
    let i = updown(-0.0253, 0.0253, 801);
    let t = linspace(0.0, 8.0, 801);
    let dp = linspace(1.3e6, 2.07e7, 801);
    let p3 = Params {
        c_r: 2e-6,
        ..with_effects(Params::default())
    };
    let p4 = with_effects(real_like());
    let cases: Vec<(&str, ValveKind, StaticTest, &Params, Input, Option<&[f64]>)> = vec![
        (
            "3-way PA",
            ValveKind::ThreeWay,
            PA3,
            &p3,
            Input::Voltage(&u),
            None,
        ),
        (
            "3-way leak",
            ValveKind::ThreeWay,
            LK,
            &p3,
            Input::Voltage(&u),
            None,
        ),
        (
            "4-way no-load",
            ValveKind::FourWay,
            NL4,
            &p4,
            Input::Current(&i),
            None,
        ),
        (
            "4-way blocked",
            ValveKind::FourWay,
            BL,
            &p4,
            Input::Current(&i),
            None,
        ),
        (
            "4-way leakage",
            ValveKind::FourWay,
            LK,
            &p4,
            Input::Current(&i),
            None,
        ),
        (
            "4-way p-flow",
            ValveKind::FourWay,
            PF,
            &p4,
            Input::Current(&[0.025]),
            Some(&dp),
        ),
    ];
    for (name, valve, test, p, input, dp) in cases {
        let mut sets = vec![
            ("baseline".to_string(), EffectSet::NONE),
            ("all static".to_string(), all),
        ];
        if std::env::var("SINGLE").is_ok() {
            sets.extend(
                static_effects()
                    .into_iter()
                    .map(|e| (e.name().to_string(), EffectSet::NONE.with(e))),
            );
        }
        for (label, e) in sets {
            let r = StaticRun {
                t_s: Some(&t),
                ..run(valve, test, 2.0684e7, input, dp, None)
            };
            let reps = 50;
            let t0 = std::time::Instant::now();
            for _ in 0..reps {
                std::hint::black_box(sim(p, e, std::hint::black_box(&r)));
            }
            let us = t0.elapsed().as_secs_f64() / reps as f64 * 1e6;
            println!("{name:14} {label:18} {us:9.1} us / 801 rows");
        }
    }
}

#[test]
fn play_and_lag_helpers() {
    let mut v = vec![0.0, 1.0, 0.5, 2.0, 1.0];
    play_operator(&mut v, 0.3);
    assert_eq!(v, vec![0.0, 0.7, 0.7, 1.7, 1.3]);
    let t = [0.0, 1.0, 2.0];
    let mut y = [1.0, 1.0, 1.0];
    first_order_lag(&t, &mut y, 0.5);
    assert_eq!(y, [1.0, 1.0, 1.0]);
}

#[test]
fn blocked_load_pressure_steps_only_at_the_lap_breakpoints() {
    // overlapped sealing edges: p_L is flat in each lap between the rows' spool positions
    let p = Params {
        x_PA: 4e-6,
        x_AT: 6e-6,
        x_PB: 5e-6,
        x_BT: 7e-6,
        ..Params::default()
    };
    let i = updown(-0.01, 0.01, 40);
    let r = run(
        ValveKind::FourWay,
        BL,
        14.0 * MPA,
        Input::Current(&i),
        None,
        None,
    );
    let o = sim(&p, EffectSet::NONE, &r);
    for (sym, v) in [
        ("x_PA", 4e-6),
        ("x_AT", 6e-6),
        ("x_PB", 5e-6),
        ("x_BT", 7e-6),
    ] {
        let b = lap_breakpoints(&p, EffectSet::NONE, &r, &o, sym).unwrap();
        assert_eq!(b.len(), i.len());
        // a row steps only where the port's other edge is closed
        assert!(b.iter().any(|v| v.is_nan()) && b.iter().any(|v| v.is_finite()));
        let mut sorted: Vec<f64> = b.iter().copied().filter(|v| v.is_finite()).collect();
        sorted.sort_by(f64::total_cmp);
        // the neighbours of the lap among the breakpoints, and a point on either side of one
        let above = *sorted.iter().find(|&&x| x > v).unwrap();
        let below = *sorted.iter().rev().find(|&&x| x <= v).unwrap();
        let at = |lap: f64| {
            let mut q = p.clone();
            q.set(sym, lap).unwrap();
            sim(&q, EffectSet::NONE, &r).pl_pa.unwrap()
        };
        let base = o.pl_pa.clone().unwrap();
        assert_eq!(
            at(0.5 * (v + above) + 0.25 * (above - v)),
            base,
            "{sym} inside"
        );
        assert_eq!(
            at(below + 1e-3 * (v - below).max(1e-9)),
            base,
            "{sym} inside, low"
        );
        assert_ne!(at(above + 1e-3 * (above - v)), base, "{sym} across {above}");
    }
    // continuous cases: a leaking edge, another symbol, another test
    let leaky = Params {
        c_r: 2e-6,
        ..p.clone()
    };
    let e = EffectSet::NONE.with(Effect::ClearanceLeakage);
    let ol = sim(&leaky, e, &r);
    assert!(lap_breakpoints(&leaky, e, &r, &ol, "x_PA").is_none());
    assert!(lap_breakpoints(&p, EffectSet::NONE, &r, &o, "K_PA").is_none());
    // an underlapped port A (no row seals it): its laps step nowhere near; B still does
    let under = Params {
        x_PA: -3e-6,
        x_AT: -2e-6,
        ..p.clone()
    };
    let ou = sim(&under, EffectSet::NONE, &r);
    assert!(lap_breakpoints(&under, EffectSet::NONE, &r, &ou, "x_PA").is_none());
    assert!(lap_breakpoints(&under, EffectSet::NONE, &r, &ou, "x_AT").is_none());
    assert!(lap_breakpoints(&under, EffectSet::NONE, &r, &ou, "x_PB").is_some());
    let fr = run(
        ValveKind::FourWay,
        NL4,
        7.0 * MPA,
        Input::Current(&i),
        None,
        None,
    );
    let of = sim(&p, EffectSet::NONE, &fr);
    assert!(lap_breakpoints(&p, EffectSet::NONE, &fr, &of, "x_PA").is_none());
}
