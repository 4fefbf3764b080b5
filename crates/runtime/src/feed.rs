//! The interface feed: what a live interface reads of a run. The newest
//! [`View`] in a watch channel (an interface drawing slower than the
//! frames come skips some), or every processed frame as [`Observed`]
//! through a bounded queue the telemetry task fills; a headless run counts
//! the views it would have drawn ([`spawn_counting_display`]).

use crate::Runtime;
use smfcouple_core::acquire::{Level, Snapshot};
use smfcouple_core::frame::Frame;
use smfcouple_core::telemetry::TelemetryRow;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;
use tokio::task::JoinHandle;

/// What the interface draws: the newest frame and the state after it.
#[derive(Clone, Debug)]
pub struct View {
    pub frame: Arc<Frame>,
    pub snapshot: Snapshot,
}

/// One processed frame for an interface that wants them all: the frame,
/// the state after it, its telemetry row and the core's messages since
/// the previous frame it was given.
#[derive(Clone, Debug)]
pub struct Observed {
    pub frame: Arc<Frame>,
    pub snapshot: Snapshot,
    pub row: TelemetryRow,
    pub messages: Vec<(Level, String)>,
    /// When the sequence's result for the frame was ready (the display
    /// shows how old what it draws is).
    pub at: Instant,
}

/// A headless interface: counts every view it draws (it draws the newest
/// one whenever it wakes up) until the run ends.
pub fn spawn_counting_display(rt: &Runtime) -> JoinHandle<()> {
    let mut rx = rt.display.clone();
    let c = rt.counters.clone();
    tokio::spawn(async move {
        while rx.changed().await.is_ok() {
            if rx.borrow_and_update().is_some() {
                c.shown.fetch_add(1, Ordering::SeqCst);
            }
        }
    })
}
