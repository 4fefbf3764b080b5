//! The stage server's state file: where the stage is and its limits, kept
//! across restarts of the server the way a real controller keeps its
//! position when its software restarts.
//!
//! One small JSON object, e.g.
//! `{"x":112.4,"y":139.0,"travel_min":0.0,"travel_max":255.0,"max_speed":200.0}`,
//! written atomically (a temporary file beside it, then a rename), so a
//! server killed mid-write leaves the previous state, never half of one.

use serde::{Deserialize, Serialize};
use smfcouple_core::frame::Point;
use smfcouple_core::sim::stage::StageParams;
use std::path::{Path, PathBuf};

/// What the file holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedStage {
    pub x: f64,
    pub y: f64,
    pub travel_min: f64,
    pub travel_max: f64,
    pub max_speed: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum StateFileError {
    #[error("stage state file {path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("stage state file {path}: {detail}")]
    Parse { path: PathBuf, detail: String },
    #[error("stage state file {path}: field '{field}' is {value}: expected {expected}")]
    Field {
        path: PathBuf,
        field: &'static str,
        value: String,
        expected: String,
    },
    #[error("stage state file {path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl SavedStage {
    pub fn new(p: Point, s: &StageParams) -> Self {
        Self {
            x: p.x,
            y: p.y,
            travel_min: s.travel_min,
            travel_max: s.travel_max,
            max_speed: s.max_speed,
        }
    }

    pub fn position(&self) -> Point {
        Point::new(self.x, self.y)
    }
}

/// Read the state at `path`: `None` when there is no file yet. The position
/// must be finite and inside the travel range of `limits` (the configured
/// stage; the file's own limits are informational).
pub fn load(path: &Path, limits: &StageParams) -> Result<Option<SavedStage>, StateFileError> {
    let text = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(StateFileError::Read {
                path: path.into(),
                source,
            });
        }
    };
    // The file is ours and small; anything much bigger is not a state file.
    if text.len() > 4096 {
        return Err(StateFileError::Parse {
            path: path.into(),
            detail: format!("{} bytes: expected a small JSON object", text.len()),
        });
    }
    let s: SavedStage = serde_json::from_slice(&text).map_err(|e| StateFileError::Parse {
        path: path.into(),
        detail: format!("not a stage state: {e}"),
    })?;
    let (lo, hi) = (limits.travel_min, limits.travel_max);
    for (field, v) in [("x", s.x), ("y", s.y)] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(StateFileError::Field {
                path: path.into(),
                field,
                value: v.to_string(),
                expected: format!("a position inside the travel range [{lo}, {hi}]"),
            });
        }
    }
    Ok(Some(s))
}

/// Write `s` to `path` atomically: a temporary file in the same directory,
/// synced, then renamed over the old one.
pub fn save(path: &Path, s: &SavedStage) -> Result<(), StateFileError> {
    let err = |source| StateFileError::Write {
        path: path.into(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let mut text = serde_json::to_vec(s).map_err(|e| err(std::io::Error::other(e)))?;
    text.push(b'\n');
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp).map_err(err)?;
        f.write_all(&text).map_err(err)?;
        f.sync_all().map_err(err)?;
    }
    std::fs::rename(&tmp, path).map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saved_state_round_trips_and_bad_files_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("stage.json");
        let limits = StageParams::default();
        assert_eq!(load(&path, &limits).unwrap(), None, "no file yet");
        let s = SavedStage::new(Point::new(12.5, 200.0), &limits);
        save(&path, &s).unwrap();
        assert_eq!(load(&path, &limits).unwrap(), Some(s));
        assert!(!dir.path().join("stage.json.tmp").exists());
        std::fs::write(
            &path,
            r#"{"x":300.0,"y":1.0,"travel_min":0.0,"travel_max":255.0,"max_speed":200.0}"#,
        )
        .unwrap();
        let e = load(&path, &limits).unwrap_err().to_string();
        assert!(e.contains("'x'") && e.contains("[0, 255]"), "{e}");
        std::fs::write(&path, "garbage").unwrap();
        let e = load(&path, &limits).unwrap_err().to_string();
        assert!(e.contains("not a stage state"), "{e}");
    }
}
