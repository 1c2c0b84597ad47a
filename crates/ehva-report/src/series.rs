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

/// A point's position on the canvas as plotters draws it (integer pixels; plotters maps
/// every coordinate to whole pixels before writing the SVG).
pub(crate) type Px = (i32, i32);

/// A line is decimated only when it has more than this many points per pixel column of the
/// plotting area; shorter lines are drawn as given.
pub(crate) const LINE_POINTS_PER_COLUMN: usize = 4;

/// Min/max (M4) decimation of a line for display, on the pixel positions plotters will draw
/// (`px[i]` is point `i`'s): each run of consecutive points in the same pixel column is
/// reduced to its first, lowest, highest and last point, in their original order; then the
/// points that change nothing on screen are dropped (a repeat of the previous kept pixel, or a
/// point on the straight segment between its kept neighbours, exact integer test). Buckets
/// are the output's own pixel columns, so every point of a bucket is drawn at the same x and
/// the stroke covers the same pixels as the full line's: peaks, steps and noise envelopes are
/// unchanged. A line of at most [`LINE_POINTS_PER_COLUMN`] points per column (`columns`:
/// width of the plotting area in px) is returned whole. Returns the kept indices, ascending.
pub(crate) fn decimate_line(px: &[Px], columns: u32) -> Vec<usize> {
    let n = px.len();
    if n <= LINE_POINTS_PER_COLUMN * columns.max(1) as usize {
        return (0..n).collect();
    }
    let mut m4 = Vec::with_capacity(4 * columns as usize + 8);
    let mut i = 0;
    while i < n {
        let col = px[i].0;
        let (mut lo, mut hi, mut j) = (i, i, i);
        while j + 1 < n && px[j + 1].0 == col {
            j += 1;
            if px[j].1 < px[lo].1 {
                lo = j;
            }
            if px[j].1 > px[hi].1 {
                hi = j;
            }
        }
        let mut keep = [i, lo, hi, j];
        keep.sort_unstable();
        for k in keep {
            if m4.last() != Some(&k) {
                m4.push(k);
            }
        }
        i = j + 1;
    }
    drop_redundant(px, &m4)
}

/// `b` lies strictly inside the segment from `a` to `c` (collinear, same direction).
fn inside_segment(a: Px, b: Px, c: Px) -> bool {
    let (ux, uy) = (
        i64::from(b.0) - i64::from(a.0),
        i64::from(b.1) - i64::from(a.1),
    );
    let (vx, vy) = (
        i64::from(c.0) - i64::from(b.0),
        i64::from(c.1) - i64::from(b.1),
    );
    ux * vy == uy * vx && ux * vx + uy * vy > 0
}

/// The indices `idx` (ascending, into `px`) without the points a polyline through them does
/// not need: repeats of the previous kept pixel, and points inside the straight segment
/// joining their kept neighbours (a round join there draws nothing new).
fn drop_redundant(px: &[Px], idx: &[usize]) -> Vec<usize> {
    let mut out: Vec<usize> = Vec::with_capacity(idx.len());
    for &i in idx {
        let p = px[i];
        if out.last().is_some_and(|&l| px[l] == p) {
            continue;
        }
        while let [.., a, b] = out[..] {
            if inside_segment(px[a], px[b], p) {
                out.pop();
            } else {
                break;
            }
        }
        out.push(i);
    }
    out
}

/// Thins markers for display, on the pixel positions plotters will draw (`px[i]` is marker
/// `i`'s). Nothing is dropped while there are at most `max_markers`. Beyond that, first the
/// markers drawn on exactly the pixel of an earlier one of the series (identical circles,
/// nothing visible is lost); if still more than `max_markers` remain, one marker per cell of
/// 2 px, the cell grown by 1.5 until they fit (or the cell exceeds 64 px). The first marker
/// of a pixel or cell wins; returns the kept indices, ascending.
pub(crate) fn decimate_points(px: &[Px], max_markers: usize) -> Vec<usize> {
    if px.len() <= max_markers {
        return (0..px.len()).collect();
    }
    let mut seen = std::collections::HashSet::new();
    let exact: Vec<usize> = (0..px.len()).filter(|&i| seen.insert(px[i])).collect();
    if exact.len() <= max_markers {
        return exact;
    }
    let mut cell = 2.0;
    loop {
        let mut seen = std::collections::HashSet::new();
        let out: Vec<usize> = exact
            .iter()
            .copied()
            .filter(|&i| {
                let key = (
                    (f64::from(px[i].0) / cell).floor() as i64,
                    (f64::from(px[i].1) / cell).floor() as i64,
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

    /// plotters' own mapping of `v` in `lo..hi` onto `pixels` columns or rows.
    fn to_px(v: f64, lo: f64, hi: f64, pixels: i32) -> i32 {
        (f64::from(pixels) * (v - lo) / (hi - lo) + 1e-3).floor() as i32
    }

    /// `p` is drawn by the polyline through `line`: a vertex or on one of its segments.
    fn on_polyline(line: &[Px], p: Px) -> bool {
        line.contains(&p) || line.windows(2).any(|w| inside_segment(w[0], p, w[1]))
    }

    /// A noisy sine, 50k samples on 500 columns, with a one-sample spike up at 31 337 and
    /// one down at 7 001.
    fn spiky_sine() -> Vec<Px> {
        let n = 50_000;
        (0..n)
            .map(|i| {
                let x = i as f64 / (n - 1) as f64;
                let spike = match i {
                    31_337 => 5.0,
                    7_001 => -4.0,
                    _ => 0.0,
                };
                let y = (20.0 * x).sin() + 0.1 * ((i * 7919) % 101) as f64 / 101.0 + spike;
                (to_px(x, 0.0, 1.0, 500), 300 - to_px(y, -5.0, 6.0, 300))
            })
            .collect()
    }

    #[test]
    fn line_decimation_keeps_each_columns_extremes_and_the_spikes() {
        let px = spiky_sine();
        let keep = decimate_line(&px, 500);
        assert!(keep.len() <= 4 * 501, "{} points", keep.len());
        assert!(keep.len() < px.len() / 10);
        assert!(keep.windows(2).all(|w| w[0] < w[1]), "original order");
        assert_eq!(keep.first(), Some(&0));
        assert_eq!(keep.last(), Some(&(px.len() - 1)));
        let line: Vec<Px> = keep.iter().map(|&i| px[i]).collect();
        for spike in [31_337, 7_001] {
            assert!(keep.contains(&spike), "spike {spike} kept as a vertex");
        }
        // Every column's lowest and highest pixel is still drawn.
        let mut col = std::collections::BTreeMap::<i32, (i32, i32)>::new();
        for &(x, y) in &px {
            let e = col.entry(x).or_insert((y, y));
            *e = (e.0.min(y), e.1.max(y));
        }
        for (&x, &(lo, hi)) in &col {
            assert!(on_polyline(&line, (x, lo)), "column {x} min {lo}");
            assert!(on_polyline(&line, (x, hi)), "column {x} max {hi}");
            let kept = line.iter().filter(|p| p.0 == x).map(|p| p.1);
            let (klo, khi) = kept.fold((i32::MAX, i32::MIN), |(a, b), y| (a.min(y), b.max(y)));
            assert!(klo >= lo && khi <= hi, "column {x}: nothing new drawn");
        }
        // Deterministic.
        assert_eq!(decimate_line(&px, 500), keep);
    }

    #[test]
    fn line_decimation_reduces_each_column_to_first_min_max_last_in_order() {
        // 10 columns x 8 points; per column y = [5, 9, 1, 7, 3, 8, 2, 6] shifted by 20 x.
        let ys = [5, 9, 1, 7, 3, 8, 2, 6];
        let px: Vec<Px> = (0..10)
            .flat_map(|c| ys.iter().map(move |&y| (c, y + 20 * c)))
            .collect();
        let keep = decimate_line(&px, 10);
        let expected: Vec<usize> = (0..10)
            .flat_map(|c| [0, 1, 2, 7].map(|k| 8 * c + k))
            .collect();
        assert_eq!(keep, expected, "first, max, min, last per column, in order");
    }

    #[test]
    fn short_lines_are_untouched() {
        let px = spiky_sine();
        let short = &px[..2000];
        assert_eq!(decimate_line(short, 500), (0..2000).collect::<Vec<_>>());
        // Repeated pixels too: at most 4 points per column is left alone.
        let flat = vec![(3, 3); 40];
        assert_eq!(decimate_line(&flat, 10), (0..40).collect::<Vec<_>>());
        assert_eq!(decimate_line(&flat, 9), vec![0], "one pixel drawn once");
        assert!(decimate_line(&[], 10).is_empty());
    }

    #[test]
    fn redundant_points_are_exactly_those_on_a_straight_segment() {
        let px: Vec<Px> = vec![
            (0, 0),
            (1, 0),
            (1, 0),
            (2, 0),
            (3, 0),
            (3, 1),
            (3, 2),
            (1, 2),
        ];
        let idx: Vec<usize> = (0..px.len()).collect();
        assert_eq!(drop_redundant(&px, &idx), vec![0, 4, 6, 7]);
        // A reversal on one line keeps its turning point; a diagonal drops its inner points.
        let back: Vec<Px> = vec![(0, 0), (5, 0), (2, 0), (0, 1), (2, 3), (4, 5), (5, 5)];
        assert_eq!(
            drop_redundant(&back, &[0, 1, 2, 3, 4, 5, 6]),
            vec![0, 1, 2, 3, 5, 6]
        );
        assert!(inside_segment((0, 0), (2, 1), (4, 2)));
        assert!(!inside_segment((0, 0), (2, 1), (4, 3)));
        assert!(!inside_segment((0, 0), (4, 2), (2, 1)), "beyond the end");
    }

    #[test]
    fn point_thinning_drops_repeated_pixels_first_and_keeps_order() {
        // 6000 markers on the 2000 pixels of a 50 x 40 grid, each pixel hit 3 times.
        let px: Vec<Px> = (0..6000).map(|i: i32| (i % 50, (i / 50) % 40)).collect();
        let keep = decimate_points(&px, 2500);
        assert!(keep.windows(2).all(|w| w[0] < w[1]), "original order");
        let kept: std::collections::HashSet<Px> = keep.iter().map(|&i| px[i]).collect();
        assert_eq!(kept.len(), keep.len(), "one marker per pixel");
        let all: std::collections::HashSet<Px> = px.iter().copied().collect();
        assert_eq!(kept, all, "every drawn pixel kept");
        for &i in &keep {
            assert!(
                !px[..i].contains(&px[i]),
                "the first marker of a pixel wins"
            );
        }
        // Under the budget nothing is dropped, repeats included.
        assert_eq!(decimate_points(&px[..300], 300).len(), 300);
    }

    #[test]
    fn point_thinning_bounds_the_count() {
        let px: Vec<Px> = (0..20_000)
            .map(|i| {
                let x = i as f64 / 20_000.0;
                (to_px(x, 0.0, 1.0, 600), 400 - to_px(x * x, 0.0, 1.0, 400))
            })
            .collect();
        let d = decimate_points(&px, 500);
        assert!(d.len() <= 500 && d.len() > 100, "{}", d.len());
        assert_eq!(d[0], 0);
        assert!(d.windows(2).all(|w| w[0] < w[1]));
    }
}
