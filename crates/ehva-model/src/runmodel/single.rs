//! The single-acting valve drive (MODEL.md 3, kind `valve_drive`): lift traces of
//! [`ehva_sim::drive::simulate_lift`], chamber A only; with forward sensitivities from
//! [`ehva_sim::drive::sens::simulate_lift_sens`] (issue 13).

use ehva_data::{DeviceKind, Run, TestKind};
use ehva_sim::drive::sens::{simulate_lift_sens, Direction, LiftSensitivity};
use ehva_sim::{Effect, Params, SimError, Target};

use super::conditions::check_supplied;
use super::device::{Device, Sensitivity, Wrt};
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
        let pa0 = initial_pressure(run, pa0_pa);
        let out = ehva_sim::drive::simulate_lift(p, model.effects, &li.run(pa0), &li.opts(model))
            .map_err(sim_err(run))?;
        Ok(Prediction::Lift(out))
    }

    /// Every parameter and the initial pressure, by the staggered direct method of
    /// `ehva_sim::drive::sens`; increments of `1e-7` of the value (of the default range where
    /// the value is 0, [`crate::datafit::default_bounds`]; `1e-2 Pa` on at least 0.1 MPa).
    fn predict_with_sensitivities(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
        pa0_pa: Option<f64>,
        wrt: &[Wrt],
        // the staggered sensitivities step with the nominal: it is integrated again
        _nominal: Option<&Prediction>,
    ) -> Option<Result<(Prediction, Vec<Sensitivity>), ModelError>> {
        let go = || {
            let li = LiftInputs::of_run(self.kind(), run)?;
            let pa0 = initial_pressure(run, pa0_pa);
            let dirs = wrt
                .iter()
                .map(|w| direction(p, pa0, w).map_err(sim_err(run)))
                .collect::<Result<Vec<_>, _>>()?;
            let (out, sens) =
                simulate_lift_sens(p, model.effects, &li.run(pa0), &li.opts(model), &dirs)
                    .map_err(sim_err(run))?;
            Ok((
                Prediction::Lift(out),
                sens.into_iter().map(sensitivity).collect(),
            ))
        };
        Some(go())
    }
}

/// MODEL.md 3.2 initial state: `p_A` as given, else from the run's samples at rest where it
/// has them.
fn initial_pressure(run: &Run, pa0_pa: Option<f64>) -> f64 {
    pa0_pa
        .or_else(|| initial_chamber_pressure(run).map(|(v, _)| v))
        .unwrap_or(0.0)
}

fn sim_err(run: &Run) -> impl Fn(SimError) -> ModelError + '_ {
    move |source| ModelError::Sim {
        run: run.id.clone(),
        source,
    }
}

/// Relative increment of the directional differences (see `ehva_sim::drive::sens`).
const REL_INCREMENT: f64 = 1e-7;

fn direction<'w>(p: &Params, pa0: f64, w: &Wrt<'w>) -> Result<Direction<'w>, SimError> {
    Ok(match *w {
        Wrt::Param(symbol) => {
            let v = p
                .get(symbol)
                .ok_or_else(|| SimError::UnknownParameter(symbol.to_string()))?;
            let scale = if v != 0.0 {
                v.abs()
            } else {
                crate::datafit::default_bounds(symbol)
                    .map_or(1.0, |(lo, hi, _)| (hi - lo).abs().max(lo.abs()))
            };
            Direction::Param {
                symbol,
                step: REL_INCREMENT * scale,
            }
        }
        Wrt::InitialPressure => Direction::InitialPressure {
            step_pa: REL_INCREMENT * pa0.abs().max(1e5),
        },
    })
}

fn sensitivity(s: LiftSensitivity) -> Sensitivity {
    let mut out = Sensitivity::default();
    out.channels.insert("y_m", s.y_m);
    out.channels.insert("pA_Pa", s.pa_pa);
    out.channels.insert("x_m", s.x_m);
    out.channels.insert("i_A", s.i_a);
    out
}
