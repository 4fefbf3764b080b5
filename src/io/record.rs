//! Recording a run: every frame as a FITS file with its keys (and the
//! scene's) in the layout of [`crate::io::fits`], and the run's telemetry
//! as CSV beside them, so the run can be replayed and compared later.
//!
//! Layout of a recording directory: `frame_00000.fits`, `frame_00001.fits`,
//! … (FRAMENUM in the name, 5 digits) and `telemetry.csv`.

use crate::core::frame::Frame;
use crate::core::telemetry::TelemetryRow;
use crate::io::fits::{FitsError, WriteOptions, write_frame};
use crate::io::telemetry::{TelemetryError, TelemetryWriter};
use std::path::{Path, PathBuf};

/// The telemetry file of a recording.
pub const TELEMETRY_FILE: &str = "telemetry.csv";

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{dir}: cannot create the recording directory: {reason}")]
    Dir { dir: String, reason: String },
    #[error(transparent)]
    Fits(#[from] FitsError),
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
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
        })
    }

    /// The file frame `index` is written to.
    pub fn frame_path(&self, index: u64) -> PathBuf {
        self.dir.join(format!("frame_{index:05}.fits"))
    }

    /// Records one frame and its telemetry row.
    pub fn record(&mut self, frame: &Frame, row: &TelemetryRow) -> Result<(), RecordError> {
        let path = self.frame_path(frame.meta.index);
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
    pub fn finish(self) -> Result<(), RecordError> {
        Ok(self.telemetry.finish()?)
    }
}
