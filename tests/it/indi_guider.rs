//! Guide pulses as the actuator, through a real indiserver: INDI's own
//! `Telescope Simulator` is the guider, the simulator's driver the camera
//! (following the mount's pointing) and the reference fibers. The
//! calibration runs, the mount's coordinates move by the commanded pulses,
//! the star is brought onto the fiber and held, and a second run reuses
//! the saved calibration.

use crate::common::indiserver;

use indiserver::{DRIVER, IndiServer, have_indiserver, indi_tool, json};
use smfcouple::runtime::guider::GuiderCalibration;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const MOUNT: &str = "Telescope Simulator";
/// Sidereal rate, arcseconds of RA coordinate per second of time.
const SIDEREAL: f64 = 15.041;
const PLATE_SCALE: f64 = 2.0;
const DEC: f64 = 10.0;
const PULSE: f64 = 2.0;

fn setprop(port: u16, spec: &str) {
    indi_tool("indi_setprop", port, &[spec]);
}

/// Wait until `indi_getprop SPEC` prints `want`.
fn until(port: u16, spec: &str, want: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let out = std::process::Command::new("indi_getprop")
            .args(["-h", "127.0.0.1", "-p", &port.to_string(), "-t", "2", spec])
            .output()
            .expect("indi_getprop");
        let text = String::from_utf8_lossy(&out.stdout);
        if text.contains(want) {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{spec}: never {want}; last: {text}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The mount tracking an hour west of the meridian at Dec 10°, guiding at 1× sidereal and
/// reporting every 20 ms; the camera following it at 2″/px.
fn set_up(server: &IndiServer) {
    let p = server.port;
    until(p, &format!("{MOUNT}.CONNECTION.CONNECT"), "CONNECT");
    setprop(p, &format!("{MOUNT}.CONNECTION.CONNECT=On"));
    until(p, &format!("{MOUNT}.CONNECTION.CONNECT"), "CONNECT=On");
    until(p, &format!("{MOUNT}.POLLING_PERIOD.PERIOD_MS"), "PERIOD_MS");
    setprop(p, &format!("{MOUNT}.POLLING_PERIOD.PERIOD_MS=20"));
    setprop(p, &format!("{MOUNT}.TELESCOPE_TRACK_STATE.TRACK_ON=On"));
    // An hour west of the meridian, whatever the time of day: the mount
    // starts at the pole with RA = local sidereal time, and the pier side
    // (which turns the sign of a Dec pulse) follows the hour angle.
    let out = indi_tool(
        "indi_getprop",
        p,
        &[&format!("{MOUNT}.EQUATORIAL_EOD_COORD.RA")],
    );
    let lst: f64 = out
        .trim()
        .rsplit('=')
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no RA in {out:?}"));
    let ra = (lst - 1.0).rem_euclid(24.0);
    setprop(p, &format!("{MOUNT}.ON_COORD_SET.SYNC=On"));
    setprop(
        p,
        &format!("{MOUNT}.EQUATORIAL_EOD_COORD.RA;DEC={ra};{DEC}"),
    );
    until(
        p,
        &format!("{MOUNT}.EQUATORIAL_EOD_COORD.DEC"),
        &format!("DEC={DEC}"),
    );
    setprop(
        p,
        &format!("{MOUNT}.GUIDE_RATE.GUIDE_RATE_WE;GUIDE_RATE_NS=1;1"),
    );
    setprop(
        p,
        &format!("smfcouple Camera.SIM_MOUNT.PLATE_SCALE={PLATE_SCALE}"),
    );
    setprop(
        p,
        &format!("smfcouple Camera.ACTIVE_DEVICES.ACTIVE_TELESCOPE={MOUNT}"),
    );
}

fn headless(server: &IndiServer, cal: &std::path::Path, frames: usize) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args([
            "headless",
            "--camera",
            &server.url("smfcouple Camera"),
            "--stage",
            &server.url(MOUNT),
            "--refs",
            &server.url("smfcouple Stage"),
            "--guider-calibration",
            cal.to_str().unwrap(),
            "--guide-pulse",
            &PULSE.to_string(),
            "--frames",
            &frames.to_string(),
            "--json",
        ])
        .output()
        .expect("run smfcouple")
}

#[test]
fn guide_pulses_to_the_telescope_simulator_calibrate_then_hold_the_star_on_the_fiber() {
    let _cores = crate::common::two_cores();
    if !have_indiserver() {
        return;
    }
    let server = IndiServer::start(&["indi_simulator_telescope", DRIVER]);
    set_up(&server);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("guider.toml");

    // First run: no calibration yet, so one is made and saved.
    let o = headless(&server, &path, 300);
    let v = json(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("calibrating guider"), "{err}");
    let cal = GuiderCalibration::load(&path).unwrap();
    assert_eq!(cal.device, MOUNT);
    assert_eq!(cal.measured.len(), 2);
    // The mount moved by the pulses: 2 s at 1× sidereal is 30.08″ of Dec
    // and 30.08″ of RA coordinate (2.005 s of time). Which way a "north"
    // pulse turns the Dec axis depends on the pier side, as on a real
    // German mount; the calibration measures it. The simulator reports
    // its coordinates when they change by more than 0.1″ of Dec or 0.1 s
    // of RA (1.5″), which bounds what is read.
    let expect = PULSE * SIDEREAL;
    // (ΔRA″ of coordinate, ΔDec″) of a step.
    let moved = |k: usize| {
        let s = &cal.measured[k];
        let (b, a) = (s.mount_before.unwrap(), s.mount_after.unwrap());
        ((a[0] - b[0]) * 15.0 * 3600.0, (a[1] - b[1]) * 3600.0)
    };
    let (n_ra, n_dec) = moved(0);
    let (w_ra, w_dec) = moved(1);
    println!(
        "north pulse: RA {n_ra:+.2}″, Dec {n_dec:+.2}″; west pulse: RA {w_ra:+.2}″, Dec {w_dec:+.2}″"
    );
    assert!((n_dec.abs() - expect).abs() < 0.3, "{n_dec}");
    assert!(n_ra.abs() < 1.6, "{n_ra}");
    assert!((w_ra.abs() - expect).abs() < 1.6, "{w_ra}");
    assert!(w_dec.abs() < 0.3, "{w_dec}");
    // The star moved against the pointing, by those arcseconds over the
    // plate scale (east is −x and north +y on the camera, so the star
    // moves by (+ΔRA·cos δ, −ΔDec)/scale), within 10%.
    let cos = DEC.to_radians().cos();
    let speed = SIDEREAL / PLATE_SCALE;
    let star = |ra: f64, dec: f64| [ra * cos / PLATE_SCALE / PULSE, -dec / PLATE_SCALE / PULSE];
    let (n, w) = (cal.north_px_per_s, cal.west_px_per_s);
    let (n_want, w_want) = (star(n_ra, n_dec), star(w_ra, w_dec));
    println!(
        "calibration: north {n:?} px/s (from the mount {n_want:?}), west {w:?} px/s (from the mount {w_want:?})"
    );
    for (got, want) in [(n, n_want), (w, w_want)] {
        assert!(
            (got[0] - want[0]).hypot(got[1] - want[1]) < 0.1 * speed,
            "{got:?} against {want:?}"
        );
    }

    // The loop: the star is moved onto the fiber by pulses and held.
    assert_eq!(v["final_state"], "holding", "{v}");
    let sep = v["final_separation_mfd"].as_f64().unwrap();
    let start = v["initial_separation_mfd"].as_f64().unwrap();
    println!("separation {start:.2} → {sep:.3} MFD");
    assert!(start > 2.0, "{v}");
    assert!(sep <= 0.11, "{v}");
    assert_eq!(v["frames_produced"], 300);
    assert_eq!(v["frames_processed"], 300);
    assert_eq!(v["frames_dropped"], 0);
    assert_eq!(v["stage_link_downs"], 0);
    // The reference fibers were switched on the other device, and off at
    // the end.
    assert_eq!(v["references_lit_at_exit"], false, "{v}");
    until(
        server.port,
        "smfcouple Stage.REFERENCE_FIBERS.REFS_ON",
        "REFS_ON=Off",
    );

    // Second run: the saved calibration is reused, no pulse is spent on it.
    let o = headless(&server, &path, 100);
    let v = json(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("calibrating guider"), "{err}");
    assert_eq!(v["final_state"], "holding", "{v}");
    assert!(v["final_separation_mfd"].as_f64().unwrap() <= 0.11, "{v}");
    server.stop();
}

#[test]
fn a_guider_without_a_calibration_is_refused_with_what_to_give() {
    if !have_indiserver() {
        return;
    }
    let server = IndiServer::start(&["indi_simulator_telescope", DRIVER]);
    let o = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args([
            "headless",
            "--camera",
            &server.url("smfcouple Camera"),
            "--stage",
            &server.url(MOUNT),
            "--frames",
            "200",
            "--link-outage-limit",
            "1",
            "--json",
        ])
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        text.contains("a guider, not a fiber stage: give --guider-calibration FILE"),
        "{text}"
    );
    server.stop();
}
