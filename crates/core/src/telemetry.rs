//! Per-frame telemetry and the run summary.
//!
//! One row per frame processed, never skipped (the display may skip, the
//! telemetry does not). Coupling figures are computed from the frame's
//! complex fields when it has them (simulated frames and their recordings):
//! η at the true fiber position (the FIBERX/FIBERY of the frame, falling back
//! to the inferred one), η̂_max over the 25×25 grid around the target star,
//! R = η/η̂_max and its 10-sample moving average (paper §3.1). η is taken
//! in the fiber's band: a field's `offset` (non-common-path, refraction)
//! displaces it. The flux injected into the fiber, Σ F·η over every star
//! (a binary's companion included), its contamination by the companion,
//! the receiver's readings, the sky's rotation and the maintenance's offset
//! are recorded beside them.

use crate::acquire::{Snapshot, State};
use crate::coupling::{self, MovingAverage};
use crate::frame::{Frame, Point};
use serde::{Deserialize, Serialize};

/// One frame of telemetry. Positions in 0-based pixels; NaN where unknown.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TelemetryRow {
    pub frame: u64,
    pub t: f64,
    pub state: State,
    /// Filtered target centroid (the loop's star position).
    pub star_x: f64,
    pub star_y: f64,
    /// Inferred science-fiber position.
    pub fiber_x: f64,
    pub fiber_y: f64,
    /// |star − fiber| as the loop sees it, pixels and MFD.
    pub separation_px: f64,
    pub separation_mfd: f64,
    pub eta: f64,
    pub eta_max: f64,
    pub r: f64,
    pub r_avg10: f64,
    /// True fiber position carried by the frame (simulator), pixels.
    pub true_fiber_x: f64,
    pub true_fiber_y: f64,
    /// Commanded stage velocity, pixels per second.
    pub vx: f64,
    pub vy: f64,
    pub refs_on: bool,
    /// "measured" or "predicted" reference positions, "" before tracking.
    pub tracking: String,
    pub candidates: usize,
    pub hot_pixels: usize,
    /// The sky's rotation on the detector, degrees (NaN: none).
    pub rotation: f64,
    /// Flux injected into the fiber at its true position, Σ F·η over the
    /// stars, ADU per frame (NaN without fields).
    pub injected: f64,
    /// The companion's injected flux over the target's (NaN: single star).
    pub contamination: f64,
    /// The mean of the receiver's readings that ended in this frame,
    /// counts (NaN: none).
    pub receiver: f64,
    /// Pointing maintenance: the offset from the camera's target point,
    /// pixels, and what it is doing.
    pub offset_x: f64,
    pub offset_y: f64,
    pub maintenance: String,
}

impl TelemetryRow {
    /// CSV header line matching [`TelemetryRow::csv`].
    pub const CSV_HEADER: &'static str = "frame,t,state,star_x,star_y,fiber_x,fiber_y,separation_px,separation_mfd,eta,eta_max,r,r_avg10,true_fiber_x,true_fiber_y,vx,vy,refs_on,tracking,candidates,hot_pixels,rotation,injected,contamination,receiver,offset_x,offset_y,maintenance";

    /// The row as one CSV line (no newline).
    pub fn csv(&self) -> String {
        format!(
            "{},{:.4},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.6},{:.6},{:.5},{:.5},{:.4},{:.4},{:.4},{:.4},{},{},{},{},{:.4},{:.2},{:.4e},{:.2},{:.4},{:.4},{}",
            self.frame,
            self.t,
            self.state,
            self.star_x,
            self.star_y,
            self.fiber_x,
            self.fiber_y,
            self.separation_px,
            self.separation_mfd,
            self.eta,
            self.eta_max,
            self.r,
            self.r_avg10,
            self.true_fiber_x,
            self.true_fiber_y,
            self.vx,
            self.vy,
            self.refs_on,
            self.tracking,
            self.candidates,
            self.hot_pixels,
            self.rotation,
            self.injected,
            self.contamination,
            self.receiver,
            self.offset_x,
            self.offset_y,
            self.maintenance
        )
    }
}

/// Builds telemetry rows frame after frame (it owns the R moving average).
#[derive(Clone, Debug)]
pub struct Telemetry {
    mfd: f64,
    r_avg: MovingAverage,
}

impl Telemetry {
    pub fn new(mfd: f64) -> Self {
        Self {
            mfd,
            r_avg: MovingAverage::new(10),
        }
    }

    /// The row for `frame` after the sequence processed it (`snap`).
    pub fn row(&mut self, frame: &Frame, snap: &Snapshot) -> TelemetryRow {
        let nan = f64::NAN;
        let star = snap.target.as_ref().map(|t| t.aim);
        let (star_x, star_y) = star.map_or((nan, nan), |p| (p.x, p.y));
        let (fiber_x, fiber_y) = snap.fiber.map_or((nan, nan), |p| (p.x, p.y));
        let sep = snap.separation.unwrap_or(nan);
        let true_fiber = frame.meta.fiber;
        let (mut eta, mut eta_max, mut r) = (nan, nan, nan);
        // Coupling only once the loop knows where the fiber is.
        let (mut injected, mut contamination) = (nan, nan);
        if let (Some(target), Some(fiber)) = (star, true_fiber.or(snap.fiber))
            && snap.fiber.is_some()
            && let Some(k) = nearest_field(frame, target)
        {
            let field = &frame.fields[k];
            let centre = snap.target.as_ref().and_then(|t| t.raw).unwrap_or(target);
            let c = coupling::coupling(field, fiber - field.offset, centre, self.mfd);
            eta = c.eta;
            eta_max = c.eta_max;
            r = c.r;
            let own = c.eta * field.flux;
            let others: f64 = frame
                .fields
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != k)
                .map(|(_, f)| coupling::coupled_flux(f, fiber - f.offset, self.mfd))
                .sum();
            injected = own + others;
            if frame.fields.len() > 1 && own > 0.0 {
                contamination = others / own;
            }
        }
        let m = &snap.maintenance;
        let r_avg10 = if r.is_finite() {
            self.r_avg.push(r)
        } else {
            nan
        };
        TelemetryRow {
            frame: frame.meta.index,
            t: frame.meta.t,
            state: snap.phase.state(),
            star_x,
            star_y,
            fiber_x,
            fiber_y,
            separation_px: sep,
            separation_mfd: sep / self.mfd,
            eta,
            eta_max,
            r,
            r_avg10,
            true_fiber_x: true_fiber.map_or(nan, |p| p.x),
            true_fiber_y: true_fiber.map_or(nan, |p| p.y),
            vx: snap.velocity.x,
            vy: snap.velocity.y,
            refs_on: snap.refs_on,
            tracking: match snap.tracked_by_measurement {
                Some(true) => "measured".into(),
                Some(false) => "predicted".into(),
                None => String::new(),
            },
            candidates: snap.candidates.len(),
            hot_pixels: snap.hot_pixels,
            rotation: frame.meta.rotation.unwrap_or(nan),
            injected,
            contamination,
            receiver: if frame.meta.receiver.is_empty() {
                nan
            } else {
                frame.meta.receiver.iter().map(|r| r.counts).sum::<f64>()
                    / frame.meta.receiver.len() as f64
            },
            offset_x: m.offset.x,
            offset_y: m.offset.y,
            maintenance: m.activity.clone(),
        }
    }
}

/// The star field nearest the target (the selected component of a binary).
fn nearest_field(frame: &Frame, target: Point) -> Option<usize> {
    frame
        .fields
        .iter()
        .enumerate()
        .min_by(|a, b| {
            a.1.position
                .dist(target)
                .total_cmp(&b.1.position.dist(target))
        })
        .map(|(k, _)| k)
}

/// What a whole run amounted to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub frames: usize,
    /// First frame in holding, if the loop locked.
    pub locked_at_frame: Option<u64>,
    /// First frame the references were identified.
    pub identified_at_frame: Option<u64>,
    /// Separation at identification, MFD.
    pub initial_separation_mfd: f64,
    /// Median separation over the last 50 frames, MFD.
    pub final_separation_mfd: f64,
    /// Mean of the 10-sample R average over the last 50 frames.
    pub r_mean_last50: f64,
    /// Mean of η over the last 50 frames.
    pub eta_mean_last50: f64,
    /// The last row's state (none before the first frame: written "").
    #[serde(with = "state_or_empty")]
    pub final_state: Option<State>,
    pub frames_dropped: u64,
    /// Mean per-frame R from the first lock on.
    pub r_mean_after_lock: f64,
    /// The least 10-frame mean of R over frames from the first lock on
    /// (the paper's smoothed R).
    pub r_min_after_lock: f64,
    /// The least single-frame R from the first lock on.
    pub r_min_frame_after_lock: f64,
    /// Times the loop left holding after the first lock.
    pub lock_lost: usize,
    /// Mean of the receiver's readings from the first lock on, counts.
    pub receiver_mean: f64,
    /// Mean contamination from the first lock on (NaN: single star).
    pub contamination_mean: f64,
}

/// A running mean and minimum of finite values.
#[derive(Clone, Copy, Debug)]
struct Running {
    sum: f64,
    n: usize,
    min: f64,
}

impl Default for Running {
    fn default() -> Self {
        Self {
            sum: 0.0,
            n: 0,
            min: f64::INFINITY,
        }
    }
}

impl Running {
    fn push(&mut self, v: f64) {
        if v.is_finite() {
            self.sum += v;
            self.n += 1;
            self.min = self.min.min(v);
        }
    }
    fn mean(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            self.sum / self.n as f64
        }
    }
    fn min(&self) -> f64 {
        if self.n == 0 { f64::NAN } else { self.min }
    }
}

/// The summary built row by row, in constant memory whatever the run's
/// length: the first frames of identification and lock, and the last 50
/// rows for the final figures.
#[derive(Clone, Debug, Default)]
pub struct SummaryBuilder {
    frames: usize,
    locked: Option<u64>,
    ident: Option<(u64, f64)>,
    last: std::collections::VecDeque<TelemetryRow>,
    r_after: Running,
    r_avg_after: Running,
    receiver_after: Running,
    contamination_after: Running,
    lock_lost: usize,
    was_holding: bool,
    rows_since_lock: usize,
}

/// Rows the final figures are taken over.
const LAST: usize = 50;

impl SummaryBuilder {
    pub fn push(&mut self, r: &TelemetryRow) {
        self.frames += 1;
        if self.locked.is_none() && r.state == State::Holding {
            self.locked = Some(r.frame);
        }
        let holding = r.state == State::Holding;
        if self.locked.is_some() {
            self.rows_since_lock += 1;
            self.r_after.push(r.r);
            // The 10-frame mean once it holds only frames from the lock on.
            if self.rows_since_lock >= 10 {
                self.r_avg_after.push(r.r_avg10);
            }
            self.receiver_after.push(r.receiver);
            self.contamination_after.push(r.contamination);
            if self.was_holding && !holding {
                self.lock_lost += 1;
            }
        }
        self.was_holding = holding;
        if self.ident.is_none() && r.fiber_x.is_finite() {
            self.ident = Some((r.frame, r.separation_mfd));
        }
        if self.last.len() == LAST {
            self.last.pop_front();
        }
        self.last.push_back(r.clone());
    }

    pub fn finish(&self, frames_dropped: u64) -> Summary {
        let mut seps: Vec<f64> = self
            .last
            .iter()
            .map(|r| r.separation_mfd)
            .filter(|v| v.is_finite())
            .collect();
        seps.sort_by(f64::total_cmp);
        let median = if seps.is_empty() {
            f64::NAN
        } else if seps.len() % 2 == 1 {
            seps[seps.len() / 2]
        } else {
            0.5 * (seps[seps.len() / 2 - 1] + seps[seps.len() / 2])
        };
        // Newest first, as the figures have always been summed.
        let mean = |f: &dyn Fn(&TelemetryRow) -> f64| {
            let v: Vec<f64> = self
                .last
                .iter()
                .rev()
                .map(f)
                .filter(|v| v.is_finite())
                .collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        Summary {
            frames: self.frames,
            locked_at_frame: self.locked,
            identified_at_frame: self.ident.map(|(k, _)| k),
            initial_separation_mfd: self.ident.map_or(f64::NAN, |(_, s)| s),
            final_separation_mfd: median,
            r_mean_last50: mean(&|r| r.r_avg10),
            eta_mean_last50: mean(&|r| r.eta),
            final_state: self.last.back().map(|r| r.state),
            frames_dropped,
            r_mean_after_lock: self.r_after.mean(),
            r_min_after_lock: self.r_avg_after.min(),
            r_min_frame_after_lock: self.r_after.min(),
            lock_lost: self.lock_lost,
            receiver_mean: self.receiver_after.mean(),
            contamination_mean: self.contamination_after.mean(),
        }
    }
}

/// Summarize telemetry rows.
pub fn summarize(rows: &[TelemetryRow], frames_dropped: u64) -> Summary {
    let mut b = SummaryBuilder::default();
    for r in rows {
        b.push(r);
    }
    b.finish(frames_dropped)
}

/// A summary's final state as its name, "" for none (a run without frames).
mod state_or_empty {
    use super::State;
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    pub fn serialize<S: Serializer>(s: &Option<State>, out: S) -> Result<S::Ok, S::Error> {
        out.serialize_str(s.map_or("", State::name))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<State>, D::Error> {
        let name = String::deserialize(d)?;
        if name.is_empty() {
            return Ok(None);
        }
        State::from_name(&name)
            .map(Some)
            .ok_or_else(|| D::Error::custom(format!("'{name}' is not a state")))
    }
}
