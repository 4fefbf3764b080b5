//! Header keys: the typed values written and read, the names reserved for
//! FITS structure and for the frame layout, and the parsing of raw card
//! values (FITS 4.0 §4.2: strings in quotes with '' for a quote, logical
//! T/F, integers, reals with E or D exponents).

use super::raw::Card;

/// The value of a header key.
#[derive(Clone, Debug, PartialEq)]
pub enum KeyValue {
    F64(f64),
    I64(i64),
    Bool(bool),
    Str(String),
}

impl From<f64> for KeyValue {
    fn from(v: f64) -> Self {
        KeyValue::F64(v)
    }
}
impl From<i64> for KeyValue {
    fn from(v: i64) -> Self {
        KeyValue::I64(v)
    }
}
impl From<bool> for KeyValue {
    fn from(v: bool) -> Self {
        KeyValue::Bool(v)
    }
}
impl From<&str> for KeyValue {
    fn from(v: &str) -> Self {
        KeyValue::Str(v.to_string())
    }
}
impl From<String> for KeyValue {
    fn from(v: String) -> Self {
        KeyValue::Str(v)
    }
}

/// One header key: name (at most 8 characters of `A-Z 0-9 - _`), value
/// and comment.
#[derive(Clone, Debug, PartialEq)]
pub struct HeaderKey {
    pub name: String,
    pub value: KeyValue,
    pub comment: String,
}

impl HeaderKey {
    pub fn new(name: &str, value: impl Into<KeyValue>, comment: &str) -> Self {
        Self {
            name: name.to_string(),
            value: value.into(),
            comment: comment.to_string(),
        }
    }
}

/// One header card as text, as a header view shows it: the name, the
/// value as FITS writes it (strings in quotes, logicals T/F; empty for
/// COMMENT, HISTORY and blank cards) and the comment.
#[derive(Clone, Debug, PartialEq)]
pub struct HeaderCard {
    pub name: String,
    pub value: String,
    pub comment: String,
}

impl HeaderCard {
    /// The card of a typed key, its value written as FITS writes it
    /// (reals in their shortest exact form).
    pub fn of_key(k: &HeaderKey) -> Self {
        Self {
            name: k.name.clone(),
            value: format_value(&k.value),
            comment: k.comment.clone(),
        }
    }
}

impl HeaderCard {
    /// The card in its three parts as [`std::fmt::Display`] writes them:
    /// the name (8 columns), `= value` (empty for a commentary card, whose
    /// text comes instead), and ` / comment` (empty when there is none).
    pub fn parts(&self) -> (String, String, String) {
        let name = format!("{:<8}", self.name);
        if self.value.is_empty() {
            return (name, self.comment.trim_end().to_string(), String::new());
        }
        let value = if self.value.starts_with('\'') {
            format!("= {:<20}", self.value)
        } else {
            format!("= {:>20}", self.value)
        };
        let comment = if self.comment.is_empty() {
            String::new()
        } else {
            format!(" / {}", self.comment)
        };
        (name, value, comment)
    }
}

impl std::fmt::Display for HeaderCard {
    /// The card in the fixed format (FITS 4.0 §4.2): the name in 8
    /// columns, `= `, a string from column 11 or a number right-aligned
    /// to column 30, then ` / ` and the comment; commentary cards are the
    /// name and their text.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (name, value, comment) = self.parts();
        let line = format!("{name}{value}{comment}");
        write!(f, "{}", line.trim_end())
    }
}

/// A typed value as FITS text: strings quoted (quotes doubled, padded to
/// 8 characters as cfitsio writes them), logicals T/F, integers as they
/// are, reals in their shortest exact form with an E exponent where one
/// is needed.
pub fn format_value(v: &KeyValue) -> String {
    match v {
        // At least 8 characters between the quotes (FITS 4.0 §4.2.1.1).
        KeyValue::Str(s) => format!("'{:<8}'", s.replace('\'', "''")),
        KeyValue::Bool(b) => if *b { "T" } else { "F" }.to_string(),
        KeyValue::I64(i) => i.to_string(),
        KeyValue::F64(x) => format_real(*x),
    }
}

/// A real as FITS text: the shortest digits that read back exactly, with
/// a decimal point, and an E exponent for very large or small values.
pub(super) fn format_real(x: f64) -> String {
    let a = x.abs();
    if x != 0.0 && !(1e-4..1e15).contains(&a) {
        return format!("{x:E}");
    }
    let s = format!("{x}");
    if s.contains('.') || !x.is_finite() {
        s
    } else {
        format!("{s}.0")
    }
}

/// Keys the frame layout writes itself (see the module's layout).
pub(super) const FRAME_KEYS: &[&str] = &[
    "DATE-OBS", "EXPTIME", "SEQTIME", "FRAMENUM", "REFSON", "FIBERX", "FIBERY", "SEED",
];

/// The frame layout's keys besides `FRAME_KEYS`: the angles and the
/// receiver's readings (RECN, then RECk, RECTk, RECEk for k = 1..RECN).
pub(super) const ANGLE_KEYS: &[&str] = &["PARANG", "ROTANG", "RECN"];

pub(super) use smfcouple_core::frame::MAX_READINGS;

/// Whether `name` belongs to the frame layout.
pub(super) fn is_frame_key(name: &str) -> bool {
    if FRAME_KEYS.contains(&name) || ANGLE_KEYS.contains(&name) {
        return true;
    }
    let digits = |s: &str| !s.is_empty() && s.len() <= 3 && s.bytes().all(|b| b.is_ascii_digit());
    ["RECT", "RECE", "REC"]
        .iter()
        .any(|p| name.strip_prefix(p).is_some_and(digits))
}

/// Keys of the field extensions.
pub(super) const FIELD_KEYS: &[&str] = &[
    "SMFFIELD", "FLUX", "STARX", "STARY", "ORIGX", "ORIGY", "OFFSX", "OFFSY",
];

/// Structural and tile-compression keys (FITS 4.0 §4.4, §10): never
/// scene keys.
const STRUCTURAL: &[&str] = &[
    "SIMPLE", "BITPIX", "NAXIS", "EXTEND", "INHERIT", "XTENSION", "PCOUNT", "GCOUNT", "BZERO",
    "BSCALE", "BLANK", "EXTNAME", "EXTVER", "EXTLEVEL", "END", "COMMENT", "HISTORY", "CONTINUE",
    "CHECKSUM", "DATASUM", "TFIELDS", "THEAP", "ZIMAGE", "ZSIMPLE", "ZEXTEND", "ZBITPIX", "ZNAXIS",
    "ZCMPTYPE", "ZQUANTIZ", "ZDITHER0", "ZPCOUNT", "ZGCOUNT", "ZHECKSUM", "ZDATASUM", "ZTENSION",
    "ZBLANK", "ZSCALE", "ZZERO", "ZMASKCMP", "ZBLOCKED",
];

/// Indexed structural families: NAXISn, TTYPEn, ZTILEn, ...
const STRUCTURAL_PREFIXES: &[&str] = &[
    "NAXIS", "TTYPE", "TFORM", "TUNIT", "TSCAL", "TZERO", "TNULL", "TDISP", "TDIM", "TBCOL",
    "ZNAXIS", "ZTILE", "ZNAME", "ZVAL",
];

/// Whether `name` is a structural key a scene key may not use or shadow.
pub(super) fn is_structural(name: &str) -> bool {
    name.is_empty()
        || STRUCTURAL.contains(&name)
        || STRUCTURAL_PREFIXES.iter().any(|p| {
            name.strip_prefix(p)
                .is_some_and(|rest| !rest.is_empty() && rest.bytes().all(|b| b.is_ascii_digit()))
        })
}

/// Whether `name` is a legal FITS keyword (FITS 4.0 §4.1.2.1).
pub(super) fn is_valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 8
        && name
            .bytes()
            .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'-' || b == b'_')
}

/// Length of a string value once quotes are doubled, as cfitsio writes it.
pub(super) fn quoted_len(s: &str) -> usize {
    s.len() + s.matches('\'').count()
}

/// The fewest significant digits (1..=17) that print `v` back exactly,
/// so keys read `0.1`, not `0.10000000000000001`.
pub(super) fn shortest_digits(v: f64) -> i32 {
    // Rust's `{:e}` prints the shortest round-trip mantissa.
    let s = format!("{v:e}");
    let mantissa = s.split('e').next().unwrap_or("");
    let digits = mantissa.bytes().filter(u8::is_ascii_digit).count();
    digits.clamp(1, 17) as i32
}

/// A parsed raw value, or `None` for an undefined or complex value.
pub(super) fn parse_value(raw: &str) -> Option<KeyValue> {
    let raw = raw.trim();
    if let Some(inner) = raw.strip_prefix('\'') {
        let inner = inner.strip_suffix('\'').unwrap_or(inner);
        return Some(KeyValue::Str(
            inner.replace("''", "'").trim_end().to_string(),
        ));
    }
    match raw {
        "" => return None,
        "T" => return Some(KeyValue::Bool(true)),
        "F" => return Some(KeyValue::Bool(false)),
        _ => {}
    }
    if let Ok(i) = raw.parse::<i64>() {
        return Some(KeyValue::I64(i));
    }
    parse_real(raw).map(KeyValue::F64)
}

/// A FITS real (also integers too large for i64), D exponents accepted.
pub(super) fn parse_real(raw: &str) -> Option<f64> {
    let t = raw.trim().replace(['D', 'd'], "E");
    if t.is_empty() || !t.bytes().any(|b| b.is_ascii_digit()) {
        return None;
    }
    // Reject what Rust parses but FITS does not write: inf, nan.
    if t.bytes()
        .any(|b| b.is_ascii_alphabetic() && b != b'E' && b != b'e')
    {
        return None;
    }
    t.parse::<f64>().ok()
}

/// Looks up the first card called `name`.
pub(super) fn find<'a>(cards: &'a [Card], name: &str) -> Option<&'a Card> {
    cards.iter().find(|c| c.name == name)
}

/// The cards that are neither structural nor part of the frame or field
/// layout, parsed (cards whose values cannot be parsed are skipped).
pub(super) fn extra_keys(cards: &[Card]) -> Vec<HeaderKey> {
    cards
        .iter()
        .filter(|c| {
            !is_structural(&c.name)
                && !is_frame_key(&c.name)
                && !FIELD_KEYS.contains(&c.name.as_str())
        })
        .filter_map(|c| {
            parse_value(&c.value).map(|value| HeaderKey {
                name: c.name.clone(),
                value,
                comment: c.comment.clone(),
            })
        })
        .collect()
}

/// The scene's parameters as FITS header keys.
pub fn scene_keys(scene: &smfcouple_core::sim::scene::Scene) -> Vec<HeaderKey> {
    scene
        .fits_keys()
        .into_iter()
        .map(|(name, v, comment)| {
            let value = match v {
                smfcouple_core::sim::scene::KeyValue::Real(x) => KeyValue::F64(x),
                smfcouple_core::sim::scene::KeyValue::Text(s) => KeyValue::Str(s),
            };
            HeaderKey {
                name,
                value,
                comment,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_parse_as_fits_writes_them() {
        assert_eq!(parse_value("'it''s  '"), Some(KeyValue::Str("it's".into())));
        assert_eq!(parse_value("T"), Some(KeyValue::Bool(true)));
        assert_eq!(parse_value("-42"), Some(KeyValue::I64(-42)));
        assert_eq!(parse_value("1.5D3"), Some(KeyValue::F64(1500.0)));
        assert_eq!(parse_value("2.5E-01"), Some(KeyValue::F64(0.25)));
        assert_eq!(parse_value("(1.0, 2.0)"), None);
        assert_eq!(parse_value(""), None);
        assert_eq!(parse_real("inf"), None);
    }

    #[test]
    fn shortest_digits_round_trip() {
        assert_eq!(shortest_digits(0.1), 1);
        assert_eq!(shortest_digits(101.37), 5);
        assert_eq!(shortest_digits(1.0 / 3.0), 16);
        assert_eq!(shortest_digits(0.0), 1);
    }

    #[test]
    fn structural_names() {
        assert!(is_structural("NAXIS2"));
        assert!(is_structural("ZTILE1"));
        assert!(!is_structural("NAXISX"));
        assert!(!is_structural("DROT"));
        assert!(is_valid_name("D-R0_1"));
        assert!(!is_valid_name("dr0"));
        assert!(!is_valid_name("TOOLONGNAME"));
    }
}
