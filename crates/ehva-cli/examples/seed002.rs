//! Writes the seed 002 datasets (ER pilot-stage servovalve, MODEL.md 6) used by
//! `experiments/seed002-er.toml`:
//!
//! - `datasets/seed002-figures`: inputs only, the conditions of the paper's figures (Fig. 6
//!   static law, Fig. 7 pilot frequency responses with the spool fixed, Fig. 17 whole valve
//!   depressurised, Figs. 15-16 flow against control pressure and field at 180 bar);
//! - `datasets/seed002-claims`: the paper's stated figures as data (18 L/min at 180 bar; the
//!   whole valve's control pressure 3 dB down at 233 Hz), for `fit`;
//! - `datasets/seed002-fig6-yield`: synthetic Fig. 6-range measurements from the model with
//!   the ER fluid's yield stress switched on (`er_yield_stress`, k_ty = 80 Pa/(kV/mm)^2) and
//!   seeded sensor noise: the paper's admitted discrepancy at low flow and high field, for
//!   `diagnose`.
//!
//! Run from the repository root: `cargo run -p ehva-cli --example seed002`.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use ehva_data::{Dataset, Device, DeviceKind, Meta, Run, Table, TestKind};
use ehva_estimate::rng::Rng;
use ehva_sim::er::ErLaw;
use ehva_sim::{EffectSet, Params};

const LPM: f64 = 1.0e-3 / 60.0;
const BAR: f64 = 1.0e5;
/// The main stage of seed 002 Appendix 1 (MODEL.md 6.3): spool 8 mm, 10.86 g; HLP 46.
const DEVICE: [(&str, f64); 3] = [("d_s", 0.008), ("m_s", 0.01086), ("rho", 880.0)];
/// Sensor noise of the synthetic Fig. 6 set: 0.05 bar plus 0.5 % of reading.
const DP_NOISE_PA: f64 = 0.05 * BAR;
const DP_NOISE_REL: f64 = 0.005;

fn dataset(name: &str, title: &str, source: &str, synthetic: bool) -> Dataset {
    let mut device = Device::new(DeviceKind::ServovalveEr);
    for (s, v) in DEVICE {
        device.params.insert(s.into(), v);
    }
    device.notes.insert(
        "d_s".into(),
        "seed 002 Appendix 1: spool diameter 8 mm".into(),
    );
    device.notes.insert(
        "rho".into(),
        "HLP 46 at 60 degC (seed 002 Appendix 1)".into(),
    );
    device.notes.insert(
        "m_s".into(),
        "seed 002 Appendix 1: spool mass 10.86 g".into(),
    );
    let mut ds = Dataset {
        meta: Meta::new(name),
        device,
        runs: Vec::new(),
    };
    ds.meta.title = Some(title.into());
    ds.meta.source = Some(source.into());
    ds.meta.synthetic = synthetic;
    ds
}

fn inputs_only(ds: &mut Dataset) {
    ds.meta
        .extra
        .insert("inputs_only".into(), toml::Value::Boolean(true));
}

fn run(id: &str, test: TestKind, table: Table, cond: &[(&str, f64)]) -> Run {
    let mut r = Run::new(id, test, table);
    for (k, v) in cond {
        r.conditions.insert((*k).into(), *v);
    }
    r
}

fn linspace(a: f64, b: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| a + (b - a) * k as f64 / (n - 1) as f64)
        .collect()
}

fn logspace(a: f64, b: f64, n: usize) -> Vec<f64> {
    linspace(a.ln(), b.ln(), n)
        .into_iter()
        .map(f64::exp)
        .collect()
}

/// A field-sine run (docs/DATA-EXTENSIONS.md): `output`, `spool_fixed`, Q_0, e_b, e_a.
fn sine_run(id: &str, f: Vec<f64>, spool_fixed: bool, ps: f64, e_amp: f64) -> Run {
    let f_ref = f[0];
    let mut r = run(
        id,
        TestKind::FrequencyResponse,
        Table::new().with("f_Hz", f),
        &[
            ("supply_pressure_Pa", ps),
            ("tank_pressure_Pa", 0.0),
            ("Q0_m3s", 3.5 * LPM),
            ("e_bias_kVmm", 2.5),
            ("e_amp_kVmm", e_amp),
            ("reference_frequency_Hz", f_ref),
        ],
    );
    r.extra
        .insert("output".into(), toml::Value::String("pA".into()));
    r.extra
        .insert("spool_fixed".into(), toml::Value::Boolean(spool_fixed));
    r
}

fn fig6_id(e: f64) -> String {
    format!("fig6_e{}", format!("{e:.1}").replace('.', "p"))
}

fn figures() -> Dataset {
    let mut ds = dataset(
        "seed002-figures",
        "Seed 002: conditions of Figs. 6, 7, 15, 16 and 17 (inputs only)",
        "Seed 002 (JIMSS, DOI 10.1177/1045389X19873427): Fig. 6 Q = 1.5-7 L/min, e = 0:0.5:5 kV/mm; \
         Fig. 7 Q = 3.5 L/min, e_b = 2.5 kV/mm, e_a = 0.5-2.5 kV/mm, spool fixed; Fig. 17 whole \
         valve depressurised; Figs. 15-16 at 180 bar. Written by crates/ehva-cli/examples/seed002.rs.",
        true,
    );
    inputs_only(&mut ds);
    for k in 0..=10 {
        let e = 0.5 * k as f64;
        let q = linspace(0.5 * LPM, 7.0 * LPM, 27);
        let n = q.len();
        let t = Table::new().with("q_m3s", q).with("e_kVmm", vec![e; n]);
        ds.runs
            .push(run(&fig6_id(e), TestKind::ErPressureDrop, t, &[]));
    }
    for k in 1..=5 {
        let ea = 0.5 * k as f64;
        let id = format!("fig7_pilot_ea{}", format!("{ea:.1}").replace('.', "p"));
        ds.runs
            .push(sine_run(&id, logspace(10.0, 2000.0, 61), true, 0.0, ea));
    }
    ds.runs.push(sine_run(
        "fig17_valve_depressurised",
        logspace(10.0, 2000.0, 61),
        false,
        0.0,
        1.0,
    ));
    let ps = 180.0 * BAR;
    let pd = linspace(-30.0 * BAR, 30.0 * BAR, 61);
    ds.runs.push(run(
        "fig15_flow_vs_pd_180bar",
        TestKind::FlowVsControlPressure,
        Table::new().with("pd_Pa", pd),
        &[("supply_pressure_Pa", ps), ("tank_pressure_Pa", 0.0)],
    ));
    ds.runs.push(run(
        "fig16_flow_vs_field_180bar",
        TestKind::FlowVsField,
        Table::new().with("e_kVmm", linspace(-2.5, 2.5, 51)),
        &[
            ("supply_pressure_Pa", ps),
            ("tank_pressure_Pa", 0.0),
            ("Q0_m3s", 3.5 * LPM),
            ("e_bias_kVmm", 2.5),
        ],
    ));
    ds
}

fn claims() -> Dataset {
    let mut ds = dataset(
        "seed002-claims",
        "Seed 002: the paper's stated figures as data (rated flow, valve bandwidth)",
        "Seed 002 abstract and conclusions: 18 L/min at 180 bar system pressure (full field, \
         e_b +- e_a = 5 and 0 kV/mm, Q = 3.5 L/min per half-bridge); Fig. 17: the control \
         pressures of the whole valve, main stage depressurised, constant up to 233 Hz (read as \
         3 dB down at 233 Hz; the phase is not stated, so the run has no phase_deg column).",
        false,
    );
    ds.runs.push(run(
        "rated_flow_180bar",
        TestKind::FlowVsField,
        Table::new()
            .with("e_kVmm", vec![2.5])
            .with("q_m3s", vec![18.0 * LPM]),
        &[
            ("supply_pressure_Pa", 180.0 * BAR),
            ("tank_pressure_Pa", 0.0),
            ("Q0_m3s", 3.5 * LPM),
            ("e_bias_kVmm", 2.5),
        ],
    ));
    let mut bw = sine_run("valve_bandwidth", vec![10.0, 233.0], false, 0.0, 1.0);
    bw.table = bw.table.with("amplitude_dB", vec![0.0, -3.0]);
    ds.runs.push(bw);
    ds
}

fn fig6_yield() -> Result<Dataset> {
    let mut ds = dataset(
        "seed002-fig6-yield",
        "Seed 002 Fig. 6 range: ER valve pressure drop against flow and field (synthetic)",
        "Synthetic: MODEL.md 6.1 with a Bingham yield stress k_ty e^2, k_ty = 80 Pa/(kV/mm)^2 \
         (effect er_yield_stress), sensor noise 0.05 bar + 0.5 %, seed 2002. It stands in for the \
         paper's unpublished Fig. 6 measurements, where the authors report that the model \
         disagrees only at low flow and high field. Written by crates/ehva-cli/examples/seed002.rs.",
        true,
    );
    let truth = Params {
        k_ty: 80.0,
        ..Params::default()
    };
    let law = ErLaw::new(&truth, EffectSet::parse_list("er_yield_stress")?)?;
    let mut rng = Rng::seed(2002);
    for k in 0..=10 {
        let e = 0.5 * k as f64;
        let q = linspace(1.5 * LPM, 7.0 * LPM, 12);
        let dp: Vec<f64> = q
            .iter()
            .map(|&q| {
                let v = law.dp(q, e);
                v + (DP_NOISE_PA + DP_NOISE_REL * v.abs()) * rng.normal()
            })
            .collect();
        let n = q.len();
        let t = Table::new()
            .with("q_m3s", q)
            .with("e_kVmm", vec![e; n])
            .with("dp_Pa", dp);
        ds.runs
            .push(run(&fig6_id(e), TestKind::ErPressureDrop, t, &[]));
    }
    Ok(ds)
}

fn write_dataset(ds: &Dataset, dir: &Path) -> Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("remove {}", dir.display()))?;
    }
    ehva_data::write(ds, dir)?;
    ehva_data::load(dir).with_context(|| format!("read back {}", dir.display()))?;
    Ok(())
}

fn main() -> Result<()> {
    let root = std::env::current_dir()?;
    anyhow::ensure!(
        root.join("datasets").is_dir(),
        "run from the repository root (no datasets/ here)"
    );
    let sets: BTreeMap<&str, Dataset> = [
        ("seed002-figures", figures()),
        ("seed002-claims", claims()),
        ("seed002-fig6-yield", fig6_yield()?),
    ]
    .into_iter()
    .collect();
    for (name, ds) in &sets {
        write_dataset(ds, &root.join("datasets").join(name))?;
        println!("wrote datasets/{name} ({} runs)", ds.runs.len());
    }
    Ok(())
}
