//! The figures a hydraulics engineer expects, each returning an SVG document.
//!
//! All inputs are SI; each figure picks engineering display units (mm, ms, L/min, bar or
//! MPa, mA, m/s, m/s²) and prints them on every axis. Non-finite values are skipped (they
//! break lines), empty inputs draw a panel saying "no data", mismatched lengths are a
//! [`ReportError::LengthMismatch`]; nothing here panics on data.

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::Color as _;
use serde::{Deserialize, Serialize};

use crate::plot::{
    draw_err, draw_figure_title, draw_legend, draw_no_data, fit_text, legend_width, render_svg,
    rgb, text_width, AxisScale, Figure, Panel, DESC_SIZE, FONT, LEGEND_SIZE, MUTED, TEXT,
    TICK_SIZE,
};
use crate::series::{drawable, Band, Color, Glyph, LegendEntry, RefLine, Series, SeriesStyle};
use crate::smooth::smooth_derivatives;
use crate::ticks::{format_sig, format_tick};
use crate::units::{Axis, PressureUnit, Unit};
use crate::ReportError;

fn check_len(what: impl Into<String>, expected: usize, got: usize) -> Result<(), ReportError> {
    if expected != got {
        return Err(ReportError::LengthMismatch {
            what: what.into(),
            expected,
            got,
        });
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Flow characteristics (seed 000 Fig. 6)

/// Which input the abscissa of a static characteristic is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum InputSignal {
    /// Coil current, SI A, shown in mA.
    #[default]
    Current,
    /// Input voltage, V.
    Voltage,
}

impl InputSignal {
    /// The axis for this input.
    pub fn axis(self) -> Axis {
        match self {
            InputSignal::Current => Axis::current_ma(),
            InputSignal::Voltage => Axis::voltage(),
        }
    }
}

/// One flow characteristic at one supply pressure: input (A or V) against flow (m³/s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlowCurve {
    /// Supply pressure, Pa (groups measured points with the model line of the same colour).
    pub supply_pressure_pa: f64,
    /// Input, A or V per [`FlowCharacteristics::input`].
    pub input: Vec<f64>,
    /// Flow through the tested edge, m³/s.
    pub q_m3_s: Vec<f64>,
}

/// Measured points and model lines of one edge.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FlowEdge {
    /// Measured characteristics (drawn as markers).
    pub measured: Vec<FlowCurve>,
    /// Model characteristics (drawn as lines).
    pub model: Vec<FlowCurve>,
}

/// Seed 000 Fig. 6: no-load flow characteristics, outflow (edge A→T) and inflow (P→A).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FlowCharacteristics {
    /// Figure title.
    pub title: String,
    /// Abscissa.
    pub input: InputSignal,
    /// Unit of the supply pressures in the legend.
    pub pressure_unit: PressureUnit,
    /// a) outflow from the actuator, edge A→T.
    pub outflow: FlowEdge,
    /// b) inflow to the actuator, edge P→A.
    pub inflow: FlowEdge,
}

/// Flow characteristics: q [L/min] against input, markers measured and lines model, one
/// colour per supply pressure; a panel per edge that has data (outflow A→T, inflow P→A).
pub fn flow_characteristics(fc: &FlowCharacteristics) -> Result<String, ReportError> {
    let all = || {
        fc.outflow
            .measured
            .iter()
            .chain(&fc.outflow.model)
            .chain(&fc.inflow.measured)
            .chain(&fc.inflow.model)
    };
    for c in all() {
        check_len(
            format!("flow curve at {} Pa", c.supply_pressure_pa),
            c.input.len(),
            c.q_m3_s.len(),
        )?;
    }
    // One colour per supply pressure (rounded to 1 kPa), in increasing pressure.
    let mut pressures: Vec<i64> = all()
        .filter(|c| c.supply_pressure_pa.is_finite())
        .map(|c| (c.supply_pressure_pa / 1e3).round() as i64)
        .collect();
    pressures.sort_unstable();
    pressures.dedup();
    let color_of = |p: f64| {
        let k = (p / 1e3).round() as i64;
        match pressures.binary_search(&k) {
            Ok(i) if p.is_finite() => Color::Palette(i),
            _ => Color::Palette(6),
        }
    };
    let mut panels = Vec::new();
    for (title, edge) in [
        ("a) outflow from the actuator, edge A→T", &fc.outflow),
        ("b) inflow to the actuator, edge P→A", &fc.inflow),
    ] {
        if edge.measured.is_empty() && edge.model.is_empty() {
            continue;
        }
        let mut p = Panel::new(title, fc.input.axis(), Axis::flow_lpm());
        p.include_zero_y = true;
        for c in &edge.measured {
            p.series.push(
                Series::points("", c.input.clone(), c.q_m3_s.clone())
                    .with_color(color_of(c.supply_pressure_pa)),
            );
        }
        for c in &edge.model {
            p.series.push(
                Series::line("", c.input.clone(), c.q_m3_s.clone())
                    .with_color(color_of(c.supply_pressure_pa)),
            );
        }
        p.legend = Some(Vec::new());
        panels.push(p);
    }
    // Shared legend: one colour per supply pressure, then what markers and lines are.
    let mut legend: Vec<LegendEntry> = pressures
        .iter()
        .map(|&k| {
            let pa = k as f64 * 1e3;
            LegendEntry::new(
                format!("p_S = {}", fc.pressure_unit.format(pa)),
                color_of(pa),
                Glyph::LineMarker,
            )
        })
        .collect();
    let any_measured = !(fc.outflow.measured.is_empty() && fc.inflow.measured.is_empty());
    let any_model = !(fc.outflow.model.is_empty() && fc.inflow.model.is_empty());
    if any_measured {
        legend.push(LegendEntry::new(
            "measured",
            Color::Palette(6),
            Glyph::Marker,
        ));
    }
    if any_model {
        legend.push(LegendEntry::new("model", Color::Palette(6), Glyph::Line));
    }
    if panels.is_empty() {
        panels.push(Panel::new(
            "flow characteristics",
            fc.input.axis(),
            Axis::flow_lpm(),
        ));
    }
    Figure::new(&fc.title, panels, 1)
        .with_legend(legend, Vec::new())
        .render()
}

// ---------------------------------------------------------------------------------------------
// Lift, velocity, acceleration (seed 000 Fig. 7/8)

/// Where a kinematic trace comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TraceSource {
    /// Simulated: drawn in a palette colour.
    Simulation,
    /// Measured: drawn near-black.
    Experiment,
}

/// Lift, velocity and acceleration over time, SI (m, m/s, m/s², s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KinematicTrace {
    /// Legend text.
    pub label: String,
    /// Simulation or experiment.
    pub source: TraceSource,
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Lift, m.
    pub lift_m: Vec<f64>,
    /// Velocity, m/s (same length as `t_s`).
    pub velocity_m_s: Vec<f64>,
    /// Acceleration, m/s² (same length as `t_s`).
    pub acceleration_m_s2: Vec<f64>,
}

impl KinematicTrace {
    /// A trace with its own velocity and acceleration (e.g. the simulator's states).
    pub fn new(
        label: impl Into<String>,
        source: TraceSource,
        t_s: Vec<f64>,
        lift_m: Vec<f64>,
        velocity_m_s: Vec<f64>,
        acceleration_m_s2: Vec<f64>,
    ) -> Self {
        Self {
            label: label.into(),
            source,
            t_s,
            lift_m,
            velocity_m_s,
            acceleration_m_s2,
        }
    }

    /// A trace from a lift record alone: velocity and acceleration by the smoothing
    /// differentiator ([`smooth_derivatives`], local cubic over `window_s`); the lift panel
    /// shows the lift as recorded.
    pub fn from_lift(
        label: impl Into<String>,
        source: TraceSource,
        t_s: Vec<f64>,
        lift_m: Vec<f64>,
        window_s: f64,
    ) -> Result<Self, ReportError> {
        let (_, v, a) = smooth_derivatives(&t_s, &lift_m, window_s)?;
        Ok(Self::new(label, source, t_s, lift_m, v, a))
    }
}

/// One column of the lift figure (seed 000 Fig. 7a or 7b).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LiftCase {
    /// Column title, e.g. `return opening equal to the overlap`.
    pub title: String,
    /// Traces, drawn in order (experiment first puts it underneath).
    pub traces: Vec<KinematicTrace>,
}

/// Seed 000 Fig. 7/8: lift, velocity and acceleration against time, one column per case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LiftKinematics {
    /// Figure title.
    pub title: String,
    /// Columns.
    pub cases: Vec<LiftCase>,
    /// Note after the legend, e.g. how measured derivatives were made.
    pub note: String,
}

/// Three stacked panels per case: lift [mm], velocity [m/s], acceleration [m/s²] against
/// time [ms]; experiments as a wide grey line under the simulations' palette-coloured ones
/// (both stay visible where they agree); time axes aligned; one legend for all columns.
pub fn lift_kinematics(lk: &LiftKinematics) -> Result<String, ReportError> {
    let cases: Vec<LiftCase> = if lk.cases.is_empty() {
        vec![LiftCase {
            title: String::new(),
            traces: Vec::new(),
        }]
    } else {
        lk.cases.clone()
    };
    let cols = cases.len();
    let mut rows: [Vec<Panel>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    let mut legend: Vec<LegendEntry> = Vec::new();
    for (ci, case) in cases.iter().enumerate() {
        for tr in &case.traces {
            let n = tr.t_s.len();
            check_len(format!("lift of trace '{}'", tr.label), n, tr.lift_m.len())?;
            check_len(
                format!("velocity of trace '{}'", tr.label),
                n,
                tr.velocity_m_s.len(),
            )?;
            check_len(
                format!("acceleration of trace '{}'", tr.label),
                n,
                tr.acceleration_m_s2.len(),
            )?;
        }
        let t_range = case
            .traces
            .iter()
            .flat_map(|t| t.t_s.iter().copied())
            .filter(|t| t.is_finite())
            .fold(None, |r: Option<(f64, f64)>, t| {
                Some(r.map_or((t, t), |(a, b)| (a.min(t), b.max(t))))
            })
            .filter(|(a, b)| b > a);
        let letter = (b'a' + (ci % 26) as u8) as char;
        let title = if case.title.is_empty() {
            if cols > 1 {
                format!("{letter})")
            } else {
                String::new()
            }
        } else if cols > 1 {
            format!("{letter}) {}", case.title)
        } else {
            case.title.clone()
        };
        let axes = [Axis::lift_mm(), Axis::velocity(), Axis::acceleration()];
        let mut sim = 0;
        let styles: Vec<(Color, u32)> = case
            .traces
            .iter()
            .map(|t| match t.source {
                TraceSource::Experiment => (Color::MEASURED_TRACE, 4),
                TraceSource::Simulation => {
                    sim += 1;
                    (Color::Palette(sim - 1), 2)
                }
            })
            .collect();
        for (tr, (c, _)) in case.traces.iter().zip(&styles) {
            let glyph = Glyph::Line;
            if !tr.label.is_empty()
                && !legend
                    .iter()
                    .any(|e: &LegendEntry| e.label == tr.label && e.color == *c)
            {
                legend.push(LegendEntry::new(tr.label.clone(), *c, glyph));
            }
        }
        for (ri, axis) in axes.into_iter().enumerate() {
            let mut p = Panel::new(
                if ri == 0 {
                    title.clone()
                } else {
                    String::new()
                },
                Axis::time_ms(),
                axis,
            );
            p.x_range = t_range;
            for (tr, (c, w)) in case.traces.iter().zip(&styles) {
                let y = match ri {
                    0 => &tr.lift_m,
                    1 => &tr.velocity_m_s,
                    _ => &tr.acceleration_m_s2,
                };
                p.series.push(
                    Series::line(tr.label.clone(), tr.t_s.clone(), y.clone())
                        .with_color(*c)
                        .with_stroke(*w),
                );
            }
            p.legend = Some(Vec::new());
            rows[ri].push(p);
        }
    }
    let panels: Vec<Panel> = rows.into_iter().flatten().collect();
    let notes = if lk.note.is_empty() {
        Vec::new()
    } else {
        vec![lk.note.clone()]
    };
    let mut f = Figure::new(&lk.title, panels, cols).with_legend(legend, notes);
    f.panel_height_px = 270;
    f.render()
}

// ---------------------------------------------------------------------------------------------
// Residuals and whiteness

/// Sample autocorrelation `r_k = sum e_t e_{t+k} / sum e_t^2` of the mean-removed finite
/// residuals, `k = 0..=max_lag` (pairs with a non-finite member are left out; fewer than 2
/// finite values gives an empty vector).
pub fn autocorrelation(r: &[f64], max_lag: usize) -> Vec<f64> {
    let finite: Vec<f64> = r.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.len() < 2 {
        return Vec::new();
    }
    let mean = finite.iter().sum::<f64>() / finite.len() as f64;
    let e: Vec<f64> = r.iter().map(|v| v - mean).collect();
    let c0: f64 = e.iter().filter(|v| v.is_finite()).map(|v| v * v).sum();
    if c0 <= 0.0 {
        return Vec::new();
    }
    (0..=max_lag.min(r.len() - 1))
        .map(|k| {
            let ck: f64 = e[..e.len() - k]
                .iter()
                .zip(&e[k..])
                .filter(|(a, b)| a.is_finite() && b.is_finite())
                .map(|(a, b)| a * b)
                .sum();
            ck / c0
        })
        .collect()
}

/// One residual record: residual (SI) against its abscissa (time s or sample index).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualSeries {
    /// Legend text (a run id).
    pub label: String,
    /// Abscissa, SI.
    pub x: Vec<f64>,
    /// Residual = measured - model, SI.
    pub residual: Vec<f64>,
}

/// Residuals and their whiteness.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualPlot {
    /// Figure title.
    pub title: String,
    /// Abscissa, e.g. [`Axis::time_ms`] or [`Axis::sample`].
    pub x: Axis,
    /// Residual axis, e.g. `Axis::new("lift residual", Unit::mm())`.
    pub residual: Axis,
    /// Records.
    pub series: Vec<ResidualSeries>,
    /// Largest lag of the autocorrelation; 0 picks min(50, n/4).
    pub max_lag: usize,
}

/// Residual against time/sample, and the autocorrelation against lag with the whiteness
/// band `±1.96/sqrt(n)` (95 % for white noise; `n` the smallest record's finite count, the
/// widest band). The notes count the lags `k >= 1` outside it per record.
pub fn residuals(rp: &ResidualPlot) -> Result<String, ReportError> {
    for s in &rp.series {
        check_len(
            format!("residual series '{}'", s.label),
            s.x.len(),
            s.residual.len(),
        )?;
    }
    let mut top = Panel::new("residual", rp.x.clone(), rp.residual.clone());
    top.hlines
        .push(RefLine::new(0.0, "").with_color(Color::Rgb(60, 60, 60)));
    for (k, s) in rp.series.iter().enumerate() {
        let n = s.residual.iter().filter(|v| v.is_finite()).count();
        let style = if n <= 1500 {
            SeriesStyle::Points
        } else {
            SeriesStyle::Line
        };
        let rms = (s
            .residual
            .iter()
            .filter(|v| v.is_finite())
            .map(|v| v * v)
            .sum::<f64>()
            / n.max(1) as f64)
            .sqrt();
        let label = if n > 0 {
            format!(
                "{} (RMS {} {})",
                s.label,
                format_sig(rms * rp.residual.unit.per_si, 3),
                rp.residual.unit.symbol
            )
        } else {
            s.label.clone()
        };
        top.series.push(
            Series::new(label, s.x.clone(), s.residual.clone(), style)
                .with_color(Color::Palette(k)),
        );
    }
    let mut acf = Panel::new(
        "autocorrelation (whiteness)",
        Axis::new("lag k", Unit::none()),
        Axis::new("autocorrelation r_k", Unit::none()),
    );
    let n_min = rp
        .series
        .iter()
        .map(|s| s.residual.iter().filter(|v| v.is_finite()).count())
        .filter(|&n| n >= 2)
        .min();
    let mut notes = Vec::new();
    if let Some(n) = n_min {
        let band = 1.96 / (n as f64).sqrt();
        acf.bands.push(Band {
            lo: -band,
            hi: band,
            label: format!("±1.96/√n (n = {n})"),
            color: Color::Palette(5),
        });
        acf.hlines
            .push(RefLine::new(0.0, "").with_color(Color::Rgb(60, 60, 60)));
        for (k, s) in rp.series.iter().enumerate() {
            let n_s = s.residual.iter().filter(|v| v.is_finite()).count();
            let max_lag = if rp.max_lag == 0 {
                (n_s / 4).clamp(1, 50)
            } else {
                rp.max_lag
            };
            let r = autocorrelation(&s.residual, max_lag);
            if r.len() < 2 {
                continue;
            }
            let outside = r[1..].iter().filter(|v| v.abs() > band).count();
            notes.push(format!(
                "{}: {} of {} lags outside",
                s.label,
                outside,
                r.len() - 1
            ));
            let lags: Vec<f64> = (0..r.len()).map(|k| k as f64).collect();
            let style = if rp.series.len() == 1 {
                SeriesStyle::Stems
            } else {
                SeriesStyle::LinePoints
            };
            acf.series
                .push(Series::new(s.label.clone(), lags, r, style).with_color(Color::Palette(k)));
        }
        if !notes.is_empty() {
            notes.push("(white noise: about 5 %)".into());
        }
    }
    acf.notes = notes;
    let mut f = Figure::new(&rp.title, vec![top, acf], 1);
    f.panel_height_px = 330;
    f.render()
}

// ---------------------------------------------------------------------------------------------
// Candidate ranking

/// One candidate effect of a diagnosis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Effect name (MODEL.md section 4).
    pub name: String,
    /// Score, larger is better (e.g. ΔAIC = AIC(baseline) - AIC(with the effect)); NaN when
    /// the candidate could not be scored.
    pub score: f64,
    /// The diagnosis selected it.
    pub selected: bool,
}

/// A diagnosis's candidate ranking.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CandidateRanking {
    /// Figure title.
    pub title: String,
    /// Score axis, e.g. `Axis::new("ΔAIC vs baseline", Unit::none())`.
    pub score: Axis,
    /// Candidates in any order (drawn best first).
    pub candidates: Vec<Candidate>,
    /// Significance threshold on the score (e.g. 10), drawn as a dashed line.
    pub threshold: Option<f64>,
    /// Legend text of the threshold.
    pub threshold_label: String,
}

/// Horizontal bars of the score per effect, best on top, with the significance line;
/// selected candidates in blue, others above the threshold in sky blue, below it in grey.
pub fn candidate_ranking(cr: &CandidateRanking) -> Result<String, ReportError> {
    let mut cands: Vec<&Candidate> = cr.candidates.iter().collect();
    cands.sort_by(|a, b| match (drawable(a.score), drawable(b.score)) {
        (true, true) => b.score.total_cmp(&a.score),
        (true, false) => std::cmp::Ordering::Less,
        (false, true) => std::cmp::Ordering::Greater,
        (false, false) => a.name.cmp(&b.name),
    });
    let n = cands.len();
    let row_h = 30u32;
    let title_h = if cr.title.is_empty() { 0 } else { 36 };
    let width = 1100u32;
    let height = title_h + 40 + (n.max(2) as u32) * row_h + 70;
    let threshold = cr.threshold.filter(|t| drawable(*t));
    let selected_c = Color::Palette(0);
    let above_c = Color::Palette(5);
    let below_c = Color::Rgb(170, 170, 170);
    let mut legend = vec![LegendEntry::new("selected", selected_c, Glyph::Box)];
    if threshold.is_some() {
        legend.push(LegendEntry::new("above threshold", above_c, Glyph::Box));
        legend.push(LegendEntry::new("below threshold", below_c, Glyph::Box));
        legend.push(LegendEntry::new(
            if cr.threshold_label.is_empty() {
                "threshold"
            } else {
                &cr.threshold_label
            },
            Color::REFERENCE,
            Glyph::Dashed,
        ));
    } else {
        legend.push(LegendEntry::new("not selected", above_c, Glyph::Box));
    }
    render_svg(&cr.title, (width, height), |root| {
        let body = draw_figure_title(root, &cr.title, title_h)?;
        let body = body.margin(6, 4, 6, 6);
        let (bw, _) = body.dim_in_pixel();
        let lw = legend_width(&legend, &[], bw);
        let (plot, leg) = body.split_horizontally(bw - lw);
        draw_legend(root, &leg, &legend, &[], 10)?;
        if n == 0 {
            return draw_no_data(&plot, "no candidates");
        }
        let mut lo = 0.0f64;
        let mut hi = 0.0f64;
        for c in &cands {
            if drawable(c.score) {
                lo = lo.min(c.score);
                hi = hi.max(c.score);
            }
        }
        if let Some(t) = threshold {
            lo = lo.min(t);
            hi = hi.max(t);
        }
        let (lo, hi) = crate::plot::padded_range(lo, hi, 0.06);
        let xs = AxisScale::new((lo, hi), cr.score.unit.per_si, 8);
        let name_w = cands
            .iter()
            .map(|c| text_width(&c.name, TICK_SIZE + 1.0))
            .max()
            .unwrap_or(40)
            .clamp(60, 330)
            + 24;
        let mut chart = ChartBuilder::on(&plot)
            .margin_top(10)
            .margin_right(70)
            .x_label_area_size(48)
            .y_label_area_size(name_w)
            .build_cartesian_2d(xs.range.0..xs.range.1, 0f64..n as f64)
            .map_err(draw_err)?;
        let xd = xs.decimals;
        let xfmt = move |v: &f64| format_tick(*v, xd);
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(0)
            .x_labels(xs.n_ticks)
            .max_light_lines(0)
            .bold_line_style(RGBColor(225, 225, 225))
            .axis_style(RGBColor(60, 60, 60))
            .x_label_formatter(&xfmt)
            .label_style((FONT, TICK_SIZE).into_font().color(&TEXT))
            .axis_desc_style((FONT, DESC_SIZE).into_font().color(&TEXT))
            .x_desc(cr.score.text(xs.exp10))
            .draw()
            .map_err(draw_err)?;
        let f = xs.factor;
        let zero = 0.0f64.clamp(xs.range.0, xs.range.1);
        let name_font = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font())
            .color(&TEXT)
            .pos(Pos::new(HPos::Right, VPos::Center));
        let name_bold = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font().style(FontStyle::Bold))
            .color(&TEXT)
            .pos(Pos::new(HPos::Right, VPos::Center));
        let value_font = TextStyle::from((FONT, TICK_SIZE).into_font())
            .color(&MUTED)
            .pos(Pos::new(HPos::Left, VPos::Center));
        for (i, c) in cands.iter().enumerate() {
            // Row i from the top.
            let y_top = (n - i) as f64 - 0.18;
            let y_bot = (n - i - 1) as f64 + 0.18;
            let y_mid = (n - i) as f64 - 0.5;
            let (px, py) = chart.backend_coord(&(xs.range.0, y_mid));
            let (_, _) = (px, py);
            let label = fit_text(&c.name, name_w - 16, TICK_SIZE + 1.0);
            root.draw_text(
                &label,
                if c.selected { &name_bold } else { &name_font },
                (px - 10, py),
            )
            .map_err(draw_err)?;
            if !drawable(c.score) {
                let (zx, zy) = chart.backend_coord(&(zero, y_mid));
                let zx = match threshold {
                    Some(t) => zx.max(chart.backend_coord(&(t * f, y_mid)).0),
                    None => zx,
                };
                root.draw_text("not scored", &value_font, (zx + 6, zy))
                    .map_err(draw_err)?;
                continue;
            }
            let v = c.score * f;
            let color = if c.selected {
                selected_c
            } else if threshold.is_none_or(|t| c.score >= t) {
                above_c
            } else {
                below_c
            };
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(zero, y_bot), (v, y_top)],
                    rgb(color).filled(),
                )))
                .map_err(draw_err)?;
            // The value right of the bar end, and right of the threshold line if it is near.
            let (mut ex, ey) = chart.backend_coord(&(v.max(zero), y_mid));
            let text = format_sig(c.score * cr.score.unit.per_si, 3);
            if let Some(t) = threshold {
                let (tx, _) = chart.backend_coord(&(t * f, y_mid));
                let tw = text_width(&text, TICK_SIZE);
                if ex <= tx + 3 && ex + 6 + tw >= tx - 3 {
                    ex = tx;
                }
            }
            root.draw_text(&text, &value_font, (ex + 6, ey))
                .map_err(draw_err)?;
        }
        // Zero line and threshold.
        chart
            .draw_series(LineSeries::new(
                vec![(zero, 0.0), (zero, n as f64)],
                RGBColor(60, 60, 60).stroke_width(1),
            ))
            .map_err(draw_err)?;
        if let Some(t) = threshold {
            let v = t * f;
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(v, 0.0), (v, n as f64)],
                    7,
                    5,
                    rgb(Color::REFERENCE).stroke_width(2),
                ))
                .map_err(draw_err)?;
        }
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------
// Baseline against extended model

/// Measured data against the baseline and the extended model on one abscissa.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelComparison {
    /// Figure title.
    pub title: String,
    /// Abscissa.
    pub x: Axis,
    /// Ordinate (the measured quantity).
    pub y: Axis,
    /// Abscissa values, SI (NaN breaks lines, e.g. between runs).
    pub x_values: Vec<f64>,
    /// Measured, SI.
    pub measured: Vec<f64>,
    /// Baseline model at the same points, SI.
    pub baseline: Vec<f64>,
    /// Extended model at the same points, SI.
    pub extended: Vec<f64>,
    /// Legend text of the baseline, e.g. `baseline`.
    pub baseline_label: String,
    /// Legend text of the extended model, e.g. `+ clearance_leakage`.
    pub extended_label: String,
    /// How measured data are drawn ([`SeriesStyle::Points`] or [`SeriesStyle::Line`]).
    pub measured_style: SeriesStyle,
}

/// Two panels: measured, baseline (vermillion, dashed) and extended model (blue); below, the
/// residuals of both with their RMS in the legend.
pub fn baseline_vs_extended(mc: &ModelComparison) -> Result<String, ReportError> {
    let n = mc.x_values.len();
    check_len("measured against x", n, mc.measured.len())?;
    check_len("baseline against x", n, mc.baseline.len())?;
    check_len("extended against x", n, mc.extended.len())?;
    let base_c = Color::Palette(1);
    let ext_c = Color::Palette(0);
    let bl = if mc.baseline_label.is_empty() {
        "baseline"
    } else {
        &mc.baseline_label
    };
    let el = if mc.extended_label.is_empty() {
        "extended"
    } else {
        &mc.extended_label
    };
    let mut top = Panel::new("measured and models", mc.x.clone(), mc.y.clone());
    top.series.push(
        Series::new(
            "measured",
            mc.x_values.clone(),
            mc.measured.clone(),
            mc.measured_style,
        )
        .with_color(Color::MEASURED),
    );
    top.series
        .push(Series::dashed(bl, mc.x_values.clone(), mc.baseline.clone()).with_color(base_c));
    top.series
        .push(Series::line(el, mc.x_values.clone(), mc.extended.clone()).with_color(ext_c));
    let res = |m: &[f64]| -> Vec<f64> { mc.measured.iter().zip(m).map(|(a, b)| a - b).collect() };
    let rms = |r: &[f64]| {
        let f: Vec<f64> = r.iter().copied().filter(|v| v.is_finite()).collect();
        if f.is_empty() {
            f64::NAN
        } else {
            (f.iter().map(|v| v * v).sum::<f64>() / f.len() as f64).sqrt()
        }
    };
    let rb = res(&mc.baseline);
    let re = res(&mc.extended);
    let unit = &mc.y.unit;
    let fmt_rms = |v: f64| format!("RMS {} {}", format_sig(v * unit.per_si, 3), unit.symbol);
    let mut bottom = Panel::new(
        "residual = measured − model",
        mc.x.clone(),
        Axis::new(format!("residual of {}", mc.y.label), unit.clone()),
    );
    bottom
        .hlines
        .push(RefLine::new(0.0, "").with_color(Color::Rgb(60, 60, 60)));
    let res_style = if mc.measured_style == SeriesStyle::Points {
        SeriesStyle::Points
    } else {
        SeriesStyle::Line
    };
    bottom.series.push(
        Series::new(
            format!("{bl}: {}", fmt_rms(rms(&rb))),
            mc.x_values.clone(),
            rb,
            res_style,
        )
        .with_color(base_c),
    );
    bottom.series.push(
        Series::new(
            format!("{el}: {}", fmt_rms(rms(&re))),
            mc.x_values.clone(),
            re,
            res_style,
        )
        .with_color(ext_c),
    );
    let mut f = Figure::new(&mc.title, vec![top, bottom], 1);
    f.panel_height_px = 330;
    f.render()
}

// ---------------------------------------------------------------------------------------------
// Correlation matrix

/// A parameter correlation matrix.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CorrelationMatrix {
    /// Figure title.
    pub title: String,
    /// Parameter symbols, one per row and column.
    pub names: Vec<String>,
    /// Row-major `n x n` correlations in [-1, 1] (NaN: not available).
    pub values: Vec<Vec<f64>>,
}

/// Diverging colour of a correlation: blue (-1), white (0), vermillion (+1); colour-blind safe.
fn corr_color(r: f64) -> RGBColor {
    if !r.is_finite() {
        return RGBColor(215, 215, 215);
    }
    let r = r.clamp(-1.0, 1.0);
    let (end, t) = if r < 0.0 {
        ((0.0, 114.0, 178.0), -r)
    } else {
        ((213.0, 94.0, 0.0), r)
    };
    let mix = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    RGBColor(mix(255.0, end.0), mix(255.0, end.1), mix(255.0, end.2))
}

/// Heat map with the value in every cell, a colour bar, and |r| >= 0.95 off the diagonal in
/// bold (nearly collinear parameters).
pub fn correlation_matrix(cm: &CorrelationMatrix) -> Result<String, ReportError> {
    let n = cm.names.len();
    check_len("correlation matrix rows", n, cm.values.len())?;
    for (i, row) in cm.values.iter().enumerate() {
        check_len(format!("correlation matrix row {i}"), n, row.len())?;
    }
    let cell = ((560 / n.max(1)) as i32).clamp(36, 72);
    let label_w = cm
        .names
        .iter()
        .map(|s| text_width(s, TICK_SIZE + 1.0))
        .max()
        .unwrap_or(30)
        .min(220)
        + 18;
    let title_h: i32 = if cm.title.is_empty() { 0 } else { 36 };
    let col_labels_rotated = cm.names.iter().any(|s| text_width(s, TICK_SIZE) > cell - 4);
    let bottom_h = if col_labels_rotated { label_w + 10 } else { 34 };
    let grid = cell * n.max(1) as i32;
    let width = (label_w + grid + 230).max(520) as u32;
    let height = (title_h + 20 + grid + bottom_h + 20).max(260) as u32;
    render_svg(&cm.title, (width, height), |root| {
        draw_figure_title(root, &cm.title, title_h as u32)?;
        let x0 = label_w + 10;
        let y0 = title_h + 16;
        if n == 0 {
            let area = root.margin(title_h as u32, 0, 0, 0);
            return draw_no_data(&area, "no parameters");
        }
        let name_font = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font())
            .color(&TEXT)
            .pos(Pos::new(HPos::Right, VPos::Center));
        for (i, name) in cm.names.iter().enumerate() {
            let yc = y0 + i as i32 * cell + cell / 2;
            root.draw_text(
                &fit_text(name, label_w - 14, TICK_SIZE + 1.0),
                &name_font,
                (x0 - 8, yc),
            )
            .map_err(draw_err)?;
            for j in 0..n {
                let r = cm.values[i][j];
                let (cx, cy) = (x0 + j as i32 * cell, y0 + i as i32 * cell);
                root.draw(&Rectangle::new(
                    [(cx, cy), (cx + cell, cy + cell)],
                    corr_color(r).filled(),
                ))
                .map_err(draw_err)?;
                let txt = if r.is_finite() {
                    format!("{:.2}", r)
                } else {
                    "–".into()
                };
                let txt = if txt == "-0.00" {
                    "0.00".to_string()
                } else {
                    txt
                };
                let strong = r.is_finite() && i != j && r.abs() >= 0.95;
                let fg = if r.is_finite() && r.abs() > 0.6 {
                    WHITE
                } else {
                    TEXT
                };
                let size = if cell >= 50 {
                    TICK_SIZE + 1.0
                } else {
                    TICK_SIZE - 1.0
                };
                let font = (FONT, size).into_font();
                let font = if strong {
                    font.style(FontStyle::Bold)
                } else {
                    font
                };
                let style = TextStyle::from(font)
                    .color(&fg)
                    .pos(Pos::new(HPos::Center, VPos::Center));
                root.draw_text(&txt, &style, (cx + cell / 2, cy + cell / 2))
                    .map_err(draw_err)?;
            }
        }
        // Grid lines and frame.
        for k in 0..=n as i32 {
            let grey = RGBColor(255, 255, 255).stroke_width(1);
            root.draw(&PathElement::new(
                vec![(x0, y0 + k * cell), (x0 + grid, y0 + k * cell)],
                grey,
            ))
            .map_err(draw_err)?;
            root.draw(&PathElement::new(
                vec![(x0 + k * cell, y0), (x0 + k * cell, y0 + grid)],
                grey,
            ))
            .map_err(draw_err)?;
        }
        root.draw(&Rectangle::new(
            [(x0, y0), (x0 + grid, y0 + grid)],
            RGBColor(90, 90, 90).stroke_width(1),
        ))
        .map_err(draw_err)?;
        // Column labels.
        for (j, name) in cm.names.iter().enumerate() {
            let xc = x0 + j as i32 * cell + cell / 2;
            if col_labels_rotated {
                let style = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font())
                    .color(&TEXT)
                    .transform(FontTransform::Rotate270)
                    .pos(Pos::new(HPos::Right, VPos::Center));
                root.draw_text(
                    &fit_text(name, label_w - 14, TICK_SIZE + 1.0),
                    &style,
                    (xc, y0 + grid + 8),
                )
                .map_err(draw_err)?;
            } else {
                let style = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font())
                    .color(&TEXT)
                    .pos(Pos::new(HPos::Center, VPos::Top));
                root.draw_text(name, &style, (xc, y0 + grid + 8))
                    .map_err(draw_err)?;
            }
        }
        // Colour bar.
        let bx = x0 + grid + 40;
        let bh = grid.clamp(160, 360);
        let steps = 40;
        for s in 0..steps {
            let r = 1.0 - 2.0 * (s as f64 + 0.5) / steps as f64;
            let ya = y0 + s * bh / steps;
            let yb = y0 + (s + 1) * bh / steps;
            root.draw(&Rectangle::new(
                [(bx, ya), (bx + 22, yb)],
                corr_color(r).filled(),
            ))
            .map_err(draw_err)?;
        }
        root.draw(&Rectangle::new(
            [(bx, y0), (bx + 22, y0 + bh)],
            RGBColor(90, 90, 90).stroke_width(1),
        ))
        .map_err(draw_err)?;
        let tick_font = TextStyle::from((FONT, TICK_SIZE).into_font())
            .color(&TEXT)
            .pos(Pos::new(HPos::Left, VPos::Center));
        for (v, label) in [
            (1.0, "+1"),
            (0.5, "0.5"),
            (0.0, "0"),
            (-0.5, "-0.5"),
            (-1.0, "-1"),
        ] {
            let y = y0 + ((1.0 - v) / 2.0 * bh as f64).round() as i32;
            root.draw(&PathElement::new(
                vec![(bx + 22, y), (bx + 27, y)],
                BLACK.stroke_width(1),
            ))
            .map_err(draw_err)?;
            root.draw_text(label, &tick_font, (bx + 31, y))
                .map_err(draw_err)?;
        }
        let desc = TextStyle::from((FONT, DESC_SIZE).into_font())
            .color(&TEXT)
            .transform(FontTransform::Rotate270)
            .pos(Pos::new(HPos::Center, VPos::Center));
        root.draw_text("correlation [-]", &desc, (bx + 88, y0 + bh / 2))
            .map_err(draw_err)?;
        let note = TextStyle::from((FONT, LEGEND_SIZE - 1.0).into_font())
            .color(&MUTED)
            .pos(Pos::new(HPos::Left, VPos::Top));
        root.draw_text("bold: |r| ≥ 0.95", &note, (bx - 10, y0 + bh + 14))
            .map_err(draw_err)?;
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------
// Profile likelihood

/// One profile: the cost minimised over the other parameters, at fixed values of one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    /// Parameter symbol.
    pub symbol: String,
    /// Display unit of the parameter (SI symbol with factor 1 is fine: the axis factors out
    /// powers of ten).
    pub unit: Unit,
    /// Parameter values, SI.
    pub values: Vec<f64>,
    /// Profiled cost at each value (NaN: that fit failed).
    pub cost: Vec<f64>,
    /// The estimate (drawn as a vertical line).
    pub estimate: Option<f64>,
}

/// Profile-likelihood curves of several parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProfilePlot {
    /// Figure title.
    pub title: String,
    /// Profiles.
    pub profiles: Vec<Profile>,
    /// Threshold on the cost increase: 1.92 for a cost of `½ Σ (r/σ)²` (χ²₁ 95 % = 3.84,
    /// halved); 3.84 for `Σ (r/σ)²`.
    pub threshold: f64,
    /// Label of the cost axis, e.g. `Δ cost = ½ Δχ²`.
    pub cost_label: String,
}

/// The 95 % profile interval: where the cost increase over its minimum crosses `threshold`
/// on each side, linearly interpolated. `None` on a side where the profile stays below the
/// threshold within the scanned values (not identifiable that way).
pub fn profile_interval(
    values: &[f64],
    cost: &[f64],
    threshold: f64,
) -> (Option<f64>, Option<f64>) {
    let mut pts: Vec<(f64, f64)> = values
        .iter()
        .zip(cost)
        .filter(|(v, c)| v.is_finite() && c.is_finite())
        .map(|(v, c)| (*v, *c))
        .collect();
    if pts.len() < 2 || !threshold.is_finite() {
        return (None, None);
    }
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (imin, cmin) = pts
        .iter()
        .enumerate()
        .fold((0, f64::INFINITY), |(bi, bc), (i, p)| {
            if p.1 < bc {
                (i, p.1)
            } else {
                (bi, bc)
            }
        });
    let d = |i: usize| pts[i].1 - cmin;
    let cross = |i: usize, j: usize| {
        // Between pts[i] (below) and pts[j] (above threshold).
        let (di, dj) = (d(i), d(j));
        let t = if dj > di {
            (threshold - di) / (dj - di)
        } else {
            0.0
        };
        pts[i].0 + t * (pts[j].0 - pts[i].0)
    };
    let lo = (0..imin)
        .rev()
        .find(|&j| d(j) >= threshold)
        .map(|j| cross(j + 1, j));
    let hi = (imin + 1..pts.len())
        .find(|&j| d(j) >= threshold)
        .map(|j| cross(j - 1, j));
    (lo, hi)
}

/// One panel per parameter: Δcost against the parameter value, the threshold line, the
/// estimate, and the interval ends (the panel title states the interval).
pub fn profile_likelihood(pp: &ProfilePlot) -> Result<String, ReportError> {
    let mut panels = Vec::new();
    for pr in &pp.profiles {
        check_len(
            format!("profile of '{}'", pr.symbol),
            pr.values.len(),
            pr.cost.len(),
        )?;
        let cmin = pr
            .cost
            .iter()
            .copied()
            .filter(|c| c.is_finite())
            .fold(f64::INFINITY, f64::min);
        let mut idx: Vec<usize> = (0..pr.values.len()).collect();
        idx.sort_by(|&a, &b| pr.values[a].total_cmp(&pr.values[b]));
        let xs: Vec<f64> = idx.iter().map(|&i| pr.values[i]).collect();
        let ds: Vec<f64> = idx.iter().map(|&i| pr.cost[i] - cmin).collect();
        let (lo, hi) = profile_interval(&pr.values, &pr.cost, pp.threshold);
        let u = &pr.unit;
        let fmt = |v: Option<f64>, open: &str| {
            v.map(|v| format_sig(v * u.per_si, 3))
                .unwrap_or_else(|| open.to_string())
        };
        let unit_txt = if u.symbol == "-" {
            String::new()
        } else {
            format!(" {}", u.symbol)
        };
        let title = if cmin.is_finite() {
            format!(
                "{}: 95 % [{}, {}]{}",
                pr.symbol,
                fmt(lo, "open"),
                fmt(hi, "open"),
                unit_txt
            )
        } else {
            pr.symbol.clone()
        };
        let mut p = Panel::new(
            title,
            Axis::new(pr.symbol.clone(), u.clone()),
            Axis::new(
                if pp.cost_label.is_empty() {
                    "Δ cost"
                } else {
                    &pp.cost_label
                },
                Unit::none(),
            ),
        );
        p.include_zero_y = true;
        p.legend = Some(Vec::new());
        p.series.push(
            Series::new("profile", xs, ds, SeriesStyle::LinePoints).with_color(Color::Palette(0)),
        );
        if pp.threshold.is_finite() {
            p.hlines
                .push(RefLine::new(pp.threshold, "").with_color(Color::Palette(1)));
        }
        if let Some(e) = pr.estimate.filter(|e| e.is_finite()) {
            let mut l = RefLine::new(e, "").with_color(Color::Rgb(60, 60, 60));
            l.dashed = false;
            p.vlines.push(l);
        }
        for b in [lo, hi].into_iter().flatten() {
            p.vlines
                .push(RefLine::new(b, "").with_color(Color::Palette(2)));
        }
        panels.push(p);
    }
    if panels.is_empty() {
        panels.push(Panel::new(
            "no profiles",
            Axis::new("parameter", Unit::none()),
            Axis::new("Δ cost", Unit::none()),
        ));
    }
    let cols = panels.len().min(3);
    let legend = vec![
        LegendEntry::new("profiled Δ cost", Color::Palette(0), Glyph::LineMarker),
        LegendEntry::new(
            format!("threshold Δ cost = {}", format_sig(pp.threshold, 3)),
            Color::Palette(1),
            Glyph::Dashed,
        ),
        LegendEntry::new("95 % interval ends", Color::Palette(2), Glyph::Dashed),
        LegendEntry::new("estimate", Color::Rgb(60, 60, 60), Glyph::Line),
    ];
    let mut f = Figure::new(&pp.title, panels, cols).with_legend(legend, Vec::new());
    f.panel_height_px = 300;
    f.render()
}

// ---------------------------------------------------------------------------------------------
// 4-way static curves

/// 4-way pressure gain: load pressure `p_L = p_A - p_B` (series y, Pa) against current
/// (series x, A), shown in bar or MPa against mA. Measured as [`SeriesStyle::Points`],
/// models as lines; uncoloured series take the palette.
pub fn pressure_gain(
    title: &str,
    curves: &[Series],
    unit: PressureUnit,
) -> Result<String, ReportError> {
    let mut p = Panel::new(
        "blocked-load pressure",
        Axis::current_ma(),
        Axis::new("load pressure p_L = p_A − p_B", unit.unit()),
    );
    p.series = curves.to_vec();
    p.hlines
        .push(RefLine::new(0.0, "").with_color(Color::Rgb(150, 150, 150)));
    p.vlines
        .push(RefLine::new(0.0, "").with_color(Color::Rgb(150, 150, 150)));
    Figure::new(title, vec![p], 1).render()
}

/// 4-way internal leakage: total return flow (series y, m³/s) against current (series x, A),
/// shown in L/min against mA.
pub fn leakage(title: &str, curves: &[Series]) -> Result<String, ReportError> {
    let mut p = Panel::new(
        "internal leakage, ports blocked",
        Axis::current_ma(),
        Axis::new("leakage flow q_L", Unit::l_per_min()),
    );
    p.series = curves.to_vec();
    p.include_zero_y = true;
    Figure::new(title, vec![p], 1).render()
}

#[cfg(test)]
mod tests;
