//! Running a study's stages: the model of each stage (defaults, `[device]`, `params`, values
//! fixed from earlier stages and `fix`), then the fit, simulation or diagnosis itself.
//!
//! `Mode::Check` is what the residual gate runs: the gated fit stages only, with the same
//! settings as `ehva run` (same starts and seed, so the same estimate) but no profile
//! likelihoods and no predictions for figures. Profiles never move the estimate, so the RMS
//! values `check` measures are exactly those `run` reports.

use std::collections::BTreeMap;

use rayon::prelude::*;

use ehva_data::{Dataset, TestKind};
use ehva_diagnosis::{diagnose, DiagnoseOptions, Diagnosis};
use ehva_model::datafit::{self, DataFitError, DataFitOptions, DatasetFit, DatasetProblem};
use ehva_model::runmodel::{self, Model, Prediction};
use ehva_sim::metrics::LiftMetrics;
use ehva_sim::{Effect, EffectSet};

use super::spec::{Stage, StageKind, Study, StudyError};
use ehva_model::builder::{self, ModelSpec, ServovalveChoice};

use crate::fit::{free_list, multistart};
use crate::{chain_text, Error, Progress, Result};

/// What the stages are run for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// `ehva run`: every stage, profiles where asked, predictions for the figures.
    Run,
    /// `ehva check`: gated fit stages only, no profiles, no figures.
    Check,
}

/// A fit stage's outcome.
pub struct FitOutcome {
    pub ds: Dataset,
    pub model: Model,
    /// Fixed values and where each came from (`stage <id>` or `fix`).
    pub fixed: BTreeMap<String, f64>,
    pub fixed_from: BTreeMap<String, String>,
    pub fit: DatasetFit,
    /// Every run simulated at the estimate (run mode only; `None` where it failed).
    pub preds: Vec<Option<Prediction>>,
    /// Row thinning per run (`max_rows`), only runs that were thinned.
    pub thinned: BTreeMap<String, usize>,
}

/// A simulate stage's outcome.
pub struct SimOutcome {
    pub ds: Dataset,
    pub model: Model,
    pub fixed: BTreeMap<String, f64>,
    pub fixed_from: BTreeMap<String, String>,
    pub preds: Vec<Prediction>,
    /// Lift metrics per run (lift traces only).
    pub metrics: Vec<Option<LiftMetrics>>,
    /// Engine speed used for the angle-cross-section, per run.
    pub rpm: Vec<Option<f64>>,
    /// RMS of `model - data` per run and measured channel (measured datasets only).
    pub rms: BTreeMap<String, BTreeMap<String, f64>>,
}

/// A diagnose stage's outcome.
pub struct DiagOutcome {
    pub ds: Dataset,
    pub model: Model,
    pub fixed: BTreeMap<String, f64>,
    pub fixed_from: BTreeMap<String, String>,
    pub diagnosis: Diagnosis,
    /// The final model's effects (selected and known).
    pub effects: EffectSet,
    /// Every run simulated with the final model (run mode; `None` where it failed).
    pub preds: Vec<Option<Prediction>>,
}

pub enum Outcome {
    Fit(Box<FitOutcome>),
    Simulate(Box<SimOutcome>),
    Diagnose(Box<DiagOutcome>),
}

impl Outcome {
    /// The parameters a later stage's `fix_from` takes: the fixed values plus the shared
    /// estimates (fit), or the final model's estimates (diagnose).
    pub fn passed_params(&self) -> BTreeMap<String, f64> {
        match self {
            Outcome::Fit(f) => datafit::output::flat_parameters(&f.fit, &f.fixed),
            Outcome::Simulate(_) => BTreeMap::new(),
            Outcome::Diagnose(d) => {
                let mut p = d.fixed.clone();
                for (k, v) in &d.diagnosis.final_model.parameters {
                    if !k.contains('@') {
                        p.insert(k.clone(), *v);
                    }
                }
                p
            }
        }
    }

    pub fn dataset(&self) -> &Dataset {
        match self {
            Outcome::Fit(f) => &f.ds,
            Outcome::Simulate(s) => &s.ds,
            Outcome::Diagnose(d) => &d.ds,
        }
    }
}

fn stage_err(study: &Study, st: &Stage, key: &str, message: impl Into<String>) -> Error {
    Error::Spec(StudyError {
        file: study.file.display().to_string(),
        key: format!("stage[{}].{key}", st.index),
        message: message.into(),
    })
}

/// `what` failed in stage `st` (a computation on valid input).
fn stage_failed(
    study: &Study,
    st: &Stage,
    what: &str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> Error {
    Error::failed(
        format!("{}: stage `{}`: {what}", study.file.display(), st.id),
        e,
    )
}

/// Loads a stage's dataset, naming the study file and key on failure.
pub fn load_dataset(study: &Study, st: &Stage) -> Result<Dataset> {
    match builder::load_dataset(&st.dataset) {
        Ok((ds, _)) => Ok(ds),
        Err(e) => Err(stage_err(
            study,
            st,
            "dataset",
            format!("`{}`: {}", st.dataset_key, chain_text(&e)),
        )),
    }
}

/// Every row of static runs thinned to at most `max_rows` (every k-th row, order kept).
fn thin(ds: &Dataset, max_rows: usize) -> (Dataset, BTreeMap<String, usize>) {
    let mut out = ds.clone();
    let mut thinned = BTreeMap::new();
    if max_rows == 0 {
        return (out, thinned);
    }
    for run in &mut out.runs {
        let n = run.table.n_rows();
        if run.test == TestKind::LiftTrace || n <= max_rows {
            continue;
        }
        let k = n.div_ceil(max_rows);
        for c in &mut run.table.columns {
            c.values = c.values.iter().copied().step_by(k).collect();
        }
        thinned.insert(run.id.clone(), k);
    }
    (out, thinned)
}

/// A stage's base model, its fixed values and where each came from.
type StageModel = (Model, BTreeMap<String, f64>, BTreeMap<String, String>);

/// The base model of a stage and its fixed values (with their sources).
fn stage_model(
    study: &Study,
    st: &Stage,
    ds: &Dataset,
    done: &[(String, Outcome)],
) -> Result<StageModel> {
    let effects = st.effects.join(",");
    let spec = ModelSpec {
        params_file: None,
        effects: &effects,
        // the study parser admits only the builder's names
        servovalve: ServovalveChoice::from_name(&st.servovalve)
            .ok_or_else(|| stage_err(study, st, "servovalve", "unknown servovalve model"))?,
        rtol: st
            .rtol
            .unwrap_or(ehva_sim::drive::SimOptions::default().rtol),
    };
    let (mut model, _) =
        builder::build(&spec, ds).map_err(|e| stage_err(study, st, "effects", chain_text(&e)))?;
    for (k, v) in &st.params {
        model
            .params
            .set(k, *v)
            .map_err(|e| stage_err(study, st, &format!("params.{k}"), e.to_string()))?;
    }
    let mut fixed = BTreeMap::new();
    let mut from = BTreeMap::new();
    for src in &st.fix_from {
        let (_, o) = done
            .iter()
            .find(|(id, _)| id == src)
            .ok_or_else(|| Error::Unfinished(format!("stage `{src}` has not run")))?;
        for (k, v) in o.passed_params() {
            fixed.insert(k.clone(), v);
            from.insert(k, format!("stage {src}"));
        }
    }
    for (k, v) in &st.fix {
        fixed.insert(k.clone(), *v);
        from.insert(k.clone(), "fix".to_string());
    }
    for (k, v) in &fixed {
        model
            .params
            .set(k, *v)
            .map_err(|e| stage_err(study, st, "fix", format!("`{k}`: {e}")))?;
    }
    Ok((model, fixed, from))
}

fn fit_error(study: &Study, st: &Stage, e: DataFitError) -> Error {
    if e.is_bad_input() {
        stage_err(study, st, "free", e.to_string())
    } else {
        stage_failed(study, st, "fit failed", e)
    }
}

fn run_fit(
    study: &Study,
    st: &Stage,
    raw: &Dataset,
    done: &[(String, Outcome)],
    mode: Mode,
    progress: &dyn Progress,
) -> Result<FitOutcome> {
    let (ds, thinned) = thin(raw, st.max_rows);
    let (model, fixed, fixed_from) = stage_model(study, st, &ds, done)?;
    let fixed_set = fixed.keys().cloned().collect();
    let training: Vec<usize> = match &st.runs {
        None => (0..ds.runs.len()).collect(),
        Some(ids) => {
            let mut v: Vec<usize> = ids
                .iter()
                .map(|id| ds.runs.iter().position(|r| &r.id == id).expect("checked"))
                .collect();
            v.sort_unstable();
            v.dedup();
            v
        }
    };
    for s in &st.per_run {
        if fixed.contains_key(s) {
            return Err(stage_err(
                study,
                st,
                "per_run",
                format!(
                    "`{s}` is fixed ({}); it cannot also be fitted per run",
                    fixed_from[s]
                ),
            ));
        }
    }
    let free = free_list(
        &ds,
        st.free.as_deref(),
        &st.per_run,
        model.effects,
        &fixed_set,
    )
    .map_err(|e| stage_err(study, st, "free", e.to_string()))?;
    let set = datafit::param_set(&model, &ds, &free, &st.per_run, &training, &st.bounds)
        .map_err(|e| stage_err(study, st, "free", e.to_string()))?;
    let (mut opts, mut model) = DataFitOptions::for_dataset(&ds, &model);
    if let Some(r) = st.rtol {
        model.sim.rtol = r;
    }
    opts.fit.multistart = multistart(st.starts, st.seed);
    opts.fit.profile.enabled = mode == Mode::Run && st.profiles;
    if let Some(m) = st.max_iterations {
        opts.fit.lm.max_iterations = m;
    }
    opts.reweight = st.reweight;
    opts.sigma = st.sigma.clone();
    let label = format!("{} {}", study.name, st.id);
    let result = datafit::fit_dataset(&model, &ds, &set, &training, &opts, &|p| {
        progress.fit(&label, p)
    });
    progress.fit_done(&label);
    let fit = result.map_err(|e| fit_error(study, st, e))?;
    if !fit.result.converged {
        return Err(Error::Unfinished(format!(
            "{}: stage `{}`: the fit of {} did not converge ({}); nothing written",
            study.file.display(),
            st.id,
            ds.meta.name,
            fit.result.status
        )));
    }
    let preds = if mode == Mode::Run {
        let problem = DatasetProblem::new(&model, &ds, &fit.params, &training, &fit.weights)
            .map_err(|e| stage_err(study, st, "free", e.to_string()))?;
        let theta = fit.theta();
        (0..ds.runs.len())
            .into_par_iter()
            .map(|ri| problem.simulate(&theta, ri).ok())
            .collect()
    } else {
        Vec::new()
    };
    Ok(FitOutcome {
        ds,
        model,
        fixed,
        fixed_from,
        fit,
        preds,
        thinned,
    })
}

fn rms_of(model: &[f64], data: &[f64]) -> Option<f64> {
    let d: Vec<f64> = model
        .iter()
        .zip(data)
        .filter(|(m, y)| m.is_finite() && y.is_finite())
        .map(|(m, y)| m - y)
        .collect();
    (!d.is_empty()).then(|| (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt())
}

fn run_simulate(
    study: &Study,
    st: &Stage,
    ds: &Dataset,
    done: &[(String, Outcome)],
) -> Result<SimOutcome> {
    let (ds, _) = thin(ds, st.max_rows);
    let (model, fixed, fixed_from) = stage_model(study, st, &ds, done)?;
    let preds = runmodel::predict_dataset(&model, &ds)
        .map_err(|e| stage_failed(study, st, "simulation failed", e))?;
    let mut metrics = Vec::new();
    let mut rpm = Vec::new();
    let mut rms = BTreeMap::new();
    for (run, pred) in ds.runs.iter().zip(&preds) {
        let speed = run.condition("engine_speed_rpm").or(st.engine_speed_rpm);
        rpm.push(speed);
        match pred {
            Prediction::Lift(out) => {
                let (_, input) = run
                    .input()
                    .ok_or_else(|| Error::Unfinished(format!("run `{}`: no input", run.id)))?;
                metrics.push(Some(LiftMetrics::from_output(out, input, speed)?));
            }
            Prediction::Static(_) | Prediction::Traces(_) => metrics.push(None),
        }
        let mut chans = BTreeMap::new();
        for ch in runmodel::fitted_channels(run) {
            if let (Some(m), Some(y)) = (pred.channel(ch), run.table.get(ch)) {
                if let Some(r) = rms_of(m, y) {
                    chans.insert(ch.to_string(), r);
                }
            }
        }
        if !chans.is_empty() {
            rms.insert(run.id.clone(), chans);
        }
    }
    Ok(SimOutcome {
        ds,
        model,
        fixed,
        fixed_from,
        preds,
        metrics,
        rpm,
        rms,
    })
}

fn run_diagnose(
    study: &Study,
    st: &Stage,
    ds: &Dataset,
    done: &[(String, Outcome)],
    progress: &dyn Progress,
) -> Result<DiagOutcome> {
    let (model, fixed, fixed_from) = stage_model(study, st, ds, done)?;
    let mut opts = DiagnoseOptions {
        baseline_starts: st.starts,
        seed: st.seed,
        profiles: st.profiles,
        rtol: st.rtol,
        ..DiagnoseOptions::default()
    };
    if let Some(m) = st.max_steps {
        opts.max_steps = m;
    }
    if st.max_rows > 0 {
        opts.max_rows = st.max_rows;
    }
    if let Some(c) = &st.candidates {
        let mut set = EffectSet::NONE;
        for e in c {
            set.insert(Effect::from_name(e).expect("checked on parse"));
        }
        opts.candidates = Some(set);
    }
    let label = format!("{} {}", study.name, st.id);
    let lines = |msg: &str| progress.line(&format!("{label}: {msg}"));
    let diagnosis = diagnose(ds, &model, &fixed, &opts, &lines).map_err(|e| {
        if e.is_bad_input() {
            stage_err(study, st, "dataset", e.to_string())
        } else {
            stage_failed(study, st, "diagnosis failed", e)
        }
    })?;
    diag_outcome(ds, model, fixed, fixed_from, diagnosis, st.rtol)
}

/// A diagnosis with what the report draws: the final model (its effects and estimates on the
/// base model, with the integrator settings of the fit) simulated on every run.
pub fn diag_outcome(
    ds: &Dataset,
    model: Model,
    fixed: BTreeMap<String, f64>,
    fixed_from: BTreeMap<String, String>,
    diagnosis: Diagnosis,
    rtol: Option<f64>,
) -> Result<DiagOutcome> {
    let mut effects = EffectSet::NONE;
    for e in diagnosis
        .final_model
        .effects
        .iter()
        .chain(&diagnosis.known_effects)
    {
        if let Ok(e) = Effect::from_name(e) {
            effects.insert(e);
        }
    }
    let (_, mut fm) = DataFitOptions::for_dataset(ds, &model);
    if let Some(r) = rtol {
        fm.sim.rtol = r;
    }
    fm.effects = effects;
    for (k, v) in &diagnosis.final_model.parameters {
        if !k.contains('@') {
            fm.params.set(k, *v)?;
        }
    }
    let preds = ds
        .runs
        .par_iter()
        .map(|run| {
            runmodel::run_params(&fm.params, run)
                .and_then(|p| runmodel::predict(&fm, &p, ds.device.kind, run))
                .ok()
        })
        .collect();
    Ok(DiagOutcome {
        ds: ds.clone(),
        model,
        fixed,
        fixed_from,
        diagnosis,
        effects,
        preds,
    })
}

/// Runs stage `st` on its loaded dataset, after the stages in `done`.
pub fn run_stage(
    study: &Study,
    st: &Stage,
    ds: &Dataset,
    done: &[(String, Outcome)],
    mode: Mode,
    progress: &dyn Progress,
) -> Result<Outcome> {
    Ok(match st.kind {
        StageKind::Fit => Outcome::Fit(Box::new(run_fit(study, st, ds, done, mode, progress)?)),
        StageKind::Simulate => Outcome::Simulate(Box::new(run_simulate(study, st, ds, done)?)),
        StageKind::Diagnose => {
            Outcome::Diagnose(Box::new(run_diagnose(study, st, ds, done, progress)?))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_every_kth_row_of_static_runs_only() {
        let table = ehva_data::Table::new()
            .with("i_A", (0..1000).map(|i| i as f64).collect())
            .with("q_m3s", (0..1000).map(|i| 2.0 * i as f64).collect());
        let mut ds = Dataset {
            meta: ehva_data::Meta::new("x"),
            device: ehva_data::Device::new(ehva_data::DeviceKind::ServovalveFourWay),
            runs: vec![ehva_data::Run::new("a", TestKind::InternalLeakage, table)],
        };
        ds.runs[0]
            .conditions
            .insert("supply_pressure_Pa".into(), 1e7);
        let (t, k) = thin(&ds, 300);
        assert_eq!(k["a"], 4);
        assert_eq!(t.runs[0].table.n_rows(), 250);
        assert_eq!(t.runs[0].table.get("i_A").unwrap()[1], 4.0);
        assert_eq!(t.runs[0].table.get("q_m3s").unwrap()[1], 8.0);
        let (same, k) = thin(&ds, 0);
        assert!(k.is_empty());
        assert_eq!(same.runs[0].table.n_rows(), 1000);
    }
}
