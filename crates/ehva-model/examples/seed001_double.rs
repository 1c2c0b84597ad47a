//! Writes `datasets/seed001-double`: seed 001 Table 2's four valve and spring configurations
//! on the double-acting drive (MODEL.md 3.4), inputs only.
//!
//! It starts from `datasets/seed001-table2` (the same masses in `[run.params]`, the same
//! bipolar command shape: +10 V from 2 ms for `t_0`, then -10 V) and changes the device to
//! `valve_drive_double` with the nominal 3-way valve made a symmetric 4-way one (`K_PA = K_PB
//! = K_QS`, `K_AT = K_BT = K_QT`, `x_PA = x_PB = x0S`, `x_AT = x_BT = x0T`), so that chamber A
//! sees exactly the single-acting drive's valve and the comparison isolates chamber B
//! (`A_B`, `V0B` at their defaults). `t_0` is calibrated again, on the 20 us grid of the
//! command, so that steel + classic gives Table 2's 587.45 deg mm, as seed001-table2 does for
//! the single-acting drive.
//!
//! Run from the workspace root: `cargo run --release -p ehva-estimate --example seed001_double`.

use ehva_data::{Column, DeviceKind};
use ehva_model::runmodel::{device_params, predict, run_params, Model, Prediction};
use ehva_sim::metrics::LiftMetrics;
use ehva_sim::{EffectSet, Params};

const TARGET_DEG_MM: f64 = 587.45;
const CALIBRATION_RUN: &str = "steel_classic";
const T_ON_S: f64 = 0.002;
const DT_S: f64 = 2e-5;

fn command(t_s: &[f64], t0_s: f64) -> Vec<f64> {
    t_s.iter()
        .map(|&t| {
            if t < T_ON_S - 1e-9 {
                0.0
            } else if t < T_ON_S + t0_s - 1e-9 {
                10.0
            } else {
                -10.0
            }
        })
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (mut ds, _) = ehva_data::load("datasets/seed001-table2")?;
    ds.meta.name = "seed001-double".into();
    ds.meta.title = Some(
        "Seed 001 Table 2 on the double-acting drive (MODEL.md 3.4): steel and TiAl valves with classic and machined springs, 3000 rpm (inputs only)"
            .into(),
    );
    ds.device.kind = DeviceKind::ValveDriveDouble;
    let nominal = Params::default();
    for (sym, v) in [
        ("K_PA", nominal.K_QS),
        ("K_PB", nominal.K_QS),
        ("K_AT", nominal.K_QT),
        ("K_BT", nominal.K_QT),
        ("x_PA", nominal.x0S),
        ("x_PB", nominal.x0S),
        ("x_AT", nominal.x0T),
        ("x_BT", nominal.x0T),
    ] {
        ds.device.params.insert(sym.into(), v);
    }
    ds.device.notes.insert(
        "K_PA".into(),
        "4-way edges: the nominal 3-way valve (K_QS, K_QT, x0S, x0T) made symmetric".into(),
    );
    let model = Model::new(device_params(&ds, &Params::default())?, EffectSet::NONE);
    let run = ds
        .run(CALIBRATION_RUN)
        .ok_or("seed001-table2 has no steel_classic run")?
        .clone();
    let t_s = run.t_s().ok_or("no t_s")?.to_vec();
    let rpm = run.conditions.get("engine_speed_rpm").copied();
    let acs = |t0_s: f64| -> Result<f64, Box<dyn std::error::Error>> {
        let mut r = run.clone();
        set_input(&mut r, command(&t_s, t0_s));
        let p = run_params(&model.params, &r)?;
        let Prediction::Lift(out) = predict(&model, &p, ds.device.kind, &r)? else {
            return Err("not a lift prediction".into());
        };
        let u = r.table.get("u_V").ok_or("no u_V")?;
        let m = LiftMetrics::from_output(&out, u, rpm)?;
        // a command too short to lift the valve 0.1 mm has none: zero
        Ok(m.angle_cross_section_deg_mm.unwrap_or(0.0))
    };
    // The angle-cross-section grows with t_0: bisect on the command's sample grid.
    let (mut lo, mut hi) = (50usize, 600usize); // 1 ms .. 12 ms in 20 us samples
    if acs(lo as f64 * DT_S)? > TARGET_DEG_MM || acs(hi as f64 * DT_S)? < TARGET_DEG_MM {
        return Err("the target is not bracketed by t_0 in 1..12 ms".into());
    }
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if acs(mid as f64 * DT_S)? < TARGET_DEG_MM {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let (a_lo, a_hi) = (acs(lo as f64 * DT_S)?, acs(hi as f64 * DT_S)?);
    let n = if TARGET_DEG_MM - a_lo < a_hi - TARGET_DEG_MM {
        lo
    } else {
        hi
    };
    let t0_s = n as f64 * DT_S;
    eprintln!(
        "t_0 = {:.2} ms: steel + classic {:.2} deg mm",
        t0_s * 1e3,
        acs(t0_s)?
    );
    for r in &mut ds.runs {
        let t = r.t_s().ok_or("no t_s")?.to_vec();
        set_input(r, command(&t, t0_s));
    }
    ds.meta.source = Some(format!(
        "Seed 001 Table 1 masses as in datasets/seed001-table2 (m_v in [run.params]) at 3000 rpm on the double-acting drive of MODEL.md 3.4; 4-way edges = the nominal 3-way valve made symmetric; A_B, V0B at their defaults; bipolar command +10 V from 2 ms for t_0 = {:.2} ms then -10 V, t_0 calibrated on steel + classic to 587.45 deg mm. Written by crates/ehva-estimate/examples/seed001_double.rs.",
        t0_s * 1e3
    ));
    let out = std::path::Path::new("datasets/seed001-double");
    if out.exists() {
        std::fs::remove_dir_all(out)?;
    }
    ehva_data::write(&ds, out)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

fn set_input(r: &mut ehva_data::Run, u: Vec<f64>) {
    r.table.columns.retain(|c| c.name != "u_V");
    r.table.columns.push(Column::new("u_V", u));
}
