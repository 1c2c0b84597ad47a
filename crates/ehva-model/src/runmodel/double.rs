//! The double-acting valve drive (MODEL.md 3.4, kind `valve_drive_double`): the
//! lift trace of [`ehva_sim::drive::double`] with both chamber pressures, returned as
//! [`Prediction::Lift`] (`pb_pa` filled) so that metrics, figures, fit and diagnosis treat it
//! like the single-acting drive's.

use ehva_data::{DeviceKind, Run, TestKind};
use ehva_sim::drive::double::{initial_pressures, simulate_lift_double};
use ehva_sim::{Effect, Params, SimError, Target};

use super::conditions::check_supplied;
use super::device::Device;
use super::{initial_rest_mean, LiftInputs, Model, ModelError, Prediction};

/// The double-acting drive.
pub(super) struct DoubleDrive;

impl Device for DoubleDrive {
    fn kind(&self) -> DeviceKind {
        DeviceKind::ValveDriveDouble
    }

    fn channels(&self, test: TestKind) -> &'static [&'static str] {
        match test {
            TestKind::LiftTrace => &["y_m", "pA_Pa", "pB_Pa", "x_m", "i_A"],
            _ => &[],
        }
    }

    /// MODEL.md 3.4: the dynamic table except `seat_compliance` (not defined for this drive).
    fn effect_applies(&self, e: Effect) -> bool {
        e.acts_on(Target::DriveDouble)
    }

    fn check_run(&self, run: &Run) -> Result<(), ModelError> {
        check_supplied(run, |_| Ok(()))
    }

    /// A lift trace with both chamber pressures. `pa0_pa` as in [`super::predict_from`] (a fit
    /// may estimate chamber A's initial pressure); chamber B starts at the rest mean of the
    /// run's `pB_Pa` samples, read like `pA_Pa` ([`super::initial_chamber_pressure`]), and
    /// either chamber without a measurement by the rule of MODEL.md 3.4
    /// ([`initial_pressures`]).
    fn predict(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
        pa0_pa: Option<f64>,
    ) -> Result<Prediction, ModelError> {
        let sim_err = |source: SimError| ModelError::Sim {
            run: run.id.clone(),
            source,
        };
        let li = LiftInputs::of_run(self.kind(), run)?;
        let measured = |column: &str| initial_rest_mean(run, column).map(|(v, _)| v);
        let (pa0, pb0) = initial_pressures(
            p,
            model.servovalve,
            li.input,
            li.supply_pa,
            pa0_pa.or_else(|| measured("pA_Pa")),
            measured("pB_Pa"),
        );
        let out = simulate_lift_double(p, model.effects, &li.run(pa0), pb0, &li.opts(model))
            .map_err(sim_err)?;
        Ok(Prediction::Lift(out))
    }
}

#[cfg(test)]
mod tests {
    use super::super::{predict as predict_any, Model};
    use super::*;
    use ehva_data::{DeviceKind, Table, TestKind};
    use ehva_sim::EffectSet;

    fn run(with_pb: bool) -> Run {
        let t: Vec<f64> = (0..200).map(|k| k as f64 * 5e-5).collect();
        let u: Vec<f64> = t
            .iter()
            .map(|&t| if t < 2e-3 { 0.0 } else { 10.0 })
            .collect();
        let mut table = Table::new()
            .with("t_s", t.clone())
            .with("u_V", u)
            .with("pA_Pa", vec![1.0e5; t.len()]);
        if with_pb {
            // rest samples 2.1e5, 1.9e5, ... (mean 2e5), then whatever the run measured
            let pb = (0..t.len())
                .map(|k| if k % 2 == 0 { 2.1e5 } else { 1.9e5 })
                .collect();
            table = table.with("pB_Pa", pb);
        }
        let mut r = Run::new("r", TestKind::LiftTrace, table);
        r.conditions.insert("supply_pressure_Pa".into(), 10e6);
        r
    }

    #[test]
    fn both_chambers_start_at_their_rest_means_and_pb_is_a_channel() {
        let model = Model::new(Params::default(), EffectSet::NONE);
        let p = Params::default();
        let pred = predict_any(&model, &p, DeviceKind::ValveDriveDouble, &run(true)).unwrap();
        let Prediction::Lift(out) = &pred else {
            panic!("not a lift prediction")
        };
        assert_eq!(out.pa_pa[0], 1.0e5);
        assert!((out.pb_pa[0] - 2.0e5).abs() < 1e-6, "{}", out.pb_pa[0]);
        assert_eq!(pred.channel("pB_Pa").map(<[f64]>::len), Some(200));
        // without a pB_Pa column chamber B starts by the rule of MODEL.md 3.4 (inlet closed: 0)
        let pred = predict_any(&model, &p, DeviceKind::ValveDriveDouble, &run(false)).unwrap();
        assert_eq!(pred.channel("pB_Pa").unwrap()[0], 0.0);
        // the single-acting drive predicts no pB_Pa
        let pred = predict_any(&model, &p, DeviceKind::ValveDrive, &run(true)).unwrap();
        assert!(pred.channel("pB_Pa").is_none());
    }
}
