//! The work of `ehva diagnose` between the parsed options and the printed summary: the
//! options checked, the candidates, the diagnosis, the final parameter file and the report
//! folder, whose page is the study page of one diagnose stage built here.

use std::collections::BTreeMap;
use std::path::Path;

use ehva_data::{Dataset, DeviceKind, TestKind};
use ehva_diagnosis::{DiagnoseError, DiagnoseOptions, Diagnosis, ProgressFn};
use ehva_model::runmodel::{self, Model};
use ehva_report::HtmlReport;
use ehva_sim::EffectSet;

use crate::spec::{FigureKind, Stage, StageKind};
use crate::{exec, outdir, page, Error, Result};

/// What a diagnosis is asked for, its options parsed.
#[derive(Debug, Clone)]
pub struct DiagnoseRequest {
    /// Effects to screen (comma-separated); `None`: every applicable one.
    pub effects: Option<String>,
    pub alpha: f64,
    pub max_steps: usize,
    pub max_refits: usize,
    pub max_rows: usize,
    /// Baseline starts; `None`: 8 for static datasets, 0 for lift traces.
    pub starts: Option<usize>,
    pub seed: u64,
    pub profiles: bool,
    pub rtol: Option<f64>,
    pub threads: Option<usize>,
}

fn bad(msg: impl Into<String>) -> Error {
    Error::Input(msg.into())
}

/// The candidates of `list` that can act on the dataset; a note for those that cannot (an
/// error when none can).
fn candidates(list: &str, ds: &Dataset, notes: &mut Vec<String>) -> Result<EffectSet> {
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
    Ok(set)
}

/// The options of a request, each checked (bad input before any work).
pub fn options(
    ds: &Dataset,
    req: &DiagnoseRequest,
    notes: &mut Vec<String>,
) -> Result<DiagnoseOptions> {
    if let Some(r) = req.rtol {
        if !(r > 0.0 && r < 0.1) {
            return Err(bad(format!("--rtol {r} must lie in (0, 0.1)")));
        }
    }
    if !(req.alpha > 0.0 && req.alpha < 1.0) {
        return Err(bad(format!("--alpha {} must lie in (0, 1)", req.alpha)));
    }
    if req.max_steps == 0 || req.max_rows < 10 {
        return Err(bad("--max-steps must be >= 1 and --max-rows >= 10"));
    }
    if req.threads == Some(0) {
        return Err(bad("--threads must be at least 1"));
    }
    let candidates = match &req.effects {
        Some(list) => Some(candidates(list, ds, notes)?),
        None => None,
    };
    let is_lift = ds.runs.iter().any(|r| r.test == TestKind::LiftTrace);
    Ok(DiagnoseOptions {
        alpha: req.alpha,
        max_steps: req.max_steps,
        max_refits: req.max_refits,
        max_rows: req.max_rows,
        baseline_starts: req.starts.unwrap_or(if is_lift { 0 } else { 8 }),
        seed: req.seed,
        profiles: req.profiles,
        rtol: req.rtol,
        candidates,
        threads: req.threads,
        ..DiagnoseOptions::default()
    })
}

/// The diagnosis of `ds` from the base model with the `fixed` values.
pub fn run(
    ds: &Dataset,
    model: &Model,
    fixed: &BTreeMap<String, f64>,
    opts: &DiagnoseOptions,
    progress: ProgressFn,
) -> Result<Diagnosis> {
    ehva_diagnosis::diagnose(ds, model, fixed, opts, progress).map_err(diag_error)
}

fn diag_error(e: DiagnoseError) -> Error {
    if e.is_bad_input() {
        bad(e.to_string())
    } else {
        Error::failed("diagnosis failed", e)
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

/// The `--json` text of a diagnosis.
pub fn json_text(d: &Diagnosis) -> Result<String> {
    Ok(serde_json::to_string_pretty(d)? + "\n")
}

/// Writes the report folder of a diagnosis: the page, `diagnosis.json` and `final.toml`.
pub fn write_report(dir: &Path, page: &HtmlReport, d: &Diagnosis) -> Result<()> {
    let json_text = json_text(d)?;
    let final_text = final_toml(d);
    outdir::write_atomically(dir, |stage| {
        page.write(stage)?;
        std::fs::write(stage.join("diagnosis.json"), &json_text)?;
        std::fs::write(stage.join("final.toml"), final_text)?;
        Ok(())
    })
}

/// The figures of a diagnosis report: the diagnosis's own, then the dataset's test figures.
fn report_figures(ds: &Dataset) -> Vec<FigureKind> {
    use FigureKind as F;
    let mut f = vec![F::CandidateRanking, F::BaselineVsExtended, F::Residuals];
    let has = |t: TestKind| ds.runs.iter().any(|r| r.test == t);
    if has(TestKind::NoLoadFlow) {
        f.push(if ds.device.kind == DeviceKind::ServovalveThreeWay {
            F::FlowCharacteristics
        } else {
            F::FlowGain
        });
    }
    for (t, fig) in [
        (TestKind::BlockedLoadPressure, F::PressureGain),
        (TestKind::InternalLeakage, F::Leakage),
        (TestKind::PressureFlow, F::PressureFlow),
        (TestKind::LiftTrace, F::LiftKinematics),
        (TestKind::LiftTrace, F::ChamberPressure),
    ] {
        if has(t) {
            f.push(fig);
        }
    }
    f
}

/// The one diagnose stage a diagnosis report shows: on the folder as given (as a study file
/// in the working directory would name it), with the report's figures.
fn report_stage(dir: &Path, ds: &Dataset) -> Stage {
    let key = dir.display().to_string();
    let mut stage = Stage::new(0, "diagnosis", StageKind::Diagnose, &key, Path::new(""));
    stage.title = Some(format!("Diagnosis of {}", ds.meta.name));
    stage.figures = report_figures(ds);
    stage
}

/// What a diagnosis report shows beside the diagnosis: the dataset folder as given, the base
/// model, the fixed values and where each came from, the integrator tolerance of the fit,
/// and the command line that reproduces it.
pub struct ReportInput<'a> {
    pub dir: &'a Path,
    pub ds: &'a Dataset,
    pub model: Model,
    pub fixed: BTreeMap<String, f64>,
    pub fixed_from: BTreeMap<String, String>,
    pub rtol: Option<f64>,
    pub command: &'a str,
}

/// The HTML report of a diagnosis, read like the diagnoses in `ehva run` reports: the page
/// of one diagnose stage on the dataset, with the final model simulated on every run.
pub fn report_page(input: ReportInput, d: &Diagnosis) -> Result<HtmlReport> {
    let ds = input.ds;
    let stage = report_stage(input.dir, ds);
    let outcome = exec::diag_outcome(
        ds,
        input.model,
        input.fixed,
        input.fixed_from,
        d.clone(),
        input.rtol,
    )?;
    page::diagnosis_report(&stage, &outcome, input.command)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stage built in code is the stage of the one-stage study file `ehva diagnose
    /// --report` used to write and parse back.
    #[test]
    fn report_stage_is_the_parsed_one_stage_study() {
        for (dir, kind, tests) in [
            (
                "datasets/bench-flow-3way",
                DeviceKind::ServovalveThreeWay,
                vec![TestKind::NoLoadFlow],
            ),
            (
                "../some where/bench",
                DeviceKind::ServovalveFourWay,
                vec![
                    TestKind::NoLoadFlow,
                    TestKind::BlockedLoadPressure,
                    TestKind::InternalLeakage,
                    TestKind::PressureFlow,
                ],
            ),
            (
                "datasets/bench-lift",
                DeviceKind::ValveDrive,
                vec![TestKind::LiftTrace],
            ),
        ] {
            let mut ds = Dataset {
                meta: ehva_data::Meta::new("bench"),
                device: ehva_data::Device::new(kind),
                runs: Vec::new(),
            };
            for (k, t) in tests.into_iter().enumerate() {
                let table = ehva_data::Table::new().with("i_A", vec![0.0]);
                ds.runs.push(ehva_data::Run::new(format!("r{k}"), t, table));
            }
            let figures: Vec<String> = report_figures(&ds)
                .iter()
                .map(|f| format!("\"{}\"", f.name()))
                .collect();
            let text = format!(
                "format = \"ehva-study/1\"\ntitle = \"Diagnosis of bench\"\n[[stage]]\nid = \"diagnosis\"\nkind = \"diagnose\"\ntitle = \"Diagnosis of bench\"\ndataset = \"{dir}\"\nfigures = [{}]\n",
                figures.join(", ")
            );
            let study = crate::spec::parse(&text, Path::new("diagnose.toml")).unwrap();
            assert_eq!(report_stage(Path::new(dir), &ds), study.stages[0], "{dir}");
        }
    }
}
