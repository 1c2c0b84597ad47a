//! The device seam: a device kind is a value behind one small trait ([`Device`]), found by
//! one registry ([`device`]). A new device adds its file under `runmodel/` (its channels, the
//! effects that act on it, what its runs must carry, its prediction) and one arm in
//! [`device`]; fitting, diagnosis, studies and reports reach it through the free functions of
//! [`super`] ([`super::predict_from`], [`super::check_run`], [`super::effect_applies`],
//! [`super::model_channels`]), which ask the registry.
//!
//! The devices: the single-acting drive (`single.rs`, MODEL.md 3), the double-acting drive
//! (`double.rs`, 3.4), the 3-way and 4-way servovalve stands (`stand.rs`, MODEL.md 2; the
//! 4-way's step and frequency responses and the flapper-nozzle model in `dynamic.rs`, 1.2-1.4)
//! and the ER pilot-stage servovalve (`er.rs`, MODEL.md 6).

use ehva_data::{DeviceKind, Run, TestKind};
use ehva_sim::{Effect, Params};

use super::{double, er, single, stand, Model, ModelError, Prediction};

/// What a sensitivity is taken with respect to (issue 13, forward sensitivities).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wrt<'a> {
    /// A model parameter, by its MODEL.md symbol ([`Params::get`]/[`Params::set`]).
    Param(&'a str),
    /// The initial chamber pressure of a lift trace (the `pa0_pa` of [`Device::predict`]).
    InitialPressure,
}

/// The derivative of every predicted channel with respect to one [`Wrt`]: per channel name
/// (as [`Prediction::channel`]), one value per row of the run, in SI units per SI unit.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Sensitivity {
    pub channels: std::collections::BTreeMap<&'static str, Vec<f64>>,
}

/// One kind of device under test: what the model predicts of it and how.
pub trait Device: Sync {
    /// The `[device] kind` this device models.
    fn kind(&self) -> DeviceKind;

    /// The channels the model predicts for a `test` run, in the order they are written
    /// (empty for a test the device does not perform).
    fn channels(&self, test: TestKind) -> &'static [&'static str];

    /// Whether catalogue effect `e` (MODEL.md 4, 6.4) can act on this device.
    fn effect_applies(&self, e: Effect) -> bool;

    /// The name of the effect table `e` belongs to when it is this device's own (an effect no
    /// other device has), for messages about an effect that does not apply elsewhere.
    fn own_table(&self, _e: Effect) -> Option<&'static str> {
        None
    }

    /// Checks that `run` carries every condition and column the model needs; the error names
    /// the run and the missing key.
    fn check_run(&self, run: &Run) -> Result<(), ModelError>;

    /// Simulates `run` (already checked by [`Device::check_run`]) with the run's parameters
    /// `p`; `pa0_pa` is the initial chamber pressure of a lift trace when a fit estimates it
    /// (`None`: from the run).
    fn predict(
        &self,
        model: &Model,
        p: &Params,
        run: &Run,
        pa0_pa: Option<f64>,
    ) -> Result<Prediction, ModelError>;

    /// [`Device::predict`] with the forward sensitivities of its channels with respect to
    /// each of `wrt` (one [`Sensitivity`] per entry, in order), computed from the model's own
    /// sensitivity equations. `nominal`, when given, is this very prediction (the caller has
    /// just made it): a device whose sensitivities do not need the solution's own stepping
    /// (the static stands) starts from it instead of solving again. `None`: this device (or
    /// this run's test) has none, and the caller falls back to finite differences.
    fn predict_with_sensitivities(
        &self,
        _model: &Model,
        _p: &Params,
        _run: &Run,
        _pa0_pa: Option<f64>,
        _wrt: &[Wrt],
        _nominal: Option<&Prediction>,
    ) -> Option<Result<(Prediction, Vec<Sensitivity>), ModelError>> {
        None
    }

    /// Where the prediction of `run` with `p` (made by `pred` when needed) steps in each of
    /// `wrt`: per row, the value of that parameter at which the row's channel jumps, while
    /// between such values the channel does not depend on it (an edge that seals, MODEL.md
    /// 2.1). `None` for a `wrt` the prediction is continuous in (the default: every one).
    fn breakpoints(
        &self,
        _model: &Model,
        _p: &Params,
        _run: &Run,
        _pred: &dyn Fn() -> Result<Prediction, ModelError>,
        wrt: &[Wrt],
    ) -> Result<Vec<Option<Vec<f64>>>, ModelError> {
        Ok(vec![None; wrt.len()])
    }
}

/// The registry: the device of a dataset's kind.
pub fn device(kind: DeviceKind) -> &'static dyn Device {
    match kind {
        DeviceKind::ServovalveThreeWay => &stand::THREE_WAY,
        DeviceKind::ServovalveFourWay => &stand::FOUR_WAY,
        DeviceKind::ValveDrive => &single::SingleDrive,
        DeviceKind::ValveDriveDouble => &double::DoubleDrive,
        DeviceKind::ServovalveEr => &er::ErServovalve,
    }
}

/// Every registered device, in [`DeviceKind::ALL`] order.
pub fn devices() -> impl Iterator<Item = &'static dyn Device> {
    DeviceKind::ALL.into_iter().map(device)
}

/// The error of a test a device does not perform (the readers refuse such runs:
/// `DeviceKind::supports`).
pub(super) fn unsupported(kind: DeviceKind, run: &Run) -> ModelError {
    ModelError::Run {
        run: run.id.clone(),
        message: format!(
            "test `{}` cannot be run on a {kind} (supported: {})",
            run.test,
            kind.supported_tests()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_registry_returns_each_kind_s_own_device() {
        for kind in DeviceKind::ALL {
            assert_eq!(device(kind).kind(), kind);
        }
        assert_eq!(devices().count(), DeviceKind::ALL.len());
    }

    #[test]
    fn a_device_predicts_channels_only_for_the_tests_it_performs() {
        for d in devices() {
            for test in TestKind::ALL {
                if !d.kind().supports(test) {
                    assert!(d.channels(test).is_empty(), "{} {test}", d.kind());
                } else {
                    assert!(!d.channels(test).is_empty(), "{} {test}", d.kind());
                }
            }
        }
    }
}
