//! The dataset as the diagnosis sees it: fitting copies of the runs, weights, which effects
//! each run can carry, and the least-squares problem of any model (effects + free parameters)
//! on any subset of runs.
//!
//! * **Weights**: per run and channel from the full-resolution data
//!   ([`ehva_model::datafit::data_weights`]: MAD of second differences, quantisation
//!   floor), fixed for every model compared, so costs are comparable.
//! * **Decimation**: a static run longer than `max_rows` is fitted on every `k`-th row
//!   (`k = ceil(rows / max_rows)`), the rows taken as the run's own sequence (hysteresis and
//!   sensor lag follow the subsampled order; both are rate-independent or slow against the
//!   sweep). Lift traces are never decimated (their input steps would smear). Residual
//!   summaries are always computed on every row.
//! * **Initial chamber pressure** of lift traces: the mean of the samples at rest before the
//!   input moves ([`settle_initial_pressure`]); models with `air_entrainment` also fit it per
//!   run ([`Context::initial_pressure_specs`], nuisance parameters `pA0@run`), because soft
//!   oil at low pressure makes the opening sensitive to a few kPa of initial pressure.
//! * **Per-run effects**: `sensor_lag` on a static run needs `t_s`; a run without it carries
//!   the model without that effect (instead of refusing the whole dataset).

use std::collections::BTreeMap;
use std::ops::Range;

use ehva_data::{Column, Dataset, DeviceKind, Run, Table, TestKind};
use ehva_estimate::{
    effective_sample_size, lag1_autocorrelation, least_squares, Block, EvalError, FitError,
    FitOptions, FitResult, LmOptions, ParamSet, ParamSpec, Problem,
};
use ehva_model::datafit::{data_weights, Weights};
use ehva_model::runmodel::{
    self, fitted_channels, predict_from, run_params, Model, ModelError, Prediction,
};
use ehva_sim::{Effect, EffectSet, Params, ServovalveModel};
use nalgebra::DMatrix;
use rayon::prelude::*;

use crate::DiagnoseError;

/// Whether effect `e` can be simulated on `run` of a `kind` dataset with `servovalve`.
pub fn applies_to_run(e: Effect, run: &Run, kind: DeviceKind, servovalve: ServovalveModel) -> bool {
    if !runmodel::effect_applies(e, kind) {
        return false;
    }
    if servovalve == ServovalveModel::TwoStage
        && matches!(e, Effect::FlowForce | Effect::SpoolFlowForce)
    {
        return false;
    }
    // MODEL.md 1.4.2: on the dynamic servovalve tests only some effects act (the rest are at
    // their nulls there), and the servovalve-dynamics effects act on nothing else
    if matches!(
        run.test,
        TestKind::StepResponse | TestKind::FrequencyResponse
    ) {
        return runmodel::dynamic_effect_acts(e, servovalve, run.test);
    }
    if e.domain() == ehva_sim::Domain::Servo {
        return false;
    }
    if e == Effect::SensorLag && run.test != TestKind::LiftTrace && run.t_s().is_none() {
        return false;
    }
    true
}

/// One run's channel in a residual vector.
#[derive(Debug, Clone)]
pub struct Slot {
    pub channel: &'static str,
    pub rows: Vec<usize>,
    pub y: Vec<f64>,
    pub sigma: f64,
}

/// The residual layout of a set of runs: which rows of which channels, where.
#[derive(Debug, Clone)]
pub struct Layout {
    pub runs: Vec<usize>,
    pub slots: Vec<Vec<Slot>>,
    pub starts: Vec<usize>,
    pub n: usize,
    pub blocks: Vec<Block>,
}

/// The dataset prepared for diagnosis.
pub struct Context<'a> {
    pub ds: &'a Dataset,
    /// Fitting copies of the runs (decimated static runs), in dataset order.
    pub fit_runs: Vec<Run>,
    /// Decimation factor per run (1 = every row).
    pub decimation: Vec<usize>,
    /// Base model: defaults, `[device]`, `--fix`; effects = the known ones.
    pub base: Model,
    pub weights: Weights,
    /// Effects each run can carry.
    pub run_ok: Vec<EffectSet>,
    /// Lift runs: samples at rest before the input moves (averaged for the initial pressure).
    pub rest_rows: Vec<usize>,
    pub lm: LmOptions,
    /// Looser options of refits and held-out fits (decisions need the cost to ~1e-7).
    pub lm_quick: LmOptions,
    pub fit: FitOptions,
    /// Relative finite-difference step of the screening Jacobian.
    pub fd_rel: f64,
}

fn decimate(run: &Run, k: usize) -> Run {
    if k <= 1 {
        return run.clone();
    }
    let mut out = run.clone();
    let cols = run
        .table
        .columns
        .iter()
        .map(|c| {
            let mut nc = Column::new(
                c.name.clone(),
                c.values.iter().step_by(k).copied().collect(),
            );
            nc.source_name = c.source_name.clone();
            nc
        })
        .collect();
    out.table = Table { columns: cols };
    out
}

/// Symbol of the per-run initial chamber pressure nuisance parameter (`pA0@run`).
pub const INITIAL_PRESSURE: &str = "pA0";

/// The initial chamber pressure of a lift run's simulation, written into the first row of the
/// fitting copy ([`runmodel::initial_chamber_pressure`]: the rest mean), so that the first
/// row, the nuisance start and the held-out reset all read it there. Returns the number of
/// samples averaged (0 without `pA_Pa`).
fn settle_initial_pressure(run: &mut Run) -> usize {
    let Some((v, n)) = runmodel::initial_chamber_pressure(run) else {
        return 0;
    };
    if let Some(col) = run.table.columns.iter_mut().find(|c| c.name == "pA_Pa") {
        if n > 1 {
            col.values[0] = v;
        }
    }
    n
}

/// LM options of refits and held-out fits: relative cost and step tolerances of 1e-7 (the
/// decisions compare costs to ~0.1 on tens of thousands of residuals), at most 50
/// iterations.
fn quick(lm: &LmOptions) -> LmOptions {
    let mut q = lm.clone();
    q.ftol = q.ftol.max(1e-7);
    q.xtol = q.xtol.max(1e-7);
    q.max_iterations = q.max_iterations.min(50);
    q
}

impl<'a> Context<'a> {
    pub fn new(
        ds: &'a Dataset,
        base: Model,
        lm: LmOptions,
        fit: FitOptions,
        fd_rel: f64,
        max_rows: usize,
    ) -> Result<Self, DiagnoseError> {
        let all: Vec<usize> = (0..ds.runs.len()).collect();
        let weights = data_weights(ds, &all, &BTreeMap::new())
            .map_err(|e| DiagnoseError::Input(e.to_string()))?;
        let mut fit_runs = Vec::new();
        let mut decimation = Vec::new();
        let mut run_ok = Vec::new();
        let mut rest_rows = Vec::new();
        for run in &ds.runs {
            let rows = run.table.n_rows();
            let k = if run.test == TestKind::LiftTrace || rows <= max_rows {
                1
            } else {
                rows.div_ceil(max_rows)
            };
            let mut fr = decimate(run, k);
            rest_rows.push(if run.test == TestKind::LiftTrace {
                settle_initial_pressure(&mut fr)
            } else {
                0
            });
            fit_runs.push(fr);
            decimation.push(k);
            run_ok.push(
                Effect::ALL
                    .into_iter()
                    .filter(|e| applies_to_run(*e, run, ds.device.kind, base.servovalve))
                    .collect(),
            );
        }
        Ok(Context {
            ds,
            fit_runs,
            decimation,
            base,
            weights,
            run_ok,
            rest_rows,
            lm_quick: quick(&lm),
            lm,
            fit,
            fd_rel,
        })
    }

    /// The residual layout of `runs` (dataset indices) on the fitting copies.
    pub fn layout(&self, runs: &[usize]) -> Result<Layout, DiagnoseError> {
        let mut slots = Vec::new();
        let mut starts = Vec::new();
        let mut blocks = Vec::new();
        let mut n = 0;
        for &ri in runs {
            let run = &self.fit_runs[ri];
            let mut ss = Vec::new();
            starts.push(n);
            let chans = fitted_channels(run);
            if chans.is_empty() {
                return Err(DiagnoseError::Input(format!(
                    "run `{}`: no measured channel the model predicts",
                    run.id
                )));
            }
            // the recorded data (the fitting copy of a lift run carries the settled initial
            // pressure in its first row, for the simulation only)
            let data = if self.decimation[ri] == 1 {
                &self.ds.runs[ri]
            } else {
                run
            };
            for ch in chans {
                let col = data.table.get(ch).expect("fitted channel is measured");
                let rows: Vec<usize> = (0..col.len()).filter(|&i| col[i].is_finite()).collect();
                let sigma = self
                    .weights
                    .get(&run.id, ch)
                    .map(|w| w.sigma)
                    .filter(|s| s.is_finite() && *s > 0.0)
                    .ok_or_else(|| {
                        DiagnoseError::Input(format!("run `{}`/{ch}: no noise estimate", run.id))
                    })?;
                let range: Range<usize> = n..n + rows.len();
                n += rows.len();
                if !range.is_empty() {
                    blocks.push(Block {
                        name: format!("{}/{ch}", run.id),
                        range,
                    });
                }
                ss.push(Slot {
                    channel: ch,
                    y: rows.iter().map(|&i| col[i]).collect(),
                    rows,
                    sigma,
                });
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

    /// The effects run `ri` carries for a model with `effects` (plus the known ones).
    pub fn run_effects(&self, effects: EffectSet, ri: usize) -> EffectSet {
        let mut e = self.base.effects;
        for x in effects.iter() {
            e.insert(x);
        }
        e.iter().filter(|x| self.run_ok[ri].has(*x)).collect()
    }

    /// The parameters run `ri` sees at the free values `theta` of `set`: the base, the free
    /// values, then the run's own settings (`spring_preload_N`, `[run.params]`).
    pub fn params_at(
        &self,
        set: &ParamSet,
        theta: &[f64],
        ri: usize,
    ) -> Result<Params, ModelError> {
        let run = &self.ds.runs[ri];
        let sim = |source| ModelError::Sim {
            run: run.id.clone(),
            source,
        };
        let mut p = self.base.params.clone();
        for (spec, &v) in set.free_specs().zip(theta) {
            if spec.symbol == INITIAL_PRESSURE {
                continue;
            }
            p.set(&spec.symbol, v).map_err(sim)?;
        }
        run_params(&p, run)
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
            let Some(pa) = run.table.get("pA_Pa") else {
                continue;
            };
            let sigma = self.weights.get(&run.id, "pA_Pa").map_or(3e4, |w| w.sigma);
            let n_rest = self.rest_rows[ri].max(1) as f64;
            let half = (5.0 * sigma / n_rest.sqrt()).max(1e3);
            let v = pa[0];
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
        // the fitting copy when it holds every row (it carries the settled initial pressure)
        let run = if full && self.decimation[ri] > 1 {
            &self.ds.runs[ri]
        } else {
            &self.fit_runs[ri]
        };
        let p = self.params_at(set, theta, ri)?;
        let mut m = self.base.clone();
        m.effects = self.run_effects(effects, ri);
        let pa0 = set
            .free_specs()
            .zip(theta)
            .find(|(s, _)| {
                s.symbol == INITIAL_PRESSURE && s.group.as_deref() == Some(run.id.as_str())
            })
            .map(|(_, v)| *v);
        // the nuisance, else the settled first row of the fitting copy
        let pa0 = pa0.or_else(|| {
            run.table
                .get("pA_Pa")
                .and_then(|v| v.iter().copied().find(|x| x.is_finite()))
        });
        predict_from(&m, &p, self.ds.device.kind, run, pa0)
    }

    /// Weighted residuals of `layout` at `theta`.
    pub fn residuals(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
        theta: &[f64],
    ) -> Result<Vec<f64>, EvalError> {
        let parts: Vec<Result<Vec<f64>, EvalError>> = (0..layout.runs.len())
            .into_par_iter()
            .map(|k| {
                let ri = layout.runs[k];
                let pred = self
                    .predict_run(effects, set, theta, ri, false)
                    .map_err(|e| EvalError::Failed(e.to_string()))?;
                let mut out = Vec::new();
                for s in &layout.slots[k] {
                    let m = pred.channel(s.channel).ok_or_else(|| {
                        EvalError::Failed(format!("the model does not predict `{}`", s.channel))
                    })?;
                    out.extend(s.rows.iter().zip(&s.y).map(|(&i, y)| (m[i] - y) / s.sigma));
                }
                Ok(out)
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
}

/// A model's least-squares problem on a layout.
pub struct DiagProblem<'c, 'a> {
    pub ctx: &'c Context<'a>,
    pub layout: &'c Layout,
    pub effects: EffectSet,
    pub set: &'c ParamSet,
}

impl Problem for DiagProblem<'_, '_> {
    fn n_residuals(&self) -> usize {
        self.layout.n
    }

    fn residuals(&self, theta: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        let r = self
            .ctx
            .residuals(self.layout, self.effects, self.set, theta)?;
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
}

/// A model fitted on a layout (no uncertainty).
#[derive(Debug, Clone)]
pub struct Fitted {
    /// The parameter set with the free values at the estimate.
    pub set: ParamSet,
    pub cost: f64,
    pub r: Vec<f64>,
    pub converged: bool,
    pub evaluations: usize,
}

impl Fitted {
    pub fn theta(&self) -> Vec<f64> {
        self.set.free_values()
    }
}

/// Total AR(1) effective sample size of `r` over the blocks of `layout`.
pub fn n_eff(layout: &Layout, r: &[f64]) -> f64 {
    let mut covered = 0;
    let mut total = 0.0;
    for b in &layout.blocks {
        let x = &r[b.range.clone()];
        covered += x.len();
        total += effective_sample_size(x.len(), lag1_autocorrelation(x));
    }
    total + (r.len() - covered) as f64
}

impl Context<'_> {
    /// One bounded LM run from `set`'s values (the quick options of refits).
    pub fn local_fit(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
    ) -> Result<Fitted, FitError> {
        self.local_fit_with(layout, effects, set, &self.lm_quick)
    }

    /// One bounded LM run from `set`'s values with the given options.
    pub fn local_fit_with(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
        lm: &LmOptions,
    ) -> Result<Fitted, FitError> {
        let problem = DiagProblem {
            ctx: self,
            layout,
            effects,
            set,
        };
        let lf = least_squares(&problem, set, lm)?;
        let fitted = set.with_free_values(&lf.values);
        let r = self
            .residuals(layout, effects, &fitted, &lf.values)
            .map_err(FitError::JacobianAtOptimum)?;
        Ok(Fitted {
            cost: r.iter().map(|x| x * x).sum(),
            set: fitted,
            r,
            converged: lf.converged,
            evaluations: lf.evaluations,
        })
    }

    /// The estimation core's full fit (covariance, flags; profiles per the options).
    pub fn full_fit(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
    ) -> Result<FitResult, FitError> {
        let problem = DiagProblem {
            ctx: self,
            layout,
            effects,
            set,
        };
        ehva_estimate::fit(&problem, set, &self.fit)
    }

    /// Forward-difference Jacobian of the weighted residuals in the internal coordinates
    /// (`ln v` for log parameters) at `set`'s values; `r0` the residuals there. Steps point
    /// into the box. Columns that cannot be evaluated are zero.
    pub fn jacobian(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
        r0: &[f64],
    ) -> DMatrix<f64> {
        let theta = set.free_values();
        let z = set.to_internal(&theta);
        let (lo, hi) = set.internal_bounds();
        let specs: Vec<_> = set.free_specs().cloned().collect();
        let cols: Vec<Vec<f64>> = (0..z.len())
            .into_par_iter()
            .map(|j| {
                let log = specs[j].scale == ehva_estimate::Scale::Log;
                let width = hi[j] - lo[j];
                let mut h = if log {
                    self.fd_rel
                } else {
                    let typ = if width.is_finite() { 1e-3 * width } else { 0.0 };
                    self.fd_rel * z[j].abs().max(typ).max(f64::MIN_POSITIVE)
                };
                if z[j] + h > hi[j] {
                    h = -h;
                }
                let mut zz = z.clone();
                zz[j] += h;
                let h = zz[j] - z[j];
                let th = set.to_external(&zz);
                match self.residuals(layout, effects, set, &th) {
                    Ok(r) => r.iter().zip(r0).map(|(a, b)| (a - b) / h).collect(),
                    Err(_) => vec![0.0; r0.len()],
                }
            })
            .collect();
        DMatrix::from_fn(r0.len(), z.len(), |i, j| cols[j][i])
    }
}

/// One run predicted by the model fitted without it.
#[derive(Debug, Clone)]
pub struct HeldOutRun {
    /// Dataset index.
    pub run: usize,
    /// Weighted SSR on its fitting rows.
    pub ssr: f64,
    pub n: usize,
    pub n_eff: f64,
    /// The free values fitted without it.
    pub theta: Vec<f64>,
}

/// Held-out (leave-one-run-out) predictions of one model.
#[derive(Debug, Clone)]
pub struct HeldOut {
    pub runs: Vec<HeldOutRun>,
    pub ssr: f64,
    pub n: usize,
    /// Effective sample size of the held-out residuals.
    pub n_eff: f64,
}

impl Context<'_> {
    /// Leave-one-run-out: for each run, refit `set` (warm start from its values) on the other
    /// runs and predict the left-out one. `None` with fewer than two runs or when a fit or a
    /// prediction fails.
    pub fn held_out(&self, effects: EffectSet, set: &ParamSet) -> Option<HeldOut> {
        let nr = self.ds.runs.len();
        if nr < 2 {
            return None;
        }
        let per: Vec<Option<HeldOutRun>> = (0..nr)
            .into_par_iter()
            .map(|j| {
                let train: Vec<usize> = (0..nr).filter(|&i| i != j).collect();
                let lt = self.layout(&train).ok()?;
                let f = self.local_fit(&lt, effects, set).ok()?;
                let lj = self.layout(&[j]).ok()?;
                // the held-out run's own nuisance (initial pressure) is not fitted from it:
                // back to its rest mean
                let mut th = f.theta();
                let id = &self.ds.runs[j].id;
                for (k, sp) in f.set.free_specs().enumerate() {
                    if sp.symbol == INITIAL_PRESSURE && sp.group.as_deref() == Some(id.as_str()) {
                        if let Some(v) = self.fit_runs[j].table.get("pA_Pa").map(|c| c[0]) {
                            th[k] = v;
                        }
                    }
                }
                let r = self.residuals(&lj, effects, &f.set, &th).ok()?;
                Some(HeldOutRun {
                    run: j,
                    ssr: r.iter().map(|x| x * x).sum(),
                    n: r.len(),
                    n_eff: n_eff(&lj, &r),
                    theta: th,
                })
            })
            .collect();
        let runs: Vec<HeldOutRun> = per.into_iter().collect::<Option<_>>()?;
        Some(HeldOut {
            ssr: runs.iter().map(|r| r.ssr).sum(),
            n: runs.iter().map(|r| r.n).sum(),
            n_eff: runs.iter().map(|r| r.n_eff).sum(),
            runs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stand::{draw_drive, lift_dataset, LiftDesign, Sensors, KNOWN_DRIVE};
    use ehva_estimate::rng::Rng;
    use ehva_model::runmodel::device_params;

    #[test]
    fn lift_runs_start_from_the_rest_mean_and_carry_initial_pressure_nuisances() {
        let truth = draw_drive(&mut Rng::seed(4));
        let design = LiftDesign {
            runs: vec![(10e6, -10.0), (6e6, -1.2)],
            duration_s: 0.02,
            ..LiftDesign::default()
        };
        let ds = lift_dataset(
            "unit",
            &truth,
            EffectSet::NONE,
            KNOWN_DRIVE,
            &design.runs(),
            &Sensors::default(),
            4,
        )
        .unwrap();
        let model = Model::new(
            device_params(&ds, &ehva_sim::Params::default()).unwrap(),
            EffectSet::NONE,
        );
        let ctx = Context::new(
            &ds,
            model,
            LmOptions::default(),
            FitOptions::default(),
            1e-4,
            100,
        )
        .unwrap();
        for (ri, run) in ds.runs.iter().enumerate() {
            // 2 ms at rest at 20 kHz: 40 samples averaged into the simulation's first row
            assert_eq!(ctx.rest_rows[ri], 40);
            let pa = run.table.get("pA_Pa").unwrap();
            let mean = pa[..40].iter().sum::<f64>() / 40.0;
            assert_eq!(ctx.fit_runs[ri].table.get("pA_Pa").unwrap()[0], mean);
            assert_eq!(ctx.fit_runs[ri].table.get("pA_Pa").unwrap()[1], pa[1]);
            // lift traces are never decimated
            assert_eq!(ctx.decimation[ri], 1);
        }
        let specs = ctx.initial_pressure_specs();
        assert_eq!(specs.len(), 2);
        assert_eq!(specs[0].key(), format!("pA0@{}", ds.runs[0].id));
        assert!(specs[0].upper - specs[0].lower >= 2e3);
        // the layout compares with the recorded data, not the settled value
        let lay = ctx.layout(&[0]).unwrap();
        let y_pa = &lay.slots[0]
            .iter()
            .find(|s| s.channel == "pA_Pa")
            .unwrap()
            .y;
        assert_eq!(y_pa[0], ds.runs[0].table.get("pA_Pa").unwrap()[0]);
    }

    #[test]
    fn long_static_runs_are_decimated_for_fitting_only() {
        use crate::stand::{draw_3way, static_dataset, sweep, StaticRunSpec, KNOWN_3WAY};
        use ehva_data::Edge3;
        let truth = draw_3way(&mut Rng::seed(5));
        let runs = [StaticRunSpec::voltage(
            "PA",
            TestKind::NoLoadFlow,
            4e6,
            sweep(-10.0, 10.0, 1000, true),
        )
        .with_edge(Edge3::PA)];
        let ds = static_dataset(
            "unit",
            DeviceKind::ServovalveThreeWay,
            &truth,
            EffectSet::NONE,
            KNOWN_3WAY,
            &runs,
            &crate::stand::Sensors::default(),
            5,
        )
        .unwrap();
        let model = Model::new(
            device_params(&ds, &ehva_sim::Params::default()).unwrap(),
            EffectSet::NONE,
        );
        let ctx = Context::new(
            &ds,
            model,
            LmOptions::default(),
            FitOptions::default(),
            1e-6,
            300,
        )
        .unwrap();
        assert_eq!(ctx.decimation[0], 4);
        assert_eq!(ctx.fit_runs[0].table.n_rows(), 250);
        assert_eq!(ctx.layout(&[0]).unwrap().n, 250);
        // sensor_lag cannot act on an untimed static run
        assert!(!ctx.run_ok[0].has(Effect::SensorLag));
        assert!(ctx.run_ok[0].has(Effect::Hysteresis));
        assert!(!ctx.run_ok[0].has(Effect::SeatCompliance));
    }
}
