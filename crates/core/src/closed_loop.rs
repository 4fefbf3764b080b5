//! A closed-loop run with the simulator as the plant: camera frames from the
//! simulator go through the acquisition sequence, its effects drive the
//! simulated stage and reference fibers, and telemetry is taken every frame.
//!
//! A scripted operator (select a candidate at one frame, confirm at another)
//! stands in for the person at the keyboard, so headless runs, tests and
//! benchmarks replay the same sequence bit for bit from a seed.

use crate::acquire::{AcquireConfig, AcquireError, Acquisition, AutoSelect, Command, Effect};
use crate::frame::Frame;
use crate::sim::scene::{Scene, SceneError};
use crate::sim::simulator::Simulator;
use crate::telemetry::{Telemetry, TelemetryRow};

/// When the scripted operator acts.
#[derive(Clone, Debug, PartialEq)]
pub struct Script {
    /// Frame at which the target is selected.
    pub select_at: u64,
    pub select: AutoSelect,
    /// Frame at which the target is confirmed.
    pub confirm_at: u64,
}

impl Default for Script {
    fn default() -> Self {
        // Selecting at 0.5 s and confirming at 1.5 s lights the references
        // on frame 31; they are identified on frame 35 (t = 1.75 s with
        // 50 ms frames), earlier than the paper's t ≈ 2.4 s.
        Self {
            select_at: 10,
            select: AutoSelect::Brightest,
            confirm_at: 30,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Acquire(#[from] AcquireError),
}

/// The simulator, the sequence and the telemetry, stepped together.
pub struct ClosedLoop {
    pub sim: Simulator,
    pub acq: Acquisition,
    pub script: Script,
    telemetry: Telemetry,
    /// Effects of the last frame (messages included), for the caller.
    pub last_effects: Vec<Effect>,
}

impl ClosedLoop {
    pub fn new(
        scene: Scene,
        seed: u64,
        mut cfg: AcquireConfig,
        script: Script,
    ) -> Result<Self, LoopError> {
        let sim = Simulator::new(scene, seed)?;
        cfg.frame_period = sim.frame_period();
        // The controller may not ask for more than the stage can do.
        cfg.pi.max_speed = cfg.pi.max_speed.min(sim.stage().params.max_speed);
        let acq = Acquisition::new(cfg)?;
        let mfd = acq.config().mfd;
        Ok(Self {
            sim,
            acq,
            script,
            telemetry: Telemetry::new(mfd),
            last_effects: Vec::new(),
        })
    }

    /// Apply effects to the simulated plant.
    pub fn apply(sim: &mut Simulator, effects: &[Effect]) {
        for e in effects {
            match e {
                Effect::SetVelocity(v) => sim.stage_mut().set_velocity(*v),
                Effect::StopStage => sim.stage_mut().stop(),
                Effect::SetRefs(on) => sim.set_refs(*on),
                Effect::Message(..) => {}
            }
        }
    }

    /// Send an operator command now; its effects reach the plant at once.
    pub fn command(&mut self, cmd: Command) -> Vec<Effect> {
        let fx = self.acq.command(cmd);
        Self::apply(&mut self.sim, &fx);
        fx
    }

    /// One frame: render, script, sequence, plant, telemetry.
    pub fn step(&mut self) -> (Frame, TelemetryRow) {
        let frame = self.sim.step();
        let k = frame.meta.index;
        let mut fx = self.acq.frame(&frame);
        if k == self.script.select_at {
            fx.extend(self.acq.command(Command::SelectAuto(self.script.select)));
        }
        if k == self.script.confirm_at {
            fx.extend(self.acq.command(Command::Confirm));
        }
        Self::apply(&mut self.sim, &fx);
        let row = self.telemetry.row(&frame, self.acq.snapshot());
        self.last_effects = fx;
        (frame, row)
    }

    /// Run `frames` frames and return the telemetry.
    pub fn run(&mut self, frames: usize) -> Vec<TelemetryRow> {
        (0..frames).map(|_| self.step().1).collect()
    }
}
