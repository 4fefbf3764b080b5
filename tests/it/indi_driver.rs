//! The simulator's INDI driver (`smfcouple-indi`): its core driven with
//! explicit times, and the binary under a real indiserver, reached with
//! `indi_getprop`/`indi_setprop` and a raw TCP client.

use crate::common::indiserver;

use indiserver::{IndiServer, indi_tool};
use smfcouple::core::frame::Frame;
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::sim::simulator::Simulator;
use smfcouple::io::fits::{FitsReader, HeaderKey, KeyValue, ReadOptions};
use smfcouple::io::indi::xml::{self, Kind, Member, Message, PropState, Value, Vector};
use smfcouple::runtime::indi_driver::{CAMERA, Driver, STAGE, Settings, serve};
use std::io::Write;
use std::net::TcpStream;
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

// ---------------------------------------------------------------- helpers

fn new_msg(kind: Kind, device: &str, name: &str, members: Vec<Member>) -> Message {
    Message::New(Vector::new(kind, device, name, members))
}

fn numbers(device: &str, name: &str, vals: &[(&str, f64)]) -> Message {
    new_msg(
        Kind::Number,
        device,
        name,
        vals.iter()
            .map(|(n, v)| Member::new(n, Value::number(*v)))
            .collect(),
    )
}

fn switch(device: &str, name: &str, member: &str) -> Message {
    new_msg(
        Kind::Switch,
        device,
        name,
        vec![Member::new(member, Value::Switch(true))],
    )
}

fn text(device: &str, name: &str, member: &str, value: &str) -> Message {
    new_msg(
        Kind::Text,
        device,
        name,
        vec![Member::new(member, Value::Text(value.into()))],
    )
}

/// The `set*Vector`s of `name` among `out`.
fn sets<'a>(out: &'a [Message], device: &str, name: &str) -> Vec<&'a Vector> {
    out.iter()
        .filter_map(|m| match m {
            Message::Set(v) if v.device == device && v.name == name => Some(v),
            _ => None,
        })
        .collect()
}

fn last_set<'a>(out: &'a [Message], device: &str, name: &str) -> &'a Vector {
    sets(out, device, name)
        .pop()
        .unwrap_or_else(|| panic!("no set of {device}.{name} in {out:#?}"))
}

fn blob_of(v: &Vector) -> Vec<u8> {
    match &v.member("CCD1").expect("member CCD1").value {
        Value::Blob { format, data } => {
            assert_eq!(format, ".fits");
            data.clone()
        }
        other => panic!("CCD1 is {other:?}"),
    }
}

/// A BLOB read back as the client reads it: the frame and its keys.
fn read_blob(bytes: Vec<u8>) -> (Frame, Vec<HeaderKey>) {
    let mut r = FitsReader::from_bytes("CCD1.fits", bytes, &ReadOptions::default())
        .expect("the BLOB is a FITS file");
    assert_eq!(r.len(), 1);
    let keys = r.frame_keys(0).expect("keys");
    (r.read_frame(0).expect("frame"), keys)
}

fn key<'a>(keys: &'a [HeaderKey], name: &str) -> &'a KeyValue {
    &keys
        .iter()
        .find(|k| k.name == name)
        .unwrap_or_else(|| panic!("no key {name} in {keys:?}"))
        .value
}

fn key_f64(keys: &[HeaderKey], name: &str) -> f64 {
    match key(keys, name) {
        KeyValue::F64(x) => *x,
        KeyValue::I64(x) => *x as f64,
        other => panic!("{name} is {other:?}"),
    }
}

/// A driver with both devices connected at t = 0.
fn connected() -> Driver {
    let mut d = Driver::new(0.0).expect("default driver");
    let out = d.handle(
        &Message::GetProperties {
            version: "1.7".into(),
            device: None,
            name: None,
        },
        0.0,
    );
    assert!(out.len() >= 19, "{} definitions", out.len());
    d.handle(&switch(CAMERA, "CONNECTION", "CONNECT"), 0.0);
    d.handle(&switch(STAGE, "CONNECTION", "CONNECT"), 0.0);
    d
}

fn stage_x(d: &Driver) -> f64 {
    d.plant.stage.position().x
}

// ------------------------------------------------------- the core, no clock

#[test]
fn exposure_ends_at_its_time_with_the_simulators_frame() {
    let mut d = connected();
    let out = d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.5)]),
        1.0,
    );
    let e = last_set(&out, CAMERA, "CCD_EXPOSURE");
    assert_eq!(e.state, PropState::Busy);
    assert_eq!(e.number("CCD_EXPOSURE_VALUE"), Some(0.5));
    // Not a moment early.
    let out = d.tick(1.499_999);
    assert!(sets(&out, CAMERA, "CCD1").is_empty());
    let out = d.tick(1.5);
    let blob = last_set(&out, CAMERA, "CCD1");
    let e = last_set(&out, CAMERA, "CCD_EXPOSURE");
    assert_eq!(
        (e.state, e.number("CCD_EXPOSURE_VALUE")),
        (PropState::Ok, Some(0.0))
    );
    let (frame, keys) = read_blob(blob_of(blob));
    // The frame `simulate --scene single --seed 1` writes first.
    let want = Simulator::new(Scene::preset("single").unwrap(), 1)
        .unwrap()
        .step();
    assert_eq!(frame.image.dim(), (256, 256));
    assert_eq!(frame.image, want.image);
    assert_eq!(frame.meta.index, 0);
    assert_eq!(frame.meta.fiber, want.meta.fiber);
    assert_eq!(frame.meta.refs_on, Some(false));
    assert_eq!(frame.meta.exptime, 0.5);
    assert_eq!(frame.fields.len(), 1);
    assert_eq!(frame.fields[0].field, want.fields[0].field);
    assert_eq!(key_f64(&keys, "FRPERIOD"), 0.05);
    assert_eq!(key(&keys, "IMAGETYP"), &KeyValue::Str("Light Frame".into()));
    // Later ticks send nothing more.
    assert!(sets(&d.tick(3.0), CAMERA, "CCD1").is_empty());
}

#[test]
fn the_frame_sees_the_fiber_where_the_stage_is_at_the_exposures_end() {
    let mut d = connected();
    d.handle(&numbers(STAGE, "STAGE_WATCHDOG", &[("TIMEOUT", 10.0)]), 0.0);
    d.handle(
        &numbers(STAGE, "STAGE_VELOCITY", &[("VX", 10.0), ("VY", -4.0)]),
        1.0,
    );
    d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.5)]),
        1.0,
    );
    // Noticed late (at 1.7): the frame is the one of 1.5.
    let out = d.tick(1.7);
    let (frame, _) = read_blob(blob_of(last_set(&out, CAMERA, "CCD1")));
    let f = frame.meta.fiber.unwrap();
    assert!(
        (f.x - 115.0).abs() < 1e-9 && (f.y - 138.0).abs() < 1e-9,
        "{f:?}"
    );
    // The position report after it, and the stage went on to 1.7.
    let p = last_set(&out, STAGE, "STAGE_POSITION");
    assert!((p.number("X").unwrap() - 117.0).abs() < 1e-9);
    assert!((stage_x(&d) - 117.0).abs() < 1e-9);
}

/// The mount's pointing as indiserver passes it on to a snooping driver.
fn pointing(device: &str, ra: f64, dec: f64) -> Message {
    Message::Set(Vector::new(
        Kind::Number,
        device,
        "EQUATORIAL_EOD_COORD",
        vec![
            Member::new("RA", Value::number(ra)),
            Member::new("DEC", Value::number(dec)),
        ],
    ))
}

#[test]
fn the_camera_follows_the_mount_it_is_told_to_snoop() {
    let mut d = connected();
    let star0 = d.plant.sim.star_positions()[0];
    // Another device's pointing moves nothing until the camera is told.
    d.handle(&pointing("Mount", 6.0, 10.0), 0.1);
    d.handle(&pointing("Mount", 6.0, 10.01), 0.2);
    assert_eq!(d.plant.sim.star_positions()[0], star0);
    let out = d.handle(
        &text(CAMERA, "ACTIVE_DEVICES", "ACTIVE_TELESCOPE", "Mount"),
        0.3,
    );
    // It asks indiserver for the mount's coordinates (snooping).
    assert!(
        out.iter().any(
            |m| matches!(m, Message::GetProperties { device: Some(dv), name: Some(n), .. }
            if dv == "Mount" && n == "EQUATORIAL_EOD_COORD")
        ),
        "{out:?}"
    );
    d.handle(&numbers(CAMERA, "SIM_MOUNT", &[("PLATE_SCALE", 0.5)]), 0.35);
    // The first pointing heard is the scene's sky; 3″ north and 1 s of RA
    // east later the stars are 6 px down and 15·cos 30°/0.5 = 25.98 px west.
    d.handle(&pointing("Mount", 6.0, 30.0), 0.4);
    assert_eq!(d.plant.sim.star_positions()[0], star0);
    d.handle(
        &pointing("Mount", 6.0 + 1.0 / 3600.0, 30.0 + 3.0 / 3600.0),
        0.5,
    );
    let moved = d.plant.sim.star_positions()[0] - star0;
    let east = 15.0 * (30.0f64 + 1.5 / 3600.0).to_radians().cos() / 0.5;
    assert!((moved.x - east).abs() < 1e-6, "{moved:?}");
    assert!((moved.y + 6.0).abs() < 1e-6, "{moved:?}");
    // And in the frames.
    d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.0)]),
        0.6,
    );
    let out = d.tick(0.61);
    let (f, _) = read_blob(blob_of(last_set(&out, CAMERA, "CCD1")));
    let p = f.fields[0].position;
    assert!(
        (p.x - star0.x - east).abs() < 1e-6 && (p.y - star0.y + 6.0).abs() < 1e-6,
        "{p:?}"
    );
    // Told to follow no mount, the sky goes back.
    d.handle(&text(CAMERA, "ACTIVE_DEVICES", "ACTIVE_TELESCOPE", ""), 0.7);
    assert_eq!(d.plant.sim.star_positions()[0], star0);
    let out = d.handle(&numbers(CAMERA, "SIM_MOUNT", &[("PLATE_SCALE", 0.0)]), 0.8);
    let v = last_set(&out, CAMERA, "SIM_MOUNT");
    assert_eq!(v.state, PropState::Alert);
    assert!(
        v.message.as_deref().unwrap_or("").contains("PLATE_SCALE 0"),
        "{v:?}"
    );
}

#[test]
fn frames_without_star_fields_and_with_16_bit_pixels() {
    let mut d = connected();
    let out = d.handle(
        &new_msg(
            Kind::Switch,
            CAMERA,
            "SIM_FRAMES",
            vec![
                Member::new("STAR_FIELDS", Value::Switch(false)),
                Member::new("U16_PIXELS", Value::Switch(true)),
            ],
        ),
        0.0,
    );
    assert_eq!(
        last_set(&out, CAMERA, "CCD_INFO").number("CCD_BITSPERPIXEL"),
        Some(16.0)
    );
    d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.0)]),
        0.1,
    );
    let out = d.tick(0.11);
    let bytes = blob_of(last_set(&out, CAMERA, "CCD1"));
    // 256×256 16-bit pixels and a header: FITS blocks of 2880 bytes.
    assert_eq!(bytes.len() % 2880, 0);
    assert!(
        bytes.len() < 256 * 256 * 2 + 6 * 2880,
        "{} bytes",
        bytes.len()
    );
    let text = String::from_utf8_lossy(&bytes[..2880]).into_owned();
    assert!(text.contains("BITPIX  =                   16"), "{text}");
    let (f, _) = read_blob(bytes);
    assert!(f.fields.is_empty());
    assert_eq!(f.image.dim(), (256, 256));
}

#[test]
fn abort_cancels_the_exposure() {
    let mut d = connected();
    d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 1.0)]),
        0.0,
    );
    let out = d.handle(&switch(CAMERA, "CCD_ABORT_EXPOSURE", "ABORT"), 0.5);
    assert_eq!(
        last_set(&out, CAMERA, "CCD_EXPOSURE").state,
        PropState::Idle
    );
    assert!(sets(&d.tick(5.0), CAMERA, "CCD1").is_empty());
    assert_eq!(d.plant.sim.frame_index(), 0, "no simulator step");
    // The next exposure is frame 0.
    d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.1)]),
        6.0,
    );
    let (f, _) = read_blob(blob_of(last_set(&d.tick(6.1), CAMERA, "CCD1")));
    assert_eq!(f.meta.index, 0);
}

#[test]
fn exposures_need_a_connection() {
    let mut d = Driver::new(0.0).unwrap();
    let out = d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.1)]),
        0.0,
    );
    let e = last_set(&out, CAMERA, "CCD_EXPOSURE");
    assert_eq!(e.state, PropState::Alert);
    assert!(e.message.as_deref().unwrap().contains("not connected"));
    assert!(sets(&d.tick(1.0), CAMERA, "CCD1").is_empty());
}

#[test]
fn window_bias_binning_and_compression() {
    let mut d = connected();
    let out = d.handle(
        &numbers(
            CAMERA,
            "CCD_FRAME",
            &[("X", 10.0), ("Y", 20.0), ("WIDTH", 64.0), ("HEIGHT", 48.0)],
        ),
        0.0,
    );
    assert_eq!(last_set(&out, CAMERA, "CCD_FRAME").state, PropState::Ok);
    d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.0)]),
        0.0,
    );
    let (f, keys) = read_blob(blob_of(last_set(&d.tick(0.01), CAMERA, "CCD1")));
    let full = Simulator::new(Scene::preset("single").unwrap(), 1)
        .unwrap()
        .step();
    assert_eq!(f.image.dim(), (48, 64));
    assert_eq!(
        f.image,
        full.image.slice(ndarray::s![20..68, 10..74]).to_owned()
    );
    assert_eq!(
        f.meta.fiber.unwrap(),
        full.meta.fiber.unwrap() - smfcouple::core::frame::Point::new(10.0, 20.0)
    );
    assert!(f.fields.is_empty());
    assert_eq!(
        (key_f64(&keys, "LTV1"), key_f64(&keys, "LTV2")),
        (-10.0, -20.0)
    );

    // A window off the detector is refused and the old one kept.
    let out = d.handle(&numbers(CAMERA, "CCD_FRAME", &[("X", 250.0)]), 0.1);
    let v = last_set(&out, CAMERA, "CCD_FRAME");
    assert_eq!(v.state, PropState::Alert);
    assert!(
        v.message.as_deref().unwrap().contains("does not fit"),
        "{v:?}"
    );
    assert_eq!(d.camera.window.unwrap().x0, 10);

    let out = d.handle(
        &numbers(CAMERA, "CCD_BINNING", &[("HOR_BIN", 2.0), ("VER_BIN", 2.0)]),
        0.1,
    );
    let v = last_set(&out, CAMERA, "CCD_BINNING");
    assert_eq!(
        (v.state, v.number("HOR_BIN")),
        (PropState::Alert, Some(1.0))
    );
    assert!(v.message.as_deref().unwrap().contains("2×2"));
    // Compression refused under either name libindi has used for it.
    for name in ["INDI_ENABLED", "CCD_COMPRESS"] {
        let out = d.handle(&switch(CAMERA, "CCD_COMPRESSION", name), 0.1);
        let v = last_set(&out, CAMERA, "CCD_COMPRESSION");
        assert_eq!(
            (v.state, v.switch("INDI_DISABLED")),
            (PropState::Alert, Some(true)),
            "{name}"
        );
    }
    let out = d.handle(&switch(CAMERA, "CCD_COMPRESSION", "CCD_RAW"), 0.1);
    let v = last_set(&out, CAMERA, "CCD_COMPRESSION");
    assert_eq!(v.state, PropState::Ok);

    // Bias, whole frame: no light, the detector's bias and read noise
    // (cut at 4.3σ) and its hot pixels only.
    d.handle(
        &numbers(
            CAMERA,
            "CCD_FRAME",
            &[("X", 0.0), ("Y", 0.0), ("WIDTH", 256.0), ("HEIGHT", 256.0)],
        ),
        0.2,
    );
    d.handle(&switch(CAMERA, "CCD_FRAME_TYPE", "FRAME_BIAS"), 0.2);
    d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.0)]),
        0.2,
    );
    let (b, keys) = read_blob(blob_of(last_set(&d.tick(0.2), CAMERA, "CCD1")));
    let det = &d.plant.sim.detector().params;
    let above = |img: &ndarray::Array2<f32>| {
        img.iter()
            .filter(|v| **v as f64 > det.bias + 6.0 * det.read_noise)
            .count()
    };
    assert_eq!(b.image.dim(), (256, 256));
    assert!(
        above(&b.image) <= det.hot_pixels,
        "{} bright pixels",
        above(&b.image)
    );
    assert!(
        above(&full.image) > 10 * det.hot_pixels,
        "the light frame has a star"
    );
    assert!(b.fields.is_empty());
    assert_eq!(key(&keys, "IMAGETYP"), &KeyValue::Str("Bias Frame".into()));
    assert_eq!(b.meta.index, 1);
}

#[test]
fn the_watchdog_stops_the_stage_at_exactly_its_timeout() {
    let mut d = connected();
    let x0 = stage_x(&d);
    let out = d.handle(
        &numbers(STAGE, "STAGE_VELOCITY", &[("VX", 10.0), ("VY", 0.0)]),
        1.0,
    );
    assert_eq!(
        last_set(&out, STAGE, "STAGE_VELOCITY").state,
        PropState::Busy
    );
    // At the timeout it still moves…
    let out = d.tick(1.25);
    assert!(sets(&out, STAGE, "STAGE_VELOCITY").is_empty());
    assert!((stage_x(&d) - x0 - 2.5).abs() < 1e-9);
    assert!(d.plant.stage.moving());
    // …just after, it has stopped where the timeout left it.
    let out = d.tick(1.250_001);
    let v = last_set(&out, STAGE, "STAGE_VELOCITY");
    assert_eq!(v.state, PropState::Alert);
    assert!(v.message.as_deref().unwrap().contains("watchdog"));
    assert_eq!(last_set(&out, STAGE, "STAGE_POSITION").state, PropState::Ok);
    assert!((stage_x(&d) - x0 - 2.5).abs() < 1e-9);
    d.tick(9.0);
    assert!((stage_x(&d) - x0 - 2.5).abs() < 1e-9);
    // A heartbeat after the stop does not restart it.
    let out = d.handle(&numbers(STAGE, "STAGE_HEARTBEAT", &[("BEAT", 1.0)]), 9.1);
    assert_eq!(
        last_set(&out, STAGE, "STAGE_HEARTBEAT").state,
        PropState::Alert
    );
    d.tick(9.2);
    assert!((stage_x(&d) - x0 - 2.5).abs() < 1e-9);
}

#[test]
fn a_late_tick_applies_no_motion_past_the_timeout() {
    let mut d = connected();
    let x0 = stage_x(&d);
    d.handle(
        &numbers(STAGE, "STAGE_VELOCITY", &[("VX", 0.0), ("VY", 20.0)]),
        1.0,
    );
    // Frozen for two seconds.
    let out = d.tick(3.0);
    assert_eq!(
        last_set(&out, STAGE, "STAGE_VELOCITY").state,
        PropState::Alert
    );
    let p = d.plant.stage.position();
    assert!((p.y - 145.0).abs() < 1e-9 && p.x == x0, "{p:?}");
}

#[test]
fn heartbeats_keep_it_moving_and_reports_come_every_50_ms() {
    let mut d = connected();
    let x0 = stage_x(&d);
    d.handle(
        &numbers(STAGE, "STAGE_VELOCITY", &[("VX", 10.0), ("VY", 0.0)]),
        0.0,
    );
    let mut reports = Vec::new();
    for k in 1..=60 {
        let t = k as f64 * 0.01;
        let out = if k % 20 == 0 {
            let out = d.handle(&numbers(STAGE, "STAGE_HEARTBEAT", &[("BEAT", t)]), t);
            assert_eq!(
                last_set(&out, STAGE, "STAGE_HEARTBEAT").state,
                PropState::Ok
            );
            out
        } else {
            d.tick(t)
        };
        reports.extend(
            sets(&out, STAGE, "STAGE_POSITION")
                .into_iter()
                .map(|v| (t, v.number("X").unwrap())),
        );
    }
    assert!((stage_x(&d) - x0 - 6.0).abs() < 1e-9);
    // 10 ms ticks: one report every 40–50 ms, each where the stage was.
    assert!(reports.len() >= 12, "{} reports", reports.len());
    for w in reports.windows(2) {
        assert!(w[1].0 - w[0].0 <= 0.05 + 1e-9, "{w:?}");
    }
    for (t, x) in &reports {
        assert!((x - x0 - 10.0 * t).abs() < 1e-9);
    }
    // Abort: stopped now.
    let out = d.handle(&switch(STAGE, "STAGE_ABORT", "ABORT"), 0.65);
    assert_eq!(last_set(&out, STAGE, "STAGE_POSITION").state, PropState::Ok);
    d.tick(5.0);
    assert!((stage_x(&d) - x0 - 6.5).abs() < 1e-9);
}

#[test]
fn velocity_is_clipped_to_vmax_and_travel_holds() {
    let mut d = connected();
    d.handle(&numbers(STAGE, "STAGE_WATCHDOG", &[("TIMEOUT", 30.0)]), 0.0);
    let vmax = d.plant.stage.params().max_speed;
    let out = d.handle(
        &numbers(STAGE, "STAGE_VELOCITY", &[("VX", 300.0), ("VY", 400.0)]),
        0.0,
    );
    let v = last_set(&out, STAGE, "STAGE_VELOCITY");
    // (300, 400) is 500 px/s: scaled to VMAX along the same direction.
    assert!((v.number("VX").unwrap() - 0.6 * vmax).abs() < 1e-9, "{v:?}");
    assert!((v.number("VY").unwrap() - 0.8 * vmax).abs() < 1e-9);
    assert!(v.message.as_deref().unwrap().contains("clipped"));
    for k in 1..=1000 {
        d.tick(k as f64 * 0.01);
    }
    let p = d.plant.stage.position();
    let hi = d.plant.stage.params().travel_max;
    assert_eq!(p.y, hi, "{p:?}");
    assert!(p.x <= hi);
    // The stage at its limit refuses to go further out.
    let out = d.handle(
        &numbers(STAGE, "STAGE_VELOCITY", &[("VX", 0.0), ("VY", 10.0)]),
        10.0,
    );
    assert_eq!(
        last_set(&out, STAGE, "STAGE_VELOCITY").number("VY"),
        Some(0.0)
    );
}

#[test]
fn disconnecting_the_stage_stops_it_and_refuses_commands() {
    let mut d = connected();
    d.handle(
        &numbers(STAGE, "STAGE_VELOCITY", &[("VX", 10.0), ("VY", 0.0)]),
        0.0,
    );
    d.tick(0.1);
    let out = d.handle(&switch(STAGE, "CONNECTION", "DISCONNECT"), 0.1);
    assert_eq!(last_set(&out, STAGE, "CONNECTION").state, PropState::Idle);
    assert!(!d.plant.stage.moving());
    let out = d.handle(
        &numbers(STAGE, "STAGE_VELOCITY", &[("VX", 10.0), ("VY", 0.0)]),
        0.15,
    );
    assert_eq!(
        last_set(&out, STAGE, "STAGE_VELOCITY").state,
        PropState::Alert
    );
    assert!(!d.plant.stage.moving());
    // And the end of the driver stops it too.
    let mut d = connected();
    d.handle(
        &numbers(STAGE, "STAGE_VELOCITY", &[("VX", 10.0), ("VY", 0.0)]),
        0.0,
    );
    d.shutdown(0.1);
    assert!(!d.plant.stage.moving());
}

#[test]
fn a_bad_scene_is_an_alert_naming_it_and_keeps_the_simulator() {
    let mut d = connected();
    let out = d.handle(&text(CAMERA, "SIM_SCENE", "SCENE", "no-such-scene"), 0.0);
    let v = last_set(&out, CAMERA, "SIM_SCENE");
    assert_eq!(v.state, PropState::Alert);
    assert!(
        v.message.as_deref().unwrap().contains("no-such-scene"),
        "{v:?}"
    );
    assert_eq!(d.plant.sim.scene().name, "single");
    // A good one rebuilds it: another scene, another seed, frame 0.
    let out = d.handle(&text(CAMERA, "SIM_SCENE", "SCENE", "binary"), 0.0);
    assert_eq!(last_set(&out, CAMERA, "SIM_SCENE").state, PropState::Ok);
    let out = d.handle(&numbers(CAMERA, "SIM_SETTINGS", &[("SEED", 7.0)]), 0.0);
    assert_eq!(last_set(&out, CAMERA, "SIM_SETTINGS").state, PropState::Ok);
    let out = d.handle(&numbers(CAMERA, "SIM_SETTINGS", &[("SEED", 1.5)]), 0.0);
    assert_eq!(
        last_set(&out, CAMERA, "SIM_SETTINGS").state,
        PropState::Alert
    );
    d.handle(
        &numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.0)]),
        0.0,
    );
    let (f, _) = read_blob(blob_of(last_set(&d.tick(0.0), CAMERA, "CCD1")));
    let want = Simulator::new(Scene::preset("binary").unwrap(), 7)
        .unwrap()
        .step();
    assert_eq!(f.image, want.image);
    assert_eq!(f.fields.len(), 2);
}

#[test]
fn nothing_a_client_sends_panics_the_core() {
    let mut d = connected();
    let odd = [
        numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", f64::NAN)]),
        numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", -1.0)]),
        numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 1e300)]),
        numbers(CAMERA, "CCD_EXPOSURE", &[]),
        numbers(CAMERA, "CCD_FRAME", &[("WIDTH", f64::INFINITY)]),
        numbers(CAMERA, "CCD_FRAME", &[("X", 1e30), ("WIDTH", -5.0)]),
        numbers(CAMERA, "CCD_INFO", &[("CCD_MAX_X", 1.0)]),
        numbers(CAMERA, "CONNECTION", &[("CONNECT", 1.0)]),
        numbers(CAMERA, "SIM_SETTINGS", &[("FRAME_PERIOD", 0.0)]),
        numbers(CAMERA, "SIM_SETTINGS", &[("SEED", -3.0)]),
        text(CAMERA, "SIM_SCENE", "SCENE", ""),
        text(CAMERA, "SIM_SCENE", "NOPE", "single"),
        new_msg(Kind::Switch, CAMERA, "CONNECTION", vec![]),
        new_msg(
            Kind::Switch,
            CAMERA,
            "CCD_FRAME_TYPE",
            vec![Member::new("FRAME_X", Value::Switch(true))],
        ),
        numbers(STAGE, "STAGE_VELOCITY", &[("VX", f64::NAN), ("VY", 1.0)]),
        numbers(
            STAGE,
            "STAGE_VELOCITY",
            &[("VX", f64::MAX), ("VY", -f64::MAX)],
        ),
        numbers(STAGE, "STAGE_POSITION", &[("X", 0.0)]),
        numbers(STAGE, "STAGE_WATCHDOG", &[("TIMEOUT", 0.0)]),
        numbers(STAGE, "STAGE_WATCHDOG", &[("TIMEOUT", f64::NAN)]),
        numbers(STAGE, "NO_SUCH", &[("A", 1.0)]),
        numbers("other device", "STAGE_VELOCITY", &[("VX", 1.0)]),
        new_msg(Kind::Blob, STAGE, "STAGE_VELOCITY", vec![]),
        Message::Del {
            device: CAMERA.into(),
            name: None,
            message: None,
        },
        Message::Message {
            device: None,
            message: "hi".into(),
        },
    ];
    let mut t = 0.0;
    for m in odd.iter().cycle().take(odd.len() * 3) {
        t += 0.37;
        d.handle(m, t);
        d.tick(t);
        // Times going back or jumping do not panic either.
        d.tick(t - 100.0);
        d.tick(f64::NAN);
    }
    let p = d.plant.stage.position();
    let s = d.plant.stage.params();
    assert!(p.x.is_finite() && p.x >= s.travel_min && p.x <= s.travel_max);
}

#[test]
fn garbage_on_stdin_ends_the_driver_cleanly() {
    let inputs: [&[u8]; 4] = [
        b"<getProperties version='1.7'/><newNumberVector device='smfcouple Stage'",
        b"</x>",
        b"\xff\xfe<<<&&&>>>",
        b"",
    ];
    for input in inputs {
        let mut out = Vec::new();
        serve(
            std::io::Cursor::new(input.to_vec()),
            &mut out,
            Settings::default(),
        )
        .expect("ends cleanly");
        // Whatever it wrote is well-formed INDI.
        xml::parse_all(&out).expect("well-formed output");
    }
}

/// Writing a read-only property, or one of another kind, is answered
/// Alert (as libindi answers it) and changes nothing.
#[test]
fn read_only_properties_refuse_writes_with_alert() {
    let mut d = connected();
    for (dev, prop) in [
        (STAGE, "STAGE_POSITION"),
        (STAGE, "STAGE_LIMITS"),
        (CAMERA, "CCD_INFO"),
    ] {
        let out = d.handle(&numbers(dev, prop, &[("X", 5.0), ("CCD_MAX_X", 9.0)]), 0.1);
        let v = last_set(&out, dev, prop);
        assert_eq!(v.state, PropState::Alert, "{dev}.{prop}");
        assert!(v.message.as_deref().unwrap_or("").contains("read-only"));
    }
    let out = d.handle(&numbers(STAGE, "STAGE_POSITION", &[("X", 5.0)]), 0.2);
    assert_ne!(
        last_set(&out, STAGE, "STAGE_POSITION").number("X"),
        Some(5.0)
    );
    // A switch written as a number: of another kind.
    let out = d.handle(
        &numbers(STAGE, "REFERENCE_FIBERS", &[("REFS_ON", 1.0)]),
        0.3,
    );
    assert_eq!(
        last_set(&out, STAGE, "REFERENCE_FIBERS").state,
        PropState::Alert
    );
}

/// A value that does not parse is answered, not fatal: the property goes
/// to Alert naming the value, the driver reads on and answers what
/// follows, and its stage stays where it was. Only a broken stream ends it.
#[test]
fn a_bad_value_is_an_alert_and_the_driver_goes_on() {
    let bad = |dev: &str, prop: &str, member: &str, v: &str| {
        format!(
            "<newNumberVector device='{dev}' name='{prop}'><oneNumber name='{member}'>{v}</oneNumber></newNumberVector>\n"
        )
    };
    let mut input = String::new();
    for v in ["abc", "nan", "inf", "-1e400", ""] {
        input += &bad(STAGE, "STAGE_VELOCITY", "VX", v);
        input += &bad(CAMERA, "CCD_EXPOSURE", "CCD_EXPOSURE_VALUE", v);
    }
    // Another device's bad value, passed on by indiserver: nothing to say.
    input += &bad("Other", "P", "X", "abc");
    input += "<getProperties version='1.7' device='smfcouple Stage' name='STAGE_POSITION'/>\n";
    let mut out = Vec::new();
    serve(
        std::io::Cursor::new(input.into_bytes()),
        &mut out,
        Settings::default(),
    )
    .expect("ends cleanly at the end of its input");
    let msgs = xml::parse_all(&out).expect("well-formed output");
    let alerts: Vec<&xml::Vector> = msgs
        .iter()
        .filter_map(|m| match m {
            Message::Set(v) if v.state == PropState::Alert => Some(v),
            _ => None,
        })
        .collect();
    let named = |prop: &str| {
        alerts
            .iter()
            .filter(|v| {
                v.name == prop
                    && v.message
                        .as_deref()
                        .is_some_and(|m| m.contains("is not a number"))
            })
            .count()
    };
    assert_eq!(named("STAGE_VELOCITY"), 5, "{alerts:?}");
    assert_eq!(named("CCD_EXPOSURE"), 5, "{alerts:?}");
    assert!(alerts.iter().all(|v| v.device != "Other"));
    // It went on: the question after the bad values has its answer.
    assert!(
        msgs.iter()
            .any(|m| matches!(m, Message::Def(v) if v.name == "STAGE_POSITION")),
        "{msgs:?}"
    );
}

// ------------------------------------------------------ under indiserver

/// A raw INDI client: every message received, with when.
struct Client {
    stream: TcpStream,
    rx: mpsc::Receiver<(Instant, Message)>,
}

impl Client {
    fn connect(port: u16, blobs: bool) -> Client {
        let mut stream = TcpStream::connect(("127.0.0.1", port)).expect("connect to indiserver");
        stream
            .write_all(b"<getProperties version=\"1.7\"/>\n")
            .unwrap();
        if blobs {
            stream
                .write_all(b"<enableBLOB device=\"smfcouple Camera\">Also</enableBLOB>\n")
                .unwrap();
        }
        let (tx, rx) = mpsc::channel();
        let read = stream.try_clone().unwrap();
        std::thread::spawn(move || {
            let mut r = xml::Reader::new(read);
            while let Ok(Some(m)) = r.next_message() {
                if tx.send((Instant::now(), m)).is_err() {
                    return;
                }
            }
        });
        Client { stream, rx }
    }

    /// The first message `pick` takes before `timeout` passes.
    fn wait<T>(&self, timeout: Duration, mut pick: impl FnMut(&Message) -> Option<T>) -> T {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left) {
                Ok((_, m)) => {
                    if let Some(t) = pick(&m) {
                        return t;
                    }
                }
                Err(e) => panic!("waited {timeout:?} in vain: {e}"),
            }
        }
    }

    fn wait_set(
        &self,
        device: &str,
        name: &str,
        timeout: Duration,
        ok: impl Fn(&Vector) -> bool,
    ) -> Vector {
        self.wait(timeout, |m| match m {
            Message::Set(v) if v.device == device && v.name == name && ok(v) => Some(v.clone()),
            _ => None,
        })
    }

    /// Definitions until both devices' last property came.
    fn defs(&self) -> Vec<Vector> {
        let mut defs = Vec::new();
        let mut ends = 0;
        while ends < 2 {
            let v = self.wait(Duration::from_secs(20), |m| match m {
                Message::Def(v) => Some(v.clone()),
                _ => None,
            });
            if v.name == "SIM_SETTINGS" || v.name == "REFERENCE_FIBERS" {
                ends += 1;
            }
            defs.push(v);
        }
        defs
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
    }
}

fn setprop(port: u16, spec: &str) {
    indi_tool("indi_setprop", port, &[spec]);
}

fn getprop(port: u16, spec: &str) -> String {
    indi_tool("indi_getprop", port, &["-1", spec])
        .trim()
        .to_string()
}

/// libindi's driver description, which KStars/Ekos read.
const DRIVER_INFO: [&str; 4] = [
    "DRIVER_NAME",
    "DRIVER_EXEC",
    "DRIVER_VERSION",
    "DRIVER_INTERFACE",
];

/// Every property and member, with kind and perm, that the driver
/// documents.
const PROPERTIES: [(&str, &str, &str, &[&str]); 21] = [
    (CAMERA, "DRIVER_INFO", "ro", &DRIVER_INFO),
    (STAGE, "DRIVER_INFO", "ro", &DRIVER_INFO),
    (CAMERA, "CONNECTION", "rw", &["CONNECT", "DISCONNECT"]),
    (CAMERA, "CCD_EXPOSURE", "rw", &["CCD_EXPOSURE_VALUE"]),
    (CAMERA, "CCD_ABORT_EXPOSURE", "rw", &["ABORT"]),
    (CAMERA, "CCD_FRAME", "rw", &["X", "Y", "WIDTH", "HEIGHT"]),
    (CAMERA, "CCD_BINNING", "rw", &["HOR_BIN", "VER_BIN"]),
    (
        CAMERA,
        "CCD_INFO",
        "ro",
        &[
            "CCD_MAX_X",
            "CCD_MAX_Y",
            "CCD_PIXEL_SIZE",
            "CCD_PIXEL_SIZE_X",
            "CCD_PIXEL_SIZE_Y",
            "CCD_BITSPERPIXEL",
        ],
    ),
    (
        CAMERA,
        "CCD_FRAME_TYPE",
        "rw",
        &["FRAME_LIGHT", "FRAME_BIAS", "FRAME_DARK", "FRAME_FLAT"],
    ),
    (
        CAMERA,
        "CCD_COMPRESSION",
        "rw",
        &["INDI_ENABLED", "INDI_DISABLED"],
    ),
    (CAMERA, "CCD1", "ro", &["CCD1"]),
    (CAMERA, "SIM_SCENE", "rw", &["SCENE"]),
    (CAMERA, "SIM_SETTINGS", "rw", &["SEED", "FRAME_PERIOD"]),
    (STAGE, "CONNECTION", "rw", &["CONNECT", "DISCONNECT"]),
    (STAGE, "STAGE_POSITION", "ro", &["X", "Y"]),
    (STAGE, "STAGE_VELOCITY", "rw", &["VX", "VY"]),
    (STAGE, "STAGE_HEARTBEAT", "rw", &["BEAT"]),
    (STAGE, "STAGE_ABORT", "rw", &["ABORT"]),
    (STAGE, "STAGE_LIMITS", "ro", &["MIN", "MAX", "VMAX"]),
    (STAGE, "STAGE_WATCHDOG", "rw", &["TIMEOUT"]),
    (STAGE, "REFERENCE_FIBERS", "rw", &["REFS_ON", "REFS_OFF"]),
];

#[test]
fn getprop_lists_both_devices_and_every_property() {
    if !indiserver::have_indiserver() {
        return;
    }
    let server = IndiServer::start(&[indiserver::DRIVER]);
    assert_eq!(server.drivers.len(), 1);
    let out = indi_tool(
        "indi_getprop",
        server.port,
        &["smfcouple Camera.*.*", "smfcouple Stage.*.*"],
    );
    let lines: std::collections::HashMap<&str, &str> =
        out.lines().filter_map(|l| l.split_once('=')).collect();
    for (device, prop, _, members) in PROPERTIES {
        if prop == "CCD1" {
            continue; // a BLOB holds no value until a frame
        }
        for m in members {
            let k = format!("{device}.{prop}.{m}");
            assert!(lines.contains_key(k.as_str()), "{k} missing from:\n{out}");
        }
    }
    let num = |k: &str| -> f64 {
        lines[k]
            .trim()
            .parse()
            .unwrap_or_else(|_| panic!("{k}={}", lines[k]))
    };
    assert_eq!(num("smfcouple Camera.CCD_INFO.CCD_MAX_X"), 256.0);
    assert_eq!(num("smfcouple Camera.CCD_FRAME.WIDTH"), 256.0);
    assert_eq!(num("smfcouple Camera.SIM_SETTINGS.SEED"), 1.0);
    assert_eq!(num("smfcouple Stage.STAGE_LIMITS.VMAX"), 50.0);
    assert_eq!(num("smfcouple Stage.STAGE_LIMITS.MAX"), 255.0);
    assert_eq!(num("smfcouple Stage.STAGE_WATCHDOG.TIMEOUT"), 0.25);
    assert_eq!(num("smfcouple Stage.STAGE_POSITION.X"), 110.0);
    assert_eq!(lines["smfcouple Camera.SIM_SCENE.SCENE"], "single");
    // KStars/Ekos take a device whose interface has the CCD bit (2) for a
    // camera; the stage is auxiliary (32768).
    let interface = |d: &str| -> u32 {
        lines[format!("{d}.DRIVER_INFO.DRIVER_INTERFACE").as_str()]
            .trim()
            .parse()
            .unwrap()
    };
    assert_eq!(interface(CAMERA) & 2, 2);
    assert_eq!(interface(STAGE), 32768);
    assert_eq!(
        lines["smfcouple Camera.DRIVER_INFO.DRIVER_EXEC"],
        "smfcouple-indi"
    );
    assert_eq!(
        lines["smfcouple Camera.CCD_COMPRESSION.INDI_DISABLED"],
        "On"
    );
    assert_eq!(lines["smfcouple Camera.CONNECTION.CONNECT"], "Off");
    assert_eq!(lines["smfcouple Stage.REFERENCE_FIBERS.REFS_OFF"], "On");

    // The definitions as a client sees them: kinds, perms, the BLOB too.
    let client = Client::connect(server.port, false);
    let defs = client.defs();
    for (device, prop, perm, members) in PROPERTIES {
        let v = defs
            .iter()
            .find(|v| v.device == device && v.name == prop)
            .unwrap_or_else(|| panic!("no definition of {device}.{prop}"));
        assert_eq!(v.perm.as_str(), perm, "{device}.{prop}");
        let names: Vec<&str> = v.members.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, members, "{device}.{prop}");
    }
    drop(client);
    server.stop();
}

#[test]
fn setprop_exposes_and_a_client_receives_the_frames_as_blobs() {
    if !indiserver::have_indiserver() {
        return;
    }
    let server = IndiServer::start(&[indiserver::DRIVER]);
    let client = Client::connect(server.port, true);
    client.defs();
    let port = server.port;
    setprop(port, "smfcouple Camera.CONNECTION.CONNECT=On");
    client.wait_set(CAMERA, "CONNECTION", Duration::from_secs(10), |v| {
        v.state == PropState::Ok
    });
    let t0 = Instant::now();
    setprop(
        port,
        "smfcouple Camera.CCD_EXPOSURE.CCD_EXPOSURE_VALUE=0.25",
    );
    let blob = client.wait_set(CAMERA, "CCD1", Duration::from_secs(20), |_| true);
    // Not before the exposure's end.
    assert!(
        t0.elapsed() >= Duration::from_millis(250),
        "{:?}",
        t0.elapsed()
    );
    let (f, keys) = read_blob(blob_of(&blob));
    let mut sim = Simulator::new(Scene::preset("single").unwrap(), 1).unwrap();
    let want = sim.step();
    assert_eq!(f.image.dim(), (256, 256));
    assert_eq!(f.image, want.image, "the frame `simulate` writes first");
    assert_eq!(f.meta.index, 0);
    assert_eq!(f.meta.t, 0.0);
    assert_eq!(f.meta.exptime, 0.25);
    assert_eq!(
        f.meta.fiber,
        Some(smfcouple::core::frame::Point::new(110.0, 140.0))
    );
    assert_eq!(f.meta.refs_on, Some(false));
    assert_eq!(f.fields.len(), 1);
    assert_eq!(key_f64(&keys, "FRPERIOD"), 0.05);
    client.wait_set(CAMERA, "CCD_EXPOSURE", Duration::from_secs(10), |v| {
        v.state == PropState::Ok && v.number("CCD_EXPOSURE_VALUE") == Some(0.0)
    });

    // A 64×64 window, with the references lit.
    setprop(port, "smfcouple Stage.CONNECTION.CONNECT=On");
    setprop(port, "smfcouple Stage.REFERENCE_FIBERS.REFS_ON=On");
    client.wait_set(STAGE, "REFERENCE_FIBERS", Duration::from_secs(10), |v| {
        v.switch("REFS_ON") == Some(true)
    });
    setprop(
        port,
        "smfcouple Camera.CCD_FRAME.X;Y;WIDTH;HEIGHT=70;100;64;64",
    );
    client.wait_set(CAMERA, "CCD_FRAME", Duration::from_secs(10), |v| {
        v.number("WIDTH") == Some(64.0)
    });
    setprop(
        port,
        "smfcouple Camera.CCD_EXPOSURE.CCD_EXPOSURE_VALUE=0.05",
    );
    let blob = client.wait_set(CAMERA, "CCD1", Duration::from_secs(20), |_| true);
    let (w, keys) = read_blob(blob_of(&blob));
    sim.set_refs(true);
    let want = sim.step();
    assert_eq!(w.image.dim(), (64, 64));
    assert_eq!(
        w.image,
        want.image.slice(ndarray::s![100..164, 70..134]).to_owned()
    );
    assert_eq!(w.meta.index, 1);
    assert_eq!(w.meta.refs_on, Some(true));
    assert_eq!(
        w.meta.fiber,
        Some(smfcouple::core::frame::Point::new(40.0, 40.0))
    );
    assert!(w.fields.is_empty());
    assert_eq!(
        (key_f64(&keys, "LTV1"), key_f64(&keys, "LTV2")),
        (-70.0, -100.0)
    );
    drop(client);
    server.stop();
}

/// An INDI timestamp (UTC, `YYYY-MM-DDThh:mm:ss.sss`) as seconds since
/// the Unix epoch.
fn unix_seconds(ts: &str) -> f64 {
    let (date, time) = ts.split_once('T').expect("a timestamp");
    let d: Vec<i64> = date.split('-').map(|p| p.parse().unwrap()).collect();
    let t: Vec<f64> = time.split(':').map(|p| p.parse().unwrap()).collect();
    let (y, m, day) = (d[0] - i64::from(d[1] <= 2), d[1], d[2]);
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    days as f64 * 86_400.0 + t[0] * 3600.0 + t[1] * 60.0 + t[2]
}

fn wall() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

#[test]
fn setprop_velocity_moves_the_stage_until_the_watchdog_stops_it() {
    if !indiserver::have_indiserver() {
        return;
    }
    let server = IndiServer::start(&[indiserver::DRIVER]);
    let port = server.port;
    let client = Client::connect(port, false);
    client.defs();
    setprop(port, "smfcouple Stage.CONNECTION.CONNECT=On");
    setprop(port, "smfcouple Stage.STAGE_WATCHDOG.TIMEOUT=0.5");
    client.wait_set(STAGE, "STAGE_WATCHDOG", Duration::from_secs(10), |v| {
        v.number("TIMEOUT") == Some(0.5)
    });

    // VX = 10 px/s and no heartbeat: 0.5 s of motion, 5 px, then a stop.
    let before = wall();
    setprop(port, "smfcouple Stage.STAGE_VELOCITY.VX;VY=10;0");
    let after = wall();
    let mut moving = Vec::new();
    let mut alert = None;
    let stopped = loop {
        let v = client.wait(Duration::from_secs(10), |m| match m {
            Message::Set(v) if v.name == "STAGE_POSITION" || v.name == "STAGE_VELOCITY" => {
                Some(v.clone())
            }
            _ => None,
        });
        if v.name == "STAGE_VELOCITY" {
            if v.state == PropState::Alert {
                alert = Some(v);
            }
            continue;
        }
        if v.state == PropState::Ok && !moving.is_empty() {
            break v;
        }
        if v.state == PropState::Busy {
            moving.push(v);
        }
    };
    let alert = alert.expect("STAGE_VELOCITY Alert when the watchdog stopped the stage");
    assert!(
        alert.message.as_deref().unwrap().contains("watchdog"),
        "{alert:?}"
    );
    let x = stopped.number("X").unwrap();
    assert!(
        (x - 115.0).abs() < 1e-6,
        "stopped at {x}, not 110 + 10 × 0.5"
    );
    // Each report while moving is where 10 px/s puts it at its timestamp,
    // the command having arrived between `before` and `after`; 20 ms
    // (0.2 px) for the report's lag behind its stamp and the stamp's
    // millisecond.
    assert!(moving.len() >= 3, "{} reports while moving", moving.len());
    for v in &moving {
        let ts = unix_seconds(v.timestamp.as_deref().unwrap());
        let dx = v.number("X").unwrap() - 110.0;
        let (lo, hi) = (10.0 * (ts - after) - 0.2, 10.0 * (ts - before) + 0.2);
        assert!(
            lo <= dx && dx <= hi,
            "{dx} px at {:.3} s: not in [{lo}, {hi}]",
            ts - before
        );
    }
    // It stays put.
    let quiet = Instant::now() + Duration::from_millis(300);
    while Instant::now() < quiet {
        if let Ok((_, Message::Set(v))) = client.rx.recv_timeout(Duration::from_millis(20))
            && v.name == "STAGE_POSITION"
        {
            assert_eq!(v.number("X"), Some(x));
        }
    }
    assert_eq!(
        getprop(port, "smfcouple Stage.STAGE_POSITION.X")
            .parse::<f64>()
            .unwrap(),
        x
    );
    assert_eq!(
        getprop(port, "smfcouple Stage.STAGE_VELOCITY._STATE"),
        "Alert"
    );

    // Beyond VMAX: clipped to 50 px/s; at the travel limit it stays.
    setprop(port, "smfcouple Stage.STAGE_WATCHDOG.TIMEOUT=30");
    client.wait_set(STAGE, "STAGE_WATCHDOG", Duration::from_secs(10), |v| {
        v.number("TIMEOUT") == Some(30.0)
    });
    setprop(port, "smfcouple Stage.STAGE_VELOCITY.VX;VY=500;0");
    let v = client.wait_set(STAGE, "STAGE_VELOCITY", Duration::from_secs(10), |v| {
        v.state == PropState::Busy
    });
    assert_eq!(v.number("VX"), Some(50.0));
    assert!(v.message.as_deref().unwrap().contains("clipped"));
    let mut seen: Vec<(f64, f64)> = Vec::new();
    loop {
        let v = client.wait_set(STAGE, "STAGE_POSITION", Duration::from_secs(20), |_| true);
        let p = v.number("X").unwrap();
        let ts = unix_seconds(v.timestamp.as_deref().unwrap());
        assert!(p <= 255.0, "beyond the travel limit: {p}");
        if let Some(&(t0, p0)) = seen.first() {
            // Never faster than VMAX (a millisecond stamp's slack).
            assert!(
                p - p0 <= 50.0 * (ts - t0) + 0.1,
                "{p0} → {p} in {} s",
                ts - t0
            );
        }
        seen.push((ts, p));
        if p == 255.0 {
            break;
        }
    }
    setprop(port, "smfcouple Stage.STAGE_ABORT.ABORT=On");
    let v = client.wait_set(STAGE, "STAGE_POSITION", Duration::from_secs(10), |v| {
        v.state == PropState::Ok
    });
    assert_eq!(v.number("X"), Some(255.0));
    drop(client);
    server.stop();
}

#[test]
fn killing_indiserver_ends_the_driver_mid_exposure_and_moving() {
    if !indiserver::have_indiserver() {
        return;
    }
    let server = IndiServer::start(&[indiserver::DRIVER]);
    let pids = server.drivers.clone();
    assert_eq!(pids.len(), 1);
    assert!(indiserver::alive(pids[0]));
    // A driver mid-exposure and with a moving stage still ends.
    setprop(server.port, "smfcouple Camera.CONNECTION.CONNECT=On");
    setprop(server.port, "smfcouple Stage.CONNECTION.CONNECT=On");
    setprop(server.port, "smfcouple Stage.STAGE_WATCHDOG.TIMEOUT=30");
    setprop(server.port, "smfcouple Stage.STAGE_VELOCITY.VX;VY=1;1");
    setprop(
        server.port,
        "smfcouple Camera.CCD_EXPOSURE.CCD_EXPOSURE_VALUE=100",
    );
    // stop() kills indiserver by PID and asserts the driver ended.
    server.stop();
    assert!(!indiserver::alive(pids[0]));
}
