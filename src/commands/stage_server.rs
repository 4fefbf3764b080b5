//! `stage-server`: the simulated fiber stage as its own process, serving
//! the JSON-lines stage protocol (see `runtime::protocol`) on loopback
//! unless told otherwise. With `--state FILE` the stage keeps its position
//! across restarts of the server; on exit (Ctrl-C, SIGTERM) the stage is
//! stopped, the state written and the position reported on stderr.
//!
//! What the server does is logged on stderr (connections, hellos,
//! refusals, watchdog stops, disconnects; see `runtime::server`): info by
//! default, `-v` debug (every request), `-vv` trace (every reply); a
//! non-empty `RUST_LOG` overrides the level.

use crate::core::frame::Point;
use crate::runtime::server::{Clock, ServerConfig, ServerHandle, show_point};
use crate::runtime::state_file;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Args, Debug)]
#[command(after_help = "\
Log (stderr, one line per event, with the peer's address): connections, \
hellos and who controls the stage, refused requests, watchdog stops with \
the stage's position, disconnects. On exit (Ctrl-C, SIGTERM) the last line \
says where the stage was left.")]
pub struct Args {
    /// Address to listen on (port 0 picks a free port; the address is
    /// printed on the first line of output).
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub listen: SocketAddr,
    /// Allow a non-loopback listen address.
    #[arg(long)]
    pub allow_remote: bool,
    /// Stage limits and start position from this scene (preset or TOML).
    #[arg(long, default_value = "single")]
    pub scene: String,
    /// Start position X,Y (0-based pixels) instead of the scene's, e.g.
    /// where the stage was left before a restart.
    #[arg(long, value_parser = parse_point)]
    pub start: Option<Point>,
    /// Which clock moves the stage: wall (real time) or client (the frame
    /// times in position requests; reproducible simulated runs).
    #[arg(long, value_enum, default_value_t = Clock::Wall)]
    pub clock: Clock,
    /// Heartbeat timeout, milliseconds: the stage stops when its
    /// controller sent no line for this long, and a connection without a
    /// complete line for this long is closed.
    #[arg(long, default_value_t = 250)]
    pub watchdog_ms: u64,
    /// Keep the stage's position and limits in this file (written
    /// atomically on every stop, every 0.5 s while moving and on exit); a
    /// restarted server starts where the file says, --start aside.
    #[arg(long)]
    pub state: Option<PathBuf>,
    /// Connections open at once (one controls the stage, the others may
    /// read its status); a new one beyond this closes the oldest idle one.
    #[arg(long, default_value_t = 16)]
    pub max_connections: usize,
    /// Client clock: the largest step between two frame times of one
    /// client, seconds.
    #[arg(long, default_value_t = 1.0)]
    pub max_time_step: f64,
    /// More log lines on stderr: -v every request, -vv every reply and
    /// state-file write too. A non-empty RUST_LOG overrides it, as a level
    /// (RUST_LOG=debug) or per module (RUST_LOG=smfcouple_runtime::server=trace).
    #[arg(short, long, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

fn parse_point(s: &str) -> Result<Point, String> {
    let bad = || format!("bad position '{s}': expected X,Y in pixels");
    let (x, y) = s.split_once(',').ok_or_else(bad)?;
    let x: f64 = x.trim().parse().map_err(|_| bad())?;
    let y: f64 = y.trim().parse().map_err(|_| bad())?;
    if x.is_finite() && y.is_finite() {
        Ok(Point::new(x, y))
    } else {
        Err(bad())
    }
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.listen.ip().is_loopback() || a.allow_remote,
        "--listen {}: not a loopback address; add --allow-remote to serve the stage to the network",
        a.listen
    );
    anyhow::ensure!(a.watchdog_ms > 0, "--watchdog-ms must be positive");
    anyhow::ensure!(
        a.max_connections > 0,
        "--max-connections must be at least 1"
    );
    anyhow::ensure!(
        a.max_time_step > 0.0 && a.max_time_step.is_finite(),
        "--max-time-step {}: expected a positive time in seconds",
        a.max_time_step
    );
    init_logging(a.verbose);
    let scene = crate::io::scene::load(&a.scene)?;
    let mut start = a.start.unwrap_or(scene.fiber_start);
    if let Some(path) = &a.state
        && let Some(saved) = state_file::load(path, &scene.stage)?
    {
        start = saved.position();
        tracing::info!(
            "state file {}: stage at {}",
            path.display(),
            show_point(start)
        );
    }
    tracing::info!(
        "stage at {}, travel [{}, {}], {} clock, heartbeat timeout {} s",
        show_point(start),
        scene.stage.travel_min,
        scene.stage.travel_max,
        match a.clock {
            Clock::Wall => "wall",
            Clock::Client => "client",
        },
        a.watchdog_ms as f64 / 1000.0
    );
    let cfg = ServerConfig {
        stage: scene.stage.clone(),
        start,
        clock: a.clock,
        watchdog: Duration::from_millis(a.watchdog_ms),
        max_conns: a.max_connections,
        max_client_step: a.max_time_step,
        state: a.state.clone(),
        ..ServerConfig::default()
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    rt.block_on(async {
        use tokio::signal::unix::{SignalKind, signal};
        // Handlers first: a client told the address may connect, drive the
        // stage and send SIGTERM before this thread runs again, and the exit
        // must still stop the stage and say where it is.
        let mut term = signal(SignalKind::terminate())?;
        let mut int = signal(SignalKind::interrupt())?;
        let mut server = ServerHandle::bind(&a.listen.to_string(), cfg)
            .await
            .map_err(|e| anyhow::anyhow!("--listen {}: cannot bind: {e}", a.listen))?;
        crate::outln!("stage server listening on {}", server.addr());
        tokio::select! {
            _ = server.wait() => {}
            _ = int.recv() => {}
            _ = term.recv() => {}
        }
        let p = server.shutdown().await;
        // Not a log event: the command's result, whatever the log level
        // (and not eprintln!: a closed stderr is no reason to panic here).
        use std::io::Write as _;
        let _ = writeln!(
            std::io::stderr(),
            "stage server: stopped; stage left at {} (start there again with --start {},{})",
            show_point(p),
            round3(p.x),
            round3(p.y)
        );
        Ok(())
    })
}

/// Log on stderr: info, debug with -v, trace with -vv; a non-empty
/// `RUST_LOG` (a level, or `target=level,…`) overrides.
fn init_logging(verbose: u8) {
    use tracing_subscriber::filter::{LevelFilter, Targets};
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let level = match verbose {
        0 => LevelFilter::INFO,
        1 => LevelFilter::DEBUG,
        _ => LevelFilter::TRACE,
    };
    let mut bad = None;
    let filter = match std::env::var("RUST_LOG") {
        Ok(v) if !v.trim().is_empty() => v.parse::<Targets>().unwrap_or_else(|e| {
            bad = Some(format!("RUST_LOG '{v}': {e}; logging at {level}"));
            Targets::new().with_default(level)
        }),
        _ => Targets::new().with_default(level),
    };
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .with_target(false);
    let _ = tracing_subscriber::registry()
        .with(fmt)
        .with(filter)
        .try_init();
    if let Some(why) = bad {
        tracing::warn!("{why}");
    }
}

fn round3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0 + 0.0
}
