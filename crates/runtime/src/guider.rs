//! Guide pulses instead of a fiber stage: the calibration that maps timed
//! pulses of a mount (or an AO tip/tilt unit) to image motion, and the
//! conversion of the loop's fiber velocity into pulses.
//!
//! With a guider the fiber stays still and the star moves: a fiber velocity
//! `v` over an interval `T` is the same relative motion as the star moving
//! by `−v·T`. The calibration measures, as guiding programs do, the star's
//! shift per second of a north pulse and of a west pulse (`cN`, `cW`,
//! pixels per second of pulse). A wanted shift `s` is then
//! `s = n·cN + w·cW`, solved for the signed pulse times `n` (north > 0,
//! south < 0) and `w` (west > 0, east < 0). South and east pulses are taken
//! to move the star by the opposite of north and west.

use serde::{Deserialize, Serialize};
use smfcouple_core::frame::Point;
use std::path::Path;

/// A shift shorter than this, pixels, cannot calibrate a direction.
pub const MIN_SHIFT_PX: f64 = 2.0;
/// The north and west shifts must be at least this far from parallel
/// (|sin| of the angle between them).
pub const MIN_SIN_ANGLE: f64 = 0.3;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GuiderError {
    #[error(
        "calibration: a {dir} pulse of {secs} s moved the star {shift:.2} px, less than {MIN_SHIFT_PX} px: lengthen the pulse (--pulse) or check the guide rate"
    )]
    TooSmall { dir: String, secs: f64, shift: f64 },
    #[error(
        "calibration: the north and west shifts are {angle:.0}° apart: the guider's axes cannot be told apart"
    )]
    Parallel { angle: f64 },
    #[error("guider calibration {file}: {reason}")]
    File { file: String, reason: String },
}

/// The pulse-to-pixel matrix of one guider on one camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GuiderCalibration {
    /// The guider device it was measured with.
    pub device: String,
    /// The star's shift per second of north pulse, pixels (x, y).
    pub north_px_per_s: [f64; 2],
    /// The star's shift per second of west pulse, pixels (x, y).
    pub west_px_per_s: [f64; 2],
    /// The pulse length used, seconds.
    pub pulse_s: f64,
    /// The pulses it was measured with.
    #[serde(default)]
    pub measured: Vec<CalibrationStep>,
}

/// One pulse of a calibration, as measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationStep {
    /// `north` or `west`.
    pub direction: String,
    pub pulse_s: f64,
    /// The star's mean position before and after the pulse, pixels.
    pub star_before: [f64; 2],
    pub star_after: [f64; 2],
    /// After the opposite pulse: away from `star_before` only by the drift.
    pub star_back: [f64; 2],
    /// The pulse's own shift (after − before, less the drift over that
    /// time), pixels.
    pub shift: [f64; 2],
    /// The mount's `EQUATORIAL_EOD_COORD` (RA hours, Dec degrees) before
    /// and after, where it has one.
    pub mount_before: Option<[f64; 2]>,
    pub mount_after: Option<[f64; 2]>,
}

impl GuiderCalibration {
    /// From the star's measured shifts after a north and a west pulse of
    /// `secs` seconds each.
    pub fn from_shifts(
        device: &str,
        north: Point,
        west: Point,
        secs: f64,
    ) -> Result<Self, GuiderError> {
        for (dir, s) in [("north", north), ("west", west)] {
            if s.norm() < MIN_SHIFT_PX || !s.norm().is_finite() {
                return Err(GuiderError::TooSmall {
                    dir: dir.into(),
                    secs,
                    shift: s.norm(),
                });
            }
        }
        let sin = (north.x * west.y - north.y * west.x) / (north.norm() * west.norm());
        if sin.abs() < MIN_SIN_ANGLE {
            let cos = (north.x * west.x + north.y * west.y) / (north.norm() * west.norm());
            return Err(GuiderError::Parallel {
                angle: sin.atan2(cos).to_degrees().abs(),
            });
        }
        Ok(Self {
            device: device.into(),
            north_px_per_s: [north.x / secs, north.y / secs],
            west_px_per_s: [west.x / secs, west.y / secs],
            pulse_s: secs,
            measured: Vec::new(),
        })
    }

    fn north(&self) -> Point {
        Point::new(self.north_px_per_s[0], self.north_px_per_s[1])
    }

    fn west(&self) -> Point {
        Point::new(self.west_px_per_s[0], self.west_px_per_s[1])
    }

    /// The signed pulse times (north, west), seconds, that move the star by
    /// `shift` pixels: `shift = n·cN + w·cW` solved by Cramer's rule.
    pub fn pulses_for(&self, shift: Point) -> (f64, f64) {
        let (a, b) = (self.north(), self.west());
        let det = a.x * b.y - a.y * b.x;
        let n = (shift.x * b.y - shift.y * b.x) / det;
        let w = (a.x * shift.y - a.y * shift.x) / det;
        (n, w)
    }

    /// The star's shift for signed pulse times (north, west), seconds.
    pub fn shift_for(&self, n: f64, w: f64) -> Point {
        self.north() * n + self.west() * w
    }

    /// The slowest of the two axes' star speeds, pixels per second: the
    /// guider's speed limit.
    pub fn max_speed(&self) -> f64 {
        self.north().norm().min(self.west().norm())
    }

    pub fn load(path: &Path) -> Result<Self, GuiderError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| GuiderError::File {
            file: file.clone(),
            reason: e.to_string(),
        })?;
        let cal: Self = toml::from_str(&text).map_err(|e| GuiderError::File {
            file: file.clone(),
            reason: e.to_string(),
        })?;
        // The same checks as a measured one.
        Self::from_shifts(
            &cal.device,
            cal.north() * cal.pulse_s,
            cal.west() * cal.pulse_s,
            cal.pulse_s,
        )
        .map_err(|e| GuiderError::File {
            file,
            reason: e.to_string(),
        })?;
        if !(cal.pulse_s.is_finite() && cal.pulse_s > 0.0) {
            return Err(GuiderError::File {
                file: path.display().to_string(),
                reason: format!("pulse_s {}: must be above 0", cal.pulse_s),
            });
        }
        Ok(cal)
    }

    pub fn save(&self, path: &Path) -> Result<(), GuiderError> {
        let err = |reason: String| GuiderError::File {
            file: path.display().to_string(),
            reason,
        };
        let text = toml::to_string(self).map_err(|e| err(e.to_string()))?;
        let text = format!(
            "# smfcouple guider calibration: the star's shift, pixels, per second of\n# north and west guide pulse\n{text}"
        );
        std::fs::write(path, text).map_err(|e| err(e.to_string()))
    }
}

/// The pulses that realise fiber velocity `v` (pixels per second) over the
/// next `interval` seconds: the star moves by `−v·interval`. Each pulse is
/// at most `interval` long (a longer one would still run when the next
/// command comes); returns the signed pulse times (north, west) and the
/// fiber velocity they amount to.
pub fn pulses(cal: &GuiderCalibration, v: Point, interval: f64) -> ((f64, f64), Point) {
    let (n, w) = cal.pulses_for(v * -interval);
    let big = n.abs().max(w.abs());
    // Scale both together: the direction is kept when a pulse is clipped.
    let k = if big > interval { interval / big } else { 1.0 };
    let (n, w) = (n * k, w * k);
    let applied = cal.shift_for(n, w) * (-1.0 / interval);
    ((n, w), applied)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cal() -> GuiderCalibration {
        // North moves the star −y by 37.6 px/s, west +x by 36.2 px/s,
        // with a 10° rotation.
        let r = 10f64.to_radians();
        let rot =
            |p: Point| Point::new(p.x * r.cos() - p.y * r.sin(), p.x * r.sin() + p.y * r.cos());
        GuiderCalibration::from_shifts(
            "Telescope Simulator",
            rot(Point::new(0.0, -18.8)),
            rot(Point::new(18.1, 0.0)),
            0.5,
        )
        .unwrap()
    }

    #[test]
    fn the_pulses_for_a_shift_give_that_shift_back() {
        let c = cal();
        for s in [
            Point::new(3.0, -1.0),
            Point::new(-10.0, 4.5),
            Point::new(0.0, 7.0),
        ] {
            let (n, w) = c.pulses_for(s);
            let back = c.shift_for(n, w);
            assert!((back - s).norm() < 1e-9, "{s:?} → ({n}, {w}) → {back:?}");
        }
        // A pure north shift is a north pulse only.
        let (n, w) = c.pulses_for(c.shift_for(0.25, 0.0));
        assert!((n - 0.25).abs() < 1e-12 && w.abs() < 1e-12);
    }

    #[test]
    fn a_fiber_velocity_moves_the_star_the_other_way_and_is_clipped_to_the_interval() {
        let c = cal();
        let v = Point::new(2.0, -3.0);
        let ((n, w), applied) = pulses(&c, v, 0.05);
        assert!((applied - v).norm() < 1e-9, "{applied:?}");
        assert!((c.shift_for(n, w) + v * 0.05).norm() < 1e-9);
        // 500 px/s cannot be done in 50 ms of pulse: the direction is kept,
        // the speed is the guider's.
        let fast = Point::new(300.0, 400.0);
        let ((n, w), applied) = pulses(&c, fast, 0.05);
        assert!(n.abs().max(w.abs()) <= 0.05 + 1e-12);
        let cross = applied.x * fast.y - applied.y * fast.x;
        assert!(cross.abs() < 1e-6 * fast.norm() * applied.norm());
        assert!(applied.norm() < 60.0 && applied.norm() > c.max_speed() * 0.99);
    }

    #[test]
    fn short_or_parallel_shifts_are_refused() {
        let e =
            GuiderCalibration::from_shifts("g", Point::new(0.5, 0.0), Point::new(0.0, 9.0), 1.0);
        assert!(
            matches!(e, Err(GuiderError::TooSmall { ref dir, .. }) if dir == "north"),
            "{e:?}"
        );
        let e =
            GuiderCalibration::from_shifts("g", Point::new(9.0, 0.0), Point::new(9.0, 1.0), 1.0);
        let Err(GuiderError::Parallel { angle }) = e else {
            panic!("{e:?}")
        };
        assert!((angle - 6.3).abs() < 0.1, "{angle}");
    }

    #[test]
    fn a_saved_calibration_loads_back_and_a_bad_one_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("guider.toml");
        let c = cal();
        c.save(&path).unwrap();
        assert_eq!(GuiderCalibration::load(&path).unwrap(), c);
        std::fs::write(&path, "device = \"g\"\nnorth_px_per_s = [0, 1]\n").unwrap();
        let e = GuiderCalibration::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("guider.toml") && e.contains("west_px_per_s"),
            "{e}"
        );
        std::fs::write(
            &path,
            "device = \"g\"\nnorth_px_per_s = [1, 0]\nwest_px_per_s = [2, 0]\npulse_s = 1.0\n",
        )
        .unwrap();
        let e = GuiderCalibration::load(&path).unwrap_err().to_string();
        assert!(e.contains("less than 2 px"), "{e}");
    }
}
