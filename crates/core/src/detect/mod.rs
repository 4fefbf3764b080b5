//! Detection (paper §2.1): hot pixels, the LoG scale space, blobs and
//! centroids.
//!
//! - [`hotpix`]: static and per-frame hot-pixel correction.
//! - [`log`]: `blob_log`, equal to scikit-image 0.26 for the same parameters.
//! - [`blob`]: blob metrics (radius, brightness, background-subtracted
//!   centroid) and the exponentially weighted running centroid.
//! - [`roi`]: cheap re-measurement of a few known objects around predicted
//!   positions, for tracking.
//!
//! [`detect`] chains the three per-frame steps: hot-pixel fix, `blob_log`,
//! metrics.

pub mod blob;
mod fastspace;
mod flat;
pub mod hotpix;
mod kernels;
pub mod log;
pub mod roi;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::frame::Image;

pub use blob::{Blob, Ewma, MetricParams, measure_blob};
pub use hotpix::{HotPixelParams, HotPixels};
pub use log::{LogParams, LogPeak, blob_log, blob_log_exact};
pub use roi::{RoiParams, remeasure};

/// Why detection refused its input.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum DetectError {
    /// A detection parameter is out of range; names the parameter, the bad
    /// value and what was expected.
    #[error("invalid detection parameter {name} = {value}: {expected}")]
    Param {
        name: &'static str,
        value: String,
        expected: String,
    },
    /// The image has no pixels.
    #[error("image is {ny}×{nx} pixels: detection needs at least one pixel")]
    Empty { nx: usize, ny: usize },
    /// A pixel is NaN or infinite (correct hot pixels first, or mask it).
    #[error("pixel (x={x}, y={y}) is {value}: detection needs finite pixel values")]
    NonFinite { x: usize, y: usize, value: f32 },
}

impl DetectError {
    pub(crate) fn param(
        name: &'static str,
        value: impl std::fmt::Display,
        expected: impl Into<String>,
    ) -> Self {
        DetectError::Param {
            name,
            value: value.to_string(),
            expected: expected.into(),
        }
    }
}

/// The image's pixels in row-major order: borrowed when it is stored so
/// (every frame the tool makes), else copied.
pub(crate) fn row_major(image: &Image) -> std::borrow::Cow<'_, [f32]> {
    match image.as_slice() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(image.iter().copied().collect()),
    }
}

/// Refuse empty images and non-finite pixels, naming the first bad one.
pub(crate) fn check_image(image: &Image) -> Result<(), DetectError> {
    let (ny, nx) = image.dim();
    if nx == 0 || ny == 0 {
        return Err(DetectError::Empty { nx, ny });
    }
    // A branch-free screen first (it vectorises): exponent bits all set
    // means NaN or infinite.
    if let Some(s) = image.as_slice()
        && s.iter().fold(0u32, |a, v| {
            a | ((v.to_bits() & 0x7f80_0000 == 0x7f80_0000) as u32)
        }) == 0
    {
        return Ok(());
    }
    if let Some(((y, x), v)) = image.indexed_iter().find(|(_, v)| !v.is_finite()) {
        return Err(DetectError::NonFinite { x, y, value: *v });
    }
    Ok(())
}

/// The result of [`detect`] on one frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Blobs in `blob_log` order (descending LoG response).
    pub blobs: Vec<Blob>,
    /// Pixels replaced by the hot-pixel correction, as `(x, y)` =
    /// (column, row), sorted by row then column.
    pub hot_pixels: Vec<(usize, usize)>,
}

/// Hot-pixel fix (when a corrector is given), `blob_log`, then the blob
/// metrics measured on the corrected image.
///
/// Without a corrector the image is used as it is.
pub fn detect(
    image: &Image,
    params: &LogParams,
    hot: Option<&mut HotPixels>,
) -> Result<Detection, DetectError> {
    params.validate()?;
    let metrics = MetricParams::default();
    match hot {
        Some(h) => {
            let mut fixed = image.clone();
            let hot_pixels = h.correct(&mut fixed)?;
            let blobs = blobs_from(&fixed, params, &metrics)?;
            Ok(Detection { blobs, hot_pixels })
        }
        None => Ok(Detection {
            blobs: blobs_from(image, params, &metrics)?,
            hot_pixels: Vec::new(),
        }),
    }
}

fn blobs_from(
    image: &Image,
    params: &LogParams,
    metrics: &MetricParams,
) -> Result<Vec<Blob>, DetectError> {
    let peaks = blob_log(image, params)?;
    Ok(peaks
        .iter()
        .map(|p| measure_blob(image, p, metrics))
        .collect())
}
