//! The single-precision screen of `blob_log` against its exact reference:
//! the fast scale space stays within its proven tolerance of scipy's
//! arithmetic, and `blob_log` equals `blob_log_exact` on seeded synthetic
//! and simulated frames of many shapes (widths that are not a multiple of
//! the SIMD blocks, fewer rows than a band, kernels wider than the image),
//! at low thresholds, the default 30 ADU and the tool's 300 ADU.

use crate::common::synth;

use ndarray::Array2;
use rand::RngExt;
use smfcouple::core::detect::log::{
    fast_tolerance, scale_space, scale_space_fast, scale_space_screened,
};
use smfcouple::core::detect::{LogParams, blob_log, blob_log_exact};
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::sim::simulator::Simulator;

/// A seeded frame of `ny × nx` pixels with `n` random spots.
fn random_frame(nx: usize, ny: usize, n: usize, seed: u64) -> Array2<f32> {
    let mut r = synth::rng(seed);
    let spots: Vec<synth::Spot> = (0..n)
        .map(|_| synth::Spot {
            x: r.random_range(-2.0..nx as f64 + 2.0),
            y: r.random_range(-2.0..ny as f64 + 2.0),
            flux: r.random_range(200.0..60_000.0),
            fwhm: r.random_range(1.2..9.0),
        })
        .collect();
    let bias = r.random_range(-50.0..1500.0);
    let noise = r.random_range(1.0..25.0);
    synth::frame(nx, ny, &spots, bias, noise, &mut r)
}

#[test]
fn the_fast_scale_space_stays_within_its_tolerance() {
    let sigmas = LogParams {
        min_sigma: 0.7,
        max_sigma: 7.5,
        num_sigma: 7,
        ..LogParams::default()
    }
    .sigmas();
    let mut worst = 0.0f64;
    for (i, &(nx, ny)) in [(256, 256), (250, 243), (37, 53), (16, 5), (3, 70), (1, 1)]
        .iter()
        .enumerate()
    {
        let img = random_frame(nx, ny, 6, 100 + i as u64);
        let m = img.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let fast = scale_space_fast(&img, &sigmas);
        let exact = scale_space(&img, &sigmas);
        assert_eq!(fast.len(), sigmas.len());
        for (s, (f, e)) in fast.iter().zip(&exact).enumerate() {
            assert_eq!(f.len(), nx * ny);
            let tol = fast_tolerance(sigmas[s], m) as f64;
            let d = f
                .iter()
                .zip(e)
                .map(|(a, b)| (*a as f64 - *b as f64).abs())
                .fold(0.0, f64::max);
            assert!(d <= tol, "{nx}×{ny} σ {}: {d} > {tol}", sigmas[s]);
            worst = worst.max(d / tol);
        }
    }
    // The bound is not vacuous: the two differ, by a fraction of it.
    println!("largest difference / tolerance: {worst:.3}");
    assert!(worst > 0.0 && worst < 1.0);
}

/// The tiles `blob_log` leaves out (−∞) are really below its level: their
/// exact responses are under `below + 2·tol`, every other voxel is the
/// full fast cube's, and on sky-dominated frames most tiles are left out.
#[test]
fn skipped_tiles_are_below_the_level_and_the_rest_is_unchanged() {
    let sigmas = LogParams::default().sigmas();
    let mut frames: Vec<(String, Array2<f32>)> = Vec::new();
    for (k, preset) in ["single", "binary"].into_iter().enumerate() {
        let mut sim = Simulator::new(Scene::preset(preset).unwrap(), 40 + k as u64).unwrap();
        sim.set_refs(true);
        frames.push((preset.to_string(), sim.step().image));
    }
    for (i, &(nx, ny)) in [(256, 256), (250, 243), (37, 53), (16, 5)]
        .iter()
        .enumerate()
    {
        frames.push((
            format!("{nx}×{ny}"),
            random_frame(nx, ny, 5, 300 + i as u64),
        ));
    }
    for (name, img) in &frames {
        let m = img.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let tol = sigmas
            .iter()
            .map(|&s| fast_tolerance(s, m))
            .fold(0.0f32, f32::max);
        let exact = scale_space(img, &sigmas);
        let full = scale_space_fast(img, &sigmas);
        for thr in [30.0f32, 300.0] {
            let below = thr - 3.0 * tol;
            let screened = scale_space_screened(img, &sigmas, below);
            let (mut skipped, mut total) = (0usize, 0usize);
            for s in 0..sigmas.len() {
                for (j, (&v, &f)) in screened[s].iter().zip(&full[s]).enumerate() {
                    total += 1;
                    if v == f32::NEG_INFINITY {
                        skipped += 1;
                        let e = exact[s][j];
                        assert!(
                            e < below + 2.0 * tol,
                            "{name} at {thr}: σ {} voxel {j} skipped with exact {e}",
                            sigmas[s]
                        );
                    } else {
                        assert_eq!(v.to_bits(), f.to_bits(), "{name} σ {} voxel {j}", sigmas[s]);
                    }
                }
            }
            let frac = skipped as f64 / total as f64;
            println!(
                "{name} at {thr} ADU: {:.1}% of the voxels skipped",
                100.0 * frac
            );
            // Tiles are left out by the AVX-512 scale space only.
            #[cfg(target_arch = "x86_64")]
            let leaves_out =
                std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma");
            #[cfg(not(target_arch = "x86_64"))]
            let leaves_out = false;
            if leaves_out && (name == "single" || name == "binary") {
                let want = if thr == 30.0 { 0.5 } else { 0.8 };
                assert!(frac > want, "{name} at {thr}: only {frac:.3} skipped");
            }
        }
    }
}

#[test]
fn blob_log_equals_the_exact_path_on_seeded_random_frames() {
    let shapes = [
        (256, 256),
        (250, 243),
        (129, 77),
        (64, 17),
        (40, 15),
        (17, 200),
        (9, 9),
        (2, 31),
    ];
    let mut total = 0;
    for (i, &(nx, ny)) in shapes.iter().enumerate() {
        for (j, (thr, min_s, max_s, num, log_scale)) in [
            (3.0, 1.0, 6.0, 10, false),
            (30.0, 1.0, 6.0, 10, false),
            (300.0, 1.0, 6.0, 10, false),
            (10.0, 0.8, 12.0, 6, true),
        ]
        .into_iter()
        .enumerate()
        {
            let img = random_frame(nx, ny, 4 + i, 1000 + 10 * i as u64 + j as u64);
            let p = LogParams {
                threshold: thr,
                min_sigma: min_s,
                max_sigma: max_s,
                num_sigma: num,
                log_scale,
                ..LogParams::default()
            };
            let fast = blob_log(&img, &p).unwrap();
            let exact = blob_log_exact(&img, &p).unwrap();
            assert_eq!(fast, exact, "{nx}×{ny}, {p:?}");
            total += fast.len();
        }
    }
    println!("{total} blobs");
    assert!(total > 100, "{total}");
}

#[test]
fn blob_log_equals_the_exact_path_on_simulated_frames() {
    let mut found = [0usize; 2];
    for (k, preset) in ["single", "binary", "crossing"].into_iter().enumerate() {
        let scene = Scene::preset(preset).unwrap();
        let mut sim = Simulator::new(scene, 7 + k as u64).unwrap();
        for f in 0..3 {
            sim.set_refs(f % 2 == 0);
            let frame = sim.step();
            for (t, thr) in [30.0, 300.0].into_iter().enumerate() {
                let p = LogParams {
                    threshold: thr,
                    ..LogParams::default()
                };
                let fast = blob_log(&frame.image, &p).unwrap();
                let exact = blob_log_exact(&frame.image, &p).unwrap();
                assert_eq!(fast, exact, "{preset} frame {f}, threshold {thr}");
                found[t] += fast.len();
            }
        }
    }
    println!("blobs at 30 ADU: {}, at 300 ADU: {}", found[0], found[1]);
    assert!(found[1] > 0 && found[0] > found[1]);
}

#[test]
fn edge_cases_equal_the_exact_path() {
    let p = LogParams {
        threshold: 0.5,
        ..LogParams::default()
    };
    let mut cases: Vec<Array2<f32>> = Vec::new();
    // Constant (no peaks), a constant with one bright pixel in a corner and
    // one on an edge, a negative image, a column-striped one.
    cases.push(Array2::from_elem((40, 70), 123.0));
    let mut c = Array2::from_elem((33, 47), 10.0);
    c[[0, 0]] = 900.0;
    c[[16, 46]] = 400.0;
    cases.push(c);
    cases.push(random_frame(48, 48, 5, 9).mapv(|v| -v));
    cases.push(Array2::from_shape_fn((20, 65), |(_, x)| {
        if x % 7 == 0 { 50.0 } else { 0.0 }
    }));
    // Exact ties between neighbours.
    let mut t = Array2::from_elem((24, 24), 0.0);
    t[[10, 10]] = 100.0;
    t[[10, 11]] = 100.0;
    cases.push(t);
    for (i, img) in cases.iter().enumerate() {
        let fast = blob_log(img, &p).unwrap();
        let exact = blob_log_exact(img, &p).unwrap();
        assert_eq!(fast, exact, "case {i}");
    }
    assert!(blob_log(&cases[0], &p).unwrap().is_empty());
    // A column-major array (not in standard layout) gives the same blobs
    // as its standard-layout copy.
    let img = random_frame(30, 45, 4, 3);
    let fortran = img.clone().reversed_axes();
    assert!(fortran.as_slice().is_none());
    let standard = fortran.as_standard_layout().to_owned();
    let a = blob_log(&fortran, &p).unwrap();
    assert!(!a.is_empty());
    assert_eq!(a, blob_log(&standard, &p).unwrap());
    assert_eq!(a, blob_log_exact(&standard, &p).unwrap());
}
