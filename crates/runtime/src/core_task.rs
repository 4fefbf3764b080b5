//! The core task: it owns the `Acquisition` and calls it synchronously per
//! frame, with the scripted operator of `ClosedLoop` and the commands of the
//! interface and the stage link, then routes the effects: velocity and stop
//! to the stage task, reference fibers to the source (and a stage that
//! carries them), the frame and state to the telemetry and the display.
//! Everything that decides lives in the pure core; this task only moves
//! its inputs and outputs.

use crate::feed::View;
use crate::source_task::{PlantUpdate, Timed};
use crate::stage_task::StageRequest;
use crate::telemetry_task::ToTelemetry;
use crate::{Counters, Logged};
use smfcouple_core::acquire::{Acquisition, Command, Effect, Level, Phase};
use smfcouple_core::closed_loop::Script;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;
use tokio::sync::{mpsc, watch};

/// What the core task hands back.
pub(crate) struct CoreReport {
    pub messages: Vec<Logged>,
    pub problems: Vec<String>,
    pub repairs: Vec<String>,
    pub core_ms: Vec<(u64, f64)>,
    pub final_phase: Phase,
}

/// The core task's inputs.
pub(crate) struct CoreTask {
    pub acq: Acquisition,
    pub script: Script,
    pub lockstep: bool,
    pub keep_timings: bool,
    pub frame_rx: mpsc::Receiver<Timed>,
    pub cmd_rx: mpsc::UnboundedReceiver<Command>,
    pub stage_tx: mpsc::Sender<StageRequest>,
    pub plant_tx: mpsc::UnboundedSender<PlantUpdate>,
    pub tele_tx: mpsc::Sender<ToTelemetry>,
    pub view_tx: watch::Sender<Option<Arc<View>>>,
    pub counters: Arc<Counters>,
}

pub(crate) async fn core_loop(task: CoreTask) -> CoreReport {
    let CoreTask {
        mut acq,
        script,
        lockstep,
        keep_timings,
        mut frame_rx,
        mut cmd_rx,
        stage_tx,
        plant_tx,
        tele_tx,
        view_tx,
        counters,
    } = task;
    let mut messages = Vec::new();
    let mut problems = Vec::new();
    let mut repairs = Vec::new();
    let mut core_ms = Vec::new();
    let mut link_down: Option<String> = None;
    let mut last_frame = 0u64;
    let mut last_t = 0.0f64;
    let mut cmd_open = true;
    // Items from the source so far, unreadable frames included: the
    // script's frame numbers count them, as a replay's positions do.
    let mut pos = 0u64;
    let scripted = |acq: &mut Acquisition, k: u64, fx: &mut Vec<Effect>| {
        if k == script.select_at {
            fx.extend(acq.command(Command::SelectAuto(script.select)));
        }
        if k == script.confirm_at {
            fx.extend(acq.command(Command::Confirm));
        }
    };
    // Messages already passed on with a frame.
    let mut passed = 0usize;
    loop {
        tokio::select! {
            biased;
            cmd = cmd_rx.recv(), if cmd_open => {
                let Some(cmd) = cmd else {
                    cmd_open = false;
                    continue;
                };
                match &cmd {
                    Command::StageLinkDown(why) => link_down = Some(why.clone()),
                    Command::StageLinkUp | Command::StageLinkUpMoved { .. } => link_down = None,
                    _ => {}
                }
                let before = acq.phase().clone();
                let fx = acq.command(cmd);
                let told = link_down.is_some();
                let refs = route(&fx, None, &stage_tx, last_frame, told, &mut messages).await;
                if refs.is_some() {
                    let _ = plant_tx.send(PlantUpdate { refs });
                }
                // A change between frames (a link lost or back) goes in the
                // event log when it happens, not only as the next frame's.
                if acq.phase() != &before {
                    let _ = tele_tx
                        .send(ToTelemetry::State(last_frame, last_t, acq.phase().clone()))
                        .await;
                }
            }
            timed = frame_rx.recv() => {
                let (frame, at) = match timed {
                    None => break,
                    Some(Timed::Frame { frame, at }) => (*frame, at),
                    Some(Timed::Repaired(p)) => {
                        // The frame was used: reported, not counted as lost.
                        messages.push(Logged {
                            frame: last_frame,
                            level: Level::Warn,
                            text: p.clone(),
                        });
                        if repairs.len() < MAX_KEPT {
                            repairs.push(p);
                        }
                        continue;
                    }
                    Some(Timed::CameraDown(why)) => {
                        let fx = acq.command(Command::CameraDown(why));
                        let told = link_down.is_some();
                        let refs =
                            route(&fx, None, &stage_tx, last_frame, told, &mut messages).await;
                        if refs.is_some() {
                            let _ = plant_tx.send(PlantUpdate { refs });
                        }
                        let _ = tele_tx
                            .send(ToTelemetry::State(last_frame, last_t, acq.phase().clone()))
                            .await;
                        continue;
                    }
                    Some(Timed::CameraUp) => {
                        let before = acq.phase().clone();
                        let fx = acq.command(Command::CameraUp);
                        let told = link_down.is_some();
                        route(&fx, None, &stage_tx, last_frame, told, &mut messages).await;
                        if acq.phase() != &before {
                            let _ = tele_tx
                                .send(ToTelemetry::State(last_frame, last_t, acq.phase().clone()))
                                .await;
                        }
                        continue;
                    }
                    Some(Timed::Problem(p)) => {
                        // Reported, and the run goes on with the next frame.
                        messages.push(Logged {
                            frame: last_frame,
                            level: Level::Error,
                            text: p.clone(),
                        });
                        if problems.len() < MAX_KEPT {
                            problems.push(p);
                        }
                        let mut fx = Vec::new();
                        scripted(&mut acq, pos, &mut fx);
                        pos += 1;
                        let told = link_down.is_some();
                        let refs =
                            route(&fx, None, &stage_tx, last_frame, told, &mut messages).await;
                        if refs.is_some() {
                            let _ = plant_tx.send(PlantUpdate { refs });
                        }
                        continue;
                    }
                };
                let k = frame.meta.index;
                last_frame = k;
                last_t = frame.meta.t;
                let t0 = Instant::now();
                let mut fx = acq.frame(&frame);
                scripted(&mut acq, pos, &mut fx);
                pos += 1;
                // A link lost before the loop closed: when the loop closes,
                // tell the core again so it goes safe and says why rather
                // than aligning without moving.
                if let Some(why) = &link_down
                    && matches!(acq.phase(), Phase::Identified | Phase::Aligning | Phase::Holding)
                {
                    fx.extend(acq.command(Command::StageLinkDown(why.clone())));
                }
                if keep_timings {
                    core_ms.push((k, t0.elapsed().as_secs_f64() * 1e3));
                }
                let told = link_down.is_some();
                let refs = route(&fx, Some(at), &stage_tx, k, told, &mut messages).await;
                if lockstep || refs.is_some() {
                    let _ = plant_tx.send(PlantUpdate { refs });
                }
                counters.processed.fetch_add(1, Ordering::SeqCst);
                let snap = acq.snapshot().clone();
                let frame = Arc::new(frame);
                view_tx.send_replace(Some(Arc::new(View {
                    frame: frame.clone(),
                    snapshot: snap.clone(),
                })));
                let news = messages[passed..]
                    .iter()
                    .map(|m| (m.level, m.text.clone()))
                    .collect();
                // The report keeps the first MAX_KEPT; later ones still
                // reach the telemetry and the interface.
                messages.truncate(MAX_KEPT);
                passed = messages.len();
                if tele_tx.send(ToTelemetry::Frame(frame, Box::new(snap), news)).await.is_err() {
                    break;
                }
            }
        }
    }
    CoreReport {
        messages,
        problems,
        repairs,
        core_ms,
        final_phase: acq.phase().clone(),
    }
}

/// Most messages and problems a report keeps (a run of hours must not
/// grow without bound).
const MAX_KEPT: usize = 10_000;

/// Send the stage effects to the stage task (in order), log the messages,
/// and return the reference-fiber state to pass to the source. `told`:
/// the core has been told the stage link is down.
async fn route(
    fx: &[Effect],
    at: Option<Instant>,
    stage_tx: &mpsc::Sender<StageRequest>,
    frame: u64,
    told: bool,
    log: &mut Vec<Logged>,
) -> Option<bool> {
    let mut refs = None;
    for e in fx {
        match e {
            Effect::SetVelocity(v) => {
                let at = at.unwrap_or_else(Instant::now);
                let _ = stage_tx
                    .send(StageRequest::Velocity(*v, frame, at, told))
                    .await;
            }
            Effect::StopStage => {
                let _ = stage_tx.send(StageRequest::Stop(frame, at)).await;
            }
            Effect::SetRefs(on) => {
                refs = Some(*on);
                let _ = stage_tx.send(StageRequest::Refs(*on)).await;
            }
            Effect::Message(level, text) => log.push(Logged {
                frame,
                level: *level,
                text: text.clone(),
            }),
        }
    }
    refs
}
