//! Studies as files: `ehva run STUDY.toml` runs a study's stages (fits, simulations,
//! diagnoses; a later stage may fix parameters from an earlier one) and writes its report;
//! `ehva check [DIR|STUDY.toml]` is the residual gate over the studies' fits.
//!
//! The file format is in `docs/STUDIES.md` and [`spec`]; [`exec`] runs stages, [`figs`] maps
//! results to the report crate's figures, [`page`] assembles the report and `results.json`,
//! [`gate`] evaluates thresholds and suggests new ones.
//!
//! Output: `reports/<study>/` (or `--out`) with `index.html` (self-contained: CSS inline,
//! figures as inline SVG, nothing fetched), `summary.md`, one `.svg` per figure,
//! `manifest.json` and `results.json`. Written through a staging folder: a failed run
//! overwrites nothing. No timestamps or timings go into the files, so the same study gives
//! the same bytes.

pub mod er;
pub mod exec;
pub mod figs;
pub mod gate;
pub mod page;
pub mod spec;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use ehva_data::Dataset;

use crate::InputError;
use exec::{Mode, Outcome};
use spec::Study;

#[derive(Args, Debug)]
pub struct RunArgs {
    /// Study file (`ehva-study/1` TOML, e.g. experiments/seed000-fig8.toml).
    pub study: PathBuf,
    /// Output folder (default `reports/<study>`; an earlier ehva output there is replaced).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// No progress on stderr.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Args, Debug)]
pub struct CheckArgs {
    /// A folder of study files (`*.toml` directly in it) or one study file.
    #[arg(default_value = "experiments")]
    pub path: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// No progress on stderr.
    #[arg(long)]
    pub quiet: bool,
}

fn bad(e: spec::StudyError) -> anyhow::Error {
    InputError(e.to_string()).into()
}

fn with_threads<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> Result<T> {
    match threads {
        None => Ok(f()),
        Some(0) => Err(InputError("--threads must be at least 1".into()).into()),
        Some(t) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .context("thread pool")?;
            Ok(pool.install(f))
        }
    }
}

/// Loads the datasets of the stages in `which` (others `None`) and checks the study against
/// them; nothing runs before this passes.
fn load_datasets(study: &Study, which: &[usize]) -> Result<Vec<Option<Dataset>>> {
    let mut out: Vec<Option<Dataset>> = vec![None; study.stages.len()];
    for &i in which {
        out[i] = Some(exec::load_dataset(study, &study.stages[i])?);
    }
    let refs: Vec<Option<&Dataset>> = out.iter().map(|d| d.as_ref()).collect();
    study.check_datasets(&refs).map_err(bad)?;
    Ok(out)
}

fn run_stages(
    study: &Study,
    datasets: &[Option<Dataset>],
    which: &[usize],
    mode: Mode,
    quiet: bool,
) -> Result<Vec<(String, Outcome)>> {
    let mut done: Vec<(String, Outcome)> = Vec::new();
    for (k, &i) in which.iter().enumerate() {
        let st = &study.stages[i];
        let ds = datasets[i].as_ref().expect("loaded");
        if !quiet {
            eprintln!(
                "{} [{}/{}] {}: {} {} ({} runs)",
                study.name,
                k + 1,
                which.len(),
                st.id,
                st.kind.as_str(),
                ds.meta.name,
                ds.runs.len()
            );
        }
        let t0 = Instant::now();
        let o = exec::run_stage(study, st, ds, &done, mode, quiet)?;
        if !quiet {
            eprintln!(
                "{} {}: done in {:.1} s",
                study.name,
                st.id,
                t0.elapsed().as_secs_f64()
            );
        }
        done.push((st.id.clone(), o));
    }
    Ok(done)
}

/// The format of a design study (docs/DESIGN.md), which `ehva run` hands to `ehva design`.
const DESIGN_FORMAT: &str = "ehva-design/1";

/// The `format` a study file declares; `None` when it cannot be read or says none (the study
/// loader then reports the problem with its file and key).
fn declared_format(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let t: toml::Table = text.parse().ok()?;
    t.get("format")?.as_str().map(str::to_string)
}

/// `ehva run`.
pub fn run(a: &RunArgs) -> Result<i32> {
    if declared_format(&a.study).as_deref() == Some(DESIGN_FORMAT) {
        if a.out.is_some() {
            return Err(InputError(format!(
                "{}: a design study names its own output folders (`out`, `report`); --out does not apply",
                a.study.display()
            ))
            .into());
        }
        return crate::design_cmd::run_study(&a.study);
    }
    let study = spec::load(&a.study).map_err(bad)?;
    let all: Vec<usize> = (0..study.stages.len()).collect();
    let datasets = load_datasets(&study, &all)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| Path::new("reports").join(&study.name));
    crate::outdir::check_target(&out)?;
    let t0 = Instant::now();
    let outcomes = with_threads(a.threads, || {
        run_stages(&study, &datasets, &all, Mode::Run, a.quiet)
    })??;
    let gate_results = gate::evaluate(&study, &outcomes);
    let suggestions = gate::suggestions(&study, &outcomes);
    let block = gate::suggestion_block(&study, &suggestions);
    let report = page::report(&study, &outcomes, &gate_results, &block)?;
    let results = page::results_json(&study, &outcomes, &gate_results, &suggestions)?;
    let json_text = serde_json::to_string_pretty(&results)? + "\n";
    let mut n_figures = 0;
    crate::outdir::write_atomically(&out, |dir| {
        let files = report.write(dir)?;
        n_figures = files.figures.len();
        std::fs::write(dir.join("results.json"), &json_text)?;
        Ok(())
    })?;
    println!(
        "study {}: {} stages in {:.1} s -> {} (index.html, summary.md, results.json, {} figures)",
        study.name,
        study.stages.len(),
        t0.elapsed().as_secs_f64(),
        out.display(),
        n_figures
    );
    for (st, (_, o)) in study.stages.iter().zip(&outcomes) {
        match o {
            Outcome::Fit(f) => println!(
                "  {}: fit of {}: {} free, cost {:.4e}, s^2 {:.3}{}",
                st.id,
                f.ds.meta.name,
                f.fit.result.free.len(),
                f.fit.result.cost,
                f.fit.result.s2,
                if f.fit.warnings.is_empty() {
                    String::new()
                } else {
                    format!(", {} warnings", f.fit.warnings.len())
                }
            ),
            Outcome::Simulate(s) => println!(
                "  {}: simulation of {} ({} runs)",
                st.id,
                s.ds.meta.name,
                s.ds.runs.len()
            ),
            Outcome::Diagnose(d) => println!(
                "  {}: diagnosis of {}: {}",
                st.id, d.ds.meta.name, d.diagnosis.verdict
            ),
        }
    }
    if !gate_results.is_empty() {
        let failed = gate_results.iter().filter(|g| !g.pass).count();
        println!(
            "gate: {} thresholds, {}",
            gate_results.len(),
            if failed == 0 {
                "all within their limits".to_string()
            } else {
                format!("{failed} exceeded (`ehva check` fails on them)")
            }
        );
        for g in gate_results.iter().filter(|g| !g.pass) {
            println!("  {}", g.line(&study.name));
        }
    }
    if !block.is_empty() {
        println!();
        print!("{block}");
    }
    Ok(0)
}

/// The study files `check` looks at: one file, or every `*.toml` directly in a folder,
/// sorted.
fn study_files(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    if !path.is_dir() {
        return Err(InputError(format!("{}: no such study file or folder", path.display())).into());
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("{}: cannot read", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(InputError(format!("{}: no study files (*.toml)", path.display())).into());
    }
    Ok(files)
}

/// `ehva check`.
pub fn check(a: &CheckArgs) -> Result<i32> {
    let t0 = Instant::now();
    // Every file parsed and its gated datasets checked before any fit runs.
    let mut studies = Vec::new();
    let mut lines = Vec::new();
    for f in study_files(&a.path)? {
        if declared_format(&f).as_deref() == Some(DESIGN_FORMAT) {
            let name = f.file_stem().unwrap_or_default().to_string_lossy();
            lines.push(format!(
                "--   {name}: a design study (`ehva run` it), no thresholds"
            ));
            continue;
        }
        let s = spec::load(&f).map_err(bad)?;
        let which = s.gated_stages();
        let ds = load_datasets(&s, &which)?;
        studies.push((s, which, ds));
    }
    let mut failed = 0usize;
    let mut total = 0usize;
    for (study, which, datasets) in &studies {
        if which.is_empty() {
            lines.push(format!(
                "--   {}: no thresholds (nothing to gate)",
                study.name
            ));
            continue;
        }
        let ts = Instant::now();
        let outcomes = with_threads(a.threads, || {
            run_stages(study, datasets, which, Mode::Check, a.quiet)
        })?;
        let outcomes = match outcomes {
            Ok(o) => o,
            Err(e) => {
                if e.chain().any(|c| c.is::<InputError>()) {
                    return Err(e);
                }
                failed += study.thresholds.len();
                total += study.thresholds.len();
                lines.push(format!(
                    "FAIL {}: {} (all {} thresholds count as failed)",
                    study.name,
                    crate::error_text(&e),
                    study.thresholds.len()
                ));
                continue;
            }
        };
        for g in gate::evaluate(study, &outcomes) {
            total += 1;
            if !g.pass {
                failed += 1;
            }
            lines.push(g.line(&study.name));
        }
        if !a.quiet {
            eprintln!(
                "{}: checked in {:.1} s",
                study.name,
                ts.elapsed().as_secs_f64()
            );
        }
    }
    for l in &lines {
        println!("{l}");
    }
    println!(
        "check: {} thresholds in {} studies, {} exceeded ({:.1} s)",
        total,
        studies.len(),
        failed,
        t0.elapsed().as_secs_f64()
    );
    Ok(if failed > 0 { 1 } else { 0 })
}
