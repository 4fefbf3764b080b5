//! Von Kármán phase screens by the FFT method, with subharmonics for the
//! low orders, and their frozen-flow evolution.
//!
//! Phase power spectrum (rad² per (cycles/px)²), r0 and L0 in pixels of the
//! pupil grid:
//!
//! Φ(f) = 0.023 r0^(−5/3) (f² + 1/L0²)^(−11/6)
//!
//! The FFT method draws complex Gaussian coefficients on the discrete
//! frequency grid (spacing Δf = 1/N), weights them by √Φ·Δf and transforms;
//! real and imaginary parts are two independent screens, each with variance
//! Σ Φ Δf² (f = 0 excluded). A periodic grid lacks power below Δf, so three
//! levels of 3×3 subharmonics at Δf/3, Δf/9, Δf/27 are added (Lane et al.
//! 1992; Johansson & Gavel 1994), weighted by the PSD averaged over their
//! cells. They are kept as analytic cosines, so the
//! screen can be evaluated at any continuous position: frozen flow
//! translates the periodic grid part (wrapping seamlessly, bilinear for
//! sub-pixel shifts) and shifts the cosines exactly. Because the subharmonic
//! part repeats only every 27·N pixels and the grid part is crossed along an
//! arbitrary direction, the sum does not repeat over thousands of frames.
//! The piston of the subharmonic part is not removed (it has no effect on a
//! PSF or on a structure function).

use ndarray::Array2;
use num_complex::Complex64;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rustfft::FftPlanner;
use std::f64::consts::PI;

/// Statistics of a turbulent phase screen, lengths in grid pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScreenParams {
    /// Side of the (square, periodic) FFT grid, samples.
    pub n: usize,
    /// Fried parameter, pixels.
    pub r0: f64,
    /// Outer scale, pixels (`f64::INFINITY` for Kolmogorov).
    pub l0: f64,
    /// Add the three levels of 3×3 subharmonics.
    pub subharmonics: bool,
    /// Fourier-filter AO: frequencies with |fx| and |fy| both below this
    /// (cycles per pixel) are removed, as a DM of N_act actuators across D
    /// corrects up to N_act/(2D). 0 = none.
    pub highpass: f64,
}

impl ScreenParams {
    /// Whether the grid frequency (fx, fy) survives the AO filter.
    fn passes(&self, fx: f64, fy: f64) -> bool {
        self.highpass <= 0.0 || fx.abs() >= self.highpass || fy.abs() >= self.highpass
    }
}

/// The von Kármán phase PSD at spatial frequency `f` (cycles per pixel).
pub fn von_karman_psd(f: f64, r0: f64, l0: f64) -> f64 {
    let k0 = if l0.is_finite() && l0 > 0.0 {
        1.0 / (l0 * l0)
    } else {
        0.0
    };
    0.023 * r0.powf(-5.0 / 3.0) * (f * f + k0).powf(-11.0 / 6.0)
}

/// Kolmogorov phase structure function 6.88 (r/r0)^(5/3), rad².
pub fn kolmogorov_structure(r: f64, r0: f64) -> f64 {
    6.88 * (r / r0).powf(5.0 / 3.0)
}

/// Signed frequency index of FFT bin `k` on an `n` grid.
fn signed(k: usize, n: usize) -> f64 {
    if k < n.div_ceil(2) {
        k as f64
    } else {
        k as f64 - n as f64
    }
}

/// The subharmonic frequencies and weights the method uses:
/// (fx, fy, √⟨Φ⟩·Δf_p) for the three levels, centre excluded.
///
/// Each weight is the PSD averaged over its cell (8 × 8 midpoints) rather
/// than sampled at the cell centre: Φ ∝ f^(−11/3) is so steep near the
/// origin that point sampling starves the low orders (the structure
/// function over a 41 px pupil on a 256 px screen falls to 0.81–0.89 of
/// Kolmogorov; with cell averages it is 0.97), the refinement of Johansson
/// & Gavel (1994) over Lane et al. (1992).
fn subharmonic_modes(p: &ScreenParams) -> Vec<(f64, f64, f64)> {
    subharmonic_cells(1.0 / p.n as f64, |fx, fy| {
        von_karman_psd(fx.hypot(fy), p.r0, p.l0)
    })
}

/// The three levels of 3 × 3 subharmonics below a grid of spacing `df`
/// for any (possibly anisotropic) PSD: (fx, fy, √⟨Φ⟩·Δf_p), each weight
/// the PSD averaged over its cell on 8 × 8 midpoints.
pub fn subharmonic_cells(df: f64, psd: impl Fn(f64, f64) -> f64) -> Vec<(f64, f64, f64)> {
    const SUB: usize = 8;
    let mut modes = Vec::with_capacity(24);
    for level in 1..=3 {
        let dfp = df / 3f64.powi(level);
        for j in -1i32..=1 {
            for i in -1i32..=1 {
                if i == 0 && j == 0 {
                    continue;
                }
                let (fx, fy) = (i as f64 * dfp, j as f64 * dfp);
                let mut mean = 0.0;
                for b in 0..SUB {
                    for a in 0..SUB {
                        let ox = ((a as f64 + 0.5) / SUB as f64 - 0.5) * dfp;
                        let oy = ((b as f64 + 0.5) / SUB as f64 - 0.5) * dfp;
                        mean += psd(fx + ox, fy + oy);
                    }
                }
                mean /= (SUB * SUB) as f64;
                modes.push((fx, fy, mean.sqrt() * dfp));
            }
        }
    }
    modes
}

/// The phase variance the method puts into one screen: Σ Φ(f) Δf² over the
/// discrete grid (f = 0 excluded), plus the subharmonic terms if enabled.
pub fn discrete_psd_variance(p: &ScreenParams) -> f64 {
    let n = p.n;
    let df = 1.0 / n as f64;
    let mut s = 0.0;
    for ky in 0..n {
        for kx in 0..n {
            if kx == 0 && ky == 0 {
                continue;
            }
            let (fx, fy) = (signed(kx, n) * df, signed(ky, n) * df);
            if p.passes(fx, fy) {
                s += von_karman_psd(fx.hypot(fy), p.r0, p.l0) * df * df;
            }
        }
    }
    if p.subharmonics && p.highpass <= 0.0 {
        s += subharmonic_modes(p).iter().map(|m| m.2 * m.2).sum::<f64>();
    }
    s
}

fn complex_normal(rng: &mut impl Rng) -> Complex64 {
    let re: f64 = StandardNormal.sample(rng);
    let im: f64 = StandardNormal.sample(rng);
    Complex64::new(re, im)
}

/// A pair of independent periodic FFT screens (real and imaginary parts of
/// one transform), without subharmonics, indexed `[[y, x]]`, radians.
pub fn fft_screen_pair(p: &ScreenParams, rng: &mut impl Rng) -> (Array2<f64>, Array2<f64>) {
    let n = p.n;
    let df = 1.0 / n as f64;
    let mut buf = vec![Complex64::new(0.0, 0.0); n * n];
    for ky in 0..n {
        for kx in 0..n {
            let c = complex_normal(rng);
            let (fx, fy) = (signed(kx, n) * df, signed(ky, n) * df);
            if (kx == 0 && ky == 0) || !p.passes(fx, fy) {
                continue;
            }
            buf[ky * n + kx] = c * (von_karman_psd(fx.hypot(fy), p.r0, p.l0).sqrt() * df);
        }
    }
    fft2_inplace(&mut buf, n);
    let re = Array2::from_shape_fn((n, n), |(y, x)| buf[y * n + x].re);
    let im = Array2::from_shape_fn((n, n), |(y, x)| buf[y * n + x].im);
    (re, im)
}

/// In-place 2-D forward FFT of a row-major `n × n` buffer.
pub(crate) fn fft2_inplace(buf: &mut [Complex64], n: usize) {
    let fft = FftPlanner::<f64>::new().plan_fft_forward(n);
    fft.process(buf);
    let mut t = vec![Complex64::new(0.0, 0.0); n * n];
    for y in 0..n {
        for x in 0..n {
            t[x * n + y] = buf[y * n + x];
        }
    }
    fft.process(&mut t);
    for y in 0..n {
        for x in 0..n {
            buf[y * n + x] = t[x * n + y];
        }
    }
}

/// One phase screen that can be evaluated anywhere and translated: a
/// periodic FFT grid plus analytic subharmonic cosines.
#[derive(Clone, Debug)]
pub struct PhaseScreen {
    params: ScreenParams,
    grid: Array2<f32>,
    /// (fx, fy, complex amplitude): contributes Re(c·e^{2πi(fx x + fy y)}).
    subs: Vec<(f64, f64, Complex64)>,
    /// Current translation (x, y), pixels: the screen is evaluated at
    /// position + offset.
    offset: (f64, f64),
}

impl PhaseScreen {
    /// A new screen drawn from `rng`.
    pub fn new(params: ScreenParams, rng: &mut impl Rng) -> Self {
        let (re, _im) = fft_screen_pair(&params, rng);
        // Subharmonics lie below any AO cut-off, so the filter removes them.
        let subs = if params.subharmonics && params.highpass <= 0.0 {
            subharmonic_modes(&params)
                .into_iter()
                .map(|(fx, fy, a)| (fx, fy, complex_normal(rng) * a))
                .collect()
        } else {
            Vec::new()
        };
        Self {
            params,
            grid: re.mapv(|v| v as f32),
            subs,
            offset: (0.0, 0.0),
        }
    }

    /// A new screen from a seed (ChaCha8).
    pub fn from_seed(params: ScreenParams, seed: u64) -> Self {
        Self::new(params, &mut ChaCha8Rng::seed_from_u64(seed))
    }

    pub fn params(&self) -> &ScreenParams {
        &self.params
    }

    /// Translate the screen by (dx, dy) pixels (frozen flow).
    pub fn advance(&mut self, dx: f64, dy: f64) {
        let n = self.params.n as f64;
        // The grid wraps every n; the cosines every 27 n. Keep the offset
        // bounded without changing either.
        let period = 27.0 * n;
        self.offset.0 = (self.offset.0 + dx).rem_euclid(period);
        self.offset.1 = (self.offset.1 + dy).rem_euclid(period);
    }

    /// The current translation, pixels.
    pub fn offset(&self) -> (f64, f64) {
        self.offset
    }

    /// The phase at continuous position (x, y), radians.
    pub fn at(&self, x: f64, y: f64) -> f64 {
        let (xs, ys) = (x + self.offset.0, y + self.offset.1);
        let mut v = self.grid_bilinear(xs, ys) as f64;
        for &(fx, fy, c) in &self.subs {
            let th = 2.0 * PI * (fx * xs + fy * ys);
            v += c.re * th.cos() - c.im * th.sin();
        }
        v
    }

    fn grid_bilinear(&self, x: f64, y: f64) -> f32 {
        let n = self.params.n;
        let (fx, fy) = (x.floor(), y.floor());
        let (tx, ty) = ((x - fx) as f32, (y - fy) as f32);
        let x0 = (fx as i64).rem_euclid(n as i64) as usize;
        let y0 = (fy as i64).rem_euclid(n as i64) as usize;
        let (x1, y1) = ((x0 + 1) % n, (y0 + 1) % n);
        let g = &self.grid;
        let a = g[[y0, x0]] * (1.0 - tx) + g[[y0, x1]] * tx;
        let b = g[[y1, x0]] * (1.0 - tx) + g[[y1, x1]] * tx;
        a * (1.0 - ty) + b * ty
    }

    /// Fill `out` (`[[j, i]]`) with the phase at (x0 + i, y0 + j), scaled
    /// by `scale`. Integer-aligned offsets copy the grid exactly; the
    /// subharmonics are evaluated separably (row factor × column factor).
    pub fn sample_into(&self, x0: f64, y0: f64, scale: f64, out: &mut Array2<f32>) {
        let ny = out.nrows();
        let (xs, ys) = (x0 + self.offset.0, y0 + self.offset.1);
        let n = self.params.n;
        let (fx, fy) = (xs.floor(), ys.floor());
        let (tx, ty) = ((xs - fx) as f32, (ys - fy) as f32);
        let bx = (fx as i64).rem_euclid(n as i64) as usize;
        let by = (fy as i64).rem_euclid(n as i64) as usize;
        let g = &self.grid;
        let s = scale as f32;
        if tx == 0.0 && ty == 0.0 {
            // Whole-pixel translation: rows copied, wrapping at the edge.
            for j in 0..ny {
                let src = g.row((by + j) % n);
                for (i, o) in out.row_mut(j).iter_mut().enumerate() {
                    *o = src[(bx + i) % n] * s;
                }
            }
        } else {
            self.bilinear_into(bx, by, tx, ty, s, out);
        }
        self.add_subharmonics(xs, ys, scale, out);
    }

    fn bilinear_into(&self, bx: usize, by: usize, tx: f32, ty: f32, s: f32, out: &mut Array2<f32>) {
        let (ny, nx) = out.dim();
        let n = self.params.n;
        let g = &self.grid;
        if bx + nx < n && by + ny < n {
            // No wrap: rows as slices (the same arithmetic, vectorized).
            for j in 0..ny {
                let (r0, r1) = (g.row(by + j), g.row(by + j + 1));
                let (Some(r0), Some(r1)) = (r0.as_slice(), r1.as_slice()) else {
                    break;
                };
                let (a0, a1) = (&r0[bx..bx + nx], &r0[bx + 1..bx + nx + 1]);
                let (b0, b1) = (&r1[bx..bx + nx], &r1[bx + 1..bx + nx + 1]);
                let mut row = out.row_mut(j);
                let Some(o) = row.as_slice_mut() else {
                    break;
                };
                for i in 0..nx {
                    let a = a0[i] * (1.0 - tx) + a1[i] * tx;
                    let b = b0[i] * (1.0 - tx) + b1[i] * tx;
                    o[i] = (a * (1.0 - ty) + b * ty) * s;
                }
                if j + 1 == ny {
                    return;
                }
            }
        }
        for j in 0..ny {
            let y0i = (by + j) % n;
            let y1i = (y0i + 1) % n;
            for i in 0..nx {
                let x0i = (bx + i) % n;
                let x1i = (x0i + 1) % n;
                let a = g[[y0i, x0i]] * (1.0 - tx) + g[[y0i, x1i]] * tx;
                let b = g[[y1i, x0i]] * (1.0 - tx) + g[[y1i, x1i]] * tx;
                out[[j, i]] = (a * (1.0 - ty) + b * ty) * s;
            }
        }
    }

    fn add_subharmonics(&self, xs: f64, ys: f64, scale: f64, out: &mut Array2<f32>) {
        let (ny, nx) = out.dim();
        if self.subs.is_empty() {
            return;
        }
        // Re(c e^{iθx} e^{iθy}) separably: per mode, nx + ny exponentials;
        // the real and imaginary parts in separate rows so the sum over a
        // row vectorizes.
        let (mut ex_re, mut ex_im) = (vec![0.0f64; nx], vec![0.0f64; nx]);
        let mut ey = vec![Complex64::new(0.0, 0.0); ny];
        let contiguous = out.is_standard_layout();
        for &(mfx, mfy, c) in &self.subs {
            for i in 0..nx {
                let e = Complex64::from_polar(1.0, 2.0 * PI * mfx * (xs + i as f64)) * c;
                ex_re[i] = e.re;
                ex_im[i] = e.im;
            }
            for (j, e) in ey.iter_mut().enumerate() {
                *e = Complex64::from_polar(1.0, 2.0 * PI * mfy * (ys + j as f64));
            }
            for (j, eyj) in ey.iter().enumerate() {
                let mut row = out.row_mut(j);
                match row.as_slice_mut() {
                    Some(o) if contiguous => {
                        for i in 0..nx {
                            let re = ex_re[i] * eyj.re - ex_im[i] * eyj.im;
                            o[i] += (re * scale) as f32;
                        }
                    }
                    _ => {
                        for (i, o) in row.iter_mut().enumerate() {
                            let re = ex_re[i] * eyj.re - ex_im[i] * eyj.im;
                            *o += (re * scale) as f32;
                        }
                    }
                }
            }
        }
    }
}

/// The least-squares tilt of a screen seen through a pupil, for every
/// position of the screen: what a tip/tilt sensor measures as the screen
/// flows by, looked up in O(1) instead of fitting the sampled phase.
#[derive(Clone, Debug)]
pub struct TiltMap {
    n: usize,
    /// Tilt (rad per pupil pixel, x and y) of the grid part at each integer
    /// translation.
    x: Array2<f32>,
    y: Array2<f32>,
    /// (fx, fy, tilt of the mode along x, along y) of each subharmonic.
    subs: Vec<(f64, f64, Complex64, Complex64)>,
}

impl TiltMap {
    /// The tilt (x, y), rad per pupil pixel, of the phase `PhaseScreen::
    /// sample_into(0, 0, …)` would give at screen translation `offset`:
    /// bilinear in the grid part (exact, as the sampling is), analytic in
    /// the subharmonics.
    pub fn at(&self, offset: (f64, f64)) -> (f64, f64) {
        let n = self.n;
        let (fx, fy) = (offset.0.floor(), offset.1.floor());
        let (tx, ty) = (offset.0 - fx, offset.1 - fy);
        let x0 = (fx as i64).rem_euclid(n as i64) as usize;
        let y0 = (fy as i64).rem_euclid(n as i64) as usize;
        let (x1, y1) = ((x0 + 1) % n, (y0 + 1) % n);
        let bil = |g: &Array2<f32>| {
            let a = g[[y0, x0]] as f64 * (1.0 - tx) + g[[y0, x1]] as f64 * tx;
            let b = g[[y1, x0]] as f64 * (1.0 - tx) + g[[y1, x1]] as f64 * tx;
            a * (1.0 - ty) + b * ty
        };
        let (mut sx, mut sy) = (bil(&self.x), bil(&self.y));
        for &(mfx, mfy, cx, cy) in &self.subs {
            let e = Complex64::from_polar(1.0, 2.0 * PI * (mfx * offset.0 + mfy * offset.1));
            sx += (cx * e).re;
            sy += (cy * e).re;
        }
        (sx, sy)
    }
}

impl PhaseScreen {
    /// The tilt map of this screen behind `weights` (`[[j, i]]` over the
    /// sampled box: the tilt is Σ w·φ, e.g. u/Σu² over an open pupil),
    /// by one FFT correlation of the grid.
    pub fn tilt_map(&self, wx: &Array2<f64>, wy: &Array2<f64>) -> TiltMap {
        let n = self.params.n;
        let mut g: Vec<Complex64> = self
            .grid
            .iter()
            .map(|&v| Complex64::new(v as f64, 0.0))
            .collect();
        fft2_inplace(&mut g, n);
        let corr = |w: &Array2<f64>| {
            let mut b = vec![Complex64::new(0.0, 0.0); n * n];
            for ((j, i), &v) in w.indexed_iter() {
                b[(j % n) * n + (i % n)] += v;
            }
            fft2_inplace(&mut b, n);
            // c[s] = Σ_p w[p] g[s + p]: C = G·conj(W); the inverse FFT as
            // conj(FFT(conj(·)))/n².
            for (bk, gk) in b.iter_mut().zip(&g) {
                *bk = (gk * bk.conj()).conj();
            }
            fft2_inplace(&mut b, n);
            let scale = 1.0 / (n * n) as f64;
            Array2::from_shape_fn((n, n), |(y, x)| (b[y * n + x].re * scale) as f32)
        };
        let subs = self
            .subs
            .iter()
            .map(|&(fx, fy, c)| {
                let mut sx = Complex64::new(0.0, 0.0);
                let mut sy = Complex64::new(0.0, 0.0);
                for ((j, i), &w) in wx.indexed_iter() {
                    let e = Complex64::from_polar(1.0, 2.0 * PI * (fx * i as f64 + fy * j as f64));
                    sx += e * w;
                    sy += e * wy[[j, i]];
                }
                (fx, fy, c * sx, c * sy)
            })
            .collect();
        TiltMap {
            n,
            x: corr(wx),
            y: corr(wy),
            subs,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_into_matches_pointwise_evaluation() {
        let p = ScreenParams {
            n: 64,
            r0: 5.0,
            l0: 100.0,
            subharmonics: true,
            highpass: 0.0,
        };
        let mut s = PhaseScreen::from_seed(p, 3);
        s.advance(10.3, -4.6);
        let mut out = Array2::zeros((5, 7));
        s.sample_into(60.0, 2.0, 1.0, &mut out);
        for j in 0..5 {
            for i in 0..7 {
                let v = s.at(60.0 + i as f64, 2.0 + j as f64);
                assert!((out[[j, i]] as f64 - v).abs() < 1e-3, "{i} {j}");
            }
        }
    }
}
