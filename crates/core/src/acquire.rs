//! The acquisition sequence as a pure state machine (paper §2.1–2.5).
//!
//! Frames and operator commands go in; effects (stage velocity, stage stop,
//! reference fibers on/off, messages) come out. There is no clock in here:
//! time is the frames' own `meta.t`, so the same inputs give the same
//! effects in the TUI, in a headless run and in tests.
//!
//! Phases: detecting → target selected → references on → identified →
//! aligning → holding, with `safe` (stage stopped, waiting for the target,
//! the references or the stage link to come back) and `failed`.

use crate::control::{PiController, PiParams, RefTracker, SpotRecord, TrackParams};
use crate::detect::{
    self, Blob, DetectError, HotPixelParams, HotPixels, LogParams, RoiParams, remeasure,
};
use crate::frame::{Frame, Image, Point};
use crate::identify::{self, Identification, IdentifyParams};
use crate::maintain::{MaintainConfig, MaintainView, Maintainer, Modes};
use crate::matched;
use serde::{Deserialize, Serialize};

/// Where the loop puts the fiber relative to the star.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetPoint {
    /// The exponentially filtered intensity centroid (the paper's choice).
    #[default]
    Centroid,
    /// The peak of the frame correlated with the mode's intensity, refined to
    /// sub-pixel: nearer the coupling optimum for an aberrated PSF.
    Matched,
}

/// How a headless run (or a test) picks the target without an operator.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutoSelect {
    Brightest,
    Index(usize),
    Nearest(Point),
}

impl std::str::FromStr for AutoSelect {
    type Err = String;
    /// `brightest`, `index:K` or `nearest:X,Y` (0-based pixels).
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("bad selection '{s}': expected brightest, index:K or nearest:X,Y");
        if s == "brightest" {
            return Ok(Self::Brightest);
        }
        if let Some(k) = s.strip_prefix("index:") {
            return k.parse().map(Self::Index).map_err(|_| bad());
        }
        if let Some(xy) = s.strip_prefix("nearest:") {
            let (x, y) = xy.split_once(',').ok_or_else(bad)?;
            let x: f64 = x.trim().parse().map_err(|_| bad())?;
            let y: f64 = y.trim().parse().map_err(|_| bad())?;
            if !(x.is_finite() && y.is_finite()) {
                return Err(format!(
                    "bad selection '{s}': nearest:X,Y takes finite pixel coordinates"
                ));
            }
            return Ok(Self::Nearest(Point::new(x, y)));
        }
        Err(bad())
    }
}

/// Bounds of the detection threshold the keys step through, ADU.
pub const MIN_THRESHOLD: f64 = 0.1;
pub const MAX_THRESHOLD: f64 = 1e6;

/// What the loop's velocity commands move.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Actuator {
    /// A fiber stage: the fiber and its reference spots move, the star
    /// stays.
    #[default]
    Fiber,
    /// A guider (guide pulses to a mount or a tip/tilt unit): the star
    /// moves the opposite way, the fiber and the reference spots stay.
    Star,
}

/// Everything the sequence can be tuned with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AcquireConfig {
    /// What the commands move (the prediction of the tracked positions
    /// between measurements follows it).
    pub actuator: Actuator,
    /// Blob detection on the camera frames.
    pub detect: LogParams,
    /// Hot-pixel correction before detection.
    pub hot_pixels: HotPixelParams,
    /// Multiplicative step of the minimum-intensity threshold per key press.
    pub threshold_step: f64,
    /// Step of the minimum and maximum σ per key press, pixels.
    pub sigma_step: f64,
    /// Time constant of the exponential centroid filter while the operator
    /// selects and the references are identified, seconds: a stable
    /// position, averaged over the tilt jitter. A frame of length dt weighs
    /// 1 − e^(−dt/τ) (0.2 for 50 ms frames with the default 0.224 s), so
    /// the filter averages the same time at any frame rate.
    pub centroid_time: f64,
    /// The same once the loop is closed, seconds (0.072 s: a weight of 0.5
    /// per 50 ms frame): a lighter filter lets the stage follow the slow
    /// image wander it is able to correct.
    pub loop_time: f64,
    /// Largest frame-to-frame jump of the target, pixels.
    pub target_window: f64,
    /// Smallest radius of the target's centroid aperture, pixels.
    pub min_aperture: f64,
    /// Time averaged before and after switching the references on,
    /// seconds (whole frames, at least one).
    pub ref_time: f64,
    /// Time skipped after the switch when frames do not say whether the
    /// references are lit, seconds (whole frames, at least one).
    pub ref_settle_time: f64,
    /// How many times identification is retried before the run fails.
    pub identify_retries: usize,
    /// Identification (difference-image detection, triplet cost, and the
    /// calibrated offset from the triangle centre to the science fiber).
    pub identify: IdentifyParams,
    /// Start aligning as soon as the references are identified.
    pub auto_align: bool,
    pub pi: PiParams,
    pub track: TrackParams,
    /// Half-size of the window in which tracked objects are re-measured.
    pub track_window: usize,
    /// Time carried by prediction alone before the references count as
    /// lost, seconds.
    pub max_predicted_time: f64,
    /// Separation under which the fiber counts as on the star, pixels.
    pub lock_radius: f64,
    /// Time in a row under `lock_radius` to declare holding, seconds.
    pub lock_time: f64,
    /// Time in a row beyond 3 × `lock_radius` before holding is given up
    /// for aligning, seconds: a single frame of image wander is not a lost
    /// lock.
    pub unlock_time: f64,
    /// Pointing maintenance once holding (scan, dither) from the
    /// receiver's readings.
    pub maintain: MaintainConfig,
    /// Time without the target or the references (stage stopped) before
    /// the run fails, seconds.
    pub lost_time: f64,
    pub target_point: TargetPoint,
    /// Mode-field diameter, pixels (for the matched target point and MFD
    /// units).
    pub mfd: f64,
    /// Frame period used when frames carry no usable time, seconds.
    pub frame_period: f64,
    /// Shortest time between two full-frame detections while the operator
    /// chooses, seconds. The candidate list is for a person to read; at the
    /// default 50 ms frames every frame is searched, a 1 kHz camera is
    /// searched every 50th frame while the target is followed on every one
    /// (the aperture centroid needs no search). 0: every frame.
    pub candidate_interval: f64,
    /// Candidates kept in the list, the brightest; lowering the threshold
    /// is refused once a search finds more (at that point noise fills the
    /// list and the search slows down).
    pub max_candidates: usize,
}

impl Default for AcquireConfig {
    fn default() -> Self {
        Self {
            actuator: Actuator::Fiber,
            // σ 1–6 px as blob_log's usual range; a threshold that keeps the
            // default scene's star (and, when lit, the three reference spots)
            // and drops the AO halo's speckles and the spots' Airy rings.
            detect: LogParams {
                threshold: 300.0,
                ..LogParams::default()
            },
            hot_pixels: HotPixelParams::default(),
            threshold_step: 1.25,
            sigma_step: 0.25,
            // The weights 0.2 and 0.5 of a 50 ms frame as time constants.
            centroid_time: -0.05 / 0.8f64.ln(),
            loop_time: -0.05 / 0.5f64.ln(),
            target_window: 8.0,
            min_aperture: 6.0,
            ref_time: 0.2,
            ref_settle_time: 0.05,
            identify_retries: 2,
            identify: IdentifyParams::default(),
            auto_align: true,
            pi: PiParams::default(),
            track: TrackParams::default(),
            track_window: 7,
            max_predicted_time: 1.0,
            lock_radius: 1.0,
            lock_time: 0.25,
            unlock_time: 0.25,
            maintain: MaintainConfig::default(),
            lost_time: 2.0,
            target_point: TargetPoint::Centroid,
            mfd: 9.0,
            frame_period: 0.05,
            candidate_interval: 0.05,
            max_candidates: 100,
        }
    }
}

/// What the operator (or a script) can ask for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Command {
    RaiseThreshold,
    LowerThreshold,
    RaiseMinSigma,
    LowerMinSigma,
    RaiseMaxSigma,
    LowerMaxSigma,
    /// Select candidate k of the current list (brightest first).
    Select(usize),
    /// Select by rule on the current candidates.
    SelectAuto(AutoSelect),
    /// Accept the target: ends the interactive part, references go on.
    Confirm,
    /// Back to detecting, references off, stage stopped.
    Abort,
    /// Switch the reference fibers (only outside the automatic sequence).
    RefsOn,
    RefsOff,
    /// Start or stop the alignment loop after identification.
    StartAlign,
    StopAlign,
    /// The stage link dropped or came back (from the shell).
    StageLinkDown(String),
    /// The link is back and the stage is where it was last known.
    StageLinkUp,
    /// The link is back but the stage is `distance` pixels from where it
    /// was last known (it moved, or its controller restarted elsewhere):
    /// the references are identified again before the loop closes.
    StageLinkUpMoved {
        distance: f64,
    },
    /// The link has been down longer than the shell allows: the run fails
    /// with this reason.
    StageLinkLost(String),
    /// The camera stopped delivering frames (from the shell): the stage is
    /// stopped, since the loop can no longer see what it does.
    CameraDown(String),
    /// Frames arrive again.
    CameraUp,
    /// Scan the fiber about its offset now (while holding).
    Scan,
    /// Switch the pointing maintenance's modes.
    SetMaintenance(Modes),
}

/// Severity of a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Level {
    Info,
    Warn,
    Error,
}

/// What the core asks the shell to do.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Effect {
    /// Command the stage to this velocity, pixels per second.
    SetVelocity(Point),
    /// Stop the stage now (safe state).
    StopStage,
    /// Switch the reference fibers.
    SetRefs(bool),
    /// Tell the operator.
    Message(Level, String),
}

/// The sequence's phase, as shown to the operator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "phase", content = "reason")]
pub enum Phase {
    Detecting,
    TargetSelected,
    ReferencesOn,
    Identified,
    Aligning,
    Holding,
    /// Stage stopped, waiting for what was lost to come back.
    Safe(SafeCause),
    /// Given up: the operator must start again.
    Failed(SafeCause),
}

/// Why the sequence stopped the stage (`Safe`) or gave up (`Failed`). The
/// sequence branches on this, never on the message made from it; the
/// operator reads its `Display`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "cause")]
pub enum SafeCause {
    /// The stage link is down, with the link's reason when it gave one.
    StageLinkDown { why: Option<String> },
    /// The stage link stayed down longer than the outage limit allows.
    StageLinkLost { why: String },
    /// The camera stopped delivering frames.
    CameraLost { why: String },
    /// The target was not found near where it was last seen.
    TargetLost { near: Point },
    /// No measured reference match for longer than the prediction allows,
    /// or the reference fibers were switched off.
    ReferencesLost { fibers_off: bool },
    /// What was lost stayed lost longer than `lost_time`.
    LostTooLong {
        lost: Box<SafeCause>,
        seconds: f64,
        frames: usize,
    },
    /// The reference asterism could not be identified.
    IdentificationFailed { why: String },
    /// An automatic selection rule no candidate satisfies.
    Selection { why: String },
}

impl SafeCause {
    /// Whether the cause is the stage link (down or lost): only the link
    /// coming back resumes from it.
    pub fn is_stage_link(&self) -> bool {
        matches!(
            self,
            SafeCause::StageLinkDown { .. } | SafeCause::StageLinkLost { .. }
        )
    }

    /// Whether the cause is the camera: only frames coming back resume.
    pub fn is_camera(&self) -> bool {
        matches!(self, SafeCause::CameraLost { .. })
    }
}

impl std::fmt::Display for SafeCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SafeCause::StageLinkDown { why: Some(why) } => write!(f, "stage link down: {why}"),
            SafeCause::StageLinkDown { why: None } => f.write_str("stage link down"),
            SafeCause::StageLinkLost { why } => f.write_str(why),
            SafeCause::CameraLost { why } => write!(f, "camera lost: {why}"),
            SafeCause::TargetLost { near } => {
                write!(f, "target lost near ({:.1}, {:.1})", near.x, near.y)
            }
            SafeCause::ReferencesLost { fibers_off: false } => {
                f.write_str("references lost: no measured match")
            }
            SafeCause::ReferencesLost { fibers_off: true } => {
                f.write_str("references lost: the reference fibers are off")
            }
            SafeCause::LostTooLong {
                lost,
                seconds,
                frames,
            } => write!(f, "{lost} for more than {seconds} s ({frames} frames)"),
            SafeCause::IdentificationFailed { why } => {
                write!(f, "reference identification failed: {why}")
            }
            SafeCause::Selection { why } => f.write_str(why),
        }
    }
}

impl Phase {
    /// The phase without its reason (telemetry, summaries).
    pub fn state(&self) -> State {
        match self {
            Phase::Detecting => State::Detecting,
            Phase::TargetSelected => State::TargetSelected,
            Phase::ReferencesOn => State::ReferencesOn,
            Phase::Identified => State::Identified,
            Phase::Aligning => State::Aligning,
            Phase::Holding => State::Holding,
            Phase::Safe(_) => State::Safe,
            Phase::Failed(_) => State::Failed,
        }
    }

    /// A short lower-case name (telemetry, status line).
    pub fn name(&self) -> &'static str {
        self.state().name()
    }
}

/// The sequence's phase without its reason: a telemetry row's `state`,
/// written and read as its lower-case name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    Detecting,
    TargetSelected,
    ReferencesOn,
    Identified,
    Aligning,
    Holding,
    Safe,
    Failed,
}

impl State {
    /// Every state, in the sequence's order.
    pub const ALL: [State; 8] = [
        State::Detecting,
        State::TargetSelected,
        State::ReferencesOn,
        State::Identified,
        State::Aligning,
        State::Holding,
        State::Safe,
        State::Failed,
    ];

    /// The lower-case name (telemetry's `state` column, the JSON summary).
    pub fn name(self) -> &'static str {
        match self {
            State::Detecting => "detecting",
            State::TargetSelected => "target_selected",
            State::ReferencesOn => "references_on",
            State::Identified => "identified",
            State::Aligning => "aligning",
            State::Holding => "holding",
            State::Safe => "safe",
            State::Failed => "failed",
        }
    }

    /// The state of a name as [`State::name`] writes it.
    pub fn from_name(name: &str) -> Option<State> {
        State::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Safe or failed: the stage stopped for a cause.
    pub fn is_stopped(self) -> bool {
        matches!(self, State::Safe | State::Failed)
    }
}

impl std::fmt::Display for State {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The target as followed frame to frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetTrack {
    /// This frame's raw centroid (None when not found this frame).
    pub raw: Option<Point>,
    /// The exponentially filtered centroid (the cyan +).
    pub filtered: Point,
    /// The point the loop steers to (filtered centroid or matched filter).
    pub aim: Point,
    pub brightness: f64,
    pub radius: f64,
    /// Background-subtracted flux in the centroid aperture, ADU: the
    /// running reference a lost target is judged against.
    pub flux: f64,
    /// Consecutive frames without a measurement.
    pub missed: usize,
}

/// What the interface shows and the telemetry records after each frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub frame: u64,
    pub t: f64,
    pub phase: Phase,
    pub params: LogParams,
    /// Candidates of the last full detection, brightest first, at most
    /// `max_candidates`.
    pub candidates: Vec<Blob>,
    /// How many that detection found.
    pub candidates_found: usize,
    /// The frame that detection ran on (the list is not refreshed every
    /// frame: at most every `candidate_interval`, never in the loop).
    pub candidates_frame: Option<u64>,
    pub selected: Option<usize>,
    pub target: Option<TargetTrack>,
    /// Tracked reference-spot positions once identified.
    pub references: Option<[Point; 3]>,
    /// Inferred science-fiber position once identified.
    pub fiber: Option<Point>,
    /// |aim − fiber|, pixels.
    pub separation: Option<f64>,
    /// Last commanded stage velocity.
    pub velocity: Point,
    /// Whether this frame's reference positions were measured or predicted.
    pub tracked_by_measurement: Option<bool>,
    /// The measured match's cost this frame (infinite: nothing measured).
    pub track_cost: Option<f64>,
    /// Hot pixels corrected in this frame.
    pub hot_pixels: usize,
    pub refs_on: bool,
    pub stage_link_up: bool,
    /// Pointing maintenance: modes, offset, activity, receiver level.
    pub maintenance: MaintainView,
    /// What the current step waits for, in the operator's words, where it
    /// waits for something other than a key (frames to collect, the link
    /// or the camera to come back, the loop to converge).
    pub waiting_for: Option<String>,
}

/// Wrong configuration given to the sequence.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AcquireError {
    #[error("detection settings: {0}")]
    Detect(#[from] DetectError),
    #[error("acquisition setting '{field}' is {value}: {expected}")]
    Setting {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
}

/// The acquisition sequence.
#[derive(Debug)]
pub struct Acquisition {
    cfg: AcquireConfig,
    phase: Phase,
    hot: HotPixels,
    candidates: Vec<Blob>,
    candidates_found: usize,
    selected: Option<usize>,
    pending_select: Option<AutoSelect>,
    target: Option<TargetTrack>,
    confirmed: bool,
    /// Hot-pixel-corrected frames with the references off, newest last.
    before: Vec<Image>,
    after: Vec<Image>,
    settle_left: usize,
    /// The frame period the frame counts are made of: the frames' own
    /// spacing, smoothed, starting from `frame_period`.
    period: f64,
    /// The current frame's time since the last, seconds (the filters'
    /// weights).
    dt: f64,
    retries_left: usize,
    asterism: Option<Identification>,
    tracker: Option<RefTracker>,
    pi: PiController,
    velocity: Point,
    refs_on: bool,
    link_up: bool,
    /// Why the camera is down, while it is.
    camera_lost: Option<String>,
    in_lock: usize,
    /// Frames in a row beyond 3 × `lock_radius` while holding.
    out_of_lock: usize,
    maint: Maintainer,
    /// The phase to return to when a safe state clears.
    resume: Option<Phase>,
    last_t: Option<f64>,
    /// Time of the last full-frame detection; `None` asks for one on the
    /// next frame (start, new detection settings, abort).
    last_full_t: Option<f64>,
    /// The last hot-pixel-corrected frame (for commands between frames).
    last_image: Image,
    snapshot: Snapshot,
}

impl Acquisition {
    pub fn new(cfg: AcquireConfig) -> Result<Self, AcquireError> {
        cfg.detect.validate()?;
        let hot = HotPixels::new(cfg.hot_pixels.clone())?;
        let check = |ok: bool, field, value: f64, expected| {
            if ok {
                Ok(())
            } else {
                Err(AcquireError::Setting {
                    field,
                    value: value.to_string(),
                    expected,
                })
            }
        };
        for (field, v) in [
            ("centroid_time", cfg.centroid_time),
            ("loop_time", cfg.loop_time),
            ("ref_time", cfg.ref_time),
            ("ref_settle_time", cfg.ref_settle_time),
            ("max_predicted_time", cfg.max_predicted_time),
            ("lock_time", cfg.lock_time),
            ("unlock_time", cfg.unlock_time),
            ("lost_time", cfg.lost_time),
        ] {
            check(
                v.is_finite() && v > 0.0,
                field,
                v,
                "a positive time in seconds",
            )?;
        }
        check(
            cfg.frame_period > 0.0,
            "frame_period",
            cfg.frame_period,
            "a positive time in seconds",
        )?;
        check(
            cfg.candidate_interval >= 0.0 && cfg.candidate_interval.is_finite(),
            "candidate_interval",
            cfg.candidate_interval,
            "a time in seconds, 0 or more",
        )?;
        check(
            cfg.threshold_step > 1.0,
            "threshold_step",
            cfg.threshold_step,
            "a factor above 1",
        )?;
        if let Some((field, v, expected)) = cfg.maintain.check() {
            return Err(AcquireError::Setting {
                field,
                value: v.to_string(),
                expected,
            });
        }
        // A scan's steps (up to 2.5 × its radius, the last point to the
        // fitted peak) and the modulation must stay inside the distance at
        // which holding is given up, or maintenance would break the lock.
        let m = &cfg.maintain;
        check(
            2.5 * m.scan.radius < 3.0 * cfg.lock_radius,
            "maintain.scan.radius",
            m.scan.radius,
            "a radius under 1.2 × lock_radius (its steps must keep the lock)",
        )?;
        check(
            m.dither.radius < cfg.lock_radius,
            "maintain.dither.radius",
            m.dither.radius,
            "a radius under lock_radius",
        )?;
        let maint = Maintainer::new(cfg.maintain.clone(), cfg.mfd);
        let snapshot = Snapshot {
            frame: 0,
            t: 0.0,
            phase: Phase::Detecting,
            params: cfg.detect.clone(),
            candidates: Vec::new(),
            candidates_found: 0,
            candidates_frame: None,
            selected: None,
            target: None,
            references: None,
            fiber: None,
            separation: None,
            velocity: Point::default(),
            tracked_by_measurement: None,
            track_cost: None,
            hot_pixels: 0,
            refs_on: false,
            stage_link_up: true,
            maintenance: maint.view(),
            waiting_for: None,
        };
        let period = cfg.frame_period;
        Ok(Self {
            pi: PiController::new(cfg.pi.clone()),
            retries_left: cfg.identify_retries,
            cfg,
            phase: Phase::Detecting,
            hot,
            candidates: Vec::new(),
            candidates_found: 0,
            selected: None,
            pending_select: None,
            target: None,
            confirmed: false,
            before: Vec::new(),
            after: Vec::new(),
            settle_left: 0,
            period,
            dt: period,
            asterism: None,
            tracker: None,
            velocity: Point::default(),
            refs_on: false,
            link_up: true,
            camera_lost: None,
            in_lock: 0,
            out_of_lock: 0,
            maint,
            resume: None,
            last_t: None,
            last_full_t: None,
            last_image: Image::zeros((0, 0)),
            snapshot,
        })
    }

    pub fn config(&self) -> &AcquireConfig {
        &self.cfg
    }

    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    /// The state after the last frame (what the interface draws).
    pub fn snapshot(&self) -> &Snapshot {
        &self.snapshot
    }

    /// The identified asterism, once there is one.
    pub fn asterism(&self) -> Option<&Identification> {
        self.asterism.as_ref()
    }

    /// Apply an operator command.
    pub fn command(&mut self, cmd: Command) -> Vec<Effect> {
        let mut fx = Vec::new();
        if matches!(
            cmd,
            Command::RaiseThreshold
                | Command::LowerThreshold
                | Command::RaiseMinSigma
                | Command::LowerMinSigma
                | Command::RaiseMaxSigma
                | Command::LowerMaxSigma
        ) {
            // New settings: the next frame is searched with them.
            self.last_full_t = None;
        }
        let crowded = self.candidates_found > self.cfg.max_candidates;
        let p = &mut self.cfg.detect;
        match cmd {
            Command::RaiseThreshold => {
                p.threshold = (p.threshold * self.cfg.threshold_step).min(MAX_THRESHOLD)
            }
            Command::LowerThreshold if crowded => fx.push(warn(&format!(
                "threshold kept at {:.1} ADU: {} candidates already (the list shows the brightest {}); noise fills the list below",
                p.threshold, self.candidates_found, self.cfg.max_candidates
            ))),
            Command::LowerThreshold => {
                p.threshold = (p.threshold / self.cfg.threshold_step).max(MIN_THRESHOLD)
            }
            Command::RaiseMinSigma => {
                p.min_sigma = (p.min_sigma + self.cfg.sigma_step).min(p.max_sigma)
            }
            Command::LowerMinSigma => {
                p.min_sigma = (p.min_sigma - self.cfg.sigma_step).max(self.cfg.sigma_step)
            }
            Command::RaiseMaxSigma => p.max_sigma += self.cfg.sigma_step,
            Command::LowerMaxSigma => {
                p.max_sigma = (p.max_sigma - self.cfg.sigma_step).max(p.min_sigma)
            }
            Command::Select(k) => self.select_index(k, &mut fx),
            Command::SelectAuto(rule) => self.auto_select(rule, &mut fx),
            Command::Confirm => match (&self.phase, &self.target) {
                (Phase::TargetSelected, Some(_)) => {
                    self.confirmed = true;
                    if self.refs_on {
                        // The references are found as what lights up when
                        // they go on: the sky frames before must be dark.
                        self.refs_on = false;
                        self.before.clear();
                        self.settle_left = self.frames(self.cfg.ref_settle_time);
                        fx.push(Effect::SetRefs(false));
                        fx.push(info(
                            "target confirmed: references off for the sky frames, then on to find them",
                        ));
                    } else {
                        fx.push(info(
                            "target confirmed: collecting frames before the references go on",
                        ));
                    }
                }
                _ => fx.push(warn("nothing to confirm: select a candidate first")),
            },
            Command::Abort => {
                fx.push(Effect::StopStage);
                if self.refs_on {
                    fx.push(Effect::SetRefs(false));
                    self.refs_on = false;
                }
                self.reset_sequence();
                fx.push(info("aborted: back to detecting"));
            }
            Command::RefsOn | Command::RefsOff => {
                let on = matches!(cmd, Command::RefsOn);
                if matches!(self.phase, Phase::Detecting | Phase::TargetSelected) {
                    self.refs_on = on;
                    self.before.clear();
                    self.settle_left = if on { 0 } else { self.frames(self.cfg.ref_settle_time) };
                    fx.push(Effect::SetRefs(on));
                } else {
                    fx.push(warn("the references are under the sequence's control now"));
                }
            }
            Command::StartAlign => {
                if self.phase == Phase::Identified {
                    self.pi.reset();
                    self.set_phase(Phase::Aligning, &mut fx);
                } else {
                    fx.push(warn("alignment needs identified references"));
                }
            }
            Command::StopAlign => {
                if matches!(self.phase, Phase::Aligning | Phase::Holding) {
                    self.stop(&mut fx);
                    self.set_phase(Phase::Identified, &mut fx);
                }
            }
            Command::StageLinkDown(why) => {
                self.link_up = false;
                self.velocity = Point::default();
                if self.is_closed_loop() || matches!(self.phase, Phase::Safe(_)) {
                    if self.resume.is_none() {
                        self.resume = Some(Phase::Aligning);
                    }
                    self.phase = Phase::Safe(SafeCause::StageLinkDown {
                        why: Some(why.clone()),
                    });
                    fx.push(Effect::Message(
                        Level::Error,
                        format!("stage link down ({why}): no motion commanded"),
                    ));
                } else {
                    // Nothing moves yet, but the operator must know before
                    // the loop would close.
                    fx.push(Effect::Message(
                        Level::Error,
                        format!("stage link down: {why}"),
                    ));
                }
            }
            Command::StageLinkUp => {
                self.link_up = true;
                if let (Phase::Safe(r), Some(why)) = (&self.phase, &self.camera_lost)
                    && r.is_stage_link()
                {
                    // Still nothing to steer by.
                    self.phase = Phase::Safe(SafeCause::CameraLost { why: why.clone() });
                    fx.push(info("stage link restored; the camera is still down"));
                } else if matches!(&self.phase, Phase::Safe(r) if r.is_stage_link()) {
                    let back = self.resume.take().unwrap_or(Phase::Aligning);
                    self.pi.reset();
                    self.set_phase(back, &mut fx);
                    fx.push(info("stage link restored: loop resumed"));
                }
            }
            Command::StageLinkUpMoved { distance } => {
                self.link_up = true;
                if self.is_closed_loop() {
                    // The references moved with the stage: where the tracker
                    // expects them is stale. Identify them afresh from the
                    // frames with the references on (those before, without
                    // them, show the sky, which did not move).
                    self.stop(&mut fx);
                    self.tracker = None;
                    self.asterism = None;
                    self.resume = None;
                    self.in_lock = 0;
                    self.after.clear();
                    self.settle_left = 0;
                    self.retries_left = self.cfg.identify_retries;
                    if !self.refs_on {
                        self.refs_on = true;
                        self.settle_left = self.frames(self.cfg.ref_settle_time);
                        fx.push(Effect::SetRefs(true));
                    }
                    fx.push(warn(&format!(
                        "stage link restored, but the stage moved {distance:.1} px while it was down: identifying the references again"
                    )));
                    if let Some(why) = &self.camera_lost {
                        // Identified afresh once frames come again.
                        self.resume = Some(Phase::ReferencesOn);
                        self.phase = Phase::Safe(SafeCause::CameraLost { why: why.clone() });
                    } else {
                        self.set_phase(Phase::ReferencesOn, &mut fx);
                    }
                } else {
                    if self.phase == Phase::ReferencesOn {
                        self.after.clear();
                    }
                    fx.push(info(&format!(
                        "stage link restored (the stage moved {distance:.1} px while it was down)"
                    )));
                }
            }
            Command::CameraDown(why) => {
                self.camera_lost = Some(why.clone());
                if self.is_closed_loop() {
                    if self.resume.is_none() {
                        self.resume = Some(if self.phase == Phase::Identified {
                            Phase::Identified
                        } else {
                            Phase::Aligning
                        });
                    }
                    self.stop(&mut fx);
                    self.phase = Phase::Safe(SafeCause::CameraLost { why: why.clone() });
                    fx.push(Effect::Message(
                        Level::Error,
                        format!("camera lost ({why}): stage stopped"),
                    ));
                } else {
                    fx.push(Effect::Message(Level::Error, format!("camera lost: {why}")));
                }
            }
            Command::CameraUp => {
                self.camera_lost = None;
                if matches!(&self.phase, Phase::Safe(r) if r.is_camera()) {
                    if self.link_up {
                        let back = self.resume.take().unwrap_or(Phase::Aligning);
                        self.pi.reset();
                        self.set_phase(back, &mut fx);
                        fx.push(info("camera back: loop resumed"));
                    } else {
                        self.phase = Phase::Safe(SafeCause::StageLinkDown { why: None });
                        fx.push(info("camera back; the stage link is still down"));
                    }
                } else {
                    fx.push(info("camera back"));
                }
            }
            Command::StageLinkLost(why) => {
                self.link_up = false;
                if !matches!(self.phase, Phase::Failed(_)) {
                    self.stop(&mut fx);
                    self.fail(SafeCause::StageLinkLost { why }, &mut fx);
                }
            }
            Command::Scan => {
                if !self.maint.modes().scan {
                    fx.push(warn("scanning is off: switch the maintenance to scan first"));
                } else {
                    match self.maint.request_scan() {
                        Ok(()) => fx.push(info("scanning for the coupling optimum")),
                        Err(why) => fx.push(warn(why)),
                    }
                }
            }
            Command::SetMaintenance(m) => {
                self.maint.set_modes(m);
                fx.push(info(&format!("pointing maintenance: {}", m.name())));
            }
        }
        self.snapshot.maintenance = self.maint.view();
        self.snapshot.params = self.cfg.detect.clone();
        self.snapshot.phase = self.phase.clone();
        self.snapshot.refs_on = self.refs_on;
        self.snapshot.stage_link_up = self.link_up;
        self.snapshot.selected = self.selected;
        fx
    }

    /// Process one camera frame.
    pub fn frame(&mut self, frame: &Frame) -> Vec<Effect> {
        let mut fx = Vec::new();
        // A frame is here: whatever said the camera was lost, it is back.
        self.camera_lost = None;
        let dt = match self.last_t {
            Some(t0) if frame.meta.t > t0 => frame.meta.t - t0,
            _ => self.cfg.frame_period,
        };
        self.last_t = Some(frame.meta.t);
        // The period the counts are made of follows the frames' spacing,
        // each frame moving it at most a tenth of the way and never by more
        // than a factor of two: one long gap (a camera back after an
        // outage) or a burst does not turn every timeout into one frame or
        // into thousands.
        let seen = dt.clamp(0.5 * self.period, 2.0 * self.period);
        self.period += 0.1 * (seen - self.period);
        self.dt = dt;
        let mut image = frame.image.clone();
        // Once the loop is closed only the tracked windows matter: the learned
        // static map is applied without the full-frame search.
        let corrected = if self.is_closed_loop() {
            Ok(self.hot.correct_static(&mut image))
        } else {
            self.hot.correct(&mut image)
        };
        let hot = match corrected {
            Ok(h) => h,
            Err(e) => {
                // An unusable frame: say which, and move nothing on it.
                let src = frame
                    .meta
                    .source
                    .as_ref()
                    .map_or_else(|| "camera".to_string(), ToString::to_string);
                fx.push(Effect::Message(
                    Level::Error,
                    format!("frame {} ({src}) skipped: {e}", frame.meta.index),
                ));
                if self.is_closed_loop() && self.velocity != Point::default() {
                    self.stop(&mut fx);
                }
                // Its receiver readings still count.
                self.maintain(frame, &mut fx);
                self.update_snapshot(frame, 0);
                return fx;
            }
        };
        let refs_lit = frame.meta.refs_on.unwrap_or(self.refs_on);

        // Full detection while the operator chooses, and for the display, at
        // most every `candidate_interval` (a relative 1e-9 absorbs the
        // rounding of frame times k·period).
        let choosing = !self.is_closed_loop();
        let due = match self.last_full_t {
            None => true,
            Some(t0) => {
                let gap = frame.meta.t - t0;
                // Time going backwards (a new recording) also searches.
                gap.is_nan() || gap < 0.0 || gap >= self.cfg.candidate_interval * (1.0 - 1e-9)
            }
        };
        if choosing && (due || self.pending_select.is_some()) {
            self.last_full_t = Some(frame.meta.t);
            match detect::detect(&image, &self.cfg.detect, None) {
                Ok(d) => {
                    let mut blobs = d.blobs;
                    blobs.sort_by(|a, b| b.brightness.total_cmp(&a.brightness));
                    self.candidates_found = blobs.len();
                    blobs.truncate(self.cfg.max_candidates);
                    self.candidates = blobs;
                    self.snapshot.candidates_frame = Some(frame.meta.index);
                }
                Err(e) => fx.push(Effect::Message(Level::Error, e.to_string())),
            }
        }
        if let Some(rule) = self.pending_select.take() {
            self.auto_select(rule, &mut fx);
        }

        match self.phase.clone() {
            Phase::Detecting | Phase::Failed(_) => {}
            Phase::TargetSelected => {
                self.follow_target(&image, true, &mut fx);
                // Frames that do not say whether the references are lit
                // wait out the switch before they count as dark.
                let dark = match frame.meta.refs_on {
                    Some(on) => !on,
                    None if self.settle_left > 0 && !self.refs_on => {
                        self.settle_left -= 1;
                        false
                    }
                    None => !refs_lit,
                };
                if dark {
                    let n = self.frames(self.cfg.ref_time);
                    push_bounded(&mut self.before, image.clone(), n);
                }
                if self.confirmed && self.before.len() >= self.frames(self.cfg.ref_time) {
                    self.refs_on = true;
                    self.after.clear();
                    self.settle_left = self.frames(self.cfg.ref_settle_time);
                    fx.push(Effect::SetRefs(true));
                    self.set_phase(Phase::ReferencesOn, &mut fx);
                }
            }
            Phase::ReferencesOn => {
                self.follow_target(&image, true, &mut fx);
                let lit = match frame.meta.refs_on {
                    Some(on) => on,
                    None if self.settle_left > 0 => {
                        self.settle_left -= 1;
                        false
                    }
                    None => true,
                };
                if lit {
                    self.after.push(image.clone());
                }
                if self.after.len() >= self.frames(self.cfg.ref_time) {
                    self.try_identify(&mut fx);
                }
            }
            Phase::Identified => {
                self.follow_target(&image, false, &mut fx);
                self.track_refs(&image, dt);
            }
            Phase::Aligning | Phase::Holding => {
                self.predict_target(dt);
                self.follow_target(&image, false, &mut fx);
                self.track_refs(&image, dt);
                self.control(&image, dt, refs_lit, &mut fx);
            }
            Phase::Safe(reason) => {
                self.follow_target(&image, false, &mut fx);
                self.track_refs(&image, dt);
                self.try_resume(&reason, &mut fx);
            }
        }
        self.maintain(frame, &mut fx);
        self.update_snapshot(frame, hot.len());
        self.last_image = image;
        fx
    }

    /// Pointing maintenance: this frame's fiber position relative to the
    /// camera's target point, then the receiver's readings that came with
    /// it.
    fn maintain(&mut self, frame: &Frame, fx: &mut Vec<Effect>) {
        let holding = self.phase == Phase::Holding;
        let rel = match (&self.target, &self.tracker) {
            (Some(t), Some(tr)) if self.is_closed_loop() && t.missed == 0 => {
                Some((tr.fiber() - t.aim, t.brightness))
            }
            _ => None,
        };
        if let Some(m) = self.maint.frame(frame.meta.t, holding, rel) {
            fx.push(info(&m));
        }
        for r in &frame.meta.receiver {
            if let Some(m) = self.maint.reading(*r) {
                fx.push(info(&m));
            }
        }
        self.snapshot.maintenance = self.maint.view();
    }

    fn is_closed_loop(&self) -> bool {
        matches!(
            self.phase,
            Phase::Identified | Phase::Aligning | Phase::Holding | Phase::Safe(_)
        )
    }

    /// Select by `rule`: at once where there are candidates, on the next
    /// frame with candidates otherwise. A rule no candidate can satisfy
    /// (an index beyond the list) fails the sequence with the reason: a
    /// run without an operator must not wait for ever on a choice that
    /// cannot be made.
    fn auto_select(&mut self, rule: AutoSelect, fx: &mut Vec<Effect>) {
        if self.candidates.is_empty() {
            self.pending_select = Some(rule);
            return;
        }
        match self.resolve(rule) {
            Some(k) => self.select_index(k, fx),
            None => {
                let why = match rule {
                    AutoSelect::Index(k) => format!(
                        "automatic selection index:{k}: only {} candidates (0 to {})",
                        self.candidates.len(),
                        self.candidates.len() - 1
                    ),
                    _ => "automatic selection found no candidate".to_string(),
                };
                fx.push(Effect::Message(Level::Error, why.clone()));
                self.phase = Phase::Failed(SafeCause::Selection { why });
            }
        }
    }

    fn resolve(&self, rule: AutoSelect) -> Option<usize> {
        if self.candidates.is_empty() {
            return None;
        }
        match rule {
            // Candidates are kept brightest first.
            AutoSelect::Brightest => Some(0),
            AutoSelect::Index(k) => (k < self.candidates.len()).then_some(k),
            AutoSelect::Nearest(p) => self
                .candidates
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.centroid.dist(p).total_cmp(&b.1.centroid.dist(p)))
                .map(|(k, _)| k),
        }
    }

    fn select_index(&mut self, k: usize, fx: &mut Vec<Effect>) {
        if !matches!(self.phase, Phase::Detecting | Phase::TargetSelected) {
            fx.push(warn(
                "the target is fixed once confirmed: abort to choose again",
            ));
            return;
        }
        let Some(b) = self.candidates.get(k) else {
            fx.push(warn(&format!(
                "no candidate {k}: {} on the list",
                self.candidates.len()
            )));
            return;
        };
        self.selected = Some(k);
        let sigma = (b.radius / std::f64::consts::SQRT_2).max(self.cfg.min_aperture / 3.0);
        let flux = aperture(&self.last_image, b.centroid, sigma).map_or(0.0, |m| m.1);
        self.target = Some(TargetTrack {
            raw: Some(b.centroid),
            filtered: b.centroid,
            aim: b.centroid,
            brightness: b.brightness,
            radius: b.radius,
            flux,
            missed: 0,
        });
        self.confirmed = false;
        fx.push(info(&format!(
            "target: candidate {k} at ({:.1}, {:.1})",
            b.centroid.x, b.centroid.y
        )));
        self.set_phase(Phase::TargetSelected, fx);
    }

    /// With a guider the star moves by the opposite of the commanded
    /// velocity: the filtered centroid is moved with it before the new
    /// measurement is blended in, so the filter does not lag the motion
    /// the loop itself makes (as the reference tracker predicts the spots
    /// with a fiber stage).
    fn predict_target(&mut self, dt: f64) {
        if self.cfg.actuator == Actuator::Star
            && let Some(t) = self.target.as_mut()
        {
            t.filtered = t.filtered - self.velocity * dt;
        }
    }

    /// Follow the target: the candidate nearest the filtered centroid (full
    /// detection) or a windowed re-measurement (closed loop).
    fn follow_target(&mut self, image: &Image, use_candidates: bool, fx: &mut Vec<Effect>) {
        let Some(t) = self.target.as_mut() else {
            return;
        };
        let window = self.cfg.target_window;
        // The centroid is always the intensity-weighted mean in a fixed
        // aperture about the filtered position (paper §2.2), at least
        // `min_aperture` in radius: an aberrated PSF may break into lumps,
        // and a blob search would jump from one lump to another where the
        // aperture averages them.
        let sigma = (t.radius / std::f64::consts::SQRT_2).max(self.cfg.min_aperture / 3.0);
        let flux_ref = t.flux;
        let closed = !use_candidates;
        let found = aperture(image, t.filtered, sigma)
            .filter(|(c, flux, _)| {
                // Closed loop: lost when the aperture holds under a quarter
                // of the flux it had at selection.
                let enough = if closed {
                    *flux > 0.25 * flux_ref
                } else {
                    *flux > 0.0
                };
                c.dist(t.filtered) <= window && enough && flux.is_finite()
            })
            .map(|(c, flux, brightness)| {
                // While choosing, the candidate under the target names it
                // in the list (and gives its size).
                let cand = if use_candidates {
                    self.candidates
                        .iter()
                        .enumerate()
                        .filter(|(_, b)| b.centroid.dist(c) <= window)
                        .min_by(|a, b| a.1.centroid.dist(c).total_cmp(&b.1.centroid.dist(c)))
                } else {
                    None
                };
                (cand.map(|(k, _)| k), c, brightness, flux)
            });
        match found {
            Some((k, c, brightness, flux)) => {
                let tau = if use_candidates {
                    self.cfg.centroid_time
                } else {
                    self.cfg.loop_time
                };
                let a = 1.0 - (-self.dt / tau).exp();
                t.filtered = t.filtered * (1.0 - a) + c * a;
                t.raw = Some(c);
                t.brightness = brightness;
                if use_candidates {
                    // The reference flux follows the star (seeing, clouds)
                    // while the operator chooses, then stays.
                    t.flux = if t.flux > 0.0 {
                        0.8 * t.flux + 0.2 * flux
                    } else {
                        flux
                    };
                }
                t.missed = 0;
                if k.is_some() {
                    self.selected = k;
                }
            }
            None => {
                t.raw = None;
                t.missed += 1;
                if t.missed == 1 && matches!(self.phase, Phase::TargetSelected) {
                    fx.push(warn("target not found in this frame"));
                }
            }
        }
        t.aim = match self.cfg.target_point {
            TargetPoint::Centroid => t.filtered,
            TargetPoint::Matched => {
                matched::peak_near(image, t.filtered, self.cfg.mfd, self.cfg.track_window)
                    .unwrap_or(t.filtered)
            }
        };
    }

    fn try_identify(&mut self, fx: &mut Vec<Effect>) {
        let result = identify::identify(&self.before, &self.after, &self.cfg.identify);
        match result {
            Ok(ast) => {
                // Brightness over the local background: the star's halo
                // raises the background near a reference, not its spot.
                let records = ast.refs.map(|b| SpotRecord {
                    position: b.centroid,
                    brightness: b.brightness - b.background,
                    radius: b.radius,
                });
                fx.push(info(&format!(
                    "references identified: science fiber at ({:.1}, {:.1})",
                    ast.fiber.x, ast.fiber.y
                )));
                self.tracker = Some(RefTracker::new(
                    records,
                    self.cfg.identify.fiber_offset,
                    self.cfg.track.clone(),
                ));
                self.asterism = Some(ast);
                self.set_phase(Phase::Identified, fx);
                if self.cfg.auto_align {
                    self.pi.reset();
                    self.set_phase(Phase::Aligning, fx);
                }
            }
            Err(e) if self.retries_left > 0 => {
                self.retries_left -= 1;
                self.after.clear();
                fx.push(warn(&format!("{e}; retrying ({} left)", self.retries_left)));
            }
            Err(e) => {
                self.stop(fx);
                self.fail(SafeCause::IdentificationFailed { why: e.to_string() }, fx);
            }
        }
    }

    /// Predict from the commanded velocity, then let a good measured match
    /// overrule the prediction.
    fn track_refs(&mut self, image: &Image, dt: f64) {
        let Some(tr) = self.tracker.as_mut() else {
            return;
        };
        // The spots move with a fiber stage, not with guide pulses.
        let v = match self.cfg.actuator {
            Actuator::Fiber => self.velocity,
            Actuator::Star => Point::default(),
        };
        tr.predict(v, dt);
        let pos = tr.positions();
        let recs = tr.records();
        let mut measured = [recs[0]; 3];
        let mut all = true;
        for i in 0..3 {
            match measure_near(
                image,
                pos[i],
                self.cfg.track_window,
                recs[i].radius,
                self.cfg.detect.threshold,
            ) {
                Some(m) => {
                    measured[i] = SpotRecord {
                        position: m.centroid,
                        brightness: m.brightness - m.background,
                        radius: recs[i].radius,
                    }
                }
                None => all = false,
            }
        }
        let u = tr.correct(all.then_some(&measured));
        self.snapshot.tracked_by_measurement =
            Some(u.source == crate::control::TrackSource::Measured);
        self.snapshot.track_cost = Some(u.cost);
    }

    fn control(&mut self, _image: &Image, dt: f64, refs_lit: bool, fx: &mut Vec<Effect>) {
        let (Some(t), Some(tr)) = (&self.target, &self.tracker) else {
            return;
        };
        let (missed, last_seen, aim) = (t.missed, t.filtered, t.aim);
        let (predicted, fiber) = (tr.consecutive_predictions(), tr.fiber());
        if missed > 0 {
            self.stop(fx);
            self.enter_safe(SafeCause::TargetLost { near: last_seen }, fx);
            return;
        }
        if !refs_lit || predicted > self.frames(self.cfg.max_predicted_time) {
            self.stop(fx);
            self.enter_safe(
                SafeCause::ReferencesLost {
                    fibers_off: !refs_lit,
                },
                fx,
            );
            return;
        }
        if !self.link_up {
            return;
        }
        // The setpoint: the camera's target point plus the maintenance's
        // offset (and its scan point or modulation while holding).
        let t = self.last_t.unwrap_or(0.0);
        if let Some(m) = self.maint.tick(t) {
            fx.push(info(&m));
        }
        let error = aim + self.maint.setpoint(t) - fiber;
        let v = self.pi.update(error, dt);
        self.velocity = v;
        fx.push(Effect::SetVelocity(v));
        let sep = error.x.hypot(error.y);
        if sep < self.cfg.lock_radius {
            self.in_lock += 1;
        } else {
            self.in_lock = 0;
        }
        if sep > 3.0 * self.cfg.lock_radius {
            self.out_of_lock += 1;
        } else {
            self.out_of_lock = 0;
        }
        if self.phase == Phase::Aligning && self.in_lock >= self.frames(self.cfg.lock_time) {
            self.out_of_lock = 0;
            self.set_phase(Phase::Holding, fx);
        } else if self.phase == Phase::Holding
            && self.out_of_lock >= self.frames(self.cfg.unlock_time)
        {
            self.set_phase(Phase::Aligning, fx);
        }
    }

    fn enter_safe(&mut self, reason: SafeCause, fx: &mut Vec<Effect>) {
        self.resume = Some(Phase::Aligning);
        fx.push(Effect::Message(
            Level::Error,
            format!("{reason}: stage stopped"),
        ));
        self.phase = Phase::Safe(reason);
    }

    fn try_resume(&mut self, reason: &SafeCause, fx: &mut Vec<Effect>) {
        if reason.is_stage_link() {
            return;
        }
        let target_ok = self.target.as_ref().is_some_and(|t| t.missed == 0);
        let refs_ok = self
            .tracker
            .as_ref()
            .is_some_and(|t| t.consecutive_predictions() == 0);
        let missed = self.target.as_ref().map_or(0, |t| t.missed);
        if target_ok && refs_ok {
            let back = self.resume.take().unwrap_or(Phase::Aligning);
            self.pi.reset();
            self.in_lock = 0;
            fx.push(info("target and references found again: loop resumed"));
            self.set_phase(back, fx);
        } else {
            let lost = self.frames(self.cfg.lost_time);
            if missed > lost
                || self
                    .tracker
                    .as_ref()
                    .is_some_and(|t| t.consecutive_predictions() > lost)
            {
                self.fail(
                    SafeCause::LostTooLong {
                        lost: Box::new(reason.clone()),
                        seconds: self.cfg.lost_time,
                        frames: lost,
                    },
                    fx,
                );
            }
        }
    }

    fn stop(&mut self, fx: &mut Vec<Effect>) {
        self.velocity = Point::default();
        self.pi.reset();
        fx.push(Effect::StopStage);
    }

    fn fail(&mut self, reason: SafeCause, fx: &mut Vec<Effect>) {
        fx.push(Effect::Message(Level::Error, reason.to_string()));
        self.phase = Phase::Failed(reason);
    }

    fn set_phase(&mut self, p: Phase, fx: &mut Vec<Effect>) {
        if self.phase != p {
            fx.push(info(&self.news(&p)));
            self.phase = p;
        }
    }

    /// A change of phase in the operator's words (the event log keeps the
    /// phases' names).
    fn news(&self, to: &Phase) -> String {
        let moving = match self.cfg.actuator {
            Actuator::Fiber => "the fiber moves onto the star",
            Actuator::Star => "guide pulses move the star onto the fiber",
        };
        match (&self.phase, to) {
            (_, Phase::Detecting) => "back to detecting: choose a target (Tab, Enter)".into(),
            (_, Phase::TargetSelected) => "target selected: Enter again to confirm".into(),
            (_, Phase::ReferencesOn) => "references on: finding them".into(),
            (_, Phase::Identified) => "references identified: a starts the alignment".into(),
            (Phase::Identified, Phase::Aligning) => {
                format!("references identified; aligning: {moving}")
            }
            (Phase::Holding, Phase::Aligning) => {
                "the fiber drifted off the star: aligning again".into()
            }
            (Phase::Safe(_), Phase::Aligning) => format!("loop resumed; aligning: {moving}"),
            (_, Phase::Aligning) => format!("aligning: {moving}"),
            (_, Phase::Holding) => "holding: the fiber is on the star".into(),
            (_, Phase::Safe(r)) => format!("safe: {r}"),
            (_, Phase::Failed(r)) => format!("failed: {r}"),
        }
    }

    fn reset_sequence(&mut self) {
        self.last_full_t = None;
        self.phase = Phase::Detecting;
        self.selected = None;
        self.pending_select = None;
        self.target = None;
        self.confirmed = false;
        self.before.clear();
        self.after.clear();
        self.retries_left = self.cfg.identify_retries;
        self.asterism = None;
        self.tracker = None;
        self.pi.reset();
        self.velocity = Point::default();
        self.in_lock = 0;
        self.out_of_lock = 0;
        self.resume = None;
        self.maint.reset();
    }

    fn update_snapshot(&mut self, frame: &Frame, hot: usize) {
        let waiting_for = self.waiting_for();
        let s = &mut self.snapshot;
        s.frame = frame.meta.index;
        s.t = frame.meta.t;
        s.phase = self.phase.clone();
        s.params = self.cfg.detect.clone();
        s.candidates = self.candidates.clone();
        s.candidates_found = self.candidates_found;
        s.selected = self.selected;
        s.target = self.target.clone();
        s.references = self.tracker.as_ref().map(|t| t.positions());
        s.fiber = self.tracker.as_ref().map(|t| t.fiber());
        s.separation = match (&s.target, s.fiber) {
            (Some(t), Some(f)) => Some(t.aim.dist(f)),
            _ => None,
        };
        if self.tracker.is_none() {
            s.tracked_by_measurement = None;
            s.track_cost = None;
        }
        s.velocity = self.velocity;
        s.hot_pixels = hot;
        s.refs_on = self.refs_on;
        s.stage_link_up = self.link_up;
        s.waiting_for = waiting_for;
    }

    /// Whole frames of the current period in `seconds`, at least one.
    fn frames(&self, seconds: f64) -> usize {
        ((seconds / self.period).round() as usize).max(1)
    }

    /// What the current step waits for (see [`Snapshot::waiting_for`]).
    fn waiting_for(&self) -> Option<String> {
        let n = self.frames(self.cfg.ref_time);
        match &self.phase {
            Phase::TargetSelected if self.confirmed => Some(format!(
                "sky frames before the references go on: {} of {n}",
                self.before.len().min(n)
            )),
            Phase::ReferencesOn => Some(format!(
                "frames with the references lit: {} of {n}, then identification",
                self.after.len().min(n)
            )),
            Phase::Aligning => Some(format!(
                "the fiber within {:.1} px of the star for {} s",
                self.cfg.lock_radius, self.cfg.lock_time
            )),
            Phase::Safe(_) if self.camera_lost.is_some() => Some("frames from the camera".into()),
            Phase::Safe(_) if !self.link_up => Some("the stage link to come back".into()),
            Phase::Safe(_) => Some("the target and the references to be seen again".into()),
            _ => None,
        }
    }
}

/// Background-subtracted centroid, flux and mean brightness in an aperture
/// of 3σ about `at` (background: the median of an annulus outside it), with
/// two re-centring steps that may not leave the aperture.
fn aperture(image: &Image, at: Point, sigma: f64) -> Option<(Point, f64, f64)> {
    use crate::detect::blob::{annulus_median, centroid, mean_in_disc};
    if !(at.x.is_finite() && at.y.is_finite() && sigma.is_finite() && sigma > 0.0) {
        return None;
    }
    let r = (3.0 * sigma).max(2.0);
    let bg = annulus_median(image, at, r + 1.0, r + 4.0)?;
    let c = centroid(image, at, r, bg, 2);
    let (ny, nx) = image.dim();
    let mut flux = 0.0;
    let r2 = r * r;
    let (x0, x1) = (
        (c.x - r).floor().max(0.0) as usize,
        ((c.x + r).ceil() as usize).min(nx.saturating_sub(1)),
    );
    let (y0, y1) = (
        (c.y - r).floor().max(0.0) as usize,
        ((c.y + r).ceil() as usize).min(ny.saturating_sub(1)),
    );
    for y in y0..=y1 {
        for x in x0..=x1 {
            if (x as f64 - c.x).powi(2) + (y as f64 - c.y).powi(2) <= r2 {
                flux += image[[y, x]] as f64 - bg;
            }
        }
    }
    let brightness = mean_in_disc(image, c, std::f64::consts::SQRT_2 * sigma);
    Some((c, flux, brightness))
}

/// Re-measure one object of blob radius `radius` near `p`; nothing is found
/// unless its LoG response clears the detection threshold.
fn measure_near(
    image: &Image,
    p: Point,
    half_window: usize,
    radius: f64,
    threshold: f64,
) -> Option<Blob> {
    let roi = RoiParams {
        half_window,
        min_response: threshold,
        ..RoiParams::default()
    };
    remeasure(image, &[(p, radius / std::f64::consts::SQRT_2)], &roi)
        .pop()
        .flatten()
}

fn push_bounded(v: &mut Vec<Image>, img: Image, n: usize) {
    v.push(img);
    if v.len() > n {
        v.remove(0);
    }
}

fn info(s: &str) -> Effect {
    Effect::Message(Level::Info, s.to_string())
}

fn warn(s: &str) -> Effect {
    Effect::Message(Level::Warn, s.to_string())
}
