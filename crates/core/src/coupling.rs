//! Fiber coupling: the overlap of a star's focal field with the fiber's
//! Gaussian mode (paper §2.6, §3.1).
//!
//! Mode M(x, y) = exp(−r²/w²), w = MFD/2, centred at a continuous fiber
//! position. Coupling
//!
//! η = |Σ E·M*|² / (Σ|E|² Σ|M|²)
//!
//! with Σ|E|² over the whole field (light outside the window is lost, not
//! ignored) and the overlap over a window of ±2.5 MFD around the fiber, where
//! the mode has fallen to e^−25 (below single precision). The mode is separable, so the overlap is
//! computed as rows then columns. η̂_max is the best η over the 25 × 25 grid
//! of 1 px trial positions around a centre (the star); R = η/η̂_max.

use crate::frame::{Point, StarField};
use ndarray::ArrayView2;
use num_complex::{Complex32, Complex64};
use std::collections::VecDeque;

/// Default mode-field diameter, pixels.
pub const DEFAULT_MFD: f64 = 9.0;
/// Half-side of the η̂_max trial grid (25 × 25 positions).
pub const GRID_HALF: i64 = 12;

/// Half-width of the overlap window for a mode of `mfd`, pixels.
fn half_window(mfd: f64) -> i64 {
    (2.5 * mfd).ceil().max(1.0) as i64
}

/// Σ|E|² of a field (8 f32 lanes per block of 1024 samples, blocks summed
/// in f64).
pub fn field_power(field: &StarField) -> f64 {
    let Some(s) = field.field.as_slice() else {
        return field.field.iter().map(|e| e.norm_sqr() as f64).sum();
    };
    let mut total = 0.0f64;
    for block in s.chunks(1024) {
        let mut acc = [0.0f32; 8];
        let chunks = block.chunks_exact(8);
        let rest = chunks.remainder();
        for c in chunks {
            for k in 0..8 {
                acc[k] += c[k].re * c[k].re + c[k].im * c[k].im;
            }
        }
        total += acc.iter().map(|&v| v as f64).sum::<f64>();
        total += rest.iter().map(|e| e.norm_sqr() as f64).sum::<f64>();
    }
    total
}

/// Samples of exp(−(x − c)²/w²) for x = x0 .. x0 + len − 1.
fn gauss(x0: i64, len: usize, c: f64, w: f64, out: &mut Vec<f32>) {
    out.clear();
    let inv = 1.0 / (w * w);
    out.extend((0..len).map(|i| {
        let d = (x0 + i as i64) as f64 - c;
        let g = (-(d * d) * inv).exp();
        // Flush what would be an f32 subnormal: arithmetic on subnormals
        // is two orders of magnitude slower on common CPUs.
        if g < 1e-30 { 0.0 } else { g as f32 }
    }));
}

/// Two 8-lane dot products sharing `g`: (Σ a·g, Σ b·g). Written with
/// fixed-size lanes so it vectorizes without reassociation flags.
fn dot2(a: &[f32], b: &[f32], g: &[f32]) -> (f32, f32) {
    let n = g.len().min(a.len()).min(b.len());
    let (a, b, g) = (&a[..n], &b[..n], &g[..n]);
    let mut sa = [0.0f32; 8];
    let mut sb = [0.0f32; 8];
    let full = n / 8 * 8;
    for ((x, y), w) in a[..full]
        .chunks_exact(8)
        .zip(b[..full].chunks_exact(8))
        .zip(g[..full].chunks_exact(8))
    {
        let x: &[f32; 8] = x.try_into().unwrap_or(&[0.0; 8]);
        let y: &[f32; 8] = y.try_into().unwrap_or(&[0.0; 8]);
        let w: &[f32; 8] = w.try_into().unwrap_or(&[0.0; 8]);
        for k in 0..8 {
            sa[k] += x[k] * w[k];
            sb[k] += y[k] * w[k];
        }
    }
    let (mut ra, mut rb): (f32, f32) = (sa.iter().sum(), sb.iter().sum());
    for k in full..n {
        ra += a[k] * g[k];
        rb += b[k] * g[k];
    }
    (ra, rb)
}

/// A rectangular window of a field in image pixels, clipped to the field.
struct Window {
    x0: i64,
    y0: i64,
    nx: usize,
    ny: usize,
}

fn window(field: &StarField, cx: i64, cy: i64, half: i64) -> Option<Window> {
    let (fy, fx) = field.field.dim();
    let (ox, oy) = (field.origin.0 as i64, field.origin.1 as i64);
    let x0 = (cx - half).max(ox);
    let x1 = (cx + half).min(ox + fx as i64 - 1);
    let y0 = (cy - half).max(oy);
    let y1 = (cy + half).min(oy + fy as i64 - 1);
    if x1 < x0 || y1 < y0 {
        return None;
    }
    Some(Window {
        x0,
        y0,
        nx: (x1 - x0 + 1) as usize,
        ny: (y1 - y0 + 1) as usize,
    })
}

/// Split the window into real and imaginary planes, row-major.
fn planes(field: &StarField, w: &Window, re: &mut Vec<f32>, im: &mut Vec<f32>) {
    re.clear();
    im.clear();
    let (ox, oy) = (field.origin.0 as i64, field.origin.1 as i64);
    for j in 0..w.ny {
        let y = (w.y0 + j as i64 - oy) as usize;
        let row = field.field.row(y);
        for i in 0..w.nx {
            let e: Complex32 = row[(w.x0 + i as i64 - ox) as usize];
            re.push(e.re);
            im.push(e.im);
        }
    }
}

/// |Σ E·M*|² and Σ|M|² for the mode at `at` (the fiber), single precision
/// field with f64 sums.
fn overlap_terms(field: &StarField, at: Point, mfd: f64) -> (f64, f64) {
    let half = half_window(mfd);
    let w = mfd / 2.0;
    let (cx, cy) = (at.x.round() as i64, at.y.round() as i64);
    let Some(win) = window(field, cx, cy, half) else {
        return (0.0, 0.0);
    };
    let (mut gx, mut gy) = (Vec::new(), Vec::new());
    gauss(win.x0, win.nx, at.x, w, &mut gx);
    gauss(win.y0, win.ny, at.y, w, &mut gy);
    let (mut re, mut im) = (Vec::new(), Vec::new());
    planes(field, &win, &mut re, &mut im);
    let (mut sr, mut si) = (0.0f64, 0.0f64);
    for j in 0..win.ny {
        let r = &re[j * win.nx..(j + 1) * win.nx];
        let m = &im[j * win.nx..(j + 1) * win.nx];
        let (a, b) = dot2(r, m, &gx);
        sr += (gy[j] * a) as f64;
        si += (gy[j] * b) as f64;
    }
    let mm = mode_power(&gx, &gy);
    (sr * sr + si * si, mm)
}

fn mode_power(gx: &[f32], gy: &[f32]) -> f64 {
    let sx: f64 = gx.iter().map(|&g| (g as f64).powi(2)).sum();
    let sy: f64 = gy.iter().map(|&g| (g as f64).powi(2)).sum();
    sx * sy
}

/// Coupling efficiency η of `field` into the mode of `mfd` at `at`.
pub fn eta(field: &StarField, at: Point, mfd: f64) -> f64 {
    eta_with_power(field, field_power(field), at, mfd)
}

/// η with Σ|E|² already known.
pub fn eta_with_power(field: &StarField, power: f64, at: Point, mfd: f64) -> f64 {
    let (num, mm) = overlap_terms(field, at, mfd);
    if power <= 0.0 || mm <= 0.0 {
        0.0
    } else {
        num / (power * mm)
    }
}

/// The flux coupled into the fiber, F·η = |Σ E·M*|² / Σ|M|², ADU.
pub fn coupled_flux(field: &StarField, at: Point, mfd: f64) -> f64 {
    let (num, mm) = overlap_terms(field, at, mfd);
    if mm <= 0.0 { 0.0 } else { num / mm }
}

/// η̂_max: the best η over the 25 × 25 grid of 1 px trial positions around
/// `centre`, and the trial position that gave it.
pub fn eta_max(field: &StarField, centre: Point, mfd: f64) -> (f64, Point) {
    eta_max_with_power(field, field_power(field), centre, mfd)
}

/// Lanes of the trial axis (25 trials padded for vector arithmetic).
const LANES: usize = 32;

/// η̂_max with Σ|E|² already known.
///
/// Trials sit at integer offsets, so every trial's 1-D mode is a slice of
/// one longer Gaussian. Both passes run with the 25 trials as the inner,
/// contiguous axis (axpy updates, which vectorize, instead of reductions).
pub fn eta_max_with_power(field: &StarField, power: f64, centre: Point, mfd: f64) -> (f64, Point) {
    let half = half_window(mfd);
    let w = mfd / 2.0;
    let (cx, cy) = (centre.x.round() as i64, centre.y.round() as i64);
    let Some(win) = window(field, cx, cy, half + GRID_HALF) else {
        return (0.0, centre);
    };
    if power <= 0.0 {
        return (0.0, centre);
    }
    let nt = (2 * GRID_HALF + 1) as usize;
    let (mut re, mut im) = (Vec::new(), Vec::new());
    planes(field, &win, &mut re, &mut im);
    // rev_x[s + ti] = mode of trial ti at window column x, s = nx − 1 − x.
    let rev_x = reversed_gauss(win.x0, win.nx, centre.x, w);
    let rev_y = reversed_gauss(win.y0, win.ny, centre.y, w);
    // Row pass: rows[j][ti] = Σ_x E(j, x) g_ti(x).
    let mut rows_re = vec![[0.0f32; LANES]; win.ny];
    let mut rows_im = vec![[0.0f32; LANES]; win.ny];
    for j in 0..win.ny {
        let (ar, ai) = (&mut rows_re[j], &mut rows_im[j]);
        for x in 0..win.nx {
            let s = win.nx - 1 - x;
            let g: &[f32; LANES] = lanes(&rev_x, s);
            let (er, ei) = (re[j * win.nx + x], im[j * win.nx + x]);
            for k in 0..LANES {
                ar[k] += er * g[k];
                ai[k] += ei * g[k];
            }
        }
    }
    // Column pass: acc[tj][ti] = Σ_j g_tj(j) rows[j][ti].
    let mut acc_re = vec![[0.0f32; LANES]; nt];
    let mut acc_im = vec![[0.0f32; LANES]; nt];
    for j in 0..win.ny {
        let s = win.ny - 1 - j;
        let gj: &[f32; LANES] = lanes(&rev_y, s);
        let (rr, ri) = (&rows_re[j], &rows_im[j]);
        for tj in 0..nt {
            let g = gj[tj];
            if g == 0.0 {
                continue;
            }
            let (ar, ai) = (&mut acc_re[tj], &mut acc_im[tj]);
            for k in 0..LANES {
                ar[k] += g * rr[k];
                ai[k] += g * ri[k];
            }
        }
    }
    let mode_x = trial_mode_power(&rev_x, win.nx, nt);
    let mode_y = trial_mode_power(&rev_y, win.ny, nt);
    let mut best = (f64::NEG_INFINITY, centre);
    for tj in 0..nt {
        for ti in 0..nt {
            let mm = mode_x[ti] * mode_y[tj];
            if mm <= 0.0 {
                continue;
            }
            let (sr, si) = (acc_re[tj][ti] as f64, acc_im[tj][ti] as f64);
            let e = (sr * sr + si * si) / (power * mm);
            if e > best.0 {
                let o = |t: usize| (t as i64 - GRID_HALF) as f64;
                best = (e, Point::new(centre.x + o(ti), centre.y + o(tj)));
            }
        }
    }
    (best.0.max(0.0), best.1)
}

/// The long Gaussian of the trial grid, reversed and zero-padded so that
/// `out[len − 1 − x + ti]` is trial ti's mode at window sample x
/// (trial ti centred at c + ti − GRID_HALF).
fn reversed_gauss(x0: i64, len: usize, c: f64, w: f64) -> Vec<f32> {
    let nt = (2 * GRID_HALF + 1) as usize;
    let mut big = Vec::new();
    // big[m] = exp(−((x0 − GRID_HALF + m) − c)²/w²), m = x + nt − 1 − ti.
    gauss(x0 - GRID_HALF, len + nt - 1, c, w, &mut big);
    big.reverse();
    big.resize(len + LANES, 0.0);
    big
}

fn lanes(v: &[f32], s: usize) -> &[f32; LANES] {
    const ZERO: [f32; LANES] = [0.0; LANES];
    v.get(s..s + LANES)
        .and_then(|sl| sl.try_into().ok())
        .unwrap_or(&ZERO)
}

/// Σ g_t² over the window for each trial t.
fn trial_mode_power(rev: &[f32], len: usize, nt: usize) -> Vec<f64> {
    (0..nt)
        .map(|t| {
            (0..len)
                .map(|x| (rev[len - 1 - x + t] as f64).powi(2))
                .sum()
        })
        .collect()
}

/// One frame's coupling figures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Coupling {
    /// η at the fiber.
    pub eta: f64,
    /// η̂_max around the star.
    pub eta_max: f64,
    /// Where η̂_max was found.
    pub best: Point,
    /// R = η / η̂_max (0 when η̂_max is 0).
    pub r: f64,
}

/// η at `fiber`, η̂_max around `star` and R, with Σ|E|² computed once.
pub fn coupling(field: &StarField, fiber: Point, star: Point, mfd: f64) -> Coupling {
    let power = field_power(field);
    let eta = eta_with_power(field, power, fiber, mfd);
    let (eta_max, best) = eta_max_with_power(field, power, star, mfd);
    Coupling {
        eta,
        eta_max,
        best,
        r: if eta_max > 0.0 { eta / eta_max } else { 0.0 },
    }
}

/// Double-precision |Σ E·M*|² / Σ|M|² and Σ|E|² for a field whose
/// `[[0, 0]]` sample sits at image pixel `origin` (x0, y0).
fn overlap_f64(
    field: ArrayView2<Complex64>,
    origin: (usize, usize),
    at: Point,
    mfd: f64,
) -> (f64, f64) {
    let (ny, nx) = field.dim();
    let half = half_window(mfd);
    let w2 = (mfd / 2.0).powi(2);
    let (ox, oy) = (origin.0 as i64, origin.1 as i64);
    let (cx, cy) = (at.x.round() as i64, at.y.round() as i64);
    let x0 = (cx - half).max(ox);
    let x1 = (cx + half).min(ox + nx as i64 - 1);
    let y0 = (cy - half).max(oy);
    let y1 = (cy + half).min(oy + ny as i64 - 1);
    let power: f64 = field.iter().map(|e| e.norm_sqr()).sum();
    if x1 < x0 || y1 < y0 {
        return (0.0, power);
    }
    let gx: Vec<f64> = (x0..=x1)
        .map(|x| (-((x as f64 - at.x).powi(2)) / w2).exp())
        .collect();
    let gy: Vec<f64> = (y0..=y1)
        .map(|y| (-((y as f64 - at.y).powi(2)) / w2).exp())
        .collect();
    let mut s = Complex64::new(0.0, 0.0);
    for (j, y) in (y0..=y1).enumerate() {
        let row = field.row((y - oy) as usize);
        let mut r = Complex64::new(0.0, 0.0);
        for (i, x) in (x0..=x1).enumerate() {
            r += row[(x - ox) as usize] * gx[i];
        }
        s += r * gy[j];
    }
    let mm: f64 = gx.iter().map(|g| g * g).sum::<f64>() * gy.iter().map(|g| g * g).sum::<f64>();
    (if mm > 0.0 { s.norm_sqr() / mm } else { 0.0 }, power)
}

/// Double-precision η (for the contamination experiment).
pub fn eta_f64(field: ArrayView2<Complex64>, origin: (usize, usize), at: Point, mfd: f64) -> f64 {
    let (cf, power) = overlap_f64(field, origin, at, mfd);
    if power > 0.0 { cf / power } else { 0.0 }
}

/// A moving average over the last `window` samples (10 for R(t)).
#[derive(Clone, Debug, PartialEq)]
pub struct MovingAverage {
    window: usize,
    buf: VecDeque<f64>,
    sum: f64,
}

impl Default for MovingAverage {
    fn default() -> Self {
        Self::new(10)
    }
}

impl MovingAverage {
    pub fn new(window: usize) -> Self {
        Self {
            window: window.max(1),
            buf: VecDeque::with_capacity(window.max(1)),
            sum: 0.0,
        }
    }

    /// Add a sample and return the current average. Non-finite samples are
    /// skipped.
    pub fn push(&mut self, v: f64) -> f64 {
        if v.is_finite() {
            if self.buf.len() == self.window
                && let Some(old) = self.buf.pop_front()
            {
                self.sum -= old;
            }
            self.buf.push_back(v);
            // Re-sum now and then so rounding cannot drift.
            self.sum = if self.buf.len() == self.window {
                self.buf.iter().sum()
            } else {
                self.sum + v
            };
        }
        self.value()
    }

    /// The average of the samples held (NaN when empty).
    pub fn value(&self) -> f64 {
        if self.buf.is_empty() {
            f64::NAN
        } else {
            self.sum / self.buf.len() as f64
        }
    }

    pub fn len(&self) -> usize {
        self.buf.len()
    }

    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    pub fn window(&self) -> usize {
        self.window
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_average_keeps_last_samples() {
        let mut m = MovingAverage::new(3);
        assert!(m.value().is_nan());
        m.push(1.0);
        m.push(2.0);
        assert_eq!(m.push(3.0), 2.0);
        assert_eq!(m.push(7.0), 4.0);
        assert_eq!(m.len(), 3);
    }
}
