//! Numbers for people: a value and its unit with an SI prefix that keeps three significant
//! digits readable (`32.1 µm`, `1.20 m`, `0 m`), and the parser that reads them back (the tests
//! read the daemon's summary through it).
//!
//! Machine-readable outputs (`--json`, CSV) keep plain SI numbers; only text for people goes
//! through [`si`].

use std::fmt;

/// The prefixes used, largest first, with their factors. `u` is accepted when parsing for `µ`.
const PREFIXES: [(&str, f64); 7] = [
    ("G", 1e9),
    ("M", 1e6),
    ("k", 1e3),
    ("", 1.0),
    ("m", 1e-3),
    ("µ", 1e-6),
    ("n", 1e-9),
];

/// A value with a unit, displayed with the SI prefix that puts 1 ≤ mantissa < 1000.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Si<'a> {
    value: f64,
    unit: &'a str,
}

/// `value` in `unit` (an SI base or derived unit: `m`, `s`, `m/s`, `rad`), for display.
pub fn si(value: f64, unit: &str) -> Si<'_> {
    Si { value, unit }
}

/// `x` with `digits` significant digits, trailing zeros after the point dropped, no exponent
/// for magnitudes from 1e-4 to 1e6 (and an exponent, `1.5e-7`, outside them).
pub fn sig(x: f64, digits: usize) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 {
        return "0".to_owned();
    }
    let digits = digits.max(1);
    let mag = x.abs().log10().floor() as i32;
    if !(-4..6).contains(&mag) {
        let s = format!("{:.*e}", digits - 1, x);
        // `1.50e-7` → `1.5e-7`.
        return match s.split_once('e') {
            Some((m, e)) => format!("{}e{e}", trim(m)),
            None => s,
        };
    }
    let decimals = (digits as i32 - 1 - mag).max(0) as usize;
    let s = format!("{x:.decimals$}");
    // Rounding may carry into a new digit (999.6 → "1000"): that is still the right value.
    trim(&s).to_owned()
}

fn trim(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

impl fmt::Display for Si<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (v, unit) = (self.value, self.unit);
        // Below a thousandth of the smallest prefix is rounding noise (`-6e-17` for a zero).
        if !v.is_finite() || v.abs() < 1e-12 {
            let v = if v.is_finite() { 0.0 } else { v };
            return write!(f, "{} {unit}", sig(v, 3));
        }
        let a = v.abs();
        // The largest prefix whose factor is at most the value; below nano stay in nano.
        let (p, k) = PREFIXES
            .iter()
            .copied()
            .find(|(_, k)| a >= *k * (1.0 - 5e-4))
            .unwrap_or(PREFIXES[PREFIXES.len() - 1]);
        let m = v / k;
        // 999.96 mm rounds to "1000 mm": show it as the next prefix's 1 instead.
        if m.abs() >= 999.5 && k < PREFIXES[0].1 {
            if let Some((p2, k2)) = PREFIXES.iter().rev().copied().find(|(_, k2)| *k2 > k) {
                return write!(f, "{} {p2}{unit}", sig(v / k2, 3));
            }
        }
        write!(f, "{} {p}{unit}", sig(m, 3))
    }
}

/// The units [`parse_si`] reads a prefix in front of.
const UNITS: [&str; 6] = ["m", "s", "m/s", "rad", "rad/s", "Hz"];

/// Reads `"32.1 µm"` back as `(3.21e-5, "m")`: a number, then optionally a unit that may carry
/// one of the prefixes [`si`] writes (`u` for `µ` too). A prefix is taken only in front of a
/// known unit (m, s, m/s, rad, rad/s, Hz), so `"12 used"` is 12 with the word `used` and `"3 m"`
/// is three metres. `None` if the text does not start with a number.
pub fn parse_si(text: &str) -> Option<(f64, &str)> {
    let mut parts = text.split_whitespace();
    let number: f64 = parts.next()?.parse().ok()?;
    let word = parts.next().unwrap_or("");
    // `422 mm, max 575 mm`: punctuation after a unit is not part of it.
    let unit = word.trim_end_matches([',', ';', ')']);
    if !UNITS.iter().any(|u| unit.ends_with(u)) {
        return Some((number, word));
    }
    if UNITS.contains(&unit) {
        return Some((number, unit));
    }
    let prefixes = PREFIXES.iter().copied().chain([("u", 1e-6)]);
    for (p, k) in prefixes.filter(|(p, _)| !p.is_empty()) {
        if let Some(rest) = unit.strip_prefix(p) {
            if UNITS.contains(&rest) {
                return Some((number * k, rest));
            }
        }
    }
    Some((number, unit))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_take_the_prefix_that_fits() {
        let cases = [
            (3.21e-5, "m", "32.1 µm"),
            (1.2, "m", "1.2 m"),
            (0.0012, "m", "1.2 mm"),
            (0.000999, "m", "999 µm"),
            (0.0009996, "m", "1 mm"),
            (0.0, "m", "0 m"),
            (-6e-17, "m", "0 m"),
            (2500.0, "m/s", "2.5 km/s"),
            (0.25, "m/s", "250 mm/s"),
            (1.5e-12, "m", "0.0015 nm"),
            (f64::NAN, "m", "NaN m"),
        ];
        for (v, unit, want) in cases {
            assert_eq!(si(v, unit).to_string(), want, "{v} {unit}");
        }
    }

    #[test]
    fn significant_digits_drop_trailing_zeros_and_noise() {
        assert_eq!(sig(4.56789, 3), "4.57");
        assert_eq!(sig(0.8, 3), "0.8");
        assert_eq!(sig(1000.0, 3), "1000");
        assert_eq!(sig(-6e-17, 3), "-6e-17");
        assert_eq!(sig(1.5e-7, 3), "1.5e-7");
        assert_eq!(sig(0.0, 3), "0");
        assert_eq!(sig(999.96, 3), "1000");
    }

    #[test]
    fn what_is_written_reads_back() {
        for v in [3.21e-5, 1.2, 0.0012, 7.77e-8, 4.5e3, -0.25, 0.0] {
            for unit in ["m", "s", "m/s", "rad"] {
                let text = si(v, unit).to_string();
                let (back, u) = parse_si(&text).unwrap();
                assert_eq!(u, unit, "{text}");
                let tol = 5e-3 * v.abs();
                assert!((back - v).abs() <= tol, "{text} read as {back}, wrote {v}");
            }
        }
        assert_eq!(parse_si("12 us"), Some((12e-6, "s")));
        assert_eq!(parse_si("3.5e-5 m"), Some((3.5e-5, "m")));
        assert_eq!(parse_si("17"), Some((17.0, "")));
        assert_eq!(parse_si("12 used, 3 dropped"), Some((12.0, "used,")));
        assert_eq!(parse_si("422 mm, max 575 mm"), Some((0.422, "m")));
        assert_eq!(parse_si("250 mm/s"), Some((0.25, "m/s")));
        assert_eq!(parse_si("m 3"), None);
    }
}
