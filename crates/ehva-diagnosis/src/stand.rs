//! The project's virtual stand: datasets generated from the physics with a known truth and
//! realistic sensor noise, for testing that diagnosis finds what is hidden.
//!
//! The truth (parameters and switched-on effects) drives `ehva-sim` through the same bridge a
//! fit uses ([`ehva_model::runmodel::predict`], integrator at `rtol = 1e-8`); the measured
//! channels get Gaussian noise and, for the lift, the quantisation of a sensor that reads whole
//! micrometres. The dataset that comes out names nothing of the truth: `[device]` holds only
//! the parameters a bench would know (the `known` list), `synthetic = true`, and name, title
//! and source are neutral. Noise defaults ([`Sensors::default`]) are those of the bundled
//! `bench-*` datasets (second-difference estimates): lift 3 um with 1 um resolution, chamber
//! pressure 30 kPa, flow 2e-7 m^3/s (0.012 L/min), load pressure 30 kPa.

use ehva_data::{Dataset, Device, DeviceKind, Edge3, Meta, Run, Table, TestKind};
use ehva_estimate::rng::Rng;
use ehva_model::runmodel::{predict, predict_from, run_params, Model, ModelError, Prediction};
use ehva_sim::{EffectSet, Params};

/// Sensor noise of the stand (standard deviations, SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensors {
    pub lift_sigma_m: f64,
    /// Lift sensor resolution (values are rounded to it); 0 = continuous.
    pub lift_step_m: f64,
    pub pressure_sigma_pa: f64,
    /// Whether the lift stand records the chamber pressure `pA_Pa`.
    pub record_pressure: bool,
    pub flow_sigma_m3s: f64,
    pub load_pressure_sigma_pa: f64,
}

impl Default for Sensors {
    fn default() -> Self {
        Sensors {
            lift_sigma_m: 3e-6,
            lift_step_m: 1e-6,
            pressure_sigma_pa: 3e4,
            record_pressure: true,
            flow_sigma_m3s: 2e-7,
            load_pressure_sigma_pa: 3e4,
        }
    }
}

/// One rectangular-command lift run: 0 V, then `u_open_v` from `t_open_s`, then `u_close_v`
/// from `t_close_s`, sampled at `rate_hz` for `duration_s`.
#[derive(Debug, Clone, PartialEq)]
pub struct LiftRunSpec {
    pub id: String,
    pub supply_pa: f64,
    pub preload_n: f64,
    pub t_open_s: f64,
    pub u_open_v: f64,
    pub t_close_s: f64,
    pub u_close_v: f64,
    pub duration_s: f64,
    pub rate_hz: f64,
}

impl LiftRunSpec {
    /// A run of the bench-lift kind: open at 2 ms with +10 V, close at `t_close_s`.
    pub fn new(id: &str, supply_pa: f64, u_close_v: f64, t_close_s: f64, duration_s: f64) -> Self {
        LiftRunSpec {
            id: id.to_string(),
            supply_pa,
            preload_n: 210.0,
            t_open_s: 0.002,
            u_open_v: 10.0,
            t_close_s,
            u_close_v,
            duration_s,
            rate_hz: 20_000.0,
        }
    }
}

/// One static run: the test, its conditions and the input per row.
#[derive(Debug, Clone, PartialEq)]
pub struct StaticRunSpec {
    pub id: String,
    pub test: TestKind,
    /// 3-way no-load flow only.
    pub edge: Option<Edge3>,
    pub supply_pa: f64,
    /// `i_A` per row (`None`: `u_V` per row in `input_v`).
    pub input_a: Option<Vec<f64>>,
    pub input_v: Option<Vec<f64>>,
    /// Sample times (needed for `sensor_lag`).
    pub t_s: Option<Vec<f64>>,
    /// `pressure_flow`: the valve drop per row, and the fixed input current.
    pub dp_pa: Option<Vec<f64>>,
    pub fixed_input_a: Option<f64>,
}

impl StaticRunSpec {
    /// A run driven by the current `i_a` per row.
    pub fn current(id: &str, test: TestKind, supply_pa: f64, i_a: Vec<f64>) -> Self {
        StaticRunSpec {
            id: id.to_string(),
            test,
            edge: None,
            supply_pa,
            input_a: Some(i_a),
            input_v: None,
            t_s: None,
            dp_pa: None,
            fixed_input_a: None,
        }
    }

    /// A run driven by the voltage `u_v` per row.
    pub fn voltage(id: &str, test: TestKind, supply_pa: f64, u_v: Vec<f64>) -> Self {
        StaticRunSpec {
            input_a: None,
            input_v: Some(u_v),
            ..StaticRunSpec::current(id, test, supply_pa, Vec::new())
        }
    }

    pub fn with_edge(mut self, edge: Edge3) -> Self {
        self.edge = Some(edge);
        self
    }

    /// Sample times for a sweep of `period_s` (rows evenly spaced over it).
    pub fn timed(mut self, period_s: f64) -> Self {
        let n = self.rows();
        self.t_s = Some((0..n).map(|k| k as f64 * period_s / n as f64).collect());
        self
    }

    fn rows(&self) -> usize {
        self.input_a
            .as_ref()
            .or(self.input_v.as_ref())
            .or(self.dp_pa.as_ref())
            .map_or(0, |v| v.len())
    }
}

/// A sweep of `n` points from `lo` to `hi`, and back to `lo` when `up_and_down` (then `n` is
/// the total, split evenly between the two branches).
pub fn sweep(lo: f64, hi: f64, n: usize, up_and_down: bool) -> Vec<f64> {
    if !up_and_down {
        return (0..n)
            .map(|k| lo + (hi - lo) * k as f64 / (n.max(2) - 1) as f64)
            .collect();
    }
    let half = n / 2;
    let up = sweep(lo, hi, half, false);
    let mut out = up.clone();
    out.extend(up.iter().rev().skip(1).copied());
    out.push(lo);
    out.truncate(n);
    out
}

fn neutral_meta(name: &str, kind: &str, seed: u64) -> Meta {
    let mut meta = Meta::new(name);
    meta.title = Some(format!("Virtual stand recordings ({kind})"));
    meta.source = Some(format!(
        "ehva virtual stand (ehva-diagnosis::stand), noise seed {seed}"
    ));
    meta.synthetic = true;
    meta
}

fn device(kind: DeviceKind, truth: &Params, known: &[&str]) -> Device {
    let mut d = Device::new(kind);
    for s in known {
        if let Some(v) = truth.get(s) {
            d.params.insert((*s).to_string(), v);
        }
    }
    d
}

fn quantise(v: f64, step: f64) -> f64 {
    if step > 0.0 {
        (v / step).round() * step
    } else {
        v
    }
}

fn truth_model(truth: &Params, effects: EffectSet) -> Model {
    let mut m = Model::new(truth.clone(), effects);
    m.sim.rtol = 1e-8;
    m
}

/// Lift traces from the truth: `t_s`, `u_V`, `y_m` (noisy, quantised) and, when recorded,
/// `pA_Pa` (noisy).
/// `known` lists the symbols written to `[device]`.
pub fn lift_dataset(
    name: &str,
    truth: &Params,
    effects: EffectSet,
    known: &[&str],
    runs: &[LiftRunSpec],
    sensors: &Sensors,
    seed: u64,
) -> Result<Dataset, ModelError> {
    let mut rng = Rng::seed(seed);
    let model = truth_model(truth, effects);
    let mut out = Vec::new();
    for spec in runs {
        let n = (spec.duration_s * spec.rate_hz).round() as usize + 1;
        let t: Vec<f64> = (0..n).map(|k| k as f64 / spec.rate_hz).collect();
        let u: Vec<f64> = t
            .iter()
            .map(|&t| {
                if t < spec.t_open_s {
                    0.0
                } else if t < spec.t_close_s {
                    spec.u_open_v
                } else {
                    spec.u_close_v
                }
            })
            .collect();
        let mut run = Run::new(spec.id.clone(), TestKind::LiftTrace, Table::new());
        run.conditions
            .insert("supply_pressure_Pa".into(), spec.supply_pa);
        run.conditions.insert("tank_pressure_Pa".into(), 0.0);
        run.conditions
            .insert("spring_preload_N".into(), spec.preload_n);
        let p = run_params(truth, &run)?;
        // the bench rests before the trigger: start from the chamber's rest pressure (a 50 ms
        // pre-roll at 0 V from tank pressure; 0 unless leakage feeds the closed chamber)
        let pre_t: Vec<f64> = (0..=500).map(|k| k as f64 * 1e-4).collect();
        run.table = Table::new()
            .with("t_s", pre_t.clone())
            .with("u_V", vec![0.0; pre_t.len()]);
        let Prediction::Lift(pre) =
            predict_from(&model, &p, DeviceKind::ValveDrive, &run, Some(0.0))?
        else {
            unreachable!("a lift run predicts a lift")
        };
        let pa_rest = *pre.pa_pa.last().expect("pre-roll rows");
        run.table = Table::new().with("t_s", t).with("u_V", u);
        let Prediction::Lift(o) =
            predict_from(&model, &p, DeviceKind::ValveDrive, &run, Some(pa_rest))?
        else {
            unreachable!("a lift run predicts a lift")
        };
        let y: Vec<f64> = o
            .y_m
            .iter()
            .map(|v| quantise(v + sensors.lift_sigma_m * rng.normal(), sensors.lift_step_m))
            .collect();
        let pa: Vec<f64> = o
            .pa_pa
            .iter()
            .map(|v| v + sensors.pressure_sigma_pa * rng.normal())
            .collect();
        run.table = run.table.with("y_m", y);
        if sensors.record_pressure {
            run.table = run.table.with("pA_Pa", pa);
        }
        out.push(run);
    }
    Ok(Dataset {
        meta: neutral_meta(name, "lift traces", seed),
        device: device(DeviceKind::ValveDrive, truth, known),
        runs: out,
    })
}

/// Static runs from the truth on a `kind` servovalve: the input column, optional `t_s` and
/// `dp_Pa`, and the measured `q_m3s` or `pl_Pa` with noise.
#[allow(clippy::too_many_arguments)]
pub fn static_dataset(
    name: &str,
    kind: DeviceKind,
    truth: &Params,
    effects: EffectSet,
    known: &[&str],
    runs: &[StaticRunSpec],
    sensors: &Sensors,
    seed: u64,
) -> Result<Dataset, ModelError> {
    let mut rng = Rng::seed(seed);
    let model = truth_model(truth, effects);
    let mut out = Vec::new();
    for spec in runs {
        let mut table = Table::new();
        if let Some(t) = &spec.t_s {
            table = table.with("t_s", t.clone());
        }
        if let Some(i) = &spec.input_a {
            table = table.with("i_A", i.clone());
        }
        if let Some(u) = &spec.input_v {
            table = table.with("u_V", u.clone());
        }
        if let Some(dp) = &spec.dp_pa {
            table = table.with("dp_Pa", dp.clone());
        }
        let mut run = Run::new(spec.id.clone(), spec.test, table);
        run.edge = spec.edge;
        run.conditions
            .insert("supply_pressure_Pa".into(), spec.supply_pa);
        run.conditions.insert("tank_pressure_Pa".into(), 0.0);
        if let Some(i) = spec.fixed_input_a {
            run.conditions.insert("input_A".into(), i);
        }
        let p = run_params(truth, &run)?;
        let pred = predict(&model, &p, kind, &run)?;
        let (col, sigma) = if spec.test == TestKind::BlockedLoadPressure {
            ("pl_Pa", sensors.load_pressure_sigma_pa)
        } else {
            ("q_m3s", sensors.flow_sigma_m3s)
        };
        let clean = pred.channel(col).expect("static channel").to_vec();
        let noisy: Vec<f64> = clean.iter().map(|v| v + sigma * rng.normal()).collect();
        run.table = run.table.with(col, noisy);
        out.push(run);
    }
    Ok(Dataset {
        meta: neutral_meta(name, "static stand", seed),
        device: device(kind, truth, known),
        runs: out,
    })
}

/// `[device]` symbols a 3-way flow bench knows (datasheet, bench settings): everything but
/// the flow bench's unknowns `x0S`, `x0T`, `K_QS`, `K_QT`.
pub const KNOWN_3WAY: &[&str] = &["R", "k_x", "i_0", "x_max", "d_s", "mu", "rho"];
/// `[device]` symbols of a 4-way bench: everything but laps and edge coefficients.
pub const KNOWN_4WAY: &[&str] = &["R", "k_x", "i_0", "x_max", "d_s", "mu", "rho"];
/// `[device]` symbols of the lift stand: everything but the drive unknowns `C`, `F_t`, `k_v`,
/// `E`, `V0` (the servovalve characterised on the flow bench, masses, spring, piston measured).
pub const KNOWN_DRIVE: &[&str] = &[
    "R", "L", "k_x", "i_0", "x_max", "w_v", "z_v", "K_QS", "K_QT", "x0S", "x0T", "A", "y_pmax",
    "m_p", "m_v", "k", "D_vs", "d_s", "mu", "rho", "C_v", "F_tv", "p_min",
];

fn log_uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    (rng.range(lo.ln(), hi.ln())).exp()
}

/// A 3-way servovalve drawn from realistic ranges: overlaps 15-40 um (inlet) and 8-25 um
/// (return), flow coefficients 4.5e-4 .. 7.5e-4, spool gain 2.5-3.2 mm/A (so the travel
/// saturates between 7.8 and 10 V).
pub fn draw_3way(rng: &mut Rng) -> Params {
    Params {
        x0S: rng.range(15e-6, 40e-6),
        x0T: rng.range(8e-6, 25e-6),
        K_QS: rng.range(4.5e-4, 7.5e-4),
        K_QT: rng.range(4.5e-4, 7.5e-4),
        k_x: rng.range(2.5e-3, 3.2e-3),
        ..Params::default()
    }
}

/// A 4-way servovalve: overlaps 2-10 um, coefficients 4.5e-4 .. 7.5e-4.
pub fn draw_4way(rng: &mut Rng) -> Params {
    let mut p = Params::default();
    for s in ["x_PA", "x_AT", "x_PB", "x_BT"] {
        p.set(s, rng.range(2e-6, 10e-6)).expect("symbol");
    }
    for s in ["K_PA", "K_AT", "K_PB", "K_BT"] {
        p.set(s, rng.range(4.5e-4, 7.5e-4)).expect("symbol");
    }
    p
}

/// Drive unknowns from realistic ranges around the nominal drive: `C` 10-40 N s/m, `F_t`
/// 2-12 N, `k_v` 1-3e-12 m^3/(s Pa), `E` 1.1-1.7 GPa, `V0` 5-10 cm^3.
pub fn draw_drive(rng: &mut Rng) -> Params {
    Params {
        C: rng.range(10.0, 40.0),
        F_t: rng.range(2.0, 12.0),
        k_v: log_uniform(rng, 1e-12, 3e-12),
        E: rng.range(1.1e9, 1.7e9),
        V0: rng.range(5e-6, 10e-6),
        ..Params::default()
    }
}

/// A 3-way flow-bench experiment: no-load flow of both edges at `pressures`, input swept
/// -10 .. +10 V and back in `points` rows; optionally one timed copy of every run per sweep
/// period (`t_s`, for sensor lag) and blocked-port leakage runs.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowDesign {
    pub pressures: Vec<f64>,
    pub points: usize,
    pub up_and_down: bool,
    /// Sweep periods [s]; empty = untimed runs.
    pub periods: Vec<f64>,
    /// Supply pressures of 3-way internal-leakage runs (input -2 .. +2 V and back).
    pub leakage_pressures: Vec<f64>,
}

impl Default for FlowDesign {
    fn default() -> Self {
        FlowDesign {
            pressures: vec![2e6, 4e6, 6e6],
            points: 200,
            up_and_down: true,
            periods: Vec::new(),
            leakage_pressures: Vec::new(),
        }
    }
}

impl FlowDesign {
    pub fn runs(&self) -> Vec<StaticRunSpec> {
        let mut out = Vec::new();
        let u = sweep(-10.0, 10.0, self.points, self.up_and_down);
        let periods: Vec<Option<f64>> = if self.periods.is_empty() {
            vec![None]
        } else {
            self.periods.iter().map(|p| Some(*p)).collect()
        };
        for per in &periods {
            let tag = per
                .map(|p| format!("_{:.0}ms", p * 1e3))
                .unwrap_or_default();
            for &ps in &self.pressures {
                for edge in [Edge3::PA, Edge3::AT] {
                    let id = format!("{}_{:.0}MPa{tag}", edge.as_str(), ps / 1e6);
                    let mut r = StaticRunSpec::voltage(&id, TestKind::NoLoadFlow, ps, u.clone())
                        .with_edge(edge);
                    if let Some(p) = per {
                        r = r.timed(*p);
                    }
                    out.push(r);
                }
            }
            for &ps in &self.leakage_pressures {
                let id = format!("leak_{:.0}MPa{tag}", ps / 1e6);
                let mut r = StaticRunSpec::voltage(
                    &id,
                    TestKind::InternalLeakage,
                    ps,
                    sweep(-2.0, 2.0, self.points, self.up_and_down),
                );
                if let Some(p) = per {
                    r = r.timed(*p);
                }
                out.push(r);
            }
        }
        out
    }
}

/// A 4-way static experiment: no-load flow at `flow_pressure` (current swept +-`rated` and
/// back), blocked-load pressure (optional) and internal leakage at each of `pressures`
/// (current swept +-`null_span` and back), `points` rows each.
#[derive(Debug, Clone, PartialEq)]
pub struct ValveDesign {
    pub flow_pressure: f64,
    pub pressures: Vec<f64>,
    /// Include the blocked-load pressure runs (a valve without clearance leakage has no
    /// defined pressure gain: leave them out for such a truth).
    pub blocked_load: bool,
    pub rated_a: f64,
    pub null_span_a: f64,
    pub points: usize,
}

impl Default for ValveDesign {
    fn default() -> Self {
        ValveDesign {
            flow_pressure: 7e6,
            pressures: vec![7e6, 14e6],
            blocked_load: true,
            rated_a: 0.1,
            null_span_a: 0.01,
            points: 200,
        }
    }
}

impl ValveDesign {
    pub fn runs(&self) -> Vec<StaticRunSpec> {
        let mut out = vec![StaticRunSpec::current(
            "flow",
            TestKind::NoLoadFlow,
            self.flow_pressure,
            sweep(-self.rated_a, self.rated_a, self.points, true),
        )];
        for &ps in &self.pressures {
            let s = sweep(-self.null_span_a, self.null_span_a, self.points, true);
            if self.blocked_load {
                out.push(StaticRunSpec::current(
                    &format!("pgain_{:.0}MPa", ps / 1e6),
                    TestKind::BlockedLoadPressure,
                    ps,
                    s.clone(),
                ));
            }
            out.push(StaticRunSpec::current(
                &format!("leak_{:.0}MPa", ps / 1e6),
                TestKind::InternalLeakage,
                ps,
                s,
            ));
        }
        out
    }
}

/// A lift experiment: `(supply, closing voltage)` per run, opening at 2 ms with +10 V, closing
/// command at `t_close_s`, `duration_s` at `rate_hz`.
#[derive(Debug, Clone, PartialEq)]
pub struct LiftDesign {
    pub runs: Vec<(f64, f64)>,
    pub t_close_s: f64,
    pub duration_s: f64,
    pub rate_hz: f64,
}

impl Default for LiftDesign {
    /// Mode B (full return, -10 V) at 10 MPa and mode A (return opened by the overlap,
    /// -1.2 V) at 6 and 10 MPa: 40 ms at 20 kHz.
    fn default() -> Self {
        LiftDesign {
            runs: vec![(10e6, -10.0), (6e6, -1.2), (10e6, -1.2)],
            t_close_s: 0.012,
            duration_s: 0.04,
            rate_hz: 20_000.0,
        }
    }
}

impl LiftDesign {
    pub fn runs(&self) -> Vec<LiftRunSpec> {
        self.runs
            .iter()
            .enumerate()
            .map(|(k, (ps, uc))| {
                let mode = if *uc <= -5.0 { "B" } else { "A" };
                let mut r = LiftRunSpec::new(
                    &format!("r{}_p{:02.0}_mode{mode}", k + 1, ps / 1e6),
                    *ps,
                    *uc,
                    self.t_close_s,
                    self.duration_s,
                );
                r.rate_hz = self.rate_hz;
                r
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweeps_go_up_and_down() {
        let s = sweep(-1.0, 1.0, 9, false);
        assert_eq!(s.len(), 9);
        assert_eq!((s[0], s[8]), (-1.0, 1.0));
        let ud = sweep(-1.0, 1.0, 200, true);
        assert_eq!(ud.len(), 200);
        assert_eq!(ud[0], -1.0);
        assert_eq!(*ud.last().unwrap(), -1.0);
        let top = ud.iter().cloned().fold(f64::MIN, f64::max);
        assert_eq!(top, 1.0);
    }

    #[test]
    fn stand_datasets_name_no_truth_and_are_reproducible() {
        let truth = Params {
            c_r: 3e-6,
            ..Params::default()
        };
        let runs = vec![StaticRunSpec::voltage(
            "PA_4MPa",
            TestKind::NoLoadFlow,
            4e6,
            sweep(-10.0, 10.0, 50, true),
        )
        .with_edge(Edge3::PA)];
        let e = EffectSet::parse_list("clearance_leakage").unwrap();
        let known = ["k_x", "R"];
        let a = static_dataset(
            "stand-a",
            DeviceKind::ServovalveThreeWay,
            &truth,
            e,
            &known,
            &runs,
            &Sensors::default(),
            7,
        )
        .unwrap();
        let b = static_dataset(
            "stand-a",
            DeviceKind::ServovalveThreeWay,
            &truth,
            e,
            &known,
            &runs,
            &Sensors::default(),
            7,
        )
        .unwrap();
        assert_eq!(a, b);
        let text = format!("{:?} {:?}", a.meta, a.device.params);
        for word in ["clearance", "c_r", "leak"] {
            assert!(!text.contains(word), "{word} in {text}");
        }
        assert_eq!(a.device.params.len(), 2);
        assert_eq!(a.runs[0].table.get("q_m3s").unwrap().len(), 50);
    }
}
