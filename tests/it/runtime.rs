//! The runtime's task graph: the same telemetry as the synchronous closed
//! loop, every frame from the source processed in order under a paced
//! camera, the display allowed to skip and the telemetry not.

use smfcouple::core::acquire::AcquireConfig;
use smfcouple::core::acquire::State;
use smfcouple::core::closed_loop::{ClosedLoop, Script};
use smfcouple::core::frame::{Frame, Point};
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::sim::simulator::Simulator;
use smfcouple::core::telemetry::TelemetryRow;
use smfcouple::runtime::{RunReport, Runtime, RuntimeConfig, Source, spawn_counting_display};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn run(source: Source, cfg: RuntimeConfig) -> RunReport {
    rt().block_on(async {
        let run = Runtime::start(source, cfg).await.unwrap();
        let display = spawn_counting_display(&run);
        let rep = run.finish().await.unwrap();
        display.await.unwrap();
        rep
    })
}

fn csv(rows: &[TelemetryRow]) -> Vec<String> {
    rows.iter().map(|r| r.csv()).collect()
}

#[test]
fn in_process_lockstep_gives_the_closed_loop_telemetry_bit_for_bit() {
    for seed in [1u64, 7] {
        let scene = Scene::preset("single").unwrap();
        let mut cl = ClosedLoop::new(
            scene.clone(),
            seed,
            AcquireConfig::default(),
            Script::default(),
        )
        .unwrap();
        let expected = cl.run(150);
        let sim = Simulator::new(scene, seed).unwrap();
        let rep = run(
            Source::Simulator(Box::new(sim)),
            RuntimeConfig {
                frames: 150,
                ..RuntimeConfig::default()
            },
        );
        assert_eq!(rep.produced, 150);
        assert_eq!(rep.processed, 150);
        assert_eq!(rep.frames_dropped(), 0);
        // Bit for bit: the rows with all their digits, and the raw floats.
        assert_eq!(csv(&rep.rows), csv(&expected), "seed {seed}");
        for (a, b) in rep.rows.iter().zip(&expected) {
            assert_eq!(a.true_fiber_x.to_bits(), b.true_fiber_x.to_bits());
            assert_eq!(a.vx.to_bits(), b.vx.to_bits());
            assert_eq!(a.eta.to_bits(), b.eta.to_bits());
        }
        assert_eq!(
            rep.rows.last().unwrap().state,
            State::Holding,
            "seed {seed}"
        );
        assert_eq!(
            rep.final_phase.name(),
            "holding",
            "the report's phase is the core's"
        );
        // Stage commands went through the stage task: one per closed-loop
        // frame but the one on which identification closed the loop.
        let closed = expected
            .iter()
            .filter(|r| r.state == State::Aligning || r.state == State::Holding)
            .count();
        assert!(
            rep.latencies_ms.len() + 1 >= closed,
            "{} commands, {closed} closed-loop frames",
            rep.latencies_ms.len()
        );
    }
}

#[test]
fn paced_1khz_camera_loses_no_frame_and_telemetry_has_every_one() {
    // 1 s of a 1 kHz camera with 1 ms frames, free-running, with a frame
    // channel of only 2 frames: the detection phase (several ms a frame)
    // holds the camera back through back-pressure instead of dropping.
    let mut scene = Scene::preset("single").unwrap();
    scene.set_frame_period(1e-3);
    let sim = Simulator::new(scene, 3).unwrap();
    let n = 1000;
    let rep = run(
        Source::Simulator(Box::new(sim)),
        RuntimeConfig {
            frames: n,
            paced_hz: Some(1000.0),
            lockstep: false,
            capacity: 2,
            ..RuntimeConfig::default()
        },
    );
    println!(
        "produced {} processed {} shown {} late {} max lag {:.1} ms",
        rep.produced, rep.processed, rep.shown, rep.late_frames, rep.max_lag_ms
    );
    assert_eq!(rep.produced, n as u64);
    assert_eq!(rep.processed, n as u64);
    assert_eq!(rep.telemetry_rows, n as u64);
    assert_eq!(rep.frames_dropped(), 0);
    let idx: Vec<u64> = rep.rows.iter().map(|r| r.frame).collect();
    assert_eq!(
        idx,
        (0..n as u64).collect::<Vec<_>>(),
        "every frame, in order"
    );
    assert!(rep.shown >= 1 && rep.shown <= rep.processed);
    // The loop closes on the 1 ms frames too.
    assert!(
        rep.rows
            .iter()
            .any(|r| r.state == State::Aligning || r.state == State::Holding),
        "never aligned"
    );
}

#[test]
fn cycled_frames_are_renumbered_and_the_display_may_skip() {
    let scene = Scene::preset("single").unwrap();
    let mut sim = Simulator::new(scene, 5).unwrap();
    let frames: Vec<Frame> = (0..6)
        .map(|i| {
            let mut f = sim.step();
            // Tag each source frame so the telemetry shows which it was.
            f.meta.fiber = Some(Point::new(i as f64, 0.0));
            f
        })
        .collect();
    let n = 40;
    let rep = run(
        Source::Cycle {
            frames,
            repeat_from: 2,
            period: 0.01,
        },
        RuntimeConfig {
            frames: n,
            capacity: 1,
            lockstep: false,
            script: Script {
                select_at: u64::MAX,
                confirm_at: u64::MAX,
                ..Script::default()
            },
            ..RuntimeConfig::default()
        },
    );
    assert_eq!(rep.processed, n as u64);
    assert_eq!(rep.rows.len(), n);
    for (k, r) in rep.rows.iter().enumerate() {
        assert_eq!(r.frame, k as u64);
        assert!((r.t - k as f64 * 0.01).abs() < 1e-12);
    }
    // 0 1 2 3 4 5, then 2 3 4 5 over and over.
    let which: Vec<f64> = rep.rows.iter().map(|r| r.true_fiber_x).collect();
    let expected: Vec<f64> = (0..n)
        .map(|k| if k < 6 { k } else { 2 + (k - 6) % 4 } as f64)
        .collect();
    assert_eq!(which, expected);
    assert!(rep.shown <= rep.processed);
}

#[test]
fn bad_settings_are_refused_with_the_field_named() {
    let scene = Scene::preset("single").unwrap();
    let err = rt().block_on(async {
        let sim = Simulator::new(scene, 1).unwrap();
        Runtime::start(
            Source::Simulator(Box::new(sim)),
            RuntimeConfig {
                paced_hz: Some(-5.0),
                ..RuntimeConfig::default()
            },
        )
        .await
        .err()
        .unwrap()
    });
    assert!(err.to_string().contains("paced_hz"), "{err}");
    let err = rt().block_on(async {
        Runtime::start(
            Source::Cycle {
                frames: Vec::new(),
                repeat_from: 0,
                period: 0.05,
            },
            RuntimeConfig::default(),
        )
        .await
        .err()
        .unwrap()
    });
    assert!(err.to_string().contains("cycle"), "{err}");
}

/// The interface's link onto the runtime (`tui::live`, what `run` uses):
/// a slow interface skips frames (counted) but the telemetry and the
/// recording have every one, the updates it gets are in order with the
/// runtime's counters, pause holds the camera and the same seed gives the
/// closed loop's telemetry.
#[test]
fn live_interface_skips_frames_but_the_recording_has_every_one() {
    use smfcouple::io::record::{Recorder, TELEMETRY_FILE};
    use smfcouple::runtime::Counters;
    use smfcouple::tui::driver::Control;
    use smfcouple::tui::live::Live;
    use std::time::Duration;
    let scene = Scene::preset("single").unwrap();
    let n = 120;
    let expected = ClosedLoop::new(
        scene.clone(),
        4,
        AcquireConfig::default(),
        Script::default(),
    )
    .unwrap()
    .run(n);
    let dir = tempfile::tempdir().unwrap();
    let rec = Recorder::create(dir.path(), Default::default()).unwrap();
    let sim = Simulator::new(scene, 4).unwrap();
    let live = Live::start(
        sim,
        RuntimeConfig {
            frames: n,
            recorder: Some(rec),
            ..RuntimeConfig::default()
        },
    )
    .unwrap();
    let control = live.control().unwrap();
    let counters = live.counters().unwrap();
    let mut seen = Vec::new();
    let mut last_stats = None;
    // A slow interface, slow by construction whatever the machine's speed:
    // after its first update it reads nothing more until the display queue
    // has overflowed (or the run is over, which with 120 frames against a
    // queue of a few would be a failure below).
    while let Ok(u) = live.link.updates.recv() {
        assert_eq!(u.telemetry.frame, u.snapshot.frame);
        assert!(u.stats.processed > u.snapshot.frame);
        seen.push(u.snapshot.frame);
        last_stats = Some(u.stats);
        if seen.len() == 1 {
            let deadline = std::time::Instant::now() + Duration::from_secs(120);
            while Counters::get(&counters.display_dropped) == 0
                && Counters::get(&counters.processed) < n as u64
                && std::time::Instant::now() < deadline
            {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        if seen.len() == 5 {
            // Paused: the source checks before each frame, so at most the
            // frame it was making when asked is still finished, however
            // slow the machine.
            control.pause(true);
            let a = Counters::get(&counters.produced);
            std::thread::sleep(Duration::from_millis(200));
            let b = Counters::get(&counters.produced);
            assert!(b <= a + 1, "paused at {a}, then {b} frames made");
            live.link.control.send(Control::Pause(false)).unwrap();
        }
    }
    let stats = last_stats.unwrap();
    let rep = live.finish(None).unwrap();
    assert_eq!(rep.produced, n as u64);
    assert_eq!(rep.processed, n as u64);
    assert_eq!(rep.telemetry_rows, n as u64);
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "in order: {seen:?}");
    assert!(seen.len() < n, "the slow interface skipped frames");
    assert!(stats.display_dropped > 0);
    assert_eq!(rep.shown as usize, seen.len());
    // Every frame recorded, and its telemetry is the closed loop's.
    let files = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".fits")
        })
        .count();
    assert_eq!(files, n);
    let csv_text = std::fs::read_to_string(dir.path().join(TELEMETRY_FILE)).unwrap();
    let lines: Vec<&str> = csv_text.lines().skip(1).collect();
    assert_eq!(lines, csv(&expected));
}

/// The reference fibers are lit while the loop holds; when the run ends,
/// by its last frame or from outside (the operator lost, a signal), they
/// are left as `refs_at_exit` says, and the simulated plant really has them so.
#[test]
fn the_references_are_left_as_configured_when_the_run_ends() {
    use smfcouple::runtime::RefsAtExit;
    let holding = |refs_at_exit, stop_at: Option<u64>| {
        let sim = Simulator::new(Scene::preset("single").unwrap(), 1).unwrap();
        rt().block_on(async {
            let run = Runtime::start(
                Source::Simulator(Box::new(sim)),
                RuntimeConfig {
                    frames: 150,
                    refs_at_exit,
                    ..RuntimeConfig::default()
                },
            )
            .await
            .unwrap();
            let mut view = run.display.clone();
            if let Some(k) = stop_at {
                // End it from outside once the loop holds, as a lost
                // terminal does.
                while view.changed().await.is_ok() {
                    let v = view.borrow_and_update().clone();
                    if let Some(v) = v
                        && v.frame.meta.index >= k
                    {
                        assert!(v.snapshot.refs_on, "references lit while holding");
                        run.control.stop_because("operator lost");
                        break;
                    }
                }
            }
            let rep = run.finish().await.unwrap();
            (rep.refs_at_exit, rep.rows.last().map(|r| r.state))
        })
    };
    // The whole run: it ends holding, references lit until the end.
    assert_eq!(
        holding(RefsAtExit::Leave, None),
        (Some(true), Some(State::Holding))
    );
    assert_eq!(
        holding(RefsAtExit::Off, None),
        (Some(false), Some(State::Holding))
    );
    // Ended from outside while holding.
    let (off, _) = holding(RefsAtExit::Off, Some(120));
    assert_eq!(off, Some(false));
    let (left, _) = holding(RefsAtExit::Leave, Some(120));
    assert_eq!(left, Some(true));
}
