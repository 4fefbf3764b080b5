//! `stage-server`: the simulated fiber stage as its own process, serving
//! the JSON-lines stage protocol (see `runtime::protocol`) on loopback
//! unless told otherwise. With `--state FILE` the stage keeps its position
//! across restarts of the server; on exit (Ctrl-C, SIGTERM) the stage is
//! stopped, the state written and the position reported on stderr.

use crate::core::frame::Point;
use crate::core::sim::scene::Scene;
use crate::runtime::server::{Clock, ServerConfig, ServerHandle};
use crate::runtime::state_file;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Args, Debug)]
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
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .with_max_level(tracing::Level::INFO)
        .try_init();
    let scene = Scene::load(&a.scene)?;
    let mut start = a.start.unwrap_or(scene.fiber_start);
    if let Some(path) = &a.state
        && let Some(saved) = state_file::load(path, &scene.stage)?
    {
        start = saved.position();
        eprintln!(
            "stage server: state {}: stage at ({}, {})",
            path.display(),
            start.x,
            start.y
        );
    }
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
        let mut server = ServerHandle::bind(&a.listen.to_string(), cfg)
            .await
            .map_err(|e| anyhow::anyhow!("--listen {}: cannot bind: {e}", a.listen))?;
        println!("stage server listening on {}", server.addr());
        use std::io::Write;
        let _ = std::io::stdout().flush();
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        tokio::select! {
            _ = server.wait() => {}
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        let p = server.shutdown().await;
        eprintln!("stage server: stopped; stage left at ({}, {})", p.x, p.y);
        Ok(())
    })
}
