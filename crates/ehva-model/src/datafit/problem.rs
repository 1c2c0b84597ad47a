//! The one least-squares problem of a dataset, shared by `ehva fit` and `ehva diagnose`.
//!
//! Two halves:
//! * [`ProblemData`]: the dataset prepared for fitting, built once: the base model, the
//!   fitting copies of the runs, the weights (fixed from the full-resolution data), the effects
//!   each run can carry, and the parameter mapping. It lays out the residuals of any subset of
//!   runs ([`ProblemData::layout`]) and evaluates any model (effects + free parameters) on it.
//! * [`DatasetProblem`]: one model on one layout, the [`Problem`] the solver core minimises.
//!   It borrows its data (a diagnosis compares hundreds of models on one dataset) or owns it
//!   (a fit, [`DatasetProblem::new`]).
//!
//! **Residuals**: for every run of the layout and every channel the model predicts and the
//! run's fitting copy measures ([`crate::runmodel::fitted_channels`]), every row with a finite
//! measurement gives `r = (model - data) / sigma_{run,channel}`, in layout order (runs as
//! given, channels in [`crate::runmodel::model_channels`] order). Blocks are run x channel
//! (`run/channel`), the unit of the effective-sample-size correction ([`Layout::n_eff`]).
//!
//! **Parameters** ([`params_at`]): the base model's parameters, the shared free values (in
//! parameter-set order), the run's own settings (`spring_preload_N`, `[run.params]`), then the
//! run's per-run free values (`symbol@run`). The initial-pressure nuisance `pA0@run`
//! ([`INITIAL_PRESSURE`]) is no model parameter: it starts the run's simulation.
//!
//! **Where a fit and a diagnosis differ** ([`ProblemOptions`], [`ProblemOptions::FIT`] and
//! [`ProblemOptions::diagnosis`]); each option reproduces one path's arithmetic exactly:
//! * *Decimation* (`max_rows`): a static run longer than `max_rows` is fitted on every `k`-th
//!   row (`k = ceil(rows / max_rows)`), the rows taken as the run's own sequence (hysteresis
//!   and sensor lag follow the subsampled order; both are rate-independent or slow against the
//!   sweep). Lift traces are never decimated (their input steps would smear). The weights come
//!   from every row all the same. *By information* ([`ProblemOptions::diagnosis_every_row`],
//!   then [`ProblemData::keep_rows`]): the caller chooses each long static run's rows from the
//!   Fisher information of its rows ([`super::decimate`]), kept in sample order as well; the
//!   fitting copy holds those rows and [`ProblemData::selections`] states the loss.
//! * *Settled initial pressure* (`settle_initial_pressure`): the fitting copy of a lift trace
//!   carries the rest mean of `pA_Pa` ([`crate::runmodel::initial_chamber_pressure`]) in its
//!   first row, and every simulation starts from the first finite `pA_Pa` sample of the copy
//!   it runs on (unless a nuisance `pA0@run` gives it), so that the first row, the nuisance
//!   start ([`ProblemData::initial_pressure_specs`]) and the held-out reset all read one
//!   value. Without it the simulation reads the run itself
//!   ([`crate::runmodel::predict`]). On a lift trace both start from the same value (the rest
//!   mean, or the first finite sample with fewer than 3 at rest); the residuals compare with
//!   the recorded data either way.
//! * *Per-run effects* (`per_run_effects`): each run carries only the effects that can act
//!   on it ([`runmodel::effect_applies_to_run`]: e.g. `sensor_lag` needs `t_s` on a static
//!   run), instead of the dataset refusing the effect; without it every run carries the
//!   model's effects.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::ops::Range;

use ehva_data::{Column, Dataset, Run, Table, TestKind};
use ehva_estimate::error::EvalError;
use ehva_estimate::params::{ParamSet, ParamSpec};
use ehva_estimate::problem::{Block, Plateaus, Problem};
use ehva_estimate::stats::{effective_sample_size, lag1_autocorrelation};
use ehva_sim::{Effect, EffectSet, Params};
use rayon::prelude::*;

use super::decimate::Selection;
use super::{SetupError, Weights};
use crate::runmodel::{
    self, fitted_channels, predict_from, run_params, Model, ModelError, Prediction,
};

/// Symbol of the per-run initial chamber pressure nuisance parameter (`pA0@run`).
pub const INITIAL_PRESSURE: &str = "pA0";

/// How the fitting copies and the per-run models are made (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProblemOptions {
    /// Static runs longer than this are fitted on every `k`-th row; `None`: every row.
    pub max_rows: Option<usize>,
    /// Lift traces start from the rest mean written into the fitting copy's first row.
    pub settle_initial_pressure: bool,
    /// Each run carries only the effects that can act on it.
    pub per_run_effects: bool,
}

impl ProblemOptions {
    /// `ehva fit`: every row, the simulation reads each run itself, every run carries the
    /// model's effects.
    pub const FIT: ProblemOptions = ProblemOptions {
        max_rows: None,
        settle_initial_pressure: false,
        per_run_effects: false,
    };

    /// `ehva diagnose` decimating by row count: static runs decimated to every `k`-th row, at
    /// most about `max_rows` rows, settled initial pressures, per-run effects.
    pub fn diagnosis(max_rows: usize) -> Self {
        ProblemOptions {
            max_rows: Some(max_rows),
            ..Self::diagnosis_every_row()
        }
    }

    /// `ehva diagnose` before decimation by information: every row (the caller then keeps the
    /// informative rows of each long static run, [`ProblemData::keep_rows`]), settled initial
    /// pressures, per-run effects.
    pub const fn diagnosis_every_row() -> Self {
        ProblemOptions {
            max_rows: None,
            settle_initial_pressure: true,
            per_run_effects: true,
        }
    }
}

/// One run's channel in a residual vector.
#[derive(Debug, Clone)]
pub struct Slot {
    pub channel: &'static str,
    /// Rows of the run's fitting copy with a finite measurement.
    pub rows: Vec<usize>,
    /// The recorded data at `rows`.
    pub y: Vec<f64>,
    pub sigma: f64,
}

/// The residual layout of a set of runs: which rows of which channels, where.
#[derive(Debug, Clone)]
pub struct Layout {
    /// Dataset indices, in layout order.
    pub runs: Vec<usize>,
    /// Per run: its channels.
    pub slots: Vec<Vec<Slot>>,
    /// Per run: where its residuals start.
    pub starts: Vec<usize>,
    pub n: usize,
    /// One per non-empty slot, named `run/channel`.
    pub blocks: Vec<Block>,
}

impl Layout {
    /// Total AR(1) effective sample size of `r` over the blocks (residuals outside every block
    /// count as independent).
    pub fn n_eff(&self, r: &[f64]) -> f64 {
        let mut covered = 0;
        let mut total = 0.0;
        for b in &self.blocks {
            let x = &r[b.range.clone()];
            covered += x.len();
            total += effective_sample_size(x.len(), lag1_autocorrelation(x));
        }
        total + (r.len() - covered) as f64
    }
}

/// Why a run cannot be laid out (all bad input).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    #[error("run `{run}`: no measured channel the model predicts (a {test} run needs {needs})")]
    NoChannel {
        run: String,
        test: String,
        needs: String,
    },
    #[error("run `{run}`: no weight for channel `{channel}`")]
    NoWeight { run: String, channel: String },
    #[error("run `{run}`: channel `{channel}`: sigma {sigma} is not positive")]
    BadSigma {
        run: String,
        channel: String,
        sigma: f64,
    },
}

impl LayoutError {
    /// The run it names.
    pub fn run(&self) -> &str {
        match self {
            LayoutError::NoChannel { run, .. }
            | LayoutError::NoWeight { run, .. }
            | LayoutError::BadSigma { run, .. } => run,
        }
    }
}

impl From<LayoutError> for SetupError {
    fn from(e: LayoutError) -> Self {
        let run = e.run().to_string();
        let reason = match e {
            LayoutError::NoChannel { test, needs, .. } => {
                format!("no measured channel the model predicts (a {test} run needs {needs})")
            }
            LayoutError::NoWeight { channel, .. } => format!("no weight for channel `{channel}`"),
            LayoutError::BadSigma { channel, sigma, .. } => {
                format!("channel `{channel}`: sigma {sigma} is not positive")
            }
        };
        SetupError::Run { run, reason }
    }
}

/// The dataset prepared for fitting (see the module docs).
#[derive(Debug, Clone)]
pub struct ProblemData<'a> {
    pub ds: &'a Dataset,
    /// The model every run starts from: parameters (defaults, `[device]`, parameter files),
    /// the effects always on, the servovalve level and the integrator settings.
    pub base: Model,
    /// Fitting copies of the runs, in dataset order (borrowed where nothing changed).
    pub fit_runs: Vec<Cow<'a, Run>>,
    /// Decimation factor per run (1 = every row; for rows chosen by information, the mean
    /// stride `ceil(rows / kept)`).
    pub decimation: Vec<usize>,
    /// Per run: the rows kept by information and the loss stated ([`ProblemData::keep_rows`];
    /// `None`: every row or every `k`-th).
    pub selections: Vec<Option<Selection>>,
    pub weights: Weights,
    /// Effects each run can carry (every effect without [`ProblemOptions::per_run_effects`]).
    pub run_ok: Vec<EffectSet>,
    /// Lift runs with a settled initial pressure: samples at rest averaged into its first
    /// row (0 otherwise).
    pub rest_rows: Vec<usize>,
    pub options: ProblemOptions,
}

/// Every `k`-th row of `run` (the run itself for `k <= 1`).
fn decimate(run: &Run, k: usize) -> Cow<'_, Run> {
    if k <= 1 {
        return Cow::Borrowed(run);
    }
    let rows: Vec<usize> = (0..run.table.n_rows()).step_by(k).collect();
    Cow::Owned(subset(run, &rows))
}

/// The rows `rows` of `run` (in the order given), every column.
fn subset(run: &Run, rows: &[usize]) -> Run {
    let mut out = run.clone();
    let cols = run
        .table
        .columns
        .iter()
        .map(|c| {
            let mut nc = Column::new(c.name.clone(), rows.iter().map(|&i| c.values[i]).collect());
            nc.source_name = c.source_name.clone();
            nc
        })
        .collect();
    out.table = Table { columns: cols };
    out
}

/// Writes the initial chamber pressure of a lift run's simulation into the first row of its
/// fitting copy ([`runmodel::initial_chamber_pressure`]: the rest mean). Returns the number of
/// samples averaged (0 without `pA_Pa`).
fn settle_initial_pressure(run: &mut Cow<'_, Run>) -> usize {
    let Some((v, n)) = runmodel::initial_chamber_pressure(run) else {
        return 0;
    };
    if n > 1 {
        if let Some(col) = run
            .to_mut()
            .table
            .columns
            .iter_mut()
            .find(|c| c.name == "pA_Pa")
        {
            col.values[0] = v;
        }
    }
    n
}

/// The parameters `run` sees at the free values `theta` of `set`, from `base`: the shared
/// free values, the run's own settings, then its per-run free values (module docs).
pub fn params_at(
    base: &Params,
    run: &Run,
    set: &ParamSet,
    theta: &[f64],
) -> Result<Params, ModelError> {
    let sim = |source| ModelError::Sim {
        run: run.id.clone(),
        source,
    };
    let mut p = base.clone();
    for (spec, &v) in set.free_specs().zip(theta) {
        if spec.group.is_none() && spec.symbol != INITIAL_PRESSURE {
            p.set(&spec.symbol, v).map_err(sim)?;
        }
    }
    let mut q = run_params(&p, run)?;
    for (spec, &v) in set.free_specs().zip(theta) {
        if spec.group.as_deref() == Some(run.id.as_str()) && spec.symbol != INITIAL_PRESSURE {
            q.set(&spec.symbol, v).map_err(sim)?;
        }
    }
    Ok(q)
}

impl<'a> ProblemData<'a> {
    /// Prepares `ds` for fitting models built on `base`, weighted by `weights` (which must
    /// cover every channel a layout will hold).
    pub fn new(ds: &'a Dataset, base: Model, weights: Weights, options: ProblemOptions) -> Self {
        let mut fit_runs = Vec::new();
        let mut decimation = Vec::new();
        let mut run_ok = Vec::new();
        let mut rest_rows = Vec::new();
        for run in &ds.runs {
            let rows = run.table.n_rows();
            let k = match options.max_rows {
                Some(max_rows) if run.test != TestKind::LiftTrace && rows > max_rows => {
                    rows.div_ceil(max_rows)
                }
                _ => 1,
            };
            let mut fr = decimate(run, k);
            rest_rows.push(
                if options.settle_initial_pressure && run.test == TestKind::LiftTrace {
                    settle_initial_pressure(&mut fr)
                } else {
                    0
                },
            );
            fit_runs.push(fr);
            decimation.push(k);
            run_ok.push(
                Effect::ALL
                    .into_iter()
                    .filter(|e| {
                        !options.per_run_effects
                            || runmodel::effect_applies_to_run(
                                *e,
                                run,
                                ds.device.kind,
                                base.servovalve,
                            )
                    })
                    .collect(),
            );
        }
        ProblemData {
            ds,
            base,
            fit_runs,
            selections: vec![None; decimation.len()],
            decimation,
            weights,
            run_ok,
            rest_rows,
            options,
        }
    }

    /// Fits run `ri` (a static run) on the rows `sel.kept` (increasing) of the recorded run
    /// from now on, and states the selection; every row when `sel.kept` holds them all. The
    /// weights stay those of every row; [`Self::predict_run`] with `full` still simulates
    /// every row.
    pub fn keep_rows(&mut self, ri: usize, sel: Selection) {
        let run = &self.ds.runs[ri];
        let rows = run.table.n_rows();
        debug_assert!(sel.kept.windows(2).all(|w| w[0] < w[1]));
        debug_assert!(sel.kept.last().is_none_or(|&k| k < rows));
        if sel.kept.len() >= rows || sel.kept.is_empty() {
            self.fit_runs[ri] = Cow::Borrowed(run);
            self.decimation[ri] = 1;
        } else {
            self.fit_runs[ri] = Cow::Owned(subset(run, &sel.kept));
            self.decimation[ri] = rows.div_ceil(sel.kept.len());
        }
        self.selections[ri] = Some(sel);
    }

    /// The residual layout of `runs` (dataset indices, in the order given) on the fitting
    /// copies.
    pub fn layout(&self, runs: &[usize]) -> Result<Layout, LayoutError> {
        let mut slots = Vec::new();
        let mut starts = Vec::new();
        let mut blocks = Vec::new();
        let mut n = 0;
        for &ri in runs {
            starts.push(n);
            let ss = self.run_slots(ri)?;
            for s in &ss {
                let range: Range<usize> = n..n + s.rows.len();
                n += s.rows.len();
                if !range.is_empty() {
                    blocks.push(Block {
                        name: format!("{}/{}", self.ds.runs[ri].id, s.channel),
                        range,
                    });
                }
            }
            slots.push(ss);
        }
        Ok(Layout {
            runs: runs.to_vec(),
            slots,
            starts,
            n,
            blocks,
        })
    }

    fn run_slots(&self, ri: usize) -> Result<Vec<Slot>, LayoutError> {
        let run = &*self.fit_runs[ri];
        let chans = fitted_channels(run);
        if chans.is_empty() {
            return Err(LayoutError::NoChannel {
                run: run.id.clone(),
                test: run.test.to_string(),
                needs: run.test.measured_columns().join(", "),
            });
        }
        // the recorded data (the fitting copy of a lift run may carry the settled initial
        // pressure in its first row, for the simulation only)
        let data = if self.decimation[ri] == 1 {
            &self.ds.runs[ri]
        } else {
            run
        };
        let mut out = Vec::new();
        for ch in chans {
            let col = data.table.get(ch).expect("fitted channel is measured");
            let rows: Vec<usize> = (0..col.len()).filter(|&i| col[i].is_finite()).collect();
            let noise = self
                .weights
                .get(&run.id, ch)
                .ok_or_else(|| LayoutError::NoWeight {
                    run: run.id.clone(),
                    channel: ch.to_string(),
                })?;
            if !(noise.sigma.is_finite() && noise.sigma > 0.0) {
                return Err(LayoutError::BadSigma {
                    run: run.id.clone(),
                    channel: ch.to_string(),
                    sigma: noise.sigma,
                });
            }
            out.push(Slot {
                channel: ch,
                y: rows.iter().map(|&i| col[i]).collect(),
                rows,
                sigma: noise.sigma,
            });
        }
        Ok(out)
    }

    /// The effects run `ri` carries for a model with `effects` (plus the base model's).
    pub fn run_effects(&self, effects: EffectSet, ri: usize) -> EffectSet {
        let mut e = self.base.effects;
        for x in effects.iter() {
            e.insert(x);
        }
        e.iter().filter(|x| self.run_ok[ri].has(*x)).collect()
    }

    /// The parameters run `ri` sees at the free values `theta` of `set` ([`params_at`]).
    pub fn params_at(
        &self,
        set: &ParamSet,
        theta: &[f64],
        ri: usize,
    ) -> Result<Params, ModelError> {
        params_at(&self.base.params, &self.ds.runs[ri], set, theta)
    }

    /// The first `pA_Pa` sample of run `ri`'s fitting copy (the settled initial pressure of a
    /// lift trace; NaN where not recorded), `None` without the column.
    pub fn initial_pressure(&self, ri: usize) -> Option<f64> {
        self.fit_runs[ri].table.get("pA_Pa").map(|c| c[0])
    }

    /// Nuisance parameters of the initial chamber pressure (`pA0@run`) of every lift run that
    /// records `pA_Pa`, started at the settled value with bounds of +-5 standard errors of the
    /// rest mean (at least 1 kPa).
    pub fn initial_pressure_specs(&self) -> Vec<ParamSpec> {
        let mut out = Vec::new();
        for (ri, run) in self.fit_runs.iter().enumerate() {
            if run.test != TestKind::LiftTrace {
                continue;
            }
            let Some(v) = self.initial_pressure(ri) else {
                continue;
            };
            let sigma = self.weights.get(&run.id, "pA_Pa").map_or(3e4, |w| w.sigma);
            let n_rest = self.rest_rows[ri].max(1) as f64;
            let half = (5.0 * sigma / n_rest.sqrt()).max(1e3);
            if v.is_finite() {
                out.push(
                    ParamSpec::bounded(INITIAL_PRESSURE, v, v - half, v + half).in_group(&run.id),
                );
            }
        }
        out
    }

    /// Simulates run `ri` (fitting copy, or every row with `full`) with `effects` and the free
    /// values `theta` of `set`.
    pub fn predict_run(
        &self,
        effects: EffectSet,
        set: &ParamSet,
        theta: &[f64],
        ri: usize,
        full: bool,
    ) -> Result<Prediction, ModelError> {
        let s = self.sim_inputs(effects, set, theta, ri, full)?;
        predict_from(&s.model, &s.params, self.ds.device.kind, s.run, s.pa0_pa)
    }

    /// What a simulation of run `ri` takes (the one rule for predictions and sensitivities):
    /// the run copy, the model with the run's effects, the run's parameters and the initial
    /// chamber pressure.
    fn sim_inputs(
        &self,
        effects: EffectSet,
        set: &ParamSet,
        theta: &[f64],
        ri: usize,
        full: bool,
    ) -> Result<SimInputs<'_>, ModelError> {
        // the fitting copy when it holds every row (it may carry the settled initial pressure)
        let run: &Run = if full && self.decimation[ri] > 1 {
            &self.ds.runs[ri]
        } else {
            &self.fit_runs[ri]
        };
        let params = self.params_at(set, theta, ri)?;
        let mut model = self.base.clone();
        model.effects = self.run_effects(effects, ri);
        let mut pa0 = set
            .free_specs()
            .zip(theta)
            .find(|(s, _)| {
                s.symbol == INITIAL_PRESSURE && s.group.as_deref() == Some(run.id.as_str())
            })
            .map(|(_, v)| *v);
        if self.options.settle_initial_pressure {
            // the nuisance, else the settled first row of the fitting copy
            pa0 = pa0.or_else(|| {
                run.table
                    .get("pA_Pa")
                    .and_then(|v| v.iter().copied().find(|x| x.is_finite()))
            });
        }
        Ok(SimInputs {
            run,
            model,
            params,
            pa0_pa: pa0,
        })
    }

    /// Weighted residuals of `layout` at `theta` for a model with `effects` and free
    /// parameters `set`; a non-finite residual is an error.
    pub fn residuals(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
        theta: &[f64],
    ) -> Result<Vec<f64>, EvalError> {
        self.residuals_keeping(layout, effects, set, theta, None)
    }

    /// [`ProblemData::residuals`], keeping each run's prediction in `last` (one slot per
    /// layout run) when given.
    fn residuals_keeping(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
        theta: &[f64],
        last: Option<&[LastPrediction]>,
    ) -> Result<Vec<f64>, EvalError> {
        let parts: Vec<Result<Vec<f64>, EvalError>> = (0..layout.runs.len())
            .into_par_iter()
            .map(|k| {
                let ri = layout.runs[k];
                let pred = self
                    .predict_run(effects, set, theta, ri, false)
                    .map_err(|e| EvalError::Failed(e.to_string()))?;
                let r = self.run_residuals(layout, k, &pred);
                if let Some(last) = last {
                    *last[k].lock().unwrap_or_else(|e| e.into_inner()) =
                        Some((theta.to_vec(), pred));
                }
                r
            })
            .collect();
        let mut r = Vec::with_capacity(layout.n);
        for p in parts {
            r.extend(p?);
        }
        if let Some(index) = r.iter().position(|x| !x.is_finite()) {
            return Err(EvalError::NonFinite { index });
        }
        Ok(r)
    }

    /// The weighted residuals of layout run `k` from its prediction `pred`.
    fn run_residuals(
        &self,
        layout: &Layout,
        k: usize,
        pred: &Prediction,
    ) -> Result<Vec<f64>, EvalError> {
        let ri = layout.runs[k];
        let mut out = Vec::new();
        for s in &layout.slots[k] {
            let m = pred.channel(s.channel).ok_or_else(|| {
                EvalError::Failed(format!(
                    "run `{}`: the model does not predict `{}`",
                    self.ds.runs[ri].id, s.channel
                ))
            })?;
            out.extend(s.rows.iter().zip(&s.y).map(|(&i, y)| (m[i] - y) / s.sigma));
        }
        Ok(out)
    }

    /// The least-squares problem of the model with `effects` and free parameters `set` on
    /// `layout`.
    pub fn problem<'p>(
        &'p self,
        layout: &'p Layout,
        effects: EffectSet,
        set: &'p ParamSet,
    ) -> DatasetProblem<'p> {
        DatasetProblem {
            data: Cow::Borrowed(self),
            layout: Cow::Borrowed(layout),
            effects,
            set: Cow::Borrowed(set),
            last: no_predictions(layout),
        }
    }
}

/// The inputs of one run's simulation ([`ProblemData::sim_inputs`]).
struct SimInputs<'r> {
    run: &'r Run,
    model: Model,
    params: Params,
    pa0_pa: Option<f64>,
}

/// One model (effects + free parameters) on one layout of a dataset: the weighted
/// least-squares [`Problem`] of a fit.
pub struct DatasetProblem<'p> {
    data: Cow<'p, ProblemData<'p>>,
    layout: Cow<'p, Layout>,
    effects: EffectSet,
    set: Cow<'p, ParamSet>,
    /// Per layout run, the last prediction and the free values it was made at: a Jacobian
    /// taken where the residuals were just evaluated (every LM iteration) reuses it instead
    /// of solving the nominal again ([`runmodel::Device::predict_with_sensitivities`]).
    last: Vec<LastPrediction>,
}

/// A run's last prediction and the free values it was made at.
type LastPrediction = std::sync::Mutex<Option<(Vec<f64>, Prediction)>>;

/// An empty [`DatasetProblem::last`] for `layout`.
fn no_predictions(layout: &Layout) -> Vec<LastPrediction> {
    (0..layout.runs.len())
        .map(|_| std::sync::Mutex::new(None))
        .collect()
}

impl<'p> DatasetProblem<'p> {
    /// The fit of `model` (its effects on every run, [`ProblemOptions::FIT`]) to the runs
    /// `runs` (dataset indices, taken in dataset order) with free parameters `set` and
    /// `weights`.
    pub fn new(
        model: &Model,
        ds: &'p Dataset,
        set: &ParamSet,
        runs: &[usize],
        weights: &Weights,
    ) -> Result<Self, SetupError> {
        if runs.is_empty() {
            return Err(SetupError::NoTrainingRuns);
        }
        let mut sorted = runs.to_vec();
        sorted.sort_unstable();
        sorted.dedup();
        if let Some(&bad) = sorted.iter().find(|&&i| i >= ds.runs.len()) {
            return Err(SetupError::BadRun(bad));
        }
        let data = ProblemData::new(ds, model.clone(), weights.clone(), ProblemOptions::FIT);
        let layout = data.layout(&sorted)?;
        Ok(DatasetProblem {
            data: Cow::Owned(data),
            last: no_predictions(&layout),
            layout: Cow::Owned(layout),
            effects: model.effects,
            set: Cow::Owned(set.clone()),
        })
    }

    /// The runs (dataset indices) of the residual vector.
    pub fn runs(&self) -> &[usize] {
        &self.layout.runs
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    pub fn data(&self) -> &ProblemData<'p> {
        &self.data
    }

    /// The parameters run `ri` (any run of the dataset) sees at the free values `theta`.
    pub fn run_params(&self, theta: &[f64], ri: usize) -> Result<Params, ModelError> {
        self.data.params_at(&self.set, theta, ri)
    }

    /// Simulates run `ri` (any run of the dataset, its fitting copy) at `theta`.
    pub fn simulate(&self, theta: &[f64], ri: usize) -> Result<Prediction, ModelError> {
        self.data
            .predict_run(self.effects, &self.set, theta, ri, false)
    }

    /// Weighted residuals at `theta`.
    pub fn residual_vector(&self, theta: &[f64]) -> Result<Vec<f64>, EvalError> {
        self.data.residuals_keeping(
            &self.layout,
            self.effects,
            &self.set,
            theta,
            Some(&self.last),
        )
    }
}

impl Problem for DatasetProblem<'_> {
    fn n_residuals(&self) -> usize {
        self.layout.n
    }

    fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        let r = self.residual_vector(theta)?;
        if r.len() != out.len() {
            return Err(EvalError::Length {
                expected: out.len(),
                got: r.len(),
            });
        }
        out.copy_from_slice(&r);
        Ok(())
    }

    fn blocks(&self) -> Vec<Block> {
        self.layout.blocks.clone()
    }

    fn screening(&self) -> Option<Box<dyn Problem + '_>> {
        screening_problem(self).map(|p| Box::new(p) as Box<dyn Problem + '_>)
    }

    /// The laps of a 4-way valve whose blocked-load pressure steps ([`plateaus_of`]).
    fn plateaus(&self, theta: &[f64]) -> Vec<Plateaus> {
        plateaus_of(self, theta)
    }

    /// From the model's forward sensitivities where every run's device has them
    /// ([`runmodel::Device::predict_with_sensitivities`]), else `None` (finite differences).
    fn jacobian(
        &self,
        theta: &[f64],
        _r: &[f64],
        cols: &[usize],
    ) -> Option<Result<Vec<Vec<f64>>, EvalError>> {
        sensitivity_jacobian(self, theta, cols)
    }
}

/// Integrator tolerance of the screening copy of a lift-trace problem: the simulator's
/// default. Screening only ranks multi-start points still far from the minimum, where cost
/// differences are orders of magnitude above the integrator noise of this tolerance (a few
/// cost units on bench-lift, see [`super::DataFitOptions::for_dataset`]), at about half the
/// cost of a simulation at the fitting tolerance.
pub const SCREENING_RTOL: f64 = 1e-5;

/// The screening stand-in of `p` ([`Problem::screening`]): the same runs and weights with the
/// integrator at [`SCREENING_RTOL`], where `p` holds a lift trace simulated more tightly;
/// `None` otherwise (static runs are screened on the problem itself).
fn screening_problem<'s>(p: &'s DatasetProblem<'_>) -> Option<DatasetProblem<'s>> {
    let lift = p
        .layout
        .runs
        .iter()
        .any(|&ri| p.data.ds.runs[ri].test == TestKind::LiftTrace);
    if !lift || p.data.base.sim.rtol >= SCREENING_RTOL {
        return None;
    }
    let mut data: ProblemData<'s> = (*p.data).clone();
    data.base.sim.rtol = SCREENING_RTOL;
    Some(DatasetProblem {
        data: Cow::Owned(data),
        layout: Cow::Borrowed(&*p.layout),
        effects: p.effects,
        set: Cow::Borrowed(&*p.set),
        last: no_predictions(&p.layout),
    })
}

/// What free parameter `spec` is for run `run`'s simulation: a model parameter, its initial
/// pressure, or nothing (another run's `symbol@run`, or a symbol the run's own settings
/// override: moving it does not move the run's parameters).
fn wrt_of<'s>(
    data: &ProblemData,
    set: &ParamSet,
    theta: &[f64],
    ri: usize,
    c: usize,
    spec: &'s ParamSpec,
) -> Result<Option<runmodel::Wrt<'s>>, EvalError> {
    let run = &data.ds.runs[ri];
    let own = match spec.group.as_deref() {
        None => true,
        Some(g) => g == run.id.as_str(),
    };
    if !own {
        return Ok(None);
    }
    if spec.symbol == INITIAL_PRESSURE {
        return Ok(spec
            .group
            .is_some()
            .then_some(runmodel::Wrt::InitialPressure));
    }
    let failed = |e: ModelError| EvalError::Failed(e.to_string());
    let q0 = data.params_at(set, theta, ri).map_err(failed)?;
    let mut bumped = theta.to_vec();
    bumped[c] = if theta[c] == 0.0 { 1.0 } else { 2.0 * theta[c] };
    let q1 = data.params_at(set, &bumped, ri).map_err(failed)?;
    let moved = q0.get(&spec.symbol) != q1.get(&spec.symbol);
    Ok(moved.then_some(runmodel::Wrt::Param(&spec.symbol)))
}

/// The prediction of layout run `k` that the residuals at this very `theta` made, if they did.
fn last_prediction(p: &DatasetProblem, k: usize, theta: &[f64]) -> Option<Prediction> {
    p.last[k]
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .as_ref()
        .filter(|(at, _)| at.as_slice() == theta)
        .map(|(_, pred)| pred.clone())
}

/// The free parameters in which the layout's residuals step at `theta`
/// ([`runmodel::Device::breakpoints`], at the rows the layout fits), for
/// [`Problem::plateaus`]. A run that cannot be simulated contributes none: the scan that asks
/// only evaluates candidates, and those evaluations report such a failure themselves.
fn plateaus_of(p: &DatasetProblem, theta: &[f64]) -> Vec<Plateaus> {
    let (data, layout, set) = (&*p.data, &*p.layout, &*p.set);
    let specs: Vec<&ParamSpec> = set.free_specs().collect();
    let device = runmodel::device(data.ds.device.kind);
    let mut found: BTreeMap<usize, Plateaus> = BTreeMap::new();
    for (k, &ri) in layout.runs.iter().enumerate() {
        let cols: Vec<(usize, runmodel::Wrt)> = (0..specs.len())
            .filter_map(|c| {
                let w = wrt_of(data, set, theta, ri, c, specs[c]).ok().flatten()?;
                Some((c, w))
            })
            .collect();
        let Ok(si) = data.sim_inputs(p.effects, set, theta, ri, false) else {
            continue;
        };
        let wrt: Vec<runmodel::Wrt> = cols.iter().map(|(_, w)| *w).collect();
        let pred = || match last_prediction(p, k, theta) {
            Some(pred) => Ok(pred),
            None => predict_from(
                &si.model,
                &si.params,
                data.ds.device.kind,
                si.run,
                si.pa0_pa,
            ),
        };
        let Ok(steps) = device.breakpoints(&si.model, &si.params, si.run, &pred, &wrt) else {
            continue;
        };
        for ((c, _), b) in cols.iter().zip(steps) {
            let Some(b) = b else { continue };
            let pl = found.entry(*c).or_insert_with(|| Plateaus {
                col: *c,
                breakpoints: Vec::new(),
            });
            let rows = layout.slots[k].iter().flat_map(|s| s.rows.iter());
            pl.breakpoints.extend(rows.map(|&i| b[i]));
        }
    }
    found.into_values().collect()
}

/// Run `k` of the layout's Jacobian rows for the free columns `cols` (one vector per column),
/// from the device's sensitivities; `None` when the device has none.
fn run_jacobian(
    p: &DatasetProblem,
    theta: &[f64],
    cols: &[usize],
    k: usize,
) -> Option<Result<Vec<Vec<f64>>, EvalError>> {
    let (data, layout, set) = (&*p.data, &*p.layout, &*p.set);
    let ri = layout.runs[k];
    let run: &Run = &data.fit_runs[ri];
    let specs: Vec<&ParamSpec> = set.free_specs().collect();
    let mut wrt = Vec::new();
    let mut which = Vec::with_capacity(cols.len()); // index into wrt per column
    for &c in cols {
        match wrt_of(data, set, theta, ri, c, specs[c]) {
            Ok(Some(w)) => {
                which.push(Some(wrt.len()));
                wrt.push(w);
            }
            Ok(None) => which.push(None),
            Err(e) => return Some(Err(e)),
        }
    }
    let failed = |e: ModelError| EvalError::Failed(e.to_string());
    let si = match data.sim_inputs(p.effects, set, theta, ri, false) {
        Ok(si) => si,
        Err(e) => return Some(Err(failed(e))),
    };
    let device = runmodel::device(data.ds.device.kind);
    if let Err(e) = device.check_run(si.run) {
        return Some(Err(failed(e)));
    }
    let nominal = last_prediction(p, k, theta);
    let (_, sens) = match device.predict_with_sensitivities(
        &si.model,
        &si.params,
        si.run,
        si.pa0_pa,
        &wrt,
        nominal.as_ref(),
    )? {
        Ok(x) => x,
        Err(e) => return Some(Err(failed(e))),
    };
    let n_run: usize = layout.slots[k].iter().map(|s| s.rows.len()).sum();
    let mut out = Vec::with_capacity(cols.len());
    for w in which {
        let Some(w) = w else {
            out.push(vec![0.0; n_run]);
            continue;
        };
        let mut col = Vec::with_capacity(n_run);
        for slot in &layout.slots[k] {
            let Some(d) = sens[w].channels.get(slot.channel) else {
                return Some(Err(EvalError::Failed(format!(
                    "run `{}`: no sensitivity of `{}`",
                    run.id, slot.channel
                ))));
            };
            col.extend(slot.rows.iter().map(|&i| d[i] / slot.sigma));
        }
        out.push(col);
    }
    Some(Ok(out))
}

/// The Jacobian of [`DatasetProblem`] from forward sensitivities, runs in parallel; `None` as
/// soon as one run's device has none (the whole Jacobian then comes from finite differences).
fn sensitivity_jacobian(
    p: &DatasetProblem,
    theta: &[f64],
    cols: &[usize],
) -> Option<Result<Vec<Vec<f64>>, EvalError>> {
    let parts: Vec<Option<Result<Vec<Vec<f64>>, EvalError>>> = (0..p.layout.runs.len())
        .into_par_iter()
        .map(|k| run_jacobian(p, theta, cols, k))
        .collect();
    let mut columns = vec![Vec::with_capacity(p.layout.n); cols.len()];
    for part in parts {
        let part = match part? {
            Ok(x) => x,
            Err(e) => return Some(Err(e)),
        };
        for (col, rows) in columns.iter_mut().zip(part) {
            col.extend(rows);
        }
    }
    Some(Ok(columns))
}
