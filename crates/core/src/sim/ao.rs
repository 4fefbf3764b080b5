//! The paper's Fig. 1 experiment: peak intensity with AO off and on.
//!
//! For each realization a fresh von Kármán screen (with subharmonics) is
//! drawn; the same screen gives the AO-off image at D/r0 and the AO-on
//! image: with the paper's model the screen scaled by (r0/r0′)^(5/6) (D/r0′)
//! and part of its tilt removed; with the Fourier model the simulator's own
//! `AoResidual` of that screen, taken once its tip/tilt loop has settled.
//! The star sits on a pixel centre and the pupil on whole screen pixels (a
//! half-pixel offset would interpolate, and so smooth, the screen). Three
//! figures are reported, each over the diffraction-limited peak: the image
//! value at the star's position (the paper's "normalized on-axis
//! intensity"), the image maximum anywhere, and the peak of the mean PSF.

use super::ao_residual::AoResidual;
use super::fourier_ao::FourierAo;
use super::optics::{PsfEngine, Pupil, remove_tilt};
use super::scene::AoModel;
use super::screen::{PhaseScreen, ScreenParams};
use crate::frame::Point;
use ndarray::Array2;
use serde::{Deserialize, Serialize};

/// One column of the Fig. 1 table.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AoStats {
    pub on_axis_mean: f64,
    pub on_axis_std: f64,
    pub image_max_mean: f64,
    pub mean_psf_peak: f64,
}

/// The Fig. 1 result.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AoReport {
    /// The AO model of the AO-on column ("paper" or "fourier").
    #[serde(default)]
    pub model: String,
    pub d_over_r0: f64,
    pub d_over_r0_ao: f64,
    pub off: AoStats,
    pub on: AoStats,
}

/// How the experiment is set up (defaults: the default scene's optics).
#[derive(Clone, Debug, PartialEq)]
pub struct AoSetup {
    pub size: usize,
    pub sampling: f64,
    pub obstruction: f64,
    pub l0_over_d: f64,
    pub screen_size: usize,
    pub subharmonics: bool,
    /// Fast tip/tilt gain on both images (0 = none, the paper's Fig. 1).
    pub tip_tilt_gain: f64,
    /// The AO system's own tip/tilt removal, on the AO-on image only (the
    /// scene's `turbulence.ao_tilt_gain`).
    pub ao_tilt_gain: f64,
    /// The AO-on model; with `Fourier`, `fourier` sets the system and
    /// D/r0′ is not used.
    pub model: AoModel,
    pub fourier: FourierAo,
    /// Frozen-flow wind, pupil diameters per second (the Fourier model's
    /// servo lag).
    pub wind: (f64, f64),
}

/// Time the Fourier model runs before it is sampled, seconds: the tip/tilt
/// loop starts from rest and settles within a few tens of its steps.
pub const SETTLE_TIME: f64 = 0.2;

/// The default scene's wind in pupil diameters per second.
pub fn default_wind() -> (f64, f64) {
    let s = super::scene::Scene::default();
    let k = 1.0 / (s.frame_period * s.pupil_diameter());
    (s.turbulence.wind.x * k, s.turbulence.wind.y * k)
}

impl Default for AoSetup {
    fn default() -> Self {
        let t = super::scene::Turbulence::default();
        Self {
            size: 256,
            sampling: 6.3,
            obstruction: 0.0,
            l0_over_d: t.l0_over_d,
            screen_size: 256,
            subharmonics: t.subharmonics,
            tip_tilt_gain: 0.0,
            ao_tilt_gain: t.ao_tilt_gain,
            model: AoModel::Paper,
            fourier: FourierAo::default(),
            wind: default_wind(),
        }
    }
}

struct Acc {
    on_axis: Vec<f64>,
    max: Vec<f64>,
    mean_psf: Array2<f64>,
}

impl Acc {
    fn new(n: usize) -> Self {
        Self {
            on_axis: Vec::new(),
            max: Vec::new(),
            mean_psf: Array2::zeros((n, n)),
        }
    }

    fn stats(&self) -> AoStats {
        let k = self.on_axis.len().max(1) as f64;
        let mean = self.on_axis.iter().sum::<f64>() / k;
        let var = self.on_axis.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (k - 1.0).max(1.0);
        AoStats {
            on_axis_mean: mean,
            on_axis_std: var.sqrt(),
            image_max_mean: self.max.iter().sum::<f64>() / k,
            mean_psf_peak: self.mean_psf.iter().cloned().fold(0.0, f64::max) / k,
        }
    }
}

/// One realization's pupil phases (AO off, AO on) from `seed`, over the
/// pupil's box: the screen at D/r0 on whole screen pixels; AO on, the
/// paper's model (scaled to D/r0′, the AO's own tilt loop) or the Fourier
/// model's `AoResidual` of the same screen once settled; then the fast
/// tip/tilt on both.
pub fn realization(
    setup: &AoSetup,
    pupil: &Pupil,
    d_over_r0: f64,
    d_over_r0_ao: f64,
    seed: u64,
) -> (Array2<f32>, Array2<f32>) {
    let side = pupil.side();
    let d = pupil.diameter;
    let params = ScreenParams {
        n: setup.screen_size,
        r0: d / d_over_r0,
        l0: setup.l0_over_d * d,
        subharmonics: setup.subharmonics,
        highpass: 0.0,
    };
    let mut off = Array2::<f32>::zeros((side, side));
    let mut on = Array2::<f32>::zeros((side, side));
    match setup.model {
        AoModel::Paper => {
            let screen = PhaseScreen::from_seed(params, seed);
            let x0 = ((setup.screen_size - side) / 2) as f64;
            screen.sample_into(x0, x0, 1.0, &mut off);
            let scale = (d_over_r0_ao / d_over_r0).powf(5.0 / 6.0) as f32;
            on.assign(&off.mapv(|v| v * scale));
            if setup.ao_tilt_gain > 0.0 {
                remove_tilt(pupil, &mut on, setup.ao_tilt_gain);
            }
        }
        AoModel::Fourier => {
            let wind = (setup.wind.0 * d, setup.wind.1 * d);
            let mut res = AoResidual::new(&setup.fourier, params, pupil, wind, seed);
            res.uncorrected_at(SETTLE_TIME, &mut off);
            res.phase_at(SETTLE_TIME, &mut on);
        }
    }
    if setup.tip_tilt_gain > 0.0 {
        remove_tilt(pupil, &mut off, setup.tip_tilt_gain);
        remove_tilt(pupil, &mut on, setup.tip_tilt_gain);
    }
    (off, on)
}

/// Run the experiment: `realizations` screens from `seed`.
pub fn ao_experiment(
    setup: &AoSetup,
    d_over_r0: f64,
    d_over_r0_ao: f64,
    realizations: usize,
    seed: u64,
) -> AoReport {
    let n = setup.size;
    let pupil = Pupil::new(n, setup.sampling, setup.obstruction);
    let peak = pupil.peak_fraction();
    let mut engine = PsfEngine::new(pupil.clone());
    let c = (n / 2) as f64;
    let star = Point::new(c, c);
    let mut img = Array2::<f32>::zeros((n, n));
    let (mut off, mut on) = (Acc::new(n), Acc::new(n));
    for r in 0..realizations {
        let (ph_off, ph_on) = realization(
            setup,
            &pupil,
            d_over_r0,
            d_over_r0_ao,
            seed.wrapping_add(r as u64),
        );
        for (acc, ph) in [(&mut off, &ph_off), (&mut on, &ph_on)] {
            engine.intensity(ph.view(), star, 1.0, &mut img);
            acc.on_axis.push(img[[n / 2, n / 2]] as f64 / peak);
            acc.max
                .push(img.iter().cloned().fold(0.0f32, f32::max) as f64 / peak);
            acc.mean_psf
                .zip_mut_with(&img, |m, &v| *m += v as f64 / peak);
        }
    }
    AoReport {
        model: setup.model.name().into(),
        d_over_r0,
        d_over_r0_ao: match setup.model {
            AoModel::Paper => d_over_r0_ao,
            AoModel::Fourier => f64::NAN,
        },
        off: off.stats(),
        on: on.stats(),
    }
}

/// The D/r0′ whose mean on-axis intensity is `target` (bisection with the
/// same screens throughout, so the curve is monotone).
pub fn find_d_over_r0_ao(
    setup: &AoSetup,
    d_over_r0: f64,
    target: f64,
    realizations: usize,
    seed: u64,
) -> f64 {
    let (mut lo, mut hi) = (0.05, d_over_r0);
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        let r = ao_experiment(setup, d_over_r0, mid, realizations, seed);
        if r.on.on_axis_mean > target {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-3 {
            break;
        }
    }
    0.5 * (lo + hi)
}
