//! `ehva fit`: estimate unknown coefficients of a dataset with honest uncertainty.
//!
//! The work is `ehva_study::fit` on `ehva_model::datafit`; this file parses options, shows
//! progress, prints the report and hands the files to write on.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use ehva_model::builder::ServovalveChoice;

use ehva_model::datafit::output;
use ehva_study::fit::{self, FitRequest};
use ehva_study::outdir;

use crate::progress::Reporter;
use crate::{commands, InputError, ModelArgs};

#[derive(Args, Debug)]
pub struct FitArgs {
    /// Dataset folder to fit.
    pub dir: PathBuf,
    /// Parameters fixed at these values (flat TOML, `symbol = value`, SI), e.g. the valve from
    /// a flow fit. They override [device] and are written back into --out, so a fit's output
    /// can be passed on as the next fit's --fix.
    #[arg(long, value_name = "P.toml")]
    pub fix: Option<PathBuf>,
    /// Starting values (flat TOML); unlike --fix these stay free when in the free set.
    #[arg(long, value_name = "P.toml")]
    pub params: Option<PathBuf>,
    /// Effects to switch on; their catalogue parameters become free with the catalogue ranges.
    #[arg(long, value_name = "e1,e2", default_value = "")]
    pub effects: String,
    /// Free parameters (default by dataset kind: 3-way x0S,x0T,K_QS,K_QT; 4-way the laps,
    /// edge coefficients and k_x; valve drive C,F_t,k_v,E,V0; minus [device] and --fix).
    #[arg(long, value_name = "a,b")]
    pub free: Option<String>,
    /// Parameters fitted once per training run (key symbol@run) instead of shared.
    #[arg(long, value_name = "a,b", default_value = "")]
    pub per_run: String,
    /// Bounds overriding the defaults, `symbol=lower:upper` comma-separated (SI).
    #[arg(long, value_name = "s=lo:hi,...", default_value = "")]
    pub bounds: String,
    /// Noise sigma per channel for every run, `channel=value` comma-separated (SI), instead
    /// of the estimate from second differences.
    #[arg(long, value_name = "ch=sigma,...", default_value = "")]
    pub sigma: String,
    /// Second pass: reweight every run's channels by the first fit's residual RMS.
    #[arg(long)]
    pub reweight: bool,
    /// Training runs (comma-separated ids); the others are held out and only evaluated.
    #[arg(long, value_name = "id1,id2")]
    pub runs: Option<String>,
    /// Multi-start: Latin-hypercube starting points over the bounds, on top of the start
    /// values (default 16 for static datasets, 2 for lift traces; 0 = one local fit).
    #[arg(long, value_name = "N")]
    pub starts: Option<usize>,
    /// Seed of the multi-start design.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Skip the profile-likelihood intervals (faster; standard errors only).
    #[arg(long)]
    pub no_profile: bool,
    /// Iteration limit of each local Levenberg-Marquardt run.
    #[arg(long, value_name = "N")]
    pub max_iterations: Option<usize>,
    /// Multi-start: how many of the screened starts (a few LM iterations each on a cheaper
    /// objective, e.g. a looser integrator tolerance) run on to convergence on the full
    /// problem, best screened cost first (default 1); `all` runs every start to convergence
    /// unscreened, to see whether they all reach one minimum.
    #[arg(long, value_name = "N|all", value_parser = parse_polish)]
    pub polish: Option<usize>,
    /// Take the Jacobian by finite differences even where the model has forward sensitivities
    /// (the single-acting drive, the static stands): the check of the default, and the
    /// fallback it uses by itself when a sensitivity fails.
    #[arg(long)]
    pub finite_differences: bool,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Servovalve model: `reduced` (MODEL.md 1.2), `two-stage` (1.3), `flapper-nozzle` (1.4) or
    /// `auto` (the dataset's `[device] pilot_model`, else `reduced`).
    #[arg(long, default_value = "auto", value_parser = ServovalveChoice::NAMES)]
    pub servovalve: String,
    /// Relative tolerance of the lift-trace integrator (default 1e-7 for fits: finite
    /// differences need the simulation far smoother than the data; a looser value is used as
    /// given).
    #[arg(long)]
    pub rtol: Option<f64>,
    /// Write the fitted parameters (and the --fix ones) here, with [stderr] and [ci95] tables.
    #[arg(long, value_name = "P.toml")]
    pub out: Option<PathBuf>,
    /// Write the full result as JSON here.
    #[arg(long, value_name = "F.json")]
    pub json: Option<PathBuf>,
    /// No progress on stderr.
    #[arg(long)]
    pub quiet: bool,
}

fn list(s: &str) -> Vec<String> {
    s.split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(String::from)
        .collect()
}

fn bad(msg: String) -> anyhow::Error {
    InputError(msg).into()
}

/// `key=value` pairs of a comma-separated option.
fn pairs(s: &str, opt: &str) -> Result<Vec<(String, String)>> {
    list(s)
        .into_iter()
        .map(|item| match item.split_once('=') {
            Some((k, v)) if !k.trim().is_empty() => {
                Ok((k.trim().to_string(), v.trim().to_string()))
            }
            _ => Err(bad(format!(
                "--{opt}: `{item}` is not of the form key=value"
            ))),
        })
        .collect()
}

fn number(s: &str, what: &str) -> Result<f64> {
    s.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| bad(format!("{what}: `{s}` is not a finite number")))
}

/// The options of `a` as a fit request (strings parsed, values checked by `ehva-study`).
fn request(a: &FitArgs) -> Result<FitRequest> {
    let mut bounds = Vec::new();
    for (k, v) in pairs(&a.bounds, "bounds")? {
        let (lo, hi) = v
            .split_once(':')
            .ok_or_else(|| bad(format!("--bounds {k}={v}: expected lower:upper")))?;
        let what = format!("--bounds {k}");
        bounds.push((k, (number(lo, &what)?, number(hi, &what)?)));
    }
    let mut sigma = Vec::new();
    for (k, v) in pairs(&a.sigma, "sigma")? {
        let s = number(&v, &format!("--sigma {k}"))?;
        sigma.push((k, s));
    }
    Ok(FitRequest {
        free: a.free.as_deref().map(list),
        per_run: list(&a.per_run),
        bounds,
        sigma,
        runs: a.runs.as_deref().map(list),
        starts: a.starts,
        seed: a.seed,
        profile: !a.no_profile,
        max_iterations: a.max_iterations,
        finite_differences: a.finite_differences,
        polish: a.polish,
        threads: a.threads,
        reweight: a.reweight,
        rtol: a.rtol,
    })
}

pub fn fit(a: &FitArgs) -> Result<i32> {
    let model_args =
        ModelArgs::with_rtol(a.params.clone(), a.effects.clone(), &a.servovalve, a.rtol);
    let commands::Measured {
        ds,
        model,
        fixed,
        mut notes,
    } = commands::measured(&a.dir, "fit", &model_args, a.fix.as_deref())?;
    let req = request(a)?;
    let prepared = fit::prepare(&ds, &model, &fixed, &req, &mut notes)?;
    for n in &notes {
        eprintln!("note: {n}");
    }
    if !a.quiet {
        eprintln!(
            "fitting {} ({} training runs): free {}",
            ds.meta.name,
            prepared.training.len(),
            prepared.set.free_keys().join(", ")
        );
    }
    let t0 = Instant::now();
    let fit = fit::run(&ds, &prepared, "fit", &Reporter::new(a.quiet))?;
    let elapsed = t0.elapsed().as_secs_f64();
    print!("{}", output::report_text(&fit, &fixed));
    if !a.quiet {
        eprintln!("elapsed {elapsed:.2} s");
    }
    if !fit.result.converged {
        eprintln!("error: the fit did not converge ({}); nothing written (try --max-iterations, other start values or fewer free parameters)", fit.result.status);
        return Ok(1);
    }
    if let Some(p) = &a.out {
        write(p, fit::param_file(&fit, &fixed).as_bytes())?;
    }
    if let Some(p) = &a.json {
        write(p, fit::json_text(&fit, &fixed)?.as_bytes())?;
    }
    Ok(0)
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    outdir::write_file_atomically(path, bytes)
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// `--polish N|all` (`all` = every start, unscreened).
fn parse_polish(s: &str) -> std::result::Result<usize, String> {
    match s {
        "all" => Ok(usize::MAX),
        _ => s
            .parse::<usize>()
            .map_err(|_| format!("`{s}` is neither a count nor `all`")),
    }
}
