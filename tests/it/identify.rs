//! Reference identification on seeded synthetic sequences: average before
//! and after the reference fibers switch on, subtract, pick the triplet.

use crate::common::synth;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use smfcouple::core::detect::Blob;
use smfcouple::core::frame::{Image, Point};
use smfcouple::core::identify::{
    IdentifyError, IdentifyParams, TripletCost, identify, select_triplet, triplet_cost,
};
use synth::{Spot, frame, rng};

const N: usize = 256;
const BIAS: f64 = 200.0;
const NOISE: f64 = 8.0;
const K: usize = 3;

struct Scene {
    before: Vec<Image>,
    after: Vec<Image>,
    refs: [Point; 3],
}

/// The star (flux and tip/tilt varying frame to frame, brighter on average
/// after the switch), a companion, static field sources, three reference
/// spots on an equilateral triangle around the science fiber and, after the
/// switch only, three transient distractors of random size and flux.
fn scene(seed: u64, with_refs: usize, distractors: bool) -> Scene {
    let mut r = rng(seed);
    let u = |r: &mut ChaCha8Rng, a: f64, b: f64| r.random_range(a..b);
    let star = Point::new(u(&mut r, 110.0, 146.0), u(&mut r, 110.0, 146.0));
    let pa = u(&mut r, 0.0, std::f64::consts::TAU);
    let sep = u(&mut r, 14.0, 24.0);
    let comp = star + Point::new(pa.cos(), pa.sin()) * sep;
    let comp_flux = u(&mut r, 4000.0, 12000.0);
    let dir = u(&mut r, 0.0, std::f64::consts::TAU);
    let fiber = star + Point::new(dir.cos(), dir.sin()) * u(&mut r, 25.0, 40.0);
    let circ = u(&mut r, 36.0, 44.0);
    // Orient the asterism so that no reference spot lands on the star or
    // the companion (overlaps are the tracker's business, not this test's).
    let refs: [Point; 3] = loop {
        let rot = u(&mut r, 0.0, std::f64::consts::TAU);
        let refs: [Point; 3] = std::array::from_fn(|i| {
            let a = rot + i as f64 * std::f64::consts::TAU / 3.0;
            fiber + Point::new(a.cos(), a.sin()) * circ
        });
        if refs
            .iter()
            .all(|p| p.dist(star) > 14.0 && p.dist(comp) > 14.0)
        {
            break refs;
        }
    };
    let clear = |p: Point| refs.iter().all(|q| q.dist(p) > 14.0);
    let ref_spots: Vec<Spot> = refs
        .iter()
        .take(with_refs)
        .map(|p| Spot {
            x: p.x,
            y: p.y,
            flux: u(&mut r, 9500.0, 10500.0),
            fwhm: u(&mut r, 3.1, 3.3),
        })
        .collect();
    let mut field: Vec<Spot> = Vec::new();
    while field.len() < 4 {
        let p = Point::new(u(&mut r, 20.0, 236.0), u(&mut r, 20.0, 236.0));
        let (flux, fwhm) = (u(&mut r, 2000.0, 8000.0), u(&mut r, 3.0, 6.0));
        if clear(p) {
            field.push(Spot {
                x: p.x,
                y: p.y,
                flux,
                fwhm,
            });
        }
    }
    let mut transients: Vec<Spot> = Vec::new();
    while transients.len() < 3 {
        let p = Point::new(u(&mut r, 20.0, 236.0), u(&mut r, 20.0, 236.0));
        let (flux, fwhm) = (u(&mut r, 3000.0, 15000.0), u(&mut r, 2.2, 6.0));
        if clear(p) {
            transients.push(Spot {
                x: p.x,
                y: p.y,
                flux,
                fwhm,
            });
        }
    }
    let brighten = if distractors {
        u(&mut r, 1.2, 1.4)
    } else {
        1.0
    };
    let jitter = if distractors { 0.3 } else { 0.0 };
    let make = |after: bool, r: &mut ChaCha8Rng| {
        let tilt = Point::new(u(r, -jitter - 1e-9, jitter), u(r, -jitter - 1e-9, jitter));
        let gain = if after { brighten } else { 1.0 } * u(r, 0.97, 1.03);
        let s = star + tilt;
        let c = comp + tilt;
        let mut spots = vec![
            Spot {
                x: s.x,
                y: s.y,
                flux: 20000.0 * gain,
                fwhm: 4.5,
            },
            Spot {
                x: c.x,
                y: c.y,
                flux: comp_flux * gain,
                fwhm: 4.5,
            },
        ];
        spots.extend(field.iter().copied());
        if after {
            spots.extend(ref_spots.iter().copied());
            if distractors {
                spots.extend(transients.iter().copied());
            }
        }
        frame(N, N, &spots, BIAS, NOISE, r)
    };
    let before = (0..K).map(|_| make(false, &mut r)).collect();
    let after = (0..K).map(|_| make(true, &mut r)).collect();
    Scene {
        before,
        after,
        refs,
    }
}

#[test]
fn the_true_triplet_is_picked_among_distractors_over_60_seeds() {
    let p = IdentifyParams::default();
    let (mut worst, mut total_candidates, mut fewest) = (0.0f64, 0usize, usize::MAX);
    let mut errs = Vec::new();
    for seed in 0..60u64 {
        let s = scene(1000 + seed, 3, true);
        let id = identify(&s.before, &s.after, &p).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert!(
            id.candidates >= 6,
            "seed {seed}: only {} blobs on the difference",
            id.candidates
        );
        total_candidates += id.candidates;
        fewest = fewest.min(id.candidates);
        for t in &s.refs {
            let d = id
                .refs
                .iter()
                .map(|b| b.centroid.dist(*t))
                .fold(f64::INFINITY, f64::min);
            assert!(
                d < 0.5,
                "seed {seed}: reference at {t:?} missed by {d:.2} px: {:?}",
                id.refs
            );
        }
        let true_centre = (s.refs[0] + s.refs[1] + s.refs[2]) * (1.0 / 3.0);
        let e = id.fiber.dist(true_centre);
        worst = worst.max(e);
        assert!(e < 0.2, "seed {seed}: fiber off by {e:.3} px");
        errs.push(e);
        // Ordered by angle about the centre.
        let ang: Vec<f64> = id
            .refs
            .iter()
            .map(|b| (b.centroid.y - id.centre.y).atan2(b.centroid.x - id.centre.x))
            .collect();
        assert!(ang[0] <= ang[1] && ang[1] <= ang[2]);
    }
    println!(
        "60 seeds: {:.1} blobs on the difference on average (fewest {fewest}), fiber error mean {:.3} px, worst {worst:.3} px",
        total_candidates as f64 / 60.0,
        errs.iter().sum::<f64>() / errs.len() as f64
    );
}

#[test]
fn a_missing_reference_is_a_typed_failure_with_the_count() {
    let s = scene(77, 2, false);
    let err = identify(&s.before, &s.after, &IdentifyParams::default()).unwrap_err();
    assert_eq!(err, IdentifyError::TooFew { found: 2 });
    assert_eq!(err.to_string(), "found 2 reference spots, need 3");
    let err = identify(&s.before, &s.before, &IdentifyParams::default()).unwrap_err();
    assert_eq!(err.to_string(), "found 0 reference spots, need 3");
    let none: Vec<Image> = Vec::new();
    let err = identify(&none, &s.after, &IdentifyParams::default()).unwrap_err();
    assert_eq!(
        err.to_string(),
        "no frames before the reference fibers switched on: need at least one"
    );
}

#[test]
fn exactly_three_clean_spots_are_taken_as_they_are() {
    let s = scene(5, 3, false);
    let id = identify(&s.before, &s.after, &IdentifyParams::default()).unwrap();
    assert_eq!(id.candidates, 3);
    let offset = Point::new(1.5, -2.0);
    let p = IdentifyParams {
        fiber_offset: offset,
        ..IdentifyParams::default()
    };
    let id2 = identify(&s.before, &s.after, &p).unwrap();
    assert!((id2.fiber - id2.centre).dist(offset) < 1e-12);
}

fn blob(x: f64, y: f64, radius: f64, brightness: f64) -> Blob {
    Blob {
        x: x.round() as usize,
        y: y.round() as usize,
        sigma: radius / std::f64::consts::SQRT_2,
        radius,
        brightness,
        background: 0.0,
        centroid: Point::new(x, y),
        response: 0.0,
    }
}

#[test]
fn triplet_cost_figures() {
    let w = TripletCost::default();
    let h = 60.0 * 3f64.sqrt() / 2.0;
    let (a, b, c) = (
        blob(100.0, 100.0, 2.0, 50.0),
        blob(160.0, 100.0, 2.0, 50.0),
        blob(130.0, 100.0 + h, 2.0, 50.0),
    );
    assert!(triplet_cost(&a, &b, &c, &w).abs() < 1e-12);
    // Sides 60, 60, 60·√2 (right isosceles): spread = std/mean.
    let d = blob(100.0, 160.0, 2.0, 50.0);
    let s = [60.0, 60.0 * 2f64.sqrt(), 60.0];
    let m = (s[0] + s[1] + s[2]) / 3.0;
    let sd = (s.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / 3.0).sqrt();
    assert!((triplet_cost(&a, &b, &d, &w) - sd / m).abs() < 1e-12);
    // Expected side 50 on the 60 px triangle adds |60 − 50|/50 = 0.2.
    let we = TripletCost {
        expected_side: Some(50.0),
        ..TripletCost::default()
    };
    assert!((triplet_cost(&a, &b, &c, &we) - 0.2).abs() < 1e-12);
    // Brightness 50, 50, 80: spread = std/mean = (√200)/60.
    let c2 = blob(130.0, 100.0 + h, 2.0, 80.0);
    assert!((triplet_cost(&a, &b, &c2, &w) - 200f64.sqrt() / 60.0).abs() < 1e-12);
    // Among 6 blobs the equilateral triplet wins.
    let blobs = vec![
        d,
        a,
        blob(20.0, 30.0, 3.0, 90.0),
        b,
        blob(200.0, 40.0, 2.0, 55.0),
        c,
    ];
    let id = select_triplet(&blobs, &w, Point::new(0.0, 0.0), 40).unwrap();
    let mut got: Vec<(usize, usize)> = id.refs.iter().map(|b| (b.x, b.y)).collect();
    got.sort();
    assert_eq!(got, vec![(100, 100), (130, 152), (160, 100)]);
    assert!((id.centre.y - (100.0 + h / 3.0)).abs() < 1e-9);
}
