//! The subcommands. Each returns the process exit code or an error for `main_with_args`.

use std::path::Path;

use anyhow::{Context, Result};

use ehva_data::Dataset;
use ehva_model::builder::{self, ModelSpec, ServovalveChoice};
use ehva_model::runmodel::{self, Model, Prediction};
use ehva_sim::{Domain, Effect, Params};
use ehva_study::simulate;

use crate::{InputError, ModelArgs, SimulateArgs};

/// Loads a dataset, checking `[device]` symbols against MODEL.md section 5.
pub fn load_dataset(dir: &Path) -> Result<(Dataset, ehva_data::LoadReport)> {
    Ok(builder::load_dataset(dir)?)
}

pub fn validate(dir: &Path) -> Result<i32> {
    let (ds, report) = load_dataset(dir)?;
    print!("{report}");
    // The model must be able to drive every run: catch what DATA.md allows but the physics
    // cannot use (a [run.params] key that is not a symbol, say) here, not in the middle of a fit.
    for run in &ds.runs {
        let o = runmodel::run_overrides(run)?;
        if !o.is_empty() {
            let list: Vec<String> = o.iter().map(|(k, v)| format!("{k}={v}")).collect();
            println!("  {}: [run.params] {}", run.id, list.join(" "));
        }
        // the model layer's rule (runmodel::check_run), the one simulate, fit and diagnose use
        runmodel::check_run(ds.device.kind, run).with_context(|| {
            format!(
                "{} follows the ehva-dataset/1 layout, but the model cannot be evaluated on it",
                dir.display()
            )
        })?;
    }
    if ds.meta.inputs_only() {
        println!(
            "inputs only: no measured columns required (for `ehva simulate`, not for fitting)"
        );
    }
    println!("ok: {} is a valid ehva-dataset/1 dataset", dir.display());
    Ok(0)
}

/// Reads a `--fix` parameter file (if any) into the model; a note for every value that
/// overrides the dataset's `[device]` table. Returns the fixed values.
pub fn apply_fix_file(
    path: Option<&Path>,
    ds: &Dataset,
    model: &mut Model,
    notes: &mut Vec<String>,
) -> Result<std::collections::BTreeMap<String, f64>> {
    Ok(builder::apply_fix_file(path, ds, model, notes)?)
}

/// A measured dataset with its base model, the `--fix` values and the notes: what `fit` and
/// `diagnose` start from. `what` names the work an inputs-only dataset cannot have.
pub struct Measured {
    pub ds: Dataset,
    pub model: Model,
    pub fixed: std::collections::BTreeMap<String, f64>,
    pub notes: Vec<String>,
}

pub fn measured(
    dir: &Path,
    what: &str,
    model_args: &ModelArgs,
    fix: Option<&Path>,
) -> Result<Measured> {
    let (ds, _) = load_dataset(dir)?;
    if ds.meta.inputs_only() {
        return Err(InputError(format!(
            "{}: an inputs-only dataset has no measurements to {what}",
            dir.display()
        ))
        .into());
    }
    let (mut model, mut notes) = build_model(model_args, &ds)?;
    let fixed = apply_fix_file(fix, &ds, &mut model, &mut notes)?;
    Ok(Measured {
        ds,
        model,
        fixed,
        notes,
    })
}

/// The model of `--params/--effects/--servovalve/--rtol` for a dataset (the model layer's
/// builder: workbench defaults, then the dataset's `[device]`, then the parameter file).
pub fn build_model(args: &ModelArgs, ds: &Dataset) -> Result<(Model, Vec<String>)> {
    let servovalve = ServovalveChoice::from_name(&args.servovalve)
        .ok_or_else(|| InputError(format!("--servovalve `{}` is unknown", args.servovalve)))?;
    let spec = ModelSpec {
        params_file: args.params.as_deref(),
        effects: &args.effects,
        servovalve,
        rtol: args.rtol,
    };
    Ok(builder::build(&spec, ds)?)
}

fn fmt_opt(v: Option<f64>, scale: f64, prec: usize) -> String {
    v.map(|x| format!("{:.*}", prec, x * scale))
        .unwrap_or_else(|| "-".into())
}

pub fn simulate(a: &SimulateArgs) -> Result<i32> {
    if let Some(rpm) = a.engine_speed_rpm {
        if !(rpm.is_finite() && rpm > 0.0) {
            return Err(InputError(format!(
                "--engine-speed-rpm {rpm} must be a positive number"
            ))
            .into());
        }
    }
    let (ds, _) = load_dataset(&a.dir)?;
    let (model, notes) = build_model(&a.model, &ds)?;
    for n in &notes {
        eprintln!("note: {n}");
    }
    let progress = crate::progress::Screen::new(false).stage("simulate runs", ds.runs.len());
    let preds = runmodel::predict_dataset_with(&model, &ds, &|| progress.inc(1))?;
    progress.finish();
    let sim = simulate::simulation(&ds, &model, &preds, a.engine_speed_rpm)?;
    sim.write(&a.out)?;
    // Readable summary on stdout.
    println!(
        "simulated {} runs of {} -> {}",
        ds.runs.len(),
        ds.meta.name,
        a.out.display()
    );
    let runs = sim.metrics["runs"].as_object().cloned().unwrap_or_default();
    if runs.values().any(|m| m.get("opening_delay_s").is_some()) {
        println!(
            "{:<22} {:>9} {:>9} {:>9} {:>9} {:>8} {:>9}",
            "run", "delay ms", "open ms", "close ms", "seat m/s", "lift mm", "ACS degmm"
        );
        for run in &ds.runs {
            let Some(m) = runs
                .get(&run.id)
                .filter(|m| m.get("opening_delay_s").is_some())
            else {
                continue;
            };
            let g = |k: &str| m[k].as_f64();
            println!(
                "{:<22} {:>9} {:>9} {:>9} {:>9} {:>8} {:>9}",
                run.id,
                fmt_opt(g("opening_delay_s"), 1e3, 2),
                fmt_opt(g("opening_time_s"), 1e3, 2),
                fmt_opt(g("closing_time_s"), 1e3, 2),
                fmt_opt(g("seating_velocity_m_s"), 1.0, 3),
                fmt_opt(g("max_lift_m"), 1e3, 3),
                fmt_opt(g("angle_cross_section_deg_mm"), 1.0, 2),
            );
        }
    }
    for (run, pred) in ds.runs.iter().zip(&preds) {
        if let Prediction::Static(_) = pred {
            let ch = runmodel::model_channels(run.test)[0];
            let sim = pred.channel(ch).unwrap_or(&[]);
            let (lo, hi) = sim
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                    (l.min(*v), h.max(*v))
                });
            println!(
                "{:<22} {} {} rows, {ch} from {lo:.4e} to {hi:.4e}",
                run.id,
                run.test,
                sim.len()
            );
        }
    }
    Ok(0)
}

pub fn effects() -> Result<i32> {
    println!("Effect catalogue (MODEL.md section 4). Switch on with --effects name1,name2.\n");
    for e in Effect::ALL {
        let dom = match e.domain() {
            Domain::Dynamic => "dynamic",
            Domain::Static => "static",
            Domain::Both => "dynamic+static",
            Domain::Servo => "servovalve dynamics",
        };
        println!("{:<20} [{dom}] {}", e.name(), e.summary());
        for p in e.params() {
            let null = match p.null {
                Some(v) if v.is_infinite() => "inf".to_string(),
                Some(v) => format!("{v}"),
                None if p.symbol == "F_s" => "= F_t".to_string(),
                None => "(shape only)".to_string(),
            };
            println!(
                "    {:<6} [{}] null {null}, range {:e} .. {:e}",
                p.symbol,
                Params::unit(p.symbol).unwrap_or(""),
                p.lower,
                p.upper
            );
        }
    }
    Ok(0)
}

pub fn params() -> Result<i32> {
    let d = Params::default();
    println!("Parameter symbols (MODEL.md section 5), SI units, with the workbench defaults.\n");
    for p in ehva_sim::SYMBOLS {
        let v = d.get(p.symbol).unwrap_or(f64::NAN);
        println!(
            "{:<7} {:>14} {:<16} {}",
            p.symbol,
            format!("{v:e}"),
            p.unit,
            p.meaning()
        );
    }
    Ok(0)
}
