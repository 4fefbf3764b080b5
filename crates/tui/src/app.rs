//! The interface's state: what is shown (the last frame and snapshot, the
//! chart histories, the messages), how (zoom, pan, stretch, colormap,
//! render mode, theme, the pixel readout), the one [`Modal`] overlay or
//! question that has the keys, and what the operator's keys, clicks and
//! pointer turn into. No terminal in here: keys and clicks go in,
//! [`Request`]s for the frame source come out, and [`crate::layout::draw`]
//! draws the state into any ratatui buffer, so tests drive it frame by
//! frame.

use crate::centre;
use crate::colormap::{ColorDepth, ColorLut, Colormap};
use crate::driver::{ReplayControl, ReplayInfo, Stats, Update};
use crate::event_log::{OperatorLog, utc_stamp};
use crate::fits_header::{self, FileHeader};
use crate::image_view::{
    DEFAULT_DEADBAND, DEFAULT_LEVELS, DotMemory, RenderMode, ViewMap, Viewport,
};
use crate::keys::{self, Action};
use crate::overlay::Mark;
use crate::stretch::{LevelMap, Limits, StretchParams, ZScaleParams};
use crate::theme::Theme;
use crossterm::event::{KeyEvent, MouseButton, MouseEvent, MouseEventKind};
use smfcouple_core::acquire::{Command, Level, Phase, Snapshot};
use smfcouple_core::frame::{Frame, Point};
use smfcouple_core::telemetry::TelemetryRow;
use smfcouple_io::fits::HeaderCard;
use std::collections::VecDeque;
use std::sync::Arc;

/// What the interface asks of the frame source.
#[derive(Clone, Debug, PartialEq)]
pub enum Request {
    Command(Command),
    Pause(bool),
    Quit,
    /// Frame stepping and speed (replay).
    Replay(ReplayControl),
    /// Write the overlays as a ds9 region file beside the frame (replay).
    WriteRegions,
    /// Save the screen and the frame shown ([`crate::save`]).
    Save,
}

/// The receiver chart's windows, seconds.
pub const RECEIVER_WINDOWS: [f64; 4] = [60.0, 300.0, 1800.0, 3600.0];

/// One chart sample (time in seconds; NaN where unknown).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub sep_px: f64,
    pub sep_mfd: f64,
    pub eta: f64,
    pub r: f64,
    pub r_avg: f64,
}

/// The overlay or question that has the keys: at most one is open, and
/// while one is, no key reaches the rest of the interface (each closes by
/// its own key or Esc, and q closes it and quits as anywhere). The mouse
/// is not held by any.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum Modal {
    #[default]
    None,
    /// The `?` help, lines scrolled past (it may not fit).
    Help { scroll: usize },
    /// The `l` event log, entries scrolled back from the newest.
    Log { scroll: usize },
    /// The `h` overlay of the frame's FITS header, lines scrolled past.
    Header { scroll: usize },
    /// Quitting was asked for while the loop is closed: the next key says
    /// whether (y or q again) or not (any other); asked on the footer.
    QuitQuestion,
    /// The frame number being typed after the jump key (replay), shown in
    /// the panel.
    Jump(String),
}

/// The interface state.
pub struct App {
    pub theme: Theme,
    /// Themes the theme key cycles through.
    pub themes: Vec<Theme>,
    /// The colours the terminal shows (TERM, COLORTERM).
    pub depth: ColorDepth,
    pub frame: Option<Arc<Frame>>,
    pub snapshot: Option<Snapshot>,
    pub last_row: Option<TelemetryRow>,
    pub stats: Stats,
    pub history: VecDeque<Sample>,
    /// Seconds of history the charts show.
    pub chart_window: f64,
    /// The receiver's readings (end time, counts), for its chart.
    pub receiver: VecDeque<(f64, f64)>,
    /// Seconds of readings the receiver chart shows (its own window: the
    /// flux is watched over minutes, the approach over seconds).
    pub receiver_window: f64,
    /// Mode-field diameter, pixels (MFD units).
    pub mfd: f64,
    /// The candidate under the highlight (index into the snapshot's list)
    /// and where it was, so the highlight follows it when the list reorders.
    pub highlight: usize,
    highlight_at: Option<Point>,
    /// The highlight rides on the selected target until the operator moves
    /// it (so a second Enter always confirms what was selected).
    highlight_on_target: bool,
    /// `None`: fit the whole image.
    pub view: Option<Viewport>,
    pub mode: RenderMode,
    pub stretch: StretchParams,
    pub colormap: Colormap,
    /// The overlay or question that has the keys.
    pub modal: Modal,
    /// Where the help opens: where it was when q closed it, else the top.
    help_scroll_left: usize,
    pub paused: bool,
    /// Newest last.
    pub messages: VecDeque<(Level, String)>,
    /// Something changed since the last draw.
    pub dirty: bool,
    /// The image changed since the last draw (a new frame or view).
    pub image_dirty: bool,
    /// The level map of the current frame (limits computed once per frame).
    pub levels: Option<LevelMap>,
    pub lut: ColorLut,
    pub memory: DotMemory,
    /// The image's pixel ↔ cell map of the last draw (for mouse clicks).
    pub image_map: Option<ViewMap>,
    /// Frames received and shown.
    pub received: u64,
    pub shown: u64,
    /// Index of the frame the last draw showed.
    pub last_drawn: Option<u64>,
    /// Where a replay stands (`None` on a live source); set by the
    /// updates, and before the first one by the replay command.
    pub replay: Option<ReplayInfo>,
    /// Enter selected a candidate: the next Enter confirms it.
    pub select_sent: bool,
    /// When the sequence's result for the frame shown was ready (a live
    /// source), and how old it was at the last look at the clock.
    pub frame_made: Option<std::time::Instant>,
    pub frame_age: Option<f64>,
    /// Every state change, alarm and operator command with its UTC time
    /// (the `l` pane, and the run's log file).
    pub log: OperatorLog,
    /// The wall clock at the last look (UTC times of the log).
    pub wall: Option<std::time::SystemTime>,
    /// Ring the terminal bell on the events that need the observer.
    pub bell: bool,
    /// Such an event happened since the bell last rang.
    pub bell_due: bool,
    /// The pixel (x, y, 0-based) whose value is read out: under the mouse
    /// pointer, or the crosshair's.
    pub readout: Option<(usize, usize)>,
    /// The keyboard crosshair is on: drawn on the readout pixel, moved by
    /// the arrows ([`keys::crosshair_step`]).
    pub crosshair: bool,
    /// The header read from a replayed frame's file, for the `h` overlay.
    pub file_header: Option<FileHeader>,
    /// The scene's keys: what a recording writes after the frame's own
    /// keys (live), or the first file's (replay).
    pub scene_keys: Vec<smfcouple_io::fits::HeaderKey>,
    /// Where `S` saves (the current directory when `None`).
    pub save_dir: Option<std::path::PathBuf>,
    /// The view `C` set, so that `C` again fits the whole image.
    pub centred_view: Option<Viewport>,
}

impl App {
    /// History kept for the charts.
    pub const HISTORY: usize = 1200;
    /// Receiver readings kept for its chart at most (an hour at 50 Hz).
    pub const RECEIVER_KEPT: usize = 180_000;
    /// Messages kept.
    pub const MESSAGES: usize = 8;

    /// An interface on a terminal with (`true`) or without 24-bit colour
    /// (then 256 colours).
    pub fn new(theme: Theme, truecolor: bool, mode: RenderMode) -> App {
        let depth = if truecolor {
            ColorDepth::TrueColor
        } else {
            ColorDepth::Indexed256
        };
        Self::with_depth(theme, depth, mode)
    }

    /// An interface on a terminal of colour depth `depth`
    /// ([`ColorDepth::detect`]).
    pub fn with_depth(theme: Theme, depth: ColorDepth, mode: RenderMode) -> App {
        let theme = theme.for_depth(depth);
        let colormap = theme.colormap;
        let lut = theme.lut(Some(colormap), DEFAULT_LEVELS, depth);
        App {
            themes: Vec::new(),
            depth,
            frame: None,
            snapshot: None,
            last_row: None,
            stats: Stats::default(),
            history: VecDeque::new(),
            chart_window: 20.0,
            receiver: VecDeque::new(),
            receiver_window: 300.0,
            mfd: 9.0,
            highlight: 0,
            highlight_at: None,
            highlight_on_target: false,
            view: None,
            mode,
            stretch: Self::default_stretch(),
            colormap,
            bell: true,
            bell_due: false,
            readout: None,
            crosshair: false,
            file_header: None,
            scene_keys: Vec::new(),
            save_dir: None,
            centred_view: None,
            log: OperatorLog::default(),
            wall: None,
            select_sent: false,
            frame_made: None,
            frame_age: None,
            modal: Modal::None,
            help_scroll_left: 0,
            paused: false,
            messages: VecDeque::new(),
            dirty: true,
            image_dirty: true,
            levels: None,
            lut,
            memory: DotMemory::new(DEFAULT_DEADBAND),
            image_map: None,
            received: 0,
            shown: 0,
            last_drawn: None,
            replay: None,
            theme,
        }
    }

    /// The display stretch the interface starts with: min-max limits and
    /// ds9's log stretch, which shows a bright star's AO halo and speckles
    /// (zscale, one key away, saturates them to white).
    pub fn default_stretch() -> StretchParams {
        StretchParams {
            limits: Limits::MinMax,
            stretch: crate::stretch::Stretch::LOG,
        }
    }

    /// The current phase (detecting before the first frame).
    pub fn phase(&self) -> Phase {
        self.snapshot
            .as_ref()
            .map_or(Phase::Detecting, |s| s.phase.clone())
    }

    /// Take in one processed frame.
    pub fn on_update(&mut self, u: Update) {
        self.received += 1;
        for m in u.messages {
            self.push_message(m.0, m.1);
        }
        // The charts' history: a replay that went back keeps what came
        // before the frame it went to; the frames a seek went through
        // without showing them come with the update.
        let first_t = u.backfill.first().map_or(u.telemetry.t, |r| r.t);
        while self.history.back().is_some_and(|s| s.t >= first_t) {
            self.history.pop_back();
        }
        for row in u.backfill.iter().chain(std::iter::once(&u.telemetry)) {
            self.history.push_back(Sample {
                t: row.t,
                sep_px: row.separation_px,
                sep_mfd: row.separation_mfd,
                eta: row.eta,
                r: row.r,
                r_avg: row.r_avg10,
            });
        }
        while self.history.len() > Self::HISTORY {
            self.history.pop_front();
        }
        // The receiver's readings: a replay that went back drops the later
        // ones; an hour is kept (the longest window).
        while self
            .receiver
            .back()
            .is_some_and(|r| r.0 > u.frame.meta.t + u.frame.meta.exptime)
        {
            self.receiver.pop_back();
        }
        for r in &u.frame.meta.receiver {
            if r.counts.is_finite() {
                self.receiver.push_back((r.t, r.counts));
            }
        }
        let newest = self.receiver.back().map_or(0.0, |r| r.0);
        while self.receiver.len() > Self::RECEIVER_KEPT
            || self
                .receiver
                .front()
                .is_some_and(|r| r.0 < newest - RECEIVER_WINDOWS[RECEIVER_WINDOWS.len() - 1])
        {
            self.receiver.pop_front();
        }
        self.levels = Some(LevelMap::for_image(
            &u.frame.image,
            &self.stretch,
            DEFAULT_LEVELS,
        ));
        if !matches!(u.snapshot.phase, Phase::Detecting | Phase::TargetSelected) {
            self.select_sent = false;
        }
        if let Some(before) = &self.snapshot
            && needs_the_observer(before, &u.snapshot)
        {
            self.bell_due = true;
            let what = match &u.snapshot.phase {
                Phase::Safe(why) => format!("stopped safe: {why}"),
                Phase::Failed(why) => format!("failed: {why}"),
                Phase::Aligning if before.phase == Phase::Holding => "lock lost".to_string(),
                _ if before.stage_link_up && !u.snapshot.stage_link_up => {
                    "stage link down".to_string()
                }
                p => p.name().replace('_', " "),
            };
            self.log_entry(
                Level::Error,
                format!("ALARM at frame {}: {what}", u.snapshot.frame),
            );
        }
        self.snapshot = Some(u.snapshot);
        self.last_row = Some(u.telemetry);
        self.frame = Some(u.frame);
        self.stats = u.stats;
        if u.replay.is_some() {
            self.replay = u.replay;
        }
        self.frame_made = u.made;
        self.frame_age = u.made.map(|_| 0.0);
        self.follow_highlight();
        self.dirty = true;
        self.image_dirty = true;
    }

    /// Look at the clock: the age of the frame shown. The screen is
    /// redrawn when the frame becomes stale and, while it is, every tenth
    /// of a second, so that a stalled source or a display far behind the
    /// sequence is seen at once.
    pub fn observe_clock(&mut self, now: std::time::Instant) {
        let Some(made) = self.frame_made else {
            return;
        };
        let age = now.saturating_duration_since(made).as_secs_f64();
        let before = self.frame_age;
        self.frame_age = Some(age);
        let stale_after = self.stale_after();
        let tenths = |a: Option<f64>| a.map(|a| (a * 10.0).floor() as u64);
        if age > stale_after && tenths(before) != tenths(Some(age)) {
            self.dirty = true;
        }
    }

    /// Seconds after which the frame shown is stale: three frame periods,
    /// and never under 1 s.
    pub fn stale_after(&self) -> f64 {
        let n = self.history.len();
        let period = if n >= 2 {
            self.history[n - 1].t - self.history[n - 2].t
        } else {
            0.0
        };
        (3.0 * period).max(1.0)
    }

    /// The age of the frame shown when it is stale.
    pub fn stale_age(&self) -> Option<f64> {
        self.frame_age.filter(|&a| a > self.stale_after())
    }

    /// The UTC time of the last look at the wall clock (empty before).
    fn stamp(&self) -> String {
        self.wall.map(utc_stamp).unwrap_or_default()
    }

    /// Log an entry (the pane and the log file), not shown on the message
    /// line.
    pub fn log_entry(&mut self, level: Level, text: String) {
        let stamp = self.stamp();
        self.log.push(stamp, level, text);
        if let Some(why) = self.log.failed.take() {
            self.messages.push_back((Level::Warn, why));
        }
    }

    pub fn push_message(&mut self, level: Level, text: String) {
        self.log_entry(level, text.clone());
        self.messages.push_back((level, text));
        while self.messages.len() > Self::MESSAGES {
            self.messages.pop_front();
        }
        self.dirty = true;
    }

    /// Keep the highlight on the same object when the candidate list is
    /// rebuilt: the candidate nearest where it was, within a few pixels.
    fn follow_highlight(&mut self) {
        let Some(s) = &self.snapshot else { return };
        let n = s.candidates.len();
        if n == 0 {
            self.highlight = 0;
            return;
        }
        if self.highlight_on_target
            && s.phase == Phase::TargetSelected
            && let Some(k) = s.selected
            && k < n
        {
            self.highlight = k;
            self.highlight_at = Some(s.candidates[k].centroid);
            return;
        }
        if let Some(p) = self.highlight_at {
            let best = s
                .candidates
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.centroid.dist(p).total_cmp(&b.1.centroid.dist(p)));
            if let Some((k, b)) = best
                && b.centroid.dist(p) <= 5.0
            {
                self.highlight = k;
            }
        }
        self.highlight = self.highlight.min(n - 1);
        self.highlight_at = Some(s.candidates[self.highlight].centroid);
    }

    fn set_highlight(&mut self, k: usize) {
        self.highlight_on_target = false;
        self.highlight = k;
        self.highlight_at = self
            .snapshot
            .as_ref()
            .and_then(|s| s.candidates.get(k))
            .map(|b| b.centroid);
        self.dirty = true;
    }

    fn candidates_len(&self) -> usize {
        self.snapshot.as_ref().map_or(0, |s| s.candidates.len())
    }

    /// A key pressed: what the source must do (the view changes here).
    /// What the operator asked the sequence or the source is logged.
    pub fn handle_key(&mut self, ev: &KeyEvent) -> Vec<Request> {
        let reqs = self.key_requests(ev);
        if !reqs.is_empty() {
            let what = match keys::binding_for(ev) {
                Some(b) if !b.help.is_empty() => b.help.to_string(),
                _ => format!("{:?}", reqs[0]),
            };
            let phase = self.phase().name().replace('_', " ");
            self.log_entry(Level::Info, format!("operator ({phase}): {what}"));
        }
        reqs
    }

    /// The open [`Modal`] has the key; without one, the crosshair's
    /// arrows, then the key table.
    fn key_requests(&mut self, ev: &KeyEvent) -> Vec<Request> {
        let binding = keys::binding_for(ev);
        let action = binding.map(|b| b.action);
        match &self.modal {
            Modal::QuitQuestion => self.confirm_key(ev),
            Modal::Jump(_) => self.jump_key(ev),
            Modal::Log { .. } => self.log_key(action),
            Modal::Header { .. } => self.header_key(action),
            Modal::Help { .. } => self.help_key(action),
            Modal::None => {
                if self.crosshair
                    && let Some((right, up)) = keys::crosshair_step(ev)
                {
                    self.move_crosshair(right, up);
                    return Vec::new();
                }
                match binding {
                    Some(b) if b.when == keys::When::Replay && self.replay.is_none() => Vec::new(),
                    Some(b) => {
                        let phase = self.phase();
                        if !b.when.applies(&phase) {
                            self.push_message(
                                Level::Warn,
                                format!("'{}' is not available while {}", b.help, phase.name()),
                            );
                            return Vec::new();
                        }
                        self.act(b.action)
                    }
                    None => Vec::new(),
                }
            }
        }
    }

    /// The scroll of the open overlay (help, log, header).
    fn modal_scroll(&mut self) -> Option<&mut usize> {
        match &mut self.modal {
            Modal::Help { scroll } | Modal::Log { scroll } | Modal::Header { scroll } => {
                Some(scroll)
            }
            _ => None,
        }
    }

    /// A key while the event log is open: as the help, nothing passes
    /// through it.
    fn log_key(&mut self, action: Option<Action>) -> Vec<Request> {
        match action {
            Some(Action::Log | Action::Escape) => {
                self.modal = Modal::None;
                self.dirty = true;
                Vec::new()
            }
            Some(Action::PrevCandidate | Action::PanUp) => {
                let most = self.log.len().saturating_sub(1);
                if let Some(scroll) = self.modal_scroll() {
                    *scroll = (*scroll + 1).min(most);
                }
                self.dirty = true;
                Vec::new()
            }
            Some(Action::NextCandidate | Action::PanDown) => {
                if let Some(scroll) = self.modal_scroll() {
                    *scroll = scroll.saturating_sub(1);
                }
                self.dirty = true;
                Vec::new()
            }
            Some(Action::Quit) => {
                self.modal = Modal::None;
                self.act(Action::Quit)
            }
            _ => {
                self.messages.push_back((
                    Level::Warn,
                    "the event log is open: l or Esc closes it".into(),
                ));
                self.dirty = true;
                Vec::new()
            }
        }
    }

    /// A key while the header overlay is open: `h` or Esc closes it, the
    /// arrows scroll it, quitting is asked for as anywhere; anything else
    /// is refused with what closes it.
    fn header_key(&mut self, action: Option<Action>) -> Vec<Request> {
        self.dirty = true;
        match action {
            Some(Action::Header | Action::Escape) => {
                self.modal = Modal::None;
                Vec::new()
            }
            Some(Action::NextCandidate | Action::PanDown) => {
                let n = fits_header::line_count(&self.header_contents());
                if let Some(scroll) = self.modal_scroll() {
                    *scroll = (*scroll + 1).min(n.saturating_sub(1));
                }
                Vec::new()
            }
            Some(Action::PrevCandidate | Action::PanUp) => {
                if let Some(scroll) = self.modal_scroll() {
                    *scroll = scroll.saturating_sub(1);
                }
                Vec::new()
            }
            Some(Action::Quit) => {
                self.modal = Modal::None;
                self.act(Action::Quit)
            }
            _ => {
                self.push_message(Level::Warn, "the header is open: h or Esc closes it".into());
                Vec::new()
            }
        }
    }

    /// A key while the help is open: nothing passes through it; it
    /// closes, or quitting is asked for; other keys are refused with what
    /// closes it.
    fn help_key(&mut self, action: Option<Action>) -> Vec<Request> {
        match action {
            Some(Action::Help | Action::Escape) => {
                self.modal = Modal::None;
                self.help_scroll_left = 0;
                self.dirty = true;
                Vec::new()
            }
            // The arrows scroll a help that does not fit.
            Some(Action::NextCandidate | Action::PanDown) => {
                let n = keys::help_lines_for(self.replay.is_some()).len();
                if let Some(scroll) = self.modal_scroll() {
                    *scroll = (*scroll + 1).min(n.saturating_sub(1));
                }
                self.dirty = true;
                Vec::new()
            }
            Some(Action::PrevCandidate | Action::PanUp) => {
                if let Some(scroll) = self.modal_scroll() {
                    *scroll = scroll.saturating_sub(1);
                }
                self.dirty = true;
                Vec::new()
            }
            Some(Action::Quit) => {
                // Closed by q, the help opens again where it was.
                self.close_modal();
                self.act(Action::Quit)
            }
            _ => {
                self.push_message(Level::Warn, "the help is open: ? or Esc closes it".into());
                Vec::new()
            }
        }
    }

    /// Close what is open, the help remembering its scroll.
    fn close_modal(&mut self) {
        if let Modal::Help { scroll } = self.modal {
            self.help_scroll_left = scroll;
        }
        self.modal = Modal::None;
    }

    /// The key after quitting was asked for: y or q quits, anything else
    /// stays.
    fn confirm_key(&mut self, ev: &KeyEvent) -> Vec<Request> {
        use crossterm::event::KeyCode;
        self.modal = Modal::None;
        self.dirty = true;
        let again = matches!(keys::action_for(ev), Some(Action::Quit));
        if matches!(ev.code, KeyCode::Char('y') | KeyCode::Char('Y')) || again {
            vec![Request::Quit]
        } else {
            self.push_message(Level::Info, "not quitting: the loop goes on".into());
            Vec::new()
        }
    }

    /// Whether to ring the bell now (once per event; never with the bell
    /// off).
    pub fn take_bell(&mut self) -> bool {
        std::mem::take(&mut self.bell_due) && self.bell
    }

    /// The question while quitting waits for a yes: what quitting does.
    pub fn quit_question(&self) -> Option<String> {
        (self.modal == Modal::QuitQuestion).then(|| {
            format!(
                "QUIT while {}? the stage is stopped and the loop ends · y or q quits, any other key stays",
                self.phase().name().replace('_', " ")
            )
        })
    }

    /// What the header overlay shows: its title and its cards, or a line
    /// saying why there are none ([`fits_header::contents`]).
    pub fn header_contents(&self) -> (String, Result<Vec<HeaderCard>, String>) {
        fits_header::contents(
            self.frame.as_deref(),
            self.replay.is_some(),
            self.file_header.as_ref(),
            &self.scene_keys,
        )
    }

    /// A key while a frame number is typed: digits, Backspace, Enter
    /// jumps, Esc gives up.
    fn jump_key(&mut self, ev: &KeyEvent) -> Vec<Request> {
        use crossterm::event::KeyCode;
        self.dirty = true;
        let Modal::Jump(typed) = &mut self.modal else {
            return Vec::new();
        };
        match ev.code {
            KeyCode::Char(c) if c.is_ascii_digit() && typed.len() < 9 => {
                typed.push(c);
                Vec::new()
            }
            KeyCode::Backspace => {
                typed.pop();
                Vec::new()
            }
            KeyCode::Enter => {
                let n = typed.parse::<usize>().ok();
                self.modal = Modal::None;
                n.map_or_else(Vec::new, |n| vec![Request::Replay(ReplayControl::Goto(n))])
            }
            KeyCode::Esc => {
                self.modal = Modal::None;
                Vec::new()
            }
            _ => Vec::new(),
        }
    }

    /// Carry out an action.
    pub fn act(&mut self, action: Action) -> Vec<Request> {
        self.dirty = true;
        let cmd = |c: Command| vec![Request::Command(c)];
        let phase = self.phase();
        match action {
            Action::Quit => {
                // Closing the loop took the operator a minute; one stray
                // key must not undo it.
                let closed = matches!(
                    phase,
                    Phase::Identified | Phase::Aligning | Phase::Holding | Phase::Safe(_)
                ) && self.replay.is_none();
                if closed {
                    self.open(Modal::QuitQuestion);
                    Vec::new()
                } else {
                    vec![Request::Quit]
                }
            }
            Action::Escape => {
                // Closes an overlay, never the quit question (its own key
                // answers it).
                if self.modal != Modal::QuitQuestion {
                    self.close_modal();
                }
                Vec::new()
            }
            Action::Help => {
                if matches!(self.modal, Modal::Help { .. }) {
                    self.close_modal();
                } else {
                    self.open(Modal::Help {
                        scroll: self.help_scroll_left,
                    });
                }
                Vec::new()
            }
            Action::Log => {
                self.toggle(Modal::Log { scroll: 0 });
                Vec::new()
            }
            Action::NextCandidate | Action::PrevCandidate => {
                // Another candidate: the next Enter selects it.
                self.select_sent = false;
                let n = self.candidates_len();
                if n > 0 {
                    let k = if action == Action::NextCandidate {
                        (self.highlight + 1) % n
                    } else {
                        (self.highlight + n - 1) % n
                    };
                    self.set_highlight(k);
                }
                Vec::new()
            }
            Action::SelectOrConfirm => {
                let selected = self.snapshot.as_ref().and_then(|s| s.selected);
                if self.select_sent {
                    // The second Enter confirms, however quickly it follows
                    // the first (before any frame says the target is
                    // selected) and whatever the blob does meanwhile.
                    self.select_sent = false;
                    cmd(Command::Confirm)
                } else if self.candidates_len() == 0 {
                    self.push_message(Level::Warn, "no candidate to select".into());
                    Vec::new()
                } else if phase == Phase::TargetSelected && selected == Some(self.highlight) {
                    cmd(Command::Confirm)
                } else {
                    self.highlight_on_target = true;
                    self.select_sent = true;
                    cmd(Command::Select(self.highlight))
                }
            }
            Action::RaiseThreshold => cmd(Command::RaiseThreshold),
            Action::LowerThreshold => cmd(Command::LowerThreshold),
            Action::RaiseMinRadius => cmd(Command::RaiseMinSigma),
            Action::LowerMinRadius => cmd(Command::LowerMinSigma),
            Action::RaiseMaxRadius => cmd(Command::RaiseMaxSigma),
            Action::LowerMaxRadius => cmd(Command::LowerMaxSigma),
            Action::ToggleRefs => {
                let on = self.snapshot.as_ref().is_some_and(|s| s.refs_on);
                cmd(if on {
                    Command::RefsOff
                } else {
                    Command::RefsOn
                })
            }
            Action::ToggleAlign => cmd(if matches!(phase, Phase::Aligning | Phase::Holding) {
                Command::StopAlign
            } else {
                Command::StartAlign
            }),
            Action::Abort => cmd(Command::Abort),
            Action::Pause => {
                self.paused = !self.paused;
                vec![Request::Pause(self.paused)]
            }
            Action::RenderMode => {
                self.mode = match self.mode {
                    RenderMode::HalfBlock => RenderMode::BRAILLE,
                    RenderMode::Braille(_) => RenderMode::HalfBlock,
                };
                self.view_changed();
                Vec::new()
            }
            Action::Stretch => {
                self.stretch.stretch = self.stretch.stretch.cycle();
                self.relevel();
                Vec::new()
            }
            Action::Limits => {
                self.stretch.limits = match self.stretch.limits {
                    Limits::ZScale(_) => Limits::MinMax,
                    _ => Limits::ZScale(ZScaleParams::default()),
                };
                self.relevel();
                Vec::new()
            }
            Action::Colormap => {
                self.colormap = self.colormap.cycle();
                self.relut();
                Vec::new()
            }
            Action::ZoomIn | Action::ZoomOut => {
                let mut v = self.current_view();
                if action == Action::ZoomIn {
                    v.zoom_in()
                } else {
                    v.zoom_out()
                }
                self.view = Some(v);
                self.view_changed();
                Vec::new()
            }
            Action::PanLeft | Action::PanRight | Action::PanUp | Action::PanDown => {
                let mut v = self.current_view();
                let step = 4;
                let (r, d) = match action {
                    Action::PanLeft => (-step, 0),
                    Action::PanRight => (step, 0),
                    Action::PanUp => (0, -step),
                    _ => (0, step),
                };
                v.pan_cells(r, d, self.mode);
                self.view = Some(v);
                self.view_changed();
                Vec::new()
            }
            Action::ResetView => {
                self.view = None;
                self.view_changed();
                Vec::new()
            }
            Action::NextFrame => vec![Request::Replay(ReplayControl::Step(1))],
            Action::PrevFrame => vec![Request::Replay(ReplayControl::Step(-1))],
            Action::FirstFrame => vec![Request::Replay(ReplayControl::First)],
            Action::LastFrame => vec![Request::Replay(ReplayControl::Last)],
            Action::Faster => vec![Request::Replay(ReplayControl::Faster)],
            Action::Slower => vec![Request::Replay(ReplayControl::Slower)],
            Action::JumpToFrame => {
                self.open(Modal::Jump(String::new()));
                Vec::new()
            }
            Action::WriteRegions => vec![Request::WriteRegions],
            Action::Crosshair => {
                self.crosshair = !self.crosshair;
                self.readout = if self.crosshair {
                    self.readout.or_else(|| self.centre_pixel())
                } else {
                    None
                };
                Vec::new()
            }
            Action::Header => {
                self.toggle(Modal::Header { scroll: 0 });
                Vec::new()
            }
            Action::Save => vec![Request::Save],
            Action::Maintenance => {
                let m = self
                    .snapshot
                    .as_ref()
                    .map(|s| s.maintenance.modes)
                    .unwrap_or_default();
                cmd(Command::SetMaintenance(m.next()))
            }
            Action::ScanNow => cmd(Command::Scan),
            Action::ReceiverWindow => {
                let k = RECEIVER_WINDOWS
                    .iter()
                    .position(|w| *w == self.receiver_window)
                    .map_or(0, |k| (k + 1) % RECEIVER_WINDOWS.len());
                self.receiver_window = RECEIVER_WINDOWS[k];
                self.push_message(
                    Level::Info,
                    format!(
                        "receiver chart: the last {:.0} min",
                        self.receiver_window / 60.0
                    ),
                );
                Vec::new()
            }
            Action::CentreOnTarget => {
                if self.view.is_some() && self.view == self.centred_view {
                    self.view = None;
                    self.centred_view = None;
                } else {
                    let point = centre::target_point(self.snapshot.as_ref(), self.highlight);
                    match centre::target_view(
                        self.image_map,
                        point,
                        self.current_view(),
                        self.mode,
                        self.mfd,
                    ) {
                        Ok(v) => {
                            self.view = Some(v);
                            self.centred_view = Some(v);
                        }
                        Err(why) => self.push_message(Level::Warn, why),
                    }
                }
                self.view_changed();
                Vec::new()
            }
            Action::Theme => {
                if !self.themes.is_empty() {
                    let k = self
                        .themes
                        .iter()
                        .position(|t| t.name == self.theme.name)
                        .map_or(0, |k| (k + 1) % self.themes.len());
                    let t = self.themes[k].clone();
                    self.theme = t.for_depth(self.depth);
                    self.colormap = self.theme.colormap;
                    self.relut();
                    self.push_message(Level::Info, format!("theme: {}", self.theme.name));
                }
                Vec::new()
            }
        }
    }

    /// Open `m` (the log or the header, at the top), or close it when an
    /// overlay of its kind is open.
    fn toggle(&mut self, m: Modal) {
        if std::mem::discriminant(&self.modal) == std::mem::discriminant(&m) {
            self.modal = Modal::None;
        } else {
            self.open(m);
        }
    }

    /// Open `m` in place of what is open.
    fn open(&mut self, m: Modal) {
        self.close_modal();
        self.modal = m;
    }

    /// A mouse event: a left click selects ([`App::click`]), motion (any-
    /// event tracking, which mouse capture turns on) and drags move the
    /// readout ([`App::pointer`]), the wheel zooms ([`App::scroll`]).
    pub fn handle_mouse(&mut self, m: &MouseEvent) -> Vec<Request> {
        match m.kind {
            MouseEventKind::Down(MouseButton::Left) => self.click(m.column, m.row),
            MouseEventKind::Moved | MouseEventKind::Drag(_) => {
                self.pointer(m.column, m.row);
                Vec::new()
            }
            MouseEventKind::ScrollUp | MouseEventKind::ScrollDown => {
                self.scroll(m.column, m.row, m.kind == MouseEventKind::ScrollUp);
                Vec::new()
            }
            _ => Vec::new(),
        }
    }

    /// A mouse click at terminal cell (`col`, `row`): select the candidate
    /// under it (the nearest within its radius plus a cell).
    pub fn click(&mut self, col: u16, row: u16) -> Vec<Request> {
        let Some(map) = self.image_map else {
            return Vec::new();
        };
        let Some(p) = map.cell_to_image(col, row) else {
            return Vec::new();
        };
        if !keys::When::Choosing.applies(&self.phase()) {
            return Vec::new();
        }
        let (dx, dy) = map.mode.dots_per_cell();
        let cell_px = (dx.max(dy) as f64) / map.view.zoom;
        let Some(s) = &self.snapshot else {
            return Vec::new();
        };
        let hit = s
            .candidates
            .iter()
            .enumerate()
            .map(|(k, b)| (k, b.centroid.dist(p), b.radius))
            .filter(|&(_, d, r)| d <= r + cell_px)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match hit {
            Some((k, _, _)) => {
                self.set_highlight(k);
                self.highlight_on_target = true;
                self.log_entry(
                    Level::Info,
                    format!("operator: candidate {} selected with the mouse", k + 1),
                );
                vec![Request::Command(Command::Select(k))]
            }
            None => Vec::new(),
        }
    }

    /// The mouse wheel at terminal cell (`col`, `row`): zoom in (`up`) or
    /// out by ×2 keeping the image point under the pointer in place.
    pub fn scroll(&mut self, col: u16, row: u16, up: bool) {
        let Some(map) = self.image_map else { return };
        let Some(p) = map.cell_to_image(col, row) else {
            return;
        };
        let mut v = self.current_view();
        v.zoom_about(if up { 2.0 } else { 0.5 }, p);
        self.view = Some(v);
        self.view_changed();
        self.dirty = true;
    }

    /// The mouse pointer moved to terminal cell (`col`, `row`): the pixel
    /// under it is read out (the crosshair, when on, jumps there). Off the
    /// image the readout goes, unless the crosshair holds it.
    pub fn pointer(&mut self, col: u16, row: u16) {
        let under = self.image_map.and_then(|m| m.cell_to_pixel(col, row));
        let readout = match under {
            Some(p) => Some(p),
            None if self.crosshair => self.readout,
            None => None,
        };
        if readout != self.readout {
            self.readout = readout;
            self.dirty = true;
        }
    }

    /// Move the crosshair by whole image pixels, `right` and `up` on the
    /// screen whatever the orientation, within the image; the view follows
    /// when it leaves the screen.
    pub fn move_crosshair(&mut self, right: i64, up: i64) {
        let Some(f) = &self.frame else { return };
        let (nx, ny) = (f.nx(), f.ny());
        let Some((x, y)) = self.readout.or_else(|| self.centre_pixel()) else {
            return;
        };
        let mut view = self.current_view();
        // ds9 orientation: up on the screen is +y.
        let dy = if view.y_up { up } else { -up };
        let step = |v: usize, d: i64, n: usize| (v as i64 + d).clamp(0, n as i64 - 1) as usize;
        let p = (step(x, right, nx), step(y, dy, ny));
        self.readout = Some(p);
        self.dirty = true;
        if let Some(map) = self.image_map {
            let at = Point::new(p.0 as f64, p.1 as f64);
            let m = ViewMap::new(map.area, self.mode, view, (nx, ny));
            if m.image_to_cell(at).is_none() {
                view.center = at;
                self.view = Some(view);
                self.view_changed();
            }
        }
    }

    /// The pixel at the centre of the view (where the crosshair starts
    /// without a pointer), `None` before the first frame.
    fn centre_pixel(&self) -> Option<(usize, usize)> {
        let f = self.frame.as_ref()?;
        let (nx, ny) = (f.nx(), f.ny());
        if nx == 0 || ny == 0 {
            return None;
        }
        let c = self.current_view().center;
        let px = |v: f64, n: usize| {
            if v.is_finite() {
                v.round().clamp(0.0, (n - 1) as f64) as usize
            } else {
                n / 2
            }
        };
        Some((px(c.x, nx), px(c.y, ny)))
    }

    /// The readout: the pixel (0-based) and its value in the frame shown
    /// (`None` without one, or off this frame).
    pub fn readout_value(&self) -> Option<(usize, usize, f32)> {
        let (x, y) = self.readout?;
        let v = *self.frame.as_ref()?.image.get([y, x])?;
        Some((x, y, v))
    }

    /// The readout as the image's bottom line writes it: `x,y FITS
    /// x+1,y+1 · value ADU`.
    pub fn readout_text(&self) -> Option<String> {
        let (x, y, v) = self.readout_value()?;
        Some(format!(
            "{x},{y} FITS {},{} · {} ADU",
            x + 1,
            y + 1,
            crate::image_view::adu_label(v)
        ))
    }

    /// The viewport in use (the fit when none was set), for `area`.
    pub fn current_view(&self) -> Viewport {
        if let Some(v) = self.view {
            return v;
        }
        match (&self.frame, self.image_map) {
            (Some(f), Some(m)) => Viewport::fit(f.nx(), f.ny(), m.area, self.mode),
            (Some(f), None) => Viewport::centered(f.nx(), f.ny()),
            _ => Viewport::centered(256, 256),
        }
    }

    fn view_changed(&mut self) {
        self.memory.clear();
        self.image_dirty = true;
    }

    fn relevel(&mut self) {
        if let Some(f) = &self.frame {
            self.levels = Some(LevelMap::for_image(&f.image, &self.stretch, DEFAULT_LEVELS));
        }
        self.view_changed();
    }

    fn relut(&mut self) {
        self.lut = self
            .theme
            .lut(Some(self.colormap), DEFAULT_LEVELS, self.depth);
        self.view_changed();
    }

    /// The overlay marks for the current snapshot (Fig. 3): red circles on
    /// the candidates while they matter, the selection ring on the
    /// highlighted one, the cyan + on the filtered centroid, lime circles
    /// on the references and a lime X on the science fiber, a diamond
    /// on a binary companion, and the readout crosshair when it is on.
    pub fn marks(&self) -> Vec<Mark> {
        let mut marks = Vec::new();
        let Some(s) = &self.snapshot else {
            return marks;
        };
        let phase = &s.phase;
        let before_loop = keys::When::BeforeLoop.applies(phase);
        let choosing = keys::When::Choosing.applies(phase);
        // A companion the frame knows of (simulated frames): the candidate
        // on it gets the companion's mark instead of a red circle.
        let companion = self.frame.as_ref().and_then(|f| {
            f.fields
                .iter()
                .find(|sf| sf.name == "companion")
                .map(|sf| sf.position)
        });
        let comp_k = companion.and_then(|p| {
            s.candidates
                .iter()
                .enumerate()
                .filter(|(k, b)| Some(*k) != s.selected && b.centroid.dist(p) <= b.radius + 2.0)
                .min_by(|a, b| a.1.centroid.dist(p).total_cmp(&b.1.centroid.dist(p)))
                .map(|(k, _)| k)
        });
        if before_loop {
            for (k, b) in s.candidates.iter().enumerate() {
                if Some(k) == comp_k {
                    marks.push(Mark::companion(b.centroid).with_label(format!("{k} comp")));
                } else if Some(k) != s.selected || s.target.is_none() {
                    marks.push(Mark::candidate(b.centroid, b.radius).with_label(k.to_string()));
                }
            }
        }
        if choosing && let Some(b) = s.candidates.get(self.highlight) {
            marks.push(Mark::selection(b.centroid, b.radius));
        }
        if let Some(r) = &s.references {
            let predicted = s.tracked_by_measurement == Some(false);
            for p in r {
                marks.push(if predicted {
                    Mark::predicted_reference(*p, 2.5)
                } else {
                    Mark::reference(*p, 2.5)
                });
            }
        }
        if let Some(f) = s.fiber {
            marks.push(Mark::fiber(f));
        }
        if let Some(t) = &s.target {
            marks.push(Mark::centroid(t.filtered));
        }
        if self.crosshair
            && let Some((x, y, _)) = self.readout_value()
        {
            marks.push(Mark::crosshair(Point::new(x as f64, y as f64)));
        }
        marks
    }
}

/// A change from `before` to `now` the observer must hear about: lock lost
/// (holding to aligning), a safe stop (target lost, stage link down,
/// camera lost), a failed run, or the stage link going down.
pub fn needs_the_observer(before: &Snapshot, now: &Snapshot) -> bool {
    let lock_lost = before.phase == Phase::Holding && now.phase == Phase::Aligning;
    // Entering safe or failed (not a safe state's reason changing).
    let stopped = match (&before.phase, &now.phase) {
        (Phase::Safe(_) | Phase::Failed(_), Phase::Safe(_)) => false,
        (Phase::Failed(_), Phase::Failed(_)) => false,
        (_, Phase::Safe(_) | Phase::Failed(_)) => true,
        _ => false,
    };
    let link_down = before.stage_link_up && !now.stage_link_up;
    lock_lost || stopped || link_down
}
