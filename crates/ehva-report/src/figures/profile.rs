//! Profile likelihoods and their 95 % intervals.

use serde::{Deserialize, Serialize};

use super::check_len;
use crate::plot::{Figure, Panel};
use crate::series::{Color, Glyph, LegendEntry, RefLine, Series, SeriesStyle};
use crate::ticks::format_sig;
use crate::units::{Axis, Unit};
use crate::ReportError;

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
