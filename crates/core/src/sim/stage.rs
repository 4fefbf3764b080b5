//! The fiber stage model: a translation stage carrying the science fiber and
//! the three reference fibers, driven by velocity commands.
//!
//! The controller commands a velocity; the stage follows it within a maximum
//! speed and acceleration, may stick under static friction (which is why the
//! controller has an integral term, paper §2.4), and never leaves its travel
//! range. Positions are the science-fiber position on the camera, pixels.

use crate::frame::Point;
use serde::{Deserialize, Serialize};

/// Mechanical limits and behaviour of the stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageParams {
    /// Maximum speed, pixels per second (vector norm).
    pub max_speed: f64,
    /// Maximum acceleration, pixels per second² (vector norm); 0 = unlimited.
    pub max_accel: f64,
    /// Commanded speeds below this do not move the stage (static friction),
    /// pixels per second; 0 = no friction.
    pub static_friction: f64,
    /// Travel range, pixels: the science fiber stays within
    /// `[travel_min, travel_max]` on both axes.
    pub travel_min: f64,
    pub travel_max: f64,
}

impl Default for StageParams {
    fn default() -> Self {
        Self {
            max_speed: 200.0,
            max_accel: 0.0,
            static_friction: 0.0,
            travel_min: 0.0,
            travel_max: 255.0,
        }
    }
}

/// The stage's state: where it is and how fast it moves.
#[derive(Clone, Debug, PartialEq)]
pub struct StageModel {
    pub params: StageParams,
    position: Point,
    velocity: Point,
    command: Point,
}

impl StageModel {
    pub fn new(params: StageParams, position: Point) -> Self {
        let mut s = Self {
            params,
            position,
            velocity: Point::default(),
            command: Point::default(),
        };
        s.position = s.clamp_to_travel(position);
        s
    }

    /// Current science-fiber position, pixels.
    pub fn position(&self) -> Point {
        self.position
    }

    /// Current actual velocity, pixels per second.
    pub fn velocity(&self) -> Point {
        self.velocity
    }

    /// The last commanded velocity.
    pub fn command(&self) -> Point {
        self.command
    }

    /// Command a velocity (pixels per second). It is clipped to the speed
    /// limit here, so what is stored is what the stage will try to follow.
    pub fn set_velocity(&mut self, v: Point) {
        self.command = clip_norm(v, self.params.max_speed);
    }

    /// Stop at once (safe state).
    pub fn stop(&mut self) {
        self.command = Point::default();
        self.velocity = Point::default();
    }

    /// Put the stage at `p` (clamped to travel), at rest.
    pub fn teleport(&mut self, p: Point) {
        self.position = self.clamp_to_travel(p);
        self.stop();
    }

    /// Whether `p` lies within the travel range.
    pub fn within_travel(&self, p: Point) -> bool {
        let r = self.params.travel_min..=self.params.travel_max;
        r.contains(&p.x) && r.contains(&p.y)
    }

    fn clamp_to_travel(&self, p: Point) -> Point {
        let (lo, hi) = (self.params.travel_min, self.params.travel_max);
        Point::new(p.x.clamp(lo, hi), p.y.clamp(lo, hi))
    }

    /// Advance by `dt` seconds following the command within the limits.
    pub fn step(&mut self, dt: f64) {
        if dt <= 0.0 || !dt.is_finite() {
            return;
        }
        let p = &self.params;
        let mut target = self.command;
        if p.static_friction > 0.0 && (target.x.hypot(target.y)) < p.static_friction {
            target = Point::default();
        }
        let v = if p.max_accel > 0.0 {
            let dv = clip_norm(target - self.velocity, p.max_accel * dt);
            self.velocity + dv
        } else {
            target
        };
        let v = clip_norm(v, p.max_speed);
        let next = self.position + v * dt;
        let clamped = self.clamp_to_travel(next);
        // Hitting a travel limit stops motion along that axis.
        self.velocity = Point::new(
            if clamped.x != next.x { 0.0 } else { v.x },
            if clamped.y != next.y { 0.0 } else { v.y },
        );
        self.position = clamped;
    }
}

/// `v` scaled down so its norm is at most `max` (unchanged when `max` ≤ 0
/// is not meaningful: a non-positive limit stops everything).
pub fn clip_norm(v: Point, max: f64) -> Point {
    if !(v.x.is_finite() && v.y.is_finite()) || max <= 0.0 {
        return Point::default();
    }
    let n = v.x.hypot(v.y);
    if n > max { v * (max / n) } else { v }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn never_exceeds_speed_limit_and_reaches_target_speed() {
        let mut s = StageModel::new(
            StageParams {
                max_speed: 10.0,
                max_accel: 100.0,
                ..StageParams::default()
            },
            Point::new(100.0, 100.0),
        );
        s.set_velocity(Point::new(300.0, -400.0));
        let mut last = s.position();
        for _ in 0..100 {
            s.step(0.05);
            let moved = s.position().dist(last);
            assert!(moved <= 10.0 * 0.05 + 1e-12, "moved {moved}");
            last = s.position();
        }
        let v = s.velocity();
        assert!((v.x.hypot(v.y) - 10.0).abs() < 1e-9);
        assert!((v.x / v.y + 0.75).abs() < 1e-9, "direction kept");
    }

    #[test]
    fn friction_holds_small_commands_and_travel_is_enforced() {
        let mut s = StageModel::new(
            StageParams {
                static_friction: 1.0,
                ..StageParams::default()
            },
            Point::new(250.0, 10.0),
        );
        s.set_velocity(Point::new(0.5, 0.0));
        s.step(1.0);
        assert_eq!(s.position(), Point::new(250.0, 10.0));
        s.set_velocity(Point::new(100.0, 0.0));
        s.step(1.0);
        assert_eq!(s.position(), Point::new(255.0, 10.0));
        assert_eq!(s.velocity().x, 0.0);
    }
}
