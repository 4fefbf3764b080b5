//! The simulator as an INDI driver (`smfcouple-indi`): one simulator behind
//! two devices, started by `indiserver` and speaking INDI XML on
//! stdin/stdout.
//!
//! [`Driver`] is the functional core: messages and times in (`now`, seconds
//! of the driver's clock), messages out; it never reads a clock. [`serve`]
//! is the shell: stdin read on its own thread, a tick every
//! [`TICK`], stdout written; it returns when stdin ends (indiserver gone),
//! fails, or stdout cannot be written, with the stage stopped.
//!
//! # Properties
//!
//! Both devices define libindi's `DRIVER_INFO` (text, ro: `DRIVER_NAME`,
//! `DRIVER_EXEC`, `DRIVER_VERSION`, `DRIVER_INTERFACE`: 2, a CCD, for the
//! camera; 32768, auxiliary, for the stage), so KStars/Ekos know the camera
//! as a camera. A write to a read-only property, or of the wrong kind, is
//! answered Alert; a value that does not parse is answered Alert naming it
//! ([`Driver::refuse`]).
//!
//! Device `smfcouple Camera` (standard INDI CCD properties):
//!
//! | property | kind, perm | members | meaning |
//! |---|---|---|---|
//! | `CONNECTION` | switch 1-of-many, rw | `CONNECT`, `DISCONNECT` | starts disconnected; exposures need a connection |
//! | `CCD_EXPOSURE` | number, rw | `CCD_EXPOSURE_VALUE` (s, 0–3600) | writing starts an exposure on the wall clock (Busy); at its end the frame is sent as `CCD1` and the value set back to 0 (Ok) |
//! | `CCD_ABORT_EXPOSURE` | switch at-most-one, rw | `ABORT` | cancels the running exposure (no frame) |
//! | `CCD_FRAME` | number, rw | `X`, `Y`, `WIDTH`, `HEIGHT` (px) | readout window, 0-based corner; a window shifts the positions and adds `LTV1`/`LTV2`, and leaves the star fields out |
//! | `CCD_BINNING` | number, rw | `HOR_BIN`, `VER_BIN` | only 1×1 (others: Alert) |
//! | `CCD_INFO` | number, ro | `CCD_MAX_X`, `CCD_MAX_Y` (px), `CCD_PIXEL_SIZE`, `CCD_PIXEL_SIZE_X`, `CCD_PIXEL_SIZE_Y` (µm, nominal), `CCD_BITSPERPIXEL` (32: float32) | the detector |
//! | `CCD_FRAME_TYPE` | switch 1-of-many, rw | `FRAME_LIGHT`, `FRAME_BIAS`, `FRAME_DARK`, `FRAME_FLAT` | bias and dark: no light; flat: uniform light; neither keeps star fields |
//! | `CCD_COMPRESSION` | switch 1-of-many, rw | `INDI_ENABLED`, `INDI_DISABLED` (the pre-1.9.5 `CCD_COMPRESS`, `CCD_RAW` accepted) | raw only (compress: Alert) |
//! | `CCD1` | BLOB, ro | `CCD1` (format `.fits`) | the frame, FITS with the keys `smfcouple simulate` writes |
//! | `SIM_SCENE` | text, rw | `SCENE` | preset (`single`, `binary`, `crossing`) or scene TOML file; default `single` |
//! | `SIM_SETTINGS` | number, rw | `SEED`, `FRAME_PERIOD` (s) | default 1 and the scene's period |
//! | `SIM_FRAMES` | switch any-of-many, rw | `STAR_FIELDS` (on), `U16_PIXELS` (off) | frames carry the star fields (for coupling figures); pixels as BITPIX 16 instead of float32 |
//! | `ACTIVE_DEVICES` | text, rw | `ACTIVE_TELESCOPE` | a mount to follow: its `EQUATORIAL_EOD_COORD` is snooped and a change of pointing moves the sky on the detector ([`mount`]) |
//! | `SIM_MOUNT` | number, rw | `PLATE_SCALE` (″/px, default 0.2), `ANGLE` (deg) | how pointing maps to pixels |
//!
//! Writing `SIM_SCENE` or `SIM_SETTINGS` rebuilds the simulator (frame 0,
//! the stage stopped at the scene's fiber start, the window reset); a scene
//! that does not load is answered Alert with the reason. The defaults give
//! the frames of `smfcouple simulate --scene single --seed 1`.
//!
//! Device `smfcouple Stage` (the fiber stage and the reference fibers):
//!
//! | property | kind, perm | members | meaning |
//! |---|---|---|---|
//! | `CONNECTION` | switch 1-of-many, rw | `CONNECT`, `DISCONNECT` | starts disconnected; disconnecting stops the stage |
//! | `STAGE_POSITION` | number, ro | `X`, `Y` (px) | science-fiber position; Busy while moving, sent at least every 50 ms then, and after each exposure |
//! | `STAGE_VELOCITY` | number, rw | `VX`, `VY` (px/s) | the velocity command, clipped to `VMAX` and the travel range (the value set back is what is applied); each write is a heartbeat |
//! | `STAGE_HEARTBEAT` | number, rw | `BEAT` (any value) | "still here", without changing the command |
//! | `STAGE_ABORT` | switch at-most-one, rw | `ABORT` | stop now |
//! | `STAGE_LIMITS` | number, ro | `MIN`, `MAX` (px, each axis), `VMAX` (px/s) | travel range and speed limit |
//! | `STAGE_WATCHDOG` | number, rw | `TIMEOUT` (s, default 0.25) | no velocity or heartbeat for this long stops the stage (`STAGE_VELOCITY` Alert); writing it stops the stage |
//! | `REFERENCE_FIBERS` | switch 1-of-many, rw | `REFS_ON`, `REFS_OFF` | the three reference fibers lit or not |
//!
//! The watchdog and the limits are the stage server's
//! ([`crate::server::ServerStage`]): motion is integrated at most
//! up to the last command plus the timeout, however late the driver
//! notices.

pub mod camera;
pub mod mount;
pub mod stage;

use crate::server::{Clock, ServerStage};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smfcouple_core::sim::scene::SceneError;
use smfcouple_core::sim::simulator::Simulator;
use smfcouple_io::fits::FitsError;
use smfcouple_io::indi::xml::{self, Kind, Member, Message, Perm, PropState, Rule, Value, Vector};
use std::io::{Read, Write};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub use camera::CAMERA;
pub use stage::STAGE;

/// How often the shell ticks the core.
pub const TICK: Duration = Duration::from_millis(10);

/// The stage server's default heartbeat timeout, seconds.
pub const DEFAULT_WATCHDOG: f64 = 0.25;

#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Fits(#[from] FitsError),
    #[error(transparent)]
    Window(#[from] smfcouple_io::record::RecordError),
    #[error("{file}: {reason}")]
    TempFile { file: String, reason: String },
    #[error(transparent)]
    Indi(#[from] xml::IndiError),
    #[error("writing to indiserver: {0}")]
    Output(std::io::Error),
}

/// What the simulator is built from.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    pub scene: String,
    pub seed: u64,
    /// Frame period, seconds; `None`: the scene's own.
    pub frame_period: Option<f64>,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            scene: "single".into(),
            seed: 1,
            frame_period: None,
        }
    }
}

/// The plant both devices act on: the simulator and its stage.
pub struct Plant {
    pub sim: Simulator,
    pub stage: ServerStage,
    pub watchdog: f64,
    /// Noise of frames without light (bias, dark, flat).
    pub rng: ChaCha8Rng,
}

impl Plant {
    /// The simulator of `settings`, its stage at the scene's fiber start,
    /// stopped, at time `now`.
    pub fn build(settings: &Settings, watchdog: f64, now: f64) -> Result<Plant, DriverError> {
        let mut scene = smfcouple_io::scene::load(&settings.scene)?;
        if let Some(p) = settings.frame_period {
            scene.set_frame_period(p);
        }
        let params = scene.stage.clone();
        let start = scene.fiber_start;
        let sim = Simulator::new(scene, settings.seed)?;
        Ok(Plant {
            stage: new_stage(params, start, watchdog, now),
            sim,
            watchdog,
            rng: ChaCha8Rng::seed_from_u64(settings.seed ^ 0x4441_524b),
        })
    }

    /// A fresh stage core with another watchdog timeout, where the stage
    /// is, stopped.
    pub fn set_watchdog(&mut self, watchdog: f64, now: f64) {
        let params = self.stage.params().clone();
        self.stage = new_stage(params, self.stage.position(), watchdog, now);
        self.watchdog = watchdog;
    }
}

fn new_stage(
    params: smfcouple_core::sim::stage::StageParams,
    start: smfcouple_core::frame::Point,
    watchdog: f64,
    now: f64,
) -> ServerStage {
    let mut s = ServerStage::new(params, start, watchdog).with_clock(Clock::Wall);
    s.advance_to(now);
    s.begin_session(now);
    s
}

/// A device's property vectors, as last defined or set.
#[derive(Clone, Debug, Default)]
pub struct Props {
    pub vectors: Vec<Vector>,
}

impl Props {
    pub fn get(&self, name: &str) -> Option<&Vector> {
        self.vectors.iter().find(|v| v.name == name)
    }

    fn get_mut(&mut self, name: &str) -> Option<&mut Vector> {
        self.vectors.iter_mut().find(|v| v.name == name)
    }

    pub fn number(&self, prop: &str, member: &str) -> f64 {
        self.get(prop).and_then(|v| v.number(member)).unwrap_or(0.0)
    }

    pub fn switch(&self, prop: &str, member: &str) -> bool {
        self.get(prop)
            .and_then(|v| v.switch(member))
            .unwrap_or(false)
    }

    /// The definitions (all, or the one named).
    pub fn defs(&self, name: Option<&str>) -> Vec<Message> {
        self.vectors
            .iter()
            .filter(|v| name.is_none_or(|n| n == v.name))
            .map(|v| Message::Def(v.clone()))
            .collect()
    }

    /// Set members' values, the state and a one-off message; the
    /// `set*Vector` to send.
    pub fn set(
        &mut self,
        prop: &str,
        values: &[(&str, Value)],
        state: PropState,
        message: Option<String>,
    ) -> Vec<Message> {
        let Some(v) = self.get_mut(prop) else {
            return Vec::new();
        };
        for (name, value) in values {
            if let Some(m) = v.members.iter_mut().find(|m| m.name == *name) {
                match (&mut m.value, value) {
                    (Value::Number { value: slot, .. }, Value::Number { value: x, .. }) => {
                        *slot = *x
                    }
                    (slot, x) => *slot = x.clone(),
                }
            }
        }
        v.state = state;
        let mut out = v.clone();
        out.message = message;
        out.timestamp = None;
        vec![Message::Set(out)]
    }

    /// Set numbers by name.
    pub fn set_numbers(
        &mut self,
        prop: &str,
        values: &[(&str, f64)],
        state: PropState,
        message: Option<String>,
    ) -> Vec<Message> {
        let values: Vec<(&str, Value)> = values
            .iter()
            .map(|(n, x)| (*n, Value::number(*x)))
            .collect();
        self.set(prop, &values, state, message)
    }

    /// Only the state (and a message).
    pub fn set_state(
        &mut self,
        prop: &str,
        state: PropState,
        message: Option<String>,
    ) -> Vec<Message> {
        self.set(prop, &[], state, message)
    }

    /// Turn on `on` among a 1-of-many vector's switches, the others off.
    pub fn select(
        &mut self,
        prop: &str,
        on: &str,
        state: PropState,
        message: Option<String>,
    ) -> Vec<Message> {
        let names: Vec<String> = self
            .get(prop)
            .map(|v| v.members.iter().map(|m| m.name.clone()).collect())
            .unwrap_or_default();
        let values: Vec<(&str, Value)> = names
            .iter()
            .map(|n| (n.as_str(), Value::Switch(n == on)))
            .collect();
        self.set(prop, &values, state, message)
    }
}

/// The switch a client turned on in a 1-of-many vector: the first named
/// On, or, when it only turned one of two Off, the other.
pub fn chosen(def: &Vector, new: &Vector) -> Option<String> {
    if let Some(m) = new
        .members
        .iter()
        .find(|m| m.value.as_switch() == Some(true) && def.member(&m.name).is_some())
    {
        return Some(m.name.clone());
    }
    match (&def.members[..], &new.members[..]) {
        ([a, b], [off]) if off.value.as_switch() == Some(false) => {
            if off.name == a.name {
                Some(b.name.clone())
            } else if off.name == b.name {
                Some(a.name.clone())
            } else {
                None
            }
        }
        _ => None,
    }
}

/// A number a client sent for `member`, or the current one when it sent
/// none; `Err` for one that is not finite.
pub fn new_number(def: &Vector, new: &Vector, member: &str) -> Result<f64, String> {
    let x = new
        .number(member)
        .or_else(|| def.number(member))
        .unwrap_or(0.0);
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("{member} {x} is not a finite number"))
    }
}

/// INDI's interface bits as libindi's `DRIVER_INTERFACE` gives them: what a
/// client (KStars/Ekos) takes a device for.
pub const INTERFACE_CCD: u32 = 2;
/// An auxiliary device (the fiber stage).
pub const INTERFACE_AUX: u32 = 32768;

/// The `DRIVER_INFO` text vector libindi drivers define: name, program,
/// version and interface bits, read-only.
pub(crate) fn driver_info(device: &str, interface: u32) -> Vector {
    let text = |name: &str, label: &str, v: String| Member::labelled(name, label, Value::Text(v));
    vector(
        Kind::Text,
        device,
        "DRIVER_INFO",
        "Driver Info",
        "General Info",
        Perm::Ro,
        vec![
            text("DRIVER_NAME", "Name", device.to_string()),
            text("DRIVER_EXEC", "Exec", "smfcouple-indi".to_string()),
            text(
                "DRIVER_VERSION",
                "Version",
                env!("CARGO_PKG_VERSION").to_string(),
            ),
            text("DRIVER_INTERFACE", "Interface", interface.to_string()),
        ],
    )
}

pub(crate) fn vector(
    kind: Kind,
    device: &str,
    name: &str,
    label: &str,
    group: &str,
    perm: Perm,
    members: Vec<Member>,
) -> Vector {
    let mut v = Vector::new(kind, device, name, members);
    v.label = Some(label.into());
    v.group = Some(group.into());
    v.perm = perm;
    v.state = PropState::Idle;
    v.timeout = 60.0;
    v
}

pub(crate) fn switches(
    device: &str,
    name: &str,
    label: &str,
    group: &str,
    rule: Rule,
    members: &[(&str, &str, bool)],
) -> Vector {
    let mut v = vector(
        Kind::Switch,
        device,
        name,
        label,
        group,
        Perm::Rw,
        members
            .iter()
            .map(|(n, l, on)| Member::labelled(n, l, Value::Switch(*on)))
            .collect(),
    );
    v.rule = rule;
    v
}

/// A number member with its range and format.
pub(crate) fn num(name: &str, label: &str, value: f64, min: f64, max: f64, format: &str) -> Member {
    Member::labelled(
        name,
        label,
        Value::Number {
            value,
            min,
            max,
            step: 0.0,
            format: format.into(),
        },
    )
}

/// A `<message>` for the operator from `device`.
pub fn say(device: &str, text: impl Into<String>) -> Message {
    Message::Message {
        device: Some(device.into()),
        message: text.into(),
    }
}

/// Both devices on one plant.
pub struct Driver {
    pub plant: Plant,
    pub settings: Settings,
    pub camera: camera::Camera,
    pub stage: stage::Stage,
    /// The telescope the camera follows, if any.
    pub mount: mount::Mount,
}

impl Driver {
    /// The driver with the default settings (scene `single`, seed 1).
    pub fn new(now: f64) -> Result<Driver, DriverError> {
        Self::with_settings(Settings::default(), now)
    }

    pub fn with_settings(settings: Settings, now: f64) -> Result<Driver, DriverError> {
        let plant = Plant::build(&settings, DEFAULT_WATCHDOG, now)?;
        Ok(Driver {
            camera: camera::Camera::new(&plant, &settings),
            stage: stage::Stage::new(&plant),
            plant,
            settings,
            mount: mount::Mount::default(),
        })
    }

    /// One message from indiserver at time `now`; the messages to send.
    pub fn handle(&mut self, msg: &Message, now: f64) -> Vec<Message> {
        // Motion and exposures up to now first: a command acts on the
        // present.
        let mut out = self.tick(now);
        match msg {
            Message::GetProperties { device, name, .. } => {
                let name = name.as_deref();
                if device.as_deref().is_none_or(|d| d == CAMERA) {
                    out.extend(self.camera.props.defs(name));
                }
                if device.as_deref().is_none_or(|d| d == STAGE) {
                    out.extend(self.stage.props.defs(name));
                }
            }
            Message::New(v) if v.device == CAMERA => {
                if v.name == "ACTIVE_DEVICES" || v.name == mount::SIM_MOUNT {
                    out.extend(self.mount_changed(v));
                } else if v.name == camera::SIM_SCENE || v.name == camera::SIM_SETTINGS {
                    out.extend(self.settings_changed(v, now));
                } else {
                    out.extend(self.camera.handle(v, &mut self.plant, now));
                }
            }
            Message::New(v) if v.device == STAGE => {
                out.extend(self.stage.handle(v, &mut self.plant, now));
            }
            // The followed mount's pointing (snooped through indiserver).
            Message::Def(v) | Message::Set(v)
                if self.mount.device.as_deref() == Some(v.device.as_str())
                    && v.name == "EQUATORIAL_EOD_COORD" =>
            {
                if let (Some(ra), Some(dec)) = (v.number("RA"), v.number("DEC"))
                    && ra.is_finite()
                    && dec.is_finite()
                {
                    let p = self.mount.offset(ra, dec);
                    self.plant.sim.set_pointing_offset(p);
                }
            }
            // Other devices' traffic, BLOB modes (indiserver's business):
            // nothing to do.
            _ => {}
        }
        out
    }

    /// An element from indiserver that did not parse (a number that is not
    /// one, a missing attribute): answered as libindi answers it, the
    /// property named in Alert with the reason, and nothing else changes.
    /// An element for another device, or one that names no property of
    /// ours, is only reported in a message; nothing ends the driver.
    pub fn refuse(&mut self, e: &xml::IndiError, now: f64) -> Vec<Message> {
        let mut out = self.tick(now);
        let named = match e {
            xml::IndiError::Number {
                device, property, ..
            }
            | xml::IndiError::Blob {
                device, property, ..
            } => Some((device.as_str(), property.as_str())),
            _ => None,
        };
        let why = format!("{e}: ignored");
        match named {
            Some((CAMERA, p)) if self.camera.props.get(p).is_some() => {
                out.extend(self.camera.props.set_state(p, PropState::Alert, Some(why)));
            }
            Some((STAGE, p)) if self.stage.props.get(p).is_some() => {
                out.extend(self.stage.props.set_state(p, PropState::Alert, Some(why)));
            }
            // Another device's traffic that indiserver passed on.
            Some(_) => {}
            None => out.push(Message::Message {
                device: None,
                message: why,
            }),
        }
        out
    }

    /// Time passes: exposures end, the stage moves, the watchdog watches.
    pub fn tick(&mut self, now: f64) -> Vec<Message> {
        let mut out = Vec::new();
        if let Some(end) = self.camera.due(now) {
            // The stage up to the exposure's end, then the frame.
            out.extend(self.stage.tick(&mut self.plant, end));
            out.extend(self.camera.complete(&mut self.plant));
            out.extend(self.stage.report(&self.plant, end));
        }
        out.extend(self.stage.tick(&mut self.plant, now));
        out.extend(self.camera.tick(now));
        out
    }

    /// indiserver is gone (or stdin failed): stop the stage.
    pub fn shutdown(&mut self, now: f64) -> Vec<Message> {
        let mut out = self.tick(now);
        out.extend(
            self.stage
                .stop(&mut self.plant, now, "the driver is ending"),
        );
        out
    }

    /// The telescope to follow, or the plate scale and orientation.
    fn mount_changed(&mut self, v: &Vector) -> Vec<Message> {
        let Some(def) = self.camera.props.get(&v.name).cloned() else {
            return Vec::new();
        };
        if def.kind != v.kind {
            return self.camera.props.set_state(
                &v.name,
                def.state,
                Some(format!("{} is a {} vector", v.name, def.kind.tag())),
            );
        }
        if v.name == "ACTIVE_DEVICES" {
            let Some(Value::Text(name)) = v.member("ACTIVE_TELESCOPE").map(|m| &m.value) else {
                return self.camera.props.set_state(&v.name, def.state, None);
            };
            let name = name.trim().to_string();
            self.mount.device = (!name.is_empty()).then(|| name.clone());
            self.mount.reference = None;
            self.plant
                .sim
                .set_pointing_offset(smfcouple_core::frame::Point::default());
            let mut out = self.camera.props.set(
                "ACTIVE_DEVICES",
                &[("ACTIVE_TELESCOPE", Value::Text(name.clone()))],
                PropState::Ok,
                None,
            );
            if !name.is_empty() {
                // Ask indiserver for the mount's pointing (snooping).
                out.push(Message::GetProperties {
                    version: xml::PROTOCOL_VERSION.into(),
                    device: Some(name),
                    name: Some("EQUATORIAL_EOD_COORD".into()),
                });
            }
            return out;
        }
        let scale = new_number(&def, v, "PLATE_SCALE");
        let angle = new_number(&def, v, "ANGLE");
        match (scale, angle) {
            (Ok(scale), Ok(angle)) if scale > 0.0 => {
                self.mount.plate_scale = scale;
                self.mount.angle = angle;
                self.camera.props.set_numbers(
                    mount::SIM_MOUNT,
                    &[("PLATE_SCALE", scale), ("ANGLE", angle)],
                    PropState::Ok,
                    None,
                )
            }
            (Ok(scale), Ok(_)) => self.camera.props.set_state(
                mount::SIM_MOUNT,
                PropState::Alert,
                Some(format!("PLATE_SCALE {scale}: must be above 0")),
            ),
            (Err(e), _) | (_, Err(e)) => {
                self.camera
                    .props
                    .set_state(mount::SIM_MOUNT, PropState::Alert, Some(e))
            }
        }
    }

    /// A new scene, seed or frame period: rebuild the simulator.
    fn settings_changed(&mut self, v: &Vector, now: f64) -> Vec<Message> {
        let name = v.name.as_str();
        let alert = |d: &mut Self, text: String| {
            d.camera.props.set_state(name, PropState::Alert, Some(text))
        };
        if self.camera.exposing() {
            return alert(
                self,
                "an exposure is running: abort it or wait before changing the simulator".into(),
            );
        }
        let mut settings = self.settings.clone();
        if name == camera::SIM_SCENE {
            match v.member("SCENE").and_then(|m| m.value.as_text()) {
                Some(s) if !s.trim().is_empty() => {
                    settings.scene = s.trim().to_string();
                    // A new scene comes with its own frame period.
                    settings.frame_period = None;
                }
                _ => return alert(self, "SCENE: a preset name or a scene TOML file".into()),
            }
        } else {
            let Some(def) = self.camera.props.get(name).cloned() else {
                return Vec::new();
            };
            let seed = match new_number(&def, v, "SEED") {
                Ok(s) if s >= 0.0 && s.fract() == 0.0 && s <= 9_007_199_254_740_992.0 => s as u64,
                Ok(s) => return alert(self, format!("SEED {s}: a whole number from 0 to 2^53")),
                Err(e) => return alert(self, e),
            };
            let period = match new_number(&def, v, "FRAME_PERIOD") {
                Ok(p) if p > 0.0 => p,
                Ok(p) => return alert(self, format!("FRAME_PERIOD {p} s: must be above 0")),
                Err(e) => return alert(self, e),
            };
            settings.seed = seed;
            if v.number("FRAME_PERIOD").is_some() && period != self.plant.sim.frame_period() {
                settings.frame_period = Some(period);
            }
        }
        let refs = self.plant.sim.refs_on();
        match Plant::build(&settings, self.plant.watchdog, now) {
            Err(e) => alert(self, e.to_string()),
            Ok(mut plant) => {
                // The stage stops where the old one was moving.
                let mut out = self
                    .stage
                    .stop(&mut self.plant, now, "the simulator was rebuilt");
                plant.sim.set_refs(refs);
                let pointing = self.plant.sim.pointing_offset();
                plant.sim.set_pointing_offset(pointing);
                self.plant = plant;
                self.settings = settings;
                out.extend(self.camera.rebuilt(&self.plant, &self.settings));
                out.extend(self.stage.rebuilt(&self.plant, now));
                out
            }
        }
    }
}

/// What the stdin thread hands the loop.
enum Input {
    Msg(Message),
    /// One element that did not parse; the stream goes on.
    Bad(xml::IndiError),
    End,
    Failed(String),
}

/// The driver's loop over `input` and `output` (stdin and stdout under
/// indiserver), on the wall clock: returns when the input ends or fails or
/// the output cannot be written, with the stage stopped. Problems go to
/// stderr, which indiserver logs.
pub fn serve<R, W>(input: R, mut output: W, settings: Settings) -> Result<(), DriverError>
where
    R: Read + Send + 'static,
    W: Write,
{
    let epoch = Instant::now();
    let now = || epoch.elapsed().as_secs_f64();
    let mut driver = Driver::with_settings(settings, now())?;
    let (tx, rx) = mpsc::sync_channel::<Input>(64);
    std::thread::spawn(move || {
        let mut reader = xml::Reader::new(input);
        loop {
            let item = match reader.next_message() {
                Ok(Some(m)) => Input::Msg(m),
                Ok(None) => Input::End,
                Err(e) if e.is_element() => Input::Bad(e),
                Err(e) => Input::Failed(e.to_string()),
            };
            let last = matches!(item, Input::End | Input::Failed(_));
            if tx.send(item).is_err() || last {
                return;
            }
        }
    });
    let result = loop {
        let out = match rx.recv_timeout(TICK) {
            Ok(Input::Msg(m)) => {
                // A zero-length exposure ends now: its frame goes out at
                // once, not after the next quiet tick.
                let mut out = driver.handle(&m, now());
                out.extend(driver.tick(now()));
                out
            }
            // A value that does not parse: answered, never fatal.
            Ok(Input::Bad(e)) => {
                let mut out = driver.refuse(&e, now());
                out.extend(driver.tick(now()));
                out
            }
            Ok(Input::End) | Err(mpsc::RecvTimeoutError::Disconnected) => break Ok(()),
            Ok(Input::Failed(e)) => {
                // indiserver's log; a closed stderr must not end it badly.
                let _ = writeln!(std::io::stderr(), "smfcouple-indi: {e}: ending");
                break Ok(());
            }
            Err(mpsc::RecvTimeoutError::Timeout) => driver.tick(now()),
        };
        if let Err(e) = send(&mut output, &out) {
            break Err(DriverError::Output(e));
        }
    };
    // Best effort: indiserver may be gone already.
    let _ = send(&mut output, &driver.shutdown(now()));
    result
}

fn send<W: Write>(output: &mut W, msgs: &[Message]) -> std::io::Result<()> {
    if msgs.is_empty() {
        return Ok(());
    }
    for m in msgs {
        output.write_all(m.to_xml().as_bytes())?;
    }
    output.flush()
}
