//! `replay PATH [--watch]`: the operator interface over recorded frames (a
//! FITS file, a cube, a multi-extension file, a directory or a glob), or
//! following a directory a camera writes into. The acquisition sequence
//! runs on the frames; what it would command is shown, not sent.

use crate::commands::headless::{build_replay, replay_config};
use crate::core::acquire::{AcquireConfig, AutoSelect};
use crate::core::closed_loop::Script;
use crate::core::replay::ReplayLoop;
use crate::io::archive::Archive;
use crate::io::watch::Watcher;
use crate::tui::app::App;
use crate::tui::colormap::ColorDepth;
use crate::tui::image_view::RenderMode;
use crate::tui::replay::{ReplayDriver, ReplayInfo, Source};

use std::time::Duration;

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// A FITS file, cube or multi-extension file, a directory of them or a
    /// glob (quote it; `*`, `?`, `[0-4]`, `[!a]`, `{a,b}` in the file
    /// name); with --watch, the directory to follow.
    pub path: String,
    /// Follow the directory: frames are taken as the camera completes them.
    /// Playing follows the newest: when the replay falls behind the camera
    /// it jumps to the newest frame and counts the frames it skipped.
    #[arg(long)]
    pub watch: bool,
    /// With --watch, take every frame however far behind the camera (no
    /// skipping).
    #[arg(long, requires = "watch")]
    pub all: bool,
    /// Configuration for what the recording's keys do not say (frame
    /// period, stage speed): a preset or a scene TOML file.
    #[arg(long, default_value = "single")]
    pub scene: String,
    /// Select the brightest candidate at this frame (as `headless` does);
    /// never with --interactive.
    #[arg(long, default_value_t = 10)]
    pub select_at: u64,
    /// Confirm the target at this frame.
    #[arg(long, default_value_t = 30)]
    pub confirm_at: u64,
    /// No scripted operator: select and confirm from the keyboard.
    #[arg(long)]
    pub interactive: bool,
    /// Start paused on the first frame.
    #[arg(long)]
    pub paused: bool,
    #[arg(long, default_value = "default", help = crate::commands::theme_help())]
    pub theme: String,
    /// Image rendering: half-block (colour) or braille (low bandwidth).
    #[arg(long, value_enum, default_value_t = crate::commands::run::Render::Halfblock)]
    pub render: crate::commands::run::Render,
    /// No terminal bell when the replayed sequence loses lock, stops safe
    /// or fails.
    #[arg(long)]
    pub no_bell: bool,
    /// Append the event log (UTC times: state changes, alarms, operator
    /// commands; the `l` pane) to this file.
    #[arg(long, value_name = "FILE")]
    pub log: Option<std::path::PathBuf>,
    /// Where `S` saves the screen and the frame (default: the current
    /// directory).
    #[arg(long, value_name = "DIR")]
    pub save_dir: Option<std::path::PathBuf>,
}

/// The scripted operator of a replay.
pub fn script(a: &Args) -> Script {
    if a.interactive {
        Script {
            select_at: u64::MAX,
            select: AutoSelect::Brightest,
            confirm_at: u64::MAX,
        }
    } else {
        Script {
            select_at: a.select_at,
            select: AutoSelect::Brightest,
            confirm_at: a.confirm_at,
        }
    }
}

/// The source and loop a replay runs, and the problems met opening it.
pub fn open_source(a: &Args) -> anyhow::Result<(Source, ReplayLoop, Vec<String>)> {
    let scene = crate::io::scene::load(&a.scene)?;
    if a.watch {
        let watcher = Watcher::new(&a.path)?;
        let rl = ReplayLoop::new(
            replay_config(AcquireConfig::default(), &scene, &[]),
            script(a),
        )?;
        let source = Source::Watch {
            watcher,
            frames: Vec::new(),
            follow: !a.all,
        };
        return Ok((source, rl, Vec::new()));
    }
    let archive = Archive::open(&a.path)?;
    let problems = archive.problems().to_vec();
    let rl = build_replay(&archive, &scene, AcquireConfig::default(), script(a))?;
    Ok((Source::Archive(archive), rl, problems))
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    crate::tui::terminal::catch_stop_signals();
    let (theme, themes) = crate::commands::run::load_themes(&a.theme)?;
    let (source, rl, problems) = open_source(a)?;
    let period = crate::tui::replay::frame_gap(rl.acq.config().frame_period)
        .unwrap_or(Duration::from_millis(50));
    let mfd = rl.acq.config().mfd;
    let depth = ColorDepth::detect(
        std::env::var("TERM").ok().as_deref(),
        std::env::var("COLORTERM").ok().as_deref(),
    );
    let mode = match a.render {
        crate::commands::run::Render::Halfblock => RenderMode::HalfBlock,
        crate::commands::run::Render::Braille => RenderMode::BRAILLE,
    };
    let mut app = App::with_depth(theme, depth, mode);
    app.themes = themes;
    app.mfd = mfd;
    app.paused = a.paused;
    app.bell = !a.no_bell;
    app.save_dir = a.save_dir.clone();
    // The first file's scene keys, as the replay's configuration reads
    // them: a saved frame carries them, the panel takes the sampling.
    if let Source::Archive(archive) = &source {
        app.scene_keys = archive
            .entries()
            .first()
            .and_then(|e| crate::io::fits::read_frame_keys(&e.file).ok())
            .unwrap_or_default();
    }
    if let Some(path) = &a.log {
        app.log = crate::tui::event_log::OperatorLog::to_file(path).map_err(anyhow::Error::msg)?;
    }
    // Replay keys from the start, before the first frame arrives.
    app.replay = Some(ReplayInfo {
        position: 0,
        len: source.len(),
        speed: 1.0,
        playing: !a.paused,
        watching: a.watch,
        would_send: Vec::new(),
        seeking: None,
        following: a.watch && !a.all,
        skipped: 0,
    });
    if source.is_empty() && !a.watch {
        for p in &problems {
            crate::noteln!("smfcouple: {p}");
        }
        anyhow::bail!("{}: no frame to replay", a.path);
    }
    let mut driver = ReplayDriver::spawn(source, rl, period, !a.paused, problems);
    let result = crate::tui::terminal::run(app, &driver.link);
    driver.stop();
    match result?.reason() {
        None => Ok(()),
        Some(why) => anyhow::bail!(why),
    }
}
