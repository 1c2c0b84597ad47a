//! The 4-way servovalve's dynamic tests (DATA.md `step_response`, `frequency_response`) for any
//! servovalve model: reduced (MODEL.md 1.2), two-stage (1.3) and flapper-nozzle (1.4), and the
//! static stands of the flapper-nozzle model at its rest state. The stand device (`stand.rs`)
//! hands these runs here.
//!
//! - Step response: the model is driven by the measured `i_A` (linear between rows) from rest
//!   at the first row. Channels `q_m3s` and `x_m` (every model), `pd_Pa`, `p1L_Pa`, `p1D_Pa`
//!   (flapper-nozzle). Metrics `step.<signal>.{max,min,final,t_max_s}` per simulated signal,
//!   plus `theta_rel = r_f theta / x_f0` for the flapper.
//! - Frequency response: per row, the sine `bias_A + input_A sin(2 pi f t)` from rest at the
//!   bias, held until periodic ([`ehva_sim::freqresp::periodic_fundamental`]); the fundamental
//!   of the output (`q` or `x`, condition `output`, default `q`) over the last whole period;
//!   `amplitude_dB` relative to the ratio at `reference_frequency_Hz`, `phase_deg` unwrapped from
//!   the lowest frequency. Metrics `f_3db_hz`, `f_90deg_hz`: the first -3 dB and -90 deg
//!   crossings of the model's own response, bracketed on the run's frequencies and refined on
//!   the model (the model is evaluated at the crossing, not interpolated).
//! - Reduced and two-stage: the spool dynamics of `ehva_sim::flapper::simulate_spool`, the flow
//!   by the 4-way no-load stand (MODEL.md 2.1) at the simulated opening, so static and dynamic
//!   runs of one dataset share one edge law.
//! - Effects: `hysteresis`, `spool_friction` (two-stage, flapper), `flapper_null_bias`
//!   (flapper), `clearance_leakage`, `laminar_transition` (edges of the reduced and two-stage
//!   models) and `sensor_lag` (the flow meter of a step response) act; the other static-stand
//!   effects have no dynamic meaning here and are at their nulls on these runs.

use ehva_data::{DeviceKind, Run, TestKind};
use ehva_sim::flapper::{simulate_flapper, simulate_spool, Flapper, ServoOptions, ServoRun};
use ehva_sim::freqresp::{
    bode_rows, first_crossing_hz, periodic_fundamental, Fundamental, PeriodicError, PeriodicOptions,
};
use ehva_sim::statics::{self, StaticRun, StaticTest, ValveKind};
use ehva_sim::{Effect, EffectSet, Input, Params, ServovalveModel, SimError, Target};
use std::collections::BTreeMap;
use std::f64::consts::PI;

use super::{Model, ModelError, Prediction, Traces};

/// Integrator tolerance of the dynamic servovalve tests (the drive's `rtol` is for lift
/// traces; these models are cheap enough to integrate tightly).
const RTOL: f64 = 1e-7;

/// Samples per period of a sine (the input is linear between them; its fundamental is
/// `sinc^2(pi/64)` = 0.9992 of the sine's at every frequency, which cancels in `amplitude_dB`).
const SAMPLES_PER_PERIOD: usize = 64;

/// Longest a sine is held before the response counts as not periodic [s] (the valves settle
/// within tens of milliseconds).
const HOLD_MAX_S: f64 = 1.0;

/// Model evaluations allowed to refine one crossing frequency.
const CROSSING_EVALS: usize = 8;

/// Simulated signals of one run at its rows.
struct Sim {
    q: Vec<f64>,
    x: Vec<f64>,
    /// Flapper only: `(theta_rel, p_1L, p_1D)`.
    pilot: Option<(Vec<f64>, Vec<f64>, Vec<f64>)>,
}

fn sim_err(run: &Run) -> impl Fn(SimError) -> ModelError + '_ {
    move |source| ModelError::Sim {
        run: run.id.clone(),
        source,
    }
}

fn bad(run: &Run, message: String) -> ModelError {
    ModelError::Run {
        run: run.id.clone(),
        message,
    }
}

/// The channels of a dynamic test: the flow and spool position of a step response and the
/// flapper-nozzle pilot's pressures (`pd_Pa`, `p1L_Pa`, `p1D_Pa`; other models leave them
/// out), or the Bode rows of a frequency response.
pub(super) fn channels(test: TestKind) -> &'static [&'static str] {
    match test {
        TestKind::StepResponse => &["q_m3s", "x_m", "pd_Pa", "p1L_Pa", "p1D_Pa"],
        TestKind::FrequencyResponse => &["amplitude_dB", "phase_deg"],
        _ => &[],
    }
}

/// Whether effect `e` acts on a `test` run (step or frequency response) of `model` (module
/// doc); the others are at their nulls there.
pub fn effect_acts(e: Effect, model: ServovalveModel, test: TestKind) -> bool {
    if e == Effect::SensorLag {
        // the flow meter of a step response (a sweep is reduced to its fundamental)
        return test == TestKind::StepResponse;
    }
    // the spool's own effects; the reduced and two-stage tests meter through the edge law
    // (the flapper-nozzle model's flow is its spool's)
    e.acts_on(Target::Spool(model))
        || model != ServovalveModel::FlapperNozzle && e.acts_on(Target::Edges)
}

/// The effects of `effects` that act on the dynamic tests of `model` (the flow meter's
/// `sensor_lag` is applied by the step response itself).
fn dynamic_effects(model: ServovalveModel, effects: EffectSet) -> EffectSet {
    effects
        .iter()
        .filter(|&e| e != Effect::SensorLag && effect_acts(e, model, TestKind::StepResponse))
        .collect()
}

/// The 4-way no-load flow at spool openings `x` (MODEL.md 2.1): the static stand driven by a
/// unit-gain reduced spool, so that it sees exactly `x` (clamped to `x_max`).
fn edge_flow(
    p: &Params,
    effects: EffectSet,
    x: &[f64],
    p_s: f64,
    p_t: f64,
) -> Result<Vec<f64>, SimError> {
    let unit = Params {
        k_x: 1.0,
        i_0: 0.0,
        ..p.clone()
    };
    let edges: EffectSet = effects
        .iter()
        .filter(|e| matches!(e, Effect::ClearanceLeakage | Effect::LaminarTransition))
        .collect();
    let run = StaticRun {
        valve: ValveKind::FourWay,
        test: StaticTest::NoLoadFlow { edge: None },
        supply_pressure_pa: p_s,
        tank_pressure_pa: p_t,
        input: Input::Current(x),
        dp_pa: None,
        t_s: None,
    };
    let out = statics::simulate_static(&unit, ServovalveModel::Reduced, edges, &run)?;
    Ok(out.q_m3s.unwrap_or_default())
}

/// Simulates `model` on current samples `(t, i)`.
fn simulate(
    model: &Model,
    p: &Params,
    t: &[f64],
    i: &[f64],
    p_s: f64,
    p_t: f64,
) -> Result<Sim, SimError> {
    let effects = dynamic_effects(model.servovalve, model.effects);
    let run = ServoRun {
        t_s: t,
        i_a: i,
        supply_pressure_pa: p_s,
        tank_pressure_pa: p_t,
    };
    let opts = ServoOptions {
        rtol: RTOL,
        ..ServoOptions::default()
    };
    match model.servovalve {
        ServovalveModel::FlapperNozzle => {
            let o = simulate_flapper(p, effects, &run, &opts)?;
            let rel = o.theta_rad.iter().map(|th| p.r_f * th / p.x_f0).collect();
            Ok(Sim {
                q: o.q_m3s,
                x: o.x_m,
                pilot: Some((rel, o.p1l_pa, o.p1d_pa)),
            })
        }
        sv => {
            let spool_effects = effects
                .iter()
                .filter(|e| matches!(e, Effect::Hysteresis | Effect::SpoolFriction))
                .collect();
            let o = simulate_spool(p, sv, spool_effects, &run, &opts)?;
            let x: Vec<f64> = o.x_m.iter().map(|&x| x.clamp(-p.x_max, p.x_max)).collect();
            Ok(Sim {
                q: edge_flow(p, effects, &x, p_s, p_t)?,
                x,
                pilot: None,
            })
        }
    }
}

/// Whether a run takes a condition from the parameter `symbol` (`key = "symbol"`).
fn from_params(run: &Run, key: &str, symbol: &str) -> bool {
    run.extra.get(key).and_then(|v| v.as_str()) == Some(symbol)
}

/// Supply and tank pressure of a run; the supply is the parameter `p_S` when the run says
/// `supply_pressure_from = "p_S"` (conditions read off a figure and fitted, docs/READINGS.md).
fn pressures(run: &Run, p: &Params) -> Result<(f64, f64), ModelError> {
    let p_s = if from_params(run, "supply_pressure_from", "p_S") {
        p.p_S
    } else {
        run.supply_pressure_pa()
            .ok_or_else(|| bad(run, "needs `supply_pressure_Pa`".into()))?
    };
    let p_t = run.tank_pressure_pa().unwrap_or(0.0);
    Ok((p_s, p_t))
}

/// `max`, `min`, `final` and `t_max_s` of a signal, under `step.<name>.` in `metrics`.
fn step_metrics(metrics: &mut BTreeMap<String, f64>, name: &str, t: &[f64], v: &[f64]) {
    let (mut k_max, mut lo) = (0, f64::INFINITY);
    for (k, &y) in v.iter().enumerate() {
        if y > v[k_max] {
            k_max = k;
        }
        lo = lo.min(y);
    }
    let key = |m: &str| format!("step.{name}.{m}");
    metrics.insert(key("max"), v[k_max]);
    metrics.insert(key("min"), lo);
    metrics.insert(key("final"), v[v.len() - 1]);
    metrics.insert(key("t_max_s"), t[k_max]);
}

fn step_response(model: &Model, p: &Params, run: &Run) -> Result<Prediction, ModelError> {
    let t = run
        .t_s()
        .ok_or_else(|| bad(run, "a step_response needs `t_s`".into()))?;
    let i = run.table.get("i_A").ok_or_else(|| {
        bad(
            run,
            "a step_response is driven by the measured `i_A`".into(),
        )
    })?;
    let (p_s, p_t) = pressures(run, p)?;
    // `input_scale_from = "i_step"`: the column is the step's shape, the current i_step times it
    let scaled: Vec<f64>;
    let i = if from_params(run, "input_scale_from", "i_step") {
        scaled = i.iter().map(|v| p.i_step * v).collect();
        &scaled
    } else {
        i
    };
    let mut s = simulate(model, p, t, i, p_s, p_t).map_err(sim_err(run))?;
    if model.effects.has(Effect::SensorLag) {
        // MODEL.md 4.2 sensor_lag: the flow meter
        statics::first_order_lag(t, &mut s.q, p.tau_m);
    }
    let mut tr = Traces::default();
    step_metrics(&mut tr.metrics, "q_m3s", t, &s.q);
    step_metrics(&mut tr.metrics, "x_m", t, &s.x);
    if let Some((rel, p1l, p1d)) = s.pilot {
        let pd: Vec<f64> = p1l.iter().zip(&p1d).map(|(a, b)| a - b).collect();
        step_metrics(&mut tr.metrics, "theta_rel", t, &rel);
        step_metrics(&mut tr.metrics, "pd_Pa", t, &pd);
        step_metrics(&mut tr.metrics, "p1L_Pa", t, &p1l);
        step_metrics(&mut tr.metrics, "p1D_Pa", t, &p1d);
        tr.channels.insert("pd_Pa".into(), pd);
        tr.channels.insert("p1L_Pa".into(), p1l);
        tr.channels.insert("p1D_Pa".into(), p1d);
        // not a DATA.md column: drawn (seed 003 Fig. 2), never fitted
        tr.channels.insert("theta_rel".into(), rel);
    }
    tr.channels.insert("q_m3s".into(), s.q);
    tr.channels.insert("x_m".into(), s.x);
    Ok(Prediction::Traces(tr))
}

/// A sine test of one run: the model's periodic fundamental at any frequency.
struct SineTest<'a> {
    model: &'a Model,
    p: &'a Params,
    bias: f64,
    amp: f64,
    p_s: f64,
    p_t: f64,
    output_x: bool,
    opts: PeriodicOptions,
}

impl SineTest<'_> {
    fn fundamental(&self, f_hz: f64) -> Result<Fundamental, PeriodicError<SimError>> {
        // a valve that is not periodic within HOLD_MAX_S is refused, not simulated for ever
        let opts = PeriodicOptions {
            max_periods: ((HOLD_MAX_S * f_hz).ceil() as usize).max(2 * self.opts.min_periods),
            ..self.opts
        };
        periodic_fundamental(f_hz, &opts, |t| {
            let i: Vec<f64> = t
                .iter()
                .map(|&t| self.bias + self.amp * (2.0 * PI * f_hz * t).sin())
                .collect();
            let s = simulate(self.model, self.p, t, &i, self.p_s, self.p_t)?;
            Ok(if self.output_x { s.x } else { s.q })
        })
    }
}

fn periodic_err(run: &Run) -> impl Fn(PeriodicError<SimError>) -> ModelError + '_ {
    move |e| match e {
        PeriodicError::Simulation(source) => ModelError::Sim {
            run: run.id.clone(),
            source,
        },
        other => bad(run, other.to_string()),
    }
}

/// Refines a crossing of `value(f) = level` between `f_lo` and `f_hi` (values `v_lo > level >=
/// v_hi`) by the Illinois method in `log f`, evaluating the model.
fn refine_crossing(
    mut value: impl FnMut(f64) -> Result<f64, ModelError>,
    level: f64,
    (mut a, mut fa): (f64, f64),
    (mut b, mut fb): (f64, f64),
) -> Result<f64, ModelError> {
    let (mut la, mut lb) = (a.ln(), b.ln());
    fa -= level;
    fb -= level;
    let mut side = 0i8;
    for _ in 0..CROSSING_EVALS {
        if (lb - la).abs() < 1e-6 || fb == 0.0 {
            break;
        }
        let lc = (la * fb - lb * fa) / (fb - fa);
        let fc = value(lc.exp())? - level;
        if fc > 0.0 {
            la = lc;
            fa = fc;
            if side == 1 {
                fb *= 0.5;
            }
            side = 1;
        } else {
            lb = lc;
            fb = fc;
            if side == -1 {
                fa *= 0.5;
            }
            side = -1;
        }
        if fc.abs() < 1e-6 {
            return Ok(lc.exp());
        }
    }
    a = la.exp();
    b = lb.exp();
    Ok(if fa.abs() < fb.abs() { a } else { b })
}

fn frequency_response(model: &Model, p: &Params, run: &Run) -> Result<Prediction, ModelError> {
    let f = run
        .table
        .get("f_Hz")
        .ok_or_else(|| bad(run, "a frequency_response needs `f_Hz`".into()))?;
    let cond = |k: &str| {
        run.condition(k)
            .ok_or_else(|| bad(run, format!("a frequency_response needs `{k}`")))
    };
    let (p_s, p_t) = pressures(run, p)?;
    let output_x = match run.extra.get("output").map(|v| v.as_str()) {
        None | Some(Some("q")) => false,
        Some(Some("x")) => true,
        Some(other) => {
            return Err(bad(
                run,
                format!("`output` must be \"q\" or \"x\", not {other:?}"),
            ))
        }
    };
    let test = SineTest {
        model,
        p,
        bias: cond("bias_A")?,
        amp: cond("input_A")?,
        p_s,
        p_t,
        output_x,
        opts: PeriodicOptions {
            samples_per_period: SAMPLES_PER_PERIOD,
            min_periods: 4,
            settle_s: 0.02,
            max_periods: 4096,
            // two periods agree to 1e-4: 0.001 dB and 0.006 deg (freqresp's default)
            rel_tol: 1e-4,
        },
    };
    let f_ref = cond("reference_frequency_Hz")?;
    if !(test.amp.is_finite() && test.amp != 0.0 && f_ref > 0.0 && f.iter().all(|&v| v > 0.0)) {
        return Err(bad(
            run,
            "input_A must be non-zero, frequencies and reference_frequency_Hz positive".into(),
        ));
    }
    let ferr = periodic_err(run);
    let fund: Vec<Fundamental> = f
        .iter()
        .map(|&fk| test.fundamental(fk))
        .collect::<Result<_, _>>()
        .map_err(&ferr)?;
    let reference = match f.iter().position(|&fk| fk == f_ref) {
        Some(k) => fund[k],
        None => test.fundamental(f_ref).map_err(&ferr)?,
    };
    let (db, deg) = bode_rows(&fund, reference);
    let mut tr = Traces::default();
    // crossings of the model's own curve, refined on the model
    let amp_db = |fq: f64| -> Result<f64, ModelError> {
        let g = test.fundamental(fq).map_err(&ferr)?;
        Ok(20.0 * (g.amplitude / reference.amplitude).log10())
    };
    if let Some(k) = db.iter().position(|&v| v <= -3.0).filter(|&k| k > 0) {
        let fc = refine_crossing(amp_db, -3.0, (f[k - 1], db[k - 1]), (f[k], db[k]))?;
        tr.metrics.insert("f_3db_hz".into(), fc);
    } else if let Some(fc) = first_crossing_hz(f, &db, -3.0) {
        tr.metrics.insert("f_3db_hz".into(), fc);
    }
    if let Some(k) = deg.iter().position(|&v| v <= -90.0).filter(|&k| k > 0) {
        // the phase near the bracket, unwrapped against its left end
        let (d0, f0) = (deg[k - 1], f[k - 1]);
        let phase = |fq: f64| -> Result<f64, ModelError> {
            let g = test.fundamental(fq).map_err(&ferr)?;
            let d = g.phase_rad.to_degrees();
            Ok(d + 360.0 * ((d0 - d) / 360.0).round())
        };
        let fc = refine_crossing(phase, -90.0, (f0, d0), (f[k], deg[k]))?;
        tr.metrics.insert("f_90deg_hz".into(), fc);
    } else if let Some(fc) = first_crossing_hz(f, &deg, -90.0) {
        tr.metrics.insert("f_90deg_hz".into(), fc);
    }
    tr.channels.insert("amplitude_dB".into(), db);
    tr.channels.insert("phase_deg".into(), deg);
    Ok(Prediction::Traces(tr))
}

/// The static stands of the flapper-nozzle valve at its rest state (MODEL.md 1.4): the rest
/// spool position per row (current through `hysteresis` in row order) and, for `no_load_flow`,
/// the critical-centre flow `K_q x`. Other stands need edge laps the 1.4 main stage does not
/// have.
fn flapper_static(model: &Model, p: &Params, run: &Run) -> Result<Prediction, ModelError> {
    if run.test != TestKind::NoLoadFlow {
        return Err(bad(
            run,
            format!(
                "the flapper-nozzle model (MODEL.md 1.4, critical-centre main stage) predicts \
                 no_load_flow among the static stands, not {}",
                run.test
            ),
        ));
    }
    let (p_s, p_t) = pressures(run, p)?;
    let (_, input) = run
        .input()
        .filter(|(k, _)| k.column() == "i_A")
        .ok_or_else(|| bad(run, "the flapper-nozzle model is driven by `i_A`".into()))?;
    let effects = dynamic_effects(ServovalveModel::FlapperNozzle, model.effects)
        .iter()
        .filter(|e| *e != Effect::SpoolFriction)
        .collect();
    let valve = Flapper::new(p, effects, p_s, p_t).map_err(sim_err(run))?;
    let mut i_e = input.to_vec();
    statics::play_operator(&mut i_e, valve.h);
    let mut q = Vec::with_capacity(i_e.len());
    let mut x = Vec::with_capacity(i_e.len());
    for &i in &i_e {
        let r = valve.rest(i).map_err(sim_err(run))?;
        x.push(r.x_m);
        q.push(valve.k_q * r.x_m);
    }
    let mut tr = Traces::default();
    tr.channels.insert("q_m3s".into(), q);
    tr.channels.insert("x_m".into(), x);
    Ok(Prediction::Traces(tr))
}

/// Simulates a step or frequency response of a `kind` servovalve, or a static stand of the
/// flapper-nozzle model.
pub(super) fn predict(
    model: &Model,
    p: &Params,
    kind: DeviceKind,
    run: &Run,
) -> Result<Prediction, ModelError> {
    if kind != DeviceKind::ServovalveFourWay {
        return Err(bad(
            run,
            format!("dynamic servovalve tests run on a servovalve_4way, not a {kind}"),
        ));
    }
    match run.test {
        TestKind::StepResponse => step_response(model, p, run),
        TestKind::FrequencyResponse => frequency_response(model, p, run),
        _ if model.servovalve == ServovalveModel::FlapperNozzle => flapper_static(model, p, run),
        other => Err(bad(
            run,
            format!("{other} is not a dynamic servovalve test"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ehva_data::Table;

    fn table1() -> Params {
        Params {
            d_s: 0.016,
            E: 1.1e9,
            rho: 850.0,
            ..Params::default()
        }
    }

    fn freq_run(freqs: &[f64]) -> Run {
        let n = freqs.len();
        let mut r = Run::new(
            "sweep",
            TestKind::FrequencyResponse,
            Table::new()
                .with("f_Hz", freqs.to_vec())
                .with("amplitude_dB", vec![0.0; n])
                .with("phase_deg", vec![0.0; n]),
        );
        for (k, v) in [
            ("supply_pressure_Pa", 10e6),
            ("tank_pressure_Pa", 0.0),
            ("input_A", 0.002),
            ("bias_A", 0.0),
            ("reference_frequency_Hz", freqs[0]),
        ] {
            r.conditions.insert(k.into(), v);
        }
        r.extra
            .insert("output".into(), toml::Value::String("x".into()));
        r
    }

    #[test]
    fn reduced_frequency_response_is_its_second_order_with_exact_crossings() {
        let model = Model::new(Params::default(), EffectSet::NONE);
        let p = &model.params;
        let freqs = [2.0, 20.0, 60.0, 100.0, 120.0, 200.0];
        let Prediction::Traces(tr) =
            predict(&model, p, DeviceKind::ServovalveFourWay, &freq_run(&freqs)).unwrap()
        else {
            panic!("traces")
        };
        let h = |f: f64| {
            let r = 2.0 * PI * f / p.w_v;
            let (re, im) = (1.0 - r * r, 2.0 * p.z_v * r);
            (1.0 / re.hypot(im), -im.atan2(re).to_degrees())
        };
        let (a0, _) = h(freqs[0]);
        for (k, &f) in freqs.iter().enumerate() {
            let (a, ph) = h(f);
            let db = 20.0 * (a / a0).log10();
            assert!((tr.channels["amplitude_dB"][k] - db).abs() < 1e-3, "{f}");
            assert!((tr.channels["phase_deg"][k] - ph).abs() < 1e-3, "{f}");
        }
        // -90 deg exactly at w_v; -3 dB (re the low-frequency ratio) of a z = 0.7 second order
        let f90 = tr.metrics["f_90deg_hz"];
        assert!((f90 / (p.w_v / (2.0 * PI)) - 1.0).abs() < 1e-4, "{f90}");
        let f3 = tr.metrics["f_3db_hz"];
        let (a3, _) = h(f3);
        assert!((20.0 * (a3 / a0).log10() + 3.0).abs() < 1e-3, "{f3}");
    }

    #[test]
    fn flapper_static_no_load_flow_is_the_rest_state() {
        let mut model = Model::new(table1(), EffectSet::NONE);
        model.servovalve = ServovalveModel::FlapperNozzle;
        let mut r = Run::new(
            "nlf",
            TestKind::NoLoadFlow,
            Table::new()
                .with("i_A", vec![-0.01, 0.0, 0.01])
                .with("q_m3s", vec![0.0; 3]),
        );
        r.conditions.insert("supply_pressure_Pa".into(), 2.3e6);
        r.conditions.insert("tank_pressure_Pa".into(), 1e5);
        let pred = predict(&model, &model.params, DeviceKind::ServovalveFourWay, &r).unwrap();
        let q = pred.channel("q_m3s").unwrap();
        assert!(q[1].abs() < 1e-15 && q[2] > 2e-5 && (q[0] + q[2]).abs() < 1e-12 * q[2]);
    }
}
