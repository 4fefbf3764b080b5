//! Hot-pixel correction and detection against the truth of the two fixture
//! frames: every hot pixel corrected and none on a spot, every spot found,
//! no hot pixel left as a blob, sub-0.05 px centroids.

use crate::common::synth;

use smfcouple::core::detect::{HotPixelParams, HotPixels, LogParams, detect, hotpix};
use smfcouple::core::frame::Point;
use synth::{read_frame, read_json};

struct Truth {
    spots: Vec<(Point, f64, String)>,
    hot: Vec<(usize, usize)>,
}

fn truth(frame: &str) -> Truth {
    let t = read_json("truth.json");
    let f = &t[frame];
    let spots = f["spots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                Point::new(s["x"].as_f64().unwrap(), s["y"].as_f64().unwrap()),
                s["fwhm"].as_f64().unwrap(),
                s["kind"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    // Stored as [x, y, added value].
    let mut hot: Vec<(usize, usize)> = f["hot_pixels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| {
            (
                h[0].as_u64().unwrap() as usize,
                h[1].as_u64().unwrap() as usize,
            )
        })
        .collect();
    hot.sort_by_key(|&(x, y)| (y, x));
    Truth { spots, hot }
}

#[test]
fn every_hot_pixel_is_corrected_and_no_spot_pixel() {
    for name in ["single_0", "binary_0"] {
        let t = truth(name);
        let mut img = read_frame(&format!("{name}.fits"));
        let got = hotpix::correct_frame(&mut img, &HotPixelParams::default()).unwrap();
        for &(x, y) in &got {
            for (p, fwhm, kind) in &t.spots {
                let d = p.dist(Point::new(x as f64, y as f64));
                assert!(
                    d > 2.0 * fwhm,
                    "{name}: ({x}, {y}) flagged on the {kind} at {d:.1} px"
                );
            }
        }
        // Exactly the truth list: all 20, nothing else.
        assert_eq!(got, t.hot, "{name}: corrected pixels");
        // The replaced values are back at the background.
        for &(x, y) in &t.hot {
            assert!(
                (img[[y, x]] - 200.0).abs() < 40.0,
                "{name}: ({x}, {y}) = {}",
                img[[y, x]]
            );
        }
    }
}

#[test]
fn after_correction_every_spot_is_found_with_accurate_centroids() {
    let mut errors = Vec::new();
    for name in ["single_0", "binary_0"] {
        let t = truth(name);
        let img = read_frame(&format!("{name}.fits"));
        let mut hot = HotPixels::new(HotPixelParams::default()).unwrap();
        let det = detect(&img, &LogParams::default(), Some(&mut hot)).unwrap();
        assert_eq!(det.hot_pixels, t.hot, "{name}");
        // No hot pixel survives as a blob.
        for b in &det.blobs {
            for &(x, y) in &t.hot {
                let d = b.centroid.dist(Point::new(x as f64, y as f64));
                assert!(
                    d > 3.0,
                    "{name}: blob at ({}, {}) on hot pixel ({x}, {y})",
                    b.x,
                    b.y
                );
            }
        }
        // Each spot is found once; nothing else is found.
        assert_eq!(det.blobs.len(), t.spots.len(), "{name}: {:?}", det.blobs);
        for (p, _, kind) in &t.spots {
            let near: Vec<_> = det
                .blobs
                .iter()
                .filter(|b| b.centroid.dist(*p) < 2.0)
                .collect();
            assert_eq!(near.len(), 1, "{name}: the {kind} at {p:?}");
            let e = near[0].centroid.dist(*p);
            println!(
                "{name} {kind}: centroid error {e:.4} px (σ = {:.3})",
                near[0].sigma
            );
            errors.push(e);
        }
    }
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let max = errors.iter().cloned().fold(0.0, f64::max);
    println!(
        "centroid error over {} spots: mean {mean:.4} px, max {max:.4} px",
        errors.len()
    );
    assert!(mean <= 0.05, "mean centroid error {mean:.4} px");
}

#[test]
fn the_static_map_is_learned_over_frames() {
    // The same frame three times: every hot pixel is flagged each time, so
    // after `learn_frames` frames all of them are in the static map.
    let t = truth("single_0");
    let img = read_frame("single_0.fits");
    let mut hot = HotPixels::new(HotPixelParams::default()).unwrap();
    for _ in 0..3 {
        let mut f = img.clone();
        hot.correct(&mut f).unwrap();
    }
    assert_eq!(hot.static_map(), t.hot);
    // A static pixel is replaced even where the per-frame test cannot see it
    // (here: made a plain background pixel, as when a star's wing hides it).
    let (x, y) = t.hot[0];
    let mut f = img.clone();
    f[[y, x]] = 260.0;
    let got = hot.correct(&mut f).unwrap();
    assert!(got.contains(&(x, y)));
}

#[test]
fn undersampled_stars_are_not_hot_pixels_but_spikes_are() {
    use rand::RngExt;
    let mut r = synth::rng(7);
    let mut spots = Vec::new();
    let mut hot = Vec::new();
    // A 12 × 12 grid of cells: stars of FWHM 1.9–2.6 px at random sub-pixel
    // offsets and fluxes over three decades; single-pixel spikes of 80–20000
    // ADU (10σ up) in between.
    for i in 0..12 {
        for j in 0..12 {
            let (cx, cy) = (10.0 + 20.0 * i as f64, 10.0 + 20.0 * j as f64);
            if (i + j) % 2 == 0 {
                spots.push(synth::Spot {
                    x: cx + r.random_range(-0.5..0.5),
                    y: cy + r.random_range(-0.5..0.5),
                    flux: 10f64.powf(r.random_range(2.7..5.0)),
                    fwhm: r.random_range(1.9..2.6),
                });
            } else {
                hot.push((
                    cx as usize,
                    cy as usize,
                    10f64.powf(r.random_range(1.9..4.3)),
                ));
            }
        }
    }
    let mut img = synth::frame(250, 250, &spots, 200.0, 8.0, &mut r);
    for &(x, y, v) in &hot {
        img[[y, x]] += v as f32;
    }
    let got = hotpix::correct_frame(&mut img, &HotPixelParams::default()).unwrap();
    let mut want: Vec<(usize, usize)> = hot.iter().map(|&(x, y, _)| (x, y)).collect();
    want.sort_by_key(|&(x, y)| (y, x));
    assert_eq!(got, want, "{} stars, {} spikes", spots.len(), hot.len());
}

#[test]
fn roi_remeasure_follows_the_spots_from_offset_predictions() {
    use smfcouple::core::detect::{RoiParams, remeasure};
    let t = truth("single_0");
    let mut img = read_frame("single_0.fits");
    hotpix::correct_frame(&mut img, &HotPixelParams::default()).unwrap();
    // Predictions 1.5 px and −1 px off; σ as blob_log reports them.
    let targets: Vec<(Point, f64)> = t
        .spots
        .iter()
        .map(|(p, fwhm, _)| {
            (
                *p + Point::new(1.5, -1.0),
                if *fwhm > 4.0 { 2.111 } else { 1.556 },
            )
        })
        .collect();
    let got = remeasure(&img, &targets, &RoiParams::default());
    for ((p, _, kind), m) in t.spots.iter().zip(&got) {
        let m = m.as_ref().unwrap_or_else(|| panic!("{kind} lost"));
        let e = m.centroid.dist(*p);
        println!("roi {kind}: centroid error {e:.4} px");
        assert!(e < 0.06, "{kind}: {e}");
    }
    // A prediction off the image finds nothing.
    let off = remeasure(
        &img,
        &[(Point::new(-50.0, 10.0), 1.5)],
        &RoiParams::default(),
    );
    assert_eq!(off, vec![None]);
}
