//! Replays against live runs: a float32 recording replayed headless makes
//! the live run's decisions again (same target, same references,
//! separations to 1e-6), and the compressed 16-bit sample sequences agree
//! with the telemetry recorded beside them within 0.02 px.

use smfcouple::commands::headless::{self, Args, build_replay};
use smfcouple::core::acquire::AcquireConfig;
use smfcouple::core::closed_loop::{ClosedLoop, Script};
use smfcouple::core::replay::{ReplayLoop, would_send};
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::telemetry::TelemetryRow;
use smfcouple::io::archive::Archive;
use smfcouple::io::fits::WriteOptions;
use smfcouple::io::record::{Recorder, TELEMETRY_FILE};
use std::path::Path;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a.is_nan() && b.is_nan()) || (a - b).abs() <= tol
}

fn assert_rows(live: &TelemetryRow, replay: &TelemetryRow, tol: f64) {
    let k = live.frame;
    assert_eq!(live.frame, replay.frame);
    assert_eq!(live.state, replay.state, "frame {k}");
    assert_eq!(live.refs_on, replay.refs_on, "frame {k}");
    assert_eq!(live.tracking, replay.tracking, "frame {k}");
    assert_eq!(live.candidates, replay.candidates, "frame {k}");
    for (name, a, b) in [
        ("t", live.t, replay.t),
        ("star_x", live.star_x, replay.star_x),
        ("star_y", live.star_y, replay.star_y),
        ("fiber_x", live.fiber_x, replay.fiber_x),
        ("fiber_y", live.fiber_y, replay.fiber_y),
        ("separation_px", live.separation_px, replay.separation_px),
        ("true_fiber_x", live.true_fiber_x, replay.true_fiber_x),
        ("true_fiber_y", live.true_fiber_y, replay.true_fiber_y),
    ] {
        assert!(close(a, b, tol), "frame {k} {name}: live {a}, replay {b}");
    }
}

#[test]
fn float32_recording_reproduces_the_live_run() {
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::preset("single").unwrap();
    let mut live = ClosedLoop::new(
        scene.clone(),
        1,
        AcquireConfig::default(),
        Script::default(),
    )
    .unwrap();
    let mut rec = Recorder::create(dir.path(), WriteOptions::default()).unwrap();
    let mut rows = Vec::new();
    // Identification at 35, holding at 68: 80 frames see the whole story.
    for _ in 0..80 {
        let (frame, row) = live.step();
        rec.record(&frame, &row).unwrap();
        rows.push(row);
    }
    rec.finish().unwrap();
    assert!(dir.path().join(TELEMETRY_FILE).exists());

    let mut archive = Archive::open(dir.path().to_str().unwrap()).unwrap();
    assert_eq!(archive.len(), 80);
    let mut rl: ReplayLoop = build_replay(
        &archive,
        &scene,
        AcquireConfig::default(),
        Script::default(),
    )
    .unwrap();
    let mut sent = Vec::new();
    for (k, live_row) in rows.iter().enumerate() {
        let frame = archive.read(k).unwrap();
        let row = rl.step(&frame);
        assert_rows(live_row, &row, 1e-6);
        // Coupling from the recorded complex fields.
        assert!(close(live_row.eta, row.eta, 1e-6), "frame {k} eta");
        assert!(close(live_row.r, row.r, 1e-6), "frame {k} R");
        assert!(close(live_row.vx, row.vx, 1e-6), "frame {k} vx");
        sent.extend(would_send(&rl.last_effects));
    }
    assert_eq!(rows[79].state, "holding");
    // Same target, same references, same inferred fiber.
    let (a, b) = (live.acq.asterism().unwrap(), rl.acq.asterism().unwrap());
    for i in 0..3 {
        assert!(a.refs[i].centroid.dist(b.refs[i].centroid) < 1e-9);
    }
    assert!(a.fiber.dist(b.fiber) < 1e-9);
    let (ta, tb) = (
        live.acq.snapshot().target.as_ref().unwrap(),
        rl.acq.snapshot().target.as_ref().unwrap(),
    );
    assert!(ta.aim.dist(tb.aim) < 1e-9);
    // What would have been sent: the references switched on, then
    // velocity commands.
    assert_eq!(sent.first().map(String::as_str), Some("references on"));
    assert!(sent.iter().any(|s| s.starts_with("stage velocity")));
}

#[test]
fn rewinding_a_replay_gives_the_same_frames_again() {
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::preset("single").unwrap();
    let mut live = ClosedLoop::new(
        scene.clone(),
        3,
        AcquireConfig::default(),
        Script::default(),
    )
    .unwrap();
    let opts = WriteOptions::default();
    let mut rec = Recorder::create(dir.path(), opts).unwrap();
    rec.fields = false;
    for _ in 0..45 {
        let (frame, row) = live.step();
        rec.record(&frame, &row).unwrap();
    }
    rec.finish().unwrap();
    let mut archive = Archive::open(dir.path().to_str().unwrap()).unwrap();
    let mut rl = build_replay(
        &archive,
        &scene,
        AcquireConfig::default(),
        Script::default(),
    )
    .unwrap();
    let first: Vec<TelemetryRow> = (0..45)
        .map(|k| rl.step(&archive.read(k).unwrap()))
        .collect();
    rl.rewind().unwrap();
    for (k, want) in first.iter().enumerate() {
        let again = rl.step(&archive.read(k).unwrap());
        assert_rows(want, &again, 0.0);
    }
}

/// Parses a telemetry CSV written by the recorder.
fn read_csv(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(TelemetryRow::CSV_HEADER));
    lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

fn sample_agrees(name: &str, frames: usize) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("sample-frames")
        .join(name);
    let recorded = read_csv(&dir.join(TELEMETRY_FILE));
    let out = headless::execute(&Args {
        fits: Some(dir.to_str().unwrap().to_string()),
        ..Args::default()
    })
    .unwrap();
    assert!(
        out.summary.problems.is_empty(),
        "{:?}",
        out.summary.problems
    );
    assert_eq!(out.rows.len(), recorded.len());
    assert_eq!(out.rows.len(), frames);
    let header: Vec<&str> = TelemetryRow::CSV_HEADER.split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let mut worst: f64 = 0.0;
    for (row, rec) in out.rows.iter().zip(&recorded) {
        let k = row.frame;
        assert_eq!(rec[col("state")], row.state, "frame {k}");
        assert_eq!(rec[col("refs_on")], row.refs_on.to_string(), "frame {k}");
        for (n, v) in [
            ("star_x", row.star_x),
            ("star_y", row.star_y),
            ("fiber_x", row.fiber_x),
            ("fiber_y", row.fiber_y),
            ("separation_px", row.separation_px),
        ] {
            let want: f64 = rec[col(n)].parse().unwrap();
            assert!(
                close(want, v, 0.02),
                "frame {k} {n}: live {want}, replay {v}"
            );
            if want.is_finite() {
                worst = worst.max((want - v).abs());
            }
        }
    }
    assert_eq!(out.summary.summary.final_state, "holding");
    println!("{name}: worst position difference {worst:.4} px");
}

#[test]
fn sample_single_agrees_with_its_live_run() {
    sample_agrees("single", 200);
}

#[test]
fn sample_binary_agrees_with_its_live_run() {
    sample_agrees("binary", 100);
}
