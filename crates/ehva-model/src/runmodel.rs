//! The bridge between datasets (`ehva-data`) and the physics (`ehva-sim`): which parameters a
//! run sees, how its columns drive the model, and which measured channels the model predicts.
//!
//! Parameter precedence, lowest first: the workbench defaults (`Params::default()`), the
//! caller's base set (a `--params`/`--fix` file), the dataset's `[device]` table (known
//! values), then per run: `spring_preload_N` (overrides `F_0`, MODEL.md section 5) and an
//! optional `[run.params]` table (`symbol = value`, for datasets whose runs differ in a
//! known parameter, e.g. the valve mass in `seed001-table2`).

use std::collections::BTreeMap;

use ehva_data::{Dataset, DeviceKind, InputKind, Run, TestKind};
use ehva_sim::drive::{LiftOutput, LiftRun, SimOptions};
use ehva_sim::statics::{self, StaticOutput, StaticRun, StaticTest, ValveKind};
use ehva_sim::{Effect, EffectSet, Input, Params, ServovalveModel, SimError};

mod conditions;
pub use conditions::{check_dataset, check_run};

// The device seam: one run model per device (or test family) beyond the single-acting drive
// and the static stands; each file owns its device's predictions.
mod double;
mod dynamic;
pub use dynamic::effect_acts as dynamic_effect_acts;
mod er;

/// Everything that defines a model apart from the data: parameters, switched-on effects, the
/// servovalve level and the integrator settings.
#[derive(Debug, Clone)]
pub struct Model {
    pub params: Params,
    pub effects: EffectSet,
    pub servovalve: ServovalveModel,
    pub sim: SimOptions,
}

impl Model {
    pub fn new(params: Params, effects: EffectSet) -> Self {
        Model {
            params,
            effects,
            servovalve: ServovalveModel::Reduced,
            sim: SimOptions::default(),
        }
    }
}

/// A run the model cannot be driven by, or a simulation that failed, naming the run.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("run `{run}`: {source}")]
    Sim { run: String, source: SimError },
    #[error("run `{run}`: {message}")]
    Run { run: String, message: String },
    #[error("dataset `{dataset}`, [device] `{symbol}`: {source}")]
    Device {
        dataset: String,
        symbol: String,
        source: SimError,
    },
}

impl ModelError {
    /// Whether the fault lies in the user's data or parameters (CLI exit code 2) rather than
    /// in a failed computation.
    pub fn is_bad_input(&self) -> bool {
        match self {
            ModelError::Sim { source, .. } => !matches!(source, SimError::Integration { .. }),
            _ => true,
        }
    }
}

/// `base` with the dataset's `[device]` parameters applied. Unknown symbols are refused.
pub fn device_params(ds: &Dataset, base: &Params) -> Result<Params, ModelError> {
    let mut p = base.clone();
    for (symbol, value) in &ds.device.params {
        p.set(symbol, *value).map_err(|source| ModelError::Device {
            dataset: ds.meta.name.clone(),
            symbol: symbol.clone(),
            source,
        })?;
    }
    Ok(p)
}

/// The per-run overrides of `[run.params]` (symbol = number), checked.
pub fn run_overrides(run: &Run) -> Result<BTreeMap<String, f64>, ModelError> {
    let mut out = BTreeMap::new();
    let Some(v) = run.extra.get("params") else {
        return Ok(out);
    };
    let bad = |message: String| ModelError::Run {
        run: run.id.clone(),
        message,
    };
    let table = v
        .as_table()
        .ok_or_else(|| bad("`params` must be a table of `symbol = value`".into()))?;
    for (k, v) in table {
        let x = v
            .as_float()
            .or_else(|| v.as_integer().map(|i| i as f64))
            .ok_or_else(|| bad(format!("[run.params] `{k}` is not a number")))?;
        if !Params::is_symbol(k) {
            return Err(bad(format!(
                "[run.params] `{k}` is not a MODEL.md section 5 symbol"
            )));
        }
        out.insert(k.clone(), x);
    }
    Ok(out)
}

/// The parameters run `run` sees: `p` with `spring_preload_N` and `[run.params]` applied.
pub fn run_params(p: &Params, run: &Run) -> Result<Params, ModelError> {
    let mut q = p.clone();
    if let Some(f0) = run.spring_preload_n() {
        q.F_0 = f0;
    }
    for (k, v) in run_overrides(run)? {
        q.set(&k, v).map_err(|source| ModelError::Sim {
            run: run.id.clone(),
            source,
        })?;
    }
    Ok(q)
}

/// A simulated run.
#[derive(Debug, Clone)]
pub enum Prediction {
    Lift(LiftOutput),
    Static(StaticOutput),
    /// Any other device or test: named channels at the run's rows, so that fitting and
    /// diagnosis compare them without knowing the device.
    Traces(Traces),
}

/// The generic prediction of the device seam: what a device's run model returns when neither
/// [`LiftOutput`] nor [`StaticOutput`] fits.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Traces {
    /// Simulated values at the run's rows, keyed by DATA.md column name (`q_m3s`,
    /// `amplitude_dB`, `phase_deg`, `pd_Pa`, ...).
    pub channels: BTreeMap<String, Vec<f64>>,
    /// Scalar results of the run (`f_3db_hz`, `step.q_m3s.max`, ...), for `metrics.json`.
    pub metrics: BTreeMap<String, f64>,
}

impl Prediction {
    /// The simulated values of a measured channel (`y_m`, `pA_Pa`, `q_m3s`, `pl_Pa`, `x_m`,
    /// `i_A`), one per row of the run.
    pub fn channel(&self, name: &str) -> Option<&[f64]> {
        match self {
            Prediction::Lift(o) => match name {
                "y_m" => Some(&o.y_m),
                "pA_Pa" => Some(&o.pa_pa),
                "pB_Pa" if !o.pb_pa.is_empty() => Some(&o.pb_pa),
                "x_m" => Some(&o.x_m),
                "i_A" => Some(&o.i_a),
                _ => None,
            },
            Prediction::Static(o) => match name {
                "q_m3s" => o.q_m3s.as_deref(),
                "pl_Pa" => o.pl_pa.as_deref(),
                _ => None,
            },
            Prediction::Traces(o) => o.channels.get(name).map(Vec::as_slice),
        }
    }
}

/// Channels a model may predict for a test, in the order they are written: the union over the
/// device kinds that perform the test (a device that does not predict one returns `None` for
/// it from [`Prediction::channel`], e.g. `pB_Pa` of the single-acting drive).
pub fn model_channels(test: TestKind) -> &'static [&'static str] {
    match test {
        TestKind::LiftTrace => &["y_m", "pA_Pa", "pB_Pa", "x_m", "i_A"],
        TestKind::BlockedLoadPressure => &["pl_Pa"],
        TestKind::StepResponse => &["q_m3s", "x_m", "pd_Pa", "p1L_Pa", "p1D_Pa"],
        TestKind::FrequencyResponse => &["amplitude_dB", "phase_deg"],
        TestKind::NoLoadFlow | TestKind::InternalLeakage | TestKind::PressureFlow => &["q_m3s"],
        // ER servovalve (MODEL.md 6, runmodel/er.rs)
        TestKind::ErPressureDrop => &["dp_Pa"],
        TestKind::FlowVsControlPressure | TestKind::FlowVsField => &["q_m3s"],
    }
}

/// Channels that are both measured in `run` and predicted by the model: what a fit compares.
/// For lift traces `x_m` and `i_A` count only when measured and not the driving input.
pub fn fitted_channels(run: &Run) -> Vec<&'static str> {
    let input = run.input().map(|(k, _)| k.column());
    model_channels(run.test)
        .iter()
        .copied()
        .filter(|c| Some(*c) != input)
        .filter(|c| {
            run.table
                .get(c)
                .is_some_and(|v| v.iter().any(|x| x.is_finite()))
        })
        .collect()
}

/// Whether effect `e` can act on a dataset of device kind `kind` (MODEL.md 4): the dynamic
/// table on valve drives (lift traces), the static table on servovalve stands.
/// This is the one rule; every command asks it.
pub fn effect_applies(e: Effect, kind: DeviceKind) -> bool {
    match kind {
        DeviceKind::ValveDrive => e.domain().dynamic(),
        // MODEL.md 3.4: the dynamic table except seat_compliance (not defined for this drive)
        DeviceKind::ValveDriveDouble => e.domain().dynamic() && e != Effect::SeatCompliance,
        // er_yield_stress is static but belongs to the ER valve (MODEL.md 6.4) alone
        DeviceKind::ServovalveThreeWay => e.domain().static_() && e != Effect::ErYieldStress,
        // MODEL.md 1.4.2: the servovalve-dynamics effects act on its dynamic tests
        DeviceKind::ServovalveFourWay => {
            (e.domain().static_() && e != Effect::ErYieldStress)
                || e.domain() == ehva_sim::Domain::Servo
        }
        DeviceKind::ServovalveEr => er::effect_applies(e),
    }
}

/// The table effect `e` belongs to, for messages about an effect that does not apply to a
/// dataset (for the effects of MODEL.md 4 on the other kind of device, its other table).
pub fn foreign_domain(e: Effect) -> &'static str {
    use ehva_sim::Domain;
    if er::effect_applies(e) {
        return "ER-valve (MODEL.md 6)";
    }
    match e.domain() {
        Domain::Dynamic => "dynamic",
        Domain::Static => "static",
        Domain::Servo => "servovalve-dynamics (MODEL.md 1.4.2)",
        Domain::Both => "valve-drive and servovalve",
    }
}

fn valve_kind(kind: DeviceKind) -> Option<ValveKind> {
    match kind {
        DeviceKind::ServovalveThreeWay => Some(ValveKind::ThreeWay),
        DeviceKind::ServovalveFourWay => Some(ValveKind::FourWay),
        DeviceKind::ValveDrive | DeviceKind::ValveDriveDouble | DeviceKind::ServovalveEr => None,
    }
}

/// Runs with fewer samples at rest than this start from their first `pA_Pa` sample.
const MIN_REST_SAMPLES: usize = 3;

/// The initial chamber pressure of a lift trace (MODEL.md 3.2, read as in docs/READINGS.md):
/// the mean of the finite `pA_Pa` samples before the input first moves (the valve at rest),
/// with how many were averaged; the first finite sample when fewer than 3 are at rest; `None`
/// without a `pA_Pa` column. One sample carries the sensor's full noise (+76 kPa on a
/// bench-lift run, held by the sealed chamber until the valve opens); the rest mean has a
/// fraction of it.
pub fn initial_chamber_pressure(run: &Run) -> Option<(f64, usize)> {
    initial_rest_mean(run, "pA_Pa")
}

/// [`initial_chamber_pressure`] of any pressure column (`pB_Pa` of the double-acting drive).
pub fn initial_rest_mean(run: &Run, column: &str) -> Option<(f64, usize)> {
    let pa = run.table.get(column)?;
    let rest = match run.input() {
        Some((_, u)) if !u.is_empty() => {
            let u0 = u[0];
            let span = u.iter().fold(0.0f64, |a, v| a.max((v - u0).abs()));
            u.iter()
                .position(|v| (v - u0).abs() > 1e-6 * span.max(f64::MIN_POSITIVE))
                .unwrap_or(u.len())
        }
        _ => 0,
    };
    let at_rest: Vec<f64> = pa[..rest.min(pa.len())]
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    if at_rest.len() >= MIN_REST_SAMPLES {
        return Some((
            at_rest.iter().sum::<f64>() / at_rest.len() as f64,
            at_rest.len(),
        ));
    }
    pa.iter().copied().find(|x| x.is_finite()).map(|v| (v, 1))
}

/// Simulates one run of a dataset of device kind `kind`. `p` are the run's parameters
/// ([`run_params`]).
pub fn predict(
    model: &Model,
    p: &Params,
    kind: DeviceKind,
    run: &Run,
) -> Result<Prediction, ModelError> {
    predict_from(model, p, kind, run, None)
}

/// [`predict`] with the initial chamber pressure of a lift trace given (`None`: from the
/// run, [`initial_chamber_pressure`]); a fit may estimate it per run.
pub fn predict_from(
    model: &Model,
    p: &Params,
    kind: DeviceKind,
    run: &Run,
    pa0_pa: Option<f64>,
) -> Result<Prediction, ModelError> {
    let bad = |message: String| ModelError::Run {
        run: run.id.clone(),
        message,
    };
    let sim_err = |source: SimError| ModelError::Sim {
        run: run.id.clone(),
        source,
    };
    // What the run must carry is decided in one place (conditions.rs), also used by
    // `validate`, `fit` and `diagnose` before they start.
    check_run(kind, run)?;
    match (kind, run.test) {
        (DeviceKind::ValveDriveDouble, _) => return double::predict(model, p, run, pa0_pa),
        (DeviceKind::ServovalveEr, _) => return er::predict(model, p, run),
        (_, TestKind::StepResponse | TestKind::FrequencyResponse) => {
            return dynamic::predict(model, p, kind, run)
        }
        // MODEL.md 1.4: the flapper-nozzle valve's static stands at its rest state
        _ if model.servovalve == ServovalveModel::FlapperNozzle
            && run.test != TestKind::LiftTrace =>
        {
            return dynamic::predict(model, p, kind, run)
        }
        _ => {}
    }
    // DATA.md requires the supply for every test but pressure_flow; there the physics still
    // needs it (the absolute pressure level of leaking edges), so it is required here too.
    let supply = run
        .supply_pressure_pa()
        .ok_or_else(|| bad("the model needs `supply_pressure_Pa` for this run".into()))?;
    let tank = run.tank_pressure_pa().unwrap_or(0.0);
    if run.test == TestKind::LiftTrace {
        let li = LiftInputs::new(run, supply, tank)?;
        // MODEL.md 3.2 initial state: p_A from the run's samples at rest where it has them.
        let pa0 = pa0_pa
            .or_else(|| initial_chamber_pressure(run).map(|(v, _)| v))
            .unwrap_or(0.0);
        let out = ehva_sim::drive::simulate_lift(p, model.effects, &li.run(pa0), &li.opts(model))
            .map_err(sim_err)?;
        return Ok(Prediction::Lift(out));
    }
    let valve =
        valve_kind(kind).ok_or_else(|| bad(format!("test `{}` needs a servovalve", run.test)))?;
    let test = match run.test {
        TestKind::NoLoadFlow => StaticTest::NoLoadFlow {
            edge: match valve {
                ValveKind::ThreeWay => Some(match run.edge {
                    Some(ehva_data::Edge3::PA) => statics::Edge3::PA,
                    Some(ehva_data::Edge3::AT) => statics::Edge3::AT,
                    None => return Err(bad("a 3-way no_load_flow run needs `edge`".into())),
                }),
                ValveKind::FourWay => None,
            },
        },
        TestKind::BlockedLoadPressure => StaticTest::BlockedLoadPressure,
        TestKind::InternalLeakage => StaticTest::InternalLeakage,
        TestKind::PressureFlow => StaticTest::PressureFlow,
        // dispatched above, or refused by the reader (`DeviceKind::supports`)
        other => {
            return Err(bad(format!(
                "test `{other}` cannot be run on a {kind} (supported: {})",
                kind.supported_tests()
            )))
        }
    };
    let fixed;
    let input = if run.test == TestKind::PressureFlow {
        let (ik, v) = run
            .fixed_input()
            .ok_or_else(|| bad("a pressure_flow run needs `input_A` or `input_V`".into()))?;
        fixed = [v];
        match ik {
            InputKind::Voltage => Input::Voltage(&fixed),
            InputKind::Current => Input::Current(&fixed),
        }
    } else {
        let (ik, u) = run
            .input()
            .ok_or_else(|| bad("no input column (`u_V` or `i_A`)".into()))?;
        match ik {
            InputKind::Voltage => Input::Voltage(u),
            InputKind::Current => Input::Current(u),
        }
    };
    let sr = StaticRun {
        valve,
        test,
        supply_pressure_pa: supply,
        tank_pressure_pa: tank,
        input,
        dp_pa: run.table.get("dp_Pa"),
        t_s: run.t_s(),
    };
    // the servovalve-dynamics effects (MODEL.md 1.4.2) are at their nulls on a static stand
    let mut effects = model.effects;
    effects.remove(Effect::SpoolFriction);
    effects.remove(Effect::FlapperNullBias);
    let out = statics::simulate_static(p, model.servovalve, effects, &sr).map_err(sim_err)?;
    Ok(Prediction::Static(out))
}

/// The columns and conditions that drive a lift trace (MODEL.md 3), shared by the single- and
/// the double-acting drive: times, input, supply, tank, spring preload and the cylinder
/// pressure (gaps read as 0).
pub(crate) struct LiftInputs<'a> {
    pub t_s: &'a [f64],
    pub input: Input<'a>,
    pub supply_pa: f64,
    tank_pa: f64,
    spring_preload_n: Option<f64>,
    pcyl: Option<Vec<f64>>,
}

impl<'a> LiftInputs<'a> {
    pub fn new(run: &'a Run, supply_pa: f64, tank_pa: f64) -> Result<Self, ModelError> {
        let bad = |message: String| ModelError::Run {
            run: run.id.clone(),
            message,
        };
        let t_s = run
            .t_s()
            .ok_or_else(|| bad("a lift trace needs a `t_s` column".into()))?;
        let (ik, u) = run
            .input()
            .ok_or_else(|| bad("no input column (`u_V` or `i_A`)".into()))?;
        let input = match ik {
            InputKind::Voltage => Input::Voltage(u),
            InputKind::Current => Input::Current(u),
        };
        let pcyl: Option<Vec<f64>> = run.table.get("pcyl_Pa").map(|v| {
            v.iter()
                .map(|x| if x.is_finite() { *x } else { 0.0 })
                .collect()
        });
        Ok(LiftInputs {
            t_s,
            input,
            supply_pa,
            tank_pa,
            spring_preload_n: run.spring_preload_n(),
            pcyl,
        })
    }

    /// The simulator's run with initial chamber pressure `pa0_pa`.
    pub fn run(&self, pa0_pa: f64) -> LiftRun<'_> {
        LiftRun {
            t_s: self.t_s,
            input: self.input,
            supply_pressure_pa: self.supply_pa,
            tank_pressure_pa: self.tank_pa,
            spring_preload_n: self.spring_preload_n,
            pcyl_pa: self.pcyl.as_deref(),
            pa0_pa,
        }
    }

    /// The model's integrator settings with its servovalve level.
    pub fn opts(&self, model: &Model) -> SimOptions {
        let mut opts = model.sim;
        opts.servovalve = model.servovalve;
        opts
    }
}

/// Simulates every run of `ds` in parallel, in run order. `model.params` are the resolved
/// parameters of the dataset (defaults, `[device]`, files: see [`device_params`]); the per-run
/// overrides are applied here. `tick` is called once per finished run (progress).
pub fn predict_dataset_with(
    model: &Model,
    ds: &Dataset,
    tick: &(dyn Fn() + Sync),
) -> Result<Vec<Prediction>, ModelError> {
    use rayon::prelude::*;
    ds.runs
        .par_iter()
        .map(|run| {
            let rp = run_params(&model.params, run)?;
            let r = predict(model, &rp, ds.device.kind, run);
            tick();
            r
        })
        .collect()
}

/// [`predict_dataset_with`] without progress.
pub fn predict_dataset(model: &Model, ds: &Dataset) -> Result<Vec<Prediction>, ModelError> {
    predict_dataset_with(model, ds, &|| {})
}

#[cfg(test)]
mod tests {
    use super::*;
    use ehva_data::Table;

    fn lift(u: Vec<f64>, pa: Vec<f64>) -> Run {
        let n = u.len();
        Run {
            id: "r".into(),
            test: TestKind::LiftTrace,
            file: None,
            edge: None,
            conditions: BTreeMap::new(),
            extra: BTreeMap::new(),
            command: None,
            table: Table::new()
                .with("t_s", (0..n).map(|k| k as f64 * 5e-5).collect())
                .with("u_V", u)
                .with("pA_Pa", pa),
        }
    }

    #[test]
    fn initial_pressure_is_the_rest_mean_not_a_noisy_first_sample() {
        // four samples at rest (the first a large noise draw, one missing), then the input moves
        let run = lift(
            vec![0.0, 0.0, 0.0, 0.0, 10.0, 10.0],
            vec![1.8e5, 1.0e5, f64::NAN, 1.1e5, 5e6, 9e6],
        );
        let (v, n) = initial_chamber_pressure(&run).unwrap();
        assert_eq!(n, 3);
        assert!((v - 1.3e5).abs() < 1e-6, "{v}");
        // the input moves at once: the first finite sample
        let run = lift(vec![0.0, 10.0, 10.0], vec![f64::NAN, 2e5, 3e5]);
        assert_eq!(initial_chamber_pressure(&run), Some((2e5, 1)));
        // no chamber pressure recorded
        let mut run = lift(vec![0.0; 4], vec![1.0; 4]);
        run.table.columns.retain(|c| c.name != "pA_Pa");
        assert_eq!(initial_chamber_pressure(&run), None);
    }
}
