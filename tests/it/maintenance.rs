//! Holding the star over a long observation: the sky's rotation, the
//! offset between the camera's centroid and the coupling optimum, the
//! receiver, and the pointing maintenance (scan, dither) that finds the
//! offset from the receiver's readings.

use smfcouple::core::acquire::State;
use smfcouple::core::acquire::{AcquireConfig, Command};
use smfcouple::core::closed_loop::{ClosedLoop, Script};
use smfcouple::core::frame::Point;
use smfcouple::core::maintain::Modes;
use smfcouple::core::replay::ReplayLoop;
use smfcouple::core::sim::rotation::{SIDEREAL_DEG_PER_S, SkyRotation};
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::sim::simulator::Simulator;
use smfcouple::core::telemetry::{Summary, TelemetryRow, summarize};
use smfcouple::io::fits::{FitsError, WriteOptions, read_frames, write_frame};

const SCAN: Modes = Modes {
    scan: true,
    dither: false,
};
const DITHER: Modes = Modes {
    scan: false,
    dither: true,
};

fn long(name: &str) -> Scene {
    Scene::preset(name).expect("a preset")
}

fn run(scene: Scene, modes: Modes, seconds: f64) -> (Summary, Vec<TelemetryRow>) {
    let mut cfg = AcquireConfig::default();
    cfg.maintain.modes = modes;
    let frames = (seconds / scene.frame_period).round() as usize;
    let mut cl = ClosedLoop::new(scene, 1, cfg, Script::default()).expect("a closed loop");
    let rows = cl.run(frames);
    (summarize(&rows, 0), rows)
}

/// The mean of `f` over the rows from `t0` seconds on.
fn mean_from(rows: &[TelemetryRow], t0: f64, f: impl Fn(&TelemetryRow) -> f64) -> f64 {
    let v: Vec<f64> = rows
        .iter()
        .filter(|r| r.t >= t0)
        .map(f)
        .filter(|v| v.is_finite())
        .collect();
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn the_sky_turns_at_the_parallactic_rate_and_the_fibers_stay() {
    let scene = long("long-binary");
    let rot = scene.sky_rotation.clone().expect("rotation");
    let mut sim = Simulator::new(scene.clone(), 1).expect("sim");
    let refs0 = sim.reference_positions();
    let first = sim.step();
    // An hour later (frames skipped: `advance` moves time without
    // rendering).
    for _ in 1..72_000 {
        sim.advance();
    }
    let last = sim.step();
    let angle = last.meta.rotation.expect("ROTANG");
    // 28.3°/h at transit, less either side of it: 27.5–28.3° over the hour
    // centred on transit; the exact value is the parallactic angle's change.
    let site = rot.site.clone().expect("site");
    let t = last.meta.t;
    let q = |t: f64| site.parallactic_at(site.hour_angle * 15.0 + SIDEREAL_DEG_PER_S * t);
    assert!((angle - (q(t) - q(0.0))).abs() < 1e-9, "{angle}");
    assert!(
        (27.5..28.3).contains(&angle),
        "rotation over the hour {angle}°"
    );
    assert_eq!(last.meta.parallactic, Some(q(t)));
    assert_eq!(first.meta.rotation, Some(0.0));
    // The target turned about the centre; the companion's angle with it.
    let star0 = scene.star.position;
    let [target, companion] = [last.fields[0].position, last.fields[1].position];
    let expected = rot.turn(star0, angle);
    assert!(target.dist(expected) < 1e-9, "{target:?} vs {expected:?}");
    let d = companion - target;
    let pa = d.y.atan2(d.x).to_degrees();
    let c = scene.companion.as_ref().expect("companion");
    assert!((pa - (c.position_angle + angle)).abs() < 1e-9, "{pa}");
    assert!((d.norm() - c.separation).abs() < 1e-9);
    // The reference fibers (and so the science fiber) did not turn.
    assert_eq!(sim.reference_positions(), refs0);
    // A fixed rate and a derotator's residual.
    let fixed = SkyRotation {
        site: None,
        rate: 0.01,
        residual: 0.02,
        ..rot
    };
    assert!((fixed.angle(3600.0) - 0.72).abs() < 1e-12);
}

#[test]
fn angles_offsets_and_readings_survive_a_fits_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut scene = long("long");
    if let Some(r) = scene.receiver.as_mut() {
        r.rate = 50.0; // 2.5 readings a frame
    }
    let mut sim = Simulator::new(scene, 4).expect("sim");
    for _ in 0..100 {
        sim.advance();
    }
    let frame = sim.step();
    // The frames skipped (advanced without rendering) left no burst of
    // empty readings: the 50 ms frame holds the 20 ms readings that end in
    // it, the first one started with the frame.
    let n = frame.meta.receiver.len();
    assert!((2..=3).contains(&n), "{n} readings");
    assert!(
        frame
            .meta
            .receiver
            .iter()
            .all(|r| r.exposure <= 0.02 + 1e-9)
    );
    assert!(frame.fields[0].offset.x > 1.8);
    let path = dir.path().join("f.fits");
    write_frame(&path, &frame, &WriteOptions::default()).expect("written");
    let back = read_frames(&path).expect("read back");
    let b = &back[0];
    assert_eq!(b.meta.rotation, frame.meta.rotation);
    assert_eq!(b.meta.parallactic, frame.meta.parallactic);
    assert_eq!(b.meta.receiver, frame.meta.receiver);
    assert_eq!(b.fields[0].offset, frame.fields[0].offset);

    // A header that promises a reading it does not have.
    let text = std::fs::read(&path).expect("bytes");
    let card = |k: &str| {
        let needle = format!("{k:<8}=");
        text.windows(needle.len())
            .position(|w| w == needle.as_bytes())
            .expect("card")
    };
    let mut bad = text.clone();
    let at = card("RECT1");
    bad[at..at + 5].copy_from_slice(b"XECT1");
    let p2 = dir.path().join("bad.fits");
    std::fs::write(&p2, &bad).expect("write");
    match read_frames(&p2) {
        Err(FitsError::BadKey { key, expected, .. }) => {
            assert_eq!(key, "RECT1");
            assert!(
                expected.starts_with("a finite number, since RECN = "),
                "{expected}"
            );
        }
        other => panic!("expected a RECT1 error, got {other:?}"),
    }
}

#[test]
fn the_static_offset_caps_the_camera_alone_near_0_84() {
    let _cores = crate::common::two_cores();
    // The same run with and without the 0.3 λ/D offset (no drift): the
    // ratio of mean R is exp(−4(d/MFD)²) = 0.838 at d = 1.89 px, MFD 9 px.
    let mut with = long("long");
    with.science_offset = Some(smfcouple::core::sim::scene::ScienceOffset {
        ncpa: Point::new(0.3, 0.0),
        drift: Point::default(),
    });
    let mut without = with.clone();
    without.science_offset = None;
    let (a, _) = run(with, Modes::default(), 120.0);
    let (b, _) = run(without, Modes::default(), 120.0);
    let ratio = a.r_mean_after_lock / b.r_mean_after_lock;
    assert!(
        (ratio - 0.838).abs() < 0.03,
        "R {:.3} / {:.3} = {ratio:.3}",
        a.r_mean_after_lock,
        b.r_mean_after_lock
    );
    assert!(b.r_mean_after_lock > 0.95, "{}", b.r_mean_after_lock);
    assert_eq!(a.lock_lost, 0);
}

#[test]
fn scan_and_dither_find_the_offset_and_keep_the_lock() {
    let _cores = crate::common::two_cores();
    // Three minutes of the hour's scene; the optimum is the 0.3 λ/D
    // (1.89 px) offset along +x, plus the centroid's own small bias.
    let ncpa = Point::new(0.3 * 6.3, 0.0);
    for (modes, found_by) in [(SCAN, 60.0), (DITHER, 90.0)] {
        let (s, rows) = run(long("long"), modes, 180.0);
        let name = modes.name();
        let last = rows.last().expect("rows");
        let off = Point::new(last.offset_x, last.offset_y);
        assert!(off.dist(ncpa) < 0.6, "{name}: offset {off:?}");
        let r = mean_from(&rows, found_by, |r| r.r);
        assert!(r > 0.95, "{name}: mean R after {found_by} s {r:.3}");
        assert!(
            s.r_min_after_lock > 0.5,
            "{name}: least R (10-frame) {}",
            s.r_min_after_lock
        );
        assert_eq!(s.lock_lost, 0, "{name}");
        assert_eq!(s.final_state, Some(State::Holding));
    }
    // The camera alone stays below (three more minutes: with the slow
    // physics; `the_static_offset_caps_the_camera_alone_near_0_84` holds
    // the same figure on a shorter run).
    if crate::common::slow() {
        let (_, rows) = run(long("long"), Modes::default(), 180.0);
        let r = mean_from(&rows, 60.0, |r| r.r);
        assert!(r < 0.88, "camera: {r:.3}");
    }
}

#[test]
fn with_a_receiver_at_snr_10_both_modes_still_reach_0_9() {
    crate::slow_test!();
    let _cores = crate::common::two_cores();
    for modes in [SCAN, DITHER] {
        let mut scene = long("long");
        if let Some(rc) = scene.receiver.as_mut() {
            rc.snr = Some(10.0);
            rc.read_noise = 3.0;
        }
        let (s, rows) = run(scene, modes, 240.0);
        // The readings are as noisy as asked: about 100 e- at η = 0.5.
        let counts: Vec<f64> = rows
            .iter()
            .map(|r| r.receiver)
            .filter(|v| v.is_finite())
            .collect();
        let mean = counts.iter().sum::<f64>() / counts.len() as f64;
        assert!(
            (60.0..200.0).contains(&mean),
            "{}: mean reading {mean}",
            modes.name()
        );
        let r = mean_from(&rows, 120.0, |r| r.r);
        assert!(r >= 0.9, "{}: mean R after 120 s {r:.3}", modes.name());
        assert_eq!(s.lock_lost, 0, "{}", modes.name());
    }
}

#[test]
fn a_binary_turns_and_its_contamination_is_recorded() {
    let _cores = crate::common::two_cores();
    let (s, rows) = run(long("long-binary"), DITHER, 120.0);
    // Equal fluxes 5 MFD apart: the paper model's Fig. 7 gives 3e-4; a
    // frame's value scatters about it.
    let c = s.contamination_mean;
    assert!((1e-5..3e-3).contains(&c), "contamination {c:e}");
    assert!(rows.iter().any(|r| r.contamination.is_finite()));
    // The companion's light is in the injected flux.
    let r = rows.last().expect("rows");
    assert!(
        r.injected > r.eta * 1e6,
        "{} vs {}",
        r.injected,
        r.eta * 1e6
    );
    assert!(r.rotation > 0.5 && r.rotation < 1.5, "{}", r.rotation);
}

#[test]
fn the_replay_computes_the_injected_flux_from_the_recorded_fields() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = long("long");
    let mut cl =
        ClosedLoop::new(scene, 2, AcquireConfig::default(), Script::default()).expect("loop");
    let mut live = Vec::new();
    for k in 0..90 {
        let (frame, row) = cl.step();
        let p = dir.path().join(format!("f{k:03}.fits"));
        write_frame(&p, &frame, &WriteOptions::default()).expect("write");
        live.push(row);
    }
    let mut rp = ReplayLoop::new(AcquireConfig::default(), Script::default()).expect("replay");
    for (k, row) in live.iter().enumerate() {
        let frames = read_frames(dir.path().join(format!("f{k:03}.fits"))).expect("read");
        let got = rp.step(&frames[0]);
        if row.injected.is_finite() {
            assert!(
                (got.injected / row.injected - 1.0).abs() < 1e-6,
                "frame {k}: {} vs {}",
                got.injected,
                row.injected
            );
        }
        assert_eq!(got.receiver.to_bits(), row.receiver.to_bits(), "frame {k}");
    }
    assert!(live.last().is_some_and(|r| r.injected.is_finite()));
}

#[test]
fn bad_settings_are_refused_by_name() {
    let bad = [
        (
            "[sky_rotation]\nresidual = 2.0\n",
            "scene field `sky_rotation.residual`: expected the fraction a derotator leaves, 0 to 1, got 2",
        ),
        (
            "[sky_rotation.site]\nlatitude = 95.0\n",
            "scene field `sky_rotation.site.latitude`: expected a value from −89.9 to 89.9, got 95",
        ),
        (
            "[receiver]\nrate = 0.0\n",
            "scene field `receiver.rate`: expected readings per second, above 0 and at most 1e5, got 0",
        ),
        (
            "[science_offset]\nncpa = { x = nan, y = 0.0 }\n",
            "scene field `science_offset.ncpa`: must be finite",
        ),
    ];
    for (text, want) in bad {
        let err = Scene::from_toml_str(text).expect_err(text).to_string();
        assert_eq!(err, want);
    }
    let mut cfg = AcquireConfig::default();
    cfg.maintain.scan.settle = 5.0;
    let err = smfcouple::core::acquire::Acquisition::new(cfg).expect_err("settle");
    assert_eq!(
        err.to_string(),
        "acquisition setting 'maintain.scan.settle' is 5: a time in seconds, 0 or more and shorter than the dwell"
    );
    assert_eq!(
        "wobble".parse::<Modes>(),
        Err("bad maintenance 'wobble': expected camera, scan, dither or scan+dither".into())
    );
    let err = Scene::from_toml_str("frame_period = 1.0\n[receiver]\nrate = 5000.0\n")
        .expect_err("too many readings")
        .to_string();
    assert_eq!(
        err,
        "scene field `receiver.rate`: 5000 readings a second give 5000 a frame of 1 s; at most 999"
    );
    let mut wide = AcquireConfig::default();
    wide.maintain.scan.radius = 1.5;
    let err = smfcouple::core::acquire::Acquisition::new(wide).expect_err("radius");
    assert_eq!(
        err.to_string(),
        "acquisition setting 'maintain.scan.radius' is 1.5: a radius under 1.2 × lock_radius (its steps must keep the lock)"
    );
    let err = smfcouple::commands::headless::build(&smfcouple::commands::headless::Args {
        maintenance: DITHER,
        ..Default::default()
    })
    .err()
    .expect("no receiver")
    .to_string();
    assert_eq!(
        err,
        "--maintenance dither steers by the receiver's readings, and scene single has none: add a [receiver] to it or give --receiver-snr"
    );
    // A scan asked for before the loop holds is refused, not queued.
    let mut acq = smfcouple::core::acquire::Acquisition::new(AcquireConfig {
        maintain: smfcouple::core::maintain::MaintainConfig {
            modes: SCAN,
            ..Default::default()
        },
        ..AcquireConfig::default()
    })
    .expect("acq");
    let fx = acq.command(Command::Scan);
    assert!(
        format!("{fx:?}").contains("a scan needs the loop holding"),
        "{fx:?}"
    );
}

#[test]
fn the_safety_rules_hold_while_scanning() {
    // A scan under way when the stage link drops: no motion is commanded,
    // the scan stops (the offset stays), and the loop resumes on the link's
    // return; no commanded speed ever exceeds the stage's limit.
    let scene = long("long");
    let vmax = scene.stage.max_speed;
    let mut cfg = AcquireConfig::default();
    cfg.maintain.modes = SCAN;
    let mut cl = ClosedLoop::new(scene, 1, cfg, Script::default()).expect("loop");
    let mut rows = cl.run(200);
    let m = &cl.acq.snapshot().maintenance;
    assert!(m.activity.starts_with("scan "), "{}", m.activity);
    let fx = cl.command(Command::StageLinkDown("test".into()));
    assert!(
        fx.iter()
            .all(|e| !matches!(e, smfcouple::core::acquire::Effect::SetVelocity(_)))
    );
    for _ in 0..5 {
        let (_, row) = cl.step();
        assert!(
            cl.last_effects
                .iter()
                .all(|e| !matches!(e, smfcouple::core::acquire::Effect::SetVelocity(_))),
            "frame {}",
            row.frame
        );
        assert_eq!(row.state, State::Safe);
        rows.push(row);
    }
    assert_eq!(cl.acq.snapshot().maintenance.activity, "idle");
    cl.command(Command::StageLinkUp);
    rows.extend(cl.run(400));
    assert_eq!(rows.last().map(|r| r.state), Some(State::Holding));
    for r in &rows {
        assert!(
            r.vx.hypot(r.vy) <= vmax * (1.0 + 1e-9),
            "frame {}: {} {}",
            r.frame,
            r.vx,
            r.vy
        );
    }
}
