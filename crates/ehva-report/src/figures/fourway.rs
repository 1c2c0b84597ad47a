//! 4-way static curves: pressure gain and internal leakage.

use crate::plot::{Figure, Panel};
use crate::series::{Color, RefLine, Series};
use crate::units::{Axis, PressureUnit, Unit};
use crate::ReportError;

/// 4-way pressure gain: load pressure `p_L = p_A - p_B` (series y, Pa) against current
/// (series x, A), shown in bar or MPa against mA. Measured as
/// [`SeriesStyle::Points`](crate::SeriesStyle::Points), models as lines; uncoloured series
/// take the palette.
pub fn pressure_gain(
    title: &str,
    curves: &[Series],
    unit: PressureUnit,
) -> Result<String, ReportError> {
    let mut p = Panel::new(
        "blocked-load pressure",
        Axis::current_ma(),
        Axis::new("load pressure p_L = p_A − p_B", unit.unit()),
    );
    p.series = curves.to_vec();
    p.hlines
        .push(RefLine::new(0.0, "").with_color(Color::Rgb(150, 150, 150)));
    p.vlines
        .push(RefLine::new(0.0, "").with_color(Color::Rgb(150, 150, 150)));
    Figure::new(title, vec![p], 1).render()
}

/// 4-way internal leakage: total return flow (series y, m³/s) against current (series x, A),
/// shown in L/min against mA.
pub fn leakage(title: &str, curves: &[Series]) -> Result<String, ReportError> {
    let mut p = Panel::new(
        "internal leakage, ports blocked",
        Axis::current_ma(),
        Axis::new("leakage flow q_L", Unit::l_per_min()),
    );
    p.series = curves.to_vec();
    p.include_zero_y = true;
    Figure::new(title, vec![p], 1).render()
}
