//! Flow characteristics (seed 000 Fig. 6).

use serde::{Deserialize, Serialize};

use super::check_len;
use crate::plot::{Figure, Panel};
use crate::series::{Color, Glyph, LegendEntry, Series};
use crate::units::{Axis, PressureUnit};
use crate::ReportError;

/// Which input the abscissa of a static characteristic is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum InputSignal {
    /// Coil current, SI A, shown in mA.
    #[default]
    Current,
    /// Input voltage, V.
    Voltage,
}

impl InputSignal {
    /// The axis for this input.
    pub fn axis(self) -> Axis {
        match self {
            InputSignal::Current => Axis::current_ma(),
            InputSignal::Voltage => Axis::voltage(),
        }
    }
}

/// One flow characteristic at one supply pressure: input (A or V) against flow (m³/s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlowCurve {
    /// Supply pressure, Pa (groups measured points with the model line of the same colour).
    pub supply_pressure_pa: f64,
    /// Input, A or V per [`FlowCharacteristics::input`].
    pub input: Vec<f64>,
    /// Flow through the tested edge, m³/s.
    pub q_m3_s: Vec<f64>,
}

/// Measured points and model lines of one edge.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FlowEdge {
    /// Measured characteristics (drawn as markers).
    pub measured: Vec<FlowCurve>,
    /// Model characteristics (drawn as lines).
    pub model: Vec<FlowCurve>,
}

/// Seed 000 Fig. 6: no-load flow characteristics, outflow (edge A→T) and inflow (P→A).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FlowCharacteristics {
    /// Figure title.
    pub title: String,
    /// Abscissa.
    pub input: InputSignal,
    /// Unit of the supply pressures in the legend.
    pub pressure_unit: PressureUnit,
    /// a) outflow from the actuator, edge A→T.
    pub outflow: FlowEdge,
    /// b) inflow to the actuator, edge P→A.
    pub inflow: FlowEdge,
}

/// Flow characteristics: q [L/min] against input, markers measured and lines model, one
/// colour per supply pressure; a panel per edge that has data (outflow A→T, inflow P→A).
pub fn flow_characteristics(fc: &FlowCharacteristics) -> Result<String, ReportError> {
    let all = || {
        fc.outflow
            .measured
            .iter()
            .chain(&fc.outflow.model)
            .chain(&fc.inflow.measured)
            .chain(&fc.inflow.model)
    };
    for c in all() {
        check_len(
            format!("flow curve at {} Pa", c.supply_pressure_pa),
            c.input.len(),
            c.q_m3_s.len(),
        )?;
    }
    // One colour per supply pressure (rounded to 1 kPa), in increasing pressure.
    let mut pressures: Vec<i64> = all()
        .filter(|c| c.supply_pressure_pa.is_finite())
        .map(|c| (c.supply_pressure_pa / 1e3).round() as i64)
        .collect();
    pressures.sort_unstable();
    pressures.dedup();
    let color_of = |p: f64| {
        let k = (p / 1e3).round() as i64;
        match pressures.binary_search(&k) {
            Ok(i) if p.is_finite() => Color::Palette(i),
            _ => Color::Palette(6),
        }
    };
    let mut panels = Vec::new();
    for (title, edge) in [
        ("a) outflow from the actuator, edge A→T", &fc.outflow),
        ("b) inflow to the actuator, edge P→A", &fc.inflow),
    ] {
        if edge.measured.is_empty() && edge.model.is_empty() {
            continue;
        }
        let mut p = Panel::new(title, fc.input.axis(), Axis::flow_lpm());
        p.include_zero_y = true;
        for c in &edge.measured {
            p.series.push(
                Series::points("", c.input.clone(), c.q_m3_s.clone())
                    .with_color(color_of(c.supply_pressure_pa)),
            );
        }
        for c in &edge.model {
            p.series.push(
                Series::line("", c.input.clone(), c.q_m3_s.clone())
                    .with_color(color_of(c.supply_pressure_pa)),
            );
        }
        p.legend = Some(Vec::new());
        panels.push(p);
    }
    // Shared legend: one colour per supply pressure, then what markers and lines are.
    let mut legend: Vec<LegendEntry> = pressures
        .iter()
        .map(|&k| {
            let pa = k as f64 * 1e3;
            LegendEntry::new(
                format!("p_S = {}", fc.pressure_unit.format(pa)),
                color_of(pa),
                Glyph::LineMarker,
            )
        })
        .collect();
    let any_measured = !(fc.outflow.measured.is_empty() && fc.inflow.measured.is_empty());
    let any_model = !(fc.outflow.model.is_empty() && fc.inflow.model.is_empty());
    if any_measured {
        legend.push(LegendEntry::new(
            "measured",
            Color::Palette(6),
            Glyph::Marker,
        ));
    }
    if any_model {
        legend.push(LegendEntry::new("model", Color::Palette(6), Glyph::Line));
    }
    if panels.is_empty() {
        panels.push(Panel::new(
            "flow characteristics",
            fc.input.axis(),
            Axis::flow_lpm(),
        ));
    }
    Figure::new(&fc.title, panels, 1)
        .with_legend(legend, Vec::new())
        .render()
}
