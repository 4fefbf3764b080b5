//! `headless`: the whole acquisition with the simulator in the loop and no
//! terminal: a scripted operator selects and confirms, the summary is
//! printed and every frame's telemetry can be written.

use crate::core::acquire::{AcquireConfig, AutoSelect, TargetPoint};
use crate::core::closed_loop::{ClosedLoop, Script};
use crate::core::sim::scene::{Scene, TipTilt};
use crate::core::telemetry::{Summary, summarize};
use crate::io::telemetry::TelemetryWriter;
use std::path::PathBuf;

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

pub fn run(a: &Args) -> anyhow::Result<()> {
    let mut cl = build(a)?;
    let mut writer = a
        .telemetry
        .as_ref()
        .map(TelemetryWriter::create)
        .transpose()?;
    let mut rows = Vec::with_capacity(a.frames);
    for _ in 0..a.frames {
        let (_, row) = cl.step();
        if let Some(w) = writer.as_mut() {
            w.write(&row)?;
        }
        rows.push(row);
    }
    if let Some(w) = writer {
        w.finish()?;
    }
    let summary = summarize(&rows, 0);
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_summary(&summary, &cl);
    }
    Ok(())
}

fn print_summary(s: &Summary, cl: &ClosedLoop) {
    let opt = |v: Option<u64>| v.map_or("never".to_string(), |k| format!("frame {k}"));
    println!("frames processed          {}", s.frames);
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
        cl.acq.phase()
    {
        println!("reason                    {why}");
    }
    println!("frames dropped            {}", s.frames_dropped);
}
