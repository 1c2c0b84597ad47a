//! The search on a toy plant whose optimum is known in closed form.
//!
//! The toy valve moves from its lift `y0` (one per draw) at a speed set by the command,
//! `c * max(-u, 0)`, with no inertia: it seats at the speed of the level it is under. With a
//! full-return step of speed `V`, any command seats every draw at `s` or less only if the
//! distance between the lowest and the highest lift is covered at speeds `<= s`, after the
//! lowest draw's lift has been covered at `V` at best, so within `T`:
//! `s >= (y_max - y_min) / (T - y_min / V)`, which the searches must approach.

use super::*;
use crate::plant::{Outcome, Plant};

struct Toy {
    lifts_m: Vec<f64>,
    c: f64,
    dt_s: f64,
}

impl Plant for Toy {
    fn n_draws(&self) -> usize {
        self.lifts_m.len()
    }
    fn dt_s(&self) -> f64 {
        self.dt_s
    }
    fn outcome(
        &self,
        cmd: &ClosingCommand,
        draw: usize,
        window_s: f64,
    ) -> Result<Outcome, DesignError> {
        let y0 = self.lifts_m[draw];
        let mut phases: Vec<(f64, f64)> = cmd
            .steps
            .iter()
            .map(|s| (s.samples as f64 * self.dt_s, s.level_v))
            .collect();
        phases.push((f64::INFINITY, cmd.hold_v));
        let (mut t, mut y) = (0.0, y0);
        for (d, u) in phases {
            let v = self.c * (-u).max(0.0);
            let d = d.min(window_s - t);
            if v > 0.0 && y - v * d <= 0.0 {
                return Ok(Outcome {
                    closing_time_s: Some(t + y / v),
                    seating_velocity_m_s: Some(v),
                    lift_held: true,
                    reopened: false,
                    remaining: 0.0,
                });
            }
            y -= v * d;
            t += d;
            if t >= window_s {
                break;
            }
        }
        Ok(Outcome {
            closing_time_s: None,
            seating_velocity_m_s: None,
            lift_held: true,
            reopened: false,
            remaining: y / y0,
        })
    }
}

fn toy() -> Toy {
    Toy {
        // draw 0 is the nominal lift; the highest is chosen so that the optimum level is not
        // on the 1 mV grid (no tie with the limit)
        lifts_m: vec![2.1e-3, 2.01e-3, 2.2037e-3, 2.05e-3, 2.15e-3, 2.12e-3],
        c: 0.1,
        dt_s: 2e-5,
    }
}

fn spec() -> DesignSpec {
    let mut s = DesignSpec::new(4e-3);
    s.screen = 48;
    s.starts = 3;
    s.max_iters = 80;
    s
}

/// The closed-form infimum of the worst seating velocity over `draws`.
fn bound(t: &Toy, draws: &[usize], t_max: f64) -> f64 {
    let ys: Vec<f64> = draws.iter().map(|&d| t.lifts_m[d]).collect();
    let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ys.iter().copied().fold(0.0, f64::max);
    let v_fast = t.c * 10.0;
    (hi - lo).max(0.0) / (t_max - lo / v_fast)
}

#[test]
fn finds_the_closed_form_optimum_and_honours_the_constraints() {
    let toy = toy();
    let all: Vec<usize> = (0..toy.n_draws()).collect();
    let sp = spec();
    let d = optimise(&toy, &all, &sp).unwrap();
    let s_star = bound(&toy, &all, sp.search_limit_s());
    let worst = d.score.worst_seating_velocity_m_s.unwrap();
    assert!(d.score.feasible, "{d:?}");
    // a one-sample-too-short fast step already costs 14 %
    assert!(
        worst >= s_star * (1.0 - 1e-9) && worst <= 1.1 * s_star,
        "worst {worst}, bound {s_star}, {d:?}"
    );
    for k in all {
        let o = toy.outcome(&d.command, k, sp.window_s()).unwrap();
        assert!(meets(&o, sp.search_limit_s()), "draw {k}: {o:?}");
    }
}

#[test]
fn robust_design_beats_the_nominal_one_on_the_worst_draw() {
    let toy = toy();
    let all: Vec<usize> = (0..toy.n_draws()).collect();
    let sp = spec();
    let robust = optimise(&toy, &all, &sp).unwrap();
    let nominal = optimise(&toy, &[0], &sp).unwrap();
    let on_all = score(&toy, &all, &nominal.command, &sp).unwrap();
    let worst_r = robust.score.worst_seating_velocity_m_s.unwrap();
    // a draw that does not seat counts as infinitely hard
    let worst_n = on_all.worst_seating_velocity_m_s.unwrap_or(f64::INFINITY);
    assert!(robust.score.feasible);
    assert!(
        worst_r < 0.5 * worst_n && robust.score.cost < 0.5 * on_all.cost,
        "robust {worst_r}, nominal design {worst_n} ({on_all:?})"
    );
    // the price: on the nominal draw alone the nominal design is the softer one
    let nom_r = toy.outcome(&robust.command, 0, sp.window_s()).unwrap();
    let nom_n = toy.outcome(&nominal.command, 0, sp.window_s()).unwrap();
    assert!(nom_n.seating_velocity_m_s.unwrap() < nom_r.seating_velocity_m_s.unwrap());
}

#[test]
fn a_limit_below_the_fastest_closing_is_refused() {
    let toy = toy();
    let mut sp = spec();
    // full return covers 2.1 mm in 2.1 ms
    sp.max_closing_time_s = 2.0e-3;
    let e = optimise(&toy, &[0], &sp).unwrap_err();
    assert!(
        e.is_bad_input() && e.to_string().contains("shorter than physically possible"),
        "{e}"
    );
}

#[test]
fn penalties_order_the_constraint_violations() {
    let ok = Outcome {
        closing_time_s: Some(3e-3),
        seating_velocity_m_s: Some(0.05),
        lift_held: true,
        reopened: false,
        remaining: 0.0,
    };
    let t = 4e-3;
    assert_eq!(draw_cost(&ok, t), 0.05);
    assert!(meets(&ok, t));
    let late = Outcome {
        closing_time_s: Some(4.4e-3),
        ..ok
    };
    let reopened = Outcome {
        reopened: true,
        ..ok
    };
    let unseated = Outcome {
        closing_time_s: None,
        seating_velocity_m_s: None,
        remaining: 0.5,
        ..ok
    };
    for o in [late, reopened, unseated] {
        assert!(!meets(&o, t));
        assert!(draw_cost(&o, t) > 1.0, "{o:?}");
    }
    assert!(
        draw_cost(
            &Outcome {
                lift_held: false,
                ..ok
            },
            t
        ) > draw_cost(&unseated, t)
    );
}

#[test]
fn the_search_is_deterministic() {
    let toy = toy();
    let all: Vec<usize> = (0..toy.n_draws()).collect();
    let mut sp = spec();
    sp.screen = 16;
    sp.starts = 2;
    sp.max_iters = 30;
    let a = optimise(&toy, &all, &sp).unwrap();
    let b = optimise(&toy, &all, &sp).unwrap();
    assert_eq!(a, b);
}
