//! The stage server: the simulated fiber stage as its own process, speaking
//! the JSON-lines protocol of [`super::protocol`].
//!
//! Every connection is served by its own task; one of them controls the
//! stage (the first whose `hello` was answered), the others are told
//! `busy` and may only read. Nothing a client does can hold another up for
//! longer than the heartbeat timeout (`watchdog`): a connection without a
//! complete line for that long is closed (the controller's stage stopped
//! first), as is one that does not read its replies; a line over
//! `max_line` is refused and the connection closed without reading on; at
//! most `max_conns` connections are open, a new one closing the oldest
//! idle one.
//!
//! Safety lives here as well as in the client: move targets outside the
//! travel range are refused, the stage model never leaves it, the watchdog
//! stops the stage when the controller falls silent — integrating motion
//! only up to its last line plus the timeout, so a server that notices
//! late (frozen, starved of the CPU) never applies older motion — and the
//! stage stops when its controller goes away. Client frame times are
//! checked. Nothing a client sends can panic the server.
//!
//! [`ServerStage`] is the plain core, with every time passed in; the
//! network part around it only reads the clock.
//!
//! What happens is logged with `tracing`, one line per event naming the
//! peer: connections and disconnects, hellos and who controls the stage
//! (info), refused requests and watchdog stops with the stage's position
//! (warn); each request at debug, each reply and state-file write at trace.

use super::protocol::{ErrorKind, LineRead, PROTOCOL, Reply, Request, read_line_bounded};
use super::stage::guard_velocity;
use super::state_file::{self, SavedStage};
use smfcouple_core::frame::Point;
use smfcouple_core::sim::stage::{StageModel, StageParams, clip_norm};
use std::collections::VecDeque;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::io::{AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Notify;
use tokio::task::{JoinHandle, JoinSet};

/// Longest request line the server reads by default, bytes: requests are
/// well under 200.
pub const MAX_REQUEST_LINE: usize = 4096;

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
    /// The heartbeat timeout: the watchdog stops the stage when the
    /// controller sent no line for this long, and any connection without a
    /// complete line for this long is closed.
    pub watchdog: Duration,
    /// Longest accepted line, bytes (a longer one closes the connection).
    pub max_line: usize,
    /// Connections open at once; a new one beyond it closes the oldest
    /// idle one.
    pub max_conns: usize,
    /// Largest step between two frame times of one client (client clock),
    /// seconds.
    pub max_client_step: f64,
    /// Keep the stage state here (see [`super::state_file`]).
    pub state: Option<PathBuf>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            stage: StageParams::default(),
            start: Point::new(110.0, 140.0),
            clock: Clock::Wall,
            watchdog: Duration::from_millis(250),
            max_line: MAX_REQUEST_LINE,
            max_conns: 16,
            max_client_step: 1.0,
            state: None,
        }
    }
}

/// Largest frame time accepted from a client, seconds (in magnitude): far
/// beyond any run, small enough that a frame period still adds up.
pub const MAX_CLIENT_TIME: f64 = 1e9;

/// The stage as the server drives it: the shared [`StageModel`] plus an
/// optional move target, its own time and the watchdog. Plain and
/// synchronous, with every time given explicitly (`now`: seconds of the
/// server's clock), so tests drive it as the server would, frozen
/// stretches included, without sleeping.
#[derive(Clone, Debug)]
pub struct ServerStage {
    model: StageModel,
    goal: Option<Point>,
    t: f64,
    clock: Clock,
    watchdog_s: f64,
    watchdog_tripped: bool,
    /// Server time of the controller's last line.
    last_heard: f64,
    /// The controller's last frame time (client clock), `None` at the start
    /// of a session.
    client_t: Option<f64>,
    max_step: f64,
    clients: u64,
}

impl ServerStage {
    /// A stage on the client clock (see [`ServerStage::with_clock`]).
    pub fn new(params: StageParams, start: Point, watchdog_s: f64) -> Self {
        Self {
            model: StageModel::new(params, start),
            goal: None,
            t: 0.0,
            clock: Clock::Client,
            watchdog_s,
            watchdog_tripped: false,
            last_heard: 0.0,
            client_t: None,
            max_step: 1.0,
            clients: 0,
        }
    }

    pub fn with_clock(mut self, clock: Clock) -> Self {
        self.clock = clock;
        self
    }

    /// Largest step between two frame times of one client, seconds.
    pub fn with_max_step(mut self, max_step: f64) -> Self {
        self.max_step = max_step;
        self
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

    /// A new controller took the stage at `now`: the stage is stopped, its
    /// frame times start afresh.
    pub fn begin_session(&mut self, now: f64) {
        self.stop();
        self.client_t = None;
        self.last_heard = now;
    }

    /// The controller's line arrived at `now`.
    pub fn heard(&mut self, now: f64) {
        self.last_heard = now;
    }

    /// Seconds since the controller's last line.
    pub fn silent_for(&self, now: f64) -> f64 {
        now - self.last_heard
    }

    /// Bring the stage up to `now` and apply the watchdog; returns whether
    /// it fired now. On the wall clock motion is integrated at most up to
    /// the last line plus the watchdog time: a server that notices late (it
    /// was frozen, or starved of the CPU) never applies motion older than
    /// that.
    pub fn tick(&mut self, now: f64) -> bool {
        let deadline = self.last_heard + self.watchdog_s;
        let silent = now > deadline;
        if self.clock == Clock::Wall {
            self.advance_to(if silent { deadline } else { now });
        }
        let fire = silent && self.moving();
        if fire {
            self.trip_watchdog();
        }
        if self.clock == Clock::Wall {
            // Stopped: the rest of the time passes without motion.
            self.advance_to(now);
        }
        fire
    }

    /// One line of the controller at server time `now`: the watchdog
    /// first (a line after a silence longer than the watchdog time finds
    /// the stage stopped, and is refused), then the request.
    pub fn line(&mut self, req: &Request, now: f64) -> Reply {
        let fired = self.tick(now);
        if self.silent_for(now) > self.watchdog_s {
            return Reply::error(
                ErrorKind::Timeout,
                format!(
                    "no line for {:.3} s, more than the {} s heartbeat timeout: stage {}, control released",
                    self.silent_for(now),
                    self.watchdog_s,
                    if fired { "stopped" } else { "idle" }
                ),
            );
        }
        self.heard(now);
        let wall = (self.clock == Clock::Wall).then_some(now);
        self.handle(req, wall)
    }

    /// A frame time from the controller (client clock): finite, not going
    /// back, and at most `max_step` after the previous one. The first of a
    /// session re-bases the model's time when it is out of step (a new
    /// client starts fresh; the stage is stopped at the start of a session,
    /// so no motion is skipped or invented).
    fn client_time(&mut self, t: f64) -> Result<(), Reply> {
        let bad = |expected: String| {
            Reply::error(
                ErrorKind::Invalid,
                format!("field 't' is {t}: expected {expected}; stage stopped"),
            )
        };
        let res = if !(t.is_finite() && t.abs() <= MAX_CLIENT_TIME) {
            Err(bad(format!(
                "a frame time in seconds within ±{MAX_CLIENT_TIME:e}"
            )))
        } else {
            match self.client_t {
                Some(t0) if t < t0 => Err(bad(format!(
                    "at least the previous frame time {t0} (frame times of one client never go back)"
                ))),
                Some(t0) if t - t0 > self.max_step => Err(bad(format!(
                    "at most {} s after the previous frame time {t0}",
                    self.max_step
                ))),
                Some(_) => Ok(()),
                None => {
                    if !(t >= self.t && t - self.t <= self.max_step) {
                        self.t = t;
                    }
                    Ok(())
                }
            }
        };
        match res {
            Ok(()) => {
                self.client_t = Some(t);
                Ok(())
            }
            Err(r) => {
                self.stop();
                Err(r)
            }
        }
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
                    if let Err(r) = self.client_time(*t) {
                        return r;
                    }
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

/// The controller: which connection, from where, since when.
#[derive(Clone, Debug)]
struct Controller {
    id: u64,
    peer: SocketAddr,
    since: Instant,
}

/// One open connection, for the cap.
struct Open {
    id: u64,
    peer: SocketAddr,
    /// It has sent a complete line (idle ones are closed first when full).
    spoke: bool,
    kick: Arc<Notify>,
}

struct State {
    stage: ServerStage,
    controller: Option<Controller>,
    open: VecDeque<Open>,
}

/// When the state file was last written and with what.
#[derive(Default)]
struct Saved {
    at: Option<Instant>,
    last: Option<(Point, bool)>,
    failing: bool,
}

struct Shared {
    cfg: ServerConfig,
    state: Mutex<State>,
    saved: Mutex<Saved>,
    frozen: AtomicBool,
    epoch: Instant,
    lines: AtomicU64,
    next_id: AtomicU64,
}

/// Write the state file at most this often while the stage moves, seconds.
const SAVE_PERIOD: Duration = Duration::from_millis(500);

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A poisoned lock only means a panic elsewhere; the stage state is
        // still the last consistent one.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Seconds of the server's clock.
    fn now(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// Release control held by connection `id` (stopping the stage).
    fn release(&self, st: &mut State, id: u64) -> bool {
        if st.controller.as_ref().is_some_and(|c| c.id == id) {
            st.controller = None;
            st.stage.stop();
            true
        } else {
            false
        }
    }

    /// Write the state file when due: on every stop, at most every
    /// [`SAVE_PERIOD`] while moving, and always when `force`d.
    fn persist(&self, force: bool) {
        let Some(path) = self.cfg.state.as_deref() else {
            return;
        };
        let (p, moving, params) = {
            let st = self.lock();
            (
                st.stage.position(),
                st.stage.moving(),
                st.stage.params().clone(),
            )
        };
        let mut sv = self.saved.lock().unwrap_or_else(|e| e.into_inner());
        let due = force
            || match sv.last {
                None => true,
                Some((q, was_moving)) => {
                    if moving {
                        sv.at.is_none_or(|at| at.elapsed() >= SAVE_PERIOD)
                    } else {
                        // Stopped since the last write, or moved since.
                        was_moving || q != p
                    }
                }
            };
        if !due {
            return;
        }
        match state_file::save(path, &SavedStage::new(p, &params)) {
            Ok(()) => {
                tracing::trace!("state file {}: stage at {}", path.display(), show_point(p));
                sv.failing = false;
                sv.last = Some((p, moving));
                sv.at = Some(Instant::now());
            }
            Err(e) => {
                if !sv.failing {
                    tracing::warn!("{e}");
                }
                sv.failing = true;
            }
        }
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
        let stage = ServerStage::new(cfg.stage.clone(), cfg.start, cfg.watchdog.as_secs_f64())
            .with_clock(cfg.clock)
            .with_max_step(cfg.max_client_step);
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                stage,
                controller: None,
                open: VecDeque::new(),
            }),
            cfg,
            saved: Mutex::new(Saved::default()),
            frozen: AtomicBool::new(false),
            epoch: Instant::now(),
            lines: AtomicU64::new(0),
            next_id: AtomicU64::new(1),
        });
        shared.persist(true);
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
        self.shared.lock().stage.position()
    }

    /// A copy of the stage state.
    pub fn stage(&self) -> ServerStage {
        self.shared.lock().stage.clone()
    }

    /// Lines received so far, over all clients.
    pub fn lines(&self) -> u64 {
        self.shared.lines.load(Ordering::Relaxed)
    }

    /// Connections open now.
    pub fn connections(&self) -> usize {
        self.shared.lock().open.len()
    }

    /// Whether a client controls the stage now.
    pub fn controlled(&self) -> bool {
        self.shared.lock().controller.is_some()
    }

    /// Stop answering (the socket stays open) or start again: a hung
    /// controller, for the tests and for drills.
    pub fn set_frozen(&self, frozen: bool) {
        self.shared.frozen.store(frozen, Ordering::SeqCst);
    }

    /// Kill the server at once (its connections are dropped, the state
    /// file is not written); returns where the stage was left.
    pub async fn kill(self) -> Point {
        self.task.abort();
        let _ = self.task.await;
        self.shared.lock().stage.position()
    }

    /// End the server in order: connections dropped, the stage stopped,
    /// the state file written; returns where the stage was left.
    pub async fn shutdown(self) -> Point {
        self.task.abort();
        let _ = self.task.await;
        let p = {
            let mut st = self.shared.lock();
            st.stage.stop();
            st.stage.position()
        };
        self.shared.persist(true);
        p
    }

    /// Wait until the server ends (it only ends when killed or on a fatal
    /// listener error).
    pub async fn wait(&mut self) {
        let _ = (&mut self.task).await;
    }
}

async fn accept_loop(listener: TcpListener, s: Arc<Shared>) {
    // Connection tasks live in the set: ending the server ends them all.
    let mut conns = JoinSet::new();
    loop {
        let (sock, peer) = match listener.accept().await {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!("accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(10)).await;
                continue;
            }
        };
        while conns.try_join_next().is_some() {}
        let _ = sock.set_nodelay(true);
        let id = s.next_id.fetch_add(1, Ordering::Relaxed);
        let kick = Arc::new(Notify::new());
        let (evicted, open) = {
            let mut st = s.lock();
            st.stage.client_connected();
            // Full: the oldest connection that has not spoken goes, else the
            // oldest that does not control the stage.
            let mut evicted = None;
            if st.open.len() >= s.cfg.max_conns.max(1) {
                let ctl = st.controller.as_ref().map(|c| c.id);
                let victim = st
                    .open
                    .iter()
                    .position(|o| !o.spoke && Some(o.id) != ctl)
                    .or_else(|| st.open.iter().position(|o| Some(o.id) != ctl));
                if let Some(o) = victim.and_then(|k| st.open.remove(k)) {
                    o.kick.notify_one();
                    evicted = Some(o.peer);
                }
            }
            st.open.push_back(Open {
                id,
                peer,
                spoke: false,
                kick: kick.clone(),
            });
            (evicted, st.open.len())
        };
        tracing::info!("connection from {peer} ({open} open)");
        if let Some(old) = evicted {
            tracing::warn!(
                "too many connections (at most {}): closing the one from {old}",
                s.cfg.max_conns
            );
        }
        let s2 = s.clone();
        conns.spawn(async move {
            let why = serve_conn(sock, peer, id, &kick, &s2).await;
            let (released, p) = {
                let mut st = s2.lock();
                st.open.retain(|o| o.id != id);
                (s2.release(&mut st, id), st.stage.position())
            };
            if released {
                tracing::info!(
                    "disconnect {peer} (the controller): {why}; stage stopped at {}",
                    show_point(p)
                );
                s2.persist(false);
            } else {
                tracing::info!("disconnect {peer}: {why}");
            }
        });
    }
}

async fn wait_unfrozen(s: &Shared) {
    while s.frozen.load(Ordering::SeqCst) {
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

/// Which requests a connection that does not control the stage may make.
fn read_only(req: &Request, clock: Clock) -> bool {
    match req {
        Request::Status {} | Request::Heartbeat {} => true,
        Request::Position { t } => t.is_none() || clock == Clock::Wall,
        _ => false,
    }
}

/// Answer one complete line of connection `id`; `Err` carries the reply
/// after which the connection is closed.
fn answer(s: &Shared, id: u64, peer: SocketAddr, line: &[u8]) -> Result<Reply, Reply> {
    let now = s.now();
    let mut st = s.lock();
    if let Some(o) = st.open.iter_mut().find(|o| o.id == id) {
        o.spoke = true;
    }
    tracing::debug!("request from {peer}: {}", show_line(line));
    let req = match Request::parse(line) {
        Ok(r) => r,
        Err(r) => {
            warn_refused(peer, "", &r);
            return Ok(r);
        }
    };
    let op = req.op();
    let ctl = st.controller.clone();
    match ctl {
        Some(c) if c.id == id => {
            let silent = st.stage.silent_for(now);
            let r = st.stage.line(&req, now);
            if let Reply::Error {
                kind: ErrorKind::Timeout,
                ..
            } = r
            {
                s.release(&mut st, id);
                warn_watchdog(peer, silent, s.cfg.watchdog, st.stage.position());
                return Err(r);
            }
            warn_refused(peer, " (the controller)", &r);
            Ok(r)
        }
        None if matches!(req, Request::Hello { .. }) => {
            st.stage.begin_session(now);
            st.controller = Some(Controller {
                id,
                peer,
                since: Instant::now(),
            });
            if let Request::Hello { client } = &req {
                tracing::info!(
                    "hello from {peer}: controller (client '{}'), stage at {}",
                    show_text(client),
                    show_point(st.stage.position())
                );
            }
            Ok(st.stage.line(&req, now))
        }
        _ if read_only(&req, s.cfg.clock) => {
            st.stage.tick(now);
            let wall = (s.cfg.clock == Clock::Wall).then_some(now);
            Ok(st.stage.handle(&req, wall))
        }
        Some(c) => {
            let held = c.since.elapsed().as_secs_f64();
            if let Request::Hello { client } = &req {
                tracing::warn!(
                    "hello from {peer} (client '{}'): busy (controller is {}, for {held:.1} s)",
                    show_text(client),
                    c.peer
                );
            } else {
                tracing::warn!(
                    "refused from {peer}: {op}: busy (controller is {}); read-only",
                    c.peer
                );
            }
            Ok(Reply::error(
                ErrorKind::Busy,
                format!(
                    "the stage is controlled by another client ({}, for {held:.1} s); this connection is read-only (status, heartbeat, position)",
                    c.peer
                ),
            ))
        }
        None => {
            tracing::warn!("refused from {peer}: {op} before hello (motion needs control)");
            Ok(Reply::error(
                ErrorKind::NotController,
                "send hello first: only the client that said hello may move the stage",
            ))
        }
    }
}

/// Log a refusal when `r` is one.
fn warn_refused(peer: SocketAddr, who: &str, r: &Reply) {
    if let Reply::Error { kind, detail } = r {
        tracing::warn!("refused from {peer}{who}: {}: {detail}", kind_name(*kind));
    }
}

/// The watchdog took the stage from the silent controller at `peer`.
fn warn_watchdog(peer: SocketAddr, silent: f64, timeout: Duration, p: Point) {
    tracing::warn!(
        "watchdog: no line from controller {peer} for {silent:.2} s (timeout {} s): stage stopped at {}",
        timeout.as_secs_f64(),
        show_point(p)
    );
}

/// A position for the log: `(x, y)` in pixels, to the thousandth.
pub fn show_point(p: Point) -> String {
    let r = |v: f64| (v * 1000.0).round() / 1000.0 + 0.0;
    format!("({}, {})", r(p.x), r(p.y))
}

/// A received line for the log: lossy UTF-8, control characters escaped,
/// at most 200 characters.
fn show_line(line: &[u8]) -> String {
    show_text(&String::from_utf8_lossy(line))
}

/// Client text for the log: control characters escaped, at most 200
/// characters.
fn show_text(text: &str) -> String {
    let mut out = String::new();
    for c in text.chars().take(200) {
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    if text.chars().nth(200).is_some() {
        out.push('…');
    }
    out
}

/// A size for the log: `4 KiB` when a whole number of KiB, else bytes.
fn show_bytes(n: usize) -> String {
    if n >= 1024 && n.is_multiple_of(1024) {
        format!("{} KiB", n / 1024)
    } else {
        format!("{n} bytes")
    }
}

/// The protocol's name of an error kind (as in the reply's `kind`).
fn kind_name(kind: ErrorKind) -> &'static str {
    match kind {
        ErrorKind::Malformed => "malformed",
        ErrorKind::TooLong => "too_long",
        ErrorKind::UnknownOp => "unknown_op",
        ErrorKind::Invalid => "invalid",
        ErrorKind::OutOfTravel => "out_of_travel",
        ErrorKind::Busy => "busy",
        ErrorKind::NotController => "not_controller",
        ErrorKind::Timeout => "timeout",
    }
}

/// Write one reply; a client that does not read it within `timeout` is
/// given up on.
async fn send(
    wr: &mut tokio::net::tcp::OwnedWriteHalf,
    r: Reply,
    timeout: Duration,
) -> Result<std::io::Result<()>, tokio::time::error::Elapsed> {
    tokio::time::timeout(timeout, wr.write_all(r.to_line().as_bytes())).await
}

/// Serve one connection until it ends; returns why it ended.
async fn serve_conn(
    sock: TcpStream,
    peer: SocketAddr,
    id: u64,
    kick: &Notify,
    s: &Shared,
) -> String {
    let (rd, mut wr) = sock.into_split();
    let mut rd = BufReader::with_capacity(4096, rd);
    let mut buf = Vec::with_capacity(256);
    let timeout = s.cfg.watchdog;
    let max = s.cfg.max_line;
    loop {
        wait_unfrozen(s).await;
        let read = tokio::select! {
            biased;
            _ = kick.notified() => {
                // Evicted connections are off the list; a silent controller
                // kicked by the watchdog is still on it.
                let evicted = !s.lock().open.iter().any(|o| o.id == id);
                let (r, why) = if evicted {
                    (
                        Reply::error(ErrorKind::Busy, "too many connections: this idle one is closed"),
                        "closed to make room for a new connection",
                    )
                } else {
                    (
                        Reply::error(
                            ErrorKind::Timeout,
                            format!(
                                "no line within the {} s heartbeat timeout: stage stopped, control released, connection closed",
                                timeout.as_secs_f64()
                            ),
                        ),
                        "silent controller closed by the watchdog",
                    )
                };
                let _ = send(&mut wr, r, timeout).await;
                return why.into();
            }
            r = tokio::time::timeout(timeout, read_line_bounded(&mut rd, &mut buf, max)) => r,
        };
        wait_unfrozen(s).await;
        let read = match read {
            Ok(Ok(r)) => r,
            Ok(Err(e)) => return format!("read error: {e}"),
            Err(_) => {
                let r = Reply::error(
                    ErrorKind::Timeout,
                    format!(
                        "no complete line within the {} s heartbeat timeout: connection closed",
                        timeout.as_secs_f64()
                    ),
                );
                let _ = send(&mut wr, r, timeout).await;
                let was = {
                    let mut st = s.lock();
                    let moving = st.stage.moving();
                    let silent = st.stage.silent_for(s.now());
                    let was = s.release(&mut st, id);
                    if was && moving {
                        st.stage.trip_watchdog();
                    }
                    was.then(|| (silent, st.stage.position()))
                };
                if let Some((silent, p)) = was {
                    warn_watchdog(peer, silent, timeout, p);
                }
                return format!(
                    "no complete line for the {} s heartbeat timeout",
                    timeout.as_secs_f64()
                );
            }
        };
        s.lines.fetch_add(1, Ordering::Relaxed);
        let (reply, close) = match read {
            LineRead::Eof => return "closed by the client".into(),
            LineRead::Line => match answer(s, id, peer, &buf) {
                Ok(r) => (r, false),
                Err(r) => (r, true),
            },
            LineRead::TooLong => {
                tracing::warn!("line over {} from {peer}: closed", show_bytes(max));
                (
                    Reply::error(
                        ErrorKind::TooLong,
                        format!("line longer than {max} bytes: connection closed"),
                    ),
                    true,
                )
            }
            LineRead::Truncated => (
                Reply::error(
                    ErrorKind::Malformed,
                    format!(
                        "line cut short by the end of the connection after {} bytes",
                        buf.len()
                    ),
                ),
                true,
            ),
        };
        tracing::trace!("reply to {peer}: {}", reply.to_line().trim_end());
        let why = match &reply {
            Reply::Error { kind, .. } if close => {
                format!("closed after the error {}", kind_name(*kind))
            }
            _ => String::new(),
        };
        match send(&mut wr, reply, timeout).await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return format!("write error: {e}"),
            Err(_) => return "did not read its replies".into(),
        }
        s.persist(false);
        if close {
            return why;
        }
    }
}

async fn watchdog_loop(s: Arc<Shared>) {
    let period = (s.cfg.watchdog / 4).max(Duration::from_millis(1));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let now = s.now();
        let taken = {
            let mut st = s.lock();
            let silent = st.stage.silent_for(now);
            let fired = st.stage.tick(now);
            let mut taken = None;
            if fired || silent > s.cfg.watchdog.as_secs_f64() {
                // A silent controller loses control: its connection goes.
                if let Some(c) = st.controller.take() {
                    if let Some(o) = st.open.iter().find(|o| o.id == c.id) {
                        o.kick.notify_one();
                    }
                    st.stage.stop();
                    taken = Some((c.peer, silent, st.stage.position()));
                }
            }
            taken
        };
        if let Some((peer, silent, p)) = taken {
            warn_watchdog(peer, silent, s.cfg.watchdog, p);
        }
        s.persist(false);
    }
}
