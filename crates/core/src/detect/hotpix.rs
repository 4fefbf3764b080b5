//! Hot-pixel correction (paper §2), the sequence's first step on every frame.
//!
//! A hot pixel is a single-pixel spike: far above the median of its eight
//! neighbours and above every one of them, while those neighbours sit at the
//! local background. The last condition is what spares stars: even an
//! undersampled PSF (FWHM ≈ 2 px) puts its side neighbours at about half and
//! its diagonal ones at a quarter of the peak, so the neighbours' median
//! stands ≳ 0.3 of the peak above the background; a hot pixel's neighbours
//! stand at the background within the noise. Concretely, with `e` the pixel's
//! excess over the background (median of the 5×5 ring around it), `m` the
//! neighbours' median excess and σ the frame's noise, a pixel is hot when
//!
//! - it is strictly above all 8 neighbours,
//! - `e − m > k·σ` (`k_sigma`),
//! - `m < max(f·e, z·σ)` (`neighbour_fraction`, `neighbour_sigmas`).
//!
//! The image is mirrored at its borders (…c b | a b c…) so edge and corner
//! pixels get eight neighbours too. Non-finite pixels are always replaced.
//! A corrected pixel takes the median of its neighbours that are not
//! themselves flagged; a second pass around the corrected pixels catches a
//! hot pixel hidden by a hotter neighbour.
//!
//! [`HotPixels`] also learns a static map: a pixel flagged in at least
//! `static_fraction` of the frames (after `learn_frames` frames) is replaced
//! in every later frame, even when the per-frame test misses it.
//!
//! The noise σ is the robust (MAD) spread of horizontal pixel differences
//! over every eighth row, divided by √2; stars and hot pixels barely move a
//! median.

use std::collections::{BTreeSet, HashMap};

use serde::{Deserialize, Serialize};

use super::DetectError;
use super::blob::median;
use crate::frame::Image;

/// A set of pixels as (row, col).
type PixSet = BTreeSet<(usize, usize)>;

/// Thresholds of the hot-pixel test and of the static map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HotPixelParams {
    /// Excess over the neighbours' median, in noise σ.
    pub k_sigma: f64,
    /// The neighbours' median excess must be below this fraction of the
    /// pixel's excess (a sampled PSF gives ≳ 0.3) ...
    pub neighbour_fraction: f64,
    /// ... or below this many noise σ (for faint spikes).
    pub neighbour_sigmas: f64,
    /// Frames seen before the static map is trusted.
    pub learn_frames: u32,
    /// Fraction of frames a pixel must be flagged in to become static.
    pub static_fraction: f64,
}

impl Default for HotPixelParams {
    fn default() -> Self {
        Self {
            k_sigma: 8.0,
            neighbour_fraction: 0.12,
            neighbour_sigmas: 3.0,
            learn_frames: 3,
            static_fraction: 0.5,
        }
    }
}

impl HotPixelParams {
    /// Check every field; the error names the parameter and the bad value.
    pub fn validate(&self) -> Result<(), DetectError> {
        let pos = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(DetectError::param(name, v, "expected a finite value > 0"))
            }
        };
        pos("k_sigma", self.k_sigma)?;
        if !(self.neighbour_fraction.is_finite() && (0.0..1.0).contains(&self.neighbour_fraction)) {
            return Err(DetectError::param(
                "neighbour_fraction",
                self.neighbour_fraction,
                "expected a fraction in [0, 1)",
            ));
        }
        if !(self.neighbour_sigmas.is_finite() && self.neighbour_sigmas >= 0.0) {
            return Err(DetectError::param(
                "neighbour_sigmas",
                self.neighbour_sigmas,
                "expected a finite value ≥ 0",
            ));
        }
        if !(self.static_fraction > 0.0 && self.static_fraction <= 1.0) {
            return Err(DetectError::param(
                "static_fraction",
                self.static_fraction,
                "expected a fraction in (0, 1]",
            ));
        }
        Ok(())
    }
}

/// Mirror index (reflect-101: −1 → 1, n → n − 2).
#[inline]
fn mirror(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let p = 2 * (n as isize - 1);
    let m = i.rem_euclid(p);
    if m >= n as isize {
        (p - m) as usize
    } else {
        m as usize
    }
}

/// The image padded by 2 mirrored pixels on each side, row-major.
struct Padded {
    w: usize,
    data: Vec<f32>,
}

const PAD: usize = 2;

impl Padded {
    fn new(image: &Image) -> Self {
        let (ny, nx) = image.dim();
        let w = nx + 2 * PAD;
        let mut data = Vec::with_capacity(w * (ny + 2 * PAD));
        for yy in 0..ny + 2 * PAD {
            let y = mirror(yy as isize - PAD as isize, ny);
            let row = image.row(y);
            for xx in 0..PAD {
                data.push(row[mirror(xx as isize - PAD as isize, nx)]);
            }
            match row.as_slice() {
                Some(s) => data.extend_from_slice(s),
                None => data.extend(row.iter().copied()),
            }
            for xx in nx + PAD..w {
                data.push(row[mirror(xx as isize - PAD as isize, nx)]);
            }
        }
        Self { w, data }
    }

    /// Set pixel (row y, col x) of the `ny × nx` image, and its mirrored
    /// copies in the border.
    fn set(&mut self, y: usize, x: usize, ny: usize, nx: usize, v: f32) {
        let rows = (0..PAD).chain(ny + PAD..ny + 2 * PAD).chain([y + PAD]);
        for yy in rows.filter(|&yy| mirror(yy as isize - PAD as isize, ny) == y) {
            let cols = (0..PAD).chain(nx + PAD..nx + 2 * PAD).chain([x + PAD]);
            for xx in cols.filter(|&xx| mirror(xx as isize - PAD as isize, nx) == x) {
                self.data[yy * self.w + xx] = v;
            }
        }
    }

    #[inline]
    fn at(&self, x: usize, y: usize, dx: isize, dy: isize) -> f32 {
        let xx = (x + PAD) as isize + dx;
        let yy = (y + PAD) as isize + dy;
        self.data[yy as usize * self.w + xx as usize]
    }

    fn neighbours(&self, x: usize, y: usize) -> [f32; 8] {
        [
            self.at(x, y, -1, -1),
            self.at(x, y, 0, -1),
            self.at(x, y, 1, -1),
            self.at(x, y, -1, 0),
            self.at(x, y, 1, 0),
            self.at(x, y, -1, 1),
            self.at(x, y, 0, 1),
            self.at(x, y, 1, 1),
        ]
    }

    fn ring(&self, x: usize, y: usize) -> [f32; 16] {
        let mut r = [0.0; 16];
        let mut k = 0;
        for d in -2..=2isize {
            r[k] = self.at(x, y, d, -2);
            r[k + 1] = self.at(x, y, d, 2);
            k += 2;
        }
        for d in -1..=1isize {
            r[k] = self.at(x, y, -2, d);
            r[k + 1] = self.at(x, y, 2, d);
            k += 2;
        }
        r
    }
}

/// Robust noise σ of a frame: MAD of horizontal differences / √2.
pub fn noise_sigma(image: &Image) -> f64 {
    let (ny, nx) = image.dim();
    let mut d = Vec::with_capacity((ny / 4 + 1) * nx);
    for y in (0..ny).step_by(8) {
        let row = image.row(y);
        for x in 1..nx {
            let v = row[x] - row[x - 1];
            if v.is_finite() {
                d.push(v.abs());
            }
        }
    }
    median(&mut d).map_or(0.0, |m| 1.4826 * m / std::f64::consts::SQRT_2)
}

/// The per-frame test on pixel (x, y) of a padded image.
fn is_hot(p: &Padded, x: usize, y: usize, sigma: f64, prm: &HotPixelParams) -> bool {
    let v = p.at(x, y, 0, 0);
    if !v.is_finite() {
        return true;
    }
    let mut nb = p.neighbours(x, y);
    if nb.iter().any(|&n| n >= v || n.is_nan()) {
        return false;
    }
    // med8 ≥ min8, so v − min8 > kσ is necessary: a cheap reject for noise.
    let min8 = nb.iter().copied().fold(f32::INFINITY, f32::min) as f64;
    if v as f64 - min8 <= prm.k_sigma * sigma {
        return false;
    }
    let med8 = median(&mut nb).unwrap_or(v as f64);
    let v = v as f64;
    if v - med8 <= prm.k_sigma * sigma {
        return false;
    }
    let mut ring = p.ring(x, y);
    let bg = median(&mut ring).unwrap_or(med8);
    let e = v - bg;
    let m = med8 - bg;
    m < (prm.neighbour_fraction * e).max(prm.neighbour_sigmas * sigma)
}

/// Replace the flagged pixels by the median of their unflagged neighbours.
fn replace(image: &mut Image, flagged: &BTreeSet<(usize, usize)>) {
    let (ny, nx) = image.dim();
    let mut values = Vec::with_capacity(flagged.len());
    for &(y, x) in flagged {
        let mut good = Vec::with_capacity(8);
        let mut all = Vec::with_capacity(8);
        for dy in -1..=1isize {
            for dx in -1..=1isize {
                if dx == 0 && dy == 0 {
                    continue;
                }
                let yy = mirror(y as isize + dy, ny);
                let xx = mirror(x as isize + dx, nx);
                if yy == y && xx == x {
                    continue;
                }
                let v = image[[yy, xx]];
                if !v.is_finite() {
                    continue;
                }
                all.push(v);
                if !flagged.contains(&(yy, xx)) {
                    good.push(v);
                }
            }
        }
        let v = median(&mut good)
            .or_else(|| median(&mut all))
            .unwrap_or(0.0);
        values.push(v as f32);
    }
    for (&(y, x), v) in flagged.iter().zip(values) {
        image[[y, x]] = v;
    }
}

/// Pixels failing the per-frame test, as (row, col), with the noise σ used
/// and the padded image.
fn frame_outliers(image: &Image, prm: &HotPixelParams) -> (BTreeSet<(usize, usize)>, f64, Padded) {
    let (ny, nx) = image.dim();
    let sigma = noise_sigma(image);
    let p = Padded::new(image);
    let mut out = BTreeSet::new();
    // A branch-free screen the compiler vectorises: strictly above all 8
    // neighbours and more than kσ above their minimum (necessary, as
    // med8 ≥ min8; slightly loosened against rounding), or not finite.
    let ks = (prm.k_sigma * sigma * 0.999) as f32;
    let mut mask = vec![false; nx];
    for y in 0..ny {
        let m = (y + PAD) * p.w + PAD;
        let (u, d) = (m - p.w, m + p.w);
        let row = &p.data[m - 1..m + nx + 1];
        let up = &p.data[u - 1..u + nx + 1];
        let dn = &p.data[d - 1..d + nx + 1];
        let mut any = false;
        for (x, hit) in mask.iter_mut().enumerate() {
            let v = row[x + 1];
            let nb = [
                row[x],
                row[x + 2],
                up[x],
                up[x + 1],
                up[x + 2],
                dn[x],
                dn[x + 1],
                dn[x + 2],
            ];
            let mx = nb
                .iter()
                .fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
            let mn = nb
                .iter()
                .fold(f32::INFINITY, |a, &b| if b < a { b } else { a });
            *hit = ((v > mx) & (v - mn > ks)) | !v.is_finite();
            any |= *hit;
        }
        if !any {
            continue;
        }
        for (x, &hit) in mask.iter().enumerate() {
            if hit && (!row[x + 1].is_finite() || is_hot(&p, x, y, sigma, prm)) {
                out.insert((y, x));
            }
        }
    }
    (out, sigma, p)
}

/// Second pass: neighbours of corrected pixels, retested on the corrected
/// image (a hot pixel next to a hotter one is not above all its neighbours
/// until that one is gone).
fn second_pass(
    p: &Padded,
    (ny, nx): (usize, usize),
    flagged: &BTreeSet<(usize, usize)>,
    sigma: f64,
    prm: &HotPixelParams,
) -> BTreeSet<(usize, usize)> {
    let mut more = BTreeSet::new();
    for &(y, x) in flagged {
        for dy in -1..=1isize {
            for dx in -1..=1isize {
                let (yy, xx) = (y as isize + dy, x as isize + dx);
                if yy < 0 || xx < 0 || yy >= ny as isize || xx >= nx as isize {
                    continue;
                }
                let (yy, xx) = (yy as usize, xx as usize);
                if !flagged.contains(&(yy, xx)) && is_hot(p, xx, yy, sigma, prm) {
                    more.insert((yy, xx));
                }
            }
        }
    }
    more
}

fn to_xy(set: &BTreeSet<(usize, usize)>) -> Vec<(usize, usize)> {
    set.iter().map(|&(y, x)| (x, y)).collect()
}

/// Correct one frame with the per-frame test only; returns the corrected
/// pixels as `(x, y)`, sorted by row then column.
pub fn correct_frame(
    image: &mut Image,
    prm: &HotPixelParams,
) -> Result<Vec<(usize, usize)>, DetectError> {
    prm.validate()?;
    let (flagged, _) = correct_set(image, prm, &BTreeSet::new());
    Ok(to_xy(&flagged))
}

/// Flag, replace, second pass, replace; `extra` pixels are replaced too.
fn correct_set(
    image: &mut Image,
    prm: &HotPixelParams,
    extra: &BTreeSet<(usize, usize)>,
) -> (PixSet, PixSet) {
    if image.is_empty() {
        return (BTreeSet::new(), BTreeSet::new());
    }
    let (found, sigma, mut padded) = frame_outliers(image, prm);
    let mut flagged: BTreeSet<(usize, usize)> = found.union(extra).copied().collect();
    replace(image, &flagged);
    // The second pass sees the corrected image: patch the padded copy.
    let dim = image.dim();
    for &(y, x) in &flagged {
        padded.set(y, x, dim.0, dim.1, image[[y, x]]);
    }
    let more = second_pass(&padded, dim, &flagged, sigma, prm);
    let mut detected = found;
    if !more.is_empty() {
        replace(image, &more);
        detected.extend(more.iter().copied());
        flagged.extend(more);
    }
    (flagged, detected)
}

/// A hot-pixel corrector that learns a static map over the frames it sees.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HotPixels {
    pub params: HotPixelParams,
    shape: Option<(usize, usize)>,
    frames: u32,
    /// Per-pixel count of frames the test flagged it in, keyed (row, col).
    counts: HashMap<(usize, usize), u32>,
    /// Pixels replaced in every frame, (row, col).
    static_map: BTreeSet<(usize, usize)>,
}

impl HotPixels {
    /// A corrector with an empty static map.
    pub fn new(params: HotPixelParams) -> Result<Self, DetectError> {
        params.validate()?;
        Ok(Self {
            params,
            shape: None,
            frames: 0,
            counts: HashMap::new(),
            static_map: BTreeSet::new(),
        })
    }

    /// Correct `image` in place and learn from it. Returns every replaced
    /// pixel as `(x, y)`, sorted by row then column. A frame of another size
    /// than the previous ones restarts the learning.
    pub fn correct(&mut self, image: &mut Image) -> Result<Vec<(usize, usize)>, DetectError> {
        let dim = image.dim();
        if self.shape != Some(dim) {
            self.shape = Some(dim);
            self.frames = 0;
            self.counts.clear();
            self.static_map.clear();
        }
        let (flagged, detected) = correct_set(image, &self.params, &self.static_map);
        self.frames += 1;
        for &px in &detected {
            *self.counts.entry(px).or_insert(0) += 1;
        }
        if self.frames >= self.params.learn_frames {
            let need = self.params.static_fraction * self.frames as f64;
            for (&px, &c) in &self.counts {
                if c as f64 >= need {
                    self.static_map.insert(px);
                }
            }
        }
        Ok(to_xy(&flagged))
    }

    /// Replace only the learned static map and any non-finite pixel, with
    /// no per-frame search and no learning: the cheap correction for frames
    /// where only a few tracked windows matter (the closed loop). Returns the
    /// replaced pixels as `(x, y)`.
    pub fn correct_static(&self, image: &mut Image) -> Vec<(usize, usize)> {
        let mut set: PixSet = if self.shape == Some(image.dim()) {
            self.static_map.clone()
        } else {
            BTreeSet::new()
        };
        // Most frames have no blank pixel: one pass that vectorizes says so.
        let all_finite = match image.as_slice() {
            Some(px) => px.iter().fold(true, |ok, v| ok & v.is_finite()),
            None => image.iter().all(|v| v.is_finite()),
        };
        if !all_finite {
            for ((y, x), v) in image.indexed_iter() {
                if !v.is_finite() {
                    set.insert((y, x));
                }
            }
        }
        if !set.is_empty() {
            replace(image, &set);
        }
        to_xy(&set)
    }

    /// The learned static map, as `(x, y)`.
    pub fn static_map(&self) -> Vec<(usize, usize)> {
        to_xy(&self.static_map)
    }

    /// Frames seen since the last reset.
    pub fn frames(&self) -> u32 {
        self.frames
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_101() {
        let got: Vec<usize> = (-3..7).map(|i| mirror(i, 4)).collect();
        assert_eq!(got, vec![3, 2, 1, 0, 1, 2, 3, 2, 1, 0]);
    }

    #[test]
    fn patching_the_padded_copy_equals_padding_the_patched_image() {
        for (ny, nx) in [(1, 1), (1, 4), (2, 3), (3, 2), (5, 7), (8, 8)] {
            let mut img = Image::from_shape_fn((ny, nx), |(y, x)| (y * 31 + x * 7) as f32);
            let mut p = Padded::new(&img);
            for (y, x) in [
                (0, 0),
                (ny - 1, nx - 1),
                (ny / 2, 0),
                (0, nx / 2),
                (ny - 1, 0),
            ] {
                let v = -1.0 - (y * nx + x) as f32;
                img[[y, x]] = v;
                p.set(y, x, ny, nx, v);
            }
            assert_eq!(p.data, Padded::new(&img).data, "{ny}×{nx}");
        }
    }

    #[test]
    fn corner_hot_pixel_and_nan_are_fixed() {
        let mut img = Image::from_elem((16, 16), 100.0);
        // A gentle deterministic texture as noise.
        for ((y, x), v) in img.indexed_iter_mut() {
            *v += ((x * 7 + y * 13) % 5) as f32;
        }
        img[[0, 0]] = 5000.0;
        img[[8, 15]] = f32::NAN;
        let got = correct_frame(&mut img, &HotPixelParams::default()).unwrap();
        assert_eq!(got, vec![(0, 0), (15, 8)]);
        assert!(img[[0, 0]] < 110.0 && img[[8, 15]].is_finite());
    }
}
