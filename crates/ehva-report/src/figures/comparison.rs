//! Measured data against the baseline and the extended model.

use serde::{Deserialize, Serialize};

use super::check_len;
use crate::plot::{Figure, Panel};
use crate::series::{Color, RefLine, Series, SeriesStyle};
use crate::ticks::format_sig;
use crate::units::Axis;
use crate::ReportError;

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
