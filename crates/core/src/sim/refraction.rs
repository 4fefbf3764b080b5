//! Two bands: the acquisition camera's and the science fiber's, and the
//! differential atmospheric refraction between them.
//!
//! The optical path difference of turbulence is achromatic, so the phase
//! scales as 1/λ and r0 as λ^(6/5); the PSF scales as λ. A scene's
//! `sampling` and D/r0 are those of the camera band; the science field is
//! rendered at λ/D·(λ_s/λ_c) with the phase times λ_c/λ_s.
//!
//! Refraction lifts a star towards the zenith by R(λ) ≈ (n(λ) − 1) tan z
//! (plane-parallel atmosphere, first order), with the refractive index of
//! dry air from Edlén (1953) scaled to the site's pressure and temperature
//! (Filippenko 1982, eq. 1–2):
//!
//! (n − 1)·10⁶ = [64.328 + 29498.1/(146 − σ²) + 255.4/(41 − σ²)]
//!               × P[1 + (1.049 − 0.0157 T)·10⁻⁶ P] / [720.883 (1 + 0.003661 T)]
//!
//! with σ = 1/λ in µm⁻¹, P in mm Hg and T in °C. The science band's image
//! then sits R(λ_s) − R(λ_c) from the camera's, along the direction of the
//! zenith on the image: a slowly changing offset between the centroid the
//! camera measures and the fiber's coupling optimum.

use crate::frame::Point;
use serde::{Deserialize, Serialize};

/// Arcseconds in a radian.
const ARCSEC: f64 = 206_264.806;

/// The two bands (scene `bands`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Bands {
    /// Centre of the acquisition camera's band, µm (the band of the
    /// scene's `sampling` and D/r0).
    pub camera: f64,
    /// Centre of the science fiber's band, µm (the band of the fiber's
    /// MFD and of the coupling figures).
    pub science: f64,
    /// Telescope diameter, m (with the camera band, the pixel scale).
    pub telescope_diameter: f64,
    /// Differential refraction between the bands; absent: none.
    pub refraction: Option<Refraction>,
}

impl Default for Bands {
    fn default() -> Self {
        Self {
            camera: 0.8,
            science: 1.6,
            telescope_diameter: 8.0,
            refraction: None,
        }
    }
}

/// The site and the pointing for differential refraction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Refraction {
    /// Zenith angle at the start, degrees.
    pub zenith_angle: f64,
    /// Its rate of change, degrees per second (the target rising or
    /// setting).
    pub zenith_rate: f64,
    /// Direction of the zenith on the image, degrees from +x towards +y.
    pub direction: f64,
    /// Air pressure, hPa.
    pub pressure: f64,
    /// Air temperature, °C.
    pub temperature: f64,
    /// Fraction of the differential refraction an atmospheric dispersion
    /// corrector leaves (1: no corrector).
    pub adc_residual: f64,
}

impl Default for Refraction {
    fn default() -> Self {
        // A 4 km site.
        Self {
            zenith_angle: 30.0,
            zenith_rate: 0.0,
            direction: 90.0,
            pressure: 620.0,
            temperature: 2.0,
            adc_residual: 1.0,
        }
    }
}

/// n − 1 of dry air at `lambda` µm, `pressure` hPa and `temperature` °C.
pub fn air_refractivity(lambda: f64, pressure: f64, temperature: f64) -> f64 {
    let s2 = 1.0 / (lambda * lambda);
    let sea = 64.328 + 29498.1 / (146.0 - s2) + 255.4 / (41.0 - s2);
    let p = pressure * 0.750_061_683; // hPa → mm Hg
    let t = temperature;
    sea * 1e-6 * p * (1.0 + (1.049 - 0.0157 * t) * 1e-6 * p) / (720.883 * (1.0 + 0.003661 * t))
}

impl Bands {
    /// Camera pixels per arcsecond, for λ/D = `sampling` pixels in the
    /// camera band.
    pub fn pixels_per_arcsec(&self, sampling: f64) -> f64 {
        let lambda_over_d = self.camera * 1e-6 / self.telescope_diameter * ARCSEC;
        sampling / lambda_over_d
    }

    /// Where the science band's image sits relative to the camera band's
    /// at time `t`, image pixels.
    pub fn offset(&self, sampling: f64, t: f64) -> Point {
        let Some(r) = &self.refraction else {
            return Point::default();
        };
        // A target that sets is followed down to 85°; the plane-parallel
        // formula does not hold lower anyway.
        let z = (r.zenith_angle + r.zenith_rate * t)
            .clamp(0.0, 85.0)
            .to_radians();
        let dn = air_refractivity(self.science, r.pressure, r.temperature)
            - air_refractivity(self.camera, r.pressure, r.temperature);
        let px = r.adc_residual * dn * z.tan() * ARCSEC * self.pixels_per_arcsec(sampling);
        let a = r.direction.to_radians();
        Point::new(a.cos(), a.sin()) * px
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_air_matches_edlen() {
        // Edlén (1953) standard air (15 °C, 1013.25 hPa) at 500 nm:
        // n − 1 = 2.7896e-4; at 1 µm 2.7414e-4.
        let n = air_refractivity(0.5, 1013.25, 15.0);
        assert!((n - 2.7896e-4).abs() < 2e-8, "{n}");
        let n1 = air_refractivity(1.0, 1013.25, 15.0);
        assert!((n1 - 2.7414e-4).abs() < 2e-8, "{n1}");
    }

    #[test]
    fn the_science_band_sits_below_the_camera_band() {
        let b = Bands {
            refraction: Some(Refraction::default()),
            ..Bands::default()
        };
        // 0.8 against 1.6 µm at z = 30°, 620 hPa, 2 °C: Δ(n − 1) =
        // 1.17e-6, 0.139″ (6.8 λ/D at 0.8 µm on 8 m, which is why
        // instruments carry a corrector); red light is refracted less, so
        // the science image lies away from the zenith (−y here).
        let o = b.offset(6.3, 0.0);
        let arcsec = o.y / b.pixels_per_arcsec(6.3);
        assert!(o.x.abs() < 1e-9);
        assert!((-0.145..-0.133).contains(&arcsec), "{arcsec}″");
        let with_adc = Bands {
            refraction: Some(Refraction {
                adc_residual: 0.02,
                ..Refraction::default()
            }),
            ..Bands::default()
        };
        assert!((with_adc.offset(6.3, 0.0).y / o.y - 0.02).abs() < 1e-12);
        // λ/D at 0.8 µm on 8 m is 20.6 mas: 6.3 px of it.
        assert!((b.pixels_per_arcsec(6.3) - 6.3 / 0.020_626).abs() < 0.1);
    }
}
