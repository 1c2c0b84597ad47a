//! Plain data for figures: series, reference lines, bands, colours; cleaning and decimation.

use serde::{Deserialize, Serialize};

/// Colour-blind-safe qualitative palette (Okabe and Ito 2008, yellow left out: too pale on
/// white). Index with [`Color::Palette`].
pub const PALETTE: [(u8, u8, u8); 7] = [
    (0, 114, 178),   // blue
    (213, 94, 0),    // vermillion
    (0, 158, 115),   // bluish green
    (204, 121, 167), // reddish purple
    (230, 159, 0),   // orange
    (86, 180, 233),  // sky blue
    (120, 120, 120), // grey
];

/// A series colour.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Color {
    /// Index into [`PALETTE`] (wraps around).
    Palette(usize),
    /// Explicit RGB.
    Rgb(u8, u8, u8),
}

impl Color {
    /// Measured data: near-black (markers).
    pub const MEASURED: Color = Color::Rgb(25, 25, 25);
    /// Measured traces drawn as a wide grey line under the model's (lift against time).
    pub const MEASURED_TRACE: Color = Color::Rgb(125, 125, 125);
    /// Reference lines and thresholds: mid grey.
    pub const REFERENCE: Color = Color::Rgb(110, 110, 110);

    pub(crate) fn rgb(self) -> (u8, u8, u8) {
        match self {
            Color::Palette(i) => PALETTE[i % PALETTE.len()],
            Color::Rgb(r, g, b) => (r, g, b),
        }
    }
}

/// How a series is drawn.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum SeriesStyle {
    /// Solid line; non-finite values break it.
    #[default]
    Line,
    /// Dashed line.
    Dashed,
    /// Markers only (measured points).
    Points,
    /// Line with markers.
    LinePoints,
    /// Vertical stems from zero with a marker (autocorrelation).
    Stems,
}

/// One data series, SI values; `x[i]` pairs with `y[i]`. A non-finite value in either is
/// skipped (and breaks a line there); an empty label keeps the series out of the legend.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Series {
    /// Legend text (empty: not in the legend).
    pub label: String,
    /// Abscissa, SI.
    pub x: Vec<f64>,
    /// Ordinate, SI.
    pub y: Vec<f64>,
    /// Drawing style.
    pub style: SeriesStyle,
    /// Colour; `None` takes the next palette colour of the panel.
    pub color: Option<Color>,
    /// Line width in px; `None`: 2.
    #[serde(default)]
    pub stroke_px: Option<u32>,
}

impl Series {
    /// A series with a style.
    pub fn new(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>, style: SeriesStyle) -> Self {
        Self {
            label: label.into(),
            x,
            y,
            style,
            color: None,
            stroke_px: None,
        }
    }
    /// A solid line.
    pub fn line(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Self {
        Self::new(label, x, y, SeriesStyle::Line)
    }
    /// A dashed line.
    pub fn dashed(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Self {
        Self::new(label, x, y, SeriesStyle::Dashed)
    }
    /// Markers.
    pub fn points(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Self {
        Self::new(label, x, y, SeriesStyle::Points)
    }
    /// Sets the colour.
    pub fn with_color(mut self, c: Color) -> Self {
        self.color = Some(c);
        self
    }
    /// Sets the line width in px.
    pub fn with_stroke(mut self, px: u32) -> Self {
        self.stroke_px = Some(px.clamp(1, 12));
        self
    }
}

/// A horizontal or vertical reference line at an SI value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RefLine {
    /// Position, SI (y for horizontal lines, x for vertical ones).
    pub value: f64,
    /// Legend text (empty: not in the legend).
    pub label: String,
    /// Colour.
    pub color: Color,
    /// Dashed (else solid).
    pub dashed: bool,
}

impl RefLine {
    /// A dashed grey reference line.
    pub fn new(value: f64, label: impl Into<String>) -> Self {
        Self {
            value,
            label: label.into(),
            color: Color::REFERENCE,
            dashed: true,
        }
    }
    /// Sets the colour.
    pub fn with_color(mut self, c: Color) -> Self {
        self.color = c;
        self
    }
}

/// A shaded horizontal band between two SI y values (e.g. a whiteness band).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Band {
    /// Lower edge, SI.
    pub lo: f64,
    /// Upper edge, SI.
    pub hi: f64,
    /// Legend text.
    pub label: String,
    /// Colour of the fill (drawn translucent).
    pub color: Color,
}

/// What a legend row shows beside its text.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Glyph {
    /// Solid line.
    Line,
    /// Dashed line.
    Dashed,
    /// Marker.
    Marker,
    /// Line with a marker.
    LineMarker,
    /// Filled box.
    Box,
    /// Translucent box (a shaded band).
    Band,
}

/// One legend row.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LegendEntry {
    /// Text.
    pub label: String,
    /// Colour.
    pub color: Color,
    /// Glyph.
    pub glyph: Glyph,
}

impl LegendEntry {
    /// A legend row.
    pub fn new(label: impl Into<String>, color: Color, glyph: Glyph) -> Self {
        Self {
            label: label.into(),
            color,
            glyph,
        }
    }
}

impl From<SeriesStyle> for Glyph {
    fn from(s: SeriesStyle) -> Self {
        match s {
            SeriesStyle::Line => Glyph::Line,
            SeriesStyle::Dashed => Glyph::Dashed,
            SeriesStyle::Points => Glyph::Marker,
            SeriesStyle::LinePoints | SeriesStyle::Stems => Glyph::LineMarker,
        }
    }
}

/// Largest magnitude drawn; beyond it a value is treated as non-finite (no axis can show it
/// next to ordinary values, and unit factors would overflow).
pub(crate) const MAX_DRAWABLE: f64 = 1e200;

pub(crate) fn drawable(v: f64) -> bool {
    v.is_finite() && v.abs() <= MAX_DRAWABLE
}

/// Splits paired values into runs of drawable points (a non-finite or absurdly large x or y
/// ends a run).
pub(crate) fn finite_runs(x: &[f64], y: &[f64]) -> Vec<Vec<(f64, f64)>> {
    let mut runs = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for (&a, &b) in x.iter().zip(y) {
        if drawable(a) && drawable(b) {
            cur.push((a, b));
        } else if !cur.is_empty() {
            runs.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        runs.push(cur);
    }
    runs
}

/// Min/max decimation of a line for display: consecutive points falling into the same pixel
/// column (of `width_px` columns spanning `x_range`) are reduced to the first, the minimum,
/// the maximum and the last of them, in their original order. The drawn envelope is the same
/// as the full line's, and the output has at most four points per column and run.
pub(crate) fn decimate_line(
    pts: &[(f64, f64)],
    x_range: (f64, f64),
    width_px: u32,
) -> Vec<(f64, f64)> {
    let w = width_px.max(1) as f64;
    if pts.len() <= 4 * width_px as usize || x_range.1 <= x_range.0 {
        return pts.to_vec();
    }
    let col = |x: f64| ((x - x_range.0) / (x_range.1 - x_range.0) * w).floor() as i64;
    let mut out = Vec::with_capacity(4 * width_px as usize + 8);
    let mut i = 0;
    while i < pts.len() {
        let c = col(pts[i].0);
        let mut j = i;
        let (mut imin, mut imax) = (i, i);
        while j + 1 < pts.len() && col(pts[j + 1].0) == c {
            j += 1;
            if pts[j].1 < pts[imin].1 {
                imin = j;
            }
            if pts[j].1 > pts[imax].1 {
                imax = j;
            }
        }
        let mut keep = [i, imin, imax, j];
        keep.sort_unstable();
        let mut last = usize::MAX;
        for k in keep {
            if k != last {
                out.push(pts[k]);
                last = k;
            }
        }
        i = j + 1;
    }
    out
}

/// Thins markers for display: one marker per cell of `cell_px` pixels (first one wins), the
/// cell grown until at most `max_markers` remain.
pub(crate) fn decimate_points(
    pts: &[(f64, f64)],
    x_range: (f64, f64),
    y_range: (f64, f64),
    size_px: (u32, u32),
    max_markers: usize,
) -> Vec<(f64, f64)> {
    if pts.len() <= max_markers {
        return pts.to_vec();
    }
    let sx = size_px.0.max(1) as f64 / (x_range.1 - x_range.0).max(f64::MIN_POSITIVE);
    let sy = size_px.1.max(1) as f64 / (y_range.1 - y_range.0).max(f64::MIN_POSITIVE);
    let mut cell = 2.0;
    loop {
        let mut seen = std::collections::HashSet::new();
        let out: Vec<(f64, f64)> = pts
            .iter()
            .copied()
            .filter(|&(x, y)| {
                let key = (
                    ((x - x_range.0) * sx / cell).floor() as i64,
                    ((y - y_range.0) * sy / cell).floor() as i64,
                );
                seen.insert(key)
            })
            .collect();
        if out.len() <= max_markers || cell > 64.0 {
            return out;
        }
        cell *= 1.5;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_split_at_non_finite() {
        let x = [0.0, 1.0, 2.0, 3.0, f64::INFINITY, 5.0];
        let y = [0.0, f64::NAN, 2.0, 3.0, 4.0, 5.0];
        let r = finite_runs(&x, &y);
        assert_eq!(
            r,
            vec![
                vec![(0.0, 0.0)],
                vec![(2.0, 2.0), (3.0, 3.0)],
                vec![(5.0, 5.0)]
            ]
        );
        assert!(finite_runs(&[], &[]).is_empty());
        assert!(finite_runs(&[f64::NAN], &[1.0]).is_empty());
    }

    #[test]
    fn line_decimation_keeps_the_envelope() {
        // 50k samples of a noisy sine on 500 columns.
        let n = 50_000;
        let pts: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let x = i as f64 / n as f64;
                let spike = if i == 31_337 { 5.0 } else { 0.0 };
                (
                    x,
                    (20.0 * x).sin() + 0.1 * ((i * 7919) % 101) as f64 / 101.0 + spike,
                )
            })
            .collect();
        let d = decimate_line(&pts, (0.0, 1.0), 500);
        assert!(d.len() <= 4 * 500 + 4, "{} points", d.len());
        let max_full = pts.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        let min_full = pts.iter().map(|p| p.1).fold(f64::MAX, f64::min);
        let max_d = d.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        let min_d = d.iter().map(|p| p.1).fold(f64::MAX, f64::min);
        assert_eq!(max_full, max_d, "the spike survives");
        assert_eq!(min_full, min_d);
        assert!(d.windows(2).all(|w| w[0].0 <= w[1].0), "order kept");
        assert_eq!(d.first(), pts.first());
        assert_eq!(d.last(), pts.last());
        // short lines are untouched
        assert_eq!(decimate_line(&pts[..100], (0.0, 1.0), 500).len(), 100);
    }

    #[test]
    fn point_decimation_bounds_the_count() {
        let pts: Vec<(f64, f64)> = (0..20_000)
            .map(|i| {
                let x = i as f64 / 20_000.0;
                (x, x * x)
            })
            .collect();
        let d = decimate_points(&pts, (0.0, 1.0), (0.0, 1.0), (600, 400), 1500);
        assert!(d.len() <= 1500 && d.len() > 100, "{}", d.len());
        assert_eq!(d[0], pts[0]);
    }
}
