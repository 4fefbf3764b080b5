//! `headless`: the whole acquisition with the simulator in the loop and no
//! terminal: a scripted operator selects and confirms, the summary is
//! printed and every frame's telemetry can be written.
//!
//! It runs through the runtime's tasks (source, core, stage, telemetry,
//! a counting display), with the in-process stage or `--stage
//! tcp://HOST:PORT`. The load run of the runtime is
//! `headless --frames 60000 --paced-hz 1000` (60 s of a 1 kHz camera);
//! the summary compares frames produced and processed.

use crate::core::acquire::{AcquireConfig, AutoSelect, TargetPoint};
use crate::core::closed_loop::{ClosedLoop, Script};
use crate::core::sim::scene::{Scene, TipTilt};
use crate::core::telemetry::{Summary, summarize};
use crate::io::telemetry::TelemetryWriter;
use crate::runtime::stage::LinkTimeouts;
use crate::runtime::{
    RunReport, Runtime, RuntimeConfig, Source, StageLink, spawn_counting_display,
};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A preset (single, binary, crossing) or a scene TOML file.
    #[arg(long, default_value = "single")]
    pub scene: String,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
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
    /// Per-frame telemetry: CSV when the name ends in .csv, else JSON lines.
    #[arg(long)]
    pub telemetry: Option<PathBuf>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The fiber stage: `tcp://HOST:PORT` for a `stage-server`; default
    /// the simulator's own stage. A server on the wall clock wants a paced
    /// camera (`--paced-hz 20` for the default 50 ms frames); one started
    /// with `--clock client` follows the frame times at any speed.
    #[arg(long)]
    pub stage: Option<String>,
    /// Pace the simulated camera at this many frames per second of wall
    /// time; it then free-runs (stage commands act when they arrive) and
    /// its frame period is 1/HZ unless --frame-period says otherwise.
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
}

/// The summary of a headless run: the acquisition's figures and the
/// runtime's frame counters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HeadlessSummary {
    #[serde(flatten)]
    pub summary: Summary,
    pub frames_produced: u64,
    pub frames_processed: u64,
    pub frames_shown: u64,
    pub telemetry_rows: u64,
    /// Frames the paced camera made more than one period late.
    pub frames_late: u64,
    pub stage_link_downs: u64,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    Centroid,
    Matched,
}

fn parse_select(s: &str) -> Result<AutoSelect, String> {
    s.parse()
}

/// Build the closed loop the arguments describe.
pub fn build(a: &Args) -> anyhow::Result<ClosedLoop> {
    let mut scene = Scene::load(&a.scene)?;
    if let Some(g) = a.tip_tilt {
        anyhow::ensure!(
            (0.0..=1.0).contains(&g),
            "--tip-tilt is a gain between 0 and 1, got {g}"
        );
        scene.tip_tilt = (g > 0.0).then_some(TipTilt { gain: g });
    }
    if let Some(hz) = a.paced_hz {
        anyhow::ensure!(
            hz > 0.0 && hz.is_finite(),
            "--paced-hz is a frame rate above 0, got {hz}"
        );
        scene.frame_period = 1.0 / hz;
    }
    if let Some(p) = a.frame_period {
        anyhow::ensure!(
            p > 0.0 && p.is_finite(),
            "--frame-period is a time in seconds above 0, got {p}"
        );
        scene.frame_period = p;
    }
    let cfg = AcquireConfig {
        target_point: match a.target {
            Target::Centroid => TargetPoint::Centroid,
            Target::Matched => TargetPoint::Matched,
        },
        ..AcquireConfig::default()
    };
    let script = Script {
        select_at: a.select_at,
        select: a.select,
        confirm_at: a.confirm_at,
    };
    Ok(ClosedLoop::new(scene, a.seed, cfg, script)?)
}

/// The runtime configuration the arguments describe.
pub fn runtime_config(a: &Args) -> anyhow::Result<RuntimeConfig> {
    let cl = build(a)?;
    let stage = match &a.stage {
        None => StageLink::InProcess,
        Some(addr) => StageLink::Tcp {
            addr: addr.clone(),
            timeouts: LinkTimeouts {
                request: Duration::from_millis(a.stage_timeout_ms.max(1)),
                ..LinkTimeouts::default()
            },
        },
    };
    Ok(RuntimeConfig {
        frames: a.frames,
        paced_hz: a.paced_hz,
        lockstep: a.paced_hz.is_none(),
        acquire: cl.acq.config().clone(),
        script: cl.script.clone(),
        stage,
        keep_rows: true,
        telemetry: a
            .telemetry
            .as_ref()
            .map(TelemetryWriter::create)
            .transpose()?,
        ..RuntimeConfig::default()
    })
}

/// Run the acquisition through the runtime; the report and its summary.
pub fn run_report(a: &Args) -> anyhow::Result<(RunReport, HeadlessSummary)> {
    let cl = build(a)?;
    let cfg = runtime_config(a)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let rep = rt.block_on(async {
        let run = Runtime::start(Source::Simulator(Box::new(cl.sim)), cfg).await?;
        let display = spawn_counting_display(&run);
        let rep = run.finish().await;
        let _ = display.await;
        rep
    })?;
    let summary = HeadlessSummary {
        summary: summarize(&rep.rows, rep.frames_dropped()),
        frames_produced: rep.produced,
        frames_processed: rep.processed,
        frames_shown: rep.shown,
        telemetry_rows: rep.telemetry_rows,
        frames_late: rep.late_frames,
        stage_link_downs: rep.link_downs,
    };
    Ok((rep, summary))
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    let (rep, s) = run_report(a)?;
    if a.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        print_summary(&s, &rep);
    }
    Ok(())
}

fn print_summary(h: &HeadlessSummary, rep: &RunReport) {
    let s = &h.summary;
    let opt = |v: Option<u64>| v.map_or("never".to_string(), |k| format!("frame {k}"));
    println!("references identified     {}", opt(s.identified_at_frame));
    println!("locked (holding)          {}", opt(s.locked_at_frame));
    println!(
        "separation at start       {:.3} MFD",
        s.initial_separation_mfd
    );
    println!(
        "separation, final median  {:.3} MFD (last 50 frames)",
        s.final_separation_mfd
    );
    println!("R (10-frame mean), last 50 {:.3}", s.r_mean_last50);
    println!("eta, last 50              {:.3}", s.eta_mean_last50);
    println!("final state               {}", s.final_state);
    if let crate::core::acquire::Phase::Failed(why) | crate::core::acquire::Phase::Safe(why) =
        &rep.final_phase
    {
        println!("reason                    {why}");
    }
    println!("frames produced           {}", h.frames_produced);
    println!("frames processed          {}", h.frames_processed);
    println!("frames dropped            {}", s.frames_dropped);
    println!("frames shown              {}", h.frames_shown);
    println!("telemetry rows            {}", h.telemetry_rows);
    println!("frames late (paced)       {}", h.frames_late);
    println!("stage link downs          {}", h.stage_link_downs);
}
