use super::dynamics::{
    frequency_response, fundamentals, simulate, ErOutput, Pilot, SineTest, TimeRun,
};
use super::stage::MainStage;
use super::*;
use crate::freqresp;

const LPM: f64 = 1.0e-3 / 60.0;

/// The seed 002 main stage (MODEL.md 6.3) on top of the defaults.
fn er_params() -> Params {
    Params {
        d_s: 0.008,
        m_s: 0.01086,
        c_s: 5.0,
        rho: 880.0,
        ..Params::default()
    }
}

fn law(p: &Params) -> ErLaw {
    ErLaw::new(p, EffectSet::NONE).unwrap()
}

#[test]
fn zero_field_resistance_matches_appendix_within_2_percent() {
    // MODEL.md 6.1: 0.475e9 Pa s/m^3 with the gap's mean diameter 16.9 mm (docs/READINGS.md)
    let p = Params::default();
    let r0 = law(&p).zero_field_resistance();
    assert!((r0 / 0.475e9 - 1.0).abs() < 0.02, "{r0:e}");
    // the law at zero field is this resistance, linear in Q
    let l = law(&p);
    let q = 3.5 * LPM;
    assert!((l.dp(q, 0.0) / (r0 * q) - 1.0).abs() < 1e-12);
    // the inner electrode's 15.9 mm would give 5.12e8, outside 2 %
    let inner = ErLaw { d_m: 0.0159, ..l };
    assert!((inner.zero_field_resistance() / 5.12e8 - 1.0).abs() < 0.005);
    assert!((inner.zero_field_resistance() / 0.475e9 - 1.0).abs() > 0.05);
}

#[test]
fn law_reproduces_the_model_md_table_with_its_diameter() {
    // MODEL.md 6.1 table (computed there with D = 15.9 mm), bar, to its two digits
    let l = ErLaw {
        d_m: 0.0159,
        ..law(&Params::default())
    };
    let table = [
        (1.5, [0.13, 3.6, 7.9, 12.5, 17.4, 22.5]),
        (3.5, [0.30, 4.8, 10.2, 16.1, 22.4, 28.8]),
        (7.0, [0.60, 6.0, 12.6, 19.8, 27.2, 35.0]),
    ];
    for (q, row) in table {
        for (e, want) in row.iter().enumerate() {
            let got = l.dp(q * LPM, e as f64) / 1e5;
            let tol = if e == 0 { 0.006 } else { 0.051 };
            assert!((got - want).abs() < tol, "Q {q} e {e}: {got} vs {want}");
        }
    }
}

#[test]
fn law_is_odd_in_flow_even_in_field_and_monotone() {
    let l = law(&Params::default());
    let q = 2.0 * LPM;
    assert_eq!(l.dp(-q, 3.0), -l.dp(q, 3.0));
    assert_eq!(l.dp(q, -3.0), l.dp(q, 3.0));
    assert_eq!(l.dp(0.0, 3.0), 0.0);
    let mut prev = 0.0;
    for k in 0..=50 {
        let v = l.dp(q, 0.1 * k as f64);
        assert!(v > prev, "dp must rise with the field");
        prev = v;
    }
}

#[test]
fn yield_stress_is_exactly_null_at_zero_and_a_plateau_otherwise() {
    let p = Params {
        k_ty: 0.0,
        ..Params::default()
    };
    let on = EffectSet::NONE.with(Effect::ErYieldStress);
    let (a, b) = (law(&p), ErLaw::new(&p, on).unwrap());
    for q in [0.5, 1.5, 7.0] {
        for e in [0.0, 2.0, 5.0] {
            assert_eq!(a.dp(q * LPM, e).to_bits(), b.dp(q * LPM, e).to_bits());
        }
    }
    // off by default even when k_ty is set; on, it adds 2 l tau_y / h at every flow
    let p = Params {
        k_ty: 200.0,
        ..Params::default()
    };
    assert_eq!(law(&p).k_ty, 0.0);
    let y = ErLaw::new(&p, on).unwrap();
    let plateau = 2.0 * p.l_er / p.h_er * 200.0 * 25.0;
    for q in [0.1, 1.5, 7.0] {
        let d = y.dp(q * LPM, 5.0) - law(&p).dp(q * LPM, 5.0);
        assert!((d / plateau - 1.0).abs() < 1e-12, "{d}");
    }
    assert!(ErLaw::new(&Params { k_ty: -1.0, ..p }, on).is_err());
}

#[test]
fn half_bridge_resonance_near_817_hz_with_damping_near_0p1() {
    let pilot = Pilot::new(&Params::default()).unwrap();
    let f = pilot.natural_frequency() / (2.0 * PI);
    assert!((f - 817.0).abs() < 5.0, "{f}");
    assert!((pilot.damping_ratio() - 0.10).abs() < 0.005);
    // T_4 derived (MODEL.md 6.2, reading 10) and the lag it gives
    assert!((pilot.t_4 - 0.250e-3).abs() < 0.001e-3, "{}", pilot.t_4);
    let inf = pilot.g_c(1e9).abs();
    assert!((inf - 0.63).abs() < 0.01, "{inf}");
    assert!(pilot.g_c(2.0 * PI * 500.0).arg() < 0.0, "G_C must lag");
}

#[test]
fn pilot_gain_matches_model_md_figures() {
    // MODEL.md 6.2: |G_p| = 0 dB at 100 Hz, +1.9 at 500, +10.9 at 817, +1.9 at 1 kHz, -11 at 1.5k
    let pilot = Pilot::new(&Params::default()).unwrap();
    let db = |f: f64| {
        let w = 2.0 * PI * f;
        20.0 * (pilot.g_c(w) * pilot.g_h(w)).abs().log10()
    };
    for (f, want, tol) in [
        (100.0, 0.0, 0.1),
        (500.0, 1.9, 0.1),
        (817.0, 10.9, 0.2),
        (1000.0, 1.9, 0.2),
        (1500.0, -11.0, 0.5),
    ] {
        assert!((db(f) - want).abs() < tol, "{f} Hz: {}", db(f));
    }
}

#[test]
fn symmetric_fields_give_zero_spool_force() {
    let p = er_params();
    let l = law(&p);
    let st = MainStage::new(&p, 18e6).unwrap();
    let (pa, pb) = control_pressures(&l, 3.5 * LPM, 2.5, 0.0);
    assert_eq!(st.control_force(pa - pb), 0.0);
    assert_eq!(st.load_flow(st.stroke(pa - pb), 18e6, 0.0, 0.0), 0.0);
    // and the response to +e_a is the mirror of -e_a
    let (pa1, pb1) = control_pressures(&l, 3.5 * LPM, 2.5, 1.0);
    let (pa2, pb2) = control_pressures(&l, 3.5 * LPM, 2.5, -1.0);
    assert_eq!(pa1 - pb1, -(pa2 - pb2));
    assert!(st.control_force(pa1 - pb1) > 0.0);
}

#[test]
fn flows_are_continuous_across_the_bridge() {
    // MODEL.md 6.2: at node A the source Q_0 splits into the lower valve's Q_2 and the spool's
    // displaced A x' (B receives it): C_h (p(t) - p(0)) = int (Q_0 - Q_2) dt -+ A (x(t) - x(0))
    // at every instant, on a field step through the whole valve.
    let p = Params {
        c_s: 20.0,
        ..er_params()
    };
    let l = law(&p);
    let st = MainStage::new(&p, 0.0).unwrap();
    let n = 4001;
    let dt = 5e-6;
    let t: Vec<f64> = (0..n).map(|k| k as f64 * dt).collect();
    let eb = vec![2.5; n];
    let ea: Vec<f64> = t
        .iter()
        .map(|&t| if t < 1e-3 { 0.0 } else { 1.0 })
        .collect();
    let q0 = 3.5 * LPM;
    let run = TimeRun {
        q0_m3s: q0,
        t_s: &t,
        e_b: &eb,
        e_a: &ea,
        substeps: 4,
    };
    let tr = simulate(&p, &l, Some(&st), &run).unwrap();
    let (mut int_a, mut int_b) = (0.0, 0.0);
    let mut worst = 0.0f64;
    for k in 1..n {
        int_a += 0.5 * dt * (2.0 * q0 - tr.q_lower_a_m3s[k] - tr.q_lower_a_m3s[k - 1]);
        int_b += 0.5 * dt * (2.0 * q0 - tr.q_lower_b_m3s[k] - tr.q_lower_b_m3s[k - 1]);
        let dx = st.area_m2 * (tr.x_m[k] - tr.x_m[0]);
        let ra = p.C_h * (tr.pa_pa[k] - tr.pa_pa[0]) - (int_a - dx);
        let rb = p.C_h * (tr.pb_pa[k] - tr.pb_pa[0]) - (int_b + dx);
        worst = worst.max(ra.abs()).max(rb.abs());
    }
    // the displaced volume is about A x = 5e-5 * 1e-3 m^3; the balance holds to 1e-4 of it
    let scale = st.area_m2 * tr.x_m[n - 1].abs();
    assert!(worst < 1e-4 * scale, "{worst:e} vs {scale:e}");
    // and the valve settles at the static law and the static stroke
    let (pa, pb) = control_pressures(&l, q0, 2.5, 1.0);
    assert!(
        (tr.pa_pa[n - 1] / pa - 1.0).abs() < 1e-3,
        "{} vs {pa}",
        tr.pa_pa[n - 1]
    );
    assert!((tr.pb_pa[n - 1] / pb - 1.0).abs() < 1e-3);
    assert!((tr.x_m[n - 1] / st.stroke(pa - pb) - 1.0).abs() < 1e-3);
    assert!((tr.q_lower_a_m3s[n - 1] / q0 - 1.0).abs() < 1e-3);
}

#[test]
fn frequency_domain_equals_time_domain_fundamental() {
    // the Hammerstein evaluation against integration + freqresp::fundamental, whole valve
    let p = er_params();
    let l = law(&p);
    let test = SineTest {
        q0_m3s: 3.5 * LPM,
        e_bias_kvmm: 2.5,
        e_amp_kvmm: 1.5,
        supply_pressure_pa: 0.0,
        spool_fixed: false,
        output: ErOutput::PA,
    };
    let f = 400.0;
    let want = fundamentals(&p, &l, &test, &[f]).unwrap()[0];
    let st = MainStage::new(&p, 0.0).unwrap();
    let t = freqresp::sine_times(f, 40, 128);
    let eb = vec![2.5; t.len()];
    let ea: Vec<f64> = t.iter().map(|&t| 1.5 * (2.0 * PI * f * t).sin()).collect();
    let run = TimeRun {
        q0_m3s: test.q0_m3s,
        t_s: &t,
        e_b: &eb,
        e_a: &ea,
        substeps: 4,
    };
    let tr = simulate(&p, &l, Some(&st), &run).unwrap();
    let n = t.len();
    let got = freqresp::fundamental(&t[n - 129..], &tr.pa_pa[n - 129..], f);
    assert!(
        (got.amplitude / want.amplitude - 1.0).abs() < 2e-3,
        "{got:?} vs {want:?}"
    );
    assert!((got.phase_rad - want.phase_rad).abs() < 2e-3);
}

#[test]
fn frequency_response_recovers_a_known_second_order_exactly() {
    // G_C off (T_4 = T_1: T_2 = T_1, T_3 = T_1), spool fixed: the pilot is G_h exactly
    let mut p = Params::default();
    p.T_2 = p.T_1;
    p.T_3 = p.T_1;
    let l = law(&p);
    let pilot = Pilot::new(&p).unwrap();
    assert!((pilot.t_4 - pilot.t_1).abs() < 1e-18);
    let test = SineTest {
        q0_m3s: 3.5 * LPM,
        e_bias_kvmm: 2.5,
        e_amp_kvmm: 2.0,
        supply_pressure_pa: 0.0,
        spool_fixed: true,
        output: ErOutput::PA,
    };
    let f: Vec<f64> = (1..=30).map(|k| 50.0 * k as f64).collect();
    let (amp, ph) = frequency_response(&p, &l, &test, &f, 1.0).unwrap();
    let (wn, z) = (pilot.natural_frequency(), pilot.damping_ratio());
    let mut prev = 0.0f64;
    for (k, &fk) in f.iter().enumerate() {
        let r = 2.0 * PI * fk / wn;
        let g0 = Cx::ONE / Cx::new(1.0 - (2.0 * PI / wn).powi(2), 2.0 * z * 2.0 * PI / wn);
        let g = Cx::ONE / Cx::new(1.0 - r * r, 2.0 * z * r);
        let want_db = 20.0 * (g.abs() / g0.abs()).log10();
        assert!(
            (amp[k] - want_db).abs() < 1e-9,
            "{fk}: {} vs {want_db}",
            amp[k]
        );
        let want_deg = -(2.0 * z * r).atan2(1.0 - r * r).to_degrees();
        assert!(want_deg <= prev + 1e-12);
        prev = want_deg;
        // the reference at 1 Hz has a tiny phase of its own; phases are absolute here
        assert!(
            (ph[k] - want_deg).abs() < 1e-9,
            "{fk}: {} vs {want_deg}",
            ph[k]
        );
    }
}

#[test]
fn with_the_spool_face_as_diaphragm_no_damping_reaches_233_hz() {
    // docs/READINGS.md "er": with A_d = A_s the displaced-flow loop gain stays below 0.04 at
    // 233 Hz, so the whole valve's p_A is within 1 dB of its 10 Hz value for every c_s >= 0
    let l = law(&er_params());
    let test = SineTest {
        q0_m3s: 3.5 * LPM,
        e_bias_kvmm: 2.5,
        e_amp_kvmm: 1.0,
        supply_pressure_pa: 0.0,
        spool_fixed: false,
        output: ErOutput::PA,
    };
    for k in 0..=50 {
        let p = Params {
            c_s: 10f64.powf(-3.0 + 0.12 * k as f64),
            ..er_params()
        };
        let (amp, _) = frequency_response(&p, &l, &test, &[233.0], 10.0).unwrap();
        assert!(amp[0].abs() < 1.0, "c_s {}: {} dB", p.c_s, amp[0]);
    }
    // a larger diaphragm displaces enough pilot flow to bring it 3 dB down there
    let p = Params {
        A_d: 2.8e-4,
        c_s: 2.5,
        ..er_params()
    };
    let (amp, _) = frequency_response(&p, &l, &test, &[233.0], 10.0).unwrap();
    assert!((amp[0] + 3.0).abs() < 0.3, "{}", amp[0]);
}

use dynamics::Cx;
