//! The coupling integral against closed-form results.

use ndarray::Array2;
use num_complex::Complex32;
use smfcouple::core::coupling::{
    MovingAverage, coupled_flux, coupling, eta, eta_f64, eta_max, field_power,
};
use smfcouple::core::frame::{Point, StarField};
use smfcouple::core::sim::optics::{PsfEngine, Pupil, field_f64};

const N: usize = 256;
const SAMPLING: f64 = 6.3;

fn airy_field(pos: Point, flux: f64, obstruction: f64) -> StarField {
    let pupil = Pupil::new(N, SAMPLING, obstruction);
    let side = pupil.side();
    let mut eng = PsfEngine::new(pupil);
    let mut field = Array2::zeros((N, N));
    eng.render(
        Array2::zeros((side, side)).view(),
        pos,
        flux,
        &mut field,
        None,
    );
    StarField {
        name: "star".into(),
        flux,
        position: pos,
        origin: (0, 0),
        field,
        offset: Point::default(),
    }
}

/// Airy pattern into a Gaussian: η = 2[(1 − e^(−β²))/β]², β = (π/2)·w/(λ/D)
/// for an unobstructed pupil (the optimum 0.8145 at β = 1.1209).
fn airy_gaussian(mfd: f64, lod: f64) -> f64 {
    let beta = std::f64::consts::FRAC_PI_2 * (mfd / 2.0) / lod;
    2.0 * ((1.0 - (-beta * beta).exp()) / beta).powi(2)
}

#[test]
fn diffraction_limited_star_couples_at_0_8145() {
    for pos in [Point::new(128.0, 128.0), Point::new(100.37, 140.81)] {
        let f = airy_field(pos, 1.0e6, 0.0);
        let e = eta(&f, pos, 9.0);
        println!(
            "eta at {pos:?}: {e:.5} (theory {:.5})",
            airy_gaussian(9.0, SAMPLING)
        );
        assert!((e - 0.8145).abs() < 0.003, "eta {e}");
        assert!((field_power(&f) - 1.0e6).abs() < 10.0);
    }
}

#[test]
fn coupling_follows_the_airy_gaussian_formula_across_mfd() {
    let pos = Point::new(120.0, 131.0);
    let f = airy_field(pos, 1.0, 0.0);
    for mfd in [6.0, 9.0, 12.0, 16.0] {
        let (e, th) = (eta(&f, pos, mfd), airy_gaussian(mfd, SAMPLING));
        println!("MFD {mfd}: eta {e:.4} theory {th:.4}");
        assert!((e - th).abs() < 0.004, "MFD {mfd}: {e} vs {th}");
    }
}

#[test]
fn central_obstruction_lowers_coupling() {
    // Figures for α = 0.2 and 0.3 at the unobstructed optimum MFD.
    let pos = Point::new(128.0, 128.0);
    for (alpha, expect) in [(0.2, 0.738), (0.3, 0.656)] {
        let e = eta(&airy_field(pos, 1.0, alpha), pos, 9.0);
        println!("obstruction {alpha}: eta {e:.4} (expected ≈ {expect})");
        assert!((e - expect).abs() < 0.015, "{alpha}: {e}");
    }
}

#[test]
fn offset_loss_matches_figures() {
    let star = Point::new(128.0, 128.0);
    let f = airy_field(star, 1.0, 0.0);
    let e0 = eta(&f, star, 9.0);
    for (d_lod, expect) in [(0.1, 0.981), (0.2, 0.924), (0.3, 0.836)] {
        let at = star + Point::new(d_lod * SAMPLING * 0.6, d_lod * SAMPLING * 0.8);
        let r = eta(&f, at, 9.0) / e0;
        println!("offset {d_lod} λ/D: {r:.4} (expected {expect})");
        assert!((r - expect).abs() < 0.01, "{d_lod}: {r}");
    }
}

#[test]
fn matched_gaussian_couples_fully_and_coupled_flux_is_f_eta() {
    let at = Point::new(60.4, 70.7);
    let w = 4.5;
    let mut field = Array2::<Complex32>::zeros((128, 128));
    for ((y, x), v) in field.indexed_iter_mut() {
        let r2 = (x as f64 - at.x).powi(2) + (y as f64 - at.y).powi(2);
        *v = Complex32::from_polar((-r2 / (w * w)).exp() as f32, 0.7);
    }
    let f = StarField {
        name: "g".into(),
        flux: 0.0,
        position: at,
        origin: (0, 0),
        field,
        offset: Point::default(),
    };
    let e = eta(&f, at, 9.0);
    assert!((e - 1.0).abs() < 1e-5, "{e}");
    let p = field_power(&f);
    let cf = coupled_flux(&f, at + Point::new(2.0, 0.0), 9.0);
    let e2 = eta(&f, at + Point::new(2.0, 0.0), 9.0);
    // Two identical Gaussians offset by d overlap as exp(−d²/w²).
    assert!((e2 - (-4.0f64 / (w * w)).exp()).abs() < 1e-4, "{e2}");
    assert!((cf - p * e2).abs() < 1e-6 * p);
}

#[test]
fn eta_max_finds_the_star_and_r_is_one_there() {
    let star = Point::new(128.0, 128.0);
    let f = airy_field(star, 1.0, 0.0);
    // Centre of the search off by a few px: the grid still contains the star.
    let (best, at) = eta_max(&f, star + Point::new(3.0, -5.0), 9.0);
    assert_eq!(at, star);
    assert!((best - eta(&f, star, 9.0)).abs() < 1e-6);
    let c = coupling(&f, star + Point::new(4.5, 0.0), star, 9.0);
    assert!((c.r - c.eta / c.eta_max).abs() < 1e-12);
    assert!(c.r < 0.6 && c.r > 0.2, "{}", c.r);
    let c = coupling(&f, star, star, 9.0);
    assert!((c.r - 1.0).abs() < 1e-6);
    // A sub-pixel star: the best 1 px trial is its nearest grid point and
    // the grid maximum is slightly below the true peak coupling.
    let s = Point::new(128.5, 128.0);
    let f = airy_field(s, 1.0, 0.0);
    let (best, at) = eta_max(&f, s, 9.0);
    assert!(at.dist(s) <= 0.5 + 1e-9);
    assert!(best <= eta(&f, s, 9.0) + 1e-6);
}

#[test]
fn double_precision_path_agrees() {
    let pos = Point::new(101.3, 99.6);
    let f32f = airy_field(pos, 2.0, 0.0);
    let f64f = field_f64(N, SAMPLING, 0.0, |_, _| 0.0, pos, 2.0);
    for at in [
        pos,
        pos + Point::new(9.0, 0.0),
        pos + Point::new(30.0, 20.0),
    ] {
        let a = eta(&f32f, at, 9.0);
        let b = eta_f64(f64f.view(), (0, 0), at, 9.0);
        println!("at {at:?}: f32 {a:.3e} f64 {b:.3e}");
        assert!((a - b).abs() < 1e-5 + 1e-3 * b, "{a} vs {b}");
    }
}

#[test]
fn moving_average_of_ten() {
    let mut m = MovingAverage::default();
    for i in 0..25 {
        m.push(i as f64);
    }
    assert_eq!(m.len(), 10);
    assert!((m.value() - 19.5).abs() < 1e-12);
    m.push(f64::NAN);
    assert!((m.value() - 19.5).abs() < 1e-12);
}

#[test]
fn a_cropped_field_with_an_origin_couples_the_same() {
    let pos = Point::new(130.2, 118.6);
    let full = airy_field(pos, 1.0, 0.0);
    let (x0, y0) = (90usize, 70usize);
    let crop = full
        .field
        .slice(ndarray::s![y0..y0 + 100, x0..x0 + 90])
        .to_owned();
    let power = field_power(&full);
    let cropped = StarField {
        origin: (x0, y0),
        field: crop,
        offset: Point::default(),
        ..full.clone()
    };
    for at in [pos, pos + Point::new(3.5, -2.0)] {
        let a = eta(&full, at, 9.0);
        let b = smfcouple::core::coupling::eta_with_power(&cropped, power, at, 9.0);
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    let (ea, pa) = eta_max(&full, pos, 9.0);
    let (eb, pb) = smfcouple::core::coupling::eta_max_with_power(&cropped, power, pos, 9.0);
    assert_eq!(pa, pb);
    assert!((ea - eb).abs() < 1e-6);
}
