//! Laplacian-of-Gaussian blob finding, equal to scikit-image 0.26
//! `skimage.feature.blob_log` for the same parameters (paper §2.1).
//!
//! The scale space is built the way scipy's `gaussian_laplace` builds it, so
//! the responses are the same numbers, not just similar ones:
//!
//! - σ list in single precision (skimage works in the image's float32):
//!   `linspace(min, max, n)` or `logspace(log10 min, log10 max, n)`, both
//!   endpoints included.
//! - response `−σ²·∇²G∗I` = −σ²·(A + B), A = 2nd-derivative kernel along
//!   rows (axis 0) then Gaussian along columns, B = Gaussian along rows then
//!   2nd-derivative along columns. Kernels of radius `int(4σ + 0.5)`:
//!   `g = exp(−x²/2σ²)` normalised to sum 1 and `g₂ = (x²/σ⁴ − 1/σ²)·g`, in
//!   double precision. Each 1-D pass accumulates in double exactly as
//!   scipy's `correlate1d` does for a symmetric kernel
//!   (`w₀x₀ + Σ_{k=r..1} w_k (x₋ₖ + x₊ₖ)`, outermost tap first) with the
//!   'reflect' border (d c b a | a b c d), and rounds to float32 between
//!   passes, as scipy stores each pass in the float32 output.
//! - peaks: voxels equal to the 3×3×3 maximum ('nearest' edges, so the
//!   image border and the first and last σ can hold peaks), strictly above
//!   the threshold, sorted by descending response (stable, ties in C order of
//!   the (row, col, σ) cube); a constant cube has none.
//! - except on plateaus: where the image is constant over a voxel's whole
//!   kernel window its response is taken as the exact LoG of a constant,
//!   zero, not scipy's residue of truncated kernels (module `flat`); a
//!   constant image has no blobs. A frame with noise never has such a
//!   window, so this changes nothing there.
//! - pruning: for each pair closer than 2·√2·σ_max, the overlap of the two
//!   discs of radius √2σ (a fraction of the smaller disc, with the larger
//!   radius normalised to 1, in skimage's mixed float32/float64 arithmetic);
//!   above `overlap` the smaller σ goes, on equal σ the first of the pair.
//!
//! One deliberate difference: skimage visits the overlapping pairs in the
//! order of a Python set, we visit them in lexicographic (i, j) order. The
//! two agree unless three or more blobs overlap in a chain.
//!
//! Speed without giving up exactness: [`blob_log`] builds the scale space
//! in single precision (twice the SIMD lanes, fused multiply-add where the
//! CPU has it), with a proven bound on its distance from the exact values
//! ([`fast_tolerance`], from the rounding-error bound of the passes). A voxel
//! is settled by the fast values only when its margins over the threshold
//! and over all 26 neighbours exceed that bound; the rest, and the response
//! of every peak (it decides the order), are recomputed exactly in scipy's
//! arithmetic. [`blob_log_exact`] does everything exactly; the tests check
//! the two agree. On CPUs with AVX-512 the single-precision cube comes from
//! the `fastspace` module: the rows are split over the cores (on the
//! persistent helpers of `core::forkjoin`), each core screens and settles
//! its own rows, and 16 × 16 tiles whose response is bounded below the
//! threshold (by three tolerances) from their vertical passes alone are
//! never finished: on sky-dominated frames that is two thirds of the cube
//! at 30 ADU. Elsewhere, and for the exact
//! cube, the scales are split over the cores (the same helpers); each
//! pass runs row by row over column blocks whose accumulators stay in
//! registers, compiled for the baseline and, on x86-64, for AVX2 and
//! AVX-512, chosen at run time. Vectorising element-wise double arithmetic
//! (without fusing) changes no rounding, so every exact path gives the same
//! bits.

use super::kernels::{Kernels, reflect};
use serde::{Deserialize, Serialize};

use super::{DetectError, check_image};
use crate::frame::Image;

/// Largest accepted σ, pixels (kernels of radius 4σ beyond it make no sense
/// on a camera frame and would only exhaust memory).
pub const MAX_SIGMA: f64 = 1000.0;
/// Largest accepted number of scales.
pub const MAX_SCALES: usize = 1000;

/// Parameters of [`blob_log`], named as in scikit-image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogParams {
    /// Smallest Gaussian σ, pixels (> 0).
    pub min_sigma: f64,
    /// Largest Gaussian σ, pixels (≥ `min_sigma`).
    pub max_sigma: f64,
    /// Number of scales (≥ 1).
    pub num_sigma: usize,
    /// Absolute threshold on the scale-normalised response, ADU (≥ 0).
    pub threshold: f64,
    /// Optional relative threshold: the effective threshold is
    /// `max(threshold, threshold_rel · max response)`; in [0, 1].
    pub threshold_rel: Option<f64>,
    /// Overlap fraction above which the smaller blob is dropped, in [0, 1].
    pub overlap: f64,
    /// Logarithmically spaced σ instead of linear.
    pub log_scale: bool,
}

impl Default for LogParams {
    /// Defaults for the default scene (σ 1–6 px, 10 scales, 30 ADU).
    fn default() -> Self {
        Self {
            min_sigma: 1.0,
            max_sigma: 6.0,
            num_sigma: 10,
            threshold: 30.0,
            threshold_rel: None,
            overlap: 0.5,
            log_scale: false,
        }
    }
}

impl LogParams {
    /// Check every field; the error names the parameter and the bad value.
    pub fn validate(&self) -> Result<(), DetectError> {
        let positive = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(DetectError::param(
                    name,
                    v,
                    "expected a finite σ > 0 pixels",
                ))
            }
        };
        positive("min_sigma", self.min_sigma)?;
        positive("max_sigma", self.max_sigma)?;
        if self.max_sigma > MAX_SIGMA {
            return Err(DetectError::param(
                "max_sigma",
                self.max_sigma,
                format!("expected σ ≤ {MAX_SIGMA} pixels"),
            ));
        }
        if self.min_sigma > self.max_sigma {
            return Err(DetectError::param(
                "min_sigma",
                self.min_sigma,
                format!("must not exceed max_sigma ({})", self.max_sigma),
            ));
        }
        if self.num_sigma == 0 || self.num_sigma > MAX_SCALES {
            return Err(DetectError::param(
                "num_sigma",
                self.num_sigma,
                format!("expected 1 to {MAX_SCALES} scales"),
            ));
        }
        if !(self.threshold.is_finite() && self.threshold >= 0.0) {
            return Err(DetectError::param(
                "threshold",
                self.threshold,
                "expected a finite value ≥ 0",
            ));
        }
        if let Some(rel) = self.threshold_rel
            && !((0.0..=1.0).contains(&rel))
        {
            return Err(DetectError::param(
                "threshold_rel",
                rel,
                "expected a fraction in [0, 1]",
            ));
        }
        if !((0.0..=1.0).contains(&self.overlap)) {
            return Err(DetectError::param(
                "overlap",
                self.overlap,
                "expected a fraction in [0, 1]",
            ));
        }
        Ok(())
    }

    /// The σ list exactly as skimage computes it for a float32 image.
    pub fn sigmas(&self) -> Vec<f32> {
        let n = self.num_sigma;
        let (lo, hi) = if self.log_scale {
            (
                (self.min_sigma as f32).log10(),
                (self.max_sigma as f32).log10(),
            )
        } else {
            (self.min_sigma as f32, self.max_sigma as f32)
        };
        let lin = linspace_f32(lo, hi, n);
        if self.log_scale {
            lin.into_iter().map(|e| 10f32.powf(e)).collect()
        } else {
            lin
        }
    }
}

/// numpy's `linspace` in float32: `i·step + start`, the last value `stop`.
fn linspace_f32(start: f32, stop: f32, n: usize) -> Vec<f32> {
    if n == 1 {
        return vec![start];
    }
    let step = (stop - start) / (n - 1) as f32;
    let mut v: Vec<f32> = (0..n).map(|i| i as f32 * step + start).collect();
    v[n - 1] = stop;
    v
}

/// One `blob_log` detection: the integer peak and its scale.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogPeak {
    /// Row (y) of the peak voxel.
    pub row: usize,
    /// Column (x) of the peak voxel.
    pub col: usize,
    /// σ of the peak's scale, pixels (float32 as skimage reports it).
    pub sigma: f32,
    /// Scale-normalised response `−σ²∇²G∗I` at the peak, ADU.
    pub response: f32,
}

/// Accumulator types of the 1-D passes: `f64` reproduces scipy exactly,
/// `f32` is the fast path (twice the lanes), whose error [`fast_tolerance`]
/// bounds.
pub(crate) trait Lane:
    Copy + Default + Send + Sync + std::ops::Add<Output = Self> + std::ops::Mul<Output = Self>
{
    /// The single-precision fast path (may use fused multiply-add).
    const FAST: bool;
    fn from_f32(v: f32) -> Self;
    fn from_f64(v: f64) -> Self;
    fn to_f32(self) -> f32;
    /// `self + a·b`, fused when `FUSED` (only ever for the fast path, in
    /// code compiled with the FMA feature).
    #[inline(always)]
    fn madd<const FUSED: bool>(self, a: Self, b: Self) -> Self {
        self + a * b
    }
}

impl Lane for f64 {
    const FAST: bool = false;
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v as f64
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self as f32
    }
}

impl Lane for f32 {
    const FAST: bool = true;
    #[inline(always)]
    fn madd<const FUSED: bool>(self, a: Self, b: Self) -> Self {
        if FUSED {
            a.mul_add(b, self)
        } else {
            self + a * b
        }
    }
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
}

/// Kernel weights in the accumulator type.
struct Weights<T> {
    r: usize,
    g0: Vec<T>,
    g2: Vec<T>,
}

impl<T: Lane> Weights<T> {
    fn new(k: &Kernels) -> Self {
        Self {
            r: k.r,
            g0: k.g0.iter().map(|&w| T::from_f64(w)).collect(),
            g2: k.g2.iter().map(|&w| T::from_f64(w)).collect(),
        }
    }
}

/// Scratch buffers for one thread's scales.
struct Scratch<T> {
    /// One row of the vertical passes: order-0 and order-2 along the
    /// columns (float32, as scipy stores them).
    v0: Vec<f32>,
    v2: Vec<f32>,
    pad0: Vec<T>,
    pad2: Vec<T>,
}

impl<T: Lane> Scratch<T> {
    fn new(nx: usize) -> Self {
        Self {
            v0: vec![0.0; nx],
            v2: vec![0.0; nx],
            pad0: Vec::new(),
            pad2: Vec::new(),
        }
    }
}

/// One plane of the scale space: `−σ²∇²G∗I` for one σ, row-major.
fn scale_plane<T: Lane>(
    img: &[f32],
    nx: usize,
    ny: usize,
    sigma: f32,
    s: &mut Scratch<T>,
) -> Vec<f32> {
    let k = Kernels::new(sigma);
    let w = Weights::<T>::new(&k);
    let mut out = vec![0.0f32; nx * ny];
    let s2 = sigma * sigma;
    let r = k.r;
    s.pad0.resize(nx + 2 * r, T::default());
    s.pad2.resize(nx + 2 * r, T::default());
    // Row by row: the vertical passes of row y, then its horizontal
    // passes, so the intermediate rows stay in the L1 cache.
    for y in 0..ny {
        simd::vertical(img, nx, ny, y, &w, &mut s.v0, &mut s.v2);
        let row0 = &s.v0[..nx];
        let row2 = &s.v2[..nx];
        for (p0, &v) in s.pad0[r..r + nx].iter_mut().zip(row0) {
            *p0 = T::from_f32(v);
        }
        for (p2, &v) in s.pad2[r..r + nx].iter_mut().zip(row2) {
            *p2 = T::from_f32(v);
        }
        for j in (0..r).chain(r + nx..nx + 2 * r) {
            let src = reflect(j as isize - r as isize, nx);
            s.pad0[j] = T::from_f32(row0[src]);
            s.pad2[j] = T::from_f32(row2[src]);
        }
        simd::horizontal_row(&s.pad2, &s.pad0, &w, s2, &mut out[y * nx..(y + 1) * nx]);
    }
    out
}

/// The inner loops, written once and compiled for the baseline and (on
/// x86-64) AVX2 and AVX-512. Columns are processed in blocks of `L` whose
/// accumulators stay in registers over all the taps; the leftover columns
/// run the same operations one at a time. The double-precision (exact)
/// path never fuses a multiply-add: it must round exactly like scipy's; the
/// single-precision screen may.
mod simd {
    use super::{Lane, Weights, reflect};

    /// Columns per register block.
    const L: usize = 32;

    #[inline(always)]
    fn vertical_body<T: Lane, const F: bool>(
        img: &[f32],
        nx: usize,
        ny: usize,
        y: usize,
        k: &Weights<T>,
        v0: &mut [f32],
        v2: &mut [f32],
    ) {
        let r = k.r;
        let (w00, w20) = (k.g0[0], k.g2[0]);
        // Row offsets of the taps (outermost first).
        let mut taps: Vec<(usize, usize, T, T)> = Vec::with_capacity(r);
        {
            for j in (1..=r).rev() {
                let ya = reflect(y as isize - j as isize, ny);
                let yb = reflect(y as isize + j as isize, ny);
                taps.push((ya * nx, yb * nx, k.g0[j], k.g2[j]));
            }
            let row = &img[y * nx..(y + 1) * nx];
            let o0 = &mut v0[..nx];
            let o2 = &mut v2[..nx];
            let mut x = 0;
            while x + L <= nx {
                let mut a0 = [T::default(); L];
                let mut a2 = [T::default(); L];
                let c = &row[x..x + L];
                for l in 0..L {
                    a0[l] = T::from_f32(c[l]) * w00;
                    a2[l] = T::from_f32(c[l]) * w20;
                }
                for &(oa, ob, c0, c2) in &taps {
                    let pa = &img[oa + x..oa + x + L];
                    let pb = &img[ob + x..ob + x + L];
                    for l in 0..L {
                        let sum = T::from_f32(pa[l]) + T::from_f32(pb[l]);
                        a0[l] = a0[l].madd::<F>(sum, c0);
                        a2[l] = a2[l].madd::<F>(sum, c2);
                    }
                }
                for l in 0..L {
                    o0[x + l] = a0[l].to_f32();
                    o2[x + l] = a2[l].to_f32();
                }
                x += L;
            }
            for x in x..nx {
                let mut a0 = T::from_f32(row[x]) * w00;
                let mut a2 = T::from_f32(row[x]) * w20;
                for &(oa, ob, c0, c2) in &taps {
                    let sum = T::from_f32(img[oa + x]) + T::from_f32(img[ob + x]);
                    a0 = a0 + sum * c0;
                    a2 = a2 + sum * c2;
                }
                o0[x] = a0.to_f32();
                o2[x] = a2.to_f32();
            }
        }
    }

    /// One output row: A = g0 along the row of the order-2 vertical pass,
    /// B = g2 along the row of the order-0 vertical pass, then
    /// `(−(A + B))·σ²` in float32.
    #[inline(always)]
    fn horizontal_body<T: Lane, const F: bool>(
        pad_a: &[T],
        pad_b: &[T],
        k: &Weights<T>,
        s2: f32,
        out: &mut [f32],
    ) {
        let r = k.r;
        let nx = out.len();
        let (wa0, wb0) = (k.g0[0], k.g2[0]);
        let mut x = 0;
        while x + L <= nx {
            let mut aa = [T::default(); L];
            let mut ab = [T::default(); L];
            let ca = &pad_a[x + r..x + r + L];
            let cb = &pad_b[x + r..x + r + L];
            for l in 0..L {
                aa[l] = ca[l] * wa0;
                ab[l] = cb[l] * wb0;
            }
            // One bounds check per block, none per tap.
            let wa_ = &pad_a[x..x + 2 * r + L];
            let wb_ = &pad_b[x..x + 2 * r + L];
            for (j, (&wa, &wb)) in k.g0.iter().zip(&k.g2).enumerate().skip(1).rev() {
                let la = &wa_[r - j..r - j + L];
                let ra = &wa_[r + j..r + j + L];
                let lb = &wb_[r - j..r - j + L];
                let rb = &wb_[r + j..r + j + L];
                for l in 0..L {
                    aa[l] = aa[l].madd::<F>(la[l] + ra[l], wa);
                    ab[l] = ab[l].madd::<F>(lb[l] + rb[l], wb);
                }
            }
            for l in 0..L {
                let lap = aa[l].to_f32() + ab[l].to_f32();
                out[x + l] = -lap * s2;
            }
            x += L;
        }
        for x in x..nx {
            let mut aa = pad_a[x + r] * wa0;
            let mut ab = pad_b[x + r] * wb0;
            for j in (1..=r).rev() {
                aa = aa + (pad_a[x + r - j] + pad_a[x + r + j]) * k.g0[j];
                ab = ab + (pad_b[x + r - j] + pad_b[x + r + j]) * k.g2[j];
            }
            let lap = aa.to_f32() + ab.to_f32();
            out[x] = -lap * s2;
        }
    }

    #[inline(always)]
    fn any_above_body(row: &[f32], floor: f32) -> bool {
        // A branch-free u32 count vectorises; `any` would not.
        row.iter().fold(0u32, |a, &v| a + (v > floor) as u32) != 0
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn any_above_avx512(row: &[f32], floor: f32) -> bool {
        any_above_body(row, floor)
    }

    /// Whether any value of `row` exceeds `floor`.
    pub(super) fn any_above(row: &[f32], floor: f32) -> bool {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: as in `vertical`.
            return unsafe { any_above_avx512(row, floor) };
        }
        any_above_body(row, floor)
    }

    /// Which compiled variant the CPU can run.
    #[derive(Clone, Copy, PartialEq)]
    enum Isa {
        Base,
        #[cfg(target_arch = "x86_64")]
        Avx2,
        #[cfg(target_arch = "x86_64")]
        Avx2Fma,
        #[cfg(target_arch = "x86_64")]
        Avx512,
        #[cfg(target_arch = "x86_64")]
        Avx512Fma,
    }

    /// The best variant for accumulator type `T`: fused multiply-add only
    /// for the fast path.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    fn isa<T: Lane>() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            let fma = T::FAST && std::is_x86_feature_detected!("fma");
            if std::is_x86_feature_detected!("avx512f") {
                return if fma { Isa::Avx512Fma } else { Isa::Avx512 };
            }
            if std::is_x86_feature_detected!("avx2") {
                return if fma { Isa::Avx2Fma } else { Isa::Avx2 };
            }
        }
        Isa::Base
    }

    /// `pub(super) fn NAME<T: Lane>(ARGS)`: BODY compiled for AVX-512 and
    /// AVX2, each with and without fused multiply-add, and for the
    /// baseline, run in the best variant the CPU has for `T` (see [`isa`]).
    macro_rules! multiversioned {
        ($(#[$doc:meta])* fn $name:ident = $body:ident($($arg:ident: $ty:ty),* $(,)?)) => {
            $(#[$doc])*
            pub(super) fn $name<T: Lane>($($arg: $ty),*) {
                #[cfg(target_arch = "x86_64")]
                {
                    #[target_feature(enable = "avx512f,fma")]
                    fn avx512_fma<T: Lane>($($arg: $ty),*) {
                        $body::<T, true>($($arg),*)
                    }
                    #[target_feature(enable = "avx512f")]
                    fn avx512<T: Lane>($($arg: $ty),*) {
                        $body::<T, false>($($arg),*)
                    }
                    #[target_feature(enable = "avx2,fma")]
                    fn avx2_fma<T: Lane>($($arg: $ty),*) {
                        $body::<T, true>($($arg),*)
                    }
                    #[target_feature(enable = "avx2")]
                    fn avx2<T: Lane>($($arg: $ty),*) {
                        $body::<T, false>($($arg),*)
                    }
                    // SAFETY: the CPU supports the features (checked by
                    // `isa`); the variants are plain safe Rust compiled with
                    // them enabled.
                    match isa::<T>() {
                        Isa::Avx512Fma => return unsafe { avx512_fma::<T>($($arg),*) },
                        Isa::Avx512 => return unsafe { avx512::<T>($($arg),*) },
                        Isa::Avx2Fma => return unsafe { avx2_fma::<T>($($arg),*) },
                        Isa::Avx2 => return unsafe { avx2::<T>($($arg),*) },
                        Isa::Base => {}
                    }
                }
                $body::<T, false>($($arg),*)
            }
        };
    }

    multiversioned!(
        /// Both vertical passes of row `y` (see `vertical_body`).
        fn vertical = vertical_body(
            img: &[f32],
            nx: usize,
            ny: usize,
            y: usize,
            k: &Weights<T>,
            v0: &mut [f32],
            v2: &mut [f32],
        )
    );

    multiversioned!(
        /// Both horizontal passes of one row and `−σ²(A + B)` (see
        /// `horizontal_body`).
        fn horizontal_row = horizontal_body(
            pad_a: &[T],
            pad_b: &[T],
            k: &Weights<T>,
            s2: f32,
            out: &mut [f32],
        )
    );
}

/// The scale space, exactly as scipy computes it: one row-major plane per σ.
pub fn scale_space(image: &Image, sigmas: &[f32]) -> Vec<Vec<f32>> {
    scale_space_with::<f64>(image, sigmas)
}

/// The scale space with single-precision accumulation (within
/// [`fast_tolerance`] of [`scale_space`]).
pub fn scale_space_fast(image: &Image, sigmas: &[f32]) -> Vec<Vec<f32>> {
    scale_space_screened(image, sigmas, f32::NEG_INFINITY)
}

/// [`scale_space_fast`], except that 16 × 16 tiles of a plane whose
/// single-precision response is bounded below `below` (from the vertical
/// passes alone) are not computed and hold −∞. This is what [`blob_log`]
/// runs, with `below` three tolerances under the threshold; on CPUs
/// without AVX-512 every tile is computed.
pub fn scale_space_screened(image: &Image, sigmas: &[f32], below: f32) -> Vec<Vec<f32>> {
    let (ny, nx) = image.dim();
    if !super::fastspace::supported() || nx == 0 || ny == 0 {
        return scale_space_with::<f32>(image, sigmas);
    }
    let pixels = super::row_major(image);
    let img: &[f32] = &pixels;
    let kernels: Vec<Kernels> = sigmas.iter().map(|&s| Kernels::new(s)).collect();
    let job = super::fastspace::Job {
        img,
        nx,
        ny,
        sigmas,
        kernels: &kernels,
        threads: workers(nx, ny, sigmas),
        skip_below: below,
        floor: f32::INFINITY,
    };
    let parts = super::fastspace::with_parts(&job, |p| {
        (0..p.ns)
            .map(|s| {
                (p.lo..p.hi)
                    .flat_map(|y| p.row(s, y).iter().copied())
                    .collect::<Vec<f32>>()
            })
            .collect::<Vec<_>>()
    });
    (0..sigmas.len())
        .map(|s| parts.iter().flat_map(|p| p[s].iter().copied()).collect())
        .collect()
}

/// Threads worth using for a scale space: all cores once the work (taps ×
/// pixels) dwarfs a thread start.
fn workers(nx: usize, ny: usize, sigmas: &[f32]) -> usize {
    let taps: usize = sigmas
        .iter()
        .map(|&s| (4.0 * s as f64 + 0.5) as usize + 1)
        .sum();
    // Asking the system costs ~10 µs (it reads the cgroup limits): once.
    static CORES: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    if taps * nx * ny < 2_000_000 {
        1
    } else {
        *CORES.get_or_init(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
    }
}

fn scale_space_with<T: Lane>(image: &Image, sigmas: &[f32]) -> Vec<Vec<f32>> {
    let (ny, nx) = image.dim();
    let pixels = super::row_major(image);
    let img: &[f32] = &pixels;
    // Cost of a scale ∝ (r + 1); split the scales into balanced groups.
    let cost: Vec<usize> = sigmas
        .iter()
        .map(|&s| (4.0 * s as f64 + 0.5) as usize + 1)
        .collect();
    let total: usize = cost.iter().sum::<usize>() * nx * ny;
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let groups = if total < 2_000_000 {
        1
    } else {
        cores.min(sigmas.len()).max(1)
    };
    let mut assign = vec![0usize; sigmas.len()];
    let mut load = vec![0usize; groups];
    let mut order: Vec<usize> = (0..sigmas.len()).collect();
    order.sort_by(|&a, &b| cost[b].cmp(&cost[a]));
    for i in order {
        let g = (0..groups).min_by_key(|&g| load[g]).unwrap_or(0);
        assign[i] = g;
        load[g] += cost[i];
    }
    let run_group = |g: usize| -> Vec<(usize, Vec<f32>)> {
        let mut scratch = Scratch::<T>::new(nx);
        (0..sigmas.len())
            .filter(|&i| assign[i] == g)
            .map(|i| (i, scale_plane(img, nx, ny, sigmas[i], &mut scratch)))
            .collect()
    };
    let mut planes: Vec<Vec<f32>> = vec![Vec::new(); sigmas.len()];
    // On the helper threads of `core::forkjoin`. A helper only runs the
    // loops above; if one panicked, so would the same work here: its planes
    // are redone on this thread below.
    let results: Vec<Vec<(usize, Vec<f32>)>> = crate::forkjoin::run(groups, run_group)
        .into_iter()
        .map(Option::unwrap_or_default)
        .collect();
    for group in results {
        for (i, plane) in group {
            planes[i] = plane;
        }
    }
    // Any group lost to a panicking worker is recomputed here.
    let mut scratch = Scratch::<T>::new(nx);
    for (i, p) in planes.iter_mut().enumerate() {
        if p.is_empty() {
            *p = scale_plane(img, nx, ny, sigmas[i], &mut scratch);
        }
    }
    planes
}

/// `skimage.feature.blob_log(image, min_sigma, max_sigma, num_sigma,
/// threshold, overlap, log_scale, threshold_rel=…)` on a float image.
///
/// Returns the blobs in skimage's order (descending response) with integer
/// positions and the σ of their scale.
///
/// The scale space is first computed in single precision; every voxel
/// whose peak test or threshold test that precision cannot settle (it is
/// within [`fast_tolerance`] of a neighbour or of the threshold) is
/// recomputed exactly, as are the responses used for sorting. The result is
/// the same as [`blob_log_exact`]'s; with `threshold_rel` (which needs the
/// exact maximum of the cube) the exact path runs directly.
pub fn blob_log(image: &Image, params: &LogParams) -> Result<Vec<LogPeak>, DetectError> {
    params.validate()?;
    check_image(image)?;
    if params.threshold_rel.is_some() {
        return blob_log_exact(image, params);
    }
    let (ny, nx) = image.dim();
    let pixels = super::row_major(image);
    let img: &[f32] = &pixels;
    // The LoG of a constant is zero: no blobs (see `flat`).
    if super::flat::is_constant(img) {
        return Ok(Vec::new());
    }
    let flat = super::flat::Flat::new(img, nx, ny);
    let sigmas = params.sigmas();
    // max |pixel|: on finite floats the order of |v|'s bits is that of |v|
    // (a form that vectorises).
    let m = f32::from_bits(
        img.iter()
            .fold(0u32, |a, v| a.max(v.to_bits() & 0x7fff_ffff)),
    );
    let kernels: Vec<Kernels> = sigmas.iter().map(|&s| Kernels::new(s)).collect();
    let tol = sigmas
        .iter()
        .zip(&kernels)
        .map(|(&s, k)| tolerance_of(k, s, m))
        .fold(0.0f32, f32::max);
    let ctx = Settle {
        img,
        nx,
        ny,
        kernels: &kernels,
        sigmas: &sigmas,
        thr: params.threshold as f32,
        tol,
    };
    // The tolerance grows with the largest |pixel|: a few huge values
    // (1e30 among hundreds of ADU) make it dwarf the threshold, every voxel
    // a candidate to settle in exact arithmetic, one by one. Past that
    // point the exact cube computed once costs less: the same result, at a
    // cost bounded by the image size.
    if tol > 4.0 * ctx.thr.max(1.0) {
        return blob_log_exact(image, params);
    }
    let floor = ctx.thr - tol;
    // The peaks, and whether the cube is within 2·tol of constant.
    let (peaks, near_constant) = if super::fastspace::supported() {
        // Each worker screens and settles its own rows.
        let job = super::fastspace::Job {
            img,
            nx,
            ny,
            sigmas: &sigmas,
            kernels: &kernels,
            threads: workers(nx, ny, &sigmas),
            // A tile proven below thr − tol in exact arithmetic holds no
            // peak and no candidate (see `with_parts`).
            skip_below: ctx.thr - 3.0 * tol,
            floor,
        };
        let parts = super::fastspace::with_parts(&job, |p| {
            let sc = p.screen(2.0 * tol);
            let peaks: Vec<_> = sc
                .candidates
                .into_iter()
                .filter(|&c| !ctx.on_plateau(&flat, c, |s, y, x| p.at(s, y, x)))
                .filter_map(|c| ctx.settle(c, |s, y, x| p.at(s, y, x)))
                .collect();
            let first = (p.lo == 0).then(|| p.at(0, 0, 0));
            (peaks, (sc.min, sc.max), first)
        });
        let first = parts.iter().find_map(|p| p.2).unwrap_or(0.0);
        let (lo, hi) = parts
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), p| {
                (a.min(p.1.0), b.max(p.1.1))
            });
        let peaks: Vec<_> = parts.into_iter().flat_map(|p| p.0).collect();
        // |v − first| ≤ 2·tol for every v: its extremes suffice (the
        // rounded difference is monotone in v).
        (peaks, hi - first <= 2.0 * tol && first - lo <= 2.0 * tol)
    } else {
        let cube = scale_space_with::<f32>(image, &sigmas);
        let at = |s: usize, y: usize, x: usize| cube[s][y * nx + x];
        let peaks: Vec<_> = candidates(&cube, nx, ny, floor, 2.0 * tol)
            .into_iter()
            .filter(|&c| !ctx.on_plateau(&flat, c, at))
            .filter_map(|c| ctx.settle(c, at))
            .collect();
        let first = cube[0][0];
        let constant = !cube
            .iter()
            .any(|p| p.iter().any(|&v| (v - first).abs() > 2.0 * tol));
        (peaks, constant)
    };
    if peaks.is_empty() {
        return Ok(Vec::new());
    }
    // A constant exact cube (no peaks in skimage) is within 2·tol of
    // constant here: settle it exactly.
    if near_constant {
        return blob_log_exact(image, params);
    }
    Ok(finish(peaks, &sigmas, nx, params.overlap as f32))
}

/// What settling a candidate needs: the image, the exact kernels, the
/// threshold and the single-precision tolerance.
struct Settle<'a> {
    img: &'a [f32],
    nx: usize,
    ny: usize,
    kernels: &'a [Kernels],
    sigmas: &'a [f32],
    thr: f32,
    tol: f32,
}

impl Settle<'_> {
    /// Whether a candidate lies on a plateau of the image (its kernel
    /// window constant, see `flat`): its exact response is then zero.
    fn on_plateau(
        &self,
        flat: &super::flat::Flat,
        (y, x, s, v): (usize, usize, usize, f32),
        at: impl Fn(usize, usize, usize) -> f32,
    ) -> bool {
        let tied = (x + 1 < self.nx && at(s, y, x + 1) == v)
            || (x > 0 && at(s, y, x - 1) == v)
            || (y + 1 < self.ny && at(s, y + 1, x) == v)
            || (y > 0 && at(s, y - 1, x) == v);
        flat.is_plateau(y, x, self.kernels[s].r, tied)
    }

    fn exact(&self, s: usize, y0: usize, y1: usize, x0: usize, x1: usize) -> Vec<f32> {
        let sg = self.sigmas[s];
        exact_block(
            self.img,
            self.nx,
            self.ny,
            &self.kernels[s],
            sg * sg,
            (y0, y1),
            (x0, x1),
        )
    }

    /// Decide a candidate voxel (row, col, scale, single-precision value)
    /// from the single-precision cube `at(s, y, x)`: a peak with its exact
    /// response, or `None`. Settled by the fast values when its margins
    /// over the threshold and over all 26 neighbours exceed the tolerance,
    /// else by its exact 3×3×3 neighbourhood.
    fn settle(
        &self,
        (y, x, s, v): (usize, usize, usize, f32),
        at: impl Fn(usize, usize, usize) -> f32,
    ) -> Option<(usize, usize, usize, f32)> {
        let (nx, ny, ns, tol, thr) = (self.nx, self.ny, self.sigmas.len(), self.tol, self.thr);
        let (s_lo, s_hi) = (s.saturating_sub(1), (s + 1).min(ns - 1));
        let (y_lo, y_hi) = (y.saturating_sub(1), (y + 1).min(ny - 1));
        let (x_lo, x_hi) = (x.saturating_sub(1), (x + 1).min(nx - 1));
        let mut nb_max = f32::NEG_INFINITY;
        for ss in s_lo..=s_hi {
            for yy in y_lo..=y_hi {
                for xx in x_lo..=x_hi {
                    if (ss, yy, xx) != (s, y, x) {
                        nb_max = nb_max.max(at(ss, yy, xx));
                    }
                }
            }
        }
        if v > thr + tol && nb_max < v - 2.0 * tol {
            // Settled in single precision; the exact response for sorting.
            let ve = self.exact(s, y, y, x, x)[0];
            return Some((y, x, s, ve));
        }
        // Too close to call: the exact 3×3×3 neighbourhood.
        let w = x_hi - x_lo + 1;
        let centre = self.exact(s, y_lo, y_hi, x_lo, x_hi)[(y - y_lo) * w + (x - x_lo)];
        let mut is_peak = centre > thr;
        for ss in s_lo..=s_hi {
            if !is_peak {
                break;
            }
            is_peak = self
                .exact(ss, y_lo, y_hi, x_lo, x_hi)
                .iter()
                .all(|&n| n <= centre);
        }
        is_peak.then_some((y, x, s, centre))
    }
}

/// Upper bound of |single-precision − exact| scale-space value for one σ
/// when no pixel exceeds `m` in magnitude: the rounding-error bound of the
/// two 1-D passes (γ ≈ (r + 6)·u per pass times the kernels' absolute
/// sums), of the sum A + B and of the σ² product, doubled for margin.
pub fn fast_tolerance(sigma: f32, m: f32) -> f32 {
    tolerance_of(&Kernels::new(sigma), sigma, m)
}

/// [`fast_tolerance`] with σ's kernels at hand.
fn tolerance_of(k: &Kernels, sigma: f32, m: f32) -> f32 {
    let w2: f64 = k.g2[0].abs() + 2.0 * k.g2[1..].iter().map(|v| v.abs()).sum::<f64>();
    let s2 = (sigma * sigma) as f64;
    let u = f32::EPSILON as f64 / 2.0;
    (2.0 * (s2 * w2 + 1.0) * m as f64 * u * (4.0 * k.r as f64 + 40.0)) as f32
}

/// Exact scale-space values (scipy's arithmetic) of one σ on the rows
/// `ys.0..=ys.1` and columns `xs.0..=xs.1`, row-major.
///
/// Each value goes through exactly scipy's operations in scipy's order;
/// the vertical pass runs tap by tap over all the columns it needs (so the
/// columns vectorise, compiled for AVX-512 where the CPU has it: element-
/// wise double arithmetic, never fused, rounds the same in any lane).
pub(crate) fn exact_block(
    img: &[f32],
    nx: usize,
    ny: usize,
    k: &Kernels,
    s2: f32,
    ys: (usize, usize),
    xs: (usize, usize),
) -> Vec<f32> {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F; the function is safe Rust compiled
        // with it.
        return unsafe { exact_block_avx512(img, nx, ny, k, s2, ys, xs) };
    }
    exact_block_body(img, nx, ny, k, s2, ys, xs)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn exact_block_avx512(
    img: &[f32],
    nx: usize,
    ny: usize,
    k: &Kernels,
    s2: f32,
    ys: (usize, usize),
    xs: (usize, usize),
) -> Vec<f32> {
    exact_block_body(img, nx, ny, k, s2, ys, xs)
}

#[inline(always)]
fn exact_block_body(
    img: &[f32],
    nx: usize,
    ny: usize,
    k: &Kernels,
    s2: f32,
    ys: (usize, usize),
    xs: (usize, usize),
) -> Vec<f32> {
    let r = k.r;
    let w = xs.1 - xs.0 + 1;
    let ncol = w + 2 * r;
    let mut out = Vec::with_capacity(w * (ys.1 - ys.0 + 1));
    let mut p0 = vec![0.0f64; ncol];
    let mut p2 = vec![0.0f64; ncol];
    // The columns the vertical pass needs: contiguous away from the border.
    let first = xs.0 as isize - r as isize;
    let contiguous = first >= 0 && xs.1 + r < nx;
    let cols: Vec<usize> = (0..ncol).map(|j| reflect(first + j as isize, nx)).collect();
    let mut ga = vec![0.0f32; ncol];
    let mut gb = vec![0.0f32; ncol];
    for y in ys.0..=ys.1 {
        let row = &img[y * nx..(y + 1) * nx];
        for (j, &xx) in cols.iter().enumerate() {
            let c = row[xx] as f64;
            p0[j] = c * k.g0[0];
            p2[j] = c * k.g2[0];
        }
        // Outermost tap first, as scipy.
        for jj in (1..=r).rev() {
            let ya = reflect(y as isize - jj as isize, ny) * nx;
            let yb = reflect(y as isize + jj as isize, ny) * nx;
            let (ra, rb): (&[f32], &[f32]) = if contiguous {
                let o = first as usize;
                (&img[ya + o..ya + o + ncol], &img[yb + o..yb + o + ncol])
            } else {
                for (j, &xx) in cols.iter().enumerate() {
                    ga[j] = img[ya + xx];
                    gb[j] = img[yb + xx];
                }
                (&ga, &gb)
            };
            let (w0, w2) = (k.g0[jj], k.g2[jj]);
            for (((a0, a2), &va), &vb) in p0.iter_mut().zip(p2.iter_mut()).zip(ra).zip(rb) {
                let sum = va as f64 + vb as f64;
                *a0 += sum * w0;
                *a2 += sum * w2;
            }
        }
        for (a0, a2) in p0.iter_mut().zip(p2.iter_mut()) {
            *a0 = (*a0 as f32) as f64;
            *a2 = (*a2 as f32) as f64;
        }
        for x in 0..w {
            let c = x + r;
            let (mut aa, mut ab) = (p2[c] * k.g0[0], p0[c] * k.g2[0]);
            for jj in (1..=r).rev() {
                aa += (p2[c - jj] + p2[c + jj]) * k.g0[jj];
                ab += (p0[c - jj] + p0[c + jj]) * k.g2[jj];
            }
            let lap = aa as f32 + ab as f32;
            out.push(-lap * s2);
        }
    }
    out
}

/// Voxels that may be peaks: above `floor` and no neighbour above
/// `v + slack` (row, col, scale, single-precision response).
fn candidates(
    cube: &[Vec<f32>],
    nx: usize,
    ny: usize,
    floor: f32,
    slack: f32,
) -> Vec<(usize, usize, usize, f32)> {
    let ns = cube.len();
    let mut out = Vec::new();
    for s in 0..ns {
        let plane = &cube[s];
        let s_lo = s.saturating_sub(1);
        let s_hi = (s + 1).min(ns - 1);
        for y in 0..ny {
            let row = &plane[y * nx..(y + 1) * nx];
            if !simd::any_above(row, floor) {
                continue;
            }
            let y_lo = y.saturating_sub(1);
            let y_hi = (y + 1).min(ny - 1);
            for (x, &v) in row.iter().enumerate() {
                if v <= floor {
                    continue;
                }
                let x_lo = x.saturating_sub(1);
                let x_hi = (x + 1).min(nx - 1);
                let lim = v + slack;
                let ok = cube[s_lo..=s_hi].iter().all(|p| {
                    (y_lo..=y_hi)
                        .all(|yy| p[yy * nx + x_lo..=yy * nx + x_hi].iter().all(|&w| w <= lim))
                });
                if ok {
                    out.push((y, x, s, v));
                }
            }
        }
    }
    out
}

/// Sort (descending response, ties in C order of the (row, col, σ) cube),
/// prune, and package.
fn finish(
    mut peaks: Vec<(usize, usize, usize, f32)>,
    sigmas: &[f32],
    nx: usize,
    overlap: f32,
) -> Vec<LogPeak> {
    let ns = sigmas.len();
    peaks.sort_by(|a, b| {
        b.3.total_cmp(&a.3)
            .then_with(|| ((a.0 * nx + a.1) * ns + a.2).cmp(&((b.0 * nx + b.1) * ns + b.2)))
    });
    let mut blobs: Vec<(f32, f32, f32)> = peaks
        .iter()
        .map(|&(y, x, s, _)| (y as f32, x as f32, sigmas[s]))
        .collect();
    prune(&mut blobs, overlap);
    peaks
        .iter()
        .zip(&blobs)
        .filter(|(_, b)| b.2 > 0.0)
        .map(|(&(y, x, s, v), _)| LogPeak {
            row: y,
            col: x,
            sigma: sigmas[s],
            response: v,
        })
        .collect()
}

/// [`blob_log`] computed entirely in scipy's double-precision arithmetic:
/// the reference the fast path is checked against.
pub fn blob_log_exact(image: &Image, params: &LogParams) -> Result<Vec<LogPeak>, DetectError> {
    params.validate()?;
    check_image(image)?;
    let (ny, nx) = image.dim();
    let pixels = super::row_major(image);
    if super::flat::is_constant(&pixels) {
        return Ok(Vec::new());
    }
    let flat = super::flat::Flat::new(&pixels, nx, ny);
    let sigmas = params.sigmas();
    let cube = scale_space(image, &sigmas);
    let mut thr = params.threshold as f32;
    if let Some(rel) = params.threshold_rel {
        let max = cube
            .iter()
            .flat_map(|p| p.iter())
            .fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        thr = thr.max(rel as f32 * max);
    }
    // The voxels equal to their 3×3×3 neighbourhood maximum ('nearest'
    // edges) and strictly above the threshold: no neighbour above v + 0.
    let mut peaks = candidates(&cube, nx, ny, thr, 0.0);
    // Plateau voxels have a LoG of zero (see `flat`).
    let radii: Vec<usize> = sigmas.iter().map(|&s| Kernels::new(s).r).collect();
    peaks.retain(|&(y, x, s, v)| {
        let p = &cube[s];
        let tied = (x + 1 < nx && p[y * nx + x + 1] == v)
            || (x > 0 && p[y * nx + x - 1] == v)
            || (y + 1 < ny && p[(y + 1) * nx + x] == v)
            || (y > 0 && p[(y - 1) * nx + x] == v);
        !flat.is_plateau(y, x, radii[s], tied)
    });
    if peaks.is_empty() {
        return Ok(Vec::new());
    }
    // skimage: if every voxel equals its neighbourhood maximum (a constant
    // cube) there are no peaks.
    let first = cube[0][0];
    if cube.iter().all(|p| p.iter().all(|&v| v == first)) {
        return Ok(Vec::new());
    }
    Ok(finish(peaks, &sigmas, nx, params.overlap as f32))
}

/// skimage's `_prune_blobs` on (row, col, σ) float32 triples: a dropped
/// blob gets σ = 0.
fn prune(blobs: &mut [(f32, f32, f32)], overlap: f32) {
    let n = blobs.len();
    if n < 2 {
        return;
    }
    let smax = blobs.iter().fold(0.0f32, |m, b| m.max(b.2));
    // distance = 2·σmax·√2 (float32), used as a float64 query radius.
    let dist = ((2.0 * smax) * std::f32::consts::SQRT_2) as f64;
    let mut idx: Vec<usize> = (0..n).collect();
    idx.sort_by(|&a, &b| blobs[a].0.total_cmp(&blobs[b].0));
    let mut pairs = Vec::new();
    for (p, &i) in idx.iter().enumerate() {
        for &j in &idx[p + 1..] {
            let dy = blobs[j].0 as f64 - blobs[i].0 as f64;
            if dy > dist {
                break;
            }
            let dx = blobs[j].1 as f64 - blobs[i].1 as f64;
            if (dy * dy + dx * dx).sqrt() <= dist {
                pairs.push((i.min(j), i.max(j)));
            }
        }
    }
    pairs.sort_unstable();
    for (i, j) in pairs {
        let (b1, b2) = (blobs[i], blobs[j]);
        if blob_overlap(b1, b2) > overlap {
            if b1.2 > b2.2 {
                blobs[j].2 = 0.0;
            } else {
                blobs[i].2 = 0.0;
            }
        }
    }
}

/// A radius in skimage's overlap code: the larger one is the Python int 1,
/// the other a numpy float32; the distinction changes roundings.
#[derive(Clone, Copy)]
enum R {
    One,
    F(f32),
}

impl R {
    fn f32(self) -> f32 {
        match self {
            R::One => 1.0,
            R::F(v) => v,
        }
    }
}

/// skimage's `_blob_overlap` for 2-D blobs, in its arithmetic.
fn blob_overlap(b1: (f32, f32, f32), b2: (f32, f32, f32)) -> f32 {
    let (s1, s2) = (b1.2, b2.2);
    if s1 == 0.0 && s2 == 0.0 {
        return 0.0;
    }
    let (max_sigma, r1, r2) = if s1 > s2 {
        (s1, R::One, R::F(s2 / s1))
    } else {
        (s2, R::F(s1 / s2), R::One)
    };
    let scale = max_sigma * std::f32::consts::SQRT_2;
    let (p1y, p1x) = (b1.0 / scale, b1.1 / scale);
    let (p2y, p2x) = (b2.0 / scale, b2.1 / scale);
    let (dy, dx) = (p2y - p1y, p2x - p1x);
    let d = (0.0f32 + dy * dy + dx * dx).sqrt();
    let (f1, f2) = (r1.f32(), r2.f32());
    if d > f1 + f2 {
        return 0.0;
    }
    if d <= (f1 - f2).abs() {
        return 1.0;
    }
    disk_overlap(d, r1, r2)
}

/// skimage's `_compute_disk_overlap`, mixing float32 (numpy scalars) and
/// float64 (Python floats) as it does.
fn disk_overlap(d: f32, r1: R, r2: R) -> f32 {
    let (f1, f2) = (r1.f32(), r2.f32());
    let ratio1 = ((d * d + f1 * f1 - f2 * f2) / (2.0 * d * f1)).clamp(-1.0, 1.0);
    let acos1 = (ratio1 as f64).acos();
    let ratio2 = ((d * d + f2 * f2 - f1 * f1) / (2.0 * d * f2)).clamp(-1.0, 1.0);
    let acos2 = (ratio2 as f64).acos();
    let a = -d + f2 + f1;
    let b = d - f2 + f1;
    let c = d + f2 - f1;
    let e = d + f2 + f1;
    // r**2 * acos: a Python float when r is the int 1, else float32.
    let term = |r: R, acos: f64| -> (bool, f64) {
        match r {
            R::One => (false, acos),
            R::F(v) => (true, ((v * v) * acos as f32) as f64),
        }
    };
    let (t1_is32, t1) = term(r1, acos1);
    let (t2_is32, t2) = term(r2, acos2);
    // Python float + float32 → float32; float + float → float.
    let (sum_is32, sum) = if t1_is32 || t2_is32 {
        (true, (t1 as f32 + t2 as f32) as f64)
    } else {
        (false, t1 + t2)
    };
    let root = 0.5 * ((((a * b) * c) * e).abs() as f64).sqrt();
    let area_is32 = sum_is32;
    let area = if area_is32 {
        (sum as f32 - root as f32) as f64
    } else {
        sum - root
    };
    // min(r1, r2): Python returns the first unless the second is smaller.
    let rmin = if f2 < f1 { r2 } else { r1 };
    let (den_is32, den) = match rmin {
        R::One => (false, std::f64::consts::PI),
        R::F(v) => (true, (std::f64::consts::PI as f32 * (v * v)) as f64),
    };
    if area_is32 || den_is32 {
        area as f32 / den as f32
    } else {
        (area / den) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linspace_matches_numpy_float32() {
        let p = LogParams::default();
        let s = p.sigmas();
        assert_eq!(s.len(), 10);
        assert_eq!(s[0], 1.0);
        assert_eq!(s[9], 6.0);
        assert_eq!(s[1], 1.555_555_6_f32);
    }

    #[test]
    fn tiny_images_do_not_panic() {
        let p = LogParams {
            threshold: 0.0,
            ..LogParams::default()
        };
        for (ny, nx) in [(1, 1), (1, 5), (5, 1), (2, 2), (3, 40)] {
            let mut img = Image::from_elem((ny, nx), 10.0);
            img[[ny / 2, nx / 2]] = 500.0;
            let a = blob_log(&img, &p).unwrap();
            let b = blob_log_exact(&img, &p).unwrap();
            assert_eq!(a, b);
            let mut hot = crate::detect::HotPixels::new(Default::default()).unwrap();
            crate::detect::detect(&img, &p, Some(&mut hot)).unwrap();
            let roi = crate::detect::RoiParams::default();
            let pts = [(crate::frame::Point::new(0.0, 0.0), 1.5)];
            let _ = crate::detect::remeasure(&img, &pts, &roi);
        }
    }

    #[test]
    fn reflect_border() {
        let n = 4;
        let got: Vec<usize> = (-5..9).map(|i| reflect(i, n)).collect();
        assert_eq!(got, vec![3, 3, 2, 1, 0, 0, 1, 2, 3, 3, 2, 1, 0, 0]);
        assert_eq!(reflect(-3, 1), 0);
    }

    #[test]
    fn kernels_sum_and_shape() {
        let k = Kernels::new(2.0);
        assert_eq!(k.r, 8);
        let s: f64 = k.g0[0] + 2.0 * k.g0[1..].iter().sum::<f64>();
        assert!((s - 1.0).abs() < 1e-15);
        // Second derivative of a normalised Gaussian integrates to 0 and its
        // second moment to 2 (∫x²g'' = 2∫g).
        let m0: f64 = k.g2[0] + 2.0 * k.g2[1..].iter().sum::<f64>();
        let m2: f64 = 2.0 * (1..=k.r).map(|j| (j * j) as f64 * k.g2[j]).sum::<f64>();
        assert!(m0.abs() < 1e-3, "{m0}");
        assert!((m2 - 2.0).abs() < 1e-2, "{m2}");
    }

    #[test]
    fn overlap_of_identical_and_distant_blobs() {
        assert_eq!(blob_overlap((10.0, 10.0, 2.0), (10.0, 10.0, 2.0)), 1.0);
        assert_eq!(blob_overlap((10.0, 10.0, 2.0), (30.0, 10.0, 2.0)), 0.0);
        // Two unit discs at distance 1: overlap (2π/3 − √3/2)/π = 0.391.
        let o = blob_overlap((0.0, 0.0, 1.0), (std::f32::consts::SQRT_2, 0.0, 1.0));
        assert!((o - 0.391_002_4).abs() < 1e-5, "{o}");
    }
}
