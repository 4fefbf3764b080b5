//! Re-measuring known objects around predicted positions (paper §2.4).
//!
//! The tracker knows roughly where the star and the three reference spots
//! should be and how big they are. Instead of a full `blob_log` it looks in
//! a small window around each prediction: the single-scale LoG response at
//! the object's own σ (evaluated on the window only, in scipy's arithmetic,
//! so it equals the full-frame response there), its maximum gives the
//! integer peak, and the usual blob metrics follow.

use serde::{Deserialize, Serialize};

use super::blob::{Blob, MetricParams, measure_at};
use super::kernels::Kernels;
use super::log::exact_block;
use crate::frame::{Image, Point};

/// Window and metrics of a re-measurement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoiParams {
    /// Half-size of the search window around the prediction, pixels.
    pub half_window: usize,
    /// Minimum LoG response for a match, ADU (below: not found).
    pub min_response: f64,
    pub metrics: MetricParams,
}

impl Default for RoiParams {
    fn default() -> Self {
        Self {
            half_window: 6,
            min_response: 0.0,
            metrics: MetricParams::default(),
        }
    }
}

/// Re-measure each `(predicted position, σ)` in its window. `None` where
/// the window misses the image, holds non-finite pixels or no response
/// above `min_response`.
pub fn remeasure(image: &Image, targets: &[(Point, f64)], p: &RoiParams) -> Vec<Option<Blob>> {
    targets
        .iter()
        .map(|&(pred, sigma)| measure_one(image, pred, sigma, p))
        .collect()
}

fn measure_one(image: &Image, pred: Point, sigma: f64, p: &RoiParams) -> Option<Blob> {
    let (ny, nx) = image.dim();
    if !(pred.x.is_finite()
        && pred.y.is_finite()
        && sigma.is_finite()
        && sigma > 0.0
        && sigma <= super::log::MAX_SIGMA)
    {
        return None;
    }
    let h = p.half_window as f64;
    // Search window, clipped to the image.
    let wx0 = (pred.x - h).round().max(0.0);
    let wy0 = (pred.y - h).round().max(0.0);
    let wx1 = (pred.x + h).round().min(nx as f64 - 1.0);
    let wy1 = (pred.y + h).round().min(ny as f64 - 1.0);
    if wx0 > wx1 || wy0 > wy1 {
        return None;
    }
    let (wx0, wy0, wx1, wy1) = (wx0 as usize, wy0 as usize, wx1 as usize, wy1 as usize);
    let pixels = super::row_major(image);
    let img: &[f32] = &pixels;
    // The full-frame response (exactly), evaluated on the window only.
    let sigma32 = sigma as f32;
    let k = Kernels::new(sigma32);
    let resp = exact_block(img, nx, ny, &k, sigma32 * sigma32, (wy0, wy1), (wx0, wx1));
    let w = wx1 - wx0 + 1;
    let mut best: Option<(usize, usize, f32)> = None;
    for (i, &v) in resp.iter().enumerate() {
        if !v.is_finite() {
            return None;
        }
        if best.is_none_or(|b| v > b.2) {
            best = Some((wx0 + i % w, wy0 + i / w, v));
        }
    }
    let (x, y, v) = best?;
    if v as f64 <= p.min_response {
        return None;
    }
    Some(measure_at(image, x, y, sigma, v as f64, &p.metrics))
}
