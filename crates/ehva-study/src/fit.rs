//! The work of `ehva fit` between the parsed options and the printed report: the training
//! runs, the free set and bounds, the fit options, the fit itself and the files it writes.
//!
//! The estimation is `ehva_model::datafit` (problem, weights, default free sets and bounds,
//! the result and its JSON / TOML forms).

use std::collections::{BTreeMap, BTreeSet};

use ehva_data::{Dataset, TestKind};
use ehva_estimate::{MultiStartOptions, ParamSet};
use ehva_model::datafit::{self, output, DataFitError, DataFitOptions, DatasetFit, SetupError};
use ehva_model::runmodel::Model;
use ehva_sim::EffectSet;

use crate::{Error, Progress, Result};

/// What a fit is asked for, its options parsed (SI values, symbol and run names).
#[derive(Debug, Clone, Default)]
pub struct FitRequest {
    /// Free parameters; `None`: the dataset kind's default set.
    pub free: Option<Vec<String>>,
    /// Parameters fitted once per training run.
    pub per_run: Vec<String>,
    /// Bounds overriding the defaults, `(lower, upper)`.
    pub bounds: Vec<(String, (f64, f64))>,
    /// Noise sigma per channel, instead of the estimate from second differences.
    pub sigma: Vec<(String, f64)>,
    /// Training run ids; `None`: every run.
    pub runs: Option<Vec<String>>,
    /// Latin-hypercube starts; `None`: 16 for static datasets, 2 for lift traces.
    pub starts: Option<usize>,
    pub seed: u64,
    /// Profile-likelihood intervals.
    pub profile: bool,
    pub max_iterations: Option<usize>,
    /// Finite-difference Jacobians even where the model has forward sensitivities.
    pub finite_differences: bool,
    /// Multi-start starts polished on the full problem after screening; `None`: the default
    /// (the best one), `Some(usize::MAX)`: every start, unscreened.
    pub polish: Option<usize>,
    pub threads: Option<usize>,
    /// Second pass reweighted by the first fit's residual RMS.
    pub reweight: bool,
    /// The integrator tolerance given (the fit default applies otherwise).
    pub rtol: Option<f64>,
}

/// A fit ready to run: the tuned model, the parameter set, the training runs, the options.
pub struct PreparedFit {
    pub model: Model,
    pub set: ParamSet,
    pub training: Vec<usize>,
    pub opts: DataFitOptions,
}

fn bad(msg: impl Into<String>) -> Error {
    Error::Input(msg.into())
}

/// The free list of a fit: the explicit or default free set, then the per-run parameters
/// (none of which may be fixed: `fixed_note` names where a fixed one came from).
pub fn free_list(
    ds: &Dataset,
    explicit: Option<&[String]>,
    per_run: &[String],
    effects: EffectSet,
    fixed: &BTreeSet<String>,
) -> Result<Vec<String>, SetupError> {
    let mut free = datafit::free_symbols(ds, explicit, effects, fixed)?;
    for s in per_run {
        if !free.contains(s) {
            free.push(s.clone());
        }
    }
    Ok(free)
}

/// The multi-start of `starts` Latin-hypercube points (none for 0).
pub fn multistart(starts: usize, seed: u64) -> Option<MultiStartOptions> {
    (starts > 0).then_some(MultiStartOptions {
        n_starts: starts,
        seed,
        ..MultiStartOptions::default()
    })
}

/// The training runs of `ids` (every run for `None`), sorted, each once.
fn training_runs(ds: &Dataset, ids: Option<&[String]>) -> Result<Vec<usize>> {
    let Some(ids) = ids else {
        return Ok((0..ds.runs.len()).collect());
    };
    let mut out = Vec::new();
    for id in ids {
        let i = ds.runs.iter().position(|r| &r.id == id).ok_or_else(|| {
            bad(format!(
                "--runs: no run `{id}` in {} (runs: {})",
                ds.meta.name,
                ds.run_ids()
            ))
        })?;
        out.push(i);
    }
    if out.is_empty() {
        return Err(bad("--runs: no run given"));
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// The bounds of a request, each checked.
fn checked_bounds(req: &FitRequest) -> Result<BTreeMap<String, (f64, f64)>> {
    let mut bounds = BTreeMap::new();
    for (k, (lo, hi)) in &req.bounds {
        if lo >= hi {
            return Err(bad(format!(
                "--bounds {k}: lower {lo} must be below upper {hi}"
            )));
        }
        if !datafit::setup::is_symbol(k) {
            return Err(bad(SetupError::UnknownSymbol(k.clone()).to_string()));
        }
        bounds.insert(k.clone(), (*lo, *hi));
    }
    Ok(bounds)
}

/// The fit options of a request on the model tuned for the dataset.
fn options(ds: &Dataset, model: &Model, req: &FitRequest) -> Result<(DataFitOptions, Model)> {
    let (mut opts, mut model) = DataFitOptions::for_dataset(ds, model);
    if let Some(r) = req.rtol {
        if !(r > 0.0 && r < 0.1) {
            return Err(bad(format!("--rtol {r} must lie in (0, 0.1)")));
        }
        model.sim.rtol = r;
    }
    let is_lift = ds.runs.iter().any(|r| r.test == TestKind::LiftTrace);
    let starts = req.starts.unwrap_or(if is_lift { 2 } else { 16 });
    opts.fit.multistart = multistart(starts, req.seed);
    if let (Some(ms), Some(k)) = (opts.fit.multistart.as_mut(), req.polish) {
        if k == 0 {
            return Err(bad("--polish must be at least 1 (or `all`)"));
        }
        ms.polish = (k != usize::MAX).then_some(k);
    }
    opts.fit.profile.enabled = req.profile;
    if let Some(t) = req.threads {
        if t == 0 {
            return Err(bad("--threads must be at least 1"));
        }
        opts.fit.threads = Some(t);
    }
    if let Some(m) = req.max_iterations {
        if m == 0 {
            return Err(bad("--max-iterations must be at least 1"));
        }
        opts.fit.lm.max_iterations = m;
    }
    if req.finite_differences {
        opts.fit.lm.fd.analytic = false;
    }
    opts.reweight = req.reweight;
    for (k, s) in &req.sigma {
        if *s <= 0.0 {
            return Err(bad(format!("--sigma {k}: must be positive")));
        }
        opts.sigma.insert(k.clone(), *s);
    }
    Ok((opts, model))
}

/// The fit of `req` on `ds`, from `model` with the `fixed` values set; a note for every
/// `[device]` value the request fits instead.
pub fn prepare(
    ds: &Dataset,
    model: &Model,
    fixed: &BTreeMap<String, f64>,
    req: &FitRequest,
    notes: &mut Vec<String>,
) -> Result<PreparedFit> {
    let fixed_set: BTreeSet<String> = fixed.keys().cloned().collect();
    let training = training_runs(ds, req.runs.as_deref())?;
    if let Some(s) = req.per_run.iter().find(|s| fixed_set.contains(*s)) {
        return Err(bad(SetupError::FreeAndFixed(s.clone()).to_string()));
    }
    let explicit = req.free.as_deref();
    let free = free_list(ds, explicit, &req.per_run, model.effects, &fixed_set)
        .map_err(|e| bad(e.to_string()))?;
    for s in &free {
        if ds.device.params.contains_key(s) && explicit.is_some_and(|l| l.contains(s)) {
            notes.push(format!(
                "`{s}` is given in the dataset's [device] table; fitted instead (starting there)"
            ));
        }
    }
    let bounds = checked_bounds(req)?;
    let set = datafit::param_set(model, ds, &free, &req.per_run, &training, &bounds)
        .map_err(|e| bad(e.to_string()))?;
    let (opts, model) = options(ds, model, req)?;
    Ok(PreparedFit {
        model,
        set,
        training,
        opts,
    })
}

/// Runs a prepared fit, its estimation progress reported as `label`.
pub fn run(
    ds: &Dataset,
    p: &PreparedFit,
    label: &str,
    progress: &dyn Progress,
) -> Result<DatasetFit> {
    let result = datafit::fit_dataset(&p.model, ds, &p.set, &p.training, &p.opts, &|x| {
        progress.fit(label, x)
    });
    progress.fit_done(label);
    result.map_err(fit_error)
}

fn fit_error(e: DataFitError) -> Error {
    if e.is_bad_input() {
        bad(e.to_string())
    } else {
        Error::failed("fit failed", e)
    }
}

/// The `--out` parameter file of a fit: a header, the fitted values and the fixed ones,
/// `[stderr]` and `[ci95]` tables.
pub fn param_file(fit: &DatasetFit, fixed: &BTreeMap<String, f64>) -> String {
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
    output::param_toml(fit, fixed, &header)
}

/// The `--json` text of a fit.
pub fn json_text(fit: &DatasetFit, fixed: &BTreeMap<String, f64>) -> Result<String> {
    Ok(serde_json::to_string_pretty(&output::fit_json(fit, fixed))? + "\n")
}
