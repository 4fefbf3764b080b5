//! Blob metrics (paper §2.1–2.2): radius √2σ, brightness (mean intensity
//! inside that circle), a background-subtracted intensity-weighted centroid,
//! and the exponentially weighted running centroid that steadies it.
//!
//! The centroid aperture is wider than the blob radius: a disc of radius
//! √2σ holds only 1 − e⁻¹ = 63% of a Gaussian's flux, and truncating the
//! profile at the integer peak pulls the centroid towards that pixel. The
//! aperture (default 3σ, ≥ 99% of the flux) is re-centred on the estimate a
//! few times, so the result is sub-pixel and unbiased for a symmetric PSF.
//! The background is the median of an annulus outside the aperture.
//!
//! A blob's centroid never lies outside the blob, though: when the wide
//! aperture takes in a neighbour's light and pulls the estimate further
//! than the blob radius from the peak (a blob at (124, 106) of radius 3.0
//! had its centroid at (126.9, 111.6)), it is measured again in a window of
//! the blob radius, which may not leave that radius either.

use serde::{Deserialize, Serialize};

use super::log::LogPeak;
use crate::frame::{Image, Point};

/// A detected blob and its measurements.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Column of the integer peak.
    pub x: usize,
    /// Row of the integer peak.
    pub y: usize,
    /// σ of the LoG scale that found it, pixels.
    pub sigma: f64,
    /// Blob radius √2·σ, pixels.
    pub radius: f64,
    /// Mean intensity of the pixels whose centres lie within `radius` of the
    /// peak, ADU (background included, as the paper defines it).
    pub brightness: f64,
    /// Local background (median of the annulus), ADU.
    pub background: f64,
    /// Background-subtracted intensity-weighted centroid, pixels.
    pub centroid: Point,
    /// Scale-normalised LoG response at the peak, ADU.
    pub response: f64,
}

/// How the centroid and background are measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricParams {
    /// Centroid aperture radius in units of σ (at least the blob radius).
    pub aperture_sigmas: f64,
    /// Background annulus: inner radius = aperture + `annulus_gap`, width
    /// `annulus_width`, pixels.
    pub annulus_gap: f64,
    pub annulus_width: f64,
    /// Re-centring iterations of the centroid aperture.
    pub iterations: usize,
}

impl Default for MetricParams {
    fn default() -> Self {
        Self {
            aperture_sigmas: 3.0,
            annulus_gap: 1.0,
            annulus_width: 3.0,
            iterations: 5,
        }
    }
}

/// Pixels whose centres lie within `r` of `c`, clipped to the image.
fn disc(image: &Image, c: Point, r: f64, mut f: impl FnMut(usize, usize, f32)) {
    let (ny, nx) = image.dim();
    let r2 = r * r;
    let y0 = (c.y - r).ceil().max(0.0) as usize;
    let y1 = ((c.y + r).floor()).min(ny as f64 - 1.0);
    let x0 = (c.x - r).ceil().max(0.0) as usize;
    let x1 = ((c.x + r).floor()).min(nx as f64 - 1.0);
    if y1 < 0.0 || x1 < 0.0 {
        return;
    }
    for y in y0..=y1 as usize {
        let dy = y as f64 - c.y;
        for x in x0..=x1 as usize {
            let dx = x as f64 - c.x;
            if dx * dx + dy * dy <= r2 {
                f(x, y, image[[y, x]]);
            }
        }
    }
}

/// Mean intensity of the pixels within `r` of `c` (NaN-free input assumed;
/// 0 when the disc misses the image).
pub fn mean_in_disc(image: &Image, c: Point, r: f64) -> f64 {
    let (mut s, mut n) = (0.0f64, 0usize);
    disc(image, c, r, |_, _, v| {
        s += v as f64;
        n += 1;
    });
    if n == 0 { 0.0 } else { s / n as f64 }
}

/// Median of the pixels with centres in the annulus `r_in < d ≤ r_out`
/// around `c`; `None` when the annulus misses the image.
pub fn annulus_median(image: &Image, c: Point, r_in: f64, r_out: f64) -> Option<f64> {
    let mut v = Vec::new();
    let ri2 = r_in * r_in;
    disc(image, c, r_out, |x, y, val| {
        let (dx, dy) = (x as f64 - c.x, y as f64 - c.y);
        if dx * dx + dy * dy > ri2 {
            v.push(val);
        }
    });
    median(&mut v)
}

/// Median of a slice (reorders it); `None` when empty.
pub(crate) fn median(v: &mut [f32]) -> Option<f64> {
    let n = v.len();
    if n == 0 {
        return None;
    }
    let mid = n / 2;
    let (lo, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    let m = *m as f64;
    if n % 2 == 1 {
        Some(m)
    } else {
        let l = lo.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
        Some(0.5 * (l + m))
    }
}

/// Background-subtracted intensity-weighted centroid in a disc of radius
/// `r` re-centred `iterations` times, starting at `start`; never further
/// than `r` from `start`. Falls back to the last good estimate when the
/// background-subtracted sum is not positive or the estimate would leave
/// that bound.
pub fn centroid(image: &Image, start: Point, r: f64, background: f64, iterations: usize) -> Point {
    let mut c = start;
    for _ in 0..iterations.max(1) {
        let (mut sw, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        disc(image, c, r, |x, y, v| {
            let w = v as f64 - background;
            sw += w;
            sx += w * x as f64;
            sy += w * y as f64;
        });
        if sw <= 0.0 || !sw.is_finite() {
            break;
        }
        let next = Point::new(sx / sw, sy / sw);
        // A centroid that leaves the aperture is noise, not a star.
        if next.dist(start) > r {
            break;
        }
        let moved = next.dist(c);
        c = next;
        if moved < 1e-3 {
            break;
        }
    }
    c
}

/// Measure a `blob_log` peak on `image`.
pub fn measure_blob(image: &Image, peak: &LogPeak, p: &MetricParams) -> Blob {
    let sigma = peak.sigma as f64;
    measure_at(image, peak.col, peak.row, sigma, peak.response as f64, p)
}

/// Measure a blob of scale `sigma` with its integer peak at (`x`, `y`).
pub fn measure_at(
    image: &Image,
    x: usize,
    y: usize,
    sigma: f64,
    response: f64,
    p: &MetricParams,
) -> Blob {
    let radius = std::f64::consts::SQRT_2 * sigma;
    let peak = Point::new(x as f64, y as f64);
    let brightness = mean_in_disc(image, peak, radius);
    let ap = (p.aperture_sigmas * sigma).max(radius);
    let r_in = ap + p.annulus_gap;
    let r_out = r_in + p.annulus_width.max(1.0);
    let background = annulus_median(image, peak, r_in, r_out).unwrap_or(0.0);
    let wide = centroid(image, peak, ap, background, p.iterations);
    // Pulled out of the blob by a neighbour: measured within the blob.
    let centroid = if wide.dist(peak) <= radius {
        wide
    } else {
        centroid(image, peak, radius, background, p.iterations)
    };
    Blob {
        x,
        y,
        sigma,
        radius,
        brightness,
        background,
        centroid,
        response,
    }
}

/// Exponentially weighted running average of a position (paper §2.2):
/// `c ← α·m + (1 − α)·c`, the first measurement taken as it is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ewma {
    /// Weight of the newest measurement, in (0, 1].
    pub alpha: f64,
    value: Option<Point>,
}

impl Ewma {
    /// A filter with weight `alpha` for new measurements (clamped to
    /// (0, 1]; a non-finite value means no filtering, α = 1).
    pub fn new(alpha: f64) -> Self {
        let alpha = if alpha.is_finite() {
            alpha.clamp(f64::MIN_POSITIVE, 1.0)
        } else {
            1.0
        };
        Self { alpha, value: None }
    }

    /// Feed a measurement, return the filtered position.
    pub fn update(&mut self, m: Point) -> Point {
        let v = match self.value {
            None => m,
            Some(c) => m * self.alpha + c * (1.0 - self.alpha),
        };
        self.value = Some(v);
        v
    }

    /// The filtered position so far.
    pub fn value(&self) -> Option<Point> {
        self.value
    }

    /// Forget the history.
    pub fn reset(&mut self) {
        self.value = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ewma_weights() {
        let mut e = Ewma::new(0.25);
        assert_eq!(e.update(Point::new(0.0, 0.0)), Point::new(0.0, 0.0));
        assert_eq!(e.update(Point::new(4.0, 8.0)), Point::new(1.0, 2.0));
        // 0.25·4 + 0.75·1 = 1.75
        assert_eq!(e.update(Point::new(4.0, 8.0)), Point::new(1.75, 3.5));
    }

    #[test]
    fn median_even_odd() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
    }

    fn gaussian(img: &mut Image, c: Point, sigma: f64, amp: f64) {
        let (ny, nx) = img.dim();
        for y in 0..ny {
            for x in 0..nx {
                let d2 = (x as f64 - c.x).powi(2) + (y as f64 - c.y).powi(2);
                img[[y, x]] += (amp * (-d2 / (2.0 * sigma * sigma)).exp()) as f32;
            }
        }
    }

    #[test]
    fn a_bright_neighbour_does_not_pull_the_centroid_out_of_its_blob() {
        let p = MetricParams::default();
        let mut img = Image::from_elem((41, 41), 10.0);
        // σ 2: radius 2.83 px, the wide aperture 6 px; the neighbour 5 px
        // away is outside the blob and inside the aperture.
        gaussian(&mut img, Point::new(15.3, 20.0), 2.0, 100.0);
        gaussian(&mut img, Point::new(20.3, 20.0), 1.5, 5000.0);
        let b = measure_at(&img, 15, 20, 2.0, 0.0, &p);
        let peak = Point::new(15.0, 20.0);
        let wide = centroid(&img, peak, 6.0, b.background, p.iterations);
        assert!(
            wide.dist(peak) > b.radius,
            "the wide aperture is pulled: {wide:?}"
        );
        assert!(b.centroid.dist(peak) <= b.radius, "{:?}", b.centroid);
        // Alone, the same blob keeps the wide aperture's sub-pixel centroid.
        let mut alone = Image::from_elem((41, 41), 10.0);
        gaussian(&mut alone, Point::new(15.3, 20.0), 2.0, 100.0);
        let b = measure_at(&alone, 15, 20, 2.0, 0.0, &p);
        assert!(
            b.centroid.dist(Point::new(15.3, 20.0)) < 0.01,
            "{:?}",
            b.centroid
        );
    }

    #[test]
    fn brightness_is_mean_inside_radius() {
        let mut img = Image::zeros((11, 11));
        img[[5, 5]] = 9.0;
        img[[5, 6]] = 9.0;
        // σ = 1/√2 → radius 1: the centre and its 4 side neighbours.
        let b = measure_at(
            &img,
            5,
            5,
            std::f64::consts::FRAC_1_SQRT_2,
            0.0,
            &MetricParams::default(),
        );
        assert!((b.radius - 1.0).abs() < 1e-12);
        assert!((b.brightness - 18.0 / 5.0).abs() < 1e-12);
    }
}
