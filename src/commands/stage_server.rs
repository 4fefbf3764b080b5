//! `stage-server`: the simulated fiber stage as its own process, serving
//! the JSON-lines stage protocol (see `runtime::protocol`) on loopback
//! unless told otherwise.

use crate::core::frame::Point;
use crate::core::sim::scene::Scene;
use crate::runtime::server::{Clock, ServerConfig, ServerHandle};
use std::net::SocketAddr;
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
    /// Stop the stage when no line arrived for this many milliseconds.
    #[arg(long, default_value_t = 250)]
    pub watchdog_ms: u64,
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
    let scene = Scene::load(&a.scene)?;
    let cfg = ServerConfig {
        stage: scene.stage.clone(),
        start: a.start.unwrap_or(scene.fiber_start),
        clock: a.clock,
        watchdog: Duration::from_millis(a.watchdog_ms),
        ..ServerConfig::default()
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    rt.block_on(async {
        let server = ServerHandle::bind(&a.listen.to_string(), cfg)
            .await
            .map_err(|e| anyhow::anyhow!("--listen {}: cannot bind: {e}", a.listen))?;
        println!("stage server listening on {}", server.addr());
        use std::io::Write;
        let _ = std::io::stdout().flush();
        tokio::select! {
            _ = server.wait() => {}
            _ = tokio::signal::ctrl_c() => {}
        }
        Ok(())
    })
}
