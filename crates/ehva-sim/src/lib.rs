//! # ehva-sim: the physics of electrohydraulic valve drives
//!
//! Implements `MODEL.md` (`../shared/MODEL.md`): the coil and servovalve
//! (section 1), metering edges with laps (2), the static test stands (2.1), the hybrid
//! single-acting valve drive (3) and every effect of the catalogue (4) as a switchable extension.
//! Parameters are addressed by their section 5 symbols. This crate does no I/O: callers pass
//! arrays in and get arrays out.

pub mod drive;
pub mod edges;
pub mod effects;
pub mod er;
pub mod flapper;
pub mod freqresp;
pub mod integrate;
pub mod metrics;
pub mod params;
pub mod roots;
pub mod servovalve;
pub mod statics;

pub use effects::{Domain, Effect, EffectSet, Target};
pub use params::{ParamInfo, Params, SYMBOLS};

/// Errors of the physics layer.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SimError {
    #[error("unknown parameter symbol `{0}` (see MODEL.md section 5)")]
    UnknownParameter(String),
    #[error("parameter `{symbol}` = {value} is outside its physical range (it must be finite, and positive where the physics needs it)")]
    BadParameter { symbol: String, value: f64 },
    #[error("unknown effect `{name}`; known effects: {known}")]
    UnknownEffect { name: String, known: String },
    #[error("effect `{effect}` does not apply to {what}")]
    EffectNotApplicable { effect: String, what: String },
    #[error("invalid input: {0}")]
    InvalidInput(String),
    #[error("integration failed at t = {t_s} s: {reason}")]
    Integration { t_s: f64, reason: String },
    #[error("steady state not found: {0}")]
    NoSteadyState(String),
}

/// Which servovalve model drives the spool (MODEL.md 1.2 or 1.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ServovalveModel {
    /// Second-order lag from current to spool position (MODEL.md 1.2); the default for fitting.
    #[default]
    Reduced,
    /// Armature and spool with mechanical feedback (MODEL.md 1.3, seed 000 eqs. 1 and 3).
    TwoStage,
    /// Flapper-nozzle two-stage servovalve with pilot pressures (MODEL.md 1.4, seed 003):
    /// dynamic servovalve tests only (`flapper`); `[device] pilot_model =
    /// "flapper_nozzle_seed003"`.
    FlapperNozzle,
}

/// The electrical input of a run, sampled at the run's rows (or time points).
#[derive(Debug, Clone, Copy)]
pub enum Input<'a> {
    /// Coil voltage `u_V` [V]: the coil (MODEL.md 1.1) turns it into current.
    Voltage(&'a [f64]),
    /// Coil current `i_A` [A] given directly (current-driven amplifier): the coil is skipped.
    Current(&'a [f64]),
}

impl Input<'_> {
    pub fn len(&self) -> usize {
        match self {
            Input::Voltage(v) | Input::Current(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn samples(&self) -> &[f64] {
        match self {
            Input::Voltage(v) | Input::Current(v) => v,
        }
    }
}
