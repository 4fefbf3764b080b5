//! `headless`: the whole acquisition with the simulator in the loop and no
//! terminal: a scripted operator selects and confirms, the summary is
//! printed and every frame's telemetry can be written.
//!
//! Every run goes through the runtime's tasks (source, core, stage,
//! telemetry, a counting display), with the in-process stage or `--stage
//! tcp://HOST:PORT`; the load run is `headless --frames 60000 --paced-hz
//! 1000` (60 s of a 1 kHz camera) and the summary compares frames produced
//! and processed. With `--fits` the same sequence runs over recorded frames
//! instead (an archive: a file, a cube, a directory or a glob), with
//! `--watch` over the frames a camera writes into a directory; frames that
//! cannot be read are reported under `problems` and the run goes on.
//! `--record` writes every frame and the telemetry, to be replayed later.

use crate::commands::progress::Progress;
use crate::core::acquire::{AcquireConfig, AutoSelect, State, TargetPoint};
use crate::core::closed_loop::{ClosedLoop, Script};
use crate::core::events::Event;
use crate::core::replay::ReplayLoop;
use crate::core::sim::scene::{Scene, TipTilt};
use crate::core::telemetry::{Summary, TelemetryRow};
use crate::io::archive::Archive;
use crate::io::fits::scene_keys;
use crate::io::fits::{HeaderKey, KeyValue, read_frame_keys};
use crate::io::record::Recorder;
use crate::io::telemetry::TelemetryWriter;
use crate::runtime::{
    Counters, EventSink, MAX_PACED_HZ, MIN_PACED_HZ, Runtime, RuntimeConfig, Source,
    spawn_counting_display,
};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long, default_value = "single", help = crate::commands::scene_help())]
    pub scene: String,
    /// Simulator seed: the same seed gives the same frames, bit for bit.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Frames to run (the simulator's; a camera's or a watched directory's
    /// until this many have come).
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    /// Simulated seconds to run instead of --frames (the simulator's
    /// frames: 72000 for an hour of 50 ms frames).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Pointing maintenance once holding: camera (hold the camera's target
    /// point), scan (a Gaussian fitted to the receiver's flux over a spiral
    /// or grid of offsets), dither (circular modulation and lock-in), or
    /// scan+dither. Scan and dither need a receiver (the scene's, or
    /// --receiver-snr).
    #[arg(long, default_value = "camera", value_parser = parse_modes)]
    pub maintenance: crate::core::maintain::Modes,
    /// Give the scene a receiver (if it has none) whose readings have this
    /// signal-to-noise ratio when the star couples at η = 0.5.
    #[arg(long, value_name = "SNR")]
    pub receiver_snr: Option<f64>,
    /// Target choice: brightest, index:K (candidate list, brightest first)
    /// or nearest:X,Y (0-based pixels).
    #[arg(long, default_value = "brightest", value_parser = parse_select)]
    pub select: AutoSelect,
    /// Frame at which the target is selected.
    #[arg(long, default_value_t = 10)]
    pub select_at: u64,
    /// Frame at which the target is confirmed (references go on).
    #[arg(long, default_value_t = 30)]
    pub confirm_at: u64,
    /// Where the fiber is steered: the filtered centroid or the
    /// matched-filter peak.
    #[arg(long, value_enum, default_value_t = Target::Centroid)]
    pub target: Target,
    /// Fast tip/tilt on the star with this gain (0..1; default: the scene's).
    #[arg(long)]
    pub tip_tilt: Option<f64>,
    /// The AO residual (default: the scene's `turbulence.ao_model`): the
    /// paper's r0 → r0′ model or the Fourier model of an AO loop.
    #[arg(long, value_enum)]
    pub ao_model: Option<crate::core::sim::scene::AoModel>,
    /// Exposure averaging: sub-steps of at most this many seconds per
    /// frame (default: the scene's; 12.5 ms with the Fourier model).
    #[arg(long, value_name = "SECONDS")]
    pub exposure_step: Option<f64>,
    /// Per-frame telemetry: CSV when the name ends in .csv, else JSON lines.
    #[arg(long)]
    pub telemetry: Option<PathBuf>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// No progress bar on stderr (there is none when stderr is not a
    /// terminal); the state changes are still said.
    #[arg(long, short)]
    pub quiet: bool,
    /// The fiber stage: `tcp://HOST:PORT` for a `stage-server`, or
    /// `indi://HOST:PORT/DEVICE` for an INDI stage device; default the
    /// simulator's own stage. A stage server moves on the wall clock,
    /// so with --stage the simulated camera is paced at its frame period
    /// (20 frames a second for the default 50 ms) unless --paced-hz says
    /// otherwise; --unpaced runs it as fast as the core takes frames, for
    /// a server started with `--clock client`, which follows frame times.
    #[arg(long)]
    pub stage: Option<String>,
    #[command(flatten)]
    pub camera: crate::commands::camera::CameraArgs,
    /// With --stage: do not pace the camera (see --stage).
    #[arg(long)]
    pub unpaced: bool,
    /// Pace the simulated camera at this many frames per second of wall
    /// time; it then free-runs (stage commands act when they arrive) and
    /// its frame period is 1/HZ unless --frame-period says otherwise (the
    /// scene's wind, given per frame, is scaled to keep the atmosphere).
    /// Without it the camera waits for the answer to each frame, which
    /// reproduces the in-process closed loop exactly.
    #[arg(long)]
    pub paced_hz: Option<f64>,
    /// Frame period of the simulated camera, seconds (default: the
    /// scene's, or 1/HZ with --paced-hz).
    #[arg(long)]
    pub frame_period: Option<f64>,
    /// Stage link timeout for one request, milliseconds.
    #[arg(long, default_value_t = 50)]
    pub stage_timeout_ms: u64,
    /// A stage link down for longer than this many seconds fails the run;
    /// a shorter outage waits in the safe state and resumes.
    #[arg(long, default_value_t = 30.0)]
    pub link_outage_limit: f64,
    /// What the reference fibers are left as when the run ends, however it
    /// ends (last frame, quit, lost terminal, signal).
    #[arg(long, value_enum, default_value_t = crate::runtime::RefsAtExit::Off)]
    pub refs_at_exit: crate::runtime::RefsAtExit,
    /// Run over recorded frames (a FITS file, cube, multi-extension file,
    /// directory or glob: `*`, `?`, `[0-4]`, `[!a]`, `{a,b}` in the file
    /// name) instead of the simulator; --scene then only
    /// gives the configuration the recording's own keys do not.
    #[arg(long, value_name = "PATH")]
    pub fits: Option<String>,
    /// Follow a directory a camera writes into: each FITS file is taken
    /// once complete, in name order, until --frames frames (or Ctrl-C);
    /// --scene gives the configuration. With --stage the loop drives a
    /// real stage from the camera's frames.
    #[arg(long, value_name = "DIR")]
    pub watch: Option<PathBuf>,
    #[command(flatten)]
    pub recording: crate::commands::recording::RecordArgs,
}

impl Default for Args {
    fn default() -> Self {
        Self {
            scene: "single".into(),
            seed: 1,
            frames: 200,
            duration: None,
            maintenance: Default::default(),
            receiver_snr: None,
            select: AutoSelect::Brightest,
            select_at: 10,
            confirm_at: 30,
            target: Target::Centroid,
            tip_tilt: None,
            ao_model: None,
            exposure_step: None,
            telemetry: None,
            json: false,
            quiet: false,
            fits: None,
            watch: None,
            recording: Default::default(),
            stage: None,
            camera: Default::default(),
            unpaced: false,
            paced_hz: None,
            frame_period: None,
            stage_timeout_ms: 50,
            link_outage_limit: 30.0,
            refs_at_exit: crate::runtime::RefsAtExit::Off,
        }
    }
}

/// The summary printed by `--json`: the run's [`Summary`], the problems
/// met on the way (frames that could not be read) and the runtime's frame
/// counters; the same keys for a simulator run and a replay.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    #[serde(flatten)]
    pub summary: Summary,
    pub problems: Vec<String>,
    pub frames_produced: u64,
    pub frames_processed: u64,
    pub telemetry_rows: u64,
    /// Frames the paced camera made more than one period late.
    pub frames_late: u64,
    pub stage_link_downs: u64,
    /// Every change of state (frame, frame time, from, to, reason).
    pub events: Vec<Event>,
    /// Why the run ended where it did (the final state's reason, or what
    /// ended it from outside); absent when it simply ran its frames.
    pub reason: Option<String>,
    /// Whether the reference fibers were left lit (`--refs-at-exit`);
    /// absent for a recording, whose references the run does not drive.
    #[serde(default)]
    pub references_lit_at_exit: Option<bool>,
}

/// What a headless run produced.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub rows: Vec<TelemetryRow>,
    pub summary: RunSummary,
    /// Final phase, and its reason when failed or safe.
    pub reason: Option<String>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    Centroid,
    Matched,
}

fn parse_select(s: &str) -> Result<AutoSelect, String> {
    s.parse()
}

fn parse_modes(s: &str) -> Result<crate::core::maintain::Modes, String> {
    s.parse()
}

fn config(a: &Args) -> AcquireConfig {
    let mut cfg = AcquireConfig {
        target_point: match a.target {
            Target::Centroid => TargetPoint::Centroid,
            Target::Matched => TargetPoint::Matched,
        },
        ..AcquireConfig::default()
    };
    cfg.maintain.modes = a.maintenance;
    cfg
}

/// The simulator's frames to run: --duration in simulated seconds, else
/// --frames.
fn frames_for(a: &Args, frame_period: f64) -> anyhow::Result<usize> {
    match a.duration {
        None => Ok(a.frames),
        Some(d) => {
            anyhow::ensure!(
                d.is_finite() && d > 0.0 && d / frame_period <= 1e9,
                "--duration is a time in simulated seconds above 0 (at most 1e9 frames), got {d}"
            );
            Ok((d / frame_period).round().max(1.0) as usize)
        }
    }
}

fn script(a: &Args) -> Script {
    Script {
        select_at: a.select_at,
        select: a.select,
        confirm_at: a.confirm_at,
    }
}

/// The sequence's configuration for replaying a recording: as the closed
/// loop sets it up for `scene` (frame period, stage speed limit), with the
/// recording's own FRPERIOD and VMAX keys taking precedence.
pub fn replay_config(mut cfg: AcquireConfig, scene: &Scene, keys: &[HeaderKey]) -> AcquireConfig {
    let key = |name: &str| {
        keys.iter()
            .find(|k| k.name == name)
            .and_then(|k| match k.value {
                KeyValue::F64(v) if v.is_finite() && v > 0.0 => Some(v),
                KeyValue::I64(v) if v > 0 => Some(v as f64),
                _ => None,
            })
    };
    cfg.frame_period = key("FRPERIOD").unwrap_or(scene.frame_period);
    let vmax = key("VMAX").unwrap_or(scene.stage.max_speed);
    cfg.pi.max_speed = cfg.pi.max_speed.min(vmax);
    cfg
}

/// The replay loop for an archive: the configuration from the first
/// readable file's keys (see [`replay_config`]).
pub fn build_replay(
    archive: &Archive,
    scene: &Scene,
    cfg: AcquireConfig,
    script: Script,
) -> anyhow::Result<ReplayLoop> {
    let keys = archive
        .entries()
        .first()
        .and_then(|e| read_frame_keys(&e.file).ok())
        .unwrap_or_default();
    Ok(ReplayLoop::new(replay_config(cfg, scene, &keys), script)?)
}

/// Build the closed loop the arguments describe.
pub fn build(a: &Args) -> anyhow::Result<ClosedLoop> {
    let mut scene = crate::io::scene::load(&a.scene)?;
    if let Some(g) = a.tip_tilt {
        anyhow::ensure!(
            (0.0..=1.0).contains(&g),
            "--tip-tilt is a gain between 0 and 1, got {g}"
        );
        scene.tip_tilt = (g > 0.0).then_some(TipTilt { gain: g });
    }
    if let Some(m) = a.ao_model {
        scene.turbulence.ao_model = m;
    }
    if let Some(s) = a.exposure_step {
        scene.turbulence.exposure_step = Some(s);
    }
    if let Some(snr) = a.receiver_snr {
        anyhow::ensure!(
            snr.is_finite() && snr > 0.0,
            "--receiver-snr is a signal-to-noise ratio above 0, got {snr}"
        );
        scene.receiver.get_or_insert_with(Default::default).snr = Some(snr);
    }
    if let Some(hz) = a.paced_hz {
        anyhow::ensure!(
            hz.is_finite() && (MIN_PACED_HZ..=MAX_PACED_HZ).contains(&hz),
            "--paced-hz is a frame rate from {MIN_PACED_HZ:.6} (one frame an hour) to {MAX_PACED_HZ} per second, got {hz}"
        );
        scene.set_frame_period(1.0 / hz);
    }
    if let Some(p) = a.frame_period {
        anyhow::ensure!(
            p > 0.0 && p.is_finite(),
            "--frame-period is a time in seconds above 0, got {p}"
        );
        scene.set_frame_period(p);
    }
    let m = a.maintenance;
    anyhow::ensure!(
        scene.receiver.is_some() || !(m.scan || m.dither),
        "--maintenance {} steers by the receiver's readings, and scene {} has none: add a [receiver] to it or give --receiver-snr",
        m.name(),
        scene.name
    );
    Ok(ClosedLoop::new(scene, a.seed, config(a), script(a))?)
}

/// The recorder `--record` asks for, with the scene's keys.
fn recorder(a: &Args, scene: Option<&Scene>) -> anyhow::Result<Option<Recorder>> {
    a.recording
        .recorder(scene.map(scene_keys).unwrap_or_default())
}

/// Runs the headless sequence and returns its telemetry and summary;
/// writes telemetry and the recording as asked. Every source goes through
/// the runtime's tasks: the simulator (in lock-step with its own stage, so
/// the closed loop's telemetry exactly, or paced, or over a stage server),
/// a recorded archive (`--fits`) or a watched directory (`--watch`).
/// Ctrl-C, SIGTERM and SIGHUP end the run early with its summary (the
/// stage stopped, the reason in its event log).
pub fn execute(a: &Args) -> anyhow::Result<Outcome> {
    execute_with(
        a,
        Keep {
            keep_rows: true,
            print_events: false,
        },
    )
}

/// What a headless run keeps and says besides its summary.
#[derive(Clone, Copy, Debug)]
pub struct Keep {
    /// Every telemetry row in the [`Outcome`] (memory grows with the run).
    pub keep_rows: bool,
    /// Each state change on stderr as it happens, and a progress bar
    /// (frames, rate, late frames, state) when stderr is a terminal and
    /// `--quiet` is not given.
    pub print_events: bool,
}

/// [`execute`], keeping and saying what `out` asks for.
pub fn execute_with(a: &Args, out: Keep) -> anyhow::Result<Outcome> {
    anyhow::ensure!(
        [
            a.fits.is_some(),
            a.watch.is_some(),
            a.camera.camera.is_some()
        ]
        .iter()
        .filter(|x| **x)
        .count()
            <= 1,
        "--fits replays a recording, --watch follows a camera's directory and --camera takes an INDI camera's frames: give one of them"
    );
    let mut problems = Vec::new();
    let mut paced = a.paced_hz;
    let (source, acquire, script, recorder, frames, lockstep) = if let Some(path) = &a.fits {
        let scene = crate::io::scene::load(&a.scene)?;
        let archive = Archive::open(path)?;
        if archive.is_empty() {
            let why = archive.problems().join("; ");
            anyhow::bail!(
                "{path}: no FITS frame to run over{}",
                if why.is_empty() {
                    String::new()
                } else {
                    format!(" ({why})")
                }
            );
        }
        problems.extend(archive.problems().iter().cloned());
        let keys = archive
            .entries()
            .first()
            .and_then(|e| read_frame_keys(&e.file).ok())
            .unwrap_or_default();
        let acquire = replay_config(config(a), &scene, &keys);
        let n = archive.len();
        // A recording of a recording keeps the keys of its frames' scene.
        let rec = recorder(a, None)?;
        (Source::Archive(archive), acquire, script(a), rec, n, false)
    } else if let Some(cam) = a
        .camera
        .camera(crate::io::scene::load(&a.scene)?.frame_period.max(1e-3))?
    {
        let scene = crate::io::scene::load(&a.scene)?;
        let mut acquire = replay_config(config(a), &scene, &[]);
        acquire.frame_period = cam.options().exposure.max(1e-3);
        let rec = recorder(a, None)?;
        (
            Source::Indi(Box::new(cam)),
            acquire,
            script(a),
            rec,
            a.frames,
            false,
        )
    } else if let Some(dir) = &a.watch {
        let scene = crate::io::scene::load(&a.scene)?;
        let watcher = crate::io::watch::Watcher::new(dir)?;
        let acquire = replay_config(config(a), &scene, &[]);
        let rec = recorder(a, None)?;
        let source = Source::Watch {
            watcher,
            poll: std::time::Duration::from_millis(20),
        };
        (source, acquire, script(a), rec, a.frames, false)
    } else {
        anyhow::ensure!(
            !(a.unpaced && a.paced_hz.is_some()),
            "--unpaced and --paced-hz contradict each other: give one of them"
        );
        let cl = build(a)?;
        let rec = recorder(a, Some(cl.sim.scene()))?;
        let acquire = cl.acq.config().clone();
        let script = cl.script.clone();
        // A stage server moves on the wall clock: the camera keeps time
        // with it unless told otherwise.
        if a.paced_hz.is_none() && a.stage.is_some() && !a.unpaced {
            paced = Some(1.0 / cl.sim.frame_period());
        }
        let frames = frames_for(a, cl.sim.frame_period())?;
        let source = Source::Simulator(Box::new(cl.sim));
        (source, acquire, script, rec, frames, paced.is_none())
    };
    let progress = Arc::new(Progress::new(
        frames as u64,
        "{spinner} [{bar:24}] {pos}/{len} frames · {msg} · {elapsed}, {eta} left",
        a.quiet || !out.print_events,
    ));
    let cfg = RuntimeConfig {
        frames,
        paced_hz: paced,
        lockstep,
        acquire,
        script,
        stage: a.camera.stage_link(
            a.stage.as_deref(),
            a.stage_timeout_ms,
            crate::io::scene::load(&a.scene)?.frame_period.max(1e-3),
        )?,
        keep_rows: out.keep_rows,
        telemetry: a
            .telemetry
            .as_ref()
            .map(TelemetryWriter::create)
            .transpose()?,
        recorder,
        keep_timings: false,
        print_events: out.print_events.then(|| {
            let p = progress.clone();
            Arc::new(move |line: &str| p.println(line)) as EventSink
        }),
        link_outage_limit: a.link_outage_limit,
        refs_at_exit: a.refs_at_exit,
        ..RuntimeConfig::default()
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let rep = rt.block_on(async {
        let run = Runtime::start(source, cfg).await?;
        let display = spawn_counting_display(&run);
        let shown = spawn_progress(&run, progress.clone());
        let control = run.control.clone();
        let interrupt = tokio::spawn(async move {
            if let Some(name) = stop_signal().await {
                control.stop_because(&format!("stopped by {name}"));
            }
        });
        let rep = run.finish().await;
        interrupt.abort();
        shown.abort();
        let _ = display.await;
        rep
    })?;
    progress.finish();
    // Frames the source could not read are lost frames.
    let unreadable = rep.problems.len() as u64;
    problems.extend(rep.problems.iter().cloned());
    // Repaired frames were used: listed among the problems, not lost.
    problems.extend(rep.repairs.iter().cloned());
    let summary = RunSummary {
        summary: rep.summary.finish(rep.frames_dropped() + unreadable),
        problems,
        frames_produced: rep.produced + unreadable,
        frames_processed: rep.processed,
        telemetry_rows: rep.telemetry_rows,
        frames_late: rep.late_frames,
        stage_link_downs: rep.link_downs,
        events: rep.events.clone(),
        reason: rep
            .reason
            .clone()
            .or_else(|| phase_reason(&rep.final_phase)),
        references_lit_at_exit: rep.refs_at_exit,
    };
    Ok(Outcome {
        reason: rep
            .reason
            .clone()
            .or_else(|| phase_reason(&rep.final_phase)),
        rows: rep.rows,
        summary,
    })
}

/// The progress bar follows the run: frames processed, late frames and
/// the state, ten times a second.
fn spawn_progress(run: &Runtime, progress: Arc<Progress>) -> tokio::task::JoinHandle<()> {
    let counters = run.counters.clone();
    let display = run.display.clone();
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(std::time::Duration::from_millis(100));
        let start = std::time::Instant::now();
        loop {
            tick.tick().await;
            let done = Counters::get(&counters.processed);
            progress.set_position(done);
            let rate = done as f64 / start.elapsed().as_secs_f64().max(1e-3);
            let state = display
                .borrow()
                .as_ref()
                .map_or("starting", |v| v.snapshot.phase.name());
            progress.set_message(format!(
                "{rate:.0} frames/s · {} late · {}",
                Counters::get(&counters.late),
                state.replace('_', " ")
            ));
        }
    })
}

/// The first of SIGINT, SIGTERM and SIGHUP, by name (None if they cannot
/// be caught).
async fn stop_signal() -> Option<&'static str> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).ok()?;
    let mut hup = signal(SignalKind::hangup()).ok()?;
    let mut int = signal(SignalKind::interrupt()).ok()?;
    tokio::select! {
        _ = term.recv() => Some("SIGTERM"),
        _ = hup.recv() => Some("SIGHUP"),
        _ = int.recv() => Some("SIGINT"),
    }
}

fn phase_reason(p: &crate::core::acquire::Phase) -> Option<String> {
    match p {
        crate::core::acquire::Phase::Failed(why) | crate::core::acquire::Phase::Safe(why) => {
            Some(why.to_string())
        }
        _ => None,
    }
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    let out = execute_with(
        a,
        Keep {
            keep_rows: false,
            print_events: true,
        },
    )?;
    if a.json {
        crate::outln!("{}", serde_json::to_string(&out.summary)?);
    } else {
        print_summary(&out.summary, out.reason.as_deref());
    }
    let s = &out.summary;
    let stopped = s.events.last().is_some_and(|e| e.to == "stopped");
    let final_state = s.summary.final_state.map_or("", State::name);
    if stopped || s.summary.final_state.is_some_and(State::is_stopped) {
        return Err(crate::commands::Exit {
            code: crate::commands::EXIT_SAFE_OR_FAILED,
            reason: format!(
                "the run ended {}: {}",
                if stopped { "early" } else { final_state },
                out.reason.as_deref().unwrap_or("no reason given")
            ),
        }
        .into());
    }
    if s.summary.final_state != Some(State::Holding) {
        return Err(crate::commands::Exit {
            code: crate::commands::EXIT_NOT_LOCKED,
            reason: format!(
                "the acquisition did not lock: the run ended {} after {} frames{}",
                final_state.replace('_', " "),
                s.summary.frames,
                match s.summary.locked_at_frame {
                    Some(k) => format!(" (it held from frame {k}, then lost the lock)"),
                    None => String::new(),
                }
            ),
        }
        .into());
    }
    Ok(())
}

fn print_summary(rs: &RunSummary, reason: Option<&str>) {
    let s = &rs.summary;
    let opt = |v: Option<u64>| v.map_or("never".to_string(), |k| format!("frame {k}"));
    crate::outln!("frames processed          {}", s.frames);
    crate::outln!("references identified     {}", opt(s.identified_at_frame));
    crate::outln!("locked (holding)          {}", opt(s.locked_at_frame));
    crate::outln!(
        "separation at start       {:.3} MFD",
        s.initial_separation_mfd
    );
    crate::outln!(
        "separation, final median  {:.3} MFD (last 50 frames)",
        s.final_separation_mfd
    );
    crate::outln!("R (10-frame mean), last 50 {:.3}", s.r_mean_last50);
    crate::outln!("eta, last 50              {:.3}", s.eta_mean_last50);
    crate::outln!(
        "final state               {}",
        s.final_state.map_or("", State::name)
    );
    if s.locked_at_frame.is_some() {
        crate::outln!(
            "R after the first lock    mean {:.3}, least {:.3}",
            s.r_mean_after_lock,
            s.r_min_after_lock
        );
        crate::outln!("lock lost                 {} times", s.lock_lost);
    }
    if s.receiver_mean.is_finite() {
        crate::outln!("receiver, mean after lock {:.1} counts", s.receiver_mean);
    }
    if s.contamination_mean.is_finite() {
        crate::outln!("contamination, mean       {:.2e}", s.contamination_mean);
    }
    if let Some(why) = reason {
        crate::outln!("reason                    {why}");
    }
    crate::outln!("frames produced           {}", rs.frames_produced);
    crate::outln!("frames dropped            {}", s.frames_dropped);
    crate::outln!("telemetry rows            {}", rs.telemetry_rows);
    crate::outln!("frames late (paced)       {}", rs.frames_late);
    crate::outln!("stage link downs          {}", rs.stage_link_downs);
    for p in &rs.problems {
        crate::outln!("problem                   {p}");
    }
}
