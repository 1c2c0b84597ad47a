//! What a fitted model gets wrong, per run and channel, on every row (SI, `model - data`):
//! RMS and bias; whiteness (autocorrelation with its 95 % band, Ljung-Box); cross-correlation
//! with the input and the model's states; and where in the cycle the error sits.
//!
//! * **Whiteness**: sample autocorrelation at lags `1..=L`, `L = min(40, n/5)`, against the
//!   white-noise band `+-1.96/sqrt(n)`; Ljung-Box `Q` over the same lags, `p = P(chi2_L > Q)`;
//!   white when `p > 0.01`.
//! * **Cross-correlation**: with the run's input (`u_V`, `i_A`, or `dp_Pa` of a pressure-flow
//!   run) and the model's states (lift: `y` true lift, `v` velocity, `p_A`, `x_e` spool;
//!   static: `x_e` spool, `p_A`, the predicted channel), lags `-L..=L`; the peak is
//!   significant above the Bonferroni band `z_{1 - 0.025/(2L+1)} / sqrt(n)`.
//! * **Phases**, lift traces (from the model's own trace): `rest` before the input edge,
//!   `opening` to the first piston-stop event, `overshoot` from there until the valve first
//!   rests at the stop, `hold` until the closing command (the input's first crossing half-way
//!   from its maximum to its final value), `closing` until the first seating after it, then
//!   `seating` (the seat impact and after). Static tests: `null` where the spool opening is
//!   within the largest lap plus 2 % of the travel, `saturation` where the travel is clamped,
//!   `flow` elsewhere.

use std::collections::BTreeMap;

use ehva_data::{DeviceKind, TestKind};
use ehva_estimate::stats::normal_quantile;
use ehva_estimate::{effective_sample_size, lag1_autocorrelation, ParamSet};
use ehva_model::runmodel::{fitted_channels, Prediction};
use ehva_sim::drive::{EventKind, LiftOutput, Mode};
use ehva_sim::metrics::opening_edge_s;
use ehva_sim::{EffectSet, Params};
use rayon::prelude::*;
use serde::Serialize;

use crate::context::Context;
use crate::stats::{acf, ccf_peak, ljung_box};

/// Whiteness of one residual series.
#[derive(Debug, Clone, Serialize)]
pub struct Whiteness {
    pub rho1: f64,
    pub n_eff: f64,
    pub max_lag: usize,
    /// `1.96 / sqrt(n)`.
    pub band95: f64,
    /// Autocorrelation at lags `1..=max_lag`.
    pub acf: Vec<f64>,
    /// Lags outside the band.
    pub outside_band: usize,
    pub ljung_box_q: f64,
    pub ljung_box_p: f64,
    pub white: bool,
}

/// Cross-correlation of the residual with one signal.
#[derive(Debug, Clone, Serialize)]
pub struct XCorr {
    pub signal: String,
    /// Largest `|r|` over the lags, signed.
    pub peak: f64,
    /// Its lag in samples (positive: the signal leads the residual).
    pub lag: i64,
    pub at_zero: f64,
    /// The Bonferroni band over `2L + 1` lags.
    pub band: f64,
    pub significant: bool,
}

/// The error in one phase of the cycle.
#[derive(Debug, Clone, Serialize)]
pub struct PhaseStat {
    pub phase: String,
    pub n: usize,
    pub rms: f64,
    pub bias: f64,
    /// Share of the channel's squared error in this phase.
    pub share: f64,
}

/// One run's channel.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelAnalysis {
    pub n: usize,
    pub rms: f64,
    pub bias: f64,
    pub max_abs: f64,
    pub sigma: f64,
    /// `rms / sigma` (about 1 for a model that fits to the noise).
    pub weighted_rms: f64,
    pub whiteness: Whiteness,
    pub xcorr: Vec<XCorr>,
    pub phases: Vec<PhaseStat>,
    #[serde(skip)]
    pub residuals: Vec<f64>,
}

impl ChannelAnalysis {
    /// The phase of the cycle holding the largest share of the squared error.
    pub fn worst_phase(&self) -> Option<&PhaseStat> {
        self.phases
            .iter()
            .max_by(|a, b| a.share.total_cmp(&b.share))
    }

    /// The cross-correlation of largest magnitude (among the significant ones only, with
    /// `significant_only`).
    pub fn strongest_xcorr(&self, significant_only: bool) -> Option<&XCorr> {
        self.xcorr
            .iter()
            .filter(|x| x.significant || !significant_only)
            .max_by(|a, b| a.peak.abs().total_cmp(&b.peak.abs()))
    }
}

/// One run.
#[derive(Debug, Clone, Serialize)]
pub struct RunAnalysis {
    /// The simulation failed (the model cannot run this run at these parameters).
    pub error: Option<String>,
    /// RMS of `model - data` per channel, SI, every row.
    pub rms: BTreeMap<String, f64>,
    /// Mean of `model - data` per channel.
    pub bias: BTreeMap<String, f64>,
    pub channels: BTreeMap<String, ChannelAnalysis>,
}

fn whiteness(e: &[f64]) -> Whiteness {
    let n = e.len();
    let max_lag = (n / 5).clamp(1, 40);
    let r = acf(e, max_lag);
    let band95 = 1.96 / (n.max(1) as f64).sqrt();
    let (q, p) = ljung_box(&r, n);
    let rho1 = lag1_autocorrelation(e);
    Whiteness {
        rho1,
        n_eff: effective_sample_size(n, rho1),
        max_lag,
        band95,
        outside_band: r.iter().filter(|v| v.abs() > band95).count(),
        acf: r,
        ljung_box_q: q,
        ljung_box_p: p,
        white: p > 0.01,
    }
}

fn xcorr(e: &[f64], signals: &[(&str, Vec<f64>)]) -> Vec<XCorr> {
    let n = e.len();
    let l = (n / 5).clamp(1, 40);
    let band = normal_quantile(1.0 - 0.025 / (2 * l + 1) as f64) / (n.max(1) as f64).sqrt();
    signals
        .iter()
        .filter_map(|(name, s)| {
            let (lag, peak, at_zero) = ccf_peak(e, s, l)?;
            Some(XCorr {
                signal: name.to_string(),
                peak,
                lag,
                at_zero,
                band,
                significant: peak.abs() > band,
            })
        })
        .collect()
}

/// Phase label of every row of a lift trace (see the module docs).
pub fn lift_phases(t: &[f64], input: &[f64], o: &LiftOutput) -> Vec<&'static str> {
    let n = t.len();
    let t_open = opening_edge_s(t, input).unwrap_or(t[0]);
    let u_max = input.iter().cloned().fold(f64::MIN, f64::max);
    let u_end = *input.last().unwrap_or(&0.0);
    let t_close = if u_end < u_max - 1e-9 {
        let thr = 0.5 * (u_max + u_end);
        (0..n)
            .find(|&k| t[k] > t_open && input[k] <= thr)
            .map(|k| t[k])
            .unwrap_or(f64::INFINITY)
    } else {
        f64::INFINITY
    };
    let t_stop = o
        .events
        .iter()
        .find(|e| e.kind == EventKind::PistonStop && e.t_s >= t_open)
        .map(|e| e.t_s)
        .unwrap_or(t_close);
    let t_settle = (0..n)
        .find(|&k| t[k] >= t_stop && o.mode[k] == Mode::AtStop)
        .map(|k| t[k])
        .unwrap_or(t_close)
        .min(t_close);
    let t_seat = o
        .events
        .iter()
        .find(|e| e.kind == EventKind::Seating && e.t_s >= t_close)
        .map(|e| e.t_s)
        .unwrap_or(f64::INFINITY);
    t.iter()
        .map(|&tk| {
            if tk < t_open {
                "rest"
            } else if tk < t_stop {
                "opening"
            } else if tk < t_settle {
                "overshoot"
            } else if tk < t_close {
                "hold"
            } else if tk < t_seat {
                "closing"
            } else {
                "seating"
            }
        })
        .collect()
}

/// Phase label of every row of a static run (see the module docs).
pub fn static_phases(x_m: &[f64], p: &Params, kind: DeviceKind) -> Vec<&'static str> {
    let lap = match kind {
        DeviceKind::ServovalveThreeWay => p.x0S.abs().max(p.x0T.abs()),
        _ => [p.x_PA, p.x_AT, p.x_PB, p.x_BT]
            .iter()
            .fold(0.0f64, |a, v| a.max(v.abs())),
    };
    let null = lap + 0.02 * p.x_max;
    x_m.iter()
        .map(|x| {
            if x.abs() >= p.x_max * (1.0 - 1e-9) {
                "saturation"
            } else if x.abs() <= null {
                "null"
            } else {
                "flow"
            }
        })
        .collect()
}

const LIFT_PHASES: [&str; 6] = ["rest", "opening", "overshoot", "hold", "closing", "seating"];
const STATIC_PHASES: [&str; 3] = ["null", "flow", "saturation"];
const TRACE_PHASES: [&str; 1] = ["run"];

fn phase_stats(res: &[f64], labels: &[&'static str], order: &[&str]) -> Vec<PhaseStat> {
    let total: f64 = res.iter().map(|r| r * r).sum();
    order
        .iter()
        .filter_map(|ph| {
            let v: Vec<f64> = res
                .iter()
                .zip(labels)
                .filter(|(_, l)| *l == ph)
                .map(|(r, _)| *r)
                .collect();
            if v.is_empty() {
                return None;
            }
            let ss: f64 = v.iter().map(|r| r * r).sum();
            Some(PhaseStat {
                phase: ph.to_string(),
                n: v.len(),
                rms: (ss / v.len() as f64).sqrt(),
                bias: v.iter().sum::<f64>() / v.len() as f64,
                share: if total > 0.0 { ss / total } else { 0.0 },
            })
        })
        .collect()
}

/// Named signals (model states) to cross-correlate with.
type Signals<'a> = Vec<(&'a str, &'a [f64])>;

fn analyse_run(
    ctx: &Context,
    effects: EffectSet,
    set: &ParamSet,
    theta: &[f64],
    ri: usize,
) -> RunAnalysis {
    let run = &ctx.ds.runs[ri];
    let fail = |e: String| RunAnalysis {
        error: Some(e),
        rms: BTreeMap::new(),
        bias: BTreeMap::new(),
        channels: BTreeMap::new(),
    };
    let pred = match ctx.predict_run(effects, set, theta, ri, true) {
        Ok(p) => p,
        Err(e) => return fail(e.to_string()),
    };
    let p = match ctx.params_at(set, theta, ri) {
        Ok(p) => p,
        Err(e) => return fail(e.to_string()),
    };
    let input: Option<(&str, &[f64])> = run
        .input()
        .map(|(k, v)| (k.column(), v))
        .or_else(|| run.table.get("dp_Pa").map(|v| ("dp_Pa", v)));
    let (labels, order, states): (Vec<&'static str>, &[&str], Signals) = match &pred {
        Prediction::Lift(o) => {
            let t = run.t_s().unwrap_or(&o.t_s);
            let inp = input.map(|x| x.1).unwrap_or(&[]);
            let labels = if inp.len() == t.len() {
                lift_phases(t, inp, o)
            } else {
                vec!["rest"; t.len()]
            };
            (
                labels,
                &LIFT_PHASES,
                vec![
                    ("y", o.y_true_m.as_slice()),
                    ("v", o.v_m_s.as_slice()),
                    ("pA", o.pa_pa.as_slice()),
                    ("x", o.x_m.as_slice()),
                ],
            )
        }
        Prediction::Static(o) => (
            static_phases(&o.x_m, &p, ctx.ds.device.kind),
            &STATIC_PHASES,
            vec![("x", o.x_m.as_slice()), ("pA", o.pa_pa.as_slice())],
        ),
        // A generic device's traces (step and frequency responses, ...): one phase, no states.
        Prediction::Traces(_) => (
            vec![TRACE_PHASES[0]; run.table.n_rows()],
            &TRACE_PHASES,
            vec![],
        ),
    };
    let mut out = RunAnalysis {
        error: None,
        rms: BTreeMap::new(),
        bias: BTreeMap::new(),
        channels: BTreeMap::new(),
    };
    for ch in fitted_channels(run) {
        let col = run.table.get(ch).expect("measured");
        let Some(m) = pred.channel(ch) else {
            return fail(format!("the model does not predict `{ch}`"));
        };
        let rows: Vec<usize> = (0..col.len()).filter(|&i| col[i].is_finite()).collect();
        let res: Vec<f64> = rows.iter().map(|&i| m[i] - col[i]).collect();
        let n = res.len();
        let nf = n.max(1) as f64;
        let rms = (res.iter().map(|r| r * r).sum::<f64>() / nf).sqrt();
        let bias = res.iter().sum::<f64>() / nf;
        let sigma = ctx.weights.get(&run.id, ch).map_or(f64::NAN, |w| w.sigma);
        let at = |v: &[f64]| -> Vec<f64> { rows.iter().map(|&i| v[i]).collect() };
        let mut signals: Vec<(&str, Vec<f64>)> = Vec::new();
        if let Some((name, v)) = input {
            signals.push((name, at(v)));
        }
        for (name, v) in &states {
            signals.push((name, at(v)));
        }
        if matches!(pred, Prediction::Static(_)) {
            signals.push(("model", at(m)));
        }
        let lab: Vec<&'static str> = rows.iter().map(|&i| labels[i]).collect();
        out.rms.insert(ch.to_string(), rms);
        out.bias.insert(ch.to_string(), bias);
        out.channels.insert(
            ch.to_string(),
            ChannelAnalysis {
                n,
                rms,
                bias,
                max_abs: res.iter().fold(0.0f64, |a, r| a.max(r.abs())),
                sigma,
                weighted_rms: rms / sigma,
                whiteness: whiteness(&res),
                xcorr: xcorr(&res, &signals),
                phases: phase_stats(&res, &lab, order),
                residuals: res,
            },
        );
    }
    out
}

/// Residual analysis of every run of the dataset at the free values `theta` of `set`.
pub fn analyse(
    ctx: &Context,
    effects: EffectSet,
    set: &ParamSet,
    theta: &[f64],
) -> BTreeMap<String, RunAnalysis> {
    let per: Vec<RunAnalysis> = (0..ctx.ds.runs.len())
        .into_par_iter()
        .map(|ri| analyse_run(ctx, effects, set, theta, ri))
        .collect();
    ctx.ds.runs.iter().map(|r| r.id.clone()).zip(per).collect()
}

/// RMS per channel of run `ri` at `theta` on every row (SI); `None` when it cannot simulate.
pub fn run_rms(
    ctx: &Context,
    effects: EffectSet,
    set: &ParamSet,
    theta: &[f64],
    ri: usize,
) -> Option<BTreeMap<String, f64>> {
    let run = &ctx.ds.runs[ri];
    let pred = ctx.predict_run(effects, set, theta, ri, true).ok()?;
    let mut out = BTreeMap::new();
    for ch in fitted_channels(run) {
        let col = run.table.get(ch)?;
        let m = pred.channel(ch)?;
        let (mut ss, mut n) = (0.0, 0usize);
        for i in 0..col.len() {
            if col[i].is_finite() {
                ss += (m[i] - col[i]).powi(2);
                n += 1;
            }
        }
        out.insert(ch.to_string(), (ss / n.max(1) as f64).sqrt());
    }
    Some(out)
}

/// Whether `test` is a static stand test.
pub fn is_static(test: TestKind) -> bool {
    test != TestKind::LiftTrace
}

#[cfg(test)]
mod tests {
    use super::*;
    use ehva_sim::drive::{simulate_lift, LiftRun, SimOptions};
    use ehva_sim::{EffectSet, Input};

    #[test]
    fn lift_phases_follow_the_cycle() {
        let t: Vec<f64> = (0..=800).map(|k| k as f64 * 5e-5).collect();
        let u: Vec<f64> = t
            .iter()
            .map(|&t| {
                if t < 0.002 {
                    0.0
                } else if t < 0.014 {
                    10.0
                } else {
                    -10.0
                }
            })
            .collect();
        let run = LiftRun {
            t_s: &t,
            input: Input::Voltage(&u),
            supply_pressure_pa: 10e6,
            tank_pressure_pa: 0.0,
            spring_preload_n: None,
            pcyl_pa: None,
            pa0_pa: 0.0,
        };
        let o = simulate_lift(
            &Params::default(),
            EffectSet::NONE,
            &run,
            &SimOptions::default(),
        )
        .unwrap();
        let l = lift_phases(&t, &u, &o);
        // in order, each present, never going back
        let order = ["rest", "opening", "overshoot", "hold", "closing", "seating"];
        let idx: Vec<usize> = l
            .iter()
            .map(|p| order.iter().position(|o| o == p).unwrap())
            .collect();
        assert!(idx.windows(2).all(|w| w[1] >= w[0]), "{l:?}");
        for ph in order {
            assert!(l.contains(&ph), "{ph} missing");
        }
        assert_eq!(l[0], "rest");
        assert_eq!(l[39], "rest");
        assert_eq!(*l.last().unwrap(), "seating");
        // the closing command at 14 ms starts the closing phase
        assert_eq!(l[280], "closing");
    }

    #[test]
    fn static_phases_split_null_flow_saturation() {
        let p = Params {
            x0S: 2e-5,
            x0T: 1e-5,
            x_max: 2.5e-4,
            ..Params::default()
        };
        let x = [0.0, 1e-5, 2.4e-5, 3e-5, 1e-4, 2.5e-4, -2.5e-4];
        let l = static_phases(&x, &p, DeviceKind::ServovalveThreeWay);
        assert_eq!(
            l,
            vec![
                "null",
                "null",
                "null",
                "flow",
                "flow",
                "saturation",
                "saturation"
            ]
        );
    }
}
