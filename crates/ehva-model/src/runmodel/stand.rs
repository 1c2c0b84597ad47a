//! The 3-way and 4-way servovalves on their static stands (MODEL.md 2, kinds
//! `servovalve_3way` and `servovalve_4way`): no-load flow, blocked-load pressure, internal
//! leakage and pressure-flow runs of [`statics::simulate_static`]. The 4-way's step and
//! frequency responses, and every stand of the flapper-nozzle model (MODEL.md 1.4), are
//! `dynamic.rs`'s.

use ehva_data::{DeviceKind, Run, TestKind};
use ehva_sim::statics::{self, StaticTest, ValveKind};
use ehva_sim::{Effect, EffectSet, Params, ServovalveModel, SimError, Target};

use super::conditions::check_supplied;
use super::device::{unsupported, Device, Sensitivity, Wrt};
use super::{as_input, dynamic, Model, ModelError, Prediction};

/// A servovalve of one valve kind on the static stands.
pub(super) struct Stand {
    valve: ValveKind,
}

pub(super) const THREE_WAY: Stand = Stand {
    valve: ValveKind::ThreeWay,
};

pub(super) const FOUR_WAY: Stand = Stand {
    valve: ValveKind::FourWay,
};

impl Device for Stand {
    fn kind(&self) -> DeviceKind {
        match self.valve {
            ValveKind::ThreeWay => DeviceKind::ServovalveThreeWay,
            ValveKind::FourWay => DeviceKind::ServovalveFourWay,
        }
    }

    fn channels(&self, test: TestKind) -> &'static [&'static str] {
        let four = self.valve == ValveKind::FourWay;
        match test {
            TestKind::NoLoadFlow | TestKind::InternalLeakage | TestKind::PressureFlow => &["q_m3s"],
            TestKind::BlockedLoadPressure if four => &["pl_Pa"],
            TestKind::StepResponse | TestKind::FrequencyResponse if four => dynamic::channels(test),
            _ => &[],
        }
    }

    /// The static table (MODEL.md 4.2) but `er_yield_stress` (static, but the ER valve's alone,
    /// MODEL.md 6.4); on the 4-way also the servovalve-dynamics effects, which act on its
    /// dynamic tests (MODEL.md 1.4.2).
    fn effect_applies(&self, e: Effect) -> bool {
        // a 4-way also carries the flapper-nozzle pilot's effects (its dynamic tests)
        let stand = e.acts_on(Target::StaticStand);
        match self.valve {
            ValveKind::ThreeWay => stand,
            ValveKind::FourWay => stand || e.acts_on(Target::Spool(ServovalveModel::FlapperNozzle)),
        }
    }

    fn check_run(&self, run: &Run) -> Result<(), ModelError> {
        check_supplied(run, |run| {
            if self.valve == ValveKind::ThreeWay
                && run.test == TestKind::NoLoadFlow
                && run.edge.is_none()
            {
                return Err(ModelError::Run {
                    run: run.id.clone(),
                    message: "a 3-way no_load_flow run needs `edge`".into(),
                });
            }
            Ok(())
        })
    }

    fn predict(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
        _pa0_pa: Option<f64>,
    ) -> Result<Prediction, ModelError> {
        // MODEL.md 1.4: the flapper-nozzle valve's static stands at its rest state
        if matches!(
            run.test,
            TestKind::StepResponse | TestKind::FrequencyResponse
        ) || model.servovalve == ServovalveModel::FlapperNozzle
        {
            return dynamic::predict(model, p, self.kind(), run);
        }
        self.predict_static(model, p, run)
    }

    /// The static tests' sensitivities of [`statics::simulate_static_with_sensitivities`]
    /// (implicit function theorem on each row, then along the sample order). `None` (finite
    /// differences) for the dynamic tests, the flapper-nozzle model, a `wrt` of
    /// [`Wrt::InitialPressure`] (a stand has no chamber to start), and a run whose
    /// linearisation is singular on some row.
    fn predict_with_sensitivities(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
        _pa0_pa: Option<f64>,
        wrt: &[Wrt],
        nominal: Option<&Prediction>,
    ) -> Option<Result<(Prediction, Vec<Sensitivity>), ModelError>> {
        if matches!(
            run.test,
            TestKind::StepResponse | TestKind::FrequencyResponse
        ) || model.servovalve == ServovalveModel::FlapperNozzle
        {
            return None;
        }
        let symbols = wrt
            .iter()
            .map(|w| match w {
                Wrt::Param(s) => Some(*s),
                Wrt::InitialPressure => None,
            })
            .collect::<Option<Vec<&str>>>()?;
        let solved = self.with_static_run(model, run, |sr, effects| {
            let (out, d) = match nominal {
                Some(Prediction::Static(out)) => {
                    let d = statics::static_sensitivities(
                        p,
                        model.servovalve,
                        effects,
                        sr,
                        out,
                        &symbols,
                    )?;
                    (out.clone(), d)
                }
                _ => statics::simulate_static_with_sensitivities(
                    p,
                    model.servovalve,
                    effects,
                    sr,
                    &symbols,
                )?,
            };
            Ok((out, d, statics::static_channel(sr.test)))
        });
        let (out, d, channel) = match solved {
            Ok(v) => v,
            Err(e) => return Some(Err(e)),
        };
        if d.iter().flatten().any(|v| !v.is_finite()) {
            return None;
        }
        let sens = d
            .into_iter()
            .map(|v| Sensitivity {
                channels: [(channel, v)].into_iter().collect(),
            })
            .collect();
        Some(Ok((Prediction::Static(out), sens)))
    }

    /// The 4-way blocked-load pressure's steps in the laps ([`statics::lap_breakpoints`]).
    fn breakpoints(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
        pred: &dyn Fn() -> Result<Prediction, ModelError>,
        wrt: &[Wrt],
    ) -> Result<Vec<Option<Vec<f64>>>, ModelError> {
        let none = vec![None; wrt.len()];
        if run.test != TestKind::BlockedLoadPressure
            || model.servovalve == ServovalveModel::FlapperNozzle
        {
            return Ok(none);
        }
        let Prediction::Static(out) = pred()? else {
            return Ok(none);
        };
        self.with_static_run(model, run, |sr, effects| {
            Ok(wrt
                .iter()
                .map(|w| match w {
                    Wrt::Param(s) => statics::lap_breakpoints(p, effects, sr, &out, s),
                    Wrt::InitialPressure => None,
                })
                .collect())
        })
    }
}

impl Stand {
    /// A static stand run (MODEL.md 2) of the reduced or two-stage servovalve.
    fn predict_static(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
    ) -> Result<Prediction, ModelError> {
        let out = self.with_static_run(model, run, |sr, effects| {
            statics::simulate_static(p, model.servovalve, effects, sr)
        })?;
        Ok(Prediction::Static(out))
    }

    /// Calls `f` with the simulator's form of a static stand run and the effects that act on
    /// it; a simulator error becomes the run's.
    fn with_static_run<T>(
        &self,
        model: &Model,
        run: &Run,
        f: impl FnOnce(&statics::StaticRun, EffectSet) -> Result<T, SimError>,
    ) -> Result<T, ModelError> {
        let bad = |message: String| ModelError::Run {
            run: run.id.clone(),
            message,
        };
        // DATA.md requires the supply for every test but pressure_flow; there the physics still
        // needs it (the absolute pressure level of leaking edges), so it is required here too.
        let supply = run
            .supply_pressure_pa()
            .ok_or_else(|| bad("the model needs `supply_pressure_Pa` for this run".into()))?;
        let tank = run.tank_pressure_pa().unwrap_or(0.0);
        let test = match run.test {
            TestKind::NoLoadFlow => StaticTest::NoLoadFlow {
                edge: match self.valve {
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
            _ => return Err(unsupported(self.kind(), run)),
        };
        let fixed;
        let input = if run.test == TestKind::PressureFlow {
            let (ik, v) = run
                .fixed_input()
                .ok_or_else(|| bad("a pressure_flow run needs `input_A` or `input_V`".into()))?;
            fixed = [v];
            as_input(ik, &fixed)
        } else {
            let (ik, u) = run
                .input()
                .ok_or_else(|| bad("no input column (`u_V` or `i_A`)".into()))?;
            as_input(ik, u)
        };
        let sr = statics::StaticRun {
            valve: self.valve,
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
        f(&sr, effects).map_err(|source: SimError| ModelError::Sim {
            run: run.id.clone(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::super::{check_run, predict};
    use super::*;
    use ehva_data::Table;
    use ehva_sim::EffectSet;

    fn no_load_flow() -> Run {
        let mut r = Run::new(
            "nlf",
            TestKind::NoLoadFlow,
            Table::new()
                .with("i_A", vec![-0.01, 0.0, 0.01])
                .with("q_m3s", vec![0.0; 3]),
        );
        r.conditions.insert("supply_pressure_Pa".into(), 2e7);
        r
    }

    #[test]
    fn a_3way_no_load_flow_run_needs_its_edge_a_4way_one_does_not() {
        let run = no_load_flow();
        let e = check_run(DeviceKind::ServovalveThreeWay, &run).unwrap_err();
        assert!(e.to_string().contains("`edge`"), "{e}");
        check_run(DeviceKind::ServovalveFourWay, &run).unwrap();
        let mut run = run;
        run.edge = Some(ehva_data::Edge3::PA);
        check_run(DeviceKind::ServovalveThreeWay, &run).unwrap();
    }

    #[test]
    fn the_4way_stand_predicts_an_odd_no_load_flow_and_refuses_a_lift_trace() {
        let model = Model::new(Params::default(), EffectSet::NONE);
        let four = DeviceKind::ServovalveFourWay;
        let pred = predict(&model, &model.params, four, &no_load_flow()).unwrap();
        let q = pred.channel("q_m3s").unwrap();
        assert!(q[2] > 0.0 && (q[0] + q[2]).abs() <= 1e-12 * q[2], "{q:?}");
        let mut lift = no_load_flow();
        lift.test = TestKind::LiftTrace;
        let e = FOUR_WAY
            .predict(&model, &model.params, &lift, None)
            .unwrap_err();
        assert!(
            e.to_string().contains("cannot be run on a servovalve_4way"),
            "{e}"
        );
    }

    /// A 4-way internal-leakage sweep up and down through the null, with its sample times.
    fn leakage_sweep() -> Run {
        let i: Vec<f64> = (0..=60)
            .map(|k| -0.004_13 + 0.008_21 * (30 - (k as i64 - 30).abs()) as f64 / 30.0)
            .collect();
        let t: Vec<f64> = (0..i.len()).map(|k| 0.1 * k as f64).collect();
        let mut r = Run::new(
            "lk",
            TestKind::InternalLeakage,
            Table::new()
                .with("t_s", t)
                .with("i_A", i)
                .with("q_m3s", vec![0.0; 61]),
        );
        r.conditions.insert("supply_pressure_Pa".into(), 2.0546e7);
        r
    }

    #[test]
    fn the_stand_s_sensitivities_match_finite_differences_of_its_prediction() {
        // the effects the real valve's diagnosis selects, off their nulls
        let p = Params {
            k_x: 0.01,
            x_PA: 1.0e-6,
            x_AT: -0.5e-6,
            c_r: 3.0e-6,
            p_c0: 1.0e5,
            h: 2.0e-4,
            G_p: 2.3e-9,
            tau_m: 0.3,
            ..Params::default()
        };
        let effects = [
            Effect::PilotFlow,
            Effect::Hysteresis,
            Effect::ClearanceLeakage,
            Effect::LaminarTransition,
            Effect::SensorLag,
        ]
        .into_iter()
        .fold(EffectSet::NONE, EffectSet::with);
        let model = Model::new(p.clone(), effects);
        let run = leakage_sweep();
        let syms = ["K_PA", "x_PA", "x_AT", "c_r", "h", "G_p", "tau_m", "p_c0"];
        let wrt: Vec<Wrt> = syms.iter().map(|s| Wrt::Param(s)).collect();
        let (pred, sens) = FOUR_WAY
            .predict_with_sensitivities(&model, &p, &run, None, &wrt, None)
            .unwrap()
            .unwrap();
        let nominal = FOUR_WAY.predict(&model, &p, &run, None).unwrap();
        assert_eq!(pred.channel("q_m3s"), nominal.channel("q_m3s"));
        // started from the caller's nominal, the same sensitivities, bit for bit
        let (_, again) = FOUR_WAY
            .predict_with_sensitivities(&model, &p, &run, None, &wrt, Some(&nominal))
            .unwrap()
            .unwrap();
        assert_eq!(again, sens);
        for (sym, s) in syms.iter().zip(&sens) {
            let s = &s.channels["q_m3s"];
            let v = p.get(sym).unwrap();
            let h = 1e-5 * v.abs().max(1e-6);
            let at = |x: f64| {
                let mut q = p.clone();
                q.set(sym, x).unwrap();
                let pr = FOUR_WAY.predict(&model, &q, &run, None).unwrap();
                pr.channel("q_m3s").unwrap().to_vec()
            };
            let (up, down) = (at(v + h), at(v - h));
            let fd: Vec<f64> = up
                .iter()
                .zip(&down)
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect();
            let scale = fd.iter().fold(0.0_f64, |m, d| m.max(d.abs()));
            assert!(scale > 0.0, "{sym}");
            for (k, (a, b)) in s.iter().zip(&fd).enumerate() {
                // the tolerance of ehva-sim's statics::sens tests (see there)
                assert!(
                    (a - b).abs() <= 1e-5 * scale,
                    "d/d{sym} row {k}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn the_stand_leaves_dynamic_tests_and_the_initial_pressure_to_finite_differences() {
        let model = Model::new(Params::default(), EffectSet::NONE);
        let p = &model.params;
        let run = leakage_sweep();
        let by_symbol = [Wrt::Param("K_PA")];
        let pa0 = [Wrt::Param("K_PA"), Wrt::InitialPressure];
        assert!(FOUR_WAY
            .predict_with_sensitivities(&model, p, &run, None, &pa0, None)
            .is_none());
        let mut step = run.clone();
        step.test = TestKind::StepResponse;
        assert!(FOUR_WAY
            .predict_with_sensitivities(&model, p, &step, None, &by_symbol, None)
            .is_none());
        let mut flapper = Model::new(Params::default(), EffectSet::NONE);
        flapper.servovalve = ServovalveModel::FlapperNozzle;
        assert!(FOUR_WAY
            .predict_with_sensitivities(&flapper, p, &run, None, &by_symbol, None)
            .is_none());
        // an unknown symbol is the caller's error, not a fallback
        let e = FOUR_WAY
            .predict_with_sensitivities(&model, p, &run, None, &[Wrt::Param("K_XY")], None)
            .unwrap()
            .unwrap_err();
        assert!(e.to_string().contains("K_XY"), "{e}");
        // a 3-way stand answers too, on its measured channel
        let mut nlf = no_load_flow();
        nlf.edge = Some(ehva_data::Edge3::PA);
        let open = Params {
            x0S: 0.0,
            ..Params::default()
        };
        let (_, s) = THREE_WAY
            .predict_with_sensitivities(&model, &open, &nlf, None, &[Wrt::Param("K_QS")], None)
            .unwrap()
            .unwrap();
        let d = &s[0].channels["q_m3s"];
        assert!(d[2] > 0.0 && d[0] == 0.0, "{d:?}");
    }
}
