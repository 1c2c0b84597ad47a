//! `ehva run STUDY.toml` and `ehva check [DIR|STUDY.toml]`: the options, the calls into
//! `ehva_study::run`, and what they print (the work and the file format are in `ehva-study`
//! and docs/STUDIES.md).

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;

use ehva_study::exec::Outcome;
use ehva_study::run::{self as study_run, StudyRun, DESIGN_FORMAT};
use ehva_study::spec::{self, Study};

use crate::progress::Reporter;
use crate::InputError;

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

/// `ehva run`.
pub fn run(a: &RunArgs) -> Result<i32> {
    if study_run::declared_format(&a.study).as_deref() == Some(DESIGN_FORMAT) {
        if a.out.is_some() {
            return Err(InputError(format!(
                "{}: a design study names its own output folders (`out`, `report`); --out does not apply",
                a.study.display()
            ))
            .into());
        }
        return crate::design_cmd::run_study(&a.study);
    }
    let study = spec::load(&a.study).map_err(ehva_study::Error::from)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| Path::new("reports").join(&study.name));
    let done = study_run::run(&study, &out, a.threads, &Reporter::new(a.quiet))?;
    print_run(&study, &out, &done);
    Ok(0)
}

/// What `ehva run` prints: a line per stage, the gate, the suggested thresholds.
fn print_run(study: &Study, out: &Path, done: &StudyRun) {
    println!(
        "study {}: {} stages in {:.1} s -> {} (index.html, summary.md, results.json, {} figures)",
        study.name,
        study.stages.len(),
        done.elapsed_s,
        out.display(),
        done.n_figures
    );
    for (st, (_, o)) in study.stages.iter().zip(&done.outcomes) {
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
    if !done.gate.is_empty() {
        let failed = done.gate.iter().filter(|g| !g.pass).count();
        println!(
            "gate: {} thresholds, {}",
            done.gate.len(),
            if failed == 0 {
                "all within their limits".to_string()
            } else {
                format!("{failed} exceeded (`ehva check` fails on them)")
            }
        );
        for g in done.gate.iter().filter(|g| !g.pass) {
            println!("  {}", g.line(&study.name));
        }
    }
    if !done.block.is_empty() {
        println!();
        print!("{}", done.block);
    }
}

/// `ehva check`.
pub fn check(a: &CheckArgs) -> Result<i32> {
    let t0 = std::time::Instant::now();
    let r = study_run::check(&a.path, a.threads, &Reporter::new(a.quiet))?;
    for l in &r.lines {
        println!("{l}");
    }
    println!(
        "check: {} thresholds in {} studies, {} exceeded ({:.1} s)",
        r.total,
        r.studies,
        r.failed,
        t0.elapsed().as_secs_f64()
    );
    Ok(if r.failed > 0 { 1 } else { 0 })
}
