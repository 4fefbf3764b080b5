//! Reading FITS files into frames: scanning the HDUs into frame slots
//! (2-D images, cube planes, field extensions), then reading one frame at a
//! time with its metadata, so an archive can be stepped without loading it
//! whole and one bad frame does not hide the others.

use super::keys::{self, HeaderCard, HeaderKey, KeyValue};
use super::raw::{self, Card, Handle, RawError};
use super::validate::{self, HduInfo, ReadOptions};
use super::{FitsError, MIN_FRAME_SIZE};
use ndarray::Array2;
use num_complex::Complex32;
use smfcouple_core::frame::{Frame, FrameLocation, FrameMeta, Origin, Point, Reading, StarField};
use std::io::Read;
use std::path::Path;

/// Where frame `k` of a file lives.
#[derive(Clone, Debug)]
struct Slot {
    hdu: usize,
    /// Plane of a cube, `None` for a 2-D image.
    plane: Option<usize>,
    nx: usize,
    ny: usize,
    /// HDUs holding this frame's star fields.
    fields: Vec<usize>,
}

/// An open FITS file and the frames found in it.
pub struct FitsReader {
    handle: Handle,
    file: String,
    hdus: usize,
    slots: Vec<Slot>,
    opts: ReadOptions,
    /// What the header walk found in each HDU (see `validate`).
    info: Vec<HduInfo>,
}

impl std::fmt::Debug for FitsReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FitsReader")
            .field("file", &self.file)
            .field("hdus", &self.hdus)
            .field("frames", &self.slots.len())
            .finish()
    }
}

/// Reads every frame of a FITS file (see the module documentation for the
/// layouts understood).
pub fn read_frames(path: impl AsRef<Path>) -> Result<Vec<Frame>, FitsError> {
    let mut reader = FitsReader::open(path)?;
    (0..reader.len()).map(|k| reader.read_frame(k)).collect()
}

/// The scene keys of a file's first frame: its header keys other than the
/// structural ones and those of the frame layout (for files written by
/// [`super::write_frame`], exactly its `extra_keys`).
pub fn read_frame_keys(path: impl AsRef<Path>) -> Result<Vec<HeaderKey>, FitsError> {
    FitsReader::open(path)?.frame_keys(0)
}

/// The header of the HDU a frame came from: every card in file order,
/// structural ones included, then the primary header's keys for an
/// extension with INHERIT = T.
pub fn read_location_header(loc: &FrameLocation) -> Result<Vec<HeaderCard>, FitsError> {
    FitsReader::open(&loc.path)?.hdu_header(loc.hdu)
}

impl FitsReader {
    /// Opens a file and finds its frames. Fails on anything that is not a
    /// readable FITS file with at least one frame-sized 2-D image or cube.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, FitsError> {
        Self::open_with(path, &ReadOptions::default())
    }

    /// [`FitsReader::open`] with the reader's limits given.
    ///
    /// Every header of the file is walked and checked in Rust first (see
    /// `validate`); only a file that passes is handed to cfitsio.
    pub fn open_with(path: impl AsRef<Path>, opts: &ReadOptions) -> Result<Self, FitsError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let packing = precheck(path, &file)?;
        let cpath = path.to_str().ok_or_else(|| FitsError::Unreadable {
            file: file.clone(),
            reason: "the path is not valid UTF-8, which cfitsio needs".into(),
        })?;
        if cpath.contains('[') {
            return Err(FitsError::Unreadable {
                file,
                reason: "cfitsio reads '[' in a file name as an HDU or filter selector".into(),
            });
        }
        let unreadable = |e: std::io::Error| FitsError::Unreadable {
            file: file.clone(),
            reason: e.to_string(),
        };
        let (handle, info) = match packing {
            Packing::Plain => {
                let mut f = std::fs::File::open(path).map_err(unreadable)?;
                let info = validate::walk(&mut f, &file, opts)?;
                let h = Handle::open_readonly(cpath).map_err(|e| open_error(&file, e))?;
                (h, info)
            }
            Packing::Gzip => {
                let bytes = gunzip(path, &file, opts)?;
                let info = validate::walk(&mut bytes.as_slice(), &file, opts)?;
                let h = Handle::open_memory(cpath, bytes).map_err(|e| open_error(&file, e))?;
                (h, info)
            }
        };
        Self::from_handle(handle, file, info, opts)
    }

    /// The reader over an opened, validated file: its image HDUs listed.
    fn from_handle(
        handle: Handle,
        file: String,
        info: Vec<HduInfo>,
        opts: &ReadOptions,
    ) -> Result<Self, FitsError> {
        let hdus = info.len();
        let mut reader = Self {
            handle,
            file,
            hdus,
            slots: Vec::new(),
            opts: opts.clone(),
            info,
        };
        reader.scan()?;
        if reader.slots.is_empty() {
            return Err(FitsError::NoImage {
                file: reader.file,
                hdus,
            });
        }
        Ok(reader)
    }

    /// A FITS file held in memory (a camera's BLOB), named `name` in
    /// messages and in `meta.source`; checked exactly as a file on disk.
    pub fn from_bytes(name: &str, bytes: Vec<u8>, opts: &ReadOptions) -> Result<Self, FitsError> {
        let file = name.to_string();
        if (bytes.len() as u64) < validate::BLOCK {
            return Err(FitsError::Unreadable {
                file,
                reason: format!(
                    "{} bytes: a FITS file is at least one {}-byte block",
                    bytes.len(),
                    validate::BLOCK
                ),
            });
        }
        let info = validate::walk(&mut bytes.as_slice(), &file, opts)?;
        let handle = Handle::open_memory(name, bytes).map_err(|e| open_error(&file, e))?;
        Self::from_handle(handle, file, info, opts)
    }

    /// The file, as named in messages and in `meta.source`.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// Number of frames in the file.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether the file holds no frame (never true for an opened reader).
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    fn scan(&mut self) -> Result<(), FitsError> {
        let mut last_frame_hdu: Option<(usize, bool)> = None; // (hdu, is a cube)
        for hdu in 0..self.hdus {
            let loc = hdu_loc(&self.file, hdu);
            let kind = self
                .handle
                .move_to(hdu)
                .map_err(|e| data_error(&self.file, &loc, "reading the header", e))?;
            if kind != raw::IMAGE_HDU {
                continue; // tables: not frames
            }
            let (bitpix, mut dims) = self
                .handle
                .image_param()
                .map_err(|e| data_error(&self.file, &loc, "reading the image size", e))?;
            // cfitsio must see the image the header walk checked.
            let walked = self.info.get(hdu).map(|i| i.dims.as_slice()).unwrap_or(&[]);
            if dims.len() != walked.len() || dims.iter().zip(walked).any(|(&a, &b)| a as u64 != b) {
                return Err(FitsError::Library {
                    location: loc,
                    action: "reading the image size".into(),
                    reason: format!("cfitsio reads {dims:?} where the header declares {walked:?}"),
                });
            }
            // Degenerate trailing axes (NAXIS4 = 1, as some software
            // writes) do not change the pixel order: drop them.
            while dims.len() > 3 && dims.last() == Some(&1) {
                dims.pop();
            }
            if dims.is_empty() || dims.contains(&0) {
                continue; // header only (e.g. the empty primary of a MEF)
            }
            let cards = self
                .handle
                .cards()
                .map_err(|e| data_error(&self.file, &loc, "reading the header", e))?;
            if is_field(&cards) {
                let name = extname(&cards).unwrap_or_default();
                let bad = |reason: &str| FitsError::BadField {
                    file: self.file.clone(),
                    hdu,
                    name: name.clone(),
                    reason: reason.to_string(),
                };
                match last_frame_hdu {
                    None => return Err(bad("no frame image comes before it")),
                    Some((_, true)) => return Err(bad("it follows a cube, not a single frame")),
                    Some(_) => {}
                }
                if let Some(slot) = self.slots.last_mut() {
                    slot.fields.push(hdu);
                }
                continue;
            }
            let shape = |d: &[i64]| {
                d.iter()
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join("×")
            };
            if !(2..=3).contains(&dims.len()) {
                return Err(FitsError::BadDimensions {
                    file: self.file.clone(),
                    hdu,
                    naxis: dims.len(),
                    shape: format!("NAXIS1..{} = {}", dims.len(), shape(&dims)),
                });
            }
            let (nx, ny) = (dims[0] as usize, dims[1] as usize);
            if nx < MIN_FRAME_SIZE || ny < MIN_FRAME_SIZE {
                return Err(FitsError::TooSmall {
                    file: self.file.clone(),
                    hdu,
                    nx,
                    ny,
                    min: MIN_FRAME_SIZE,
                });
            }
            if nx.saturating_mul(ny) > self.opts.max_pixels {
                return Err(FitsError::TooLarge {
                    file: self.file.clone(),
                    hdu,
                    nx,
                    ny,
                    max: self.opts.max_pixels,
                });
            }
            let mut planes = dims.get(2).map(|&n| n as usize);
            // A cube the file ends in: its planes up to the end, and the
            // first one missing (which reads as truncated), not the planes
            // the header declares (NAXIS3 = 2^32 in a small file).
            if let (Some(n), Some(bytes)) = (planes, self.info.get(hdu).and_then(|i| i.present)) {
                let plane = (nx * ny * (bitpix.unsigned_abs() as usize / 8)).max(1) as u64;
                planes = Some(n.min((bytes / plane) as usize + 1));
            }
            last_frame_hdu = Some((hdu, planes.is_some()));
            match planes {
                None => self.slots.push(Slot {
                    hdu,
                    plane: None,
                    nx,
                    ny,
                    fields: Vec::new(),
                }),
                Some(n) => self.slots.extend((0..n).map(|p| Slot {
                    hdu,
                    plane: Some(p),
                    nx,
                    ny,
                    fields: Vec::new(),
                })),
            }
        }
        Ok(())
    }

    fn slot(&self, k: usize) -> Result<Slot, FitsError> {
        self.slots
            .get(k)
            .cloned()
            .ok_or_else(|| FitsError::NoSuchFrame {
                file: self.file.clone(),
                index: k,
                len: self.slots.len(),
            })
    }

    /// The scene keys of frame `k`'s header (see [`read_frame_keys`]).
    pub fn frame_keys(&mut self, k: usize) -> Result<Vec<HeaderKey>, FitsError> {
        let slot = self.slot(k)?;
        let cards = self.frame_cards(slot.hdu)?;
        Ok(keys::extra_keys(&cards))
    }

    /// Every card of HDU `hdu` (from 0) in file order, with the primary's
    /// keys after them for an extension with INHERIT = T.
    pub fn hdu_header(&mut self, hdu: usize) -> Result<Vec<HeaderCard>, FitsError> {
        if hdu >= self.hdus {
            return Err(FitsError::Unreadable {
                file: self.file.clone(),
                reason: format!("no HDU {hdu} (the file has {})", self.hdus),
            });
        }
        let cards = self.frame_cards(hdu)?;
        Ok(cards
            .into_iter()
            .map(|c| HeaderCard {
                name: c.name,
                value: c.value,
                comment: c.comment,
            })
            .collect())
    }

    /// A frame HDU's cards; an extension with INHERIT = T also sees the
    /// primary header's keys after its own (the FITS inheritance
    /// convention), so a camera's DATE-OBS in the primary applies.
    fn frame_cards(&mut self, hdu: usize) -> Result<Vec<Card>, FitsError> {
        let mut cards = self.cards_of(hdu)?;
        let inherit = keys::find(&cards, "INHERIT").is_some_and(|c| c.value == "T");
        if hdu > 0 && inherit {
            let primary = self.cards_of(0)?;
            // Back to the frame's HDU, whose pixels are read next.
            let loc = hdu_loc(&self.file, hdu);
            self.handle
                .move_to(hdu)
                .map_err(|e| data_error(&self.file, &loc, "reading the header", e))?;
            cards.extend(
                primary
                    .into_iter()
                    .filter(|c| !keys::is_structural(&c.name) && c.name != "INHERIT"),
            );
        }
        Ok(cards)
    }

    fn cards_of(&mut self, hdu: usize) -> Result<Vec<Card>, FitsError> {
        let loc = hdu_loc(&self.file, hdu);
        self.handle
            .move_to(hdu)
            .and_then(|_| self.handle.cards())
            .map_err(|e| data_error(&self.file, &loc, "reading the header", e))
    }

    /// Reads frame `k` (0-based, in file order) with its metadata and, for
    /// files written by smfcouple, its star fields. A few blank (NaN or
    /// infinite) pixels are repaired (see [`FitsReader::read_frame_noted`]).
    pub fn read_frame(&mut self, k: usize) -> Result<Frame, FitsError> {
        self.read_frame_noted(k).map(|(f, _)| f)
    }

    /// [`FitsReader::read_frame`], with a message about the blank pixels
    /// repaired, if any (the frame's problem to report): each took the
    /// median of its finite neighbours. More than the reader's
    /// `max_blank_fraction` of blank pixels is an error.
    pub fn read_frame_noted(&mut self, k: usize) -> Result<(Frame, Option<String>), FitsError> {
        let slot = self.slot(k)?;
        let cards = self.frame_cards(slot.hdu)?;
        let origin = FrameLocation {
            path: self.file.clone(),
            hdu: slot.hdu,
            plane: slot.plane,
        };
        let location = origin.to_string();
        let n = slot.nx * slot.ny;
        let first = 1 + (slot.plane.unwrap_or(0) * n) as u64;
        let mut pixels = self
            .handle
            .read_f32(first, n)
            .map_err(|e| pixel_error(&self.file, &location, e))?;
        if first_blank(&pixels).is_some() {
            self.check_scaled_blanks(&cards, &pixels, first, &location)?;
        }
        let note = repair_blanks(&mut pixels, slot.nx, slot.ny, &location, &self.opts)?;
        let image =
            Array2::from_shape_vec((slot.ny, slot.nx), pixels).map_err(|e| FitsError::Library {
                location: location.clone(),
                action: "shaping the image".into(),
                reason: e.to_string(),
            })?;
        let ctx = KeyCtx {
            file: &self.file,
            hdu: slot.hdu,
            cards: &cards,
        };
        let mut meta = frame_meta(&ctx, slot.plane, k)?;
        meta.source = Some(Origin::File(origin));
        let mut fields = Vec::with_capacity(slot.fields.len());
        for &hdu in &slot.fields {
            fields.push(self.read_field(hdu)?);
        }
        Ok((
            Frame {
                meta,
                image,
                fields,
            },
            note,
        ))
    }

    /// Blank pixels that are finite before BZERO/BSCALE: the scaling takes
    /// them beyond f32, and the frame is refused naming it.
    fn check_scaled_blanks(
        &mut self,
        cards: &[Card],
        scaled: &[f32],
        first: u64,
        location: &str,
    ) -> Result<(), FitsError> {
        let num = |k: &str| {
            keys::find(cards, k).and_then(|c| match keys::parse_value(&c.value) {
                Some(KeyValue::F64(v)) => Some(v),
                Some(KeyValue::I64(v)) => Some(v as f64),
                _ => None,
            })
        };
        let (bscale, bzero) = (num("BSCALE").unwrap_or(1.0), num("BZERO").unwrap_or(0.0));
        if bscale == 1.0 && bzero == 0.0 {
            return Ok(());
        }
        let unscaled = self
            .handle
            .set_scaling(1.0, 0.0)
            .and_then(|_| self.handle.read_f32(first, scaled.len()));
        self.handle
            .set_scaling(bscale, bzero)
            .map_err(|e| data_error(&self.file, location, "restoring the scaling", e))?;
        let made = match unscaled {
            Ok(raw) => raw
                .iter()
                .zip(scaled)
                .filter(|(r, s)| r.is_finite() && !s.is_finite())
                .count(),
            // The raw values themselves overflow f32 (BITPIX −64).
            Err(_) => 0,
        };
        if made > 0 {
            return Err(FitsError::Scaling {
                location: location.into(),
                reason: format!(
                    "BSCALE = {bscale}, BZERO = {bzero} take {made} finite pixel values beyond the range of a 32-bit float"
                ),
            });
        }
        Ok(())
    }

    fn read_field(&mut self, hdu: usize) -> Result<StarField, FitsError> {
        let loc = hdu_loc(&self.file, hdu);
        let cards = self.cards_of(hdu)?;
        let name = extname(&cards).unwrap_or_else(|| format!("field {hdu}"));
        let bad = |reason: String| FitsError::BadField {
            file: self.file.clone(),
            hdu,
            name: name.clone(),
            reason,
        };
        let (_, dims) = self
            .handle
            .image_param()
            .map_err(|e| data_error(&self.file, &loc, "reading the image size", e))?;
        if dims.len() != 3 || dims[2] != 2 {
            return Err(bad(format!(
                "expected a 2 × ny × nx cube (real, imaginary), found NAXIS = {} ({:?})",
                dims.len(),
                dims
            )));
        }
        let (nx, ny) = (dims[0] as usize, dims[1] as usize);
        if nx.saturating_mul(ny).saturating_mul(2) > self.opts.max_pixels {
            return Err(bad(format!(
                "{nx}×{ny} samples, more than a frame can have"
            )));
        }
        let ctx = KeyCtx {
            file: &self.file,
            hdu,
            cards: &cards,
        };
        let need = |key: &str| bad(format!("key {key} is missing"));
        let flux = ctx.f64("FLUX")?.ok_or_else(|| need("FLUX"))?;
        let sx = ctx.f64("STARX")?.ok_or_else(|| need("STARX"))?;
        let sy = ctx.f64("STARY")?.ok_or_else(|| need("STARY"))?;
        let ox = ctx.one_based("ORIGX")?.ok_or_else(|| need("ORIGX"))?;
        let oy = ctx.one_based("ORIGY")?.ok_or_else(|| need("ORIGY"))?;
        let n = nx * ny;
        let data = self
            .handle
            .read_f32(1, 2 * n)
            .map_err(|e| pixel_error(&self.file, &loc, e))?;
        for (part, name) in [(&data[..n], "real"), (&data[n..], "imaginary")] {
            if let Some((i, count)) = first_blank(part) {
                return Err(bad(format!(
                    "{count} samples of the {name} part are NaN or infinite, the first at x={}, y={} (0-based)",
                    i % nx.max(1),
                    i / nx.max(1)
                )));
            }
        }
        let field = Array2::from_shape_fn((ny, nx), |(y, x)| {
            Complex32::new(data[y * nx + x], data[n + y * nx + x])
        });
        let offset = Point::new(
            ctx.f64("OFFSX")?.unwrap_or(0.0),
            ctx.f64("OFFSY")?.unwrap_or(0.0),
        );
        if !(offset.x.is_finite() && offset.y.is_finite()) {
            return Err(bad("OFFSX/OFFSY must be finite pixel offsets".into()));
        }
        Ok(StarField {
            name,
            flux,
            // FITS 1-based → 0-based at this boundary.
            position: Point::new(sx - 1.0, sy - 1.0),
            origin: (ox, oy),
            field,
            offset,
        })
    }
}

/// "file[HDU n]"
fn hdu_loc(file: &str, hdu: usize) -> String {
    format!("{file}[HDU {hdu}]")
}

/// How a file's bytes are stored.
enum Packing {
    Plain,
    /// gzip (RFC 1952): unpacked in memory, then walked and given to
    /// cfitsio from there.
    Gzip,
}

/// Checks what cfitsio reports badly (a missing file, a text file, a
/// header cut short) before handing the path over.
fn precheck(path: &Path, file: &str) -> Result<Packing, FitsError> {
    let meta = std::fs::metadata(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => FitsError::Missing { file: file.into() },
        _ => FitsError::Unreadable {
            file: file.into(),
            reason: e.to_string(),
        },
    })?;
    if meta.is_dir() {
        return Err(FitsError::NotFits {
            file: file.into(),
            reason: "it is a directory".into(),
        });
    }
    let mut head = Vec::with_capacity(80);
    std::fs::File::open(path)
        .and_then(|f| f.take(80).read_to_end(&mut head))
        .map_err(|e| FitsError::Unreadable {
            file: file.into(),
            reason: e.to_string(),
        })?;
    if head.is_empty() {
        return Err(FitsError::NotFits {
            file: file.into(),
            reason: "the file is empty".into(),
        });
    }
    if head.starts_with(&[0x1f, 0x8b]) {
        return Ok(Packing::Gzip);
    }
    // cfitsio would unpack Unix compress (and pkzip) itself, where the
    // headers cannot be checked before it reads them.
    if head.starts_with(&[0x1f, 0x9d]) || head.starts_with(b"PK\x03\x04") {
        return Err(FitsError::Unreadable {
            file: file.into(),
            reason: "a Unix-compressed or zip file: unpack it (or gzip it) first".into(),
        });
    }
    if !head.starts_with(b"SIMPLE  =") {
        let shown: String = head
            .iter()
            .take(16)
            .map(|&b| {
                if b.is_ascii_graphic() || b == b' ' {
                    b as char
                } else {
                    '.'
                }
            })
            .collect();
        return Err(FitsError::NotFits {
            file: file.into(),
            reason: format!("it starts with {shown:?}, not the FITS card \"SIMPLE  =\""),
        });
    }
    if meta.len() < 2880 {
        return Err(FitsError::Truncated {
            file: file.into(),
            reason: format!("{} bytes, less than one 2880-byte header block", meta.len()),
        });
    }
    Ok(Packing::Plain)
}

/// A gzipped file's bytes, unpacked to at most the reader's limit.
fn gunzip(path: &Path, file: &str, opts: &ReadOptions) -> Result<Vec<u8>, FitsError> {
    let cap = usize::try_from(opts.max_unpacked_bytes).unwrap_or(usize::MAX);
    let too_big = || FitsError::Unreadable {
        file: file.into(),
        reason: format!(
            "it unpacks to more than {} bytes, the reader's limit",
            opts.max_unpacked_bytes
        ),
    };
    let packed_len =
        std::fs::metadata(path)
            .map(|m| m.len())
            .map_err(|e| FitsError::Unreadable {
                file: file.into(),
                reason: e.to_string(),
            })?;
    if packed_len > opts.max_unpacked_bytes {
        return Err(too_big());
    }
    let packed = std::fs::read(path).map_err(|e| FitsError::Unreadable {
        file: file.into(),
        reason: e.to_string(),
    })?;
    let bytes = raw::gunzip(&packed, cap)
        .map_err(|e| FitsError::NotFits {
            file: file.into(),
            reason: format!("gzip: {}", e.text),
        })?
        .ok_or_else(too_big)?;
    if !bytes.starts_with(b"SIMPLE  =") {
        return Err(FitsError::NotFits {
            file: file.into(),
            reason: "it unpacks to something other than a FITS file (no \"SIMPLE  =\" card)".into(),
        });
    }
    if (bytes.len() as u64) < validate::BLOCK {
        return Err(FitsError::Truncated {
            file: file.into(),
            reason: format!(
                "it unpacks to {} bytes, less than one 2880-byte header block",
                bytes.len()
            ),
        });
    }
    Ok(bytes)
}

/// cfitsio's failure to open a file that passed the precheck.
fn open_error(file: &str, e: RawError) -> FitsError {
    match e.status {
        raw::END_OF_FILE | raw::READ_ERROR | raw::NO_END => FitsError::Truncated {
            file: file.into(),
            reason: format!("the primary header is incomplete: {}", e.text),
        },
        200..=263 => FitsError::NotFits {
            file: file.into(),
            reason: format!("bad primary header: {}", e.text),
        },
        _ => FitsError::Library {
            location: file.into(),
            action: "opening the file".into(),
            reason: e.to_string(),
        },
    }
}

/// cfitsio's failure past the primary header: running out of bytes is a
/// truncated file, anything else is reported as cfitsio words it.
fn data_error(file: &str, location: &str, action: &str, e: RawError) -> FitsError {
    match e.status {
        raw::END_OF_FILE | raw::READ_ERROR | raw::NO_END | raw::UNKNOWN_REC => {
            FitsError::Truncated {
                file: file.into(),
                reason: format!("{location}: the file ends while {action}: {}", e.text),
            }
        }
        _ => FitsError::Library {
            location: location.into(),
            action: action.into(),
            reason: e.to_string(),
        },
    }
}

/// The first non-finite value's index and how many there are.
fn first_blank(values: &[f32]) -> Option<(usize, usize)> {
    let first = values.iter().position(|v| !v.is_finite())?;
    Some((first, values.iter().filter(|v| !v.is_finite()).count()))
}

/// Repairs a frame's blank (NaN or infinite) pixels, or refuses the frame
/// when more than `max_blank_fraction` of them are blank; the message
/// says how many were repaired and where the first one is.
fn repair_blanks(
    pixels: &mut [f32],
    nx: usize,
    ny: usize,
    location: &str,
    opts: &ReadOptions,
) -> Result<Option<String>, FitsError> {
    let Some((first, count)) = first_blank(pixels) else {
        return Ok(None);
    };
    let (x, y) = (first % nx.max(1), first / nx.max(1));
    let frac = opts.max_blank_fraction.clamp(0.0, 1.0);
    if count as f64 > frac * pixels.len() as f64 || count == pixels.len() {
        return Err(FitsError::NonFinite {
            location: location.into(),
            count,
            total: pixels.len(),
            max_percent: (frac * 100.0).round() as u32,
            x,
            y,
        });
    }
    let fixed = super::blank::repair(pixels, nx, ny);
    Ok(Some(format!(
        "{location}: {fixed} blank (NaN or infinite) pixel{} repaired with the median of finite neighbours, the first at x={x}, y={y} (0-based)",
        if fixed == 1 { "" } else { "s" }
    )))
}

/// cfitsio's failure reading pixels: a scaling (BZERO/BSCALE) that takes a
/// value beyond f32 is refused by name; the rest as [`data_error`].
fn pixel_error(file: &str, location: &str, e: RawError) -> FitsError {
    match e.status {
        raw::OVERFLOW_ERR | raw::NUM_OVERFLOW => FitsError::Scaling {
            location: location.into(),
            reason: format!(
                "BZERO/BSCALE scale pixel values beyond the range of a 32-bit float ({})",
                e.text
            ),
        },
        _ => data_error(file, location, "reading the pixels", e),
    }
}

fn is_field(cards: &[Card]) -> bool {
    keys::find(cards, "SMFFIELD").is_some_and(|c| c.value == "T")
}

fn extname(cards: &[Card]) -> Option<String> {
    match keys::find(cards, "EXTNAME").and_then(|c| keys::parse_value(&c.value)) {
        Some(KeyValue::Str(s)) => Some(s),
        _ => None,
    }
}

/// Typed look-ups of one header's keys, with errors naming file and HDU.
struct KeyCtx<'a> {
    file: &'a str,
    hdu: usize,
    cards: &'a [Card],
}

impl KeyCtx<'_> {
    fn bad(&self, card: &Card, expected: &str) -> FitsError {
        FitsError::BadKey {
            file: self.file.into(),
            hdu: self.hdu,
            key: card.name.clone(),
            found: match keys::parse_value(&card.value) {
                None if card.value.is_empty() => "(no value)".into(),
                Some(KeyValue::Str(s)) => format!("'{s}'"),
                _ => card.value.clone(),
            },
            expected: expected.into(),
        }
    }

    fn f64(&self, key: &str) -> Result<Option<f64>, FitsError> {
        let Some(card) = keys::find(self.cards, key) else {
            return Ok(None);
        };
        match keys::parse_value(&card.value) {
            Some(KeyValue::F64(v)) => Ok(Some(v)),
            Some(KeyValue::I64(v)) => Ok(Some(v as f64)),
            _ => Err(self.bad(card, "a number")),
        }
    }

    fn u64(&self, key: &str) -> Result<Option<u64>, FitsError> {
        let Some(card) = keys::find(self.cards, key) else {
            return Ok(None);
        };
        let text = card.value.trim().trim_start_matches('+');
        if let Ok(v) = text.parse::<u64>() {
            return Ok(Some(v));
        }
        // Some writers put integers as reals (3.0): accept exact ones.
        match keys::parse_real(text) {
            Some(v) if v >= 0.0 && v.fract() == 0.0 && v < 9.007_199_254_740_992e15 => {
                Ok(Some(v as u64))
            }
            _ => Err(self.bad(card, "a non-negative integer")),
        }
    }

    /// A 1-based pixel index (≥ 1), returned 0-based.
    fn one_based(&self, key: &str) -> Result<Option<usize>, FitsError> {
        let Some(card) = keys::find(self.cards, key) else {
            return Ok(None);
        };
        match self.u64(key)? {
            Some(v) if v >= 1 => Ok(Some((v - 1) as usize)),
            _ => Err(self.bad(card, "a 1-based pixel index (an integer ≥ 1)")),
        }
    }

    fn bool(&self, key: &str) -> Result<Option<bool>, FitsError> {
        let Some(card) = keys::find(self.cards, key) else {
            return Ok(None);
        };
        match keys::parse_value(&card.value) {
            Some(KeyValue::Bool(v)) => Ok(Some(v)),
            _ => Err(self.bad(card, "a logical value, T or F")),
        }
    }

    fn string(&self, key: &str) -> Result<Option<String>, FitsError> {
        let Some(card) = keys::find(self.cards, key) else {
            return Ok(None);
        };
        match keys::parse_value(&card.value) {
            Some(KeyValue::Str(v)) => Ok(Some(v)),
            _ => Err(self.bad(card, "a quoted string")),
        }
    }
}

/// The frame's metadata from its header; `plane` for cube planes,
/// `ordinal` the frame's position in the file.
fn frame_meta(ctx: &KeyCtx, plane: Option<usize>, ordinal: usize) -> Result<FrameMeta, FitsError> {
    let exptime = match ctx.f64("EXPTIME")? {
        Some(v) => Some(v),
        None => ctx.f64("EXPOSURE")?,
    };
    let exptime = exptime.unwrap_or(0.0);
    let p = plane.unwrap_or(0);
    let index = match ctx.u64("FRAMENUM")? {
        Some(n) => n + p as u64,
        None => ordinal as u64,
    };
    // Without SEQTIME, frames are taken as back to back exposures.
    let t = match ctx.f64("SEQTIME")? {
        Some(t0) => t0 + p as f64 * exptime,
        None => ordinal as f64 * exptime,
    };
    let fiber = match (ctx.f64("FIBERX")?, ctx.f64("FIBERY")?) {
        // FITS 1-based → 0-based at this boundary.
        (Some(x), Some(y)) => Some(Point::new(x - 1.0, y - 1.0)),
        (None, None) => None,
        (Some(_), None) | (None, Some(_)) => {
            let (have, missing) = if keys::find(ctx.cards, "FIBERX").is_some() {
                ("FIBERX", "FIBERY")
            } else {
                ("FIBERY", "FIBERX")
            };
            return Err(FitsError::BadKey {
                file: ctx.file.into(),
                hdu: ctx.hdu,
                key: missing.into(),
                found: "(missing)".into(),
                expected: format!("a number, since {have} is present"),
            });
        }
    };
    Ok(FrameMeta {
        index,
        t,
        exptime,
        date_obs: ctx.string("DATE-OBS")?,
        refs_on: ctx.bool("REFSON")?,
        fiber,
        seed: ctx.u64("SEED")?,
        source: None,
        parallactic: ctx.f64("PARANG")?,
        rotation: ctx.f64("ROTANG")?,
        receiver: readings(ctx)?,
    })
}

/// The receiver readings of a frame header: RECN, then RECk, RECTk and
/// RECEk for each k.
fn readings(ctx: &KeyCtx) -> Result<Vec<Reading>, FitsError> {
    let Some(n) = ctx.u64("RECN")? else {
        return Ok(Vec::new());
    };
    if n as usize > keys::MAX_READINGS {
        let card = keys::find(ctx.cards, "RECN");
        return Err(FitsError::BadKey {
            file: ctx.file.into(),
            hdu: ctx.hdu,
            key: "RECN".into(),
            found: card.map_or(String::new(), |c| c.value.clone()),
            expected: format!("at most {} readings", keys::MAX_READINGS),
        });
    }
    (1..=n)
        .map(|k| {
            let get = |p: &str| -> Result<f64, FitsError> {
                let key = format!("{p}{k}");
                match ctx.f64(&key)? {
                    Some(v) if v.is_finite() => Ok(v),
                    other => Err(FitsError::BadKey {
                        file: ctx.file.into(),
                        hdu: ctx.hdu,
                        key: key.clone(),
                        found: other.map_or("(missing)".into(), |v| v.to_string()),
                        expected: format!("a finite number, since RECN = {n}"),
                    }),
                }
            };
            Ok(Reading {
                counts: get("REC")?,
                t: get("RECT")?,
                exposure: get("RECE")?,
            })
        })
        .collect()
}
