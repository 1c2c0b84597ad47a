//! `ehva fit`: estimate unknown coefficients of a dataset with honest uncertainty.
//!
//! The work is `ehva_model::datafit` (problem, weights, default free sets and bounds, the
//! result and its JSON / TOML forms); this file parses options, shows progress and writes.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use ehva_estimate::MultiStartOptions;
use ehva_model::datafit::{self, output, DataFitError, DataFitOptions};

use crate::{commands, outdir, InputError, ModelArgs};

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
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Servovalve model: `reduced` (MODEL.md 1.2), `two-stage` (1.3), `flapper-nozzle` (1.4) or
    /// `auto` (the dataset's `[device] pilot_model`, else `reduced`).
    #[arg(long, default_value = "auto", value_parser = ["auto", "reduced", "two-stage", "flapper-nozzle"])]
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
    /// No progress bar.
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

fn fit_error(e: DataFitError) -> anyhow::Error {
    if e.is_bad_input() {
        bad(e.to_string())
    } else {
        anyhow::Error::new(e).context("fit failed")
    }
}

pub fn fit(a: &FitArgs) -> Result<i32> {
    let (ds, _) = commands::load_dataset(&a.dir)?;
    if ds.meta.inputs_only() {
        return Err(bad(format!(
            "{}: an inputs-only dataset has no measurements to fit",
            a.dir.display()
        )));
    }
    let model_args = ModelArgs {
        params: a.params.clone(),
        effects: a.effects.clone(),
        servovalve: a.servovalve.clone(),
        rtol: a
            .rtol
            .unwrap_or(ehva_sim::drive::SimOptions::default().rtol),
    };
    let (mut model, mut notes) = commands::build_model(&model_args, &ds)?;
    let fixed = commands::apply_fix_file(a.fix.as_deref(), &ds, &mut model, &mut notes)?;
    let fixed_set: BTreeSet<String> = fixed.keys().cloned().collect();

    // training runs
    let training: Vec<usize> = match &a.runs {
        None => (0..ds.runs.len()).collect(),
        Some(ids) => {
            let mut out = Vec::new();
            for id in list(ids) {
                let i = ds.runs.iter().position(|r| r.id == id).ok_or_else(|| {
                    bad(format!(
                        "--runs: no run `{id}` in {} (runs: {})",
                        ds.meta.name,
                        ds.run_ids()
                    ))
                })?;
                out.push(i);
            }
            if out.is_empty() {
                return Err(bad("--runs: no run given".into()));
            }
            out.sort_unstable();
            out.dedup();
            out
        }
    };

    // free set, bounds, per-run
    let explicit = a.free.as_deref().map(list);
    let per_run = list(&a.per_run);
    for s in &per_run {
        if fixed_set.contains(s) {
            return Err(bad(datafit::SetupError::FreeAndFixed(s.clone()).to_string()));
        }
    }
    let mut free = datafit::free_symbols(&ds, explicit.as_deref(), model.effects, &fixed_set)
        .map_err(|e| bad(e.to_string()))?;
    for s in &per_run {
        if !free.contains(s) {
            free.push(s.clone());
        }
    }
    for s in &free {
        if ds.device.params.contains_key(s) && explicit.as_ref().is_some_and(|l| l.contains(s)) {
            notes.push(format!(
                "`{s}` is given in the dataset's [device] table; fitted instead (starting there)"
            ));
        }
    }
    let mut bounds = BTreeMap::new();
    for (k, v) in pairs(&a.bounds, "bounds")? {
        let (lo, hi) = v
            .split_once(':')
            .ok_or_else(|| bad(format!("--bounds {k}={v}: expected lower:upper")))?;
        let (lo, hi) = (
            number(lo, &format!("--bounds {k}"))?,
            number(hi, &format!("--bounds {k}"))?,
        );
        if lo >= hi {
            return Err(bad(format!(
                "--bounds {k}: lower {lo} must be below upper {hi}"
            )));
        }
        if !datafit::setup::is_symbol(&k) {
            return Err(bad(datafit::SetupError::UnknownSymbol(k).to_string()));
        }
        bounds.insert(k, (lo, hi));
    }
    let set = datafit::param_set(&model, &ds, &free, &per_run, &training, &bounds)
        .map_err(|e| bad(e.to_string()))?;

    // options
    let (mut opts, tuned) = DataFitOptions::for_dataset(&ds, &model);
    model = tuned;
    if let Some(r) = a.rtol {
        if !(r > 0.0 && r < 0.1) {
            return Err(bad(format!("--rtol {r} must lie in (0, 0.1)")));
        }
        model.sim.rtol = r;
    }
    let is_lift = ds
        .runs
        .iter()
        .any(|r| r.test == ehva_data::TestKind::LiftTrace);
    let starts = a.starts.unwrap_or(if is_lift { 2 } else { 16 });
    opts.fit.multistart = (starts > 0).then_some(MultiStartOptions {
        n_starts: starts,
        seed: a.seed,
        ..MultiStartOptions::default()
    });
    opts.fit.profile.enabled = !a.no_profile;
    if let Some(t) = a.threads {
        if t == 0 {
            return Err(bad("--threads must be at least 1".into()));
        }
        opts.fit.threads = Some(t);
    }
    if let Some(m) = a.max_iterations {
        if m == 0 {
            return Err(bad("--max-iterations must be at least 1".into()));
        }
        opts.fit.lm.max_iterations = m;
    }
    opts.reweight = a.reweight;
    for (k, v) in pairs(&a.sigma, "sigma")? {
        let s = number(&v, &format!("--sigma {k}"))?;
        if s <= 0.0 {
            return Err(bad(format!("--sigma {k}: must be positive")));
        }
        opts.sigma.insert(k, s);
    }
    for n in &notes {
        eprintln!("note: {n}");
    }
    if !a.quiet {
        eprintln!(
            "fitting {} ({} training runs): free {}",
            ds.meta.name,
            training.len(),
            set.free_keys().join(", ")
        );
    }

    let bars = crate::progress::PhaseBars::new("fit", a.quiet);
    let t0 = Instant::now();
    let result = datafit::fit_dataset(&model, &ds, &set, &training, &opts, &|p| bars.update(p));
    bars.finish();
    let fit = result.map_err(fit_error)?;
    let elapsed = t0.elapsed().as_secs_f64();

    print!("{}", output::report_text(&fit, &fixed));
    if !a.quiet {
        eprintln!("elapsed {elapsed:.2} s");
    }
    if !fit.result.converged {
        eprintln!("error: the fit did not converge ({}); nothing written (try --max-iterations, other start values or fewer free parameters)", fit.result.status);
        return Ok(1);
    }
    let header = format!(
        "ehva fit of dataset `{}` ({}), effects: {}\nfree: {}; cost {:.6e}, n = {}, s^2 = {:.4}\nflat keys: fitted values and the fixed ones passed in; tables are ignored on read",
        fit.dataset,
        fit.kind,
        if fit.effects.is_empty() { "none".to_string() } else { fit.effects.join(",") },
        fit.result.free.join(", "),
        fit.result.cost,
        fit.result.n_data,
        fit.result.s2
    );
    let toml_text = output::param_toml(&fit, &fixed, &header);
    let json_text = serde_json::to_string_pretty(&output::fit_json(&fit, &fixed))? + "\n";
    if let Some(p) = &a.out {
        write(p, toml_text.as_bytes())?;
    }
    if let Some(p) = &a.json {
        write(p, json_text.as_bytes())?;
    }
    Ok(0)
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    outdir::write_file_atomically(path, bytes)
        .with_context(|| format!("{}: cannot write", path.display()))
}
