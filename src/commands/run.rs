//! `run`: the operator interface on the simulator (also what the bare
//! command opens). The operator picks the star and confirms; the rest of
//! the sequence runs by itself.

use crate::core::acquire::AcquireConfig;
use crate::core::sim::simulator::Simulator;
use crate::runtime::{RuntimeConfig, StageLink};
use crate::tui::app::App;
use crate::tui::colormap::ColorDepth;
use crate::tui::driver::operator_script;
use crate::tui::image_view::RenderMode;
use crate::tui::live::Live;
use crate::tui::theme::{Theme, no_color_requested, user_theme_dir};

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    #[arg(long, default_value = "single", help = crate::commands::scene_help())]
    pub scene: String,
    /// Simulator seed: the same seed gives the same frames, bit for bit.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value = "default", help = crate::commands::theme_help())]
    pub theme: String,
    /// Image rendering: half-block (colour) or braille (low bandwidth).
    #[arg(long, value_enum, default_value_t = Render::Halfblock)]
    pub render: Render,
    /// No terminal bell on loss of lock, a safe stop (target lost, stage
    /// link down, camera lost) or a failed run.
    #[arg(long)]
    pub no_bell: bool,
    /// Seconds between frames (default: the scene's frame period; 0 runs
    /// as fast as the machine allows).
    #[arg(long)]
    pub frame_period: Option<f64>,
    #[command(flatten)]
    pub recording: crate::commands::recording::RecordArgs,
    /// Append the event log (UTC times: state changes, alarms, operator
    /// commands; the `l` pane) to this file; with --record, to
    /// DIR/operator.log unless given.
    #[arg(long, value_name = "FILE")]
    pub log: Option<std::path::PathBuf>,
    /// The fiber stage: `tcp://HOST:PORT` for a `stage-server`, or
    /// `indi://HOST:PORT/DEVICE` for an INDI stage device; default the
    /// simulator's own stage. The panel shows the link, and an alarm
    /// when it is down (no motion is commanded until it is back).
    #[arg(long, value_name = "URL")]
    pub stage: Option<String>,
    #[command(flatten)]
    pub camera: crate::commands::camera::CameraArgs,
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
    /// Where `S` saves the screen and the frame (default: the current
    /// directory).
    #[arg(long, value_name = "DIR")]
    pub save_dir: Option<std::path::PathBuf>,
}

impl Default for Args {
    fn default() -> Self {
        Self {
            scene: "single".into(),
            seed: 1,
            theme: "default".into(),
            render: Render::Halfblock,
            no_bell: false,
            frame_period: None,
            recording: Default::default(),
            log: None,
            stage: None,
            camera: Default::default(),
            stage_timeout_ms: 50,
            link_outage_limit: 30.0,
            refs_at_exit: crate::runtime::RefsAtExit::Off,
            save_dir: None,
        }
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Render {
    Halfblock,
    Braille,
}

/// The theme `name` (a name or a TOML file) and the themes the `y` key
/// cycles through, from the user's config directory and NO_COLOR.
pub fn load_themes(name: &str) -> anyhow::Result<(Theme, Vec<Theme>)> {
    let env = |k: &str| std::env::var(k).ok();
    let user_dir = user_theme_dir(env("XDG_CONFIG_HOME").as_deref(), env("HOME").as_deref());
    let no_color = no_color_requested(env("NO_COLOR").as_deref());
    let theme = Theme::load(name, user_dir.as_deref(), no_color)?;
    let themes: Vec<Theme> = if no_color {
        vec![theme.clone()]
    } else {
        Theme::available(user_dir.as_deref())
            .iter()
            .filter_map(|n| Theme::load(n, user_dir.as_deref(), false).ok())
            .collect()
    };
    Ok((theme, themes))
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    // From here on a stop signal ends the run through the interface's loop
    // (stage stopped), not by killing the process.
    crate::tui::terminal::catch_stop_signals();
    let (theme, themes) = load_themes(&a.theme)?;
    let scene = crate::io::scene::load(&a.scene)?;
    let period = match a.frame_period {
        None => scene.frame_period,
        Some(p) if p.is_finite() && p >= 0.0 => p,
        Some(p) => anyhow::bail!("--frame-period is a time in seconds (0 or more), got {p}"),
    };
    let stage = a
        .camera
        .stage_link(a.stage.as_deref(), a.stage_timeout_ms, period.max(1e-3))?;
    let camera = a.camera.camera(period.max(1e-3))?;
    let keys = crate::io::fits::scene_keys(&scene);
    let mut acquire = AcquireConfig::default();
    if let Some(cam) = &camera {
        acquire = crate::commands::headless::replay_config(acquire, &scene, &[]);
        acquire.frame_period = cam.options().exposure.max(1e-3);
    }
    let recorder = a.recording.recorder(keys.clone())?;
    let cfg = RuntimeConfig {
        frames: usize::MAX,
        // A camera keeps its own time.
        paced_hz: (period > 0.0 && camera.is_none()).then(|| 1.0 / period),
        // The in-process plant answers each frame before the next, as the
        // closed loop does; a stage server is a real device: the camera
        // free-runs and commands act when they arrive.
        lockstep: matches!(stage, StageLink::InProcess),
        acquire,
        script: operator_script(),
        stage,
        keep_rows: false,
        keep_timings: false,
        recorder,
        link_outage_limit: a.link_outage_limit,
        refs_at_exit: a.refs_at_exit,
        ..RuntimeConfig::default()
    };
    let mfd = cfg.acquire.mfd;
    let depth = ColorDepth::detect(
        std::env::var("TERM").ok().as_deref(),
        std::env::var("COLORTERM").ok().as_deref(),
    );
    let mode = match a.render {
        Render::Halfblock => RenderMode::HalfBlock,
        Render::Braille => RenderMode::BRAILLE,
    };
    let mut app = App::with_depth(theme, depth, mode);
    app.themes = themes;
    app.mfd = mfd;
    app.bell = !a.no_bell;
    app.scene_keys = keys;
    app.save_dir = a.save_dir.clone();
    let log = a.log.clone().or_else(|| {
        a.recording
            .record
            .as_ref()
            .map(|d| d.join(crate::tui::event_log::RECORDING_LOG))
    });
    if let Some(path) = log {
        app.log = crate::tui::event_log::OperatorLog::to_file(&path).map_err(anyhow::Error::msg)?;
    }
    let source = match camera {
        Some(cam) => crate::runtime::Source::Indi(Box::new(cam)),
        None => crate::runtime::Source::Simulator(Box::new(Simulator::new(scene, a.seed)?)),
    };
    let live = Live::start_source(source, cfg)?;
    let result = crate::tui::terminal::run(app, &live.link);
    // The run ends either way: the stage stops, the recording is closed
    // (its event log ends with the reason).
    let why = match &result {
        Ok(ended) => ended.reason(),
        Err(e) => Some(format!("the interface failed: {e}")),
    };
    let finished = live.finish(why.as_deref());
    result?;
    finished?;
    match why {
        None => Ok(()),
        Some(why) => anyhow::bail!(why),
    }
}
