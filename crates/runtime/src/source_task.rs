//! The source task, on a blocking thread: it asks a [`FrameSource`] for
//! frames and passes them to the core in order, paced on the wall clock or
//! as fast as the core takes them. For a simulated plant it first takes
//! the core's plant updates (waiting for them in lock-step) and asks the
//! stage task for the position at the frame time, so every command sent
//! so far has reached the plant before the frame is made. The frame edge
//! is a bounded channel the task waits on (back-pressure), never a
//! try-send that drops.

use crate::frame_source::{FrameSource, Next, PlantInput};
use crate::stage_task::StageRequest;
use crate::{Counters, SourceControl};
use smfcouple_core::frame::{Frame, Point};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot};

/// What the source passes to the core: a frame with the instant the
/// source finished it, or a frame that could not be read.
pub(crate) enum Timed {
    Frame {
        frame: Box<Frame>,
        at: Instant,
    },
    Problem(String),
    /// The frame before was used after a repair (blank pixels filled).
    Repaired(String),
    /// The camera stopped delivering frames, and why.
    CameraDown(String),
    /// It delivers again.
    CameraUp,
}

/// The core's answer to the source for one frame.
pub(crate) struct PlantUpdate {
    pub refs: Option<bool>,
}

/// What the source task hands back.
#[derive(Default)]
pub(crate) struct SourceReport {
    pub late: u64,
    pub max_lag_ms: f64,
}

/// The source task's inputs.
pub(crate) struct SourceTask {
    pub source: Box<dyn FrameSource>,
    /// Items to give (problems included).
    pub frames: usize,
    pub paced_hz: Option<f64>,
    pub lockstep: bool,
    /// The stage lives outside the simulator: its position goes in.
    pub external: bool,
    pub frame_tx: mpsc::Sender<Timed>,
    pub plant_rx: mpsc::UnboundedReceiver<PlantUpdate>,
    pub stage_tx: mpsc::Sender<StageRequest>,
    pub counters: Arc<Counters>,
    pub control: Arc<SourceControl>,
}

pub(crate) fn source_loop(mut t: SourceTask) -> SourceReport {
    let mut rep = SourceReport::default();
    let mut start = Instant::now();
    let mut anchor = 0usize;
    // A watched directory comes at the camera's pace.
    let period = if t.source.self_paced() {
        None
    } else {
        t.paced_hz.map(|hz| Duration::from_secs_f64(1.0 / hz))
    };
    let mut refs = None;
    let mut k = 0usize;
    // The repair note of the frame just read, if it had one.
    let mut repaired: Option<String> = None;
    // The camera has been reported lost (an INDI camera).
    let mut camera_down = false;
    while k < t.frames {
        if t.control.paused() {
            while t.control.paused() && !t.control.stopped() {
                std::thread::sleep(Duration::from_millis(10));
            }
            // The camera restarts on its schedule from now, not in a burst.
            start = Instant::now();
            anchor = k;
        }
        if t.control.stopped() {
            break;
        }
        if let Some(p) = period {
            let due = start + p * (k - anchor) as u32;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            } else {
                let lag = now - due;
                rep.max_lag_ms = rep.max_lag_ms.max(lag.as_secs_f64() * 1e3);
                if lag > p {
                    // Held up by back-pressure for more than a period: count
                    // it and keep the rate from here rather than bursting.
                    rep.late += 1;
                    t.counters.late.fetch_add(1, Ordering::SeqCst);
                    start = now;
                    anchor = k;
                }
            }
        }
        let plant = match t.source.plant_time(k) {
            None => PlantInput::default(),
            Some(time) => {
                // 1. the plant updates of the previous frames
                if t.lockstep && k > 0 {
                    match t.plant_rx.blocking_recv() {
                        Some(u) => refs = u.refs.or(refs),
                        None => break,
                    }
                }
                while let Ok(u) = t.plant_rx.try_recv() {
                    refs = u.refs.or(refs);
                }
                // 2. the stage position at the frame time
                let Some(position) = stage_position(time, &t.stage_tx) else {
                    break;
                };
                PlantInput {
                    refs: refs.take(),
                    position: position.filter(|_| t.external),
                }
            }
        };
        let item = match t.source.next(k, plant) {
            Next::End => break,
            Next::Pending => continue,
            Next::Down(why) => {
                if !camera_down {
                    camera_down = true;
                    if t.frame_tx.blocking_send(Timed::CameraDown(why)).is_err() {
                        break;
                    }
                }
                continue;
            }
            Next::Frame {
                frame,
                repaired: note,
            } => {
                if camera_down {
                    camera_down = false;
                    if t.frame_tx.blocking_send(Timed::CameraUp).is_err() {
                        break;
                    }
                }
                repaired = note;
                Timed::Frame {
                    frame,
                    at: Instant::now(),
                }
            }
            Next::Problem(p) => Timed::Problem(p),
            Next::Repaired(p) => Timed::Repaired(p),
        };
        if matches!(item, Timed::Frame { .. }) {
            t.counters.produced.fetch_add(1, Ordering::SeqCst);
        }
        // A repair note goes with the frame before it: not an item of its own.
        let counts = !matches!(
            item,
            Timed::Repaired(_) | Timed::CameraDown(_) | Timed::CameraUp
        );
        // Back-pressure: wait for room, never drop.
        if t.frame_tx.blocking_send(item).is_err() {
            break;
        }
        if let Some(n) = repaired.take()
            && t.frame_tx.blocking_send(Timed::Repaired(n)).is_err()
        {
            break;
        }
        if counts {
            k += 1;
        }
    }
    rep
}

/// The stage's position at frame time `t` (the request queues behind every
/// command sent so far); `None` when the stage task is gone, `Some(None)`
/// when the stage could not say.
fn stage_position(t: f64, stage_tx: &mpsc::Sender<StageRequest>) -> Option<Option<Point>> {
    let (tx, rx) = oneshot::channel();
    stage_tx.blocking_send(StageRequest::Position(t, tx)).ok()?;
    Some(rx.blocking_recv().ok().flatten())
}
