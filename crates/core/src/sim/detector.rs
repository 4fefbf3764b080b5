//! The acquisition-camera detector: photon noise (optional), bias, Gaussian
//! read noise, fixed hot pixels and saturation, in that order.
//!
//! Hot pixels are drawn once from their own seed (positions and values) and
//! are the same in every frame, like a real sensor's; the per-frame noise
//! comes from the simulator's generator, so a seed fixes every frame.

use ndarray::Array2;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use serde::{Deserialize, Serialize};

/// Detector settings (ADU unless a name says otherwise).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorParams {
    /// Constant offset added to every pixel, ADU.
    pub bias: f64,
    /// Gaussian read noise, ADU rms.
    pub read_noise: f64,
    /// Poisson photon noise on the signal.
    pub photon_noise: bool,
    /// Electrons per ADU (photon noise acts on signal × gain electrons).
    pub gain: f64,
    /// Number of hot pixels.
    pub hot_pixels: usize,
    /// Seed of the hot-pixel map.
    pub hot_seed: u64,
    /// Hot-pixel excess, ADU: drawn uniformly in [hot_min, hot_max].
    pub hot_min: f64,
    pub hot_max: f64,
    /// Saturation level, ADU (pixels are clipped to [0, saturation]).
    pub saturation: f64,
}

impl Default for DetectorParams {
    fn default() -> Self {
        Self {
            bias: 100.0,
            read_noise: 5.0,
            photon_noise: false,
            gain: 1.0,
            hot_pixels: 20,
            hot_seed: 7,
            hot_min: 2000.0,
            hot_max: 20000.0,
            saturation: 65535.0,
        }
    }
}

/// One hot pixel: position (x, y) and excess, ADU.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HotPixel {
    pub x: usize,
    pub y: usize,
    pub value: f32,
}

/// A detector of fixed size with its hot-pixel map.
#[derive(Clone, Debug)]
pub struct Detector {
    pub params: DetectorParams,
    hot: Vec<HotPixel>,
}

impl Detector {
    /// A `nx × ny` detector; the hot-pixel map comes from `params.hot_seed`.
    pub fn new(params: DetectorParams, nx: usize, ny: usize) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(params.hot_seed ^ 0x484f_5450_4958);
        let (lo, hi) = (
            params.hot_min.min(params.hot_max),
            params.hot_max.max(params.hot_min),
        );
        let hot = (0..params.hot_pixels)
            .map(|_| HotPixel {
                x: rng.random_range(0..nx.max(1)),
                y: rng.random_range(0..ny.max(1)),
                value: (lo + (hi - lo) * rng.random::<f64>()) as f32,
            })
            .collect();
        Self { params, hot }
    }

    /// The hot-pixel map.
    pub fn hot_pixels(&self) -> &[HotPixel] {
        &self.hot
    }

    /// Turn a noiseless signal (ADU) into a camera frame in place.
    pub fn apply(&self, image: &mut Array2<f32>, rng: &mut impl Rng) {
        let p = &self.params;
        if p.photon_noise && p.gain > 0.0 {
            let g = p.gain;
            for v in image.iter_mut() {
                let e = (*v as f64 * g).max(0.0);
                *v = (poisson(e, rng) / g) as f32;
            }
        }
        let bias = p.bias as f32;
        let rn = p.read_noise as f32;
        let sat = p.saturation as f32;
        if rn > 0.0 {
            // Four table normals per 64-bit draw.
            let table = normal_table();
            let mut it = image.iter_mut();
            'outer: loop {
                let mut bits = rng.next_u64();
                for _ in 0..4 {
                    let Some(v) = it.next() else { break 'outer };
                    let z = table[(bits & 0xffff) as usize];
                    bits >>= 16;
                    *v += bias + rn * z;
                }
            }
        } else {
            image.mapv_inplace(|v| v + bias);
        }
        for h in &self.hot {
            if let Some(v) = image.get_mut([h.y, h.x]) {
                *v += h.value;
            }
        }
        image.mapv_inplace(|v| v.clamp(0.0, sat));
    }
}

/// Standard normal deviates at the 2^16 equiprobable midpoints
/// Φ⁻¹((k + ½)/2^16): a 16-bit uniform index gives a normal deviate whose
/// distribution matches the Gaussian to 1/2^16 in probability (tails are cut
/// at ±4.3σ). Cheap enough for a read-noise value on every pixel.
fn normal_table() -> &'static [f32] {
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let m = 1usize << 16;
        (0..m)
            .map(|k| inverse_normal_cdf((k as f64 + 0.5) / m as f64) as f32)
            .collect()
    })
}

/// Φ⁻¹(p) for 0 < p < 1: Acklam's rational approximation (relative error
/// ≤ 1.2e-9).
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.383_577_518_672_69e2,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-03,
        3.224671290700398e-01,
        2.445134137142996e+00,
        3.754408661907416e+00,
    ];
    let lo = 0.02425;
    if p <= lo {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p < 1.0 - lo {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -inverse_normal_cdf(1.0 - p)
    }
}

/// A Poisson deviate of mean `lambda` (0 for a non-positive mean).
/// Small means (most pixels: the halo) by inversion of the CDF with one
/// uniform, moderate ones by `rand_distr`, and the normal approximation
/// above 1e4 where its skewness (1/√λ ≤ 0.01) is negligible.
pub(crate) fn poisson(lambda: f64, rng: &mut impl Rng) -> f64 {
    if lambda <= 0.0 || !lambda.is_finite() {
        return 0.0;
    }
    if lambda < 30.0 {
        let u: f64 = rng.random();
        let mut p = (-lambda).exp();
        let mut cdf = p;
        let mut k = 0.0;
        while u > cdf && k < 200.0 {
            k += 1.0;
            p *= lambda / k;
            cdf += p;
        }
        return k;
    }
    if lambda > 1e4 {
        let z: f64 = StandardNormal.sample(rng);
        return (lambda + lambda.sqrt() * z).round().max(0.0);
    }
    match Poisson::new(lambda) {
        Ok(d) => d.sample(rng),
        Err(_) => lambda,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bias_noise_hot_pixels_and_clip() {
        let p = DetectorParams {
            bias: 100.0,
            read_noise: 4.0,
            hot_pixels: 5,
            hot_min: 1000.0,
            hot_max: 1000.0,
            saturation: 1050.0,
            ..DetectorParams::default()
        };
        let d = Detector::new(p, 64, 64);
        let mut img = Array2::zeros((64, 64));
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        d.apply(&mut img, &mut rng);
        let n = img.len() as f64;
        let hot: Vec<_> = d.hot_pixels().to_vec();
        let mean = img.iter().map(|&v| v as f64).sum::<f64>() / n;
        assert!((mean - 100.0).abs() < 2.0, "{mean}");
        for h in hot {
            assert_eq!(img[[h.y, h.x]], 1050.0, "hot pixel clipped at saturation");
        }
        let d2 = Detector::new(d.params.clone(), 64, 64);
        assert_eq!(d2.hot_pixels(), d.hot_pixels());
    }

    #[test]
    fn poisson_mean_and_variance() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for lambda in [0.3, 4.0, 50.0, 2.0e4] {
            let k = 20000;
            let v: Vec<f64> = (0..k).map(|_| poisson(lambda, &mut rng)).collect();
            let m = v.iter().sum::<f64>() / k as f64;
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / k as f64;
            assert!((m / lambda - 1.0).abs() < 0.03, "{lambda}: mean {m}");
            assert!((var / lambda - 1.0).abs() < 0.06, "{lambda}: var {var}");
        }
    }
}
