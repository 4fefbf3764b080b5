//! Fiber coupling: the overlap of a star's focal field with the fiber's
//! Gaussian mode (paper §2.6, §3.1).
//!
//! Mode M(x, y) = exp(−r²/w²), w = MFD/2, centred at a continuous fiber
//! position. Coupling
//!
//! η = |Σ E·M*|² / (Σ|E|² Σ|M|²)
//!
//! with Σ|E|² over the whole field (light outside the window is lost, not
//! ignored) and the overlap over a window of ±3 MFD around the fiber, where
//! the mode has fallen to e^−36. The mode is separable, so the overlap is
//! computed as rows then columns. η̂_max is the best η over the 25 × 25 grid
//! of 1 px trial positions around a centre (the star); R = η/η̂_max.

use crate::core::frame::{Point, StarField};
use ndarray::ArrayView2;
use num_complex::{Complex32, Complex64};
use std::collections::VecDeque;

/// Default mode-field diameter, pixels.
pub const DEFAULT_MFD: f64 = 9.0;
/// Half-side of the η̂_max trial grid (25 × 25 positions).
pub const GRID_HALF: i64 = 12;

/// Half-width of the overlap window for a mode of `mfd`, pixels.
fn half_window(mfd: f64) -> i64 {
    (3.0 * mfd).ceil().max(1.0) as i64
}

/// Σ|E|² of a field (f64 accumulation in blocks).
pub fn field_power(field: &StarField) -> f64 {
    let mut total = 0.0f64;
    if let Some(s) = field.field.as_slice() {
        for chunk in s.chunks(64) {
            total += chunk.iter().map(|e| e.norm_sqr()).sum::<f32>() as f64;
        }
    } else {
        total = field.field.iter().map(|e| e.norm_sqr() as f64).sum();
    }
    total
}

/// Samples of exp(−(x − c)²/w²) for x = x0 .. x0 + len − 1.
fn gauss(x0: i64, len: usize, c: f64, w: f64, out: &mut Vec<f32>) {
    out.clear();
    let inv = 1.0 / (w * w);
    out.extend((0..len).map(|i| {
        let d = (x0 + i as i64) as f64 - c;
        (-(d * d) * inv).exp() as f32
    }));
}

/// An 8-lane dot product (vectorizes without reassociation flags).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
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
        sr += (gy[j] * dot(r, &gx)) as f64;
        si += (gy[j] * dot(m, &gx)) as f64;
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

/// η̂_max with Σ|E|² already known.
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
    let (mut re, mut im) = (Vec::new(), Vec::new());
    planes(field, &win, &mut re, &mut im);
    let nt = (2 * GRID_HALF + 1) as usize;
    // Row pass: for each trial x, the x-overlap of every window row.
    let mut rows_re = vec![0.0f32; nt * win.ny];
    let mut rows_im = vec![0.0f32; nt * win.ny];
    let mut gxs = Vec::with_capacity(nt);
    let mut g = Vec::new();
    for ti in 0..nt {
        let tx = centre.x + (ti as i64 - GRID_HALF) as f64;
        gauss(win.x0, win.nx, tx, w, &mut g);
        for j in 0..win.ny {
            let r = &re[j * win.nx..(j + 1) * win.nx];
            let m = &im[j * win.nx..(j + 1) * win.nx];
            rows_re[ti * win.ny + j] = dot(r, &g);
            rows_im[ti * win.ny + j] = dot(m, &g);
        }
        gxs.push(g.iter().map(|&v| (v as f64).powi(2)).sum::<f64>());
    }
    // Column pass.
    let mut best = (f64::NEG_INFINITY, centre);
    for tj in 0..nt {
        let ty = centre.y + (tj as i64 - GRID_HALF) as f64;
        gauss(win.y0, win.ny, ty, w, &mut g);
        let gy2: f64 = g.iter().map(|&v| (v as f64).powi(2)).sum();
        for ti in 0..nt {
            let sr = dot(&rows_re[ti * win.ny..(ti + 1) * win.ny], &g) as f64;
            let si = dot(&rows_im[ti * win.ny..(ti + 1) * win.ny], &g) as f64;
            let mm = gxs[ti] * gy2;
            if mm > 0.0 {
                let e = (sr * sr + si * si) / (power * mm);
                if e > best.0 {
                    let tx = centre.x + (ti as i64 - GRID_HALF) as f64;
                    best = (e, Point::new(tx, ty));
                }
            }
        }
    }
    (best.0.max(0.0), best.1)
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

/// Double-precision coupled flux F·η.
pub fn coupled_flux_f64(
    field: ArrayView2<Complex64>,
    origin: (usize, usize),
    at: Point,
    mfd: f64,
) -> f64 {
    overlap_f64(field, origin, at, mfd).0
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
