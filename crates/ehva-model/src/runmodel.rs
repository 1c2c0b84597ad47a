//! The bridge between datasets (`ehva-data`) and the physics (`ehva-sim`): which parameters a
//! run sees, how its columns drive the model, and which measured channels the model predicts.
//!
//! Parameter precedence, lowest first: the workbench defaults (`Params::default()`), the
//! caller's base set (a `--params`/`--fix` file), the dataset's `[device]` table (known
//! values), then per run: `spring_preload_N` (overrides `F_0`, MODEL.md section 5) and an
//! optional `[run.params]` table (`symbol = value`, for datasets whose runs differ in a
//! known parameter, e.g. the valve mass in `seed001-table2`).
//!
//! The device seam ([`Device`], `runmodel/device.rs`): each device kind is one value behind one
//! trait, in its own file, found by one registry ([`device`]). The free functions here
//! ([`predict_from`], [`check_run`], [`effect_applies`], [`model_channels`], ...) are what the
//! other crates call; they ask the registry, so a new device changes none of them.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use ehva_data::{Dataset, DeviceKind, InputKind, Run, TestKind};
use ehva_sim::drive::{LiftOutput, LiftRun, SimOptions};
use ehva_sim::statics::StaticOutput;
use ehva_sim::{Effect, EffectSet, Input, Params, ServovalveModel, SimError};

mod conditions;
pub use conditions::{check_dataset, check_run};

mod device;
pub use device::{device, devices, Device, Sensitivity, Wrt};

// The devices, one file each (see `device.rs`).
mod double;
mod dynamic;
pub use dynamic::effect_acts as dynamic_effect_acts;
mod er;
mod single;
mod stand;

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
/// devices that perform the test ([`Device::channels`]), each device's order kept (a device
/// that does not predict one returns `None` for it from [`Prediction::channel`], e.g. `pB_Pa`
/// of the single-acting drive).
pub fn model_channels(test: TestKind) -> &'static [&'static str] {
    static UNION: OnceLock<Vec<Vec<&'static str>>> = OnceLock::new();
    let union = UNION.get_or_init(|| {
        TestKind::ALL
            .into_iter()
            .map(|t| channel_union(devices().map(|d| d.channels(t))))
            .collect()
    });
    let k = TestKind::ALL
        .iter()
        .position(|&t| t == test)
        .expect("TestKind::ALL lists every test");
    &union[k]
}

/// The union of channel lists, in order: a channel one list adds goes right after its
/// predecessor in that list (at the front when it has none).
fn channel_union<'a>(lists: impl Iterator<Item = &'a [&'static str]>) -> Vec<&'static str> {
    let mut out: Vec<&'static str> = Vec::new();
    for list in lists {
        for (i, &c) in list.iter().enumerate() {
            if out.contains(&c) {
                continue;
            }
            let at = match i {
                0 => 0,
                _ => out
                    .iter()
                    .position(|&o| o == list[i - 1])
                    .map_or(0, |k| k + 1),
            };
            out.insert(at, c);
        }
    }
    out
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
/// table on valve drives (lift traces), the static table on servovalve stands, each device's
/// own rule ([`Device::effect_applies`]). This is the one rule; every command asks it.
pub fn effect_applies(e: Effect, kind: DeviceKind) -> bool {
    device(kind).effect_applies(e)
}

/// Whether effect `e` can be simulated on `run` of a `kind` dataset with servovalve model
/// `servovalve`: [`effect_applies`] to the dataset, and not at its null on this run. The
/// two-stage model (MODEL.md 1.3) has no flow-force terms; on the dynamic servovalve tests only
/// some effects act ([`dynamic_effect_acts`], MODEL.md 1.4.2), and the servovalve-dynamics
/// effects act on nothing else; `sensor_lag` needs the run's times (`t_s`) off a lift trace.
pub fn effect_applies_to_run(
    e: Effect,
    run: &Run,
    kind: DeviceKind,
    servovalve: ServovalveModel,
) -> bool {
    if !effect_applies(e, kind) {
        return false;
    }
    if carried_by_servovalve(e, servovalve) {
        return false;
    }
    // the spool servovalve's dynamic tests (MODEL.md 1.4.2); the ER valve's sine test is its
    // own law's, and carries the ER effects like its static tests
    if kind != DeviceKind::ServovalveEr
        && matches!(
            run.test,
            TestKind::StepResponse | TestKind::FrequencyResponse
        )
    {
        return dynamic_effect_acts(e, servovalve, run.test);
    }
    if e.domain() == ehva_sim::Domain::Servo {
        return false;
    }
    if e == Effect::SensorLag && run.test != TestKind::LiftTrace && run.t_s().is_none() {
        return false;
    }
    true
}

/// Whether servovalve model `servovalve` carries effect `e` itself, so that it is not an
/// extension there: the two-stage model (MODEL.md 1.3) holds its flow-force stiffness.
pub fn carried_by_servovalve(e: Effect, servovalve: ServovalveModel) -> bool {
    servovalve == ServovalveModel::TwoStage
        && matches!(e, Effect::FlowForce | Effect::SpoolFlowForce)
}

/// The table effect `e` belongs to, for messages about an effect that does not apply to a
/// dataset: a device's own table ([`Device::own_table`]), else its MODEL.md 4 table (for the
/// effects of one kind of device, the other's).
pub fn foreign_domain(e: Effect) -> &'static str {
    use ehva_sim::Domain;
    if let Some(table) = devices().find_map(|d| d.own_table(e)) {
        return table;
    }
    match e.domain() {
        Domain::Dynamic => "dynamic",
        Domain::Static => "static",
        Domain::Servo => "servovalve-dynamics (MODEL.md 1.4.2)",
        Domain::Both => "valve-drive and servovalve",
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
/// run, [`initial_chamber_pressure`]); a fit may estimate it per run. The run's device
/// ([`device`]) checks and simulates it.
pub fn predict_from(
    model: &Model,
    p: &Params,
    kind: DeviceKind,
    run: &Run,
    pa0_pa: Option<f64>,
) -> Result<Prediction, ModelError> {
    let d = device(kind);
    // What the run must carry is decided in one place (the device's `check_run`), also used
    // by `validate`, `fit` and `diagnose` before they start.
    d.check_run(run)?;
    d.predict(model, p, run, pa0_pa)
}

/// A driving column (or a fixed input) as the simulator's input.
pub(crate) fn as_input(kind: InputKind, values: &[f64]) -> Input<'_> {
    match kind {
        InputKind::Voltage => Input::Voltage(values),
        InputKind::Current => Input::Current(values),
    }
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
    /// The inputs of a lift trace run of a `kind` drive (any other test is refused); the
    /// supply pressure is required, the tank's defaults to 0.
    pub fn of_run(kind: DeviceKind, run: &'a Run) -> Result<Self, ModelError> {
        if run.test != TestKind::LiftTrace {
            return Err(device::unsupported(kind, run));
        }
        let supply = run.supply_pressure_pa().ok_or_else(|| ModelError::Run {
            run: run.id.clone(),
            message: "the model needs `supply_pressure_Pa` for this run".into(),
        })?;
        Self::new(run, supply, run.tank_pressure_pa().unwrap_or(0.0))
    }

    fn new(run: &'a Run, supply_pa: f64, tank_pa: f64) -> Result<Self, ModelError> {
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
        let input = as_input(ik, u);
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
    fn model_channels_are_the_union_over_the_devices_in_each_device_s_order() {
        // the table this union replaced (one list per test, kept by hand)
        let table = |test: TestKind| -> &'static [&'static str] {
            match test {
                TestKind::LiftTrace => &["y_m", "pA_Pa", "pB_Pa", "x_m", "i_A"],
                TestKind::BlockedLoadPressure => &["pl_Pa"],
                TestKind::StepResponse => &["q_m3s", "x_m", "pd_Pa", "p1L_Pa", "p1D_Pa"],
                TestKind::FrequencyResponse => &["amplitude_dB", "phase_deg"],
                TestKind::NoLoadFlow | TestKind::InternalLeakage | TestKind::PressureFlow => {
                    &["q_m3s"]
                }
                TestKind::ErPressureDrop => &["dp_Pa"],
                TestKind::FlowVsControlPressure | TestKind::FlowVsField => &["q_m3s"],
            }
        };
        for test in TestKind::ALL {
            assert_eq!(model_channels(test), table(test), "{test}");
        }
        let lists: [&[&str]; 3] = [&["a", "c"], &["b", "c", "d"], &["a", "e", "c"]];
        assert_eq!(channel_union(lists.into_iter()), ["b", "a", "e", "c", "d"]);
    }

    #[test]
    fn effect_rules_per_device() {
        use ehva_sim::Domain;
        // the rule per kind as it stood before the seam
        let rule = |e: Effect, kind: DeviceKind| match kind {
            DeviceKind::ValveDrive => e.domain().dynamic(),
            DeviceKind::ValveDriveDouble => e.domain().dynamic() && e != Effect::SeatCompliance,
            DeviceKind::ServovalveThreeWay => e.domain().static_() && e != Effect::ErYieldStress,
            DeviceKind::ServovalveFourWay => {
                (e.domain().static_() && e != Effect::ErYieldStress) || e.domain() == Domain::Servo
            }
            DeviceKind::ServovalveEr => e == Effect::ErYieldStress,
        };
        for kind in DeviceKind::ALL {
            for e in Effect::ALL {
                assert_eq!(effect_applies(e, kind), rule(e, kind), "{e} {kind}");
            }
        }
        assert_eq!(
            foreign_domain(Effect::ErYieldStress),
            "ER-valve (MODEL.md 6)"
        );
        assert_eq!(
            foreign_domain(Effect::SpoolFriction),
            "servovalve-dynamics (MODEL.md 1.4.2)"
        );
        assert_eq!(foreign_domain(Effect::FlowForce), "static");
    }

    #[test]
    fn the_er_sine_test_carries_the_yield_stress_like_the_static_ones() {
        let mut run = lift(vec![0.0; 3], vec![1e5; 3]);
        let er = DeviceKind::ServovalveEr;
        let reduced = ServovalveModel::Reduced;
        for test in [TestKind::ErPressureDrop, TestKind::FrequencyResponse] {
            run.test = test;
            assert!(
                effect_applies_to_run(Effect::ErYieldStress, &run, er, reduced),
                "{test}"
            );
            assert!(
                !effect_applies_to_run(Effect::Hysteresis, &run, er, reduced),
                "{test}"
            );
        }
    }

    #[test]
    fn effects_that_act_on_a_run() {
        let lift_run = lift(vec![0.0; 3], vec![1e5; 3]);
        let (drive, four) = (DeviceKind::ValveDrive, DeviceKind::ServovalveFourWay);
        let reduced = ServovalveModel::Reduced;
        assert!(effect_applies_to_run(
            Effect::SensorLag,
            &lift_run,
            drive,
            reduced
        ));
        assert!(!effect_applies_to_run(
            Effect::FlowForce,
            &lift_run,
            drive,
            reduced
        ));
        let mut flow = Run::new(
            "nlf",
            TestKind::NoLoadFlow,
            Table::new()
                .with("i_A", vec![0.0, 0.01])
                .with("q_m3s", vec![0.0; 2]),
        );
        assert!(effect_applies_to_run(
            Effect::FlowForce,
            &flow,
            four,
            reduced
        ));
        // the two-stage model has no flow-force terms
        let two = ServovalveModel::TwoStage;
        assert!(!effect_applies_to_run(Effect::FlowForce, &flow, four, two));
        // sensor_lag off a lift trace needs times; servovalve dynamics act on dynamic tests only
        assert!(!effect_applies_to_run(
            Effect::SensorLag,
            &flow,
            four,
            reduced
        ));
        assert!(!effect_applies_to_run(
            Effect::SpoolFriction,
            &flow,
            four,
            two
        ));
        flow.table = flow.table.with("t_s", vec![0.0, 1.0]);
        assert!(effect_applies_to_run(
            Effect::SensorLag,
            &flow,
            four,
            reduced
        ));
        flow.test = TestKind::StepResponse;
        assert!(effect_applies_to_run(
            Effect::SpoolFriction,
            &flow,
            four,
            two
        ));
        assert!(!effect_applies_to_run(
            Effect::FlowForce,
            &flow,
            four,
            reduced
        ));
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
