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
//! - source (`source_task`, a blocking thread): a `FrameSource`
//!   (`frame_source`): the simulator, pre-rendered frames cycled, a FITS
//!   archive, a directory a camera writes into, or an INDI camera; paced on
//!   the wall clock or as fast as the core takes them (a watched directory
//!   at the camera's pace). Frames that cannot be read are passed on as
//!   problems: the core reports them and goes on.
//!   Every frame goes to the core in order: the frame edge is a bounded
//!   channel the source waits on, never a try-send that drops.
//! - core (`core_task`): owns the `Acquisition` and calls it synchronously
//!   per frame, with the scripted operator of `ClosedLoop` and the commands
//!   of the interface and the stage link.
//! - stage (`stage_task`): owns the `Stage` (in-process, TCP or INDI),
//!   serializes commands and position queries, sends heartbeats, reports
//!   link loss and recovery to the core as `Command::StageLinkDown` /
//!   `StageLinkUp` (or `StageLinkUpMoved` when the stage came back
//!   elsewhere), reconnects, and reports an outage beyond
//!   `link_outage_limit` as `StageLinkLost`.
//! - telemetry (`telemetry_task`): one row per processed frame, never
//!   skipped, to the report, the telemetry file and the recording.
//! - interface (`feed`): reads the newest `View` from a watch channel (it
//!   may skip), or every frame as `Observed`.
//!
//! This file holds the public types and `Runtime::start`, which builds the
//! channels, gives each task its one struct of inputs and spawns them.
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
mod core_task;
mod feed;
mod frame_source;
pub mod guider;
pub mod indi_bench;
pub mod indi_driver;
pub mod indi_guider;
pub mod indi_stage;
pub mod protocol;
pub mod server;
mod source_task;
pub mod stage;
mod stage_task;
pub mod state_file;
mod telemetry_task;

pub use feed::{Observed, View, spawn_counting_display};

use core_task::{CoreReport, CoreTask, core_loop};
use frame_source::{Opened, lock};
use smfcouple_core::acquire::{AcquireConfig, AcquireError, Acquisition, Command, Level, Phase};
use smfcouple_core::closed_loop::Script;
use smfcouple_core::events::Event;
use smfcouple_core::frame::Frame;
use smfcouple_core::sim::simulator::Simulator;
use smfcouple_core::telemetry::{SummaryBuilder, Telemetry, TelemetryRow};
use smfcouple_io::archive::Archive;
use smfcouple_io::record::{RecordError, Recorder};
use smfcouple_io::telemetry::{TelemetryError, TelemetryWriter};
use smfcouple_io::watch::Watcher;
use source_task::{PlantUpdate, SourceReport, SourceTask, Timed, source_loop};
use stage::{LinkTimeouts, StageError};
use stage_task::{StageReport, StageRequest, StageTask};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use telemetry_task::{Outputs, TeleReport, TelemetryTask, ToTelemetry, telemetry_loop};
use tokio::sync::{mpsc, watch};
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
    Indi(Box<smfcouple_io::indi::camera::IndiCamera>),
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

impl Runtime {
    /// Start the tasks on the current tokio runtime (multi-threaded: the
    /// source runs on a blocking thread).
    pub async fn start(source: Source, mut cfg: RuntimeConfig) -> Result<Runtime, RuntimeError> {
        let outage = checked(&cfg)?;
        let control = Arc::new(SourceControl::default());
        let opened = frame_source::open(source, &control)?;
        settle(&mut cfg, &opened);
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

        let Opened {
            source,
            plant,
            stage_start,
            ..
        } = opened;
        // The plant is shared between the source (steps it) and the
        // in-process stage (commands it); never locked across an await.
        let stage_task = stage_task::spawn(
            &cfg.stage,
            plant.clone(),
            stage_start,
            StageTask {
                rx: stage_rx,
                cmd_tx: cmd_tx.clone(),
                counters: counters.clone(),
                outage_limit: outage,
                keep_timings: cfg.keep_timings,
                refs_at_exit: cfg.refs_at_exit,
            },
        )?;
        let source = SourceTask {
            source,
            frames: cfg.frames,
            paced_hz: cfg.paced_hz,
            lockstep: cfg.lockstep,
            external: matches!(
                cfg.stage,
                StageLink::Tcp { .. } | StageLink::Indi { .. } | StageLink::IndiGuider { .. }
            ),
            frame_tx,
            plant_rx,
            stage_tx: stage_tx.clone(),
            counters: counters.clone(),
            control: control.clone(),
        };
        let source_task = tokio::task::spawn_blocking(move || source_loop(source));
        let core_task = tokio::spawn(core_loop(CoreTask {
            acq,
            script: cfg.script.clone(),
            lockstep: cfg.lockstep,
            keep_timings: cfg.keep_timings,
            frame_rx,
            cmd_rx,
            stage_tx,
            plant_tx,
            tele_tx,
            view_tx,
            counters: counters.clone(),
        }));
        let tele_task = tokio::spawn(telemetry_loop(TelemetryTask {
            telemetry,
            rx: tele_rx,
            out: Outputs {
                writer: cfg.telemetry.take(),
                recorder: cfg.recorder.take(),
                observe: observe_tx,
                keep: cfg.keep_rows,
                print_events: cfg.print_events,
                control: control.clone(),
            },
            counters: counters.clone(),
        }));
        let join = tokio::spawn(supervise(Tasks {
            source: source_task,
            core: core_task,
            telemetry: tele_task,
            stage: stage_task,
            plant,
            refs_at_exit: cfg.refs_at_exit,
            counters: counters.clone(),
        }));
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

/// The settings checked; the stage link's outage limit.
fn checked(cfg: &RuntimeConfig) -> Result<Duration, RuntimeError> {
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
    match Duration::try_from_secs_f64(cfg.link_outage_limit) {
        Ok(d) if cfg.link_outage_limit > 0.0 && cfg.link_outage_limit <= 86_400.0 => Ok(d),
        _ => Err(RuntimeError::Setting {
            field: "link_outage_limit",
            value: cfg.link_outage_limit.to_string(),
            expected: "a time in seconds above 0 and at most a day (86400)",
        }),
    }
}

/// The settings the source and the stage decide, as in `ClosedLoop`: the
/// frame period from the source, the speed limit from the stage.
fn settle(cfg: &mut RuntimeConfig, src: &Opened) {
    if let Some(period) = src.frame_period {
        cfg.acquire.frame_period = period;
    }
    // Only a simulated plant answers frame by frame.
    if src.recorded {
        cfg.lockstep = false;
    }
    if let Some(max) = src.max_speed {
        cfg.acquire.pi.max_speed = cfg.acquire.pi.max_speed.min(max);
    }
    if let StageLink::IndiGuider { calibration, .. } = &cfg.stage {
        // Pulses move the star, at the guide rate at most.
        cfg.acquire.actuator = smfcouple_core::acquire::Actuator::Star;
        cfg.acquire.pi.max_speed = cfg.acquire.pi.max_speed.min(calibration.max_speed());
    }
}

/// The started tasks, and what their end needs.
struct Tasks {
    source: JoinHandle<SourceReport>,
    core: JoinHandle<CoreReport>,
    telemetry: JoinHandle<Result<TeleReport, RuntimeError>>,
    stage: JoinHandle<StageReport>,
    /// The simulated plant: its references are set by the run's end too.
    plant: Option<Arc<Mutex<Simulator>>>,
    refs_at_exit: RefsAtExit,
    counters: Arc<Counters>,
}

/// Wait for every task and put their reports together.
async fn supervise(t: Tasks) -> Result<RunReport, RuntimeError> {
    let src = t
        .source
        .await
        .map_err(|e| RuntimeError::Task("source", e.to_string()))?;
    let core = t
        .core
        .await
        .map_err(|e| RuntimeError::Task("core", e.to_string()))?;
    let tele = t
        .telemetry
        .await
        .map_err(|e| RuntimeError::Task("telemetry", e.to_string()))??;
    let stage = t
        .stage
        .await
        .map_err(|e| RuntimeError::Task("stage", e.to_string()))?;
    // Every task has ended: nothing will light them again.
    let refs_left = t.plant.map(|s| {
        let mut sim = lock(&s);
        if t.refs_at_exit == RefsAtExit::Off {
            sim.set_refs(false);
        }
        sim.refs_on()
    });
    // A stage that carries the references says what it left them as.
    let refs_left = refs_left.or(stage.refs_left);
    let c = &t.counters;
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
}
