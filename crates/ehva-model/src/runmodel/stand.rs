//! The 3-way and 4-way servovalves on their static stands (MODEL.md 2, kinds
//! `servovalve_3way` and `servovalve_4way`): no-load flow, blocked-load pressure, internal
//! leakage and pressure-flow runs of [`statics::simulate_static`]. The 4-way's step and
//! frequency responses, and every stand of the flapper-nozzle model (MODEL.md 1.4), are
//! `dynamic.rs`'s.

use ehva_data::{DeviceKind, Run, TestKind};
use ehva_sim::statics::{self, StaticTest, ValveKind};
use ehva_sim::{Effect, Params, ServovalveModel, SimError, Target};

use super::conditions::check_supplied;
use super::device::{unsupported, Device};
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
}

impl Stand {
    /// A static stand run (MODEL.md 2) of the reduced or two-stage servovalve.
    fn predict_static(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
    ) -> Result<Prediction, ModelError> {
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
        let out = statics::simulate_static(p, model.servovalve, effects, &sr).map_err(
            |source: SimError| ModelError::Sim {
                run: run.id.clone(),
                source,
            },
        )?;
        Ok(Prediction::Static(out))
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
}
