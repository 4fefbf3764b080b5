//! A guider on the INDI bus as the loop's actuator: a device with the
//! standard guider interface (`TELESCOPE_TIMED_GUIDE_NS`/`_WE`, as mounts
//! and INDI's AO tip/tilt units have) is driven with timed guide pulses, so
//! that the star moves onto the fiber instead of the fiber onto the star
//! ([`super::guider`] has the conversion). The reference fibers, which a
//! mount does not carry, are switched on another device's
//! `REFERENCE_FIBERS` (`--refs`).
//!
//! [`calibrate`] is the calibration step: pulse north, then west, and
//! measure the star's shift on the camera (each pulse undone by the
//! opposite one), reading the mount's coordinates before and after where
//! it has them.
//!
//! INDI has no replies: the link is up while the server connection is open
//! and the device defines its guide properties and is connected. A pulse
//! cannot be recalled: a stop sends no new pulse, and the running one (at
//! most [`MAX_PULSE_S`]) ends by itself.

use super::guider::{CalibrationStep, GuiderCalibration, GuiderError, pulses};
use super::stage::{LinkTimeouts, Stage, StageDevice, StageError};
use smfcouple_core::detect::{LogParams, detect};
use smfcouple_core::frame::Point;
use smfcouple_io::indi::camera::{IndiCamera, Shot};
use smfcouple_io::indi::client::{Address, Client, ClientError};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The longest pulse sent for one command, seconds: commands come once a
/// frame, and a pulse still running when the next comes would be cut.
pub const MAX_PULSE_S: f64 = 0.2;
const NS: &str = "TELESCOPE_TIMED_GUIDE_NS";
const WE: &str = "TELESCOPE_TIMED_GUIDE_WE";

/// Send the signed pulse times (north, west), milliseconds, rounded to
/// whole milliseconds; what was sent, in seconds.
fn send_pulses(c: &Client, device: &str, n_ms: f64, w_ms: f64) -> Result<(f64, f64), ClientError> {
    let n = n_ms.round();
    let w = w_ms.round();
    if n != 0.0 {
        c.set_numbers(
            device,
            NS,
            &[
                ("TIMED_GUIDE_N", n.max(0.0)),
                ("TIMED_GUIDE_S", (-n).max(0.0)),
            ],
        )?;
    }
    if w != 0.0 {
        c.set_numbers(
            device,
            WE,
            &[
                ("TIMED_GUIDE_W", w.max(0.0)),
                ("TIMED_GUIDE_E", (-w).max(0.0)),
            ],
        )?;
    }
    Ok((n / 1e3, w / 1e3))
}

/// The guide device and, where given, the reference-fiber device.
pub struct IndiGuider {
    addr: Address,
    refs: Option<Address>,
    cal: GuiderCalibration,
    timeouts: LinkTimeouts,
    client: Option<Arc<Client>>,
    refs_client: Option<Arc<Client>>,
    last_command: Option<Instant>,
    /// Pulse time (north, west), ms, not sent yet because it was below a
    /// millisecond: at high frame rates the small pulses add up.
    owed_ms: (f64, f64),
}

impl IndiGuider {
    pub fn new(
        addr: &str,
        refs: Option<&str>,
        cal: GuiderCalibration,
        timeouts: LinkTimeouts,
    ) -> Result<Self, StageError> {
        let parse = |a: &str| {
            Address::parse(a).map_err(|e| StageError::Protocol {
                addr: a.to_string(),
                op: "address".into(),
                detail: e.to_string(),
            })
        };
        Ok(Self {
            addr: parse(addr)?,
            refs: refs.map(parse).transpose()?,
            cal,
            timeouts,
            client: None,
            refs_client: None,
            last_command: None,
            owed_ms: (0.0, 0.0),
        })
    }

    fn err(&self, op: &str, e: ClientError) -> StageError {
        StageError::Protocol {
            addr: self.addr.to_string(),
            op: op.into(),
            detail: e.to_string(),
        }
    }

    fn live(&mut self) -> Result<Arc<Client>, StageError> {
        let c = self
            .client
            .clone()
            .ok_or_else(|| StageError::NotConnected {
                addr: self.addr.to_string(),
            })?;
        if let Some(why) = c.closed() {
            self.client = None;
            return Err(self.err(
                "link",
                ClientError::Lost {
                    server: self.addr.server(),
                    reason: why,
                },
            ));
        }
        let dev = &self.addr.device;
        let connected = c
            .property(dev, "CONNECTION")
            .and_then(|v| v.switch("CONNECT"))
            .unwrap_or(true);
        if c.property(dev, NS).is_none() || c.property(dev, WE).is_none() || !connected {
            return Err(StageError::Protocol {
                addr: self.addr.to_string(),
                op: "link".into(),
                detail: format!("guider '{dev}' is gone or disconnected"),
            });
        }
        Ok(c)
    }
}

/// Connect to `addr`'s server (or keep `keep`), watch the device, wait for
/// `props`, and connect the device.
fn open(
    keep: Option<Arc<Client>>,
    addr: &Address,
    props: &[&str],
    t: Duration,
) -> Result<Arc<Client>, ClientError> {
    let c = match keep.filter(|c| c.closed().is_none()) {
        Some(c) => c,
        None => {
            let c = Arc::new(Client::connect(&addr.host, addr.port, t)?);
            c.watch(&addr.device, false)?;
            c
        }
    };
    // Devices define most of their properties once connected.
    c.connect_device(&addr.device, t)?;
    for p in props {
        c.wait_property(&addr.device, p, t)?;
    }
    Ok(c)
}

impl Stage for IndiGuider {
    fn external(&self) -> bool {
        true
    }

    async fn connect(&mut self) -> Result<Point, StageError> {
        let t = self.timeouts.connect.max(Duration::from_secs(2));
        let (addr, refs) = (self.addr.clone(), self.refs.clone());
        let (keep, keep_refs) = (self.client.clone(), self.refs_client.clone());
        let joined = tokio::task::spawn_blocking(move || {
            let c = open(keep, &addr, &[NS, WE], t)?;
            let r = match &refs {
                Some(r) => Some(open(keep_refs, r, &["REFERENCE_FIBERS"], t)?),
                None => None,
            };
            Ok::<_, ClientError>((c, r))
        })
        .await;
        let (c, r) = match joined {
            Ok(r) => r.map_err(|e| self.err("connect", e))?,
            Err(e) => {
                return Err(StageError::Protocol {
                    addr: self.addr.to_string(),
                    op: "connect".into(),
                    detail: e.to_string(),
                });
            }
        };
        self.client = Some(c);
        self.refs_client = r;
        self.last_command = None;
        self.owed_ms = (0.0, 0.0);
        // The fiber does not move: its position is the origin throughout.
        Ok(Point::default())
    }

    async fn set_velocity(&mut self, v: Point) -> Result<Point, StageError> {
        let c = self.live()?;
        let now = Instant::now();
        // The pulse covers the time to the next command, taken to be the
        // time since the last one.
        let interval = self
            .last_command
            .map_or(0.05, |t| now.duration_since(t).as_secs_f64())
            .clamp(1e-3, MAX_PULSE_S);
        self.last_command = Some(now);
        let ((n, w), applied) = pulses(&self.cal, v, interval);
        let (n_ms, w_ms) = (n * 1e3 + self.owed_ms.0, w * 1e3 + self.owed_ms.1);
        let (sn, sw) = send_pulses(&c, &self.addr.device, n_ms, w_ms)
            .map_err(|e| self.err("guide pulse", e))?;
        self.owed_ms = (n_ms - sn * 1e3, w_ms - sw * 1e3);
        Ok(applied)
    }

    async fn stop(&mut self) -> Result<(), StageError> {
        self.live()?;
        self.owed_ms = (0.0, 0.0);
        self.last_command = None;
        Ok(())
    }

    async fn position(&mut self, _t: f64) -> Result<Point, StageError> {
        self.live()?;
        Ok(Point::default())
    }

    async fn heartbeat(&mut self) -> Result<(), StageError> {
        self.live().map(|_| ())
    }
}

impl StageDevice for IndiGuider {
    async fn set_refs(&mut self, on: bool) -> Result<bool, StageError> {
        let Some(r) = &self.refs else {
            return Ok(false);
        };
        let c = self
            .refs_client
            .clone()
            .filter(|c| c.closed().is_none())
            .ok_or_else(|| StageError::NotConnected {
                addr: r.to_string(),
            })?;
        c.set_switches(
            &r.device,
            "REFERENCE_FIBERS",
            &[("REFS_ON", on), ("REFS_OFF", !on)],
        )
        .map_err(|e| StageError::Protocol {
            addr: r.to_string(),
            op: "reference fibers".into(),
            detail: e.to_string(),
        })?;
        Ok(true)
    }
}

/// Why a calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("guider calibration: {0}")]
    Guider(#[from] ClientError),
    #[error("guider calibration: camera: {0}")]
    Camera(String),
    #[error("guider calibration: {what}: no star found")]
    NoStar { what: String },
    #[error(transparent)]
    Matrix(#[from] GuiderError),
}

/// The calibration's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationPlan {
    /// Pulse length, seconds.
    pub pulse_s: f64,
    /// Frames averaged for each star position.
    pub frames: usize,
    /// Time given to the guider to settle after a pulse, seconds.
    pub settle_s: f64,
}

impl Default for CalibrationPlan {
    fn default() -> Self {
        Self {
            pulse_s: 0.5,
            frames: 8,
            settle_s: 0.3,
        }
    }
}

/// The brightest star's mean centroid over `frames` frames, after
/// dropping the first two (exposed while the guider moved).
fn star(camera: &mut IndiCamera, frames: usize, what: &str) -> Result<Point, CalibrationError> {
    // The frame in flight was exposed during the motion.
    let mut skip = 2;
    let mut sum = Point::default();
    let mut n = 0usize;
    while n < frames {
        let f = match camera.next_frame() {
            Shot::Frame(f) => f,
            Shot::Problem(p) => return Err(CalibrationError::Camera(p)),
            Shot::Down(d) => return Err(CalibrationError::Camera(d)),
        };
        if skip > 0 {
            skip -= 1;
            continue;
        }
        let d = detect(&f.image, &LogParams::default(), None)
            .map_err(|e| CalibrationError::Camera(format!("frame {}: {e}", f.meta.index)))?;
        let best = d
            .blobs
            .iter()
            .max_by(|a, b| (a.brightness - a.background).total_cmp(&(b.brightness - b.background)))
            .ok_or_else(|| CalibrationError::NoStar {
                what: format!("{what}, frame {}", f.meta.index),
            })?;
        sum = sum + best.centroid;
        n += 1;
    }
    Ok(sum * (1.0 / frames.max(1) as f64))
}

fn pointing(c: &Client, device: &str) -> Option<[f64; 2]> {
    let v = c.property(device, "EQUATORIAL_EOD_COORD")?;
    Some([v.number("RA")?, v.number("DEC")?])
}

/// Calibrate `guider` on `camera`'s frames: a north pulse of
/// `plan.pulse_s`, the star measured before and after, a south pulse back
/// and the star measured again (the drift); the same west and east.
pub fn calibrate(
    camera: &mut IndiCamera,
    guider: &Address,
    plan: &CalibrationPlan,
) -> Result<GuiderCalibration, CalibrationError> {
    let t = Duration::from_secs(5);
    let c = open(None, guider, &[NS, WE], t)?;
    let dev = guider.device.as_str();
    let wait = Duration::from_secs_f64(plan.pulse_s + plan.settle_s);
    let ms = plan.pulse_s * 1e3;
    let mut steps = Vec::new();
    let mut shifts = Vec::new();
    for (dir, n, w) in [("north", ms, 0.0), ("west", 0.0, ms)] {
        let before = star(camera, plan.frames, &format!("before the {dir} pulse"))?;
        let t0 = Instant::now();
        let mount_before = pointing(&c, dev);
        send_pulses(&c, dev, n, w)?;
        std::thread::sleep(wait);
        let after = star(camera, plan.frames, &format!("after the {dir} pulse"))?;
        let t1 = Instant::now();
        let mount_after = pointing(&c, dev);
        // Back where it was: what is left then is the sky's own drift
        // (refraction, tracking), taken out of the shift in proportion to
        // the time.
        send_pulses(&c, dev, -n, -w)?;
        std::thread::sleep(wait);
        let back = star(
            camera,
            plan.frames,
            &format!("after the pulse undoing the {dir} one"),
        )?;
        let t2 = Instant::now();
        let k = (t1 - t0).as_secs_f64() / (t2 - t0).as_secs_f64().max(1e-9);
        let drift = (back - before) * k;
        let shift = after - before - drift;
        tracing::info!(
            "guider calibration: {dir} pulse of {} s moved the star by ({:.2}, {:.2}) px (drift ({:.2}, {:.2}) px taken out)",
            plan.pulse_s,
            shift.x,
            shift.y,
            drift.x,
            drift.y
        );
        shifts.push(shift);
        steps.push(CalibrationStep {
            direction: dir.into(),
            pulse_s: plan.pulse_s,
            star_before: [before.x, before.y],
            star_after: [after.x, after.y],
            star_back: [back.x, back.y],
            shift: [shift.x, shift.y],
            mount_before,
            mount_after,
        });
    }
    let mut cal = GuiderCalibration::from_shifts(dev, shifts[0], shifts[1], plan.pulse_s)?;
    cal.measured = steps;
    Ok(cal)
}
