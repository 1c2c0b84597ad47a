//! The dataset as the diagnosis sees it: a thin owner of the one dataset problem
//! ([`ehva_model::datafit::problem`]: fitting copies of the runs, weights, which effects each
//! run can carry, the least-squares problem of any model on any subset of runs), with the LM
//! options of the diagnosis' fits.
//!
//! * **Weights**: per run and channel from the full-resolution data
//!   ([`ehva_model::datafit::data_weights`]: MAD of second differences, quantisation
//!   floor), fixed for every model compared, so costs are comparable.
//! * **Decimation**: a static run longer than `max_rows` is fitted on the rows that carry its
//!   Fisher information ([`Context::by_information`], [`ehva_model::datafit::decimate`]: the
//!   sensitivities of the weighted residuals to the free parameters at their start values,
//!   rows kept in sample order within a stated loss, with a floor of evenly spread rows), or
//!   on every `k`-th row (`k = ceil(rows / max_rows)`, [`Context::new`],
//!   [`ProblemOptions::diagnosis`]); lift traces are never decimated. Residual summaries are
//!   always computed on every row.
//! * **Initial chamber pressure** of lift traces: the mean of the samples at rest before the
//!   input moves (settled into the fitting copy's first row); models with `air_entrainment`
//!   also fit it per run ([`ProblemData::initial_pressure_specs`], nuisance parameters
//!   `pA0@run`), because soft oil at low pressure makes the opening sensitive to a few kPa of
//!   initial pressure.
//! * **Per-run effects**: `sensor_lag` on a static run needs `t_s`; a run without it carries
//!   the model without that effect (instead of refusing the whole dataset).
//!
//! [`Context`] dereferences to its [`ProblemData`], so `ctx.ds`, `ctx.base`, `ctx.weights`,
//! `ctx.run_ok`, `ctx.decimation`, `ctx.residuals(..)`, `ctx.params_at(..)`,
//! `ctx.predict_run(..)` and `ctx.initial_pressure_specs()` read it directly.

use std::collections::BTreeMap;
use std::ops::Deref;

use ehva_data::{Dataset, TestKind};
use ehva_estimate::{least_squares, FitError, FitOptions, FitResult, LmOptions, ParamSet};
use ehva_model::datafit::decimate::{self, InformationTarget, Selection};
use ehva_model::datafit::{data_weights, DatasetProblem, LayoutError, ProblemData, ProblemOptions};
use ehva_model::runmodel::Model;
use ehva_sim::EffectSet;
use nalgebra::DMatrix;
use rayon::prelude::*;

use crate::DiagnoseError;

pub use ehva_model::datafit::{Layout, Slot, INITIAL_PRESSURE};
/// Whether effect `e` can be simulated on `run` (the one rule of `ehva-model`).
pub use ehva_model::runmodel::effect_applies_to_run as applies_to_run;

/// The dataset prepared for diagnosis: the dataset problem and the LM options of its fits.
#[derive(Debug, Clone)]
pub struct Context<'a> {
    pub data: ProblemData<'a>,
    pub lm: LmOptions,
    /// Looser options of refits and held-out fits (decisions need the cost to ~1e-7).
    pub lm_quick: LmOptions,
    /// [`Context::lm_quick`] without plateau rounds, for held-out fits: each starts at an
    /// optimum of all the runs, on its plateaus, and only refines.
    pub lm_heldout: LmOptions,
    pub fit: FitOptions,
    /// Relative finite-difference step of the screening Jacobian.
    pub fd_rel: f64,
}

impl<'a> Deref for Context<'a> {
    type Target = ProblemData<'a>;

    fn deref(&self) -> &ProblemData<'a> {
        &self.data
    }
}

/// A model's least-squares problem on a layout (the one dataset problem).
pub type DiagProblem<'c> = DatasetProblem<'c>;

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
    /// The context with static runs longer than `max_rows` fitted on every `k`-th row.
    pub fn new(
        ds: &'a Dataset,
        base: Model,
        lm: LmOptions,
        fit: FitOptions,
        fd_rel: f64,
        max_rows: usize,
    ) -> Result<Self, DiagnoseError> {
        Self::with_options(
            ds,
            base,
            lm,
            fit,
            fd_rel,
            ProblemOptions::diagnosis(max_rows),
        )
    }

    fn with_options(
        ds: &'a Dataset,
        base: Model,
        lm: LmOptions,
        fit: FitOptions,
        fd_rel: f64,
        options: ProblemOptions,
    ) -> Result<Self, DiagnoseError> {
        let all: Vec<usize> = (0..ds.runs.len()).collect();
        let weights = data_weights(ds, &all, &BTreeMap::new())
            .map_err(|e| DiagnoseError::Input(e.to_string()))?;
        Ok(Context {
            data: ProblemData::new(ds, base, weights, options),
            lm_quick: quick(&lm),
            lm_heldout: LmOptions {
                plateau_rounds: false,
                ..quick(&lm)
            },
            lm,
            fit,
            fd_rel,
        })
    }

    /// The context with every static run longer than `target.max_rows` fitted on the rows
    /// that carry its information about the free parameters of `set` at their values
    /// ([`decimate::select_by_information`]; `effects` and the base model's on), measured against
    /// the information of every static run of the dataset at every row. The sensitivities are
    /// the model's own where it has them, else forward differences of the weighted residuals
    /// ([`Context::jacobian`]). When the
    /// residuals cannot be evaluated at the start values, the long runs fall back to every
    /// `k`-th row (named in the second value).
    pub fn by_information(
        ds: &'a Dataset,
        base: Model,
        lm: LmOptions,
        fit: FitOptions,
        fd_rel: f64,
        target: &InformationTarget,
        (effects, set): (EffectSet, &ParamSet),
    ) -> Result<(Self, Vec<String>), DiagnoseError> {
        let options = ProblemOptions::diagnosis_every_row();
        let mut ctx = Self::with_options(ds, base, lm, fit, fd_rel, options)?;
        let statics: Vec<usize> = (0..ds.runs.len())
            .filter(|&ri| ds.runs[ri].test != TestKind::LiftTrace)
            .collect();
        let long: Vec<usize> = (0..statics.len())
            .filter(|&k| ds.runs[statics[k]].table.n_rows() > target.max_rows)
            .collect();
        if long.is_empty() {
            return Ok((ctx, Vec::new()));
        }
        // the information is measured on a pool of every m-th row (each standing for m rows)
        let pool_rows = POOL_PER_MAX_ROWS * target.max_rows;
        let mut strides = vec![1; statics.len()];
        for &k in &long {
            let rows = ds.runs[statics[k]].table.n_rows();
            strides[k] = rows.div_ceil(pool_rows).max(1);
            if strides[k] > 1 {
                ctx.data
                    .keep_rows(statics[k], Selection::every_kth(rows, pool_rows));
            }
        }
        let layout = ctx.layout(&statics)?;
        let theta = set.free_values();
        let p = set.n_free();
        let sels: Vec<Selection> = match ctx.residuals(&layout, effects, set, &theta) {
            Ok(r0) => {
                let mut j = ctx.sensitivities(&layout, effects, set, &r0);
                for (k, &m) in strides.iter().enumerate() {
                    let end = layout.starts.get(k + 1).copied().unwrap_or(layout.n);
                    for i in layout.starts[k]..end {
                        j.row_mut(i).scale_mut((m as f64).sqrt());
                    }
                }
                // J^T J is symmetric: its column-major storage reads row-major alike
                let f = (j.transpose() * &j).as_slice().to_vec();
                let white = decimate::Whitening::new(&f, p);
                long.par_iter()
                    .map(|&k| {
                        let rows = ds.runs[statics[k]].table.n_rows();
                        let pool = ctx.fit_runs[statics[k]].table.n_rows();
                        let (row_of, jac) = run_sensitivities(&layout, k, &j);
                        let mut t = *target;
                        t.max_rows = target.max_rows.min(pool);
                        decimate::select_by_information(pool, &row_of, &jac, &white, &t)
                            .of_pool(strides[k], rows)
                    })
                    .collect()
            }
            Err(_) => long
                .iter()
                .map(|&k| Selection::every_kth(ds.runs[statics[k]].table.n_rows(), target.max_rows))
                .collect(),
        };
        let mut unstated = Vec::new();
        for (k, sel) in long.into_iter().zip(sels) {
            if sel.share.is_none() && sel.rank == 0 {
                unstated.push(ds.runs[statics[k]].id.clone());
            }
            ctx.data.keep_rows(statics[k], sel);
        }
        Ok((ctx, unstated))
    }

    /// The weighted residual sensitivities of `layout` at `set`'s values (`r0` the residuals
    /// there): the model's own forward sensitivities where the problem has them
    /// ([`ehva_estimate::Problem::jacobian`], external values), else forward differences in
    /// the internal coordinates ([`Context::jacobian`]). Decimation by information reads
    /// either alike (its whitening scales every parameter to unit information first).
    fn sensitivities(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
        r0: &[f64],
    ) -> DMatrix<f64> {
        let theta = set.free_values();
        let cols: Vec<usize> = (0..theta.len()).collect();
        let problem = self.data.problem(layout, effects, set);
        match ehva_estimate::problem::checked_jacobian(&problem, &theta, r0, &cols) {
            Some(Ok(m)) => m,
            _ => self.jacobian(layout, effects, set, r0),
        }
    }

    /// The residual layout of `runs` (dataset indices) on the fitting copies.
    pub fn layout(&self, runs: &[usize]) -> Result<Layout, DiagnoseError> {
        self.data.layout(runs).map_err(|e| {
            DiagnoseError::Input(match &e {
                LayoutError::NoChannel { run, .. } => {
                    format!("run `{run}`: no measured channel the model predicts")
                }
                LayoutError::NoWeight { run, channel }
                | LayoutError::BadSigma { run, channel, .. } => {
                    format!("run `{run}`/{channel}: no noise estimate")
                }
            })
        })
    }
}

/// Decimation by information measures each long run's information on every `m`-th row,
/// `m = ceil(rows / (POOL_PER_MAX_ROWS max_rows))`: the cost of the sensitivities stays that
/// of a few `max_rows`-row runs, while the pool stays several times denser than the rows kept.
pub const POOL_PER_MAX_ROWS: usize = 4;

/// Run `k` of `layout`'s rows of `j` (one per residual, row-major) and the run row of each.
fn run_sensitivities(layout: &Layout, k: usize, j: &DMatrix<f64>) -> (Vec<usize>, Vec<f64>) {
    let mut at = layout.starts[k];
    let (mut row_of, mut jac) = (Vec::new(), Vec::new());
    for slot in &layout.slots[k] {
        for &row in &slot.rows {
            row_of.push(row);
            jac.extend(j.row(at).iter());
            at += 1;
        }
    }
    (row_of, jac)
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

/// Total AR(1) effective sample size of `r` over the blocks of `layout` ([`Layout::n_eff`]).
pub fn n_eff(layout: &Layout, r: &[f64]) -> f64 {
    layout.n_eff(r)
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
        let problem = self.data.problem(layout, effects, set);
        let lf = least_squares(&problem, set, lm)?;
        let fitted = set.with_free_values(&lf.values);
        // the run's own residuals at its optimum (the same simulation as a fresh evaluation)
        let r = lf.residuals;
        Ok(Fitted {
            cost: r.iter().map(|x| x * x).sum(),
            set: fitted,
            r,
            converged: lf.converged,
            evaluations: lf.evaluations,
        })
    }

    /// The polish of a newly selected or reduced model: an LM run with the full tolerances
    /// from its refit, kept when it lowers the cost.
    pub fn polish(&self, layout: &Layout, effects: EffectSet, fitted: Fitted) -> Fitted {
        match self.local_fit_with(layout, effects, &fitted.set, &self.lm) {
            Ok(f) if f.cost < fitted.cost => f,
            _ => fitted,
        }
    }

    /// The estimation core's full fit (covariance, flags; profiles per the options).
    pub fn full_fit(
        &self,
        layout: &Layout,
        effects: EffectSet,
        set: &ParamSet,
    ) -> Result<FitResult, FitError> {
        let problem = self.data.problem(layout, effects, set);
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
                let f = self
                    .local_fit_with(&lt, effects, set, &self.lm_heldout)
                    .ok()?;
                let lj = self.layout(&[j]).ok()?;
                // the held-out run's own nuisance (initial pressure) is not fitted from it:
                // back to its rest mean
                let mut th = f.theta();
                let id = &self.ds.runs[j].id;
                for (k, sp) in f.set.free_specs().enumerate() {
                    if sp.symbol == INITIAL_PRESSURE && sp.group.as_deref() == Some(id.as_str()) {
                        if let Some(v) = self.initial_pressure(j) {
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
    use ehva_data::{DeviceKind, TestKind};
    use ehva_estimate::rng::Rng;
    use ehva_model::runmodel::device_params;

    /// A 3-way flow dataset of `runs` from the virtual stand (no effect, default sensors).
    fn three_way_dataset(
        truth: &ehva_sim::Params,
        runs: &[crate::stand::StaticRunSpec],
    ) -> Dataset {
        crate::stand::static_dataset(
            "unit",
            DeviceKind::ServovalveThreeWay,
            truth,
            EffectSet::NONE,
            crate::stand::KNOWN_3WAY,
            runs,
            &crate::stand::Sensors::default(),
            5,
        )
        .unwrap()
    }

    /// The diagnosis context of `ds` on the device's parameters, no effects.
    fn context_of(ds: &Dataset, fd_rel: f64, max_rows: usize) -> Context<'_> {
        let model = Model::new(
            device_params(ds, &ehva_sim::Params::default()).unwrap(),
            EffectSet::NONE,
        );
        Context::new(
            ds,
            model,
            LmOptions::default(),
            FitOptions::default(),
            fd_rel,
            max_rows,
        )
        .unwrap()
    }
    use ehva_sim::Effect;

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
        let ctx = context_of(&ds, 1e-4, 100);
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
        use crate::stand::{draw_3way, sweep, StaticRunSpec};
        use ehva_data::Edge3;
        let truth = draw_3way(&mut Rng::seed(5));
        let runs = [StaticRunSpec::voltage(
            "PA",
            TestKind::NoLoadFlow,
            4e6,
            sweep(-10.0, 10.0, 1000, true),
        )
        .with_edge(Edge3::PA)];
        let ds = three_way_dataset(&truth, &runs);
        let ctx = context_of(&ds, 1e-6, 300);
        assert_eq!(ctx.decimation[0], 4);
        assert_eq!(ctx.fit_runs[0].table.n_rows(), 250);
        assert_eq!(ctx.layout(&[0]).unwrap().n, 250);
        // sensor_lag cannot act on an untimed static run
        assert!(!ctx.run_ok[0].has(Effect::SensorLag));
        assert!(ctx.run_ok[0].has(Effect::Hysteresis));
        assert!(!ctx.run_ok[0].has(Effect::SeatCompliance));
    }

    #[test]
    fn long_static_runs_keep_their_informative_rows_in_order_with_a_stated_loss() {
        use crate::stand::{draw_3way, sweep, StaticRunSpec};
        use ehva_data::Edge3;
        use ehva_model::datafit::{free_symbols, param_set};
        use std::collections::BTreeSet;
        let truth = draw_3way(&mut Rng::seed(5));
        let runs = [
            StaticRunSpec::voltage(
                "PA",
                TestKind::NoLoadFlow,
                4e6,
                sweep(-10.0, 10.0, 3000, true),
            )
            .with_edge(Edge3::PA),
            StaticRunSpec::voltage(
                "short",
                TestKind::NoLoadFlow,
                4e6,
                sweep(-10.0, 10.0, 200, true),
            )
            .with_edge(Edge3::PA),
        ];
        let ds = three_way_dataset(&truth, &runs);
        let model = Model::new(
            device_params(&ds, &ehva_sim::Params::default()).unwrap(),
            EffectSet::NONE,
        );
        let free = free_symbols(&ds, None, EffectSet::NONE, &BTreeSet::new()).unwrap();
        let set = param_set(&model, &ds, &free, &[], &[0, 1], &BTreeMap::new()).unwrap();
        // sparser than the default, so that the rows by information show
        // (and a looser loss: kept rows at least every 6th cannot resolve the lap edge better)
        let target = InformationTarget {
            loss: 0.2,
            floor_rows: 60,
            info_rows: 150,
            ..InformationTarget::new(600)
        };
        let make = || {
            Context::by_information(
                &ds,
                model.clone(),
                LmOptions::default(),
                FitOptions::default(),
                1e-6,
                &target,
                (EffectSet::NONE, &set),
            )
            .unwrap()
        };
        let (ctx, unstated) = make();
        assert!(unstated.is_empty());
        // the short run keeps every row, unstated
        assert!(ctx.selections[1].is_none() && ctx.decimation[1] == 1);
        let sel = ctx.selections[0].clone().unwrap();
        assert_eq!(sel.rows, 3000);
        let kept = sel.kept.len();
        assert!(kept <= 600 && kept > 60, "{kept}");
        assert!(sel.rank >= 1 && sel.met, "{sel:?}");
        assert!(sel.loss().unwrap() <= target.loss);
        assert!(sel
            .kept
            .windows(2)
            .all(|w| w[0] < w[1] && w[1] - w[0] <= sel.max_gap));
        // the fitting copy holds the kept rows of the recorded run, in sample order
        let full = ds.runs[0].table.get("q_m3s").unwrap();
        let copy = ctx.fit_runs[0].table.get("q_m3s").unwrap();
        assert_eq!(copy.len(), kept);
        assert!(sel
            .kept
            .iter()
            .zip(copy)
            .all(|(&i, &v)| full[i].to_bits() == v.to_bits()));
        assert_eq!(ctx.layout(&[0]).unwrap().n, kept);
        assert_eq!(ctx.decimation[0], 3000usize.div_ceil(kept));
        // the rows crowd where the flow moves with the parameters (the lap at the null), not
        // evenly: the busiest tenth of the sweep holds over 1.5 times its share
        let tenth = (0..10)
            .map(|b| sel.kept.iter().filter(|&&i| i * 10 / 3000 == b).count())
            .max()
            .unwrap();
        assert!(tenth as f64 > 0.15 * kept as f64, "{tenth} of {kept}");
        // deterministic
        assert_eq!(make().0.selections, ctx.selections);
    }
}
