//! Display units and axis descriptions.
//!
//! Every figure input is SI (the workbench's internal convention); an [`Axis`] names the quantity
//! and the engineering unit it is shown in, and the figure converts on the way to the page.
//! `display = si * per_si`.

use serde::{Deserialize, Serialize};

/// An engineering display unit: its symbol and the factor from the SI value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Unit {
    /// Symbol printed in the axis label, e.g. `mm`, `L/min`, `-` for dimensionless.
    pub symbol: String,
    /// Display value per SI value (`mm`: 1000).
    pub per_si: f64,
}

impl Unit {
    /// A unit with an explicit factor from SI.
    pub fn new(symbol: impl Into<String>, per_si: f64) -> Self {
        Self {
            symbol: symbol.into(),
            per_si,
        }
    }
    /// An SI unit shown as is (factor 1), e.g. `Unit::si("m/A")`.
    pub fn si(symbol: impl Into<String>) -> Self {
        Self::new(symbol, 1.0)
    }
    /// Dimensionless, shown as `[-]`.
    pub fn none() -> Self {
        Self::new("-", 1.0)
    }
    /// Millimetre (from m).
    pub fn mm() -> Self {
        Self::new("mm", 1e3)
    }
    /// Micrometre (from m).
    pub fn um() -> Self {
        Self::new("µm", 1e6)
    }
    /// Millisecond (from s).
    pub fn ms() -> Self {
        Self::new("ms", 1e3)
    }
    /// Second.
    pub fn s() -> Self {
        Self::si("s")
    }
    /// Litre per minute (from m^3/s).
    pub fn l_per_min() -> Self {
        Self::new("L/min", 6e4)
    }
    /// Bar (from Pa).
    pub fn bar() -> Self {
        Self::new("bar", 1e-5)
    }
    /// Megapascal (from Pa).
    pub fn mpa() -> Self {
        Self::new("MPa", 1e-6)
    }
    /// Milliampere (from A).
    pub fn ma() -> Self {
        Self::new("mA", 1e3)
    }
    /// Volt.
    pub fn volt() -> Self {
        Self::si("V")
    }
    /// Metre per second.
    pub fn m_per_s() -> Self {
        Self::si("m/s")
    }
    /// Metre per second squared.
    pub fn m_per_s2() -> Self {
        Self::si("m/s²")
    }
    /// Newton.
    pub fn newton() -> Self {
        Self::si("N")
    }
}

/// Pressure display unit for figures that show pressures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum PressureUnit {
    /// bar (1e5 Pa)
    #[default]
    Bar,
    /// MPa (1e6 Pa), the seed papers' choice
    MPa,
}

impl PressureUnit {
    /// The corresponding [`Unit`].
    pub fn unit(self) -> Unit {
        match self {
            PressureUnit::Bar => Unit::bar(),
            PressureUnit::MPa => Unit::mpa(),
        }
    }
    /// Formats an SI pressure for a legend, e.g. `6 MPa`, `20 bar`.
    pub fn format(self, pa: f64) -> String {
        let u = self.unit();
        format!(
            "{} {}",
            crate::ticks::format_sig(pa * u.per_si, 3),
            u.symbol
        )
    }
}

/// One axis: what is shown and in which unit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    /// Quantity name with its symbol, e.g. `lift y`.
    pub label: String,
    /// Display unit; the data given to the figure are SI.
    pub unit: Unit,
}

impl Axis {
    /// An axis from a label and a unit.
    pub fn new(label: impl Into<String>, unit: Unit) -> Self {
        Self {
            label: label.into(),
            unit,
        }
    }
    /// Time in ms.
    pub fn time_ms() -> Self {
        Self::new("time t", Unit::ms())
    }
    /// Valve lift in mm.
    pub fn lift_mm() -> Self {
        Self::new("lift y", Unit::mm())
    }
    /// Valve velocity in m/s.
    pub fn velocity() -> Self {
        Self::new("velocity dy/dt", Unit::m_per_s())
    }
    /// Valve acceleration in m/s².
    pub fn acceleration() -> Self {
        Self::new("acceleration d²y/dt²", Unit::m_per_s2())
    }
    /// Flow in L/min.
    pub fn flow_lpm() -> Self {
        Self::new("flow q", Unit::l_per_min())
    }
    /// Input current in mA.
    pub fn current_ma() -> Self {
        Self::new("input current i", Unit::ma())
    }
    /// Input voltage in V.
    pub fn voltage() -> Self {
        Self::new("input voltage u", Unit::volt())
    }
    /// Sample index (dimensionless).
    pub fn sample() -> Self {
        Self::new("sample", Unit::none())
    }

    /// The label as printed, with the unit in brackets and an optional power-of-ten factor
    /// (`exp10` != 0 means the tick values are divided by `10^exp10`).
    pub fn text(&self, exp10: i32) -> String {
        let unit = if exp10 == 0 {
            self.unit.symbol.clone()
        } else if self.unit.symbol == "-" || self.unit.symbol.is_empty() {
            format!("10{}", superscript(exp10))
        } else {
            format!("10{} {}", superscript(exp10), self.unit.symbol)
        };
        let unit = if unit.is_empty() {
            "-".to_string()
        } else {
            unit
        };
        format!("{} [{}]", self.label, unit)
    }
}

/// Integer as Unicode superscript digits (`-6` -> `⁻⁶`).
pub(crate) fn superscript(n: i32) -> String {
    n.to_string()
        .chars()
        .map(|c| match c {
            '-' => '⁻',
            '0' => '⁰',
            '1' => '¹',
            '2' => '²',
            '3' => '³',
            '4' => '⁴',
            '5' => '⁵',
            '6' => '⁶',
            '7' => '⁷',
            '8' => '⁸',
            '9' => '⁹',
            other => other,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_text_has_unit_and_factor() {
        assert_eq!(Axis::lift_mm().text(0), "lift y [mm]");
        assert_eq!(Axis::new("k_x", Unit::si("m/A")).text(-3), "k_x [10⁻³ m/A]");
        assert_eq!(Axis::new("r", Unit::none()).text(0), "r [-]");
        assert_eq!(Axis::new("r", Unit::none()).text(6), "r [10⁶]");
        assert_eq!(Axis::new("r", Unit::si("")).text(0), "r [-]");
    }

    #[test]
    fn conversions() {
        assert!((0.008 * Unit::mm().per_si - 8.0).abs() < 1e-12);
        assert!((1e-3 * Unit::l_per_min().per_si - 60.0).abs() < 1e-9);
        assert!((10e6 * Unit::bar().per_si - 100.0).abs() < 1e-9);
        assert_eq!(PressureUnit::MPa.format(6e6), "6 MPa");
        assert_eq!(PressureUnit::Bar.format(2.5e6), "25 bar");
    }
}
