//! Number formatting for tick labels, legends and tables.

/// Formats `v` with `sig` significant digits, trailing zeros trimmed; scientific notation
/// (`1.23e-7`) outside 1e-3..1e6. Non-finite values print as `n/a`, `inf`, `-inf`.
pub fn format_sig(v: f64, sig: usize) -> String {
    if v.is_nan() {
        return "n/a".into();
    }
    if v.is_infinite() {
        return if v > 0.0 { "inf".into() } else { "-inf".into() };
    }
    if v == 0.0 {
        return "0".into();
    }
    let sig = sig.clamp(1, 15);
    let a = v.abs();
    if !(1e-3..1e6).contains(&a) {
        let s = format!("{:.*e}", sig - 1, v);
        // `1.2300e-7` -> `1.23e-7`
        if let Some((m, e)) = s.split_once('e') {
            return format!("{}e{}", trim_zeros(m), e);
        }
        return s;
    }
    let mag = a.log10().floor() as i32;
    let decimals = (sig as i32 - 1 - mag).max(0) as usize;
    let s = format!("{:.*}", decimals, v);
    let s = trim_zeros(&s);
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

fn trim_zeros(s: &str) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s.to_string()
    }
}

/// Smallest number of decimals (0..=9) that prints every tick exactly.
pub(crate) fn tick_decimals(ticks: &[f64]) -> usize {
    let scale = ticks
        .iter()
        .fold(0.0_f64, |m, t| m.max(t.abs()))
        .max(1e-300);
    for d in 0..=9usize {
        let p = 10f64.powi(d as i32);
        if ticks
            .iter()
            .all(|t| ((t * p).round() / p - t).abs() <= 1e-9 * scale.max(1.0 / p))
        {
            return d;
        }
    }
    9
}

/// Formats a tick with a fixed number of decimals; never prints `-0`.
pub(crate) fn format_tick(v: f64, decimals: usize) -> String {
    let s = format!("{:.*}", decimals, v);
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// Power of ten (a multiple of 3) to factor out of an axis whose largest magnitude is
/// `max_abs`, so tick labels stay short: 0 for 1e-2 <= max_abs < 1e5.
pub(crate) fn axis_exponent(max_abs: f64) -> i32 {
    if !max_abs.is_finite() || max_abs == 0.0 || (1e-2..1e5).contains(&max_abs) {
        return 0;
    }
    let e = max_abs.log10().floor() as i32;
    3 * e.div_euclid(3)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn significant_digits() {
        assert_eq!(format_sig(1.23456, 3), "1.23");
        assert_eq!(format_sig(2.0, 3), "2");
        assert_eq!(format_sig(0.000_123_4, 3), "1.23e-4");
        assert_eq!(format_sig(-1234.6, 4), "-1235");
        assert_eq!(format_sig(2.5e-7, 3), "2.5e-7");
        assert_eq!(format_sig(f64::NAN, 3), "n/a");
        assert_eq!(format_sig(-0.0000001, 2), "-1e-7");
        assert_eq!(format_sig(1.0e7, 3), "1e7");
    }

    #[test]
    fn tick_decimals_fit_the_step() {
        assert_eq!(tick_decimals(&[0.0, 2.0, 4.0]), 0);
        assert_eq!(tick_decimals(&[0.0, 0.5, 1.0]), 1);
        assert_eq!(tick_decimals(&[0.1, 0.2, 0.30000000000000004]), 1);
        assert_eq!(tick_decimals(&[-0.025, 0.0, 0.025]), 3);
        assert_eq!(format_tick(-0.0001, 2), "0.00");
        assert_eq!(format_tick(-1.5, 1), "-1.5");
    }

    #[test]
    fn exponent_only_for_extreme_ranges() {
        assert_eq!(axis_exponent(8.0), 0);
        assert_eq!(axis_exponent(12000.0), 0);
        assert_eq!(axis_exponent(2.5e-3), -3);
        assert_eq!(axis_exponent(4.0e-7), -9);
        assert_eq!(axis_exponent(3.0e6), 6);
        assert_eq!(axis_exponent(0.0), 0);
    }
}
