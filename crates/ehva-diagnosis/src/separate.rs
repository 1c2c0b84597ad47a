//! Which experiment separates two effects the data cannot tell apart, from their physics
//! (MODEL.md section 4).
//!
//! [`PAIRS`] lists the pairs whose signatures overlap in the usual bench experiments, with the
//! experiment that separates them; [`reveal`] says, per effect, which measurement shows it
//! best, for pairs not in the table.

use ehva_sim::Effect;

/// A pair of effects and the experiment that separates them.
#[derive(Debug, Clone, Copy)]
pub struct Separation {
    pub a: Effect,
    pub b: Effect,
    pub experiment: &'static str,
}

use Effect::*;

/// Pairwise separating experiments.
pub const PAIRS: &[Separation] = &[
    Separation { a: SupplyDynamics, b: LineDynamics, experiment: "measure the supply pressure at the valve inlet (pS_Pa): supply dynamics sags it during opening, a line between valve and actuator does not; a fast full-return closing also separates them (the line resists the return flow, the supply does not take part)" },
    Separation { a: SupplyDynamics, b: SpoolFlowForce, experiment: "record the spool position (x_m) during opening, or repeat at several supply pressures with the supply pressure at the valve measured: flow force shortens the spool travel, a sagging supply does not" },
    Separation { a: LineDynamics, b: SpoolFlowForce, experiment: "record the spool position (x_m): flow force shortens its travel under load, a line does not; or close through a small return opening (mode A), where flow force changes the opening itself" },
    Separation { a: SupplyDynamics, b: AirEntrainment, experiment: "repeat the lift at a higher initial chamber pressure or measure the supply at the valve: entrained air softens the oil only at low pressure, a supply sag scales with the inflow" },
    Separation { a: LineDynamics, b: AirEntrainment, experiment: "a closing with full return opening, or a measurement of the valve-port pressure: a line drops pressure with flow in both directions, air acts only at low pressure" },
    Separation { a: SensorLag, b: LineDynamics, experiment: "vary the sample rate or the trace speed (faster edges), or compare the lift with the pressure: a sensor lag delays the measured lift only, never the chamber pressure" },
    Separation { a: SensorLag, b: SupplyDynamics, experiment: "vary the trace speed or compare lift with chamber pressure: a sensor lag delays the measured lift only" },
    Separation { a: SensorLag, b: SpoolFlowForce, experiment: "vary the sample rate / trace speed, or record the spool position: the lag belongs to the lift sensor, not to the spool" },
    Separation { a: SensorLag, b: Hysteresis, experiment: "sweep at two rates: a sensor lag shifts the up and down branches in proportion to the sweep rate, hysteresis by a fixed current width" },
    Separation { a: SeatCompliance, b: SpringSurge, experiment: "vary the seating speed (closing with full and with overlap-sized return opening) and sample faster than 20 kHz: seat bounce appears only at seating, spring surge also at opening and at the piston stop" },
    Separation { a: StribeckFriction, b: LaminarTransition, experiment: "close through two different small return openings at the same speed: laminar metering depends on the opening, breakaway friction on the speed" },
    Separation { a: StribeckFriction, b: ClearanceLeakage, experiment: "hold the valve closed at null for a longer time with the chamber pressure recorded: clearance leakage sets a rest pressure, friction does not" },
    Separation { a: LaminarTransition, b: ClearanceLeakage, experiment: "internal leakage at null at several supply pressures: clearance leakage flows through closed (overlapped) lands, laminar metering changes only open edges" },
    Separation { a: ClearanceLeakage, b: PilotFlow, experiment: "leakage at several spool positions and supply pressures: pilot flow is the same at every spool position and grows with sqrt(p_S), clearance leakage peaks at null and grows with p_S" },
    Separation { a: LaminarTransition, b: PilotFlow, experiment: "no-load flow near the opening edge at several pressures (laminar metering), against a null leakage test (pilot flow)" },
    Separation { a: FlowForce, b: SupplyLineLoss, experiment: "no-load flow up to spool saturation at several supply pressures, or the supply pressure at the valve: flow force cannot reduce the flow of a saturated spool, a supply-line loss reduces it most there" },
    Separation { a: FlowForce, b: LaminarTransition, experiment: "no-load flow at several supply pressures: flow force reduces large openings at high drops, laminar metering small openings at low drops" },
    Separation { a: SupplyLineLoss, b: LaminarTransition, experiment: "measure the supply pressure at the valve at full flow: the line loss appears there, laminar metering only at small openings" },
    Separation { a: Hysteresis, b: FlowForce, experiment: "sweep the input up and down at one supply pressure: hysteresis opens a loop between the branches, flow force does not" },
    Separation { a: Hysteresis, b: ClearanceLeakage, experiment: "sweep up and down through null: hysteresis shifts the branches by a fixed current, clearance leakage is the same on both" },
    Separation { a: AirEntrainment, b: SpoolFlowForce, experiment: "a pressure-rise test with the actuator blocked at several initial pressures: only entrained air changes the oil stiffness with pressure" },
    Separation { a: ClearanceLeakage, b: LineDynamics, experiment: "record the chamber pressure with the valve held at null: clearance leakage sets a rest pressure between supply and tank" },
];

/// The measurement that reveals one effect best (MODEL.md section 4 physics).
pub fn reveal(e: Effect) -> &'static str {
    match e {
        SupplyDynamics => "the supply pressure at the valve during opening",
        AirEntrainment => {
            "the chamber pressure rise from low pressure (pressure-dependent stiffness)"
        }
        LaminarTransition => "no-load flow near the opening edge at several pressures",
        ClearanceLeakage => "internal leakage at null and the blocked-load pressure gain",
        SeatCompliance => "the lift at seating, sampled fast, after a fast (full-return) closing",
        StribeckFriction => "slow motion: the start of opening and a slow closing",
        SensorLag => "fast edges at two trace speeds or sample rates",
        LineDynamics => "the pressure at the valve port against the chamber pressure",
        SpoolFlowForce => "the spool position under load, at several supply pressures",
        SpringSurge => "the lift after fast events (opening, piston stop), sampled fast",
        SpoolFriction => "a small-amplitude sine sweep against a large one: friction costs gain and adds lag most at small amplitude",
        FlapperNullBias => "the flow and spool position at zero current before a step",
        ErYieldStress => "the ER valve's pressure drop at low flow and high field (the yield plateau)",
        FlowForce => "no-load flow at several supply pressures below spool saturation",
        SupplyLineLoss => "the supply pressure at the valve at large flows",
        Hysteresis => "up-and-down input sweeps",
        PilotFlow => "internal leakage at several supply pressures, away from null",
    }
}

/// The separating experiment of `a` and `b`: the table entry, else both effects' revealing
/// measurements.
pub fn separating_experiment(a: Effect, b: Effect) -> String {
    PAIRS
        .iter()
        .find(|s| (s.a == a && s.b == b) || (s.a == b && s.b == a))
        .map(|s| s.experiment.to_string())
        .unwrap_or_else(|| {
            format!(
                "an experiment that shows one but not the other: for {a}, {}; for {b}, {}",
                reveal(a),
                reveal(b)
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_symmetric_and_covers_the_named_pairs() {
        let s = separating_experiment(LineDynamics, SupplyDynamics);
        assert!(s.contains("supply pressure at the valve"), "{s}");
        assert_eq!(s, separating_experiment(SupplyDynamics, LineDynamics));
        assert!(separating_experiment(SensorLag, Hysteresis).contains("two rates"));
        assert!(separating_experiment(LaminarTransition, ClearanceLeakage)
            .contains("several supply pressures"));
        // fallback names both
        let f = separating_experiment(SpringSurge, PilotFlow);
        assert!(
            f.contains("spring_surge") && f.contains("pilot_flow"),
            "{f}"
        );
        for p in PAIRS {
            assert_ne!(p.a, p.b);
        }
    }
}
