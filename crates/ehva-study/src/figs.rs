//! Maps fit, simulation and diagnosis results onto the report crate's figure structs.
//!
//! Conventions of the report crate: inputs SI; residual = measured - model (the estimation
//! crate's residuals are model - data and are negated here). Model lines of static tests are
//! drawn in order of the input unless the model carries an order-dependent effect
//! (`hysteresis`, `sensor_lag`), where the recording order shows the loop.

use std::collections::BTreeMap;

use crate::Result;

use ehva_data::{Edge3, InputKind, Run, TestKind};
use ehva_diagnosis::Diagnosis;
use ehva_estimate::FitResult;
use ehva_model::datafit::DatasetFit;
use ehva_model::runmodel::Prediction;
use ehva_report::{
    self as rep, Axis, Candidate, CandidateRanking, Color, CorrelationMatrix, Figure,
    FlowCharacteristics, FlowCurve, InputSignal, KinematicTrace, LegendEntry, LiftCase,
    LiftKinematics, ModelComparison, Panel, PressureUnit, Profile, ProfilePlot, ResidualPlot,
    ResidualSeries, Series, SeriesStyle, TraceSource, Unit,
};
use ehva_sim::{Effect, EffectSet, Params};

/// The axis of a channel's values and of its residuals.
pub fn channel_axes(ch: &str) -> (Axis, Axis) {
    match ch {
        "y_m" => (Axis::lift_mm(), Axis::new("lift residual", Unit::um())),
        "pA_Pa" => (
            Axis::new("chamber pressure p_A", Unit::mpa()),
            Axis::new("pressure residual", Unit::bar()),
        ),
        "pB_Pa" => (
            Axis::new("chamber pressure p_B", Unit::mpa()),
            Axis::new("pressure residual", Unit::bar()),
        ),
        "pl_Pa" => (
            Axis::new("load pressure p_L", Unit::mpa()),
            Axis::new("load pressure residual", Unit::bar()),
        ),
        "q_m3s" => (
            Axis::flow_lpm(),
            Axis::new("flow residual", Unit::l_per_min()),
        ),
        "x_m" => (
            Axis::new("spool opening x", Unit::um()),
            Axis::new("spool residual", Unit::um()),
        ),
        "i_A" => (
            Axis::new("coil current i", Unit::ma()),
            Axis::new("current residual", Unit::ma()),
        ),
        other => (
            Axis::new(other, Unit::none()),
            Axis::new(format!("{other} residual"), Unit::none()),
        ),
    }
}

/// Display unit of a channel in tables: symbol and factor from SI.
pub fn channel_unit(ch: &str) -> (&'static str, f64) {
    match ch {
        "y_m" => ("µm", 1e6),
        "pA_Pa" | "pB_Pa" | "pl_Pa" => ("bar", 1e-5),
        "q_m3s" => ("L/min", 6e4),
        "x_m" => ("µm", 1e6),
        "i_A" => ("mA", 1e3),
        _ => ("SI", 1.0),
    }
}

fn order_dependent(effects: EffectSet) -> bool {
    effects.has(Effect::Hysteresis) || effects.has(Effect::SensorLag)
}

/// `(x, y)` sorted by `x` unless `keep` (non-finite pairs dropped).
fn ordered(x: &[f64], y: &[f64], keep: bool) -> (Vec<f64>, Vec<f64>) {
    let mut p: Vec<(f64, f64)> = x
        .iter()
        .zip(y)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (*a, *b))
        .collect();
    if !keep {
        p.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    p.into_iter().unzip()
}

fn input_axis(kind: InputKind) -> Axis {
    match kind {
        InputKind::Voltage => Axis::voltage(),
        InputKind::Current => Axis::current_ma(),
    }
}

/// The abscissa of a static run: its input, or the valve drop of a pressure-flow run.
fn static_x(run: &Run) -> Option<(Axis, &[f64])> {
    if run.test == TestKind::PressureFlow {
        return run
            .table
            .get("dp_Pa")
            .map(|v| (Axis::new("valve drop Δp", Unit::mpa()), v));
    }
    run.input().map(|(k, v)| (input_axis(k), v))
}

/// One run's measured and model values of `ch` (model `None` where it did not simulate).
fn run_channel<'a>(
    run: &'a Run,
    pred: Option<&'a Prediction>,
    ch: &str,
) -> (Option<&'a [f64]>, Option<&'a [f64]>) {
    (run.table.get(ch), pred.and_then(|p| p.channel(ch)))
}

/// What a figure needs of a stage: the dataset, the predictions per run, the effects.
pub struct View<'a> {
    pub ds: &'a ehva_data::Dataset,
    pub preds: Vec<Option<&'a Prediction>>,
    pub effects: EffectSet,
    /// Column titles by run id.
    pub titles: &'a BTreeMap<String, String>,
}

impl View<'_> {
    fn title(&self, run: &Run) -> String {
        self.titles
            .get(&run.id)
            .cloned()
            .unwrap_or_else(|| run.id.clone())
    }
}

/// Seed 000 Fig. 6: 3-way no-load flow characteristics, measured points and model lines.
pub fn flow_characteristics(v: &View, title: &str) -> Result<String> {
    let mut fc = FlowCharacteristics {
        title: title.to_string(),
        input: InputSignal::Voltage,
        pressure_unit: PressureUnit::MPa,
        ..Default::default()
    };
    let keep = order_dependent(v.effects);
    for (run, pred) in v.ds.runs.iter().zip(&v.preds) {
        if run.test != TestKind::NoLoadFlow {
            continue;
        }
        let Some((ik, u)) = run.input() else { continue };
        fc.input = match ik {
            InputKind::Voltage => InputSignal::Voltage,
            InputKind::Current => InputSignal::Current,
        };
        let p =
            run.supply_pressure_pa().unwrap_or(f64::NAN) - run.tank_pressure_pa().unwrap_or(0.0);
        let edge = match run.edge {
            Some(Edge3::AT) => &mut fc.outflow,
            _ => &mut fc.inflow,
        };
        let (meas, model) = run_channel(run, *pred, "q_m3s");
        if let Some(q) = meas {
            edge.measured.push(FlowCurve {
                supply_pressure_pa: p,
                input: u.to_vec(),
                q_m3_s: q.to_vec(),
            });
        }
        if let Some(q) = model {
            let (x, y) = ordered(u, q, keep);
            edge.model.push(FlowCurve {
                supply_pressure_pa: p,
                input: x,
                q_m3_s: y,
            });
        }
    }
    Ok(rep::flow_characteristics(&fc)?)
}

/// Measured points and model lines per run of `test` against the run's abscissa.
fn static_series(v: &View, test: TestKind, ch: &str) -> (Option<Axis>, Vec<Series>) {
    let keep = order_dependent(v.effects);
    let mut axis = None;
    let mut out = Vec::new();
    let runs: Vec<(&Run, Option<&Prediction>)> =
        v.ds.runs
            .iter()
            .zip(v.preds.iter().copied())
            .filter(|(r, _)| r.test == test)
            .collect();
    let many = runs.len() > 1;
    for (k, (run, pred)) in runs.into_iter().enumerate() {
        let Some((ax, x)) = static_x(run) else {
            continue;
        };
        axis.get_or_insert(ax);
        let (meas, model) = run_channel(run, pred, ch);
        let colour = if many {
            Color::Palette(k)
        } else {
            Color::MEASURED
        };
        let name = v.title(run);
        if let Some(y) = meas {
            out.push(
                Series::points(
                    if many {
                        format!("{name} measured")
                    } else {
                        "measured".into()
                    },
                    x.to_vec(),
                    y.to_vec(),
                )
                .with_color(colour),
            );
        }
        if let Some(y) = model {
            let (xs, ys) = ordered(x, y, keep);
            out.push(
                Series::line(
                    if many {
                        format!("{name} model")
                    } else {
                        "model".into()
                    },
                    xs,
                    ys,
                )
                .with_color(if many {
                    Color::Palette(k)
                } else {
                    Color::Palette(0)
                })
                .with_stroke(if many { 2 } else { 3 }),
            );
        }
    }
    (axis, out)
}

/// 4-way flow gain, pressure gain, leakage, or the pressure-flow curve.
pub fn static_figure(v: &View, kind: super::spec::FigureKind, title: &str) -> Result<String> {
    use super::spec::FigureKind as F;
    let (test, ch) = match kind {
        F::FlowGain => (TestKind::NoLoadFlow, "q_m3s"),
        F::PressureGain => (TestKind::BlockedLoadPressure, "pl_Pa"),
        F::Leakage => (TestKind::InternalLeakage, "q_m3s"),
        _ => (TestKind::PressureFlow, "q_m3s"),
    };
    let (axis, series) = static_series(v, test, ch);
    Ok(match kind {
        F::PressureGain => rep::pressure_gain(title, &series, PressureUnit::MPa)?,
        F::Leakage if axis.as_ref().is_none_or(|a| a.unit.symbol == "mA") => {
            rep::leakage(title, &series)?
        }
        _ => {
            let (label, ytitle) = match kind {
                F::FlowGain => ("no-load load flow, ports A and B joined", "load flow q_L"),
                F::Leakage => ("internal leakage, ports blocked", "leakage flow q_L"),
                _ => (
                    "load flow against valve drop at a fixed input",
                    "load flow q_L",
                ),
            };
            let mut p = Panel::new(
                label,
                axis.unwrap_or_else(Axis::current_ma),
                Axis::new(ytitle, Unit::l_per_min()),
            );
            p.series = series;
            p.include_zero_y = true;
            Figure::new(title, vec![p], 1).render()?
        }
    })
}

/// The lift runs a figure shows: the stage's `lift_runs`, else up to three lift runs.
pub fn lift_runs(v: &View, chosen: &[String]) -> Vec<usize> {
    if !chosen.is_empty() {
        return chosen
            .iter()
            .filter_map(|id| v.ds.runs.iter().position(|r| &r.id == id))
            .collect();
    }
    v.ds.runs
        .iter()
        .enumerate()
        .filter(|(_, r)| r.test == TestKind::LiftTrace)
        .map(|(i, _)| i)
        .take(3)
        .collect()
}

/// A simulated trace: velocity is the model's state, acceleration its derivative by the
/// smoothing differentiator over `window_s` (the measurement's window where there is one, so
/// that impacts are smoothed alike in both).
fn sim_trace(
    label: String,
    t: &[f64],
    p: &Prediction,
    window_s: f64,
) -> Result<Option<KinematicTrace>> {
    let Prediction::Lift(o) = p else {
        return Ok(None);
    };
    let (_, a, _) = rep::smooth_derivatives(&o.t_s, &o.v_m_s, window_s)?;
    Ok(Some(KinematicTrace::new(
        label,
        TraceSource::Simulation,
        t.to_vec(),
        o.y_m.clone(),
        o.v_m_s.clone(),
        a,
    )))
}

/// Smoothing window of simulated accelerations without a measurement to match.
const SIM_WINDOW_S: f64 = 0.1e-3;

/// Seed 000 Fig. 7/8: lift, velocity and acceleration; one column per run with measured
/// data (experiment against simulation), or one column with every simulated run overlaid
/// (input sets, where configurations are compared).
pub fn lift_kinematics(v: &View, runs: &[usize], title: &str) -> Result<String> {
    let mut cases = Vec::new();
    let measured_any = runs.iter().any(|&i| {
        v.ds.runs[i]
            .table
            .get("y_m")
            .is_some_and(|y| y.iter().any(|x| x.is_finite()))
    });
    let mut window = None;
    if measured_any {
        for &i in runs {
            let run = &v.ds.runs[i];
            let Some(t) = run.t_s() else { continue };
            let mut traces = Vec::new();
            let w = rep::default_window_s(t);
            if let Some(y) = run.table.get("y_m") {
                window = Some(w);
                traces.push(KinematicTrace::from_lift(
                    "experiment",
                    TraceSource::Experiment,
                    t.to_vec(),
                    y.to_vec(),
                    w,
                )?);
            }
            if let Some(p) = v.preds[i] {
                if let Some(tr) = sim_trace("simulation".into(), t, p, w)? {
                    traces.push(tr);
                }
            }
            cases.push(LiftCase {
                title: v.title(run),
                traces,
            });
        }
    } else {
        let mut traces = Vec::new();
        for &i in runs {
            let run = &v.ds.runs[i];
            let (Some(t), Some(p)) = (run.t_s(), v.preds[i]) else {
                continue;
            };
            if let Some(tr) = sim_trace(v.title(run), t, p, SIM_WINDOW_S)? {
                traces.push(tr);
            }
        }
        cases.push(LiftCase {
            title: String::new(),
            traces,
        });
    }
    let note = match window {
        Some(w) => format!(
            "measured velocity and acceleration: local cubic fit over {} ms; simulated velocity is the model state, its acceleration smoothed alike",
            rep::ticks::format_sig(w * 1e3, 2)
        ),
        None => format!(
            "velocity is the model state; acceleration its smoothed derivative ({} ms)",
            SIM_WINDOW_S * 1e3
        ),
    };
    Ok(rep::lift_kinematics(&LiftKinematics {
        title: title.to_string(),
        cases,
        note,
    })?)
}

/// Chamber pressure against time per lift run: measured (wide grey) and model; with the
/// double-acting drive's `p_B` (MODEL.md 3.4) as a second model colour where it exists.
pub fn chamber_pressure(v: &View, runs: &[usize], title: &str) -> Result<String> {
    let mut panels = Vec::new();
    let has_pb = runs
        .iter()
        .any(|&i| v.preds[i].and_then(|p| p.channel("pB_Pa")).is_some());
    for &i in runs {
        let run = &v.ds.runs[i];
        let Some(t) = run.t_s() else { continue };
        let label = if has_pb {
            "chamber pressures p_A, p_B"
        } else {
            "chamber pressure p_A"
        };
        let mut p = Panel::new(v.title(run), Axis::time_ms(), Axis::new(label, Unit::mpa()));
        if let Some(y) = run.table.get("pB_Pa") {
            p.series.push(
                Series::line("experiment p_B", t.to_vec(), y.to_vec())
                    .with_color(Color::MEASURED_TRACE)
                    .with_stroke(4),
            );
        }
        if let Some(m) = v.preds[i].and_then(|p| p.channel("pB_Pa")) {
            p.series.push(
                Series::line("simulation p_B", t.to_vec(), m.to_vec())
                    .with_color(Color::Palette(1)),
            );
        }
        if let Some(y) = run.table.get("pA_Pa") {
            p.series.push(
                Series::line("experiment", t.to_vec(), y.to_vec())
                    .with_color(Color::MEASURED_TRACE)
                    .with_stroke(4),
            );
        }
        if let Some(m) = v.preds[i].and_then(|p| p.channel("pA_Pa")) {
            p.series.push(
                Series::line("simulation", t.to_vec(), m.to_vec()).with_color(Color::Palette(0)),
            );
        }
        p.legend = Some(Vec::new());
        panels.push(p);
    }
    let cols = panels.len().clamp(1, 2);
    let mut legend = vec![
        LegendEntry::new("experiment", Color::MEASURED_TRACE, rep::Glyph::Line),
        LegendEntry::new("simulation", Color::Palette(0), rep::Glyph::Line),
    ];
    if has_pb {
        legend[1] = LegendEntry::new("simulation p_A", Color::Palette(0), rep::Glyph::Line);
        legend.push(LegendEntry::new(
            "simulation p_B",
            Color::Palette(1),
            rep::Glyph::Line,
        ));
    }
    let mut f = Figure::new(title, panels, cols).with_legend(legend, Vec::new());
    f.panel_height_px = 300;
    Ok(f.render()?)
}

/// Residual records of one channel: per run `(run, x, measured - model)`, with `x` the time
/// when every run has one (`timed`), else the row index.
#[derive(Default)]
pub struct Records {
    pub timed: bool,
    pub runs: Vec<(String, Vec<f64>, Vec<f64>)>,
}

/// The residual figure of one channel.
pub fn residuals(ch: &str, rec: Records, title: &str) -> Result<String> {
    let x = if rec.timed {
        Axis::time_ms()
    } else {
        Axis::sample()
    };
    let series = rec
        .runs
        .into_iter()
        .map(|(label, x, residual)| ResidualSeries { label, x, residual })
        .collect();
    Ok(rep::residuals(&ResidualPlot {
        title: title.to_string(),
        x,
        residual: channel_axes(ch).1,
        series,
        max_lag: 0,
    })?)
}

/// Collects `(run, rows, model - data)` into records per channel.
fn collect<'a>(
    items: impl Iterator<Item = (&'a Run, &'a str, Vec<usize>, &'a [f64])>,
) -> BTreeMap<String, Records> {
    let mut out: BTreeMap<String, Records> = BTreeMap::new();
    type Item<'r> = (&'r Run, Vec<usize>, &'r [f64]);
    let mut raw: BTreeMap<String, Vec<Item>> = BTreeMap::new();
    for (run, ch, rows, r) in items {
        raw.entry(ch.to_string()).or_default().push((run, rows, r));
    }
    for (ch, list) in raw {
        let timed = list.iter().all(|(run, _, _)| run.t_s().is_some());
        let runs = list
            .into_iter()
            .map(|(run, rows, r)| {
                let x = match run.t_s() {
                    Some(t) if timed => rows.iter().map(|&i| t[i]).collect(),
                    _ => rows.iter().map(|&i| i as f64).collect(),
                };
                (run.id.clone(), x, r.iter().map(|v| -v).collect())
            })
            .collect();
        out.insert(ch, Records { timed, runs });
    }
    out
}

/// Residual records of a dataset fit, per channel (all runs, training and held-out).
pub fn fit_records(ds: &ehva_data::Dataset, fit: &DatasetFit) -> BTreeMap<String, Records> {
    collect(ds.runs.iter().flat_map(|run| {
        fit.runs.get(&run.id).into_iter().flat_map(move |rr| {
            rr.channels
                .iter()
                .map(move |(ch, c)| (run, ch.as_str(), c.rows.clone(), c.residuals.as_slice()))
        })
    }))
}

/// Residual records of a diagnosis model (every row with a measurement).
pub fn diag_records(
    ds: &ehva_data::Dataset,
    m: &ehva_diagnosis::ModelReport,
) -> BTreeMap<String, Records> {
    collect(ds.runs.iter().flat_map(|run| {
        m.runs.get(&run.id).into_iter().flat_map(move |ra| {
            ra.channels.iter().filter_map(move |(ch, c)| {
                let rows = measured_rows(run, ch);
                (rows.len() == c.residuals.len()).then_some((
                    run,
                    ch.as_str(),
                    rows,
                    c.residuals.as_slice(),
                ))
            })
        })
    }))
}

/// Rows of `run` with a finite measurement of `ch`.
pub fn measured_rows(run: &Run, ch: &str) -> Vec<usize> {
    run.table
        .get(ch)
        .map(|v| (0..v.len()).filter(|&i| v[i].is_finite()).collect())
        .unwrap_or_default()
}

/// The correlation matrix of the estimates (`None` entries drawn as "–").
pub fn correlation(r: &FitResult, title: &str) -> Result<Option<String>> {
    let c = &r.correlation;
    if c.symbols.len() < 2 {
        return Ok(None);
    }
    Ok(Some(rep::correlation_matrix(&CorrelationMatrix {
        title: title.to_string(),
        names: c.symbols.clone(),
        values: c
            .matrix
            .iter()
            .map(|row| row.iter().map(|v| v.unwrap_or(f64::NAN)).collect())
            .collect(),
    })?))
}

/// A display unit for a parameter's profile axis.
pub fn param_unit(symbol: &str, value: f64) -> Unit {
    let base = symbol.split('@').next().unwrap_or(symbol);
    match Params::unit(base).unwrap_or("-") {
        "m" if value.abs() < 1e-3 => Unit::um(),
        "m" => Unit::mm(),
        "m^3" => Unit::new("cm³", 1e6),
        "Pa" => Unit::mpa(),
        "" | "-" => Unit::none(),
        u => Unit::si(u),
    }
}

/// Profile-likelihood curves of the parameters that have one.
pub fn profiles(r: &FitResult, title: &str) -> Result<Option<String>> {
    let mut out = Vec::new();
    for d in &r.details {
        let Some(p) = &d.profile else { continue };
        if p.points.len() < 3 {
            continue;
        }
        out.push(Profile {
            symbol: d.key.clone(),
            unit: param_unit(&d.key, d.value),
            values: p.points.iter().map(|x| x.value).collect(),
            cost: p.points.iter().map(|x| x.delta_cost).collect(),
            estimate: Some(d.value),
        });
    }
    if out.is_empty() {
        return Ok(None);
    }
    Ok(Some(rep::profile_likelihood(&ProfilePlot {
        title: title.to_string(),
        profiles: out,
        threshold: r.profile_threshold,
        cost_label: "Δ cost = Δ Σ (r/σ)²".into(),
    })?))
}

/// Candidate ranking of one diagnosis step by ΔAIC = AIC(current) − AIC(with the effect).
pub fn candidate_ranking(d: &Diagnosis, step: usize, title: &str) -> Result<Option<String>> {
    let Some(st) = d.steps.iter().find(|s| s.index == step) else {
        return Ok(None);
    };
    if st.candidates.is_empty() {
        return Ok(None);
    }
    let cands = st
        .candidates
        .iter()
        .map(|c| Candidate {
            name: c.effect.clone(),
            score: c.delta_aic.map(|a| -a).unwrap_or(f64::NAN),
            selected: c.selected,
        })
        .collect();
    Ok(Some(rep::candidate_ranking(&CandidateRanking {
        title: title.to_string(),
        score: Axis::new("ΔAIC = AIC(current) − AIC(with the effect)", Unit::none()),
        candidates: cands,
        threshold: Some(0.0),
        threshold_label: "ΔAIC = 0 (no gain)".into(),
    })?))
}

/// The (run, channel) pairs where the extended model changed the training RMS most, best
/// first (at most `n`); the worst-fitting pair when nothing was selected.
pub fn comparison_pairs(d: &Diagnosis, n: usize) -> Vec<(String, String)> {
    let mut pairs: Vec<(f64, String, String)> = Vec::new();
    for (run, chans) in &d.gain.runs {
        for (ch, g) in chans {
            let score = if d.selected.is_empty() {
                d.baseline
                    .runs
                    .get(run)
                    .and_then(|r| r.channels.get(ch))
                    .map(|c| c.weighted_rms)
                    .unwrap_or(0.0)
            } else if g.train_rms_baseline > 0.0 {
                1.0 - g.train_rms_final / g.train_rms_baseline
            } else {
                0.0
            };
            if score.is_finite() {
                pairs.push((score, run.clone(), ch.clone()));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    pairs
        .into_iter()
        .take(if d.selected.is_empty() { 1 } else { n })
        .map(|(_, r, c)| (r, c))
        .collect()
}

/// Measured against baseline and extended model for one run's channel.
pub fn baseline_vs_extended(
    ds: &ehva_data::Dataset,
    d: &Diagnosis,
    run_id: &str,
    ch: &str,
    title: &str,
) -> Result<Option<String>> {
    let Some(run) = ds.run(run_id) else {
        return Ok(None);
    };
    let (Some(b), Some(f)) = (
        d.baseline.runs.get(run_id).and_then(|r| r.channels.get(ch)),
        d.final_model
            .runs
            .get(run_id)
            .and_then(|r| r.channels.get(ch)),
    ) else {
        return Ok(None);
    };
    let rows = measured_rows(run, ch);
    if rows.len() != b.residuals.len() || rows.len() != f.residuals.len() {
        return Ok(None);
    }
    let y = run.table.get(ch).expect("measured");
    let (x_axis, xv): (Axis, Vec<f64>) = if run.test == TestKind::LiftTrace {
        let t = run.t_s().expect("lift traces have t_s");
        (Axis::time_ms(), rows.iter().map(|&i| t[i]).collect())
    } else if let Some((ax, x)) = static_x(run) {
        (ax, rows.iter().map(|&i| x[i]).collect())
    } else {
        (Axis::sample(), rows.iter().map(|&i| i as f64).collect())
    };
    let measured: Vec<f64> = rows.iter().map(|&i| y[i]).collect();
    // residuals are model - data: model = data + residual
    let baseline: Vec<f64> = measured
        .iter()
        .zip(&b.residuals)
        .map(|(m, r)| m + r)
        .collect();
    let extended: Vec<f64> = measured
        .iter()
        .zip(&f.residuals)
        .map(|(m, r)| m + r)
        .collect();
    let (xv, measured, baseline, extended) = if run.test == TestKind::LiftTrace {
        (xv, measured, baseline, extended)
    } else {
        // static: in order of the abscissa, so the model lines do not retrace sweeps
        let mut idx: Vec<usize> = (0..xv.len()).collect();
        idx.sort_by(|&a, &b| xv[a].total_cmp(&xv[b]));
        let pick = |v: &[f64]| idx.iter().map(|&i| v[i]).collect::<Vec<f64>>();
        (pick(&xv), pick(&measured), pick(&baseline), pick(&extended))
    };
    let ext_label = match d.selected.len() {
        0 => "extended (= baseline: nothing selected)".to_string(),
        1 => format!("+ {}", d.selected[0]),
        n => format!("final model ({n} effects)"),
    };
    Ok(Some(rep::baseline_vs_extended(&ModelComparison {
        title: title.to_string(),
        x: x_axis,
        y: channel_axes(ch).0,
        x_values: xv,
        measured,
        baseline,
        extended,
        baseline_label: "baseline".into(),
        extended_label: ext_label,
        measured_style: if run.test == TestKind::LiftTrace {
            SeriesStyle::Line
        } else {
            SeriesStyle::Points
        },
    })?))
}

// --- dynamic servovalve tests (step responses; MODEL.md 1.4, seed 003 Figs. 2-6) ---------

/// One signal of a step response: model channel, panel title, axis and seed 003's figure axis
/// (MODEL.md 1.4.1).
struct StepSignal {
    channels: &'static [&'static str],
    metric: &'static str,
    title: &'static str,
    figure: &'static str,
    axis: fn() -> Axis,
    seed_axis: (f64, f64),
}

const STEP_SIGNALS: &[StepSignal] = &[
    StepSignal {
        channels: &["theta_rel"],
        metric: "theta_rel",
        title: "relative flapper displacement",
        figure: "Fig. 2",
        axis: || Axis::new("r_f θ / x_f0", Unit::none()),
        seed_axis: (-0.05, 0.2),
    },
    StepSignal {
        channels: &["pd_Pa"],
        metric: "pd_Pa",
        title: "spool pressure difference p_d",
        figure: "Fig. 3",
        axis: || Axis::new("p_d", Unit::si("Pa")),
        seed_axis: (0.0, 6000.0),
    },
    StepSignal {
        channels: &["p1L_Pa", "p1D_Pa"],
        metric: "p1L_Pa",
        title: "nozzle pressures p_1L, p_1D",
        figure: "Fig. 4",
        axis: || Axis::new("p_1L, p_1D", Unit::new("kPa", 1e-3)),
        seed_axis: (7.66e5, 7.72e5),
    },
    StepSignal {
        channels: &["x_m"],
        metric: "x_m",
        title: "spool displacement x",
        figure: "Fig. 5",
        axis: || Axis::new("x", Unit::um()),
        seed_axis: (-0.5e-5, 3.5e-5),
    },
    StepSignal {
        channels: &["q_m3s"],
        metric: "q_m3s",
        title: "volume flow Q_SV",
        figure: "Fig. 6",
        axis: || Axis::new("Q_SV", Unit::new("cm³/s", 1e6)),
        seed_axis: (-1e-5, 6e-5),
    },
];

/// A step response in seed 003's layout (Figs. 2-6: one panel per signal the model predicts,
/// two columns), measured (points) against the model (line). For an input set the panels
/// span seed 003's figure axes, widened to the model's range so that nothing is clipped.
pub fn step_traces(v: &View, run_index: usize, title: &str) -> Result<String> {
    let run = &v.ds.runs[run_index];
    let pred = v.preds[run_index];
    let t = run.t_s().unwrap_or(&[]).to_vec();
    let mut panels = Vec::new();
    for (k, sig) in STEP_SIGNALS.iter().enumerate() {
        let mut p = Panel::new(
            format!(
                "{}) {}: {}",
                (b'a' + k as u8) as char,
                sig.figure,
                sig.title
            ),
            Axis::new("t", Unit::ms()),
            (sig.axis)(),
        );
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (j, ch) in sig.channels.iter().enumerate() {
            if let Some(y) = run.table.get(ch) {
                p.series.push(
                    Series::points(format!("{ch} measured"), t.clone(), y.to_vec())
                        .with_color(Color::Palette(j)),
                );
            }
            if let Some(y) = pred.and_then(|p| p.channel(ch)) {
                for &x in y {
                    lo = lo.min(x);
                    hi = hi.max(x);
                }
                p.series.push(
                    Series::line(format!("{ch} model"), t.clone(), y.to_vec())
                        .with_color(Color::Palette(j))
                        .with_stroke(2),
                );
            }
        }
        if p.series.is_empty() {
            continue;
        }
        if v.ds.meta.inputs_only() && lo.is_finite() {
            p.y_range = Some((sig.seed_axis.0.min(lo), sig.seed_axis.1.max(hi)));
        }
        panels.push(p);
    }
    Ok(Figure::new(title, panels, 2).render()?)
}

/// The model's extremes and final value of each step signal against seed 003's figure axes
/// (MODEL.md 1.4.1), from the run's metrics.
pub fn step_table(pred: Option<&Prediction>, run_id: &str) -> Option<rep::Table> {
    let Some(Prediction::Traces(tr)) = pred else {
        return None;
    };
    let mut table = rep::Table::new(&[
        "signal",
        "seed 003",
        "figure axis",
        "model min",
        "model max",
        "t at max [ms]",
        "model final",
        "inside the axis",
    ])
    .with_caption(format!(
        "Run `{run_id}`: the model's extremes and final values against the axes of seed 003's figures (MODEL.md 1.4.1); SI units."
    ));
    let mut any = false;
    for sig in STEP_SIGNALS {
        let mut names = vec![sig.metric];
        if sig.metric == "p1L_Pa" {
            names.push("p1D_Pa");
        }
        for name in names {
            let m = |k: &str| tr.metrics.get(&format!("step.{name}.{k}")).copied();
            let (Some(lo), Some(hi), Some(fin), Some(tm)) =
                (m("min"), m("max"), m("final"), m("t_max_s"))
            else {
                continue;
            };
            any = true;
            let (a, b) = sig.seed_axis;
            let inside = lo >= a && hi <= b;
            table = table.row(vec![
                rep::Cell::code(name),
                rep::Cell::text(sig.figure),
                rep::Cell::text(format!("{a:.4e} .. {b:.4e}")),
                rep::Cell::number(lo).numeric(),
                rep::Cell::number(hi).numeric(),
                rep::Cell::number(tm * 1e3).numeric(),
                rep::Cell::number(fin).numeric(),
                rep::Cell::text(if inside { "yes" } else { "no" }).warn(!inside),
            ]);
        }
    }
    any.then_some(table)
}
