//! The ER pilot-stage servovalve (MODEL.md 6, kind `servovalve_er`): its tests
//! and conditions are documented in `docs/DATA-EXTENSIONS.md`.
//!
//! - `er_pressure_drop`: one ER valve's drop `dp_Pa` at `q_m3s` and `e_kVmm` (MODEL.md 6.1).
//! - `flow_vs_control_pressure`: no-load flow `q_m3s` at a static `pd_Pa = p_A - p_B` (6.3).
//! - `flow_vs_field`: no-load flow `q_m3s` at field amplitude `e_kVmm` about `e_bias_kVmm`,
//!   half-bridge flow `Q0_m3s` (6.2 static, 6.3).
//! - `frequency_response`: field sine `e_bias_kVmm +- e_amp_kVmm sin(2 pi f t)`; `output` =
//!   `"pA"` (default), `"pd"` or `"x"`; `spool_fixed = true` holds the spool (pilot alone).

use std::collections::BTreeMap;

use ehva_data::{DeviceKind, Run, TestKind};
use ehva_sim::er::dynamics::{frequency_response, ErOutput, SineTest};
use ehva_sim::er::stage::MainStage;
use ehva_sim::er::{control_pressures, ErLaw};
use ehva_sim::{freqresp, Effect, Params, SimError, Target};

use super::device::Device;
use super::{run_overrides, Model, ModelError, Prediction, Traces};

/// The ER pilot-stage servovalve.
pub(super) struct ErServovalve;

impl Device for ErServovalve {
    fn kind(&self) -> DeviceKind {
        DeviceKind::ServovalveEr
    }

    fn channels(&self, test: TestKind) -> &'static [&'static str] {
        match test {
            TestKind::ErPressureDrop => &["dp_Pa"],
            TestKind::FlowVsControlPressure | TestKind::FlowVsField => &["q_m3s"],
            TestKind::FrequencyResponse => &["amplitude_dB", "phase_deg"],
            _ => &[],
        }
    }

    fn effect_applies(&self, e: Effect) -> bool {
        effect_applies(e)
    }

    fn own_table(&self, e: Effect) -> Option<&'static str> {
        effect_applies(e).then_some("ER-valve (MODEL.md 6)")
    }

    fn check_run(&self, run: &Run) -> Result<(), ModelError> {
        check_run(run)
    }

    fn predict(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
        _pa0_pa: Option<f64>,
    ) -> Result<Prediction, ModelError> {
        predict(model, p, run)
    }
}

/// Which catalogue effects act on this device: the yield stress of the ER fluid (MODEL.md
/// 6.4), which the Carreau law leaves out.
fn effect_applies(e: Effect) -> bool {
    e.acts_on(Target::ErValve)
}

fn bad(run: &Run, message: String) -> ModelError {
    ModelError::Run {
        run: run.id.clone(),
        message,
    }
}

/// The `output` of a frequency-response run (default `"pA"`).
fn output(run: &Run) -> Result<ErOutput, ModelError> {
    match run.extra.get("output") {
        None => Ok(ErOutput::PA),
        Some(v) => match v.as_str() {
            Some("pA") => Ok(ErOutput::PA),
            Some("pd") => Ok(ErOutput::Pd),
            Some("x") => Ok(ErOutput::X),
            _ => Err(bad(
                run,
                format!("`output` = {v} is not one of \"pA\", \"pd\", \"x\" (an ER valve)"),
            )),
        },
    }
}

/// `spool_fixed` (default false).
fn spool_fixed(run: &Run) -> Result<bool, ModelError> {
    match run.extra.get("spool_fixed") {
        None => Ok(false),
        Some(v) => v
            .as_bool()
            .ok_or_else(|| bad(run, format!("`spool_fixed` = {v} must be true or false"))),
    }
}

fn condition(run: &Run, key: &str) -> Result<f64, ModelError> {
    run.conditions
        .get(key)
        .copied()
        .ok_or_else(|| bad(run, format!("a {} run needs `{key}`", run.test)))
}

fn column<'a>(run: &'a Run, key: &str) -> Result<&'a [f64], ModelError> {
    run.table
        .get(key)
        .ok_or_else(|| bad(run, format!("a {} run needs a `{key}` column", run.test)))
}

/// What a run of the ER valve must carry beyond DATA.md's readers (see the module doc).
fn check_run(run: &Run) -> Result<(), ModelError> {
    match run.test {
        TestKind::ErPressureDrop => {
            column(run, "q_m3s")?;
            column(run, "e_kVmm")?;
        }
        TestKind::FlowVsControlPressure => {
            condition(run, "supply_pressure_Pa")?;
            column(run, "pd_Pa")?;
        }
        TestKind::FlowVsField => {
            condition(run, "supply_pressure_Pa")?;
            condition(run, "Q0_m3s")?;
            condition(run, "e_bias_kVmm")?;
            column(run, "e_kVmm")?;
        }
        TestKind::FrequencyResponse => {
            for k in [
                "Q0_m3s",
                "e_bias_kVmm",
                "e_amp_kVmm",
                "reference_frequency_Hz",
            ] {
                condition(run, k)?;
            }
            column(run, "f_Hz")?;
            output(run)?;
            spool_fixed(run)?;
        }
        t => {
            return Err(bad(
                run,
                format!("the ER servovalve (servovalve_er) has no `{t}` test"),
            ))
        }
    }
    run_overrides(run)?;
    Ok(())
}

/// Simulates a run of the ER servovalve.
fn predict(model: &Model, p: &Params, run: &Run) -> Result<Prediction, ModelError> {
    check_run(run)?;
    let sim = |source: SimError| ModelError::Sim {
        run: run.id.clone(),
        source,
    };
    let law = ErLaw::new(p, model.effects).map_err(sim)?;
    let supply = run.supply_pressure_pa().unwrap_or(0.0);
    let tank = run.tank_pressure_pa().unwrap_or(0.0);
    let mut out = Traces::default();
    match run.test {
        TestKind::ErPressureDrop => {
            let (q, e) = (column(run, "q_m3s")?, column(run, "e_kVmm")?);
            let dp = q.iter().zip(e).map(|(&q, &e)| law.dp(q, e)).collect();
            out.channels.insert("dp_Pa".into(), dp);
        }
        TestKind::FlowVsControlPressure => {
            let st = MainStage::new(p, supply).map_err(sim)?;
            let pd = column(run, "pd_Pa")?;
            let q = pd
                .iter()
                .map(|&d| st.load_flow(st.stroke(d), supply, tank, 0.0))
                .collect();
            out.channels.insert("q_m3s".into(), q);
        }
        TestKind::FlowVsField => {
            let st = MainStage::new(p, supply).map_err(sim)?;
            let (q0, eb) = (condition(run, "Q0_m3s")?, condition(run, "e_bias_kVmm")?);
            let q = column(run, "e_kVmm")?
                .iter()
                .map(|&ea| {
                    let (pa, pb) = control_pressures(&law, q0, eb, ea);
                    st.load_flow(st.stroke(pa - pb), supply, tank, 0.0)
                })
                .collect();
            out.channels.insert("q_m3s".into(), q);
        }
        TestKind::FrequencyResponse => {
            let test = SineTest {
                q0_m3s: condition(run, "Q0_m3s")?,
                e_bias_kvmm: condition(run, "e_bias_kVmm")?,
                e_amp_kvmm: condition(run, "e_amp_kVmm")?,
                supply_pressure_pa: supply,
                spool_fixed: spool_fixed(run)?,
                output: output(run)?,
            };
            let f = column(run, "f_Hz")?;
            let f_ref = condition(run, "reference_frequency_Hz")?;
            let (amp, ph) = frequency_response(p, &law, &test, f, f_ref).map_err(sim)?;
            out.metrics = response_metrics(f, &amp);
            out.channels.insert("amplitude_dB".into(), amp);
            out.channels.insert("phase_deg".into(), ph);
        }
        _ => unreachable!("refused by check_run"),
    }
    Ok(Prediction::Traces(out))
}

/// `f_3db_hz`: where the amplitude first falls to -3 dB (absent when it never does);
/// `peak_dB`: the largest amplitude over the rows.
fn response_metrics(f: &[f64], amp: &[f64]) -> BTreeMap<String, f64> {
    let mut m = BTreeMap::new();
    if let Some(f3) = freqresp::first_crossing_hz(f, amp, -3.0) {
        m.insert("f_3db_hz".into(), f3);
    }
    let peak = amp.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if peak.is_finite() {
        m.insert("peak_dB".into(), peak);
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use ehva_data::Table;
    use ehva_sim::EffectSet;

    const LPM: f64 = 1.0e-3 / 60.0;

    fn er_params() -> Params {
        Params {
            d_s: 0.008,
            m_s: 0.01086,
            rho: 880.0,
            ..Params::default()
        }
    }

    fn model() -> Model {
        Model::new(er_params(), EffectSet::NONE)
    }

    fn sine(cond: &[(&str, f64)], output: Option<&str>) -> Run {
        let mut r = Run::new(
            "sweep",
            TestKind::FrequencyResponse,
            Table::new().with("f_Hz", vec![10.0, 100.0, 1000.0]),
        );
        for (k, v) in cond {
            r.conditions.insert((*k).into(), *v);
        }
        if let Some(o) = output {
            r.extra
                .insert("output".into(), toml::Value::String(o.into()));
        }
        r
    }

    const SINE: [(&str, f64); 4] = [
        ("Q0_m3s", 3.5 * LPM),
        ("e_bias_kVmm", 2.5),
        ("e_amp_kVmm", 1.0),
        ("reference_frequency_Hz", 10.0),
    ];

    #[test]
    fn pressure_drop_runs_predict_the_static_law() {
        let q = vec![1.5 * LPM, 3.5 * LPM, 7.0 * LPM];
        let run = Run::new(
            "e5",
            TestKind::ErPressureDrop,
            Table::new()
                .with("q_m3s", q.clone())
                .with("e_kVmm", vec![5.0; 3]),
        );
        let pred = predict(&model(), &er_params(), &run).unwrap();
        let law = ErLaw::new(&er_params(), EffectSet::NONE).unwrap();
        let dp = pred.channel("dp_Pa").unwrap();
        for (k, &qk) in q.iter().enumerate() {
            assert_eq!(dp[k], law.dp(qk, 5.0));
        }
    }

    #[test]
    fn a_field_sine_gives_rows_relative_to_the_reference_and_metrics() {
        let pred = predict(&model(), &er_params(), &sine(&SINE, Some("pd"))).unwrap();
        let amp = pred.channel("amplitude_dB").unwrap();
        assert!(amp[0].abs() < 1e-12, "{}", amp[0]);
        assert!(pred.channel("phase_deg").unwrap()[2] < 0.0);
        let Prediction::Traces(t) = pred else {
            panic!("expected traces")
        };
        assert!(t.metrics.contains_key("peak_dB"));
    }

    #[test]
    fn runs_missing_what_the_model_needs_are_refused_by_name() {
        let msg = check_run(&sine(&SINE[1..], None)).unwrap_err().to_string();
        assert!(msg.contains("Q0_m3s") && msg.contains("`sweep`"), "{msg}");
        let msg = check_run(&sine(&SINE, Some("q"))).unwrap_err().to_string();
        assert!(msg.contains("output"), "{msg}");
        let other = Run::new(
            "flow",
            TestKind::NoLoadFlow,
            Table::new().with("q_m3s", vec![0.0]),
        );
        let e = check_run(&other).unwrap_err();
        assert!(e.to_string().contains("no `no_load_flow` test"), "{e}");
        assert!(e.is_bad_input());
    }

    #[test]
    fn flow_vs_field_is_zero_at_zero_amplitude_and_odd() {
        let mut run = Run::new(
            "fig16",
            TestKind::FlowVsField,
            Table::new().with("e_kVmm", vec![-1.0, 0.0, 1.0]),
        );
        for (k, v) in [
            ("supply_pressure_Pa", 18e6),
            ("Q0_m3s", 3.5 * LPM),
            ("e_bias_kVmm", 2.5),
        ] {
            run.conditions.insert(k.into(), v);
        }
        let pred = predict(&model(), &er_params(), &run).unwrap();
        let q = pred.channel("q_m3s").unwrap();
        assert_eq!(q[1], 0.0);
        assert!(q[2] > 0.0);
        assert!((q[0] + q[2]).abs() < 1e-15);
    }

    #[test]
    fn only_the_yield_stress_applies() {
        for e in Effect::ALL {
            assert_eq!(effect_applies(e), e == Effect::ErYieldStress, "{e}");
        }
    }
}
