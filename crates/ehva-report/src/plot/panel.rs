//! One panel: its layout, its data prepared once (colours, finite runs, ranges), and the
//! drawing of axes, guides and series.

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::Color as _;

use super::{
    draw_err, draw_legend, draw_no_data, extend, fit_text, legend_width, padded_range, rgb, Area,
    AxisScale, Panel, XyChart, DESC_SIZE, FONT, GRID, MAX_MARKERS_PER_PANEL, PANEL_TITLE_SIZE,
    TEXT, TICK_SIZE,
};
use crate::series::{
    decimate_line, decimate_points, finite_runs, Color, LegendEntry, Px, RefLine, SeriesStyle,
};
use crate::ticks::format_tick;
use crate::ReportError;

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
    /// The y range in SI (read by the tests of `plot`).
    pub(super) yr: (f64, f64),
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
/// Steps: layout and legend, the axes, bands and reference lines, each series, and "no data"
/// over an empty panel.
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
    let (pw, _) = plot.dim_in_pixel();
    let xs = AxisScale::new(prep.xr, p.x.unit.per_si, if pw > 500 { 10 } else { 6 });
    let ys = AxisScale::new(prep.yr, p.y.unit.per_si, 7);
    let mut chart = panel_chart(&plot, p, &xs, &ys, m.y_label_w)?;
    let frame = Frame {
        fx: xs.factor,
        fy: ys.factor,
        x: xs.range,
        y: ys.range,
    };
    frame.draw_guides(&mut chart, p)?;
    // Marker budget of the panel, shared by its marker series.
    let marker_series = prep
        .prepared
        .iter()
        .filter(|p| p.style != SeriesStyle::Line && p.style != SeriesStyle::Dashed)
        .count()
        .max(1);
    let max_markers = (MAX_MARKERS_PER_PANEL / marker_series).max(150);
    for pr in &prep.prepared {
        frame.draw_series(&mut chart, pr, max_markers)?;
    }
    if !prep.any_data {
        draw_no_data(&chart.plotting_area().strip_coord_spec_ref(), "no data")?;
    }
    Ok(())
}

/// The panel's chart with its mesh, tick labels and axis descriptions drawn.
fn panel_chart<'a, 'b>(
    plot: &'a Area<'b>,
    p: &Panel,
    xs: &AxisScale,
    ys: &AxisScale,
    y_label_w: u32,
) -> Result<XyChart<'a, 'b>, ReportError> {
    let mut chart = ChartBuilder::on(plot)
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
    Ok(chart)
}

/// The plotted frame of a panel: SI-to-plotted factors and the plotted axis ranges.
struct Frame {
    fx: f64,
    fy: f64,
    x: (f64, f64),
    y: (f64, f64),
}

impl Frame {
    fn clamp_y(&self, v: f64) -> f64 {
        v.clamp(self.y.0, self.y.1)
    }

    /// Inside the ranges, up to a rounding margin.
    fn inside(&self, x: f64, y: f64) -> bool {
        let (x_lo, x_hi) = self.x;
        let (y_lo, y_hi) = self.y;
        let tx = 1e-9 * (x_hi - x_lo);
        let ty = 1e-9 * (y_hi - y_lo);
        x >= x_lo - tx && x <= x_hi + tx && y >= y_lo - ty && y <= y_hi + ty
    }

    /// Bands, then horizontal and vertical reference lines within the ranges.
    fn draw_guides(&self, chart: &mut XyChart, p: &Panel) -> Result<(), ReportError> {
        let (x_lo, x_hi) = self.x;
        let (y_lo, y_hi) = self.y;
        for b in &p.bands {
            let (lo, hi) = (b.lo * self.fy, b.hi * self.fy);
            if lo.is_finite() && hi.is_finite() {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [
                            (x_lo, self.clamp_y(lo.min(hi))),
                            (x_hi, self.clamp_y(lo.max(hi))),
                        ],
                        rgb(b.color).mix(0.18).filled(),
                    )))
                    .map_err(draw_err)?;
            }
        }
        for l in &p.hlines {
            let v = l.value * self.fy;
            if v.is_finite() && v >= y_lo && v <= y_hi {
                draw_ref(chart, vec![(x_lo, v), (x_hi, v)], l)?;
            }
        }
        for l in &p.vlines {
            let v = l.value * self.fx;
            if v.is_finite() && v >= x_lo && v <= x_hi {
                draw_ref(chart, vec![(v, y_lo), (v, y_hi)], l)?;
            }
        }
        Ok(())
    }

    /// A series' runs in plotted units; a point outside a fixed range breaks the line there.
    fn plotted_runs(&self, pr: &Prepared) -> Vec<Vec<(f64, f64)>> {
        let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
        for run in &pr.runs {
            let mut cur = Vec::new();
            for &(x, y) in run {
                let (x, y) = (x * self.fx, y * self.fy);
                if x.is_finite() && y.is_finite() && self.inside(x, y) {
                    cur.push((x, y));
                } else if !cur.is_empty() {
                    runs.push(std::mem::take(&mut cur));
                }
            }
            if !cur.is_empty() {
                runs.push(cur);
            }
        }
        runs
    }

    /// One series, run by run, decimated on the pixels plotters will draw (the ranges came
    /// from all data).
    fn draw_series(
        &self,
        chart: &mut XyChart,
        pr: &Prepared,
        max_markers: usize,
    ) -> Result<(), ReportError> {
        let plot_px = chart.plotting_area().dim_in_pixel();
        let c = rgb(pr.color);
        let sw = pr.stroke;
        for pts in &self.plotted_runs(pr) {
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
                    let zero = self.clamp_y(0.0);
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
        Ok(())
    }
}

fn draw_ref(chart: &mut XyChart, pts: Vec<(f64, f64)>, l: &RefLine) -> Result<(), ReportError> {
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
