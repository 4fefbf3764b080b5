//! Frames from any INDI CCD: repeated exposures on its standard
//! properties (CCD_EXPOSURE, CCD_FRAME for a readout window), each FITS
//! BLOB decoded with the project's reader and its checks.
//!
//! The next exposure is asked for as soon as a BLOB arrives, before it is
//! decoded, so the camera is never idle while the frame is read. A camera
//! that goes away (the server, the driver, an exposure that never ends) is
//! reported as down with the reason, and connected again on the next call.

use super::client::{Address, Client, ClientError};
use crate::fits::{FitsReader, ReadOptions};
use smfcouple_core::frame::Frame;
use std::time::{Duration, Instant};

/// How the camera is run.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraOptions {
    /// Exposure time, seconds.
    pub exposure: f64,
    /// Readout window `(x0, y0, width, height)`, detector pixels; `None`
    /// for the full frame.
    pub window: Option<(u32, u32, u32, u32)>,
    /// How long past the exposure time a frame may take to arrive, seconds.
    pub timeout: f64,
    /// Time for connecting the server and the device, seconds.
    pub connect_timeout: f64,
    /// The FITS reader's limits for the frames.
    pub read: ReadOptions,
}

impl Default for CameraOptions {
    fn default() -> Self {
        Self {
            exposure: 0.01,
            window: None,
            timeout: 5.0,
            connect_timeout: 5.0,
            read: ReadOptions::default(),
        }
    }
}

/// What one call for a frame gives.
#[derive(Debug)]
pub enum Shot {
    Frame(Box<Frame>),
    /// A BLOB arrived but is no usable frame: that frame is lost, the
    /// camera is fine.
    Problem(String),
    /// The camera is unreachable or silent: no frame until it is back.
    Down(String),
}

/// An INDI camera as a source of frames.
pub struct IndiCamera {
    addr: Address,
    opts: CameraOptions,
    client: Option<Client>,
    /// An exposure has been asked for and not yet delivered.
    pending: bool,
    received: u64,
    start: Option<Instant>,
    /// The last frame's time and arrival, and what is added to a camera's
    /// own times so that they never run backwards (a restarted driver
    /// counts from zero again).
    last: Option<(f64, Instant)>,
    t_offset: f64,
}

impl IndiCamera {
    pub fn new(addr: Address, opts: CameraOptions) -> Self {
        Self {
            addr,
            opts,
            client: None,
            pending: false,
            received: 0,
            start: None,
            last: None,
            t_offset: 0.0,
        }
    }

    pub fn address(&self) -> &Address {
        &self.addr
    }

    pub fn options(&self) -> &CameraOptions {
        &self.opts
    }

    fn open(&self) -> Result<Client, ClientError> {
        let t = Duration::from_secs_f64(self.opts.connect_timeout);
        let dev = self.addr.device.as_str();
        let c = Client::connect(&self.addr.host, self.addr.port, t)?;
        c.watch(dev, true)?;
        c.connect_device(dev, t)?;
        c.wait_property(dev, "CCD_EXPOSURE", t)?;
        // Raw frames: a compressed BLOB (".fits.z") is not a FITS file.
        // The members as the device names them: INDI_ENABLED/INDI_DISABLED
        // since libindi 1.9.5, CCD_COMPRESS/CCD_RAW before.
        if let Some(v) = c.property(dev, "CCD_COMPRESSION") {
            let (on, off) = if v.member("INDI_DISABLED").is_some() {
                ("INDI_ENABLED", "INDI_DISABLED")
            } else {
                ("CCD_COMPRESS", "CCD_RAW")
            };
            c.set_switches(dev, "CCD_COMPRESSION", &[(on, false), (off, true)])?;
        }
        if let Some((x, y, w, h)) = self.opts.window {
            c.wait_property(dev, "CCD_FRAME", t)?;
            c.set_numbers(
                dev,
                "CCD_FRAME",
                &[
                    ("X", f64::from(x)),
                    ("Y", f64::from(y)),
                    ("WIDTH", f64::from(w)),
                    ("HEIGHT", f64::from(h)),
                ],
            )?;
        }
        c.clear_blobs(dev);
        Ok(c)
    }

    fn expose(&mut self) -> Result<(), ClientError> {
        if let Some(c) = &self.client {
            c.set_numbers(
                &self.addr.device,
                "CCD_EXPOSURE",
                &[("CCD_EXPOSURE_VALUE", self.opts.exposure)],
            )?;
            self.pending = true;
        }
        Ok(())
    }

    fn down(&mut self, why: String) -> Shot {
        self.client = None;
        self.pending = false;
        Shot::Down(why)
    }

    /// The next frame. Blocks up to the exposure time plus the timeout.
    pub fn next_frame(&mut self) -> Shot {
        self.next_frame_until(|| false)
    }

    /// [`IndiCamera::next_frame`], giving up within 50 ms once `stopped`
    /// says so (the run is ending: an exposure in progress is not waited for).
    pub fn next_frame_until(&mut self, stopped: impl Fn() -> bool) -> Shot {
        if self.client.as_ref().is_some_and(|c| c.closed().is_some()) {
            let why = self
                .client
                .as_ref()
                .and_then(|c| c.closed())
                .unwrap_or_default();
            return self.down(format!("camera {}: {why}", self.addr));
        }
        if self.client.is_none() {
            match self.open() {
                Ok(c) => self.client = Some(c),
                Err(e) => {
                    // Not a busy loop on a server that refuses at once.
                    std::thread::sleep(Duration::from_millis(200));
                    return self.down(format!("camera {}: {e}", self.addr));
                }
            }
        }
        if !self.pending
            && let Err(e) = self.expose()
        {
            return self.down(format!("camera {}: {e}", self.addr));
        }
        let wait = Duration::from_secs_f64(self.opts.exposure + self.opts.timeout);
        let dev = self.addr.device.clone();
        let deadline = Instant::now() + wait;
        let got = loop {
            let Some(c) = &self.client else {
                return self.down(format!("camera {}: not connected", self.addr));
            };
            // A driver that dies under indiserver shows as its properties
            // being deleted: noticed now, not at the timeout.
            if c.property(&dev, "CCD_EXPOSURE").is_none() {
                return self.down(format!(
                    "camera {}: the device is gone from the server",
                    self.addr
                ));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            match c.take_blob(&dev, left.min(Duration::from_millis(50))) {
                Ok(None) if !left.is_zero() && !stopped() => continue,
                r => break r,
            }
        };
        if stopped() && !matches!(got, Ok(Some(_))) {
            return Shot::Down(format!("camera {}: the run ended", self.addr));
        }
        let blob = match got {
            Ok(Some(b)) => b,
            Ok(None) => {
                return self.down(format!(
                    "camera {}: no frame within {:.1} s of asking for a {} s exposure",
                    self.addr,
                    wait.as_secs_f64(),
                    self.opts.exposure
                ));
            }
            Err(e) => return self.down(format!("camera {}: {e}", self.addr)),
        };
        self.pending = false;
        // The next exposure runs while this frame is read.
        if let Err(e) = self.expose() {
            return self.down(format!("camera {}: {e}", self.addr));
        }
        let k = self.received;
        self.received += 1;
        let start = *self.start.get_or_insert(blob.at);
        let name = format!("{} frame {k}", self.addr);
        if !blob.format.starts_with(".fits") || blob.format.ends_with(".z") {
            return Shot::Problem(format!(
                "{name}: BLOB format '{}' is not an uncompressed FITS file",
                blob.format
            ));
        }
        let frame = FitsReader::from_bytes(&name, blob.data, &self.opts.read)
            .and_then(|mut r| r.read_frame(0));
        match frame {
            Ok(mut f) => {
                // Frames are numbered as they arrive; a camera that keeps no
                // time of its own is given the arrival time.
                f.meta.index = k;
                if f.meta.t == 0.0 && k > 0 {
                    f.meta.t = (blob.at - start).as_secs_f64();
                }
                f.meta.t += self.t_offset;
                if let Some((t0, at0)) = self.last
                    && f.meta.t <= t0
                {
                    // The camera's clock went back: carry on from the last
                    // frame by the time that passed between arrivals.
                    let t = t0
                        + blob
                            .at
                            .saturating_duration_since(at0)
                            .as_secs_f64()
                            .max(1e-6);
                    self.t_offset += t - f.meta.t;
                    f.meta.t = t;
                }
                self.last = Some((f.meta.t, blob.at));
                if f.meta.exptime == 0.0 {
                    f.meta.exptime = self.opts.exposure;
                }
                f.meta.source = Some(smfcouple_core::frame::Origin::Camera(name));
                Shot::Frame(Box::new(f))
            }
            Err(e) => Shot::Problem(e.to_string()),
        }
    }
}
