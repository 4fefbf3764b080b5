//! The acquisition sequence over recorded frames: the same sequence,
//! scripted operator and telemetry as the closed loop, with the recording
//! in place of the simulator.
//!
//! A recording cannot move the stage: its frames already hold the stage
//! motion (and the reference switching) of the run that made them, so the
//! same configuration and script give the same decisions, frame for frame.
//! The effects are kept as what would have been sent ([`would_send`]).
//!
//! Frames are numbered by their position in the recording (the script's
//! select/confirm frames count positions, unreadable frames included), so
//! a replay can be started over and reach any frame again bit for bit:
//! operator commands given during a replay are logged with their position
//! and applied again when the replay is rewound.

use crate::acquire::{AcquireConfig, AcquireError, Acquisition, Command, Effect};
use crate::closed_loop::Script;
use crate::frame::Frame;
use crate::telemetry::{Telemetry, TelemetryRow};

/// The sequence stepped over recorded frames.
pub struct ReplayLoop {
    cfg: AcquireConfig,
    pub acq: Acquisition,
    pub script: Script,
    telemetry: Telemetry,
    /// Effects of the last frame, for the caller.
    pub last_effects: Vec<Effect>,
    /// Operator commands, the position before which they were given and
    /// whether they were applied in the current pass.
    log: Vec<(u64, Command, bool)>,
    /// Position of the next frame.
    next: u64,
}

impl ReplayLoop {
    pub fn new(cfg: AcquireConfig, script: Script) -> Result<Self, AcquireError> {
        let acq = Acquisition::new(cfg.clone())?;
        let mfd = acq.config().mfd;
        Ok(Self {
            cfg,
            acq,
            script,
            telemetry: Telemetry::new(mfd),
            last_effects: Vec::new(),
            log: Vec::new(),
            next: 0,
        })
    }

    /// Position of the next frame to be processed.
    pub fn position(&self) -> u64 {
        self.next
    }

    /// An operator command, applied before the next frame (and again there
    /// after a rewind).
    pub fn command(&mut self, cmd: Command) -> Vec<Effect> {
        self.log.push((self.next, cmd.clone(), true));
        self.acq.command(cmd)
    }

    /// Back to before the first frame, keeping the logged commands.
    pub fn rewind(&mut self) -> Result<(), AcquireError> {
        self.acq = Acquisition::new(self.cfg.clone())?;
        self.telemetry = Telemetry::new(self.acq.config().mfd);
        self.last_effects.clear();
        self.next = 0;
        for entry in &mut self.log {
            entry.2 = false;
        }
        Ok(())
    }

    /// The frame at the next position. Returns its telemetry row.
    pub fn step(&mut self, frame: &Frame) -> TelemetryRow {
        let k = self.next;
        let mut fx = self.replay_commands(k);
        fx.extend(self.acq.frame(frame));
        self.script_at(k, &mut fx);
        self.next += 1;
        self.last_effects = fx;
        self.telemetry.row(frame, self.acq.snapshot())
    }

    /// A position whose frame could not be read: nothing is processed,
    /// but the count (and the script) moves on, so positions stay those of
    /// the recording.
    pub fn skip(&mut self) {
        let k = self.next;
        let mut fx = self.replay_commands(k);
        self.script_at(k, &mut fx);
        self.next += 1;
        self.last_effects = fx;
    }

    fn replay_commands(&mut self, k: u64) -> Vec<Effect> {
        // After a rewind, commands given live are applied again where they
        // were given (each once per pass).
        let mut due = Vec::new();
        for (at, cmd, applied) in &mut self.log {
            if *at == k && !*applied {
                *applied = true;
                due.push(cmd.clone());
            }
        }
        due.into_iter().flat_map(|c| self.acq.command(c)).collect()
    }

    fn script_at(&mut self, k: u64, fx: &mut Vec<Effect>) {
        if k == self.script.select_at {
            fx.extend(self.acq.command(Command::SelectAuto(self.script.select)));
        }
        if k == self.script.confirm_at {
            fx.extend(self.acq.command(Command::Confirm));
        }
    }
}

/// The effects a live system would have sent to the stage and the
/// reference fibers, as text (messages are left out).
pub fn would_send(effects: &[Effect]) -> Vec<String> {
    effects
        .iter()
        .filter_map(|e| match e {
            Effect::SetVelocity(v) => {
                Some(format!("stage velocity ({:+.2}, {:+.2}) px/s", v.x, v.y))
            }
            Effect::StopStage => Some("stage stop".to_string()),
            Effect::SetRefs(on) => Some(format!("references {}", if *on { "on" } else { "off" })),
            Effect::Message(..) => None,
        })
        .collect()
}
