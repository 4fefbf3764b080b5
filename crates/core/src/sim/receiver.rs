//! The receiver: what actually reaches the science fiber, measured (paper
//! §4: "feedback from a receiver that monitors SMF injection in real
//! time"), as a photodiode or a spectrograph's exposure meter would.
//!
//! Each camera frame holds its stars' fields; the flux they inject into the
//! fiber's mode at the fiber's true position is Σ F·η (`coupling::
//! coupled_flux`), and the receiver integrates that, times its throughput,
//! at its own rate. A reading has Poisson photon noise on the signal and
//! the background, Gaussian read noise, and the background's mean taken
//! off again, as a reduction would. Its noise comes from its own random
//! stream, so adding a receiver changes no camera frame.

use crate::frame::Reading;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// The receiver's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReceiverParams {
    /// Readings per second (each integrates 1/rate s, back to back).
    pub rate: f64,
    /// The fiber's mode-field diameter, camera pixels.
    pub mfd: f64,
    /// Detected photo-electrons per ADU of the camera's flux injected into
    /// the fiber (fiber transmission, spectrograph, quantum efficiency and
    /// the band ratio together).
    pub throughput: f64,
    /// Background (sky, dark, thermal), electrons per second.
    pub background: f64,
    /// Read noise, electrons rms per reading.
    pub read_noise: f64,
    /// If set, `throughput` is replaced by the one that gives a reading
    /// this signal-to-noise ratio when the star couples at η = 0.5
    /// (`SNR_ETA`), with the background and read noise as set.
    pub snr: Option<f64>,
}

impl Default for ReceiverParams {
    fn default() -> Self {
        Self {
            rate: 10.0,
            mfd: 9.0,
            throughput: 1.0,
            background: 0.0,
            read_noise: 0.0,
            snr: None,
        }
    }
}

/// The coupling `ReceiverParams::snr` is quoted at.
pub const SNR_ETA: f64 = 0.5;

impl ReceiverParams {
    /// The throughput in effect for a star of `flux` ADU per frame of
    /// `frame_period` s.
    pub fn effective_throughput(&self, flux: f64, frame_period: f64) -> f64 {
        let Some(snr) = self.snr else {
            return self.throughput;
        };
        // N/√(N + B + r²) = S  ⇒  N = (S² + √(S⁴ + 4S²(B + r²)))/2.
        let t = 1.0 / self.rate;
        let extra = self.background * t + self.read_noise.powi(2);
        let s2 = snr * snr;
        let n = 0.5 * (s2 + (s2 * s2 + 4.0 * s2 * extra).sqrt());
        let adu = SNR_ETA * flux * t / frame_period;
        if adu > 0.0 { n / adu } else { 0.0 }
    }
}

/// The receiver as it integrates.
#[derive(Clone, Debug)]
pub struct Receiver {
    params: ReceiverParams,
    throughput: f64,
    rng: ChaCha8Rng,
    /// Start of the reading being integrated, seconds.
    start: f64,
    /// Its index (reading k ends at (k + 1)/rate).
    index: u64,
    /// Expected signal electrons so far in it.
    signal: f64,
}

impl Receiver {
    pub fn new(params: ReceiverParams, star_flux: f64, frame_period: f64, seed: u64) -> Self {
        Self {
            throughput: params.effective_throughput(star_flux, frame_period),
            params,
            rng: ChaCha8Rng::seed_from_u64(seed),
            start: 0.0,
            index: 0,
            signal: 0.0,
        }
    }

    pub fn params(&self) -> &ReceiverParams {
        &self.params
    }

    /// Electrons per ADU injected, as in effect.
    pub fn throughput(&self) -> f64 {
        self.throughput
    }

    /// Integrate `injected` ADU per second into the fiber from `t0` to
    /// `t1`; the readings that end in that interval are returned.
    pub fn integrate(&mut self, t0: f64, t1: f64, injected: f64) -> Vec<Reading> {
        let mut out = Vec::new();
        let rate = self.params.rate;
        let e_rate = injected.max(0.0) * self.throughput;
        if t0 > (self.index + 1) as f64 / rate + 1e-9 {
            // Time went on without this receiver (frames advanced without
            // being rendered): the reading under way is dropped and the
            // next starts now, rather than a burst of empty ones.
            self.index = (t0 * rate).floor() as u64;
            self.start = t0;
            self.signal = 0.0;
        }
        let mut t = t0.max(self.start);
        loop {
            let end = (self.index + 1) as f64 / rate;
            // A relative 1e-9 absorbs the rounding of frame times k·period.
            if end > t1 * (1.0 + 1e-12) + 1e-9 {
                self.signal += e_rate * (t1 - t).max(0.0);
                break;
            }
            self.signal += e_rate * (end - t).max(0.0);
            let exposure = end - self.start;
            out.push(Reading {
                t: end,
                exposure,
                counts: self.read_out(exposure),
            });
            self.start = end;
            self.index += 1;
            self.signal = 0.0;
            t = end;
        }
        out
    }

    fn read_out(&mut self, exposure: f64) -> f64 {
        let bg = self.params.background.max(0.0) * exposure;
        let photons = super::detector::poisson(self.signal + bg, &mut self.rng);
        let z: f64 = StandardNormal.sample(&mut self.rng);
        photons + self.params.read_noise * z - bg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn readings_at_their_own_rate_with_the_right_noise() {
        // 10 Hz readings from 50 ms frames: one every second frame.
        let p = ReceiverParams {
            rate: 10.0,
            background: 2000.0,
            read_noise: 5.0,
            ..ReceiverParams::default()
        };
        let mut r = Receiver::new(p.clone(), 1e6, 0.05, 7);
        let mut all = Vec::new();
        for k in 0..20_000 {
            let t0 = k as f64 * 0.05;
            all.extend(r.integrate(t0, t0 + 0.05, 1000.0));
        }
        assert_eq!(all.len(), 10_000);
        assert!((all[0].t - 0.1).abs() < 1e-12 && (all[0].exposure - 0.1).abs() < 1e-12);
        let n = all.len() as f64;
        let mean = all.iter().map(|r| r.counts).sum::<f64>() / n;
        let var = all.iter().map(|r| (r.counts - mean).powi(2)).sum::<f64>() / n;
        // Signal 100 e-, background 200 e-, read 5 e-: σ² = 100 + 200 + 25.
        assert!((mean - 100.0).abs() < 0.5, "mean {mean}");
        assert!((var / 325.0 - 1.0).abs() < 0.05, "variance {var}");
        // The SNR setting: 10 at η = 0.5 of 1e6 ADU per 50 ms frame.
        let s = ReceiverParams {
            snr: Some(10.0),
            ..p
        };
        let th = s.effective_throughput(1e6, 0.05);
        let sig = th * 0.5 * 1e6 * 0.1 / 0.05;
        let snr = sig / (sig + 200.0 + 25.0).sqrt();
        assert!((snr - 10.0).abs() < 1e-9, "{snr}");
    }

    #[test]
    fn a_reading_longer_than_a_frame_and_several_in_one() {
        let fast = ReceiverParams {
            rate: 100.0,
            throughput: 1e9,
            ..ReceiverParams::default()
        };
        let mut r = Receiver::new(fast, 1.0, 0.05, 1);
        let v = r.integrate(0.0, 0.05, 1.0);
        assert_eq!(v.len(), 5);
        // 1e9 e-/ADU × 1 ADU/s × 10 ms: 1e7 ± 3e3.
        assert!(v.iter().all(|x| (x.counts / 1e7 - 1.0).abs() < 2e-3));
        let slow = ReceiverParams {
            rate: 2.0,
            throughput: 1e9,
            ..ReceiverParams::default()
        };
        let mut r = Receiver::new(slow, 1.0, 0.05, 1);
        let n: usize = (0..40)
            .map(|k| {
                r.integrate(k as f64 * 0.05, (k + 1) as f64 * 0.05, 2.0)
                    .len()
            })
            .sum();
        assert_eq!(n, 4);
    }
}
