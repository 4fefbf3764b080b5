//! The telescope pupil and the focal-plane field E = FFT(pupil · e^{iφ}).
//!
//! The pupil is a disk (optionally centrally obstructed) of diameter
//! n/sampling samples on an n-point grid, so that λ/D is `sampling` image
//! pixels (default 256/6.3 ≈ 40.6 px, λ/D = 6.3 px, MFD 9 px = 1.43 λ/D).
//! The source position (x, y) is applied as a tilt phase
//! e^{2πi(u·x + v·y)/n} over pupil coordinates (u, v) measured from the
//! pupil centre, so the star lands exactly at (x, y) on the image, and the
//! field is real at its peak for an unaberrated pupil (no residual phase
//! ramp, which would spoil the overlap with the fiber mode).
//!
//! Speed: the pupil occupies only ~41 of 256 rows and columns, and the FFT
//! of a zero column is zero, so the first pass transforms only those
//! columns; the second pass is full. Plans and buffers are made once.

use crate::frame::Point;
use ndarray::{Array2, ArrayView2};
use num_complex::{Complex32, Complex64};
use rustfft::{Fft, FftPlanner};
use std::f64::consts::PI;
use std::sync::Arc;

/// A pupil on an n-point grid: amplitude over its bounding box.
#[derive(Clone, Debug)]
pub struct Pupil {
    /// FFT grid side (also the image side for the full-frame engine).
    pub n: usize,
    /// Pupil diameter, grid samples (= n / sampling).
    pub diameter: f64,
    /// Central obstruction, fraction of the diameter (0 = none).
    pub obstruction: f64,
    /// Grid index of the bounding box's first row and column.
    pub box0: usize,
    /// Amplitude (0 or 1) over the bounding box, `[[v, u]]`.
    pub amp: Array2<f32>,
}

impl Pupil {
    /// A disk of diameter `n / sampling` centred on grid sample n/2.
    pub fn new(n: usize, sampling: f64, obstruction: f64) -> Self {
        let diameter = n as f64 / sampling;
        let c = (n / 2) as f64;
        let r = diameter / 2.0;
        let half = r.floor() as usize;
        let box0 = n / 2 - half.min(n / 2);
        let side = (2 * half + 1).min(n);
        let amp = Array2::from_shape_fn((side, side), |(j, i)| {
            let (u, v) = ((box0 + i) as f64 - c, (box0 + j) as f64 - c);
            let rr = u.hypot(v);
            if rr <= r && rr >= obstruction * r {
                1.0
            } else {
                0.0
            }
        });
        Self {
            n,
            diameter,
            obstruction,
            box0,
            amp,
        }
    }

    /// Side of the bounding box, samples.
    pub fn side(&self) -> usize {
        self.amp.nrows()
    }

    /// Grid coordinate of the pupil centre.
    pub fn centre(&self) -> f64 {
        (self.n / 2) as f64
    }

    /// Number of open samples (Σ amp²).
    pub fn area(&self) -> f64 {
        self.amp.iter().map(|a| (a * a) as f64).sum()
    }

    /// Pupil coordinates (u, v) from the centre of box sample (i, j).
    pub fn coords(&self, i: usize, j: usize) -> (f64, f64) {
        let c = self.centre();
        ((self.box0 + i) as f64 - c, (self.box0 + j) as f64 - c)
    }

    /// Diffraction-limited peak intensity of a star of `flux` (Σ|E|² = flux):
    /// flux · (Σ amp)² / (n² Σ amp²).
    pub fn peak_fraction(&self) -> f64 {
        let s: f64 = self.amp.iter().map(|&a| a as f64).sum();
        s * s / ((self.n * self.n) as f64 * self.area())
    }
}

/// Remove piston and tip/tilt (least squares over the open pupil) from
/// `phase` (box-sized), times `gain` for the tilt (1 = full removal).
pub fn remove_tilt(pupil: &Pupil, phase: &mut Array2<f32>, gain: f64) {
    let side = pupil.side();
    let (mut s, mut su, mut sv, mut suu, mut svv, mut sp, mut spu, mut spv) =
        (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for j in 0..side {
        for i in 0..side {
            let a = pupil.amp[[j, i]] as f64;
            if a == 0.0 {
                continue;
            }
            let (u, v) = pupil.coords(i, j);
            let p = phase[[j, i]] as f64;
            s += 1.0;
            su += u;
            sv += v;
            suu += u * u;
            svv += v * v;
            sp += p;
            spu += p * u;
            spv += p * v;
        }
    }
    if s == 0.0 {
        return;
    }
    // The disk is symmetric about its centre, so u, v and 1 are orthogonal.
    let mean = sp / s;
    let tu = if suu > 0.0 {
        (spu - mean * su) / suu
    } else {
        0.0
    };
    let tv = if svv > 0.0 {
        (spv - mean * sv) / svv
    } else {
        0.0
    };
    for j in 0..side {
        for i in 0..side {
            let (u, v) = pupil.coords(i, j);
            phase[[j, i]] -= (mean + gain * (tu * u + tv * v)) as f32;
        }
    }
}

/// Single-precision focal-field engine for one pupil, with plans and
/// buffers made once.
///
/// The pupil is non-zero only in a `side × side` box, so the first pass
/// transforms just its `side` columns (along y) and the second pass all n
/// rows (along x), writing row-major output with no transpose. Placing each
/// sample at its pupil coordinate modulo n (rather than at its grid index)
/// removes the phase ramp of a pupil centred at n/2.
pub struct PsfEngine {
    pupil: Pupil,
    fft: Arc<dyn Fft<f32>>,
    scratch: Vec<Complex32>,
    /// First pass: `side` columns of length n, column-major.
    cols: Vec<Complex32>,
    /// Second pass: the n × n field, row-major.
    rows: Vec<Complex32>,
    tx: Vec<Complex32>,
    ty: Vec<Complex32>,
    /// Wrapped grid index of each box row/column: (box0 + i − n/2) mod n.
    wrap: Vec<usize>,
}

impl PsfEngine {
    pub fn new(pupil: Pupil) -> Self {
        let n = pupil.n;
        let fft = FftPlanner::<f32>::new().plan_fft_forward(n);
        let side = pupil.side();
        let wrap = (0..side)
            .map(|i| (pupil.box0 + i + n - n / 2) % n)
            .collect();
        Self {
            scratch: vec![Complex32::new(0.0, 0.0); fft.get_inplace_scratch_len()],
            cols: vec![Complex32::new(0.0, 0.0); side * n],
            rows: vec![Complex32::new(0.0, 0.0); n * n],
            tx: vec![Complex32::new(0.0, 0.0); side],
            ty: vec![Complex32::new(0.0, 0.0); side],
            wrap,
            fft,
            pupil,
        }
    }

    pub fn pupil(&self) -> &Pupil {
        &self.pupil
    }

    /// Grid side.
    pub fn n(&self) -> usize {
        self.pupil.n
    }

    /// The field of a star of `flux` at grid position `pos` through the
    /// pupil phase `phase` (box-sized, radians) into `out` (n·n, row-major
    /// `[ky·n + kx]`). Σ|E|² = flux.
    fn compute(&mut self, phase: ArrayView2<f32>, pos: Point, flux: f64, out: &mut [Complex32]) {
        let n = self.pupil.n;
        let side = self.pupil.side();
        let k = 2.0 * PI / n as f64;
        for i in 0..side {
            let (u, v) = self.pupil.coords(i, i);
            self.tx[i] = Complex32::from_polar(1.0, (k * u * pos.x) as f32);
            self.ty[i] = Complex32::from_polar(1.0, (k * v * pos.y) as f32);
        }
        let norm = (flux / ((n * n) as f64 * self.pupil.area())).sqrt() as f32;
        let zero = Complex32::new(0.0, 0.0);
        // Pass 1: the pupil's columns, transformed along y.
        for i in 0..side {
            let col = &mut self.cols[i * n..(i + 1) * n];
            col.fill(zero);
            let txi = self.tx[i] * norm;
            for j in 0..side {
                let a = self.pupil.amp[[j, i]];
                if a != 0.0 {
                    let e = Complex32::from_polar(a, phase[[j, i]]);
                    col[self.wrap[j]] = e * txi * self.ty[j];
                }
            }
        }
        self.fft
            .process_with_scratch(&mut self.cols, &mut self.scratch);
        // Pass 2: every row, transformed along x, straight into `out`.
        for (ky, row) in out.chunks_exact_mut(n).enumerate() {
            row.fill(zero);
            for i in 0..side {
                row[self.wrap[i]] = self.cols[i * n + ky];
            }
        }
        self.fft.process_with_scratch(out, &mut self.scratch);
    }

    /// The field on the full n × n grid into `field` (`[[ky, kx]]`) and its
    /// intensity added to `image` (if given). Both must be n × n.
    pub fn render(
        &mut self,
        phase: ArrayView2<f32>,
        pos: Point,
        flux: f64,
        field: &mut Array2<Complex32>,
        image: Option<&mut Array2<f32>>,
    ) {
        let n = self.pupil.n;
        assert_eq!(field.dim(), (n, n), "field buffer must be n × n");
        match field.as_slice_mut() {
            Some(out) => self.compute(phase, pos, flux, out),
            None => {
                let mut buf = std::mem::take(&mut self.rows);
                self.compute(phase, pos, flux, &mut buf);
                for (d, s) in field.iter_mut().zip(&buf) {
                    *d = *s;
                }
                self.rows = buf;
            }
        }
        if let Some(img) = image {
            img.zip_mut_with(field, |i, e| *i += e.norm_sqr());
        }
    }

    /// Intensity only, written (not added) into `out` (n × n).
    pub fn intensity(
        &mut self,
        phase: ArrayView2<f32>,
        pos: Point,
        flux: f64,
        out: &mut Array2<f32>,
    ) {
        let mut buf = std::mem::take(&mut self.rows);
        self.compute(phase, pos, flux, &mut buf);
        for (d, s) in out.iter_mut().zip(&buf) {
            *d = s.norm_sqr();
        }
        self.rows = buf;
    }
}

/// Double-precision focal field on an `n × n` grid (λ/D = `sampling` px)
/// of a star of `flux` at `pos` through `phase` (a function of the pupil
/// coordinates (u, v) in grid samples from the pupil centre, radians).
/// Σ|E|² = flux. For the contamination experiment, where the companion's
/// overlap is ~1e-5 of the target's and single precision would floor it.
pub fn field_f64(
    n: usize,
    sampling: f64,
    obstruction: f64,
    phase: impl Fn(f64, f64) -> f64,
    pos: Point,
    flux: f64,
) -> Array2<Complex64> {
    let pupil = Pupil::new(n, sampling, obstruction);
    let side = pupil.side();
    let k = 2.0 * PI / n as f64;
    let mut buf = vec![Complex64::new(0.0, 0.0); n * n];
    let norm = (flux / ((n * n) as f64 * pupil.area())).sqrt();
    for j in 0..side {
        for i in 0..side {
            let a = pupil.amp[[j, i]] as f64;
            if a == 0.0 {
                continue;
            }
            let (u, v) = pupil.coords(i, j);
            let ph = phase(u, v) + k * (u * pos.x + v * pos.y);
            buf[(pupil.box0 + j) * n + pupil.box0 + i] = Complex64::from_polar(a * norm, ph);
        }
    }
    super::screen::fft2_inplace(&mut buf, n);
    Array2::from_shape_fn((n, n), |(ky, kx)| {
        let v = buf[ky * n + kx];
        if (kx + ky) % 2 == 0 { v } else { -v }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flux_is_conserved_and_peak_lands_on_position() {
        let pupil = Pupil::new(256, 6.3, 0.0);
        let side = pupil.side();
        let mut eng = PsfEngine::new(pupil.clone());
        let phase = Array2::zeros((side, side));
        let mut field = Array2::zeros((256, 256));
        let mut img = Array2::zeros((256, 256));
        eng.render(
            phase.view(),
            Point::new(100.0, 60.0),
            1000.0,
            &mut field,
            Some(&mut img),
        );
        let tot: f64 = img.iter().map(|&v| v as f64).sum();
        assert!((tot - 1000.0).abs() < 1e-2, "{tot}");
        let peak = img[[60, 100]] as f64;
        assert!((peak / 1000.0 - pupil.peak_fraction()).abs() < 1e-6);
        assert!(field[[60, 100]].im.abs() < 1e-3 * field[[60, 100]].re);
        let f64field = field_f64(256, 6.3, 0.0, |_, _| 0.0, Point::new(100.0, 60.0), 1000.0);
        assert!((f64field[[60, 100]].re - field[[60, 100]].re as f64).abs() < 1e-3);
    }
}
