//! The stage server: the simulated fiber stage as its own process, speaking
//! the JSON-lines protocol of [`super::protocol`].
//!
//! One client is served at a time; the next one is accepted when it
//! disconnects (the stage has one controller). Safety lives here as well as
//! in the client: move targets outside the travel range are refused, the
//! stage model never leaves it, a command watchdog stops the stage when no
//! line has arrived for the watchdog time, and the stage stops when its
//! client goes away. Malformed, oversized, truncated and unknown lines get
//! an error reply and the connection goes on; nothing a client sends can
//! panic the server.

use super::protocol::{ErrorKind, LineRead, MAX_LINE, PROTOCOL, Reply, Request, read_line_bounded};
use super::stage::guard_velocity;
use crate::core::frame::Point;
use crate::core::sim::stage::{StageModel, StageParams, clip_norm};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::io::{AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinHandle;

/// Which clock moves the simulated stage.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Clock {
    /// Real time: the stage moves between requests like a real one.
    #[default]
    Wall,
    /// The client's frame times (`t` of `position`): reproducible runs
    /// whatever the speed of the machine.
    Client,
}

/// How the server runs.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerConfig {
    pub stage: StageParams,
    /// Where the science fiber starts (a restarted server is given the
    /// position the stage was left at: the hardware does not move when its
    /// controller restarts).
    pub start: Point,
    pub clock: Clock,
    /// Stop the stage when no line arrived for this long.
    pub watchdog: Duration,
    /// Longest accepted line, bytes.
    pub max_line: usize,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            stage: StageParams::default(),
            start: Point::new(110.0, 140.0),
            clock: Clock::Wall,
            watchdog: Duration::from_millis(250),
            max_line: MAX_LINE,
        }
    }
}

/// The stage as the server drives it: the shared [`StageModel`] plus an
/// optional move target and its own time. Plain and synchronous, so the
/// property tests drive it directly.
#[derive(Clone, Debug)]
pub struct ServerStage {
    model: StageModel,
    goal: Option<Point>,
    t: f64,
    watchdog_s: f64,
    watchdog_tripped: bool,
    clients: u64,
}

impl ServerStage {
    pub fn new(params: StageParams, start: Point, watchdog_s: f64) -> Self {
        Self {
            model: StageModel::new(params, start),
            goal: None,
            t: 0.0,
            watchdog_s,
            watchdog_tripped: false,
            clients: 0,
        }
    }

    pub fn position(&self) -> Point {
        self.model.position()
    }

    pub fn velocity(&self) -> Point {
        self.model.velocity()
    }

    pub fn time(&self) -> f64 {
        self.t
    }

    pub fn params(&self) -> &StageParams {
        &self.model.params
    }

    pub fn watchdog_tripped(&self) -> bool {
        self.watchdog_tripped
    }

    /// Whether anything is commanded (a velocity or a move).
    pub fn moving(&self) -> bool {
        self.goal.is_some() || self.model.command() != Point::default()
    }

    /// Move the model on to time `t` (earlier times are ignored).
    pub fn advance_to(&mut self, t: f64) {
        let dt = t - self.t;
        if !(dt > 0.0 && dt.is_finite()) {
            return;
        }
        if let Some(goal) = self.goal {
            let d = goal - self.model.position();
            if d.x.hypot(d.y) < 1e-9 {
                self.goal = None;
                self.model.set_velocity(Point::default());
            } else {
                self.model
                    .set_velocity(clip_norm(d * (1.0 / dt), self.model.params.max_speed));
            }
        }
        self.model.step(dt);
        self.t = t;
    }

    /// Stop now.
    pub fn stop(&mut self) {
        self.goal = None;
        self.model.stop();
    }

    /// The watchdog fired: stop and remember why.
    pub fn trip_watchdog(&mut self) {
        self.stop();
        self.watchdog_tripped = true;
    }

    /// A new client connected.
    pub fn client_connected(&mut self) {
        self.clients += 1;
    }

    /// Answer one request. `clock_t` is the wall time when the server runs
    /// on the wall clock (None on the client clock).
    pub fn handle(&mut self, req: &Request, clock_t: Option<f64>) -> Reply {
        if let Some(t) = clock_t {
            self.advance_to(t);
        }
        let p = self.model.position();
        match req {
            Request::Hello { .. } => {
                let s = &self.model.params;
                Reply::Hello {
                    server: "smfcouple-stage".into(),
                    protocol: PROTOCOL,
                    travel_min: s.travel_min,
                    travel_max: s.travel_max,
                    max_speed: s.max_speed,
                    x: p.x,
                    y: p.y,
                }
            }
            Request::Velocity { vx, vy } => {
                self.goal = None;
                let v = guard_velocity(p, Point::new(*vx, *vy), &self.model.params, 0.0);
                self.model.set_velocity(v);
                self.watchdog_tripped = false;
                let v = self.model.command();
                Reply::Velocity { vx: v.x, vy: v.y }
            }
            Request::Move { x, y } => {
                let g = Point::new(*x, *y);
                if !self.model.within_travel(g) {
                    let s = &self.model.params;
                    return Reply::error(
                        ErrorKind::OutOfTravel,
                        format!(
                            "move target ({x}, {y}) is outside the travel range [{}, {}] on each axis",
                            s.travel_min, s.travel_max
                        ),
                    );
                }
                self.goal = Some(g);
                self.watchdog_tripped = false;
                Reply::Moving { x: g.x, y: g.y }
            }
            Request::Stop {} => {
                self.stop();
                Reply::Stopped { x: p.x, y: p.y }
            }
            Request::Position { t } => {
                if clock_t.is_none()
                    && let Some(t) = t
                {
                    self.advance_to(*t);
                }
                let (p, v) = (self.model.position(), self.model.velocity());
                Reply::Position {
                    x: p.x,
                    y: p.y,
                    vx: v.x,
                    vy: v.y,
                    t: self.t,
                }
            }
            Request::Status {} => {
                let v = self.model.velocity();
                Reply::Status {
                    x: p.x,
                    y: p.y,
                    vx: v.x,
                    vy: v.y,
                    t: self.t,
                    watchdog_s: self.watchdog_s,
                    watchdog_tripped: self.watchdog_tripped,
                    clients: self.clients,
                }
            }
            Request::Heartbeat {} => Reply::Heartbeat,
        }
    }
}

struct Shared {
    cfg: ServerConfig,
    stage: Mutex<ServerStage>,
    last_heard: Mutex<Instant>,
    frozen: AtomicBool,
    connected: AtomicBool,
    epoch: Instant,
    lines: AtomicU64,
}

impl Shared {
    fn stage(&self) -> MutexGuard<'_, ServerStage> {
        // A poisoned lock only means a panic elsewhere; the stage state is
        // still the last consistent one.
        self.stage.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn wall_t(&self) -> Option<f64> {
        (self.cfg.clock == Clock::Wall).then(|| self.epoch.elapsed().as_secs_f64())
    }

    fn heard(&self) {
        *self.last_heard.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
    }

    fn silent_for(&self) -> Duration {
        self.last_heard
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .elapsed()
    }
}

/// A running server (in this process: the CLI's `stage-server` and the
/// tests use the same code).
pub struct ServerHandle {
    addr: SocketAddr,
    shared: Arc<Shared>,
    task: JoinHandle<()>,
}

impl ServerHandle {
    /// Bind `addr` and serve in the background.
    pub async fn bind(addr: &str, cfg: ServerConfig) -> std::io::Result<ServerHandle> {
        let listener = TcpListener::bind(addr).await?;
        Ok(Self::serve(listener, cfg))
    }

    /// Serve on an already bound listener.
    pub fn serve(listener: TcpListener, cfg: ServerConfig) -> ServerHandle {
        let addr = listener
            .local_addr()
            .unwrap_or_else(|_| SocketAddr::from(([127, 0, 0, 1], 0)));
        let shared = Arc::new(Shared {
            stage: Mutex::new(ServerStage::new(
                cfg.stage.clone(),
                cfg.start,
                cfg.watchdog.as_secs_f64(),
            )),
            cfg,
            last_heard: Mutex::new(Instant::now()),
            frozen: AtomicBool::new(false),
            connected: AtomicBool::new(false),
            epoch: Instant::now(),
            lines: AtomicU64::new(0),
        });
        let s = shared.clone();
        let task = tokio::spawn(async move {
            tokio::select! {
                _ = accept_loop(listener, s.clone()) => {}
                _ = watchdog_loop(s) => {}
            }
        });
        ServerHandle { addr, shared, task }
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The stage's current position.
    pub fn position(&self) -> Point {
        self.shared.stage().position()
    }

    /// A copy of the stage state.
    pub fn stage(&self) -> ServerStage {
        self.shared.stage().clone()
    }

    /// Lines received so far, over all clients.
    pub fn lines(&self) -> u64 {
        self.shared.lines.load(Ordering::Relaxed)
    }

    /// Stop answering (the socket stays open) or start again: a hung
    /// controller, for the tests and for drills.
    pub fn set_frozen(&self, frozen: bool) {
        self.shared.frozen.store(frozen, Ordering::SeqCst);
    }

    /// Kill the server at once (its connection is dropped); returns where
    /// the stage was left.
    pub async fn kill(self) -> Point {
        self.task.abort();
        let _ = self.task.await;
        self.shared.stage().position()
    }

    /// Wait until the server ends (it only ends when killed or on a fatal
    /// listener error).
    pub async fn wait(self) {
        let _ = self.task.await;
    }
}

async fn accept_loop(listener: TcpListener, s: Arc<Shared>) {
    loop {
        let sock = match listener.accept().await {
            Ok((sock, _)) => sock,
            Err(e) => {
                tracing::warn!("stage server: accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(10)).await;
                continue;
            }
        };
        let _ = sock.set_nodelay(true);
        s.heard();
        s.stage().client_connected();
        s.connected.store(true, Ordering::SeqCst);
        if let Err(e) = serve_conn(sock, &s).await {
            tracing::info!("stage server: client connection ended: {e}");
        }
        s.connected.store(false, Ordering::SeqCst);
        // No controller, no motion.
        s.stage().stop();
    }
}

async fn wait_unfrozen(s: &Shared) {
    while s.frozen.load(Ordering::SeqCst) {
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

async fn serve_conn(sock: TcpStream, s: &Shared) -> std::io::Result<()> {
    let (rd, mut wr) = sock.into_split();
    let mut rd = BufReader::new(rd);
    let mut buf = Vec::with_capacity(256);
    loop {
        wait_unfrozen(s).await;
        let read = read_line_bounded(&mut rd, &mut buf, s.cfg.max_line).await?;
        wait_unfrozen(s).await;
        s.lines.fetch_add(1, Ordering::Relaxed);
        s.heard();
        let reply = match read {
            LineRead::Eof => return Ok(()),
            LineRead::Line => match Request::parse(&buf) {
                Ok(req) => s.stage().handle(&req, s.wall_t()),
                Err(r) => r,
            },
            LineRead::TooLong => Reply::error(
                ErrorKind::TooLong,
                format!("line longer than {} bytes skipped", s.cfg.max_line),
            ),
            LineRead::Truncated => Reply::error(
                ErrorKind::Malformed,
                format!(
                    "line cut short by the end of the connection after {} bytes",
                    buf.len()
                ),
            ),
        };
        wr.write_all(reply.to_line().as_bytes()).await?;
        if read == LineRead::Truncated {
            return Ok(());
        }
    }
}

async fn watchdog_loop(s: Arc<Shared>) {
    let period = (s.cfg.watchdog / 4).max(Duration::from_millis(1));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let mut st = s.stage();
        if let Some(t) = s.wall_t() {
            st.advance_to(t);
        }
        let silent = s.silent_for() > s.cfg.watchdog;
        if st.moving() && (silent || !s.connected.load(Ordering::SeqCst)) {
            st.trip_watchdog();
            tracing::warn!(
                "stage server: no command for {:?}: stage stopped",
                s.cfg.watchdog
            );
        }
    }
}
