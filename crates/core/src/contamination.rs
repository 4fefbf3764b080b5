//! Binary-companion contamination of the science fiber (paper §3.2, Fig. 7):
//! ⟨F_comp η_comp / F_target η_target⟩ with the fiber on the target, against
//! the separation in MFD, averaged over independent AO-corrected turbulence
//! realizations (the same screen for both stars: they are well inside the
//! isoplanatic patch).
//!
//! The overlap is computed in the pupil plane. With the focal field
//! E(x) = Σ_p A(p) e^{−2πi p·x/n} (the simulator's convention, A the pupil
//! field with the star's tilt), the overlap with the mode
//! M(x) = exp(−|x − f|²/w²) over the plane is exactly
//! Σ_p A(p) M̂(p), M̂(p) = π w² e^{−2πi p·f/n} e^{−π² w² |p|²/n²},
//! and ∫|E|² = n² Σ|A|², ∫|M|² = π w²/2 (Parseval). This is double
//! precision throughout with no FFT, so a companion ~10⁻⁵ below the target
//! is not lost to rounding; the grid side n (the image period) is 512 by
//! default, so the periodic copies of the companion's halo sit ≥ 420 px away
//! (at 10 MFD their halo is ~(90/420)^{11/3} ≈ 4·10⁻³ of the direct one).
//! Realizations run on all cores; each draws its own seeded screen, so the
//! result does not depend on the thread count. The residual is the paper's
//! model (the screen at D/r0′, part of its tilt removed) or the Fourier
//! model (the simulator's `AoResidual` on the atmosphere at D/r0).

use crate::frame::Point;
use crate::sim::ao::{SETTLE_TIME, default_wind};
use crate::sim::ao_residual::AoResidual;
use crate::sim::fourier_ao::FourierAo;
use crate::sim::optics::{Pupil, remove_tilt};
use crate::sim::scene::AoModel;
use crate::sim::screen::{PhaseScreen, ScreenParams};
use num_complex::Complex64;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The experiment's optics and statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContaminationSetup {
    /// λ/D on the image, pixels.
    pub sampling: f64,
    /// Mode-field diameter, pixels.
    pub mfd: f64,
    /// D/r0′ of the AO-corrected residual (the paper's model).
    pub d_over_r0_ao: f64,
    /// Fraction of the residual tilt the AO's tip/tilt loop removes.
    pub ao_tilt_gain: f64,
    /// Outer scale over D.
    pub l0_over_d: f64,
    /// Image period (grid side) in pixels; sets the pupil sampling
    /// n / sampling samples across D.
    pub grid: usize,
    /// Companion flux over target flux.
    pub flux_ratio: f64,
    pub realizations: usize,
    pub seed: u64,
    /// The AO residual: the paper's (D/r0′, `ao_tilt_gain`) or the Fourier
    /// model's (`fourier` on an atmosphere of `d_over_r0`, the simulator's
    /// own `AoResidual`).
    pub model: AoModel,
    /// D/r0 of the atmosphere (the Fourier model).
    pub d_over_r0: f64,
    pub fourier: FourierAo,
    /// Frozen-flow wind, pupil diameters per second (the Fourier model).
    pub wind: (f64, f64),
}

impl Default for ContaminationSetup {
    fn default() -> Self {
        let t = crate::sim::scene::Turbulence::default();
        Self {
            sampling: 6.3,
            mfd: 9.0,
            d_over_r0_ao: t.d_over_r0_ao.unwrap_or(t.d_over_r0),
            ao_tilt_gain: t.ao_tilt_gain,
            l0_over_d: t.l0_over_d,
            grid: 512,
            flux_ratio: 1.0,
            realizations: 15,
            seed: 1,
            model: AoModel::Paper,
            d_over_r0: t.d_over_r0,
            fourier: FourierAo::default(),
            wind: default_wind(),
        }
    }
}

/// One point of Fig. 7.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContaminationPoint {
    pub separation_mfd: f64,
    /// Mean over realizations of F_c η_c / (F_t η_t).
    pub mean: f64,
    /// Standard deviation over realizations.
    pub std: f64,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ContaminationError {
    #[error("contamination setting '{field}' is {value}: {expected}")]
    Setting {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
}

impl ContaminationSetup {
    pub fn validate(&self) -> Result<(), ContaminationError> {
        let bad = |field, value: String, expected| {
            Err(ContaminationError::Setting {
                field,
                value,
                expected,
            })
        };
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.sampling) {
            return bad(
                "sampling",
                self.sampling.to_string(),
                "a positive λ/D in pixels",
            );
        }
        if !pos(self.mfd) {
            return bad("mfd", self.mfd.to_string(), "a positive diameter in pixels");
        }
        if !pos(self.d_over_r0_ao) {
            return bad(
                "d_over_r0_ao",
                self.d_over_r0_ao.to_string(),
                "a positive D/r0′",
            );
        }
        if !pos(self.l0_over_d) {
            return bad(
                "l0_over_d",
                self.l0_over_d.to_string(),
                "a positive outer scale",
            );
        }
        if !(0.0..=1.0).contains(&self.ao_tilt_gain) {
            return bad(
                "ao_tilt_gain",
                self.ao_tilt_gain.to_string(),
                "a fraction between 0 and 1",
            );
        }
        if !pos(self.d_over_r0) {
            return bad("d_over_r0", self.d_over_r0.to_string(), "a positive D/r0");
        }
        if !(self.flux_ratio.is_finite() && self.flux_ratio >= 0.0) {
            return bad("flux_ratio", self.flux_ratio.to_string(), "a ratio ≥ 0");
        }
        if self.realizations == 0 {
            return bad("realizations", "0".into(), "at least 1");
        }
        if self.grid < 64 || (self.grid as f64 / self.sampling) < 8.0 {
            return bad(
                "grid",
                self.grid.to_string(),
                "a grid of at least 64 px and 8 pupil samples",
            );
        }
        Ok(())
    }
}

/// The pupil field of one realization, as (u, v, A) samples inside the pupil.
struct PupilField {
    samples: Vec<(f64, f64, Complex64)>,
}

/// Parseval overlap: |Σ A M̂|² / (n² Σ|A|² · π w²/2) for a star at `star`
/// (tilt) and the fiber at `fiber`, both relative to the same origin.
fn eta(pf: &PupilField, n: f64, w: f64, star: Point, fiber: Point) -> (f64, f64) {
    let k = 2.0 * PI / n;
    let g = PI * PI * w * w / (n * n);
    let mut overlap = Complex64::new(0.0, 0.0);
    let mut power = 0.0;
    for &(u, v, a) in &pf.samples {
        let tilt = Complex64::from_polar(1.0, k * (u * star.x + v * star.y));
        let field = a * tilt;
        power += field.norm_sqr();
        // M̂ = π w² e^{−2πi p·f/n} e^{−π² w² |p|²/n²}
        let mhat = Complex64::from_polar(
            PI * w * w * (-g * (u * u + v * v)).exp(),
            -k * (u * fiber.x + v * fiber.y),
        );
        overlap += field * mhat;
    }
    let e_power = n * n * power;
    let m_power = PI * w * w / 2.0;
    (overlap.norm_sqr() / (e_power * m_power), e_power)
}

/// Coupling η of a star at `star` into a fiber at `fiber` through the pupil
/// phase `phase(u, v)` (radians; u, v in pupil samples from the centre):
/// the same quantity as [`crate::coupling::eta`] on the simulator's
/// field, computed in double precision in the pupil plane.
pub fn eta_pupil(
    grid: usize,
    sampling: f64,
    mfd: f64,
    phase: impl Fn(f64, f64) -> f64,
    star: Point,
    fiber: Point,
) -> f64 {
    let pupil = Pupil::new(grid, sampling, 0.0);
    let pf = pupil_field(&pupil, |i, j| {
        let (u, v) = pupil.coords(i, j);
        phase(u, v)
    });
    eta(&pf, grid as f64, mfd / 2.0, star, fiber).0
}

fn pupil_field(pupil: &Pupil, phase: impl Fn(usize, usize) -> f64) -> PupilField {
    let side = pupil.side();
    let mut samples = Vec::new();
    for j in 0..side {
        for i in 0..side {
            let a = pupil.amp[[j, i]] as f64;
            if a != 0.0 {
                let (u, v) = pupil.coords(i, j);
                samples.push((u, v, Complex64::from_polar(a, phase(i, j))));
            }
        }
    }
    PupilField { samples }
}

/// Run Fig. 7 for the given separations (MFD). `progress` is called after
/// each realization with (done, total).
pub fn contamination(
    setup: &ContaminationSetup,
    separations_mfd: &[f64],
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<ContaminationPoint>, ContaminationError> {
    setup.validate()?;
    if let Some(s) = separations_mfd
        .iter()
        .find(|s| !(s.is_finite() && **s >= 0.0))
    {
        return Err(ContaminationError::Setting {
            field: "separations",
            value: s.to_string(),
            expected: "separations ≥ 0 in MFD",
        });
    }
    let n = setup.grid;
    let pupil = Pupil::new(n, setup.sampling, 0.0);
    let side = pupil.side();
    let d = pupil.diameter;
    // A screen several pupils across, so the low orders are there.
    let screen_n = (4 * side).next_power_of_two();
    let params = ScreenParams {
        n: screen_n,
        r0: d / match setup.model {
            AoModel::Paper => setup.d_over_r0_ao,
            AoModel::Fourier => setup.d_over_r0,
        },
        l0: setup.l0_over_d * d,
        subharmonics: true,
        highpass: 0.0,
    };
    let w = setup.mfd / 2.0;
    let wind = (setup.wind.0 * d, setup.wind.1 * d);
    let one = |r: usize| -> Vec<f64> {
        let mut phase = ndarray::Array2::<f32>::zeros((side, side));
        let seed = setup.seed.wrapping_add(1000 + r as u64);
        match setup.model {
            AoModel::Paper => {
                let screen = PhaseScreen::from_seed(params, seed);
                // Whole screen pixels: a half-pixel offset would
                // interpolate, and so smooth, the screen.
                let x0 = ((screen_n - side) / 2) as f64;
                screen.sample_into(x0, x0, 1.0, &mut phase);
                if setup.ao_tilt_gain > 0.0 {
                    remove_tilt(&pupil, &mut phase, setup.ao_tilt_gain);
                }
            }
            AoModel::Fourier => {
                AoResidual::new(&setup.fourier, params, &pupil, wind, seed)
                    .phase_at(SETTLE_TIME, &mut phase);
            }
        }
        let pf = pupil_field(&pupil, |i, j| phase[[j, i]] as f64);
        // The target at the origin, the fiber on it; the companion at a
        // seeded random position angle for each realization.
        let target = Point::new(0.0, 0.0);
        let (eta_t, _) = eta(&pf, n as f64, w, target, target);
        let mut rng = ChaCha8Rng::seed_from_u64(setup.seed ^ (0xC0_4747 + r as u64));
        let angle = rand::RngExt::random_range(&mut rng, 0.0..(2.0 * PI));
        separations_mfd
            .iter()
            .map(|&s| {
                let rho = s * setup.mfd;
                let comp = Point::new(rho * angle.cos(), rho * angle.sin());
                setup.flux_ratio * eta(&pf, n as f64, w, comp, target).0 / eta_t
            })
            .collect()
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(setup.realizations);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut per_real: Vec<(usize, Vec<f64>)> = Vec::with_capacity(setup.realizations);
    std::thread::scope(|sc| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                sc.spawn(|| {
                    let mut got = Vec::new();
                    loop {
                        let r = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if r >= setup.realizations {
                            break;
                        }
                        got.push((r, one(r)));
                    }
                    got
                })
            })
            .collect();
        for w in workers {
            if let Ok(got) = w.join() {
                for g in got {
                    per_real.push(g);
                    progress(per_real.len(), setup.realizations);
                }
            }
        }
    });
    per_real.sort_by_key(|(r, _)| *r);
    let mut ratios = vec![Vec::with_capacity(setup.realizations); separations_mfd.len()];
    for (_, v) in &per_real {
        for (k, x) in v.iter().enumerate() {
            ratios[k].push(*x);
        }
    }
    Ok(separations_mfd
        .iter()
        .zip(ratios)
        .map(|(&s, v)| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let var = if v.len() > 1 {
                v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64
            } else {
                0.0
            };
            ContaminationPoint {
                separation_mfd: s,
                mean: m,
                std: var.sqrt(),
            }
        })
        .collect())
}

/// Parse `start:stop:step` (inclusive of stop within rounding) into a list.
pub fn parse_range(s: &str) -> Result<Vec<f64>, String> {
    let bad = || format!("bad range '{s}': expected START:STOP:STEP, e.g. 1:10:0.5");
    let parts: Vec<&str> = s.split(':').collect();
    let [a, b, c] = parts.as_slice() else {
        return Err(bad());
    };
    let (a, b, c): (f64, f64, f64) = (
        a.trim().parse().map_err(|_| bad())?,
        b.trim().parse().map_err(|_| bad())?,
        c.trim().parse().map_err(|_| bad())?,
    );
    if !(a.is_finite() && b.is_finite() && c.is_finite() && c > 0.0 && b >= a) {
        return Err(bad());
    }
    let count = ((b - a) / c + 1e-9).floor() as usize + 1;
    if count > 10_000 {
        return Err(format!("range '{s}' has {count} points: at most 10000"));
    }
    Ok((0..count).map(|i| a + i as f64 * c).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn airy_into_gaussian_is_the_textbook_optimum() {
        // Unaberrated pupil, MFD 9 px at λ/D 6.3 px: 2[(1−e^{−β²})/β]² at
        // β = π·MFD/(2·λ/D)… = 0.8145 at the optimum 1.427 λ/D.
        let e = eta_pupil(
            256,
            6.3,
            9.0,
            |_, _| 0.0,
            Point::default(),
            Point::default(),
        );
        assert!((e - 0.8145).abs() < 0.003, "{e}");
    }

    #[test]
    fn offset_loss_follows_the_gaussian_core() {
        // η/η0 ≈ exp(−4 (d/MFD)²) for small offsets (0.2 λ/D → 0.924).
        let e0 = eta_pupil(
            256,
            6.3,
            9.0,
            |_, _| 0.0,
            Point::default(),
            Point::default(),
        );
        let d = 0.2 * 6.3;
        let e = eta_pupil(
            256,
            6.3,
            9.0,
            |_, _| 0.0,
            Point::new(d, 0.0),
            Point::default(),
        );
        assert!((e / e0 - 0.924).abs() < 0.01, "{}", e / e0);
        // Moving the star or the fiber by the same amount is the same.
        let e2 = eta_pupil(
            256,
            6.3,
            9.0,
            |_, _| 0.0,
            Point::default(),
            Point::new(0.0, d),
        );
        assert!((e - e2).abs() < 1e-12);
    }

    #[test]
    fn range_parsing() {
        assert_eq!(parse_range("1:2:0.5").unwrap(), vec![1.0, 1.5, 2.0]);
        assert_eq!(parse_range("1:10:0.5").unwrap().len(), 19);
        assert!(
            parse_range("1:x:0.5")
                .unwrap_err()
                .contains("START:STOP:STEP")
        );
        assert!(parse_range("3:1:0.5").is_err());
    }
}
