//! `ehva run` and `ehva check` without their printing: a study's stages run in order (a
//! later stage may fix parameters from an earlier one), its report written whole or not at
//! all; the residual gate over the gated fits of one study file or a folder of them.

use std::path::{Path, PathBuf};
use std::time::Instant;

use ehva_data::Dataset;

use crate::exec::{self, Mode, Outcome};
use crate::gate::{self, GateResult, Suggestion};
use crate::spec::{self, Study};
use crate::{chain_text, outdir, page, Error, Progress, Result};

/// The format of a design study (docs/DESIGN.md), which `ehva run` hands to `ehva design`.
pub const DESIGN_FORMAT: &str = "ehva-design/1";

/// The `format` a study file declares; `None` when it cannot be read or says none (the study
/// loader then reports the problem with its file and key).
pub fn declared_format(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let t: toml::Table = text.parse().ok()?;
    t.get("format")?.as_str().map(str::to_string)
}

/// `f` on a pool of `threads` workers (the global pool for `None`).
pub fn with_threads<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> Result<T> {
    match threads {
        None => Ok(f()),
        Some(0) => Err(Error::Input("--threads must be at least 1".into())),
        Some(t) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map_err(|e| Error::failed("thread pool", e))?;
            Ok(pool.install(f))
        }
    }
}

/// Loads the datasets of the stages in `which` (others `None`) and checks the study against
/// them; nothing runs before this passes.
pub fn load_datasets(study: &Study, which: &[usize]) -> Result<Vec<Option<Dataset>>> {
    let mut out: Vec<Option<Dataset>> = vec![None; study.stages.len()];
    for &i in which {
        out[i] = Some(exec::load_dataset(study, &study.stages[i])?);
    }
    let refs: Vec<Option<&Dataset>> = out.iter().map(|d| d.as_ref()).collect();
    study.check_datasets(&refs)?;
    Ok(out)
}

/// Runs the stages `which` of `study` in order on their loaded datasets.
pub fn run_stages(
    study: &Study,
    datasets: &[Option<Dataset>],
    which: &[usize],
    mode: Mode,
    progress: &dyn Progress,
) -> Result<Vec<(String, Outcome)>> {
    let mut done: Vec<(String, Outcome)> = Vec::new();
    for (k, &i) in which.iter().enumerate() {
        let st = &study.stages[i];
        let ds = datasets[i].as_ref().expect("loaded");
        progress.line(&format!(
            "{} [{}/{}] {}: {} {} ({} runs)",
            study.name,
            k + 1,
            which.len(),
            st.id,
            st.kind.as_str(),
            ds.meta.name,
            ds.runs.len()
        ));
        let t0 = Instant::now();
        let o = exec::run_stage(study, st, ds, &done, mode, progress)?;
        progress.line(&format!(
            "{} {}: done in {:.1} s",
            study.name,
            st.id,
            t0.elapsed().as_secs_f64()
        ));
        done.push((st.id.clone(), o));
    }
    Ok(done)
}

/// A study run and written.
pub struct StudyRun {
    pub outcomes: Vec<(String, Outcome)>,
    pub gate: Vec<GateResult>,
    pub suggestions: Vec<Suggestion>,
    /// The suggested `[[threshold]]` block (empty without fit stages).
    pub block: String,
    /// Figures written.
    pub n_figures: usize,
    /// Seconds the stages took.
    pub elapsed_s: f64,
}

/// Runs every stage of `study` and writes its report into `out` (`index.html`,
/// `summary.md`, the figures, `results.json`).
pub fn run(
    study: &Study,
    out: &Path,
    threads: Option<usize>,
    progress: &dyn Progress,
) -> Result<StudyRun> {
    let all: Vec<usize> = (0..study.stages.len()).collect();
    let datasets = load_datasets(study, &all)?;
    outdir::check_target(out)?;
    let t0 = Instant::now();
    let outcomes = with_threads(threads, || {
        run_stages(study, &datasets, &all, Mode::Run, progress)
    })??;
    let gate_results = gate::evaluate(study, &outcomes);
    let suggestions = gate::suggestions(study, &outcomes);
    let block = gate::suggestion_block(study, &suggestions);
    let report = page::report(study, &outcomes, &gate_results, &block)?;
    let results = page::results_json(study, &outcomes, &gate_results, &suggestions)?;
    let json_text = serde_json::to_string_pretty(&results)? + "\n";
    let mut n_figures = 0;
    outdir::write_atomically(out, |dir| {
        let files = report.write(dir)?;
        n_figures = files.figures.len();
        std::fs::write(dir.join("results.json"), &json_text)?;
        Ok(())
    })?;
    Ok(StudyRun {
        outcomes,
        gate: gate_results,
        suggestions,
        block,
        n_figures,
        elapsed_s: t0.elapsed().as_secs_f64(),
    })
}

/// The study files `check` looks at: one file, or every `*.toml` directly in a folder,
/// sorted.
fn study_files(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    if !path.is_dir() {
        return Err(Error::Input(format!(
            "{}: no such study file or folder",
            path.display()
        )));
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| Error::Io {
            path: path.to_path_buf(),
            what: "cannot read",
            source: e,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::Input(format!(
            "{}: no study files (*.toml)",
            path.display()
        )));
    }
    Ok(files)
}

/// The residual gate over the study files at `path`.
pub struct CheckReport {
    /// One line per threshold (and per study without any).
    pub lines: Vec<String>,
    pub total: usize,
    pub failed: usize,
    /// Studies with stages to gate or none (design studies not counted).
    pub studies: usize,
}

/// A study file parsed, its gated stages and their datasets.
type Gated = (Study, Vec<usize>, Vec<Option<Dataset>>);

/// Every study file at `path` parsed and its gated datasets checked, before any fit runs;
/// a line for each design study.
fn gated_studies(path: &Path, lines: &mut Vec<String>) -> Result<Vec<Gated>> {
    let mut studies = Vec::new();
    for f in study_files(path)? {
        if declared_format(&f).as_deref() == Some(DESIGN_FORMAT) {
            let name = f.file_stem().unwrap_or_default().to_string_lossy();
            lines.push(format!(
                "--   {name}: a design study (`ehva run` it), no thresholds"
            ));
            continue;
        }
        let s = spec::load(&f)?;
        let which = s.gated_stages();
        let ds = load_datasets(&s, &which)?;
        studies.push((s, which, ds));
    }
    Ok(studies)
}

/// `ehva check`: re-runs the gated fits (no profiles, no figures) and compares each
/// residual RMS with its threshold. A study whose fits fail counts all its thresholds as
/// failed; bad input stops the check.
pub fn check(path: &Path, threads: Option<usize>, progress: &dyn Progress) -> Result<CheckReport> {
    let mut lines = Vec::new();
    let studies = gated_studies(path, &mut lines)?;
    let (mut failed, mut total) = (0usize, 0usize);
    for (study, which, datasets) in &studies {
        if which.is_empty() {
            lines.push(format!(
                "--   {}: no thresholds (nothing to gate)",
                study.name
            ));
            continue;
        }
        let ts = Instant::now();
        let outcomes = with_threads(threads, || {
            run_stages(study, datasets, which, Mode::Check, progress)
        })?;
        let outcomes = match outcomes {
            Ok(o) => o,
            Err(e) if e.is_bad_input() => return Err(e),
            Err(e) => {
                failed += study.thresholds.len();
                total += study.thresholds.len();
                lines.push(format!(
                    "FAIL {}: {} (all {} thresholds count as failed)",
                    study.name,
                    chain_text(&e),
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
        progress.line(&format!(
            "{}: checked in {:.1} s",
            study.name,
            ts.elapsed().as_secs_f64()
        ));
    }
    Ok(CheckReport {
        lines,
        total,
        failed,
        studies: studies.len(),
    })
}
