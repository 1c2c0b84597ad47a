//! A diagnosis's candidate ranking.

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::Color as _;
use serde::{Deserialize, Serialize};

use crate::plot::{
    draw_err, draw_figure_title, draw_legend, draw_no_data, fit_text, legend_width, render_svg,
    rgb, text_width, Area, AxisScale, XyChart, DESC_SIZE, FONT, MUTED, TEXT, TICK_SIZE,
};
use crate::series::{drawable, Color, Glyph, LegendEntry};
use crate::ticks::{format_sig, format_tick};
use crate::units::Axis;
use crate::ReportError;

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

/// Colour of a selected candidate's bar.
const SELECTED: Color = Color::Palette(0);
/// Colour of a candidate at or above the threshold (or of any other, without one).
const ABOVE: Color = Color::Palette(5);
/// Colour of a candidate below the threshold.
const BELOW: Color = Color::Rgb(170, 170, 170);

/// Horizontal bars of the score per effect, best on top, with the significance line;
/// selected candidates in blue, others above the threshold in sky blue, below it in grey.
pub fn candidate_ranking(cr: &CandidateRanking) -> Result<String, ReportError> {
    let cands = ranked(&cr.candidates);
    let n = cands.len();
    let row_h = 30u32;
    let title_h = if cr.title.is_empty() { 0 } else { 36 };
    let width = 1100u32;
    let height = title_h + 40 + (n.max(2) as u32) * row_h + 70;
    let threshold = cr.threshold.filter(|t| drawable(*t));
    let legend = ranking_legend(cr, threshold);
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
        let xs = score_scale(&cands, threshold, &cr.score);
        let name_w = name_width(&cands);
        let mut chart = score_chart(&plot, &xs, name_w, n, &cr.score)?;
        let rows = Rows {
            n,
            x_lo: xs.range.0,
            name_w,
            factor: xs.factor,
            zero: 0.0f64.clamp(xs.range.0, xs.range.1),
            threshold,
            per_si: cr.score.unit.per_si,
            styles: RowStyles::new(),
        };
        for (i, c) in cands.iter().enumerate() {
            rows.draw(root, &mut chart, i, c)?;
        }
        rows.draw_zero_and_threshold(&mut chart)
    })
}

/// Best score first; unscored candidates last, by name.
fn ranked(candidates: &[Candidate]) -> Vec<&Candidate> {
    let mut cands: Vec<&Candidate> = candidates.iter().collect();
    cands.sort_by(|a, b| match (drawable(a.score), drawable(b.score)) {
        (true, true) => b.score.total_cmp(&a.score),
        (true, false) => std::cmp::Ordering::Less,
        (false, true) => std::cmp::Ordering::Greater,
        (false, false) => a.name.cmp(&b.name),
    });
    cands
}

fn ranking_legend(cr: &CandidateRanking, threshold: Option<f64>) -> Vec<LegendEntry> {
    let mut legend = vec![LegendEntry::new("selected", SELECTED, Glyph::Box)];
    if threshold.is_some() {
        legend.push(LegendEntry::new("above threshold", ABOVE, Glyph::Box));
        legend.push(LegendEntry::new("below threshold", BELOW, Glyph::Box));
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
        legend.push(LegendEntry::new("not selected", ABOVE, Glyph::Box));
    }
    legend
}

/// The score axis: every drawable score, the threshold and zero, padded.
fn score_scale(cands: &[&Candidate], threshold: Option<f64>, score: &Axis) -> AxisScale {
    let mut lo = 0.0f64;
    let mut hi = 0.0f64;
    for c in cands {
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
    AxisScale::new((lo, hi), score.unit.per_si, 8)
}

/// Width of the name column left of the bars, px.
fn name_width(cands: &[&Candidate]) -> i32 {
    cands
        .iter()
        .map(|c| text_width(&c.name, TICK_SIZE + 1.0))
        .max()
        .unwrap_or(40)
        .clamp(60, 330)
        + 24
}

/// The chart with its score axis drawn; one unit of y per candidate row.
fn score_chart<'a, 'b>(
    plot: &'a Area<'b>,
    xs: &AxisScale,
    name_w: i32,
    n: usize,
    score: &Axis,
) -> Result<XyChart<'a, 'b>, ReportError> {
    let mut chart = ChartBuilder::on(plot)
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
        .x_desc(score.text(xs.exp10))
        .draw()
        .map_err(draw_err)?;
    Ok(chart)
}

/// Text styles of a ranking row.
struct RowStyles {
    name: TextStyle<'static>,
    name_bold: TextStyle<'static>,
    value: TextStyle<'static>,
}

impl RowStyles {
    fn new() -> Self {
        let name = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font())
            .color(&TEXT)
            .pos(Pos::new(HPos::Right, VPos::Center));
        let name_bold = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font().style(FontStyle::Bold))
            .color(&TEXT)
            .pos(Pos::new(HPos::Right, VPos::Center));
        let value = TextStyle::from((FONT, TICK_SIZE).into_font())
            .color(&MUTED)
            .pos(Pos::new(HPos::Left, VPos::Center));
        RowStyles {
            name,
            name_bold,
            value,
        }
    }
}

/// Draws the candidate rows on a [`score_chart`].
struct Rows {
    n: usize,
    /// Left end of the score axis, plotted units (the names are right-aligned to it).
    x_lo: f64,
    name_w: i32,
    /// Plotted units per SI unit of the score.
    factor: f64,
    /// Where the bars start: zero, clamped into the axis.
    zero: f64,
    threshold: Option<f64>,
    /// Display units per SI unit of the score (for the value text).
    per_si: f64,
    styles: RowStyles,
}

impl Rows {
    /// Row `i` from the top: the name, then the bar and its value, or "not scored".
    fn draw(
        &self,
        root: &Area,
        chart: &mut XyChart,
        i: usize,
        c: &Candidate,
    ) -> Result<(), ReportError> {
        let n = self.n;
        let f = self.factor;
        let zero = self.zero;
        let y_top = (n - i) as f64 - 0.18;
        let y_bot = (n - i - 1) as f64 + 0.18;
        let y_mid = (n - i) as f64 - 0.5;
        let (px, py) = chart.backend_coord(&(self.x_lo, y_mid));
        let label = fit_text(&c.name, self.name_w - 16, TICK_SIZE + 1.0);
        let name_style = if c.selected {
            &self.styles.name_bold
        } else {
            &self.styles.name
        };
        root.draw_text(&label, name_style, (px - 10, py))
            .map_err(draw_err)?;
        if !drawable(c.score) {
            let (zx, zy) = chart.backend_coord(&(zero, y_mid));
            let zx = match self.threshold {
                Some(t) => zx.max(chart.backend_coord(&(t * f, y_mid)).0),
                None => zx,
            };
            return root
                .draw_text("not scored", &self.styles.value, (zx + 6, zy))
                .map_err(draw_err);
        }
        let v = c.score * f;
        let color = if c.selected {
            SELECTED
        } else if self.threshold.is_none_or(|t| c.score >= t) {
            ABOVE
        } else {
            BELOW
        };
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(zero, y_bot), (v, y_top)],
                rgb(color).filled(),
            )))
            .map_err(draw_err)?;
        // The value right of the bar end, and right of the threshold line if it is near.
        let (mut ex, ey) = chart.backend_coord(&(v.max(zero), y_mid));
        let text = format_sig(c.score * self.per_si, 3);
        if let Some(t) = self.threshold {
            let (tx, _) = chart.backend_coord(&(t * f, y_mid));
            let tw = text_width(&text, TICK_SIZE);
            if ex <= tx + 3 && ex + 6 + tw >= tx - 3 {
                ex = tx;
            }
        }
        root.draw_text(&text, &self.styles.value, (ex + 6, ey))
            .map_err(draw_err)
    }

    /// The zero line under the bars and the dashed threshold.
    fn draw_zero_and_threshold(&self, chart: &mut XyChart) -> Result<(), ReportError> {
        let (n, zero) = (self.n as f64, self.zero);
        chart
            .draw_series(LineSeries::new(
                vec![(zero, 0.0), (zero, n)],
                RGBColor(60, 60, 60).stroke_width(1),
            ))
            .map_err(draw_err)?;
        if let Some(t) = self.threshold {
            let v = t * self.factor;
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(v, 0.0), (v, n)],
                    7,
                    5,
                    rgb(Color::REFERENCE).stroke_width(2),
                ))
                .map_err(draw_err)?;
        }
        Ok(())
    }
}
