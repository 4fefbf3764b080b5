//! Following a directory a camera writes into: new FITS files are picked
//! up as they land and read once complete, never half-written.
//!
//! Polling with `std::fs` (no notification crate, and it works the same
//! on network file systems): a file is taken when its size has not changed
//! since the previous poll *and* cfitsio reads all of it without running
//! out of bytes ([`FitsError::Truncated`]). A file still growing, or cut
//! short, is looked at again on the next poll; any other problem (not
//! FITS, mostly NaN pixels, a bad key) is reported once, naming the file,
//! and the file is not looked at again. A frame with a few NaN pixels
//! arrives repaired, followed by a problem saying so. Files are taken in name order within a
//! poll, each once.

use crate::archive::{ArchiveError, list_fits};
use crate::fits::{FitsError, FitsReader};
use smfcouple_core::frame::Frame;
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

/// What a poll found.
#[derive(Debug)]
pub enum Arrival {
    /// A frame of a newly complete file (a file may hold several).
    Frame(Box<Frame>),
    /// A file or frame that cannot be used, with the message naming it.
    Problem(String),
    /// The frame just before was used after a repair (blank pixels filled),
    /// with the message naming it.
    Repaired(String),
}

/// Follows one directory.
#[derive(Debug)]
pub struct Watcher {
    dir: PathBuf,
    /// Size of each file not yet taken, at the last poll.
    pending: HashMap<PathBuf, u64>,
    done: HashSet<PathBuf>,
}

impl Watcher {
    /// Watch `dir` (which must exist); files already in it count as new.
    pub fn new(dir: impl AsRef<Path>) -> Result<Self, ArchiveError> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(ArchiveError::Missing {
                path: dir.display().to_string(),
            });
        }
        Ok(Self {
            dir,
            pending: HashMap::new(),
            done: HashSet::new(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Files taken so far.
    pub fn files_taken(&self) -> usize {
        self.done.len()
    }

    /// Looks at the directory once; returns the frames of the files that
    /// became complete since the last poll, in name order.
    pub fn poll(&mut self) -> Vec<Arrival> {
        let mut out = Vec::new();
        let files = match list_fits(&self.dir) {
            Ok(f) => f,
            Err(e) => {
                out.push(Arrival::Problem(e.to_string()));
                return out;
            }
        };
        for path in files {
            if self.done.contains(&path) {
                continue;
            }
            let Ok(meta) = std::fs::metadata(&path) else {
                continue; // gone again (a camera's temporary file)
            };
            let size = meta.len();
            let stable = self.pending.insert(path.clone(), size) == Some(size);
            if !stable {
                continue;
            }
            match read_all(&path) {
                Err(FitsError::Truncated { .. }) => {} // still being written
                Err(e) => {
                    self.take(&path);
                    out.push(Arrival::Problem(e.to_string()));
                }
                Ok(frames) => {
                    self.take(&path);
                    for f in frames {
                        match f {
                            Ok((f, note)) => {
                                out.push(Arrival::Frame(Box::new(f)));
                                out.extend(note.map(Arrival::Repaired));
                            }
                            Err(e) => out.push(Arrival::Problem(e.to_string())),
                        }
                    }
                }
            }
        }
        out
    }

    fn take(&mut self, path: &Path) {
        self.pending.remove(path);
        self.done.insert(path.to_path_buf());
    }
}

/// Every frame of a file; `Err(Truncated)` if any part of it is missing,
/// else the frames with their own problems.
type Noted = Result<(Frame, Option<String>), FitsError>;

fn read_all(path: &Path) -> Result<Vec<Noted>, FitsError> {
    let mut r = FitsReader::open(path)?;
    let mut frames = Vec::with_capacity(r.len());
    for k in 0..r.len() {
        match r.read_frame_noted(k) {
            Err(e @ FitsError::Truncated { .. }) => return Err(e),
            f => frames.push(f),
        }
    }
    Ok(frames)
}
