//! The `smfcouple Camera` device: INDI's standard CCD properties over the
//! simulator (see the table in [`super`]). An exposure runs on the given
//! clock; at its end the simulator renders one frame (one
//! `Simulator::step`) with the fiber where the stage is then, and the
//! frame goes out as a FITS BLOB with the keys `smfcouple simulate` writes.

use super::{DriverError, Plant, Props, Settings, chosen, new_number, num, switches, vector};
use smfcouple_core::frame::Frame;
use smfcouple_io::fits::scene_keys;
use smfcouple_io::fits::{HeaderKey, KeyValue, PixelType, WriteOptions, write_frame};
use smfcouple_io::indi::xml::{Kind, Member, Message, Perm, PropState, Rule, Value, Vector};
use smfcouple_io::record::Window;
use std::sync::atomic::{AtomicU64, Ordering};

/// The device name.
pub const CAMERA: &str = "smfcouple Camera";
pub const SIM_SCENE: &str = "SIM_SCENE";
pub const SIM_SETTINGS: &str = "SIM_SETTINGS";
pub const SIM_FRAMES: &str = "SIM_FRAMES";

/// Longest exposure, seconds.
pub const MAX_EXPOSURE: f64 = 3600.0;
/// Nominal pixel pitch, µm (the simulator has none).
const PIXEL_SIZE: f64 = 5.0;
/// Smallest readout window side, pixels.
const MIN_WINDOW: f64 = 8.0;
/// Flat-field level, as a fraction of saturation.
const FLAT_LEVEL: f64 = 0.4;

const MAIN: &str = "Main Control";
const INFO: &str = "Image Info";
const SIM: &str = "Simulator";

/// What a frame collects.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameType {
    Light,
    Bias,
    Dark,
    Flat,
}

impl FrameType {
    const ALL: [(FrameType, &'static str, &'static str); 4] = [
        (FrameType::Light, "FRAME_LIGHT", "Light Frame"),
        (FrameType::Bias, "FRAME_BIAS", "Bias Frame"),
        (FrameType::Dark, "FRAME_DARK", "Dark Frame"),
        (FrameType::Flat, "FRAME_FLAT", "Flat Field"),
    ];

    fn member(self) -> &'static str {
        Self::ALL.iter().find(|e| e.0 == self).map_or("", |e| e.1)
    }

    /// The FITS IMAGETYP value.
    fn label(self) -> &'static str {
        Self::ALL.iter().find(|e| e.0 == self).map_or("", |e| e.2)
    }

    fn from_member(s: &str) -> Option<FrameType> {
        Self::ALL.iter().find(|e| e.1 == s).map(|e| e.0)
    }
}

/// A running exposure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Exposure {
    pub start: f64,
    pub end: f64,
    pub duration: f64,
    /// When the remaining time was last sent.
    reported: f64,
}

pub struct Camera {
    pub props: Props,
    pub connected: bool,
    pub exposure: Option<Exposure>,
    pub frame_type: FrameType,
    /// The readout window; `None`: the whole detector.
    pub window: Option<Window>,
    /// Frames sent.
    pub frames: u64,
    /// Each frame carries the simulator's star fields (the coupling
    /// figures need them; a real camera sends pixels only).
    pub star_fields: bool,
    /// Pixels as unsigned 16-bit integers (as most cameras give them)
    /// rather than float32.
    pub u16_pixels: bool,
}

fn size(plant: &Plant) -> usize {
    plant.sim.scene().size
}

impl Camera {
    pub fn new(plant: &Plant, settings: &Settings) -> Camera {
        let n = size(plant) as f64;
        let d = CAMERA;
        let mut blob = vector(
            Kind::Blob,
            d,
            "CCD1",
            "Image",
            INFO,
            Perm::Ro,
            vec![Member::labelled(
                "CCD1",
                "Image",
                Value::Blob {
                    format: ".fits".into(),
                    data: Vec::new(),
                },
            )],
        );
        blob.state = PropState::Idle;
        let props = Props {
            vectors: vec![
                super::driver_info(d, super::INTERFACE_CCD),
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
                    "CCD_EXPOSURE",
                    "Expose",
                    MAIN,
                    Perm::Rw,
                    vec![num(
                        "CCD_EXPOSURE_VALUE",
                        "Duration (s)",
                        0.0,
                        0.0,
                        MAX_EXPOSURE,
                        "%.3f",
                    )],
                ),
                switches(
                    d,
                    "CCD_ABORT_EXPOSURE",
                    "Abort",
                    MAIN,
                    Rule::AtMostOne,
                    &[("ABORT", "Abort", false)],
                ),
                vector(
                    Kind::Number,
                    d,
                    "CCD_FRAME",
                    "Frame",
                    INFO,
                    Perm::Rw,
                    vec![
                        num("X", "Left", 0.0, 0.0, n - MIN_WINDOW, "%.0f"),
                        num("Y", "Top", 0.0, 0.0, n - MIN_WINDOW, "%.0f"),
                        num("WIDTH", "Width", n, MIN_WINDOW, n, "%.0f"),
                        num("HEIGHT", "Height", n, MIN_WINDOW, n, "%.0f"),
                    ],
                ),
                vector(
                    Kind::Number,
                    d,
                    "CCD_BINNING",
                    "Binning",
                    INFO,
                    Perm::Rw,
                    vec![
                        num("HOR_BIN", "X", 1.0, 1.0, 1.0, "%.0f"),
                        num("VER_BIN", "Y", 1.0, 1.0, 1.0, "%.0f"),
                    ],
                ),
                info_vector(n),
                switches(
                    d,
                    "CCD_FRAME_TYPE",
                    "Frame Type",
                    INFO,
                    Rule::OneOfMany,
                    &FrameType::ALL.map(|(t, m, l)| (m, l, t == FrameType::Light)),
                ),
                switches(
                    d,
                    "CCD_COMPRESSION",
                    "Compression",
                    INFO,
                    Rule::OneOfMany,
                    &[
                        ("INDI_ENABLED", "Compress", false),
                        ("INDI_DISABLED", "Raw", true),
                    ],
                ),
                blob,
                switches(
                    d,
                    SIM_FRAMES,
                    "Frames",
                    SIM,
                    Rule::AnyOfMany,
                    &[
                        ("STAR_FIELDS", "Star fields", true),
                        ("U16_PIXELS", "16-bit pixels", false),
                    ],
                ),
                vector(
                    Kind::Text,
                    d,
                    "ACTIVE_DEVICES",
                    "Snoop devices",
                    SIM,
                    Perm::Rw,
                    vec![Member::labelled(
                        "ACTIVE_TELESCOPE",
                        "Telescope",
                        Value::Text(String::new()),
                    )],
                ),
                vector(
                    Kind::Number,
                    d,
                    super::mount::SIM_MOUNT,
                    "Mount",
                    SIM,
                    Perm::Rw,
                    vec![
                        num(
                            "PLATE_SCALE",
                            "Plate scale (arcsec/px)",
                            super::mount::DEFAULT_PLATE_SCALE,
                            1e-4,
                            100.0,
                            "%g",
                        ),
                        num(
                            "ANGLE",
                            "North from +y, to -x (deg)",
                            0.0,
                            -360.0,
                            360.0,
                            "%g",
                        ),
                    ],
                ),
                vector(
                    Kind::Text,
                    d,
                    SIM_SCENE,
                    "Scene",
                    SIM,
                    Perm::Rw,
                    vec![Member::labelled(
                        "SCENE",
                        "Preset or TOML file",
                        Value::Text(settings.scene.clone()),
                    )],
                ),
                vector(
                    Kind::Number,
                    d,
                    SIM_SETTINGS,
                    "Settings",
                    SIM,
                    Perm::Rw,
                    vec![
                        num(
                            "SEED",
                            "Seed",
                            settings.seed as f64,
                            0.0,
                            9.007_199_254_740_992e15,
                            "%.0f",
                        ),
                        num(
                            "FRAME_PERIOD",
                            "Frame period (s)",
                            plant.sim.frame_period(),
                            1e-4,
                            60.0,
                            "%g",
                        ),
                    ],
                ),
            ],
        };
        let mut c = Camera {
            props,
            connected: false,
            exposure: None,
            frame_type: FrameType::Light,
            window: None,
            frames: 0,
            star_fields: true,
            u16_pixels: false,
        };
        for name in [
            SIM_SCENE,
            SIM_SETTINGS,
            SIM_FRAMES,
            "ACTIVE_DEVICES",
            super::mount::SIM_MOUNT,
            "CCD_INFO",
            "CCD_FRAME",
            "CCD_BINNING",
        ] {
            c.props.set_state(name, PropState::Ok, None);
        }
        c
    }

    pub fn exposing(&self) -> bool {
        self.exposure.is_some()
    }

    /// When the running exposure ends, if by `now`.
    pub fn due(&self, now: f64) -> Option<f64> {
        self.exposure.filter(|e| now >= e.end).map(|e| e.end)
    }

    /// A client's `new*Vector` for this device.
    pub fn handle(&mut self, v: &Vector, plant: &mut Plant, now: f64) -> Vec<Message> {
        let Some(def) = self.props.get(&v.name).cloned() else {
            return vec![super::say(
                CAMERA,
                format!("no property {} on {CAMERA}", v.name),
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
        match v.name.as_str() {
            "CONNECTION" => match chosen(&def, v).as_deref() {
                Some("CONNECT") => {
                    self.connected = true;
                    self.props
                        .select("CONNECTION", "CONNECT", PropState::Ok, None)
                }
                Some("DISCONNECT") => {
                    let mut out = self.abort("disconnected");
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
            "CCD_EXPOSURE" => self.expose(&def, v, now),
            "CCD_ABORT_EXPOSURE" => {
                let mut out = self.abort("aborted");
                out.extend(self.props.set(
                    "CCD_ABORT_EXPOSURE",
                    &[("ABORT", Value::Switch(false))],
                    PropState::Ok,
                    None,
                ));
                out
            }
            "CCD_FRAME" => self.set_window(&def, v, plant),
            "CCD_BINNING" => {
                let h = new_number(&def, v, "HOR_BIN");
                let w = new_number(&def, v, "VER_BIN");
                let (state, msg) = match (h, w) {
                    (Ok(1.0), Ok(1.0)) => (PropState::Ok, None),
                    (h, w) => (
                        PropState::Alert,
                        Some(format!(
                            "binning {}×{}: only 1×1 is supported",
                            h.map_or("?".into(), |x| x.to_string()),
                            w.map_or("?".into(), |x| x.to_string())
                        )),
                    ),
                };
                self.props.set_numbers(
                    "CCD_BINNING",
                    &[("HOR_BIN", 1.0), ("VER_BIN", 1.0)],
                    state,
                    msg,
                )
            }
            "CCD_FRAME_TYPE" => match chosen(&def, v).as_deref().and_then(FrameType::from_member) {
                Some(t) => {
                    self.frame_type = t;
                    self.props
                        .select("CCD_FRAME_TYPE", t.member(), PropState::Ok, None)
                }
                None => self.props.set_state(
                    "CCD_FRAME_TYPE",
                    PropState::Alert,
                    Some("no frame type chosen".into()),
                ),
            },
            SIM_FRAMES => {
                if let Some(on) = v.switch("STAR_FIELDS") {
                    self.star_fields = on;
                }
                if let Some(on) = v.switch("U16_PIXELS") {
                    self.u16_pixels = on;
                }
                let mut out = self.props.set(
                    SIM_FRAMES,
                    &[
                        ("STAR_FIELDS", Value::Switch(self.star_fields)),
                        ("U16_PIXELS", Value::Switch(self.u16_pixels)),
                    ],
                    PropState::Ok,
                    None,
                );
                let bits = if self.u16_pixels { 16.0 } else { 32.0 };
                out.extend(self.props.set_numbers(
                    "CCD_INFO",
                    &[("CCD_BITSPERPIXEL", bits)],
                    PropState::Ok,
                    None,
                ));
                out
            }
            // libindi's names since 1.9.5; the older CCD_COMPRESS and
            // CCD_RAW are taken as the same.
            "CCD_COMPRESSION" => match chosen(&def, &compression_names(v)).as_deref() {
                Some("INDI_DISABLED") => {
                    self.props
                        .select("CCD_COMPRESSION", "INDI_DISABLED", PropState::Ok, None)
                }
                _ => self.props.select(
                    "CCD_COMPRESSION",
                    "INDI_DISABLED",
                    PropState::Alert,
                    Some("frames are sent raw only".into()),
                ),
            },
            _ => Vec::new(),
        }
    }

    fn expose(&mut self, def: &Vector, v: &Vector, now: f64) -> Vec<Message> {
        let alert = |c: &mut Self, state, text: String| {
            c.props.set_state("CCD_EXPOSURE", state, Some(text))
        };
        if !self.connected {
            return alert(self, PropState::Alert, format!("{CAMERA} is not connected"));
        }
        if self.exposing() {
            return alert(
                self,
                PropState::Busy,
                "an exposure is running: abort it first".into(),
            );
        }
        let d = match new_number(def, v, "CCD_EXPOSURE_VALUE") {
            Ok(d) if (0.0..=MAX_EXPOSURE).contains(&d) => d,
            Ok(d) => {
                return alert(
                    self,
                    PropState::Alert,
                    format!("exposure {d} s: from 0 to {MAX_EXPOSURE} s"),
                );
            }
            Err(e) => return alert(self, PropState::Alert, e),
        };
        self.exposure = Some(Exposure {
            start: now,
            end: now + d,
            duration: d,
            reported: now,
        });
        self.props.set_numbers(
            "CCD_EXPOSURE",
            &[("CCD_EXPOSURE_VALUE", d)],
            PropState::Busy,
            None,
        )
    }

    /// Cancel the running exposure (no frame).
    fn abort(&mut self, why: &str) -> Vec<Message> {
        if self.exposure.take().is_none() {
            return Vec::new();
        }
        self.props.set_numbers(
            "CCD_EXPOSURE",
            &[("CCD_EXPOSURE_VALUE", 0.0)],
            PropState::Idle,
            Some(format!("exposure {why}")),
        )
    }

    fn set_window(&mut self, def: &Vector, v: &Vector, plant: &Plant) -> Vec<Message> {
        let n = size(plant) as f64;
        let vals: Result<Vec<f64>, String> = ["X", "Y", "WIDTH", "HEIGHT"]
            .iter()
            .map(|m| new_number(def, v, m))
            .collect();
        let checked = vals.and_then(|v| {
            let (x, y, w, h) = (v[0], v[1], v[2], v[3]);
            let whole = v.iter().all(|a| a.fract() == 0.0 && *a >= 0.0);
            if !whole {
                Err(format!(
                    "window {x},{y} {w}×{h}: whole pixels, not negative"
                ))
            } else if w < MIN_WINDOW || h < MIN_WINDOW {
                Err(format!(
                    "window {w}×{h}: at least {MIN_WINDOW}×{MIN_WINDOW} pixels"
                ))
            } else if x + w > n || y + h > n {
                Err(format!(
                    "window {x},{y} {w}×{h} does not fit the {n}×{n} detector"
                ))
            } else {
                Ok((x, y, w, h))
            }
        });
        if self.exposing() {
            return self.props.set_state(
                "CCD_FRAME",
                PropState::Alert,
                Some("an exposure is running: the window stays".into()),
            );
        }
        match checked {
            Err(e) => self.props.set_state("CCD_FRAME", PropState::Alert, Some(e)),
            Ok((x, y, w, h)) => {
                let full = x == 0.0 && y == 0.0 && w == n && h == n;
                self.window = (!full).then_some(Window {
                    x0: x as usize,
                    y0: y as usize,
                    width: w as usize,
                    height: h as usize,
                });
                self.props.set_numbers(
                    "CCD_FRAME",
                    &[("X", x), ("Y", y), ("WIDTH", w), ("HEIGHT", h)],
                    PropState::Ok,
                    None,
                )
            }
        }
    }

    /// The remaining time of a running exposure, once a second.
    pub fn tick(&mut self, now: f64) -> Vec<Message> {
        let Some(e) = &mut self.exposure else {
            return Vec::new();
        };
        if now - e.reported < 1.0 {
            return Vec::new();
        }
        e.reported = now;
        let left = (e.end - now).max(0.0);
        self.props.set_numbers(
            "CCD_EXPOSURE",
            &[("CCD_EXPOSURE_VALUE", left)],
            PropState::Busy,
            None,
        )
    }

    /// The exposure ended (the stage brought up to its end): render,
    /// encode and send the frame.
    pub fn complete(&mut self, plant: &mut Plant) -> Vec<Message> {
        let Some(e) = self.exposure.take() else {
            return Vec::new();
        };
        match self.capture(plant, &e) {
            Ok(bytes) => {
                self.frames += 1;
                let mut blob = self
                    .props
                    .get("CCD1")
                    .cloned()
                    .unwrap_or_else(|| Vector::new(Kind::Blob, CAMERA, "CCD1", Vec::new()));
                blob.state = PropState::Ok;
                blob.timestamp = None;
                blob.members = vec![Member::new(
                    "CCD1",
                    Value::Blob {
                        format: ".fits".into(),
                        data: bytes,
                    },
                )];
                let mut out = vec![Message::Set(blob)];
                out.extend(self.props.set_numbers(
                    "CCD_EXPOSURE",
                    &[("CCD_EXPOSURE_VALUE", 0.0)],
                    PropState::Ok,
                    None,
                ));
                out
            }
            Err(err) => self.props.set_numbers(
                "CCD_EXPOSURE",
                &[("CCD_EXPOSURE_VALUE", 0.0)],
                PropState::Alert,
                Some(format!("frame lost: {err}")),
            ),
        }
    }

    /// One simulator step with the fiber where the stage is, as FITS bytes.
    fn capture(&self, plant: &mut Plant, e: &Exposure) -> Result<Vec<u8>, DriverError> {
        plant.sim.set_stage_position(plant.stage.position());
        let frame = plant.sim.step();
        let mut frame = self.develop(frame, plant, e);
        if !self.star_fields {
            frame.fields.clear();
        }
        let mut keys = scene_keys(plant.sim.scene());
        keys.push(HeaderKey::new(
            "IMAGETYP",
            KeyValue::Str(self.frame_type.label().into()),
            "frame type",
        ));
        let frame = match &self.window {
            Some(w) => {
                keys.extend(w.keys());
                w.crop(&frame)?
            }
            None => frame,
        };
        let opts = WriteOptions {
            extra_keys: keys,
            dtype: if self.u16_pixels {
                PixelType::U16
            } else {
                PixelType::F32
            },
            ..WriteOptions::default()
        };
        fits_bytes(&frame, &opts)
    }

    /// The frame as the frame type collects it.
    fn develop(&self, mut frame: Frame, plant: &mut Plant, e: &Exposure) -> Frame {
        frame.meta.exptime = e.duration;
        let level = match self.frame_type {
            FrameType::Light => return frame,
            FrameType::Bias | FrameType::Dark => 0.0,
            FrameType::Flat => (FLAT_LEVEL * plant.sim.detector().params.saturation) as f32,
        };
        frame.image.fill(level);
        plant.sim.detector().apply(&mut frame.image, &mut plant.rng);
        frame.fields.clear();
        frame.meta.refs_on = Some(false);
        frame
    }

    /// The simulator was rebuilt: the detector's size, the whole window,
    /// the settings as they are now.
    pub fn rebuilt(&mut self, plant: &Plant, settings: &Settings) -> Vec<Message> {
        let n = size(plant) as f64;
        self.window = None;
        let mut out = Vec::new();
        if let Some(i) = self.props.vectors.iter().position(|v| v.name == "CCD_INFO") {
            self.props.vectors[i] = info_vector(n);
            self.props.vectors[i].state = PropState::Ok;
            if self.u16_pixels
                && let Some(m) = self.props.vectors[i]
                    .members
                    .iter_mut()
                    .find(|m| m.name == "CCD_BITSPERPIXEL")
                && let Value::Number { value, .. } = &mut m.value
            {
                *value = 16.0;
            }
            // A range changed: define it again.
            out.push(Message::Def(self.props.vectors[i].clone()));
        }
        if let Some(f) = self
            .props
            .vectors
            .iter_mut()
            .find(|v| v.name == "CCD_FRAME")
        {
            for m in &mut f.members {
                if let Value::Number { min, max, .. } = &mut m.value {
                    if m.name == "X" || m.name == "Y" {
                        *max = n - MIN_WINDOW;
                    } else {
                        *max = n;
                        *min = MIN_WINDOW;
                    }
                }
            }
            out.push(Message::Def(f.clone()));
        }
        out.extend(self.props.set_numbers(
            "CCD_FRAME",
            &[("X", 0.0), ("Y", 0.0), ("WIDTH", n), ("HEIGHT", n)],
            PropState::Ok,
            None,
        ));
        out.extend(self.props.set(
            SIM_SCENE,
            &[("SCENE", Value::Text(settings.scene.clone()))],
            PropState::Ok,
            None,
        ));
        out.extend(self.props.set_numbers(
            SIM_SETTINGS,
            &[
                ("SEED", settings.seed as f64),
                ("FRAME_PERIOD", plant.sim.frame_period()),
            ],
            PropState::Ok,
            Some(format!(
                "simulator rebuilt: scene {}, seed {}, frame period {} s",
                plant.sim.scene().name,
                settings.seed,
                plant.sim.frame_period()
            )),
        ));
        out
    }
}

fn info_vector(n: f64) -> Vector {
    let mut v = vector(
        Kind::Number,
        CAMERA,
        "CCD_INFO",
        "CCD Information",
        INFO,
        Perm::Ro,
        vec![
            num("CCD_MAX_X", "Max. Width", n, 1.0, 16384.0, "%.0f"),
            num("CCD_MAX_Y", "Max. Height", n, 1.0, 16384.0, "%.0f"),
            num(
                "CCD_PIXEL_SIZE",
                "Pixel size (um)",
                PIXEL_SIZE,
                0.0,
                100.0,
                "%.2f",
            ),
            num(
                "CCD_PIXEL_SIZE_X",
                "Pixel size X",
                PIXEL_SIZE,
                0.0,
                100.0,
                "%.2f",
            ),
            num(
                "CCD_PIXEL_SIZE_Y",
                "Pixel size Y",
                PIXEL_SIZE,
                0.0,
                100.0,
                "%.2f",
            ),
            num(
                "CCD_BITSPERPIXEL",
                "Bits per pixel",
                32.0,
                8.0,
                64.0,
                "%.0f",
            ),
        ],
    );
    v.state = PropState::Ok;
    v
}

/// The frame as a FITS file's bytes (written to a temporary file with the
/// tool's one writer, read back, removed).
pub fn fits_bytes(frame: &Frame, opts: &WriteOptions) -> Result<Vec<u8>, DriverError> {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let path = std::env::temp_dir().join(format!(
        "smfcouple-indi-{}-{}.fits",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    write_frame(&path, frame, opts)?;
    let bytes = std::fs::read(&path).map_err(|e| DriverError::TempFile {
        file: path.display().to_string(),
        reason: e.to_string(),
    });
    let _ = std::fs::remove_file(&path);
    bytes
}

/// A `CCD_COMPRESSION` write with libindi's pre-1.9.5 member names
/// (`CCD_COMPRESS`, `CCD_RAW`) renamed to the current ones.
fn compression_names(v: &Vector) -> Vector {
    let mut v = v.clone();
    for m in &mut v.members {
        match m.name.as_str() {
            "CCD_COMPRESS" => m.name = "INDI_ENABLED".into(),
            "CCD_RAW" => m.name = "INDI_DISABLED".into(),
            _ => {}
        }
    }
    v
}
