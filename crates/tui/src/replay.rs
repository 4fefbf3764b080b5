//! The replay driver: recorded frames (an archive, or a directory a camera
//! is writing into) behind the same [`Link`] as the simulator, so the
//! interface does not know the difference. The acquisition sequence runs on
//! the replayed frames ([`ReplayLoop`]); what it would command is shown,
//! not sent (a recording cannot move the stage).
//!
//! Stepping back or jumping re-runs the sequence from the first frame to
//! the one asked for (it is deterministic, and the operator's commands are
//! replayed where they were given), so every frame shows the state the
//! sequence really had there.

use crate::app::App;
use crate::driver::{Control, Link, Stats, Update, messages};
// The replay's contract types live with the rest of the contract.
pub use crate::driver::{ReplayControl, ReplayInfo};
use smfcouple_core::acquire::{Level, Snapshot};
use smfcouple_core::frame::Frame;
use smfcouple_core::replay::{ReplayLoop, would_send};
use smfcouple_core::telemetry::TelemetryRow;
use smfcouple_io::archive::Archive;
use smfcouple_io::fits::FrameLocation;
use smfcouple_io::regions::{BLOB_NOTE, Region, to_ds9_string_noted};
use smfcouple_io::watch::{Arrival, Watcher};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Speeds the speed keys step through.
pub const MIN_SPEED: f64 = 0.125;
pub const MAX_SPEED: f64 = 64.0;

/// Where replayed frames come from.
pub enum Source {
    Archive(Archive),
    /// A watched directory: frames kept as they arrive. With `follow`
    /// (the default for a live camera), playing never falls behind: when
    /// more than [`FOLLOW_SLACK`] frames wait, it jumps to the newest and
    /// counts the frames it skipped; without, it takes every frame.
    Watch {
        watcher: Watcher,
        frames: Vec<Arc<Frame>>,
        follow: bool,
    },
}

/// Frames a followed camera may be ahead of the replay before it jumps to
/// the newest.
pub const FOLLOW_SLACK: usize = 2;

impl Source {
    pub fn len(&self) -> usize {
        match self {
            Source::Archive(a) => a.len(),
            Source::Watch { frames, .. } => frames.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Frame `k`, or the message saying why it cannot be read.
    pub fn get(&mut self, k: usize) -> Result<Arc<Frame>, String> {
        match self {
            Source::Archive(a) => a.read(k).map(Arc::new).map_err(|e| e.to_string()),
            Source::Watch { frames, .. } => frames
                .get(k)
                .cloned()
                .ok_or_else(|| format!("frame {k} has not arrived")),
        }
    }

    /// New frames of a watched directory; the problems met.
    pub fn refresh(&mut self) -> Vec<String> {
        match self {
            Source::Archive(_) => Vec::new(),
            Source::Watch {
                watcher, frames, ..
            } => {
                let mut problems = Vec::new();
                for a in watcher.poll() {
                    match a {
                        Arrival::Frame(f) => frames.push(Arc::new(*f)),
                        Arrival::Problem(p) | Arrival::Repaired(p) => problems.push(p),
                    }
                }
                problems
            }
        }
    }

    fn watching(&self) -> bool {
        matches!(self, Source::Watch { .. })
    }
}

/// The replay thread behind a [`Link`].
pub struct ReplayDriver {
    pub link: Link,
    thread: Option<JoinHandle<()>>,
}

impl ReplayDriver {
    /// Start replaying `source` through `rl`, playing from the first frame
    /// (`playing`) or showing it and waiting. `period` is the time between
    /// frames at speed 1 (the frames' exposure time when they have one).
    pub fn spawn(
        source: Source,
        rl: ReplayLoop,
        period: Duration,
        playing: bool,
        problems: Vec<String>,
    ) -> ReplayDriver {
        let (utx, urx) = mpsc::sync_channel(crate::driver::QUEUE);
        let (ctx, crx) = mpsc::channel();
        let mut r = Replayer {
            source,
            rl,
            period,
            speed: 1.0,
            playing,
            shown: None,
            last: None,
            stats: Stats::default(),
            pending: problems.into_iter().map(|p| (Level::Error, p)).collect(),
            backfill: Vec::new(),
            seeking: None,
            skipped: 0,
        };
        let thread = std::thread::spawn(move || r.run(utx, crx));
        ReplayDriver {
            link: Link {
                updates: urx,
                control: ctx,
            },
            thread: Some(thread),
        }
    }

    /// Ask the thread to stop and wait for it.
    pub fn stop(&mut self) {
        let _ = self.link.control.send(Control::Quit);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for ReplayDriver {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The replay's state, owned by its thread.
pub struct Replayer {
    pub source: Source,
    pub rl: ReplayLoop,
    period: Duration,
    speed: f64,
    playing: bool,
    /// Position of the frame shown.
    shown: Option<usize>,
    /// The last good frame, its snapshot and row (shown again when a
    /// frame cannot be read).
    last: Option<(Arc<Frame>, Snapshot, TelemetryRow)>,
    stats: Stats,
    pending: Vec<(Level, String)>,
    /// Rows processed during a seek but not shown (the charts' history).
    backfill: Vec<TelemetryRow>,
    /// A seek under way (see [`ReplayInfo::seeking`]).
    seeking: Option<(usize, usize)>,
    /// Frames a followed camera's replay skipped to keep up.
    skipped: u64,
}

/// What a seek's progress callback tells it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SeekTick {
    /// Go on towards the target.
    Continue,
    /// Go on towards another frame instead (keys pressed meanwhile).
    Retarget(usize),
    /// Stop where it is (the interface quit).
    Stop,
}

/// How often a long seek reports its progress.
pub const SEEK_TICK: Duration = Duration::from_millis(100);

impl Replayer {
    /// A replayer not behind a thread (for tests and headless use).
    pub fn new(source: Source, rl: ReplayLoop) -> Self {
        Self {
            source,
            rl,
            period: Duration::from_millis(50),
            speed: 1.0,
            playing: false,
            shown: None,
            last: None,
            stats: Stats::default(),
            pending: Vec::new(),
            backfill: Vec::new(),
            seeking: None,
            skipped: 0,
        }
    }

    pub fn info(&self) -> ReplayInfo {
        ReplayInfo {
            position: self.shown.unwrap_or(0),
            len: self.source.len(),
            speed: self.speed,
            playing: self.playing,
            watching: self.source.watching(),
            would_send: would_send(&self.rl.last_effects),
            seeking: self.seeking,
            following: matches!(self.source, Source::Watch { follow: true, .. }),
            skipped: self.skipped,
        }
    }

    /// Processes the frame at the loop's next position.
    fn process_next(&mut self, keep_messages: bool) {
        let k = self.rl.position() as usize;
        self.stats.produced += 1;
        match self.source.get(k) {
            Ok(frame) => {
                let row = self.rl.step(&frame);
                self.stats.processed += 1;
                if keep_messages {
                    self.pending.extend(messages(&self.rl.last_effects));
                } else {
                    push_capped(&mut self.backfill, row.clone());
                }
                self.last = Some((frame, self.rl.acq.snapshot().clone(), row));
            }
            Err(e) => {
                self.rl.skip();
                if keep_messages {
                    self.pending.push((Level::Error, e));
                }
            }
        }
        self.shown = Some(k);
    }

    /// Shows frame `target` (clamped to the frames known): forward from
    /// where the sequence is, or from the first frame when it is behind.
    pub fn seek(&mut self, target: usize) -> Option<Update> {
        self.seek_with(target, SEEK_TICK, |_, _, _| SeekTick::Continue)
    }

    /// [`Replayer::seek`], calling `tick` every `every` of a long seek
    /// (between two frames it re-processes without showing) with the
    /// replayer, the position reached and the target: it may show the
    /// progress, retarget the seek or stop it there.
    pub fn seek_with(
        &mut self,
        target: usize,
        every: Duration,
        mut tick: impl FnMut(&mut Self, usize, usize) -> SeekTick,
    ) -> Option<Update> {
        let len = self.source.len();
        if len == 0 {
            return None;
        }
        let mut target = target.min(len - 1);
        let mut last_tick = Instant::now();
        loop {
            if (target as u64) < self.rl.position() {
                if Some(target) == self.shown {
                    return self.update();
                }
                if self.rl.rewind().is_err() {
                    return None;
                }
                self.last = None;
                self.backfill.clear();
            }
            while (self.rl.position() as usize) <= target {
                let quiet = (self.rl.position() as usize) < target;
                self.process_next(!quiet);
                if quiet && last_tick.elapsed() >= every {
                    last_tick = Instant::now();
                    let at = self.rl.position() as usize;
                    match tick(self, at, target) {
                        SeekTick::Continue => {}
                        SeekTick::Retarget(t) => {
                            target = t.min(len - 1);
                            break;
                        }
                        SeekTick::Stop => return self.update(),
                    }
                }
            }
            if (self.rl.position() as usize) > target && self.shown == Some(target) {
                return self.update();
            }
        }
    }

    /// The update for the frame shown.
    pub fn update(&mut self) -> Option<Update> {
        let (frame, snapshot, telemetry) = self.last.clone()?;
        Some(Update {
            frame,
            snapshot,
            telemetry,
            messages: std::mem::take(&mut self.pending),
            stats: self.stats,
            replay: Some(self.info()),
            made: None,
            backfill: std::mem::take(&mut self.backfill),
        })
    }

    fn next_position(&self) -> usize {
        self.shown.map_or(0, |k| k + 1)
    }

    /// The next frame while playing: the one after the frame shown, or,
    /// following a camera that is more than [`FOLLOW_SLACK`] frames ahead,
    /// the newest (the frames between are skipped: not processed, counted).
    /// `None` when no new frame is there.
    pub fn play_next(&mut self) -> Option<Update> {
        let next = self.next_position();
        let len = self.source.len();
        if next >= len {
            return None;
        }
        let newest = len - 1;
        if matches!(self.source, Source::Watch { follow: true, .. })
            && newest > next + FOLLOW_SLACK
            && self.rl.position() as usize == next
        {
            for _ in next..newest {
                self.rl.skip();
                self.skipped += 1;
            }
            self.pending.push((
                Level::Warn,
                format!(
                    "behind the camera: skipped to its newest frame ({} skipped so far)",
                    self.skipped
                ),
            ));
        }
        let target = if self.rl.position() as usize > next {
            newest
        } else {
            next
        };
        self.seek(target)
    }

    /// Applies one control; the update to show, if any. `None` from the
    /// outer option: quit.
    pub fn control(&mut self, c: Control) -> Option<Option<Update>> {
        let here = self.shown.unwrap_or(0);
        Some(match c {
            Control::Quit | Control::End(_) => return None,
            Control::Command(cmd) => {
                let fx = self.rl.command(cmd);
                self.pending.extend(messages(&fx));
                self.update()
            }
            Control::Pause(p) => {
                self.playing = !p;
                self.update()
            }
            Control::Replay(r) => match r {
                ReplayControl::Step(d) => {
                    let t = (here as i64 + d).max(0) as usize;
                    self.seek(t)
                }
                ReplayControl::First => self.seek(0),
                ReplayControl::Last => self.seek(self.source.len().saturating_sub(1)),
                ReplayControl::Goto(n) => self.seek(n),
                ReplayControl::Faster => {
                    self.speed = (self.speed * 2.0).min(MAX_SPEED);
                    self.update()
                }
                ReplayControl::Slower => {
                    self.speed = (self.speed / 2.0).max(MIN_SPEED);
                    self.update()
                }
            },
        })
    }

    /// The frame a move control goes to from the frame shown (None: not
    /// a move).
    fn move_target(&self, c: &Control) -> Option<usize> {
        self.move_target_from(c, self.shown.unwrap_or(0))
    }

    /// The frame a move control goes to from frame `from`.
    fn move_target_from(&self, c: &Control, from: usize) -> Option<usize> {
        let last = self.source.len().saturating_sub(1);
        match c {
            Control::Replay(ReplayControl::Step(d)) => Some((from as i64 + d).max(0) as usize),
            Control::Replay(ReplayControl::First) => Some(0),
            Control::Replay(ReplayControl::Last) => Some(last),
            Control::Replay(ReplayControl::Goto(n)) => Some(*n),
            _ => None,
        }
    }

    fn run(&mut self, tx: SyncSender<Update>, rx: Receiver<Control>) {
        // Controls taken from the queue during a seek, applied after it.
        let mut held: std::collections::VecDeque<Control> = std::collections::VecDeque::new();
        let mut next_due = Instant::now();
        let mut next_poll = Instant::now();
        let send = |u: Option<Update>, stats: &mut Stats, pending: &mut Vec<(Level, String)>| {
            let Some(u) = u else { return true };
            match tx.try_send(u) {
                Ok(()) => true,
                Err(TrySendError::Full(u)) => {
                    stats.display_dropped += 1;
                    pending.extend(u.messages);
                    true
                }
                Err(TrySendError::Disconnected(_)) => false,
            }
        };
        // The first frame at once, playing or not.
        self.pending
            .extend(self.source.refresh().into_iter().map(|p| (Level::Error, p)));
        let u = self.seek(0);
        if !send(u, &mut self.stats, &mut self.pending) {
            return;
        }
        loop {
            let wait = if self.playing {
                next_due.saturating_duration_since(Instant::now())
            } else {
                Duration::from_millis(50)
            }
            .min(Duration::from_millis(50));
            let got = match held.pop_front() {
                Some(c) => Ok(c),
                None => rx.recv_timeout(wait),
            };
            match got {
                Ok(c) => {
                    // Frame moves waiting in the queue are taken together
                    // (keys pressed while a seek ran are not replayed one
                    // by one), and a long seek shows where it is and takes
                    // new moves as they come.
                    let u = match self.move_target(&c) {
                        Some(mut target) => {
                            while let Ok(next) = rx.try_recv() {
                                match self.move_target_from(&next, target) {
                                    Some(t) => target = t,
                                    None => {
                                        held.push_back(next);
                                        break;
                                    }
                                }
                            }
                            let mut quit = false;
                            let u = self.seek_with(target, SEEK_TICK, |r, at, to| {
                                let mut tick = SeekTick::Continue;
                                while let Ok(next) = rx.try_recv() {
                                    match r.move_target_from(&next, to) {
                                        Some(t) => tick = SeekTick::Retarget(t),
                                        None if matches!(next, Control::Quit | Control::End(_)) => {
                                            quit = true;
                                            return SeekTick::Stop;
                                        }
                                        None => held.push_back(next),
                                    }
                                }
                                r.seeking = Some((at, to));
                                let u = r.update();
                                r.seeking = None;
                                let _ = send(u, &mut r.stats, &mut r.pending);
                                tick
                            });
                            if quit {
                                return;
                            }
                            u
                        }
                        None => match self.control(c) {
                            Some(u) => u,
                            None => return,
                        },
                    };
                    if !send(u, &mut self.stats, &mut self.pending) {
                        return;
                    }
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => return,
                Err(RecvTimeoutError::Timeout) => {}
            }
            let now = Instant::now();
            if now >= next_poll && self.source.watching() {
                let problems = self.source.refresh();
                self.pending
                    .extend(problems.into_iter().map(|p| (Level::Error, p)));
                next_poll = now + Duration::from_millis(200);
                if self.shown.is_none() && !self.source.is_empty() {
                    let u = self.seek(0);
                    if !send(u, &mut self.stats, &mut self.pending) {
                        return;
                    }
                }
            }
            let next = self.next_position();
            if self.playing && now >= next_due && next < self.source.len() {
                let u = self.play_next();
                if !send(u, &mut self.stats, &mut self.pending) {
                    return;
                }
                let exptime = self
                    .last
                    .as_ref()
                    .map(|(f, _, _)| f.meta.exptime)
                    .and_then(|e| frame_gap(e).ok())
                    .unwrap_or(self.period);
                next_due = now + exptime.div_f64(self.speed);
            }
        }
    }
}

/// Keeps the newest [`crate::app::App::HISTORY`] rows.
fn push_capped(rows: &mut Vec<TelemetryRow>, row: TelemetryRow) {
    rows.push(row);
    let cap = App::HISTORY;
    if rows.len() > 2 * cap {
        rows.drain(..rows.len() - cap);
    }
}

/// The time between frames at speed 1 for an exposure time (s) from a
/// header: positive, and at most a minute (a bad key must not stall the
/// replay or overflow a duration).
pub fn frame_gap(seconds: f64) -> Result<Duration, String> {
    if seconds.is_finite() && seconds > 0.0 {
        Ok(Duration::from_secs_f64(seconds.min(60.0)))
    } else {
        Err(format!("{seconds} s is not a frame period"))
    }
}

/// The file a frame was read from, if it was.
fn location(frame: &Frame) -> Option<&FrameLocation> {
    frame.meta.source.as_ref()?.location()
}

/// The ds9 region file for the frame shown: beside its FITS file, named
/// after it (`frame_00012.reg`; a cube's plane or an extension adds
/// `_p<plane>` or `_h<hdu>`).
pub fn region_path(frame: &Frame) -> Option<PathBuf> {
    let loc = location(frame)?;
    let path = PathBuf::from(&loc.path);
    let name = path.file_name()?.to_string_lossy().to_string();
    let lower = name.to_ascii_lowercase();
    let stem_len = [".fits.gz", ".fits.fz", ".fits", ".fit", ".fts", ".fz"]
        .iter()
        .find(|e| lower.ends_with(*e))
        .map_or(name.len(), |e| name.len() - e.len());
    let mut stem = name[..stem_len].to_string();
    // HDU 1 is the frame of a compressed file: no suffix for it.
    if loc.hdu > 1 {
        stem.push_str(&format!("_h{}", loc.hdu));
    }
    if let Some(p) = loc.plane {
        stem.push_str(&format!("_p{p}"));
    }
    Some(path.with_file_name(format!("{stem}.reg")))
}

/// The overlays shown (candidates, target centroid, references, fiber) as
/// ds9 regions, 0-based here (1-based in the file).
pub fn overlay_regions(app: &App) -> Vec<Region> {
    let mut out = Vec::new();
    let Some(s) = &app.snapshot else {
        return out;
    };
    // Only what was measured on this frame: a candidate list searched on an
    // earlier frame, or reference spots carried by prediction, are not
    // this frame's objects.
    if s.candidates_frame == Some(s.frame) {
        for (k, b) in s.candidates.iter().enumerate() {
            out.push(Region::candidate(b, k));
        }
    }
    if let Some(t) = &s.target {
        out.push(Region::centroid(t.filtered, Some("target")));
    }
    if let (Some(refs), Some(true)) = (&s.references, s.tracked_by_measurement) {
        for (i, p) in refs.iter().enumerate() {
            out.push(Region::reference(*p, 2.5, Some(&format!("ref {}", i + 1))));
        }
    }
    if let (Some(f), Some(true)) = (s.fiber, s.tracked_by_measurement) {
        out.push(Region::fiber(f, Some("fiber")));
    }
    out
}

/// Writes [`overlay_regions`] for the frame shown, beside the recording or
/// in the working directory (see [`write_overlay_regions_in`]); the file
/// written or a message saying why not.
pub fn write_overlay_regions(app: &App) -> Result<PathBuf, String> {
    let cwd = std::env::current_dir()
        .map_err(|e| format!("regions not written: no working directory: {e}"))?;
    write_overlay_regions_in(app, &cwd)
}

/// Writes [`overlay_regions`] as [`region_path`] names them: beside the
/// recording when it is not tracked by git and its directory takes the
/// file, else under the same name in `cwd` (a recording kept in a
/// repository is not littered, a read-only one still gets its regions).
/// Returns the file written.
pub fn write_overlay_regions_in(app: &App, cwd: &Path) -> Result<PathBuf, String> {
    let frame = app.frame.as_ref().ok_or("no frame shown yet")?;
    let beside = region_path(frame).ok_or("the frame has no file to write beside")?;
    let text = to_ds9_string_noted(&[BLOB_NOTE], &overlay_regions(app));
    let recording = location(frame).map(|l| PathBuf::from(&l.path));
    let why_not_beside = if recording.as_deref().is_some_and(tracked_by_git) {
        "the recording is tracked by git".to_string()
    } else {
        match std::fs::write(&beside, &text) {
            Ok(()) => return Ok(beside),
            Err(e) => format!("{}: {e}", beside.display()),
        }
    };
    let name = beside.file_name().ok_or("the frame has no file name")?;
    let here = cwd.join(name);
    std::fs::write(&here, &text).map_err(|e| {
        format!(
            "regions not written: not beside the recording ({why_not_beside}), nor in {}: {e}",
            here.display()
        )
    })?;
    Ok(here)
}

/// Whether git tracks `file` (`git ls-files --error-unmatch` in its
/// directory). No git, no repository or an untracked file: false. A git
/// that does not answer within 2 s: true, so the region file goes to the
/// working directory rather than perhaps into a repository.
fn tracked_by_git(file: &Path) -> bool {
    let (Some(dir), Some(name)) = (file.parent(), file.file_name()) else {
        return false;
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let child = std::process::Command::new("git")
        .arg("-C")
        .arg(dir)
        .args(["ls-files", "--error-unmatch", "--"])
        .arg(name)
        // The repository is the file's, whatever the environment says.
        .env_remove("GIT_DIR")
        .env_remove("GIT_WORK_TREE")
        .env_remove("GIT_INDEX_FILE")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn();
    let Ok(mut child) = child else {
        return false;
    };
    let end = Instant::now() + Duration::from_secs(2);
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return status.success(),
            Ok(None) if Instant::now() < end => std::thread::sleep(Duration::from_millis(5)),
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(source: &str) -> Option<String> {
        let f = Frame {
            meta: smfcouple_core::frame::FrameMeta {
                source: FrameLocation::parse(source).map(smfcouple_core::frame::Origin::File),
                ..Default::default()
            },
            image: ndarray::Array2::zeros((8, 8)),
            fields: Vec::new(),
        };
        region_path(&f).map(|p| p.display().to_string())
    }

    /// An interface showing a frame read from `file`.
    fn showing(file: &Path) -> App {
        let mut app = App::new(
            crate::theme::Theme::default(),
            true,
            crate::image_view::RenderMode::HalfBlock,
        );
        app.frame = Some(Arc::new(Frame {
            meta: smfcouple_core::frame::FrameMeta {
                source: Some(smfcouple_core::frame::Origin::File(FrameLocation {
                    path: file.display().to_string(),
                    hdu: 0,
                    plane: None,
                })),
                ..Default::default()
            },
            image: ndarray::Array2::zeros((8, 8)),
            fields: Vec::new(),
        }));
        app
    }

    fn git(dir: &Path, args: &[&str]) -> bool {
        std::process::Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    }

    #[test]
    fn w_writes_beside_an_untracked_recording() {
        let tmp = tempfile::tempdir().unwrap();
        let (rec, cwd) = (tmp.path().join("rec"), tmp.path().join("cwd"));
        std::fs::create_dir_all(&rec).unwrap();
        std::fs::create_dir_all(&cwd).unwrap();
        let file = rec.join("frame_00002.fits");
        std::fs::write(&file, b"").unwrap();
        let path = write_overlay_regions_in(&showing(&file), &cwd).unwrap();
        assert_eq!(path, rec.join("frame_00002.reg"));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains(BLOB_NOTE), "{text}");
        assert_eq!(std::fs::read_dir(&cwd).unwrap().count(), 0);
    }

    #[test]
    fn w_writes_into_the_working_directory_for_a_recording_git_tracks() {
        let tmp = tempfile::tempdir().unwrap();
        let (repo, cwd) = (tmp.path().join("repo"), tmp.path().join("cwd"));
        std::fs::create_dir_all(repo.join("run")).unwrap();
        std::fs::create_dir_all(&cwd).unwrap();
        if !git(&repo, &["init", "-q"]) {
            eprintln!("no git here: the tracked case is not tested");
            return;
        }
        let tracked = repo.join("run/frame_00002.fits");
        let untracked = repo.join("run/frame_00003.fits");
        std::fs::write(&tracked, b"").unwrap();
        std::fs::write(&untracked, b"").unwrap();
        assert!(git(&repo, &["add", "run/frame_00002.fits"]));
        let path = write_overlay_regions_in(&showing(&tracked), &cwd).unwrap();
        assert_eq!(path, cwd.join("frame_00002.reg"));
        assert!(path.exists());
        assert!(!repo.join("run/frame_00002.reg").exists());
        // In the same work tree but not tracked: beside it.
        let path = write_overlay_regions_in(&showing(&untracked), &cwd).unwrap();
        assert_eq!(path, repo.join("run/frame_00003.reg"));
    }

    #[test]
    fn the_sample_frames_of_this_checkout_count_as_tracked() {
        // The workspace's root, two floors above this crate.
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let root = root.canonicalize().unwrap();
        if !git(&root, &["rev-parse", "--is-inside-work-tree"]) {
            eprintln!("not a git checkout: nothing to check");
            return;
        }
        assert!(tracked_by_git(
            &root.join("sample-frames/single/frame_00000.fits")
        ));
        let tmp = tempfile::tempdir().unwrap();
        let copy = tmp.path().join("frame_00000.fits");
        std::fs::write(&copy, b"").unwrap();
        assert!(!tracked_by_git(&copy));
    }

    #[test]
    fn w_falls_back_to_the_working_directory_when_the_directory_takes_no_file() {
        let tmp = tempfile::tempdir().unwrap();
        // Gone since it was read (root may write anywhere, so no chmod).
        let file = tmp.path().join("gone/frame_00002.fits");
        let path = write_overlay_regions_in(&showing(&file), tmp.path()).unwrap();
        assert_eq!(path, tmp.path().join("frame_00002.reg"));
        assert!(path.exists());
        // Nowhere to write at all: the message names both places.
        let nowhere = tmp.path().join("no-cwd");
        let e = write_overlay_regions_in(&showing(&file), &nowhere).unwrap_err();
        assert!(e.contains("gone") && e.contains("no-cwd"), "{e}");
    }

    #[test]
    fn region_files_sit_beside_their_frames() {
        assert_eq!(
            at("run/frame_00012.fits[HDU 0]").unwrap(),
            "run/frame_00012.reg"
        );
        assert_eq!(at("run/f.fits[HDU 1]").unwrap(), "run/f.reg");
        assert_eq!(at("cube.fits plane 3").unwrap(), "cube_p3.reg");
        assert_eq!(at("m.FITS[HDU 3] plane 1").unwrap(), "m_h3_p1.reg");
        assert_eq!(at("x.fits.gz[HDU 0]").unwrap(), "x.reg");
    }
}
