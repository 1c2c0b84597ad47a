//! Multi-start scaling, 1 vs 2 threads, on a moderately expensive synthetic problem: the step
//! response of a second-order lag with dead time, integrated by fixed-step RK4 (20 sub-steps
//! per sample, 500 samples: 10^4 RK4 steps per residual evaluation), 4 free parameters.
//! Run: `cargo bench -p ehva-estimate --bench multistart`.

use ehva_estimate::rng::Rng;
use ehva_estimate::{
    fit, EvalError, FitOptions, MultiStartOptions, ParamSet, ParamSpec, Problem, ProfileOptions,
};
use std::time::Instant;

const N: usize = 500;
const SUB: usize = 20;
const DT: f64 = 1e-4;

/// `x'' + 2 z w x' + w^2 x = w^2 K u(t - t_d)`, `u` a unit step with a 0.2 ms tanh edge (a
/// hard edge would make the residuals piecewise constant in `t_d` at finite-difference
/// resolution); theta = (w, z, K, t_d).
fn simulate(th: &[f64], out: &mut [f64]) {
    let (w, z, k, td) = (th[0], th[1], th[2], th[3]);
    let h = DT / SUB as f64;
    let f = |t: f64, x: f64, v: f64| {
        let u = 0.5 * (1.0 + ((t - td) / 2e-4).tanh());
        (v, w * w * (k * u - x) - 2.0 * z * w * v)
    };
    let (mut x, mut v, mut t) = (0.0, 0.0, 0.0);
    for o in out.iter_mut() {
        for _ in 0..SUB {
            let (a1, b1) = f(t, x, v);
            let (a2, b2) = f(t + 0.5 * h, x + 0.5 * h * a1, v + 0.5 * h * b1);
            let (a3, b3) = f(t + 0.5 * h, x + 0.5 * h * a2, v + 0.5 * h * b2);
            let (a4, b4) = f(t + h, x + h * a3, v + h * b3);
            x += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
            v += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
            t += h;
        }
        *o = x;
    }
}

struct StepResponse {
    y: Vec<f64>,
    sigma: f64,
}

impl Problem for StepResponse {
    fn n_residuals(&self) -> usize {
        N
    }
    fn residuals(&self, th: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        simulate(th, out);
        for (o, y) in out.iter_mut().zip(&self.y) {
            *o = (*o - y) / self.sigma;
        }
        Ok(())
    }
}

/// User + system CPU seconds of this process (all threads) from `/proc/self/stat`, assuming
/// the usual 100 clock ticks per second; `None` off Linux.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() {
    let truth = [120.0, 0.35, 2.0, 4e-3];
    let mut clean = vec![0.0; N];
    simulate(&truth, &mut clean);
    let mut rng = Rng::seed(1);
    let sigma = 0.01;
    let prob = StepResponse {
        y: clean.iter().map(|c| c + sigma * rng.normal()).collect(),
        sigma,
    };
    let params = ParamSet::new(vec![
        ParamSpec::bounded("w", 50.0, 10.0, 1000.0).log(),
        ParamSpec::bounded("z", 0.7, 0.05, 2.0),
        ParamSpec::bounded("K", 1.0, 0.1, 10.0).log(),
        ParamSpec::bounded("t_d", 2e-3, 0.0, 1e-2),
    ])
    .unwrap();
    let n_starts = 16;
    let mut reference: Option<String> = None;
    let mut base = f64::NAN;
    println!("multi-start: {n_starts} Latin-hypercube starts + initial, 4 parameters, {N} residuals, no profiles");
    println!("| threads | wall time [s] (best of 3) | speed-up | CPU time / wall | residual evaluations | evals/s | best cost |");
    println!("|---|---|---|---|---|---|---|");
    for threads in [1, 2] {
        let opts = FitOptions {
            threads: Some(threads),
            multistart: Some(MultiStartOptions {
                n_starts,
                seed: 7,
                ..MultiStartOptions::default()
            }),
            profile: ProfileOptions {
                enabled: false,
                ..ProfileOptions::default()
            },
            ..FitOptions::default()
        };
        let mut best = f64::INFINITY;
        let mut result = None;
        let (mut cpu, mut wall) = (0.0, 0.0);
        for _ in 0..3 {
            let c0 = cpu_seconds();
            let t0 = Instant::now();
            let r = fit(&prob, &params, &opts).expect("fit");
            let dt = t0.elapsed().as_secs_f64();
            if let (Some(a), Some(b)) = (c0, cpu_seconds()) {
                cpu += b - a;
                wall += dt;
            }
            best = best.min(dt);
            result = Some(r);
        }
        let util = if wall > 0.0 {
            format!("{:.2}", cpu / wall)
        } else {
            "n/a".to_string()
        };
        let r = result.unwrap();
        let json = serde_json::to_string(&r).unwrap();
        match &reference {
            None => reference = Some(json),
            Some(j) => assert_eq!(j, &json, "results differ between thread counts"),
        }
        if threads == 1 {
            base = best;
        }
        println!(
            "| {threads} | {best:.3} | {:.2} | {util} | {} | {:.0} | {:.2} |",
            base / best,
            r.evaluations,
            r.evaluations as f64 / best,
            r.cost
        );
    }
    println!("results bitwise identical across thread counts: yes");
    let r = fit(&prob, &params, &FitOptions::default()).expect("fit with profiles");
    let ms = r.multistart.as_ref();
    println!("truth {truth:?}");
    for d in &r.details {
        println!(
            "{:>4} = {:.6e} +- {:.2e}  ci95 {:?}",
            d.key,
            d.value,
            d.stderr.unwrap_or(f64::NAN),
            d.ci95
        );
    }
    println!(
        "flags {:?}; multistart {:?}",
        r.flags,
        ms.map(|m| m.n_converged)
    );
}
