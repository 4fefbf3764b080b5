//! The Fourier model's AO residual as a pupil phase that evolves in time.
//!
//! Three parts, all from one seed:
//! - the fitting error: the atmosphere's own FFT screen with the control
//!   region removed (the same random draw as the uncorrected screen, so
//!   AO on and AO off see the same sky), in frozen flow with the wind;
//! - the corrected region: a periodic screen over the pupil whose Fourier
//!   coefficients follow the residual PSD of `fourier_ao` (servo lag, noise,
//!   aliasing), plus three levels of subharmonics; each coefficient is a
//!   first-order autoregressive process, c ← a·e^{2πi f·v dt}·c +
//!   √(1 − a²)·σ·w with a = e^{−dt/τ}: it flows with the wind and boils at
//!   the loop's rejection bandwidth (τ = 1/(2π f_bw)), which keeps its PSD
//!   exactly stationary at any time step;
//! - image motion: with a tip/tilt loop, the tilt of the two screens is
//!   removed and replaced by the loop's residual, an integrator run at its
//!   own rate on the uncorrected atmosphere's tilt (looked up in a
//!   `TiltMap`) plus vibration lines.
//!
//! The fitting-error screen is sampled at whole-pixel translations, since
//! bilinear interpolation would smooth exactly the high frequencies that
//! make the halo (the snapped position is at most half a pupil pixel from
//! the true one).

use super::fourier_ao::{FourierAo, Integrator, ResidualPsd};
use super::optics::Pupil;
use super::screen::{PhaseScreen, ScreenParams, TiltMap, subharmonic_cells};
use ndarray::Array2;
use num_complex::Complex64;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rustfft::{Fft, FftPlanner};
use std::collections::VecDeque;
use std::f64::consts::PI;
use std::sync::Arc;

const INSIDE_STREAM: u64 = 0x494e_5349_4445;
const VIBRATION_STREAM: u64 = 0x5649_4252;

fn complex_normal(rng: &mut ChaCha8Rng) -> Complex64 {
    let re: f64 = StandardNormal.sample(rng);
    let im: f64 = StandardNormal.sample(rng);
    Complex64::new(re, im)
}

/// One Fourier mode of the corrected region: frequency, √PSD·Δf and its
/// current complex amplitude (the phase is Re(c e^{2πi f·x})).
#[derive(Clone, Copy, Debug)]
struct Mode {
    kx: usize,
    ky: usize,
    fx: f64,
    fy: f64,
    sigma: f64,
    c: Complex64,
}

/// The corrected region's residual: a periodic m × m screen plus
/// subharmonics, evolving as described in the module header.
pub struct InsideScreen {
    m: usize,
    modes: Vec<Mode>,
    subs: Vec<Mode>,
    tau: f64,
    wind: (f64, f64),
    fft: Arc<dyn Fft<f64>>,
    buf: Vec<Complex64>,
    tbuf: Vec<Complex64>,
    rows: Vec<usize>,
    ex: Vec<[f32; 2]>,
    ey: Vec<[f32; 2]>,
}

impl InsideScreen {
    /// The screen of `psd` on an `m`-point grid (m ≥ the pupil's side).
    pub fn new(psd: &ResidualPsd, m: usize, subharmonics: bool, rng: &mut ChaCha8Rng) -> Self {
        let df = 1.0 / m as f64;
        let signed = |k: usize| {
            if k < m.div_ceil(2) {
                k as f64
            } else {
                k as f64 - m as f64
            }
        };
        let mut modes = Vec::new();
        for ky in 0..m {
            for kx in 0..m {
                let (fx, fy) = (signed(kx) * df, signed(ky) * df);
                if (kx == 0 && ky == 0) || !psd.inside(fx, fy) {
                    continue;
                }
                let sigma = psd.residual(fx, fy).sqrt() * df;
                modes.push(Mode {
                    kx,
                    ky,
                    fx,
                    fy,
                    sigma,
                    c: complex_normal(rng) * sigma,
                });
            }
        }
        let mut subs = Vec::new();
        if subharmonics && psd.control_radius() > 0.0 {
            for (fx, fy, sigma) in subharmonic_cells(df, |fx, fy| psd.residual(fx, fy)) {
                subs.push(Mode {
                    kx: 0,
                    ky: 0,
                    fx,
                    fy,
                    sigma,
                    c: complex_normal(rng) * sigma,
                });
            }
        }
        Self {
            m,
            modes,
            subs,
            tau: psd.correlation_time(),
            wind: psd.wind,
            fft: FftPlanner::new().plan_fft_inverse(m),
            buf: vec![Complex64::new(0.0, 0.0); m * m],
            tbuf: vec![Complex64::new(0.0, 0.0); m * m],
            rows: Vec::new(),
            ex: Vec::new(),
            ey: Vec::new(),
        }
    }

    /// The correlation time of the boiling, seconds.
    pub fn correlation_time(&self) -> f64 {
        self.tau
    }

    /// Advance by `dt` seconds.
    pub fn evolve(&mut self, dt: f64, rng: &mut ChaCha8Rng) {
        if dt <= 0.0 {
            return;
        }
        let a = (-dt / self.tau).exp();
        let b = (1.0 - a * a).max(0.0).sqrt();
        let (vx, vy) = self.wind;
        for md in self.modes.iter_mut().chain(self.subs.iter_mut()) {
            let rot = Complex64::from_polar(a, 2.0 * PI * (md.fx * vx + md.fy * vy) * dt);
            md.c = md.c * rot + complex_normal(rng) * (b * md.sigma);
        }
    }

    /// Add the phase over the box (`out[[j, i]]`, i, j < m) to `out`.
    ///
    /// Σ c e^{+2πi k·x/m} by inverse FFTs along x of just the rows that
    /// hold modes, then along y of just the box's columns; the
    /// subharmonics as a sum of separable products.
    pub fn add_to(&mut self, out: &mut Array2<f32>) {
        let m = self.m;
        let (ny, nx) = out.dim();
        let (ny, nx) = (ny.min(m), nx.min(m));
        let zero = Complex64::new(0.0, 0.0);
        // Rows with modes, in `rows`; each row's transform in `buf`.
        self.rows.clear();
        for md in &self.modes {
            if !self.rows.contains(&md.ky) {
                self.rows.push(md.ky);
            }
        }
        let nr = self.rows.len();
        self.buf[..nr * m].fill(zero);
        for md in &self.modes {
            if let Some(r) = self.rows.iter().position(|&k| k == md.ky) {
                self.buf[r * m + md.kx] = md.c;
            }
        }
        self.fft.process(&mut self.buf[..nr * m]);
        for i in 0..nx {
            let col = &mut self.tbuf[i * m..(i + 1) * m];
            col.fill(zero);
            for (r, &ky) in self.rows.iter().enumerate() {
                col[ky] = self.buf[r * m + i];
            }
        }
        self.fft.process(&mut self.tbuf[..nx * m]);
        let subs = &self.subs;
        // Subharmonics: Re(Σ_s (c_s e^{iθx_i}) e^{iθy_j}), in f32.
        let ns = subs.len();
        self.ex.resize(ns * nx, [0.0; 2]);
        self.ey.resize(ns * ny, [0.0; 2]);
        for (s, md) in subs.iter().enumerate() {
            // e^{iθi} by recurrence (|θ| ≤ 2π/(3m): no error to speak of
            // over a pupil).
            let (wx, wy) = (
                Complex64::from_polar(1.0, 2.0 * PI * md.fx),
                Complex64::from_polar(1.0, 2.0 * PI * md.fy),
            );
            let mut e = md.c;
            for i in 0..nx {
                self.ex[s * nx + i] = [e.re as f32, e.im as f32];
                e *= wx;
            }
            let mut e = Complex64::new(1.0, 0.0);
            for j in 0..ny {
                self.ey[j * ns + s] = [e.re as f32, e.im as f32];
                e *= wy;
            }
        }
        let mut row = vec![0.0f32; nx];
        for j in 0..ny {
            for (i, r) in row.iter_mut().enumerate() {
                *r = self.tbuf[i * m + j].re as f32;
            }
            for s in 0..ns {
                let [yr, yi] = self.ey[j * ns + s];
                let ex = &self.ex[s * nx..(s + 1) * nx];
                for (r, x) in row.iter_mut().zip(ex) {
                    *r += x[0] * yr - x[1] * yi;
                }
            }
            for (o, r) in out.row_mut(j).iter_mut().zip(&row) {
                *o += r;
            }
        }
    }

    /// Σ σ², the variance the screen carries, rad².
    pub fn variance(&self) -> f64 {
        self.modes
            .iter()
            .chain(&self.subs)
            .map(|m| m.sigma * m.sigma)
            .sum()
    }

    /// Each grid mode's (fx, fy, current complex amplitude).
    pub fn coefficients(&self) -> Vec<(f64, f64, Complex64)> {
        self.modes.iter().map(|m| (m.fx, m.fy, m.c)).collect()
    }
}

/// A vibration line as the loop sees it: rad per pupil pixel.
#[derive(Clone, Copy, Debug)]
struct Line {
    omega: f64,
    peak: f64,
    dir: (f64, f64),
    phase: f64,
}

/// A tip/tilt loop run at its own rate on the atmosphere's tilt.
pub struct TipTiltState {
    lp: Integrator,
    lines: Vec<Line>,
    /// Next loop step.
    k: u64,
    /// Command (x, y) acting now, rad per pupil pixel.
    c: (f64, f64),
    /// Command acting from the next step on.
    next: (f64, f64),
    /// Residuals of the last steps, newest last.
    hist: VecDeque<(f64, f64)>,
}

/// The image motion of vibration lines at time `t`, rad per pupil pixel.
fn vibration(lines: &[Line], t: f64) -> (f64, f64) {
    let mut v = (0.0, 0.0);
    for l in lines {
        let a = l.peak * (l.omega * t + l.phase).sin();
        v.0 += a * l.dir.0;
        v.1 += a * l.dir.1;
    }
    v
}

impl TipTiltState {
    fn vibration(&self, t: f64) -> (f64, f64) {
        vibration(&self.lines, t)
    }

    /// Run the loop's steps up to time `t` on the input `tilt(t)`, and
    /// return the residual at `t` (the newest command held).
    fn residual(&mut self, t: f64, tilt: impl Fn(f64) -> (f64, f64)) -> (f64, f64) {
        let rate = self.lp.rate;
        let input = |s: &Self, tk: f64| {
            let (a, v) = (tilt(tk), s.vibration(tk));
            (a.0 + v.0, a.1 + v.1)
        };
        while self.k as f64 / rate <= t {
            let tk = self.k as f64 / rate;
            // The command computed at the last step acts from this one on.
            self.c = self.next;
            let u = input(self, tk);
            self.hist.push_back((u.0 - self.c.0, u.1 - self.c.1));
            if self.hist.len() > 16 {
                self.hist.pop_front();
            }
            // c_{k+1} = c_k + g r_{k+1−δ} (G = g z^{−δ}/(1 − z^{−1})), the
            // residual between two steps interpolated for a fractional δ.
            let back = self.lp.delay - 1.0;
            let newest = self.hist.len() as f64 - 1.0;
            let pos = newest - back;
            if pos >= 0.0 {
                let i0 = pos.floor() as usize;
                let i1 = (i0 + 1).min(self.hist.len() - 1);
                let w = pos - i0 as f64;
                let (a, b) = (self.hist[i0], self.hist[i1]);
                let r = (a.0 * (1.0 - w) + b.0 * w, a.1 * (1.0 - w) + b.1 * w);
                self.next.0 = self.c.0 + self.lp.gain * r.0;
                self.next.1 = self.c.1 + self.lp.gain * r.1;
            } else {
                self.next = self.c;
            }
            self.k += 1;
        }
        let u = input(self, t);
        (u.0 - self.c.0, u.1 - self.c.1)
    }
}

/// Piston and tilt over an open pupil, fitted and replaced in two passes
/// over flat arrays (the same least-squares fit as `remove_tilt`).
struct Retilt {
    u: Vec<f32>,
    v: Vec<f32>,
    open: Vec<bool>,
    suu: f64,
    svv: f64,
    count: f64,
}

impl Retilt {
    fn new(pupil: &Pupil) -> Self {
        let side = pupil.side();
        let (mut u, mut v, mut open) = (Vec::new(), Vec::new(), Vec::new());
        let (mut suu, mut svv, mut count) = (0.0, 0.0, 0.0);
        for j in 0..side {
            for i in 0..side {
                let (a, b) = pupil.coords(i, j);
                let o = pupil.amp[[j, i]] != 0.0;
                if o {
                    suu += a * a;
                    svv += b * b;
                    count += 1.0;
                }
                u.push(a as f32);
                v.push(b as f32);
                open.push(o);
            }
        }
        Self {
            u,
            v,
            open,
            suu,
            svv,
            count,
        }
    }

    /// Add the tilt `tilt` (rad per pupil pixel) to `phase` (box-sized).
    fn add(&self, phase: &mut Array2<f32>, tilt: (f64, f64)) {
        let (a, b) = (tilt.0 as f32, tilt.1 as f32);
        for ((p, u), v) in phase.iter_mut().zip(&self.u).zip(&self.v) {
            *p += a * u + b * v;
        }
    }

    /// Remove piston and tilt from `phase` (box-sized, row-major) and put
    /// the tilt `tilt` (rad per pupil pixel) in their place.
    fn apply(&self, phase: &mut [f32], tilt: (f64, f64)) {
        let (mut sp, mut spu, mut spv) = (0.0f64, 0.0f64, 0.0f64);
        for (((p, u), v), o) in phase.iter().zip(&self.u).zip(&self.v).zip(&self.open) {
            if *o {
                let p = *p as f64;
                sp += p;
                spu += p * *u as f64;
                spv += p * *v as f64;
            }
        }
        if self.count == 0.0 {
            return;
        }
        // The disk is symmetric about its centre: Σu = Σv = 0.
        let mean = (sp / self.count) as f32;
        let du = (spu / self.suu - tilt.0) as f32;
        let dv = (spv / self.svv - tilt.1) as f32;
        for ((p, u), v) in phase.iter_mut().zip(&self.u).zip(&self.v) {
            *p -= mean + du * u + dv * v;
        }
    }
}

/// The whole residual: fitting error, corrected region, image motion.
pub struct AoResidual {
    psd: ResidualPsd,
    outside: PhaseScreen,
    full: PhaseScreen,
    inside: InsideScreen,
    tt: Option<(TipTiltState, TiltMap)>,
    /// Vibration lines with the tip/tilt loop off: added as they are.
    open_lines: Vec<Line>,
    retilt: Retilt,
    rng: ChaCha8Rng,
    t: f64,
}

impl AoResidual {
    /// The residual of `ao` on the atmosphere `atm` (its r0, L0, grid
    /// size and subharmonics; lengths in pupil-grid pixels) behind `pupil`,
    /// with `wind` in pixels per second, from `seed`.
    pub fn new(
        ao: &FourierAo,
        atm: ScreenParams,
        pupil: &Pupil,
        wind: (f64, f64),
        seed: u64,
    ) -> Self {
        let psd = ResidualPsd::new(ao, atm.r0, atm.l0, pupil.diameter, wind);
        let full = PhaseScreen::from_seed(
            ScreenParams {
                highpass: 0.0,
                ..atm
            },
            seed,
        );
        // The same draw with the control region taken out (the grid
        // coefficients come from the generator in the same order).
        let outside = PhaseScreen::from_seed(
            ScreenParams {
                highpass: psd.control_radius(),
                ..atm
            },
            seed,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ INSIDE_STREAM);
        let m = pupil.side().next_power_of_two();
        let inside = InsideScreen::new(&psd, m, atm.subharmonics, &mut rng);
        // The vibration lines, whether the loop runs or not (off, they move
        // the image uncorrected).
        let l = &ao.tip_tilt;
        let mut vr = ChaCha8Rng::seed_from_u64(seed ^ VIBRATION_STREAM);
        let per_lambda_over_d = 2.0 * PI / pupil.diameter;
        let lines: Vec<Line> = l
            .vibrations
            .iter()
            .map(|v| {
                let a = v.angle.to_radians();
                Line {
                    omega: 2.0 * PI * v.frequency,
                    peak: v.amplitude * std::f64::consts::SQRT_2 * per_lambda_over_d,
                    dir: (a.cos(), a.sin()),
                    phase: vr.random_range(0.0..2.0 * PI),
                }
            })
            .collect();
        let tt = l.enabled.then(|| {
            let side = pupil.side();
            let (mut suu, mut svv) = (0.0, 0.0);
            for j in 0..side {
                for i in 0..side {
                    if pupil.amp[[j, i]] != 0.0 {
                        let (u, v) = pupil.coords(i, j);
                        suu += u * u;
                        svv += v * v;
                    }
                }
            }
            let weight = |axis: usize| {
                Array2::from_shape_fn((side, side), |(j, i)| {
                    if pupil.amp[[j, i]] == 0.0 {
                        return 0.0;
                    }
                    let (u, v) = pupil.coords(i, j);
                    if axis == 0 { u / suu } else { v / svv }
                })
            };
            let map = full.tilt_map(&weight(0), &weight(1));
            (
                TipTiltState {
                    lp: Integrator {
                        rate: l.rate,
                        gain: l.gain,
                        delay: l.delay,
                    },
                    lines: lines.clone(),
                    k: 0,
                    c: (0.0, 0.0),
                    next: (0.0, 0.0),
                    hist: VecDeque::new(),
                },
                map,
            )
        });
        let open_lines = if l.enabled { Vec::new() } else { lines };
        Self {
            open_lines,
            psd,
            outside,
            full,
            inside,
            tt,
            retilt: Retilt::new(pupil),
            rng,
            t: 0.0,
        }
    }

    pub fn psd(&self) -> &ResidualPsd {
        &self.psd
    }

    pub fn inside(&self) -> &InsideScreen {
        &self.inside
    }

    /// The frozen-flow translation at time `t`, whole pixels.
    fn shift(&self, t: f64) -> (f64, f64) {
        ((self.psd.wind.0 * t).round(), (self.psd.wind.1 * t).round())
    }

    /// The residual phase at time `t` (seconds, not before the last call)
    /// over the pupil's box into `out`.
    pub fn phase_at(&mut self, t: f64, out: &mut Array2<f32>) {
        let dt = t - self.t;
        self.inside.evolve(dt, &mut self.rng);
        self.t = self.t.max(t);
        let (sx, sy) = self.shift(t);
        self.outside.sample_into(sx, sy, 1.0, out);
        self.inside.add_to(out);
        if let Some((tt, map)) = &mut self.tt {
            let wind = self.psd.wind;
            let r = tt.residual(t, |tk| map.at((wind.0 * tk, wind.1 * tk)));
            match out.as_slice_mut() {
                Some(flat) => self.retilt.apply(flat, r),
                None => {
                    let mut flat: Vec<f32> = out.iter().copied().collect();
                    self.retilt.apply(&mut flat, r);
                    for (o, f) in out.iter_mut().zip(flat) {
                        *o = f;
                    }
                }
            }
        } else if !self.open_lines.is_empty() {
            let v = vibration(&self.open_lines, t);
            self.retilt.add(out, v);
        }
    }

    /// The uncorrected atmosphere's phase at time `t` into `out` (the AO-off
    /// image of the same sky).
    pub fn uncorrected_at(&self, t: f64, out: &mut Array2<f32>) {
        let (sx, sy) = self.shift(t);
        self.full.sample_into(sx, sy, 1.0, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::fourier_ao::TipTiltLoop;
    use crate::sim::optics::remove_tilt;

    fn setup() -> (FourierAo, ScreenParams, Pupil) {
        let pupil = Pupil::new(256, 6.3, 0.0);
        let d = pupil.diameter;
        let atm = ScreenParams {
            n: 256,
            r0: d / 11.0,
            l0: 10.0 * d,
            subharmonics: true,
            highpass: 0.0,
        };
        (FourierAo::default(), atm, pupil)
    }

    #[test]
    fn tilt_map_equals_the_fitted_tilt_of_the_sampled_phase() {
        let (ao, atm, pupil) = setup();
        let r = AoResidual::new(&ao, atm, &pupil, (40.0, 26.0), 5);
        let side = pupil.side();
        let d = pupil.diameter;
        for t in [0.0, 0.3, 1.7] {
            let mut ph = Array2::zeros((side, side));
            // At whole-pixel translations the map and the fit agree exactly.
            r.uncorrected_at(t, &mut ph);
            let (sx, sy) = r.shift(t);
            let (mx, my) = r.tt.as_ref().unwrap().1.at((sx, sy));
            let mut fit = ph.clone();
            remove_tilt(&pupil, &mut fit, 1.0);
            // The removed tilt, read back at the pupil's edge.
            let (i, j) = (side - 1, side / 2);
            let (u, _) = pupil.coords(i, j);
            let (i0, _) = (0, side / 2);
            let (u0, _) = pupil.coords(i0, j);
            let removed = ((ph[[j, i]] - fit[[j, i]]) - (ph[[j, i0]] - fit[[j, i0]])) as f64;
            let fitted = removed / (u - u0);
            assert!(
                (fitted - mx).abs() < 1e-3 * (2.0 * PI / d),
                "{t}: {fitted} vs {mx}"
            );
            // And along y, between the top and bottom of the middle column.
            let (ic, jt, jb) = (side / 2, side - 1, 0);
            let (_, vt) = pupil.coords(ic, jt);
            let (_, vb) = pupil.coords(ic, jb);
            let removed = ((ph[[jt, ic]] - fit[[jt, ic]]) - (ph[[jb, ic]] - fit[[jb, ic]])) as f64;
            let fitted = removed / (vt - vb);
            assert!(
                (fitted - my).abs() < 1e-3 * (2.0 * PI / d),
                "{t}: {fitted} vs {my}"
            );
            assert!(my.abs() > 1e-3 * (2.0 * PI / d), "a tilt to compare: {my}");
        }
    }

    #[test]
    fn tip_tilt_loop_rejects_slow_tilt_and_passes_fast_vibration() {
        let (mut ao, atm, pupil) = setup();
        ao.tip_tilt = TipTiltLoop {
            vibrations: vec![],
            ..TipTiltLoop::default()
        };
        let mut r = AoResidual::new(&ao, atm, &pupil, (40.0, 26.0), 9);
        let (tt, map) = r.tt.as_mut().unwrap();
        let (mut s_in, mut s_out) = (0.0, 0.0);
        let n = 2000;
        for k in 0..n {
            let t = 0.2 + k as f64 * 1e-3;
            let u = map.at((40.0 * t, 26.0 * t));
            let res = tt.residual(t, |tk| map.at((40.0 * tk, 26.0 * tk)));
            s_in += u.0 * u.0;
            s_out += res.0 * res.0;
        }
        // The atmosphere's tilt varies at ~v/D (1 Hz); a loop with a
        // bandwidth of tens of Hz leaves well under 1% of its variance.
        assert!(s_out < 0.01 * s_in, "{s_out} vs {s_in}");
    }

    #[test]
    fn a_vibration_line_is_left_as_the_loop_rejects_it() {
        // With no atmosphere, a line at ν leaves an rms of amplitude ×
        // |E(ν)|: below the bandwidth it is mostly removed, above it
        // passes (and is amplified near the crossing).
        let d = 40.6;
        for (nu, amp) in [(5.0, 0.2), (60.0, 0.1), (200.0, 0.1)] {
            let lp = Integrator {
                rate: 500.0,
                gain: 0.4,
                delay: 2.0,
            };
            let mut tt = TipTiltState {
                lp,
                lines: vec![Line {
                    omega: 2.0 * PI * nu,
                    peak: amp * std::f64::consts::SQRT_2 * 2.0 * PI / d,
                    dir: (1.0, 0.0),
                    phase: 0.3,
                }],
                k: 0,
                c: (0.0, 0.0),
                next: (0.0, 0.0),
                hist: VecDeque::new(),
            };
            let (mut s2, mut k) = (0.0, 0.0);
            for i in 0..20_000 {
                let t = i as f64 / 500.0;
                let r = tt.residual(t, |_| (0.0, 0.0));
                if t > 2.0 {
                    s2 += r.0 * r.0;
                    k += 1.0;
                }
            }
            let rms = (s2 / k).sqrt() * d / (2.0 * PI);
            let want = amp * lp.rejection2(nu).sqrt();
            assert!(
                (rms / want - 1.0).abs() < 0.05,
                "{nu} Hz: {rms} λ/D vs {want}"
            );
        }
    }

    #[test]
    fn modes_flow_with_the_wind_and_decorrelate_at_the_loop_bandwidth() {
        // ⟨c(t + dt) c*(t)⟩ = a e^{2πi f·v dt} |c|², a = e^{−dt/τ}: with the
        // flow's phase taken out, what is left is real and equal to a. A
        // strong wind (300, 200) px/s turns the modes by up to 2 rad a
        // step, so a flow the wrong way would leave about nothing.
        let (ao, atm, pupil) = setup();
        let psd = ResidualPsd::new(&ao, atm.r0, atm.l0, pupil.diameter, (300.0, 200.0));
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut s = InsideScreen::new(&psd, 64, false, &mut rng);
        let dt = 0.5 * s.correlation_time();
        let (mut num, mut den) = (Complex64::new(0.0, 0.0), 0.0);
        for _ in 0..400 {
            let before = s.coefficients();
            s.evolve(dt, &mut rng);
            for ((fx, fy, c0), (_, _, c1)) in before.iter().zip(s.coefficients()) {
                let flow = Complex64::from_polar(1.0, 2.0 * PI * (fx * 300.0 + fy * 200.0) * dt);
                num += c1 * c0.conj() * flow.conj();
                den += c0.norm_sqr();
            }
        }
        let k = num / den;
        let a = (-0.5f64).exp();
        assert!((k.re - a).abs() < 0.02, "{k} vs {a}");
        assert!(k.im.abs() < 0.02, "{k}");
    }

    #[test]
    fn vibrations_move_the_image_with_the_loop_off() {
        let (mut ao, atm, pupil) = setup();
        ao.tip_tilt = TipTiltLoop {
            enabled: false,
            vibrations: vec![crate::sim::fourier_ao::Vibration {
                frequency: 40.0,
                amplitude: 0.2,
                angle: 0.0,
            }],
            ..TipTiltLoop::default()
        };
        let quiet = FourierAo {
            tip_tilt: TipTiltLoop {
                enabled: false,
                ..TipTiltLoop::default()
            },
            ..ao.clone()
        };
        let side = pupil.side();
        let mut a = AoResidual::new(&ao, atm, &pupil, (40.0, 26.0), 4);
        let mut b = AoResidual::new(&quiet, atm, &pupil, (40.0, 26.0), 4);
        let (mut pa, mut pb) = (Array2::zeros((side, side)), Array2::zeros((side, side)));
        let mut s2 = 0.0;
        let n = 400;
        for k in 0..n {
            let t = k as f64 * 1e-3;
            a.phase_at(t, &mut pa);
            b.phase_at(t, &mut pb);
            // The difference is a pure x tilt.
            let mut d = &pa - &pb;
            let before = d.clone();
            remove_tilt(&pupil, &mut d, 1.0);
            let (i1, i0, j) = (side - 1, 0, side / 2);
            let (u1, _) = pupil.coords(i1, j);
            let (u0, _) = pupil.coords(i0, j);
            let tilt = ((before[[j, i1]] - before[[j, i0]]) as f64) / (u1 - u0);
            assert!(d.iter().all(|v| v.abs() < 1e-4));
            s2 += tilt * tilt;
        }
        // 0.2 λ/D rms along x.
        let rms = (s2 / n as f64).sqrt() * pupil.diameter / (2.0 * PI);
        assert!((rms - 0.2).abs() < 0.01, "{rms}");
    }
}
