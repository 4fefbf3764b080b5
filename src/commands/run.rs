//! `run`: the operator interface on the simulator (also what the bare
//! command opens). The operator picks the star and confirms; the rest of
//! the sequence runs by itself.

use crate::core::acquire::AcquireConfig;
use crate::core::sim::scene::Scene;
use crate::tui::app::App;
use crate::tui::colormap::truecolor_from_colorterm;
use crate::tui::driver::{Driver, Link, interactive_loop};
use crate::tui::image_view::RenderMode;
use crate::tui::theme::{Theme, no_color_requested, user_theme_dir};
use std::time::Duration;

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// A preset (single, binary, crossing) or a scene TOML file.
    #[arg(long, default_value = "single")]
    pub scene: String,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// A theme name (default, high-contrast, colorblind, monochrome, or a
    /// user theme) or a theme TOML file. NO_COLOR selects monochrome.
    #[arg(long, default_value = "default")]
    pub theme: String,
    /// Image rendering: half-block (colour) or braille (low bandwidth).
    #[arg(long, value_enum, default_value_t = Render::Halfblock)]
    pub render: Render,
    /// Seconds between frames (default: the scene's frame period; 0 runs
    /// as fast as the machine allows).
    #[arg(long)]
    pub frame_period: Option<f64>,
    /// Record every frame (float32 FITS with keys and the stars' fields)
    /// and the telemetry CSV here.
    #[arg(long, value_name = "DIR")]
    pub record: Option<std::path::PathBuf>,
}

impl Default for Args {
    fn default() -> Self {
        Self {
            scene: "single".into(),
            seed: 1,
            theme: "default".into(),
            render: Render::Halfblock,
            frame_period: None,
            record: None,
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
    let (theme, themes) = load_themes(&a.theme)?;
    let scene = Scene::load(&a.scene)?;
    let period = match a.frame_period {
        None => scene.frame_period,
        Some(p) if p.is_finite() && p >= 0.0 => p,
        Some(p) => anyhow::bail!("--frame-period is a time in seconds (0 or more), got {p}"),
    };
    let cl = interactive_loop(scene, a.seed, AcquireConfig::default())?;
    let mfd = cl.acq.config().mfd;
    let truecolor = truecolor_from_colorterm(std::env::var("COLORTERM").ok().as_deref());
    let mode = match a.render {
        Render::Halfblock => RenderMode::HalfBlock,
        Render::Braille => RenderMode::BRAILLE,
    };
    let mut app = App::new(theme, truecolor, mode);
    app.themes = themes;
    app.mfd = mfd;
    let keys = crate::commands::simulate::scene_keys(cl.sim.scene());
    let mut driver = Driver::spawn(cl, Duration::from_secs_f64(period));
    let result = match &a.record {
        None => crate::tui::terminal::run(app, &driver.link),
        Some(dir) => {
            let opts = crate::io::fits::WriteOptions {
                extra_keys: keys,
                ..Default::default()
            };
            let rec = crate::io::record::Recorder::create(dir, opts)?;
            let (link, relay) = recording_relay(&mut driver.link, rec);
            let r = crate::tui::terminal::run(app, &link);
            drop(link);
            driver.stop();
            if let Ok(Err(e)) = relay.join() {
                eprintln!("smfcouple: recording stopped: {e}");
            }
            r
        }
    };
    driver.stop();
    Ok(result?)
}

/// A thread between the frame source and the interface that records every
/// update it passes on (frames the source dropped for a slow display are
/// not recorded: they are counted in the panel).
fn recording_relay(
    source: &mut Link,
    mut rec: crate::io::record::Recorder,
) -> (
    Link,
    std::thread::JoinHandle<Result<(), crate::io::record::RecordError>>,
) {
    let (tx, rx) = std::sync::mpsc::sync_channel(Driver::QUEUE);
    let (_, idle) = std::sync::mpsc::sync_channel(0);
    let updates = std::mem::replace(&mut source.updates, idle);
    let relay = std::thread::spawn(move || {
        for u in updates {
            rec.record(&u.frame, &u.telemetry)?;
            match tx.try_send(u) {
                Ok(()) | Err(std::sync::mpsc::TrySendError::Full(_)) => {}
                Err(std::sync::mpsc::TrySendError::Disconnected(_)) => break,
            }
        }
        rec.finish()
    });
    let link = Link {
        updates: rx,
        control: source.control.clone(),
    };
    (link, relay)
}
