//! The generic x-y panel and the multi-panel figure: plotters' SVG backend, own legend, own
//! tick formatting, display-unit conversion, NaN handling and decimation.
//!
//! Layout of a panel: title row on top, plot (axes with unit labels) on the left, legend
//! column on the right (never over the data). All the domain figures in [`crate::figures`]
//! are built from these.
//!
//! Here: the panel and figure types, the SVG document, axis scales. `legend`: the legend
//! column and strip. `panel`: one panel's layout, prepared data and drawing.

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::{Deserialize, Serialize};

use crate::series::{Band, Color, Glyph, LegendEntry, RefLine, Series};
use crate::ticks::{axis_exponent, format_tick, tick_decimals};
use crate::units::Axis;
use crate::ReportError;

mod legend;
mod panel;

pub(crate) use legend::*;
pub(crate) use panel::*;

/// Font family of every text element (the browser picks the face; no font files needed).
pub(crate) const FONT: &str = "sans-serif";
/// plotters font sizes (the SVG backend writes `size / 1.24` px).
pub(crate) const TITLE_SIZE: f64 = 22.0;
pub(crate) const PANEL_TITLE_SIZE: f64 = 19.0;
pub(crate) const DESC_SIZE: f64 = 18.0;
pub(crate) const TICK_SIZE: f64 = 16.0;
pub(crate) const LEGEND_SIZE: f64 = 16.0;
pub(crate) const TEXT: RGBColor = RGBColor(30, 30, 30);
pub(crate) const MUTED: RGBColor = RGBColor(95, 95, 95);
const GRID: RGBColor = RGBColor(225, 225, 225);
/// Markers per panel after thinning (shared by its marker series); with min/max decimation
/// of lines this keeps a figure's SVG under about 300 kB whatever the data length.
const MAX_MARKERS_PER_PANEL: usize = 1600;

pub(crate) type Area<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;
/// An x-y chart on an [`Area`] with linear f64 axes.
pub(crate) type XyChart<'a, 'b> =
    ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Approximate rendered width of `text` at plotters font `size` in px (sans-serif averages
/// about 0.55 em per character).
pub(crate) fn text_width(text: &str, size: f64) -> i32 {
    (text.chars().count() as f64 * size / 1.24 * 0.56).ceil() as i32
}

pub(crate) fn rgb(c: Color) -> RGBColor {
    let (r, g, b) = c.rgb();
    RGBColor(r, g, b)
}

pub(crate) fn draw_err<E: std::fmt::Display>(e: E) -> ReportError {
    ReportError::Draw(e.to_string())
}

/// One x-y panel. All values SI; the axes say how they are shown.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Panel {
    /// Panel title (may be empty).
    pub title: String,
    /// Abscissa.
    pub x: Axis,
    /// Ordinate.
    pub y: Axis,
    /// Data, drawn in order.
    pub series: Vec<Series>,
    /// Horizontal reference lines (SI y).
    pub hlines: Vec<RefLine>,
    /// Vertical reference lines (SI x).
    pub vlines: Vec<RefLine>,
    /// Shaded horizontal bands (SI y).
    pub bands: Vec<Band>,
    /// Fixed x range, SI; `None`: the data's.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range, SI; `None`: the data's.
    pub y_range: Option<(f64, f64)>,
    /// Keep y = 0 inside the range.
    pub include_zero_y: bool,
    /// Legend rows; `None` builds them from labelled series, lines and bands.
    pub legend: Option<Vec<LegendEntry>>,
    /// Extra text lines under the legend (statistics, notes).
    pub notes: Vec<String>,
}

impl Panel {
    /// An empty panel with axes.
    pub fn new(title: impl Into<String>, x: Axis, y: Axis) -> Self {
        Self {
            title: title.into(),
            x,
            y,
            series: Vec::new(),
            hlines: Vec::new(),
            vlines: Vec::new(),
            bands: Vec::new(),
            x_range: None,
            y_range: None,
            include_zero_y: false,
            legend: None,
            notes: Vec::new(),
        }
    }
    /// Adds a series.
    pub fn with_series(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }
    /// Adds a horizontal reference line.
    pub fn with_hline(mut self, l: RefLine) -> Self {
        self.hlines.push(l);
        self
    }
    /// Adds a vertical reference line.
    pub fn with_vline(mut self, l: RefLine) -> Self {
        self.vlines.push(l);
        self
    }
    /// Adds a note under the legend.
    pub fn with_note(mut self, n: impl Into<String>) -> Self {
        self.notes.push(n.into());
        self
    }

    fn auto_legend(&self, colors: &[Color]) -> Vec<LegendEntry> {
        let mut out = Vec::new();
        for (s, c) in self.series.iter().zip(colors) {
            if !s.label.is_empty() {
                let has_data =
                    s.x.iter()
                        .zip(&s.y)
                        .any(|(a, b)| a.is_finite() && b.is_finite());
                let label = if has_data {
                    s.label.clone()
                } else {
                    format!("{} (no data)", s.label)
                };
                out.push(LegendEntry::new(label, *c, s.style.into()));
            }
        }
        for l in self.hlines.iter().chain(&self.vlines) {
            if !l.label.is_empty() {
                let g = if l.dashed { Glyph::Dashed } else { Glyph::Line };
                out.push(LegendEntry::new(l.label.clone(), l.color, g));
            }
        }
        for b in &self.bands {
            if !b.label.is_empty() {
                out.push(LegendEntry::new(b.label.clone(), b.color, Glyph::Band));
            }
        }
        out
    }

    /// Series colours: explicit ones, else the palette in order of the uncoloured series.
    fn colors(&self) -> Vec<Color> {
        let mut next = 0;
        self.series
            .iter()
            .map(|s| {
                s.color.unwrap_or_else(|| {
                    let c = Color::Palette(next);
                    next += 1;
                    c
                })
            })
            .collect()
    }
}

/// A figure: a title and a grid of panels, rendered to one SVG.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    /// Title on top (may be empty).
    pub title: String,
    /// Panels, row by row.
    pub panels: Vec<Panel>,
    /// Panels per row (at least 1).
    pub columns: usize,
    /// Total width in px.
    pub width_px: u32,
    /// Height of one panel row in px.
    pub panel_height_px: u32,
    /// Legend shared by all panels, drawn in rows under the title (panels then usually
    /// carry `legend: Some(vec![])` and use the full width).
    #[serde(default)]
    pub legend: Vec<LegendEntry>,
    /// Notes after the shared legend.
    #[serde(default)]
    pub notes: Vec<String>,
}

impl Figure {
    /// A figure with default size (1100 px wide, 360 px per row).
    pub fn new(title: impl Into<String>, panels: Vec<Panel>, columns: usize) -> Self {
        Self {
            title: title.into(),
            panels,
            columns: columns.max(1),
            width_px: 1100,
            panel_height_px: 360,
            legend: Vec::new(),
            notes: Vec::new(),
        }
    }

    /// Sets the shared legend.
    pub fn with_legend(mut self, legend: Vec<LegendEntry>, notes: Vec<String>) -> Self {
        self.legend = legend;
        self.notes = notes;
        self
    }

    /// Renders the figure to an SVG document.
    pub fn render(&self) -> Result<String, ReportError> {
        for p in &self.panels {
            validate_panel(p)?;
        }
        let cols = self.columns.max(1);
        let rows = self.panels.len().div_ceil(cols).max(1);
        let title_h = if self.title.is_empty() { 0 } else { 36 };
        let w = self.width_px.max(200);
        let strip = strip_layout(&self.legend, &self.notes, w as i32 - 28);
        let strip_h = strip.height as u32;
        let h = title_h + strip_h + rows as u32 * self.panel_height_px.max(120);
        render_svg(&self.title, (w, h), |root| {
            let body = draw_figure_title(root, &self.title, title_h)?;
            let body = if strip_h > 0 {
                let (top, body) = body.split_vertically(strip_h);
                let (_, yr) = top.get_pixel_range();
                draw_strip(root, &strip, 14, yr.start)?;
                body
            } else {
                body
            };
            let cells = body.split_evenly((rows, cols));
            if self.panels.is_empty() {
                draw_no_data(&cells[0], "no panels")?;
            }
            let preps: Vec<PanelPrep> = self.panels.iter().map(prepare_panel).collect();
            let cell_w = cells.first().map(|c| c.dim_in_pixel().0).unwrap_or(w);
            let mut metrics: Vec<PanelMetrics> = self
                .panels
                .iter()
                .zip(&preps)
                .map(|(p, pr)| panel_metrics(p, pr, cell_w))
                .collect();
            // Align each column: widest legend and y labels of the column for all its panels.
            for c in 0..cols {
                let col: Vec<usize> = (c..metrics.len()).step_by(cols).collect();
                let lw = col.iter().map(|&i| metrics[i].legend_w).max().unwrap_or(0);
                let yw = col
                    .iter()
                    .map(|&i| metrics[i].y_label_w)
                    .max()
                    .unwrap_or(40);
                for &i in &col {
                    metrics[i].legend_w = lw;
                    metrics[i].y_label_w = yw;
                }
            }
            for (((p, cell), pr), m) in self.panels.iter().zip(&cells).zip(&preps).zip(&metrics) {
                draw_panel(root, cell, p, pr, *m)?;
            }
            Ok(())
        })
    }
}

/// Runs a drawing closure on a fresh white SVG canvas and returns the document with a
/// `<title>` element (for accessibility and for the browser test).
pub(crate) fn render_svg<F>(title: &str, size: (u32, u32), f: F) -> Result<String, ReportError>
where
    F: FnOnce(&Area) -> Result<(), ReportError>,
{
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        f(&root)?;
        root.present().map_err(draw_err)?;
    }
    Ok(add_svg_title(buf, title))
}

fn add_svg_title(svg: String, title: &str) -> String {
    // Defaults dropped, shared attributes grouped; round line joins (set on the root there):
    // thick noisy lines get no miter spikes.
    let svg = crate::compact::compact_svg(&svg);
    match svg.find('>') {
        Some(end) if svg.starts_with("<svg") => {
            let mut out = String::with_capacity(svg.len() + title.len() + 64);
            out.push_str(&svg[..end]);
            out.push_str(" role=\"img\" class=\"ehva-figure\">\n<title>");
            out.push_str(&crate::html::escape(title));
            out.push_str("</title>");
            out.push_str(&svg[end + 1..]);
            out
        }
        _ => svg,
    }
}

pub(crate) fn draw_figure_title<'a>(
    root: &Area<'a>,
    title: &str,
    title_h: u32,
) -> Result<Area<'a>, ReportError> {
    if title.is_empty() || title_h == 0 {
        return Ok(root.clone());
    }
    let (top, body) = root.split_vertically(title_h);
    let style = TextStyle::from((FONT, TITLE_SIZE).into_font().style(FontStyle::Bold))
        .color(&TEXT)
        .pos(Pos::new(HPos::Left, VPos::Center));
    top.draw_text(title, &style, (14, title_h as i32 / 2))
        .map_err(draw_err)?;
    Ok(body)
}

pub(crate) fn draw_no_data(area: &Area, what: &str) -> Result<(), ReportError> {
    let (w, h) = area.dim_in_pixel();
    let style = TextStyle::from((FONT, DESC_SIZE).into_font())
        .color(&MUTED)
        .pos(Pos::new(HPos::Center, VPos::Center));
    area.draw_text(what, &style, (w as i32 / 2, h as i32 / 2))
        .map_err(draw_err)
}

fn validate_panel(p: &Panel) -> Result<(), ReportError> {
    for s in &p.series {
        if s.x.len() != s.y.len() {
            return Err(ReportError::LengthMismatch {
                what: format!("series '{}' in panel '{}'", s.label, p.title),
                expected: s.x.len(),
                got: s.y.len(),
            });
        }
    }
    Ok(())
}

/// Range of finite values, widened by `pad` of its span on each side; a degenerate range is
/// opened around its value.
pub(crate) fn padded_range(lo: f64, hi: f64, pad: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) || lo > hi {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    let scale = lo.abs().max(hi.abs());
    if !span.is_finite() || span <= (1e-12 * scale).max(1e-200) {
        let d = if scale < 1e-200 { 1.0 } else { 0.1 * scale };
        return (lo - d, hi + d);
    }
    (lo - pad * span, hi + pad * span)
}

fn extend(r: &mut (f64, f64), v: f64) {
    if crate::series::drawable(v) {
        r.0 = r.0.min(v);
        r.1 = r.1.max(v);
    }
}

/// A prepared axis: display scale and tick format.
#[derive(Clone, Debug)]
pub(crate) struct AxisScale {
    /// SI to plotted value.
    pub factor: f64,
    /// Power of ten factored out into the label.
    pub exp10: i32,
    /// Plotted range.
    pub range: (f64, f64),
    /// Decimals of the tick labels.
    pub decimals: usize,
    /// Number of tick labels asked of plotters.
    pub n_ticks: usize,
}

impl AxisScale {
    /// From an SI data range (already padded) and a unit factor.
    pub fn new(range_si: (f64, f64), per_si: f64, n_ticks: usize) -> Self {
        let per_si = if per_si.is_finite() && per_si != 0.0 {
            per_si
        } else {
            1.0
        };
        let (a, b) = (range_si.0 * per_si, range_si.1 * per_si);
        let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
        let (lo, hi) = if lo.is_finite() && hi.is_finite() && hi - lo > 0.0 {
            (lo, hi)
        } else {
            (0.0, 1.0)
        };
        let exp10 = axis_exponent(lo.abs().max(hi.abs())).clamp(-240, 240);
        let k = 10f64.powi(-exp10);
        let range = (lo * k, hi * k);
        let range = if range.0.is_finite()
            && range.1.is_finite()
            && range.1 - range.0 > 1e-9 * range.0.abs().max(range.1.abs())
        {
            range
        } else {
            (0.0, 1.0)
        };
        let ticks = RangedCoordf64::from(range.0..range.1).key_points(n_ticks);
        let decimals = tick_decimals(&ticks);
        Self {
            factor: per_si * k,
            exp10,
            range,
            decimals,
            n_ticks,
        }
    }
    pub fn label_width(&self, size: f64) -> i32 {
        let ticks = RangedCoordf64::from(self.range.0..self.range.1).key_points(self.n_ticks);
        ticks
            .iter()
            .map(|t| text_width(&format_tick(*t, self.decimals), size))
            .max()
            .unwrap_or(10)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The point lists of the drawn polylines with more than `min` points.
    fn long_polylines(svg: &str, min: usize) -> Vec<Vec<(i32, i32)>> {
        svg.split("points=\"")
            .skip(1)
            .map(|s| {
                s[..s.find('"').unwrap()]
                    .split_whitespace()
                    .map(|p| {
                        let (x, y) = p.split_once(',').unwrap();
                        (x.parse().unwrap(), y.parse().unwrap())
                    })
                    .collect::<Vec<_>>()
            })
            .filter(|l| l.len() > min)
            .collect()
    }

    /// 20 000 samples of a noisy 1 mm sine over 1 s with a 5 mm spike at sample 12 345.
    fn long_line(gap_at: Option<usize>) -> Series {
        let n = 20_000;
        let t: Vec<f64> = (0..n).map(|i| i as f64 / n as f64).collect();
        let y: Vec<f64> = (0..n)
            .map(|i| match i {
                _ if Some(i) == gap_at => f64::NAN,
                12_345 => 5e-3,
                _ => 1e-3 * ((6.0 * t[i]).sin() + 0.05 * ((i * 7919) % 101) as f64 / 101.0),
            })
            .collect();
        Series::line("trace", t, y)
    }

    fn figure(s: Series) -> Figure {
        let p = Panel::new("", Axis::time_ms(), Axis::lift_mm()).with_series(s);
        Figure::new("decimation", vec![p], 1)
    }

    #[test]
    fn a_gap_still_breaks_a_decimated_line() {
        let svg = figure(long_line(Some(8_000))).render().unwrap();
        let lines = long_polylines(&svg, 50);
        assert_eq!(lines.len(), 2, "one polyline each side of the NaN");
        let (a, b) = (&lines[0], &lines[1]);
        assert!(
            a.len() + b.len() < 20_000 / 4,
            "decimated: {}",
            a.len() + b.len()
        );
        let a_end = a.iter().map(|p| p.0).max().unwrap();
        let b_start = b.iter().map(|p| p.0).min().unwrap();
        assert!(a_end <= b_start, "nothing joins across the gap");
    }

    #[test]
    fn decimation_keeps_the_full_datas_range_and_spike_and_is_deterministic() {
        let f = figure(long_line(None));
        let prep = prepare_panel(&f.panels[0]);
        assert!(prep.yr.1 > 5e-3 && prep.yr.1 < 6e-3, "{:?}", prep.yr);
        let svg = f.render().unwrap();
        assert_eq!(f.render().unwrap(), svg, "same input, same bytes");
        let lines = long_polylines(&svg, 50);
        assert_eq!(lines.len(), 1);
        // The spike is the only point far above the sine: the drawn line still reaches it.
        let top = lines[0].iter().map(|p| p.1).min().unwrap();
        let second = {
            let mut ys: Vec<i32> = lines[0].iter().map(|p| p.1).collect();
            ys.sort_unstable();
            ys.dedup();
            ys[1]
        };
        assert!(second - top > 100, "spike at {top}, sine from {second}");
    }
}
