//! `headless` under bad settings and faults: every bad value is refused
//! by name with a failing status, a run that ends safe or failed (or is
//! stopped by a signal) exits 3 and says why, the JSON summary carries the
//! run's events, and the README's `headless --stage` command holds.

use smfcouple::core::sim::scene::Scene;
use std::io::{BufRead, BufReader};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn smf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn refused(args: &[&str], want: &str) {
    let o = smf(args);
    assert!(!o.status.success(), "{args:?} was taken");
    assert!(stderr(&o).contains(want), "{args:?}: {}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{args:?}: {}", stderr(&o));
}

#[test]
fn bad_settings_are_refused_by_name() {
    for hz in ["1e-300", "0", "-5", "NaN", "inf", "1e12"] {
        let arg = format!("--paced-hz={hz}");
        refused(
            &["headless", "--frames", "5", &arg],
            "--paced-hz is a frame rate from",
        );
    }
    refused(
        &["headless", "--select", "nearest:NaN,NaN"],
        "nearest:X,Y takes finite pixel coordinates",
    );
    refused(
        &["headless", "--select", "nearest:inf,3"],
        "nearest:X,Y takes finite pixel coordinates",
    );
    let empty = tempfile::tempdir().unwrap();
    refused(
        &["headless", "--fits", empty.path().to_str().unwrap()],
        "no FITS frame to run over",
    );
    let junk = tempfile::tempdir().unwrap();
    std::fs::write(junk.path().join("a.fits"), b"not a FITS file at all").unwrap();
    refused(
        &["headless", "--fits", junk.path().to_str().unwrap()],
        "no FITS frame to run over",
    );
    refused(
        &["headless", "--unpaced", "--paced-hz", "20"],
        "--unpaced and --paced-hz contradict",
    );
}

#[test]
fn scenes_outside_the_travel_or_the_size_limits_are_refused() {
    let mut s = Scene::preset("single").unwrap();
    s.fiber_start.x = s.stage.travel_max + 10.0;
    let e = s.validate().unwrap_err().to_string();
    assert!(
        e.contains("fiber_start") && e.contains("outside the stage's travel"),
        "{e}"
    );
    let mut s = Scene::preset("single").unwrap();
    s.fiber_start.y = s.stage.travel_min - 1.0;
    assert!(s.validate().is_err());
    let mut s = Scene::preset("single").unwrap();
    s.size = 2048;
    s.turbulence.screen_size = 8192;
    let e = s.validate().unwrap_err().to_string();
    assert!(e.contains("size") && e.contains("1024"), "{e}");
    let mut s = Scene::preset("single").unwrap();
    s.turbulence.screen_size = 8192;
    let e = s.validate().unwrap_err().to_string();
    assert!(e.contains("screen_size") && e.contains("4096"), "{e}");
}

#[test]
fn an_index_beyond_the_candidates_fails_the_run_when_the_choice_is_due() {
    let o = smf(&[
        "headless",
        "--frames",
        "40",
        "--select",
        "index:999999",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["final_state"], "failed");
    let reason = v["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("automatic selection index:999999: only "),
        "{reason}"
    );
    // The failure is an event of the frame the choice was due on.
    let events = v["events"].as_array().unwrap();
    let last = events.last().unwrap();
    assert_eq!(last["to"], "failed");
    assert_eq!(last["frame"], 10);
    assert_eq!(last["reason"].as_str(), Some(reason));
    // And stderr says it as it happened, with the frame and its time.
    assert!(
        stderr(&o).contains("frame 10 t 0.500 s: detecting → failed (automatic selection"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn the_json_summary_carries_every_state_change() {
    let o = smf(&["headless", "--frames", "120", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let steps: Vec<(String, String)> = v["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["from"].as_str().unwrap().to_string(),
                e["to"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let want = [
        ("detecting", "target_selected"),
        ("target_selected", "references_on"),
        // Identified and aligning on the same frame: the log keeps the
        // state after each frame.
        ("references_on", "aligning"),
        ("aligning", "holding"),
    ];
    let got: Vec<(&str, &str)> = steps
        .iter()
        .map(|(a, b)| (a.as_str(), b.as_str()))
        .collect();
    assert!(
        got.len() >= want.len() && got[..want.len()] == want,
        "{got:?}"
    );
    assert_eq!(
        v["events"][3]["frame"], v["locked_at_frame"],
        "holding is the frame the summary locks at"
    );
    assert!(v["reason"].is_null());
    // The references lit for the hold are switched off at the end by
    // default, and left lit when asked.
    assert_eq!(v["references_lit_at_exit"], false);
    let o = smf(&[
        "headless",
        "--frames",
        "120",
        "--json",
        "--refs-at-exit",
        "leave",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["references_lit_at_exit"], true, "{}", stderr(&o));
}

/// SIGTERM (and SIGHUP) end a headless run with its summary, the stage
/// stopped, the signal in the events, and status 3.
#[test]
fn a_signal_ends_a_headless_run_with_its_summary() {
    for sig in ["-TERM", "-HUP"] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
            .args([
                "headless",
                "--frames",
                "1000000",
                "--paced-hz",
                "50",
                "--json",
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // The first state change is on stderr once the run is under way.
        let mut err = BufReader::new(child.stderr.take().unwrap());
        let mut line = String::new();
        err.read_line(&mut line).unwrap();
        assert!(line.contains("detecting → target_selected"), "{line}");
        let pid = child.id().to_string();
        assert!(
            Command::new("kill")
                .args([sig, &pid])
                .status()
                .unwrap()
                .success()
        );
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if t0.elapsed() > Duration::from_secs(30) {
                let _ = child.kill();
                panic!("{sig}: headless did not end");
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        assert_eq!(status.code(), Some(3), "{sig}");
        let mut out = String::new();
        std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut out).unwrap();
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        let name = format!("SIG{}", &sig[1..]);
        assert_eq!(v["reason"], format!("stopped by {name}"), "{v}");
        let last = v["events"].as_array().unwrap().last().unwrap().clone();
        assert_eq!(last["to"], "stopped");
        assert_eq!(v["frames_dropped"], 0);
    }
}

/// The README's command, against a server on the wall clock: the camera
/// is paced at its frame period and the loop holds.
#[test]
fn headless_over_a_wall_clock_stage_server_holds() {
    let _cores = crate::common::two_cores();
    let mut server = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args(["stage-server", "--listen", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(server.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    let addr = first.trim().rsplit(' ').next().unwrap().to_string();
    let url = format!("tcp://{addr}");
    let o = smf(&[
        "headless",
        "--stage",
        &url,
        "--frames",
        "150",
        "--stage-timeout-ms",
        "500",
        "--json",
    ]);
    server.kill().unwrap();
    server.wait().unwrap();
    assert!(server.try_wait().unwrap().is_some(), "the server ended");
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["final_state"], "holding", "{v}");
    assert!(v["final_separation_mfd"].as_f64().unwrap() < 0.2, "{v}");
}

/// A recording with a frame carrying a few NaN pixels (a pipeline's
/// bad-pixel mask): the frame is repaired and used, listed under
/// `problems`, and not counted as lost.
#[test]
fn a_frame_with_a_few_nan_pixels_is_repaired_not_lost() {
    use smfcouple::io::fits::{FitsReader, WriteOptions, write_frame};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let o = smf(&["simulate", "--frames", "12", "--out", out]);
    assert!(o.status.success(), "{}", stderr(&o));
    let path = dir.path().join("frame_00005.fits");
    let mut f = FitsReader::open(&path).unwrap().read_frame(0).unwrap();
    for (y, x) in [(3, 4), (100, 7), (200, 250)] {
        f.image[[y, x]] = f32::NAN;
    }
    write_frame(&path, &f, &WriteOptions::default()).unwrap();
    let o = smf(&["headless", "--fits", out, "--json"]);
    // Twelve frames are too few to lock: exit 2, with the summary printed.
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("the acquisition did not lock: the run ended"),
        "{}",
        stderr(&o)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["frames_processed"], 12, "{v}");
    assert_eq!(v["frames_produced"], 12, "{v}");
    assert_eq!(v["frames_dropped"], 0, "{v}");
    let problems = v["problems"].as_array().unwrap();
    assert_eq!(problems.len(), 1, "{v}");
    let p = problems[0].as_str().unwrap();
    assert!(
        p.contains("frame_00005.fits") && p.contains("3 blank (NaN or infinite) pixels repaired"),
        "{p}"
    );
}
