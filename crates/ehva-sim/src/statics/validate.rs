//! Checks of a static run before the stand solves it: the run's shape and values, the effects
//! a static stand accepts, the parameters the chosen servovalve model and valve need.

use super::{StaticRun, StaticTest, ValveKind};
use crate::effects::{Effect, EffectSet, Target};
use crate::params::Params;
use crate::{Input, ServovalveModel, SimError};

fn invalid(msg: impl Into<String>) -> SimError {
    SimError::InvalidInput(msg.into())
}

/// Checks the run's shape and values; returns the number of rows.
pub(super) fn validate_run(run: &StaticRun) -> Result<usize, SimError> {
    use StaticTest::*;
    match (run.valve, run.test) {
        (ValveKind::ThreeWay, NoLoadFlow { edge: None }) => {
            return Err(invalid(
                "3-way no_load_flow needs the tested edge (PA or AT)",
            ))
        }
        (ValveKind::FourWay, NoLoadFlow { edge: Some(_) }) => {
            return Err(invalid("a tested edge applies to 3-way no_load_flow only"))
        }
        (ValveKind::ThreeWay, BlockedLoadPressure) => {
            return Err(invalid(
                "blocked_load_pressure is a 4-way test (MODEL.md 2.1)",
            ))
        }
        _ => {}
    }
    let (ps, pt) = (run.supply_pressure_pa, run.tank_pressure_pa);
    if !pt.is_finite() {
        return Err(invalid(format!("tank pressure {pt} Pa is not finite")));
    }
    let uses_supply = !(matches!(run.test, NoLoadFlow { .. }) && run.dp_pa.is_some());
    if uses_supply && !(ps.is_finite() && ps >= pt) {
        return Err(invalid(format!(
            "supply pressure {ps} Pa must be finite and not below the tank pressure {pt} Pa"
        )));
    }
    let ni = run.input.len();
    if ni == 0 {
        return Err(invalid("the run has no input samples"));
    }
    let n = match (run.test, run.dp_pa) {
        (PressureFlow, None) => return Err(invalid("pressure_flow needs the valve drop dp_Pa")),
        (PressureFlow, Some(dp)) => {
            if ni != 1 && ni != dp.len() {
                return Err(invalid(format!(
                    "pressure_flow: {ni} input samples for {} rows of dp_Pa (give 1 or {})",
                    dp.len(),
                    dp.len()
                )));
            }
            if dp.is_empty() {
                return Err(invalid("pressure_flow: dp_Pa is empty"));
            }
            dp.len()
        }
        (NoLoadFlow { .. }, Some(dp)) => {
            if dp.len() != ni {
                return Err(invalid(format!(
                    "{} rows of dp_Pa for {ni} input rows",
                    dp.len()
                )));
            }
            if let Some(k) = dp.iter().position(|&d| d.is_nan() || d < 0.0) {
                return Err(invalid(format!(
                    "no_load_flow: valve drop dp_Pa[{k}] = {} is not a non-negative number",
                    dp[k]
                )));
            }
            ni
        }
        (_, Some(_)) => {
            return Err(invalid(format!(
                "dp_Pa does not apply to {}",
                run.test.name()
            )))
        }
        (_, None) => ni,
    };
    if let Some(dp) = run.dp_pa {
        if let Some(k) = dp.iter().position(|d| !d.is_finite()) {
            return Err(invalid(format!("dp_Pa[{k}] = {} is not finite", dp[k])));
        }
    }
    if let Some(k) = run.input.samples().iter().position(|v| !v.is_finite()) {
        return Err(invalid(format!(
            "input[{k}] = {} is not finite",
            run.input.samples()[k]
        )));
    }
    if let Some(t) = run.t_s {
        if t.len() != n {
            return Err(invalid(format!("{} rows of t_s for {n} rows", t.len())));
        }
    }
    Ok(n)
}

pub(super) fn validate_effects(
    model: ServovalveModel,
    effects: EffectSet,
    run: &StaticRun,
) -> Result<(), SimError> {
    for e in effects.iter() {
        if !e.acts_on(Target::StaticStand) {
            let what = if e.acts_on(Target::ErValve) {
                "the static stands of a spool servovalve (MODEL.md 6.4: an effect of the ER \
                 valve)"
            } else {
                "static test stands (MODEL.md 4.1 lists it as a dynamic effect only)"
            };
            return Err(SimError::EffectNotApplicable {
                effect: e.name().to_string(),
                what: what.to_string(),
            });
        }
    }
    if effects.has(Effect::FlowForce) && model == ServovalveModel::TwoStage {
        return Err(SimError::EffectNotApplicable {
            effect: Effect::FlowForce.name().to_string(),
            what: "the two-stage servovalve model (its flow-force stiffness k_ff is intrinsic, \
                   MODEL.md 1.3)"
                .to_string(),
        });
    }
    if effects.has(Effect::SensorLag) {
        let Some(t) = run.t_s else {
            return Err(SimError::EffectNotApplicable {
                effect: Effect::SensorLag.name().to_string(),
                what: format!("a {} run without sample times t_s", run.test.name()),
            });
        };
        if let Some(k) = (1..t.len()).find(|&k| t[k] <= t[k - 1] || !t[k].is_finite()) {
            return Err(invalid(format!(
                "t_s is not strictly increasing at row {k}"
            )));
        }
        if t.first().is_some_and(|t0| !t0.is_finite()) {
            return Err(invalid("t_s[0] is not finite"));
        }
    }
    Ok(())
}

pub(super) fn validate_params(
    p: &Params,
    model: ServovalveModel,
    effects: EffectSet,
    run: &StaticRun,
) -> Result<(), SimError> {
    let check = |sym: &str, nonneg: bool| -> Result<(), SimError> {
        let v = p.get(sym).unwrap_or(f64::NAN);
        if !v.is_finite() || (nonneg && v < 0.0) {
            return Err(SimError::BadParameter {
                symbol: sym.to_string(),
                value: v,
            });
        }
        Ok(())
    };
    for s in ["i_0", "x_max", "p_num"] {
        check(s, s != "i_0")?;
    }
    match model {
        ServovalveModel::Reduced => check("k_x", false)?,
        ServovalveModel::TwoStage => {
            for s in [
                "k_s", "l_s", "chi", "d_d", "l_h", "k_phi", "k_i", "d_s", "xi",
            ] {
                check(s, false)?;
            }
            if p.xi <= 0.0 {
                return Err(SimError::BadParameter {
                    symbol: "xi".into(),
                    value: p.xi,
                });
            }
        }
        ServovalveModel::FlapperNozzle => {
            return Err(SimError::InvalidInput(
                "the static stands of the flapper-nozzle servovalve (MODEL.md 1.4) are \
                 evaluated at its rest state (ehva_sim::flapper), not here"
                    .to_string(),
            ))
        }
    }
    if let Input::Voltage(_) = run.input {
        if !(p.R.is_finite() && p.R > 0.0) {
            return Err(SimError::BadParameter {
                symbol: "R".into(),
                value: p.R,
            });
        }
    }
    let edges: &[&str] = match run.valve {
        ValveKind::ThreeWay => &["K_QS", "K_QT"],
        ValveKind::FourWay => &["K_PA", "K_AT", "K_PB", "K_BT"],
    };
    for s in edges {
        check(s, true)?;
    }
    let laps: &[&str] = match run.valve {
        ValveKind::ThreeWay => &["x0S", "x0T"],
        ValveKind::FourWay => &["x_PA", "x_AT", "x_PB", "x_BT"],
    };
    for s in laps {
        check(s, false)?;
    }
    for e in effects.iter() {
        for ep in e.params() {
            check(ep.symbol, true)?;
        }
    }
    if effects.has(Effect::ClearanceLeakage) {
        check("d_s", true)?;
        if !(p.mu > 0.0 && p.mu.is_finite()) {
            return Err(SimError::BadParameter {
                symbol: "mu".into(),
                value: p.mu,
            });
        }
    }
    Ok(())
}
