//! Unit suffixes of `quantity_unit` names (DATA.md "Run tests and their columns").
//!
//! A name is split at its last underscore: `supply_pressure_MPa` is the quantity
//! `supply_pressure` in `MPa`. The conversion depends on the unit alone, never on the quantity:
//! any quantity given in a pressure unit (`pA_bar`, `dp_psi`, `pcyl_kPa`) becomes `_Pa`, any
//! length (`y_mm`, `x_um`) becomes `_m`. A name without an underscore (`sample`) is kept
//! verbatim and taken as dimensionless.

use serde::Serialize;

/// One unit suffix the reader knows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitDef {
    /// The suffix as written after the last underscore (case-sensitive: `MPa` is not `mPa`).
    pub suffix: &'static str,
    /// The canonical suffix the values are stored in.
    pub canonical: &'static str,
    /// Multiply a value in `suffix` by this to get it in `canonical`.
    pub factor: f64,
    /// What the unit is, for messages and reports.
    pub what: &'static str,
}

const fn kept(suffix: &'static str, what: &'static str) -> UnitDef {
    UnitDef {
        suffix,
        canonical: suffix,
        factor: 1.0,
        what,
    }
}

const fn lab(
    suffix: &'static str,
    canonical: &'static str,
    factor: f64,
    what: &'static str,
) -> UnitDef {
    UnitDef {
        suffix,
        canonical,
        factor,
        what,
    }
}

/// US liquid gallon in cubic metres.
pub const US_GALLON_M3: f64 = 3.785411784e-3;
/// Pound-force per square inch in pascals.
pub const PSI_PA: f64 = 6894.757293168;

/// Every suffix the reader accepts. The first seven are the canonical SI suffixes of DATA.md;
/// the next ones are other SI (or conventional) units kept as they are; the rest are lab units
/// converted on load.
pub const UNITS: &[UnitDef] = &[
    // canonical SI (DATA.md)
    kept("s", "time, s"),
    kept("A", "current, A"),
    kept("V", "voltage, V"),
    kept("m3s", "volume flow, m^3/s"),
    kept("Pa", "pressure, Pa"),
    kept("m", "length, m"),
    kept("N", "force, N"),
    // other units kept as they are
    kept("Hz", "frequency, Hz"),
    kept("rpm", "rotational speed, 1/min"),
    kept("K", "temperature, K"),
    kept("kg", "mass, kg"),
    kept("rad", "angle, rad"),
    // frequency responses (DATA.md): amplitude ratio and phase as a bench reports them
    kept("dB", "amplitude ratio, dB"),
    kept("deg", "angle, degree"),
    kept("m2", "area, m^2"),
    kept("m3", "volume, m^3"),
    // lab units, converted on load
    lab("ms", "s", 1e-3, "millisecond"),
    lab("mA", "A", 1e-3, "milliampere"),
    lab("lpm", "m3s", 1e-3 / 60.0, "litre per minute"),
    lab("gpm", "m3s", US_GALLON_M3 / 60.0, "US gallon per minute"),
    lab("bar", "Pa", 1e5, "bar"),
    lab("MPa", "Pa", 1e6, "megapascal"),
    lab("kPa", "Pa", 1e3, "kilopascal"),
    lab("psi", "Pa", PSI_PA, "pound-force per square inch"),
    lab("mm", "m", 1e-3, "millimetre"),
    lab("um", "m", 1e-6, "micrometre"),
    // electric field strength: kV/mm is canonical (the ER law's coefficients, MODEL.md 6)
    kept("kVmm", "field strength, kV/mm"),
    lab("Vm", "kVmm", 1e-6, "volt per metre"),
    lab("kVm", "kVmm", 1e-3, "kilovolt per metre"),
    lab("Vmm", "kVmm", 1e-3, "volt per millimetre"),
];

/// Looks a suffix up in [`UNITS`].
pub fn unit(suffix: &str) -> Option<&'static UnitDef> {
    UNITS.iter().find(|u| u.suffix == suffix)
}

/// The known suffixes, comma separated, for error messages.
pub fn known_suffixes() -> String {
    UNITS
        .iter()
        .map(|u| u.suffix)
        .collect::<Vec<_>>()
        .join(", ")
}

/// A unit conversion applied on load: `values_in_to = values_in_from * factor`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Conversion {
    /// The unit suffix in the file (`bar`).
    pub from_unit: String,
    /// The canonical suffix stored (`Pa`).
    pub to_unit: String,
    /// The factor applied.
    pub factor: f64,
}

impl std::fmt::Display for Conversion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} -> {} (x {:e})",
            self.from_unit, self.to_unit, self.factor
        )
    }
}

/// Why a name could not be read.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum NameError {
    Empty,
    EmptyQuantity,
    UnknownUnit(String),
}

/// A parsed `quantity_unit` name.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ParsedName {
    /// The canonical name (`dp_Pa` for `dp_bar`).
    pub canonical: String,
    /// Set when the unit is converted.
    pub conversion: Option<Conversion>,
}

/// Parses a column or condition name (already trimmed).
pub(crate) fn parse_name(name: &str) -> Result<ParsedName, NameError> {
    if name.is_empty() {
        return Err(NameError::Empty);
    }
    let Some((quantity, suffix)) = name.rsplit_once('_') else {
        return Ok(ParsedName {
            canonical: name.to_string(),
            conversion: None,
        });
    };
    if quantity.is_empty() {
        return Err(NameError::EmptyQuantity);
    }
    let u = unit(suffix).ok_or_else(|| NameError::UnknownUnit(suffix.to_string()))?;
    if u.suffix == u.canonical {
        Ok(ParsedName {
            canonical: name.to_string(),
            conversion: None,
        })
    } else {
        Ok(ParsedName {
            canonical: format!("{quantity}_{}", u.canonical),
            conversion: Some(Conversion {
                from_unit: u.suffix.to_string(),
                to_unit: u.canonical.to_string(),
                factor: u.factor,
            }),
        })
    }
}

/// True when `name` is already in canonical form (what the writer may emit).
pub(crate) fn is_canonical(name: &str) -> bool {
    matches!(parse_name(name), Ok(p) if p.conversion.is_none())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_names_are_kept() {
        for n in [
            "t_s",
            "i_A",
            "u_V",
            "q_m3s",
            "pA_Pa",
            "y_m",
            "spring_preload_N",
            "sample",
            "engine_speed_rpm",
        ] {
            let p = parse_name(n).unwrap();
            assert_eq!(p.canonical, n);
            assert!(p.conversion.is_none());
            assert!(is_canonical(n));
        }
    }

    #[test]
    fn lab_units_convert_by_unit_not_quantity() {
        let cases = [
            ("t_ms", "t_s", 1e-3),
            ("i_mA", "i_A", 1e-3),
            ("q_lpm", "q_m3s", 1e-3 / 60.0),
            ("q_gpm", "q_m3s", 3.785411784e-3 / 60.0),
            ("dp_bar", "dp_Pa", 1e5),
            ("pcyl_MPa", "pcyl_Pa", 1e6),
            ("pS_kPa", "pS_Pa", 1e3),
            ("pl_psi", "pl_Pa", 6894.757293168),
            ("y_mm", "y_m", 1e-3),
            ("y_um", "y_m", 1e-6),
            ("x_um", "x_m", 1e-6),
            ("x_mm", "x_m", 1e-3),
            ("supply_pressure_MPa", "supply_pressure_Pa", 1e6),
        ];
        for (from, to, factor) in cases {
            let p = parse_name(from).unwrap();
            assert_eq!(p.canonical, to, "{from}");
            assert_eq!(p.conversion.unwrap().factor, factor, "{from}");
            assert!(!is_canonical(from));
        }
    }

    #[test]
    fn bad_names() {
        assert_eq!(parse_name(""), Err(NameError::Empty));
        assert_eq!(parse_name("_s"), Err(NameError::EmptyQuantity));
        assert_eq!(parse_name("q_"), Err(NameError::UnknownUnit(String::new())));
        assert_eq!(
            parse_name("p_mpa"),
            Err(NameError::UnknownUnit("mpa".into()))
        );
        assert_eq!(parse_name("T_C"), Err(NameError::UnknownUnit("C".into())));
        assert!(known_suffixes().starts_with("s, A, V, m3s, Pa, m, N"));
    }

    #[test]
    fn suffixes_are_unique_and_canonical_targets_exist() {
        for (i, u) in UNITS.iter().enumerate() {
            assert!(
                UNITS[i + 1..].iter().all(|v| v.suffix != u.suffix),
                "{}",
                u.suffix
            );
            let c = unit(u.canonical).unwrap();
            assert_eq!(c.canonical, c.suffix);
            assert!(u.factor.is_finite() && u.factor > 0.0);
        }
    }

    #[test]
    fn field_strength_converts_to_kv_per_mm() {
        let p = parse_name("e_Vm").unwrap();
        assert_eq!(p.canonical, "e_kVmm");
        assert_eq!(p.conversion.unwrap().factor, 1e-6);
        assert!(parse_name("e_bias_kVmm").unwrap().conversion.is_none());
        assert_eq!(parse_name("e_kVm").unwrap().canonical, "e_kVmm");
        assert_eq!(
            parse_name("e_Vmm").unwrap().conversion.unwrap().factor,
            1e-3
        );
    }
}
