//! Lift, velocity and acceleration against time (seed 000 Fig. 7/8).

use serde::{Deserialize, Serialize};

use super::check_len;
use crate::plot::{Figure, Panel};
use crate::series::{Color, Glyph, LegendEntry, Series};
use crate::smooth::smooth_derivatives;
use crate::units::Axis;
use crate::ReportError;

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

/// Three stacked panels per case: lift \[mm\], velocity \[m/s\], acceleration \[m/s²\]
/// against time \[ms\]; experiments as a wide grey line under the simulations'
/// palette-coloured ones (both stay visible where they agree); time axes aligned; one legend
/// for all columns.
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
