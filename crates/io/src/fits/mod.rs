//! FITS frames in and out: one file per simulated frame (with the stars'
//! complex fields), and any 2-D image, cube or multi-extension file other
//! software writes, read into [`Frame`](smfcouple_core::frame::Frame)s.
//!
//! # Layout
//!
//! A frame file written by smfcouple holds the camera image in the primary
//! HDU, as float32 (BITPIX −32) or as unsigned 16-bit (BITPIX 16 with
//! BZERO 32768, values rounded and clipped to 0..65535). Its header carries
//! DATE-OBS (UTC start of the exposure), EXPTIME (s), SEQTIME (s since the
//! start of the sequence), FRAMENUM (0-based), REFSON (logical: reference
//! fibers lit), FIBERX/FIBERY (the science-fiber position in 1-based FITS
//! pixels, i.e. the 0-based position + 1) and SEED (simulator seed), then
//! the scene parameters of the simulator. Each star's complex focal-plane
//! field follows as one float32 image extension of shape 2 × ny × nx
//! (NAXIS3 = 2: plane 1 the real part, plane 2 the imaginary part, in ADU^½
//! so that Σ|E|² is the star's flux), named by EXTNAME after the star and
//! marked SMFFIELD = T, with FLUX (ADU), STARX/STARY (the star's position,
//! 1-based) and ORIGX/ORIGY (the 1-based image pixel of the field's first
//! sample). A tile-compressed file has the same HDUs behind an empty
//! primary: the image is Rice-compressed when 16-bit and GZIP-compressed
//! without quantization when float32, so compression is always lossless.
//!
//! # Reading
//!
//! [`read_frames`] (or [`FitsReader`] to step through a large archive)
//! accepts a 2-D primary image (one frame), a 3-D cube (one frame per
//! plane), a multi-extension file whose image HDUs are 2-D frames (one frame
//! each) and the files written here (one frame with its fields). Any BITPIX
//! is read as f32 with BZERO/BSCALE applied; tile-compressed HDUs and
//! gzipped files are read transparently by cfitsio; tables are skipped.
//! Before cfitsio sees a file every header is walked and checked in Rust
//! (`validate`): a key that would crash cfitsio or size an allocation
//! beyond the file or the reader's [`ReadOptions`] limits is an error
//! naming the file, HDU and key. A few blank (NaN, infinite) pixels are
//! repaired with the median of their finite neighbours and reported
//! ([`FitsReader::read_frame_noted`]); a frame more than half blank is
//! refused.
//! Metadata come from the keys above when present (EXPOSURE is accepted for
//! EXPTIME); an extension with INHERIT = T also sees the primary header's
//! keys. Frame `k` of a cube has FRAMENUM + k as its index and
//! SEQTIME + k·EXPTIME as its time; without SEQTIME, frames are taken as
//! back-to-back exposures (time = position in the file × EXPTIME).
//! Trailing axes of length 1 (NAXIS4 = 1) are ignored. HDUs are numbered from 0 (the primary),
//! as in cfitsio's `file.fits[n]` syntax and astropy.
//!
//! Every error names the file, and the HDU or plane where it applies; bad
//! input never panics.
//! [`FitsError::Truncated`] is also what a file still being written by a
//! camera gives: a directory watcher can retry it.

mod blank;
mod keys;
mod raw;
mod read;
mod validate;
mod write;

pub use keys::{HeaderCard, HeaderKey, KeyValue, format_value, scene_keys};
pub use raw::cfitsio_version;
pub use read::{FitsReader, read_frame_keys, read_frames, read_location_header};
pub use smfcouple_core::frame::{FrameLocation, Origin};
pub use validate::ReadOptions;
pub use write::{PixelType, WriteOptions, frame_header, writable_keys, write_frame};

use thiserror::Error;

/// The smallest frame accepted, in pixels along each axis: the blob finder
/// and the centroid need a few pixels around a star.
pub const MIN_FRAME_SIZE: usize = 8;

/// The largest image read, in pixels per frame (8192 × 8192, 256 MB as
/// f32): a corrupt header cannot make the reader allocate without bound.
pub const MAX_FRAME_PIXELS: usize = 1 << 26;

/// What went wrong reading or writing a FITS file. Every message starts
/// with the file (and the HDU or plane) it is about.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FitsError {
    #[error("{file}: no such file")]
    Missing { file: String },

    #[error("{file}: cannot be read: {reason}")]
    Unreadable { file: String, reason: String },

    #[error("{file}: not a FITS file ({reason})")]
    NotFits { file: String, reason: String },

    #[error("{file}: truncated FITS file ({reason})")]
    Truncated { file: String, reason: String },

    #[error("{file}: no image data (none of its {hdus} HDUs holds a 2-D image or a cube)")]
    NoImage { file: String, hdus: usize },

    #[error(
        "{file}[HDU {hdu}]: a {naxis}-D image ({shape}); a frame needs a 2-D image or a 3-D cube"
    )]
    BadDimensions {
        file: String,
        hdu: usize,
        naxis: usize,
        shape: String,
    },

    #[error(
        "{file}[HDU {hdu}]: image of {nx}×{ny} pixels is too small for a frame (at least {min}×{min})"
    )]
    TooSmall {
        file: String,
        hdu: usize,
        nx: usize,
        ny: usize,
        min: usize,
    },

    #[error(
        "{file}[HDU {hdu}]: image of {nx}×{ny} pixels is larger than a frame can be ({max} pixels)"
    )]
    TooLarge {
        file: String,
        hdu: usize,
        nx: usize,
        ny: usize,
        max: usize,
    },

    #[error(
        "{location}: {count} of {total} pixels are NaN or infinite (blank), more than {max_percent}% (a frame needs most of its pixels); the first at x={x}, y={y} (0-based)"
    )]
    NonFinite {
        location: String,
        count: usize,
        total: usize,
        max_percent: u32,
        x: usize,
        y: usize,
    },

    #[error("{location}: {reason}")]
    Scaling { location: String, reason: String },

    #[error("{file}[HDU {hdu}]: {what} is more than the reader's limit of {limit} pixels")]
    OverLimit {
        file: String,
        hdu: usize,
        what: String,
        limit: usize,
    },

    #[error(
        "{file}[HDU {hdu}]: tile {row} of column {column}: {count} elements at heap offset {offset} do not lie within the heap of {heap} bytes"
    )]
    BadTile {
        file: String,
        hdu: usize,
        column: String,
        row: u64,
        count: i64,
        offset: i64,
        heap: u64,
    },

    #[error("{file}[HDU {hdu}]: key {key} = {found}: expected {expected}")]
    BadKey {
        file: String,
        hdu: usize,
        key: String,
        found: String,
        expected: String,
    },

    #[error("{file}[HDU {hdu}]: star field {name:?}: {reason}")]
    BadField {
        file: String,
        hdu: usize,
        name: String,
        reason: String,
    },

    #[error("{file}: frame {index} is out of range (the file holds {len} frames)")]
    NoSuchFrame {
        file: String,
        index: usize,
        len: usize,
    },

    #[error("{file}: cannot write {what}: {reason}")]
    BadOutput {
        file: String,
        what: String,
        reason: String,
    },

    #[error("{location}: {action} failed: {reason}")]
    Library {
        location: String,
        action: String,
        reason: String,
    },
}
