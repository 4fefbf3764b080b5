//! Fiber-stage control (paper §2.4): a PI controller that turns the error
//! between the filtered star centroid and the inferred science-fiber position
//! into a stage velocity, and the predictor–corrector tracker that keeps the
//! reference-spot positions (hence the fiber position) known while the stage
//! moves.
//!
//! The controller's output is a velocity clipped to the stage's speed limit,
//! with conditional-integration anti-windup: the integral only accumulates
//! while the output is not saturated (or when integrating would pull it out of
//! saturation). The integral term exists for static friction: a pure P loop
//! stalls once `Kp·e` drops below the breakaway speed.
//!
//! The tracker predicts the three reference positions by explicit Euler from
//! the commanded velocity and lets a measurement overrule the prediction only
//! when its match cost is under a threshold, so frames where the star sits on
//! a reference spot (the measurement is then confused) are carried by the
//! prediction.

use crate::frame::Point;
use crate::sim::stage::clip_norm;
use serde::{Deserialize, Serialize};

/// PI gains and limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PiParams {
    /// Proportional gain, 1/s: velocity = kp · error.
    pub kp: f64,
    /// Integral gain, 1/s².
    pub ki: f64,
    /// Output limit, pixels per second (the stage's maximum speed).
    pub max_speed: f64,
    /// Errors below this (pixels) command no motion (a dead band that keeps
    /// the stage from chattering on centroid noise); 0 = none.
    pub deadband: f64,
}

impl Default for PiParams {
    fn default() -> Self {
        Self {
            kp: 16.0,
            ki: 1.0,
            max_speed: 60.0,
            deadband: 0.0,
        }
    }
}

/// A PI controller on a 2-D position error, velocity out.
#[derive(Clone, Debug, PartialEq)]
pub struct PiController {
    pub params: PiParams,
    integral: Point,
}

impl PiController {
    pub fn new(params: PiParams) -> Self {
        Self {
            params,
            integral: Point::default(),
        }
    }

    /// Forget the integral (at the start of an alignment, after a stop).
    pub fn reset(&mut self) {
        self.integral = Point::default();
    }

    /// The accumulated integral of the error, pixel·seconds.
    pub fn integral(&self) -> Point {
        self.integral
    }

    /// One control step: `error` = target − fiber (pixels), `dt` seconds.
    /// Returns the commanded velocity, never above `max_speed`.
    pub fn update(&mut self, error: Point, dt: f64) -> Point {
        let p = &self.params;
        if !(error.x.is_finite() && error.y.is_finite() && dt.is_finite() && dt > 0.0) {
            return Point::default();
        }
        let e = if error.x.hypot(error.y) < p.deadband {
            Point::default()
        } else {
            error
        };
        let trial_integral = self.integral + e * dt;
        let raw = e * p.kp + trial_integral * p.ki;
        let out = clip_norm(raw, p.max_speed);
        let saturated = raw.x.hypot(raw.y) > p.max_speed;
        // Conditional integration: keep the new integral unless the output is
        // saturated and the error pushes further into saturation.
        let pushes_out = e.x * raw.x + e.y * raw.y > 0.0;
        if !(saturated && pushes_out) {
            self.integral = trial_integral;
        }
        out
    }
}

/// What the tracker knows of one reference spot from its identification.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotRecord {
    pub position: Point,
    pub brightness: f64,
    pub radius: f64,
}

/// Weights and the acceptance threshold of the measured match.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackParams {
    /// Weight of the relative brightness difference from the record.
    pub w_brightness: f64,
    /// Weight of the relative radius difference from the record.
    pub w_radius: f64,
    /// Weight of the position difference from the prediction, per pixel.
    pub w_position: f64,
    /// Weight of the triangle's deformation (relative change of each side
    /// from the recorded triangle).
    pub w_shape: f64,
    /// A measured match overrules the prediction only below this cost.
    pub max_cost: f64,
}

impl Default for TrackParams {
    fn default() -> Self {
        Self {
            w_brightness: 1.0,
            w_radius: 1.0,
            w_position: 0.1,
            w_shape: 10.0,
            max_cost: 1.5,
        }
    }
}

/// Which source the tracker used for a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackSource {
    Predicted,
    Measured,
}

/// The outcome of one tracker step.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackUpdate {
    pub positions: [Point; 3],
    pub source: TrackSource,
    /// The measured match's cost (infinite when nothing was measured).
    pub cost: f64,
}

/// Predictor–corrector tracker of the three reference spots.
#[derive(Clone, Debug, PartialEq)]
pub struct RefTracker {
    pub params: TrackParams,
    records: [SpotRecord; 3],
    positions: [Point; 3],
    /// The calibrated offset from the triangle centre to the science fiber.
    fiber_offset: Point,
    consecutive_predictions: usize,
}

impl RefTracker {
    pub fn new(records: [SpotRecord; 3], fiber_offset: Point, params: TrackParams) -> Self {
        Self {
            params,
            positions: records.map(|r| r.position),
            records,
            fiber_offset,
            consecutive_predictions: 0,
        }
    }

    /// Current reference positions.
    pub fn positions(&self) -> [Point; 3] {
        self.positions
    }

    /// The recorded identification.
    pub fn records(&self) -> &[SpotRecord; 3] {
        &self.records
    }

    /// Frames in a row carried by prediction alone.
    pub fn consecutive_predictions(&self) -> usize {
        self.consecutive_predictions
    }

    /// The inferred science-fiber position: triangle centre + offset.
    pub fn fiber(&self) -> Point {
        centre(&self.positions) + self.fiber_offset
    }

    /// Predictor: explicit Euler from the commanded velocity over `dt`.
    pub fn predict(&mut self, velocity: Point, dt: f64) {
        if velocity.x.is_finite() && velocity.y.is_finite() && dt.is_finite() {
            for p in &mut self.positions {
                *p = *p + velocity * dt;
            }
        }
    }

    /// The cost of taking `measured` (one per reference, in record order) as
    /// the current positions: brightness, radius and position differences
    /// plus the triangle deformation.
    pub fn match_cost(&self, measured: &[SpotRecord; 3]) -> f64 {
        let p = &self.params;
        let mut cost = 0.0;
        for ((r, m), pred) in self.records.iter().zip(measured).zip(&self.positions) {
            cost += p.w_brightness * rel_diff(m.brightness, r.brightness)
                + p.w_radius * rel_diff(m.radius, r.radius)
                + p.w_position * m.position.dist(*pred);
        }
        let rec = sides(&self.records.map(|r| r.position));
        let now = sides(&measured.map(|m| m.position));
        for (n, r) in now.iter().zip(&rec) {
            cost += p.w_shape * rel_diff(*n, *r);
        }
        if cost.is_finite() {
            cost
        } else {
            f64::INFINITY
        }
    }

    /// Corrector: overrule the prediction with `measured` when its cost is
    /// under the threshold. `None` (nothing measured) keeps the prediction.
    pub fn correct(&mut self, measured: Option<&[SpotRecord; 3]>) -> TrackUpdate {
        let cost = measured.map_or(f64::INFINITY, |m| self.match_cost(m));
        let source = match measured {
            Some(m) if cost < self.params.max_cost => {
                self.positions = m.map(|s| s.position);
                self.consecutive_predictions = 0;
                TrackSource::Measured
            }
            _ => {
                self.consecutive_predictions += 1;
                TrackSource::Predicted
            }
        };
        TrackUpdate {
            positions: self.positions,
            source,
            cost,
        }
    }
}

/// Centre (mean) of three points.
pub fn centre(p: &[Point; 3]) -> Point {
    Point::new(
        (p[0].x + p[1].x + p[2].x) / 3.0,
        (p[0].y + p[1].y + p[2].y) / 3.0,
    )
}

fn sides(p: &[Point; 3]) -> [f64; 3] {
    [p[0].dist(p[1]), p[1].dist(p[2]), p[2].dist(p[0])]
}

fn rel_diff(a: f64, b: f64) -> f64 {
    let scale = b.abs().max(1e-9);
    ((a - b) / scale).abs()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::stage::{StageModel, StageParams};

    #[test]
    fn pi_never_exceeds_the_speed_limit() {
        let mut pi = PiController::new(PiParams {
            max_speed: 30.0,
            ..PiParams::default()
        });
        for k in 0..200 {
            let e = Point::new(1000.0 * ((k as f64) * 0.37).sin(), -500.0);
            let v = pi.update(e, 0.05);
            assert!(v.x.hypot(v.y) <= 30.0 + 1e-9);
        }
    }

    #[test]
    fn closed_loop_converges_and_integral_beats_friction() {
        // A static target 35 px away, a stage that sticks below 2 px/s: with
        // kp = 4/s the P term alone stalls ~2/kp = 0.5 px short; the integral
        // closes it.
        let target = Point::new(150.0, 140.0);
        let params = StageParams {
            max_speed: 60.0,
            static_friction: 2.0,
            ..StageParams::default()
        };
        let mut stage = StageModel::new(params, Point::new(120.0, 122.0));
        let gains = PiParams {
            kp: 4.0,
            ..PiParams::default()
        };
        let mut pi = PiController::new(gains.clone());
        for _ in 0..400 {
            let v = pi.update(target - stage.position(), 0.05);
            stage.set_velocity(v);
            stage.step(0.05);
        }
        let err = stage.position().dist(target);
        assert!(err < 0.05, "final error {err}");

        let mut stage = StageModel::new(stage.params.clone(), Point::new(120.0, 122.0));
        let mut p_only = PiController::new(PiParams { ki: 0.0, ..gains });
        for _ in 0..400 {
            let v = p_only.update(target - stage.position(), 0.05);
            stage.set_velocity(v);
            stage.step(0.05);
        }
        let err_p = stage.position().dist(target);
        assert!(err_p > 0.3, "P-only stalls short: {err_p}");
    }

    #[test]
    fn anti_windup_limits_overshoot_after_long_saturation() {
        let target = Point::new(250.0, 0.0);
        let mut stage = StageModel::new(
            StageParams {
                max_speed: 20.0,
                ..StageParams::default()
            },
            Point::new(0.0, 0.0),
        );
        let mut pi = PiController::new(PiParams {
            max_speed: 20.0,
            ..PiParams::default()
        });
        let mut max_x: f64 = 0.0;
        for _ in 0..800 {
            let v = pi.update(target - stage.position(), 0.05);
            stage.set_velocity(v);
            stage.step(0.05);
            max_x = max_x.max(stage.position().x);
        }
        assert!(max_x - 250.0 < 0.5, "overshoot {}", max_x - 250.0);
        assert!((stage.position().x - 250.0).abs() < 0.05);
    }

    fn rec(x: f64, y: f64) -> SpotRecord {
        SpotRecord {
            position: Point::new(x, y),
            brightness: 500.0,
            radius: 2.2,
        }
    }

    #[test]
    fn prediction_carries_a_confused_measurement_and_good_ones_overrule() {
        let records = [rec(100.0, 100.0), rec(140.0, 100.0), rec(120.0, 134.6)];
        let mut t = RefTracker::new(records, Point::default(), TrackParams::default());
        let v = Point::new(10.0, 0.0);
        t.predict(v, 0.1);
        // Measured 0.1 px beyond the prediction, same brightness: accepted.
        let good = [rec(101.1, 100.0), rec(141.1, 100.0), rec(121.1, 134.6)];
        let u = t.correct(Some(&good));
        assert_eq!(u.source, TrackSource::Measured);
        assert!((t.fiber().x - (120.0 + 1.1)).abs() < 1e-9);
        // The star sits on reference 0: it looks 4× brighter and off-centre.
        t.predict(v, 0.1);
        let mut confused = [rec(106.0, 103.0), rec(142.1, 100.0), rec(122.1, 134.6)];
        confused[0].brightness = 2000.0;
        let u = t.correct(Some(&confused));
        assert_eq!(u.source, TrackSource::Predicted);
        assert!((u.positions[0].x - 102.1).abs() < 1e-9);
        assert_eq!(t.consecutive_predictions(), 1);
    }
}
