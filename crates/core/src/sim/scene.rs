//! A simulated scene: everything the simulator needs, as one TOML file with
//! defaults, plus the built-in presets `single`, `binary` and `crossing`.
//!
//! Lengths are image pixels unless a name says otherwise; angles degrees,
//! times seconds. Unknown keys are refused (the message names the key) and
//! `validate` names the field of any out-of-range value.

use super::detector::DetectorParams;
use super::fourier_ao::{FourierAo, Integrator};
use super::receiver::ReceiverParams;
use super::refraction::Bands;
use super::rotation::{Site, SkyRotation};
use super::stage::StageParams;
use crate::frame::Point;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a scene could not be loaded or is not usable.
#[derive(Debug, Error)]
pub enum SceneError {
    #[error("scene {source_name}: {message}")]
    Parse {
        source_name: String,
        message: String,
    },
    #[error("scene field `{field}`: {reason}")]
    Invalid { field: String, reason: String },
    #[error("cannot read scene file {path}: {reason}")]
    Io { path: String, reason: String },
}

fn invalid(field: &str, reason: impl Into<String>) -> SceneError {
    SceneError::Invalid {
        field: field.to_string(),
        reason: reason.into(),
    }
}

/// Turbulence and AO.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Turbulence {
    /// Telescope diameter over the Fried parameter, AO off.
    pub d_over_r0: f64,
    /// D/r0′ of the paper's AO model (r0 → r0′); absent = AO off.
    pub d_over_r0_ao: Option<f64>,
    /// Fraction of the residual image motion (tip/tilt) that the AO
    /// system's own tip/tilt loop removes, with the r0 → r0′ model; 0 keeps
    /// the scaled screen's full tilt. (The scene's `tip_tilt` is a separate,
    /// fast steering mirror on top.)
    pub ao_tilt_gain: f64,
    /// Outer scale over the telescope diameter.
    pub l0_over_d: f64,
    /// Frozen-flow wind, pupil-grid pixels per frame.
    pub wind: Point,
    /// Side of the periodic turbulence screen, pupil-grid pixels.
    pub screen_size: usize,
    /// Add the low-order subharmonics to the FFT screen.
    pub subharmonics: bool,
    /// Fourier-filter AO instead of r0 → r0′: actuators across the pupil;
    /// spatial frequencies below N_act/(2D) are removed (keeps a realistic
    /// halo). When set, `d_over_r0_ao` is not used.
    pub fourier_actuators: Option<f64>,
    /// Boiling: decorrelation time of the turbulence besides frozen flow,
    /// seconds; absent = pure frozen flow.
    pub boiling_time: Option<f64>,
    /// Which AO residual the star sees: the paper's r0 → r0′ scaling
    /// (`d_over_r0_ao`, `ao_tilt_gain`) or the Fourier-domain model of a
    /// Shack–Hartmann system (`fourier`).
    pub ao_model: AoModel,
    /// The AO system of the Fourier model.
    pub fourier: FourierAo,
    /// Exposure averaging: each frame integrates the residual in sub-steps
    /// of at most this many seconds; absent = the model's default (one
    /// sample per frame with the paper's, `DEFAULT_FOURIER_EXPOSURE_STEP`
    /// with the Fourier model).
    pub exposure_step: Option<f64>,
}

/// The Fourier model's default exposure sub-step, seconds: four samples of
/// a 50 ms frame, each further apart than the corrected residual's
/// correlation time (5 ms with the 500 Hz loop), so each is a new
/// realization of it; the simulator's frame stays under 1 ms.
pub const DEFAULT_FOURIER_EXPOSURE_STEP: f64 = 0.0125;

impl Turbulence {
    /// The exposure sub-step in effect, seconds (None: one sample a frame).
    pub fn effective_exposure_step(&self) -> Option<f64> {
        self.exposure_step.or(match self.ao_model {
            AoModel::Paper => None,
            AoModel::Fourier => Some(DEFAULT_FOURIER_EXPOSURE_STEP),
        })
    }
}

/// The AO residual model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum AoModel {
    /// The paper's: the screen scaled to D/r0′ and part of its tilt removed.
    #[default]
    Paper,
    /// Fitting error, servo lag, WFS noise and aliasing of a modelled AO
    /// loop, with a tip/tilt loop and exposure averaging.
    Fourier,
}

impl AoModel {
    pub fn name(self) -> &'static str {
        match self {
            AoModel::Paper => "paper",
            AoModel::Fourier => "fourier",
        }
    }
}

impl Default for Turbulence {
    fn default() -> Self {
        Self {
            d_over_r0: 11.0,
            d_over_r0_ao: Some(DEFAULT_D_OVER_R0_AO),
            ao_tilt_gain: DEFAULT_AO_TILT_GAIN,
            l0_over_d: 10.0,
            wind: Point::new(2.0, 1.3),
            screen_size: 512,
            subharmonics: true,
            fourier_actuators: None,
            boiling_time: None,
            ao_model: AoModel::Paper,
            fourier: FourierAo::default(),
            exposure_step: None,
        }
    }
}

/// D/r0′ of the default AO model (see `ao`): normalized on-axis intensity
/// ≈ 0.5 at D/r0 = 11 with the default screens and the AO's tip/tilt loop
/// removing half of the residual tilt (`DEFAULT_AO_TILT_GAIN`; with the
/// full tilt left in, 0.5 needs D/r0′ ≈ 1.4; with all of it removed, ≈ 2.9).
pub const DEFAULT_D_OVER_R0_AO: f64 = 2.0;

/// Default fraction of the residual tilt removed by the AO's own tip/tilt
/// loop.
pub const DEFAULT_AO_TILT_GAIN: f64 = 0.5;

/// The target star.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Star {
    /// Position on the image at t = 0, pixels.
    pub position: Point,
    /// Total flux, ADU per frame.
    pub flux: f64,
}

impl Default for Star {
    fn default() -> Self {
        Self {
            position: Point::new(140.0, 122.0),
            flux: 1.0e6,
        }
    }
}

/// A companion of the target star (same turbulence, isoplanatic).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Companion {
    /// Separation from the target star, pixels.
    pub separation: f64,
    /// Position angle, degrees from +x towards +y.
    pub position_angle: f64,
    /// Companion flux over the target's flux.
    pub flux_ratio: f64,
}

impl Default for Companion {
    fn default() -> Self {
        Self {
            separation: 30.0,
            position_angle: 60.0,
            flux_ratio: 0.7,
        }
    }
}

/// The three back-illuminated reference fibers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct References {
    /// Distance of each spot from the triangle centre, pixels.
    pub circumradius: f64,
    /// Angle of the first vertex, degrees from +x towards +y.
    pub rotation: f64,
    /// Flux of each spot, ADU per frame.
    pub flux: f64,
    /// Static aberration of each spot, rad rms (piston and tilt removed).
    pub aberration_rms: f64,
    /// Seed of the first spot's aberration screen (the others: +1, +2).
    pub seed: u64,
    /// Science fiber = triangle centre + offset, pixels.
    pub offset: Point,
    /// Side of each spot's FFT grid (same λ/D sampling), samples.
    pub grid: usize,
}

impl Default for References {
    fn default() -> Self {
        Self {
            circumradius: 18.0,
            rotation: 30.0,
            flux: 5.0e5,
            aberration_rms: 0.3,
            seed: 1001,
            offset: Point::new(0.0, 0.0),
            grid: 64,
        }
    }
}

/// Fast tip/tilt correction of the star (paper §2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TipTilt {
    /// Fraction of the screen's tilt removed (0..1).
    pub gain: f64,
}

impl Default for TipTilt {
    fn default() -> Self {
        Self { gain: 1.0 }
    }
}

/// A whole scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scene {
    /// A short label (also the FITS key SCENE).
    pub name: String,
    /// Image side, pixels (a power of two; also the FFT grid).
    pub size: usize,
    /// λ/D on the image, pixels.
    pub sampling: f64,
    /// Central obstruction, fraction of the pupil diameter.
    pub obstruction: f64,
    /// Frame period (= exposure time), seconds.
    pub frame_period: f64,
    /// UTC start of the sequence, `YYYY-MM-DDThh:mm:ss` (DATE-OBS base).
    pub start_date: String,
    pub turbulence: Turbulence,
    pub star: Star,
    pub companion: Option<Companion>,
    pub references: References,
    /// Science-fiber (stage) position at t = 0, pixels.
    pub fiber_start: Point,
    pub stage: StageParams,
    pub detector: DetectorParams,
    /// Star drift on the image, pixels per second.
    pub drift: Point,
    /// Fast tip/tilt on the star; absent = off.
    pub tip_tilt: Option<TipTilt>,
    /// Field rotation of the asterism relative to the sky, degrees/second.
    pub field_rotation: f64,
    /// The camera's and the science fiber's bands when they differ, with
    /// the differential refraction between them; absent: one band.
    pub bands: Option<Bands>,
    /// The sky turning against the instrument (the stars turn about a
    /// centre, the fibers stay); absent: no rotation.
    pub sky_rotation: Option<SkyRotation>,
    /// A static and a drifting offset between the camera's image and where
    /// the fiber couples best; absent: none.
    pub science_offset: Option<ScienceOffset>,
    /// The receiver that measures the flux injected into the fiber;
    /// absent: none.
    pub receiver: Option<ReceiverParams>,
}

/// Where the fiber couples best against where the camera sees the star:
/// non-common-path aberrations between the camera's and the fiber's paths
/// leave a static offset, and differential refraction (or a flexure) a
/// slow drift. In λ/D of the camera's image.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScienceOffset {
    /// The static offset, λ/D.
    pub ncpa: Point,
    /// Its drift, λ/D per hour.
    pub drift: Point,
}

impl ScienceOffset {
    /// The offset at `t` seconds, pixels of an image sampled at `sampling`
    /// px per λ/D.
    pub fn at(&self, t: f64, sampling: f64) -> Point {
        (self.ncpa + self.drift * (t / 3600.0)) * sampling
    }
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            name: "single".into(),
            size: 256,
            sampling: 6.3,
            obstruction: 0.0,
            frame_period: 0.05,
            start_date: "2026-01-01T00:00:00".into(),
            turbulence: Turbulence::default(),
            star: Star::default(),
            companion: None,
            references: References::default(),
            fiber_start: Point::new(110.0, 140.0),
            stage: StageParams {
                max_speed: 50.0,
                ..StageParams::default()
            },
            detector: DetectorParams::default(),
            drift: Point::new(0.0, 0.0),
            tip_tilt: None,
            field_rotation: 0.0,
            bands: None,
            sky_rotation: None,
            science_offset: None,
            receiver: None,
        }
    }
}

/// The most sub-steps a frame's exposure is split into.
pub const MAX_SUBSTEPS: usize = 200;
/// The most pupil samples a frame's sub-steps hold (their phases are kept
/// until the renders: 64 MB of f32).
pub const MAX_SUBSTEP_SAMPLES: usize = 1 << 24;
/// The fastest tip/tilt loop, Hz: it is stepped in time.
pub const MAX_LOOP_RATE: f64 = 1e5;

fn validate_fourier(f: &FourierAo, diameter: f64) -> Result<(), SceneError> {
    let field = |k: &str| format!("turbulence.fourier.{k}");
    if !(f.actuators.is_finite() && f.actuators >= 0.0 && f.actuators <= diameter) {
        return Err(invalid(
            &field("actuators"),
            format!(
                "must be from 0 to the pupil diameter ({diameter:.1} px), got {}",
                f.actuators
            ),
        ));
    }
    for (k, v) in [
        ("wfs_rate", f.wfs_rate),
        ("loop_gain", f.loop_gain),
        ("wfs_pixels", f.wfs_pixels),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(
                &field(k),
                format!("must be a positive number, got {v}"),
            ));
        }
    }
    if f.guide_photons.is_nan() || f.guide_photons <= 0.0 {
        return Err(invalid(
            &field("guide_photons"),
            format!("must be positive (inf: no noise), got {}", f.guide_photons),
        ));
    }
    if !(f.wfs_read_noise.is_finite() && f.wfs_read_noise >= 0.0) {
        return Err(invalid(
            &field("wfs_read_noise"),
            format!("must be ≥ 0, got {}", f.wfs_read_noise),
        ));
    }
    if !f.noise_variance().is_finite() {
        return Err(invalid(
            &field("guide_photons"),
            format!(
                "{:e} photons with {} e- read noise make the WFS noise infinite",
                f.guide_photons, f.wfs_read_noise
            ),
        ));
    }
    let check_loop = |name: &str, lp: Integrator, min_delay: f64| {
        if !(lp.delay.is_finite() && (min_delay..=8.0).contains(&lp.delay)) {
            return Err(invalid(
                &format!("{name}delay"),
                format!("must be from {min_delay} to 8 frames, got {}", lp.delay),
            ));
        }
        if !lp.is_stable() {
            return Err(invalid(
                &format!("{name}gain"),
                format!(
                    "{} with a delay of {} frames makes the loop unstable",
                    lp.gain, lp.delay
                ),
            ));
        }
        Ok(())
    };
    check_loop(
        "turbulence.fourier.loop_",
        Integrator {
            rate: f.wfs_rate,
            gain: f.loop_gain,
            delay: f.loop_delay,
        },
        0.0,
    )?;
    if f.tip_tilt.enabled {
        let tt = &f.tip_tilt;
        if !(tt.rate.is_finite() && tt.rate > 0.0 && tt.rate <= MAX_LOOP_RATE) {
            return Err(invalid(
                "turbulence.fourier.tip_tilt.rate",
                format!(
                    "must be a rate from 0 to {MAX_LOOP_RATE} Hz (it is stepped in time), got {}",
                    tt.rate
                ),
            ));
        }
        check_loop(
            "turbulence.fourier.tip_tilt.",
            Integrator {
                rate: tt.rate,
                gain: tt.gain,
                delay: tt.delay,
            },
            1.0,
        )?;
        for (i, v) in tt.vibrations.iter().enumerate() {
            let good = v.frequency.is_finite()
                && v.frequency > 0.0
                && v.amplitude.is_finite()
                && v.amplitude >= 0.0
                && v.angle.is_finite();
            if !good {
                return Err(invalid(
                    &format!("turbulence.fourier.tip_tilt.vibrations[{i}]"),
                    format!(
                        "expected frequency > 0 Hz, amplitude ≥ 0 λ/D, a finite angle; got {} Hz, {} λ/D, {}°",
                        v.frequency, v.amplitude, v.angle
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn validate_bands(b: &Bands, sampling: f64, size: usize) -> Result<(), SceneError> {
    for (k, v) in [("camera", b.camera), ("science", b.science)] {
        if !(v.is_finite() && (0.3..=25.0).contains(&v)) {
            return Err(invalid(
                &format!("bands.{k}"),
                format!("expected a wavelength from 0.3 to 25 µm, got {v}"),
            ));
        }
    }
    let s = sampling * b.science / b.camera;
    if s < 2.0 || (size as f64 / s) < 4.0 {
        return Err(invalid(
            "bands.science",
            format!(
                "puts λ/D at {s:.2} px in the science band: it must be at least 2 px (Nyquist) with a pupil of at least 4 px"
            ),
        ));
    }
    if !(b.telescope_diameter.is_finite() && b.telescope_diameter > 0.0) {
        return Err(invalid(
            "bands.telescope_diameter",
            format!(
                "must be a positive diameter in m, got {}",
                b.telescope_diameter
            ),
        ));
    }
    if let Some(r) = &b.refraction {
        let checks = [
            (
                "zenith_angle",
                (0.0..80.0).contains(&r.zenith_angle),
                "degrees from 0 to 80",
            ),
            (
                "zenith_rate",
                r.zenith_rate.is_finite(),
                "a finite rate in degrees per second",
            ),
            (
                "direction",
                r.direction.is_finite(),
                "a finite angle in degrees",
            ),
            (
                "pressure",
                r.pressure.is_finite() && r.pressure > 0.0,
                "a positive pressure in hPa",
            ),
            (
                "temperature",
                (-80.0..60.0).contains(&r.temperature),
                "a temperature from −80 to 60 °C",
            ),
            (
                "adc_residual",
                (0.0..=1.0).contains(&r.adc_residual),
                "a fraction from 0 to 1",
            ),
        ];
        for (k, ok, what) in checks {
            if !ok {
                return Err(invalid(
                    &format!("bands.refraction.{k}"),
                    format!("expected {what}"),
                ));
            }
        }
    }
    Ok(())
}

/// A FITS header value.
#[derive(Clone, Debug, PartialEq)]
pub enum KeyValue {
    Real(f64),
    Text(String),
}

/// Names of the built-in presets.
pub const PRESETS: [&str; 6] = [
    "single",
    "binary",
    "crossing",
    "fourier",
    "long",
    "long-binary",
];

/// The largest frame side the simulator takes, pixels.
pub const MAX_FRAME_SIZE: usize = 1024;
/// The largest phase-screen side, pixels (a 4096² screen is 256 MB of
/// complex doubles while it is made).
pub const MAX_SCREEN_SIZE: usize = 4096;

impl Scene {
    /// A built-in scene by name.
    pub fn preset(name: &str) -> Option<Scene> {
        let base = Scene::default();
        match name {
            // The paper's single star, 35 px (3.9 MFD) from the fiber, the
            // star between two reference vertices.
            "single" => Some(base),
            "binary" => Some(Scene {
                name: "binary".into(),
                companion: Some(Companion::default()),
                ..base
            }),
            // A vertex points at the star: the straight path of the fiber
            // towards the star carries that spot over it.
            "crossing" => {
                let d = base.star.position - base.fiber_start;
                Some(Scene {
                    name: "crossing".into(),
                    references: References {
                        rotation: d.y.atan2(d.x).to_degrees(),
                        ..References::default()
                    },
                    ..base
                })
            }
            // The single star behind the Fourier model of an AO loop.
            "fourier" => Some(Scene {
                name: "fourier".into(),
                turbulence: Turbulence {
                    ao_model: AoModel::Fourier,
                    ..Turbulence::default()
                },
                ..base
            }),
            // An hour on the single star: the sky turning at the
            // parallactic rate of a star crossing the meridian 30° from the
            // zenith at latitude 20° (28°/h at transit), a static offset of
            // 0.3 λ/D between the camera's centroid and the coupling
            // optimum and a drift of 0.2 λ/D over the hour, and a receiver
            // on the fiber.
            "long" => Some(Scene {
                name: "long".into(),
                ..Self::long(base)
            }),
            // The same hour on an equal binary 5 MFD (45 px) apart: its
            // companion turns about the target.
            "long-binary" => Some(Scene {
                name: "long-binary".into(),
                companion: Some(Companion {
                    separation: 45.0,
                    position_angle: 60.0,
                    flux_ratio: 1.0,
                }),
                ..Self::long(base)
            }),
            _ => None,
        }
    }

    fn long(base: Scene) -> Scene {
        Scene {
            sky_rotation: Some(SkyRotation {
                site: Some(Site::default()),
                ..SkyRotation::default()
            }),
            science_offset: Some(ScienceOffset {
                ncpa: Point::new(0.3, 0.0),
                drift: Point::new(0.0, 0.2),
            }),
            receiver: Some(ReceiverParams::default()),
            ..base
        }
    }

    /// Parse a TOML scene (missing keys take the defaults of `single`).
    pub fn from_toml_str(text: &str) -> Result<Scene, SceneError> {
        Self::parse_named(text, "TOML")
    }

    /// Parse a TOML scene read from `source_name` (a file's path), which
    /// the errors name.
    pub fn parse_named(text: &str, source_name: &str) -> Result<Scene, SceneError> {
        let scene: Scene = toml::from_str(text).map_err(|e| SceneError::Parse {
            source_name: source_name.to_string(),
            message: e.to_string(),
        })?;
        scene.validate()?;
        Ok(scene)
    }

    /// The scene as TOML (fails only for values TOML cannot hold, such as
    /// a seed above 2^63 − 1).
    pub fn to_toml_string(&self) -> Result<String, SceneError> {
        toml::to_string_pretty(self).map_err(|e| SceneError::Parse {
            source_name: self.name.clone(),
            message: e.to_string(),
        })
    }

    /// Pupil diameter on the FFT grid, pixels.
    pub fn pupil_diameter(&self) -> f64 {
        self.size as f64 / self.sampling
    }

    /// Check every value's range; the error names the field.
    /// Change the camera's frame period keeping the same atmosphere: the
    /// frozen-flow wind is given per frame, so it is scaled with the period
    /// (a faster camera sees the same turbulence more often, not a faster
    /// turbulence); everything else is in seconds already.
    pub fn set_frame_period(&mut self, period: f64) {
        if self.frame_period > 0.0 && self.frame_period.is_finite() {
            self.turbulence.wind = self.turbulence.wind * (period / self.frame_period);
        }
        self.frame_period = period;
    }

    pub fn validate(&self) -> Result<(), SceneError> {
        fn pos(field: &str, v: f64) -> Result<(), SceneError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be a positive number, got {v}"),
                ))
            }
        }
        fn nonneg(field: &str, v: f64) -> Result<(), SceneError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(invalid(field, format!("must be ≥ 0, got {v}")))
            }
        }
        fn finite(field: &str, p: Point) -> Result<(), SceneError> {
            if p.x.is_finite() && p.y.is_finite() {
                Ok(())
            } else {
                Err(invalid(field, "must be finite"))
            }
        }
        // The simulator renders every star with one FFT of the frame's size
        // per frame and keeps whole screens in memory: above these sizes a
        // frame takes seconds and a screen gigabytes, so they are refused
        // rather than left to run with no end in sight.
        if !self.size.is_power_of_two() || !(32..=MAX_FRAME_SIZE).contains(&self.size) {
            return Err(invalid(
                "size",
                format!(
                    "must be a power of two from 32 to {MAX_FRAME_SIZE}, got {}",
                    self.size
                ),
            ));
        }
        pos("sampling", self.sampling)?;
        if self.sampling < 2.0 || self.pupil_diameter() < 4.0 {
            return Err(invalid(
                "sampling",
                format!(
                    "must be at least 2 (Nyquist) with a pupil of at least 4 px, got {}",
                    self.sampling
                ),
            ));
        }
        if !(0.0..0.9).contains(&self.obstruction) {
            return Err(invalid("obstruction", "must be in [0, 0.9)"));
        }
        pos("frame_period", self.frame_period)?;
        let t = &self.turbulence;
        pos("turbulence.d_over_r0", t.d_over_r0)?;
        if let Some(a) = t.d_over_r0_ao {
            pos("turbulence.d_over_r0_ao", a)?;
        }
        pos("turbulence.l0_over_d", t.l0_over_d)?;
        if !(0.0..=1.0).contains(&t.ao_tilt_gain) {
            return Err(invalid(
                "turbulence.ao_tilt_gain",
                format!(
                    "expected a fraction between 0 and 1, got {}",
                    t.ao_tilt_gain
                ),
            ));
        }
        if let Some(n) = t.fourier_actuators
            && !(n.is_finite() && n >= 1.0 && n <= self.pupil_diameter())
        {
            return Err(invalid(
                "turbulence.fourier_actuators",
                format!(
                    "must be from 1 to the pupil diameter ({:.1} px), got {n}",
                    self.pupil_diameter()
                ),
            ));
        }
        finite("turbulence.wind", t.wind)?;
        if let Some(tau) = t.boiling_time {
            pos("turbulence.boiling_time", tau)?;
        }
        if let Some(s) = t.exposure_step {
            pos("turbulence.exposure_step", s)?;
            let ns = (self.frame_period / s).ceil();
            let side = (2.0 * (self.pupil_diameter() / 2.0).floor() + 1.0).powi(2);
            if ns > MAX_SUBSTEPS as f64 || ns * side > MAX_SUBSTEP_SAMPLES as f64 {
                return Err(invalid(
                    "turbulence.exposure_step",
                    format!(
                        "gives {ns:.0} sub-steps per frame of {} s; at most {} with this pupil",
                        self.frame_period,
                        (MAX_SUBSTEP_SAMPLES as f64 / side)
                            .min(MAX_SUBSTEPS as f64)
                            .floor()
                    ),
                ));
            }
        }
        if t.ao_model == AoModel::Fourier {
            validate_fourier(&t.fourier, self.pupil_diameter())?;
        }
        if let Some(b) = &self.bands {
            validate_bands(b, self.sampling, self.size)?;
        }
        if !t.screen_size.is_power_of_two()
            || (t.screen_size as f64) < self.pupil_diameter() + 2.0
            || t.screen_size > MAX_SCREEN_SIZE
        {
            return Err(invalid(
                "turbulence.screen_size",
                format!(
                    "must be a power of two larger than the pupil ({:.1} px) and at most {MAX_SCREEN_SIZE}, got {}",
                    self.pupil_diameter(),
                    t.screen_size
                ),
            ));
        }
        finite("star.position", self.star.position)?;
        nonneg("star.flux", self.star.flux)?;
        if let Some(c) = &self.companion {
            nonneg("companion.separation", c.separation)?;
            if !c.position_angle.is_finite() {
                return Err(invalid("companion.position_angle", "must be finite"));
            }
            nonneg("companion.flux_ratio", c.flux_ratio)?;
        }
        let r = &self.references;
        pos("references.circumradius", r.circumradius)?;
        if !r.rotation.is_finite() {
            return Err(invalid("references.rotation", "must be finite"));
        }
        nonneg("references.flux", r.flux)?;
        nonneg("references.aberration_rms", r.aberration_rms)?;
        finite("references.offset", r.offset)?;
        if !r.grid.is_power_of_two() || !(16..=self.size).contains(&r.grid) {
            return Err(invalid(
                "references.grid",
                format!("must be a power of two from 16 to size, got {}", r.grid),
            ));
        }
        finite("fiber_start", self.fiber_start)?;
        let s = &self.stage;
        nonneg("stage.max_speed", s.max_speed)?;
        nonneg("stage.max_accel", s.max_accel)?;
        nonneg("stage.static_friction", s.static_friction)?;
        if !(s.travel_min.is_finite() && s.travel_max.is_finite() && s.travel_min < s.travel_max) {
            return Err(invalid(
                "stage.travel_max",
                "must be finite and above travel_min",
            ));
        }
        for (axis, v) in [("x", self.fiber_start.x), ("y", self.fiber_start.y)] {
            if !(s.travel_min..=s.travel_max).contains(&v) {
                return Err(invalid(
                    "fiber_start",
                    format!(
                        "{axis} = {v} is outside the stage's travel {}..{}",
                        s.travel_min, s.travel_max
                    ),
                ));
            }
        }
        let d = &self.detector;
        if !d.bias.is_finite() {
            return Err(invalid("detector.bias", "must be finite"));
        }
        nonneg("detector.read_noise", d.read_noise)?;
        pos("detector.gain", d.gain)?;
        nonneg("detector.hot_min", d.hot_min)?;
        nonneg("detector.hot_max", d.hot_max)?;
        pos("detector.saturation", d.saturation)?;
        if d.hot_pixels > self.size * self.size {
            return Err(invalid(
                "detector.hot_pixels",
                "more hot pixels than pixels",
            ));
        }
        finite("drift", self.drift)?;
        if let Some(tt) = &self.tip_tilt
            && !(0.0..=1.0).contains(&tt.gain)
        {
            return Err(invalid(
                "tip_tilt.gain",
                format!("must be in [0, 1], got {}", tt.gain),
            ));
        }
        if !self.field_rotation.is_finite() {
            return Err(invalid("field_rotation", "must be finite"));
        }
        if let Some(r) = &self.sky_rotation {
            finite("sky_rotation.centre", r.centre)?;
            if !r.rate.is_finite() {
                return Err(invalid(
                    "sky_rotation.rate",
                    format!("expected a rate in degrees per second, got {}", r.rate),
                ));
            }
            if !(r.residual.is_finite() && (0.0..=1.0).contains(&r.residual)) {
                return Err(invalid(
                    "sky_rotation.residual",
                    format!(
                        "expected the fraction a derotator leaves, 0 to 1, got {}",
                        r.residual
                    ),
                ));
            }
            if let Some(site) = &r.site {
                for (k, v, lim) in [
                    ("latitude", site.latitude, 89.9),
                    ("declination", site.declination, 90.0),
                    ("hour_angle", site.hour_angle, 12.0),
                ] {
                    if !(v.is_finite() && v.abs() <= lim) {
                        return Err(invalid(
                            &format!("sky_rotation.site.{k}"),
                            format!("expected a value from −{lim} to {lim}, got {v}"),
                        ));
                    }
                }
            }
        }
        if let Some(o) = &self.science_offset {
            finite("science_offset.ncpa", o.ncpa)?;
            finite("science_offset.drift", o.drift)?;
        }
        if let Some(rc) = &self.receiver {
            if !(rc.rate.is_finite() && rc.rate > 0.0 && rc.rate <= 1e5) {
                return Err(invalid(
                    "receiver.rate",
                    format!(
                        "expected readings per second, above 0 and at most 1e5, got {}",
                        rc.rate
                    ),
                ));
            }
            let per_frame = rc.rate * self.frame_period;
            if per_frame > crate::frame::MAX_READINGS as f64 {
                return Err(invalid(
                    "receiver.rate",
                    format!(
                        "{} readings a second give {per_frame:.0} a frame of {} s; at most {}",
                        rc.rate,
                        self.frame_period,
                        crate::frame::MAX_READINGS
                    ),
                ));
            }
            pos("receiver.mfd", rc.mfd)?;
            nonneg("receiver.throughput", rc.throughput)?;
            nonneg("receiver.background", rc.background)?;
            nonneg("receiver.read_noise", rc.read_noise)?;
            if let Some(v) = rc.snr {
                pos("receiver.snr", v)?;
            }
        }
        if !crate::time::is_iso_second(&self.start_date) {
            return Err(invalid(
                "start_date",
                format!("expected YYYY-MM-DDThh:mm:ss, got {:?}", self.start_date),
            ));
        }
        Ok(())
    }

    /// The scene as FITS header cards (key ≤ 8 characters, value, comment).
    pub fn fits_keys(&self) -> Vec<(String, KeyValue, String)> {
        let mut k: Vec<(String, KeyValue, String)> = Vec::new();
        let mut r = |key: &str, v: f64, c: &str| {
            k.push((key.into(), KeyValue::Real(v), c.into()));
        };
        let t = &self.turbulence;
        r("SAMPLING", self.sampling, "lambda/D on the image [px]");
        r(
            "OBSCUR",
            self.obstruction,
            "central obstruction [fraction of D]",
        );
        r("FRPERIOD", self.frame_period, "frame period [s]");
        r("DOVERR0", t.d_over_r0, "D/r0 without AO");
        r(
            "DOVERR0A",
            t.d_over_r0_ao.unwrap_or(t.d_over_r0),
            "D/r0' of the AO model (= DOVERR0 if off)",
        );
        r("L0OVERD", t.l0_over_d, "outer scale / D");
        r("WINDX", t.wind.x, "wind x [pupil px/frame]");
        r("WINDY", t.wind.y, "wind y [pupil px/frame]");
        r(
            "SCRNSIZE",
            t.screen_size as f64,
            "turbulence screen side [px]",
        );
        r(
            "STARX0",
            self.star.position.x,
            "star x at t=0 [px, 0-based]",
        );
        r(
            "STARY0",
            self.star.position.y,
            "star y at t=0 [px, 0-based]",
        );
        r("STARFLUX", self.star.flux, "star flux [ADU/frame]");
        if let Some(c) = &self.companion {
            r("COMPSEP", c.separation, "companion separation [px]");
            r("COMPPA", c.position_angle, "companion angle from +x [deg]");
            r("COMPRAT", c.flux_ratio, "companion/star flux ratio");
        }
        let f = &self.references;
        r("REFRAD", f.circumradius, "reference circumradius [px]");
        r("REFROT", f.rotation, "reference first vertex angle [deg]");
        r("REFFLUX", f.flux, "reference spot flux [ADU/frame]");
        r(
            "REFABER",
            f.aberration_rms,
            "reference aberration [rad rms]",
        );
        r("REFSEED", f.seed as f64, "reference aberration seed");
        r("REFOFFX", f.offset.x, "fiber - triangle centre x [px]");
        r("REFOFFY", f.offset.y, "fiber - triangle centre y [px]");
        r(
            "FIBX0",
            self.fiber_start.x,
            "science fiber x at t=0 [px, 0-based]",
        );
        r(
            "FIBY0",
            self.fiber_start.y,
            "science fiber y at t=0 [px, 0-based]",
        );
        let s = &self.stage;
        r("VMAX", s.max_speed, "stage max speed [px/s]");
        r("AMAX", s.max_accel, "stage max acceleration [px/s2]");
        r(
            "FRICTION",
            s.static_friction,
            "stage static friction [px/s]",
        );
        let d = &self.detector;
        r("BIAS", d.bias, "detector bias [ADU]");
        r("RDNOISE", d.read_noise, "read noise [ADU rms]");
        r(
            "PHOTNOIS",
            if d.photon_noise { 1.0 } else { 0.0 },
            "photon noise on",
        );
        r("GAIN", d.gain, "gain [e-/ADU]");
        r("NHOT", d.hot_pixels as f64, "number of hot pixels");
        r("HOTSEED", d.hot_seed as f64, "hot pixel seed");
        r("SATURATE", d.saturation, "saturation [ADU]");
        r("DRIFTX", self.drift.x, "star drift x [px/s]");
        r("DRIFTY", self.drift.y, "star drift y [px/s]");
        r(
            "TTGAIN",
            self.tip_tilt.as_ref().map_or(0.0, |t| t.gain),
            "fast tip/tilt gain (0 = off)",
        );
        r("ROTRATE", self.field_rotation, "field rotation [deg/s]");
        if let Some(step) = t.effective_exposure_step() {
            r("EXPSTEP", step, "exposure averaging sub-step [s]");
        }
        if t.ao_model == AoModel::Fourier {
            let f = &t.fourier;
            r("AOACT", f.actuators, "Fourier AO: actuators across D");
            r("WFSRATE", f.wfs_rate, "Fourier AO: WFS rate [Hz]");
            r("AOGAIN", f.loop_gain, "Fourier AO: loop gain");
            r(
                "AODELAY",
                f.loop_delay,
                "Fourier AO: loop delay [WFS frames]",
            );
            r(
                "GSPHOT",
                f.guide_photons.min(1e30),
                "Fourier AO: photons/subap/frame",
            );
        }
        if let Some(b) = &self.bands {
            r("LAMCAM", b.camera, "camera band centre [um]");
            r("LAMSCI", b.science, "science band centre [um]");
            r("TELDIAM", b.telescope_diameter, "telescope diameter [m]");
            if let Some(rf) = &b.refraction {
                r("ZENITH0", rf.zenith_angle, "zenith angle at t=0 [deg]");
                r("ZENRATE", rf.zenith_rate, "zenith angle rate [deg/s]");
                r("ADCRESID", rf.adc_residual, "refraction left by the ADC");
            }
        }
        if let Some(rot) = &self.sky_rotation {
            r(
                "ROTCENX",
                rot.centre.x,
                "sky rotation centre x [px, 0-based]",
            );
            r(
                "ROTCENY",
                rot.centre.y,
                "sky rotation centre y [px, 0-based]",
            );
            r("DEROTRES", rot.residual, "rotation left by the derotator");
            match &rot.site {
                Some(site) => {
                    r("SITELAT", site.latitude, "site latitude [deg]");
                    r("TARGDEC", site.declination, "target declination [deg]");
                    r("HA0", site.hour_angle, "hour angle at t=0 [h]");
                }
                None => r("SKYRATE", rot.rate, "sky rotation rate [deg/s]"),
            }
        }
        if let Some(o) = &self.science_offset {
            r(
                "NCPAX",
                o.ncpa.x,
                "coupling optimum - centroid x [lambda/D]",
            );
            r(
                "NCPAY",
                o.ncpa.y,
                "coupling optimum - centroid y [lambda/D]",
            );
            r("NCPADRX", o.drift.x, "its drift x [lambda/D per hour]");
            r("NCPADRY", o.drift.y, "its drift y [lambda/D per hour]");
        }
        if let Some(rc) = &self.receiver {
            r("RECRATE", rc.rate, "receiver readings per second");
            r("RECMFD", rc.mfd, "fiber mode-field diameter [px]");
            r(
                "RECTHRU",
                rc.effective_throughput(self.star.flux, self.frame_period),
                "receiver e- per injected ADU",
            );
            r("RECBKG", rc.background, "receiver background [e-/s]");
            r("RECRON", rc.read_noise, "receiver read noise [e- rms]");
        }
        k.push((
            "AOMODEL".into(),
            KeyValue::Text(t.ao_model.name().into()),
            "AO residual model (paper, fourier)".into(),
        ));
        k.insert(
            0,
            (
                "SCENE".into(),
                KeyValue::Text(self.name.clone()),
                "simulated scene".into(),
            ),
        );
        k
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_keys_are_short() {
        for (k, _, _) in Scene::preset("binary").unwrap().fits_keys() {
            assert!(k.len() <= 8, "{k}");
        }
    }
}
