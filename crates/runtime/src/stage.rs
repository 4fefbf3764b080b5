//! The `Stage` interface and its implementations: the simulator's own
//! stage in this process, a bare stage model, and a TCP client of
//! `stage-server`; `StageDevice`, what an INDI stage device adds (its
//! position reported unasked, the reference fibers it carries).
//!
//! Travel limits are enforced on both sides of the link: the client clips
//! every velocity so that the stage cannot cross a limit within the guard
//! horizon from its last known position ([`guard_velocity`]), and the
//! server refuses move targets outside the range and never lets its model
//! leave it. The client's requests all have timeouts; a failed request
//! drops the connection (so a late reply can never be mistaken for the next
//! one) and the link counts as down until a reconnect succeeds.

use super::protocol::{ErrorKind, LineRead, MAX_LINE, Reply, Request, read_line_bounded};
use smfcouple_core::frame::Point;
use smfcouple_core::sim::simulator::Simulator;
use smfcouple_core::sim::stage::{StageModel, StageParams, clip_norm};
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncWriteExt, BufReader};
use tokio::net::TcpStream;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};

/// A stage found, on reconnecting, further than this from where it was
/// last known, pixels, has moved while the link was down (the references
/// are then identified again).
pub const RELINK_TOLERANCE_PX: f64 = 1.0;

/// Why a stage request failed.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error("stage link {addr}: cannot connect: {source}")]
    Connect {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("stage link {addr}: no reply to '{op}' within {ms} ms")]
    Timeout { addr: String, op: String, ms: u128 },
    #[error("stage link {addr}: the server closed the connection")]
    Closed { addr: String },
    #[error("stage link {addr}: {source}")]
    Io {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("stage link {addr}: unexpected reply to '{op}': {detail}")]
    Protocol {
        addr: String,
        op: String,
        detail: String,
    },
    #[error("stage link {addr}: '{op}' refused ({kind:?}): {detail}")]
    Refused {
        addr: String,
        op: String,
        kind: ErrorKind,
        detail: String,
    },
    #[error("stage link {addr}: not connected")]
    NotConnected { addr: String },
    #[error("stage address '{0}': expected tcp://HOST:PORT")]
    BadAddress(String),
}

/// A fiber stage the runtime can drive.
///
/// Futures are `Send` so the stage task can run on any runtime worker.
pub trait Stage: Send + 'static {
    /// Whether the stage lives outside the simulator, which must then be
    /// given its position before each frame.
    fn external(&self) -> bool;
    /// (Re)connect; returns the position.
    fn connect(&mut self) -> impl Future<Output = Result<Point, StageError>> + Send;
    /// Command a velocity (pixels per second); returns it as applied.
    fn set_velocity(&mut self, v: Point) -> impl Future<Output = Result<Point, StageError>> + Send;
    /// Stop now.
    fn stop(&mut self) -> impl Future<Output = Result<(), StageError>> + Send;
    /// The science-fiber position at frame time `t`, seconds.
    fn position(&mut self, t: f64) -> impl Future<Output = Result<Point, StageError>> + Send;
    /// Tell the server's watchdog the controller is alive.
    fn heartbeat(&mut self) -> impl Future<Output = Result<(), StageError>> + Send;
}

/// What a stage device on the INDI bus does beyond [`Stage`]: it reports
/// its position unasked and may carry the reference fibers. The defaults
/// are a stage that does neither (the simulator's, a `stage-server`).
pub trait StageDevice {
    /// The position the stage last reported without being asked (an INDI
    /// device's STAGE_POSITION); `None` where it reports only when asked.
    /// It keeps where the stage was known to be current when no frame asks.
    fn reported_position(&self) -> Option<Point> {
        None
    }
    /// Switch the reference fibers where the stage carries them (an INDI
    /// stage device); `false` where it does not (the simulator's are set
    /// with its frames).
    fn set_refs(&mut self, _on: bool) -> impl Future<Output = Result<bool, StageError>> + Send {
        async { Ok(false) }
    }
}

impl StageDevice for InProcessStage {}
impl StageDevice for ModelStage {}
impl StageDevice for TcpStage {}

/// `v` as allowed at position `p`: clipped to the speed limit, and per axis
/// to what keeps `p + v·horizon` within the travel range (with a zero
/// horizon: no component pointing out of the range at or past a limit).
pub fn guard_velocity(p: Point, v: Point, params: &StageParams, horizon: f64) -> Point {
    let v = clip_norm(v, params.max_speed);
    let (lo, hi) = (params.travel_min, params.travel_max);
    let axis = |p: f64, v: f64| {
        if !p.is_finite() {
            return 0.0;
        }
        if horizon > 0.0 && horizon.is_finite() {
            let (vmin, vmax) = (((lo - p) / horizon).min(0.0), ((hi - p) / horizon).max(0.0));
            v.clamp(vmin, vmax)
        } else if (p <= lo && v < 0.0) || (p >= hi && v > 0.0) {
            0.0
        } else {
            v
        }
    };
    Point::new(axis(p.x, v.x), axis(p.y, v.y))
}

/// The simulator's own stage (the in-process plant): commands act on the
/// `StageModel` inside the simulator the source task steps.
pub struct InProcessStage {
    sim: Arc<Mutex<Simulator>>,
}

impl InProcessStage {
    pub fn new(sim: Arc<Mutex<Simulator>>) -> Self {
        Self { sim }
    }

    fn with<T>(&self, f: impl FnOnce(&mut Simulator) -> T) -> T {
        let mut g = self.sim.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut g)
    }
}

impl Stage for InProcessStage {
    fn external(&self) -> bool {
        false
    }

    async fn connect(&mut self) -> Result<Point, StageError> {
        Ok(self.with(|s| s.stage().position()))
    }

    async fn set_velocity(&mut self, v: Point) -> Result<Point, StageError> {
        Ok(self.with(|s| {
            s.stage_mut().set_velocity(v);
            s.stage().command()
        }))
    }

    async fn stop(&mut self) -> Result<(), StageError> {
        self.with(|s| s.stage_mut().stop());
        Ok(())
    }

    async fn position(&mut self, _t: f64) -> Result<Point, StageError> {
        Ok(self.with(|s| s.stage().position()))
    }

    async fn heartbeat(&mut self) -> Result<(), StageError> {
        Ok(())
    }
}

/// A bare in-process `StageModel` (for sources that are not the
/// simulator, e.g. replayed frames): it advances to each frame time asked
/// for with the command it holds.
pub struct ModelStage {
    model: StageModel,
    t: Option<f64>,
}

impl ModelStage {
    pub fn new(model: StageModel) -> Self {
        Self { model, t: None }
    }
}

impl Stage for ModelStage {
    fn external(&self) -> bool {
        false
    }

    async fn connect(&mut self) -> Result<Point, StageError> {
        Ok(self.model.position())
    }

    async fn set_velocity(&mut self, v: Point) -> Result<Point, StageError> {
        self.model.set_velocity(v);
        Ok(self.model.command())
    }

    async fn stop(&mut self) -> Result<(), StageError> {
        self.model.stop();
        Ok(())
    }

    async fn position(&mut self, t: f64) -> Result<Point, StageError> {
        if let Some(t0) = self.t {
            self.model.step(t - t0);
        }
        self.t = Some(t);
        Ok(self.model.position())
    }

    async fn heartbeat(&mut self) -> Result<(), StageError> {
        Ok(())
    }
}

/// Timeouts and periods of the TCP link.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkTimeouts {
    /// Connecting (TCP and the hello exchange).
    pub connect: Duration,
    /// Waiting for any reply.
    pub request: Duration,
    /// Heartbeat period while idle.
    pub heartbeat: Duration,
    /// Wait between reconnection attempts while the link is down.
    pub retry: Duration,
    /// Client-side travel guard horizon, seconds: a velocity may not take
    /// the stage past a limit within this time.
    pub guard_horizon: f64,
}

impl Default for LinkTimeouts {
    fn default() -> Self {
        // Request 50 ms + heartbeat 20 ms: a silent server is noticed within
        // 70 ms of its last reply, inside the 100 ms the loop allows.
        Self {
            connect: Duration::from_millis(200),
            request: Duration::from_millis(50),
            heartbeat: Duration::from_millis(20),
            retry: Duration::from_millis(100),
            guard_horizon: 0.1,
        }
    }
}

struct Conn {
    rd: BufReader<OwnedReadHalf>,
    wr: OwnedWriteHalf,
}

/// A client of `stage-server`.
pub struct TcpStage {
    addr: String,
    timeouts: LinkTimeouts,
    conn: Option<Conn>,
    params: StageParams,
    last: Option<Point>,
    buf: Vec<u8>,
}

impl TcpStage {
    /// A client for `tcp://HOST:PORT` or `HOST:PORT` (not yet connected).
    pub fn new(addr: &str, timeouts: LinkTimeouts) -> Result<Self, StageError> {
        let a = addr.strip_prefix("tcp://").unwrap_or(addr);
        let ok = a
            .rsplit_once(':')
            .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok());
        if !ok || addr.contains("://") && !addr.starts_with("tcp://") {
            return Err(StageError::BadAddress(addr.to_string()));
        }
        Ok(Self {
            addr: a.to_string(),
            timeouts,
            conn: None,
            params: StageParams::default(),
            last: None,
            buf: Vec::with_capacity(256),
        })
    }

    pub fn addr(&self) -> &str {
        &self.addr
    }

    pub fn is_connected(&self) -> bool {
        self.conn.is_some()
    }

    /// The limits the server announced (defaults before the first hello).
    pub fn params(&self) -> &StageParams {
        &self.params
    }

    /// Send one request and read its reply; any failure drops the
    /// connection.
    pub async fn request(&mut self, req: &Request) -> Result<Reply, StageError> {
        let op = req.op();
        let Some(conn) = self.conn.as_mut() else {
            return Err(StageError::NotConnected {
                addr: self.addr.clone(),
            });
        };
        let line = req.to_line();
        let addr = &self.addr;
        let buf = &mut self.buf;
        let exchange = async {
            conn.wr
                .write_all(line.as_bytes())
                .await
                .map_err(|source| StageError::Io {
                    addr: addr.clone(),
                    source,
                })?;
            match read_line_bounded(&mut conn.rd, buf, MAX_LINE).await {
                Ok(LineRead::Line) => {
                    serde_json::from_slice::<Reply>(buf).map_err(|e| StageError::Protocol {
                        addr: addr.clone(),
                        op: op.to_string(),
                        detail: e.to_string(),
                    })
                }
                Ok(LineRead::Eof | LineRead::Truncated) => {
                    Err(StageError::Closed { addr: addr.clone() })
                }
                Ok(LineRead::TooLong) => Err(StageError::Protocol {
                    addr: addr.clone(),
                    op: op.to_string(),
                    detail: format!("reply longer than {MAX_LINE} bytes"),
                }),
                Err(source) => Err(StageError::Io {
                    addr: addr.clone(),
                    source,
                }),
            }
        };
        let res = match tokio::time::timeout(self.timeouts.request, exchange).await {
            Ok(r) => r,
            Err(_) => Err(StageError::Timeout {
                addr: self.addr.clone(),
                op: op.to_string(),
                ms: self.timeouts.request.as_millis(),
            }),
        };
        match res {
            Ok(Reply::Error { kind, detail }) => Err(StageError::Refused {
                addr: self.addr.clone(),
                op: op.to_string(),
                kind,
                detail,
            }),
            Ok(r) => Ok(r),
            Err(e) => {
                self.conn = None;
                Err(e)
            }
        }
    }

    /// A reply of the wrong kind: the two sides disagree about the
    /// conversation, so the connection is dropped.
    fn unexpected(&mut self, op: &str, r: &Reply) -> StageError {
        self.conn = None;
        StageError::Protocol {
            addr: self.addr.clone(),
            op: op.to_string(),
            detail: format!("reply of the wrong kind: {r:?}"),
        }
    }

    /// Move to `p` (refused here when outside the announced travel range).
    pub async fn move_to(&mut self, p: Point) -> Result<(), StageError> {
        let (lo, hi) = (self.params.travel_min, self.params.travel_max);
        let inside = |v: f64| (lo..=hi).contains(&v);
        if !(inside(p.x) && inside(p.y)) {
            return Err(StageError::Refused {
                addr: self.addr.clone(),
                op: "move".into(),
                kind: ErrorKind::OutOfTravel,
                detail: format!(
                    "({}, {}) is outside the travel range [{lo}, {hi}] (client check)",
                    p.x, p.y
                ),
            });
        }
        match self.request(&Request::Move { x: p.x, y: p.y }).await? {
            Reply::Moving { .. } => Ok(()),
            r => Err(self.unexpected("move", &r)),
        }
    }
}

impl Stage for TcpStage {
    fn external(&self) -> bool {
        true
    }

    async fn connect(&mut self) -> Result<Point, StageError> {
        self.conn = None;
        let sock = match tokio::time::timeout(
            self.timeouts.connect,
            TcpStream::connect(self.addr.as_str()),
        )
        .await
        {
            Ok(Ok(s)) => s,
            Ok(Err(source)) => {
                return Err(StageError::Connect {
                    addr: self.addr.clone(),
                    source,
                });
            }
            Err(_) => {
                return Err(StageError::Timeout {
                    addr: self.addr.clone(),
                    op: "connect".into(),
                    ms: self.timeouts.connect.as_millis(),
                });
            }
        };
        let _ = sock.set_nodelay(true);
        let (rd, wr) = sock.into_split();
        self.conn = Some(Conn {
            rd: BufReader::new(rd),
            wr,
        });
        let hello = Request::Hello {
            client: "smfcouple".into(),
        };
        // Refused (another client controls the stage): no half-open link.
        let reply = self
            .request(&hello)
            .await
            .inspect_err(|_| self.conn = None)?;
        match reply {
            Reply::Hello {
                travel_min,
                travel_max,
                max_speed,
                x,
                y,
                ..
            } => {
                self.params.travel_min = travel_min;
                self.params.travel_max = travel_max;
                self.params.max_speed = max_speed;
                let p = Point::new(x, y);
                self.last = Some(p);
                Ok(p)
            }
            r => Err(self.unexpected("hello", &r)),
        }
    }

    async fn set_velocity(&mut self, v: Point) -> Result<Point, StageError> {
        let Some(p) = self.last else {
            return Err(StageError::NotConnected {
                addr: self.addr.clone(),
            });
        };
        let v = guard_velocity(p, v, &self.params, self.timeouts.guard_horizon);
        match self
            .request(&Request::Velocity { vx: v.x, vy: v.y })
            .await?
        {
            Reply::Velocity { vx, vy } => Ok(Point::new(vx, vy)),
            r => Err(self.unexpected("velocity", &r)),
        }
    }

    async fn stop(&mut self) -> Result<(), StageError> {
        match self.request(&Request::Stop {}).await? {
            Reply::Stopped { .. } => Ok(()),
            r => Err(self.unexpected("stop", &r)),
        }
    }

    async fn position(&mut self, t: f64) -> Result<Point, StageError> {
        match self.request(&Request::Position { t: Some(t) }).await? {
            Reply::Position { x, y, .. } => {
                let p = Point::new(x, y);
                self.last = Some(p);
                Ok(p)
            }
            r => Err(self.unexpected("position", &r)),
        }
    }

    async fn heartbeat(&mut self) -> Result<(), StageError> {
        match self.request(&Request::Heartbeat {}).await? {
            Reply::Heartbeat => Ok(()),
            r => Err(self.unexpected("heartbeat", &r)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guard_removes_outward_motion_near_limits() {
        let p = StageParams::default();
        // 2 px from the upper limit, 0.1 s horizon: at most 20 px/s outward.
        let v = guard_velocity(Point::new(253.0, 100.0), Point::new(150.0, -50.0), &p, 0.1);
        assert!((v.x - 20.0).abs() < 1e-9, "{v:?}");
        assert!((v.y + 50.0).abs() < 1e-9);
        let v = guard_velocity(Point::new(0.0, 255.0), Point::new(-5.0, 5.0), &p, 0.0);
        assert_eq!(v, Point::default());
        let v = guard_velocity(Point::new(0.0, 255.0), Point::new(5.0, -5.0), &p, 0.0);
        assert_eq!(v, Point::new(5.0, -5.0));
        let v = guard_velocity(Point::new(10.0, 10.0), Point::new(f64::NAN, 1.0), &p, 0.1);
        assert_eq!(v, Point::default());
    }

    #[test]
    fn addresses_are_checked() {
        let t = LinkTimeouts::default();
        assert!(TcpStage::new("tcp://127.0.0.1:7000", t.clone()).is_ok());
        assert!(TcpStage::new("127.0.0.1:7000", t.clone()).is_ok());
        assert!(TcpStage::new("udp://127.0.0.1:7000", t.clone()).is_err());
        assert!(TcpStage::new("tcp://127.0.0.1", t.clone()).is_err());
        assert!(TcpStage::new("tcp://:7000", t).is_err());
    }
}
