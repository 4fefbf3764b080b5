//! Field rotation: how the sky turns against an instrument that does not
//! follow it (an alt-azimuth telescope's Nasmyth or Cassegrain focus
//! without, or with an imperfect, derotator).
//!
//! The parallactic angle of a target at hour angle H and declination δ from
//! latitude φ is q = atan2(sin H, tan φ cos δ − sin δ cos H) (Meeus,
//! *Astronomical Algorithms*, eq. 14.1); the hour angle advances at the
//! sidereal rate. At transit its rate is 15°/h × cos φ × cos A / sin z,
//! ≈ 28°/h for a star 30° from the zenith seen from latitude 20°. The image
//! of the sky turns by the change of q, times what a derotator leaves of it.
//! The reference fibers and the science fiber are fixed to the instrument;
//! the stars turn about the rotation centre.

use crate::frame::Point;
use serde::{Deserialize, Serialize};

/// The sidereal rate, degrees of hour angle per second of time.
pub const SIDEREAL_DEG_PER_S: f64 = 360.0 / 86_164.090_5;

/// The site and the target, for the parallactic angle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Site {
    /// Site latitude, degrees (north positive).
    pub latitude: f64,
    /// Target declination, degrees.
    pub declination: f64,
    /// Target hour angle at t = 0, hours (negative: east of the meridian).
    pub hour_angle: f64,
}

impl Default for Site {
    /// A star 30° from the zenith, south of it, crossing the meridian
    /// half an hour after t = 0, from latitude 20°.
    fn default() -> Self {
        Self {
            latitude: 20.0,
            declination: -10.0,
            hour_angle: -0.5,
        }
    }
}

impl Site {
    /// The parallactic angle at hour angle `h_deg`, degrees.
    pub fn parallactic_at(&self, h_deg: f64) -> f64 {
        let (phi, dec, h) = (
            self.latitude.to_radians(),
            self.declination.to_radians(),
            h_deg.to_radians(),
        );
        h.sin()
            .atan2(phi.tan() * dec.cos() - dec.sin() * h.cos())
            .to_degrees()
    }

    /// The parallactic angle `t` seconds after the start, degrees.
    pub fn parallactic(&self, t: f64) -> f64 {
        self.parallactic_at(self.hour_angle * 15.0 + SIDEREAL_DEG_PER_S * t)
    }

    /// The zenith angle at hour angle `h_deg`, degrees.
    pub fn zenith_angle_at(&self, h_deg: f64) -> f64 {
        let (phi, dec, h) = (
            self.latitude.to_radians(),
            self.declination.to_radians(),
            h_deg.to_radians(),
        );
        let cos_z = phi.sin() * dec.sin() + phi.cos() * dec.cos() * h.cos();
        cos_z.clamp(-1.0, 1.0).acos().to_degrees()
    }
}

/// The sky's rotation on the detector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SkyRotation {
    /// The point of the detector the sky turns about (the rotator's axis),
    /// pixels.
    pub centre: Point,
    /// A fixed rate, degrees per second, used without `site`.
    pub rate: f64,
    /// The parallactic angle's change from a site and a target; absent:
    /// the fixed `rate`.
    pub site: Option<Site>,
    /// What a derotator leaves of the rotation: 1 without one, 0.01 for a
    /// derotator tracking to 1%.
    pub residual: f64,
}

impl Default for SkyRotation {
    /// A fixed rate of zero about the default frame's centre: a scene
    /// gives its rate or its `[sky_rotation.site]`.
    fn default() -> Self {
        Self {
            centre: Point::new(128.0, 128.0),
            rate: 0.0,
            site: None,
            residual: 1.0,
        }
    }
}

impl SkyRotation {
    /// How far the sky has turned on the detector after `t` seconds,
    /// degrees from +x towards +y.
    pub fn angle(&self, t: f64) -> f64 {
        let turned = match &self.site {
            Some(s) => wrap180(s.parallactic(t) - s.parallactic(0.0)),
            None => self.rate * t,
        };
        self.residual * turned
    }

    /// The parallactic angle at `t`, degrees (with a site).
    pub fn parallactic(&self, t: f64) -> Option<f64> {
        self.site.as_ref().map(|s| s.parallactic(t))
    }

    /// `p` on the sky at t = 0 turned to where it is on the detector after
    /// the sky turned by `angle_deg`.
    pub fn turn(&self, p: Point, angle_deg: f64) -> Point {
        let a = angle_deg.to_radians();
        let (c, s) = (a.cos(), a.sin());
        let d = p - self.centre;
        self.centre + Point::new(c * d.x - s * d.y, s * d.x + c * d.y)
    }
}

/// An angle brought into (−180°, 180°].
pub fn wrap180(a: f64) -> f64 {
    let r = a.rem_euclid(360.0);
    if r > 180.0 { r - 360.0 } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transit_rate_is_the_textbook_formula() {
        // 15°/h × cos φ × cos A / sin z at transit (A = 180°: south), in
        // sidereal degrees.
        let s = Site::default();
        let h = -s.hour_angle * 3600.0;
        let dt = 1.0;
        let rate = (s.parallactic(h + dt) - s.parallactic(h - dt)) / (2.0 * dt) * 3600.0;
        let z = s.zenith_angle_at(0.0);
        assert!((z - 30.0).abs() < 1e-9, "zenith angle {z}");
        let expected =
            SIDEREAL_DEG_PER_S * 3600.0 * 20f64.to_radians().cos() / z.to_radians().sin();
        assert!(
            (rate - expected).abs() < 1e-6 * expected,
            "{rate} vs {expected}"
        );
        assert!((rate - 28.27).abs() < 0.01, "{rate}");
        // Symmetric about transit: q(−H) = −q(H).
        assert!((s.parallactic_at(7.0) + s.parallactic_at(-7.0)).abs() < 1e-12);
    }

    #[test]
    fn the_sky_turns_about_the_centre() {
        let r = SkyRotation {
            site: None,
            rate: 1.0,
            ..SkyRotation::default()
        };
        let p = r.turn(Point::new(138.0, 128.0), r.angle(90.0));
        assert!(
            (p.x - 128.0).abs() < 1e-12 && (p.y - 138.0).abs() < 1e-12,
            "{p:?}"
        );
        assert_eq!(r.turn(r.centre, 33.0), r.centre);
        let half = SkyRotation {
            residual: 0.5,
            ..r.clone()
        };
        assert!((half.angle(10.0) - 5.0).abs() < 1e-12);
        assert_eq!(wrap180(190.0), -170.0);
        assert_eq!(wrap180(-180.0), 180.0);
    }
}
