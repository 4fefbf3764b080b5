//! The interface's contract with its source of frames: two channels, and
//! nothing else the interface depends on. The runtime's tasks stand behind
//! it for a live run ([`crate::live`]), the replay thread for a
//! recording ([`crate::replay`]):
//!
//! - [`Update`] (source → interface): one per processed frame, with the
//!   frame, the sequence's [`Snapshot`], the frame's [`TelemetryRow`], the
//!   messages of that frame and the counters. The channel is bounded; when
//!   the interface falls behind, updates are dropped for the display (and
//!   counted), never for the sequence or the telemetry.
//! - [`Control`] (interface → source): operator commands for the sequence,
//!   pause/resume and quit. Commands take effect before the next frame.
//!
//! With them, the plain types they carry ([`Stats`], [`ReplayInfo`],
//! [`ReplayControl`]); this module uses no other module of the crate.

use smfcouple_core::acquire::{AcquireConfig, Command, Effect, Level, Snapshot};
use smfcouple_core::closed_loop::{ClosedLoop, LoopError, Script};
use smfcouple_core::frame::Frame;
use smfcouple_core::sim::scene::Scene;
use smfcouple_core::telemetry::TelemetryRow;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender};

/// Frame counters, as the panel shows them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stats {
    /// Frames the source produced.
    pub produced: u64,
    /// Frames the sequence processed (equal to produced: none is lost).
    pub processed: u64,
    /// Updates the display did not receive because it was behind.
    pub display_dropped: u64,
    /// Frames per second over the last second of wall time (0 when
    /// unknown).
    pub fps: f64,
}

/// One processed frame, for the interface.
#[derive(Clone, Debug)]
pub struct Update {
    pub frame: Arc<Frame>,
    pub snapshot: Snapshot,
    pub telemetry: TelemetryRow,
    /// Messages of this frame and of the commands applied before it.
    pub messages: Vec<(Level, String)>,
    pub stats: Stats,
    /// Where a replay stands (`None` for a live source).
    pub replay: Option<ReplayInfo>,
    /// When the sequence's result for this frame was ready (a live
    /// source); the panel shows the age of what it draws from it.
    pub made: Option<std::time::Instant>,
    /// Rows of frames processed without being shown, before this one (a
    /// replay's seek), for the charts; oldest first.
    pub backfill: Vec<TelemetryRow>,
}

/// What the interface sends to the source.
#[derive(Clone, Debug, PartialEq)]
pub enum Control {
    /// An operator command for the sequence.
    Command(Command),
    /// Stop (true) or resume (false) producing frames.
    Pause(bool),
    /// Stop the stage and end.
    Quit,
    /// Stop the stage and end for this reason (the operator lost, a
    /// signal): the run's event log ends with it.
    End(String),
    /// Frame stepping and speed of a replay (a live source ignores it).
    Replay(ReplayControl),
}

/// Frame stepping and speed, from the interface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReplayControl {
    /// Forward (positive) or back by this many frames.
    Step(i64),
    First,
    Last,
    /// Frame N (0-based position in the recording).
    Goto(usize),
    Faster,
    Slower,
}

/// Where a replay stands, for the panel.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayInfo {
    /// Position of the frame shown (0-based) and frames known.
    pub position: usize,
    pub len: usize,
    /// Playback speed (1: the frames' own exposure rate).
    pub speed: f64,
    pub playing: bool,
    /// Following a directory (new frames keep arriving).
    pub watching: bool,
    /// What the sequence would have sent on this frame.
    pub would_send: Vec<String>,
    /// A seek under way: the frame reached and the one asked for.
    pub seeking: Option<(usize, usize)>,
    /// Following the newest frame of a watched directory, and the frames
    /// skipped to keep up.
    pub following: bool,
    pub skipped: u64,
}

/// The messages among a list of effects.
pub fn messages(effects: &[Effect]) -> Vec<(Level, String)> {
    effects
        .iter()
        .filter_map(|e| match e {
            Effect::Message(l, m) => Some((*l, m.clone())),
            _ => None,
        })
        .collect()
}

/// Nobody scripted at the keyboard: the operator's commands come from the
/// interface.
pub fn operator_script() -> Script {
    Script {
        select_at: u64::MAX,
        confirm_at: u64::MAX,
        ..Script::default()
    }
}

/// A closed loop driven by the operator (see [`operator_script`]).
pub fn interactive_loop(
    scene: Scene,
    seed: u64,
    cfg: AcquireConfig,
) -> Result<ClosedLoop, LoopError> {
    ClosedLoop::new(scene, seed, cfg, operator_script())
}

/// Step `cl` once and package the result (messages of earlier commands
/// first).
pub fn step_update(cl: &mut ClosedLoop, mut pending: Vec<(Level, String)>, stats: Stats) -> Update {
    let (frame, telemetry) = cl.step();
    pending.extend(messages(&cl.last_effects));
    Update {
        frame: Arc::new(frame),
        snapshot: cl.acq.snapshot().clone(),
        telemetry,
        messages: pending,
        stats,
        replay: None,
        made: None,
        backfill: Vec::new(),
    }
}

/// The interface's ends of the two channels: all the interface needs of a
/// frame source. Whoever feeds it sends [`Update`]s (bounded; drop for the
/// display, never for the sequence) and obeys [`Control`]s, ending on
/// [`Control::Quit`] or when the interface's ends are dropped.
pub struct Link {
    pub updates: Receiver<Update>,
    pub control: Sender<Control>,
}

/// Updates kept waiting for the interface before the display skips.
pub const QUEUE: usize = 8;
