//! The single-acting valve drive (MODEL.md 3, kind `valve_drive`): lift traces of
//! [`ehva_sim::drive::simulate_lift`], chamber A only.

use ehva_data::{DeviceKind, Run, TestKind};
use ehva_sim::{Effect, Params, SimError, Target};

use super::conditions::check_supplied;
use super::device::Device;
use super::{initial_chamber_pressure, LiftInputs, Model, ModelError, Prediction};

/// The single-acting drive.
pub(super) struct SingleDrive;

impl Device for SingleDrive {
    fn kind(&self) -> DeviceKind {
        DeviceKind::ValveDrive
    }

    fn channels(&self, test: TestKind) -> &'static [&'static str] {
        match test {
            TestKind::LiftTrace => &["y_m", "pA_Pa", "x_m", "i_A"],
            _ => &[],
        }
    }

    /// The dynamic table (MODEL.md 4.1).
    fn effect_applies(&self, e: Effect) -> bool {
        e.acts_on(Target::Drive)
    }

    fn check_run(&self, run: &Run) -> Result<(), ModelError> {
        check_supplied(run, |_| Ok(()))
    }

    fn predict(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
        pa0_pa: Option<f64>,
    ) -> Result<Prediction, ModelError> {
        let li = LiftInputs::of_run(self.kind(), run)?;
        // MODEL.md 3.2 initial state: p_A from the run's samples at rest where it has them.
        let pa0 = pa0_pa
            .or_else(|| initial_chamber_pressure(run).map(|(v, _)| v))
            .unwrap_or(0.0);
        let out = ehva_sim::drive::simulate_lift(p, model.effects, &li.run(pa0), &li.opts(model))
            .map_err(|source: SimError| ModelError::Sim {
            run: run.id.clone(),
            source,
        })?;
        Ok(Prediction::Lift(out))
    }
}
