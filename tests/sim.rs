//! Simulation properties on the bundled bench runs.

use crate::common::*;

fn simulate_with_rtol(rtol: f64, out: &std::path::Path) -> ehva_data::Dataset {
    let o = ehva([
        "simulate".to_string(),
        "datasets/bench-lift".into(),
        "--rtol".into(),
        rtol.to_string(),
        "--out".into(),
        out.display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    ehva_data::load(out).unwrap().0
}

/// Halving the integrator tolerance changes the lift by less than 0.5 um RMS on every bench run.
#[test]
fn lift_converges_with_tolerance_on_bench_runs() {
    let d = tmp("converge");
    let rtol = ehva_sim::drive::SimOptions::default().rtol;
    let a = simulate_with_rtol(rtol, &d.join("a"));
    let b = simulate_with_rtol(rtol / 2.0, &d.join("b"));
    for (ra, rb) in a.runs.iter().zip(&b.runs) {
        let (ya, yb) = (ra.table.get("y_m").unwrap(), rb.table.get("y_m").unwrap());
        let rms =
            (ya.iter().zip(yb).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / ya.len() as f64).sqrt();
        assert!(rms < 0.5e-6, "{}: {rms} m RMS", ra.id);
    }
}
