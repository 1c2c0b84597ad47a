//! What a run must carry for the model to be evaluated on it: the one rule, used by
//! [`super::predict_from`] before it simulates and by `ehva validate`, `fit` and `diagnose`
//! before they start (so that a missing condition is named with its run and key up front, not
//! reported as a failed evaluation in the middle of a multi-start).
//!
//! DATA.md's required conditions are checked by the readers; each device adds what its physics
//! needs beyond them ([`super::Device::check_run`]). For the devices fed from a supply
//! ([`check_supplied`]): the supply pressure of a `pressure_flow` run too (the absolute
//! pressure level of the leaking edges, MODEL.md 2), the fixed input of a `pressure_flow` run,
//! an input column and, for lift traces, `t_s`, the device's own (the edge of a 3-way
//! `no_load_flow` run), and `[run.params]` keys that are section 5 symbols; the ER valve's are
//! in `er.rs`.

use ehva_data::{DeviceKind, Run, TestKind};

use super::{run_overrides, ModelError};

/// Checks that run `run` of a `kind` dataset carries every condition and column the model
/// needs; the error names the run and the missing key. Each device decides
/// ([`super::Device::check_run`]).
pub fn check_run(kind: DeviceKind, run: &Run) -> Result<(), ModelError> {
    super::device(kind).check_run(run)
}

/// What a run of a device fed from a supply (the drives, the 3-way and 4-way stands) must
/// carry: the supply pressure, `t_s` of a lift trace, the fixed input of a `pressure_flow` run
/// or else an input column; then the device's `own` conditions; then `[run.params]` keys that
/// are section 5 symbols.
pub(super) fn check_supplied(
    run: &Run,
    own: impl FnOnce(&Run) -> Result<(), ModelError>,
) -> Result<(), ModelError> {
    let bad = |message: String| ModelError::Run {
        run: run.id.clone(),
        message,
    };
    if run.supply_pressure_pa().is_none() {
        return Err(bad(format!(
            "the model needs `supply_pressure_Pa` for this run (a {} run; the condition is missing)",
            run.test
        )));
    }
    if run.test == TestKind::LiftTrace && run.t_s().is_none() {
        return Err(bad("a lift trace needs a `t_s` column".into()));
    }
    if run.test == TestKind::PressureFlow {
        if run.fixed_input().is_none() {
            return Err(bad(
                "a pressure_flow run needs `input_A` or `input_V`".into()
            ));
        }
    } else if run.test.needs_input_column() && run.input().is_none() {
        return Err(bad("no input column (`u_V` or `i_A`)".into()));
    }
    own(run)?;
    run_overrides(run)?;
    Ok(())
}

/// [`check_run`] over every run of a dataset: the first failure.
pub fn check_dataset(ds: &ehva_data::Dataset) -> Result<(), ModelError> {
    ds.runs
        .iter()
        .try_for_each(|r| check_run(ds.device.kind, r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ehva_data::Table;
    use std::collections::BTreeMap;

    fn pressure_flow(supply: Option<f64>) -> Run {
        let mut conditions = BTreeMap::new();
        conditions.insert("input_A".to_string(), 0.025);
        conditions.insert("tank_pressure_Pa".to_string(), 0.0);
        if let Some(s) = supply {
            conditions.insert("supply_pressure_Pa".to_string(), s);
        }
        let mut r = Run::new(
            "performance",
            TestKind::PressureFlow,
            Table::new()
                .with("dp_Pa", vec![0.0, 1e6])
                .with("q_m3s", vec![1e-4, 9e-5]),
        );
        r.conditions = conditions;
        r
    }

    #[test]
    fn a_pressure_flow_run_without_supply_is_refused_naming_run_and_key() {
        let e = check_run(DeviceKind::ServovalveFourWay, &pressure_flow(None)).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("`performance`") && msg.contains("supply_pressure_Pa"),
            "{msg}"
        );
        assert!(e.is_bad_input());
        check_run(DeviceKind::ServovalveFourWay, &pressure_flow(Some(2e7))).unwrap();
    }

    #[test]
    fn a_pressure_flow_run_without_its_fixed_input_is_refused() {
        let mut r = pressure_flow(Some(2e7));
        r.conditions.remove("input_A");
        let msg = check_run(DeviceKind::ServovalveFourWay, &r)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("input_A"), "{msg}");
    }
}
