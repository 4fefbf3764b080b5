//! The runtime: the pure core wrapped in tokio tasks, the way the paper ran
//! image generation, logic, stage control and interface as separate
//! programs exchanging data without loss.
//!
//! Tasks and the edges between them:
//!
//! ```text
//!  source ──frames (bounded, back-pressure)──▶ core ──telemetry (bounded)──▶ telemetry
//!    ▲  ▲                                      │  │
//!    │  └──plant updates (refs on/off)─────────┘  ├──display (watch: newest only)──▶ interface
//!    │                                             │
//!    └──position requests──▶ stage ◀──commands─────┘
//!                              │
//!                              └──link down/up (Command)──▶ core
//! ```
//!
//! - source (a blocking thread): the simulator, pre-rendered frames
//!   cycled, a FITS archive, or a directory a camera writes into; paced on
//!   the wall clock or as fast as the core takes them (a watched directory
//!   at the camera's pace). Frames that cannot be read are passed on as
//!   problems: the core reports them and goes on.
//!   Every frame goes to the core in order: the frame edge is a bounded
//!   channel the source waits on, never a try-send that drops.
//! - core: owns the `Acquisition` and calls it synchronously per frame,
//!   with the scripted operator of `ClosedLoop` and the commands of the
//!   interface and the stage link.
//! - stage: owns the `Stage` (in-process or TCP), serializes commands and
//!   position queries, sends heartbeats, reports link loss and recovery to
//!   the core as `Command::StageLinkDown` / `StageLinkUp` (or
//!   `StageLinkUpMoved` when the stage came back elsewhere), reconnects,
//!   and reports an outage beyond `link_outage_limit` as `StageLinkLost`.
//! - telemetry: one row per processed frame, never skipped.
//! - interface: reads the newest `View` from a watch channel (it may skip).
//!
//! Order of events for frame k (the simulator as the source):
//! 1. in lock-step, the source waits for the core's plant update of frame
//!    k−1 (its reference-fiber state); otherwise it takes whatever updates
//!    have arrived;
//! 2. the source asks the stage task for the position at the frame time;
//!    the request queues behind every stage command sent so far, so its
//!    reply means they were applied. With the TCP stage the position comes
//!    from the server and goes into the simulator (`set_stage_position`);
//!    the in-process stage *is* the simulator's `StageModel`;
//! 3. the source renders frame k (`Simulator::step`, which then advances
//!    the in-process stage by one frame period) and sends it;
//! 4. the core runs `Acquisition::frame`, the script, and routes the
//!    effects: velocity and stop to the stage task, reference fibers to the
//!    source; then the telemetry and display get the frame and snapshot.
//!
//! With the in-process stage in lock-step this is exactly `ClosedLoop::step`,
//! so the same seed gives the same telemetry. A paced camera free-runs
//! (no lock-step): commands then reach the plant when they arrive.

pub mod bench;
pub mod guider;
pub mod indi_bench;
pub mod indi_guider;
pub mod indi_stage;
pub mod protocol;
pub mod server;
pub mod stage;
pub mod state_file;

use crate::core::acquire::{
    AcquireConfig, AcquireError, Acquisition, Command, Effect, Level, Phase, Snapshot,
};
use crate::core::closed_loop::Script;
use crate::core::events::{Event, EventLog};
use crate::core::frame::{Frame, Point};
use crate::core::sim::simulator::Simulator;
use crate::core::sim::stage::{StageModel, StageParams};
use crate::core::telemetry::{SummaryBuilder, Telemetry, TelemetryRow};
use crate::io::archive::Archive;
use crate::io::record::{RecordError, Recorder};
use crate::io::telemetry::{TelemetryError, TelemetryWriter};
use crate::io::watch::{Arrival, Watcher};
use stage::{InProcessStage, LinkTimeouts, ModelStage, Stage, StageError, TcpStage};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinHandle;

/// Frames counted on the way through (the panel and the summary show them).
#[derive(Debug, Default)]
pub struct Counters {
    /// Frames the source made.
    pub produced: AtomicU64,
    /// Frames the core processed.
    pub processed: AtomicU64,
    /// Views the interface drew (it may skip frames).
    pub shown: AtomicU64,
    /// Frames the interface's queue had no room for (it was behind).
    pub display_dropped: AtomicU64,
    /// Telemetry rows written.
    pub telemetry: AtomicU64,
    /// Stage commands issued.
    pub stage_commands: AtomicU64,
    /// Frames the paced source made more than one period late.
    pub late: AtomicU64,
}

impl Counters {
    pub fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::SeqCst)
    }
}

/// Where frames come from.
pub enum Source {
    /// The simulator, also the plant (its stage, its reference fibers).
    Simulator(Box<Simulator>),
    /// Pre-rendered frames: all once, then `frames[repeat_from..]` over and
    /// over, re-numbered and re-timed at `period` seconds of frame time. A
    /// cheap source for load runs; with the in-process link its stage is a
    /// bare `StageModel` (the frames do not follow it).
    Cycle {
        frames: Vec<Frame>,
        repeat_from: usize,
        period: f64,
    },
    /// Recorded frames in the archive's order; an unreadable frame is
    /// passed on as a problem. The recording cannot move: with the
    /// in-process link the stage is a bare `StageModel` that takes the
    /// commands (a stage server is driven for real).
    Archive(Archive),
    /// A directory a camera writes into, looked at every `poll`; the run
    /// ends after `RuntimeConfig::frames` frames (problems included) or
    /// when stopped.
    Watch { watcher: Watcher, poll: Duration },
    /// An INDI camera: frames as they come; one that stops coming is a
    /// lost camera (stage stopped, safe) until it is back.
    Indi(Box<crate::io::indi::camera::IndiCamera>),
}

/// Which stage the effects drive.
#[derive(Clone, Debug, PartialEq)]
pub enum StageLink {
    /// The simulator's own stage.
    InProcess,
    /// A `stage-server` at `tcp://HOST:PORT`.
    Tcp {
        addr: String,
        timeouts: LinkTimeouts,
    },
    /// A stage device on an INDI server, `indi://HOST:PORT/DEVICE`.
    Indi {
        addr: String,
        timeouts: LinkTimeouts,
    },
    /// A guider on an INDI server driven with timed pulses by its
    /// calibration, the reference fibers on device `refs`.
    IndiGuider {
        addr: String,
        refs: Option<String>,
        calibration: guider::GuiderCalibration,
        timeouts: LinkTimeouts,
    },
}

impl StageLink {
    /// The link a `--stage` option names: `None` for the simulator's own
    /// stage, else a `tcp://HOST:PORT` server with this request timeout
    /// (and the default heartbeat and retry periods).
    pub fn from_option(addr: Option<&str>, request_timeout_ms: u64) -> StageLink {
        match addr {
            None => StageLink::InProcess,
            Some(addr) if addr.starts_with("indi://") => StageLink::Indi {
                addr: addr.to_string(),
                timeouts: indi_stage::indi_timeouts(),
            },
            Some(addr) => StageLink::Tcp {
                addr: addr.to_string(),
                timeouts: LinkTimeouts {
                    request: Duration::from_millis(request_timeout_ms.max(1)),
                    ..LinkTimeouts::default()
                },
            },
        }
    }
}

/// Where a run says its state changes as they happen.
pub type EventSink = Arc<dyn Fn(&str) + Send + Sync>;

/// How a run is set up.
pub struct RuntimeConfig {
    /// Frames the source makes.
    pub frames: usize,
    /// Pace the source at this many frames per wall-clock second (None: as
    /// fast as the core takes them).
    pub paced_hz: Option<f64>,
    /// The source waits for the core's answer to each frame before the
    /// next (the simulator as a reproducible plant).
    pub lockstep: bool,
    /// Capacity of the bounded frame and telemetry channels.
    pub capacity: usize,
    pub acquire: AcquireConfig,
    pub script: Script,
    pub stage: StageLink,
    /// Keep every telemetry row in the report.
    pub keep_rows: bool,
    /// Stream the rows to a file as well.
    pub telemetry: Option<TelemetryWriter>,
    /// Record every frame and its row (FITS + CSV) as well.
    pub recorder: Option<Recorder>,
    /// Give the interface every processed frame with its row and
    /// messages through a queue of this many ([`Runtime::observed`]); when
    /// the queue is full the frame is skipped for the interface (counted in
    /// `display_dropped`), never for the telemetry.
    pub observe: Option<usize>,
    /// Keep every frame's latency and core time in the report (the
    /// benchmarks want them; a long run would grow by 32 bytes a frame).
    pub keep_timings: bool,
    /// Say each state change as it happens, one line each (headless: on
    /// stderr, above its progress bar).
    pub print_events: Option<EventSink>,
    /// A stage link down longer than this, seconds, fails the run (a
    /// shorter outage never does: the loop waits in the safe state).
    pub link_outage_limit: f64,
    /// What the reference fibers are left as when the run ends, whatever
    /// ended it (the last frame, the operator, a lost terminal, a signal).
    pub refs_at_exit: RefsAtExit,
}

/// The reference fibers' state once a run has ended.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum RefsAtExit {
    /// Switched off: their light never reaches the next observation.
    #[default]
    Off,
    /// Left as the run had them (a quick restart finds them lit).
    Leave,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            frames: 200,
            paced_hz: None,
            lockstep: true,
            capacity: 8,
            acquire: AcquireConfig::default(),
            script: Script::default(),
            stage: StageLink::InProcess,
            keep_rows: true,
            telemetry: None,
            recorder: None,
            observe: None,
            keep_timings: true,
            print_events: None,
            link_outage_limit: 30.0,
            refs_at_exit: RefsAtExit::Off,
        }
    }
}

/// What the interface draws: the newest frame and the state after it.
#[derive(Clone, Debug)]
pub struct View {
    pub frame: Arc<Frame>,
    pub snapshot: Snapshot,
}

/// One processed frame for an interface that wants them all: the frame,
/// the state after it, its telemetry row and the core's messages since
/// the previous frame it was given.
#[derive(Clone, Debug)]
pub struct Observed {
    pub frame: Arc<Frame>,
    pub snapshot: Snapshot,
    pub row: TelemetryRow,
    pub messages: Vec<(Level, String)>,
    /// When the sequence's result for the frame was ready (the display
    /// shows how old what it draws is).
    pub at: Instant,
}

/// The interface's hold on the source: pause it, or end the run (the
/// source stops making frames, everything downstream drains, the stage is
/// stopped).
#[derive(Debug, Default)]
pub struct SourceControl {
    paused: AtomicBool,
    stop: AtomicBool,
    /// Why the run was ended from outside, for the event log.
    reason: Mutex<Option<String>>,
}

impl SourceControl {
    pub fn pause(&self, paused: bool) {
        self.paused.store(paused, Ordering::SeqCst);
    }
    pub fn paused(&self) -> bool {
        self.paused.load(Ordering::SeqCst)
    }
    pub fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }
    /// End the run for `reason` (the operator was lost, a signal): the
    /// event log ends with it.
    pub fn stop_because(&self, reason: &str) {
        let mut r = self.reason.lock().unwrap_or_else(|e| e.into_inner());
        if r.is_none() {
            *r = Some(reason.to_string());
        }
        drop(r);
        self.stop();
    }
    fn stop_reason(&self) -> Option<String> {
        self.reason
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error(transparent)]
    Acquire(#[from] AcquireError),
    #[error(transparent)]
    Stage(#[from] StageError),
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("runtime setting '{field}' is {value}: {expected}")]
    Setting {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("runtime task '{0}' ended abnormally: {1}")]
    Task(&'static str, String),
}

/// The slowest paced camera: one frame an hour.
pub const MIN_PACED_HZ: f64 = 1.0 / 3600.0;
/// The fastest paced camera, frames per second.
pub const MAX_PACED_HZ: f64 = 1e6;

/// A message of the core, with the frame it came with.
#[derive(Clone, Debug, PartialEq)]
pub struct Logged {
    pub frame: u64,
    pub level: Level,
    pub text: String,
}

/// What a run amounted to.
#[derive(Debug)]
pub struct RunReport {
    /// Every row, when asked for with `RuntimeConfig::keep_rows`.
    pub rows: Vec<TelemetryRow>,
    /// The summary's figures, built row by row in constant memory.
    pub summary: SummaryBuilder,
    /// Every change of state, with its reason where it has one; the last
    /// one is the run's end when it was ended from outside.
    pub events: Vec<Event>,
    /// Why the run ended where it did: the last state's reason, or the
    /// reason it was ended from outside.
    pub reason: Option<String>,
    pub messages: Vec<Logged>,
    /// Frames the source could not read (file, HDU, what was wrong), in
    /// order; the run went on past them.
    pub problems: Vec<String>,
    /// Frames used after a repair (blank pixels filled), with what was
    /// done; they are not lost frames.
    pub repairs: Vec<String>,
    pub final_phase: Phase,
    pub produced: u64,
    pub processed: u64,
    pub shown: u64,
    pub telemetry_rows: u64,
    /// Frames the paced source produced more than one period late.
    pub late_frames: u64,
    /// Largest lag of the paced source behind its schedule, ms.
    pub max_lag_ms: f64,
    /// Frame produced → stage command issued, ms, one per velocity or stop
    /// command of a frame: (frame index, ms).
    pub latencies_ms: Vec<(u64, f64)>,
    /// Time the core spent in `Acquisition::frame` (and the script), ms:
    /// (frame index, ms). Latency minus this is the runtime's own share.
    pub core_ms: Vec<(u64, f64)>,
    /// Times the stage link went down.
    pub link_downs: u64,
    /// Motion commands the core issued while the link was down after it
    /// had been told so: must stay 0.
    pub commands_while_down: u64,
    /// Motion commands of frames the core had processed before it heard
    /// of a failure, reaching the stage task after it: dropped, never sent.
    pub commands_in_flight_dropped: u64,
    /// Whether the reference fibers were lit when the run let go of them
    /// (after `RuntimeConfig::refs_at_exit`); `None` where the run drives
    /// no references (a recording).
    pub refs_at_exit: Option<bool>,
}

impl RunReport {
    /// Frames lost between source and core (must be 0).
    pub fn frames_dropped(&self) -> u64 {
        self.produced.saturating_sub(self.processed)
    }
}

/// A started run.
pub struct Runtime {
    /// Operator commands into the core (the TUI's keys).
    pub commands: mpsc::UnboundedSender<Command>,
    /// The newest view.
    pub display: watch::Receiver<Option<Arc<View>>>,
    /// Every processed frame, when asked for with `RuntimeConfig::observe`.
    pub observed: Option<std::sync::mpsc::Receiver<Observed>>,
    /// Pause or end the run.
    pub control: Arc<SourceControl>,
    pub counters: Arc<Counters>,
    join: JoinHandle<Result<RunReport, RuntimeError>>,
}

/// What the source passes to the core: a frame with the instant the
/// source finished it, or a frame that could not be read.
enum Timed {
    Frame {
        frame: Box<Frame>,
        at: Instant,
    },
    Problem(String),
    /// The frame before was used after a repair (blank pixels filled).
    Repaired(String),
    /// The camera stopped delivering frames, and why.
    CameraDown(String),
    /// It delivers again.
    CameraUp,
}

/// The core's answer to the source for one frame.
struct PlantUpdate {
    refs: Option<bool>,
}

/// Requests to the stage task, served in order.
enum StageRequest {
    /// Velocity, frame, frame time, and whether the core had been told the
    /// link is down when it issued the command.
    Velocity(Point, u64, Instant, bool),
    Stop(u64, Option<Instant>),
    Position(f64, oneshot::Sender<Option<Point>>),
    /// Reference fibers on or off, for a stage that carries them.
    Refs(bool),
}

#[derive(Default)]
struct SourceReport {
    late: u64,
    max_lag_ms: f64,
}

#[derive(Default)]
struct StageReport {
    latencies_ms: Vec<(u64, f64)>,
    link_downs: u64,
    commands_while_down: u64,
    commands_in_flight_dropped: u64,
    /// The references' state the stage was left with, where it has them.
    refs_left: Option<bool>,
}

struct CoreReport {
    messages: Vec<Logged>,
    problems: Vec<String>,
    repairs: Vec<String>,
    core_ms: Vec<(u64, f64)>,
    final_phase: Phase,
}

impl Runtime {
    /// Start the tasks on the current tokio runtime (multi-threaded: the
    /// source runs on a blocking thread).
    pub async fn start(source: Source, mut cfg: RuntimeConfig) -> Result<Runtime, RuntimeError> {
        if cfg.capacity == 0 {
            return Err(RuntimeError::Setting {
                field: "capacity",
                value: "0".into(),
                expected: "at least 1 frame",
            });
        }
        if let Some(hz) = cfg.paced_hz
            && !(hz.is_finite() && (MIN_PACED_HZ..=MAX_PACED_HZ).contains(&hz))
        {
            return Err(RuntimeError::Setting {
                field: "paced_hz",
                value: hz.to_string(),
                expected: "a frame rate from 1 frame an hour (0.000278) to 1 MHz",
            });
        }
        // Bounded above as well: a Duration of 1e300 s cannot be made.
        let outage = match Duration::try_from_secs_f64(cfg.link_outage_limit) {
            Ok(d) if cfg.link_outage_limit > 0.0 && cfg.link_outage_limit <= 86_400.0 => d,
            _ => {
                return Err(RuntimeError::Setting {
                    field: "link_outage_limit",
                    value: cfg.link_outage_limit.to_string(),
                    expected: "a time in seconds above 0 and at most a day (86400)",
                });
            }
        };
        let period = match &source {
            Source::Simulator(sim) => Some(sim.frame_period()),
            Source::Cycle {
                frames,
                repeat_from,
                period,
            } => {
                if *repeat_from >= frames.len() || period.is_nan() || *period <= 0.0 {
                    return Err(RuntimeError::Setting {
                        field: "cycle",
                        value: format!(
                            "{} frames repeated from {repeat_from}, period {period}",
                            frames.len()
                        ),
                        expected: "frames to repeat and a positive period",
                    });
                }
                Some(*period)
            }
            // A recording's frames carry their times; its frame period is
            // the caller's (from the recording's keys).
            Source::Archive(_) | Source::Watch { .. } | Source::Indi(_) => None,
        };
        // As in ClosedLoop: the frame period from the source, the speed
        // limit from the stage.
        if let Some(period) = period {
            cfg.acquire.frame_period = period;
        }
        // Only a simulated plant answers frame by frame.
        let recorded = matches!(
            source,
            Source::Archive(_) | Source::Watch { .. } | Source::Indi(_)
        );
        if recorded {
            cfg.lockstep = false;
        }
        if let Source::Simulator(s) = &source {
            cfg.acquire.pi.max_speed = cfg.acquire.pi.max_speed.min(s.stage().params.max_speed);
        }
        if let StageLink::IndiGuider { calibration, .. } = &cfg.stage {
            // Pulses move the star, at the guide rate at most.
            cfg.acquire.actuator = crate::core::acquire::Actuator::Star;
            cfg.acquire.pi.max_speed = cfg.acquire.pi.max_speed.min(calibration.max_speed());
        }
        let acq = Acquisition::new(cfg.acquire.clone())?;
        let telemetry = Telemetry::new(acq.config().mfd);

        let counters = Arc::new(Counters::default());
        let (frame_tx, frame_rx) = mpsc::channel::<Timed>(cfg.capacity);
        let (tele_tx, tele_rx) = mpsc::channel::<ToTelemetry>(cfg.capacity);
        let (cmd_tx, cmd_rx) = mpsc::unbounded_channel::<Command>();
        let (plant_tx, plant_rx) = mpsc::unbounded_channel::<PlantUpdate>();
        let (stage_tx, stage_rx) = mpsc::channel::<StageRequest>(64);
        let (view_tx, view_rx) = watch::channel::<Option<Arc<View>>>(None);
        let (observe_tx, observed) = match cfg.observe {
            Some(n) => {
                let (tx, rx) = std::sync::mpsc::sync_channel::<Observed>(n.max(1));
                (Some(tx), Some(rx))
            }
            None => (None, None),
        };
        let control = Arc::new(SourceControl::default());

        // The plant: shared between the source (steps it) and the
        // in-process stage (commands it); never locked across an await.
        let src = match source {
            Source::Simulator(s) => SourceKind::Sim(Arc::new(Mutex::new(*s))),
            Source::Cycle {
                frames,
                repeat_from,
                period,
            } => SourceKind::Cycle(frames, repeat_from, period),
            Source::Archive(a) => SourceKind::Archive(Box::new(a)),
            Source::Watch { watcher, poll } => SourceKind::Watch(Box::new(watcher), poll),
            Source::Indi(cam) => SourceKind::Indi(cam),
        };
        // A stage behind a link: its periods from the link's timeouts.
        macro_rules! spawn_linked {
            ($stage:expr, $timeouts:expr) => {
                tokio::spawn(stage_loop(
                    $stage,
                    stage_rx,
                    cmd_tx.clone(),
                    counters.clone(),
                    $timeouts.heartbeat,
                    $timeouts.retry,
                    outage,
                    cfg.keep_timings,
                    cfg.refs_at_exit,
                ))
            };
        }
        let stage_task: JoinHandle<StageReport> = match &cfg.stage {
            StageLink::InProcess => {
                let idle = Duration::from_secs(3600);
                match &src {
                    SourceKind::Sim(s) => tokio::spawn(stage_loop(
                        InProcessStage::new(s.clone()),
                        stage_rx,
                        cmd_tx.clone(),
                        counters.clone(),
                        idle,
                        idle,
                        outage,
                        cfg.keep_timings,
                        cfg.refs_at_exit,
                    )),
                    SourceKind::Cycle(..)
                    | SourceKind::Archive(_)
                    | SourceKind::Watch(..)
                    | SourceKind::Indi(_) => {
                        let start = match &src {
                            SourceKind::Cycle(frames, ..) => frames
                                .first()
                                .and_then(|f| f.meta.fiber)
                                .unwrap_or_default(),
                            _ => Point::default(),
                        };
                        tokio::spawn(stage_loop(
                            ModelStage::new(StageModel::new(StageParams::default(), start)),
                            stage_rx,
                            cmd_tx.clone(),
                            counters.clone(),
                            idle,
                            idle,
                            outage,
                            cfg.keep_timings,
                            cfg.refs_at_exit,
                        ))
                    }
                }
            }
            StageLink::Tcp { addr, timeouts } => {
                spawn_linked!(TcpStage::new(addr, timeouts.clone())?, timeouts)
            }
            StageLink::Indi { addr, timeouts } => {
                spawn_linked!(
                    indi_stage::IndiStage::new(addr, timeouts.clone())?,
                    timeouts
                )
            }
            StageLink::IndiGuider {
                addr,
                refs,
                calibration,
                timeouts,
            } => spawn_linked!(
                indi_guider::IndiGuider::new(
                    addr,
                    refs.as_deref(),
                    calibration.clone(),
                    timeouts.clone(),
                )?,
                timeouts
            ),
        };

        // The simulated plant's references are set by the run's end too.
        let plant = match &src {
            SourceKind::Sim(s) => Some(s.clone()),
            _ => None,
        };
        let refs_at_exit = cfg.refs_at_exit;
        let source_cfg = SourceCfg {
            frames: cfg.frames,
            paced_hz: cfg.paced_hz,
            lockstep: cfg.lockstep,
            external: matches!(
                cfg.stage,
                StageLink::Tcp { .. } | StageLink::Indi { .. } | StageLink::IndiGuider { .. }
            ),
        };
        let c = counters.clone();
        let stx = stage_tx.clone();
        let ctl = control.clone();
        let source_task = tokio::task::spawn_blocking(move || {
            source_loop(src, source_cfg, frame_tx, plant_rx, stx, c, ctl)
        });

        let core_task = tokio::spawn(core_loop(
            acq,
            cfg.script.clone(),
            cfg.lockstep,
            cfg.keep_timings,
            frame_rx,
            cmd_rx,
            stage_tx,
            plant_tx,
            tele_tx,
            view_tx,
            counters.clone(),
        ));
        let tele_task = tokio::spawn(telemetry_loop(
            telemetry,
            tele_rx,
            Outputs {
                writer: cfg.telemetry.take(),
                recorder: cfg.recorder.take(),
                observe: observe_tx,
                keep: cfg.keep_rows,
                print_events: cfg.print_events,
                control: control.clone(),
            },
            counters.clone(),
        ));
        let c = counters.clone();
        let join = tokio::spawn(async move {
            let src = source_task
                .await
                .map_err(|e| RuntimeError::Task("source", e.to_string()))?;
            let core = core_task
                .await
                .map_err(|e| RuntimeError::Task("core", e.to_string()))?;
            let tele = tele_task
                .await
                .map_err(|e| RuntimeError::Task("telemetry", e.to_string()))??;
            let stage = stage_task
                .await
                .map_err(|e| RuntimeError::Task("stage", e.to_string()))?;
            // Every task has ended: nothing will light them again.
            let refs_left = plant.map(|s| {
                let mut sim = lock(&s);
                if refs_at_exit == RefsAtExit::Off {
                    sim.set_refs(false);
                }
                sim.refs_on()
            });
            // A stage that carries the references says what it left them as.
            let refs_left = refs_left.or(stage.refs_left);
            Ok(RunReport {
                rows: tele.rows,
                summary: tele.summary,
                events: tele.events,
                reason: tele.reason,
                messages: core.messages,
                problems: core.problems,
                repairs: core.repairs,
                final_phase: core.final_phase,
                produced: Counters::get(&c.produced),
                processed: Counters::get(&c.processed),
                shown: Counters::get(&c.shown),
                telemetry_rows: Counters::get(&c.telemetry),
                late_frames: src.late,
                max_lag_ms: src.max_lag_ms,
                latencies_ms: stage.latencies_ms,
                core_ms: core.core_ms,
                link_downs: stage.link_downs,
                commands_while_down: stage.commands_while_down,
                commands_in_flight_dropped: stage.commands_in_flight_dropped,
                refs_at_exit: refs_left,
            })
        });
        Ok(Runtime {
            commands: cmd_tx,
            display: view_rx,
            observed,
            control,
            counters,
            join,
        })
    }

    /// Wait for the run to end (the source made all its frames and
    /// everything downstream drained).
    pub async fn finish(self) -> Result<RunReport, RuntimeError> {
        drop(self.commands);
        self.join
            .await
            .map_err(|e| RuntimeError::Task("supervisor", e.to_string()))?
    }
}

/// A headless interface: counts every view it draws (it draws the newest
/// one whenever it wakes up) until the run ends.
pub fn spawn_counting_display(rt: &Runtime) -> JoinHandle<()> {
    let mut rx = rt.display.clone();
    let c = rt.counters.clone();
    tokio::spawn(async move {
        while rx.changed().await.is_ok() {
            if rx.borrow_and_update().is_some() {
                c.shown.fetch_add(1, Ordering::SeqCst);
            }
        }
    })
}

enum SourceKind {
    Sim(Arc<Mutex<Simulator>>),
    Cycle(Vec<Frame>, usize, f64),
    Archive(Box<Archive>),
    Watch(Box<Watcher>, Duration),
    Indi(Box<crate::io::indi::camera::IndiCamera>),
}

struct SourceCfg {
    frames: usize,
    paced_hz: Option<f64>,
    lockstep: bool,
    external: bool,
}

fn lock(s: &Mutex<Simulator>) -> std::sync::MutexGuard<'_, Simulator> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

fn source_loop(
    mut src: SourceKind,
    cfg: SourceCfg,
    frame_tx: mpsc::Sender<Timed>,
    mut plant_rx: mpsc::UnboundedReceiver<PlantUpdate>,
    stage_tx: mpsc::Sender<StageRequest>,
    counters: Arc<Counters>,
    control: Arc<SourceControl>,
) -> SourceReport {
    let mut rep = SourceReport::default();
    let mut start = Instant::now();
    let mut anchor = 0usize;
    // A watched directory comes at the camera's pace.
    let period = match src {
        SourceKind::Watch(..) => None,
        _ => cfg.paced_hz.map(|hz| Duration::from_secs_f64(1.0 / hz)),
    };
    let mut refs = None;
    let mut arrived: std::collections::VecDeque<Arrival> = Default::default();
    let mut k = 0usize;
    // The repair note of the archive frame just read, if it had one.
    let mut repaired: Option<String> = None;
    // The camera has been reported lost (an INDI camera).
    let mut camera_down = false;
    while k < cfg.frames {
        if control.paused() {
            while control.paused() && !control.stopped() {
                std::thread::sleep(Duration::from_millis(10));
            }
            // The camera restarts on its schedule from now, not in a burst.
            start = Instant::now();
            anchor = k;
        }
        if control.stopped() {
            break;
        }
        if let Some(p) = period {
            let due = start + p * (k - anchor) as u32;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            } else {
                let lag = now - due;
                rep.max_lag_ms = rep.max_lag_ms.max(lag.as_secs_f64() * 1e3);
                if lag > p {
                    // Held up by back-pressure for more than a period: count
                    // it and keep the rate from here rather than bursting.
                    rep.late += 1;
                    counters.late.fetch_add(1, Ordering::SeqCst);
                    start = now;
                    anchor = k;
                }
            }
        }
        let item = match &mut src {
            SourceKind::Sim(_) | SourceKind::Cycle(..) => {
                // 1. the plant updates of the previous frames
                if cfg.lockstep && k > 0 {
                    match plant_rx.blocking_recv() {
                        Some(u) => refs = u.refs.or(refs),
                        None => break,
                    }
                }
                while let Ok(u) = plant_rx.try_recv() {
                    refs = u.refs.or(refs);
                }
                let Some(frame) = plant_frame(&src, k, &cfg, refs.take(), &stage_tx) else {
                    break;
                };
                Timed::Frame {
                    frame: Box::new(frame),
                    at: Instant::now(),
                }
            }
            SourceKind::Archive(a) => {
                if k >= a.len() {
                    break;
                }
                match a.read_noted(k) {
                    Ok((frame, note)) => {
                        repaired = note;
                        Timed::Frame {
                            frame: Box::new(frame),
                            at: Instant::now(),
                        }
                    }
                    Err(e) => Timed::Problem(e.to_string()),
                }
            }
            SourceKind::Indi(cam) => {
                use crate::io::indi::camera::Shot;
                match cam.next_frame_until(|| control.stopped()) {
                    Shot::Frame(f) => {
                        if camera_down {
                            camera_down = false;
                            if frame_tx.blocking_send(Timed::CameraUp).is_err() {
                                break;
                            }
                        }
                        Timed::Frame {
                            frame: f,
                            at: Instant::now(),
                        }
                    }
                    Shot::Problem(p) => Timed::Problem(p),
                    Shot::Down(why) => {
                        if !camera_down {
                            camera_down = true;
                            if frame_tx.blocking_send(Timed::CameraDown(why)).is_err() {
                                break;
                            }
                        }
                        continue;
                    }
                }
            }
            SourceKind::Watch(w, poll) => {
                if arrived.is_empty() {
                    arrived.extend(w.poll());
                }
                match arrived.pop_front() {
                    Some(Arrival::Frame(frame)) => Timed::Frame {
                        frame,
                        at: Instant::now(),
                    },
                    Some(Arrival::Problem(p)) => Timed::Problem(p),
                    Some(Arrival::Repaired(p)) => Timed::Repaired(p),
                    None => {
                        std::thread::sleep(*poll);
                        continue;
                    }
                }
            }
        };
        if matches!(item, Timed::Frame { .. }) {
            counters.produced.fetch_add(1, Ordering::SeqCst);
        }
        // A repair note goes with the frame before it: not an item of its own.
        let counts = !matches!(
            item,
            Timed::Repaired(_) | Timed::CameraDown(_) | Timed::CameraUp
        );
        // Back-pressure: wait for room, never drop.
        if frame_tx.blocking_send(item).is_err() {
            break;
        }
        if let Some(n) = repaired.take()
            && frame_tx.blocking_send(Timed::Repaired(n)).is_err()
        {
            break;
        }
        if counts {
            k += 1;
        }
    }
    rep
}

/// Frame `k` of a simulated plant (the simulator or cycled frames): the
/// stage position at the frame time first (the request queues behind every
/// command sent so far), then the frame. `None` when the stage task is gone.
fn plant_frame(
    src: &SourceKind,
    k: usize,
    cfg: &SourceCfg,
    refs: Option<bool>,
    stage_tx: &mpsc::Sender<StageRequest>,
) -> Option<Frame> {
    let t = match src {
        SourceKind::Sim(s) => lock(s).time(),
        SourceKind::Cycle(_, _, period) => k as f64 * period,
        SourceKind::Archive(_) | SourceKind::Watch(..) | SourceKind::Indi(_) => return None,
    };
    let (tx, rx) = oneshot::channel();
    stage_tx.blocking_send(StageRequest::Position(t, tx)).ok()?;
    let pos = rx.blocking_recv().ok().flatten();
    match src {
        SourceKind::Sim(s) => {
            let mut sim = lock(s);
            if let Some(on) = refs {
                sim.set_refs(on);
            }
            if cfg.external
                && let Some(p) = pos
            {
                sim.set_stage_position(p);
            }
            Some(sim.step())
        }
        SourceKind::Cycle(frames, from, period) => {
            let i = if k < frames.len() {
                k
            } else {
                from + (k - frames.len()) % (frames.len() - from)
            };
            let mut f = frames[i].clone();
            f.meta.index = k as u64;
            f.meta.t = k as f64 * period;
            Some(f)
        }
        SourceKind::Archive(_) | SourceKind::Watch(..) | SourceKind::Indi(_) => None,
    }
}

#[allow(clippy::too_many_arguments)]
async fn core_loop(
    mut acq: Acquisition,
    script: Script,
    lockstep: bool,
    keep_timings: bool,
    mut frame_rx: mpsc::Receiver<Timed>,
    mut cmd_rx: mpsc::UnboundedReceiver<Command>,
    stage_tx: mpsc::Sender<StageRequest>,
    plant_tx: mpsc::UnboundedSender<PlantUpdate>,
    tele_tx: mpsc::Sender<ToTelemetry>,
    view_tx: watch::Sender<Option<Arc<View>>>,
    counters: Arc<Counters>,
) -> CoreReport {
    let mut messages = Vec::new();
    let mut problems = Vec::new();
    let mut repairs = Vec::new();
    let mut core_ms = Vec::new();
    let mut link_down: Option<String> = None;
    let mut last_frame = 0u64;
    let mut last_t = 0.0f64;
    let mut cmd_open = true;
    // Items from the source so far, unreadable frames included: the
    // script's frame numbers count them, as a replay's positions do.
    let mut pos = 0u64;
    let scripted = |acq: &mut Acquisition, k: u64, fx: &mut Vec<Effect>| {
        if k == script.select_at {
            fx.extend(acq.command(Command::SelectAuto(script.select)));
        }
        if k == script.confirm_at {
            fx.extend(acq.command(Command::Confirm));
        }
    };
    // Messages already passed on with a frame.
    let mut passed = 0usize;
    loop {
        tokio::select! {
            biased;
            cmd = cmd_rx.recv(), if cmd_open => {
                let Some(cmd) = cmd else {
                    cmd_open = false;
                    continue;
                };
                match &cmd {
                    Command::StageLinkDown(why) => link_down = Some(why.clone()),
                    Command::StageLinkUp | Command::StageLinkUpMoved { .. } => link_down = None,
                    _ => {}
                }
                let before = acq.phase().clone();
                let fx = acq.command(cmd);
                let told = link_down.is_some();
                let refs = route(&fx, None, &stage_tx, last_frame, told, &mut messages).await;
                if refs.is_some() {
                    let _ = plant_tx.send(PlantUpdate { refs });
                }
                // A change between frames (a link lost or back) goes in the
                // event log when it happens, not only as the next frame's.
                if acq.phase() != &before {
                    let _ = tele_tx
                        .send(ToTelemetry::State(last_frame, last_t, acq.phase().clone()))
                        .await;
                }
            }
            timed = frame_rx.recv() => {
                let (frame, at) = match timed {
                    None => break,
                    Some(Timed::Frame { frame, at }) => (*frame, at),
                    Some(Timed::Repaired(p)) => {
                        // The frame was used: reported, not counted as lost.
                        messages.push(Logged {
                            frame: last_frame,
                            level: Level::Warn,
                            text: p.clone(),
                        });
                        if repairs.len() < MAX_KEPT {
                            repairs.push(p);
                        }
                        continue;
                    }
                    Some(Timed::CameraDown(why)) => {
                        let fx = acq.command(Command::CameraDown(why));
                        let told = link_down.is_some();
                        let refs =
                            route(&fx, None, &stage_tx, last_frame, told, &mut messages).await;
                        if refs.is_some() {
                            let _ = plant_tx.send(PlantUpdate { refs });
                        }
                        let _ = tele_tx
                            .send(ToTelemetry::State(last_frame, last_t, acq.phase().clone()))
                            .await;
                        continue;
                    }
                    Some(Timed::CameraUp) => {
                        let before = acq.phase().clone();
                        let fx = acq.command(Command::CameraUp);
                        let told = link_down.is_some();
                        route(&fx, None, &stage_tx, last_frame, told, &mut messages).await;
                        if acq.phase() != &before {
                            let _ = tele_tx
                                .send(ToTelemetry::State(last_frame, last_t, acq.phase().clone()))
                                .await;
                        }
                        continue;
                    }
                    Some(Timed::Problem(p)) => {
                        // Reported, and the run goes on with the next frame.
                        messages.push(Logged {
                            frame: last_frame,
                            level: Level::Error,
                            text: p.clone(),
                        });
                        if problems.len() < MAX_KEPT {
                            problems.push(p);
                        }
                        let mut fx = Vec::new();
                        scripted(&mut acq, pos, &mut fx);
                        pos += 1;
                        let told = link_down.is_some();
                        let refs =
                            route(&fx, None, &stage_tx, last_frame, told, &mut messages).await;
                        if refs.is_some() {
                            let _ = plant_tx.send(PlantUpdate { refs });
                        }
                        continue;
                    }
                };
                let k = frame.meta.index;
                last_frame = k;
                last_t = frame.meta.t;
                let t0 = Instant::now();
                let mut fx = acq.frame(&frame);
                scripted(&mut acq, pos, &mut fx);
                pos += 1;
                // A link lost before the loop closed: when the loop closes,
                // tell the core again so it goes safe and says why rather
                // than aligning without moving.
                if let Some(why) = &link_down
                    && matches!(acq.phase(), Phase::Identified | Phase::Aligning | Phase::Holding)
                {
                    fx.extend(acq.command(Command::StageLinkDown(why.clone())));
                }
                if keep_timings {
                    core_ms.push((k, t0.elapsed().as_secs_f64() * 1e3));
                }
                let told = link_down.is_some();
                let refs = route(&fx, Some(at), &stage_tx, k, told, &mut messages).await;
                if lockstep || refs.is_some() {
                    let _ = plant_tx.send(PlantUpdate { refs });
                }
                counters.processed.fetch_add(1, Ordering::SeqCst);
                let snap = acq.snapshot().clone();
                let frame = Arc::new(frame);
                view_tx.send_replace(Some(Arc::new(View {
                    frame: frame.clone(),
                    snapshot: snap.clone(),
                })));
                let news = messages[passed..]
                    .iter()
                    .map(|m| (m.level, m.text.clone()))
                    .collect();
                // The report keeps the first MAX_KEPT; later ones still
                // reach the telemetry and the interface.
                messages.truncate(MAX_KEPT);
                passed = messages.len();
                if tele_tx.send(ToTelemetry::Frame(frame, Box::new(snap), news)).await.is_err() {
                    break;
                }
            }
        }
    }
    CoreReport {
        messages,
        problems,
        repairs,
        core_ms,
        final_phase: acq.phase().clone(),
    }
}

/// Most messages and problems a report keeps (a run of hours must not
/// grow without bound).
const MAX_KEPT: usize = 10_000;

/// Send the stage effects to the stage task (in order), log the messages,
/// and return the reference-fiber state to pass to the source. `told`:
/// the core has been told the stage link is down.
async fn route(
    fx: &[Effect],
    at: Option<Instant>,
    stage_tx: &mpsc::Sender<StageRequest>,
    frame: u64,
    told: bool,
    log: &mut Vec<Logged>,
) -> Option<bool> {
    let mut refs = None;
    for e in fx {
        match e {
            Effect::SetVelocity(v) => {
                let at = at.unwrap_or_else(Instant::now);
                let _ = stage_tx
                    .send(StageRequest::Velocity(*v, frame, at, told))
                    .await;
            }
            Effect::StopStage => {
                let _ = stage_tx.send(StageRequest::Stop(frame, at)).await;
            }
            Effect::SetRefs(on) => {
                refs = Some(*on);
                let _ = stage_tx.send(StageRequest::Refs(*on)).await;
            }
            Effect::Message(level, text) => log.push(Logged {
                frame,
                level: *level,
                text: text.clone(),
            }),
        }
    }
    refs
}

/// The stage task's view of the link: up or down since when, and where the
/// stage was last known to be.
struct LinkState {
    up: bool,
    down_since: Option<Instant>,
    last_error: String,
    lost_reported: bool,
    /// The last position the stage reported.
    known: Option<Point>,
}

impl LinkState {
    /// Report a failure once: the core hears it before anything the stage
    /// task answers afterwards (the position reply of the next frame).
    fn down(
        &mut self,
        e: StageError,
        rep: &mut StageReport,
        cmd_tx: &mpsc::UnboundedSender<Command>,
    ) {
        self.last_error = e.to_string();
        if self.up {
            self.up = false;
            self.down_since = Some(Instant::now());
            self.lost_reported = false;
            rep.link_downs += 1;
            tracing::warn!("{e}");
            let _ = cmd_tx.send(Command::StageLinkDown(e.to_string()));
        }
    }

    /// Down for longer than `limit`: tell the core once, it fails the run.
    fn check_outage(&mut self, limit: Duration, cmd_tx: &mpsc::UnboundedSender<Command>) {
        if let Some(t0) = self.down_since
            && !self.up
            && !self.lost_reported
            && t0.elapsed() > limit
        {
            self.lost_reported = true;
            let why = format!(
                "stage link down for more than the {} s outage limit: {}",
                limit.as_secs_f64(),
                self.last_error
            );
            tracing::error!("{why}");
            let _ = cmd_tx.send(Command::StageLinkLost(why));
        }
    }

    /// Try to reconnect; on success tell the core whether the stage is
    /// where it was last known. Returns whether the link is back.
    async fn reconnect<S: Stage>(
        &mut self,
        stage: &mut S,
        cmd_tx: &mpsc::UnboundedSender<Command>,
    ) -> bool {
        match stage.connect().await {
            Ok(p) => {
                self.up = true;
                self.down_since = None;
                let moved = self
                    .known
                    .map(|q| q.dist(p))
                    .filter(|d| *d > stage::RELINK_TOLERANCE_PX);
                self.known = Some(p);
                let cmd = match moved {
                    Some(distance) => {
                        tracing::warn!(
                            "stage link restored: the stage moved {distance:.2} px while it was down"
                        );
                        Command::StageLinkUpMoved { distance }
                    }
                    None => Command::StageLinkUp,
                };
                let _ = cmd_tx.send(cmd);
                true
            }
            Err(e) => {
                self.last_error = e.to_string();
                tracing::debug!("{e}");
                false
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
async fn stage_loop<S: Stage>(
    mut stage: S,
    mut rx: mpsc::Receiver<StageRequest>,
    cmd_tx: mpsc::UnboundedSender<Command>,
    counters: Arc<Counters>,
    heartbeat: Duration,
    retry: Duration,
    outage_limit: Duration,
    keep_timings: bool,
    refs_at_exit: RefsAtExit,
) -> StageReport {
    let mut rep = StageReport::default();
    let mut link = LinkState {
        up: true,
        down_since: None,
        last_error: String::new(),
        lost_reported: false,
        known: None,
    };
    match stage.connect().await {
        Ok(p) => link.known = Some(p),
        Err(e) => link.down(e, &mut rep, &cmd_tx),
    }
    let mut next_retry = Instant::now() + retry;
    // The references' state on a stage that carries them.
    let mut refs: Option<bool> = None;
    let mut hb = tokio::time::interval(heartbeat);
    hb.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    hb.tick().await;

    loop {
        tokio::select! {
                           biased;
                           req = rx.recv() => {
                               let Some(req) = req else { break };
                               match req {
                                   StageRequest::Velocity(v, k, at, told) => {
                                       if !link.up {
                                           // Never sent. Commands the core issued before
                                           // it heard of the failure (frames in flight
                                           // while a frozen server timed out) are not its
                                           // fault; motion after it was told would be.
                                           if v != Point::default() {
                                               if told {
                                                   rep.commands_while_down += 1;
                                               } else {
                                                   rep.commands_in_flight_dropped += 1;
                                               }
                                           }
                                           continue;
                                       }
                                       if keep_timings {
                rep.latencies_ms.push((k, at.elapsed().as_secs_f64() * 1e3));
               }
                                       counters.stage_commands.fetch_add(1, Ordering::SeqCst);
                                       if let Err(e) = stage.set_velocity(v).await {
                                           link.down(e, &mut rep, &cmd_tx);
                                           next_retry = Instant::now() + retry;
                                       }
                                   }
                                   StageRequest::Stop(k, at) => {
                                       if let Some(at) = at
        && keep_timings
        {
        rep.latencies_ms.push((k, at.elapsed().as_secs_f64() * 1e3));
        }
                                       counters.stage_commands.fetch_add(1, Ordering::SeqCst);
                                       if link.up && let Err(e) = stage.stop().await {
                                           link.down(e, &mut rep, &cmd_tx);
                                           next_retry = Instant::now() + retry;
                                       }
                                   }
                                   StageRequest::Position(t, reply) => {
                                       if !link.up && Instant::now() >= next_retry {
                                           if link.reconnect(&mut stage, &cmd_tx).await
                                               && let Some(on) = refs
                                           {
                                               // A restarted controller has lost them.
                                               let _ = stage.set_refs(on).await;
                                           }
                                           next_retry = Instant::now() + retry;
                                       }
                                       let p = if link.up {
                                           match stage.position(t).await {
                                               Ok(p) => {
                                                   link.known = Some(p);
                                                   Some(p)
                                               }
                                               Err(e) => {
                                                   link.down(e, &mut rep, &cmd_tx);
                                                   next_retry = Instant::now() + retry;
                                                   None
                                               }
                                           }
                                       } else {
                                           None
                                       };
                                       link.check_outage(outage_limit, &cmd_tx);
                                       let _ = reply.send(p);
                                   }
                                   StageRequest::Refs(on) => {
                                       if link.up {
                                           match stage.set_refs(on).await {
                                               Ok(true) => refs = Some(on),
                                               Ok(false) => {}
                                               Err(e) => {
                                                   link.down(e, &mut rep, &cmd_tx);
                                                   next_retry = Instant::now() + retry;
                                               }
                                           }
                                       }
                                   }
                               }
                           }
                           _ = hb.tick() => {
                               if link.up {
                                   if let Err(e) = stage.heartbeat().await {
                                       link.down(e, &mut rep, &cmd_tx);
                                       next_retry = Instant::now() + retry;
                                   } else if let Some(p) = stage.reported_position() {
                                       // Where it was, to tell a restarted
                                       // controller's home from a stage that held.
                                       link.known = Some(p);
                                   }
                               } else if Instant::now() >= next_retry {
                                   if link.reconnect(&mut stage, &cmd_tx).await
                                       && let Some(on) = refs
                                   {
                                       // A restarted controller has lost them.
                                       let _ = stage.set_refs(on).await;
                                   }
                                   next_retry = Instant::now() + retry;
                               }
                               link.check_outage(outage_limit, &cmd_tx);
                           }
                       }
    }
    if link.up {
        let _ = stage.stop().await;
        if refs_at_exit == RefsAtExit::Off
            && refs.is_some()
            && let Ok(true) = stage.set_refs(false).await
        {
            refs = Some(false);
        }
    }
    rep.refs_left = refs;
    rep
}

/// A processed frame on its way to the telemetry: the frame, the state
/// after it and the core's messages since the previous frame.
enum ToTelemetry {
    Frame(Arc<Frame>, Box<Snapshot>, Vec<(Level, String)>),
    /// A change of state between frames (the camera lost): the last
    /// frame's number and time, and the new state.
    State(u64, f64, Phase),
}

/// Where the telemetry task sends each frame's row.
struct Outputs {
    writer: Option<TelemetryWriter>,
    recorder: Option<Recorder>,
    observe: Option<std::sync::mpsc::SyncSender<Observed>>,
    keep: bool,
    print_events: Option<EventSink>,
    control: Arc<SourceControl>,
}

/// What the telemetry task hands back.
struct TeleReport {
    rows: Vec<TelemetryRow>,
    summary: SummaryBuilder,
    events: Vec<Event>,
    reason: Option<String>,
}

/// Log one state change: stderr (a failed write is not an error: the
/// terminal may be gone) and the recording's event log.
fn log_event(e: &Event, out: &mut Outputs, err: &mut Option<RuntimeError>) {
    if let Some(say) = &out.print_events {
        say(&format!("smfcouple: {}", e.line()));
    }
    if let Some(r) = out.recorder.as_mut()
        && let Err(x) = r.event(e)
        && err.is_none()
    {
        *err = Some(x.into());
    }
}

async fn telemetry_loop(
    mut telemetry: Telemetry,
    mut rx: mpsc::Receiver<ToTelemetry>,
    mut out: Outputs,
    counters: Arc<Counters>,
) -> Result<TeleReport, RuntimeError> {
    let mut rows = Vec::new();
    let mut summary = SummaryBuilder::default();
    let mut events = EventLog::default();
    let mut err: Option<RuntimeError> = None;
    // Messages of frames the interface had no room for go with the next.
    let mut unsent: Vec<(Level, String)> = Vec::new();
    while let Some(item) = rx.recv().await {
        let (frame, snap, news) = match item {
            ToTelemetry::Frame(f, s, n) => (f, *s, n),
            ToTelemetry::State(k, t, phase) => {
                if let Some(e) = events.observe(k, t, &phase) {
                    let e = e.clone();
                    log_event(&e, &mut out, &mut err);
                }
                continue;
            }
        };
        let row = telemetry.row(&frame, &snap);
        summary.push(&row);
        if let Some(e) = events.observe(row.frame, row.t, &snap.phase) {
            let e = e.clone();
            log_event(&e, &mut out, &mut err);
        }
        if err.is_none() {
            if let Some(w) = out.writer.as_mut()
                && let Err(e) = w.write(&row)
            {
                err = Some(e.into());
            }
            // A FITS write takes about a millisecond: short enough to do
            // here, and the rows stay in frame order.
            if let Some(r) = out.recorder.as_mut()
                && let Err(e) = r.record(&frame, &row)
            {
                err = Some(e.into());
            }
        }
        if let Some(tx) = out.observe.as_ref() {
            unsent.extend(news);
            let o = Observed {
                frame: frame.clone(),
                snapshot: snap,
                row: row.clone(),
                messages: std::mem::take(&mut unsent),
                at: Instant::now(),
            };
            match tx.try_send(o) {
                Ok(()) => {
                    counters.shown.fetch_add(1, Ordering::SeqCst);
                }
                Err(std::sync::mpsc::TrySendError::Full(o)) => {
                    counters.display_dropped.fetch_add(1, Ordering::SeqCst);
                    unsent = o.messages;
                }
                Err(std::sync::mpsc::TrySendError::Disconnected(_)) => out.observe = None,
            }
        }
        counters.telemetry.fetch_add(1, Ordering::SeqCst);
        if out.keep {
            rows.push(row);
        }
    }
    let mut reason = events.reason().map(str::to_string);
    if let Some(why) = out.control.stop_reason()
        && let Some(e) = events.end(&why)
    {
        let e = e.clone();
        log_event(&e, &mut out, &mut err);
        reason = Some(why);
    }
    if let Some(e) = err {
        return Err(e);
    }
    if let Some(w) = out.writer {
        w.finish()?;
    }
    if let Some(r) = out.recorder {
        r.finish()?;
    }
    Ok(TeleReport {
        rows,
        summary,
        events: events.events,
        reason,
    })
}
