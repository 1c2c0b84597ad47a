use super::*;
use crate::drive::model::{Contact, InMode, Regime};
use crate::drive::EventKind;
use crate::edges::EdgeLaw;
use crate::integrate::{Vector, NMAX};
use crate::metrics::LiftMetrics;

/// The double-acting drive with overlapped 4-way edges (15-18 um, like a bench valve).
fn dparams() -> Params {
    Params {
        x_PA: 18e-6,
        x_AT: 15e-6,
        x_PB: 17e-6,
        x_BT: 16e-6,
        ..Params::default()
    }
}

/// 40 ms at 50 kHz: u 0 -> 10 V at 2 ms -> `u_close` at 14 ms.
fn input(u_close: f64) -> (Vec<f64>, Vec<f64>) {
    crate::drive::tests::step_input(2001, u_close)
}

fn lift_run<'a>(t: &'a [f64], u: &'a [f64], p_s: f64, pa0: f64) -> LiftRun<'a> {
    crate::drive::tests::run_from(t, u, p_s, pa0)
}

/// Simulates `u_close` at 10 MPa with the initial pressures of MODEL.md 3.4.
fn sim_with(p: &Params, eff: EffectSet, u_close: f64, o: &SimOptions) -> (Vec<f64>, LiftOutput) {
    let (t, u) = input(u_close);
    let (pa0, pb0) = initial_pressures(p, o.servovalve, Input::Voltage(&u), 10e6, None, None);
    let out = simulate_lift_double(p, eff, &lift_run(&t, &u, 10e6, pa0), pb0, o).unwrap();
    (u, out)
}

fn sim(p: &Params, eff: EffectSet, u_close: f64) -> (Vec<f64>, LiftOutput) {
    sim_with(p, eff, u_close, &SimOptions::default())
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn opens_to_the_stop_and_closes_hydraulically() {
    let p = dparams();
    let mut seat_speeds = Vec::new();
    for u_close in [-2.0, -10.0] {
        let (u, out) = sim(&p, EffectSet::NONE, u_close);
        let what = format!("u_close {u_close}: {:?}", out.events);
        assert_eq!(out.pb_pa.len(), out.t_s.len());
        let kinds: Vec<EventKind> = out.events.iter().map(|e| e.kind).collect();
        assert_eq!(
            kinds,
            [
                EventKind::Opening,
                EventKind::PistonStop,
                EventKind::StopRelease,
                EventKind::Seating
            ],
            "{what}"
        );
        // one body: never separated, the stop impact is plastic
        assert!(out.mode.iter().all(|&m| m != Mode::Separated), "{what}");
        assert!(out.y_true_m.iter().all(|&y| y <= p.y_pmax), "{what}");
        let m = LiftMetrics::from_output(&out, &u, Some(3000.0)).unwrap();
        let v_seat = m.seating_velocity_m_s.unwrap();
        if u_close == -10.0 {
            // MODEL.md 3.4: at -10 V this drive seats at 4-5 m/s
            assert!(v_seat > 3.5 && v_seat < 5.5, "{what}: {m:?}");
        }
        seat_speeds.push(v_seat);
        for (pa, pb) in out.pa_pa.iter().zip(&out.pb_pa) {
            assert!(*pa >= p.p_min && *pb >= p.p_min, "{what}");
            assert!(*pa < 1.3e7 && *pb < 1.3e7, "{what}");
        }
        // at the stop chamber A is at the supply and B drained
        let k = out.mode.iter().position(|&m| m == Mode::AtStop).unwrap() + 200;
        assert!(out.pa_pa[k] > 9e6 && out.pb_pa[k] < 1e6, "{what}");
    }
    // a smaller closing command opens the return less: a slower, still hydraulic, closing
    assert!(
        seat_speeds[0] > 0.3 && seat_speeds[0] < seat_speeds[1],
        "{seat_speeds:?}"
    );
}

#[test]
fn initial_pressures_follow_model_3_4() {
    let p = dparams();
    let m = ServovalveModel::Reduced;
    let at = |u: f64| initial_pressures(&p, m, Input::Voltage(&[u, u]), 8e6, None, None);
    assert_eq!(at(0.0), (0.0, 0.0)); // both inlets overlapped
    assert_eq!(at(10.0), (8e6, 0.0)); // PA open
    assert_eq!(at(-10.0), (0.0, 8e6)); // PB open
                                       // measured samples win
    let given = initial_pressures(&p, m, Input::Voltage(&[10.0]), 8e6, Some(1e5), Some(2e5));
    assert_eq!(given, (1e5, 2e5));
    // an underlapped valve is open on both sides at null
    let q = Params {
        x_PA: -5e-6,
        x_PB: -5e-6,
        ..p
    };
    assert_eq!(
        initial_pressures(&q, m, Input::Current(&[0.0]), 8e6, None, None),
        (8e6, 8e6)
    );
}

#[test]
fn both_chambers_balance_oil_volume() {
    // integral of net inflow = volume change by the piston + integral of V/E dp, per chamber
    let p = dparams();
    let law = EdgeLaw::new(&p, EffectSet::NONE);
    for u_close in [-2.0, -10.0] {
        let t: Vec<f64> = (0..=40_000).map(|k| k as f64 * 1e-6).collect();
        let u: Vec<f64> = t
            .iter()
            .map(|&t| match t {
                t if t < 0.002 - 1e-9 => 0.0,
                t if t < 0.014 - 1e-9 => 10.0,
                _ => u_close,
            })
            .collect();
        let o = SimOptions::default();
        let out = simulate_lift_double(&p, EffectSet::NONE, &lift_run(&t, &u, 10e6, 0.0), 0.0, &o)
            .unwrap();
        assert!(out.pa_pa.iter().all(|&x| x > p.p_min + 2e3));
        assert!(out.pb_pa.iter().all(|&x| x > p.p_min + 2e3));
        let y_p = |k: usize| match out.mode[k] {
            Mode::Seated => 0.0,
            Mode::AtStop => p.y_pmax,
            _ => out.y_true_m[k],
        };
        let q_a = |k: usize| {
            let (x, pa) = (out.x_m[k], out.pa_pa[k]);
            law.flow(p.K_PA, x - p.x_PA, 10e6, pa)
                - law.flow(p.K_AT, -x - p.x_AT, pa, 0.0)
                - p.k_v * pa
        };
        let q_b = |k: usize| {
            let (x, pb) = (out.x_m[k], out.pb_pa[k]);
            law.flow(p.K_PB, -x - p.x_PB, 10e6, pb)
                - law.flow(p.K_BT, x - p.x_BT, pb, 0.0)
                - p.k_v * pb
        };
        let vol_a = |k: usize| p.V0 + p.A * y_p(k);
        let vol_b = |k: usize| p.V0B + p.A_B * (p.y_pmax - y_p(k));
        let n = t.len();
        for (name, q, vol, pr) in [
            (
                "A",
                &q_a as &dyn Fn(usize) -> f64,
                &vol_a as &dyn Fn(usize) -> f64,
                &out.pa_pa,
            ),
            ("B", &q_b, &vol_b, &out.pb_pa),
        ] {
            let (mut inflow, mut compression, mut pumped) = (0.0, 0.0, 0.0);
            for k in 0..n - 1 {
                let dt = t[k + 1] - t[k];
                inflow += 0.5 * (q(k) + q(k + 1)) * dt;
                pumped += q(k).abs() * dt;
                compression += 0.5 * (vol(k) + vol(k + 1)) / p.E * (pr[k + 1] - pr[k]);
            }
            let swept = vol(n - 1) - vol(0);
            let imbalance = inflow - swept - compression;
            let stroke = p.A_B * p.y_pmax;
            assert!(
                imbalance.abs() < 2e-3 * stroke,
                "u_close {u_close}, chamber {name}: {imbalance:e} of {stroke:e}"
            );
            assert!(
                pumped > stroke,
                "chamber {name}: the balance is not trivial"
            );
        }
    }
}

/// Integrates a double drive from a chosen state with the spool at rest (zero input).
fn free_run(p: &Params, mode: Mode, setup: impl Fn(&Drive, &mut Vector)) -> LiftOutput {
    let t: Vec<f64> = (0..2001).map(|k| k as f64 * 2e-5).collect();
    let u = vec![0.0; t.len()];
    let r = lift_run(&t, &u, 10e6, 0.0);
    let o = SimOptions {
        rtol: 1e-9,
        ..SimOptions::default()
    };
    let mut d = Drive::new(p, EffectSet::NONE, &r, &o).unwrap();
    make_double(&mut d, p, 0.0).unwrap();
    let mut s = d.initial_state(p, 0.0);
    setup(&d, &mut s);
    integrate_run(&d, &r, &o, s, mode).unwrap()
}

#[test]
fn sealed_chambers_and_valve_conserve_energy() {
    // Spool at null behind its laps, no leakage, no friction: valve, spring and both oil
    // columns are a conservative oscillator with
    // H = m v^2/2 + k y^2/2 + F_0 y - m g y - sum (p + E) V   (each sealed chamber).
    let base = Params {
        k_v: 0.0,
        C: 0.0,
        F_t: 0.0,
        ..dparams()
    };
    let m = base.m_p + base.m_v;
    let y0 = 4e-3;
    let pb0 = 3e6;
    let pa0 = (base.F_0 + base.k * y0 - m * base.g + base.A_B * pb0) / base.A;
    let energy = |p: &Params, out: &LiftOutput| -> Vec<f64> {
        (0..out.t_s.len())
            .map(|k| {
                let (y, v) = (out.y_true_m[k], out.v_m_s[k]);
                0.5 * m * v * v + 0.5 * p.k * y * y + p.F_0 * y
                    - m * p.g * y
                    - (out.pa_pa[k] + p.E) * (p.V0 + p.A * y)
                    - (out.pb_pa[k] + p.E) * (p.V0B + p.A_B * (p.y_pmax - y))
            })
            .collect()
    };
    let start = |d: &Drive, s: &mut Vector| {
        s[d.lay.y] = y0;
        s[d.lay.v] = 0.5;
        s[d.lay.pa] = pa0;
        s[d.lay.pb.unwrap()] = pb0;
    };
    let out = free_run(&base, Mode::Together, start);
    assert!(
        out.mode.iter().all(|&m| m == Mode::Together),
        "left the oscillation"
    );
    let swing = out
        .y_true_m
        .iter()
        .map(|y| (y - y0).abs())
        .fold(0.0, f64::max);
    assert!(swing > 1e-6, "no oscillation");
    let h = energy(&base, &out);
    let e_osc = 0.5 * m * 0.5 * 0.5;
    let drift = h.iter().map(|&x| (x - h[0]).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-3 * e_osc, "energy drift {drift} of {e_osc}");
    // viscous friction only removes energy
    let damped = Params { C: 20.0, ..base };
    let out = free_run(&damped, Mode::Together, start);
    let h = energy(&damped, &out);
    assert!(
        h.windows(2).all(|w| w[1] <= w[0] + 1e-4 * e_osc),
        "energy rises"
    );
    assert!(h[0] - h.last().unwrap() > 0.5 * e_osc);
}

#[test]
fn blocked_ports_hold_the_pressures() {
    // Spool at null behind positive laps, valve seated (the net force keeps it closed),
    // k_v = 0: nothing flows, nothing moves, both pressures hold.
    let p = Params {
        k_v: 0.0,
        ..dparams()
    };
    let (pa0, pb0) = (3e6, 5e6);
    let set = |d: &Drive, s: &mut Vector| {
        s[d.lay.pa] = pa0;
        s[d.lay.pb.unwrap()] = pb0;
    };
    let out = free_run(&p, Mode::Seated, set);
    assert!(out.events.is_empty(), "{:?}", out.events);
    assert!(out.pa_pa.iter().all(|&x| (x - pa0).abs() < 1.0));
    assert!(out.pb_pa.iter().all(|&x| (x - pb0).abs() < 1.0));
    // the same at the stop (the net force holds it there)
    let hold = |d: &Drive, s: &mut Vector| {
        s[d.lay.y] = p.y_pmax;
        s[d.lay.pa] = 8e6;
        s[d.lay.pb.unwrap()] = 1e6;
    };
    let out = free_run(&p, Mode::AtStop, hold);
    assert!(out.events.is_empty(), "{:?}", out.events);
    assert!(out.pa_pa.iter().all(|&x| (x - 8e6).abs() < 1.0));
    assert!(out.pb_pa.iter().all(|&x| (x - 1e6).abs() < 1.0));
    // with chamber leakage both decay
    let leaky = Params {
        k_v: 1e-11,
        ..p.clone()
    };
    let out = free_run(&leaky, Mode::Seated, set);
    assert!(*out.pa_pa.last().unwrap() < 0.9 * pa0);
    assert!(*out.pb_pa.last().unwrap() < 0.9 * pb0);
}

#[test]
fn symmetric_valve_gives_mirrored_pressures() {
    // Symmetric edges, equal chamber volumes while seated, the valve held on its seat by a
    // large preload: the pressures under +u are those under -u with A and B exchanged.
    let p = Params {
        F_0: 5e3,
        K_PA: 6e-4,
        K_AT: 6e-4,
        K_PB: 6e-4,
        K_BT: 6e-4,
        x_PA: 15e-6,
        x_AT: 15e-6,
        x_PB: 15e-6,
        x_BT: 15e-6,
        A_B: 4e-5,
        V0B: Params::default().V0 - 4e-5 * 8e-3,
        ..Params::default()
    };
    let t: Vec<f64> = (0..1001).map(|k| k as f64 * 2e-5).collect();
    let wave = |sign: f64| -> Vec<f64> {
        t.iter()
            .map(|&t| {
                sign * if t < 2e-3 {
                    0.0
                } else {
                    10.0 * (300.0 * t).sin()
                }
            })
            .collect()
    };
    let (up, down) = (wave(1.0), wave(-1.0));
    let o = SimOptions::default();
    let a =
        simulate_lift_double(&p, EffectSet::NONE, &lift_run(&t, &up, 10e6, 0.0), 0.0, &o).unwrap();
    let b = simulate_lift_double(
        &p,
        EffectSet::NONE,
        &lift_run(&t, &down, 10e6, 0.0),
        0.0,
        &o,
    )
    .unwrap();
    assert!(a.events.is_empty() && b.events.is_empty());
    let swing = a.pa_pa.iter().copied().fold(0.0, f64::max);
    assert!(swing > 5e6, "the chambers must fill: {swing}");
    assert!(max_abs_diff(&a.pa_pa, &b.pb_pa) < 1e3);
    assert!(max_abs_diff(&a.pb_pa, &b.pa_pa) < 1e3);
    // underlapped at null (a symmetric bridge): both chambers settle at p_S/2
    let q = Params {
        x_PA: -10e-6,
        x_AT: -10e-6,
        x_PB: -10e-6,
        x_BT: -10e-6,
        k_v: 0.0,
        ..p
    };
    let t_long: Vec<f64> = (0..1001).map(|k| k as f64 * 2e-4).collect();
    let zero = vec![0.0; t_long.len()];
    let c = simulate_lift_double(
        &q,
        EffectSet::NONE,
        &lift_run(&t_long, &zero, 10e6, 0.0),
        0.0,
        &o,
    )
    .unwrap();
    assert!(
        (c.pa_pa.last().unwrap() - 5e6).abs() < 1e3,
        "{:?}",
        c.pa_pa.last()
    );
    assert!(
        (c.pb_pa.last().unwrap() - 5e6).abs() < 1e3,
        "{:?}",
        c.pb_pa.last()
    );
}

#[test]
fn effects_at_their_nulls_reproduce_the_baseline_bitwise() {
    let p = dparams();
    let applicable: Vec<Effect> = Effect::ALL
        .into_iter()
        .filter(|e| e.acts_on(Target::DriveDouble))
        .collect();
    assert_eq!(applicable.len(), 9);
    for u_close in [-2.0, -10.0] {
        let (_, base) = sim(&p, EffectSet::NONE, u_close);
        for &e in &applicable {
            let (_, out) = sim(&p, EffectSet::NONE.with(e), u_close);
            assert!(out == base, "{e} at its null differs from the baseline");
        }
        let all: EffectSet = applicable.iter().copied().collect();
        assert!(sim(&p, all, u_close).1 == base);
    }
}

#[test]
fn inapplicable_effects_are_refused() {
    let p = dparams();
    let (t, u) = input(-10.0);
    let r = lift_run(&t, &u, 10e6, 0.0);
    let o = SimOptions::default();
    for e in Effect::ALL
        .into_iter()
        .filter(|e| !e.acts_on(Target::DriveDouble))
    {
        let res = simulate_lift_double(&p, EffectSet::NONE.with(e), &r, 0.0, &o);
        assert!(
            matches!(res, Err(SimError::EffectNotApplicable { ref effect, .. }) if effect == e.name()),
            "{e}: {res:?}"
        );
    }
    assert!(simulate_lift_double(&p, EffectSet::NONE, &r, f64::NAN, &o).is_err());
    let bad = Params { A_B: 0.0, ..p };
    assert!(simulate_lift_double(&bad, EffectSet::NONE, &r, 0.0, &o).is_err());
}

#[test]
fn effects_act_on_the_double_drive() {
    // Each listed effect off its null changes the trace, and the B-side readings hold.
    let p = Params {
        R_s: 2e11,
        C_s: 5e-13,
        a: 0.01,
        c_r: 5e-6,
        p_c0: 2e5,
        R_l: 2e10,
        V_l: 2e-6,
        F_s: 30.0,
        v_s: 0.01,
        tau_m: 2e-4,
        m_sp: 0.02,
        c_sp: 2.0,
        kappa: 2e-8,
        ..dparams()
    };
    let (_, base) = sim(&p, EffectSet::NONE, -10.0);
    for e in Effect::ALL
        .into_iter()
        .filter(|e| e.acts_on(Target::DriveDouble))
    {
        let (_, out) = sim(&p, EffectSet::NONE.with(e), -10.0);
        let d = max_abs_diff(&out.y_m, &base.y_m);
        assert!(d > 1e-7, "{e} does not change the lift ({d} m)");
        assert_eq!(out.events.last().unwrap().kind, EventKind::Seating, "{e}");
    }
}

#[test]
fn halving_the_tolerance_moves_the_traces_little() {
    let p = dparams();
    let o = SimOptions::default();
    let half = SimOptions {
        rtol: o.rtol / 2.0,
        ..o
    };
    for u_close in [-2.0, -10.0] {
        let (_, a) = sim_with(&p, EffectSet::NONE, u_close, &o);
        let (_, b) = sim_with(&p, EffectSet::NONE, u_close, &half);
        let dy = max_abs_diff(&a.y_m, &b.y_m);
        assert!(dy < 0.5e-6, "u_close {u_close}: lift moves {dy} m");
        let dp = max_abs_diff(&a.pa_pa, &b.pa_pa).max(max_abs_diff(&a.pb_pa, &b.pb_pa));
        assert!(dp < 5e3, "u_close {u_close}: pressure moves {dp} Pa");
    }
}

#[test]
fn stepping_the_right_hand_side_matches_the_equations() {
    // One evaluation against MODEL.md 3.4 written out by hand (moving, spool open to A).
    let p = dparams();
    let t = [0.0, 1e-3];
    let u = [10.0, 10.0];
    let r = lift_run(&t, &u, 10e6, 0.0);
    let o = SimOptions::default();
    let mut d = Drive::new(&p, EffectSet::NONE, &r, &o).unwrap();
    make_double(&mut d, &p, 0.0).unwrap();
    let mut s = [0.0; NMAX];
    let (y, v, x, pa, pb) = (3e-3, 1.5, 1e-4, 4e6, 2e6);
    s[d.lay.y] = y;
    s[d.lay.v] = v;
    s[d.lay.x] = x;
    s[d.lay.pa] = pa;
    let kb = d.lay.pb.unwrap();
    s[kb] = pb;
    s[d.lay.i.unwrap()] = 0.1;
    let sys = InMode {
        drive: &d,
        regime: Regime {
            mode: Mode::Together,
            contact: Contact::Free,
        },
    };
    let mut ds = [0.0; NMAX];
    crate::integrate::System::rhs(&sys, 0.0, &s, &mut ds);
    let law = EdgeLaw::new(&p, EffectSet::NONE);
    let q_pa = law.flow(p.K_PA, x - p.x_PA, 10e6, pa);
    let q_at = law.flow(p.K_AT, -x - p.x_AT, pa, 0.0);
    let q_pb = law.flow(p.K_PB, -x - p.x_PB, 10e6, pb);
    let q_bt = law.flow(p.K_BT, x - p.x_BT, pb, 0.0);
    let dpa = p.E / (p.V0 + p.A * y) * (q_pa - q_at - p.A * v - p.k_v * pa);
    let dpb = p.E / (p.V0B + p.A_B * (p.y_pmax - y)) * (q_pb - q_bt + p.A_B * v - p.k_v * pb);
    let m = p.m_p + p.m_v;
    let acc = (p.A * pa - p.A_B * pb + m * p.g
        - (p.F_0 + p.k * y)
        - p.C * v
        - p.F_t * (v / p.v_e).tanh())
        / m;
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-30);
    assert!(rel(ds[d.lay.pa], dpa) < 1e-12, "{} {dpa}", ds[d.lay.pa]);
    assert!(rel(ds[kb], dpb) < 1e-12, "{} {dpb}", ds[kb]);
    assert!(rel(ds[d.lay.v], acc) < 1e-12, "{} {acc}", ds[d.lay.v]);
    assert_eq!(ds[d.lay.y], v);
}
