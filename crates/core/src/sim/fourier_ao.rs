//! The AO residual phase power spectrum in the standard Fourier-domain
//! model of a Shack–Hartmann system (Rigaut, Véran & Lai 1998; Jolissaint
//! 2010; Neichel et al. 2008).
//!
//! Spatial frequencies f (cycles per pupil-grid pixel) inside the control
//! region |fx|, |fy| < fc = 1/(2d) (d = D/N_act the actuator pitch, Fried
//! geometry) are corrected; what is left there is
//!
//! - servo lag: Φ(f) |E(f·v)|², the atmosphere seen through the loop's
//!   rejection E(ν) = 1/(1 + G(ν)) at the temporal frequency ν = f·v of
//!   frozen flow with wind v, with an integrator G(ν) = g e^{−2πiνδ/F} /
//!   (1 − e^{−2πiν/F}) at WFS rate F, gain g and total delay δ frames;
//! - noise: the slope noise of a subaperture, σ²_Δφ (rad² of phase
//!   difference across it, Rousset 1999: π²/(2N_ph) photon + π²N_pix σ_e²
//!   /(3N_ph²) read noise, diffraction-limited spots), reconstructed by
//!   least squares into σ²_Δφ / (4π²|f|² s(f)²) with s(f) = sinc(d fx)
//!   sinc(d fy) the subaperture average, times the loop's noise gain
//!   ⟨|N(ν)|²⟩ = mean of |G/(1+G)|² over the WFS band;
//! - aliasing: the frequencies f + m/d (m ≠ 0) that the subapertures see as
//!   f, Σ |f·f′ s(f′) / (|f|² s(f))|² Φ(f′) |N(f′·v)|².
//!
//! Outside the control region the von Kármán PSD is unchanged: the fitting
//! error, whose halo is the uncorrected halo beyond λ/(2d).

use super::screen::von_karman_psd;
use num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A high-order AO system in the Fourier model (scene
/// `turbulence.fourier`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FourierAo {
    /// Actuators (and subapertures) across the pupil; 0 = no correction.
    pub actuators: f64,
    /// Wavefront-sensor frame rate, Hz.
    pub wfs_rate: f64,
    /// Total loop delay (integration, read-out, computation), WFS frames.
    pub loop_delay: f64,
    /// Integrator gain.
    pub loop_gain: f64,
    /// Guide-star photons per subaperture per WFS frame (inf = no noise).
    pub guide_photons: f64,
    /// WFS read noise, electrons rms per pixel.
    pub wfs_read_noise: f64,
    /// WFS pixels per subaperture used in the centroid.
    pub wfs_pixels: f64,
    /// Include the WFS aliasing.
    pub aliasing: bool,
    /// The tip/tilt loop that sets the residual image motion.
    pub tip_tilt: TipTiltLoop,
}

impl FourierAo {
    /// σ²_Δφ of one subaperture and one WFS frame, rad² (Rousset 1999,
    /// diffraction-limited spots): photon plus read noise; 0 with no noise.
    pub fn noise_variance(&self) -> f64 {
        let n = self.guide_photons;
        if n.is_finite() && n > 0.0 {
            PI * PI / (2.0 * n)
                + PI * PI * self.wfs_pixels * self.wfs_read_noise.powi(2) / (3.0 * n * n)
        } else {
            0.0
        }
    }
}

impl Default for FourierAo {
    fn default() -> Self {
        Self {
            actuators: DEFAULT_ACTUATORS,
            wfs_rate: 500.0,
            loop_delay: 2.0,
            loop_gain: 0.4,
            guide_photons: DEFAULT_GUIDE_PHOTONS,
            wfs_read_noise: 0.5,
            wfs_pixels: 16.0,
            aliasing: true,
            tip_tilt: TipTiltLoop::default(),
        }
    }
}

/// Default actuators across the pupil: the control radius at 5 λ/D. With
/// a 500 Hz loop on a faint guide star (`DEFAULT_GUIDE_PHOTONS`) the mean
/// on-axis intensity at D/r0 = 11 is 0.50, as the paper's Fig. 1 (`ao
/// --model fourier`, 40 realizations).
pub const DEFAULT_ACTUATORS: f64 = 10.0;
/// Default guide-star photons per subaperture per WFS frame.
pub const DEFAULT_GUIDE_PHOTONS: f64 = 3.5;

/// A tip/tilt loop: an integrator on the image motion at its own rate, with
/// optional telescope vibrations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TipTiltLoop {
    /// Whether it runs; off, the image moves with the high-order
    /// residual's own tilt.
    pub enabled: bool,
    /// Loop rate, Hz.
    pub rate: f64,
    /// Integrator gain.
    pub gain: f64,
    /// Total delay, loop frames.
    pub delay: f64,
    /// Vibration lines added to the atmospheric tilt.
    pub vibrations: Vec<Vibration>,
}

impl Default for TipTiltLoop {
    fn default() -> Self {
        Self {
            enabled: true,
            rate: 500.0,
            gain: 0.4,
            delay: 2.0,
            vibrations: Vec::new(),
        }
    }
}

/// One vibration line: a sinusoidal image motion along an axis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Vibration {
    /// Frequency, Hz.
    pub frequency: f64,
    /// Amplitude, λ/D rms along its axis.
    pub amplitude: f64,
    /// Axis, degrees from +x towards +y.
    pub angle: f64,
}

impl Default for Vibration {
    fn default() -> Self {
        Self {
            frequency: 40.0,
            amplitude: 0.1,
            angle: 0.0,
        }
    }
}

/// An integrator loop at `rate` Hz with gain `gain` and delay `delay`
/// frames: its open-loop transfer G and the rejection and noise transfers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Integrator {
    pub rate: f64,
    pub gain: f64,
    pub delay: f64,
}

impl Integrator {
    /// G(ν) = g e^{−2πiνδ/F} / (1 − e^{−2πiν/F}).
    pub fn open_loop(&self, nu: f64) -> Complex64 {
        let w = 2.0 * PI * nu / self.rate;
        let num = Complex64::from_polar(self.gain, -w * self.delay);
        num / (Complex64::new(1.0, 0.0) - Complex64::from_polar(1.0, -w))
    }

    /// |E(ν)|² = |1/(1 + G)|², the fraction of the input left at ν.
    pub fn rejection2(&self, nu: f64) -> f64 {
        if (nu / self.rate).abs() < 1e-12 {
            return 0.0;
        }
        let g = self.open_loop(nu);
        1.0 / (Complex64::new(1.0, 0.0) + g).norm_sqr()
    }

    /// |N(ν)|² = |G/(1 + G)|², how measurement noise reaches the output.
    pub fn noise2(&self, nu: f64) -> f64 {
        if (nu / self.rate).abs() < 1e-12 {
            return 1.0;
        }
        let g = self.open_loop(nu);
        (g / (Complex64::new(1.0, 0.0) + g)).norm_sqr()
    }

    /// ⟨|N|²⟩ over the band [−F/2, F/2]: the variance of white measurement
    /// noise after the loop over its variance before (g/(2 − g) without
    /// delay).
    pub fn noise_gain(&self) -> f64 {
        const K: usize = 4096;
        let mut s = 0.0;
        for k in 0..K {
            let nu = (k as f64 + 0.5) / K as f64 * 0.5 * self.rate;
            s += self.noise2(nu);
        }
        s / K as f64
    }

    /// The rejection bandwidth: the lowest frequency where |E| reaches 1.
    pub fn bandwidth(&self) -> f64 {
        const K: usize = 20_000;
        for k in 1..=K {
            let nu = k as f64 / K as f64 * 0.5 * self.rate;
            if self.rejection2(nu) >= 1.0 {
                return nu;
            }
        }
        0.5 * self.rate
    }

    /// Whether the closed loop is stable (Nyquist: |G| < 1 where the phase
    /// of G first reaches −π).
    pub fn is_stable(&self) -> bool {
        if !(self.gain > 0.0 && self.rate > 0.0 && self.delay >= 0.0) {
            return false;
        }
        const K: usize = 20_000;
        // Phase of G: 1/(1 − e^{−iw}) = e^{iw/2}/(2i sin(w/2)) gives
        // w/2 − π/2, the delay −wδ (w = 2πν/F).
        for k in 1..=K {
            let w = k as f64 / K as f64 * PI;
            let phase = -0.5 * PI + 0.5 * w - w * self.delay;
            if phase <= -PI + 1e-9 {
                let mag = self.gain / (2.0 * (0.5 * w).sin());
                return mag < 1.0;
            }
        }
        // The phase never reaches −π within the band (a delay under one
        // frame): no encirclement of −1.
        true
    }
}

/// The residual PSD of one AO system on one atmosphere, lengths in
/// pupil-grid pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResidualPsd {
    /// Fried parameter and outer scale, pixels.
    pub r0: f64,
    pub l0: f64,
    /// Actuator pitch d = D/N_act, pixels (infinite with no actuators).
    pub pitch: f64,
    /// Wind, pixels per second.
    pub wind: (f64, f64),
    pub servo: Integrator,
    /// σ²_Δφ of one subaperture and one WFS frame, rad².
    pub noise_var: f64,
    pub noise_gain: f64,
    pub aliasing: bool,
}

/// Normalized sinc, sin(πx)/(πx).
fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-12 {
        1.0
    } else {
        (PI * x).sin() / (PI * x)
    }
}

impl ResidualPsd {
    /// The model for `ao` on an atmosphere of Fried parameter `r0`, outer
    /// scale `l0`, pupil diameter `diameter` (pixels) and wind (px/s).
    pub fn new(ao: &FourierAo, r0: f64, l0: f64, diameter: f64, wind: (f64, f64)) -> Self {
        let servo = Integrator {
            rate: ao.wfs_rate,
            gain: ao.loop_gain,
            delay: ao.loop_delay,
        };
        let noise_var = ao.noise_variance();
        Self {
            r0,
            l0,
            pitch: if ao.actuators > 0.0 {
                diameter / ao.actuators
            } else {
                f64::INFINITY
            },
            wind,
            noise_gain: if noise_var > 0.0 {
                servo.noise_gain()
            } else {
                0.0
            },
            servo,
            noise_var,
            aliasing: ao.aliasing,
        }
    }

    /// The control radius fc = 1/(2d), cycles per pixel (0 without AO).
    pub fn control_radius(&self) -> f64 {
        0.5 / self.pitch
    }

    /// Whether (fx, fy) lies in the corrected (square) region.
    pub fn inside(&self, fx: f64, fy: f64) -> bool {
        let fc = self.control_radius();
        fx.abs() < fc && fy.abs() < fc
    }

    fn atmosphere(&self, fx: f64, fy: f64) -> f64 {
        von_karman_psd(fx.hypot(fy), self.r0, self.l0)
    }

    fn nu(&self, fx: f64, fy: f64) -> f64 {
        fx * self.wind.0 + fy * self.wind.1
    }

    /// Servo-lag residual at (fx, fy) inside the control region.
    pub fn servo_lag(&self, fx: f64, fy: f64) -> f64 {
        self.atmosphere(fx, fy) * self.servo.rejection2(self.nu(fx, fy))
    }

    /// Propagated WFS noise at (fx, fy) inside the control region.
    pub fn noise(&self, fx: f64, fy: f64) -> f64 {
        let f2 = fx * fx + fy * fy;
        if self.noise_var <= 0.0 || f2 <= 0.0 {
            return 0.0;
        }
        let s = sinc(self.pitch * fx) * sinc(self.pitch * fy);
        self.noise_var * self.noise_gain / (4.0 * PI * PI * f2 * s * s)
    }

    /// Aliasing at (fx, fy) inside the control region.
    pub fn aliasing(&self, fx: f64, fy: f64) -> f64 {
        let f2 = fx * fx + fy * fy;
        if !self.aliasing || f2 <= 0.0 {
            return 0.0;
        }
        let d = self.pitch;
        let s0 = sinc(d * fx) * sinc(d * fy);
        let mut sum = 0.0;
        for my in -3i32..=3 {
            for mx in -3i32..=3 {
                if mx == 0 && my == 0 {
                    continue;
                }
                let (gx, gy) = (fx + mx as f64 / d, fy + my as f64 / d);
                let s = sinc(d * gx) * sinc(d * gy);
                let w = (fx * gx + fy * gy) * s / (f2 * s0);
                sum += w * w * self.atmosphere(gx, gy) * self.servo.noise2(self.nu(gx, gy));
            }
        }
        sum
    }

    /// The residual PSD at (fx, fy), rad² per (cycles/px)².
    pub fn residual(&self, fx: f64, fy: f64) -> f64 {
        if self.inside(fx, fy) {
            self.servo_lag(fx, fy) + self.noise(fx, fy) + self.aliasing(fx, fy)
        } else {
            self.atmosphere(fx, fy)
        }
    }

    /// The terms' variances over a pupil of `diameter` pixels with piston
    /// and tilt removed (the tip/tilt loop sets the tilt), rad²: each PSD
    /// summed on a grid of `n` points per cycle per pixel over the pupil
    /// grid's band, weighted by the piston–tilt filter (`pt_filter`).
    /// (fitting, servo lag, noise, aliasing).
    pub fn budget(&self, n: usize, diameter: f64) -> [f64; 4] {
        let df = 1.0 / n as f64;
        let mut out = [0.0; 4];
        let h = n as i64 / 2;
        for ky in -h..h {
            for kx in -h..h {
                if kx == 0 && ky == 0 {
                    continue;
                }
                let (fx, fy) = (kx as f64 * df, ky as f64 * df);
                let w = pt_filter(PI * diameter * fx.hypot(fy)) * df * df;
                if self.inside(fx, fy) {
                    out[1] += self.servo_lag(fx, fy) * w;
                    out[2] += self.noise(fx, fy) * w;
                    out[3] += self.aliasing(fx, fy) * w;
                } else {
                    out[0] += self.atmosphere(fx, fy) * w;
                }
            }
        }
        out
    }

    /// The correlation time of the corrected region's residual: 1/(2π)
    /// over the loop's rejection bandwidth, seconds.
    pub fn correlation_time(&self) -> f64 {
        1.0 / (2.0 * PI * self.servo.bandwidth())
    }
}

/// Bessel function of the first kind J_n(x) by its power series (x ≤ 25).
fn bessel_j(n: u32, x: f64) -> f64 {
    let h = 0.5 * x;
    let mut term = h.powi(n as i32) / (1..=n).map(f64::from).product::<f64>();
    let mut sum = term;
    for k in 1..200 {
        term *= -h * h / (k as f64 * (k + n) as f64);
        sum += term;
        if term.abs() < 1e-17 * sum.abs().max(1e-300) {
            break;
        }
    }
    sum
}

/// The fraction of a mode's variance left over a disk of diameter D once
/// piston and tilt are removed, x = πDf: 1 − [2J₁(x)/x]² − [4J₂(x)/x]²
/// (Sasiela 1994; piston and the two tilts of a Fourier mode).
pub fn pt_filter(x: f64) -> f64 {
    if x < 1e-6 {
        return 0.0;
    }
    if x > 25.0 {
        // The two terms averaged over their oscillation: 4/(πx³), 16/(πx³).
        return 1.0 - 20.0 / (PI * x.powi(3));
    }
    let p = 2.0 * bessel_j(1, x) / x;
    let t = 4.0 * bessel_j(2, x) / x;
    (1.0 - p * p - t * t).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(ao: &FourierAo) -> ResidualPsd {
        // The default scene: D = 40.6 px, D/r0 = 11, L0 = 10 D, wind
        // (2.0, 1.3) px per 50 ms frame.
        let d = 256.0 / 6.3;
        ResidualPsd::new(ao, d / 11.0, 10.0 * d, d, (40.0, 26.0))
    }

    #[test]
    fn integrator_with_one_frame_of_delay_has_the_textbook_noise_gain() {
        for g in [0.2, 0.5, 1.0] {
            let i = Integrator {
                rate: 1000.0,
                gain: g,
                delay: 1.0,
            };
            // With one frame of delay G = g z⁻¹/(1 − z⁻¹), the discrete
            // loop y_{k+1} = (1 − g) y_k + g x_k: noise gain g/(2 − g).
            assert!((i.noise_gain() - g / (2.0 - g)).abs() < 1e-3, "{g}");
            assert!(i.is_stable());
        }
    }

    #[test]
    fn stability_limit_of_an_integrator_with_two_frames_of_delay() {
        // z² − z + g: stable for g < 1.
        let mk = |g| Integrator {
            rate: 1000.0,
            gain: g,
            delay: 2.0,
        };
        assert!(mk(0.95).is_stable());
        assert!(!mk(1.05).is_stable());
    }

    #[test]
    fn piston_tilt_filter_has_its_limits() {
        // J₁ and J₂ at a tabulated point (Abramowitz & Stegun 9.1).
        assert!((bessel_j(1, 2.0) - 0.576_724_807_756_9).abs() < 1e-12);
        assert!((bessel_j(2, 2.0) - 0.352_834_028_615_6).abs() < 1e-12);
        // Large scales are all piston and tilt; small ones none of it.
        assert!(pt_filter(0.05) < 1e-4);
        assert!((pt_filter(30.0) - 1.0).abs() < 0.01);
        // Continuous across the switch to the asymptote.
        assert!((pt_filter(24.999) - pt_filter(25.001)).abs() < 2e-3);
    }

    #[test]
    fn no_actuators_leaves_the_atmosphere() {
        let m = model(&FourierAo {
            actuators: 0.0,
            ..FourierAo::default()
        });
        for (fx, fy) in [(0.001, 0.0), (0.05, 0.02), (0.3, -0.2)] {
            let vk = von_karman_psd(f64::hypot(fx, fy), m.r0, m.l0);
            assert_eq!(m.residual(fx, fy), vk);
        }
    }

    #[test]
    fn fitting_error_follows_the_kolmogorov_law() {
        // Variance beyond a square control region of side 1/d: ≈ 0.23 to
        // 0.28 (d/r0)^(5/3) for continuous correction (Rigaut et al. 1998);
        // here the band stops at the pupil grid's Nyquist frequency.
        let m = model(&FourierAo::default());
        let b = m.budget(512, 256.0 / 6.3);
        let law = (m.pitch / m.r0).powf(5.0 / 3.0);
        assert!(
            b[0] > 0.17 * law && b[0] < 0.28 * law,
            "{} vs {}",
            b[0],
            law
        );
    }

    #[test]
    fn a_faster_brighter_loop_leaves_less() {
        let d = 256.0 / 6.3;
        let base = model(&FourierAo::default()).budget(256, d);
        let fast = model(&FourierAo {
            wfs_rate: 3000.0,
            ..FourierAo::default()
        })
        .budget(256, d);
        let bright = model(&FourierAo {
            guide_photons: 1e4,
            ..FourierAo::default()
        })
        .budget(256, d);
        assert!(fast[1] < 0.3 * base[1], "{fast:?} {base:?}");
        assert!(bright[2] < 0.02 * base[2], "{bright:?} {base:?}");
        assert_eq!(fast[0], base[0]);
    }
}
