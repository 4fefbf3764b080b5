//! The telemetry task: one row per processed frame, never skipped, in
//! frame order; the rows go to the report, the telemetry file and the
//! recording (with its event log), each processed frame to an interface
//! that wants them all (skipped for it, never for the telemetry, when its
//! queue is full), and every change of state to the event log as it
//! happens.

use crate::feed::Observed;
use crate::{Counters, EventSink, RuntimeError, SourceControl};
use smfcouple_core::acquire::{Level, Phase, Snapshot};
use smfcouple_core::events::{Event, EventLog};
use smfcouple_core::frame::Frame;
use smfcouple_core::telemetry::{SummaryBuilder, Telemetry, TelemetryRow};
use smfcouple_io::record::Recorder;
use smfcouple_io::telemetry::TelemetryWriter;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;
use tokio::sync::mpsc;

/// A processed frame on its way to the telemetry: the frame, the state
/// after it and the core's messages since the previous frame.
pub(crate) enum ToTelemetry {
    Frame(Arc<Frame>, Box<Snapshot>, Vec<(Level, String)>),
    /// A change of state between frames (the camera lost): the last
    /// frame's number and time, and the new state.
    State(u64, f64, Phase),
}

/// Where the telemetry task sends each frame's row.
pub(crate) struct Outputs {
    pub writer: Option<TelemetryWriter>,
    pub recorder: Option<Recorder>,
    pub observe: Option<std::sync::mpsc::SyncSender<Observed>>,
    pub keep: bool,
    pub print_events: Option<EventSink>,
    pub control: Arc<SourceControl>,
}

/// What the telemetry task hands back.
pub(crate) struct TeleReport {
    pub rows: Vec<TelemetryRow>,
    pub summary: SummaryBuilder,
    pub events: Vec<Event>,
    pub reason: Option<String>,
}

/// The telemetry task's inputs.
pub(crate) struct TelemetryTask {
    pub telemetry: Telemetry,
    pub rx: mpsc::Receiver<ToTelemetry>,
    pub out: Outputs,
    pub counters: Arc<Counters>,
}

/// Log one state change: stderr (a failed write is not an error: the
/// terminal may be gone) and the recording's event log.
fn log_event(e: &Event, out: &mut Outputs, err: &mut Option<RuntimeError>) {
    if let Some(say) = &out.print_events {
        say(&format!("smfcouple: {}", e.line()));
    }
    if let Some(r) = out.recorder.as_mut()
        && let Err(x) = r.event(e)
        && err.is_none()
    {
        *err = Some(x.into());
    }
}

pub(crate) async fn telemetry_loop(task: TelemetryTask) -> Result<TeleReport, RuntimeError> {
    let TelemetryTask {
        mut telemetry,
        mut rx,
        mut out,
        counters,
    } = task;
    let mut rows = Vec::new();
    let mut summary = SummaryBuilder::default();
    let mut events = EventLog::default();
    let mut err: Option<RuntimeError> = None;
    // Messages of frames the interface had no room for go with the next.
    let mut unsent: Vec<(Level, String)> = Vec::new();
    while let Some(item) = rx.recv().await {
        let (frame, snap, news) = match item {
            ToTelemetry::Frame(f, s, n) => (f, *s, n),
            ToTelemetry::State(k, t, phase) => {
                if let Some(e) = events.observe(k, t, &phase) {
                    let e = e.clone();
                    log_event(&e, &mut out, &mut err);
                }
                continue;
            }
        };
        let row = telemetry.row(&frame, &snap);
        summary.push(&row);
        if let Some(e) = events.observe(row.frame, row.t, &snap.phase) {
            let e = e.clone();
            log_event(&e, &mut out, &mut err);
        }
        if err.is_none() {
            if let Some(w) = out.writer.as_mut()
                && let Err(e) = w.write(&row)
            {
                err = Some(e.into());
            }
            // A FITS write takes about a millisecond: short enough to do
            // here, and the rows stay in frame order.
            if let Some(r) = out.recorder.as_mut()
                && let Err(e) = r.record(&frame, &row)
            {
                err = Some(e.into());
            }
        }
        if let Some(tx) = out.observe.as_ref() {
            unsent.extend(news);
            let o = Observed {
                frame: frame.clone(),
                snapshot: snap,
                row: row.clone(),
                messages: std::mem::take(&mut unsent),
                at: Instant::now(),
            };
            match tx.try_send(o) {
                Ok(()) => {
                    counters.shown.fetch_add(1, Ordering::SeqCst);
                }
                Err(std::sync::mpsc::TrySendError::Full(o)) => {
                    counters.display_dropped.fetch_add(1, Ordering::SeqCst);
                    unsent = o.messages;
                }
                Err(std::sync::mpsc::TrySendError::Disconnected(_)) => out.observe = None,
            }
        }
        counters.telemetry.fetch_add(1, Ordering::SeqCst);
        if out.keep {
            rows.push(row);
        }
    }
    let mut reason = events.reason();
    if let Some(why) = out.control.stop_reason()
        && let Some(e) = events.end(&why)
    {
        let e = e.clone();
        log_event(&e, &mut out, &mut err);
        reason = Some(why);
    }
    if let Some(e) = err {
        return Err(e);
    }
    if let Some(w) = out.writer {
        w.finish()?;
    }
    if let Some(r) = out.recorder {
        r.finish()?;
    }
    Ok(TeleReport {
        rows,
        summary,
        events: events.events,
        reason,
    })
}
