//! Simulation timings, plain `std::time` (no harness): `cargo bench -p ehva-sim`.
//!
//! Each case runs many times and reports the median wall time; the output is Markdown so it
//! can go into BENCHMARKS.md as printed. Sections: the lift trace (this file's owner: drive);
//! the static sweep is added as a further section below (see `main`).

use ehva_sim::drive::{simulate_lift, LiftRun, SimOptions};
use ehva_sim::{Effect, EffectSet, Input, Params, ServovalveModel, Target};
use std::hint::black_box;
use std::time::Instant;

/// Median wall time [s] of `reps` calls of `f` (after one warm-up call).
fn median_s<T>(reps: usize, mut f: impl FnMut() -> T) -> f64 {
    black_box(f());
    let mut times: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            black_box(f());
            t0.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[reps / 2]
}

/// A non-null, bench-like value for each dynamic effect.
fn effect_params(e: Effect) -> Vec<(&'static str, f64)> {
    match e {
        Effect::SupplyDynamics => vec![("R_s", 1e10), ("C_s", 1e-12)],
        Effect::AirEntrainment => vec![("a", 0.01)],
        Effect::LaminarTransition => vec![("p_c0", 1e6)],
        Effect::ClearanceLeakage => vec![("c_r", 3e-6)],
        Effect::SeatCompliance => vec![("k_st", 5e7), ("c_st", 200.0)],
        Effect::StribeckFriction => vec![("F_s", 20.0), ("v_s", 0.01)],
        Effect::SensorLag => vec![("tau_m", 1e-4)],
        Effect::LineDynamics => vec![("R_l", 1e9), ("V_l", 1e-6)],
        Effect::SpoolFlowForce => vec![("kappa", 2e-8)],
        Effect::SpringSurge => vec![("m_sp", 0.022), ("c_sp", 1.0)],
        _ => vec![],
    }
}

fn lift_section() {
    // One bench-lift trace: 60 ms at 50 kHz (3001 rows), 10 MPa, 0 -> 10 V at 2 ms -> mode A
    // (-1.2 V) or mode B (-10 V) at 14 ms.
    let t: Vec<f64> = (0..3001).map(|k| k as f64 * 2e-5).collect();
    let input = |u_close: f64| -> Vec<f64> {
        t.iter()
            .map(|&t| {
                if t < 0.002 - 1e-9 {
                    0.0
                } else if t < 0.014 - 1e-9 {
                    10.0
                } else {
                    u_close
                }
            })
            .collect()
    };
    let (ua, ub) = (input(-1.2), input(-10.0));
    let case = |name: &str, p: &Params, eff: EffectSet, o: &SimOptions, u: &[f64], reps: usize| {
        let r = LiftRun {
            t_s: &t,
            input: Input::Voltage(u),
            supply_pressure_pa: 10e6,
            tank_pressure_pa: 0.0,
            spring_preload_n: None,
            pcyl_pa: None,
            pa0_pa: 0.0,
        };
        let out = simulate_lift(p, eff, &r, o).unwrap();
        let s = median_s(reps, || simulate_lift(p, eff, &r, o).unwrap());
        println!(
            "| {name} | {:.3} | {} | {} | {} | {} |",
            s * 1e3,
            out.stats.steps,
            out.stats.rejected,
            out.stats.rhs_evals,
            out.events.len()
        );
    };
    let p = Params::default();
    let o = SimOptions::default();
    println!("## Simulation: one 60 ms lift trace, 3001 output rows, 10 MPa");
    println!();
    println!(
        "rtol = {:e} (SimOptions::default), median of repeated runs.",
        o.rtol
    );
    println!();
    println!("| case | median [ms] | steps | rejected | rhs evals | events |");
    println!("|---|---:|---:|---:|---:|---:|");
    case(
        "baseline, mode A (-1.2 V)",
        &p,
        EffectSet::NONE,
        &o,
        &ua,
        101,
    );
    case(
        "baseline, mode B (-10 V)",
        &p,
        EffectSet::NONE,
        &o,
        &ub,
        101,
    );
    let tight = SimOptions { rtol: 1e-7, ..o };
    case(
        "baseline, mode B, rtol 1e-7",
        &p,
        EffectSet::NONE,
        &tight,
        &ub,
        31,
    );
    let two = SimOptions {
        servovalve: ServovalveModel::TwoStage,
        ..o
    };
    case(
        "baseline, mode B, two-stage servovalve",
        &p,
        EffectSet::NONE,
        &two,
        &ub,
        31,
    );
    let mut all = EffectSet::NONE;
    let mut p_all = p.clone();
    for e in Effect::ALL.into_iter().filter(|e| e.acts_on(Target::Drive)) {
        let q = p.clone().with(effect_params(e)).unwrap();
        p_all = p_all.with(effect_params(e)).unwrap();
        all.insert(e);
        case(
            &format!("{e}, mode B"),
            &q,
            EffectSet::NONE.with(e),
            &o,
            &ub,
            31,
        );
    }
    case("all ten dynamic effects, mode B", &p_all, all, &o, &ub, 31);
    case("all ten dynamic effects, mode A", &p_all, all, &o, &ua, 31);
    println!();
}

/// One 801-point static sweep (the bench-flow-3way input, -10 V .. +10 V in 25 mV steps)
/// on every static stand, baseline and with the static effects.
fn statics_section() {
    use ehva_sim::statics::{simulate_static, Edge3, StaticRun, StaticTest, ValveKind};
    let u: Vec<f64> = (0..801).map(|k| -10.0 + 0.025 * k as f64).collect();
    let t: Vec<f64> = (0..801).map(|k| k as f64 * 0.01).collect();
    let i: Vec<f64> = u.iter().map(|v| v * 0.0025).collect();
    let p = Params {
        c_r: 3e-6,
        p_c0: 1e5,
        kappa: 2e-8,
        R_q: 1e12,
        h: 2e-4,
        tau_m: 0.05,
        G_p: 1e-10,
        ..Params::default()
    };
    let cases: [(&str, ValveKind, StaticTest, Input); 5] = [
        (
            "3-way no_load_flow PA (u_V)",
            ValveKind::ThreeWay,
            StaticTest::NoLoadFlow {
                edge: Some(Edge3::PA),
            },
            Input::Voltage(&u),
        ),
        (
            "4-way no_load_flow (i_A)",
            ValveKind::FourWay,
            StaticTest::NoLoadFlow { edge: None },
            Input::Current(&i),
        ),
        (
            "4-way blocked_load_pressure",
            ValveKind::FourWay,
            StaticTest::BlockedLoadPressure,
            Input::Current(&i),
        ),
        (
            "4-way internal_leakage",
            ValveKind::FourWay,
            StaticTest::InternalLeakage,
            Input::Current(&i),
        ),
        (
            "3-way internal_leakage",
            ValveKind::ThreeWay,
            StaticTest::InternalLeakage,
            Input::Voltage(&u),
        ),
    ];
    let all: EffectSet = Effect::ALL
        .into_iter()
        .filter(|e| e.acts_on(Target::StaticStand))
        .collect();
    println!("\n## Statics\n");
    println!("Command: `cargo bench -p ehva-sim`. One 801-point sweep, supply 6 MPa; effects at mid-range values.\n");
    println!("| stand | baseline [ms] | clearance_leakage [ms] | all static effects [ms] |");
    println!("|---|---:|---:|---:|");
    for (name, valve, test, input) in cases {
        let run = StaticRun {
            valve,
            test,
            supply_pressure_pa: 6e6,
            tank_pressure_pa: 0.0,
            input,
            dp_pa: None,
            t_s: Some(&t),
        };
        let go = |e: EffectSet| {
            median_s(51, || {
                simulate_static(&p, ServovalveModel::Reduced, e, &run).expect("static sweep")
            }) * 1e3
        };
        println!(
            "| {name} | {:.3} | {:.3} | {:.3} |",
            go(EffectSet::NONE),
            go(EffectSet::NONE.with(Effect::ClearanceLeakage)),
            go(all)
        );
    }
}

fn main() {
    lift_section();
    statics_section();
}
