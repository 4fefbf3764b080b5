//! The structure of a FITS file, read and checked in Rust before cfitsio
//! is given the file.
//!
//! cfitsio trusts its headers: `ZTILEn = 0` or a Rice `ZVAL1 = 0` divides
//! by zero while it counts the HDUs (SIGFPE kills the process), a negative
//! `ZDITHER0` indexes before its random table, and sizes from the header
//! (NAXISn, ZTILEn) are allocated before anything is checked. So every
//! header is walked here first, 2880-byte block by block, and every key
//! that sizes an allocation or that cfitsio divides by or indexes with is
//! checked: the mandatory keys in their places (FITS standard 4.0 §4.4.1,
//! §7.3), the data size against the file's size, and for tile-compressed
//! images (the tiled-image convention, Pence et al. 2009, FITS 4.0 §10)
//! ZCMPTYPE, ZBITPIX, ZNAXIS/ZNAXISn, ZTILEn, ZQUANTIZ/ZDITHER0, the
//! algorithm's ZVALn, the table that holds the tiles (NAXIS1/NAXIS2 against
//! its columns and the tile count, TFIELDS, the COMPRESSED_DATA column,
//! PCOUNT/THEAP) and each tile's heap descriptor against the heap. Keys
//! cfitsio finds by name must appear once: it searches from its current
//! card, so with duplicates it may read another card than the one checked.
//!
//! Reading the cards is itself safe: fixed-size blocks, a bounded number of
//! them, every number parsed with overflow checks.

use super::FitsError;
use std::io::{Read, Seek, SeekFrom};

/// FITS logical record (FITS 4.0 §3.1).
pub(super) const BLOCK: u64 = 2880;
const CARD: usize = 80;
/// The most header blocks one HDU may have (36 000 cards).
const MAX_HEADER_BLOCKS: u64 = 1000;
/// The most HDUs a file may have.
const MAX_HDUS: usize = 10_000;
/// cfitsio's MAX_COMPRESS_DIM.
const MAX_COMPRESS_DIM: u64 = 6;

/// Limits the reader applies to what a header may ask for.
#[derive(Clone, Debug, PartialEq)]
pub struct ReadOptions {
    /// The most pixels a frame, and a compression tile, may have
    /// (default 64 Mpixel, 256 MB as f32).
    pub max_pixels: usize,
    /// The most bytes a gzipped file may unpack to.
    pub max_unpacked_bytes: u64,
    /// The largest fraction of a frame's pixels that may be NaN or
    /// infinite (blank) and be repaired; more and the frame is refused.
    pub max_blank_fraction: f64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            max_pixels: super::MAX_FRAME_PIXELS,
            max_unpacked_bytes: 1 << 30,
            max_blank_fraction: 0.5,
        }
    }
}

/// Where the bytes come from: the file, or a gzipped file unpacked.
pub(super) trait Source {
    fn size(&self) -> u64;
    /// Fills `buf` from `offset`; `false` if the source ends first.
    fn read_at(&mut self, offset: u64, buf: &mut [u8]) -> std::io::Result<bool>;
}

impl Source for std::fs::File {
    fn size(&self) -> u64 {
        self.metadata().map(|m| m.len()).unwrap_or(0)
    }
    fn read_at(&mut self, offset: u64, buf: &mut [u8]) -> std::io::Result<bool> {
        self.seek(SeekFrom::Start(offset))?;
        match self.read_exact(buf) {
            Ok(()) => Ok(true),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Ok(false),
            Err(e) => Err(e),
        }
    }
}

impl Source for &[u8] {
    fn size(&self) -> u64 {
        self.len() as u64
    }
    fn read_at(&mut self, offset: u64, buf: &mut [u8]) -> std::io::Result<bool> {
        let Ok(start) = usize::try_from(offset) else {
            return Ok(false);
        };
        match start
            .checked_add(buf.len())
            .and_then(|end| self.get(start..end))
        {
            Some(s) => {
                buf.copy_from_slice(s);
                Ok(true)
            }
            None => Ok(false),
        }
    }
}

/// One header card: keyword and value text (strings keep their quotes;
/// `None` without the `= ` value indicator).
#[derive(Clone, Debug)]
struct RawCard {
    key: String,
    value: Option<String>,
}

/// What the walk found in one HDU.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct HduInfo {
    /// The image's axis lengths (ZNAXISn for a compressed image), FITS
    /// order; empty for tables and header-only HDUs.
    pub dims: Vec<u64>,
    pub compressed: bool,
    /// Bytes of data present when the file ends before the data the
    /// header declares (the last HDU of a file cut short or still being
    /// written); `None` when all of it is there.
    pub present: Option<u64>,
}

/// The checks for one HDU, with what the error messages need.
struct Hdr<'a> {
    file: &'a str,
    hdu: usize,
    cards: Vec<RawCard>,
}

fn trunc(file: &str, reason: String) -> FitsError {
    FitsError::Truncated {
        file: file.into(),
        reason,
    }
}

impl Hdr<'_> {
    fn bad(&self, key: &str, found: &str, expected: impl Into<String>) -> FitsError {
        FitsError::BadKey {
            file: self.file.into(),
            hdu: self.hdu,
            key: key.into(),
            found: found.into(),
            expected: expected.into(),
        }
    }

    /// The only card called `key`, if any (a second one is an error).
    fn find(&self, key: &str) -> Result<Option<&RawCard>, FitsError> {
        let mut it = self.cards.iter().filter(|c| c.key == key);
        let first = it.next();
        if it.next().is_some() {
            return Err(self.bad(key, "(given twice)", "the key once"));
        }
        Ok(first)
    }

    fn shown(card: &RawCard) -> String {
        match card.value.as_deref() {
            None | Some("") => "(no value)".into(),
            Some(v) => v.to_string(),
        }
    }

    fn int_of(&self, card: &RawCard, expected: &str) -> Result<i64, FitsError> {
        card.value
            .as_deref()
            .and_then(parse_int)
            .ok_or_else(|| self.bad(&card.key, &Self::shown(card), expected))
    }

    /// An integer key in `range`, `None` when absent.
    fn int_in(
        &self,
        key: &str,
        range: std::ops::RangeInclusive<i64>,
        expected: &str,
    ) -> Result<Option<i64>, FitsError> {
        let Some(card) = self.find(key)? else {
            return Ok(None);
        };
        let v = self.int_of(card, expected)?;
        if !range.contains(&v) {
            return Err(self.bad(key, &Self::shown(card), expected));
        }
        Ok(Some(v))
    }

    fn need_int(
        &self,
        key: &str,
        range: std::ops::RangeInclusive<i64>,
        expected: &str,
    ) -> Result<i64, FitsError> {
        self.int_in(key, range, expected)?
            .ok_or_else(|| self.bad(key, "(missing)", expected))
    }

    /// The mandatory card at position `pos` must be `key` (FITS 4.0
    /// §4.4.1: cfitsio reads these by position, not by name).
    fn at(&self, pos: usize, key: &str, expected: &str) -> Result<&RawCard, FitsError> {
        match self.cards.get(pos) {
            Some(c) if c.key == key => {
                // ... and only there.
                if self.cards.iter().filter(|c| c.key == key).count() > 1 {
                    return Err(self.bad(key, "(given twice)", "the key once"));
                }
                Ok(c)
            }
            Some(c) => Err(self.bad(
                key,
                "(missing)",
                format!("{expected}, as card {} (found {} there)", pos + 1, c.key),
            )),
            None => Err(self.bad(key, "(missing)", expected.to_string())),
        }
    }

    fn at_int(
        &self,
        pos: usize,
        key: &str,
        range: std::ops::RangeInclusive<i64>,
        expected: &str,
    ) -> Result<i64, FitsError> {
        let card = self.at(pos, key, expected)?;
        let v = self.int_of(card, expected)?;
        if !range.contains(&v) {
            return Err(self.bad(key, &Self::shown(card), expected));
        }
        Ok(v)
    }

    /// A real-valued key that must be finite when present.
    fn finite(&self, key: &str) -> Result<Option<f64>, FitsError> {
        let Some(card) = self.find(key)? else {
            return Ok(None);
        };
        match card.value.as_deref().and_then(parse_num) {
            Some(v) if v.is_finite() => Ok(Some(v)),
            _ => Err(self.bad(key, &Self::shown(card), "a finite number")),
        }
    }

    fn string(&self, key: &str) -> Result<Option<String>, FitsError> {
        let Some(card) = self.find(key)? else {
            return Ok(None);
        };
        match card.value.as_deref().and_then(parse_str) {
            Some(s) => Ok(Some(s)),
            None => Err(self.bad(key, &Self::shown(card), "a quoted string")),
        }
    }
}

/// Integer value text: optional sign, digits (no fraction, no exponent).
fn parse_int(v: &str) -> Option<i64> {
    let t = v.trim();
    let t = t.strip_prefix('+').unwrap_or(t);
    if t.is_empty() || t.len() > 20 {
        return None;
    }
    t.parse::<i64>().ok()
}

fn parse_num(v: &str) -> Option<f64> {
    parse_int(v)
        .map(|i| i as f64)
        .or_else(|| super::keys::parse_real(v))
}

fn parse_str(v: &str) -> Option<String> {
    match super::keys::parse_value(v) {
        Some(super::keys::KeyValue::Str(s)) => Some(s),
        _ => None,
    }
}

/// Splits one 80-byte card (FITS 4.0 §4.1.2): keyword in bytes 1–8, the
/// value indicator `= ` in 9–10, then the value up to a `/` outside quotes.
fn parse_card(card: &[u8]) -> RawCard {
    let text: String = card
        .iter()
        .map(|&b| {
            if (0x20..0x7f).contains(&b) {
                b as char
            } else {
                '?'
            }
        })
        .collect();
    let key = text.get(..8).unwrap_or(&text).trim_end().to_string();
    let value = match text.get(8..10) {
        Some("= ") => {
            let rest = text.get(10..).unwrap_or("");
            let t = rest.trim_start();
            let v = if t.starts_with('\'') {
                // A string: to the closing quote ('' is a quote inside).
                let b = t.as_bytes();
                let mut i = 1;
                while i < b.len() {
                    if b[i] == b'\'' {
                        if b.get(i + 1) == Some(&b'\'') {
                            i += 2;
                            continue;
                        }
                        break;
                    }
                    i += 1;
                }
                t[..(i + 1).min(t.len())].to_string()
            } else {
                t.split('/').next().unwrap_or("").trim().to_string()
            };
            Some(v)
        }
        _ => None,
    };
    RawCard { key, value }
}

/// Reads one header from `offset`: its cards up to END and the offset of
/// the data after it. `Ok(None)` when the bytes there are no header.
fn read_header(
    src: &mut dyn Source,
    file: &str,
    hdu: usize,
    offset: u64,
) -> Result<Option<(Vec<RawCard>, u64)>, FitsError> {
    let mut cards = Vec::new();
    let mut block = vec![0u8; BLOCK as usize];
    for b in 0..MAX_HEADER_BLOCKS {
        let at = offset + b * BLOCK;
        let full = src
            .read_at(at, &mut block)
            .map_err(|e| FitsError::Unreadable {
                file: file.into(),
                reason: e.to_string(),
            })?;
        if !full {
            if b == 0 && hdu > 0 {
                return Ok(None); // fewer than 2880 bytes after the last HDU
            }
            return Err(trunc(
                file,
                format!("the header of HDU {hdu} ends without an END card"),
            ));
        }
        if b == 0 && hdu > 0 && !block.starts_with(b"XTENSION=") {
            return Ok(None); // not an extension: cfitsio stops counting here
        }
        for c in block.chunks(CARD) {
            let card = parse_card(c);
            if card.key == "END" {
                return Ok(Some((cards, at + BLOCK)));
            }
            cards.push(card);
        }
    }
    Err(FitsError::BadKey {
        file: file.into(),
        hdu,
        key: "END".into(),
        found: "(missing)".into(),
        expected: format!("within the first {} cards", MAX_HEADER_BLOCKS * 36),
    })
}

/// Walks every HDU of the file and checks it (see the module docs).
pub(super) fn walk(
    src: &mut dyn Source,
    file: &str,
    opts: &ReadOptions,
) -> Result<Vec<HduInfo>, FitsError> {
    let size = src.size();
    let mut out = Vec::new();
    let mut offset = 0u64;
    while offset < size {
        let hdu = out.len();
        if hdu >= MAX_HDUS {
            return Err(FitsError::Unreadable {
                file: file.into(),
                reason: format!("more than {MAX_HDUS} HDUs"),
            });
        }
        let Some((cards, data_start)) = read_header(src, file, hdu, offset)? else {
            break;
        };
        let h = Hdr { file, hdu, cards };
        let (mut info, data_len) = check_hdu(&h, opts)?;
        let end = data_start.saturating_add(data_len);
        if end > size {
            // Only an uncompressed image may be read in part: its frames
            // past the end are then not listed (see `FitsReader::scan`).
            if info.compressed || info.dims.is_empty() {
                return Err(trunc(
                    file,
                    format!(
                        "HDU {hdu} declares {data_len} bytes of data, the file holds {} after its header",
                        size.saturating_sub(data_start)
                    ),
                ));
            }
            info.present = Some(size.saturating_sub(data_start));
            out.push(info);
            break;
        }
        if info.compressed {
            check_tiles(src, &h, data_start)?;
        }
        out.push(info);
        // The next HDU starts at the next block boundary (FITS 4.0 §3.3.2).
        offset = end.div_ceil(BLOCK).saturating_mul(BLOCK);
    }
    Ok(out)
}

fn prod(dims: &[u64]) -> Option<u64> {
    dims.iter().try_fold(1u64, |a, &d| a.checked_mul(d))
}

/// The mandatory keys and the data size of one HDU (FITS 4.0 §4.4.1).
fn check_hdu(h: &Hdr, opts: &ReadOptions) -> Result<(HduInfo, u64), FitsError> {
    let primary = h.hdu == 0;
    let first = if primary {
        let c = h.at(0, "SIMPLE", "T, as the first card")?;
        if c.value.as_deref() != Some("T") {
            return Err(h.bad("SIMPLE", &Hdr::shown(c), "T"));
        }
        None
    } else {
        let c = h.at(0, "XTENSION", "the extension type")?;
        Some(
            c.value
                .as_deref()
                .and_then(parse_str)
                .ok_or_else(|| h.bad("XTENSION", &Hdr::shown(c), "a quoted string"))?,
        )
    };
    let bitpix_exp = "one of 8, 16, 32, 64, -32, -64";
    let bitpix = h.at_int(1, "BITPIX", -64..=64, bitpix_exp)?;
    if ![8, 16, 32, 64, -32, -64].contains(&bitpix) {
        let c = h.at(1, "BITPIX", bitpix_exp)?;
        return Err(h.bad("BITPIX", &Hdr::shown(c), bitpix_exp));
    }
    let naxis = h.at_int(2, "NAXIS", 0..=999, "an integer from 0 to 999")? as usize;
    let mut dims = Vec::with_capacity(naxis);
    for n in 1..=naxis {
        let key = format!("NAXIS{n}");
        dims.push(h.at_int(2 + n, &key, 0..=i64::MAX, "an integer ≥ 0")? as u64);
    }
    let (pcount, gcount) = if primary {
        if h.find("GROUPS")?
            .is_some_and(|c| c.value.as_deref() == Some("T"))
        {
            return Err(h.bad("GROUPS", "T", "no random groups (they hold no image)"));
        }
        (0, 1)
    } else {
        (
            h.at_int(3 + naxis, "PCOUNT", 0..=i64::MAX, "an integer ≥ 0")? as u64,
            h.at_int(4 + naxis, "GCOUNT", 1..=1, "1")? as u64,
        )
    };
    let elems = if naxis == 0 { Some(0) } else { prod(&dims) };
    let data_len = elems
        .and_then(|e| e.checked_add(pcount))
        .and_then(|e| e.checked_mul(gcount))
        .and_then(|e| e.checked_mul(bitpix.unsigned_abs() / 8))
        .ok_or_else(|| {
            h.bad(
                "NAXIS",
                &naxis.to_string(),
                "axis lengths whose product fits in 64 bits",
            )
        })?;
    let zimage = !primary
        && first.as_deref() == Some("BINTABLE")
        && h.find("ZIMAGE")?
            .and_then(|c| c.value.as_deref())
            .is_some_and(|v| v.starts_with('T'));
    if zimage {
        let zdims = check_compressed(h, bitpix, &dims, pcount, opts)?;
        return Ok((
            HduInfo {
                dims: zdims,
                compressed: true,
                present: None,
            },
            data_len,
        ));
    }
    let image = primary || first.as_deref() == Some("IMAGE");
    if image && naxis > 0 {
        check_scaling(h, bitpix)?;
    }
    Ok((
        HduInfo {
            dims: if image { dims } else { Vec::new() },
            compressed: false,
            present: None,
        },
        data_len,
    ))
}

/// BZERO/BSCALE must be finite and keep every value an integer BITPIX can
/// hold within f32 (the pixels are read as f32); BLANK an integer.
fn check_scaling(h: &Hdr, bitpix: i64) -> Result<(), FitsError> {
    let bzero = h.finite("BZERO")?.unwrap_or(0.0);
    let bscale = h.finite("BSCALE")?.unwrap_or(1.0);
    h.int_in("BLANK", i64::MIN..=i64::MAX, "an integer")?;
    if bitpix > 0 {
        let span = 2f64.powi(bitpix as i32 - 1);
        let extreme = bzero.abs() + bscale.abs() * span;
        if extreme > f32::MAX as f64 {
            let key = if bzero.abs() > bscale.abs() * span {
                "BZERO"
            } else {
                "BSCALE"
            };
            let found = h.find(key)?.map_or_else(|| "(missing)".into(), Hdr::shown);
            return Err(h.bad(
                key,
                &found,
                format!(
                    "a scaling that keeps {bitpix}-bit values within a 32-bit float (|BZERO| + |BSCALE|·2^{} ≤ 3.4e38)",
                    bitpix - 1
                ),
            ));
        }
    }
    Ok(())
}

/// One binary-table column format (FITS 4.0 §7.3.3.2, Table 18): repeat
/// count, type code, bytes per element; for P/Q the element type of the
/// heap array.
#[derive(Clone, Copy, Debug)]
struct Tform {
    repeat: u64,
    code: u8,
    heap_type: Option<u8>,
}

impl Tform {
    fn parse(v: &str) -> Option<Tform> {
        let t = v.trim();
        let digits = t.bytes().take_while(u8::is_ascii_digit).count();
        let repeat = if digits == 0 {
            1
        } else {
            t[..digits].parse::<u64>().ok()?
        };
        let rest = &t.as_bytes()[digits..];
        let code = *rest.first()?;
        let heap_type = match code {
            b'P' | b'Q' => Some(*rest.get(1)?),
            _ => None,
        };
        Some(Tform {
            repeat,
            code,
            heap_type,
        })
    }

    /// Bytes the column takes in a row.
    fn width(&self) -> Option<u64> {
        let per = match self.code {
            b'L' | b'B' | b'A' => 1,
            b'I' => 2,
            b'J' | b'E' => 4,
            b'K' | b'D' | b'C' => 8,
            b'M' => 16,
            b'P' => 8,
            b'Q' => 16,
            b'X' => return Some(self.repeat.div_ceil(8)),
            _ => return None,
        };
        self.repeat.checked_mul(per)
    }

    fn heap_elem(&self) -> Option<u64> {
        Some(match self.heap_type? {
            b'L' | b'B' | b'A' | b'X' => 1,
            b'I' => 2,
            b'J' | b'E' => 4,
            b'K' | b'D' | b'C' => 8,
            b'M' => 16,
            _ => return None,
        })
    }
}

/// The columns of a binary table: (TTYPE, TFORM, byte offset in the row).
fn columns(h: &Hdr, tfields: usize) -> Result<Vec<(String, Tform, u64)>, FitsError> {
    let mut cols = Vec::with_capacity(tfields);
    let mut offset = 0u64;
    for n in 1..=tfields {
        let key = format!("TFORM{n}");
        let exp = "a binary-table format such as 1PB(1234), 1D or 8A";
        let card = h.find(&key)?.ok_or_else(|| h.bad(&key, "(missing)", exp))?;
        let form = card
            .value
            .as_deref()
            .and_then(parse_str)
            .and_then(|s| Tform::parse(&s))
            .filter(|f| f.width().is_some() && (f.heap_type.is_none() || f.heap_elem().is_some()))
            .ok_or_else(|| h.bad(&key, &Hdr::shown(card), exp))?;
        let name = h.string(&format!("TTYPE{n}"))?.unwrap_or_default();
        cols.push((name, form, offset));
        offset = form
            .width()
            .and_then(|w| offset.checked_add(w))
            .ok_or_else(|| h.bad(&key, &Hdr::shown(card), "a width that fits in 64 bits"))?;
    }
    Ok(cols)
}

/// The keys of a tile-compressed image (Pence et al. 2009; FITS 4.0 §10.1)
/// and of the table holding its tiles. Returns ZNAXISn.
fn check_compressed(
    h: &Hdr,
    bitpix: i64,
    dims: &[u64],
    pcount: u64,
    opts: &ReadOptions,
) -> Result<Vec<u64>, FitsError> {
    if bitpix != 8 || dims.len() != 2 {
        return Err(h.bad(
            "NAXIS",
            &dims.len().to_string(),
            "a tile table: BITPIX = 8 and NAXIS = 2",
        ));
    }
    let (row_bytes, rows) = (dims[0], dims[1]);
    let tfields = h.at_int(7, "TFIELDS", 1..=999, "an integer from 1 to 999")? as usize;
    let cols = columns(h, tfields)?;
    let total: u64 = cols
        .last()
        .and_then(|(_, f, o)| f.width().map(|w| o + w))
        .unwrap_or(0);
    if total != row_bytes {
        return Err(h.bad(
            "NAXIS1",
            &row_bytes.to_string(),
            format!("the sum of the column widths, {total}"),
        ));
    }
    let table = row_bytes.saturating_mul(rows);
    if let Some(theap) = h.int_in("THEAP", 0..=i64::MAX, "an integer ≥ 0")? {
        let theap = theap as u64;
        if theap < table || theap > table.saturating_add(pcount) {
            return Err(h.bad(
                "THEAP",
                &theap.to_string(),
                format!(
                    "between NAXIS1 × NAXIS2 = {table} and that + PCOUNT = {}",
                    table.saturating_add(pcount)
                ),
            ));
        }
    }
    let data_col = cols
        .iter()
        .find(|(n, _, _)| n.eq_ignore_ascii_case("COMPRESSED_DATA"));
    let data_type = match data_col {
        Some((_, f, _)) if f.repeat <= 1 && matches!(f.code, b'P' | b'Q') => f.heap_type,
        Some(_) => {
            return Err(h.bad(
                "TFORM",
                "(COMPRESSED_DATA column)",
                "a variable-length array column such as 1PB or 1QB",
            ));
        }
        None => {
            return Err(h.bad(
                "TTYPE",
                "(no COMPRESSED_DATA column)",
                "a column named COMPRESSED_DATA holding the tiles",
            ));
        }
    };

    let cmp_exp = "one of RICE_1, GZIP_1, GZIP_2, HCOMPRESS_1, PLIO_1, NOCOMPRESS";
    let cmptype = h
        .string("ZCMPTYPE")?
        .ok_or_else(|| h.bad("ZCMPTYPE", "(missing)", cmp_exp))?;
    let algo = match cmptype.to_ascii_uppercase().as_str() {
        "RICE_1" | "RICE_ONE" => "RICE_1",
        "GZIP_1" => "GZIP_1",
        "GZIP_2" => "GZIP_2",
        "HCOMPRESS_1" => "HCOMPRESS_1",
        "PLIO_1" => "PLIO_1",
        "NOCOMPRESS" => "NOCOMPRESS",
        _ => return Err(h.bad("ZCMPTYPE", &format!("'{cmptype}'"), cmp_exp)),
    };
    // The tiles are bytes, except PLIO's 16-bit line lists (the
    // convention's Table 1): another algorithm's tiles are not decoded.
    let want = if algo == "PLIO_1" { b'I' } else { b'B' };
    if algo != "NOCOMPRESS" && data_type != Some(want) {
        return Err(h.bad(
            "ZCMPTYPE",
            &format!("'{cmptype}'"),
            format!(
                "an algorithm whose tiles the COMPRESSED_DATA column holds (1P{} for {algo})",
                want as char
            ),
        ));
    }
    let zbitpix_exp = "one of 8, 16, 32, 64, -32, -64";
    let zbitpix = h.need_int("ZBITPIX", -64..=64, zbitpix_exp)?;
    if ![8, 16, 32, 64, -32, -64].contains(&zbitpix) {
        return Err(h.bad("ZBITPIX", &zbitpix.to_string(), zbitpix_exp));
    }
    let zn = h.need_int(
        "ZNAXIS",
        1..=MAX_COMPRESS_DIM as i64,
        "an integer from 1 to 6",
    )? as usize;
    let mut zdims = Vec::with_capacity(zn);
    let mut tiles = Vec::with_capacity(zn);
    for n in 1..=zn {
        let d = h.need_int(&format!("ZNAXIS{n}"), 1..=i64::MAX, "an integer ≥ 1")? as u64;
        // Without ZTILEn a tile is one row (FITS 4.0 §10.1.1).
        let t = h
            .int_in(&format!("ZTILE{n}"), 1..=i64::MAX, "an integer ≥ 1")?
            .map_or(if n == 1 { d } else { 1 }, |t| t as u64);
        zdims.push(d);
        tiles.push(t);
    }
    let limit = opts.max_pixels as u64;
    let frame = zdims.iter().take(2).product::<u64>();
    if zdims
        .iter()
        .take(2)
        .try_fold(1u64, |a, &d| a.checked_mul(d))
        .is_none()
        || frame > limit
    {
        return Err(FitsError::OverLimit {
            file: h.file.into(),
            hdu: h.hdu,
            what: format!(
                "the compressed image's frame (ZNAXIS1 × ZNAXIS2 = {})",
                shape(&zdims[..zn.min(2)])
            ),
            limit: opts.max_pixels,
        });
    }
    if prod(&tiles).is_none_or(|p| p > limit) {
        return Err(FitsError::OverLimit {
            file: h.file.into(),
            hdu: h.hdu,
            what: format!("a compression tile (ZTILEn = {})", shape(&tiles)),
            limit: opts.max_pixels,
        });
    }
    // One table row per tile (FITS 4.0 §10.1).
    let ntiles = zdims
        .iter()
        .zip(&tiles)
        .try_fold(1u64, |a, (&d, &t)| a.checked_mul(d.div_ceil(t)));
    if ntiles != Some(rows) {
        return Err(h.bad(
            "NAXIS2",
            &rows.to_string(),
            format!(
                "one row per tile: {} tiles of {} in an image of {}",
                ntiles.map_or("too many".to_string(), |n| n.to_string()),
                shape(&tiles),
                shape(&zdims)
            ),
        ));
    }
    if let Some(q) = h.string("ZQUANTIZ")? {
        let ok = [
            "NO_DITHER",
            "SUBTRACTIVE_DITHER_1",
            "SUBTRACTIVE_DITHER_2",
            "NONE",
        ];
        if !ok.iter().any(|k| k.eq_ignore_ascii_case(&q)) {
            return Err(h.bad(
                "ZQUANTIZ",
                &format!("'{q}'"),
                "one of NO_DITHER, SUBTRACTIVE_DITHER_1, SUBTRACTIVE_DITHER_2, NONE",
            ));
        }
    }
    // The dither seed indexes a table of 10000 random numbers.
    h.int_in("ZDITHER0", 1..=10000, "an integer from 1 to 10000")?;
    h.finite("ZSCALE")?;
    h.finite("ZZERO")?;
    h.int_in("ZBLANK", i64::MIN..=i64::MAX, "an integer")?;
    match algo {
        "RICE_1" => {
            // ZVAL1 = BLOCKSIZE (16 or 32), ZVAL2 = BYTEPIX (1, 2, 4 or 8);
            // cfitsio swaps them in old files where they were reversed,
            // and ignores ZVAL2 when ZNAME2 = 'NOISEBIT'.
            let mut block = h.need_int("ZVAL1", i64::MIN..=i64::MAX, "16 or 32 (BLOCKSIZE)")?;
            let old = h
                .string("ZNAME2")
                .ok()
                .flatten()
                .is_some_and(|s| s.eq_ignore_ascii_case("NOISEBIT"));
            let mut bytepix = if old {
                4
            } else {
                h.int_in("ZVAL2", i64::MIN..=i64::MAX, "1, 2, 4 or 8 (BYTEPIX)")?
                    .unwrap_or(4)
            };
            if block < 16 && bytepix > 8 {
                std::mem::swap(&mut block, &mut bytepix);
            }
            if block != 16 && block != 32 {
                return Err(h.bad("ZVAL1", &block.to_string(), "16 or 32 (the Rice BLOCKSIZE)"));
            }
            if ![1, 2, 4, 8].contains(&bytepix) {
                return Err(h.bad(
                    "ZVAL2",
                    &bytepix.to_string(),
                    "1, 2, 4 or 8 (the Rice BYTEPIX)",
                ));
            }
        }
        "HCOMPRESS_1" => {
            match h.finite("ZVAL1")? {
                Some(s) if s >= 0.0 => {}
                Some(s) => {
                    return Err(h.bad("ZVAL1", &s.to_string(), "a scale ≥ 0 (HCOMPRESS SCALE)"));
                }
                None => return Err(h.bad("ZVAL1", "(missing)", "a scale ≥ 0 (HCOMPRESS SCALE)")),
            }
            h.int_in("ZVAL2", 0..=1, "0 or 1 (HCOMPRESS SMOOTH)")?;
            // H-compress works on 2-D tiles.
            if tiles.iter().skip(2).any(|&t| t != 1) || tiles.len() < 2 {
                return Err(h.bad(
                    "ZTILE3",
                    &shape(&tiles),
                    "2-D tiles (ZTILEn = 1 beyond n = 2) for HCOMPRESS_1",
                ));
            }
        }
        "PLIO_1" if !(0..=32).contains(&zbitpix) => {
            return Err(h.bad("ZBITPIX", &zbitpix.to_string(), "8, 16 or 32 for PLIO_1"));
        }
        _ => {}
    }
    check_scaling(h, zbitpix)?;
    Ok(zdims)
}

fn shape(d: &[u64]) -> String {
    d.iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join("×")
}

/// Every variable-length column's descriptors (FITS 4.0 §7.3.5: element
/// count and byte offset into the heap) must lie within the heap.
fn check_tiles(src: &mut dyn Source, h: &Hdr, data_start: u64) -> Result<(), FitsError> {
    let tfields = h.at_int(7, "TFIELDS", 1..=999, "an integer from 1 to 999")? as usize;
    let cols = columns(h, tfields)?;
    let row_bytes = h.at_int(3, "NAXIS1", 0..=i64::MAX, "an integer ≥ 0")? as u64;
    let rows = h.at_int(4, "NAXIS2", 0..=i64::MAX, "an integer ≥ 0")? as u64;
    let pcount = h.at_int(5, "PCOUNT", 0..=i64::MAX, "an integer ≥ 0")? as u64;
    let table = row_bytes * rows; // checked against the file size already
    let theap = h
        .int_in("THEAP", 0..=i64::MAX, "an integer ≥ 0")?
        .map_or(table, |t| t as u64);
    let heap = (table + pcount).saturating_sub(theap);
    let vla: Vec<_> = cols
        .iter()
        .filter(|(_, f, _)| f.heap_type.is_some())
        .collect();
    if vla.is_empty() {
        return Ok(());
    }
    // The table in chunks of whole rows (at most about 1 MiB at a time).
    let per_chunk = (1u64 << 20).div_ceil(row_bytes.max(1)).max(1);
    let mut buf = Vec::new();
    for r in 0..rows {
        let k = r % per_chunk;
        if k == 0 {
            let n = per_chunk.min(rows - r);
            buf.resize((n * row_bytes) as usize, 0);
            let full = src
                .read_at(data_start + r * row_bytes, &mut buf)
                .map_err(|e| FitsError::Unreadable {
                    file: h.file.into(),
                    reason: e.to_string(),
                })?;
            if !full {
                return Err(trunc(
                    h.file,
                    format!("HDU {}: the tile table ends early", h.hdu),
                ));
            }
        }
        let start = (k * row_bytes) as usize;
        let row = &buf[start..start + row_bytes as usize];
        for (name, f, off) in &vla {
            let o = *off as usize;
            let (count, offset) = if f.code == b'P' {
                let c = i32::from_be_bytes(row[o..o + 4].try_into().unwrap_or_default());
                let p = i32::from_be_bytes(row[o + 4..o + 8].try_into().unwrap_or_default());
                (c as i64, p as i64)
            } else {
                let c = i64::from_be_bytes(row[o..o + 8].try_into().unwrap_or_default());
                let p = i64::from_be_bytes(row[o + 8..o + 16].try_into().unwrap_or_default());
                (c, p)
            };
            let elem = f.heap_elem().unwrap_or(1);
            let fits = count >= 0
                && offset >= 0
                && (count as u64)
                    .checked_mul(elem)
                    .and_then(|b| b.checked_add(offset as u64))
                    .is_some_and(|end| end <= heap);
            if !fits {
                return Err(FitsError::BadTile {
                    file: h.file.into(),
                    hdu: h.hdu,
                    column: if name.is_empty() {
                        "(unnamed)".into()
                    } else {
                        name.clone()
                    },
                    row: r + 1,
                    count,
                    offset,
                    heap,
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cards_split_like_the_standard() {
        let c = parse_card(
            format!(
                "{:<80}",
                "ZCMPTYPE= 'RICE_1  '           / compression algorithm"
            )
            .as_bytes(),
        );
        assert_eq!(c.key, "ZCMPTYPE");
        assert_eq!(c.value.as_deref(), Some("'RICE_1  '"));
        let c = parse_card(
            format!("{:<80}", "ZTILE1  =                   32 / tile / width").as_bytes(),
        );
        assert_eq!(c.value.as_deref(), Some("32"));
        let c = parse_card(format!("{:<80}", "OBJECT  = 'a/b''c'").as_bytes());
        assert_eq!(c.value.as_deref(), Some("'a/b''c'"));
        let c = parse_card(format!("{:<80}", "COMMENT = not a value").as_bytes());
        assert_eq!(c.value.as_deref(), Some("not a value"));
        let c = parse_card(format!("{:<80}", "HISTORY written").as_bytes());
        assert_eq!(c.value, None);
    }

    #[test]
    fn formats_have_their_widths() {
        let w = |s: &str| Tform::parse(s).and_then(|f| f.width());
        assert_eq!(w("1PB(1234)"), Some(8));
        assert_eq!(w("1QB"), Some(16));
        assert_eq!(w("1D"), Some(8));
        assert_eq!(w("8A"), Some(8));
        assert_eq!(w("12X"), Some(2));
        assert_eq!(w("J"), Some(4));
        assert_eq!(w("1Z"), None);
        assert_eq!(w("99999999999999999999999J"), None);
    }

    #[test]
    fn integers_are_strict() {
        assert_eq!(parse_int(" +42 "), Some(42));
        assert_eq!(parse_int("-7"), Some(-7));
        assert_eq!(parse_int("2.0"), None);
        assert_eq!(parse_int("1E3"), None);
        assert_eq!(parse_int("99999999999999999999"), None);
    }
}
