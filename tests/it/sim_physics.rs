//! Physics of the simulator: screen statistics, Maréchal, PSF placement,
//! determinism, reference spots, Fig. 1 and the scene file.

use ndarray::Array2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smfcouple::core::frame::{Frame, Point};
use smfcouple::core::sim::ao::{AoSetup, ao_experiment};
use smfcouple::core::sim::optics::{PsfEngine, Pupil, remove_tilt};
use smfcouple::core::sim::scene::{DEFAULT_D_OVER_R0_AO, Scene, SceneError};
use smfcouple::core::sim::screen::{
    PhaseScreen, ScreenParams, discrete_psd_variance, fft_screen_pair, kolmogorov_structure,
};
use smfcouple::core::sim::simulator::Simulator;

#[test]
fn screen_variance_equals_discrete_psd_sum() {
    let p = ScreenParams {
        n: 64,
        r0: 4.0,
        l0: 16.0,
        subharmonics: false,
        highpass: 0.0,
    };
    let expect = discrete_psd_variance(&p);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut s, mut cnt) = (0.0, 0.0);
    for _ in 0..1500 {
        let (a, b) = fft_screen_pair(&p, &mut rng);
        s += a.iter().chain(b.iter()).map(|v| v * v).sum::<f64>();
        cnt += (a.len() + b.len()) as f64;
    }
    let measured = s / cnt;
    let ratio = measured / expect;
    println!(
        "phase variance: measured {measured:.4} rad², Σ PSD Δf² {expect:.4}, ratio {ratio:.4}"
    );
    assert!((ratio - 1.0).abs() < 0.03, "ratio {ratio}");
}

#[test]
fn structure_function_over_the_pupil_is_kolmogorov() {
    let d = 256.0 / 6.3;
    let r0 = d / 11.0;
    let p = ScreenParams {
        n: 256,
        r0,
        l0: f64::INFINITY,
        subharmonics: true,
        highpass: 0.0,
    };
    let pupil = Pupil::new(256, 6.3, 0.0);
    let side = pupil.side();
    let rs: Vec<usize> = vec![3, 4, 6, 8, 10, 12, 15, 18, 20];
    let mut acc = vec![(0.0f64, 0.0f64); rs.len()];
    let mut ph = Array2::<f32>::zeros((side, side));
    let x0 = ((256 - side) / 2) as f64;
    for k in 0..200 {
        let s = PhaseScreen::from_seed(p, 500 + k);
        s.sample_into(x0, x0, 1.0, &mut ph);
        for (ri, &r) in rs.iter().enumerate() {
            for j in 0..side {
                for i in 0..side {
                    if pupil.amp[[j, i]] == 0.0 {
                        continue;
                    }
                    let v = ph[[j, i]] as f64;
                    if i + r < side && pupil.amp[[j, i + r]] != 0.0 {
                        acc[ri].0 += (ph[[j, i + r]] as f64 - v).powi(2);
                        acc[ri].1 += 1.0;
                    }
                    if j + r < side && pupil.amp[[j + r, i]] != 0.0 {
                        acc[ri].0 += (ph[[j + r, i]] as f64 - v).powi(2);
                        acc[ri].1 += 1.0;
                    }
                }
            }
        }
    }
    for (ri, &r) in rs.iter().enumerate() {
        let measured = acc[ri].0 / acc[ri].1;
        let ratio = measured / kolmogorov_structure(r as f64, r0);
        println!("structure function r = {r:2} px: measured / 6.88 (r/r0)^(5/3) = {ratio:.3}");
        assert!((ratio - 1.0).abs() < 0.15, "r {r}: ratio {ratio}");
    }
}

#[test]
fn frozen_flow_translates_the_screen() {
    let p = ScreenParams {
        n: 128,
        r0: 5.0,
        l0: 200.0,
        subharmonics: true,
        highpass: 0.0,
    };
    let mut s = PhaseScreen::from_seed(p, 9);
    let mut a = Array2::<f32>::zeros((20, 20));
    let mut b = Array2::<f32>::zeros((20, 20));
    s.sample_into(0.0, 0.0, 1.0, &mut a);
    s.advance(3.0, 2.0);
    s.sample_into(-3.0, -2.0, 1.0, &mut b);
    let err = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max);
    assert!(err < 1e-3, "{err}");
    // Thousands of frames: bounded offset, finite phase, no exact repeat
    // after one grid period.
    let start = s.at(5.0, 5.0);
    for _ in 0..5000 {
        s.advance(2.0, 1.3);
    }
    assert!(s.at(5.0, 5.0).is_finite());
    let mut t = s.clone();
    let v = t.at(5.0, 5.0);
    t.advance(128.0, 0.0);
    assert!(
        (t.at(5.0, 5.0) - v).abs() > 1e-6,
        "subharmonics break periodicity"
    );
    assert!(start.is_finite());
}

#[test]
fn marechal_strehl_follows_exp_minus_variance() {
    let pupil = Pupil::new(256, 6.3, 0.0);
    let side = pupil.side();
    let d = pupil.diameter;
    let mut eng = PsfEngine::new(pupil.clone());
    let peak = pupil.peak_fraction();
    let mut img = Array2::<f32>::zeros((256, 256));
    let mut ph = Array2::<f32>::zeros((side, side));
    let star = Point::new(128.0, 128.0);
    for d_over_r0 in [1.0, 2.0, 3.0] {
        let p = ScreenParams {
            n: 256,
            r0: d / d_over_r0,
            l0: 10.0 * d,
            subharmonics: true,
            highpass: 0.0,
        };
        let (mut s_sum, mut m_sum, mut var_sum) = (0.0, 0.0, 0.0);
        let k = 30;
        for r in 0..k {
            let s = PhaseScreen::from_seed(p, 40 + r);
            s.sample_into(100.0, 100.0, 1.0, &mut ph);
            remove_tilt(&pupil, &mut ph, 1.0);
            let (mut v2, mut cnt) = (0.0, 0.0);
            for (a, v) in pupil.amp.iter().zip(ph.iter()) {
                if *a != 0.0 {
                    v2 += (*v as f64).powi(2);
                    cnt += 1.0;
                }
            }
            let var = v2 / cnt;
            eng.intensity(ph.view(), star, 1.0, &mut img);
            s_sum += img[[128, 128]] as f64 / peak;
            m_sum += (-var).exp();
            var_sum += var;
        }
        let (strehl, marechal, var) = (s_sum / k as f64, m_sum / k as f64, var_sum / k as f64);
        println!(
            "D/r0 {d_over_r0}: σ² {var:.3} rad², on-axis {strehl:.4}, exp(−σ²) {marechal:.4}, ratio {:.3}",
            strehl / marechal
        );
        assert!(var < 1.0);
        assert!((strehl / marechal - 1.0).abs() < 0.10);
    }
}

fn quiet_scene() -> Scene {
    let mut s = Scene::preset("single").unwrap();
    s.turbulence.d_over_r0_ao = Some(1e-6);
    s.detector.read_noise = 0.0;
    s.detector.bias = 0.0;
    s.detector.hot_pixels = 0;
    s.detector.saturation = 1e12;
    s
}

fn centroid(img: &Array2<f32>, c: Point, half: i64) -> Point {
    let (mut sx, mut sy, mut s) = (0.0, 0.0, 0.0);
    let (cx, cy) = (c.x.round() as i64, c.y.round() as i64);
    for y in cy - half..=cy + half {
        for x in cx - half..=cx + half {
            let v = img[[y as usize, x as usize]] as f64;
            sx += v * x as f64;
            sy += v * y as f64;
            s += v;
        }
    }
    Point::new(sx / s, sy / s)
}

#[test]
fn sub_pixel_star_lands_at_its_position() {
    for pos in [Point::new(140.37, 121.81), Point::new(90.5, 160.25)] {
        let mut s = quiet_scene();
        s.star.position = pos;
        let mut sim = Simulator::new(s, 3).unwrap();
        let f = sim.step();
        let c = centroid(&f.image, pos, 40);
        println!(
            "star at {pos:?}: centroid {c:?}, error {:.4} px",
            c.dist(pos)
        );
        assert!(c.dist(pos) < 0.02);
        let total: f64 = f.fields[0].field.iter().map(|e| e.norm_sqr() as f64).sum();
        assert!((total / f.fields[0].flux - 1.0).abs() < 1e-4);
    }
}

fn frames(scene: &Scene, seed: u64, k: usize, refs: bool) -> Vec<Frame> {
    let mut sim = Simulator::new(scene.clone(), seed).unwrap();
    sim.set_refs(refs);
    (0..k).map(|_| sim.step()).collect()
}

#[test]
fn same_seed_gives_bit_identical_frames() {
    let scene = Scene::preset("binary").unwrap();
    let a = frames(&scene, 42, 4, true);
    let b = frames(&scene, 42, 4, true);
    let c = frames(&scene, 43, 4, true);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.image, y.image);
        assert_eq!(x.fields, y.fields);
        assert_eq!(x.meta, y.meta);
    }
    assert_ne!(a[0].image, c[0].image);
    assert_eq!(a[0].fields.len(), 2);
    assert_eq!(a[0].meta.seed, Some(42));
    assert_eq!(a[3].meta.index, 3);
    assert!((a[3].meta.t - 0.15).abs() < 1e-12);
    assert_eq!(
        a[3].meta.date_obs.as_deref(),
        Some("2026-01-01T00:00:00.150")
    );
    // The turbulence evolves frame to frame.
    assert_ne!(a[0].fields[0].field, a[1].fields[0].field);
}

#[test]
fn reference_spots_are_static_and_move_with_the_stage() {
    let mut s = quiet_scene();
    s.star.flux = 0.0;
    // Spots far apart, so a wide centroid window sees only one.
    s.references.circumradius = 60.0;
    s.references.grid = 128;
    s.fiber_start = Point::new(128.0, 128.0);
    let mut sim = Simulator::new(s, 5).unwrap();
    sim.set_refs(true);
    let f0 = sim.step();
    let f1 = sim.step();
    assert_eq!(f0.image, f1.image, "still stage: identical reference spots");
    let before = sim.reference_positions();
    let shift = Point::new(3.3, -2.15);
    let p = sim.stage().position() + shift;
    sim.set_stage_position(p);
    let after = sim.reference_positions();
    let f2 = sim.step();
    assert_eq!(f2.meta.fiber, Some(p));
    for (b, a) in before.iter().zip(&after) {
        assert!((*a - *b).dist(shift) < 1e-9);
        let (cb, ca) = (centroid(&f1.image, *b, 40), centroid(&f2.image, *a, 40));
        let moved = ca - cb;
        println!("spot {b:?}: centroid moved {moved:?}");
        // Windowed centroids of aberrated spots carry a small truncation
        // bias; the integer-shift check below is exact.
        assert!(moved.dist(shift) < 0.05, "{moved:?}");
        let core = centroid(&f1.image, *b, 13);
        assert!(
            core.dist(*b) < 0.05,
            "spot centroid on its fiber: {core:?} vs {b:?}"
        );
    }
    // An integer move translates the spots exactly.
    let p3 = sim.stage().position() + Point::new(3.0, -2.0);
    sim.set_stage_position(p3);
    let f3 = sim.step();
    for y in 20..236 {
        for x in 20..236 {
            assert_eq!(f3.image[[y, x]], f2.image[[y + 2, x - 3]], "({x}, {y})");
        }
    }
    // Lit spots add up to three times the spot flux; off, nothing.
    let total: f64 = f2.image.iter().map(|&v| v as f64).sum();
    assert!(
        (total / (3.0 * sim.scene().references.flux) - 1.0).abs() < 0.01,
        "{total}"
    );
    sim.set_refs(false);
    assert!(sim.step().image.iter().all(|&v| v == 0.0));
}

#[test]
fn stage_motion_carries_the_asterism() {
    let mut sim = Simulator::new(Scene::preset("single").unwrap(), 1).unwrap();
    let start = sim.stage().position();
    sim.stage_mut().set_velocity(Point::new(20.0, 0.0));
    for _ in 0..10 {
        sim.step();
    }
    let moved = sim.stage().position() - start;
    assert!((moved.x - 10.0).abs() < 1e-9 && moved.y.abs() < 1e-12);
    let centre = sim
        .reference_positions()
        .iter()
        .fold(Point::default(), |a, &p| a + p * (1.0 / 3.0));
    assert!(centre.dist(sim.stage().position()) < 1e-9);
}

#[test]
fn fig1_numbers_in_range() {
    let r = ao_experiment(&AoSetup::default(), 11.0, DEFAULT_D_OVER_R0_AO, 60, 2024);
    println!("{}", serde_json::to_string_pretty(&r).unwrap());
    assert!(
        r.off.on_axis_mean > 0.005 && r.off.on_axis_mean < 0.04,
        "{:?}",
        r.off
    );
    assert!((r.on.on_axis_mean - 0.5).abs() < 0.1, "{:?}", r.on);
    assert!(r.off.image_max_mean > r.off.on_axis_mean);
    let v = serde_json::to_value(&r).unwrap();
    for k in [
        "on_axis_mean",
        "on_axis_std",
        "image_max_mean",
        "mean_psf_peak",
    ] {
        assert!(v["off"][k].is_f64() && v["on"][k].is_f64(), "{k}");
    }
    assert_eq!(v["d_over_r0"], 11.0);
}

#[test]
fn presets_round_trip_through_toml() {
    for name in ["single", "binary", "crossing"] {
        let s = Scene::preset(name).unwrap();
        s.validate().unwrap();
        let text = s.to_toml_string().unwrap();
        let back = Scene::from_toml_str(&text).unwrap();
        assert_eq!(back, s, "{name}");
        assert_eq!(smfcouple::io::scene::load(name).unwrap(), s);
    }
    assert!(Scene::preset("nope").is_none());
    // The crossing preset points a vertex at the star.
    let c = Scene::preset("crossing").unwrap();
    let sim = Simulator::new(c.clone(), 1).unwrap();
    let star = c.star.position;
    let fiber = c.fiber_start;
    let on_path = sim.reference_positions().iter().any(|p| {
        let (d, v) = (star - fiber, *p - fiber);
        let t = (v.x * d.x + v.y * d.y) / (d.x * d.x + d.y * d.y);
        t > 0.0 && t < 1.0 && (fiber + d * t).dist(*p) < 1.0
    });
    assert!(on_path);
}

#[test]
fn scene_errors_name_the_key_or_field() {
    let e = Scene::from_toml_str("sizee = 256").unwrap_err();
    assert!(e.to_string().contains("sizee"), "{e}");
    let e = Scene::from_toml_str("[detector]\nread_noize = 3.0").unwrap_err();
    assert!(e.to_string().contains("read_noize"), "{e}");
    let e = Scene::from_toml_str("size = 100").unwrap_err();
    assert!(
        matches!(&e, SceneError::Invalid { field, .. } if field == "size"),
        "{e}"
    );
    assert!(e.to_string().contains("size") && e.to_string().contains("power of two"));
    let e = Scene::from_toml_str("[detector]\nread_noise = -1.0").unwrap_err();
    assert!(e.to_string().contains("detector.read_noise"), "{e}");
    let e = Scene::from_toml_str("frame_period = \"fast\"").unwrap_err();
    assert!(e.to_string().contains("frame_period"), "{e}");
    let e = smfcouple::io::scene::load("no/such/scene.toml").unwrap_err();
    assert!(e.to_string().contains("no/such/scene.toml"), "{e}");
    // A partial file takes the defaults.
    let s = Scene::from_toml_str("[star]\nflux = 5.0e5\n").unwrap();
    assert_eq!(s.star.flux, 5.0e5);
    assert_eq!(s.size, 256);
}

#[test]
fn fits_keys_describe_the_scene() {
    let keys = Scene::preset("binary").unwrap().fits_keys();
    let names: Vec<&str> = keys.iter().map(|k| k.0.as_str()).collect();
    for k in [
        "SCENE", "DOVERR0", "DOVERR0A", "COMPSEP", "RDNOISE", "FIBX0",
    ] {
        assert!(names.contains(&k), "{k}");
    }
    assert!(names.iter().all(|k| k.len() <= 8));
}

#[test]
fn fourier_filter_ao_corrects_inside_the_control_radius() {
    let p = ScreenParams {
        n: 64,
        r0: 4.0,
        l0: 64.0,
        subharmonics: true,
        highpass: 8.0 / 64.0,
    };
    let expect = discrete_psd_variance(&p);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut s, mut cnt) = (0.0, 0.0);
    for _ in 0..300 {
        let (a, b) = fft_screen_pair(&p, &mut rng);
        s += a.iter().chain(b.iter()).map(|v| v * v).sum::<f64>();
        cnt += (a.len() + b.len()) as f64;
    }
    let ratio = s / cnt / expect;
    println!("filtered screen variance ratio {ratio:.4}");
    assert!((ratio - 1.0).abs() < 0.03);

    // In the simulator: far better peaks than AO off (fitting error
    // 0.23 (D/(N_act r0))^(5/3) ≈ 0.09 rad² for 20 actuators at D/r0 = 11).
    let peak_of = |scene: Scene| {
        let mut sim = Simulator::new(scene, 8).unwrap();
        let peak = Pupil::new(256, 6.3, 0.0).peak_fraction() * sim.scene().star.flux;
        (0..8)
            .map(|_| sim.step().image.iter().cloned().fold(0.0f32, f32::max) as f64 / peak)
            .sum::<f64>()
            / 8.0
    };
    let mut off = quiet_scene();
    off.turbulence.d_over_r0_ao = None;
    let mut fourier = off.clone();
    fourier.turbulence.fourier_actuators = Some(20.0);
    let (p_off, p_ao) = (peak_of(off), peak_of(fourier));
    println!("image max / DL peak: AO off {p_off:.3}, Fourier AO (20 actuators) {p_ao:.3}");
    assert!(p_ao > 0.3 && p_ao > 4.0 * p_off);
}

#[test]
fn a_star_off_the_detector_is_not_rendered() {
    let mut s = quiet_scene();
    s.star.position = Point::new(-20.0, 100.0);
    s.drift = Point::new(400.0, 0.0); // 20 px per frame: on chip next frame
    let mut sim = Simulator::new(s, 1).unwrap();
    let f = sim.step();
    assert!(f.image.iter().all(|&v| v == 0.0));
    assert_eq!(f.fields[0].position, Point::new(-20.0, 100.0));
    let f = sim.step();
    assert!((f.image[[100, 0]] as f64) > 0.0);
    assert_eq!(sim.star_positions()[0], Point::new(20.0, 100.0));
}

/// Correlation of two phase maps after removing their means.
fn phase_corr(a: &Array2<f32>, b: &Array2<f32>) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.sum() as f64 / n, b.sum() as f64 / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (x, y) = (*x as f64 - ma, *y as f64 - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    sab / (saa * sbb).sqrt()
}

#[test]
fn boiling_decorrelates_the_turbulence_slowly() {
    let pupil = Pupil::new(256, 6.3, 0.0);
    let detilt = |p: &Array2<f32>| {
        let mut q = p.clone();
        remove_tilt(&pupil, &mut q, 1.0);
        q
    };
    let (mut lag1, mut lag60) = (0.0, 0.0);
    let seeds = 8;
    for seed in 0..seeds {
        let mut s = Scene::preset("single").unwrap();
        s.turbulence.wind = Point::new(0.0, 0.0);
        let mut frozen = Simulator::new(s.clone(), seed).unwrap();
        s.turbulence.boiling_time = Some(0.25); // 5 frames
        let mut boil = Simulator::new(s, seed).unwrap();
        let first = detilt(boil.current_phase());
        let f0 = frozen.current_phase().clone();
        boil.advance();
        frozen.advance();
        lag1 += phase_corr(&first, &detilt(boil.current_phase()));
        for _ in 0..59 {
            boil.advance();
            frozen.advance();
        }
        lag60 += phase_corr(&first, &detilt(boil.current_phase()));
        // Without wind or boiling the screen never changes.
        assert_eq!(frozen.current_phase(), &f0);
    }
    let (lag1, lag60) = (lag1 / seeds as f64, lag60 / seeds as f64);
    println!("boiling (τ = 5 frames): mean correlation lag 1 {lag1:.3}, lag 60 {lag60:.3}");
    assert!(lag1 > 0.9, "{lag1}");
    assert!(lag60.abs() < 0.25, "{lag60}");
}
