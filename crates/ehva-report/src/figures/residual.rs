//! Residuals and their whiteness.

use serde::{Deserialize, Serialize};

use super::check_len;
use crate::plot::{Figure, Panel};
use crate::series::{Band, Color, RefLine, Series, SeriesStyle};
use crate::ticks::format_sig;
use crate::units::{Axis, Unit};
use crate::ReportError;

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
