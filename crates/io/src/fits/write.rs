//! Writing one frame per FITS file, in the layout the module documents:
//! the image and its keys, the scene keys, then one extension per star
//! field. Everything is validated before cfitsio is called, so a bad key or
//! name gives a message, not a half-written file.

use super::FitsError;
use super::keys::{self, HeaderCard, HeaderKey, KeyValue};
use super::raw::{self, Handle, RawError};
use smfcouple_core::frame::{Frame, StarField};
use std::path::Path;

/// Pixel type of the written image.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PixelType {
    /// IEEE float32 (BITPIX −32): pixels written bit-exact.
    #[default]
    F32,
    /// Unsigned 16-bit (BITPIX 16, BZERO 32768): pixels rounded (half away
    /// from zero) and clipped to 0..=65535, NaN written as 0.
    U16,
}

/// How [`write_frame`] writes a file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WriteOptions {
    pub dtype: PixelType,
    /// Lossless tile compression: Rice for 16-bit images, GZIP without
    /// quantization for float32 images and the star fields.
    pub compress: bool,
    /// Scene parameters written after the frame keys (names of at most 8
    /// characters, not one of the structural or frame-layout keys).
    pub extra_keys: Vec<HeaderKey>,
}

/// Writes `frame` to `path` (replacing an existing file) in the module's
/// layout. Reading it back with [`super::read_frames`] gives an equal frame
/// (with `meta.source` set to the file).
pub fn write_frame(
    path: impl AsRef<Path>,
    frame: &Frame,
    opts: &WriteOptions,
) -> Result<(), FitsError> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let bad = |what: &str, reason: String| FitsError::BadOutput {
        file: file.clone(),
        what: what.to_string(),
        reason,
    };
    let cpath = path
        .to_str()
        .ok_or_else(|| bad("the file", "the path is not valid UTF-8".into()))?;
    if cpath.contains('[') {
        return Err(bad(
            "the file",
            "cfitsio reads '[' in a file name as a filter".into(),
        ));
    }
    validate(frame, opts).map_err(|(what, reason)| bad(&what, reason))?;

    let result = Handle::create(cpath)
        .map_err(|e| lib(&file, "creating the file", e))
        .and_then(|mut h| {
            write_all(&mut h, &file, frame, opts)?;
            h.close().map_err(|e| lib(&file, "closing the file", e))
        });
    if result.is_err() {
        // Leave no half-written file behind.
        let _ = std::fs::remove_file(path);
    }
    result
}

fn lib(location: &str, action: &str, e: RawError) -> FitsError {
    FitsError::Library {
        location: location.to_string(),
        action: action.to_string(),
        reason: e.to_string(),
    }
}

/// Printable ASCII, the only characters FITS headers allow (FITS 4.0 §4.1).
fn check_text(text: &str) -> Result<(), String> {
    match text.chars().find(|c| !(' '..='~').contains(c)) {
        Some(c) => Err(format!(
            "{c:?} is not printable ASCII, which FITS headers require"
        )),
        None => Ok(()),
    }
}

fn check_string_value(text: &str) -> Result<(), String> {
    check_text(text)?;
    let n = keys::quoted_len(text);
    if n > 68 {
        return Err(format!(
            "{n} characters (quotes doubled), more than the 68 a card holds"
        ));
    }
    Ok(())
}

/// Everything that would make cfitsio fail or the file unreadable, as
/// (what, why).
fn validate(frame: &Frame, opts: &WriteOptions) -> Result<(), (String, String)> {
    if frame.image.is_empty() {
        return Err(("the image".into(), "it has no pixels".into()));
    }
    if let Some(d) = &frame.meta.date_obs {
        check_string_value(d).map_err(|r| ("key DATE-OBS".to_string(), r))?;
    }
    for (name, v) in [("EXPTIME", frame.meta.exptime), ("SEQTIME", frame.meta.t)] {
        if !v.is_finite() {
            return Err((format!("key {name}"), format!("{v} is not finite")));
        }
    }
    if let Some(p) = frame.meta.fiber
        && !(p.x.is_finite() && p.y.is_finite())
    {
        return Err((
            "keys FIBERX/FIBERY".into(),
            format!("({}, {}) is not finite", p.x, p.y),
        ));
    }
    let mut seen: Vec<&str> = Vec::new();
    for k in &opts.extra_keys {
        check_extra_key(k, &seen).map_err(|r| (format!("extra key {:?}", k.name), r))?;
        seen.push(&k.name);
    }
    for (i, f) in frame.fields.iter().enumerate() {
        let what = format!("star field {i} ({:?})", f.name);
        check_string_value(&f.name).map_err(|r| (what.clone(), format!("name: {r}")))?;
        if f.field.is_empty() {
            return Err((what, "the field has no samples".into()));
        }
        if !(f.flux.is_finite() && f.position.x.is_finite() && f.position.y.is_finite()) {
            return Err((what, "flux or position is not finite".into()));
        }
    }
    Ok(())
}

/// Why `k` cannot be an extra key after the keys `seen` (`Ok` when it
/// can).
fn check_extra_key(k: &HeaderKey, seen: &[&str]) -> Result<(), String> {
    if !keys::is_valid_name(&k.name) {
        return Err("a FITS key name has 1 to 8 characters of A-Z, 0-9, '-' and '_'".into());
    }
    if keys::is_structural(&k.name) || keys::is_frame_key(&k.name) {
        return Err("the name is reserved for the FITS structure or the frame layout".into());
    }
    if seen.contains(&k.name.as_str()) {
        return Err("the name is given twice".into());
    }
    check_text(&k.comment).map_err(|r| format!("comment: {r}"))?;
    match &k.value {
        KeyValue::F64(v) if !v.is_finite() => Err(format!("{v} is not finite")),
        KeyValue::Str(s) => check_string_value(s),
        _ => Ok(()),
    }
}

/// The keys of `keys` [`write_frame`] takes as extra keys, in order (the
/// first of a repeated name): keys read from another program's header
/// can carry names or values this writer refuses.
pub fn writable_keys(keys: &[HeaderKey]) -> Vec<HeaderKey> {
    let mut seen: Vec<&str> = Vec::new();
    let mut out = Vec::with_capacity(keys.len());
    for k in keys {
        if check_extra_key(k, &seen).is_ok() {
            seen.push(&k.name);
            out.push(k.clone());
        }
    }
    out
}

fn write_all(
    h: &mut Handle,
    file: &str,
    frame: &Frame,
    opts: &WriteOptions,
) -> Result<(), FitsError> {
    let hdu_loc = |hdu: usize| format!("{file}[HDU {hdu}]");
    let mut hdu = 0;
    let (bitpix, ctype, float) = match opts.dtype {
        PixelType::F32 => (raw::FLOAT_IMG, raw::GZIP_2, true),
        PixelType::U16 => (raw::USHORT_IMG, raw::RICE_1, false),
    };
    if opts.compress {
        // A compressed image is a table extension: the primary stays empty.
        h.create_image(raw::BYTE_IMG, &[])
            .map_err(|e| lib(file, "writing the empty primary", e))?;
        h.set_compression(ctype, float)
            .map_err(|e| lib(file, "setting the compression", e))?;
        hdu = 1;
    }
    let loc = hdu_loc(hdu);
    let (nx, ny) = (frame.nx(), frame.ny());
    h.create_image(bitpix, &[nx, ny])
        .map_err(|e| lib(&loc, "creating the image", e))?;
    if opts.compress {
        h.update_str("EXTNAME", "FRAME", "camera frame")
            .map_err(|e| lib(&loc, "writing EXTNAME", e))?;
    }
    write_frame_keys(h, frame, opts).map_err(|e| lib(&loc, "writing the header", e))?;
    // Row-major [[y, x]] order is FITS order: x varies fastest.
    let pixels: Vec<f32> = frame.image.iter().copied().collect();
    match opts.dtype {
        PixelType::F32 => h.write_f32(&pixels),
        PixelType::U16 => {
            let v: Vec<u16> = pixels
                .iter()
                .map(|p| p.round().clamp(0.0, 65535.0) as u16)
                .collect();
            h.write_u16(&v)
        }
    }
    .map_err(|e| lib(&loc, "writing the pixels", e))?;

    for field in &frame.fields {
        hdu += 1;
        let loc = hdu_loc(hdu);
        if opts.compress {
            h.set_compression(raw::GZIP_2, true)
                .map_err(|e| lib(&loc, "setting the compression", e))?;
        }
        write_field(h, field).map_err(|e| lib(&loc, "writing a star field", e))?;
    }
    Ok(())
}

/// A value of the frame layout's keys, typed as it is written.
enum LayoutValue {
    Real(f64),
    Count(u64),
    Logical(bool),
    Text(String),
}

/// The frame layout's keys of `frame`, in the order they are written:
/// DATE-OBS, EXPTIME, SEQTIME, FRAMENUM, then REFSON, FIBERX/FIBERY and
/// SEED where the frame has them.
fn layout_keys(frame: &Frame) -> Vec<(String, LayoutValue, String)> {
    use LayoutValue::*;
    let m = &frame.meta;
    let mut out: Vec<(&str, LayoutValue, &str)> = Vec::with_capacity(8);
    if let Some(d) = &m.date_obs {
        out.push(("DATE-OBS", Text(d.clone()), "UTC start of the exposure"));
    }
    out.push(("EXPTIME", Real(m.exptime), "exposure time (s)"));
    out.push((
        "SEQTIME",
        Real(m.t),
        "time since the start of the sequence (s)",
    ));
    out.push((
        "FRAMENUM",
        Count(m.index),
        "frame number in the sequence, 0-based",
    ));
    if let Some(on) = m.refs_on {
        out.push(("REFSON", Logical(on), "reference fibers lit"));
    }
    if let Some(p) = m.fiber {
        out.push((
            "FIBERX",
            Real(p.x + 1.0),
            "science fiber x, 1-based (0-based + 1)",
        ));
        out.push((
            "FIBERY",
            Real(p.y + 1.0),
            "science fiber y, 1-based (0-based + 1)",
        ));
    }
    if let Some(s) = m.seed {
        out.push(("SEED", Count(s), "simulator seed"));
    }
    if let Some(q) = m.parallactic {
        out.push(("PARANG", Real(q), "parallactic angle (deg)"));
    }
    if let Some(r) = m.rotation {
        out.push((
            "ROTANG",
            Real(r),
            "sky rotation on the detector (deg, +x to +y)",
        ));
    }
    let mut out: Vec<(String, LayoutValue, String)> = out
        .into_iter()
        .map(|(k, v, c)| (k.to_string(), v, c.to_string()))
        .collect();
    let n = m.receiver.len().min(keys::MAX_READINGS);
    if n > 0 {
        out.push((
            "RECN".into(),
            Count(n as u64),
            "receiver readings in this frame".into(),
        ));
    }
    for (k, r) in m.receiver.iter().take(n).enumerate() {
        let k = k + 1;
        out.push((
            format!("REC{k}"),
            Real(r.counts),
            format!("receiver reading {k} (counts)"),
        ));
        out.push((
            format!("RECT{k}"),
            Real(r.t),
            format!("reading {k} end (s since start)"),
        ));
        out.push((
            format!("RECE{k}"),
            Real(r.exposure),
            format!("reading {k} integration (s)"),
        ));
    }
    out
}

/// The header keys [`write_frame`] writes for `frame` with `extra_keys`
/// (the frame layout's, then the extra ones), as text cards; the
/// structural keys (SIMPLE, BITPIX, NAXISn, ...) are left out, since they
/// depend on the pixel type and the compression.
pub fn frame_header(frame: &Frame, extra_keys: &[HeaderKey]) -> Vec<HeaderCard> {
    let mut cards: Vec<HeaderCard> = layout_keys(frame)
        .into_iter()
        .map(|(name, v, comment)| HeaderCard {
            name,
            value: match v {
                LayoutValue::Real(x) => keys::format_real(x),
                LayoutValue::Count(n) => n.to_string(),
                LayoutValue::Logical(b) => keys::format_value(&KeyValue::Bool(b)),
                LayoutValue::Text(t) => keys::format_value(&KeyValue::Str(t)),
            },
            comment,
        })
        .collect();
    cards.extend(extra_keys.iter().map(HeaderCard::of_key));
    cards
}

fn write_frame_keys(h: &mut Handle, frame: &Frame, opts: &WriteOptions) -> raw::RawResult<()> {
    let f64_key = |h: &mut Handle, name: &str, v: f64, comment: &str| {
        h.put_f64(name, v, keys::shortest_digits(v), comment)
    };
    for (name, v, comment) in layout_keys(frame) {
        let (name, comment) = (name.as_str(), comment.as_str());
        match v {
            LayoutValue::Real(x) => f64_key(h, name, x, comment)?,
            LayoutValue::Count(n) => h.put_u64(name, n, comment)?,
            LayoutValue::Logical(b) => h.put_bool(name, b, comment)?,
            LayoutValue::Text(t) => h.put_str(name, &t, comment)?,
        }
    }
    for k in &opts.extra_keys {
        match &k.value {
            KeyValue::F64(v) => f64_key(h, &k.name, *v, &k.comment)?,
            KeyValue::I64(v) => h.put_i64(&k.name, *v, &k.comment)?,
            KeyValue::Bool(v) => h.put_bool(&k.name, *v, &k.comment)?,
            KeyValue::Str(v) => h.put_str(&k.name, v, &k.comment)?,
        }
    }
    Ok(())
}

fn write_field(h: &mut Handle, f: &StarField) -> raw::RawResult<()> {
    let (ny, nx) = f.field.dim();
    h.create_image(raw::FLOAT_IMG, &[nx, ny, 2])?;
    h.update_str("EXTNAME", &f.name, "star")?;
    h.put_bool(
        "SMFFIELD",
        true,
        "complex field: plane 1 real, plane 2 imag",
    )?;
    let digits = keys::shortest_digits;
    h.put_f64(
        "FLUX",
        f.flux,
        digits(f.flux),
        "star flux (ADU), sum of |E|^2",
    )?;
    let (sx, sy) = (f.position.x + 1.0, f.position.y + 1.0);
    h.put_f64("STARX", sx, digits(sx), "star x, 1-based (0-based + 1)")?;
    h.put_f64("STARY", sy, digits(sy), "star y, 1-based (0-based + 1)")?;
    h.put_u64(
        "ORIGX",
        f.origin.0 as u64 + 1,
        "image x of sample [1,1], 1-based",
    )?;
    h.put_u64(
        "ORIGY",
        f.origin.1 as u64 + 1,
        "image y of sample [1,1], 1-based",
    )?;
    if f.offset != smfcouple_core::frame::Point::default() {
        let (ox, oy) = (f.offset.x, f.offset.y);
        h.put_f64("OFFSX", ox, digits(ox), "fiber band offset x (px)")?;
        h.put_f64("OFFSY", oy, digits(oy), "fiber band offset y (px)")?;
    }
    let mut data: Vec<f32> = Vec::with_capacity(2 * nx * ny);
    data.extend(f.field.iter().map(|c| c.re));
    data.extend(f.field.iter().map(|c| c.im));
    h.write_f32(&data)
}
