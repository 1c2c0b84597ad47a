use super::*;
use crate::freqresp::{periodic_fundamental, PeriodicOptions};
use crate::ServovalveModel;

/// Seed 003 Table 1 (the shared symbols whose workbench defaults differ).
pub(crate) fn table1() -> Params {
    Params {
        d_s: 0.016,
        E: 1.1e9,
        rho: 850.0,
        ..Params::default()
    }
}

const P_S: f64 = 2.3e6;
const P_T: f64 = 1.0e5;

fn step_run(t: &[f64], i: &[f64]) -> (Vec<f64>, Vec<f64>) {
    (t.to_vec(), i.to_vec())
}

/// A step from 0 to `i1` at 1 ms, ramped over one 50 us sample, sampled every `dt` until `t_end`.
fn step(i1: f64, dt: f64, t_end: f64) -> (Vec<f64>, Vec<f64>) {
    let n = (t_end / dt).round() as usize;
    let t: Vec<f64> = (0..=n).map(|k| k as f64 * dt).collect();
    let i: Vec<f64> = t
        .iter()
        .map(|&t| i1 * ((t - 1e-3) / 50e-6).clamp(0.0, 1.0))
        .collect();
    step_run(&t, &i)
}

fn sim(p: &Params, e: EffectSet, t: &[f64], i: &[f64]) -> FlapperOutput {
    let run = ServoRun {
        t_s: t,
        i_a: i,
        supply_pressure_pa: P_S,
        tank_pressure_pa: P_T,
    };
    simulate_flapper(p, e, &run, &ServoOptions::default()).unwrap()
}

#[test]
fn neutral_flapper_gives_equal_nozzle_pressures_at_the_divider() {
    let v = Flapper::new(&table1(), EffectSet::NONE, P_S, P_T).unwrap();
    let r = v.rest(0.0).unwrap();
    assert!(r.theta_rad.abs() < 1e-12, "{r:?}");
    assert!((r.p1l_pa - r.p1d_pa).abs() < 1e-6, "{r:?}");
    // the orifice-nozzle divider: G_o^2 (p_S - p) = (G_n x_f0)^2 (p - p_T)
    let p = table1();
    let g_o = p.c_dn * PI * p.d_o * p.d_o / 4.0 * (2.0 / p.rho).sqrt();
    let g_n = p.c_dn * PI * p.d_n * p.x_f0 * (2.0 / p.rho).sqrt();
    let divider = (g_o * g_o * P_S + g_n * g_n * P_T) / (g_o * g_o + g_n * g_n);
    assert!((r.p1l_pa - divider).abs() < 1e-6, "{} {divider}", r.p1l_pa);
    assert!(r.x_m.abs() < 1e-15);
}

#[test]
fn rest_state_obeys_the_torque_balance_and_the_feedback_spring_law() {
    let p = table1();
    let v = Flapper::new(&p, EffectSet::NONE, P_S, P_T).unwrap();
    let i = 0.012;
    let r = v.rest(i).unwrap();
    let tip = v.l_fb * r.theta_rad + r.x_m;
    let tj = v.jet_torque(r.theta_rad, r.p1l_pa, r.p1d_pa);
    // the full balance of MODEL.md 1.4 at rest ...
    let lhs = p.k_i * i;
    let rhs = p.k_a * r.theta_rad + p.k_s * v.l_fb * tip + tj;
    assert!((lhs - rhs).abs() < 1e-12 * lhs, "{lhs} {rhs}");
    // ... in which the jet torque is a few per cent: k_i i ~ k_s l_fb (l_fb theta + x)
    let spring = p.k_s * v.l_fb * tip;
    assert!((spring / lhs - 1.0).abs() < 0.06, "{spring} vs {lhs}");
    // flows balanced and the spool in equilibrium: every derivative vanishes
    let mut y = [0.0; NMAX];
    (y[0], y[2], y[3], y[4]) = (r.theta_rad, r.p1l_pa, r.p1d_pa, r.x_m);
    let mut dy = [0.0; NMAX];
    v.rhs(i, &y, &mut dy);
    assert!(dy[1].abs() < 1e-6, "{dy:?}");
    assert!(dy[2].abs() < 1e-3 && dy[3].abs() < 1e-3, "{dy:?}");
    assert!(dy[5].abs() < 1e-6, "{dy:?}");
    // and a simulated step settles there
    let (t, iv) = step(i, 50e-6, 0.06);
    let o = sim(&p, EffectSet::NONE, &t, &iv);
    let xf = *o.x_m.last().unwrap();
    assert!((xf / r.x_m - 1.0).abs() < 1e-4, "{xf} {}", r.x_m);
}

/// Trapezoidal integral of `f` over the rows.
fn trapz(t: &[f64], f: &[f64]) -> f64 {
    t.windows(2)
        .zip(f.windows(2))
        .map(|(t, f)| 0.5 * (t[1] - t[0]) * (f[0] + f[1]))
        .sum()
}

#[test]
fn pilot_flow_and_mechanical_energy_balance() {
    let p = table1();
    let v = Flapper::new(&p, EffectSet::NONE, P_S, P_T).unwrap();
    let (t, i) = step(0.012, 2e-6, 0.012);
    let o = sim(&p, EffectSet::NONE, &t, &i);
    let (c_c, a_s, _) = v.chamber();
    let n = t.len() - 1;
    // flow: C_c dp_1L + A_s dx = integral of (orifice - nozzle - leakage), per chamber
    for left in [true, false] {
        let net: Vec<f64> = (0..=n)
            .map(|k| {
                let (ql, qd) = v.chamber_flows(o.theta_rad[k], o.p1l_pa[k], o.p1d_pa[k]);
                if left {
                    ql
                } else {
                    qd
                }
            })
            .collect();
        let (p1, sgn) = if left {
            (&o.p1l_pa, 1.0)
        } else {
            (&o.p1d_pa, -1.0)
        };
        let stored = c_c * (p1[n] - p1[0]) + sgn * a_s * (o.x_m[n] - o.x_m[0]);
        let inflow = trapz(&t, &net);
        let scale = a_s * (o.x_m[n] - o.x_m[0]).abs();
        assert!(
            (stored - inflow).abs() < 1e-3 * scale,
            "left {left}: stored {stored:e} inflow {inflow:e}"
        );
    }
    // mechanical energy: d/dt (kinetic + spring) = power of the torque motor, nozzle forces,
    // end pressures and viscous losses
    let k_ff = v.k_sp - p.k_s;
    let energy = |k: usize| {
        let tip = v.l_fb * o.theta_rad[k] + o.x_m[k];
        0.5 * p.J * o.theta_rate_rad_s[k].powi(2)
            + 0.5 * p.m_s * o.x_rate_m_s[k].powi(2)
            + 0.5 * p.k_a * o.theta_rad[k].powi(2)
            + 0.5 * p.k_s * tip * tip
            + 0.5 * k_ff * o.x_m[k].powi(2)
    };
    let power: Vec<f64> = (0..=n)
        .map(|k| {
            let (th, thd, xd) = (o.theta_rad[k], o.theta_rate_rad_s[k], o.x_rate_m_s[k]);
            let tj = v.jet_torque(th, o.p1l_pa[k], o.p1d_pa[k]);
            thd * (p.k_i * o.i_e_a[k] - p.c_phi * thd - tj)
                + xd * (a_s * (o.p1l_pa[k] - o.p1d_pa[k]) - v.c_sp * xd)
        })
        .collect();
    let de = energy(n) - energy(0);
    let work = trapz(&t, &power);
    assert!(de > 0.0);
    assert!((de - work).abs() < 1e-3 * de, "dE {de:e} work {work:e}");
}

#[test]
fn effects_at_their_nulls_are_the_baseline_bitwise_and_act_off_them() {
    let p = table1();
    let (t, i) = step(0.012, 50e-6, 0.03);
    let base = sim(&p, EffectSet::NONE, &t, &i);
    let all = EffectSet::NONE
        .with(Effect::SpoolFriction)
        .with(Effect::Hysteresis)
        .with(Effect::FlapperNullBias);
    assert_eq!(sim(&p, all, &t, &i), base);
    // parameters of switched-off effects are ignored
    let off = Params {
        F_ts: 1.0,
        h: 1e-3,
        x_fb: 1e-6,
        ..p.clone()
    };
    assert_eq!(sim(&off, EffectSet::NONE, &t, &i), base);

    let last = |o: &FlapperOutput| *o.x_m.last().unwrap();
    // hysteresis: the step from rest ends short by h of current
    let h = 1e-3;
    let ph = Params { h, ..p.clone() };
    let oh = sim(&ph, EffectSet::NONE.with(Effect::Hysteresis), &t, &i);
    let v = Flapper::new(&p, EffectSet::NONE, P_S, P_T).unwrap();
    let short = v.rest(0.012 - h).unwrap().x_m;
    assert!(
        (last(&oh) / short - 1.0).abs() < 1e-3,
        "{} {short}",
        last(&oh)
    );
    // flapper_null_bias: the spool sits near l_fb x_fb / r_f at zero current
    let x_fb = 1e-6;
    let pb = Params { x_fb, ..p.clone() };
    let eb = EffectSet::NONE.with(Effect::FlapperNullBias);
    let ob = sim(&pb, eb, &t, &i);
    let x0 = ob.x_m[0];
    let expect = (p.r_f + p.b_f) * x_fb / p.r_f;
    assert!((x0 / expect - 1.0).abs() < 0.1, "{x0} {expect}");
    assert!(ob.q_m3s[0] > 0.0 && last(&ob) > last(&base));
    // spool_friction: the same final position within the friction band, less overshoot
    let pf = Params {
        F_ts: 0.2,
        ..p.clone()
    };
    let of = sim(&pf, EffectSet::NONE.with(Effect::SpoolFriction), &t, &i);
    let peak = |o: &FlapperOutput| o.x_m.iter().fold(f64::MIN, |a, &b| a.max(b));
    assert!(peak(&of) - last(&of) <= peak(&base) - last(&base));
    assert!(of.x_m != base.x_m);
}

#[test]
fn seed003_step_has_the_shape_of_figs_2_to_6() {
    let p = table1();
    // the conditions ehva fit reads off the figures (datasets/seed003-readings)
    let (p_s, i1) = (2.2976e6, 0.012441);
    let t: Vec<f64> = (0..=400).map(|k| k as f64 * 5e-5).collect();
    let i: Vec<f64> = t.iter().map(|&t| if t > 0.0 { i1 } else { 0.0 }).collect();
    let run = ServoRun {
        t_s: &t,
        i_a: &i,
        supply_pressure_pa: p_s,
        tank_pressure_pa: P_T,
    };
    let o = simulate_flapper(&p, EffectSet::NONE, &run, &ServoOptions::default()).unwrap();
    let max = |v: &[f64]| v.iter().fold(f64::MIN, |a, &b| a.max(b));
    let min = |v: &[f64]| v.iter().fold(f64::MAX, |a, &b| a.min(b));
    let last = |v: &[f64]| v[v.len() - 1];
    // Fig. 2: the flapper swings out, back past the null (the axis starts at -0.05), settles
    let rel: Vec<f64> = o.theta_rad.iter().map(|th| p.r_f * th / p.x_f0).collect();
    assert!(max(&rel) > 0.15 && min(&rel) < 0.0 && min(&rel) > -0.05);
    assert!(last(&rel).abs() < 0.1 * max(&rel));
    // Fig. 3 and 6 within their axes; Fig. 5 settles at the reading after an overshoot
    let pd = o.pd_pa();
    assert!(min(&pd) >= 0.0 && max(&pd) < 6000.0, "{}", max(&pd));
    assert!(max(&o.q_m3s) < 6e-5 && min(&o.q_m3s) > -1e-5);
    assert!(
        (last(&o.x_m) / 3.4e-5 - 1.0).abs() < 2e-3,
        "{}",
        last(&o.x_m)
    );
    assert!((1.0..1.2).contains(&(max(&o.x_m) / last(&o.x_m))));
    // Fig. 4: the nozzle pressures part symmetrically about the null 7.69e5 Pa
    let (up, down) = (last(&o.p1l_pa) - 7.69e5, 7.69e5 - last(&o.p1d_pa));
    assert!(up > 0.0 && (up / down - 1.0).abs() < 0.05, "{up} {down}");
    assert!((o.p1l_pa[0] - 7.69e5).abs() < 300.0);
}

#[test]
fn reduced_spool_sine_recovers_its_second_order_exactly() {
    let p = Params::default();
    let (wn, z) = (p.w_v, p.z_v);
    let opts = PeriodicOptions {
        samples_per_period: 128,
        settle_s: 0.03,
        ..PeriodicOptions::default()
    };
    for f in [10.0, 120.0, 400.0] {
        let g = periodic_fundamental(f, &opts, |t| {
            let i: Vec<f64> = t.iter().map(|&t| 0.01 * (2.0 * PI * f * t).sin()).collect();
            let run = ServoRun {
                t_s: t,
                i_a: &i,
                supply_pressure_pa: 1e7,
                tank_pressure_pa: 0.0,
            };
            simulate_spool(
                &p,
                ServovalveModel::Reduced,
                EffectSet::NONE,
                &run,
                &ServoOptions::default(),
            )
            .map(|o| o.x_m)
        })
        .unwrap();
        let r = 2.0 * PI * f / wn;
        let (re, im) = (1.0 - r * r, 2.0 * z * r);
        let amp = 0.01 * p.k_x / re.hypot(im);
        // the input is linear between the 128 samples per period: its fundamental is
        // sinc^2(pi/128) of the sine's
        let s = (PI / 128.0).sin() / (PI / 128.0);
        assert!(
            (g.amplitude / (amp * s * s) - 1.0).abs() < 1e-4,
            "{f}: {g:?} {amp}"
        );
        assert!((g.phase_rad + im.atan2(re)).abs() < 1e-4, "{f}: {g:?}");
    }
}

#[test]
fn tightening_the_solver_tolerance_moves_the_step_negligibly() {
    let p = table1();
    let (t, i) = step(0.012, 50e-6, 0.02);
    let run = ServoRun {
        t_s: &t,
        i_a: &i,
        supply_pressure_pa: P_S,
        tank_pressure_pa: P_T,
    };
    let at = |rtol: f64| {
        let opts = ServoOptions {
            rtol,
            ..ServoOptions::default()
        };
        simulate_flapper(&p, EffectSet::NONE, &run, &opts).unwrap()
    };
    let (a, b) = (at(ServoOptions::default().rtol), at(1e-10));
    let dev = |u: &[f64], v: &[f64]| {
        let span = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        u.iter()
            .zip(v)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
            / span
    };
    assert!(
        dev(&a.q_m3s, &b.q_m3s) < 1e-5,
        "{}",
        dev(&a.q_m3s, &b.q_m3s)
    );
    let pd = |o: &FlapperOutput| o.pd_pa();
    assert!(dev(&pd(&a), &pd(&b)) < 1e-4);
    // nozzle pressures to well under a pascal
    let dp = a
        .p1l_pa
        .iter()
        .zip(&b.p1l_pa)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(dp < 1.0, "{dp}");
}
