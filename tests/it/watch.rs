//! Watch mode: frames written one by one into a directory while the
//! watcher polls it, each first written partially, are all picked up, in
//! order, none read half.

use ndarray::Array2;
use smfcouple::core::acquire::State;
use smfcouple::core::frame::{Frame, FrameMeta};
use smfcouple::io::fits::{WriteOptions, write_frame};
use smfcouple::io::watch::{Arrival, Watcher};
use std::io::Write;
use std::sync::mpsc;
use std::time::{Duration, Instant};

const N: usize = 8;

/// Frame `k`: every pixel a known function of k, x and y.
fn frame(k: usize) -> Frame {
    let image = Array2::from_shape_fn((40, 48), |(y, x)| (1000 * k + 10 * x + y) as f32);
    Frame {
        meta: FrameMeta {
            index: k as u64,
            t: 0.05 * k as f64,
            exptime: 0.05,
            ..FrameMeta::default()
        },
        image,
        fields: Vec::new(),
    }
}

#[test]
fn frames_written_while_watching_all_arrive_whole() {
    let cam = tempfile::tempdir().unwrap();
    let staging = tempfile::tempdir().unwrap();
    let dir = cam.path().to_path_buf();
    let mut watcher = Watcher::new(&dir).unwrap();
    let (polled_tx, polled_rx) = mpsc::channel::<()>();

    // The "camera": for each frame, write the first part of the file,
    // wait for the watcher to look at it twice, then the rest.
    let writer = std::thread::spawn(move || {
        for k in 0..N {
            let full_path = staging.path().join("f.fits");
            write_frame(&full_path, &frame(k), &WriteOptions::default()).unwrap();
            let bytes = std::fs::read(&full_path).unwrap();
            let target = dir.join(format!("cam_{k:03}.fits"));
            let mut f = std::fs::File::create(&target).unwrap();
            // Header and part of the data.
            f.write_all(&bytes[..2880 + 3000]).unwrap();
            f.flush().unwrap();
            // Two polls see it at this size: stable, yet cut short.
            for _ in 0..3 {
                let _ = polled_rx.recv_timeout(Duration::from_secs(5));
            }
            f.write_all(&bytes[2880 + 3000..]).unwrap();
            f.flush().unwrap();
        }
    });

    let mut got: Vec<Frame> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    while got.len() < N && Instant::now() < deadline {
        for a in watcher.poll() {
            match a {
                Arrival::Frame(f) => got.push(*f),
                Arrival::Problem(p) | Arrival::Repaired(p) => panic!("unexpected problem: {p}"),
            }
        }
        let _ = polled_tx.send(());
        std::thread::sleep(Duration::from_millis(5));
    }
    writer.join().unwrap();
    // Nothing more turns up later.
    for _ in 0..3 {
        assert!(watcher.poll().is_empty());
    }
    assert_eq!(got.len(), N, "frames lost");
    for (k, f) in got.iter().enumerate() {
        assert_eq!(f.meta.index, k as u64);
        assert_eq!(f.image, frame(k).image, "frame {k} read half");
    }
    assert_eq!(watcher.files_taken(), N);
}

#[test]
fn a_bad_file_is_reported_once_and_watching_goes_on() {
    let cam = tempfile::tempdir().unwrap();
    let mut w = Watcher::new(cam.path()).unwrap();
    std::fs::write(cam.path().join("junk.fits"), "not an image\n".repeat(400)).unwrap();
    write_frame(
        cam.path().join("good.fits"),
        &frame(1),
        &WriteOptions::default(),
    )
    .unwrap();
    // First poll: sizes noted; second: both stable and read.
    assert!(w.poll().is_empty());
    let arrivals = w.poll();
    assert_eq!(arrivals.len(), 2);
    match &arrivals[0] {
        Arrival::Frame(f) => assert_eq!(f.image, frame(1).image),
        other => panic!("{other:?}"),
    }
    match &arrivals[1] {
        Arrival::Problem(p) => assert!(p.contains("junk.fits: not a FITS file"), "{p}"),
        other => panic!("{other:?}"),
    }
    assert!(w.poll().is_empty());
    assert!(Watcher::new(cam.path().join("nope")).is_err());
}

/// The replay driver over a watched directory: frames that land are
/// replayed through the sequence like an archive's.
#[test]
fn watched_frames_feed_the_replay() {
    use smfcouple::core::acquire::AcquireConfig;
    use smfcouple::core::closed_loop::Script;
    use smfcouple::core::replay::ReplayLoop;
    use smfcouple::tui::replay::{Replayer, Source};
    let cam = tempfile::tempdir().unwrap();
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames/single");
    let source = Source::Watch {
        watcher: Watcher::new(cam.path()).unwrap(),
        frames: Vec::new(),
        follow: false,
    };
    let rl = ReplayLoop::new(AcquireConfig::default(), Script::default()).unwrap();
    let mut r = Replayer::new(source, rl);
    assert!(r.seek(0).is_none());
    for k in 0..3 {
        let name = format!("frame_{k:05}.fits");
        std::fs::copy(src.join(&name), cam.path().join(&name)).unwrap();
    }
    assert!(r.source.refresh().is_empty());
    assert_eq!(r.source.len(), 0); // sizes noted, not yet stable
    assert!(r.source.refresh().is_empty());
    assert_eq!(r.source.len(), 3);
    let u = r.seek(2).unwrap();
    assert_eq!(u.frame.meta.index, 2);
    let info = u.replay.unwrap();
    assert!(info.watching);
    assert_eq!((info.position, info.len), (2, 3));
    assert!(!u.snapshot.candidates.is_empty());
}

/// `headless --watch DIR`: the whole pipeline (runtime, core, telemetry)
/// on frames a camera writes into a directory while it runs, each first
/// written in part; it takes every frame once, whole, in order, and makes
/// the same decisions as `headless --fits` over the finished directory.
#[test]
fn headless_watch_follows_a_camera_like_a_replay_of_its_files() {
    use smfcouple::commands::headless::{self, Args};
    const K: usize = 45;
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames/single");
    let cam = tempfile::tempdir().unwrap();
    let dir = cam.path().to_path_buf();
    let writer = std::thread::spawn(move || {
        for k in 0..K {
            let name = format!("frame_{k:05}.fits");
            let bytes = std::fs::read(src.join(&name)).unwrap();
            let mut f = std::fs::File::create(dir.join(&name)).unwrap();
            f.write_all(&bytes[..bytes.len() / 2]).unwrap();
            f.flush().unwrap();
            std::thread::sleep(Duration::from_millis(if k % 5 == 0 { 60 } else { 2 }));
            f.write_all(&bytes[bytes.len() / 2..]).unwrap();
            f.flush().unwrap();
        }
    });
    let watched = headless::execute(&Args {
        watch: Some(cam.path().to_path_buf()),
        frames: K,
        ..Args::default()
    })
    .unwrap();
    writer.join().unwrap();
    assert!(
        watched.summary.problems.is_empty(),
        "{:?}",
        watched.summary.problems
    );
    assert_eq!(watched.summary.frames_produced, K as u64);
    assert_eq!(watched.summary.telemetry_rows, K as u64);
    let idx: Vec<u64> = watched.rows.iter().map(|r| r.frame).collect();
    assert_eq!(idx, (0..K as u64).collect::<Vec<_>>());
    let replayed = headless::execute(&Args {
        fits: Some(cam.path().to_str().unwrap().to_string()),
        ..Args::default()
    })
    .unwrap();
    let csv = |rows: &[smfcouple::core::telemetry::TelemetryRow]| {
        rows.iter().map(|r| r.csv()).collect::<Vec<_>>()
    };
    assert_eq!(csv(&watched.rows), csv(&replayed.rows));
    // The sequence ran on them: identified by frame 44.
    assert!(
        watched
            .rows
            .iter()
            .any(|r| r.state == State::Identified || r.state == State::Aligning)
    );
}

/// Following a camera (the default of `replay --watch`): playing never
/// falls behind; when more than FOLLOW_SLACK frames wait it jumps to the
/// newest and counts what it skipped. `--all` takes every frame.
#[test]
fn following_the_newest_frame_skips_and_counts() {
    use smfcouple::core::acquire::AcquireConfig;
    use smfcouple::core::closed_loop::Script;
    use smfcouple::core::replay::ReplayLoop;
    use smfcouple::tui::replay::{FOLLOW_SLACK, Replayer, Source};
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames/single");
    let land = |dir: &std::path::Path, ks: std::ops::Range<usize>| {
        for k in ks {
            let name = format!("frame_{k:05}.fits");
            std::fs::copy(src.join(&name), dir.join(&name)).unwrap();
        }
    };
    for follow in [true, false] {
        let cam = tempfile::tempdir().unwrap();
        let source = Source::Watch {
            watcher: Watcher::new(cam.path()).unwrap(),
            frames: Vec::new(),
            follow,
        };
        let rl = ReplayLoop::new(AcquireConfig::default(), Script::default()).unwrap();
        let mut r = Replayer::new(source, rl);
        land(cam.path(), 0..12);
        r.source.refresh();
        r.source.refresh();
        assert_eq!(r.source.len(), 12);
        let u = r.play_next().unwrap();
        let info = u.replay.clone().unwrap();
        if follow {
            // It starts at the camera's newest frame.
            assert_eq!(u.frame.meta.index, 11);
            assert_eq!((info.following, info.skipped), (true, 11));
            assert!(
                u.messages
                    .iter()
                    .any(|m| m.1.contains("skipped to its newest frame"))
            );
        } else {
            assert_eq!(u.frame.meta.index, 0);
            assert_eq!((info.following, info.skipped), (false, 0));
        }
        // Within the slack it takes the frames as they come.
        land(cam.path(), 12..12 + FOLLOW_SLACK);
        r.source.refresh();
        r.source.refresh();
        let shown_before = r.info().position;
        let u = r.play_next().unwrap();
        assert_eq!(u.replay.unwrap().position, shown_before + 1);
        // Five more land at once: followed, it jumps again.
        land(cam.path(), 12 + FOLLOW_SLACK..19);
        r.source.refresh();
        r.source.refresh();
        let u = r.play_next().unwrap();
        let info = u.replay.unwrap();
        if follow {
            assert_eq!(info.position, 18);
            assert_eq!(info.skipped, 11 + 5);
        } else {
            assert_eq!(info.position, 2);
            assert_eq!(info.skipped, 0);
        }
    }
}
