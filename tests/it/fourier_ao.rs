//! The Fourier-domain AO residual against its model: the PSD of the drawn
//! and evolving screens band by band, the phase variance, Maréchal's
//! Strehl, the halo beyond the control radius, and the limits (no
//! actuators: the atmosphere; perfect correction: the diffraction limit).

use ndarray::Array2;
use num_complex::Complex64;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rustfft::FftPlanner;
use smfcouple::core::acquire::State;
use smfcouple::core::frame::Point;
use smfcouple::core::sim::ao::{AoSetup, SETTLE_TIME, ao_experiment};
use smfcouple::core::sim::ao_residual::{AoResidual, InsideScreen};
use smfcouple::core::sim::fourier_ao::{FourierAo, ResidualPsd, TipTiltLoop};
use smfcouple::core::sim::optics::{PsfEngine, Pupil};
use smfcouple::core::sim::scene::AoModel;
use smfcouple::core::sim::screen::{PhaseScreen, ScreenParams, von_karman_psd};

const WIND: (f64, f64) = (40.0, 26.0);

fn pupil() -> Pupil {
    Pupil::new(256, 6.3, 0.0)
}

fn atmosphere(d_over_r0: f64, n: usize, subharmonics: bool) -> ScreenParams {
    let d = pupil().diameter;
    ScreenParams {
        n,
        r0: d / d_over_r0,
        l0: 10.0 * d,
        subharmonics,
        highpass: 0.0,
    }
}

/// |FFT(φ)|²/m⁴ of an m × m screen: each bin's estimate of σ²(f) = PSD·Δf².
fn periodogram(phase: &Array2<f64>) -> Array2<f64> {
    let m = phase.nrows();
    let fft = FftPlanner::<f64>::new().plan_fft_forward(m);
    let mut buf: Vec<Complex64> = phase.iter().map(|&v| Complex64::new(v, 0.0)).collect();
    fft.process(&mut buf);
    let mut t = vec![Complex64::new(0.0, 0.0); m * m];
    for y in 0..m {
        for x in 0..m {
            t[x * m + y] = buf[y * m + x];
        }
    }
    fft.process(&mut t);
    let m4 = (m as f64).powi(4);
    Array2::from_shape_fn((m, m), |(ky, kx)| t[kx * m + ky].norm_sqr() / m4)
}

fn signed(k: usize, m: usize) -> f64 {
    if k < m.div_ceil(2) {
        k as f64
    } else {
        k as f64 - m as f64
    }
}

/// Measured over model power in bands of |f| (cycles per pixel).
fn band_ratios(
    measured: &Array2<f64>,
    model: impl Fn(f64, f64) -> Option<f64>,
    bands: &[(f64, f64)],
) -> Vec<(f64, usize)> {
    let m = measured.nrows();
    let df = 1.0 / m as f64;
    bands
        .iter()
        .map(|&(lo, hi)| {
            let (mut meas, mut modl, mut count) = (0.0, 0.0, 0);
            for ((ky, kx), &p) in measured.indexed_iter() {
                let (fx, fy) = (signed(kx, m) * df, signed(ky, m) * df);
                let f = fx.hypot(fy);
                if f < lo || f >= hi || (kx == 0 && ky == 0) {
                    continue;
                }
                if let Some(s) = model(fx, fy) {
                    meas += p;
                    modl += s;
                    count += 1;
                }
            }
            (meas / modl, count)
        })
        .collect()
}

#[test]
fn corrected_region_psd_matches_the_model_in_every_band_and_stays_there_in_time() {
    let ao = FourierAo::default();
    let p = pupil();
    let atm = atmosphere(11.0, 512, false);
    let psd = ResidualPsd::new(&ao, atm.r0, atm.l0, p.diameter, WIND);
    let m = 64;
    let df = 1.0 / m as f64;
    let fc = psd.control_radius();
    let bands = [
        (0.0, fc / 3.0),
        (fc / 3.0, 2.0 * fc / 3.0),
        (2.0 * fc / 3.0, 2.0 * fc),
    ];
    let model = |fx: f64, fy: f64| psd.inside(fx, fy).then(|| psd.residual(fx, fy) * df * df);
    let measure = |screens: &mut dyn FnMut(usize) -> Array2<f64>, count: usize| {
        let mut acc = Array2::<f64>::zeros((m, m));
        for k in 0..count {
            acc += &periodogram(&screens(k));
        }
        acc / count as f64
    };
    let as_f64 = |s: &mut InsideScreen| {
        let mut out = Array2::<f32>::zeros((m, m));
        s.add_to(&mut out);
        out.mapv(|v| v as f64)
    };
    // Independent draws.
    let drawn = measure(
        &mut |k| {
            let mut rng = ChaCha8Rng::seed_from_u64(100 + k as u64);
            as_f64(&mut InsideScreen::new(&psd, m, false, &mut rng))
        },
        150,
    );
    // One screen evolving 150 × 10 ms (twice its correlation time a step).
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut screen = InsideScreen::new(&psd, m, false, &mut rng);
    assert!(
        screen.correlation_time() < 0.006,
        "{}",
        screen.correlation_time()
    );
    let evolved = measure(
        &mut |_| {
            screen.evolve(0.01, &mut rng);
            as_f64(&mut screen)
        },
        150,
    );
    for (what, got) in [("drawn", &drawn), ("evolved", &evolved)] {
        for ((lo, hi), (ratio, count)) in bands.iter().zip(band_ratios(got, model, &bands)) {
            eprintln!("{what} {lo:.3}–{hi:.3} cycles/px: {ratio:.4} ({count} bins)");
            assert!(count >= 20, "{what} {lo:.3}–{hi:.3}: {count} bins");
            assert!(
                (ratio - 1.0).abs() < 0.05,
                "{what}: band {lo:.3}–{hi:.3} cycles/px has {ratio:.3} of the model's power"
            );
        }
    }
}

#[test]
fn fitting_error_psd_is_the_atmosphere_outside_the_control_region() {
    let ao = FourierAo::default();
    let p = pupil();
    let n = 256;
    let atm = atmosphere(11.0, n, false);
    let psd = ResidualPsd::new(&ao, atm.r0, atm.l0, p.diameter, WIND);
    let fc = psd.control_radius();
    let df = 1.0 / n as f64;
    let mut acc = Array2::<f64>::zeros((n, n));
    let count = 12;
    for k in 0..count {
        let s = PhaseScreen::from_seed(
            ScreenParams {
                highpass: fc,
                ..atm
            },
            300 + k,
        );
        let mut out = Array2::<f32>::zeros((n, n));
        s.sample_into(0.0, 0.0, 1.0, &mut out);
        acc += &periodogram(&out.mapv(|v| v as f64));
    }
    acc /= count as f64;
    let model = |fx: f64, fy: f64| {
        (!psd.inside(fx, fy)).then(|| von_karman_psd(fx.hypot(fy), atm.r0, atm.l0) * df * df)
    };
    let bands = [(fc, 1.5 * fc), (1.5 * fc, 2.5 * fc), (2.5 * fc, 0.5)];
    for ((lo, hi), (ratio, count)) in bands.iter().zip(band_ratios(&acc, model, &bands)) {
        eprintln!("fitting {lo:.3}–{hi:.3} cycles/px: {ratio:.4} ({count} bins)");
        assert!(
            (ratio - 1.0).abs() < 0.05,
            "band {lo:.3}–{hi:.3}: {ratio:.3} of the von Kármán power"
        );
    }
    // And nothing is left inside.
    let inside: f64 = acc
        .indexed_iter()
        .filter(|((ky, kx), _)| psd.inside(signed(*kx, n) * df, signed(*ky, n) * df))
        .map(|(_, v)| *v)
        .sum();
    assert!(inside < 1e-9, "{inside}");
}

#[test]
fn phase_variance_is_the_psd_integral() {
    let ao = FourierAo::default();
    let p = pupil();
    let atm = atmosphere(11.0, 512, true);
    let psd = ResidualPsd::new(&ao, atm.r0, atm.l0, p.diameter, WIND);
    let m = 64;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut var, mut model) = (0.0, 0.0);
    let count = 200;
    for _ in 0..count {
        let mut s = InsideScreen::new(&psd, m, true, &mut rng);
        let mut out = Array2::<f32>::zeros((m, m));
        s.add_to(&mut out);
        var += out.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / (m * m) as f64;
        model += s.variance();
    }
    let ratio = var / model;
    eprintln!("variance {var:.4} vs PSD integral {model:.4}");
    assert!(
        (ratio - 1.0).abs() < 0.03,
        "variance {var} vs model {model}"
    );
}

/// Strehl (on-axis peak over the diffraction limit) and piston-removed
/// pupil variance of `count` realizations of `ao`.
fn strehl_and_variance(ao: &FourierAo, d_over_r0: f64, count: u64) -> (f64, f64) {
    let p = pupil();
    let side = p.side();
    let mut eng = PsfEngine::new(p.clone());
    let mut img = Array2::<f32>::zeros((256, 256));
    let (mut s, mut v) = (0.0, 0.0);
    for k in 0..count {
        let mut r = AoResidual::new(ao, atmosphere(d_over_r0, 256, true), &p, WIND, 40 + k);
        let mut ph = Array2::<f32>::zeros((side, side));
        r.phase_at(SETTLE_TIME, &mut ph);
        let open: Vec<f64> = ph
            .iter()
            .zip(p.amp.iter())
            .filter(|(_, a)| **a != 0.0)
            .map(|(v, _)| *v as f64)
            .collect();
        let mean = open.iter().sum::<f64>() / open.len() as f64;
        v += open.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / open.len() as f64;
        eng.intensity(ph.view(), Point::new(128.0, 128.0), 1.0, &mut img);
        s += img[[128, 128]] as f64 / p.peak_fraction();
    }
    (s / count as f64, v / count as f64)
}

#[test]
fn strehl_follows_marechal_below_one_radian_squared() {
    let _cores = crate::common::two_cores();
    // Brighter and fainter guide stars and a finer system: σ² from ≈ 0.2
    // to ≈ 0.8 rad².
    for ao in [
        FourierAo::default(),
        FourierAo {
            guide_photons: 20.0,
            ..FourierAo::default()
        },
        FourierAo {
            actuators: 16.0,
            guide_photons: 50.0,
            ..FourierAo::default()
        },
    ] {
        let (strehl, var) = strehl_and_variance(&ao, 11.0, 30);
        assert!(var < 1.0, "{var}");
        let marechal = (-var).exp();
        eprintln!("Strehl {strehl:.4} σ² {var:.4} exp(−σ²) {marechal:.4}");
        assert!(
            (strehl / marechal - 1.0).abs() < 0.10,
            "{} actuators, {} photons: Strehl {strehl:.3}, σ² {var:.3}, exp(−σ²) {marechal:.3}",
            ao.actuators,
            ao.guide_photons
        );
    }
}

#[test]
fn the_limits_are_the_atmosphere_and_the_diffraction_limit() {
    let p = pupil();
    let side = p.side();
    // No actuators and no tip/tilt loop: the uncorrected screen itself.
    let none = FourierAo {
        actuators: 0.0,
        tip_tilt: TipTiltLoop {
            enabled: false,
            ..TipTiltLoop::default()
        },
        ..FourierAo::default()
    };
    let mut r = AoResidual::new(&none, atmosphere(11.0, 256, true), &p, WIND, 3);
    for t in [0.0, 0.37, 2.0] {
        let (mut a, mut b) = (Array2::zeros((side, side)), Array2::zeros((side, side)));
        r.phase_at(t, &mut a);
        r.uncorrected_at(t, &mut b);
        assert_eq!(a, b, "t = {t} s");
    }
    // As many actuators as pupil pixels, no lag, no noise, no aliasing:
    // the residual tends to nothing.
    let perfect = FourierAo {
        actuators: 40.0,
        wfs_rate: 1e7,
        guide_photons: f64::INFINITY,
        aliasing: false,
        ..FourierAo::default()
    };
    let (strehl, var) = strehl_and_variance(&perfect, 11.0, 5);
    eprintln!("perfect correction: Strehl {strehl:.4}, σ² {var:.4}");
    assert!(strehl > 0.95 && var < 0.05, "Strehl {strehl}, σ² {var}");
}

#[test]
fn halo_beyond_the_control_radius_is_the_uncorrected_halo() {
    // Where the PSF is the phase PSD (α several λ/r0), AO on and AO off
    // have the same halo beyond the corrected square (corner at 7.1 λ/D
    // with 10 actuators): D/r0 = 4 puts 12–17 λ/D at 3–4 λ/r0.
    let mut setup = AoSetup {
        model: AoModel::Fourier,
        ..AoSetup::default()
    };
    setup.fourier.guide_photons = 20.0;
    let n = setup.size;
    let rep = ao_experiment_psfs(&setup, 4.0, 24);
    let c = (n / 2) as f64;
    let ring = |img: &Array2<f64>, lo: f64, hi: f64| {
        let (mut s, mut k) = (0.0, 0.0);
        for ((y, x), v) in img.indexed_iter() {
            let r = (x as f64 - c).hypot(y as f64 - c) / setup.sampling;
            if r >= lo && r < hi {
                s += v;
                k += 1.0;
            }
        }
        s / k
    };
    let (on, off) = rep;
    for (lo, hi) in [(12.0, 14.5), (14.5, 17.0)] {
        let ratio = ring(&on, lo, hi) / ring(&off, lo, hi);
        eprintln!("halo {lo}–{hi} λ/D: AO on / AO off {ratio:.4}");
        assert!(
            (ratio - 1.0).abs() < 0.20,
            "{lo}–{hi} λ/D: AO-on halo {ratio:.3} of the AO-off halo"
        );
    }
    // While inside the corrected region it is far below.
    let inner = ring(&on, 2.5, 4.0) / ring(&off, 2.5, 4.0);
    eprintln!("2.5–4 λ/D: AO on / AO off {inner:.4}");
    assert!(inner < 0.5, "{inner}");
    // The experiment's own figures agree with the model.
    let r = ao_experiment(&setup, 4.0, f64::NAN, 4, 1);
    assert_eq!(r.model, "fourier");
    assert!(r.on.on_axis_mean > 0.7, "{:?}", r.on);
}

/// Mean PSFs (AO on, AO off) of `count` realizations, star at the centre.
fn ao_experiment_psfs(setup: &AoSetup, d_over_r0: f64, count: u64) -> (Array2<f64>, Array2<f64>) {
    let n = setup.size;
    let p = Pupil::new(n, setup.sampling, 0.0);
    let side = p.side();
    let mut eng = PsfEngine::new(p.clone());
    let mut img = Array2::<f32>::zeros((n, n));
    let (mut on, mut off) = (Array2::<f64>::zeros((n, n)), Array2::<f64>::zeros((n, n)));
    let d = p.diameter;
    let wind = (setup.wind.0 * d, setup.wind.1 * d);
    for k in 0..count {
        let mut r = AoResidual::new(
            &setup.fourier,
            atmosphere(d_over_r0, 256, true),
            &p,
            wind,
            70 + k,
        );
        let mut ph = Array2::<f32>::zeros((side, side));
        for (acc, corrected) in [(&mut on, true), (&mut off, false)] {
            if corrected {
                r.phase_at(SETTLE_TIME, &mut ph);
            } else {
                r.uncorrected_at(SETTLE_TIME, &mut ph);
            }
            eng.intensity(
                ph.view(),
                Point::new((n / 2) as f64, (n / 2) as f64),
                1.0,
                &mut img,
            );
            acc.zip_mut_with(&img, |a, &v| *a += v as f64);
        }
    }
    (on, off)
}

/// The default acquisition on the `fourier` preset changed by `edit`:
/// (mean R and mean η over the last 100 frames, final separation in MFD,
/// frame of the lock).
fn closed_loop(
    seed: u64,
    edit: impl Fn(&mut smfcouple::core::sim::scene::Scene),
) -> (f64, f64, f64, Option<u64>) {
    use smfcouple::core::acquire::AcquireConfig;
    use smfcouple::core::closed_loop::{ClosedLoop, Script};
    use smfcouple::core::sim::scene::Scene;
    let mut scene = Scene::preset("fourier").unwrap();
    edit(&mut scene);
    let mut cl = ClosedLoop::new(scene, seed, AcquireConfig::default(), Script::default()).unwrap();
    let rows = cl.run(300);
    let lock = rows
        .iter()
        .find(|r| r.state == State::Holding)
        .map(|r| r.frame);
    assert!(
        rows[200..].iter().all(|r| r.state == State::Holding),
        "seed {seed}: not holding over the last 100 frames"
    );
    let tail = &rows[200..];
    let mean = |f: &dyn Fn(&smfcouple::core::telemetry::TelemetryRow) -> f64| {
        tail.iter().map(f).sum::<f64>() / tail.len() as f64
    };
    (
        mean(&|r| r.r),
        mean(&|r| r.eta),
        rows[299].separation_mfd,
        lock,
    )
}

#[test]
fn the_closed_loop_holds_behind_the_fourier_model() {
    let _cores = crate::common::two_cores();
    // At Strehl 0.5 (the README's figure) with the tip/tilt loop and
    // exposure averaging; without the tip/tilt loop (the high-order
    // residual's own tilt); and with one sample per frame.
    // Without the tip/tilt loop the WFS noise in the tilt moves the image
    // (R ≈ 0.9); with it the image is nearly still (R ≈ 1).
    type Edit = fn(&mut smfcouple::core::sim::scene::Scene);
    let variants: [(&str, Edit, f64); 4] = [
        ("default", |_| {}, 0.98),
        (
            "no tip/tilt loop",
            |s| s.turbulence.fourier.tip_tilt.enabled = false,
            0.8,
        ),
        (
            "one sample a frame",
            |s| s.turbulence.exposure_step = Some(1.0),
            0.98,
        ),
        (
            "fast tip/tilt mirror",
            |s| s.tip_tilt = Some(smfcouple::core::sim::scene::TipTilt { gain: 1.0 }),
            0.98,
        ),
    ];
    // Three seeds each with the slow physics on, one otherwise.
    let seeds: &[u64] = if crate::common::slow() {
        &[1, 2, 3]
    } else {
        &[1]
    };
    for (name, edit, min_r) in variants {
        for &seed in seeds {
            let (r, eta, sep, lock) = closed_loop(seed, edit);
            eprintln!(
                "{name}, seed {seed}: R {r:.3}, η {eta:.3}, final {sep:.3} MFD, locked at {lock:?}"
            );
            assert!(r > min_r, "{name}, seed {seed}: R {r}");
            assert!(sep < 0.15, "{name}, seed {seed}: {sep} MFD");
            // η ≈ 0.8145 × Strehl 0.5 with the fiber on the star.
            assert!((0.3..0.5).contains(&eta), "{name}, seed {seed}: η {eta}");
        }
    }
}

#[test]
fn the_defaults_give_the_papers_strehl() {
    // The README's figure: a mean on-axis intensity of 0.50 at D/r0 = 11,
    // the paper's Fig. 1, against the paper model's own.
    let fourier = AoSetup {
        model: AoModel::Fourier,
        ..AoSetup::default()
    };
    let f = ao_experiment(&fourier, 11.0, f64::NAN, 20, 1);
    let p = ao_experiment(&AoSetup::default(), 11.0, 2.0, 20, 1);
    eprintln!("on-axis: Fourier {:?}, paper {:?}", f.on, p.on);
    assert!((f.on.on_axis_mean - 0.50).abs() < 0.03, "{:?}", f.on);
    assert!((p.on.on_axis_mean - 0.50).abs() < 0.03, "{:?}", p.on);
    // The Fourier model's image barely moves: its maximum is on the axis.
    assert!(f.on.image_max_mean / f.on.on_axis_mean < 1.01);
    assert!(p.on.image_max_mean / p.on.on_axis_mean > 1.2);
}
