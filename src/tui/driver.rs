//! The interface's source of frames: a thread that steps the simulator and
//! the acquisition sequence at the frame period and talks to the interface
//! over two channels. This is the whole contract the interface depends on,
//! so another source (the runtime's tasks) can stand behind it:
//!
//! - [`Update`] (source → interface): one per processed frame, with the
//!   frame, the sequence's [`Snapshot`], the frame's [`TelemetryRow`], the
//!   messages of that frame and the counters. The channel is bounded; when
//!   the interface falls behind, updates are dropped for the display (and
//!   counted), never for the sequence or the telemetry.
//! - [`Control`] (interface → source): operator commands for the sequence,
//!   pause/resume and quit. Commands take effect before the next frame.

use crate::core::acquire::{AcquireConfig, Command, Effect, Level, Snapshot};
use crate::core::closed_loop::{ClosedLoop, LoopError, Script};
use crate::core::frame::Frame;
use crate::core::sim::scene::Scene;
use crate::core::telemetry::TelemetryRow;
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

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
    pub replay: Option<crate::tui::replay::ReplayInfo>,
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
    /// Frame stepping and speed of a replay (a live source ignores it).
    Replay(crate::tui::replay::ReplayControl),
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

/// A closed loop with nobody scripted at the keyboard: the operator's
/// commands come from the interface.
pub fn interactive_loop(
    scene: Scene,
    seed: u64,
    cfg: AcquireConfig,
) -> Result<ClosedLoop, LoopError> {
    let script = Script {
        select_at: u64::MAX,
        confirm_at: u64::MAX,
        ..Script::default()
    };
    ClosedLoop::new(scene, seed, cfg, script)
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

/// The simulator thread behind a [`Link`].
pub struct Driver {
    pub link: Link,
    thread: Option<JoinHandle<()>>,
}

impl Driver {
    /// Updates kept waiting for the interface before the display skips.
    pub const QUEUE: usize = 8;

    /// Start stepping `cl` every `period` (zero: as fast as it goes).
    pub fn spawn(cl: ClosedLoop, period: Duration) -> Driver {
        let (utx, urx) = mpsc::sync_channel(Self::QUEUE);
        let (ctx, crx) = mpsc::channel();
        let thread = std::thread::spawn(move || run(cl, period, utx, crx));
        Driver {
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

impl Drop for Driver {
    fn drop(&mut self) {
        self.stop();
    }
}

fn run(mut cl: ClosedLoop, period: Duration, tx: SyncSender<Update>, rx: Receiver<Control>) {
    let mut stats = Stats::default();
    let mut paused = false;
    let mut pending: Vec<(Level, String)> = Vec::new();
    let mut next = Instant::now();
    let mut window: (Instant, u64) = (Instant::now(), 0);
    loop {
        // Commands first: they act before the next frame.
        loop {
            let msg = if paused {
                match rx.recv_timeout(Duration::from_millis(50)) {
                    Ok(m) => Some(m),
                    Err(RecvTimeoutError::Timeout) => None,
                    Err(RecvTimeoutError::Disconnected) => Some(Control::Quit),
                }
            } else {
                match rx.try_recv() {
                    Ok(m) => Some(m),
                    Err(mpsc::TryRecvError::Empty) => None,
                    Err(mpsc::TryRecvError::Disconnected) => Some(Control::Quit),
                }
            };
            match msg {
                Some(Control::Command(c)) => pending.extend(messages(&cl.command(c))),
                Some(Control::Pause(p)) => {
                    paused = p;
                    next = Instant::now();
                }
                Some(Control::Quit) => {
                    cl.sim.stage_mut().stop();
                    return;
                }
                Some(Control::Replay(_)) => {}
                None if paused => {}
                None => break,
            }
        }
        let now = Instant::now();
        if now < next {
            std::thread::sleep(next - now);
        }
        next = if now > next + period {
            now + period
        } else {
            next + period
        };
        stats.produced += 1;
        stats.processed += 1;
        let el = window.0.elapsed();
        if el >= Duration::from_secs(1) {
            stats.fps = (stats.processed - window.1) as f64 / el.as_secs_f64();
            window = (Instant::now(), stats.processed);
        }
        let u = step_update(&mut cl, std::mem::take(&mut pending), stats);
        match tx.try_send(u) {
            Ok(()) => {}
            Err(TrySendError::Full(u)) => {
                stats.display_dropped += 1;
                // Messages are not lost with the dropped frame.
                pending = u.messages;
            }
            Err(TrySendError::Disconnected(_)) => return,
        }
    }
}
