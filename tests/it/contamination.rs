//! Fig. 7: contamination of the fiber by an equal-brightness companion, and
//! the pupil-plane overlap it uses checked against the image-plane one.

use ndarray::Array2;
use num_complex::Complex32;
use smfcouple::core::contamination::{ContaminationSetup, contamination, eta_pupil};
use smfcouple::core::coupling;
use smfcouple::core::frame::{Point, StarField};
use smfcouple::core::sim::optics::{PsfEngine, Pupil};
use smfcouple::core::sim::screen::{PhaseScreen, ScreenParams};

#[test]
fn contamination_falls_with_separation_and_is_below_2e3_at_5_mfd() {
    let seps: Vec<f64> = (2..=20).map(|k| 0.5 * k as f64).collect();
    let pts = contamination(&ContaminationSetup::default(), &seps, |_, _| {}).unwrap();
    for p in &pts {
        println!(
            "{:5.1} MFD: {:.3e} ± {:.3e}",
            p.separation_mfd, p.mean, p.std
        );
    }
    let at = |s: f64| {
        pts.iter()
            .find(|p| (p.separation_mfd - s).abs() < 1e-9)
            .unwrap()
            .mean
    };
    assert!(at(5.0) <= 2e-3, "{}", at(5.0));
    // Falls with separation: each 2 MFD step down, and by > 100× from 1 to 10.
    for s in [1.0, 3.0, 5.0, 7.0] {
        assert!(at(s) > at(s + 2.0), "{s}: {} vs {}", at(s), at(s + 2.0));
    }
    assert!(at(1.0) / at(10.0) > 100.0);
    // No rounding floor: the far points are still resolved and positive.
    assert!(at(10.0) > 0.0 && at(10.0).is_finite());
    // A fainter companion scales linearly.
    let half = contamination(
        &ContaminationSetup {
            flux_ratio: 0.5,
            ..ContaminationSetup::default()
        },
        &[5.0],
        |_, _| {},
    )
    .unwrap();
    assert!((half[0].mean / at(5.0) - 0.5).abs() < 1e-9);
}

#[test]
fn pupil_plane_overlap_equals_the_image_plane_one_through_turbulence() {
    // One aberrated field, the simulator's f32 engine on a 256 grid, against
    // the Parseval overlap with the same phase.
    let n = 256;
    let pupil = Pupil::new(n, 6.3, 0.0);
    let side = pupil.side();
    let d = pupil.diameter;
    let screen = PhaseScreen::from_seed(
        ScreenParams {
            n: 256,
            r0: d / 3.0,
            l0: 10.0 * d,
            subharmonics: true,
            highpass: 0.0,
        },
        7,
    );
    let mut phase = Array2::<f32>::zeros((side, side));
    screen.sample_into(0.0, 0.0, 1.0, &mut phase);
    let star = Point::new(128.0, 128.0);
    let mut engine = PsfEngine::new(pupil.clone());
    let mut field = Array2::<Complex32>::zeros((n, n));
    engine.render(phase.view(), star, 1.0, &mut field, None);
    let sf = StarField {
        name: "star".into(),
        flux: 1.0,
        position: star,
        origin: (0, 0),
        field,
        offset: Point::default(),
    };
    let c = (n / 2) as f64;
    for off in [
        Point::new(0.0, 0.0),
        Point::new(2.3, -1.1),
        Point::new(-9.0, 6.5),
    ] {
        let img = coupling::eta(&sf, star + off, 9.0);
        let pup = eta_pupil(
            n,
            6.3,
            9.0,
            |u, v| {
                let (i, j) = ((u + c) as usize - pupil.box0, (v + c) as usize - pupil.box0);
                phase[[j, i]] as f64
            },
            Point::default(),
            off,
        );
        assert!(
            (img - pup).abs() < 2e-4 * img.max(1e-3),
            "offset {off:?}: image {img} pupil {pup}"
        );
    }
}
