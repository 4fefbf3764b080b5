//! Where frames come from, behind one trait: the simulator, pre-rendered
//! frames cycled, a FITS archive, a watched directory and an INDI camera
//! each implement [`FrameSource`], so the source task is one short loop
//! whatever the source is. [`open`] turns the caller's [`Source`] into one,
//! with what the rest of the run needs to know about it (its frame period,
//! whether it is a recording, the plant behind it).

use crate::{RuntimeError, Source, SourceControl};
use smfcouple_core::frame::{Frame, Point};
use smfcouple_core::sim::simulator::Simulator;
use smfcouple_io::archive::Archive;
use smfcouple_io::indi::camera::{IndiCamera, Shot};
use smfcouple_io::watch::{Arrival, Watcher};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What a source gives when asked for its next item.
pub(crate) enum Next {
    /// A frame (its metadata and frame time in it), with the note of its
    /// repair when blank pixels were filled.
    Frame {
        frame: Box<Frame>,
        repaired: Option<String>,
    },
    /// A frame that could not be read.
    Problem(String),
    /// The frame before was used after a repair.
    Repaired(String),
    /// The source does not deliver (a camera lost), and why; given again
    /// for as long as it lasts.
    Down(String),
    /// Nothing yet (the source has waited its poll period).
    Pending,
    /// No more frames.
    End,
}

/// The plant's update for the next frame of a simulated plant.
#[derive(Debug, Default)]
pub(crate) struct PlantInput {
    /// The reference fibers switched, if the core switched them.
    pub refs: Option<bool>,
    /// The stage's position from a stage outside the simulator.
    pub position: Option<Point>,
}

/// A source of frames for the source task (a blocking thread).
pub(crate) trait FrameSource: Send {
    /// Where the source is the plant (it answers the core's commands):
    /// the time of frame `k`, at which the stage is asked for its position
    /// before the frame. `None` for recorded frames.
    fn plant_time(&self, _k: usize) -> Option<f64> {
        None
    }
    /// Frames come at the camera's own pace (a watched directory): the
    /// wall-clock pacing does not apply.
    fn self_paced(&self) -> bool {
        false
    }
    /// The next item, `k` items (problems included) given so far; `plant`
    /// is the update for a plant (empty for a recording).
    fn next(&mut self, k: usize, plant: PlantInput) -> Next;
}

/// The simulator, locked briefly by the source and the in-process stage.
pub(crate) fn lock(s: &Mutex<Simulator>) -> std::sync::MutexGuard<'_, Simulator> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

/// The simulator: the plant (its stage, its reference fibers).
struct SimSource(Arc<Mutex<Simulator>>);

impl FrameSource for SimSource {
    fn plant_time(&self, _k: usize) -> Option<f64> {
        Some(lock(&self.0).time())
    }

    fn next(&mut self, _k: usize, plant: PlantInput) -> Next {
        let mut sim = lock(&self.0);
        if let Some(on) = plant.refs {
            sim.set_refs(on);
        }
        if let Some(p) = plant.position {
            sim.set_stage_position(p);
        }
        Next::Frame {
            frame: Box::new(sim.step()),
            repaired: None,
        }
    }
}

/// Pre-rendered frames: all once, then `frames[from..]` over and over,
/// re-numbered and re-timed. The frames do not follow the plant.
struct CycleSource {
    frames: Vec<Frame>,
    from: usize,
    period: f64,
}

impl FrameSource for CycleSource {
    fn plant_time(&self, k: usize) -> Option<f64> {
        Some(k as f64 * self.period)
    }

    fn next(&mut self, k: usize, _plant: PlantInput) -> Next {
        let (frames, from) = (&self.frames, self.from);
        let i = if k < frames.len() {
            k
        } else {
            from + (k - frames.len()) % (frames.len() - from)
        };
        let mut f = frames[i].clone();
        f.meta.index = k as u64;
        f.meta.t = k as f64 * self.period;
        Next::Frame {
            frame: Box::new(f),
            repaired: None,
        }
    }
}

/// Recorded frames in the archive's order.
struct ArchiveSource(Box<Archive>);

impl FrameSource for ArchiveSource {
    fn next(&mut self, k: usize, _plant: PlantInput) -> Next {
        if k >= self.0.len() {
            return Next::End;
        }
        match self.0.read_noted(k) {
            Ok((frame, repaired)) => Next::Frame {
                frame: Box::new(frame),
                repaired,
            },
            Err(e) => Next::Problem(e.to_string()),
        }
    }
}

/// A directory a camera writes into, looked at every `poll`.
struct WatchSource {
    watcher: Box<Watcher>,
    poll: Duration,
    arrived: VecDeque<Arrival>,
}

impl FrameSource for WatchSource {
    fn self_paced(&self) -> bool {
        true
    }

    fn next(&mut self, _k: usize, _plant: PlantInput) -> Next {
        if self.arrived.is_empty() {
            self.arrived.extend(self.watcher.poll());
        }
        match self.arrived.pop_front() {
            Some(Arrival::Frame(frame)) => Next::Frame {
                frame,
                repaired: None,
            },
            Some(Arrival::Problem(p)) => Next::Problem(p),
            Some(Arrival::Repaired(p)) => Next::Repaired(p),
            None => {
                std::thread::sleep(self.poll);
                Next::Pending
            }
        }
    }
}

/// An INDI camera: frames as they come, waited for until the run is
/// stopped.
struct IndiSource {
    camera: Box<IndiCamera>,
    control: Arc<SourceControl>,
}

impl FrameSource for IndiSource {
    fn next(&mut self, _k: usize, _plant: PlantInput) -> Next {
        let control = &self.control;
        match self.camera.next_frame_until(|| control.stopped()) {
            Shot::Frame(frame) => Next::Frame {
                frame,
                repaired: None,
            },
            Shot::Problem(p) => Next::Problem(p),
            Shot::Down(why) => Next::Down(why),
        }
    }
}

/// A source ready to run, and what the run takes from it.
pub(crate) struct Opened {
    pub source: Box<dyn FrameSource>,
    /// The frame period where the source sets it (a recording's is the
    /// caller's, from its keys).
    pub frame_period: Option<f64>,
    /// Recorded frames: no plant answers them, so no lock-step.
    pub recorded: bool,
    /// The simulator's stage speed limit.
    pub max_speed: Option<f64>,
    /// The simulated plant, shared with the in-process stage.
    pub plant: Option<Arc<Mutex<Simulator>>>,
    /// Where a bare in-process stage starts (the first cycled frame's
    /// fiber).
    pub stage_start: Point,
}

/// The source for `source`, its settings checked.
pub(crate) fn open(source: Source, control: &Arc<SourceControl>) -> Result<Opened, RuntimeError> {
    let recorded = |source: Box<dyn FrameSource>| Opened {
        source,
        frame_period: None,
        recorded: true,
        max_speed: None,
        plant: None,
        stage_start: Point::default(),
    };
    Ok(match source {
        Source::Simulator(sim) => {
            let (period, max_speed) = (sim.frame_period(), sim.stage().params.max_speed);
            let plant = Arc::new(Mutex::new(*sim));
            Opened {
                source: Box::new(SimSource(plant.clone())),
                frame_period: Some(period),
                recorded: false,
                max_speed: Some(max_speed),
                plant: Some(plant),
                stage_start: Point::default(),
            }
        }
        Source::Cycle {
            frames,
            repeat_from,
            period,
        } => {
            if repeat_from >= frames.len() || period.is_nan() || period <= 0.0 {
                return Err(RuntimeError::Setting {
                    field: "cycle",
                    value: format!(
                        "{} frames repeated from {repeat_from}, period {period}",
                        frames.len()
                    ),
                    expected: "frames to repeat and a positive period",
                });
            }
            let stage_start = frames
                .first()
                .and_then(|f| f.meta.fiber)
                .unwrap_or_default();
            Opened {
                source: Box::new(CycleSource {
                    frames,
                    from: repeat_from,
                    period,
                }),
                frame_period: Some(period),
                recorded: false,
                max_speed: None,
                plant: None,
                stage_start,
            }
        }
        Source::Archive(a) => recorded(Box::new(ArchiveSource(Box::new(a)))),
        Source::Watch { watcher, poll } => recorded(Box::new(WatchSource {
            watcher: Box::new(watcher),
            poll,
            arrived: VecDeque::new(),
        })),
        Source::Indi(camera) => recorded(Box::new(IndiSource {
            camera,
            control: control.clone(),
        })),
    })
}
