//! Physical quantities with dimensions, parsed from the unit-carrying strings of
//! procedure and scenario files ("5 N", "200 mm", "2 deg/s", "50 px").
//!
//! Values are SI inside (m, s, N, kg, rad); a unit only exists at the edges.
//! A dimension is a vector of exponents over mass, length, time, angle, pixels
//! and frames. Angle, pixels and frames are kept as dimensions of their own
//! (although SI calls the radian dimensionless) so that `5 mm` given where an
//! angle or a pixel distance is expected is caught at load time.

use std::fmt;

/// Exponents of the base dimensions: kg, m, s, rad, px, frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub struct Dim(pub [i8; 6]);

const MASS: usize = 0;
const LENGTH: usize = 1;
const TIME: usize = 2;
const ANGLE: usize = 3;
const PIXEL: usize = 4;
const FRAME: usize = 5;

const fn base(i: usize, e: i8) -> Dim {
    let mut d = [0i8; 6];
    d[i] = e;
    Dim(d)
}

impl Dim {
    pub const NONE: Dim = Dim([0; 6]);
    pub const LENGTH: Dim = base(LENGTH, 1);
    pub const TIME: Dim = base(TIME, 1);
    pub const ANGLE: Dim = base(ANGLE, 1);
    pub const PIXELS: Dim = base(PIXEL, 1);
    pub const FRAMES: Dim = base(FRAME, 1);
    pub const MASS: Dim = base(MASS, 1);
    pub const FREQUENCY: Dim = base(TIME, -1);
    pub const FORCE: Dim = Dim([1, 1, -2, 0, 0, 0]);
    pub const TORQUE: Dim = Dim([1, 2, -2, 0, 0, 0]);
    pub const SPEED: Dim = Dim([0, 1, -1, 0, 0, 0]);
    pub const ANGULAR_SPEED: Dim = Dim([0, 0, -1, 1, 0, 0]);
    /// Linear stiffness, N/m.
    pub const STIFFNESS: Dim = Dim([1, 0, -2, 0, 0, 0]);
    /// Pa: kg m^-1 s^-2 (tissue and blood pressures).
    pub const PRESSURE: Dim = Dim([1, -1, -2, 0, 0, 0]);
    /// Joint stiffness, Nm/rad.
    pub const ANGULAR_STIFFNESS: Dim = Dim([1, 2, -2, -1, 0, 0]);
    /// Linear damping, N s/m.
    pub const DAMPING: Dim = Dim([1, 0, -1, 0, 0, 0]);
    /// Joint damping, Nm s (per rad).
    pub const ANGULAR_DAMPING: Dim = Dim([1, 2, -1, -1, 0, 0]);

    pub fn times(self, o: Dim) -> Dim {
        let mut d = self.0;
        for (a, b) in d.iter_mut().zip(o.0) {
            *a = a.saturating_add(b);
        }
        Dim(d)
    }

    pub fn powi(self, e: i8) -> Dim {
        let mut d = self.0;
        for a in d.iter_mut() {
            *a = a.saturating_mul(e);
        }
        Dim(d)
    }

    pub fn is_none(self) -> bool {
        self == Dim::NONE
    }

    /// A reader's name for the dimension ("force", "length", ...).
    pub fn name(self) -> String {
        for (d, name, _) in NAMED {
            if *d == self {
                return (*name).to_string();
            }
        }
        format!("quantity in {}", self.si_unit())
    }

    /// The unit a clinician would most likely write for this dimension: the
    /// hint for a bare number and the unit values are shown in.
    pub fn preferred_unit(self) -> &'static str {
        for (d, _, unit) in NAMED {
            if *d == self {
                return unit;
            }
        }
        ""
    }

    /// The SI unit string, e.g. "kg m^2 s^-2".
    pub fn si_unit(self) -> String {
        const SYMS: [&str; 6] = ["kg", "m", "s", "rad", "px", "frames"];
        let mut parts = Vec::new();
        for (sym, e) in SYMS.iter().zip(self.0) {
            match e {
                0 => {}
                1 => parts.push((*sym).to_string()),
                e => parts.push(format!("{sym}^{e}")),
            }
        }
        if parts.is_empty() { "(no unit)".to_string() } else { parts.join(" ") }
    }
}

/// Named dimensions with the unit shown to people.
const NAMED: &[(Dim, &str, &str)] = &[
    (Dim::NONE, "plain number", ""),
    (Dim::LENGTH, "length", "mm"),
    (Dim::TIME, "duration", "s"),
    (Dim::ANGLE, "angle", "deg"),
    (Dim::PIXELS, "pixel distance", "px"),
    (Dim::FRAMES, "frame count", "frames"),
    (Dim::MASS, "mass", "kg"),
    (Dim::FREQUENCY, "frequency", "Hz"),
    (Dim::FORCE, "force", "N"),
    (Dim::TORQUE, "torque", "Nm"),
    (Dim::SPEED, "speed", "mm/s"),
    (Dim::ANGULAR_SPEED, "angular speed", "deg/s"),
    (Dim::STIFFNESS, "stiffness", "N/m"),
    (Dim::PRESSURE, "pressure", "kPa"),
    (Dim::ANGULAR_STIFFNESS, "joint stiffness", "Nm/rad"),
    (Dim::DAMPING, "damping", "Ns/m"),
    (Dim::ANGULAR_DAMPING, "joint damping", "Nms"),
];

impl fmt::Display for Dim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name())
    }
}

/// Atomic unit symbols: (symbol, dimension, factor to SI).
const ATOMS: &[(&str, Dim, f64)] = &[
    ("N", Dim::FORCE, 1.0),
    ("mN", Dim::FORCE, 1e-3),
    ("Nm", Dim::TORQUE, 1.0),
    ("Ns", Dim([1, 1, -1, 0, 0, 0]), 1.0),
    ("Nms", Dim::ANGULAR_DAMPING, 1.0),
    ("m", Dim::LENGTH, 1.0),
    ("cm", Dim::LENGTH, 1e-2),
    ("mm", Dim::LENGTH, 1e-3),
    ("um", Dim::LENGTH, 1e-6),
    ("rad", Dim::ANGLE, 1.0),
    ("deg", Dim::ANGLE, std::f64::consts::PI / 180.0),
    ("s", Dim::TIME, 1.0),
    ("ms", Dim::TIME, 1e-3),
    ("us", Dim::TIME, 1e-6),
    ("min", Dim::TIME, 60.0),
    ("Hz", Dim::FREQUENCY, 1.0),
    ("kHz", Dim::FREQUENCY, 1e3),
    ("kg", Dim::MASS, 1.0),
    ("g", Dim::MASS, 1e-3),
    ("px", Dim::PIXELS, 1.0),
    ("frames", Dim::FRAMES, 1.0),
    ("frame", Dim::FRAMES, 1.0),
    ("%", Dim::NONE, 0.01),
    ("Pa", Dim::PRESSURE, 1.0),
    ("kPa", Dim::PRESSURE, 1e3),
    ("mmHg", Dim::PRESSURE, 133.322_387_415),
];

/// Every unit symbol a procedure may use (for hints and documentation).
pub fn unit_symbols() -> impl Iterator<Item = &'static str> {
    ATOMS.iter().map(|(s, _, _)| *s)
}

/// A value in SI with its dimension.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Quantity {
    pub si: f64,
    pub dim: Dim,
}

impl Quantity {
    pub const fn new(si: f64, dim: Dim) -> Self {
        Quantity { si, dim }
    }

    pub const fn plain(v: f64) -> Self {
        Quantity { si: v, dim: Dim::NONE }
    }

    /// The value expressed in `unit`, or `None` when the unit is unknown or of
    /// another dimension.
    pub fn in_unit(&self, unit: &str) -> Option<f64> {
        let (dim, factor) = parse_unit(unit).ok()?;
        (dim == self.dim).then(|| self.si / factor)
    }
}

impl fmt::Display for Quantity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let unit = self.dim.preferred_unit();
        match (unit, parse_unit(unit)) {
            ("", _) if self.dim.is_none() => write!(f, "{}", fmt_num(self.si)),
            (u, Ok((_, factor))) if !u.is_empty() => write!(f, "{} {u}", fmt_num(self.si / factor)),
            _ => write!(f, "{} {}", fmt_num(self.si), self.dim.si_unit()),
        }
    }
}

/// A short number for people: no trailing zeros, at most 4 decimals (a
/// tenth of a micrometre in mm, a tenth of a millinewton in N).
pub fn fmt_num(v: f64) -> String {
    if v == v.trunc() && v.abs() < 1e15 {
        return format!("{v:.0}");
    }
    let s = format!("{v:.4}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Why a quantity string did not parse.
#[derive(Debug, Clone, PartialEq)]
pub enum UnitError {
    NotANumber,
    NonFinite,
    UnknownUnit { unit: String, suggestion: Option<&'static str> },
}

impl fmt::Display for UnitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            UnitError::NotANumber => f.write_str("expected a number followed by a unit, e.g. 5 N"),
            UnitError::NonFinite => f.write_str("the value is not a finite number"),
            UnitError::UnknownUnit { unit, suggestion } => {
                write!(f, "unknown unit '{unit}'")?;
                if let Some(s) = suggestion {
                    write!(f, " (did you mean '{s}'?)")?;
                }
                Ok(())
            }
        }
    }
}

/// Parse a unit expression: atoms joined by `*` or `/`, each with an optional
/// integer power `^n` ("mm/s", "Nm/rad", "m/s^2", "N*s/m").
pub fn parse_unit(text: &str) -> Result<(Dim, f64), UnitError> {
    let text = text.trim();
    if text.is_empty() {
        return Ok((Dim::NONE, 1.0));
    }
    let mut dim = Dim::NONE;
    let mut factor = 1.0;
    let mut sign: i8 = 1;
    let mut rest = text;
    loop {
        let end = rest.find(['*', '/']).unwrap_or(rest.len());
        let token = rest[..end].trim();
        let (sym, pow) = match token.split_once('^') {
            Some((s, p)) => (s.trim(), p.trim().parse::<i8>().map_err(|_| unknown(text))?),
            None => (token, 1),
        };
        let &(_, d, f) = ATOMS.iter().find(|(s, _, _)| *s == sym).ok_or_else(|| unknown(text))?;
        let e = pow.saturating_mul(sign);
        dim = dim.times(d.powi(e));
        factor *= f.powi(e as i32);
        if end == rest.len() {
            break;
        }
        // After a '/', everything up to the next '/' is in the denominator.
        if rest.as_bytes()[end] == b'/' {
            sign = -1;
        }
        rest = &rest[end + 1..];
    }
    Ok((dim, factor))
}

fn unknown(text: &str) -> UnitError {
    UnitError::UnknownUnit { unit: text.to_string(), suggestion: crate::diag::did_you_mean(text, unit_symbols()) }
}

/// Parse "5 N", "200mm", "-1.5 deg/s", "50 %". A bare number parses as a plain
/// (dimensionless) quantity; whether that is allowed is the caller's business.
pub fn parse_quantity(text: &str) -> Result<Quantity, UnitError> {
    let t = text.trim();
    let split = t
        .char_indices()
        .find(|&(i, c)| {
            !(c.is_ascii_digit() || c == '.' || c == '+' || c == '-' || ((c == 'e' || c == 'E') && is_exponent(t, i)))
        })
        .map(|(i, _)| i)
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num.trim().parse().map_err(|_| UnitError::NotANumber)?;
    if !v.is_finite() {
        return Err(UnitError::NonFinite);
    }
    let (dim, factor) = parse_unit(unit)?;
    Ok(Quantity::new(v * factor, dim))
}

/// An 'e' is an exponent marker only when a digit (or sign and digit) follows.
fn is_exponent(t: &str, i: usize) -> bool {
    let rest = &t.as_bytes()[i + 1..];
    match rest.first() {
        Some(b'+' | b'-') => rest.get(1).is_some_and(u8::is_ascii_digit),
        Some(c) => c.is_ascii_digit(),
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_common_units_to_si() {
        let q = parse_quantity("5 N").unwrap();
        assert_eq!((q.si, q.dim), (5.0, Dim::FORCE));
        let q = parse_quantity("200 mm").unwrap();
        assert!((q.si - 0.2).abs() < 1e-12 && q.dim == Dim::LENGTH);
        let q = parse_quantity("5 mm/s").unwrap();
        assert!((q.si - 0.005).abs() < 1e-12 && q.dim == Dim::SPEED);
        let q = parse_quantity("90 deg").unwrap();
        assert!((q.si - std::f64::consts::FRAC_PI_2).abs() < 1e-12 && q.dim == Dim::ANGLE);
        let q = parse_quantity("10 deg/s").unwrap();
        assert_eq!(q.dim, Dim::ANGULAR_SPEED);
        let q = parse_quantity("25 Hz").unwrap();
        assert_eq!((q.si, q.dim), (25.0, Dim::FREQUENCY));
        let q = parse_quantity("50%").unwrap();
        assert_eq!((q.si, q.dim), (0.5, Dim::NONE));
        let q = parse_quantity("500 Nm/rad").unwrap();
        assert_eq!(q.dim, Dim::ANGULAR_STIFFNESS);
        let q = parse_quantity("20 Ns/m").unwrap();
        assert_eq!(q.dim, Dim::DAMPING);
        let q = parse_quantity("5 Nms").unwrap();
        assert_eq!(q.dim, Dim::ANGULAR_DAMPING);
        let q = parse_quantity("1e-3 m").unwrap();
        assert!((q.si - 1e-3).abs() < 1e-15);
        let q = parse_quantity("3 frames").unwrap();
        assert_eq!(q.dim, Dim::FRAMES);
        let q = parse_quantity("9.81 m/s^2").unwrap();
        assert_eq!(q.dim, Dim([0, 1, -2, 0, 0, 0]));
        assert_eq!(parse_quantity("7").unwrap().dim, Dim::NONE);
    }

    #[test]
    fn rejects_bad_quantities_with_a_reason() {
        assert_eq!(parse_quantity("abc"), Err(UnitError::NotANumber));
        assert!(matches!(parse_quantity("5 nm"), Err(UnitError::UnknownUnit { suggestion: Some(_), .. })));
        assert!(matches!(parse_quantity("1e999 N"), Err(UnitError::NonFinite)));
    }

    #[test]
    fn displays_in_the_preferred_unit() {
        assert_eq!(parse_quantity("0.2 m").unwrap().to_string(), "200 mm");
        assert_eq!(parse_quantity("5 N").unwrap().to_string(), "5 N");
        assert_eq!(parse_quantity("0.5 rad").unwrap().in_unit("rad"), Some(0.5));
    }
}
