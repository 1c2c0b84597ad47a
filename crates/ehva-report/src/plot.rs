//! The generic x-y panel and the multi-panel figure: plotters' SVG backend, own legend, own
//! tick formatting, display-unit conversion, NaN handling and decimation.
//!
//! Layout of a panel: title row on top, plot (axes with unit labels) on the left, legend
//! column on the right (never over the data). All the domain figures in [`crate::figures`]
//! are built from these.

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::Color as _;
use serde::{Deserialize, Serialize};

use crate::series::{
    decimate_line, decimate_points, finite_runs, Band, Color, Glyph, LegendEntry, Px, RefLine,
    Series, SeriesStyle,
};
use crate::ticks::{axis_exponent, format_tick, tick_decimals};
use crate::units::Axis;
use crate::ReportError;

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

/// Width of the legend column for these rows (0 when there is nothing to show).
pub(crate) fn legend_width(entries: &[LegendEntry], notes: &[String], panel_w: u32) -> u32 {
    if entries.is_empty() && notes.is_empty() {
        return 0;
    }
    let text = entries
        .iter()
        .map(|e| text_width(&e.label, LEGEND_SIZE) + 40)
        .chain(notes.iter().map(|n| text_width(n, LEGEND_SIZE - 1.0) + 12))
        .max()
        .unwrap_or(0)
        + 16;
    (text.max(90) as u32).min(panel_w * 2 / 5)
}

/// A legend laid out in rows: (x, row, item) with items entries then notes.
pub(crate) struct Strip {
    items: Vec<(i32, i32, StripItem)>,
    pub height: i32,
}

enum StripItem {
    Entry(LegendEntry),
    Note(String),
}

const STRIP_ROW: i32 = 22;

pub(crate) fn strip_layout(entries: &[LegendEntry], notes: &[String], width: i32) -> Strip {
    let mut items = Vec::new();
    let (mut x, mut row) = (0, 0);
    let mut place = |w: i32, item: StripItem, x: &mut i32, row: &mut i32| {
        if *x > 0 && *x + w > width {
            *x = 0;
            *row += 1;
        }
        items.push((*x, *row, item));
        *x += w;
    };
    for e in entries {
        let w = 44 + text_width(&e.label, LEGEND_SIZE) + 22;
        place(w, StripItem::Entry(e.clone()), &mut x, &mut row);
    }
    for n in notes {
        let w = text_width(n, LEGEND_SIZE - 1.0) + 26;
        place(w, StripItem::Note(n.clone()), &mut x, &mut row);
    }
    let height = if items.is_empty() {
        0
    } else {
        (row + 1) * STRIP_ROW + 8
    };
    Strip { items, height }
}

pub(crate) fn draw_strip(root: &Area, strip: &Strip, x0: i32, y0: i32) -> Result<(), ReportError> {
    let note_font = TextStyle::from((FONT, LEGEND_SIZE - 1.0).into_font())
        .color(&MUTED)
        .pos(Pos::new(HPos::Left, VPos::Center));
    for (x, row, item) in &strip.items {
        let y = y0 + 4 + row * STRIP_ROW + STRIP_ROW / 2;
        match item {
            StripItem::Entry(e) => draw_legend_entry(root, e, x0 + x, y, i32::MAX)?,
            StripItem::Note(n) => root
                .draw_text(n, &note_font, (x0 + x, y))
                .map_err(draw_err)?,
        }
    }
    Ok(())
}

/// One legend row: glyph from `x` to `x + 26`, text from `x + 34`.
fn draw_legend_entry(
    root: &Area,
    e: &LegendEntry,
    x: i32,
    y: i32,
    text_w: i32,
) -> Result<(), ReportError> {
    let c = rgb(e.color);
    let font = TextStyle::from((FONT, LEGEND_SIZE).into_font())
        .color(&TEXT)
        .pos(Pos::new(HPos::Left, VPos::Center));
    let (gx0, gx1) = (x, x + 26);
    match e.glyph {
        Glyph::Line => {
            root.draw(&PathElement::new(
                vec![(gx0, y), (gx1, y)],
                c.stroke_width(3),
            ))
            .map_err(draw_err)?;
        }
        Glyph::Dashed => {
            for k in 0..3 {
                let a = gx0 + k * 10;
                root.draw(&PathElement::new(
                    vec![(a, y), (a + 6, y)],
                    c.stroke_width(3),
                ))
                .map_err(draw_err)?;
            }
        }
        Glyph::Marker => {
            root.draw(&Circle::new(((gx0 + gx1) / 2, y), 4, c.filled()))
                .map_err(draw_err)?;
        }
        Glyph::LineMarker => {
            root.draw(&PathElement::new(
                vec![(gx0, y), (gx1, y)],
                c.stroke_width(2),
            ))
            .map_err(draw_err)?;
            root.draw(&Circle::new(((gx0 + gx1) / 2, y), 4, c.filled()))
                .map_err(draw_err)?;
        }
        Glyph::Box | Glyph::Band => {
            let alpha = if e.glyph == Glyph::Band { 0.3 } else { 1.0 };
            root.draw(&Rectangle::new(
                [(gx0, y - 7), (gx1, y + 7)],
                c.mix(alpha).filled(),
            ))
            .map_err(draw_err)?;
        }
    }
    let label = if text_w == i32::MAX {
        e.label.clone()
    } else {
        fit_text(&e.label, text_w, LEGEND_SIZE)
    };
    root.draw_text(&label, &font, (x + 34, y)).map_err(draw_err)
}

/// Truncates `text` to fit `width` px at `size`.
pub(crate) fn fit_text(text: &str, width: i32, size: f64) -> String {
    if text_width(text, size) <= width {
        return text.to_string();
    }
    let per = (size / 1.24 * 0.56).max(1.0);
    let n = ((width as f64 / per) as usize).saturating_sub(1).max(1);
    let mut s: String = text.chars().take(n).collect();
    s.push('…');
    s
}

pub(crate) fn draw_legend(
    root: &Area,
    area: &Area,
    entries: &[LegendEntry],
    notes: &[String],
    top_offset: i32,
) -> Result<(), ReportError> {
    let ((x0, y0), (x1, y1)) = {
        let (xr, yr) = area.get_pixel_range();
        ((xr.start, yr.start), (xr.end, yr.end))
    };
    let row = 21;
    let mut y = y0 + top_offset + 10;
    let text_w = x1 - x0 - 44;
    let font = TextStyle::from((FONT, LEGEND_SIZE).into_font())
        .color(&TEXT)
        .pos(Pos::new(HPos::Left, VPos::Center));
    let max_rows = ((y1 - y - 4) / row).max(1) as usize;
    let shown = if entries.len() > max_rows {
        max_rows - 1
    } else {
        entries.len()
    };
    for e in &entries[..shown] {
        draw_legend_entry(root, e, x0 + 10, y, text_w)?;
        y += row;
    }
    if shown < entries.len() {
        let more = format!("… {} more", entries.len() - shown);
        root.draw_text(&more, &font, (x0 + 44, y))
            .map_err(draw_err)?;
        y += row;
    }
    let note_font = TextStyle::from((FONT, LEGEND_SIZE - 1.0).into_font())
        .color(&MUTED)
        .pos(Pos::new(HPos::Left, VPos::Center));
    if !notes.is_empty() {
        y += 4;
    }
    for n in notes {
        if y > y1 - 8 {
            break;
        }
        root.draw_text(
            &fit_text(n, x1 - x0 - 14, LEGEND_SIZE - 1.0),
            &note_font,
            (x0 + 10, y),
        )
        .map_err(draw_err)?;
        y += row - 2;
    }
    Ok(())
}

/// Splits a panel cell into (title row, plot area, legend area).
pub(crate) fn panel_layout<'a>(
    root: &Area<'a>,
    cell: &Area<'a>,
    title: &str,
    legend_w: u32,
) -> Result<(Area<'a>, Option<Area<'a>>, i32), ReportError> {
    let cell = cell.margin(4, 4, 6, 6);
    let (w, _) = cell.dim_in_pixel();
    let body = if title.is_empty() {
        cell
    } else {
        let (top, body) = cell.split_vertically(26);
        let style = TextStyle::from((FONT, PANEL_TITLE_SIZE).into_font().style(FontStyle::Bold))
            .color(&TEXT)
            .pos(Pos::new(HPos::Left, VPos::Center));
        let avail = w as i32 - 12;
        let (xr, yr) = top.get_pixel_range();
        root.draw_text(
            &fit_text(title, avail, PANEL_TITLE_SIZE),
            &style,
            (xr.start + 8, (yr.start + yr.end) / 2),
        )
        .map_err(draw_err)?;
        body
    };
    if legend_w == 0 {
        return Ok((body, None, 0));
    }
    let (plot, legend) = body.split_horizontally(w.saturating_sub(legend_w));
    Ok((plot, Some(legend), 0))
}

struct Prepared {
    style: SeriesStyle,
    color: Color,
    stroke: u32,
    runs: Vec<Vec<(f64, f64)>>,
}

/// A panel's data, prepared once: colours, finite runs, SI ranges, legend.
pub(crate) struct PanelPrep {
    prepared: Vec<Prepared>,
    any_data: bool,
    xr: (f64, f64),
    yr: (f64, f64),
    legend: Vec<LegendEntry>,
}

/// Layout sizes of a panel; a figure aligns them over each column so that stacked panels
/// share their plot edges (time axes line up).
#[derive(Clone, Copy, Debug)]
pub(crate) struct PanelMetrics {
    pub legend_w: u32,
    pub y_label_w: u32,
}

pub(crate) fn prepare_panel(p: &Panel) -> PanelPrep {
    let colors = p.colors();
    let legend = p.legend.clone().unwrap_or_else(|| p.auto_legend(&colors));
    // Ranges in SI from finite data.
    let mut xr = (f64::INFINITY, f64::NEG_INFINITY);
    let mut yr = (f64::INFINITY, f64::NEG_INFINITY);
    let mut prepared = Vec::with_capacity(p.series.len());
    let mut any_data = false;
    for (s, c) in p.series.iter().zip(&colors) {
        let runs = finite_runs(&s.x, &s.y);
        for r in &runs {
            for &(x, y) in r {
                extend(&mut xr, x);
                extend(&mut yr, y);
            }
        }
        if s.style == SeriesStyle::Stems && !runs.is_empty() {
            extend(&mut yr, 0.0);
        }
        any_data |= !runs.is_empty();
        prepared.push(Prepared {
            style: s.style,
            color: *c,
            stroke: s.stroke_px.unwrap_or(2).clamp(1, 12),
            runs,
        });
    }
    for l in &p.hlines {
        extend(&mut yr, l.value);
    }
    for l in &p.vlines {
        extend(&mut xr, l.value);
    }
    for b in &p.bands {
        extend(&mut yr, b.lo);
        extend(&mut yr, b.hi);
    }
    if p.include_zero_y {
        extend(&mut yr, 0.0);
    }
    let x_fixed = p
        .x_range
        .filter(|r| r.0.is_finite() && r.1.is_finite() && r.1 > r.0);
    let y_fixed = p
        .y_range
        .filter(|r| r.0.is_finite() && r.1.is_finite() && r.1 > r.0);
    let xr = x_fixed.unwrap_or_else(|| padded_range(xr.0, xr.1, 0.02));
    let yr = y_fixed.unwrap_or_else(|| padded_range(yr.0, yr.1, 0.07));
    PanelPrep {
        prepared,
        any_data,
        xr,
        yr,
        legend,
    }
}

pub(crate) fn panel_metrics(p: &Panel, prep: &PanelPrep, cell_w: u32) -> PanelMetrics {
    let ys = AxisScale::new(prep.yr, p.y.unit.per_si, 7);
    PanelMetrics {
        legend_w: legend_width(&prep.legend, &p.notes, cell_w),
        y_label_w: (ys.label_width(TICK_SIZE) + 34).max(40) as u32,
    }
}

/// Draws one panel into `cell`; `root` is the whole canvas (for absolute-position text).
pub(crate) fn draw_panel<'a>(
    root: &Area<'a>,
    cell: &Area<'a>,
    p: &Panel,
    prep: &PanelPrep,
    m: PanelMetrics,
) -> Result<(), ReportError> {
    let (plot, legend_area, _) = panel_layout(root, cell, &p.title, m.legend_w)?;
    if let Some(la) = &legend_area {
        draw_legend(root, la, &prep.legend, &p.notes, 0)?;
    }
    let (xr, yr, any_data, prepared) = (prep.xr, prep.yr, prep.any_data, &prep.prepared);
    let (pw, _) = plot.dim_in_pixel();
    let xs = AxisScale::new(xr, p.x.unit.per_si, if pw > 500 { 10 } else { 6 });
    let ys = AxisScale::new(yr, p.y.unit.per_si, 7);
    let y_label_w = m.y_label_w;

    let mut chart = ChartBuilder::on(&plot)
        .margin_top(8)
        .margin_right(14)
        .x_label_area_size(48)
        .y_label_area_size(y_label_w)
        .build_cartesian_2d(xs.range.0..xs.range.1, ys.range.0..ys.range.1)
        .map_err(draw_err)?;
    let xd = xs.decimals;
    let yd = ys.decimals;
    let xfmt = move |v: &f64| format_tick(*v, xd);
    let yfmt = move |v: &f64| format_tick(*v, yd);
    chart
        .configure_mesh()
        .x_labels(xs.n_ticks)
        .y_labels(ys.n_ticks)
        .max_light_lines(0)
        .bold_line_style(GRID)
        .axis_style(RGBColor(60, 60, 60))
        .x_label_formatter(&xfmt)
        .y_label_formatter(&yfmt)
        .label_style((FONT, TICK_SIZE).into_font().color(&TEXT))
        .axis_desc_style((FONT, DESC_SIZE).into_font().color(&TEXT))
        .x_desc(p.x.text(xs.exp10))
        .y_desc(p.y.text(ys.exp10))
        .draw()
        .map_err(draw_err)?;

    let (fx, fy) = (xs.factor, ys.factor);
    let (x_lo, x_hi) = xs.range;
    let (y_lo, y_hi) = ys.range;
    let clampy = |v: f64| v.clamp(y_lo, y_hi);

    for b in &p.bands {
        let (lo, hi) = (b.lo * fy, b.hi * fy);
        if lo.is_finite() && hi.is_finite() {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x_lo, clampy(lo.min(hi))), (x_hi, clampy(lo.max(hi)))],
                    rgb(b.color).mix(0.18).filled(),
                )))
                .map_err(draw_err)?;
        }
    }
    for l in &p.hlines {
        let v = l.value * fy;
        if v.is_finite() && v >= y_lo && v <= y_hi {
            draw_ref(&mut chart, vec![(x_lo, v), (x_hi, v)], l)?;
        }
    }
    for l in &p.vlines {
        let v = l.value * fx;
        if v.is_finite() && v >= x_lo && v <= x_hi {
            draw_ref(&mut chart, vec![(v, y_lo), (v, y_hi)], l)?;
        }
    }

    let plot_px = chart.plotting_area().dim_in_pixel();
    let inside = |x: f64, y: f64| {
        let tx = 1e-9 * (x_hi - x_lo);
        let ty = 1e-9 * (y_hi - y_lo);
        x >= x_lo - tx && x <= x_hi + tx && y >= y_lo - ty && y <= y_hi + ty
    };
    // Marker budget of the panel, shared by its marker series.
    let marker_series = prepared
        .iter()
        .filter(|p| p.style != SeriesStyle::Line && p.style != SeriesStyle::Dashed)
        .count()
        .max(1);
    let max_markers = (MAX_MARKERS_PER_PANEL / marker_series).max(150);
    for pr in prepared {
        let c = rgb(pr.color);
        let sw = pr.stroke;
        // To plotted units; a point outside a fixed range breaks the line there.
        let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
        for run in &pr.runs {
            let mut cur = Vec::new();
            for &(x, y) in run {
                let (x, y) = (x * fx, y * fy);
                if x.is_finite() && y.is_finite() && inside(x, y) {
                    cur.push((x, y));
                } else if !cur.is_empty() {
                    runs.push(std::mem::take(&mut cur));
                }
            }
            if !cur.is_empty() {
                runs.push(cur);
            }
        }
        for pts in &runs {
            // Decimate on the pixels plotters will draw; the ranges above came from all data.
            let px: Vec<Px> = pts.iter().map(|p| chart.backend_coord(p)).collect();
            let pick =
                |idx: Vec<usize>| -> Vec<(f64, f64)> { idx.into_iter().map(|i| pts[i]).collect() };
            let markers = || pick(decimate_points(&px, max_markers));
            match pr.style {
                SeriesStyle::Line | SeriesStyle::Dashed | SeriesStyle::LinePoints => {
                    let line = pick(decimate_line(&px, plot_px.0));
                    if pr.style == SeriesStyle::Dashed {
                        chart
                            .draw_series(DashedLineSeries::new(line, 9, 6, c.stroke_width(sw)))
                            .map_err(draw_err)?;
                    } else {
                        chart
                            .draw_series(LineSeries::new(line, c.stroke_width(sw)))
                            .map_err(draw_err)?;
                    }
                    if pr.style == SeriesStyle::LinePoints {
                        chart
                            .draw_series(
                                markers().into_iter().map(|q| Circle::new(q, 3, c.filled())),
                            )
                            .map_err(draw_err)?;
                    }
                }
                SeriesStyle::Points => {
                    let m = markers();
                    let r = if m.len() > 400 { 2 } else { 3 };
                    chart
                        .draw_series(m.into_iter().map(|q| Circle::new(q, r, c.filled())))
                        .map_err(draw_err)?;
                }
                SeriesStyle::Stems => {
                    let m = markers();
                    let zero = clampy(0.0);
                    chart
                        .draw_series(m.iter().map(|&(x, y)| {
                            PathElement::new(vec![(x, zero), (x, y)], c.stroke_width(2))
                        }))
                        .map_err(draw_err)?;
                    chart
                        .draw_series(m.into_iter().map(|q| Circle::new(q, 3, c.filled())))
                        .map_err(draw_err)?;
                }
            }
        }
    }
    if !any_data {
        draw_no_data(&chart.plotting_area().strip_coord_spec_ref(), "no data")?;
    }
    Ok(())
}

fn draw_ref(
    chart: &mut ChartContext<SVGBackend, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    pts: Vec<(f64, f64)>,
    l: &RefLine,
) -> Result<(), ReportError> {
    let c = rgb(l.color);
    if l.dashed {
        chart
            .draw_series(DashedLineSeries::new(pts, 7, 5, c.stroke_width(2)))
            .map_err(draw_err)?;
    } else {
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// Helper so `draw_no_data` can take the plotting area without its coordinates.
trait StripCoord<'a> {
    fn strip_coord_spec_ref(&self) -> Area<'a>;
}

impl<'a> StripCoord<'a>
    for DrawingArea<SVGBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>
{
    fn strip_coord_spec_ref(&self) -> Area<'a> {
        self.clone().strip_coord_spec()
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
