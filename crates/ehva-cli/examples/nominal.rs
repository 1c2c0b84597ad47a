//! Chooses the nominal parameters the seeds do not give by fitting the figures of MODEL.md 3.3,
//! and writes the input-only seed datasets that reproduce them.
//!
//! Run: `cargo run --release -p ehva-cli --example nominal` (from the repository root). It
//! writes `experiments/nominal/nominal.toml`, `experiments/nominal/RESULTS.md`,
//! `datasets/seed000-fig7` and `datasets/seed001-table2`. `ehva_sim::Params::default()` carries
//! the fitted values (a test checks that it equals `nominal.toml`).
//!
//! Stage 1 (seed 000 Fig. 7, 10 MPa, spring 210 N): the coil inductance `L`, dead volume `V0`,
//! chamber leakage `k_v`, viscous friction `C` and return-edge coefficient `K_QT` are fitted by
//! bounded Levenberg-Marquardt to five targets: opening delay 3.5 ms (the middle of 2.5-5 ms),
//! closing with the return opening equal to the overlap (mode A) in 30 ms at 0.26 m/s, and with
//! the full return opening (mode B) in 3 ms at 3 m/s. Target spreads (the residual weights) are
//! the resolution the seeds state them with.
//!
//! Stage 2 (seed 001 Table 2, 3000 rpm): the opening-signal duration `t_0` of the bipolar
//! command is fitted so that the steel valve with the classic spring reaches its 587.45 deg mm;
//! the other three configurations are then predictions (only the masses change), and their
//! ratios to the reference are the test of the physics.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use ehva_data::{Dataset, Device, DeviceKind, Meta, Run, Table, TestKind};
use ehva_estimate::error::EvalError;
use ehva_estimate::lm::LmOptions;
use ehva_estimate::params::{ParamSet, ParamSpec};
use ehva_estimate::problem::Problem;
use ehva_sim::drive::{simulate_lift, LiftRun, SimOptions};
use ehva_sim::metrics::LiftMetrics;
use ehva_sim::{EffectSet, Input, Params};

const SUPPLY_PA: f64 = 10.0e6;
const DT_S: f64 = 2.0e-5;
const T_OPEN_S: f64 = 0.002;
/// Seed 000 Fig. 7: opening command held 12 ms, as on the bench.
const T_CLOSE_S: f64 = 0.014;
const FIG7_LEN_S: f64 = 0.060;
const RPM: f64 = 3000.0;
/// Seed 001 Table 1 masses [kg].
const STEEL_VALVE: f64 = 0.041;
const TIAL_VALVE: f64 = 0.027;
const LOCKS: f64 = 0.001;
const CAP: f64 = 0.006;
const CLASSIC_SPRING: f64 = 0.022;
const MACHINED_SPRING: f64 = 0.039;
/// Seed 001 Table 2 [deg mm].
const TABLE2: [(&str, f64, f64, f64); 4] = [
    ("tial_classic", TIAL_VALVE, CLASSIC_SPRING, 554.96),
    ("tial_machined", TIAL_VALVE, MACHINED_SPRING, 554.41),
    ("steel_classic", STEEL_VALVE, CLASSIC_SPRING, 587.45),
    ("steel_machined", STEEL_VALVE, MACHINED_SPRING, 571.99),
];

fn grid(len_s: f64) -> Vec<f64> {
    let n = (len_s / DT_S).round() as usize;
    (0..=n).map(|k| k as f64 * DT_S).collect()
}

/// Zero-order-hold command sampled on the grid.
fn command(t: &[f64], points: &[(f64, f64)]) -> Vec<f64> {
    t.iter()
        .map(|&ti| {
            points
                .iter()
                .rev()
                .find(|(tp, _)| ti >= *tp - 1e-12)
                .map(|p| p.1)
                .unwrap_or(0.0)
        })
        .collect()
}

/// Mode A closing voltage: the return orifice is opened by as much as the spool overlap,
/// `s_AT = -x - x0T = x0T`, so `x = -2 x0T` and `u = -(2 x0T / k_x - i_0) R` (MODEL.md 1.1/1.2
/// steady state; the reading is in docs/READINGS.md).
fn mode_a_voltage(p: &Params) -> f64 {
    -(2.0 * p.x0T / p.k_x - p.i_0) * p.R
}

fn metrics(p: &Params, t: &[f64], u: &[f64], rpm: Option<f64>) -> Result<LiftMetrics, String> {
    let run = LiftRun {
        t_s: t,
        input: Input::Voltage(u),
        supply_pressure_pa: SUPPLY_PA,
        tank_pressure_pa: 0.0,
        spring_preload_n: None,
        pcyl_pa: None,
        pa0_pa: 0.0,
    };
    let out = simulate_lift(p, EffectSet::NONE, &run, &SimOptions::default())
        .map_err(|e| e.to_string())?;
    LiftMetrics::from_output(&out, u, rpm).map_err(|e| e.to_string())
}

struct Fig7 {
    base: Params,
    free: Vec<&'static str>,
    t: Vec<f64>,
}

/// (name, target, spread) of stage 1.
const TARGETS: [(&str, f64, f64); 5] = [
    ("opening_delay_s", 3.5e-3, 0.25e-3),
    ("mode A closing_time_s", 30e-3, 1e-3),
    ("mode A seating_velocity_m_s", 0.26, 0.01),
    ("mode B closing_time_s", 3e-3, 0.1e-3),
    ("mode B seating_velocity_m_s", 3.0, 0.1),
];

impl Fig7 {
    fn params(&self, theta: &[f64]) -> Params {
        let mut p = self.base.clone();
        for (s, v) in self.free.iter().zip(theta) {
            p.set(s, *v).expect("known symbol");
        }
        p
    }

    fn inputs(&self, p: &Params) -> (Vec<f64>, Vec<f64>) {
        let a = command(&self.t, &[(T_OPEN_S, 10.0), (T_CLOSE_S, mode_a_voltage(p))]);
        let b = command(&self.t, &[(T_OPEN_S, 10.0), (T_CLOSE_S, -10.0)]);
        (a, b)
    }

    fn values(&self, p: &Params) -> Result<[f64; 5], String> {
        let (ua, ub) = self.inputs(p);
        let a = metrics(p, &self.t, &ua, None)?;
        let b = metrics(p, &self.t, &ub, None)?;
        let need = |v: Option<f64>, what: &str| v.ok_or_else(|| format!("{what} undefined"));
        Ok([
            need(a.opening_delay_s, "opening delay")?,
            need(a.closing_time_s, "mode A closing")?,
            need(a.seating_velocity_m_s, "mode A seating")?,
            need(b.closing_time_s, "mode B closing")?,
            need(b.seating_velocity_m_s, "mode B seating")?,
        ])
    }
}

impl Problem for Fig7 {
    fn n_residuals(&self) -> usize {
        TARGETS.len()
    }
    fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        let v = self
            .values(&self.params(theta))
            .map_err(EvalError::Failed)?;
        for (k, (_, target, spread)) in TARGETS.iter().enumerate() {
            out[k] = (v[k] - target) / spread;
        }
        Ok(())
    }
}

struct Table2 {
    p: Params,
    t: Vec<f64>,
}

impl Table2 {
    fn input(&self, t0_s: f64) -> Vec<f64> {
        command(&self.t, &[(T_OPEN_S, 10.0), (T_OPEN_S + t0_s, -10.0)])
    }
    fn acs(&self, t0_s: f64, valve: f64, spring: f64) -> Result<f64, String> {
        let mut p = self.p.clone();
        p.m_v = m_v(valve, spring);
        metrics(&p, &self.t, &self.input(t0_s), Some(RPM))?
            .angle_cross_section_deg_mm
            .ok_or_else(|| "no angle-cross-section".to_string())
    }
}

/// Valve assembly: valve + cap + stem locks + one third of the spring (MODEL.md 3.2).
fn m_v(valve: f64, spring: f64) -> f64 {
    valve + CAP + LOCKS + spring / 3.0
}

impl Problem for Table2 {
    fn n_residuals(&self) -> usize {
        1
    }
    fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        let (_, v, s, target) = TABLE2[2];
        out[0] = (self.acs(theta[0], v, s).map_err(EvalError::Failed)? - target) / 1.0;
        Ok(())
    }
}

/// Run id, time grid, input, extra conditions (`params.<symbol>` goes to `[run.params]`).
type RunSpec = (String, Vec<f64>, Vec<f64>, BTreeMap<String, f64>);

fn lift_dataset(name: &str, title: &str, source: &str, p: &Params, runs: Vec<RunSpec>) -> Dataset {
    let mut device = Device::new(DeviceKind::ValveDrive);
    for s in [
        "R", "k_x", "x_max", "w_v", "z_v", "A", "m_p", "k", "y_pmax", "D_vs",
    ] {
        device
            .params
            .insert(s.to_string(), p.get(s).expect("symbol"));
    }
    device.notes.insert(
        "k".into(),
        "seed 001 Table 1: 210 N closed, 370 N at 8 mm lift".into(),
    );
    let mut ds = Dataset {
        meta: Meta::new(name),
        device,
        runs: Vec::new(),
    };
    ds.meta.title = Some(title.into());
    ds.meta.source = Some(source.into());
    ds.meta.synthetic = true;
    ds.meta
        .extra
        .insert("inputs_only".into(), toml::Value::Boolean(true));
    for (id, t, u, extra) in runs {
        let table = Table::new().with("t_s", t).with("u_V", u);
        let mut run = Run::new(id, TestKind::LiftTrace, table);
        run.conditions
            .insert("supply_pressure_Pa".into(), SUPPLY_PA);
        run.conditions.insert("tank_pressure_Pa".into(), 0.0);
        run.conditions.insert("spring_preload_N".into(), p.F_0);
        for (k, v) in extra {
            if let Some(sym) = k.strip_prefix("params.") {
                let mut tab = toml::Table::new();
                tab.insert(sym.to_string(), toml::Value::Float(v));
                run.extra.insert("params".into(), toml::Value::Table(tab));
            } else {
                run.conditions.insert(k, v);
            }
        }
        ds.runs.push(run);
    }
    ds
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
    if !root.join("datasets").is_dir() {
        bail!("run from the repository root");
    }
    // Stage 1: seed 000 Fig. 7.
    let free = vec!["L", "V0", "k_v", "K_QT"];
    // Fixed starting values, so the result does not depend on the defaults it produces.
    let base = Params {
        L: 0.05,
        V0: 2e-6,
        k_v: 1e-12,
        K_QT: 6e-4,
        ..Params::default()
    };
    let fig7 = Fig7 {
        base: base.clone(),
        free: free.clone(),
        t: grid(FIG7_LEN_S),
    };
    let bounds: BTreeMap<&str, (f64, f64)> = [
        ("L", (0.005, 2.0)),
        ("V0", (5e-7, 1e-5)),
        ("k_v", (1e-14, 1e-9)),
        ("C", (0.1, 500.0)),
        ("K_QT", (1e-4, 3e-3)),
    ]
    .into_iter()
    .collect();
    let specs = free
        .iter()
        .map(|s| {
            let (lo, hi) = bounds[s];
            ParamSpec::bounded(s, base.get(s).unwrap().clamp(lo, hi), lo, hi).log()
        })
        .collect();
    let set = ParamSet::new(specs)?;
    // Multi-start: single starts stall where the delay and the mode B speed trade off.
    let opts = ehva_estimate::fit::FitOptions {
        multistart: Some(ehva_estimate::multistart::MultiStartOptions {
            n_starts: 12,
            seed: 20261213,
            ..Default::default()
        }),
        profile: ehva_estimate::profile::ProfileOptions {
            enabled: false,
            ..Default::default()
        },
        ..Default::default()
    };
    let fit = ehva_estimate::fit::fit(&fig7, &set, &opts)?;
    let theta: Vec<f64> = free.iter().map(|s| fit.parameters[*s]).collect();
    let p1 = fig7.params(&theta);
    let v = fig7.values(&p1).map_err(anyhow::Error::msg)?;
    eprintln!(
        "stage 1: cost {:.3e}, converged {}, {} iterations",
        fit.cost, fit.converged, fit.iterations
    );

    // Stage 2: seed 001 Table 2.
    let t2 = Table2 {
        p: p1.clone(),
        t: grid(0.040),
    };
    let set2 = ParamSet::new(vec![ParamSpec::bounded("t_0", 0.008, 0.002, 0.02)])?;
    // The command is sampled every 20 us, so the angle-cross-section is a staircase in t_0:
    // difference over several samples.
    let mut lm2 = LmOptions::default();
    lm2.fd.rel_step = Some(0.02);
    let fit2 = ehva_estimate::fit::least_squares(&t2, &set2, &lm2)?;
    let t0 = fit2.values[0];
    let acs: Vec<f64> = TABLE2
        .iter()
        .map(|(_, v, s, _)| t2.acs(t0, *v, *s))
        .collect::<Result<_, _>>()
        .map_err(anyhow::Error::msg)?;

    // Results.
    let mut nominal = BTreeMap::new();
    for s in &free {
        nominal.insert(s.to_string(), p1.get(s).unwrap());
    }
    let out_dir = root.join("experiments/nominal");
    std::fs::create_dir_all(&out_dir)?;
    let mut toml_text = String::from(
        "# Nominal parameters fitted to MODEL.md 3.3 by `cargo run --release -p ehva-cli --example nominal`.\n\
         # ehva_sim::Params::default() carries exactly these values (tests/seeds.rs checks it).\n",
    );
    for (k, val) in &nominal {
        toml_text.push_str(&format!("{k} = {val:?}\n"));
    }
    std::fs::write(out_dir.join("nominal.toml"), toml_text)?;

    let mut md = String::from("# Nominal parameters from the seed figures\n\n");
    md.push_str("Generated by `cargo run --release -p ehva-cli --example nominal`; see the doc comment of\n`crates/ehva-cli/examples/nominal.rs` for the method.\n\n");
    md.push_str("## Stage 1: seed 000 Fig. 7 (10 MPa, 210 N)\n\n| parameter | fitted | bounds |\n|---|---|---|\n");
    for s in &free {
        let (lo, hi) = bounds[s];
        md.push_str(&format!(
            "| `{s}` | {:.4e} {} | {lo:e} .. {hi:e} |\n",
            p1.get(s).unwrap(),
            Params::unit(s).unwrap_or("")
        ));
    }
    md.push_str(&format!(
        "\nLM: cost {:.3e} (sum of squared weighted residuals), converged {}, {} iterations.\n\n| figure | target | simulated |\n|---|---|---|\n",
        fit.cost, fit.converged, fit.iterations
    ));
    for (k, (name, target, _)) in TARGETS.iter().enumerate() {
        md.push_str(&format!("| {name} | {target} | {:.4} |\n", v[k]));
    }
    md.push_str(&format!(
        "\nMode A closing command: {:.3} V (return orifice opened by the overlap `x0T` = {:.1} um).\n",
        mode_a_voltage(&p1),
        p1.x0T * 1e6
    ));
    md.push_str(&format!(
        "\n## Stage 2: seed 001 Table 2 (3000 rpm)\n\nOpening signal `t_0` = {:.3} ms fitted on steel + classic; the rest are predictions.\n\n| configuration | m_v [g] | Table 2 [deg mm] | simulated | ratio to steel+classic, seed | simulated |\n|---|---|---|---|---|---|\n",
        t0 * 1e3
    ));
    for (k, (id, valve, spring, target)) in TABLE2.iter().enumerate() {
        md.push_str(&format!(
            "| {id} | {:.2} | {target} | {:.2} | {:.4} | {:.4} |\n",
            m_v(*valve, *spring) * 1e3,
            acs[k],
            target / TABLE2[2].3,
            acs[k] / acs[2]
        ));
    }
    std::fs::write(out_dir.join("RESULTS.md"), &md)?;
    print!("{md}");

    // Seed datasets (inputs only).
    let t = grid(FIG7_LEN_S);
    let (ua, ub) = fig7.inputs(&p1);
    let fig7_ds = lift_dataset(
        "seed000-fig7",
        "Seed 000 Fig. 7: the two closing modes at 10 MPa (inputs only)",
        "Inputs reconstructed from seed 000 (Szydlowski) Fig. 7 and MODEL.md 3.3: +10 V from 2 ms, closing command at 14 ms; mode A holds the return opening equal to the spool overlap, mode B opens the return fully. Written by crates/ehva-cli/examples/nominal.rs.",
        &p1,
        vec![
            ("p10_modeA_overlap".into(), t.clone(), ua, BTreeMap::new()),
            ("p10_modeB_full_return".into(), t.clone(), ub, BTreeMap::new()),
        ],
    );
    write_dataset(&fig7_ds, &root.join("datasets/seed000-fig7"))?;
    let t40 = grid(0.040);
    let runs = TABLE2
        .iter()
        .map(|(id, valve, spring, _)| {
            let mut extra = BTreeMap::new();
            extra.insert("engine_speed_rpm".to_string(), RPM);
            extra.insert("params.m_v".to_string(), m_v(*valve, *spring));
            (id.to_string(), t40.clone(), t2.input(t0), extra)
        })
        .collect();
    let t2_ds = lift_dataset(
        "seed001-table2",
        "Seed 001 Table 2: steel and TiAl valves with classic and machined springs, 3000 rpm (inputs only)",
        "Seed 001 Table 1 masses (valve 41 g steel / 27 g TiAl, cap 6 g, locks 1 g, spring 22 g classic / 39 g machined; m_v = valve + cap + locks + spring/3 in [run.params]) at 3000 rpm; bipolar command +10 V from 2 ms for t_0 then -10 V, t_0 fitted on steel + classic. Written by crates/ehva-cli/examples/nominal.rs.",
        &p1,
        runs,
    );
    write_dataset(&t2_ds, &root.join("datasets/seed001-table2"))?;
    eprintln!("wrote experiments/nominal/, datasets/seed000-fig7, datasets/seed001-table2");
    Ok(())
}
