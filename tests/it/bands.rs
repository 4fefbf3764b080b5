//! Two bands: the science field rendered at its own λ (PSF ∝ λ, phase ∝
//! 1/λ, so r0 ∝ λ^(6/5)), displaced from the camera's image by the
//! differential refraction.

use smfcouple::core::coupling::eta_max;
use smfcouple::core::frame::Point;
use smfcouple::core::sim::refraction::{Bands, Refraction};
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::sim::simulator::Simulator;

/// A scene with (almost) no turbulence and the star on a pixel.
fn calm(bands: Option<Bands>) -> Scene {
    let mut s = Scene::preset("single").unwrap();
    s.turbulence.d_over_r0 = 0.01;
    s.turbulence.d_over_r0_ao = None;
    s.star.position = Point::new(128.0, 128.0);
    s.bands = bands;
    s
}

#[test]
fn the_science_field_has_the_science_bands_diffraction() {
    let mut sim = Simulator::new(calm(Some(Bands::default())), 1).unwrap();
    let f = sim.step();
    let field = &f.fields[0];
    // The optimum MFD is 1.427 λ/D in the science band: 1.6/0.8 × 6.3 px.
    let best = 1.427 * 6.3 * 2.0;
    let (eta, at) = eta_max(field, field.position, best);
    assert!((eta - 0.8145).abs() < 0.01, "η {eta} at MFD {best:.1} px");
    assert!(at.dist(Point::new(128.0, 128.0)) < 0.1, "{at:?}");
    // The camera band's optimum MFD is now far too small.
    let (small, _) = eta_max(field, field.position, best / 2.0);
    assert!(small < 0.5, "{small}");
    // The camera's image is still the camera band's: its peak is the
    // diffraction peak at 6.3 px per λ/D (detector bias 100 ADU).
    let one = Simulator::new(calm(None), 1).unwrap().step();
    let peak = |img: &ndarray::Array2<f32>| img[[128, 128]] as f64 - 100.0;
    assert!((peak(&f.image) / peak(&one.image) - 1.0).abs() < 0.01);
}

#[test]
fn refraction_moves_the_coupling_optimum_off_the_camera_centroid() {
    let bands = |rate: f64| Bands {
        refraction: Some(Refraction {
            adc_residual: 0.02,
            zenith_rate: rate,
            ..Refraction::default()
        }),
        ..Bands::default()
    };
    let b = bands(0.01);
    let mfd = 1.427 * 6.3 * 2.0;
    let mut sim = Simulator::new(calm(Some(b.clone())), 1).unwrap();
    for k in [0usize, 1999] {
        while (sim.frame_index() as usize) < k {
            sim.advance();
        }
        let f = sim.step();
        // One sample a frame: the frame's start.
        let t = f.meta.t;
        let want = Point::new(128.0, 128.0) + b.offset(6.3, t);
        let (_, at) = eta_max(&f.fields[0], f.fields[0].position, mfd);
        eprintln!("frame {k}: optimum {at:?}, predicted {want:?}");
        assert!(
            at.dist(want) < 0.05,
            "frame {k}: optimum at {at:?}, refraction puts it at {want:?}"
        );
        // 2% of 0.139″ at z = 30° is 0.85 px; after 100 s at 0.01°/s
        // (z = 31°) tan z has grown by 4%.
        let off = want.y - 128.0;
        let z = (30.0 + 0.01 * t).to_radians();
        assert!(
            (off / (-0.85 * z.tan() / 30f64.to_radians().tan()) - 1.0).abs() < 0.03,
            "{off}"
        );
    }
}

#[test]
fn the_longer_band_sees_a_higher_strehl() {
    // r0 ∝ λ^(6/5): at twice the wavelength the residual phase is half,
    // its variance a quarter.
    let mut s = Scene::preset("fourier").unwrap();
    s.bands = Some(Bands::default());
    let mut sim = Simulator::new(s, 2).unwrap();
    let mut one = Simulator::new(Scene::preset("fourier").unwrap(), 2).unwrap();
    let (mut sci, mut cam) = (0.0, 0.0);
    for _ in 0..40 {
        let f = sim.step();
        let g = one.step();
        sci += eta_max(&f.fields[0], f.fields[0].position, 1.427 * 12.6).0;
        cam += eta_max(&g.fields[0], g.fields[0].position, 1.427 * 6.3).0;
    }
    let (sci, cam) = (sci / 40.0, cam / 40.0);
    eprintln!("η_max: camera band {cam:.3}, science band {sci:.3}");
    // Camera band: 0.8145 × Strehl 0.5; science band: exp(−σ²/4) with
    // σ² ≈ 0.7 in the camera band.
    assert!((0.35..0.45).contains(&cam), "camera band η {cam}");
    assert!((0.62..0.74).contains(&sci), "science band η {sci}");
}

#[test]
fn bad_ao_and_band_settings_are_refused_by_name() {
    let err = |edit: &dyn Fn(&mut Scene)| {
        let mut s = Scene::preset("fourier").unwrap();
        edit(&mut s);
        s.validate().unwrap_err().to_string()
    };
    assert_eq!(
        err(&|s| s.turbulence.fourier.loop_gain = 1.5),
        "scene field `turbulence.fourier.loop_gain`: 1.5 with a delay of 2 frames makes the loop unstable"
    );
    assert_eq!(
        err(&|s| s.turbulence.fourier.tip_tilt.rate = 1e9),
        "scene field `turbulence.fourier.tip_tilt.rate`: must be a rate from 0 to 100000 Hz (it is stepped in time), got 1000000000"
    );
    assert_eq!(
        err(&|s| s.turbulence.fourier.guide_photons = 1e-160),
        "scene field `turbulence.fourier.guide_photons`: 1e-160 photons with 0.5 e- read noise make the WFS noise infinite"
    );
    let e = err(&|s| s.turbulence.exposure_step = Some(1e-6));
    assert!(
        e.starts_with("scene field `turbulence.exposure_step`: gives 500")
            && e.ends_with("sub-steps per frame of 0.05 s; at most 200 with this pupil"),
        "{e}"
    );
    assert_eq!(
        err(&|s| s.bands = Some(Bands {
            science: 100.0,
            ..Bands::default()
        })),
        "scene field `bands.science`: expected a wavelength from 0.3 to 25 µm, got 100"
    );
    assert_eq!(
        err(&|s| {
            s.bands = Some(Bands {
                refraction: Some(Refraction {
                    zenith_angle: f64::NAN,
                    ..Refraction::default()
                }),
                ..Bands::default()
            })
        }),
        "scene field `bands.refraction.zenith_angle`: expected degrees from 0 to 80"
    );
    // And from a file: the parse names the key.
    let e = Scene::from_toml_str("[turbulence.fourier]\nactuators = \"ten\"\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("actuators"), "{e}");
}
