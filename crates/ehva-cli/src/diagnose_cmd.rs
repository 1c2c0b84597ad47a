//! `ehva diagnose`: what the fitted model gets wrong, which catalogue effect explains it, and
//! what adding it gains.
//!
//! The work is `ehva_diagnosis::diagnose`; this file parses options, prints progress on stderr
//! and the summary on stdout, and writes the JSON, the report folder and the final parameters.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use ehva_data::{Dataset, DeviceKind, TestKind};
use ehva_diagnosis::{diagnose, DiagnoseError, DiagnoseOptions, Diagnosis};
use ehva_model::runmodel::{self, Model};
use ehva_report::HtmlReport;
use ehva_sim::EffectSet;

use crate::{commands, outdir, study, InputError, ModelArgs};

#[derive(Args, Debug)]
pub struct DiagnoseArgs {
    /// Dataset folder to diagnose.
    pub dir: PathBuf,
    /// Parameters held fixed at these values (flat TOML, `symbol = value`, SI), e.g. the
    /// valve from a flow-bench diagnosis. An effect whose primary parameter is given off its
    /// null is switched on as known; at its null, it is not screened.
    #[arg(long, value_name = "P.toml")]
    pub fix: Option<PathBuf>,
    /// Write the diagnosis (selected, ambiguous, candidates, baseline, final, gain, ...) as
    /// JSON here.
    #[arg(long, value_name = "F.json")]
    pub json: Option<PathBuf>,
    /// Write a report folder: index.html (self-contained: verdict, residual analysis, candidate
    /// tables, the figures inline), summary.md, the figures as .svg (candidate ranking,
    /// baseline against extended, residuals with whiteness bands, the dataset's test
    /// figures), diagnosis.json and final.toml.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Write the final model's parameters (fitted and --fix) as a parameter file, for the
    /// next diagnosis's or fit's --fix.
    #[arg(long, value_name = "P.toml")]
    pub out: Option<PathBuf>,
    /// Screen only these effects (comma-separated; default every applicable one).
    #[arg(long, value_name = "e1,e2")]
    pub effects: Option<String>,
    /// Family-wise level of each step's likelihood-ratio tests (Bonferroni over candidates).
    #[arg(long, default_value_t = 0.01)]
    pub alpha: f64,
    /// Forward-selection steps at most.
    #[arg(long, default_value_t = 6)]
    pub max_steps: usize,
    /// Candidates refitted per step (by screening statistic).
    #[arg(long, default_value_t = 3)]
    pub max_refits: usize,
    /// Static runs longer than this are fitted on every k-th row (RMS is always on all rows).
    #[arg(long, default_value_t = 2500)]
    pub max_rows: usize,
    /// Latin-hypercube starts of the baseline fit (default 8 for static datasets, 0 for lift
    /// traces).
    #[arg(long, value_name = "N")]
    pub starts: Option<usize>,
    /// Seed of the multi-start design.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Profile-likelihood intervals for baseline and final parameters (slow on lift traces).
    #[arg(long)]
    pub profiles: bool,
    /// Servovalve model: `reduced` (MODEL.md 1.2), `two-stage` (1.3), `flapper-nozzle` (1.4) or
    /// `auto` (the dataset's `[device] pilot_model`, else `reduced`).
    #[arg(long, default_value = "auto", value_parser = ["auto", "reduced", "two-stage", "flapper-nozzle"])]
    pub servovalve: String,
    /// Relative tolerance of the lift-trace integrator (default 1e-7).
    #[arg(long)]
    pub rtol: Option<f64>,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// No progress on stderr.
    #[arg(long)]
    pub quiet: bool,
}

fn bad(msg: String) -> anyhow::Error {
    InputError(msg).into()
}

fn diag_error(e: DiagnoseError) -> anyhow::Error {
    if e.is_bad_input() {
        bad(e.to_string())
    } else {
        anyhow::Error::new(e).context("diagnosis failed")
    }
}

/// The final model as a flat parameter file: the fixed parameters passed in, then the fitted
/// shared parameters (per-run nuisances such as `pA0@run` are left out).
pub fn final_toml(d: &Diagnosis) -> String {
    let mut flat: BTreeMap<String, f64> = d.fixed.clone();
    for (k, v) in &d.final_model.parameters {
        if !k.contains('@') {
            flat.insert(k.clone(), *v);
        }
    }
    let mut s = format!(
        "# ehva diagnose of dataset `{}` ({}): {}\n# effects of the final model: {}\n# fitted values and the fixed ones passed in (SI)\n",
        d.dataset,
        d.kind,
        d.verdict,
        if d.final_model.effects.is_empty() {
            "none".to_string()
        } else {
            d.final_model.effects.join(", ")
        }
    );
    for (k, v) in &flat {
        if v.is_infinite() {
            s.push_str(&format!("{k} = \"inf\"\n"));
        } else {
            s.push_str(&format!("{k} = {v:e}\n"));
        }
    }
    s
}

pub fn run(a: &DiagnoseArgs) -> Result<i32> {
    let (ds, _) = commands::load_dataset(&a.dir)?;
    if ds.meta.inputs_only() {
        return Err(bad(format!(
            "{}: an inputs-only dataset has no measurements to diagnose",
            a.dir.display()
        )));
    }
    let model_args = ModelArgs {
        params: None,
        effects: String::new(),
        servovalve: a.servovalve.clone(),
        rtol: a
            .rtol
            .unwrap_or(ehva_sim::drive::SimOptions::default().rtol),
    };
    let (mut model, mut notes) = commands::build_model(&model_args, &ds)?;
    let fixed = commands::apply_fix_file(a.fix.as_deref(), &ds, &mut model, &mut notes)?;
    if let Some(r) = a.rtol {
        if !(r > 0.0 && r < 0.1) {
            return Err(bad(format!("--rtol {r} must lie in (0, 0.1)")));
        }
    }
    if !(a.alpha > 0.0 && a.alpha < 1.0) {
        return Err(bad(format!("--alpha {} must lie in (0, 1)", a.alpha)));
    }
    if a.max_steps == 0 || a.max_rows < 10 {
        return Err(bad("--max-steps must be >= 1 and --max-rows >= 10".into()));
    }
    if a.threads == Some(0) {
        return Err(bad("--threads must be at least 1".into()));
    }
    let candidates = match &a.effects {
        Some(list) => {
            let set = EffectSet::parse_list(list).map_err(|e| bad(e.to_string()))?;
            let (ok, wrong): (Vec<_>, Vec<_>) = set
                .iter()
                .partition(|&e| runmodel::effect_applies(e, ds.device.kind));
            if !wrong.is_empty() {
                let names: Vec<&str> = wrong.iter().map(|e| e.name()).collect();
                let tables: Vec<String> = wrong
                    .iter()
                    .map(|&e| format!("{e}: {}", runmodel::foreign_domain(e)))
                    .collect();
                let msg = format!(
                    "--effects: {} cannot act on a {} dataset (tables {}; see `ehva effects`)",
                    names.join(", "),
                    ds.device.kind,
                    tables.join(", ")
                );
                if ok.is_empty() {
                    return Err(bad(msg));
                }
                notes.push(format!("{msg}; not screened"));
            }
            Some(set)
        }
        None => None,
    };
    // outputs that cannot be written are refused before the work, not after
    if let Some(dir) = &a.report {
        outdir::check_target(dir)?;
    }
    let is_lift = ds
        .runs
        .iter()
        .any(|r| r.test == ehva_data::TestKind::LiftTrace);
    let opts = DiagnoseOptions {
        alpha: a.alpha,
        max_steps: a.max_steps,
        max_refits: a.max_refits,
        max_rows: a.max_rows,
        baseline_starts: a.starts.unwrap_or(if is_lift { 0 } else { 8 }),
        seed: a.seed,
        profiles: a.profiles,
        rtol: a.rtol,
        candidates,
        threads: a.threads,
        ..DiagnoseOptions::default()
    };
    for n in &notes {
        eprintln!("note: {n}");
    }
    let t0 = Instant::now();
    let quiet = a.quiet;
    let progress = move |m: &str| {
        if !quiet {
            eprintln!("diagnose [{:6.1} s] {m}", t0.elapsed().as_secs_f64());
        }
    };
    let d = diagnose(&ds, &model, &fixed, &opts, &progress).map_err(diag_error)?;
    print!("{}", d.summary());
    if !a.quiet {
        eprintln!("elapsed {:.2} s", d.elapsed_s);
    }

    let json_text = serde_json::to_string_pretty(&d)? + "\n";
    if let Some(p) = &a.json {
        write(p, json_text.as_bytes())?;
    }
    if let Some(p) = &a.out {
        write(p, final_toml(&d).as_bytes())?;
    }
    if let Some(dir) = &a.report {
        let final_text = final_toml(&d);
        let fixed_from: BTreeMap<String, String> = match &a.fix {
            Some(f) => fixed
                .keys()
                .map(|k| (k.clone(), f.display().to_string()))
                .collect(),
            None => BTreeMap::new(),
        };
        let html = report_page(&a.dir, &ds, model, fixed, fixed_from, d, a.rtol)?;
        outdir::write_atomically(dir, |stage| {
            html.write(stage)?;
            std::fs::write(stage.join("diagnosis.json"), &json_text)?;
            std::fs::write(stage.join("final.toml"), final_text)?;
            Ok(())
        })?;
        println!("report: {}", dir.join("index.html").display());
    }
    Ok(0)
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    outdir::write_file_atomically(path, bytes)
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// The figures of a diagnosis report: the diagnosis's own, then the dataset's test figures.
fn report_figures(ds: &Dataset) -> Vec<&'static str> {
    let mut f = vec!["candidate_ranking", "baseline_vs_extended", "residuals"];
    let has = |t: TestKind| ds.runs.iter().any(|r| r.test == t);
    if has(TestKind::NoLoadFlow) {
        f.push(if ds.device.kind == DeviceKind::ServovalveThreeWay {
            "flow_characteristics"
        } else {
            "flow_gain"
        });
    }
    for (t, name) in [
        (TestKind::BlockedLoadPressure, "pressure_gain"),
        (TestKind::InternalLeakage, "leakage"),
        (TestKind::PressureFlow, "pressure_flow"),
        (TestKind::LiftTrace, "lift_kinematics"),
        (TestKind::LiftTrace, "chamber_pressure"),
    ] {
        if has(t) {
            f.push(name);
        }
    }
    f
}

/// The HTML report of a diagnosis: the study page of a one-stage study (a diagnose stage on
/// `dir`), so that it reads like the diagnoses in `ehva run` reports.
fn report_page(
    dir: &Path,
    ds: &Dataset,
    model: Model,
    fixed: BTreeMap<String, f64>,
    fixed_from: BTreeMap<String, String>,
    d: Diagnosis,
    rtol: Option<f64>,
) -> Result<HtmlReport> {
    let mut stage = toml::Table::new();
    stage.insert("id".into(), "diagnosis".into());
    stage.insert("kind".into(), "diagnose".into());
    stage.insert(
        "title".into(),
        format!("Diagnosis of {}", ds.meta.name).into(),
    );
    // the folder as given, resolved against a study file in the working directory
    stage.insert("dataset".into(), dir.display().to_string().into());
    stage.insert(
        "figures".into(),
        toml::Value::Array(report_figures(ds).into_iter().map(Into::into).collect()),
    );
    let mut doc = toml::Table::new();
    doc.insert("format".into(), "ehva-study/1".into());
    doc.insert(
        "title".into(),
        format!("Diagnosis of {}", ds.meta.name).into(),
    );
    doc.insert("stage".into(), toml::Value::Array(vec![stage.into()]));
    let text = toml::to_string(&doc).context("diagnosis report: study text")?;
    let study = study::spec::parse(&text, Path::new("diagnose.toml"))
        .map_err(|e| anyhow::anyhow!("diagnosis report: {e}"))?;
    study
        .check_datasets(&[Some(ds)])
        .map_err(|e| anyhow::anyhow!("diagnosis report: {e}"))?;
    let outcome = study::exec::diag_outcome(ds, model, fixed, fixed_from, d, rtol)?;
    let command = std::iter::once("ehva".to_string())
        .chain(std::env::args().skip(1))
        .collect::<Vec<_>>()
        .join(" ");
    study::page::diagnosis_report(&study.stages[0], &outcome, &command)
}
