//! The `ehva` command line: validate datasets, simulate the physics, fit, diagnose, report.
//!
//! Each subcommand parses its options, calls `ehva-study` (studies, the gate, pages, the
//! work of simulate, fit, diagnose and design), `ehva-model` or `ehva-diagnosis`, prints,
//! and returns; `exit_code` maps every error to an exit code in one place. Progress is
//! drawn by [`progress`], which implements `ehva_study::Progress`.
//!
//! Exit codes: 0 success, 1 a failed computation or a residual gate that did not pass,
//! 2 bad input (a dataset, parameter file or option the workbench refuses). Errors name the
//! file, row and column where the input has them; no panic or backtrace reaches the user.

mod commands;
mod design_cmd;
mod diagnose_cmd;
mod fit_cmd;
use ehva_model::paramfile;
pub mod progress;
mod study_cmd;

use std::ffi::OsString;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use ehva_model::builder::ServovalveChoice;

const AFTER_HELP: &str = "\
Datasets follow DATA.md (format ehva-dataset/1): a folder with dataset.toml and runs/<id>.csv.
Parameters are MODEL.md section 5 symbols in SI units (`ehva params` lists them); effects are
the catalogue names of MODEL.md section 4 (`ehva effects` lists them).
Progress goes to stderr: on a terminal a live bar per stage (position, elapsed, time left);
otherwise plain lines, a stage's start, end and at most one line per 5 s; --quiet: none.

Examples:
  ehva validate datasets/bench-lift
  ehva simulate datasets/seed000-fig7 --out out/fig7
  ehva simulate datasets/bench-lift --params fitted.toml --effects sensor_lag --out out/sim";

#[derive(Parser, Debug)]
#[command(
    name = "ehva",
    version,
    about = "Workbench for electrohydraulic valve drives: simulate, fit, diagnose, report",
    after_help = AFTER_HELP
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Check a dataset against DATA.md and print what it holds.
    ///
    /// Prints runs, tests, rows, columns, conditions, skipped rows and unit conversions.
    /// Exits 2 with the file, row and column of the first problem.
    Validate {
        /// Dataset folder (or its dataset.toml).
        dir: PathBuf,
    },
    /// Drive the physics with each run's inputs and conditions; write the simulated runs.
    ///
    /// The output folder is a dataset in the same layout (synthetic = true) with the input
    /// columns and the simulated channels (lift traces: y_m, pA_Pa, x_m, i_A; static tests:
    /// q_m3s or pl_Pa), plus metrics.json with per-run lift metrics under runs.<id>. Nothing is
    /// written unless every run simulates.
    Simulate(SimulateArgs),
    /// Fit unknown coefficients to a dataset: values, standard errors, profile-likelihood 95 %
    /// intervals, correlations, per-run residual RMS and identifiability warnings.
    ///
    /// Residuals of every measured channel the model predicts, weighted by a per-run noise
    /// estimate (MAD of second differences); bounded Levenberg-Marquardt from a Latin-hypercube
    /// multi-start. Prints a report; --out writes the parameters (fitted and --fix, with
    /// [stderr] and [ci95] tables) for use as the next fit's --fix; --json the full result.
    /// Nothing is written when the fit fails (exit 1) or the input is bad (exit 2).
    Fit(Box<fit_cmd::FitArgs>),
    /// Diagnose what the fitted model gets wrong, name the cause, extend it, measure the gain.
    ///
    /// Fits the baseline (holding --fix), shows per run and channel the RMS, bias, residual
    /// whiteness, cross-correlation with input and model states and the error per phase of
    /// the cycle; screens every applicable effect of the MODEL.md section 4 catalogue, refits
    /// the most promising and adds them by forward selection while a boundary-corrected
    /// likelihood-ratio test, AIC, BIC and leave-one-run-out prediction agree; reports
    /// ambiguous pairs with the experiment that separates them, or "no discrepancy found".
    /// Summary on stdout, progress on stderr; --json, --report DIR and --out write results.
    Diagnose(diagnose_cmd::DiagnoseArgs),
    /// Run a study file: its fits, simulations and diagnoses in order, then write the report.
    ///
    /// A study (`experiments/<study>.toml`, format in docs/STUDIES.md) names datasets, the
    /// model, what is fixed (also from earlier stages: `fix_from`), fitted and diagnosed, the
    /// figures and the residual thresholds. Writes reports/<study>/ (or --out): index.html
    /// (self-contained), summary.md, the figures as .svg and results.json; prints a threshold
    /// block from the measured residual RMS. A failed run overwrites nothing.
    Run(study_cmd::RunArgs),
    /// The residual gate: re-run the studies' gated fits (no profiles, no figures) and compare
    /// each residual RMS with its threshold.
    ///
    /// PATH is a folder of study files (default experiments/) or one study file. Exit 0 with
    /// one line per threshold when all hold; 1 naming study, stage, run, channel and margin
    /// when an RMS exceeds its limit; 2 for a bad study file (file and key named).
    Check(study_cmd::CheckArgs),
    /// Design the closing command that seats the valve softly within a closing-time limit.
    ///
    /// For each lift run of DIR: the recorded opening, then a piecewise-constant voltage
    /// (full return, a braking level, a hold level; switches on the sample grid) with the
    /// lowest worst-case seating velocity over draws from the fit's uncertainty, closing
    /// within --max-closing-time-s, full lift held, no re-opening or second impact. Writes OUT
    /// as an inputs-only dataset of the commands plus design.json (95 % bands, modes A and B,
    /// trade-off against T, tolerated uncertainty); --report DIR an HTML page.
    Design(Box<design_cmd::DesignArgs>),
    /// List the effect catalogue (MODEL.md section 4): names, domain, parameters and nulls.
    Effects,
    /// List the parameter symbols (MODEL.md section 5) with units and defaults.
    Params,
}

#[derive(Args, Debug)]
pub struct ModelArgs {
    /// Parameter file (flat TOML, `symbol = value`, SI); overrides defaults and [device].
    #[arg(long, value_name = "P.toml")]
    pub params: Option<PathBuf>,
    /// Comma-separated effects to switch on (see `ehva effects`).
    #[arg(long, value_name = "e1,e2", default_value = "")]
    pub effects: String,
    /// Servovalve model: `reduced` (MODEL.md 1.2), `two-stage` (1.3), `flapper-nozzle` (1.4) or
    /// `auto` (the dataset's `[device] pilot_model`, else `reduced`).
    #[arg(long, default_value = "auto", value_parser = ServovalveChoice::NAMES)]
    pub servovalve: String,
    /// Relative tolerance of the lift-trace integrator.
    #[arg(long, default_value_t = ehva_sim::drive::SimOptions::default().rtol)]
    pub rtol: f64,
}

impl ModelArgs {
    /// The model options of `fit` and `diagnose`, whose `--rtol` has no default of its own.
    pub fn with_rtol(
        params: Option<PathBuf>,
        effects: String,
        servovalve: &str,
        rtol: Option<f64>,
    ) -> ModelArgs {
        ModelArgs {
            params,
            effects,
            servovalve: servovalve.to_string(),
            rtol: rtol.unwrap_or(ehva_sim::drive::SimOptions::default().rtol),
        }
    }
}

#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// Dataset folder whose runs drive the model.
    pub dir: PathBuf,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Output folder (created; an earlier ehva output there is replaced).
    #[arg(long, value_name = "OUT")]
    pub out: PathBuf,
    /// Engine speed for the angle-cross-section metric, when runs do not give
    /// `engine_speed_rpm`.
    #[arg(long, value_name = "RPM")]
    pub engine_speed_rpm: Option<f64>,
}

/// Bad input: exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct InputError(pub String);

/// Runs the CLI on `args` and returns the process exit code.
pub fn main_with_args<I, T>(args: I) -> i32
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    let result = match cli.command {
        Command::Validate { dir } => commands::validate(&dir),
        Command::Simulate(a) => commands::simulate(&a),
        Command::Fit(a) => fit_cmd::fit(&a),
        Command::Diagnose(a) => diagnose_cmd::run(&a),
        Command::Run(a) => study_cmd::run(&a),
        Command::Check(a) => study_cmd::check(&a),
        Command::Design(a) => design_cmd::run(&a),
        Command::Effects => commands::effects(),
        Command::Params => commands::params(),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", error_text(&e));
            exit_code(&e)
        }
    }
}

/// The error chain on one line, each cause once: library errors often repeat their source in
/// their own message, and anyhow's `{:#}` would print it twice.
fn error_text(e: &anyhow::Error) -> String {
    ehva_study::chain_text(e.as_ref())
}

/// Whether the error chain holds a bad-input error (exit code 2), the one rule every
/// command's errors go through.
fn is_bad_input(e: &anyhow::Error) -> bool {
    for cause in e.chain() {
        if let Some(s) = cause.downcast_ref::<ehva_study::Error>() {
            if s.is_bad_input() {
                return true;
            }
            continue;
        }
        if cause.is::<InputError>()
            || cause.is::<ehva_data::DataError>()
            || cause.is::<paramfile::ParamFileError>()
            || cause.is::<ehva_model::builder::BuildError>()
            || cause.is::<ehva_sim::SimError>()
                && !matches!(
                    cause.downcast_ref::<ehva_sim::SimError>(),
                    Some(ehva_sim::SimError::Integration { .. })
                )
        {
            return true;
        }
        if let Some(m) = cause.downcast_ref::<ehva_model::runmodel::ModelError>() {
            return m.is_bad_input();
        }
    }
    false
}

/// 2 for bad input, else 1.
fn exit_code(e: &anyhow::Error) -> i32 {
    if is_bad_input(e) {
        2
    } else {
        1
    }
}
