//! `ehva diagnose`: what the fitted model gets wrong, which catalogue effect explains it, and
//! what adding it gains.
//!
//! The work is `ehva_diagnosis::diagnose` through `ehva_study::diagnose` (options, the
//! final parameter file, the report page); this file parses options, prints progress on
//! stderr and the summary on stdout, and hands the files to write on.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use ehva_model::builder::ServovalveChoice;

use ehva_study::diagnose::{self, DiagnoseRequest};
use ehva_study::outdir;

use crate::progress::DiagnoseLog;
use crate::{commands, ModelArgs};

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
    /// Static runs longer than this are decimated for fitting: at most this many rows each,
    /// kept where the rows' Fisher information says most (at least one in every rows/N), with
    /// the information lost stated per run (RMS and residual analysis use every row).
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
    #[arg(long, default_value = "auto", value_parser = ServovalveChoice::NAMES)]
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

fn request(a: &DiagnoseArgs) -> DiagnoseRequest {
    DiagnoseRequest {
        effects: a.effects.clone(),
        alpha: a.alpha,
        max_steps: a.max_steps,
        max_refits: a.max_refits,
        max_rows: a.max_rows,
        starts: a.starts,
        seed: a.seed,
        profiles: a.profiles,
        rtol: a.rtol,
        threads: a.threads,
    }
}

pub fn run(a: &DiagnoseArgs) -> Result<i32> {
    let model_args = ModelArgs::with_rtol(None, String::new(), &a.servovalve, a.rtol);
    let commands::Measured {
        ds,
        model,
        fixed,
        mut notes,
    } = commands::measured(&a.dir, "diagnose", &model_args, a.fix.as_deref())?;
    let opts = diagnose::options(&ds, &request(a), &mut notes)?;
    // outputs that cannot be written are refused before the work, not after
    if let Some(dir) = &a.report {
        outdir::check_target(dir)?;
    }
    for n in &notes {
        eprintln!("note: {n}");
    }
    let log = DiagnoseLog::new(a.quiet);
    let d = diagnose::run(&ds, &model, &fixed, &opts, &|m: &str| log.message(m))?;
    log.finish();
    print!("{}", d.summary());
    if !a.quiet {
        eprintln!("elapsed {:.2} s", d.elapsed_s);
    }
    if let Some(p) = &a.json {
        write(p, diagnose::json_text(&d)?.as_bytes())?;
    }
    if let Some(p) = &a.out {
        write(p, diagnose::final_toml(&d).as_bytes())?;
    }
    if let Some(dir) = &a.report {
        let fixed_from: BTreeMap<String, String> = match &a.fix {
            Some(f) => fixed
                .keys()
                .map(|k| (k.clone(), f.display().to_string()))
                .collect(),
            None => BTreeMap::new(),
        };
        let command = std::iter::once("ehva".to_string())
            .chain(std::env::args().skip(1))
            .collect::<Vec<_>>()
            .join(" ");
        let input = diagnose::ReportInput {
            dir: &a.dir,
            ds: &ds,
            model,
            fixed,
            fixed_from,
            rtol: a.rtol,
            command: &command,
        };
        let html = diagnose::report_page(input, &d)?;
        diagnose::write_report(dir, &html, &d)?;
        println!("report: {}", dir.join("index.html").display());
    }
    Ok(0)
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    outdir::write_file_atomically(path, bytes)
        .with_context(|| format!("{}: cannot write", path.display()))
}
