//! The whole loop through a real indiserver: the simulator's driver as
//! camera and stage, INDI's own CCD simulator as a camera, chained
//! servers, and a driver killed under indiserver.

use crate::common::indiserver;

use indiserver::{DRIVER, IndiServer, have_indiserver, json, json_with};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn smf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args(args)
        .output()
        .expect("run smfcouple")
}

fn telemetry(path: &std::path::Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

/// Column `name` of the telemetry CSV.
fn col(name: &str) -> usize {
    smfcouple::core::telemetry::TelemetryRow::CSV_HEADER
        .split(',')
        .position(|c| c == name)
        .unwrap()
}

#[test]
fn the_loop_holds_through_indiserver() {
    let _cores = crate::common::two_cores();
    if !have_indiserver() {
        return;
    }
    let server = IndiServer::start(&[DRIVER]);
    let dir = tempfile::tempdir().unwrap();
    let tele = dir.path().join("t.csv");
    let o = smf(&[
        "headless",
        "--camera",
        &server.url("smfcouple Camera"),
        "--stage",
        &server.url("smfcouple Stage"),
        "--frames",
        "200",
        "--telemetry",
        tele.to_str().unwrap(),
        "--json",
    ]);
    let v = json(&o);
    assert_eq!(v["final_state"], "holding", "{v}");
    let sep = v["final_separation_mfd"].as_f64().unwrap();
    assert!(sep <= 0.11, "final separation {sep} MFD");
    assert_eq!(v["frames_produced"], 200);
    assert_eq!(v["frames_processed"], 200);
    assert_eq!(v["frames_dropped"], 0);
    // The same telemetry as in-process: the true fiber position and the
    // coupling come with the driver's frames, the references were lit
    // for the hold and are off again at the end.
    let rows = telemetry(&tele);
    assert_eq!(rows.len(), 200);
    let last = rows.last().unwrap();
    let eta: f64 = last[col("eta")].parse().unwrap();
    assert!(eta > 0.3, "coupling at the end {eta}");
    assert_eq!(last[col("refs_on")], "true");
    assert_eq!(v["references_lit_at_exit"], false);
    let frames: Vec<u64> = rows
        .iter()
        .map(|r| r[col("frame")].parse().unwrap())
        .collect();
    assert_eq!(frames, (0..200).collect::<Vec<_>>());
    server.stop();
}

#[test]
fn frames_from_the_indi_ccd_simulator() {
    let _cores = crate::common::two_cores();
    if !have_indiserver() {
        return;
    }
    let server = IndiServer::start(&["indi_simulator_ccd"]);
    for window in [None, Some("0,0,256,256")] {
        let dir = tempfile::tempdir().unwrap();
        let tele = dir.path().join("t.csv");
        let url = server.url("CCD Simulator");
        let mut args = vec![
            "headless",
            "--camera",
            &url,
            "--exposure",
            "0.01",
            "--frames",
            "5",
            "--telemetry",
            tele.to_str().unwrap(),
            "--json",
        ];
        if let Some(w) = window {
            args.extend(["--camera-window", w]);
        }
        // Nothing to lock on: exit 2, the summary printed all the same.
        let v = json_with(&smf(&args), 2);
        assert_eq!(v["final_state"], "detecting", "{v}");
        assert_eq!(v["frames_processed"], 5, "{v}");
        assert_eq!(v["problems"].as_array().unwrap().len(), 0, "{v}");
        let rows = telemetry(&tele);
        assert_eq!(rows.len(), 5);
        // Noise only (no star catalogue): nothing to detect.
        for r in &rows {
            assert_eq!(r[col("candidates")], "0", "window {window:?}: {r:?}");
        }
    }
    server.stop();
}

#[test]
fn a_driver_killed_under_indiserver_is_a_lost_link_and_the_run_resumes() {
    let _cores = crate::common::two_cores();
    if !have_indiserver() {
        return;
    }
    let server = IndiServer::start(&[DRIVER]);
    let driver = server.drivers[0];
    let dir = tempfile::tempdir().unwrap();
    let tele = dir.path().join("t.csv");
    let child = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args([
            "headless",
            "--telemetry",
            tele.to_str().unwrap(),
            "--camera",
            &server.url("smfcouple Camera"),
            "--stage",
            &server.url("smfcouple Stage"),
            "--frames",
            "400",
            "--json",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Kill the driver once the loop holds.
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(&tele)
        .unwrap_or_default()
        .contains(",holding,")
    {
        assert!(Instant::now() < deadline, "the loop never held");
        std::thread::sleep(Duration::from_millis(50));
    }
    // SAFETY: the driver's pid, seen as indiserver's child.
    unsafe { libc::kill(driver as i32, libc::SIGKILL) };
    // indiserver starts it again.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut restarted = Vec::new();
    while Instant::now() < deadline {
        restarted = indiserver::children(server.child.id());
        if restarted.iter().any(|p| *p != driver) {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        restarted.iter().any(|p| *p != driver),
        "indiserver did not restart the driver"
    );
    let o = child.wait_with_output().unwrap();
    let v = json(&o);
    let events = v["events"].as_array().unwrap();
    let safe = events
        .iter()
        .find(|e| e["to"] == "safe")
        .unwrap_or_else(|| panic!("no safe state: {v}"));
    let why = safe["reason"].as_str().unwrap();
    assert!(
        why.contains("camera lost") || why.contains("stage link"),
        "{why}"
    );
    // The restarted driver's stage came up at home, away from where it
    // held: the references were identified again before aligning.
    let after: Vec<&str> = events
        .iter()
        .skip_while(|e| e["to"] != "safe")
        .filter_map(|e| e["to"].as_str())
        .collect();
    assert!(after.contains(&"references_on"), "{after:?}");
    // Resumed: it ends holding again.
    assert_eq!(v["final_state"], "holding", "{v}");
    // Frame times never run backwards, although the new driver's clock
    // started again from zero.
    let csv = std::fs::read_to_string(&tele).unwrap();
    let times: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert_eq!(times.len(), 400);
    assert!(times.windows(2).all(|w| w[1] > w[0]), "{times:?}");
    server.stop();
}

#[test]
fn chained_servers_camera_on_one_stage_on_the_other() {
    let _cores = crate::common::two_cores();
    if !have_indiserver() {
        return;
    }
    let devices = IndiServer::start(&[DRIVER]);
    // The stage reached through a second server that chains the first.
    let front = IndiServer::start(&[&format!("smfcouple Stage@127.0.0.1:{}", devices.port)]);
    let o = smf(&[
        "headless",
        "--camera",
        &devices.url("smfcouple Camera"),
        "--stage",
        &front.url("smfcouple Stage"),
        "--frames",
        "200",
        "--json",
    ]);
    let v = json(&o);
    assert_eq!(v["final_state"], "holding", "{v}");
    assert!(v["final_separation_mfd"].as_f64().unwrap() <= 0.11, "{v}");
    front.stop();
    devices.stop();
}
