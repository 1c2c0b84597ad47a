use super::model::{Contact, Drive, InMode, Regime};
use super::*;
use crate::edges::EdgeLaw;
use crate::effects::{Effect, Target};
use crate::metrics::{self, LiftMetrics};

/// A bench-lift-like run: 60 ms at 50 kHz, u 0 -> 10 V at 2 ms -> `u_close` at 14 ms
/// (-1.2 V: return opening equal to the overlap, mode A; -10 V: full return opening, mode B).
fn bench_input(u_close: f64) -> (Vec<f64>, Vec<f64>) {
    step_input(3001, u_close)
}

/// `n` samples at 50 kHz of u 0 -> 10 V at 2 ms -> `u_close` at 14 ms (also the double-acting
/// drive's tests).
pub(super) fn step_input(n: usize, u_close: f64) -> (Vec<f64>, Vec<f64>) {
    let t: Vec<f64> = (0..n).map(|k| k as f64 * 2e-5).collect();
    let u = t
        .iter()
        .map(|&t| {
            if t < 0.002 - 1e-9 {
                0.0
            } else if t < 0.014 - 1e-9 {
                10.0
            } else {
                u_close
            }
        })
        .collect();
    (t, u)
}

fn run<'a>(t: &'a [f64], u: &'a [f64], p_s: f64) -> LiftRun<'a> {
    run_from(t, u, p_s, 0.0)
}

/// A voltage-driven stand run (no gas force) starting at chamber pressure `pa0`.
pub(super) fn run_from<'a>(t: &'a [f64], u: &'a [f64], p_s: f64, pa0: f64) -> LiftRun<'a> {
    LiftRun {
        t_s: t,
        input: Input::Voltage(u),
        supply_pressure_pa: p_s,
        tank_pressure_pa: 0.0,
        spring_preload_n: None,
        pcyl_pa: None,
        pa0_pa: pa0,
    }
}

const MODE_A: f64 = -1.2;
const MODE_B: f64 = -10.0;

/// Simulates the bench-like run; returns (t, u, output).
fn sim_opts(
    p: &Params,
    eff: EffectSet,
    u_close: f64,
    p_s: f64,
    o: &SimOptions,
) -> (Vec<f64>, Vec<f64>, LiftOutput) {
    let (t, u) = bench_input(u_close);
    let out = simulate_lift(p, eff, &run(&t, &u, p_s), o).unwrap();
    (t, u, out)
}

fn sim(p: &Params, eff: EffectSet, u_close: f64) -> (Vec<f64>, Vec<f64>, LiftOutput) {
    sim_opts(p, eff, u_close, 10e6, &SimOptions::default())
}

fn metrics_of(u: &[f64], out: &LiftOutput) -> LiftMetrics {
    LiftMetrics::from_output(out, u, Some(3000.0)).unwrap()
}

fn rms_diff(a: &[f64], b: &[f64]) -> f64 {
    (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64).sqrt()
}

/// First time `y` reaches `level` from below.
fn t_cross(t: &[f64], y: &[f64], level: f64) -> f64 {
    let k = y
        .iter()
        .position(|&v| v >= level)
        .expect("level never reached");
    let f = (level - y[k - 1]) / (y[k] - y[k - 1]);
    t[k - 1] + f * (t[k] - t[k - 1])
}

/// Replays the events through the mode machine of MODEL.md 3.2 and checks each is allowed
/// from the current mode and ends in the output's last mode.
fn assert_events_follow_the_mode_machine(out: &LiftOutput, p: &Params, rigid: bool) {
    let mut mode = if rigid { Mode::Seated } else { Mode::Together };
    let mut k = 0;
    while k < out.events.len() {
        let e = out.events[k];
        mode = match (mode, e.kind) {
            (Mode::Seated, EventKind::Opening) if rigid => Mode::Together,
            (Mode::Together, EventKind::Seating) if rigid => {
                assert!(e.velocity_m_s < 0.0, "seating while opening: {e:?}");
                Mode::Seated
            }
            (Mode::Together, EventKind::Opening | EventKind::Seating) if !rigid => Mode::Together,
            (Mode::Together, EventKind::PistonStop) => {
                assert!(e.velocity_m_s >= 0.0, "{e:?}");
                match out.events.get(k + 1) {
                    Some(n) if n.kind == EventKind::Separation && n.t_s == e.t_s => {
                        k += 1;
                        Mode::Separated
                    }
                    _ => Mode::AtStop,
                }
            }
            (Mode::AtStop, EventKind::StopRelease) => Mode::Together,
            (Mode::Separated, EventKind::Rejoin) => {
                assert!(e.velocity_m_s < 0.0, "{e:?}");
                // plastic impact; a rejoin slower than v_rest ends at the stop
                let v_new = p.m_v * e.velocity_m_s / (p.m_v + p.m_p);
                if v_new.abs() > p.v_rest {
                    Mode::Together
                } else {
                    match out.events.get(k + 1) {
                        Some(n) if n.kind == EventKind::StopRelease && n.t_s == e.t_s => {
                            k += 1;
                            Mode::Together
                        }
                        _ => Mode::AtStop,
                    }
                }
            }
            (m, kind) => panic!("event {kind:?} at {} s not allowed in mode {m:?}", e.t_s),
        };
        k += 1;
    }
    assert_eq!(
        mode,
        *out.mode.last().unwrap(),
        "events do not end in the final mode"
    );
}

#[test]
fn baseline_lift_is_sensible_in_both_closing_modes() {
    let p = Params::default();
    for (u_close, p_s) in [(MODE_A, 10e6), (MODE_B, 10e6), (MODE_A, 6e6), (MODE_B, 6e6)] {
        let (_, u, out) = sim_opts(&p, EffectSet::NONE, u_close, p_s, &SimOptions::default());
        let m = metrics_of(&u, &out);
        let what = format!("u_close {u_close} V, p_S {p_s} Pa: {m:?}");
        assert_eq!(out.mode[0], Mode::Seated, "{what}");
        assert_eq!(*out.mode.last().unwrap(), Mode::Seated, "{what}");
        assert_eq!(
            out.events.first().unwrap().kind,
            EventKind::Opening,
            "{what}"
        );
        assert_eq!(
            out.events.last().unwrap().kind,
            EventKind::Seating,
            "{what}"
        );
        assert!(out.first_event(EventKind::PistonStop).is_some(), "{what}");
        assert!(
            out.events.len() < 100,
            "{what}: {} events",
            out.events.len()
        );
        assert_events_follow_the_mode_machine(&out, &p, true);
        // MODEL.md 3.3: 8 mm stroke (an overshoot past the piston stop while separated),
        // delay of a few ms, slow closing with the return opening at the overlap, fast with it
        // fully open.
        let max = m.max_lift_m.unwrap();
        assert!(max > 7.99e-3 && max < 9.5e-3, "{what}");
        let delay = m.opening_delay_s.unwrap();
        assert!(delay > 0.5e-3 && delay < 5e-3, "{what}");
        assert!(m.opening_time_s.unwrap() < 8e-3, "{what}");
        let (v_seat, t_close) = (m.seating_velocity_m_s.unwrap(), m.closing_time_s.unwrap());
        if u_close == MODE_A {
            assert!(v_seat > 0.1 && v_seat < 0.6, "{what}");
            assert!(t_close > 15e-3 && t_close < 45e-3, "{what}");
        } else {
            assert!(v_seat > 1.0 && v_seat < 5.0, "{what}");
            assert!(t_close < 6e-3, "{what}");
        }
        // pressure: from zero to about the supply at the stop, never below the vapour floor
        let p_max = out.pa_pa.iter().copied().fold(f64::MIN, f64::max);
        assert!(p_max > 0.9 * p_s && p_max < 1.3 * p_s, "{what}: {p_max}");
        assert!(out.pa_pa.iter().all(|&x| x >= p.p_min), "{what}");
        // the trace estimator of the seating speed agrees with the event
        let v_trace = metrics::seating_velocity_m_s(&out.t_s, &out.y_m).unwrap();
        assert!(
            (v_trace - v_seat).abs() < 0.03 * v_seat,
            "{what}: trace {v_trace}"
        );
    }
}

#[test]
fn halving_the_tolerance_moves_the_lift_less_than_half_a_micron() {
    let p = Params::default();
    let o = SimOptions::default();
    let half = SimOptions {
        rtol: o.rtol / 2.0,
        ..o
    };
    for (u_close, p_s) in [(MODE_A, 10e6), (MODE_B, 10e6), (MODE_A, 6e6), (MODE_B, 6e6)] {
        let (_, _, a) = sim_opts(&p, EffectSet::NONE, u_close, p_s, &o);
        let (_, _, b) = sim_opts(&p, EffectSet::NONE, u_close, p_s, &half);
        let d = rms_diff(&a.y_m, &b.y_m);
        assert!(d < 0.5e-6, "u_close {u_close}, p_S {p_s}: {d} m RMS");
        assert!(b.stats.steps > a.stats.steps);
    }
}

/// A mid-range, non-null value for every dynamic effect (bench-like magnitudes).
fn with_all_effects() -> (Params, EffectSet) {
    // The bench-lift drive (faster coil and chamber than the nominal seed drive), so that mode
    // A closes within the 60 ms trace with every effect on.
    let p = Params {
        L: 0.05,
        V0: 2e-6,
        k_v: 1e-12,
        K_QT: 6e-4,
        R_s: 1e10,
        C_s: 1e-12,
        a: 0.01,
        p_c0: 1e6,
        c_r: 3e-6,
        k_st: 5e7,
        c_st: 200.0,
        F_s: 20.0,
        v_s: 0.01,
        tau_m: 1e-4,
        R_l: 1e9,
        V_l: 1e-6,
        kappa: 2e-8,
        m_sp: 0.022,
        c_sp: 1.0,
        ..Params::default()
    };
    (
        p,
        Effect::ALL
            .into_iter()
            .filter(|e| e.acts_on(Target::Drive))
            .collect(),
    )
}

#[test]
fn halving_the_tolerance_with_every_effect_on_moves_the_lift_little() {
    let (p, eff) = with_all_effects();
    let o = SimOptions::default();
    for u_close in [MODE_A, MODE_B] {
        let (_, u, a) = sim_opts(&p, eff, u_close, 10e6, &o);
        let (_, _, b) = sim_opts(
            &p,
            eff,
            u_close,
            10e6,
            &SimOptions {
                rtol: o.rtol / 2.0,
                ..o
            },
        );
        let d = rms_diff(&a.y_m, &b.y_m);
        assert!(d < 0.5e-6, "u_close {u_close}: {d} m RMS");
        let m = metrics_of(&u, &a);
        assert!(
            m.max_lift_m.unwrap() > 7.9e-3 && m.closing_time_s.is_some(),
            "{m:?}"
        );
        assert!(a.events.len() < 300, "{} events", a.events.len());
    }
}

#[test]
fn every_effect_at_its_null_reproduces_the_baseline_bitwise() {
    let p = Params::default();
    let dynamic: Vec<Effect> = Effect::ALL
        .into_iter()
        .filter(|e| e.acts_on(Target::Drive))
        .collect();
    assert_eq!(dynamic.len(), 10);
    for u_close in [MODE_A, MODE_B] {
        let (_, _, base) = sim(&p, EffectSet::NONE, u_close);
        for &e in &dynamic {
            let (_, _, out) = sim(&p, EffectSet::NONE.with(e), u_close);
            assert!(out == base, "{e} at its null differs from the baseline");
        }
        let all: EffectSet = dynamic.iter().copied().collect();
        let (_, _, out) = sim(&p, all, u_close);
        assert!(
            out == base,
            "all effects at their nulls differ from the baseline"
        );
    }
    // Secondary parameters alone do not switch an effect on.
    let q = Params {
        C_s: 5e-12,
        c_st: 300.0,
        v_s: 0.1,
        V_l: 1e-5,
        c_sp: 3.0,
        ..p.clone()
    };
    let all: EffectSet = dynamic.iter().copied().collect();
    assert!(sim(&q, all, MODE_B).2 == sim(&p, EffectSet::NONE, MODE_B).2);
}

#[test]
fn static_only_effects_are_refused() {
    let p = Params::default();
    let (t, u) = bench_input(MODE_A);
    for e in Effect::ALL
        .into_iter()
        .filter(|e| !e.acts_on(Target::Drive))
    {
        let r = simulate_lift(
            &p,
            EffectSet::NONE.with(e),
            &run(&t, &u, 10e6),
            &SimOptions::default(),
        );
        assert!(
            matches!(r, Err(SimError::EffectNotApplicable { ref effect, .. }) if effect == e.name()),
            "{e}: {r:?}"
        );
    }
    let two = SimOptions {
        servovalve: ServovalveModel::TwoStage,
        ..SimOptions::default()
    };
    let r = simulate_lift(
        &p,
        EffectSet::NONE.with(Effect::SpoolFlowForce),
        &run(&t, &u, 10e6),
        &two,
    );
    assert!(matches!(r, Err(SimError::EffectNotApplicable { .. })));
}

#[test]
fn sensor_lag_delays_the_measured_lift_only() {
    let p = Params {
        tau_m: 2e-4,
        ..Params::default()
    };
    let (t, _, base) = sim(&p, EffectSet::NONE, MODE_B);
    let (_, _, lag) = sim(&p, EffectSet::NONE.with(Effect::SensorLag), MODE_B);
    // on the opening ramp a first-order lag delays by tau
    let d = t_cross(&t, &lag.y_m, 4e-3) - t_cross(&t, &base.y_m, 4e-3);
    assert!(d > 0.15e-3 && d < 0.25e-3, "delay {d}");
    assert!(
        rms_diff(&lag.y_true_m, &base.y_true_m) < 1e-7,
        "the valve itself must not move"
    );
}

#[test]
fn supply_dynamics_slows_the_opening_at_high_flow_only() {
    let p = Params {
        R_s: 2e10,
        C_s: 1e-13,
        ..Params::default()
    };
    let (_, u, base) = sim(&p, EffectSet::NONE, MODE_A);
    let (_, _, sd) = sim(&p, EffectSet::NONE.with(Effect::SupplyDynamics), MODE_A);
    let (mb, ms) = (metrics_of(&u, &base), metrics_of(&u, &sd));
    assert!(
        ms.opening_time_s.unwrap() > 1.05 * mb.opening_time_s.unwrap(),
        "{mb:?} {ms:?}"
    );
    // mode A closing draws nothing from the supply
    let (cb, cs) = (mb.closing_time_s.unwrap(), ms.closing_time_s.unwrap());
    assert!((cs - cb).abs() < 0.02 * cb, "{cb} {cs}");
}

#[test]
fn air_entrainment_slows_the_pressure_rise() {
    let p = Params {
        a: 0.02,
        ..Params::default()
    };
    let (t, u, base) = sim(&p, EffectSet::NONE, MODE_B);
    let (_, _, air) = sim(&p, EffectSet::NONE.with(Effect::AirEntrainment), MODE_B);
    let (tb, ta) = (t_cross(&t, &base.pa_pa, 2e6), t_cross(&t, &air.pa_pa, 2e6));
    assert!(
        ta > tb + 0.1e-3,
        "p_A reaches 2 MPa at {tb} (base) and {ta} (air)"
    );
    assert!(metrics_of(&u, &air).opening_delay_s > metrics_of(&u, &base).opening_delay_s);
}

#[test]
fn laminar_transition_slows_small_opening_flow_only() {
    let p = Params {
        p_c0: 5e6,
        ..Params::default()
    };
    let (_, u, base) = sim(&p, EffectSet::NONE, MODE_A);
    let (_, _, lam) = sim(&p, EffectSet::NONE.with(Effect::LaminarTransition), MODE_A);
    let (mb, ml) = (metrics_of(&u, &base), metrics_of(&u, &lam));
    // mode A closes through a 15 um opening: strongly laminar; the opening runs at 220 um
    assert!(
        ml.closing_time_s.unwrap() > 1.04 * mb.closing_time_s.unwrap(),
        "{mb:?} {ml:?}"
    );
    let (ob, ol) = (mb.opening_time_s.unwrap(), ml.opening_time_s.unwrap());
    assert!((ol - ob).abs() < 0.05 * ob, "{ob} {ol}");
}

#[test]
fn clearance_leakage_speeds_mode_a_closing() {
    let p = Params {
        c_r: 5e-6,
        ..Params::default()
    };
    let (_, u, base) = sim(&p, EffectSet::NONE, MODE_A);
    let (_, _, leak) = sim(&p, EffectSet::NONE.with(Effect::ClearanceLeakage), MODE_A);
    let (cb, cl) = (
        metrics_of(&u, &base).closing_time_s.unwrap(),
        metrics_of(&u, &leak).closing_time_s.unwrap(),
    );
    assert!(cl < 0.95 * cb, "closing {cb} -> {cl}");
    // at null input the lapped inlet leaks into the closed chamber: pressure before the edge
    assert!(
        leak.pa_pa[90] > 1e5 && base.pa_pa[90] == 0.0,
        "{} {}",
        leak.pa_pa[90],
        base.pa_pa[90]
    );
}

#[test]
fn seat_compliance_lets_the_valve_bounce_below_zero() {
    let p = Params {
        k_st: 2e7,
        c_st: 100.0,
        ..Params::default()
    };
    let (_, _, out) = sim(&p, EffectSet::NONE.with(Effect::SeatCompliance), MODE_B);
    assert!(
        out.y_rest_m < 0.0 && out.y_rest_m > -1e-4,
        "{}",
        out.y_rest_m
    );
    assert!(
        out.y_m[0].abs() < 1e-12,
        "measured lift starts at the sensor zero: {}",
        out.y_m[0]
    );
    assert!((out.y_true_m[0] - out.y_rest_m).abs() < 1e-12);
    assert!(out.mode.iter().all(|&m| m != Mode::Seated));
    let min = out.y_true_m.iter().copied().fold(f64::MAX, f64::min);
    assert!(
        min < out.y_rest_m - 1e-5,
        "impact compresses the seat: {min}"
    );
    let seatings = out
        .events
        .iter()
        .filter(|e| e.kind == EventKind::Seating)
        .count();
    assert!(seatings >= 2, "no bounce: {:?}", out.events);
    assert!(out.events.len() < 200);
    assert_events_follow_the_mode_machine(&out, &p, false);
    // a stiffer seat tends to the rigid one: the same seating speed at first contact
    let stiff = Params {
        k_st: 1e9,
        c_st: 5000.0,
        ..Params::default()
    };
    let (_, _, rig) = sim(&stiff, EffectSet::NONE, MODE_B);
    let (_, _, cmp) = sim(&stiff, EffectSet::NONE.with(Effect::SeatCompliance), MODE_B);
    let (a, b) = (
        rig.first_event(EventKind::Seating).unwrap(),
        cmp.first_event(EventKind::Seating).unwrap(),
    );
    assert!(
        (a.t_s - b.t_s).abs() < 2e-5
            && (a.velocity_m_s - b.velocity_m_s).abs() < 0.02 * a.velocity_m_s.abs()
    );
}

#[test]
fn stribeck_friction_raises_the_breakaway() {
    // The driving pressure rises fast (tens of MPa/ms), so a breakaway of 30 x F_t delays the
    // opening by some 10 us and the start of the slow mode-A closing by some 100 us.
    let p = Params {
        F_s: 150.0,
        v_s: 0.01,
        ..Params::default()
    };
    let (_, u, base) = sim(&p, EffectSet::NONE, MODE_A);
    let (_, _, st) = sim(&p, EffectSet::NONE.with(Effect::StribeckFriction), MODE_A);
    let (db, ds) = (
        metrics_of(&u, &base).opening_delay_s.unwrap(),
        metrics_of(&u, &st).opening_delay_s.unwrap(),
    );
    assert!(ds > db + 10e-6, "delay {db} -> {ds}");
    // mode A closing starts from rest at the stop: the release comes later too
    let release = |o: &LiftOutput| o.first_event(EventKind::StopRelease).unwrap().t_s;
    let (yb, ys) = (
        base.t_s[base.y_m.iter().rposition(|&y| y >= 7.9e-3).unwrap()],
        st.t_s[st.y_m.iter().rposition(|&y| y >= 7.9e-3).unwrap()],
    );
    assert!(ys > yb + 40e-6, "{yb} {ys}");
    assert!(
        (release(&st) - release(&base)).abs() < 1e-6,
        "the release rule has no friction"
    );
}

#[test]
fn spring_surge_adds_ripple() {
    let p = Params {
        m_sp: 0.022,
        c_sp: 0.5,
        ..Params::default()
    };
    let (t, _, base) = sim(&p, EffectSet::NONE, MODE_A);
    let (_, _, su) = sim(&p, EffectSet::NONE.with(Effect::SpringSurge), MODE_A);
    // total variation of the velocity during the slow mode-A closing
    let tv = |o: &LiftOutput| {
        let (a, b) = (
            t.partition_point(|&x| x < 25e-3),
            t.partition_point(|&x| x < 40e-3),
        );
        o.v_m_s[a..b]
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .sum::<f64>()
    };
    assert!(
        tv(&su) > 3.0 * tv(&base),
        "velocity variation {} -> {}",
        tv(&base),
        tv(&su)
    );
    // the lift itself is much the same (quasi-static spring force unchanged)
    assert!(rms_diff(&su.y_m, &base.y_m) < 0.3e-3);
}

#[test]
fn line_dynamics_delays_the_opening() {
    let p = Params {
        R_l: 1e10,
        V_l: 1e-6,
        ..Params::default()
    };
    let (_, u, base) = sim(&p, EffectSet::NONE, MODE_B);
    let (_, _, line) = sim(&p, EffectSet::NONE.with(Effect::LineDynamics), MODE_B);
    let (mb, ml) = (metrics_of(&u, &base), metrics_of(&u, &line));
    assert!(
        ml.opening_delay_s.unwrap() > mb.opening_delay_s.unwrap() + 50e-6,
        "{mb:?} {ml:?}"
    );
    assert!(ml.opening_time_s.unwrap() > mb.opening_time_s.unwrap());
}

#[test]
fn spool_flow_force_reduces_travel_and_flow() {
    let p = Params {
        kappa: 1e-7,
        ..Params::default()
    };
    let (t, u, base) = sim(&p, EffectSet::NONE, MODE_B);
    let (_, _, ff) = sim(&p, EffectSet::NONE.with(Effect::SpoolFlowForce), MODE_B);
    // during the opening (3-6 ms) the drop is large: the spool falls short of its travel
    let (a, b) = (
        t.partition_point(|&x| x < 4e-3),
        t.partition_point(|&x| x < 6e-3),
    );
    let max = |o: &LiftOutput| o.x_m[a..b].iter().copied().fold(f64::MIN, f64::max);
    assert!(max(&ff) < 0.9 * max(&base), "{} {}", max(&base), max(&ff));
    assert!(
        metrics_of(&u, &ff).opening_time_s.unwrap() > metrics_of(&u, &base).opening_time_s.unwrap()
    );
}

#[test]
fn gas_force_delays_the_opening() {
    let p = Params::default();
    let (t, u) = bench_input(MODE_B);
    let pc = vec![0.5e6; t.len()];
    let base = simulate_lift(
        &p,
        EffectSet::NONE,
        &run(&t, &u, 10e6),
        &SimOptions::default(),
    )
    .unwrap();
    let gas = simulate_lift(
        &p,
        EffectSet::NONE,
        &LiftRun {
            pcyl_pa: Some(&pc),
            ..run(&t, &u, 10e6)
        },
        &SimOptions::default(),
    )
    .unwrap();
    let (db, dg) = (
        metrics_of(&u, &base).opening_delay_s.unwrap(),
        metrics_of(&u, &gas).opening_delay_s.unwrap(),
    );
    assert!(dg > db, "{db} {dg}");
    // a preload override works the same way
    let pre = simulate_lift(
        &p,
        EffectSet::NONE,
        &LiftRun {
            spring_preload_n: Some(p.F_0 + p.seat_area() * 0.5e6),
            ..run(&t, &u, 10e6)
        },
        &SimOptions::default(),
    )
    .unwrap();
    let dp = metrics_of(&u, &pre).opening_delay_s.unwrap();
    assert!((dp - dg).abs() < 2e-6, "{dp} {dg}");
}

#[test]
fn current_input_skips_the_coil() {
    let p = Params::default();
    let (t, u) = bench_input(MODE_B);
    let i: Vec<f64> = u.iter().map(|&u| u / p.R).collect();
    let volt = simulate_lift(
        &p,
        EffectSet::NONE,
        &run(&t, &u, 10e6),
        &SimOptions::default(),
    )
    .unwrap();
    let cur = simulate_lift(
        &p,
        EffectSet::NONE,
        &LiftRun {
            input: Input::Current(&i),
            ..run(&t, &u, 10e6)
        },
        &SimOptions::default(),
    )
    .unwrap();
    assert_eq!(cur.i_a, i);
    // without the L/R lag the valve opens earlier, by about that lag
    let lag = p.L / p.R;
    let d = volt.first_event(EventKind::Opening).unwrap().t_s
        - cur.first_event(EventKind::Opening).unwrap().t_s;
    assert!(d > 0.6 * lag && d < 1.4 * lag, "{d} against L/R = {lag}");
}

#[test]
fn two_stage_servovalve_drives_a_sensible_lift() {
    let p = Params::default();
    let o = SimOptions {
        servovalve: ServovalveModel::TwoStage,
        ..SimOptions::default()
    };
    for u_close in [MODE_A, MODE_B] {
        let (_, u, out) = sim_opts(&p, EffectSet::NONE, u_close, 10e6, &o);
        let m = metrics_of(&u, &out);
        assert!(m.max_lift_m.unwrap() > 7.99e-3, "{m:?}");
        assert!(m.opening_delay_s.unwrap() < 5e-3, "{m:?}");
        assert_eq!(out.events.last().unwrap().kind, EventKind::Seating, "{m:?}");
        assert_events_follow_the_mode_machine(&out, &p, true);
        assert!(out.events.len() < 100);
    }
    // starts at the two-stage steady state (a current in the coil at t = 0 holds the spool)
    let (t, _) = bench_input(MODE_B);
    let u = vec![-2.0; t.len()];
    let out = simulate_lift(&p, EffectSet::NONE, &run(&t, &u, 10e6), &o).unwrap();
    let x0 = crate::servovalve::steady_spool(&p, ServovalveModel::TwoStage, -0.02, 0.0, 0.0);
    assert!(
        out.x_m
            .iter()
            .all(|&x| (x - x0).abs() < 1e-9 * x0.abs().max(1e-6)),
        "{x0} {:?}",
        &out.x_m[..3]
    );
}

#[test]
fn initial_pressure_is_the_runs_first_sample() {
    let p = Params::default();
    let (t, u) = bench_input(MODE_A);
    let out = simulate_lift(
        &p,
        EffectSet::NONE,
        &LiftRun {
            pa0_pa: 3e4,
            ..run(&t, &u, 10e6)
        },
        &SimOptions::default(),
    )
    .unwrap();
    assert_eq!(out.pa_pa[0], 3e4);
    assert_eq!(out.y_m[0], 0.0);
    // a pressure that already lifts the valve opens it at t = 0
    let out = simulate_lift(
        &p,
        EffectSet::NONE,
        &LiftRun {
            pa0_pa: 4e6,
            ..run(&t, &u, 10e6)
        },
        &SimOptions::default(),
    )
    .unwrap();
    assert_eq!(out.events[0].kind, EventKind::Opening);
    assert_eq!(out.events[0].t_s, 0.0);
    assert_eq!(out.mode[0], Mode::Together);
}

#[test]
fn bad_runs_are_errors_not_panics() {
    let p = Params::default();
    let (t, u) = bench_input(MODE_A);
    let o = SimOptions::default();
    let bad_len = simulate_lift(&p, EffectSet::NONE, &run(&t, &u[..10], 10e6), &o);
    assert!(matches!(bad_len, Err(SimError::InvalidInput(_))));
    let mut t2 = t.clone();
    t2[5] = t2[4];
    assert!(matches!(
        simulate_lift(&p, EffectSet::NONE, &run(&t2, &u, 10e6), &o),
        Err(SimError::InvalidInput(_))
    ));
    let mut u2 = u.clone();
    u2[7] = f64::NAN;
    assert!(matches!(
        simulate_lift(&p, EffectSet::NONE, &run(&t, &u2, 10e6), &o),
        Err(SimError::InvalidInput(_))
    ));
    assert!(simulate_lift(&p, EffectSet::NONE, &run(&t[..1], &u[..1], 10e6), &o).is_err());
    let neg = Params {
        V0: -1.0,
        ..p.clone()
    };
    assert!(matches!(
        simulate_lift(&neg, EffectSet::NONE, &run(&t, &u, 10e6), &o),
        Err(SimError::InvalidInput(_))
    ));
    let bad_opts = SimOptions { rtol: 0.0, ..o };
    assert!(simulate_lift(&p, EffectSet::NONE, &run(&t, &u, 10e6), &bad_opts).is_err());
}

/// Integrates from a chosen state (all inputs zero, spool closed).
fn free_run(
    p: &Params,
    eff: EffectSet,
    mode: Mode,
    rtol: f64,
    setup: impl Fn(&Drive, &mut crate::integrate::Vector),
) -> (Drive<'static>, LiftOutput) {
    let t: &'static [f64] = Box::leak(
        (0..3001)
            .map(|k| k as f64 * 2e-5)
            .collect::<Vec<_>>()
            .into_boxed_slice(),
    );
    let u: &'static [f64] = Box::leak(vec![0.0; t.len()].into_boxed_slice());
    let r = LiftRun {
        spring_preload_n: Some(p.F_0),
        ..run(t, u, 10e6)
    };
    let o = SimOptions {
        rtol,
        ..SimOptions::default()
    };
    let d = Drive::new(p, eff, &r, &o).unwrap();
    let mut s = d.initial_state(p, 0.0);
    setup(&d, &mut s);
    let out = integrate_run(&d, &r, &o, s, mode).unwrap();
    (d, out)
}

#[test]
fn separated_valve_conserves_mechanical_energy_without_damping() {
    // A spring preload of -100 N holds the valve alone at 5 mm, beyond a 2 mm piston stop: a
    // free oscillation that never rejoins.
    let base = Params {
        F_0: -100.0,
        y_pmax: 2e-3,
        C_v: 0.0,
        F_tv: 0.0,
        ..Params::default()
    };
    let y_eq = (base.m_v * base.g - base.F_0) / base.k;
    for damped in [false, true] {
        let p = if damped {
            Params {
                C_v: 2.0,
                ..base.clone()
            }
        } else {
            base.clone()
        };
        let (d, out) = free_run(&p, EffectSet::NONE, Mode::Separated, 1e-7, |d, s| {
            s[d.lay.y] = y_eq + 2e-3
        });
        assert!(out.mode.iter().all(|&m| m == Mode::Separated));
        let h: Vec<f64> = out
            .y_true_m
            .iter()
            .zip(&out.v_m_s)
            .map(|(&y, &v)| 0.5 * d.m_v * v * v + 0.5 * p.k * y * y + p.F_0 * y - p.m_v * p.g * y)
            .collect();
        let e_osc = 0.5 * p.k * 2e-3f64.powi(2);
        if damped {
            assert!(
                h.windows(2).all(|w| w[1] <= w[0] + 1e-5 * e_osc),
                "energy rises"
            );
            assert!(
                h[0] - h.last().unwrap() > 0.5 * e_osc,
                "damping removes energy"
            );
        } else {
            let drift = h.iter().map(|&x| (x - h[0]).abs()).fold(0.0, f64::max);
            assert!(drift < 1e-4 * e_osc, "energy drift {drift} of {e_osc}");
        }
    }
}

#[test]
fn spring_surge_node_exchanges_energy_without_gain() {
    // The separated valve of the test above with the spring's node excited: valve and node
    // exchange energy; the total (node state included, so stepped directly) is conserved.
    use crate::integrate::{Rodas4, Tolerance};
    let p = Params {
        F_0: -100.0,
        y_pmax: 2e-3,
        C_v: 0.0,
        F_tv: 0.0,
        m_sp: 0.022,
        c_sp: 0.0,
        ..Params::default()
    };
    let y_eq = (p.m_v * p.g - p.F_0) / p.k;
    let t: Vec<f64> = vec![0.0, 0.06];
    let u = vec![0.0; 2];
    let r = run(&t, &u, 10e6);
    let o = SimOptions::default();
    let d = Drive::new(&p, EffectSet::NONE.with(Effect::SpringSurge), &r, &o).unwrap();
    let (ky, kv, ks, kw) = (d.lay.y, d.lay.v, d.lay.ysp.unwrap(), d.lay.vsp.unwrap());
    let mut s = d.initial_state(&p, 0.0);
    s[ky] = y_eq + 1e-3;
    s[ks] = 0.5 * s[ky] + 0.3e-3;
    let energy = |s: &crate::integrate::Vector| {
        let (y, v, ysp, vsp) = (s[ky], s[kv], s[ks], s[kw]);
        0.5 * p.m_v * v * v
            + 0.5 * p.m_sp * vsp * vsp
            + p.k * (y - ysp).powi(2)
            + p.k * ysp * ysp
            + p.F_0 * y
            - p.m_v * p.g * y
    };
    let h0 = energy(&s);
    let e_osc = p.k * 0.3e-3f64.powi(2) * 2.0 + 0.5 * p.k * 1e-6;
    let mut atol = [0.0; crate::integrate::NMAX];
    for (k, a) in atol.iter_mut().enumerate().take(d.lay.n) {
        *a = 1e-7 * d.scale(k);
    }
    let tol = Tolerance {
        rtol: 1e-7,
        atol,
        h_max: 1e-4,
        h_min: 1e-14,
    };
    let sys = InMode {
        drive: &d,
        regime: Regime {
            mode: Mode::Separated,
            contact: Contact::Free,
        },
    };
    let mut st = Rodas4::new(1e-6);
    let (mut tt, mut drift, mut node_swing) = (0.0, 0.0f64, 0.0f64);
    while tt < 0.06 {
        let step = st.step(&sys, tt, &s, 0.06, &tol).unwrap();
        tt = step.t1;
        s = step.y1;
        assert!(s[ky] > p.y_pmax, "rejoined");
        drift = drift.max((energy(&s) - h0).abs());
        node_swing = node_swing.max((s[ks] - 0.5 * s[ky]).abs());
    }
    assert!(
        node_swing > 0.2e-3,
        "the node must oscillate relative to the valve"
    );
    assert!(drift < 1e-4 * e_osc, "energy drift {drift} of {e_osc}");
}

#[test]
fn isolated_chamber_and_valve_conserve_energy() {
    // Spool closed (laps), no leakage, no friction: valve, piston, spring and the oil column
    // form a conservative oscillator with energy
    // H = m v^2/2 + k y^2/2 + F_0 y - m g y - (p + E) V   (closed chamber, constant E).
    let p = Params {
        k_v: 0.0,
        C: 0.0,
        F_t: 0.0,
        ..Params::default()
    };
    let m = p.m_p + p.m_v;
    let y0 = 0.5e-3;
    let p0 = (p.F_0 + p.k * y0 - m * p.g) / p.A;
    let (_, out) = free_run(&p, EffectSet::NONE, Mode::Together, 1e-9, |d, s| {
        s[d.lay.y] = y0;
        s[d.lay.v] = 0.3;
        s[d.lay.pa] = p0;
    });
    assert!(
        out.mode.iter().all(|&m| m == Mode::Together),
        "left the free oscillation"
    );
    let h: Vec<f64> = (0..out.t_s.len())
        .map(|k| {
            let (y, v, pa) = (out.y_true_m[k], out.v_m_s[k], out.pa_pa[k]);
            0.5 * m * v * v + 0.5 * p.k * y * y + p.F_0 * y
                - m * p.g * y
                - (pa + p.E) * (p.V0 + p.A * y)
        })
        .collect();
    let e_osc = 0.5 * m * 0.3 * 0.3;
    let drift = h.iter().map(|&x| (x - h[0]).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-3 * e_osc, "energy drift {drift} of {e_osc}");
    // with viscous friction it only decreases
    let pd = Params {
        C: 20.0,
        ..p.clone()
    };
    let (_, out) = free_run(&pd, EffectSet::NONE, Mode::Together, 1e-9, |d, s| {
        s[d.lay.y] = y0;
        s[d.lay.v] = 0.3;
        s[d.lay.pa] = p0;
    });
    let h: Vec<f64> = (0..out.t_s.len())
        .map(|k| {
            let (y, v, pa) = (out.y_true_m[k], out.v_m_s[k], out.pa_pa[k]);
            0.5 * m * v * v + 0.5 * p.k * y * y + p.F_0 * y
                - m * p.g * y
                - (pa + p.E) * (p.V0 + p.A * y)
        })
        .collect();
    assert!(
        h.windows(2).all(|w| w[1] <= w[0] + 1e-4 * e_osc),
        "energy rises with damping"
    );
    assert!(h[0] - h.last().unwrap() > 0.5 * e_osc);
}

#[test]
fn chamber_oil_volume_balances() {
    // integral of net inflow = A * (piston travel) + integral of V/E dp, over a whole lift
    let p = Params::default();
    let law = EdgeLaw::new(&p, EffectSet::NONE);
    for u_close in [MODE_A, MODE_B] {
        let t: Vec<f64> = (0..=60_000).map(|k| k as f64 * 1e-6).collect();
        let u: Vec<f64> = t
            .iter()
            .map(|&t| {
                if t < 0.002 - 1e-9 {
                    0.0
                } else if t < 0.014 - 1e-9 {
                    10.0
                } else {
                    u_close
                }
            })
            .collect();
        let out = simulate_lift(
            &p,
            EffectSet::NONE,
            &run(&t, &u, 10e6),
            &SimOptions::default(),
        )
        .unwrap();
        assert!(
            out.pa_pa.iter().all(|&x| x > p.p_min + 2e3),
            "the floor would remove oil"
        );
        let y_p = |k: usize| match out.mode[k] {
            Mode::Seated => 0.0,
            Mode::Together => out.y_true_m[k],
            Mode::AtStop | Mode::Separated => p.y_pmax,
        };
        let q = |k: usize| {
            let x = out.x_m[k];
            let pa = out.pa_pa[k];
            law.flow(p.K_QS, x - p.x0S, 10e6, pa)
                - law.flow(p.K_QT, -x - p.x0T, pa, 0.0)
                - p.k_v * pa
        };
        let (mut inflow, mut compression) = (0.0, 0.0);
        for k in 0..t.len() - 1 {
            let dt = t[k + 1] - t[k];
            inflow += 0.5 * (q(k) + q(k + 1)) * dt;
            let vol = |j: usize| p.V0 + p.A * y_p(j);
            compression += 0.5 * (vol(k) + vol(k + 1)) / p.E * (out.pa_pa[k + 1] - out.pa_pa[k]);
        }
        let travel = p.A * (y_p(t.len() - 1) - y_p(0));
        let stroke_volume = p.A * p.y_pmax;
        let imbalance = inflow - travel - compression;
        assert!(
            imbalance.abs() < 2e-3 * stroke_volume,
            "u_close {u_close}: {imbalance:e} m^3 of {stroke_volume:e}"
        );
        // and the balance is not trivially zero: the oil in and out is of the stroke's order
        let pumped: f64 = (0..t.len() - 1)
            .map(|k| q(k).abs() * (t[k + 1] - t[k]))
            .sum();
        assert!(pumped > stroke_volume);
    }
}

#[test]
fn two_stage_defaults_have_the_reduced_gain_and_a_stable_loop() {
    let p = Params::default();
    let g = crate::servovalve::two_stage_gain(&p);
    assert!(
        (g / p.k_x - 1.0).abs() < 1e-3,
        "two-stage gain {g} vs k_x {}",
        p.k_x
    );
    // a spool released 20 um off its null settles back: the armature-spool loop is stable,
    // though lightly damped with the seed 003 values (spool mode ~139 Hz, damping ~0.06)
    let t: Vec<f64> = (0..3001).map(|k| k as f64 * 2e-5).collect();
    let u = vec![0.0; t.len()];
    let r = run(&t, &u, 10e6);
    let o = SimOptions {
        servovalve: ServovalveModel::TwoStage,
        ..SimOptions::default()
    };
    let d = Drive::new(&p, EffectSet::NONE, &r, &o).unwrap();
    let mut s = d.initial_state(&p, 0.0);
    s[d.lay.x] = 20e-6;
    let out = integrate_run(&d, &r, &o, s, Mode::Seated).unwrap();
    let amp = |a: usize, b: usize| out.x_m[a..b].iter().fold(0.0f64, |m, &x| m.max(x.abs()));
    let (early, late) = (amp(1, 500), amp(2500, 3001));
    assert!(early > 1e-6, "the release must be visible: {early}");
    assert!(late < 0.25 * early, "no decay: {early} -> {late}");
}

#[test]
fn noisy_measured_input_is_followed_without_stalling() {
    // +-20 mV of amplifier noise on every row: not treated as corners, no step explosion
    let p = Params::default();
    let (t, u) = bench_input(MODE_B);
    let mut rng = ehva_estimate::rng::Rng::seed(11);
    let un: Vec<f64> = u.iter().map(|&u| u + rng.range(-0.02, 0.02)).collect();
    let c = model::corners(&t, &un);
    assert!(
        c.major.len() <= 8 && c.rough,
        "{} major corners",
        c.major.len()
    );
    let c = model::corners(&t, &u);
    assert!(c.major.len() == 4 && !c.rough, "{:?}", c.major);
    let o = SimOptions::default();
    let clean = simulate_lift(&p, EffectSet::NONE, &run(&t, &u, 10e6), &o).unwrap();
    let noisy = simulate_lift(&p, EffectSet::NONE, &run(&t, &un, 10e6), &o).unwrap();
    assert!(
        rms_diff(&clean.y_m, &noisy.y_m) < 20e-6,
        "{}",
        rms_diff(&clean.y_m, &noisy.y_m)
    );
    // about one step per row, hardly any rejected
    let (n, c) = (noisy.stats, clean.stats);
    assert!(
        n.steps < t.len() + 2 * c.steps && n.rejected < n.steps / 10,
        "{n:?} vs {c:?}"
    );
}
