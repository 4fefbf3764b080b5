//! The observer's log: every change of state, alarm and operator command
//! the interface saw, each with its UTC time, kept for the `l` pane (the
//! newest [`KEEP`]) and, when asked for, appended to a file as it happens
//! (`run --log FILE`, or `operator.log` in a `--record` directory), so
//! that the night can be told afterwards.

use smfcouple_core::acquire::Level;
use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// Entries kept for the pane.
pub const KEEP: usize = 2000;

/// The log's name in a `--record` directory.
pub const RECORDING_LOG: &str = "operator.log";

/// One line of the log.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// `YYYY-MM-DD hh:mm:ss.sZ`, or empty before the clock was read.
    pub utc: String,
    pub level: Level,
    pub text: String,
}

impl Entry {
    /// The entry as a line of the log file.
    pub fn line(&self) -> String {
        let level = match self.level {
            Level::Info => "info ",
            Level::Warn => "WARN ",
            Level::Error => "ERROR",
        };
        format!("{} {level} {}", self.utc, self.text)
    }
}

/// The log: the pane's entries and the file they also go to.
#[derive(Debug, Default)]
pub struct OperatorLog {
    entries: VecDeque<Entry>,
    file: Option<(PathBuf, std::fs::File)>,
    /// A write to the file failed: said once, then the file is left.
    pub failed: Option<String>,
}

impl OperatorLog {
    /// A log that also appends to `path` (created if missing).
    pub fn to_file(path: &Path) -> Result<OperatorLog, String> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| format!("{}: cannot open the log file: {e}", path.display()))?;
        Ok(OperatorLog {
            file: Some((path.to_path_buf(), file)),
            ..OperatorLog::default()
        })
    }

    /// The file the log goes to.
    pub fn path(&self) -> Option<&Path> {
        self.file.as_ref().map(|(p, _)| p.as_path())
    }

    /// Add an entry at UTC time `utc` (see [`utc_stamp`]).
    pub fn push(&mut self, utc: String, level: Level, text: String) {
        let e = Entry { utc, level, text };
        if let Some((path, f)) = &mut self.file
            && let Err(err) = writeln!(f, "{}", e.line())
        {
            self.failed = Some(format!("{}: log not written: {err}", path.display()));
            self.file = None;
        }
        self.entries.push_back(e);
        while self.entries.len() > KEEP {
            self.entries.pop_front();
        }
    }

    pub fn entries(&self) -> &VecDeque<Entry> {
        &self.entries
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

/// `t` as `YYYY-MM-DD hh:mm:ss.sZ` (UTC, tenths of a second).
pub fn utc_stamp(t: SystemTime) -> String {
    let d = t
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap_or_default()
        .as_secs_f64();
    smfcouple_core::time::log_stamp(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn utc_stamps() {
        let t = SystemTime::UNIX_EPOCH + Duration::from_millis(1_797_344_004_560);
        assert_eq!(utc_stamp(t), "2026-12-15 14:13:24.5Z");
        assert_eq!(utc_stamp(SystemTime::UNIX_EPOCH), "1970-01-01 00:00:00.0Z");
    }

    #[test]
    fn entries_go_to_the_file_and_the_pane_keeps_the_newest() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("night.log");
        let mut log = OperatorLog::to_file(&path).unwrap();
        for k in 0..KEEP + 5 {
            log.push("t".into(), Level::Info, format!("entry {k}"));
        }
        log.push("t".into(), Level::Error, "ALARM: lock lost".into());
        assert_eq!(log.len(), KEEP);
        assert_eq!(log.entries()[0].text, "entry 6");
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), KEEP + 6);
        assert_eq!(text.lines().last(), Some("t ERROR ALARM: lock lost"));
        // Appended, never truncated.
        let mut again = OperatorLog::to_file(&path).unwrap();
        again.push("t".into(), Level::Warn, "next night".into());
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), KEEP + 7);
        let err = OperatorLog::to_file(&dir.path().join("no/such/dir/x.log")).unwrap_err();
        assert!(err.contains("cannot open the log file"), "{err}");
    }
}
