//! A fiber stage on the INDI bus: a device with the stage properties of
//! `smfcouple-indi` (STAGE_VELOCITY, STAGE_POSITION, STAGE_HEARTBEAT,
//! STAGE_ABORT, STAGE_LIMITS, REFERENCE_FIBERS; see `docs/indi.md`).
//!
//! INDI has no replies: a command is written and the device says what it
//! did later. So the link counts as up while the server connection is open
//! and the device defines its properties and is connected; a driver that
//! dies under indiserver has its properties deleted, which is a lost link
//! here, and a driver restarted by indiserver defines them again, which is
//! a link that came back. The heartbeat keeps the device's watchdog fed.
//! Blocking client calls run on tokio's blocking threads.

use super::stage::{LinkTimeouts, Stage, StageDevice, StageError, guard_velocity};
use smfcouple_core::frame::Point;
use smfcouple_core::sim::stage::StageParams;
use smfcouple_io::indi::client::{Address, Client, ClientError};
use std::sync::Arc;
use std::time::Duration;

/// Shortest time given to the server and the device to answer a connect.
const MIN_CONNECT: Duration = Duration::from_secs(2);

pub struct IndiStage {
    addr: Address,
    timeouts: LinkTimeouts,
    client: Option<Arc<Client>>,
    params: StageParams,
}

impl IndiStage {
    pub fn new(addr: &str, timeouts: LinkTimeouts) -> Result<Self, StageError> {
        let addr = Address::parse(addr).map_err(|e| StageError::Protocol {
            addr: addr.to_string(),
            op: "address".into(),
            detail: e.to_string(),
        })?;
        Ok(Self {
            addr,
            timeouts,
            client: None,
            params: StageParams::default(),
        })
    }

    fn err(&self, op: &str, e: ClientError) -> StageError {
        StageError::Protocol {
            addr: self.addr.to_string(),
            op: op.into(),
            detail: e.to_string(),
        }
    }

    /// The connected client, or why there is none; a device whose
    /// properties are gone (its driver died) is not connected.
    fn live(&mut self) -> Result<Arc<Client>, StageError> {
        let not = || StageError::NotConnected {
            addr: self.addr.to_string(),
        };
        let c = self.client.clone().ok_or_else(not)?;
        if let Some(why) = c.closed() {
            self.client = None;
            return Err(StageError::Protocol {
                addr: self.addr.to_string(),
                op: "link".into(),
                detail: why,
            });
        }
        let dev = &self.addr.device;
        let connected = c
            .property(dev, "CONNECTION")
            .and_then(|v| v.switch("CONNECT"))
            .unwrap_or(false);
        if c.property(dev, "STAGE_VELOCITY").is_none() || !connected {
            return Err(StageError::Protocol {
                addr: self.addr.to_string(),
                op: "link".into(),
                detail: format!("device '{dev}' is gone or disconnected"),
            });
        }
        Ok(c)
    }

    async fn blocking<T: Send + 'static>(
        &self,
        op: &'static str,
        f: impl FnOnce() -> Result<T, ClientError> + Send + 'static,
    ) -> Result<T, StageError> {
        match tokio::task::spawn_blocking(f).await {
            Ok(r) => r.map_err(|e| self.err(op, e)),
            Err(e) => Err(StageError::Protocol {
                addr: self.addr.to_string(),
                op: op.into(),
                detail: e.to_string(),
            }),
        }
    }
}

impl Stage for IndiStage {
    fn external(&self) -> bool {
        true
    }

    async fn connect(&mut self) -> Result<Point, StageError> {
        let keep = self.client.clone().filter(|c| c.closed().is_none());
        let addr = self.addr.clone();
        let t = self.timeouts.connect.max(MIN_CONNECT);
        let (client, params, pos) = self
            .blocking("connect", move || {
                let c = match keep {
                    Some(c) => c,
                    None => {
                        let c = Arc::new(Client::connect(&addr.host, addr.port, t)?);
                        c.watch(&addr.device, false)?;
                        c
                    }
                };
                let dev = addr.device.as_str();
                // Devices define most of their properties once connected.
                c.connect_device(dev, t)?;
                // A stage, or a guider (which this does not drive).
                let stage = c.wait(t, |s| {
                    if s.property(dev, "STAGE_VELOCITY").is_some() {
                        Some(true)
                    } else if s.property(dev, "TELESCOPE_TIMED_GUIDE_NS").is_some() {
                        Some(false)
                    } else {
                        None
                    }
                })?;
                if stage == Some(false) {
                    return Err(ClientError::Device {
                        device: dev.into(),
                        property: "TELESCOPE_TIMED_GUIDE_NS".into(),
                        what: "a guider, not a fiber stage: give --guider-calibration FILE (made and saved by a calibration when FILE does not exist) and --refs for the reference fibers"
                            .into(),
                    });
                }
                c.wait_property(dev, "STAGE_VELOCITY", t)?;
                let mut params = StageParams::default();
                if let Some(l) = c.property(dev, "STAGE_LIMITS") {
                    if let (Some(lo), Some(hi)) = (l.number("MIN"), l.number("MAX"))
                        && lo < hi
                    {
                        params.travel_min = lo;
                        params.travel_max = hi;
                    }
                    if let Some(v) = l.number("VMAX").filter(|v| *v > 0.0) {
                        params.max_speed = v;
                    }
                }
                let p = c.wait_property(dev, "STAGE_POSITION", t)?;
                let pos = Point::new(p.number("X").unwrap_or(0.0), p.number("Y").unwrap_or(0.0));
                Ok((c, params, pos))
            })
            .await?;
        self.client = Some(client);
        self.params = params;
        Ok(pos)
    }

    async fn set_velocity(&mut self, v: Point) -> Result<Point, StageError> {
        let c = self.live()?;
        let p = self.position_now(&c);
        let v = guard_velocity(p, v, &self.params, self.timeouts.guard_horizon);
        c.set_numbers(
            &self.addr.device,
            "STAGE_VELOCITY",
            &[("VX", v.x), ("VY", v.y)],
        )
        .map_err(|e| self.err("velocity", e))?;
        Ok(v)
    }

    async fn stop(&mut self) -> Result<(), StageError> {
        let c = self.live()?;
        let dev = &self.addr.device;
        c.set_switches(dev, "STAGE_ABORT", &[("ABORT", true)])
            .and_then(|_| c.set_numbers(dev, "STAGE_VELOCITY", &[("VX", 0.0), ("VY", 0.0)]))
            .map_err(|e| self.err("stop", e))
    }

    async fn position(&mut self, _t: f64) -> Result<Point, StageError> {
        let c = self.live()?;
        Ok(self.position_now(&c))
    }

    async fn heartbeat(&mut self) -> Result<(), StageError> {
        let c = self.live()?;
        c.set_numbers(&self.addr.device, "STAGE_HEARTBEAT", &[("BEAT", 1.0)])
            .map_err(|e| self.err("heartbeat", e))
    }
}

impl StageDevice for IndiStage {
    fn reported_position(&self) -> Option<Point> {
        let c = self.client.as_ref().filter(|c| c.closed().is_none())?;
        c.property(&self.addr.device, "STAGE_POSITION")
            .map(|p| Point::new(p.number("X").unwrap_or(0.0), p.number("Y").unwrap_or(0.0)))
    }

    async fn set_refs(&mut self, on: bool) -> Result<bool, StageError> {
        let c = self.live()?;
        c.set_switches(
            &self.addr.device,
            "REFERENCE_FIBERS",
            &[("REFS_ON", on), ("REFS_OFF", !on)],
        )
        .map_err(|e| self.err("reference fibers", e))?;
        Ok(true)
    }
}

impl IndiStage {
    fn position_now(&self, c: &Client) -> Point {
        c.property(&self.addr.device, "STAGE_POSITION")
            .map(|p| Point::new(p.number("X").unwrap_or(0.0), p.number("Y").unwrap_or(0.0)))
            .unwrap_or_default()
    }
}

/// How often an INDI stage is told the controller is alive: well inside
/// the device's watchdog, without flooding the bus.
pub const INDI_HEARTBEAT: Duration = Duration::from_millis(100);

/// The link's periods for an INDI stage.
pub fn indi_timeouts() -> LinkTimeouts {
    LinkTimeouts {
        connect: MIN_CONNECT,
        request: Duration::from_millis(500),
        heartbeat: INDI_HEARTBEAT,
        retry: Duration::from_millis(250),
        guard_horizon: 0.1,
    }
}
