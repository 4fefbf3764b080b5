//! Telemetry files: one row per processed frame, as CSV (`.csv`) or JSON
//! lines (any other extension, e.g. `.jsonl`).

use smfcouple_core::telemetry::TelemetryRow;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
#[error("{path}: cannot write telemetry: {source}")]
pub struct TelemetryError {
    pub path: String,
    #[source]
    pub source: std::io::Error,
}

/// Streams telemetry rows to a file as they come.
pub struct TelemetryWriter {
    path: PathBuf,
    csv: bool,
    out: BufWriter<File>,
}

impl TelemetryWriter {
    /// Create (or replace) `path`; CSV when it ends in `.csv`.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, TelemetryError> {
        let path = path.as_ref().to_path_buf();
        let err = |source| TelemetryError {
            path: path.display().to_string(),
            source,
        };
        let csv = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
        let mut out = BufWriter::new(File::create(&path).map_err(err)?);
        if csv {
            writeln!(out, "{}", TelemetryRow::CSV_HEADER).map_err(err)?;
        }
        Ok(Self { path, csv, out })
    }

    pub fn write(&mut self, row: &TelemetryRow) -> Result<(), TelemetryError> {
        let r = if self.csv {
            writeln!(self.out, "{}", row.csv())
        } else {
            serde_json::to_string(row)
                .map_err(std::io::Error::other)
                .and_then(|s| writeln!(self.out, "{s}"))
        };
        r.map_err(|source| self.error(source))
    }

    pub fn finish(mut self) -> Result<(), TelemetryError> {
        self.out.flush().map_err(|source| self.error(source))
    }

    fn error(&self, source: std::io::Error) -> TelemetryError {
        TelemetryError {
            path: self.path.display().to_string(),
            source,
        }
    }
}
