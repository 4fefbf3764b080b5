//! Recording a run: every frame as a FITS file with its keys (and the
//! scene's) in the layout of [`crate::fits`], and the run's telemetry
//! as CSV beside them, so the run can be replayed and compared later.
//!
//! Layout of a recording directory: `frame_00000.fits`, `frame_00001.fits`,
//! … (FRAMENUM in the name, 5 digits) and `telemetry.csv`.
//!
//! A recording may keep only a window of the detector, as a camera reads
//! out a region of interest: the files are then that smaller camera's
//! frames, and every position in them — the frame keys FIBERX/FIBERY and
//! the telemetry's star, fiber and true-fiber columns — is in the window's
//! pixels. LTV1/LTV2 (IRAF's image = physical + LTV) give the window's
//! place on the detector, so ds9's physical coordinates are the detector's;
//! the scene keys (STARX0, …) stay in detector pixels.

use crate::fits::{FitsError, HeaderKey, KeyValue, WriteOptions, write_frame};
use crate::telemetry::{TelemetryError, TelemetryWriter};
use smfcouple_core::frame::{Frame, Point};
use smfcouple_core::telemetry::TelemetryRow;
use std::path::{Path, PathBuf};

/// The telemetry file of a recording.
pub const TELEMETRY_FILE: &str = "telemetry.csv";
/// The run's state changes, one JSON object a line ([`smfcouple_core::events::Event`]).
pub const EVENTS_FILE: &str = "events.jsonl";

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{dir}: cannot create the recording directory: {reason}")]
    Dir { dir: String, reason: String },
    #[error(transparent)]
    Fits(#[from] FitsError),
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
    #[error(
        "frame {frame}: the recording window x {x0}..{x1}, y {y0}..{y1} does not fit its {nx}×{ny} image"
    )]
    Window {
        frame: u64,
        x0: usize,
        x1: usize,
        y0: usize,
        y1: usize,
        nx: usize,
        ny: usize,
    },
    #[error("frame {frame}: a recording window keeps no star fields (leave them out)")]
    WindowFields { frame: u64 },
    #[error("{file}: cannot write the event log: {reason}")]
    Events { file: String, reason: String },
}

/// The part of the detector a recording keeps: columns `x0..x0 + width`,
/// rows `y0..y0 + height` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub x0: usize,
    pub y0: usize,
    pub width: usize,
    pub height: usize,
}

impl Window {
    /// `X0,Y0,WIDTH,HEIGHT` (0-based corner, pixels).
    pub fn parse(s: &str) -> Result<Window, String> {
        let v: Vec<usize> = s
            .split(',')
            .map(|p| p.trim().parse::<usize>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("'{s}' is not X0,Y0,WIDTH,HEIGHT in whole pixels"))?;
        match v[..] {
            [x0, y0, width, height] if width >= 8 && height >= 8 => Ok(Window {
                x0,
                y0,
                width,
                height,
            }),
            [_, _, _, _] => Err(format!("'{s}': a window is at least 8×8 pixels")),
            _ => Err(format!("'{s}' is not X0,Y0,WIDTH,HEIGHT (four numbers)")),
        }
    }

    /// The window's corner as a shift of positions, detector → window.
    fn shift(&self) -> Point {
        Point::new(self.x0 as f64, self.y0 as f64)
    }

    /// `frame` as the window sees it (no star fields).
    pub fn crop(&self, frame: &Frame) -> Result<Frame, RecordError> {
        let (ny, nx) = frame.image.dim();
        let (x1, y1) = (self.x0 + self.width, self.y0 + self.height);
        if x1 > nx || y1 > ny {
            return Err(RecordError::Window {
                frame: frame.meta.index,
                x0: self.x0,
                x1,
                y0: self.y0,
                y1,
                nx,
                ny,
            });
        }
        let image = frame
            .image
            .slice(ndarray::s![self.y0..y1, self.x0..x1])
            .to_owned();
        let mut meta = frame.meta.clone();
        meta.fiber = meta.fiber.map(|p| p - self.shift());
        Ok(Frame {
            meta,
            image,
            fields: Vec::new(),
        })
    }

    /// A telemetry row in the window's pixels.
    pub fn row(&self, row: &TelemetryRow) -> TelemetryRow {
        let (dx, dy) = (self.x0 as f64, self.y0 as f64);
        TelemetryRow {
            star_x: row.star_x - dx,
            star_y: row.star_y - dy,
            fiber_x: row.fiber_x - dx,
            fiber_y: row.fiber_y - dy,
            true_fiber_x: row.true_fiber_x - dx,
            true_fiber_y: row.true_fiber_y - dy,
            ..row.clone()
        }
    }

    /// The keys that place the window on the detector.
    pub fn keys(&self) -> Vec<HeaderKey> {
        vec![
            HeaderKey::new(
                "LTV1",
                KeyValue::F64(-(self.x0 as f64)),
                "image x = detector x + LTV1 (readout window)",
            ),
            HeaderKey::new(
                "LTV2",
                KeyValue::F64(-(self.y0 as f64)),
                "image y = detector y + LTV2 (readout window)",
            ),
        ]
    }
}

/// Writes a run as it goes.
pub struct Recorder {
    dir: PathBuf,
    opts: WriteOptions,
    /// Keep the stars' complex fields (coupling can then be computed on
    /// replay; they dominate the size of a recording).
    pub fields: bool,
    telemetry: TelemetryWriter,
    frames: usize,
    window: Option<Window>,
}

impl Recorder {
    /// Creates `dir` if needed; frames are written with `opts`.
    pub fn create(dir: impl AsRef<Path>, opts: WriteOptions) -> Result<Self, RecordError> {
        let dir = dir.as_ref().to_path_buf();
        std::fs::create_dir_all(&dir).map_err(|e| RecordError::Dir {
            dir: dir.display().to_string(),
            reason: e.to_string(),
        })?;
        let telemetry = TelemetryWriter::create(dir.join(TELEMETRY_FILE))?;
        Ok(Self {
            dir,
            opts,
            fields: true,
            telemetry,
            frames: 0,
            window: None,
        })
    }

    /// Keep only `window` of every frame (see the module's notes); the
    /// star fields are then left out.
    pub fn with_window(mut self, window: Window) -> Self {
        self.opts.extra_keys.extend(window.keys());
        self.fields = false;
        self.window = Some(window);
        self
    }

    /// The file frame `index` is written to.
    pub fn frame_path(&self, index: u64) -> PathBuf {
        self.dir.join(format!("frame_{index:05}.fits"))
    }

    /// Records one frame and its telemetry row.
    pub fn record(&mut self, frame: &Frame, row: &TelemetryRow) -> Result<(), RecordError> {
        let path = self.frame_path(frame.meta.index);
        if let Some(w) = self.window {
            if self.fields {
                return Err(RecordError::WindowFields {
                    frame: frame.meta.index,
                });
            }
            write_frame(&path, &w.crop(frame)?, &self.opts)?;
            self.telemetry.write(&w.row(row))?;
            self.frames += 1;
            return Ok(());
        }
        if self.fields || frame.fields.is_empty() {
            write_frame(&path, frame, &self.opts)?;
        } else {
            let bare = Frame {
                meta: frame.meta.clone(),
                image: frame.image.clone(),
                fields: Vec::new(),
            };
            write_frame(&path, &bare, &self.opts)?;
        }
        self.telemetry.write(row)?;
        self.frames += 1;
        Ok(())
    }

    /// Frames recorded so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Flushes the telemetry.
    /// Append one state change to the recording's event log (written and
    /// flushed at once: a run that ends abruptly keeps its reasons).
    pub fn event(&mut self, e: &smfcouple_core::events::Event) -> Result<(), RecordError> {
        use std::io::Write;
        let path = self.dir.join(EVENTS_FILE);
        let fail = |reason: String| RecordError::Events {
            file: path.display().to_string(),
            reason,
        };
        let line = serde_json::to_string(e).map_err(|x| fail(x.to_string()))?;
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|x| fail(x.to_string()))?;
        writeln!(f, "{line}").map_err(|x| fail(x.to_string()))
    }

    pub fn finish(self) -> Result<(), RecordError> {
        Ok(self.telemetry.finish()?)
    }
}
