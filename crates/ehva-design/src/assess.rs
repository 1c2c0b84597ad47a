//! A designed command judged on draws it was not designed on: the nominal prediction, the
//! 95 % band of seating velocity and closing time, the traces with their pointwise band, and
//! how the result degrades as the parameter uncertainty grows.

use rayon::prelude::*;
use serde::Serialize;

use crate::command::ClosingCommand;
use crate::plant::LiftCase;
use crate::search::meets;
use crate::DesignError;

/// A quantity over draws: nominal value, 2.5 and 97.5 percentiles, the worst (largest).
/// `None` where a draw has no value (the valve did not seat).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Band {
    pub nominal: Option<f64>,
    pub p2_5: Option<f64>,
    pub p97_5: Option<f64>,
    pub worst: Option<f64>,
}

/// Linear-interpolation percentile (`q` in 0..=1) of sorted values.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let h = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    Some(sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo]))
}

/// The band of `values` (one per draw, `None` counting as infinitely bad) about `nominal`.
pub fn band(nominal: Option<f64>, values: &[Option<f64>]) -> Band {
    let missing = values.iter().any(|v| v.is_none());
    let mut v: Vec<f64> = values.iter().map(|v| v.unwrap_or(f64::INFINITY)).collect();
    v.sort_by(f64::total_cmp);
    let fin = |x: Option<f64>| x.filter(|x| x.is_finite());
    Band {
        nominal,
        p2_5: fin(percentile(&v, 0.025)),
        p97_5: fin(percentile(&v, 0.975)),
        worst: if missing { None } else { v.last().copied() },
    }
}

/// One simulated trace at the command's rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    pub t_s: Vec<f64>,
    pub u_v: Vec<f64>,
    pub y_m: Vec<f64>,
    pub v_m_s: Vec<f64>,
    pub pa_pa: Vec<f64>,
}

/// A command judged on the nominal model and on a set of draws.
#[derive(Debug, Clone, PartialEq)]
pub struct Assessment {
    pub seating_velocity_m_s: Band,
    pub closing_time_s: Band,
    /// Draws that meet every constraint (seated within the limit, lift held, no re-opening).
    pub draws_meeting: usize,
    /// Draws that also seat at or below the velocity target.
    pub draws_on_target: usize,
    pub draws: usize,
    /// The nominal trace.
    pub nominal: Trace,
    /// Pointwise 2.5 and 97.5 percentiles of lift, velocity and pressure over the draws.
    pub lower: Trace,
    pub upper: Trace,
}

/// Judges `cmd` on draw 0 of `case` (nominal) and on draws `draws`, over the whole grid.
pub fn assess(
    case: &LiftCase,
    cmd: &ClosingCommand,
    draws: &[usize],
    t_max_s: f64,
    target_m_s: f64,
) -> Result<Assessment, DesignError> {
    let run = |d: usize| -> Result<_, DesignError> {
        let (t, u, out) = case.simulate(cmd, d, None)?;
        let o = case.judge(&out, d);
        let tr = Trace {
            t_s: t,
            u_v: u,
            y_m: out.y_true_m,
            v_m_s: out.v_m_s,
            pa_pa: out.pa_pa,
        };
        Ok((o, tr))
    };
    let (nom_o, nominal) = run(0)?;
    let sims: Vec<_> = draws
        .par_iter()
        .map(|&d| run(d))
        .collect::<Result<_, _>>()?;
    let sv: Vec<Option<f64>> = sims.iter().map(|(o, _)| o.seating_velocity_m_s).collect();
    let ct: Vec<Option<f64>> = sims.iter().map(|(o, _)| o.closing_time_s).collect();
    let ok: Vec<bool> = sims.iter().map(|(o, _)| meets(o, t_max_s)).collect();
    let on_target = sims
        .iter()
        .zip(&ok)
        .filter(|((o, _), ok)| **ok && o.seating_velocity_m_s.is_some_and(|v| v <= target_m_s))
        .count();
    let traces: Vec<&Trace> = sims.iter().map(|(_, t)| t).collect();
    let (lower, upper) = envelope(&nominal, &traces);
    Ok(Assessment {
        seating_velocity_m_s: band(nom_o.seating_velocity_m_s, &sv),
        closing_time_s: band(nom_o.closing_time_s, &ct),
        draws_meeting: ok.iter().filter(|b| **b).count(),
        draws_on_target: on_target,
        draws: draws.len(),
        nominal,
        lower,
        upper,
    })
}

/// Pointwise 2.5 / 97.5 % percentiles of the traces (all on the nominal's rows).
fn envelope(nominal: &Trace, traces: &[&Trace]) -> (Trace, Trace) {
    let n = nominal.t_s.len();
    let pick = |f: &dyn Fn(&Trace) -> &Vec<f64>, q: f64| -> Vec<f64> {
        (0..n)
            .map(|k| {
                let mut v: Vec<f64> = traces.iter().map(|t| f(t)[k]).collect();
                v.sort_by(f64::total_cmp);
                percentile(&v, q).unwrap_or(f(nominal)[k])
            })
            .collect()
    };
    let make = |q: f64| Trace {
        t_s: nominal.t_s.clone(),
        u_v: nominal.u_v.clone(),
        y_m: pick(&|t| &t.y_m, q),
        v_m_s: pick(&|t| &t.v_m_s, q),
        pa_pa: pick(&|t| &t.pa_pa, q),
    };
    (make(0.025), make(0.975))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_and_unseated_draws_count_as_worst() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&v, 0.5), Some(3.0));
        assert_eq!(percentile(&v, 0.975), Some(4.9));
        let b = band(Some(2.0), &[Some(1.0), Some(2.0), None]);
        assert_eq!(b.worst, None);
        assert_eq!(b.p97_5, None);
        assert_eq!(b.p2_5, Some(1.05));
        let b = band(Some(2.0), &[Some(1.0), Some(3.0)]);
        assert_eq!(b.worst, Some(3.0));
    }
}
