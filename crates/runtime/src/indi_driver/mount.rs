//! The telescope seen by the simulated camera: the camera device snoops a
//! mount's `EQUATORIAL_EOD_COORD` (the device named in its standard
//! `ACTIVE_DEVICES.ACTIVE_TELESCOPE`, as INDI's own CCD simulator does) and
//! moves the sky on the detector by the change in pointing since it first
//! heard of the mount. A guider test then closes a real loop: guide pulses
//! to INDI's `Telescope Simulator` move its coordinates, which move the star
//! in this camera's frames.
//!
//! Orientation: with `ANGLE` 0, north is +y and east is −x (the sky as
//! seen, north up, east left). Pointing the telescope north moves the
//! stars south on the detector; pointing it east moves them west.

use smfcouple_core::frame::Point;

pub const SIM_MOUNT: &str = "SIM_MOUNT";
/// Arcseconds per pixel: a guide rate of 0.5× sidereal (7.5″/s) then moves
/// the star by about 38 px/s, close to the fiber stage's 50 px/s.
pub const DEFAULT_PLATE_SCALE: f64 = 0.2;

/// The mount being followed.
#[derive(Clone, Debug, PartialEq)]
pub struct Mount {
    /// The telescope device; `None`: no mount, the sky stays where the
    /// scene puts it.
    pub device: Option<String>,
    /// Arcseconds per pixel.
    pub plate_scale: f64,
    /// Position angle of north, degrees from +y towards −x.
    pub angle: f64,
    /// The first pointing heard (RA hours, Dec degrees): the scene's sky.
    pub reference: Option<(f64, f64)>,
}

impl Default for Mount {
    fn default() -> Self {
        Self {
            device: None,
            plate_scale: DEFAULT_PLATE_SCALE,
            angle: 0.0,
            reference: None,
        }
    }
}

impl Mount {
    /// Where the sky sits on the detector (pixels from the scene's
    /// positions) with the mount pointing at (`ra` hours, `dec` degrees);
    /// the first pointing heard becomes the reference.
    pub fn offset(&mut self, ra: f64, dec: f64) -> Point {
        let (ra0, dec0) = *self.reference.get_or_insert((ra, dec));
        sky_offset((ra0, dec0), (ra, dec), self.plate_scale, self.angle)
    }
}

/// The shift of the stars on the detector, pixels, when the pointing moves
/// from `from` to `to` (RA hours, Dec degrees): east offsets are measured
/// on the sky (RA difference × 15 × cos Dec, wrapped to ±12 h).
pub fn sky_offset(from: (f64, f64), to: (f64, f64), plate_scale: f64, angle: f64) -> Point {
    let dra = (to.0 - from.0 + 12.0).rem_euclid(24.0) - 12.0;
    let dec_mid = (0.5 * (to.1 + from.1)).to_radians();
    let east = dra * 15.0 * 3600.0 * dec_mid.cos() / plate_scale;
    let north = (to.1 - from.1) * 3600.0 / plate_scale;
    // The stars move opposite to the pointing: by (west, south) =
    // (+x, −y) at angle 0.
    let (x, y) = (east, -north);
    let (s, c) = angle.to_radians().sin_cos();
    Point::new(c * x - s * y, s * x + c * y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_arcsecond_north_moves_the_stars_five_pixels_down() {
        let p = sky_offset((6.0, 10.0), (6.0, 10.0 + 1.0 / 3600.0), 0.2, 0.0);
        assert!((p.x).abs() < 1e-9 && (p.y + 5.0).abs() < 1e-6, "{p:?}");
    }

    #[test]
    fn east_offsets_shrink_with_cos_dec_and_wrap_at_24_hours() {
        // One second of RA at Dec 60: 15″ × 0.5 = 7.5″ = 37.5 px.
        let p = sky_offset(
            (23.0 + 3599.5 / 3600.0, 60.0),
            (0.5 / 3600.0, 60.0),
            0.2,
            0.0,
        );
        assert!((p.x - 37.5).abs() < 1e-6 && p.y.abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn the_angle_turns_the_shift() {
        let p = sky_offset((6.0, 10.0), (6.0, 10.0 + 1.0 / 3600.0), 0.2, 90.0);
        assert!((p.x - 5.0).abs() < 1e-6 && p.y.abs() < 1e-6, "{p:?}");
    }
}
