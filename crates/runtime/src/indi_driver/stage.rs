//! The `smfcouple Stage` device: the fiber stage and the reference fibers
//! (see the table in [`super`]). Velocity commands, heartbeats, the
//! watchdog and the limits are the stage server's core
//! ([`crate::server::ServerStage`]) on the driver's clock.

use super::{Plant, Props, chosen, new_number, num, switches, vector};
use crate::protocol::{Reply, Request};
use smfcouple_core::frame::Point;
use smfcouple_io::indi::xml::{Kind, Message, Perm, PropState, Rule, Value, Vector};

/// The device name.
pub const STAGE: &str = "smfcouple Stage";

/// Longest gap between position reports while moving, seconds (under the
/// 50 ms promised, with a 10 ms tick).
pub const REPORT_PERIOD: f64 = 0.04;
/// The watchdog timeout's range, seconds.
pub const WATCHDOG_RANGE: (f64, f64) = (0.01, 60.0);

const MAIN: &str = "Main Control";
const MOTION: &str = "Motion";

pub struct Stage {
    pub props: Props,
    pub connected: bool,
    /// When the position was last sent.
    last_report: f64,
    was_moving: bool,
}

impl Stage {
    pub fn new(plant: &Plant) -> Stage {
        let d = STAGE;
        let p = plant.stage.position();
        let mut props = Props {
            vectors: vec![
                super::driver_info(d, super::INTERFACE_AUX),
                switches(
                    d,
                    "CONNECTION",
                    "Connection",
                    MAIN,
                    Rule::OneOfMany,
                    &[
                        ("CONNECT", "Connect", false),
                        ("DISCONNECT", "Disconnect", true),
                    ],
                ),
                vector(
                    Kind::Number,
                    d,
                    "STAGE_POSITION",
                    "Position (px)",
                    MOTION,
                    Perm::Ro,
                    vec![
                        num("X", "X", p.x, -1e6, 1e6, "%.4f"),
                        num("Y", "Y", p.y, -1e6, 1e6, "%.4f"),
                    ],
                ),
                vector(
                    Kind::Number,
                    d,
                    "STAGE_VELOCITY",
                    "Velocity (px/s)",
                    MOTION,
                    Perm::Rw,
                    vec![
                        num("VX", "VX", 0.0, -1e6, 1e6, "%.4f"),
                        num("VY", "VY", 0.0, -1e6, 1e6, "%.4f"),
                    ],
                ),
                vector(
                    Kind::Number,
                    d,
                    "STAGE_HEARTBEAT",
                    "Heartbeat",
                    MOTION,
                    Perm::Rw,
                    vec![num("BEAT", "Beat", 0.0, -1e12, 1e12, "%g")],
                ),
                switches(
                    d,
                    "STAGE_ABORT",
                    "Abort",
                    MOTION,
                    Rule::AtMostOne,
                    &[("ABORT", "Abort", false)],
                ),
                limits_vector(plant),
                vector(
                    Kind::Number,
                    d,
                    "STAGE_WATCHDOG",
                    "Watchdog",
                    MOTION,
                    Perm::Rw,
                    vec![num(
                        "TIMEOUT",
                        "Timeout (s)",
                        plant.watchdog,
                        WATCHDOG_RANGE.0,
                        WATCHDOG_RANGE.1,
                        "%g",
                    )],
                ),
                switches(
                    d,
                    "REFERENCE_FIBERS",
                    "Reference fibers",
                    MAIN,
                    Rule::OneOfMany,
                    &[
                        ("REFS_ON", "On", plant.sim.refs_on()),
                        ("REFS_OFF", "Off", !plant.sim.refs_on()),
                    ],
                ),
            ],
        };
        for name in [
            "STAGE_POSITION",
            "STAGE_VELOCITY",
            "STAGE_WATCHDOG",
            "REFERENCE_FIBERS",
        ] {
            props.set_state(name, PropState::Ok, None);
        }
        Stage {
            props,
            connected: false,
            last_report: f64::NEG_INFINITY,
            was_moving: false,
        }
    }

    /// A client's `new*Vector` for this device.
    pub fn handle(&mut self, v: &Vector, plant: &mut Plant, now: f64) -> Vec<Message> {
        let Some(def) = self.props.get(&v.name).cloned() else {
            return vec![super::say(
                STAGE,
                format!("no property {} on {STAGE}", v.name),
            )];
        };
        if def.kind != v.kind || def.perm == Perm::Ro {
            return self.props.set_state(
                &v.name,
                PropState::Alert,
                Some(format!(
                    "{} is read-only or not a {} vector",
                    v.name,
                    v.kind.tag()
                )),
            );
        }
        if v.name != "CONNECTION" && !self.connected {
            return self.props.set_state(
                &v.name,
                PropState::Alert,
                Some(format!("{STAGE} is not connected")),
            );
        }
        match v.name.as_str() {
            "CONNECTION" => match chosen(&def, v).as_deref() {
                Some("CONNECT") => {
                    self.connected = true;
                    plant.stage.begin_session(now);
                    self.props
                        .select("CONNECTION", "CONNECT", PropState::Ok, None)
                }
                Some("DISCONNECT") => {
                    let mut out = self.stop(plant, now, "disconnected");
                    self.connected = false;
                    out.extend(self.props.select(
                        "CONNECTION",
                        "DISCONNECT",
                        PropState::Idle,
                        None,
                    ));
                    out
                }
                _ => self.props.set_state("CONNECTION", def.state, None),
            },
            "STAGE_VELOCITY" => self.velocity(&def, v, plant, now),
            "STAGE_HEARTBEAT" => {
                let mut out = Vec::new();
                self.resume(plant, now, &mut out);
                let beat = v.number("BEAT").filter(|b| b.is_finite()).unwrap_or(0.0);
                if plant.stage.watchdog_tripped() {
                    // A heartbeat keeps motion going; it does not restart it.
                    out.extend(self.props.set_numbers(
                        "STAGE_HEARTBEAT",
                        &[("BEAT", beat)],
                        PropState::Alert,
                        Some("the watchdog stopped the stage: a velocity moves it again".into()),
                    ));
                } else {
                    plant.stage.line(&Request::Heartbeat {}, now);
                    out.extend(self.props.set_numbers(
                        "STAGE_HEARTBEAT",
                        &[("BEAT", beat)],
                        PropState::Ok,
                        None,
                    ));
                }
                out
            }
            "STAGE_ABORT" => {
                let mut out = self.stop(plant, now, "aborted");
                out.extend(self.props.set(
                    "STAGE_ABORT",
                    &[("ABORT", Value::Switch(false))],
                    PropState::Ok,
                    None,
                ));
                out
            }
            "STAGE_WATCHDOG" => match new_number(&def, v, "TIMEOUT") {
                Ok(t) if (WATCHDOG_RANGE.0..=WATCHDOG_RANGE.1).contains(&t) => {
                    let mut out = self.stop(plant, now, "watchdog changed");
                    plant.set_watchdog(t, now);
                    out.extend(self.props.set_numbers(
                        "STAGE_WATCHDOG",
                        &[("TIMEOUT", t)],
                        PropState::Ok,
                        None,
                    ));
                    out
                }
                Ok(t) => self.props.set_state(
                    "STAGE_WATCHDOG",
                    PropState::Alert,
                    Some(format!(
                        "TIMEOUT {t} s: from {} to {} s",
                        WATCHDOG_RANGE.0, WATCHDOG_RANGE.1
                    )),
                ),
                Err(e) => self
                    .props
                    .set_state("STAGE_WATCHDOG", PropState::Alert, Some(e)),
            },
            "REFERENCE_FIBERS" => match chosen(&def, v).as_deref() {
                Some(on @ ("REFS_ON" | "REFS_OFF")) => {
                    plant.sim.set_refs(on == "REFS_ON");
                    self.props
                        .select("REFERENCE_FIBERS", on, PropState::Ok, None)
                }
                _ => self.props.set_state("REFERENCE_FIBERS", def.state, None),
            },
            _ => Vec::new(),
        }
    }

    /// A client speaks after a silence longer than the watchdog: the
    /// watchdog acts first (at its deadline), then a fresh session
    /// begins.
    fn resume(&mut self, plant: &mut Plant, now: f64, out: &mut Vec<Message>) {
        if plant.stage.silent_for(now) > plant.watchdog {
            out.extend(self.tick(plant, now));
            plant.stage.begin_session(now);
        }
    }

    fn velocity(&mut self, def: &Vector, v: &Vector, plant: &mut Plant, now: f64) -> Vec<Message> {
        let (vx, vy) = match (new_number(def, v, "VX"), new_number(def, v, "VY")) {
            (Ok(x), Ok(y)) => (x, y),
            (Err(e), _) | (_, Err(e)) => {
                return self
                    .props
                    .set_state("STAGE_VELOCITY", PropState::Alert, Some(e));
            }
        };
        let mut out = Vec::new();
        self.resume(plant, now, &mut out);
        match plant.stage.line(&Request::Velocity { vx, vy }, now) {
            Reply::Velocity { vx: ax, vy: ay } => {
                let clipped = (ax - vx).abs() > 1e-9 || (ay - vy).abs() > 1e-9;
                let moving = ax != 0.0 || ay != 0.0;
                let s = plant.stage.params();
                out.extend(self.props.set_numbers(
                    "STAGE_VELOCITY",
                    &[("VX", ax), ("VY", ay)],
                    if moving { PropState::Busy } else { PropState::Ok },
                    clipped.then(|| {
                        format!(
                            "({vx}, {vy}) px/s clipped to ({ax}, {ay}): speed limit {} px/s, travel [{}, {}] px",
                            s.max_speed, s.travel_min, s.travel_max
                        )
                    }),
                ));
                // The position now, and every REPORT_PERIOD while moving.
                out.extend(self.report(plant, now));
            }
            Reply::Error { detail, .. } => {
                out.extend(
                    self.props
                        .set_state("STAGE_VELOCITY", PropState::Alert, Some(detail)),
                );
            }
            _ => {}
        }
        out
    }

    /// Stop now and say why.
    pub fn stop(&mut self, plant: &mut Plant, now: f64, why: &str) -> Vec<Message> {
        let mut out = self.tick(plant, now);
        let was = plant.stage.moving();
        plant.stage.stop();
        out.extend(self.props.set_numbers(
            "STAGE_VELOCITY",
            &[("VX", 0.0), ("VY", 0.0)],
            PropState::Ok,
            was.then(|| format!("stage stopped: {why}")),
        ));
        out.extend(self.report(plant, now));
        out
    }

    /// Time passes: the stage moves on to `now`, the watchdog stops it
    /// when its client fell silent; the position is sent while moving and
    /// once it stopped.
    pub fn tick(&mut self, plant: &mut Plant, now: f64) -> Vec<Message> {
        let mut out = Vec::new();
        if plant.stage.tick(now) {
            out.extend(self.props.set_numbers(
                "STAGE_VELOCITY",
                &[("VX", 0.0), ("VY", 0.0)],
                PropState::Alert,
                Some(format!(
                    "no velocity or heartbeat for {} s: stage stopped (watchdog)",
                    plant.watchdog
                )),
            ));
        }
        let moving = plant.stage.moving();
        if (moving && now - self.last_report >= REPORT_PERIOD) || (self.was_moving && !moving) {
            out.extend(self.report(plant, now));
        }
        out
    }

    /// The position as it is now.
    pub fn report(&mut self, plant: &Plant, now: f64) -> Vec<Message> {
        let p: Point = plant.stage.position();
        let moving = plant.stage.moving();
        self.last_report = now;
        self.was_moving = moving;
        self.props.set_numbers(
            "STAGE_POSITION",
            &[("X", p.x), ("Y", p.y)],
            if moving {
                PropState::Busy
            } else {
                PropState::Ok
            },
            None,
        )
    }

    /// The simulator was rebuilt: new limits, the stage at its start.
    pub fn rebuilt(&mut self, plant: &Plant, now: f64) -> Vec<Message> {
        let mut out = Vec::new();
        if let Some(i) = self
            .props
            .vectors
            .iter()
            .position(|v| v.name == "STAGE_LIMITS")
        {
            self.props.vectors[i] = limits_vector(plant);
            out.extend(
                self.props
                    .set_numbers("STAGE_LIMITS", &[], PropState::Ok, None),
            );
        }
        let refs = plant.sim.refs_on();
        out.extend(self.props.select(
            "REFERENCE_FIBERS",
            if refs { "REFS_ON" } else { "REFS_OFF" },
            PropState::Ok,
            None,
        ));
        out.extend(self.report(plant, now));
        out
    }
}

fn limits_vector(plant: &Plant) -> Vector {
    let s = plant.stage.params();
    let mut v = vector(
        Kind::Number,
        STAGE,
        "STAGE_LIMITS",
        "Limits",
        MOTION,
        Perm::Ro,
        vec![
            num("MIN", "Travel min (px)", s.travel_min, -1e6, 1e6, "%g"),
            num("MAX", "Travel max (px)", s.travel_max, -1e6, 1e6, "%g"),
            num("VMAX", "Speed limit (px/s)", s.max_speed, 0.0, 1e6, "%g"),
        ],
    );
    v.state = PropState::Ok;
    v
}
