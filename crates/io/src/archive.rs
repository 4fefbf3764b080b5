//! An archive of recorded frames: one FITS file (a 2-D image, a cube, a
//! multi-extension file), a directory of them or a glob, seen as one
//! sequence of frames that can be stepped in any order.
//!
//! Files are ordered by DATE-OBS when every file has it, else by FRAMENUM
//! (a file without it counts as 0), ties and the rest by name; the frames
//! of one file keep their order in the file. Only the first frame of each
//! file is read to order them; a frame's pixels are read when it is asked
//! for, so a long archive is not held in memory.
//!
//! Bad input does not stop the archive: a file that cannot be opened (not
//! FITS, truncated, a 1-D or too small image, unreadable) is left out with
//! a message naming it, and a frame that cannot be read (NaN pixels, a bad
//! key) gives its message when it is read; the caller goes on with the next
//! frame. Only a path that does not exist at all, or a glob matching
//! nothing, is an error. A frame with a few blank (NaN) pixels is read with
//! them repaired, and [`Archive::read_noted`] says so.

use crate::fits::{FitsError, FitsReader};
use smfcouple_core::frame::Frame;
use std::cmp::Ordering;
use std::path::{Path, PathBuf};

/// An archive that cannot be opened at all.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ArchiveError {
    #[error("{path}: no such file or directory")]
    Missing { path: String },
    #[error("{pattern}: no file matches")]
    NoMatch { pattern: String },
    #[error("{path}: cannot list the directory: {reason}")]
    Unlistable { path: String, reason: String },
    #[error("{pattern}: {reason} ({GLOB_SYNTAX})")]
    BadGlob { pattern: String, reason: String },
}

/// The glob syntax an archive path takes, for messages and help.
pub const GLOB_SYNTAX: &str = "globs take `*`, `?`, `[0-4]`, `[!a]` and `{a,b}` in the file name, the last component of the path";

/// Characters that make a path component a glob.
const GLOB_CHARS: [char; 4] = ['*', '?', '[', '{'];

/// Where one frame of the archive lives.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub file: PathBuf,
    /// Frame within the file (0-based, the file's order).
    pub frame: usize,
}

/// The frames of a file or directory, in archive order.
pub struct Archive {
    entries: Vec<Entry>,
    problems: Vec<String>,
    /// The last file read from, kept open for the next frame of a cube.
    open: Option<(PathBuf, FitsReader)>,
}

impl std::fmt::Debug for Archive {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Archive")
            .field("frames", &self.entries.len())
            .field("problems", &self.problems)
            .finish()
    }
}

/// Whether a name looks like a FITS file (.fits, .fit, .fts, .fz, also
/// gzipped). Directories and globs take only these; other files (a
/// telemetry CSV, a README) are not frames.
pub fn is_fits_name(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if name.starts_with('.') {
        return false;
    }
    let name = name.strip_suffix(".gz").unwrap_or(&name);
    [".fits", ".fit", ".fts", ".fz"]
        .iter()
        .any(|e| name.ends_with(e))
}

/// Whether `pattern` is a glob (has `*`, `?`, `[` or `{` in its last
/// component).
fn is_glob(pattern: &str) -> bool {
    Path::new(pattern)
        .file_name()
        .is_some_and(|n| n.to_string_lossy().contains(GLOB_CHARS))
}

/// The matcher for a glob's last component, as a shell matches a file
/// name (globset: `*` and `?` never cross a `/`, `[...]` classes, `{a,b}`
/// alternatives); a glob in a directory component is refused by name.
fn name_matcher(pattern: &str) -> Result<globset::GlobMatcher, ArchiveError> {
    let bad = |reason: String| ArchiveError::BadGlob {
        pattern: pattern.to_string(),
        reason,
    };
    let p = Path::new(pattern);
    if let Some(dir) = p.parent()
        && dir.to_string_lossy().contains(GLOB_CHARS)
    {
        return Err(bad(format!(
            "the directory part {} is a pattern",
            dir.display()
        )));
    }
    let name = p.file_name().unwrap_or_default().to_string_lossy();
    globset::GlobBuilder::new(&name)
        .literal_separator(true)
        .backslash_escape(true)
        .build()
        .map(|g| g.compile_matcher())
        .map_err(|e| bad(e.kind().to_string()))
}

/// The FITS files of a directory, by name.
pub fn list_fits(dir: &Path) -> Result<Vec<PathBuf>, ArchiveError> {
    let rd = std::fs::read_dir(dir).map_err(|e| ArchiveError::Unlistable {
        path: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| !p.is_dir() && is_fits_name(p))
        .collect();
    files.sort();
    Ok(files)
}

/// The files a path names: itself, a directory's FITS files, or a glob's
/// matches (in the last component only).
fn expand(path: &str) -> Result<(Vec<PathBuf>, Vec<String>), ArchiveError> {
    let p = Path::new(path);
    // A name that exists is itself, brackets and all.
    if is_glob(path) && !p.exists() {
        let dir = match p.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let matcher = name_matcher(path)?;
        let rd = std::fs::read_dir(&dir).map_err(|_| ArchiveError::NoMatch {
            pattern: path.to_string(),
        })?;
        let mut files: Vec<PathBuf> = rd
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|f| !f.is_dir() && f.file_name().is_some_and(|n| matcher.is_match(n)))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(ArchiveError::NoMatch {
                pattern: path.to_string(),
            });
        }
        return Ok((files, Vec::new()));
    }
    let meta = std::fs::metadata(p).map_err(|_| ArchiveError::Missing {
        path: path.to_string(),
    })?;
    if meta.is_dir() {
        let files = list_fits(p)?;
        let problems = if files.is_empty() {
            vec![format!("{path}: the directory holds no FITS file")]
        } else {
            Vec::new()
        };
        return Ok((files, problems));
    }
    Ok((vec![p.to_path_buf()], Vec::new()))
}

/// What a file is ordered by.
struct SortKey {
    date_obs: Option<String>,
    framenum: u64,
}

impl Archive {
    /// Opens a file, a directory or a glob. Files that cannot be read are
    /// left out and reported in [`Archive::problems`].
    pub fn open(path: &str) -> Result<Archive, ArchiveError> {
        let (files, mut problems) = expand(path)?;
        let mut found: Vec<(PathBuf, usize, SortKey)> = Vec::new();
        for f in files {
            match scan_file(&f) {
                Ok((n, key)) => found.push((f, n, key)),
                Err(e) => problems.push(e.to_string()),
            }
        }
        let all_dated = found.iter().all(|(_, _, k)| k.date_obs.is_some());
        found.sort_by(|(fa, _, a), (fb, _, b)| {
            let by_date = if all_dated {
                a.date_obs.cmp(&b.date_obs)
            } else {
                Ordering::Equal
            };
            by_date
                .then(a.framenum.cmp(&b.framenum))
                .then_with(|| fa.cmp(fb))
        });
        let entries = found
            .into_iter()
            .flat_map(|(file, n, _)| {
                (0..n).map(move |frame| Entry {
                    file: file.clone(),
                    frame,
                })
            })
            .collect();
        Ok(Archive {
            entries,
            problems,
            open: None,
        })
    }

    /// Frames in the archive.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// Messages about the files left out when the archive was opened.
    pub fn problems(&self) -> &[String] {
        &self.problems
    }

    /// Adds a frame at the end (a watched directory grows).
    pub fn push(&mut self, entry: Entry) {
        self.entries.push(entry);
    }

    /// Reads frame `k` of the archive. Its `meta.source` names the file and
    /// HDU; the error message names them too.
    pub fn read(&mut self, k: usize) -> Result<Frame, FitsError> {
        self.read_noted(k).map(|(f, _)| f)
    }

    /// [`Archive::read`], with the frame's own problem if it had one that
    /// was repaired (blank pixels; see [`FitsReader::read_frame_noted`]).
    pub fn read_noted(&mut self, k: usize) -> Result<(Frame, Option<String>), FitsError> {
        let Some(entry) = self.entries.get(k).cloned() else {
            return Err(FitsError::NoSuchFrame {
                file: "archive".into(),
                index: k,
                len: self.entries.len(),
            });
        };
        let (file, mut reader) = match self.open.take() {
            Some((p, r)) if p == entry.file => (p, r),
            _ => (entry.file.clone(), FitsReader::open(&entry.file)?),
        };
        let frame = reader.read_frame_noted(entry.frame);
        self.open = Some((file, reader));
        frame
    }
}

/// Frames in a file and what it is ordered by (its first frame's keys).
fn scan_file(path: &Path) -> Result<(usize, SortKey), FitsError> {
    let mut r = FitsReader::open(path)?;
    let n = r.len();
    // The ordering keys of an unreadable first frame are unknown: the
    // file still takes its place by name, and the frame gives its message
    // when read.
    let key = match r.read_frame(0) {
        Ok(f) => SortKey {
            date_obs: f.meta.date_obs,
            framenum: f.meta.index,
        },
        Err(_) => SortKey {
            date_obs: None,
            framenum: 0,
        },
    };
    Ok((n, key))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs_match_like_a_shell() {
        let m = |p: &str, n: &str| name_matcher(p).unwrap().is_match(n);
        assert!(m("frame_*.fits", "frame_00001.fits"));
        assert!(m("f?.fits", "f1.fits"));
        assert!(!m("f?.fits", "f12.fits"));
        assert!(!m("*.fits", "telemetry.csv"));
        assert!(m("*", ""));
        assert!(m("frame_0000[0-4].fits", "frame_00003.fits"));
        assert!(!m("frame_0000[0-4].fits", "frame_00005.fits"));
        assert!(m("frame_0000[!0-4].fits", "frame_00007.fits"));
        assert!(m("{a,b}.fits", "b.fits"));
        assert!(!m("{a,b}.fits", "c.fits"));
        assert!(m("dir/x[0-9].fits", "x7.fits"));
    }

    #[test]
    fn bad_globs_say_what_is_supported() {
        let err = |p: &str| name_matcher(p).unwrap_err().to_string();
        assert_eq!(
            err("frames/[0-4.fits"),
            format!("frames/[0-4.fits: unclosed character class; missing ']' ({GLOB_SYNTAX})")
        );
        assert_eq!(
            err("night*/frame_1.fits"),
            format!("night*/frame_1.fits: the directory part night* is a pattern ({GLOB_SYNTAX})")
        );
    }

    #[test]
    fn fits_names() {
        for n in ["a.fits", "A.FIT", "b.fits.gz", "c.fts", "d.fits.fz"] {
            assert!(is_fits_name(Path::new(n)), "{n}");
        }
        for n in ["telemetry.csv", ".hidden.fits", "README.md", "x.fits.tmp"] {
            assert!(!is_fits_name(Path::new(n)), "{n}");
        }
    }
}
