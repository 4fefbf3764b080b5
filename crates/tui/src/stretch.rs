//! Display stretch: from camera ADU to normalized 0..1 display values.
//!
//! Two steps, as in ds9: *limits* choose the ADU range shown (min/max,
//! percentiles, IRAF's zscale, or fixed), then a monotonic *stretch*
//! (linear, log, asinh, sqrt) maps the clipped range onto 0..1.
//!
//! Because every stretch is monotonic, quantizing the display into `n`
//! grey levels is done once per frame in ADU space: [`LevelMap`] holds the
//! `n - 1` ADU thresholds between levels, so the widget finds a pixel's
//! level with a binary search instead of evaluating a logarithm per pixel.
//!
//! NaN and infinite pixels are ignored when limits are computed and map to
//! [`LevelMap::NAN_LEVEL`], which the widget draws in the background colour.
//!
//! The log stretch over zscale limits: zscale's range is the sky and a few
//! σ of noise either side, with the sky a third to a half of the way up,
//! and ds9's exponent 1000 (made for a range starting at the sky, as
//! min-max limits do) lifts the sky itself to 0.84 of the display and the
//! whole frame into the top quarter of the levels. Where the limits know
//! the sky (zscale's median), the exponent is therefore lowered until the
//! sky sits at mid-display ([`Stretch::fitted_to_sky`]): z1 still maps to
//! 0 and z2 to 1, monotonically, and what is above the sky is lifted, as
//! a log should.

use smfcouple_core::frame::Image;

/// Shape of the mapping from the clipped range onto 0..1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Stretch {
    Linear,
    /// `log(a·u + 1) / log(a + 1)` (ds9's log with exponent `a`, ds9's
    /// default 1000, normalized so 1 maps to 1 as astropy's `LogStretch`).
    Log {
        a: f32,
    },
    /// `asinh(u / b) / asinh(1 / b)`; small `b` behaves like log for bright
    /// pixels while staying linear near zero (Lupton et al. 1999).
    Asinh {
        b: f32,
    },
    Sqrt,
}

impl Stretch {
    /// ds9's default log exponent.
    pub const LOG: Stretch = Stretch::Log { a: 1000.0 };
    /// astropy's default asinh softening.
    pub const ASINH: Stretch = Stretch::Asinh { b: 0.1 };

    /// Whether the parameters define a monotonic map of 0..1 onto 0..1
    /// (`a > 0`, `b > 0`, finite).
    pub fn is_valid(self) -> bool {
        match self {
            Stretch::Linear | Stretch::Sqrt => true,
            Stretch::Log { a } => a.is_finite() && a > 0.0,
            Stretch::Asinh { b } => b.is_finite() && b > 0.0,
        }
    }

    /// This stretch, or linear when its parameters are not valid.
    pub fn or_linear(self) -> Stretch {
        if self.is_valid() {
            self
        } else {
            Stretch::Linear
        }
    }

    /// Map `u` in 0..1 (already clipped) to 0..1.
    pub fn forward(self, u: f32) -> f32 {
        match self {
            Stretch::Linear => u,
            Stretch::Log { a } => (a * u).ln_1p() / a.ln_1p(),
            Stretch::Asinh { b } => (u / b).asinh() / (1.0 / b).asinh(),
            Stretch::Sqrt => u.max(0.0).sqrt(),
        }
    }

    /// The inverse of [`Stretch::forward`] on 0..1.
    pub fn inverse(self, v: f32) -> f32 {
        match self {
            Stretch::Linear => v,
            Stretch::Log { a } => (v * a.ln_1p()).exp_m1() / a,
            Stretch::Asinh { b } => b * (v * (1.0 / b).asinh()).sinh(),
            Stretch::Sqrt => v * v,
        }
    }

    /// Short name for status lines.
    pub fn name(self) -> &'static str {
        match self {
            Stretch::Linear => "linear",
            Stretch::Log { .. } => "log",
            Stretch::Asinh { .. } => "asinh",
            Stretch::Sqrt => "sqrt",
        }
    }

    /// The next stretch in the operator's cycle (linear → log → asinh →
    /// sqrt → linear), with default parameters.
    pub fn cycle(self) -> Stretch {
        match self {
            Stretch::Linear => Stretch::LOG,
            Stretch::Log { .. } => Stretch::ASINH,
            Stretch::Asinh { .. } => Stretch::Sqrt,
            Stretch::Sqrt => Stretch::Linear,
        }
    }

    /// The stretch to draw with over limits `lo..hi` when the sky level is
    /// known (zscale's median): a log stretch whose exponent `a` would put
    /// the sky above [`Stretch::LOG_SKY`] of the display gets the exponent
    /// that puts it there, `a = (1 − 2u) / u²` for the sky at `u` of the
    /// range, and becomes linear when the sky is at or above mid-range
    /// (where no log lifts it less). A sky near `lo` (min-max limits on a
    /// star) keeps the given exponent. Other stretches, and any input
    /// without a finite sky strictly inside the limits, are unchanged.
    pub fn fitted_to_sky(self, lo: f32, hi: f32, sky: Option<f32>) -> Stretch {
        let Stretch::Log { a } = self.or_linear() else {
            return self.or_linear();
        };
        let Some(sky) = sky else { return self };
        let u = (sky as f64 - lo as f64) / (hi as f64 - lo as f64);
        if !(u.is_finite() && u > 0.0 && u < 1.0) {
            return self;
        }
        let a_sky = (1.0 - 2.0 * u) / (u * u);
        if a_sky < Self::MIN_LOG_EXPONENT as f64 {
            Stretch::Linear
        } else if a_sky < a as f64 {
            Stretch::Log { a: a_sky as f32 }
        } else {
            self
        }
    }
}

impl Stretch {
    /// Where a log stretch puts the sky at most ([`Stretch::fitted_to_sky`]).
    pub const LOG_SKY: f32 = 0.5;
    /// Below this exponent a log stretch is drawn as linear (the two
    /// differ by less than a level of 250).
    pub const MIN_LOG_EXPONENT: f32 = 1e-3;
}

/// How the displayed ADU range is chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Limits {
    MinMax,
    /// Lower and upper percentiles, 0..100 (e.g. 0.5 and 99.5).
    Percentile {
        lo: f32,
        hi: f32,
    },
    ZScale(ZScaleParams),
    /// Fixed ADU limits.
    Manual {
        lo: f32,
        hi: f32,
    },
}

impl Limits {
    /// Compute `(lo, hi)` in ADU for `image`. NaN pixels are ignored; an
    /// image with no finite pixel gives `(0, 1)`. `hi > lo` is not
    /// guaranteed (a constant image gives `lo == hi`); [`LevelMap`] copes.
    pub fn compute(&self, image: &Image) -> (f32, f32) {
        let (lo, hi, _) = self.compute_with_sky(image);
        (lo, hi)
    }

    /// [`Limits::compute`] plus the sky level where the limits find it
    /// (zscale: the median of its sample; the others: `None`).
    pub fn compute_with_sky(&self, image: &Image) -> (f32, f32, Option<f32>) {
        match *self {
            Limits::Manual { lo, hi } => (lo, hi, None),
            Limits::ZScale(p) => {
                let z = zscale_full(image, &p);
                (z.lo, z.hi, z.median)
            }
            Limits::MinMax => {
                let mut it = image.iter().copied().filter(|v| v.is_finite());
                match it.next() {
                    None => (0.0, 1.0, None),
                    Some(first) => {
                        let (lo, hi) =
                            it.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v)));
                        (lo, hi, None)
                    }
                }
            }
            Limits::Percentile { lo, hi } => {
                let mut v: Vec<f32> = image.iter().copied().filter(|v| v.is_finite()).collect();
                if v.is_empty() {
                    return (0.0, 1.0, None);
                }
                v.sort_unstable_by(f32::total_cmp);
                (percentile_sorted(&v, lo), percentile_sorted(&v, hi), None)
            }
        }
    }
}

/// Linear-interpolated percentile (numpy's default) of sorted data.
fn percentile_sorted(v: &[f32], p: f32) -> f32 {
    let pos = (p.clamp(0.0, 100.0) as f64 / 100.0) * (v.len() - 1) as f64;
    let i = pos.floor() as usize;
    let f = pos - i as f64;
    let a = v[i] as f64;
    let b = v[(i + 1).min(v.len() - 1)] as f64;
    (a + f * (b - a)) as f32
}

/// Parameters of IRAF's zscale, with astropy's `ZScaleInterval` defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ZScaleParams {
    /// Number of pixels sampled (evenly strided over the image).
    pub nsamples: usize,
    /// Scales the fitted slope: smaller contrast, wider limits.
    pub contrast: f32,
    /// The fit is abandoned when fewer than this fraction of samples remain.
    pub max_reject: f32,
    /// ... or fewer than this many.
    pub min_npixels: usize,
    /// Rejection threshold in standard deviations of the residuals.
    pub krej: f32,
    pub max_iterations: usize,
}

impl Default for ZScaleParams {
    fn default() -> Self {
        Self {
            nsamples: 1000,
            contrast: 0.25,
            max_reject: 0.5,
            min_npixels: 5,
            krej: 2.5,
            max_iterations: 5,
        }
    }
}

/// IRAF's zscale limits (the algorithm of IRAF `display` and astropy's
/// `ZScaleInterval`): sample the finite pixels with an even stride, sort
/// them, fit a straight line to value against rank with iterative k-sigma
/// rejection (rejected samples grown by 1% of the sample count), then
/// centre a range on the median whose half-widths follow the fitted slope
/// divided by the contrast, clipped to the sample's min and max. If too
/// many samples are rejected the sample min and max are returned.
pub fn zscale(image: &Image, p: &ZScaleParams) -> (f32, f32) {
    let z = zscale_full(image, p);
    (z.lo, z.hi)
}

/// What [`zscale_full`] finds: the limits and the sample's median.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ZScale {
    pub lo: f32,
    pub hi: f32,
    /// The median of the sorted sample (the sky on a sky-dominated frame);
    /// `None` when the image has no finite pixel.
    pub median: Option<f32>,
}

/// [`zscale`] with the median of its sample, which its range is centred
/// on (before clipping to the sample's extremes).
pub fn zscale_full(image: &Image, p: &ZScaleParams) -> ZScale {
    // astropy: stride = max(1, n_finite / nsamples), then every stride-th
    // finite value, at most nsamples of them.
    let n_finite = image.iter().filter(|v| v.is_finite()).count();
    if n_finite == 0 {
        return ZScale {
            lo: 0.0,
            hi: 1.0,
            median: None,
        };
    }
    let stride = ((n_finite as f64 / p.nsamples.max(1) as f64).max(1.0)) as usize;
    let mut s: Vec<f64> = image
        .iter()
        .filter(|v| v.is_finite())
        .step_by(stride)
        .take(p.nsamples.max(1))
        .map(|&v| v as f64)
        .collect();
    s.sort_unstable_by(f64::total_cmp);
    let npix = s.len();
    let (mut vmin, mut vmax) = (s[0], s[npix - 1]);

    let minpix = p
        .min_npixels
        .max((npix as f64 * p.max_reject as f64) as usize);
    let ngrow = ((npix as f64 * 0.01) as usize).max(1);
    let mut bad = vec![false; npix];
    let mut ngood = npix;
    let mut last_ngood = npix + 1;
    let mut slope = 0.0;
    for _ in 0..p.max_iterations {
        if ngood >= last_ngood || ngood < minpix {
            break;
        }
        let (a, b) = fit_line(&s, &bad);
        slope = b;
        // Residuals and their standard deviation over the good samples.
        let flat: Vec<f64> = (0..npix).map(|i| s[i] - (a + b * i as f64)).collect();
        let (mut sum, mut sum2, mut n) = (0.0, 0.0, 0.0);
        for i in (0..npix).filter(|&i| !bad[i]) {
            sum += flat[i];
            sum2 += flat[i] * flat[i];
            n += 1.0;
        }
        let mean = sum / n;
        let sd = (sum2 / n - mean * mean).max(0.0).sqrt();
        let thr = p.krej as f64 * sd;
        for i in 0..npix {
            if flat[i] < -thr || flat[i] > thr {
                bad[i] = true;
            }
        }
        // Grow the rejected set: a window of `ngrow` samples, placed as
        // numpy's convolve(mode="same") places it.
        let back = ngrow - 1 - (ngrow - 1) / 2;
        let fwd = (ngrow - 1) / 2;
        let grown: Vec<bool> = (0..npix)
            .map(|i| {
                let lo = i.saturating_sub(back);
                let hi = (i + fwd).min(npix - 1);
                bad[lo..=hi].iter().any(|&b| b)
            })
            .collect();
        bad = grown;
        last_ngood = ngood;
        ngood = bad.iter().filter(|&&b| !b).count();
    }
    let median = if npix % 2 == 1 {
        s[npix / 2]
    } else {
        0.5 * (s[npix / 2 - 1] + s[npix / 2])
    };
    if ngood >= minpix {
        if p.contrast > 0.0 {
            slope /= p.contrast as f64;
        }
        let center = (npix - 1) / 2;
        vmin = vmin.max(median - (center as f64 - 1.0) * slope);
        vmax = vmax.min(median + (npix - center) as f64 * slope);
    }
    ZScale {
        lo: vmin as f32,
        hi: vmax as f32,
        median: Some(median as f32),
    }
}

/// Least-squares line `a + b·i` through the samples not marked bad.
fn fit_line(s: &[f64], bad: &[bool]) -> (f64, f64) {
    let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (i, (&y, &b)) in s.iter().zip(bad).enumerate() {
        if !b {
            let x = i as f64;
            n += 1.0;
            sx += x;
            sy += y;
            sxx += x * x;
            sxy += x * y;
        }
    }
    let det = n * sxx - sx * sx;
    if n == 0.0 || det == 0.0 {
        return (if n > 0.0 { sy / n } else { 0.0 }, 0.0);
    }
    let b = (n * sxy - sx * sy) / det;
    ((sy - b * sx) / n, b)
}

/// Limits plus stretch: everything needed to turn ADU into display values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StretchParams {
    pub limits: Limits,
    pub stretch: Stretch,
}

impl Default for StretchParams {
    /// ds9's usual first look at a faint field: zscale, linear.
    fn default() -> Self {
        Self {
            limits: Limits::ZScale(ZScaleParams::default()),
            stretch: Stretch::Linear,
        }
    }
}

impl StretchParams {
    /// The limits for `image` and the stretch drawn over them (a log
    /// stretch fitted to the sky where the limits find it:
    /// [`Stretch::fitted_to_sky`]).
    pub fn resolve(&self, image: &Image) -> (f32, f32, Stretch) {
        let (lo, hi, sky) = self.limits.compute_with_sky(image);
        (lo, hi, self.stretch.fitted_to_sky(lo, hi, sky))
    }

    /// The normalized 0..1 image (NaN stays NaN).
    pub fn normalize(&self, image: &Image) -> Image {
        let (lo, hi, stretch) = self.resolve(image);
        image.mapv(|v| normalize_value(v, lo, hi, stretch))
    }
}

/// One ADU value to 0..1 given the limits; NaN stays NaN.
pub fn normalize_value(v: f32, lo: f32, hi: f32, stretch: Stretch) -> f32 {
    if v.is_nan() {
        return f32::NAN;
    }
    let span = hi - lo;
    let u = if span > 0.0 {
        ((v - lo) / span).clamp(0.0, 1.0)
    } else if v > lo {
        1.0
    } else {
        0.0
    };
    stretch.or_linear().forward(u).clamp(0.0, 1.0)
}

/// Bins of [`LevelMap`]'s lookup table.
const BINS: usize = 1024;
/// A bin with a level boundary inside.
const MIXED: u8 = u8::MAX;

/// Quantization of a frame into `n` display levels, precomputed in ADU.
///
/// Level `k` (0..n) stands for the normalized value `k / (n - 1)`; a pixel
/// gets the level nearest its stretched value. Fewer levels mean more
/// neighbouring cells share a colour, which the terminal diff rewards.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelMap {
    /// ADU thresholds: a value `v` has level = number of thresholds ≤ `v`.
    thresholds: Vec<f32>,
    /// A uniform table over `lo..hi`: the level of every value in bin `b`,
    /// or [`MIXED`] when a threshold falls inside the bin (then the
    /// thresholds are searched). Makes the per-pixel lookup O(1).
    bins: Vec<u8>,
    /// Bins per ADU.
    bin_scale: f32,
    levels: u8,
    lo: f32,
    hi: f32,
    stretch: Stretch,
}

impl LevelMap {
    /// The level given to NaN pixels.
    pub const NAN_LEVEL: u8 = u8::MAX;

    /// The most levels a map may have (levels above are reserved).
    pub const MAX_LEVELS: u8 = 250;

    /// Thresholds for `levels` levels (clamped to 2..=250) over `lo..hi`.
    pub fn new(lo: f32, hi: f32, stretch: Stretch, levels: u8) -> Self {
        let levels = levels.clamp(2, Self::MAX_LEVELS);
        let n1 = (levels - 1) as f32;
        let span = hi - lo;
        let stretch = stretch.or_linear();
        let thresholds: Vec<f32> = (0..levels - 1)
            .map(|k| {
                let v = (k as f32 + 0.5) / n1;
                lo + span * stretch.inverse(v)
            })
            .collect();
        let mut map = Self {
            thresholds,
            bins: Vec::new(),
            bin_scale: 0.0,
            levels,
            lo,
            hi,
            stretch,
        };
        if span > 0.0 && span.is_finite() {
            let d = span / BINS as f32;
            map.bins = (0..BINS)
                .map(|b| {
                    let a = map.search(lo + b as f32 * d);
                    let c = map.search(lo + (b + 1) as f32 * d);
                    if a == c { a } else { MIXED }
                })
                .collect();
            map.bin_scale = BINS as f32 / span;
        }
        map
    }

    /// Compute limits for `image` and build its level map (the stretch as
    /// [`StretchParams::resolve`] fits it).
    pub fn for_image(image: &Image, params: &StretchParams, levels: u8) -> Self {
        let (lo, hi, stretch) = params.resolve(image);
        Self::new(lo, hi, stretch, levels)
    }

    /// Number of levels.
    pub fn levels(&self) -> u8 {
        self.levels
    }

    /// The stretch the map was built with (for a log stretch over zscale
    /// limits, with the exponent fitted to the sky).
    pub fn stretch(&self) -> Stretch {
        self.stretch
    }

    /// The ADU limits the map was built for.
    pub fn limits(&self) -> (f32, f32) {
        (self.lo, self.hi)
    }

    /// The level of one ADU value (NaN → [`LevelMap::NAN_LEVEL`]).
    #[inline]
    pub fn level(&self, v: f32) -> u8 {
        if v.is_nan() {
            return Self::NAN_LEVEL;
        }
        if self.hi <= self.lo {
            return if v > self.lo { self.levels - 1 } else { 0 };
        }
        if v < self.lo {
            return 0;
        }
        let b = ((v - self.lo) * self.bin_scale) as usize;
        match self.bins.get(b) {
            Some(&l) if l != MIXED => l,
            _ => self.search(v),
        }
    }

    /// The number of thresholds ≤ `v`.
    fn search(&self, v: f32) -> u8 {
        self.thresholds.partition_point(|&t| t <= v) as u8
    }

    /// The normalized value a level stands for.
    pub fn value(&self, level: u8) -> f32 {
        level as f32 / (self.levels - 1) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    #[test]
    fn stretches_invert() {
        for s in [Stretch::Linear, Stretch::LOG, Stretch::ASINH, Stretch::Sqrt] {
            for k in 0..=10 {
                let u = k as f32 / 10.0;
                assert!((s.inverse(s.forward(u)) - u).abs() < 1e-5, "{s:?} {u}");
            }
            assert!(s.forward(0.0).abs() < 1e-6 && (s.forward(1.0) - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn levels_match_direct_quantization() {
        let img = Array2::from_shape_fn((16, 16), |(y, x)| (y * 16 + x) as f32);
        for s in [Stretch::Linear, Stretch::LOG, Stretch::ASINH] {
            let m = LevelMap::new(10.0, 200.0, s, 24);
            let reference = |v: f32| {
                let n1 = 23.0;
                (0..23)
                    .filter(|&k| v >= 10.0 + 190.0 * s.inverse((k as f32 + 0.5) / n1))
                    .count() as u8
            };
            for &v in img.iter() {
                assert_eq!(m.level(v), reference(v), "{s:?} v={v}");
                let direct = (normalize_value(v, 10.0, 200.0, s) * 23.0).round() as u8;
                let got = m.level(v);
                assert!(got.abs_diff(direct) <= 1, "{s:?} v={v} {got} {direct}");
            }
        }
        for n in [2u8, 3, 5, 16, 17, 33] {
            let m = LevelMap::new(0.0, 1.0, Stretch::Linear, n);
            for k in 0..=200 {
                let v = k as f32 / 200.0 * 1.2 - 0.1;
                let direct = (v.clamp(0.0, 1.0) * (n - 1) as f32).round() as u8;
                assert!(m.level(v).abs_diff(direct) <= 1, "n={n} v={v}");
            }
            assert_eq!(m.level(2.0), n - 1);
            assert_eq!(m.level(-1.0), 0);
        }
        let m = LevelMap::new(0.0, 1.0, Stretch::Linear, 24);
        assert_eq!(m.level(f32::NAN), LevelMap::NAN_LEVEL);
        assert_eq!(m.level(-5.0), 0);
        assert_eq!(m.level(5.0), 23);
    }

    #[test]
    fn minmax_and_percentile_ignore_nan() {
        let mut img = Array2::from_shape_fn((10, 10), |(y, x)| (y * 10 + x) as f32);
        img[[3, 3]] = f32::NAN;
        assert_eq!(Limits::MinMax.compute(&img), (0.0, 99.0));
        let (lo, hi) = Limits::Percentile { lo: 0.0, hi: 50.0 }.compute(&img);
        assert_eq!(lo, 0.0);
        assert!((hi - 50.0).abs() < 1e-4, "{hi}");
        let nan = Array2::from_elem((4, 4), f32::NAN);
        assert_eq!(Limits::MinMax.compute(&nan), (0.0, 1.0));
        assert_eq!(zscale(&nan, &ZScaleParams::default()), (0.0, 1.0));
    }

    /// The log stretch over zscale limits: z1 at level 0, z2 at the top,
    /// monotonic in between, the sky at mid-display. Limits 80..140 ADU
    /// with the sky at 100 (a third of the way up) give the exponent
    /// (1 − 2/3)/(1/9) = 3, so ADU 90, 100, 120 are at ln(1.5)/ln 4 =
    /// 0.292, 0.5 and ln 3/ln 4 = 0.792 of the display (levels 7, 11.5,
    /// 18 of 0..23). ds9's fixed exponent 1000 put them at 0.741, 0.841
    /// and 0.941 (levels 17, 19, 22): the whole range in the top third.
    #[test]
    fn log_over_zscale_limits_spans_the_display() {
        let (lo, hi, sky) = (80.0f32, 140.0f32, 100.0f32);
        let s = Stretch::LOG.fitted_to_sky(lo, hi, Some(sky));
        let Stretch::Log { a } = s else {
            panic!("{s:?}")
        };
        assert!((a - 3.0).abs() < 1e-4, "{a}");
        let norm = |v: f32| normalize_value(v, lo, hi, s);
        assert_eq!(norm(lo), 0.0);
        assert!((norm(hi) - 1.0).abs() < 1e-6);
        assert!((norm(90.0) - 1.5f32.ln() / 4f32.ln()).abs() < 1e-5);
        assert!((norm(sky) - 0.5).abs() < 1e-5, "{}", norm(sky));
        assert!((norm(120.0) - 3f32.ln() / 4f32.ln()).abs() < 1e-5);
        // Outside the limits: clipped, never NaN.
        assert_eq!(norm(-1e6), 0.0);
        assert_eq!(norm(1e9), 1.0);
        let m = LevelMap::new(lo, hi, s, 24);
        assert_eq!(m.level(lo), 0);
        assert_eq!(m.level(79.0), 0);
        assert_eq!(m.level(90.0), 7);
        assert!(matches!(m.level(sky), 11 | 12), "{}", m.level(sky));
        assert_eq!(m.level(120.0), 18);
        assert_eq!(m.level(hi), 23);
        assert_eq!(m.level(1e9), 23);
        // Every level from 0 to 23 in order over z1..z2.
        let mut seen = Vec::new();
        for k in 0..=6000 {
            let l = m.level(lo + (hi - lo) * k as f32 / 6000.0);
            if seen.last() != Some(&l) {
                assert!(seen.last().is_none_or(|&p| l == p + 1), "{seen:?} {l}");
                seen.push(l);
            }
        }
        assert_eq!(seen, (0..24).collect::<Vec<u8>>());
        // ds9's exponent on the same limits, for comparison.
        let old = LevelMap::new(lo, hi, Stretch::LOG, 24);
        assert_eq!(
            [old.level(90.0), old.level(sky), old.level(120.0)],
            [17, 19, 22]
        );
    }

    /// The exponent is only ever lowered: a sky near the low limit (min-max
    /// limits on a bright star) keeps ds9's 1000, a sky at or above
    /// mid-range gives linear, limits without a sky change nothing, and
    /// nonsense (sky outside the limits, NaN, empty range) changes nothing.
    #[test]
    fn the_log_exponent_follows_the_sky_only_downwards() {
        assert_eq!(
            Stretch::LOG.fitted_to_sky(0.0, 10_000.0, Some(5.0)),
            Stretch::LOG
        );
        assert_eq!(
            Stretch::LOG.fitted_to_sky(80.0, 120.0, Some(100.0)),
            Stretch::Linear
        );
        assert_eq!(
            Stretch::LOG.fitted_to_sky(80.0, 120.0, Some(110.0)),
            Stretch::Linear
        );
        assert_eq!(Stretch::LOG.fitted_to_sky(80.0, 140.0, None), Stretch::LOG);
        for sky in [70.0, 150.0, f32::NAN, 80.0] {
            assert_eq!(
                Stretch::LOG.fitted_to_sky(80.0, 140.0, Some(sky)),
                Stretch::LOG
            );
        }
        assert_eq!(
            Stretch::LOG.fitted_to_sky(80.0, 80.0, Some(80.0)),
            Stretch::LOG
        );
        // Other stretches are left as they are.
        for s in [Stretch::Linear, Stretch::ASINH, Stretch::Sqrt] {
            assert_eq!(s.fitted_to_sky(80.0, 140.0, Some(100.0)), s);
        }
        // A sky at 1% of the range is at 0.35 with ds9's exponent already.
        assert_eq!(
            Stretch::LOG.fitted_to_sky(0.0, 1.0, Some(0.01)),
            Stretch::LOG
        );
        // The fitted exponent puts the sky at mid-display for any position
        // above that.
        for u in [0.05f32, 0.2, 0.3, 0.45] {
            let s = Stretch::LOG.fitted_to_sky(0.0, 1.0, Some(u));
            assert!((s.forward(u) - 0.5).abs() < 1e-4, "{u}: {s:?}");
            assert!((s.inverse(s.forward(u)) - u).abs() < 1e-5, "{u}: {s:?}");
        }
    }

    /// A frame of sky (100 ADU, σ ≈ 10) with a star, through zscale and
    /// the log stretch: the level map spans the zscale range and the
    /// frame's pixels spread over the display (the sky's median at mid
    /// levels), where ds9's exponent drew every pixel in the top levels.
    #[test]
    fn zscale_and_log_on_a_sky_frame() {
        let hash = |k: usize| {
            let mut h = (k as u32).wrapping_mul(0x9E37_79B1);
            h ^= h >> 15;
            h = h.wrapping_mul(0x85EB_CA77);
            h ^= h >> 13;
            (h & 0xFFFF) as f32 / 65536.0
        };
        let img = Array2::from_shape_fn((96, 128), |(y, x)| {
            let k = 4 * (y * 128 + x);
            let noise: f32 = (0..4).map(|j| hash(k + j)).sum::<f32>() - 2.0;
            let r2 = (x as f32 - 60.0).powi(2) + (y as f32 - 40.0).powi(2);
            100.0 + 17.3 * noise + 20_000.0 * (-r2 / 8.0).exp()
        });
        let params = StretchParams {
            limits: Limits::ZScale(ZScaleParams::default()),
            stretch: Stretch::LOG,
        };
        let z = zscale_full(&img, &ZScaleParams::default());
        let sky = z.median.unwrap();
        assert!((sky - 100.0).abs() < 2.0, "{z:?}");
        let m = LevelMap::for_image(&img, &params, 24);
        assert_eq!(m.limits(), (z.lo, z.hi));
        assert_eq!(m.level(z.lo), 0);
        assert_eq!(m.level(z.hi), 23);
        assert!(matches!(m.level(sky), 11 | 12), "{}", m.level(sky));
        let Stretch::Log { a } = m.stretch() else {
            panic!("{:?}", m.stretch())
        };
        assert!(a > 0.5 && a < 1000.0, "{a}");
        let spread = |m: &LevelMap| {
            let mut n = [0usize; 24];
            for &v in img.iter() {
                n[m.level(v) as usize] += 1;
            }
            n
        };
        let n = spread(&m);
        let lower_half: usize = n[..12].iter().sum();
        assert!(lower_half > img.len() / 3, "{n:?}");
        let old = spread(&LevelMap::new(z.lo, z.hi, Stretch::LOG, 24));
        let old_lower: usize = old[..12].iter().sum();
        assert!(old_lower < img.len() / 50, "{old:?}");
        // normalize() draws with the same fitted stretch.
        let norm = params.normalize(&img);
        let v = normalize_value(sky, z.lo, z.hi, m.stretch());
        assert!((v - 0.5).abs() < 1e-4, "{v}");
        assert!(norm.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
