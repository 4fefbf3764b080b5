//! The simulator: renders the acquisition-camera frame of a scene and
//! advances it by one frame period (paper §2).
//!
//! `step` renders the current state (star fields through the evolving
//! screen, reference spots if lit, detector) and then advances turbulence,
//! drift and the stage. Reference spots are static PSFs: each is computed on
//! a small FFT grid with the same λ/D sampling and placed with an exact
//! sub-pixel tilt, and only recomputed when the stage (or the field
//! rotation) moved them. All randomness comes from seeds: the same seed
//! gives bit-identical frames.

use super::ao_residual::AoResidual;
use super::detector::Detector;
use super::optics::{PsfEngine, Pupil, remove_tilt};
use super::receiver::Receiver;
use super::refraction::Bands;
use super::scene::{AoModel, MAX_SUBSTEPS, Scene, SceneError};
use super::screen::{PhaseScreen, ScreenParams};
use super::stage::StageModel;
use crate::frame::{Frame, FrameMeta, Point, StarField};
use ndarray::Array2;
use num_complex::Complex32;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Mutex;

/// Seeds of the independent random streams, derived from the run seed.
const SCREEN_STREAM: u64 = 0x5343_5245_454e;
const NOISE_STREAM: u64 = 0x004e_4f49_5345;
const RECEIVER_STREAM: u64 = 0x5245_4345_4956;

/// Three static reference-fiber spots.
struct RefSpots {
    engine: PsfEngine,
    phases: Vec<Array2<f32>>,
    flux: f64,
    /// (image x0, image y0, intensity tile) of each spot.
    tiles: Vec<(i64, i64, Array2<f32>)>,
    /// Spot positions the tiles were made for.
    cached: Option<[Point; 3]>,
}

impl RefSpots {
    fn new(scene: &Scene) -> Self {
        let r = &scene.references;
        let g = r.grid;
        let pupil = Pupil::new(g, scene.sampling, scene.obstruction);
        let side = pupil.side();
        let phases = (0..3)
            .map(|i| {
                let params = ScreenParams {
                    n: g,
                    r0: 1.0,
                    l0: g as f64,
                    subharmonics: false,
                    highpass: 0.0,
                };
                let screen = PhaseScreen::from_seed(params, r.seed.wrapping_add(i));
                let mut ph = Array2::zeros((side, side));
                screen.sample_into(0.0, 0.0, 1.0, &mut ph);
                remove_tilt(&pupil, &mut ph, 1.0);
                let (mut s2, mut cnt) = (0.0f64, 0.0f64);
                for (a, p) in pupil.amp.iter().zip(ph.iter()) {
                    if *a != 0.0 {
                        s2 += (*p as f64).powi(2);
                        cnt += 1.0;
                    }
                }
                let rms = (s2 / cnt.max(1.0)).sqrt();
                let k = if rms > 0.0 {
                    r.aberration_rms / rms
                } else {
                    0.0
                };
                ph.mapv_inplace(|v| v * k as f32);
                centre_spot(&pupil, &mut ph);
                ph
            })
            .collect();
        Self {
            tiles: (0..3).map(|_| (0, 0, Array2::zeros((g, g)))).collect(),
            engine: PsfEngine::new(pupil),
            phases,
            flux: r.flux,
            cached: None,
        }
    }

    fn place(&mut self, spots: [Point; 3]) {
        if self.cached == Some(spots) {
            return;
        }
        let g = self.engine.n();
        let h = (g / 2) as f64;
        for (i, p) in spots.iter().enumerate() {
            let (fx, fy) = (p.x.floor(), p.y.floor());
            let local = Point::new(h + p.x - fx, h + p.y - fy);
            let (x0, y0, tile) = &mut self.tiles[i];
            *x0 = fx as i64 - g as i64 / 2;
            *y0 = fy as i64 - g as i64 / 2;
            self.engine
                .intensity(self.phases[i].view(), local, self.flux, tile);
        }
        self.cached = Some(spots);
    }

    fn add_to(&self, image: &mut Array2<f32>) {
        let (ny, nx) = (image.nrows() as i64, image.ncols() as i64);
        for (x0, y0, tile) in &self.tiles {
            for ((j, i), v) in tile.indexed_iter() {
                let (x, y) = (x0 + i as i64, y0 + j as i64);
                if (0..nx).contains(&x) && (0..ny).contains(&y) {
                    image[[y as usize, x as usize]] += v;
                }
            }
        }
    }
}

/// Re-point a static aberration so the spot's intensity centroid (not just
/// its least-squares tilt, which coma biases) sits on the fiber position:
/// a few rounds of measuring the centroid within ±2 λ/D (core and first
/// ring, what a blob centroid sees) and removing it as a tilt.
fn centre_spot(pupil: &Pupil, phase: &mut Array2<f32>) {
    let g = pupil.n;
    let c = (g / 2) as f64;
    let half = (2.0 * g as f64 / pupil.diameter).round() as i64;
    let mut eng = PsfEngine::new(pupil.clone());
    let mut img = Array2::<f32>::zeros((g, g));
    let k = 2.0 * std::f64::consts::PI / g as f64;
    for _ in 0..4 {
        eng.intensity(phase.view(), Point::new(c, c), 1.0, &mut img);
        let (mut sx, mut sy, mut s) = (0.0f64, 0.0f64, 0.0f64);
        for ((y, x), &v) in img.indexed_iter() {
            let (dx, dy) = (x as f64 - c, y as f64 - c);
            if dx.abs() as i64 <= half && dy.abs() as i64 <= half {
                sx += v as f64 * dx;
                sy += v as f64 * dy;
                s += v as f64;
            }
        }
        if s <= 0.0 {
            return;
        }
        let (ex, ey) = (sx / s, sy / s);
        for ((j, i), p) in phase.indexed_iter_mut() {
            let (u, v) = pupil.coords(i, j);
            *p -= (k * (u * ex + v * ey)) as f32;
        }
    }
}

/// Boiling: the phase is cos θ·A + sin θ·B of two independent frozen-flow
/// screens, θ growing by dt/τ per frame; when A's weight reaches zero, B
/// becomes A and a fresh screen enters as B. cos² + sin² = 1 keeps the
/// statistics exact while the pattern decorrelates on the time scale τ and
/// never repeats. (Each renewal draws one screen, a one-frame cost spike.)
struct Boiling {
    other: PhaseScreen,
    theta: f64,
    rate: f64,
    epoch: u64,
    buf: Array2<f32>,
}

/// Render groups of exposure averaging (two: the cores of this class of
/// machine; fixed, so that the sum's rounding is too).
const SUBSTEP_GROUPS: usize = 2;

/// One group's engine and accumulators.
struct SubRender {
    engine: PsfEngine,
    image: Array2<f32>,
    /// Each star's field of the middle sub-step, if this group renders it.
    fields: Vec<Array2<Complex32>>,
    scratch: Array2<Complex32>,
}

/// The science band when it differs from the camera's: its own pupil
/// sampling (λ/D ∝ λ), the phase times λ_c/λ_s, and the refraction offset.
struct ScienceBand {
    bands: Bands,
    engine: PsfEngine,
    /// Camera-pupil pixels per science-pupil pixel.
    stretch: f64,
    ratio: f32,
    phase: Array2<f32>,
}

impl ScienceBand {
    fn new(scene: &Scene, bands: &Bands) -> Self {
        let s = scene.sampling * bands.science / bands.camera;
        let pupil = Pupil::new(scene.size, s, scene.obstruction);
        let side = pupil.side();
        Self {
            bands: bands.clone(),
            stretch: bands.science / bands.camera,
            ratio: (bands.camera / bands.science) as f32,
            engine: PsfEngine::new(pupil),
            phase: Array2::zeros((side, side)),
        }
    }

    /// The camera-band pupil phase `cam` (box of `camera`) on the science
    /// pupil, bilinear, in radians of the science band.
    fn resample(&mut self, camera: &Pupil, cam: &Array2<f32>) {
        let side = cam.nrows() as f64;
        let c = camera.centre() - camera.box0 as f64;
        let (ratio, stretch) = (self.ratio, self.stretch);
        let pupil = self.engine.pupil().clone();
        for ((j, i), p) in self.phase.indexed_iter_mut() {
            let (u, v) = pupil.coords(i, j);
            let x = (u * stretch + c).clamp(0.0, side - 1.0);
            let y = (v * stretch + c).clamp(0.0, side - 1.0);
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(cam.ncols() - 1), (y0 + 1).min(cam.nrows() - 1));
            let (tx, ty) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
            let a = cam[[y0, x0]] * (1.0 - tx) + cam[[y0, x1]] * tx;
            let b = cam[[y1, x0]] * (1.0 - tx) + cam[[y1, x1]] * tx;
            *p = (a * (1.0 - ty) + b * ty) * ratio;
        }
    }
}

/// The AO residual the star sees (scene `turbulence.ao_model`).
enum Residual {
    /// The paper's model: the atmosphere's screen scaled to D/r0′, part of
    /// its tilt removed, frozen flow and optional boiling.
    Paper {
        screen: PhaseScreen,
        ao_scale: f64,
        /// The AO system's own tip/tilt removal (0 when AO is off).
        ao_tilt_gain: f64,
        boil: Option<Box<Boiling>>,
    },
    /// The Fourier-domain model (`ao_residual`), evolving in seconds.
    Fourier(Box<AoResidual>),
}

/// The in-process camera + stage simulator.
pub struct Simulator {
    scene: Scene,
    seed: u64,
    engine: PsfEngine,
    residual: Residual,
    phase: Array2<f32>,
    /// Sub-steps each frame's exposure is averaged over.
    substeps: usize,
    /// The sub-steps' phases of the current frame.
    phases: Vec<Array2<f32>>,
    /// The render groups of exposure averaging.
    groups: Vec<Mutex<SubRender>>,
    science: Option<Box<ScienceBand>>,
    refs: RefSpots,
    detector: Detector,
    noise: ChaCha8Rng,
    stage: StageModel,
    refs_on: bool,
    /// Where the telescope's pointing has moved the sky on the detector
    /// (pixels): guide pulses of a mount move the stars, not the fibers.
    pointing: Point,
    receiver: Option<Receiver>,
    index: u64,
    t: f64,
}

impl Simulator {
    /// A simulator of `scene` (validated) with run seed `seed`.
    pub fn new(scene: Scene, seed: u64) -> Result<Self, SceneError> {
        scene.validate()?;
        let n = scene.size;
        let pupil = Pupil::new(n, scene.sampling, scene.obstruction);
        let side = pupil.side();
        let d = pupil.diameter;
        let t = &scene.turbulence;
        let params = ScreenParams {
            n: t.screen_size,
            r0: d / t.d_over_r0,
            l0: t.l0_over_d * d,
            subharmonics: t.subharmonics && t.fourier_actuators.is_none(),
            // Fourier-filter AO: the DM removes |fx|, |fy| < N_act/(2D).
            highpass: t.fourier_actuators.map_or(0.0, |n| n / (2.0 * d)),
        };
        let residual = match t.ao_model {
            AoModel::Fourier => {
                let atm = ScreenParams {
                    subharmonics: t.subharmonics,
                    highpass: 0.0,
                    ..params
                };
                // The scene's wind is per frame; the model runs in seconds.
                let wind = (t.wind.x / scene.frame_period, t.wind.y / scene.frame_period);
                Residual::Fourier(Box::new(AoResidual::new(
                    &t.fourier,
                    atm,
                    &pupil,
                    wind,
                    seed ^ SCREEN_STREAM,
                )))
            }
            AoModel::Paper => {
                let screen = PhaseScreen::from_seed(params, seed ^ SCREEN_STREAM);
                let boil = t.boiling_time.map(|tau| {
                    Box::new(Boiling {
                        other: PhaseScreen::from_seed(
                            params,
                            (seed ^ SCREEN_STREAM).wrapping_add(1),
                        ),
                        theta: 0.0,
                        rate: scene.frame_period / tau,
                        epoch: 1,
                        buf: Array2::zeros((side, side)),
                    })
                });
                // r0 → r0′: the phase scales as r0^(−5/6).
                let ao_scale = match (t.fourier_actuators, t.d_over_r0_ao) {
                    (Some(_), _) | (None, None) => 1.0,
                    (None, Some(a)) => (a / t.d_over_r0).powf(5.0 / 6.0),
                };
                let ao_tilt_gain = match (t.fourier_actuators, t.d_over_r0_ao) {
                    (None, Some(_)) => t.ao_tilt_gain,
                    _ => 0.0,
                };
                Residual::Paper {
                    screen,
                    ao_scale,
                    ao_tilt_gain,
                    boil,
                }
            }
        };
        let substeps = t
            .effective_exposure_step()
            .map_or(1, |s| (scene.frame_period / s).ceil() as usize)
            .clamp(1, MAX_SUBSTEPS);
        let detector = Detector::new(scene.detector.clone(), n, n);
        let stage = StageModel::new(scene.stage.clone(), scene.fiber_start);
        Ok(Self {
            refs: RefSpots::new(&scene),
            engine: PsfEngine::new(pupil),
            residual,
            phase: Array2::zeros((side, side)),
            substeps,
            phases: Vec::new(),
            groups: Vec::new(),
            science: scene
                .bands
                .as_ref()
                .map(|b| Box::new(ScienceBand::new(&scene, b))),
            detector,
            noise: ChaCha8Rng::seed_from_u64(seed ^ NOISE_STREAM),
            stage,
            refs_on: false,
            pointing: Point::default(),
            receiver: scene.receiver.clone().map(|p| {
                Receiver::new(
                    p,
                    scene.star.flux,
                    scene.frame_period,
                    seed ^ RECEIVER_STREAM,
                )
            }),
            index: 0,
            t: 0.0,
            seed,
            scene,
        })
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Frame period (= exposure time), seconds.
    pub fn frame_period(&self) -> f64 {
        self.scene.frame_period
    }

    /// Index of the next frame `step` renders.
    pub fn frame_index(&self) -> u64 {
        self.index
    }

    /// Time of the next frame, seconds.
    pub fn time(&self) -> f64 {
        self.t
    }

    pub fn set_refs(&mut self, on: bool) {
        self.refs_on = on;
    }

    pub fn refs_on(&self) -> bool {
        self.refs_on
    }

    pub fn stage(&self) -> &StageModel {
        &self.stage
    }

    pub fn stage_mut(&mut self) -> &mut StageModel {
        &mut self.stage
    }

    /// Put the science fiber at `p` (a stage that lives elsewhere).
    /// Move the sky by `offset` pixels from where the scene puts it (the
    /// telescope's pointing changed).
    pub fn set_pointing_offset(&mut self, offset: Point) {
        self.pointing = offset;
    }

    pub fn pointing_offset(&self) -> Point {
        self.pointing
    }

    pub fn set_stage_position(&mut self, p: Point) {
        self.stage.teleport(p);
    }

    /// The detector (hot-pixel map).
    pub fn detector(&self) -> &Detector {
        &self.detector
    }

    /// Input positions of the stars at the current time: target first, then
    /// the companion if any.
    ///
    /// With the sky turning, the target turns about the rotation centre
    /// (it drifts unless it sits on it) and the companion's position angle
    /// turns with the sky.
    pub fn star_positions(&self) -> Vec<Point> {
        let rot = self.sky_angle();
        let sky = self.scene.star.position + self.scene.drift * self.t;
        let sky = match &self.scene.sky_rotation {
            Some(r) => r.turn(sky, rot),
            None => sky,
        };
        let target = sky + self.pointing;
        let mut v = vec![target];
        if let Some(c) = &self.scene.companion {
            let a = (c.position_angle + rot).to_radians();
            v.push(target + Point::new(a.cos(), a.sin()) * c.separation);
        }
        v
    }

    /// How far the sky has turned on the detector now, degrees (0 without
    /// sky rotation).
    pub fn sky_angle(&self) -> f64 {
        self.scene
            .sky_rotation
            .as_ref()
            .map_or(0.0, |r| r.angle(self.t))
    }

    /// The receiver, when the scene has one.
    pub fn receiver(&self) -> Option<&Receiver> {
        self.receiver.as_ref()
    }

    /// The flux the fields inject into the fiber's mode at `fiber`, ADU
    /// per frame (Σ F·η over the stars on the chip).
    fn injected(fields: &[StarField], fiber: Point, mfd: f64) -> f64 {
        fields
            .iter()
            .map(|f| crate::coupling::coupled_flux(f, fiber - f.offset, mfd))
            .sum()
    }

    fn star_fluxes(&self) -> Vec<(String, f64)> {
        let mut v = vec![("star".to_string(), self.scene.star.flux)];
        if let Some(c) = &self.scene.companion {
            v.push(("companion".to_string(), self.scene.star.flux * c.flux_ratio));
        }
        v
    }

    /// Where the three reference spots are now (they move with the stage
    /// and rotate with the field).
    pub fn reference_positions(&self) -> [Point; 3] {
        let r = &self.scene.references;
        let rot = (self.scene.field_rotation * self.t).to_radians();
        let (c, s) = (rot.cos(), rot.sin());
        let off = Point::new(
            c * r.offset.x - s * r.offset.y,
            s * r.offset.x + c * r.offset.y,
        );
        let centre = self.stage.position() - off;
        let a0 = r.rotation.to_radians() + rot;
        std::array::from_fn(|i| {
            let a = a0 + i as f64 * 2.0 * std::f64::consts::PI / 3.0;
            centre + Point::new(a.cos(), a.sin()) * r.circumradius
        })
    }

    /// The pupil phase the star sees now (radians, the pupil's bounding box),
    /// AO model and fast tip/tilt applied.
    pub fn current_phase(&mut self) -> &Array2<f32> {
        self.phase_at(0);
        &self.phase
    }

    /// Sub-steps each frame's exposure is averaged over.
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// When sub-step `k` samples the residual, in frame periods from the
    /// frame's start.
    fn substep_time(&self, k: usize) -> f64 {
        match self.substeps {
            1 => 0.0,
            ns => (k as f64 + 0.5) / ns as f64,
        }
    }

    /// The residual phase of sub-step `k` of the current frame: one
    /// sample a frame is the frame's start (the paper model's frames as
    /// they always were); with sub-steps each is the middle of its share
    /// of the exposure.
    fn phase_at(&mut self, k: usize) {
        let frac = self.substep_time(k);
        match &mut self.residual {
            Residual::Paper {
                screen,
                ao_scale,
                ao_tilt_gain,
                boil,
            } => {
                // Within a frame the screen flows on by a fraction of the
                // frame's wind (k = 0 is the frame's start).
                let w = self.scene.turbulence.wind * frac;
                match boil {
                    None => screen.sample_into(w.x, w.y, *ao_scale, &mut self.phase),
                    Some(b) => {
                        let theta = b.theta + b.rate * frac;
                        let (c, s) = (theta.cos(), theta.sin());
                        screen.sample_into(w.x, w.y, *ao_scale * c, &mut self.phase);
                        b.other.sample_into(w.x, w.y, *ao_scale * s, &mut b.buf);
                        self.phase += &b.buf;
                    }
                }
                if *ao_tilt_gain > 0.0 {
                    remove_tilt(self.engine.pupil(), &mut self.phase, *ao_tilt_gain);
                }
            }
            Residual::Fourier(r) => {
                r.phase_at(self.t + frac * self.scene.frame_period, &mut self.phase);
            }
        }
        if let Some(tt) = &self.scene.tip_tilt {
            remove_tilt(self.engine.pupil(), &mut self.phase, tt.gain);
        }
    }

    /// Render the current frame, then advance by one frame period.
    ///
    /// With sub-steps the image is the mean of the sub-steps' intensities
    /// (the exposure integrates the moving residual); the star field kept
    /// for coupling is the middle sub-step's.
    pub fn step(&mut self) -> Frame {
        let n = self.scene.size;
        let mut image = Array2::<f32>::zeros((n, n));
        let positions = self.star_positions();
        let fluxes = self.star_fluxes();
        let mut fields: Vec<StarField> = positions
            .iter()
            .zip(&fluxes)
            .map(|(pos, (name, flux))| StarField {
                name: name.clone(),
                flux: *flux,
                position: *pos,
                origin: (0, 0),
                field: Array2::<Complex32>::zeros((n, n)),
                offset: Point::default(),
            })
            .collect();
        let ns = self.substeps;
        let on_chip = |p: Point| {
            // The FFT grid is periodic: a star off the detector would wrap
            // round to the far side, so it is not rendered at all.
            let c = |v: f64| (0.0..=(n - 1) as f64).contains(&v);
            c(p.x) && c(p.y)
        };
        if ns == 1 {
            self.phase_at(0);
            for f in fields.iter_mut().filter(|f| on_chip(f.position)) {
                self.engine.render(
                    self.phase.view(),
                    f.position,
                    f.flux,
                    &mut f.field,
                    Some(&mut image),
                );
            }
        } else {
            self.render_substeps(&mut fields, &mut image, &on_chip);
        }
        if self.science.is_some() {
            self.render_science(&mut fields, &on_chip);
        }
        if self.refs_on {
            let spots = self.reference_positions();
            self.refs.place(spots);
            self.refs.add_to(&mut image);
        }
        self.detector.apply(&mut image, &mut self.noise);
        if let Some(o) = &self.scene.science_offset {
            let d = o.at(self.t, self.scene.sampling);
            for f in fields.iter_mut() {
                f.offset = f.offset + d;
            }
        }
        let fiber = self.stage.position();
        let dt = self.scene.frame_period;
        let readings = match self.receiver.as_mut() {
            Some(r) => {
                let per_s = Self::injected(&fields, fiber, r.params().mfd) / dt;
                r.integrate(self.t, self.t + dt, per_s)
            }
            None => Vec::new(),
        };
        let rotation = self.scene.sky_rotation.as_ref();
        let meta = FrameMeta {
            index: self.index,
            t: self.t,
            exptime: self.scene.frame_period,
            date_obs: crate::time::date_obs(&self.scene.start_date, self.t),
            refs_on: Some(self.refs_on),
            fiber: Some(self.stage.position()),
            seed: Some(self.seed),
            source: Some(crate::frame::Origin::Simulator {
                scene: self.scene.name.clone(),
                seed: self.seed,
            }),
            parallactic: rotation.and_then(|r| r.parallactic(self.t)),
            rotation: rotation.map(|_| self.sky_angle()),
            receiver: readings,
        };
        self.advance();
        Frame {
            meta,
            image,
            fields,
        }
    }

    /// The star fields in the science band (the coupling figures' band):
    /// the middle sub-step's phase on the science pupil, each star where
    /// refraction puts it in that band at mid-exposure.
    fn render_science(&mut self, fields: &mut [StarField], on_chip: &dyn Fn(Point) -> bool) {
        let t_mid = self.t + self.substep_time(self.substeps / 2) * self.scene.frame_period;
        let Some(sci) = self.science.as_mut() else {
            return;
        };
        let ns = self.substeps;
        let cam = if ns == 1 {
            &self.phase
        } else {
            &self.phases[ns / 2]
        };
        sci.resample(self.engine.pupil(), cam);
        let offset = sci.bands.offset(self.scene.sampling, t_mid);
        for f in fields.iter_mut() {
            f.position = f.position + offset;
            if on_chip(f.position) {
                sci.engine
                    .render(sci.phase.view(), f.position, f.flux, &mut f.field, None);
            } else {
                f.field.fill(Complex32::new(0.0, 0.0));
            }
        }
    }

    /// The exposure in `substeps` samples: the phases in order (the residual
    /// evolves), then the renders in `SUBSTEP_GROUPS` fixed groups on the
    /// cores (group g takes sub-steps g, g + G, …), summed group by group,
    /// so the frame does not depend on the number of cores.
    fn render_substeps(
        &mut self,
        fields: &mut [StarField],
        image: &mut Array2<f32>,
        on_chip: &dyn Fn(Point) -> bool,
    ) {
        let ns = self.substeps;
        let mid = ns / 2;
        let share = 1.0 / ns as f64;
        let n = self.scene.size;
        let side = self.engine.pupil().side();
        while self.phases.len() < ns {
            self.phases.push(Array2::zeros((side, side)));
        }
        for k in 0..ns {
            self.phase_at(k);
            self.phases[k].assign(&self.phase);
        }
        if self.groups.is_empty() {
            self.groups = (0..SUBSTEP_GROUPS)
                .map(|_| {
                    Mutex::new(SubRender {
                        engine: PsfEngine::new(self.engine.pupil().clone()),
                        image: Array2::zeros((n, n)),
                        fields: Vec::new(),
                        scratch: Array2::zeros((n, n)),
                    })
                })
                .collect();
        }
        let stars: Vec<(Point, f64, bool)> = fields
            .iter()
            .map(|f| (f.position, f.flux * share, on_chip(f.position)))
            .collect();
        let phases = &self.phases;
        let groups = &self.groups;
        let job = |g: usize| {
            // A group whose helper panicked is redone here; its buffers are
            // refilled, so a poisoned lock is taken as it is.
            let mut guard = groups[g]
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            let r = &mut *guard;
            r.image.fill(0.0);
            r.fields.resize_with(stars.len(), || Array2::zeros((n, n)));
            for k in (g..ns).step_by(SUBSTEP_GROUPS) {
                for (s, &(pos, flux, on)) in stars.iter().enumerate() {
                    if !on {
                        continue;
                    }
                    let target = if k == mid {
                        &mut r.fields[s]
                    } else {
                        &mut r.scratch
                    };
                    r.engine
                        .render(phases[k].view(), pos, flux, target, Some(&mut r.image));
                }
            }
        };
        let done = crate::forkjoin::run(SUBSTEP_GROUPS, job);
        // A group whose helper failed is done again here.
        for (g, d) in done.iter().enumerate() {
            if d.is_none() {
                job(g);
            }
        }
        let gain = (ns as f32).sqrt();
        for (g, m) in self.groups.iter().enumerate() {
            let r = m.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            *image += &r.image;
            if g == mid % SUBSTEP_GROUPS {
                for (f, src) in fields.iter_mut().zip(&r.fields) {
                    if on_chip(f.position) {
                        f.field.zip_mut_with(src, |d, s| *d = s * gain);
                    }
                }
            }
        }
    }

    /// Advance turbulence, time and stage by one frame period without
    /// rendering.
    pub fn advance(&mut self) {
        let dt = self.scene.frame_period;
        let w = self.scene.turbulence.wind;
        if let Residual::Paper { screen, boil, .. } = &mut self.residual {
            screen.advance(w.x, w.y);
            if let Some(b) = boil {
                b.other.advance(w.x, w.y);
                b.theta += b.rate;
                if b.theta >= std::f64::consts::FRAC_PI_2 {
                    // The first screen's weight reached zero: the second
                    // takes its place and a fresh one enters with weight
                    // zero.
                    b.theta -= std::f64::consts::FRAC_PI_2;
                    b.epoch += 1;
                    let fresh = PhaseScreen::from_seed(
                        *screen.params(),
                        (self.seed ^ SCREEN_STREAM).wrapping_add(b.epoch),
                    );
                    *screen = std::mem::replace(&mut b.other, fresh);
                }
            }
        }
        self.stage.step(dt);
        self.index += 1;
        self.t = self.index as f64 * dt;
    }
}
