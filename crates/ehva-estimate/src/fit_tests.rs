//! Pipeline tests on analytic problems with known truth.

use super::*;
use crate::error::EvalError;
use crate::problem::Block;
use crate::rng::Rng;
use crate::ParamSpec;
use nalgebra::{DMatrix, DVector};

/// `r_i = (model(theta, t_i) - y_i) / sigma`.
struct Curve {
    t: Vec<f64>,
    y: Vec<f64>,
    sigma: f64,
    model: fn(&[f64], f64) -> f64,
    blocks: Vec<Block>,
}

impl Problem for Curve {
    fn n_residuals(&self) -> usize {
        self.t.len()
    }
    fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        for ((o, &t), &y) in out.iter_mut().zip(&self.t).zip(&self.y) {
            *o = ((self.model)(theta, t) - y) / self.sigma;
        }
        Ok(())
    }
    fn blocks(&self) -> Vec<Block> {
        if self.blocks.is_empty() {
            vec![Block {
                name: "all".into(),
                range: 0..self.t.len(),
            }]
        } else {
            self.blocks.clone()
        }
    }
}

fn exp3(th: &[f64], t: f64) -> f64 {
    th[0] * (-th[1] * t).exp() + th[2]
}

fn grid(n: usize, t_end: f64) -> Vec<f64> {
    (0..n).map(|i| t_end * i as f64 / (n - 1) as f64).collect()
}

fn curve(
    model: fn(&[f64], f64) -> f64,
    truth: &[f64],
    t: Vec<f64>,
    sigma: f64,
    noise: &[f64],
) -> Curve {
    let y = t
        .iter()
        .zip(noise)
        .map(|(&ti, e)| model(truth, ti) + sigma * e)
        .collect();
    Curve {
        t,
        y,
        sigma,
        model,
        blocks: vec![],
    }
}

fn white(rng: &mut Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.normal()).collect()
}

/// AR(1) noise with unit marginal variance.
fn ar1(rng: &mut Rng, n: usize, phi: f64) -> Vec<f64> {
    let mut e = rng.normal();
    (0..n)
        .map(|i| {
            if i > 0 {
                e = phi * e + (1.0 - phi * phi).sqrt() * rng.normal();
            }
            e
        })
        .collect()
}

fn exp3_params(start: [f64; 3]) -> ParamSet {
    ParamSet::new(vec![
        ParamSpec::bounded("A", start[0], 0.0, 10.0),
        ParamSpec::bounded("k", start[1], 1e-2, 1e2).log(),
        ParamSpec::bounded("c", start[2], -5.0, 5.0),
    ])
    .unwrap()
}

fn covers(ci: [Option<f64>; 2], truth: f64) -> bool {
    matches!(ci, [Some(lo), Some(hi)] if lo <= truth && truth <= hi)
}

fn has_flag(r: &FitResult, pred: impl Fn(&Flag) -> bool) -> bool {
    r.flags.iter().any(pred)
}

#[test]
fn linear_least_squares_equals_the_closed_form() {
    let mut rng = Rng::seed(42);
    let n = 60;
    let t = grid(n, 2.0);
    let truth = [1.0, -0.5, 0.25];
    let poly = |th: &[f64], t: f64| th[0] + th[1] * t + th[2] * t * t;
    let sigma = 0.1;
    let prob = curve(poly, &truth, t.clone(), sigma, &white(&mut rng, n));
    let params = ParamSet::new(vec![
        ParamSpec::bounded("b0", 0.0, -100.0, 100.0),
        ParamSpec::bounded("b1", 0.0, -100.0, 100.0),
        ParamSpec::bounded("b2", 0.0, -100.0, 100.0),
    ])
    .unwrap();
    let opts = FitOptions {
        ess_correction: false,
        ..FitOptions::default()
    };
    let r = fit(&prob, &params, &opts).unwrap();
    assert!(r.converged, "{}", r.status);

    // closed form on the weighted system
    let x = DMatrix::from_fn(n, 3, |i, c| t[i].powi(c as i32) / sigma);
    let yw = DVector::from_iterator(n, prob.y.iter().map(|v| v / sigma));
    let xtx_inv = (x.transpose() * &x).try_inverse().unwrap();
    let beta = &xtx_inv * x.transpose() * &yw;
    let ssr = (&x * &beta - &yw).norm_squared();
    let s2 = ssr / (n - 3) as f64;
    let tq = crate::stats::student_t_quantile(0.975, (n - 3) as f64);
    assert!((r.cost - ssr).abs() < 1e-9 * ssr);
    assert!((r.s2 - s2).abs() < 1e-9 * s2);
    assert_eq!(r.rank, 3);
    for (c, key) in ["b0", "b1", "b2"].iter().enumerate() {
        let v = r.value(key).unwrap();
        let se = (s2 * xtx_inv[(c, c)]).sqrt();
        assert!((v - beta[c]).abs() < 1e-6 * se, "{key}: {v} vs {}", beta[c]);
        let se_fit = r.stderr[*key].unwrap();
        assert!(
            (se_fit / se - 1.0).abs() < 1e-6,
            "{key}: se {se_fit} vs {se}"
        );
        // profile of a quadratic cost: exactly beta +- t se
        let [lo, hi] = r.ci95[*key];
        let (lo, hi) = (lo.unwrap(), hi.unwrap());
        assert!(
            (lo - (beta[c] - tq * se)).abs() < 1e-4 * se,
            "{key} lo {lo}"
        );
        assert!(
            (hi - (beta[c] + tq * se)).abs() < 1e-4 * se,
            "{key} hi {hi}"
        );
        // the local quadratic model is exact: one re-optimisation per side
        let prof = r.detail(key).unwrap().profile.as_ref().unwrap();
        assert_eq!(prof.points.len(), 3, "{key}: {:?}", prof.points);
    }
    for a in 0..3 {
        for b in 0..3 {
            let exact = xtx_inv[(a, b)] / (xtx_inv[(a, a)] * xtx_inv[(b, b)]).sqrt();
            let got = r.correlation.matrix[a][b].unwrap();
            assert!((got - exact).abs() < 1e-6);
        }
    }
    assert!(r.details.iter().all(|d| d.identifiable));
    let json = serde_json::to_string(&r).unwrap();
    assert!(json.contains("\"ci95\"") && json.contains("\"correlation\""));
}

#[test]
fn exponential_decay_from_a_poor_start() {
    let mut rng = Rng::seed(7);
    let n = 100;
    let truth = [2.0, 0.8, 0.3];
    let prob = curve(exp3, &truth, grid(n, 5.0), 0.02, &white(&mut rng, n));
    let r = fit(
        &prob,
        &exp3_params([0.5, 5.0, -1.0]),
        &FitOptions::default(),
    )
    .unwrap();
    assert!(r.converged, "{}", r.status);
    for (key, tv) in ["A", "k", "c"].iter().zip(truth) {
        let se = r.stderr[*key].unwrap();
        assert!((r.value(key).unwrap() - tv).abs() < 4.0 * se, "{key}");
        assert!(covers(r.ci95[*key], tv), "{key}: {:?}", r.ci95[*key]);
    }
    assert!((r.s2 - 1.0).abs() < 0.3, "weights were right: s2 {}", r.s2);
    assert_eq!(r.blocks.len(), 1);
    assert!(r.flags.is_empty(), "{:?}", r.flags);
}

#[test]
fn two_exponentials_ill_conditioned() {
    let mut rng = Rng::seed(9);
    let n = 200;
    let two = |th: &[f64], t: f64| th[0] * (-th[1] * t).exp() + th[2] * (-th[3] * t).exp();
    let truth = [1.0, 1.0, 0.5, 3.0];
    let prob = curve(two, &truth, grid(n, 4.0), 0.002, &white(&mut rng, n));
    let params = ParamSet::new(vec![
        ParamSpec::bounded("a1", 0.5, 0.0, 5.0),
        ParamSpec::bounded("k1", 0.5, 0.05, 50.0).log(),
        ParamSpec::bounded("a2", 1.0, 0.0, 5.0),
        ParamSpec::bounded("k2", 8.0, 0.05, 50.0).log(),
    ])
    .unwrap();
    let r = fit(&prob, &params, &FitOptions::default()).unwrap();
    assert!(r.converged, "{}", r.status);
    assert!(r.cost < 1.5 * n as f64, "cost {}", r.cost);
    let mut max_corr: f64 = 0.0;
    for (a, row) in r.correlation.matrix.iter().enumerate() {
        for (b, c) in row.iter().enumerate() {
            if a != b {
                max_corr = max_corr.max(c.unwrap().abs());
            }
        }
    }
    assert!(
        max_corr > 0.9,
        "the problem is ill-conditioned: max |corr| {max_corr}"
    );
    for (key, tv) in ["a1", "k1", "a2", "k2"].iter().zip(truth) {
        let se = r.stderr[*key].unwrap();
        assert!((r.value(key).unwrap() - tv).abs() < 4.0 * se, "{key}");
        assert!(
            r.ci95[*key][0].is_some() && r.ci95[*key][1].is_some(),
            "{key}"
        );
    }
}

#[test]
fn truth_outside_the_bounds_sits_on_the_bound_and_is_flagged() {
    let mut rng = Rng::seed(3);
    let n = 80;
    let truth = [2.0, 0.8, 0.3];
    let prob = curve(exp3, &truth, grid(n, 5.0), 0.02, &white(&mut rng, n));
    let params = ParamSet::new(vec![
        ParamSpec::bounded("A", 1.0, 0.0, 10.0),
        ParamSpec::bounded("k", 1.0, 1e-2, 1e2).log(),
        ParamSpec::bounded("c", 0.0, -1.0, 0.1),
    ])
    .unwrap();
    let r = fit(&prob, &params, &FitOptions::default()).unwrap();
    assert!(r.converged, "{}", r.status);
    assert_eq!(r.value("c"), Some(0.1));
    let d = r.detail("c").unwrap();
    assert_eq!(d.at_bound, Some(Side::Upper));
    assert!(has_flag(
        &r,
        |f| matches!(f, Flag::AtBound { symbol, side: Side::Upper, .. } if symbol == "c")
    ));
    assert_eq!(r.stderr["c"], None);
    assert!(r.stderr["A"].is_some() && r.stderr["k"].is_some());
    assert!(r.correlation.matrix[0][2].is_none() && r.correlation.matrix[0][1].is_some());
    // interval open at the bound (not flagged twice), closed inside
    assert!(r.ci95["c"][0].is_some_and(|lo| lo < 0.1));
    assert_eq!(r.ci95["c"][1], None);
    assert!(
        !has_flag(&r, |f| matches!(f, Flag::OpenInterval { .. })),
        "{:?}",
        r.flags
    );
    // the others are pulled by the misfit: the fit is honest about it (s2 >> 1)
    assert!(r.s2 > 2.0, "s2 {}", r.s2);
}

#[test]
fn log_scale_parameter_across_decades() {
    let mut rng = Rng::seed(12);
    let n = 80;
    let one = |th: &[f64], t: f64| (-th[0] * t).exp();
    let prob = curve(one, &[1e3], grid(n, 5e-3), 0.01, &white(&mut rng, n));
    let params = ParamSet::new(vec![ParamSpec::bounded("k", 3.0, 1.0, 1e6).log()]).unwrap();
    let r = fit(&prob, &params, &FitOptions::default()).unwrap();
    assert!(r.converged, "{}", r.status);
    let k = r.value("k").unwrap();
    let se = r.stderr["k"].unwrap();
    assert!((k - 1e3).abs() < 4.0 * se, "k {k} se {se}");
    let [lo, hi] = r.ci95["k"];
    let (lo, hi) = (lo.unwrap(), hi.unwrap());
    assert!(lo < k && k < hi && (hi - lo) < 0.2 * k);
    // the delta-method error is the log-space error times the value
    let prof = r.detail("k").unwrap().profile.as_ref().unwrap();
    assert!(prof.points.len() >= 3);
    assert!(prof.lower.crossed().is_some() && prof.upper.crossed().is_some());
    assert!(prof.points.windows(2).all(|w| w[0].value <= w[1].value));
}

/// 95 % profile intervals of a nonlinear model cover the truth in >= 90 % of the repeats.
#[test]
fn profile_intervals_cover_the_truth() {
    let repeats = 100;
    let truth = [2.0, 0.8, 0.3];
    let mut hits = [0usize; 3];
    let mut rng = Rng::seed(2024);
    for _ in 0..repeats {
        let n = 40;
        let prob = curve(exp3, &truth, grid(n, 4.0), 0.05, &white(&mut rng, n));
        let r = fit(&prob, &exp3_params([1.5, 1.2, 0.0]), &FitOptions::default()).unwrap();
        assert!(r.converged);
        for (c, key) in ["A", "k", "c"].iter().enumerate() {
            hits[c] += covers(r.ci95[*key], truth[c]) as usize;
        }
    }
    for (c, key) in ["A", "k", "c"].iter().enumerate() {
        assert!(
            hits[c] * 10 >= repeats * 9,
            "{key}: 95 % intervals covered the truth in {} of {repeats} repeats (all: {hits:?})",
            hits[c]
        );
    }
    eprintln!("white-noise coverage of {repeats} repeats (A, k, c): {hits:?}");
}

/// AR(1) noise: without the effective-sample-size widening the intervals are far too narrow.
#[test]
fn ess_widening_restores_coverage_under_ar1_noise() {
    let repeats = 50;
    let truth = [2.0, 0.8, 0.3];
    let phi = 0.7;
    let mut hits = [[0usize; 3]; 2];
    let mut rng = Rng::seed(77);
    let mut rho_sum = 0.0;
    for _ in 0..repeats {
        let n = 200;
        let prob = curve(exp3, &truth, grid(n, 4.0), 0.05, &ar1(&mut rng, n, phi));
        for (m, ess) in [true, false].into_iter().enumerate() {
            let opts = FitOptions {
                ess_correction: ess,
                ..FitOptions::default()
            };
            let r = fit(&prob, &exp3_params([1.5, 1.2, 0.0]), &opts).unwrap();
            assert!(r.converged);
            if ess {
                rho_sum += r.blocks[0].rho1;
                assert!(r.inflation > 2.0, "inflation {}", r.inflation);
            } else {
                assert_eq!(r.inflation, 1.0);
            }
            for (c, key) in ["A", "k", "c"].iter().enumerate() {
                hits[m][c] += covers(r.ci95[*key], truth[c]) as usize;
            }
        }
    }
    let rho_mean = rho_sum / repeats as f64;
    assert!(
        (rho_mean - phi).abs() < 0.1,
        "mean lag-1 residual correlation {rho_mean}"
    );
    let msg = format!(
        "AR(1) coverage of {repeats} repeats, with ESS {:?}, without {:?}",
        hits[0], hits[1]
    );
    for h in hits[0] {
        assert!(h * 10 >= repeats * 9, "{msg}");
    }
    let without: usize = hits[1].iter().sum();
    assert!(without * 10 < 3 * repeats * 8, "{msg}");
    eprintln!("{msg}");
}

#[test]
fn non_identifiable_product_is_flagged() {
    let mut rng = Rng::seed(5);
    let n = 50;
    let prod = |th: &[f64], x: f64| th[0] * th[1] * x;
    let prob = curve(prod, &[2.0, 1.5], grid(n, 1.0), 0.01, &white(&mut rng, n));
    let params = ParamSet::new(vec![
        ParamSpec::bounded("a", 1.0, 0.1, 10.0),
        ParamSpec::bounded("b", 1.0, 0.1, 10.0),
    ])
    .unwrap();
    let r = fit(&prob, &params, &FitOptions::default()).unwrap();
    assert!(r.converged, "{}", r.status);
    let ab = r.value("a").unwrap() * r.value("b").unwrap();
    assert!((ab - 3.0).abs() < 0.02, "the product is identified: {ab}");
    assert!(
        has_flag(
            &r,
            |f| matches!(f, Flag::SingularDirection { symbols, .. } if symbols.len() == 2)
        ),
        "{:?}",
        r.flags
    );
    for key in ["a", "b"] {
        let d = r.detail(key).unwrap();
        assert!(!d.identifiable, "{key}");
        assert_eq!(d.stderr, None, "{key}: no meaningless error");
        // the profile runs along the valley until the partner hits its bound
        let prof = d.profile.as_ref().unwrap();
        assert!(
            prof.points
                .iter()
                .filter(|p| p.delta_cost < 1e-6 * r.cost)
                .count()
                >= 3
        );
    }
    assert_eq!(r.rank, 1);
    // the profile is flat until the partner reaches its upper bound 10: the lower end is
    // where a * 10 = ab (a kinked profile the crossing search must still locate); upward the
    // valley runs to the bound, an open end
    for key in ["a", "b"] {
        let [lo, hi] = r.ci95[key];
        let lo = lo.unwrap();
        assert!(
            (lo - ab / 10.0).abs() < 0.01 * ab / 10.0,
            "{key}: lower end {lo}"
        );
        assert_eq!(hi, None);
        assert!(has_flag(
            &r,
            |f| matches!(f, Flag::OpenInterval { symbol, side: Side::Upper } if symbol == key)
        ));
    }
}

#[test]
fn multistart_finds_the_global_minimum_a_single_start_misses() {
    let mut rng = Rng::seed(31);
    let n = 200;
    let sine = |th: &[f64], t: f64| (th[0] * t).sin();
    let prob = curve(sine, &[3.0], grid(n, 10.0), 0.05, &white(&mut rng, n));
    let params = ParamSet::new(vec![ParamSpec::bounded("w", 1.0, 0.5, 5.0)]).unwrap();
    let no_profile = ProfileOptions {
        enabled: false,
        ..ProfileOptions::default()
    };
    let single = fit(
        &prob,
        &params,
        &FitOptions {
            profile: no_profile.clone(),
            ..FitOptions::default()
        },
    )
    .unwrap();
    let multi_with = |polish| {
        fit(
            &prob,
            &params,
            &FitOptions {
                multistart: Some(MultiStartOptions {
                    n_starts: 16,
                    seed: 4,
                    polish,
                    ..MultiStartOptions::default()
                }),
                ..FitOptions::default()
            },
        )
        .unwrap()
    };
    // every start to convergence
    let multi = multi_with(None);
    let w = multi.value("w").unwrap();
    assert!((w - 3.0).abs() < 0.01, "multi-start w {w}");
    assert!(
        (single.value("w").unwrap() - 3.0).abs() > 0.5,
        "single start w {}",
        single.value("w").unwrap()
    );
    assert!(
        single.cost > 10.0 * multi.cost,
        "{} vs {}",
        single.cost,
        multi.cost
    );
    let ms = multi.multistart.as_ref().unwrap();
    assert_eq!(ms.n_starts, 17);
    assert!(
        ms.clusters.len() >= 3,
        "distinct local minima: {}",
        ms.clusters.len()
    );
    assert_eq!(ms.clusters[0].cost, multi.cost);
    assert!(ms.cost_max > 10.0 * ms.cost_min);
    assert!(ms.n_equivalent >= 1 && ms.n_equivalent < ms.n_converged);
    let [lo, hi] = ms.equivalent_spread["w"];
    assert!(hi - lo < 0.01);
    assert!(covers(multi.ci95["w"], 3.0));
    assert!(ms.screening.is_none() && ms.starts.iter().all(|s| s.screen.is_none()));
    // the default screens and polishes one: the same minimum, the local minima seen in
    // screening
    let screened = multi_with(MultiStartOptions::default().polish);
    assert!((screened.value("w").unwrap() - w).abs() < 1e-3 * multi.stderr["w"].unwrap());
    let sc = screened.multistart.as_ref().unwrap();
    let scr = sc.screening.as_ref().unwrap();
    assert_eq!((scr.n_screened, scr.polished.len()), (17, 1));
    assert!(!scr.cheap_objective);
    assert!(
        scr.clusters.len() >= 2,
        "screened minima: {}",
        scr.clusters.len()
    );
    assert_eq!(sc.clusters.len(), 1);
    assert!(screened.evaluations < multi.evaluations);
}

#[test]
fn deterministic_across_runs_and_thread_counts() {
    let mut rng = Rng::seed(8);
    let n = 60;
    let prob = curve(
        exp3,
        &[2.0, 0.8, 0.3],
        grid(n, 5.0),
        0.02,
        &ar1(&mut rng, n, 0.3),
    );
    let run = |threads| {
        let opts = FitOptions {
            threads: Some(threads),
            multistart: Some(MultiStartOptions {
                n_starts: 6,
                seed: 99,
                ..MultiStartOptions::default()
            }),
            ..FitOptions::default()
        };
        fit(&prob, &exp3_params([1.0, 1.0, 0.0]), &opts).unwrap()
    };
    let a = run(1);
    let b = run(2);
    let c = run(2);
    let ja = serde_json::to_string(&a).unwrap();
    assert_eq!(ja, serde_json::to_string(&b).unwrap());
    assert_eq!(ja, serde_json::to_string(&c).unwrap());
    assert_eq!(a.cost.to_bits(), b.cost.to_bits());
    assert!(a
        .residuals
        .iter()
        .zip(&b.residuals)
        .all(|(x, y)| x.to_bits() == y.to_bits()));
}

#[test]
fn failed_evaluations_reject_steps_and_fail_at_the_start() {
    struct Fragile(Curve);
    impl Problem for Fragile {
        fn n_residuals(&self) -> usize {
            self.0.n_residuals()
        }
        fn residuals(&self, th: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
            if th[0] > 2.1 {
                return Err(EvalError::Failed("unstable".into()));
            }
            self.0.residuals(th, out)
        }
    }
    let mut rng = Rng::seed(13);
    let n = 60;
    let prob = Fragile(curve(
        exp3,
        &[2.0, 0.8, 0.3],
        grid(n, 5.0),
        0.02,
        &white(&mut rng, n),
    ));
    let r = fit(
        &prob,
        &exp3_params([2.09, 2.0, 0.0]),
        &FitOptions::default(),
    )
    .unwrap();
    assert!(r.converged, "{}", r.status);
    assert!((r.value("A").unwrap() - 2.0).abs() < 0.05);
    let bad = fit(&prob, &exp3_params([2.5, 2.0, 0.0]), &FitOptions::default());
    assert!(matches!(bad, Err(FitError::InitialEval(_))), "{bad:?}");
    // a problem that returns NaN is an evaluation failure, not a number
    struct Nan;
    impl Problem for Nan {
        fn n_residuals(&self) -> usize {
            5
        }
        fn residuals(&self, _: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
            out.fill(f64::NAN);
            Ok(())
        }
    }
    let p1 = ParamSet::new(vec![ParamSpec::bounded("a", 1.0, 0.0, 2.0)]).unwrap();
    assert!(matches!(
        fit(&Nan, &p1, &FitOptions::default()),
        Err(FitError::InitialEval(EvalError::NonFinite { index: 0 }))
    ));
    // a multi-start in which no start evaluates names the first start's failure, not only
    // the count
    let ms = FitOptions {
        multistart: Some(MultiStartOptions {
            n_starts: 3,
            ..MultiStartOptions::default()
        }),
        ..FitOptions::default()
    };
    let e = fit(&Nan, &p1, &ms).unwrap_err();
    assert!(
        matches!(
            e,
            FitError::AllStartsFailed {
                n: 4,
                first_start: 0,
                first: EvalError::NonFinite { index: 0 }
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("residual 0 is not finite"), "{e}");
}

#[test]
fn input_errors_and_progress() {
    let mut rng = Rng::seed(1);
    let prob = curve(
        exp3,
        &[2.0, 0.8, 0.3],
        grid(3, 1.0),
        0.02,
        &white(&mut rng, 3),
    );
    assert_eq!(
        fit(&prob, &exp3_params([1.0, 1.0, 0.0]), &FitOptions::default()),
        Err(FitError::NotEnoughData { n: 3, p: 3 })
    );
    let fixed = ParamSet::new(vec![ParamSpec::fixed("A", 1.0)]).unwrap();
    assert_eq!(
        fit(&prob, &fixed, &FitOptions::default()),
        Err(FitError::NoFreeParams)
    );
    let prob = curve(
        exp3,
        &[2.0, 0.8, 0.3],
        grid(30, 3.0),
        0.02,
        &white(&mut rng, 30),
    );
    let unbounded = ParamSet::new(vec![
        ParamSpec::bounded("A", 1.0, 0.0, f64::INFINITY),
        ParamSpec::fixed("k", 0.8),
        ParamSpec::fixed("c", 0.3),
    ])
    .unwrap();
    let ms = FitOptions {
        multistart: Some(MultiStartOptions::default()),
        ..FitOptions::default()
    };
    assert_eq!(
        fit(&prob, &unbounded, &ms),
        Err(FitError::UnboundedMultiStart("A".into()))
    );
    let zero_threads = FitOptions {
        threads: Some(0),
        ..FitOptions::default()
    };
    assert!(matches!(
        fit(&prob, &unbounded, &zero_threads),
        Err(FitError::InvalidOption(_))
    ));

    let seen = std::sync::Mutex::new(Vec::new());
    let cb = |p: Progress| seen.lock().unwrap().push(p);
    let opts = FitOptions {
        multistart: Some(MultiStartOptions {
            n_starts: 3,
            ..MultiStartOptions::default()
        }),
        ..FitOptions::default()
    };
    let r = fit_with_progress(&prob, &exp3_params([1.0, 1.0, 0.0]), &opts, &cb).unwrap();
    let seen = seen.into_inner().unwrap();
    let ms = r.multistart.as_ref().unwrap();
    let screen_its: usize = ms
        .starts
        .iter()
        .map(|s| s.screen.as_ref().unwrap().iterations)
        .sum();
    // a converged screening run on the problem itself is its own polished run
    let polish_its: usize = ms
        .starts
        .iter()
        .filter(|s| !s.screen.as_ref().unwrap().converged)
        .map(|s| s.iterations)
        .sum();
    let lm_max = LmOptions::default().max_iterations;
    let screen_budget = MultiStartOptions::default().screen_iterations;
    for (phase, total, iterations) in [
        (Phase::Screening, 4 * screen_budget, screen_its),
        (Phase::MultiStart, lm_max, polish_its),
        (Phase::Profile, 3, 0),
    ] {
        let calls: Vec<&Progress> = seen.iter().filter(|p| p.phase == phase).collect();
        assert!(calls.iter().all(|p| p.total == total && p.done <= total));
        assert_eq!(calls.iter().map(|p| p.done).max(), Some(total), "{phase:?}");
        if phase != Phase::Profile {
            // one call as the phase starts, one per LM iteration, one as each run stops
            let runs = total
                / if phase == Phase::Screening {
                    screen_budget
                } else {
                    lm_max
                };
            assert_eq!(calls.len(), 1 + iterations + runs, "{phase:?}");
        } else {
            assert_eq!(calls.len(), 4);
        }
    }
    let first = |ph| seen.iter().position(|p| p.phase == ph).unwrap();
    assert!(first(Phase::Screening) < first(Phase::MultiStart));
    assert!(first(Phase::MultiStart) < first(Phase::Profile));
    // fixed parameters are reported at their values; blocks at the optimum
    assert_eq!(r.parameters.len(), 3);
    assert!(r.evaluations > 100);
}

#[test]
fn blocks_give_per_block_rms_and_ess() {
    let mut rng = Rng::seed(21);
    let n = 400;
    let mut noise = white(&mut rng, n / 2);
    noise.extend(ar1(&mut rng, n / 2, 0.8));
    let mut prob = curve(exp3, &[2.0, 0.8, 0.3], grid(n, 5.0), 0.02, &noise);
    prob.blocks = vec![
        Block {
            name: "white".into(),
            range: 0..n / 2,
        },
        Block {
            name: "ar".into(),
            range: n / 2..n,
        },
    ];
    let r = fit(&prob, &exp3_params([1.0, 1.0, 0.0]), &FitOptions::default()).unwrap();
    let (w, a) = (&r.blocks[0], &r.blocks[1]);
    assert!(w.rho1.abs() < 0.2 && a.rho1 > 0.6, "{} {}", w.rho1, a.rho1);
    assert!(w.n_eff > 0.6 * w.n as f64 && a.n_eff < 0.25 * a.n as f64);
    assert!((r.n_eff - (w.n_eff + a.n_eff)).abs() < 1e-9);
    assert!((r.inflation - n as f64 / r.n_eff).abs() < 1e-12);
    assert!((w.rms - 1.0).abs() < 0.2 && (a.rms - 1.0).abs() < 0.3);
}

#[test]
fn least_squares_local_fit() {
    let mut rng = Rng::seed(17);
    let n = 50;
    let prob = curve(
        exp3,
        &[2.0, 0.8, 0.3],
        grid(n, 5.0),
        0.02,
        &white(&mut rng, n),
    );
    let lf = least_squares(&prob, &exp3_params([1.0, 2.0, 0.0]), &LmOptions::default()).unwrap();
    assert!(lf.converged);
    // the residuals it returns are those of its values, bit for bit
    let mut r = vec![0.0; n];
    prob.residuals(&lf.values, &mut r).unwrap();
    assert_eq!(lf.residuals, r);
    assert_eq!(lf.cost, r.iter().map(|x| x * x).sum::<f64>());
    assert!((lf.values[0] - 2.0).abs() < 0.05 && (lf.values[1] - 0.8).abs() < 0.05);
    let full = fit(&prob, &exp3_params([1.0, 2.0, 0.0]), &FitOptions::default()).unwrap();
    assert_eq!(full.cost, lf.cost);
}

/// Two nearly collinear columns whose unconstrained optimum lies far beyond the upper bound
/// of `a`: `r = [a + b - 10, a + 1.0001 b - 9.901]` (optimum `a = 1000, b = -990`).
struct Collinear;

impl Problem for Collinear {
    fn n_residuals(&self) -> usize {
        2
    }
    fn residuals(&self, th: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        out[0] = th[0] + th[1] - 10.0;
        out[1] = th[0] + 1.0001 * th[1] - 9.901;
        Ok(())
    }
}

#[test]
fn a_bound_the_gauss_newton_step_pushes_against_is_held_not_crawled_along() {
    // From a = 10 on its upper bound the gradient points into the box (a stays active), but
    // the Gauss-Newton step asks a to move by +990, 400 times its cap: scaling the whole step
    // down to that cap moved b by ~1e-2 per iteration, for hundreds of iterations.
    let set = ParamSet::new(vec![
        ParamSpec::bounded("a", 10.0, 0.0, 10.0),
        ParamSpec::bounded("b", 0.0, -1e4, 1e4),
    ])
    .unwrap();
    let lf = least_squares(&Collinear, &set, &LmOptions::default()).unwrap();
    // with a = 10: r = [b, 0.099 + 1.0001 b]
    let b_opt = -(1.0001 * 0.099) / (1.0 + 1.0001_f64.powi(2));
    assert!(lf.converged, "{:?}", lf.status);
    assert_eq!(lf.values[0], 10.0);
    assert!((lf.values[1] - b_opt).abs() < 1e-9, "{:?}", lf.values);
    assert!(lf.iterations <= 4, "{} iterations", lf.iterations);
}

#[test]
fn stopping_early_is_flagged_and_the_profile_notices_the_lower_cost() {
    let mut rng = Rng::seed(19);
    let n = 60;
    let prob = curve(
        exp3,
        &[2.0, 0.8, 0.3],
        grid(n, 5.0),
        0.02,
        &white(&mut rng, n),
    );
    let opts = FitOptions {
        lm: LmOptions {
            max_iterations: 1,
            ..LmOptions::default()
        },
        ..FitOptions::default()
    };
    let r = fit(&prob, &exp3_params([1.0, 2.0, 0.0]), &opts).unwrap();
    assert!(!r.converged);
    assert_eq!(r.iterations, 1);
    assert!(has_flag(&r, |f| matches!(f, Flag::NotConverged { .. })));
    assert!(
        has_flag(&r, |f| matches!(f, Flag::ProfileLowerCost { .. })),
        "{:?}",
        r.flags
    );
}

/// Two minima in `x`, at `x = -1` (cost `4 tilt^2`) and `x = +1` (cost 0 without noise),
/// `y` a well-determined second parameter. The screening stand-in perturbs the residuals
/// (as a coarse integrator would) and counts its evaluations, as the full problem does.
struct TwoWells {
    tilt: f64,
    cheap: bool,
    full_evals: std::sync::atomic::AtomicUsize,
    cheap_evals: std::sync::atomic::AtomicUsize,
}

impl TwoWells {
    fn new(cheap: bool) -> Self {
        TwoWells {
            tilt: 0.3,
            cheap,
            full_evals: Default::default(),
            cheap_evals: Default::default(),
        }
    }
}

struct CheapWells<'a>(&'a TwoWells);

fn wells(tilt: f64, th: &[f64], out: &mut [f64]) {
    let (x, y) = (th[0], th[1]);
    out[0] = 10.0 * (x * x - 1.0);
    out[1] = tilt * (x - 1.0);
    out[2] = 5.0 * (y - 0.5 * x);
    out[3] = 0.01;
}

impl Problem for TwoWells {
    fn n_residuals(&self) -> usize {
        4
    }
    fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        self.full_evals
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        wells(self.tilt, theta, out);
        Ok(())
    }
    fn screening(&self) -> Option<Box<dyn Problem + '_>> {
        self.cheap
            .then(|| Box::new(CheapWells(self)) as Box<dyn Problem + '_>)
    }
}

impl Problem for CheapWells<'_> {
    fn n_residuals(&self) -> usize {
        4
    }
    fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        self.0
            .cheap_evals
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        wells(self.0.tilt, theta, out);
        out[0] += 1e-3 * (37.0 * theta[0]).sin();
        Ok(())
    }
}

fn wells_fit(prob: &TwoWells, polish: Option<usize>, threads: usize) -> FitResult {
    let params = ParamSet::new(vec![
        ParamSpec::bounded("x", -1.2, -2.0, 2.0),
        ParamSpec::bounded("y", 0.0, -3.0, 3.0),
    ])
    .unwrap();
    let opts = FitOptions {
        threads: Some(threads),
        multistart: Some(MultiStartOptions {
            n_starts: 12,
            seed: 5,
            polish,
            screen_iterations: 30,
            ..MultiStartOptions::default()
        }),
        profile: ProfileOptions {
            enabled: false,
            ..ProfileOptions::default()
        },
        ..FitOptions::default()
    };
    fit(prob, &params, &opts).unwrap()
}

#[test]
fn screening_finds_both_minima_and_polishing_keeps_the_best() {
    use std::sync::atomic::Ordering::Relaxed;
    let prob = TwoWells::new(true);
    let r = wells_fit(&prob, Some(1), 2);
    // the initial point lies in the worse well; the screening finds the better one
    assert!(
        (r.value("x").unwrap() - 1.0).abs() < 1e-4,
        "{:?}",
        r.parameters
    );
    let ms = r.multistart.as_ref().unwrap();
    let sc = ms.screening.as_ref().unwrap();
    assert!(sc.cheap_objective);
    assert_eq!((ms.n_starts, sc.n_screened, sc.polished.len()), (13, 13, 1));
    let xs: Vec<f64> = sc.clusters.iter().map(|c| c.parameters["x"]).collect();
    assert_eq!(sc.clusters.len(), 2, "screened minima at x = {xs:?}");
    assert!(xs[0] > 0.9 && xs[1] < -0.9, "{xs:?}");
    assert_eq!(ms.clusters.len(), 1);
    assert_eq!(ms.best_start, sc.polished[0]);
    let polished: Vec<usize> = ms
        .starts
        .iter()
        .filter(|s| s.screen.as_ref().unwrap().polished)
        .map(|s| s.index)
        .collect();
    assert_eq!(polished, sc.polished);
    assert!(ms
        .starts
        .iter()
        .filter(|s| !polished.contains(&s.index))
        .all(|s| s.cost.is_none() && s.screen.as_ref().unwrap().cost.is_some()));
    // the screening ran on the stand-in, only the polish and the final Jacobian on the
    // problem
    let (full, cheap) = (
        prob.full_evals.load(Relaxed),
        prob.cheap_evals.load(Relaxed),
    );
    assert!(cheap > 5 * full, "cheap {cheap}, full {full}");
    assert_eq!(r.evaluations, full + cheap);

    // polishing every screened start keeps both minima, the best chosen: the same optimum
    let all = wells_fit(&TwoWells::new(true), Some(13), 2);
    let ms2 = all.multistart.as_ref().unwrap();
    assert_eq!(ms2.clusters.len(), 2);
    assert_eq!(ms2.clusters[0].cost, all.cost);
    assert!((all.value("x").unwrap() - r.value("x").unwrap()).abs() < 1e-6);
    // without a stand-in, the screening runs on the problem with the iteration budget
    let own = TwoWells::new(false);
    let o = wells_fit(&own, Some(1), 2);
    assert!((o.value("x").unwrap() - 1.0).abs() < 1e-4);
    assert_eq!(own.cheap_evals.load(Relaxed), 0);
    assert_eq!(o.evaluations, own.full_evals.load(Relaxed));
    assert!(
        !o.multistart
            .as_ref()
            .unwrap()
            .screening
            .as_ref()
            .unwrap()
            .cheap_objective
    );
}

#[test]
fn screened_multistart_is_deterministic_across_thread_counts() {
    let a = wells_fit(&TwoWells::new(true), Some(2), 1);
    let b = wells_fit(&TwoWells::new(true), Some(2), 2);
    let c = wells_fit(&TwoWells::new(true), Some(2), 2);
    let ja = serde_json::to_string(&a).unwrap();
    assert_eq!(ja, serde_json::to_string(&b).unwrap());
    assert_eq!(ja, serde_json::to_string(&c).unwrap());
    // the start points do not depend on the screening
    let none = wells_fit(&TwoWells::new(true), None, 2);
    let starts = |r: &FitResult| -> Vec<Vec<f64>> {
        let ms = r.multistart.as_ref().unwrap();
        ms.starts.iter().map(|s| s.start.clone()).collect()
    };
    assert_eq!(starts(&a), starts(&none));
    assert!(matches!(
        fit(
            &TwoWells::new(true),
            &ParamSet::new(vec![
                ParamSpec::bounded("x", 0.0, -2.0, 2.0),
                ParamSpec::bounded("y", 0.0, -3.0, 3.0)
            ])
            .unwrap(),
            &FitOptions {
                multistart: Some(MultiStartOptions {
                    polish: Some(0),
                    ..MultiStartOptions::default()
                }),
                ..FitOptions::default()
            }
        ),
        Err(FitError::InvalidOption(_))
    ));
}

/// `prob` with parameter `c` pinned at `v` (the free parameters are the others).
struct Pinned<'a> {
    inner: &'a Curve,
    c: usize,
    v: f64,
}

impl Problem for Pinned<'_> {
    fn n_residuals(&self) -> usize {
        self.inner.n_residuals()
    }
    fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        let mut full = theta.to_vec();
        full.insert(self.c, self.v);
        self.inner.residuals(&full, out)
    }
}

/// The profile's interval ends agree with the crossings of the exact profile (the others
/// re-fitted tightly at each value, crossing found by bisection) within 1 % of the distance
/// from the estimate: the predicted first point and the Newton steps change only where
/// within its tolerance the crossing is taken.
#[test]
fn profile_ends_match_a_bisected_exact_profile() {
    let mut rng = Rng::seed(77);
    let n = 40;
    let prob = curve(
        exp3,
        &[2.0, 0.8, 0.3],
        grid(n, 4.0),
        0.05,
        &white(&mut rng, n),
    );
    let params = exp3_params([1.5, 1.2, 0.0]);
    let r = fit(&prob, &params, &FitOptions::default()).unwrap();
    let tight = LmOptions {
        ftol: 1e-14,
        ..LmOptions::default()
    };
    for (c, key) in ["A", "k", "c"].iter().enumerate() {
        // the exact profile at value v of parameter c, from the estimate
        let prof_ds = |v: f64| {
            let specs: Vec<ParamSpec> = params
                .specs()
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != c)
                .map(|(_, s)| {
                    let mut s = s.clone();
                    s.value = r.value(&s.symbol).unwrap();
                    s
                })
                .collect();
            let set = ParamSet::new(specs).unwrap();
            let pinned = Pinned { inner: &prob, c, v };
            least_squares(&pinned, &set, &tight).unwrap().cost - r.cost
        };
        let est = r.value(key).unwrap();
        let [lo, hi] = r.ci95[*key];
        for end in [lo.unwrap(), hi.unwrap()] {
            // bracket [estimate, 2 x the reported distance], bisected on the threshold
            let (mut a, mut b) = (est, est + 2.0 * (end - est));
            assert!(prof_ds(b) > r.profile_threshold, "{key}: no bracket");
            for _ in 0..50 {
                let m = 0.5 * (a + b);
                if prof_ds(m) < r.profile_threshold {
                    a = m;
                } else {
                    b = m;
                }
            }
            let exact = 0.5 * (a + b);
            let err = (end - exact).abs() / (exact - est).abs();
            assert!(err < 0.01, "{key}: end {end} vs exact {exact} ({err:.2e})");
        }
    }
}
