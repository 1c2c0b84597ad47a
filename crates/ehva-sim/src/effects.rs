//! The effect catalogue of MODEL.md section 4: named, switchable extensions of the seed model.
//!
//! Names are stable: they are the vocabulary of the command line, reports and tests. Each effect
//! carries its parameters with the value at which it vanishes (its null) and a plausible range
//! for a real bench, which estimation uses as bounds.

use crate::{ServovalveModel, SimError};
use std::fmt;

/// Where an effect applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Domain {
    /// Lift traces (MODEL.md 4.1).
    Dynamic,
    /// Static stands (MODEL.md 4.2).
    Static,
    /// Both tables list it.
    Both,
    /// Servovalve dynamics only (MODEL.md 1.4.2: step and frequency responses of a servovalve).
    Servo,
}

impl Domain {
    pub fn dynamic(self) -> bool {
        matches!(self, Domain::Dynamic | Domain::Both)
    }
    pub fn static_(self) -> bool {
        matches!(self, Domain::Static | Domain::Both)
    }
}

/// What a simulation of this crate runs: each has its own table of the effects that act on it
/// ([`Effect::acts_on`]); the others are refused with `SimError::EffectNotApplicable`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// The static stands of a spool servovalve, 3-way or 4-way (MODEL.md 2.1, table 4.2).
    StaticStand,
    /// Lift traces of the single-acting drive (MODEL.md 3, table 4.1).
    Drive,
    /// Lift traces of the double-acting drive (MODEL.md 3.4: table 4.1 without
    /// `seat_compliance`).
    DriveDouble,
    /// The spool dynamics of a dynamic servovalve test with this servovalve model (MODEL.md
    /// 1.2-1.4 with the effects of 1.4.2). Edges and flow meter are the caller's: they take the
    /// effects of the static stand.
    Spool(ServovalveModel),
    /// The ER valve (MODEL.md 6.4).
    ErValve,
    /// The metering edge law (MODEL.md 2) wherever edges meter: the effects that act on every
    /// edge of a device ([`crate::edges::EdgeLaw`]).
    Edges,
}

/// How a parameter is best searched.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    Linear,
    Log,
}

/// One parameter of an effect.
#[derive(Debug, Clone, Copy)]
pub struct EffectParam {
    pub symbol: &'static str,
    /// Value at which the effect vanishes; `None` when the null is "equal to another
    /// parameter" (`F_s = F_t`) or when this is a secondary parameter (`C_s`, `v_s`, ...)
    /// that has no effect once the primary one is at its null.
    pub null: Option<f64>,
    /// Plausible range on a real bench (bounds for fitting).
    pub lower: f64,
    pub upper: f64,
    pub scale: Scale,
    /// The parameter whose null switches the effect off (the others only shape it).
    pub primary: bool,
}

/// The catalogue entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Effect {
    SupplyDynamics,
    AirEntrainment,
    LaminarTransition,
    ClearanceLeakage,
    SeatCompliance,
    StribeckFriction,
    SensorLag,
    LineDynamics,
    SpoolFlowForce,
    SpringSurge,
    FlowForce,
    SupplyLineLoss,
    Hysteresis,
    PilotFlow,
    /// MODEL.md 6.4: the ER fluid's yield stress (static; `servovalve_er` only).
    ErYieldStress,
    /// MODEL.md 1.4.2: Coulomb friction of the main-stage spool (`F_ts`).
    SpoolFriction,
    /// MODEL.md 1.4.2: the flapper rests off centre between the nozzles (`x_fb`).
    FlapperNullBias,
}

const fn p(
    symbol: &'static str,
    null: Option<f64>,
    lower: f64,
    upper: f64,
    scale: Scale,
    primary: bool,
) -> EffectParam {
    EffectParam {
        symbol,
        null,
        lower,
        upper,
        scale,
        primary,
    }
}

use Scale::{Linear, Log};

impl Effect {
    /// Every effect, in catalogue order.
    pub const ALL: [Effect; 17] = [
        Effect::SupplyDynamics,
        Effect::AirEntrainment,
        Effect::LaminarTransition,
        Effect::ClearanceLeakage,
        Effect::SeatCompliance,
        Effect::StribeckFriction,
        Effect::SensorLag,
        Effect::LineDynamics,
        Effect::SpoolFlowForce,
        Effect::SpringSurge,
        Effect::FlowForce,
        Effect::SupplyLineLoss,
        Effect::Hysteresis,
        Effect::PilotFlow,
        Effect::ErYieldStress,
        Effect::SpoolFriction,
        Effect::FlapperNullBias,
    ];

    /// The stable name.
    pub fn name(self) -> &'static str {
        match self {
            Effect::SupplyDynamics => "supply_dynamics",
            Effect::AirEntrainment => "air_entrainment",
            Effect::LaminarTransition => "laminar_transition",
            Effect::ClearanceLeakage => "clearance_leakage",
            Effect::SeatCompliance => "seat_compliance",
            Effect::StribeckFriction => "stribeck_friction",
            Effect::SensorLag => "sensor_lag",
            Effect::LineDynamics => "line_dynamics",
            Effect::SpoolFlowForce => "spool_flow_force",
            Effect::SpringSurge => "spring_surge",
            Effect::FlowForce => "flow_force",
            Effect::SupplyLineLoss => "supply_line_loss",
            Effect::Hysteresis => "hysteresis",
            Effect::PilotFlow => "pilot_flow",
            Effect::ErYieldStress => "er_yield_stress",
            Effect::SpoolFriction => "spool_friction",
            Effect::FlapperNullBias => "flapper_null_bias",
        }
    }

    /// Parses a stable name.
    pub fn from_name(name: &str) -> Result<Effect, SimError> {
        Effect::ALL
            .iter()
            .copied()
            .find(|e| e.name() == name)
            .ok_or_else(|| SimError::UnknownEffect {
                name: name.to_string(),
                known: Effect::ALL
                    .iter()
                    .map(|e| e.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Where the effect applies.
    pub fn domain(self) -> Domain {
        match self {
            Effect::LaminarTransition | Effect::ClearanceLeakage | Effect::SensorLag => {
                Domain::Both
            }
            Effect::FlowForce
            | Effect::SupplyLineLoss
            | Effect::Hysteresis
            | Effect::PilotFlow
            | Effect::ErYieldStress => Domain::Static,
            Effect::SpoolFriction | Effect::FlapperNullBias => Domain::Servo,
            _ => Domain::Dynamic,
        }
    }

    /// Whether the effect acts on `target`: the one rule the simulations of this crate refuse
    /// effects by.
    pub fn acts_on(self, target: Target) -> bool {
        match target {
            // er_yield_stress is static but belongs to the ER valve (MODEL.md 6.4) alone
            Target::StaticStand => self.domain().static_() && self != Effect::ErYieldStress,
            Target::Drive => self.domain().dynamic(),
            Target::DriveDouble => self.domain().dynamic() && self != Effect::SeatCompliance,
            Target::Spool(ServovalveModel::Reduced) => self == Effect::Hysteresis,
            Target::Spool(ServovalveModel::TwoStage) => {
                matches!(self, Effect::Hysteresis | Effect::SpoolFriction)
            }
            Target::Spool(ServovalveModel::FlapperNozzle) => matches!(
                self,
                Effect::SpoolFriction | Effect::Hysteresis | Effect::FlapperNullBias
            ),
            Target::ErValve => self == Effect::ErYieldStress,
            Target::Edges => matches!(self, Effect::LaminarTransition | Effect::ClearanceLeakage),
        }
    }

    /// One-line physics, for reports and `--help`.
    pub fn summary(self) -> &'static str {
        match self {
            Effect::SupplyDynamics => {
                "supply pressure at the valve sags through a line resistance and capacitance"
            }
            Effect::AirEntrainment => "entrained air softens the oil at low pressure",
            Effect::LaminarTransition => "small openings meter laminarly (flow linear in the drop)",
            Effect::ClearanceLeakage => {
                "laminar leakage through the radial clearance across lapped lands"
            }
            Effect::SeatCompliance => "the seat is a stiff spring-damper; the valve may bounce",
            Effect::StribeckFriction => "piston-seal breakaway friction above the Coulomb level",
            Effect::SensorLag => "first-order lag of the measuring sensor",
            Effect::LineDynamics => {
                "a line with volume and resistance between valve port A and the actuator"
            }
            Effect::SpoolFlowForce => {
                "steady flow force stiffens the spool, reducing its travel under load"
            }
            Effect::SpringSurge => "the spring's own mass oscillates as a second body",
            Effect::FlowForce => "steady flow force reduces the spool travel at high valve drops",
            Effect::SupplyLineLoss => "quadratic pressure loss in the supply line",
            Effect::Hysteresis => "play (backlash) between the command current and the spool",
            Effect::PilotFlow => "constant pilot-stage flow added to the leakage",
            Effect::ErYieldStress => {
                "ER fluid yield stress: a drop plateau the Carreau law lacks (servovalve_er only)"
            }
            Effect::SpoolFriction => {
                "Coulomb friction of the main-stage spool: creeping steps, gain loss at small sweeps"
            }
            Effect::FlapperNullBias => {
                "the flapper rests off centre: flow at zero current, every final value offset"
            }
        }
    }

    /// Parameters with nulls and plausible ranges (MODEL.md 4).
    pub fn params(self) -> &'static [EffectParam] {
        match self {
            Effect::SupplyDynamics => {
                const {
                    &[
                        p("R_s", Some(0.0), 1.0e8, 1.0e12, Log, true),
                        p("C_s", None, 1.0e-14, 1.0e-10, Log, false),
                    ]
                }
            }
            Effect::AirEntrainment => const { &[p("a", Some(0.0), 1.0e-4, 0.1, Log, true)] },
            Effect::LaminarTransition => const { &[p("p_c0", Some(0.0), 1.0e3, 1.0e7, Log, true)] },
            Effect::ClearanceLeakage => const { &[p("c_r", Some(0.0), 1.0e-7, 2.0e-5, Log, true)] },
            Effect::SeatCompliance => {
                const {
                    &[
                        p("k_st", Some(f64::INFINITY), 1.0e5, 1.0e9, Log, true),
                        p("c_st", None, 0.0, 500.0, Linear, false),
                    ]
                }
            }
            Effect::StribeckFriction => {
                const {
                    &[
                        p("F_s", None, 0.0, 200.0, Linear, true),
                        p("v_s", None, 1.0e-4, 0.5, Log, false),
                    ]
                }
            }
            Effect::SensorLag => const { &[p("tau_m", Some(0.0), 1.0e-6, 5.0e-3, Log, true)] },
            Effect::LineDynamics => {
                const {
                    &[
                        p("R_l", Some(0.0), 1.0e7, 1.0e12, Log, true),
                        p("V_l", None, 1.0e-8, 1.0e-4, Log, false),
                    ]
                }
            }
            Effect::SpoolFlowForce => {
                const { &[p("kappa", Some(0.0), 1.0e-10, 1.0e-6, Log, true)] }
            }
            Effect::SpringSurge => {
                const {
                    &[
                        p("m_sp", Some(0.0), 1.0e-3, 0.05, Log, true),
                        p("c_sp", None, 0.0, 50.0, Linear, false),
                    ]
                }
            }
            Effect::FlowForce => const { &[p("kappa", Some(0.0), 1.0e-10, 1.0e-6, Log, true)] },
            Effect::SupplyLineLoss => const { &[p("R_q", Some(0.0), 1.0e9, 1.0e15, Log, true)] },
            Effect::Hysteresis => const { &[p("h", Some(0.0), 1.0e-6, 1.0e-2, Log, true)] },
            Effect::PilotFlow => const { &[p("G_p", Some(0.0), 1.0e-12, 1.0e-8, Log, true)] },
            // MODEL.md 6.4 / docs/READINGS.md "er": tau_y = k_ty e^2, e in kV/mm
            Effect::ErYieldStress => const { &[p("k_ty", Some(0.0), 1.0, 1.0e4, Log, true)] },
            // MODEL.md 1.4.2 (Table 1: F_str = 0, x_fb not in the seed)
            Effect::SpoolFriction => const { &[p("F_ts", Some(0.0), 1.0e-3, 20.0, Log, true)] },
            Effect::FlapperNullBias => {
                const { &[p("x_fb", Some(0.0), -2.0e-5, 2.0e-5, Linear, true)] }
            }
        }
    }
}

impl fmt::Display for Effect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Effect {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Effect::from_name(s)
    }
}

/// A set of switched-on effects (a bit set over [`Effect::ALL`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct EffectSet(u32);

impl EffectSet {
    pub const NONE: EffectSet = EffectSet(0);

    pub fn with(mut self, e: Effect) -> Self {
        self.insert(e);
        self
    }
    pub fn insert(&mut self, e: Effect) {
        self.0 |= 1 << e as u32;
    }
    pub fn remove(&mut self, e: Effect) {
        self.0 &= !(1 << e as u32);
    }
    #[inline]
    pub fn has(self, e: Effect) -> bool {
        self.0 & (1 << e as u32) != 0
    }
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    pub fn iter(self) -> impl Iterator<Item = Effect> {
        Effect::ALL.into_iter().filter(move |e| self.has(*e))
    }
    /// Parses a comma-separated list of stable names (empty string = none).
    pub fn parse_list(list: &str) -> Result<EffectSet, SimError> {
        let mut s = EffectSet::NONE;
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            s.insert(Effect::from_name(name)?);
        }
        Ok(s)
    }
    /// Names, comma-separated, in catalogue order.
    pub fn names(self) -> String {
        self.iter().map(|e| e.name()).collect::<Vec<_>>().join(",")
    }
}

impl FromIterator<Effect> for EffectSet {
    fn from_iter<T: IntoIterator<Item = Effect>>(iter: T) -> Self {
        let mut s = EffectSet::NONE;
        for e in iter {
            s.insert(e);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    #[test]
    fn names_round_trip_and_are_unique() {
        for e in Effect::ALL {
            assert_eq!(Effect::from_name(e.name()).unwrap(), e);
        }
        let s: EffectSet = Effect::ALL.into_iter().collect();
        assert_eq!(s.iter().count(), Effect::ALL.len());
        assert_eq!(EffectSet::parse_list(&s.names()).unwrap(), s);
    }

    #[test]
    fn unknown_name_lists_known() {
        let err = Effect::from_name("stiction").unwrap_err().to_string();
        assert!(err.contains("stribeck_friction"), "{err}");
    }

    #[test]
    fn every_effect_parameter_is_a_symbol_with_sane_range() {
        for e in Effect::ALL {
            assert!(
                e.params().iter().any(|p| p.primary),
                "{e} has no primary parameter"
            );
            for ep in e.params() {
                assert!(Params::is_symbol(ep.symbol), "{e}: {}", ep.symbol);
                assert!(ep.lower < ep.upper, "{e}: {}", ep.symbol);
                if ep.scale == Scale::Log {
                    assert!(ep.lower > 0.0, "{e}: {}", ep.symbol);
                }
            }
        }
    }

    #[test]
    fn every_effect_acts_on_a_target_and_the_tables_nest() {
        use ServovalveModel::*;
        let targets = [
            Target::StaticStand,
            Target::Drive,
            Target::DriveDouble,
            Target::Spool(Reduced),
            Target::Spool(TwoStage),
            Target::Spool(FlapperNozzle),
            Target::ErValve,
            Target::Edges,
        ];
        for e in Effect::ALL {
            assert!(targets.iter().any(|&t| e.acts_on(t)), "{e} acts nowhere");
            // 3.4 leaves effects out of 4.1, adds none
            assert!(
                !e.acts_on(Target::DriveDouble) || e.acts_on(Target::Drive),
                "{e}"
            );
            // the reduced spool's effects are the two-stage spool's, which the flapper's are
            assert!(!e.acts_on(Target::Spool(Reduced)) || e.acts_on(Target::Spool(TwoStage)));
            assert!(!e.acts_on(Target::Spool(TwoStage)) || e.acts_on(Target::Spool(FlapperNozzle)));
            // the edges of the stands and of the drive take the same edge effects
            if e.acts_on(Target::Edges) {
                assert!(
                    e.acts_on(Target::StaticStand) && e.acts_on(Target::Drive),
                    "{e}"
                );
            }
        }
        assert!(!Effect::SeatCompliance.acts_on(Target::DriveDouble));
        assert!(!Effect::ErYieldStress.acts_on(Target::StaticStand));
        assert!(Effect::ErYieldStress.acts_on(Target::ErValve));
        assert!(!Effect::SpoolFriction.acts_on(Target::Spool(Reduced)));
    }

    #[test]
    fn default_params_sit_at_every_null() {
        let p = Params::default();
        for e in Effect::ALL {
            for ep in e.params() {
                if let Some(null) = ep.null {
                    assert_eq!(p.get(ep.symbol).unwrap(), null, "{e}: {}", ep.symbol);
                }
            }
        }
        assert_eq!(p.F_s, p.F_t, "stribeck null is F_s = F_t");
    }
}
