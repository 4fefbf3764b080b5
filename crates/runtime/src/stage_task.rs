//! The stage task: it owns the `Stage` (in-process, TCP or INDI) and
//! serializes the core's commands and the source's position queries, so a
//! position reply means every command before it was applied. It sends
//! heartbeats, reports link loss and recovery to the core as
//! `Command::StageLinkDown` / `StageLinkUp` (or `StageLinkUpMoved` when
//! the stage came back elsewhere), reconnects, and reports an outage beyond
//! the run's limit as `StageLinkLost`. At the end it stops the stage and
//! leaves the reference fibers as the run asks.

use crate::stage::{self, InProcessStage, ModelStage, Stage, StageDevice, StageError, TcpStage};
use crate::{Counters, RefsAtExit, RuntimeError, StageLink, indi_guider, indi_stage};
use smfcouple_core::acquire::Command;
use smfcouple_core::frame::Point;
use smfcouple_core::sim::simulator::Simulator;
use smfcouple_core::sim::stage::{StageModel, StageParams};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;

/// Requests to the stage task, served in order.
pub(crate) enum StageRequest {
    /// Velocity, frame, frame time, and whether the core had been told the
    /// link is down when it issued the command.
    Velocity(Point, u64, Instant, bool),
    Stop(u64, Option<Instant>),
    Position(f64, oneshot::Sender<Option<Point>>),
    /// Reference fibers on or off, for a stage that carries them.
    Refs(bool),
}

/// What the stage task hands back.
#[derive(Default)]
pub(crate) struct StageReport {
    pub latencies_ms: Vec<(u64, f64)>,
    pub link_downs: u64,
    pub commands_while_down: u64,
    pub commands_in_flight_dropped: u64,
    /// The references' state the stage was left with, where it has them.
    pub refs_left: Option<bool>,
}

/// The stage task's inputs, whatever the stage.
pub(crate) struct StageTask {
    pub rx: mpsc::Receiver<StageRequest>,
    pub cmd_tx: mpsc::UnboundedSender<Command>,
    pub counters: Arc<Counters>,
    pub outage_limit: Duration,
    pub keep_timings: bool,
    pub refs_at_exit: RefsAtExit,
}

/// Start the stage task on the stage `link` names: the in-process one is
/// the simulated `plant`'s stage, or a bare model starting at `start`.
pub(crate) fn spawn(
    link: &StageLink,
    plant: Option<Arc<Mutex<Simulator>>>,
    start: Point,
    task: StageTask,
) -> Result<JoinHandle<StageReport>, RuntimeError> {
    // In process: nothing to keep alive or reconnect.
    let idle = Duration::from_secs(3600);
    Ok(match link {
        StageLink::InProcess => match plant {
            Some(s) => drive(InProcessStage::new(s), idle, idle, task),
            None => drive(
                ModelStage::new(StageModel::new(StageParams::default(), start)),
                idle,
                idle,
                task,
            ),
        },
        // A stage behind a link: its periods from the link's timeouts.
        StageLink::Tcp { addr, timeouts } => drive(
            TcpStage::new(addr, timeouts.clone())?,
            timeouts.heartbeat,
            timeouts.retry,
            task,
        ),
        StageLink::Indi { addr, timeouts } => drive(
            indi_stage::IndiStage::new(addr, timeouts.clone())?,
            timeouts.heartbeat,
            timeouts.retry,
            task,
        ),
        StageLink::IndiGuider {
            addr,
            refs,
            calibration,
            timeouts,
        } => drive(
            indi_guider::IndiGuider::new(
                addr,
                refs.as_deref(),
                calibration.clone(),
                timeouts.clone(),
            )?,
            timeouts.heartbeat,
            timeouts.retry,
            task,
        ),
    })
}

/// A stage with its link's periods and the task's inputs.
struct Driven<S> {
    stage: S,
    heartbeat: Duration,
    retry: Duration,
    task: StageTask,
}

fn drive<S: Stage + StageDevice>(
    stage: S,
    heartbeat: Duration,
    retry: Duration,
    task: StageTask,
) -> JoinHandle<StageReport> {
    tokio::spawn(stage_loop(Driven {
        stage,
        heartbeat,
        retry,
        task,
    }))
}

/// The stage task's view of the link: up or down since when, and where the
/// stage was last known to be.
struct LinkState {
    up: bool,
    down_since: Option<Instant>,
    last_error: String,
    lost_reported: bool,
    /// The last position the stage reported.
    known: Option<Point>,
}

impl LinkState {
    /// Report a failure once: the core hears it before anything the stage
    /// task answers afterwards (the position reply of the next frame).
    fn down(
        &mut self,
        e: StageError,
        rep: &mut StageReport,
        cmd_tx: &mpsc::UnboundedSender<Command>,
    ) {
        self.last_error = e.to_string();
        if self.up {
            self.up = false;
            self.down_since = Some(Instant::now());
            self.lost_reported = false;
            rep.link_downs += 1;
            tracing::warn!("{e}");
            let _ = cmd_tx.send(Command::StageLinkDown(e.to_string()));
        }
    }

    /// Down for longer than `limit`: tell the core once, it fails the run.
    fn check_outage(&mut self, limit: Duration, cmd_tx: &mpsc::UnboundedSender<Command>) {
        if let Some(t0) = self.down_since
            && !self.up
            && !self.lost_reported
            && t0.elapsed() > limit
        {
            self.lost_reported = true;
            let why = format!(
                "stage link down for more than the {} s outage limit: {}",
                limit.as_secs_f64(),
                self.last_error
            );
            tracing::error!("{why}");
            let _ = cmd_tx.send(Command::StageLinkLost(why));
        }
    }

    /// Try to reconnect; on success tell the core whether the stage is
    /// where it was last known. Returns whether the link is back.
    async fn reconnect<S: Stage>(
        &mut self,
        stage: &mut S,
        cmd_tx: &mpsc::UnboundedSender<Command>,
    ) -> bool {
        match stage.connect().await {
            Ok(p) => {
                self.up = true;
                self.down_since = None;
                let moved = self
                    .known
                    .map(|q| q.dist(p))
                    .filter(|d| *d > stage::RELINK_TOLERANCE_PX);
                self.known = Some(p);
                let cmd = match moved {
                    Some(distance) => {
                        tracing::warn!(
                            "stage link restored: the stage moved {distance:.2} px while it was down"
                        );
                        Command::StageLinkUpMoved { distance }
                    }
                    None => Command::StageLinkUp,
                };
                let _ = cmd_tx.send(cmd);
                true
            }
            Err(e) => {
                self.last_error = e.to_string();
                tracing::debug!("{e}");
                false
            }
        }
    }
}
/// Serve the requests until the core is gone.
async fn stage_loop<S: Stage + StageDevice>(driven: Driven<S>) -> StageReport {
    let Driven {
        mut stage,
        heartbeat,
        retry,
        task:
            StageTask {
                mut rx,
                cmd_tx,
                counters,
                outage_limit,
                keep_timings,
                refs_at_exit,
            },
    } = driven;
    let mut rep = StageReport::default();
    let mut link = LinkState {
        up: true,
        down_since: None,
        last_error: String::new(),
        lost_reported: false,
        known: None,
    };
    match stage.connect().await {
        Ok(p) => link.known = Some(p),
        Err(e) => link.down(e, &mut rep, &cmd_tx),
    }
    let mut next_retry = Instant::now() + retry;
    // The references' state on a stage that carries them.
    let mut refs: Option<bool> = None;
    let mut hb = tokio::time::interval(heartbeat);
    hb.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    hb.tick().await;

    loop {
        tokio::select! {
            biased;
            req = rx.recv() => {
                let Some(req) = req else { break };
                match req {
                    StageRequest::Velocity(v, k, at, told) => {
                        if !link.up {
                            // Never sent. Commands the core issued before
                            // it heard of the failure (frames in flight
                            // while a frozen server timed out) are not its
                            // fault; motion after it was told would be.
                            if v != Point::default() {
                                if told {
                                    rep.commands_while_down += 1;
                                } else {
                                    rep.commands_in_flight_dropped += 1;
                                }
                            }
                            continue;
                        }
                        if keep_timings {
                            rep.latencies_ms.push((k, at.elapsed().as_secs_f64() * 1e3));
                        }
                        counters.stage_commands.fetch_add(1, Ordering::SeqCst);
                        if let Err(e) = stage.set_velocity(v).await {
                            link.down(e, &mut rep, &cmd_tx);
                            next_retry = Instant::now() + retry;
                        }
                    }
                    StageRequest::Stop(k, at) => {
                        if let Some(at) = at
                            && keep_timings
                        {
                            rep.latencies_ms.push((k, at.elapsed().as_secs_f64() * 1e3));
                        }
                        counters.stage_commands.fetch_add(1, Ordering::SeqCst);
                        if link.up && let Err(e) = stage.stop().await {
                            link.down(e, &mut rep, &cmd_tx);
                            next_retry = Instant::now() + retry;
                        }
                    }
                    StageRequest::Position(t, reply) => {
                        if !link.up && Instant::now() >= next_retry {
                            if link.reconnect(&mut stage, &cmd_tx).await
                                && let Some(on) = refs
                            {
                                // A restarted controller has lost them.
                                let _ = stage.set_refs(on).await;
                            }
                            next_retry = Instant::now() + retry;
                        }
                        let p = if link.up {
                            match stage.position(t).await {
                                Ok(p) => {
                                    link.known = Some(p);
                                    Some(p)
                                }
                                Err(e) => {
                                    link.down(e, &mut rep, &cmd_tx);
                                    next_retry = Instant::now() + retry;
                                    None
                                }
                            }
                        } else {
                            None
                        };
                        link.check_outage(outage_limit, &cmd_tx);
                        let _ = reply.send(p);
                    }
                    StageRequest::Refs(on) => {
                        if link.up {
                            match stage.set_refs(on).await {
                                Ok(true) => refs = Some(on),
                                Ok(false) => {}
                                Err(e) => {
                                    link.down(e, &mut rep, &cmd_tx);
                                    next_retry = Instant::now() + retry;
                                }
                            }
                        }
                    }
                }
            }
            _ = hb.tick() => {
                if link.up {
                    if let Err(e) = stage.heartbeat().await {
                        link.down(e, &mut rep, &cmd_tx);
                        next_retry = Instant::now() + retry;
                    } else if let Some(p) = stage.reported_position() {
                        // Where it was, to tell a restarted
                        // controller's home from a stage that held.
                        link.known = Some(p);
                    }
                } else if Instant::now() >= next_retry {
                    if link.reconnect(&mut stage, &cmd_tx).await
                        && let Some(on) = refs
                    {
                        // A restarted controller has lost them.
                        let _ = stage.set_refs(on).await;
                    }
                    next_retry = Instant::now() + retry;
                }
                link.check_outage(outage_limit, &cmd_tx);
            }
        }
    }
    if link.up {
        let _ = stage.stop().await;
        if refs_at_exit == RefsAtExit::Off
            && refs.is_some()
            && let Ok(true) = stage.set_refs(false).await
        {
            refs = Some(false);
        }
    }
    rep.refs_left = refs;
    rep
}
