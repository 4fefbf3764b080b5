//! Reference identification on the simulator's frames: a binary (star and
//! companion under evolving turbulence, whose residuals survive the
//! difference image), hot pixels, and three transient distractors that
//! appear with the references, over 60 seeds.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smfcouple::core::frame::{Image, Point};
use smfcouple::core::identify::{IdentifyError, IdentifyParams, identify};
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::sim::simulator::Simulator;

const K: usize = 4;

fn add_gaussian(img: &mut Image, c: Point, sigma: f64, peak: f64) {
    for ((y, x), v) in img.indexed_iter_mut() {
        let r2 = (x as f64 - c.x).powi(2) + (y as f64 - c.y).powi(2);
        if r2 < 100.0 * sigma * sigma {
            *v += (peak * (-r2 / (2.0 * sigma * sigma)).exp()) as f32;
        }
    }
}

/// Frames before and after the switch, and the true reference positions.
fn sequence(seed: u64, distractors: bool) -> (Vec<Image>, Vec<Image>, [Point; 3], Vec<Point>) {
    let scene = Scene::preset("binary").unwrap();
    let mut sim = Simulator::new(scene, seed).unwrap();
    let before: Vec<Image> = (0..K).map(|_| sim.step().image).collect();
    sim.set_refs(true);
    let mut after: Vec<Image> = (0..K).map(|_| sim.step().image).collect();
    let refs = sim.reference_positions();
    let mut extra = Vec::new();
    if distractors {
        // Transients that appear with the references (a satellite glint, a
        // cosmic-ray shower): wrong sizes and fluxes, random places away
        // from the asterism.
        let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0xD15);
        while extra.len() < 3 {
            let p = Point::new(r.random_range(20.0..236.0), r.random_range(20.0..236.0));
            if refs.iter().all(|q| q.dist(p) > 15.0) {
                let sigma = r.random_range(1.0..4.0);
                let peak = r.random_range(300.0..3000.0);
                for a in &mut after {
                    add_gaussian(a, p, sigma, peak);
                }
                extra.push(p);
            }
        }
    }
    (before, after, refs, extra)
}

#[test]
fn the_true_triplet_is_picked_among_six_or_more_blobs_over_60_seeds() {
    let _cores = crate::common::two_cores();
    let params = IdentifyParams::default();
    let mut worst: f64 = 0.0;
    let mut min_candidates = usize::MAX;
    for seed in 1..=60 {
        let (before, after, truth, _) = sequence(seed, true);
        let id = identify(&before, &after, &params).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        min_candidates = min_candidates.min(id.candidates);
        for t in &truth {
            let d = id
                .refs
                .iter()
                .map(|b| b.centroid.dist(*t))
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(d);
            assert!(d < 1.0, "seed {seed}: reference {t:?} missed by {d} px");
        }
        let centre = Point::new(
            truth.iter().map(|p| p.x).sum::<f64>() / 3.0,
            truth.iter().map(|p| p.y).sum::<f64>() / 3.0,
        );
        assert!(id.fiber.dist(centre) < 0.5, "seed {seed}");
    }
    println!(
        "fewest blobs on a difference image: {min_candidates}; worst reference error {worst:.3} px"
    );
    assert!(min_candidates >= 6, "{min_candidates}");
}

#[test]
fn a_dead_reference_fiber_fails_with_a_clear_reason() {
    let (before, mut after, truth, _) = sequence(3, false);
    // Reference 1 stays dark: its pixels after the switch are those before.
    for (a, b) in after.iter_mut().zip(&before) {
        for ((y, x), v) in a.indexed_iter_mut() {
            if (x as f64 - truth[1].x).hypot(y as f64 - truth[1].y) < 10.0 {
                *v = b[[y, x]];
            }
        }
    }
    let e = identify(&before, &after, &IdentifyParams::default()).unwrap_err();
    let IdentifyError::NoTriplet {
        found, best_cost, ..
    } = e
    else {
        panic!("{e:?}")
    };
    assert!(found >= 3 && best_cost > 0.1, "{e}");
    assert!(
        e.to_string().starts_with(&format!(
            "no three of the {found} spots on the difference image look like the reference asterism"
        )),
        "{e}"
    );
}
