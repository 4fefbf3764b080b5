//! Replays against live runs: a float32 recording replayed headless makes
//! the live run's decisions again (same target, same references,
//! separations to 1e-6), and the compressed 16-bit sample sequences agree
//! with the telemetry recorded beside them within 0.02 px.

use smfcouple::commands::headless::{self, Args, build_replay};
use smfcouple::core::acquire::AcquireConfig;
use smfcouple::core::acquire::State;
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
    assert_eq!(rows[79].state, State::Holding);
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
    // Columns are only ever appended: a recording made before the newer
    // ones has a prefix of today's header, and its columns keep their
    // places.
    let header = lines.next().unwrap_or_default();
    assert!(
        TelemetryRow::CSV_HEADER.starts_with(header) && !header.is_empty(),
        "{header}"
    );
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
        assert_eq!(rec[col("state")], row.state.name(), "frame {k}");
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
    assert_eq!(out.summary.summary.final_state, Some(State::Holding));
    println!("{name}: worst position difference {worst:.4} px");
}

#[test]
fn sample_single_agrees_with_its_live_run() {
    sample_agrees("single", 120);
}

#[test]
fn sample_binary_agrees_with_its_live_run() {
    sample_agrees("binary", 100);
}

// ---- the replay driver and the interface's replay keys ----

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use smfcouple::tui::app::{App, Request};
use smfcouple::tui::driver::Control;
use smfcouple::tui::image_view::RenderMode;
use smfcouple::tui::keys;
use smfcouple::tui::layout;
use smfcouple::tui::replay::{ReplayControl, Replayer, Source, region_path, write_overlay_regions};
use smfcouple::tui::style_map::buffer_text;
use smfcouple::tui::theme::Theme;

fn sample_replayer() -> Replayer {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames/single");
    let archive = Archive::open(dir.to_str().unwrap()).unwrap();
    let scene = Scene::preset("single").unwrap();
    let rl = build_replay(
        &archive,
        &scene,
        AcquireConfig::default(),
        Script::default(),
    )
    .unwrap();
    Replayer::new(Source::Archive(archive), rl)
}

fn press(app: &mut App, code: KeyCode) -> Vec<Request> {
    let m = match code {
        KeyCode::Char(c) if c.is_ascii_uppercase() => KeyModifiers::SHIFT,
        _ => KeyModifiers::NONE,
    };
    app.handle_key(&KeyEvent::new(code, m))
}

/// Requests of the interface, carried to the replayer as the terminal
/// loop does; the update shown after them.
fn obey(r: &mut Replayer, app: &mut App, reqs: Vec<Request>) {
    for q in reqs {
        let c = match q {
            Request::Replay(rc) => Control::Replay(rc),
            Request::Command(c) => Control::Command(c),
            Request::Pause(p) => Control::Pause(p),
            other => panic!("unexpected {other:?}"),
        };
        if let Some(u) = r.control(c).unwrap() {
            app.on_update(u);
        }
    }
}

#[test]
fn replay_keys_step_jump_and_show_the_header_keys() {
    let mut r = sample_replayer();
    let mut app = App::new(Theme::default(), true, RenderMode::HalfBlock);
    app.on_update(r.seek(0).unwrap());
    let info = app.replay.clone().unwrap();
    assert_eq!((info.position, info.len), (0, 120));

    // Forward, back, last, first, jump to 68.
    let step = |app: &mut App, r: &mut Replayer, code| {
        let q = press(app, code);
        obey(r, app, q);
        app.replay.as_ref().unwrap().position
    };
    assert_eq!(step(&mut app, &mut r, KeyCode::Right), 1);
    assert_eq!(step(&mut app, &mut r, KeyCode::Char('.')), 2);
    assert_eq!(step(&mut app, &mut r, KeyCode::Left), 1);
    assert_eq!(step(&mut app, &mut r, KeyCode::Char('G')), 119);
    assert_eq!(app.phase().name(), "holding");
    assert_eq!(step(&mut app, &mut r, KeyCode::Char('g')), 0);
    assert_eq!(app.phase().name(), "detecting");
    assert!(press(&mut app, KeyCode::Char(':')).is_empty());
    for c in "68".chars() {
        assert!(press(&mut app, KeyCode::Char(c)).is_empty());
    }
    let q = press(&mut app, KeyCode::Enter);
    assert_eq!(q, vec![Request::Replay(ReplayControl::Goto(68))]);
    obey(&mut r, &mut app, q);
    assert_eq!(app.replay.as_ref().unwrap().position, 68);
    // The recording's own telemetry says holding from frame 68.
    assert_eq!(app.phase().name(), "holding");
    assert_eq!(app.frame.as_ref().unwrap().meta.index, 68);

    // Speed doubles and halves within its limits.
    let q = press(&mut app, KeyCode::Char(']'));
    obey(&mut r, &mut app, q);
    assert_eq!(app.replay.as_ref().unwrap().speed, 2.0);
    for _ in 0..10 {
        let q = press(&mut app, KeyCode::Char('['));
        obey(&mut r, &mut app, q);
    }
    assert_eq!(app.replay.as_ref().unwrap().speed, 0.125);

    // The panel: frame number, time, EXPTIME, REFSON, FIBERX/Y (1-based,
    // as in the header) and what would be sent.
    let f = app.frame.clone().unwrap();
    let mut term = Terminal::new(TestBackend::new(140, 44)).unwrap();
    term.draw(|fr| layout::draw(&mut app, fr)).unwrap();
    let text = buffer_text(term.backend().buffer());
    assert!(text.contains("68/119"), "{text}");
    assert!(text.contains("t 3.400 s  EXPTIME 0.050 s"), "{text}");
    let fiber = f.meta.fiber.unwrap();
    let want = format!(
        "REFSON   T  FIBERX/Y {:.2}/{:.2}",
        fiber.x + 1.0,
        fiber.y + 1.0
    );
    assert!(text.contains(&want), "{want} not in {text}");
    assert!(text.contains("send stage velocity ("), "{text}");
    // Wrapped under its label, not cut: the end of the command is there.
    let send = app.replay.as_ref().unwrap().would_send.join("; ");
    let tail = send.split(' ').next_back().unwrap();
    assert!(
        send.ends_with("px/s") && text.contains(tail),
        "{send:?} in {text}"
    );
    let panel: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.contains("would    send"))
        .take(3)
        .collect();
    assert!(panel.len() >= 2 && panel[1].contains("px/s"), "{panel:?}");
    // The footer offers the replay keys.
    assert!(text.contains("frame") && text.contains("goto"), "{text}");
    assert!(keys::help_lines_for(true).len() > keys::help_lines().len());
}

#[test]
fn replay_keys_do_nothing_on_a_live_source() {
    let mut app = App::new(Theme::default(), true, RenderMode::HalfBlock);
    assert!(press(&mut app, KeyCode::Right).is_empty());
    assert!(press(&mut app, KeyCode::Char('w')).is_empty());
    assert!(!matches!(app.modal, smfcouple::tui::app::Modal::Jump(_)));
}

#[test]
fn region_key_writes_the_overlays_beside_the_frame() {
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames/single");
    for k in 0..3 {
        let name = format!("frame_{k:05}.fits");
        std::fs::copy(src.join(&name), dir.path().join(&name)).unwrap();
    }
    let archive = Archive::open(dir.path().to_str().unwrap()).unwrap();
    let scene = Scene::preset("single").unwrap();
    let rl = build_replay(
        &archive,
        &scene,
        AcquireConfig::default(),
        Script::default(),
    )
    .unwrap();
    let mut r = Replayer::new(Source::Archive(archive), rl);
    let mut app = App::new(Theme::default(), true, RenderMode::HalfBlock);
    app.on_update(r.seek(2).unwrap());
    assert_eq!(
        press(&mut app, KeyCode::Char('w')),
        vec![Request::WriteRegions]
    );
    let path = write_overlay_regions(&app).unwrap();
    assert_eq!(path, dir.path().join("frame_00002.reg"));
    assert_eq!(region_path(app.frame.as_ref().unwrap()).unwrap(), path);
    let text = std::fs::read_to_string(&path).unwrap();
    let snap = app.snapshot.as_ref().unwrap();
    assert!(!snap.candidates.is_empty());
    // One circle per candidate at its 1-based centroid.
    let c = snap.candidates[0].centroid;
    let want = format!("circle({:.3},{:.3}", c.x + 1.0, c.y + 1.0);
    assert!(text.contains("image"), "{text}");
    assert!(
        text.lines().filter(|l| l.starts_with("circle(")).count() >= snap.candidates.len(),
        "{text}"
    );
    assert!(text.contains(&want), "{want} in {text}");
}

/// Commands given during a replay are applied again where they were given
/// when it is rewound, so stepping back shows the state the operator saw.
#[test]
fn operator_commands_are_replayed_after_a_rewind() {
    use smfcouple::core::acquire::{AutoSelect, Command};
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames/single");
    let mut archive = Archive::open(dir.to_str().unwrap()).unwrap();
    let scene = Scene::preset("single").unwrap();
    let nobody = Script {
        select_at: u64::MAX,
        select: AutoSelect::Brightest,
        confirm_at: u64::MAX,
    };
    let mut rl = build_replay(&archive, &scene, AcquireConfig::default(), nobody).unwrap();
    let mut first = Vec::new();
    for k in 0..60 {
        if k == 5 {
            rl.command(Command::SelectAuto(AutoSelect::Brightest));
        }
        if k == 20 {
            rl.command(Command::Confirm);
        }
        first.push(rl.step(&archive.read(k).unwrap()));
    }
    assert_eq!(first[59].state, State::Aligning);
    rl.rewind().unwrap();
    for (k, want) in first.iter().enumerate() {
        let again = rl.step(&archive.read(k).unwrap());
        assert_rows(want, &again, 0.0);
    }
}

/// A recording of a readout window (`--record-window`) is the live run in
/// the window's pixels: frames cut to the window, positions (frame keys and
/// telemetry) shifted by its corner exactly, LTV1/LTV2 placing it on the
/// detector; replaying it makes the same decisions within 0.02 px.
#[test]
fn windowed_recording_is_the_live_run_in_window_pixels() {
    use smfcouple::commands::recording::RecordArgs;
    use smfcouple::io::fits::{KeyValue, read_frame_keys, read_frames};
    use smfcouple::io::record::Window;
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("win");
    let base = Args {
        frames: 80,
        ..Args::default()
    };
    let live = headless::execute(&base).unwrap();
    let win = Window::parse("64, 48, 128, 120").unwrap();
    headless::execute(&Args {
        recording: RecordArgs {
            record: Some(rec.clone()),
            record_dtype: smfcouple::commands::simulate::Dtype::F32,
            record_window: Some(win),
            ..Default::default()
        },
        frames: 80,
        ..Args::default()
    })
    .unwrap();
    let csv = read_csv(&rec.join(TELEMETRY_FILE));
    let header: Vec<&str> = TelemetryRow::CSV_HEADER.split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    for (row, rec_row) in live.rows.iter().zip(&csv) {
        for (n, v, d) in [
            ("star_x", row.star_x, 64.0),
            ("star_y", row.star_y, 48.0),
            ("fiber_x", row.fiber_x, 64.0),
            ("true_fiber_y", row.true_fiber_y, 48.0),
        ] {
            let got: f64 = rec_row[col(n)].parse().unwrap();
            // The CSV keeps 4 decimals.
            assert!(
                close(got, v - d, 6e-5),
                "frame {}: {n} {got} vs {v}",
                row.frame
            );
        }
    }
    let f0 = rec.join("frame_00000.fits");
    let frames = read_frames(&f0).unwrap();
    assert_eq!(frames[0].image.dim(), (120, 128));
    assert!(frames[0].fields.is_empty());
    let fiber = frames[0].meta.fiber.unwrap();
    assert!(close(fiber.x, 110.0 - 64.0, 1e-9) && close(fiber.y, 140.0 - 48.0, 1e-9));
    let keys = read_frame_keys(&f0).unwrap();
    let key = |n: &str| keys.iter().find(|k| k.name == n).map(|k| k.value.clone());
    assert_eq!(key("LTV1"), Some(KeyValue::F64(-64.0)));
    assert_eq!(key("LTV2"), Some(KeyValue::F64(-48.0)));
    // The replay of the window: the live decisions, in window pixels.
    let replay = headless::execute(&Args {
        fits: Some(rec.to_str().unwrap().to_string()),
        ..Args::default()
    })
    .unwrap();
    assert_eq!(replay.rows.len(), 80);
    for (row, rec_row) in replay.rows.iter().zip(&csv) {
        assert_eq!(
            rec_row[col("state")],
            row.state.name(),
            "frame {}",
            row.frame
        );
        let want: f64 = rec_row[col("separation_px")].parse().unwrap();
        assert!(close(want, row.separation_px, 0.02), "frame {}", row.frame);
    }

    // Windows that cannot be cut are refused, naming what was expected.
    assert_eq!(
        Window::parse("1,2,3").unwrap_err(),
        "'1,2,3' is not X0,Y0,WIDTH,HEIGHT (four numbers)"
    );
    assert_eq!(
        Window::parse("0,0,4,4").unwrap_err(),
        "'0,0,4,4': a window is at least 8×8 pixels"
    );
    let err = headless::execute(&Args {
        frames: 2,
        recording: RecordArgs {
            record: Some(dir.path().join("bad")),
            record_window: Some(Window::parse("200,0,128,128").unwrap()),
            ..Default::default()
        },
        ..Args::default()
    })
    .unwrap_err();
    assert_eq!(
        format!("{err:#}"),
        "frame 0: the recording window x 200..328, y 0..128 does not fit its 256×256 image"
    );
}

/// The region file holds only the frame's own objects: once the loop is
/// closed the candidate list (searched while choosing) is not this
/// frame's and is left out; the references and the fiber are written
/// when they were measured on the frame.
#[test]
fn region_file_has_only_the_frames_own_objects() {
    use smfcouple::tui::replay::{overlay_regions, write_overlay_regions_in};
    let mut r = sample_replayer();
    let mut app = App::new(Theme::default(), true, RenderMode::HalfBlock);
    app.on_update(r.seek(110).unwrap());
    let snap = app.snapshot.clone().unwrap();
    assert!(
        matches!(snap.phase.name(), "aligning" | "holding"),
        "{:?}",
        snap.phase
    );
    assert!(!snap.candidates.is_empty(), "the list is still shown");
    assert_ne!(snap.candidates_frame, Some(snap.frame));
    let regions = overlay_regions(&app);
    let text = smfcouple::io::regions::to_ds9_string(&regions);
    assert!(
        !text.contains("color=red"),
        "stale candidates written: {text}"
    );
    assert_eq!(snap.tracked_by_measurement, Some(true));
    assert_eq!(text.matches("ref ").count(), 3, "{text}");
    assert!(text.contains("fiber"), "{text}");
    // The recording is tracked here: the file goes to the given directory.
    let cwd = tempfile::tempdir().unwrap();
    let path = write_overlay_regions_in(&app, cwd.path()).unwrap();
    assert_eq!(path, cwd.path().join("frame_00110.reg"));
}

/// A seek goes through the frames it does not show: their rows reach the
/// charts, so the history survives a jump forward and a step back keeps
/// what came before the frame it went to.
#[test]
fn chart_history_survives_a_seek() {
    let mut r = sample_replayer();
    let mut app = App::new(Theme::default(), true, RenderMode::HalfBlock);
    app.on_update(r.seek(0).unwrap());
    app.on_update(r.seek(100).unwrap());
    assert_eq!(app.history.len(), 101, "every frame up to 100");
    let t100 = app.history.back().unwrap().t;
    app.on_update(r.seek(50).unwrap());
    assert_eq!(app.history.len(), 51, "the history before frame 50 stays");
    assert!(app.history.back().unwrap().t < t100);
    assert!(
        app.history
            .iter()
            .zip(app.history.iter().skip(1))
            .all(|(a, b)| a.t < b.t)
    );
    app.on_update(r.seek(51).unwrap());
    assert_eq!(app.history.len(), 52);
}

/// A long seek reports where it is, and takes a new target or a stop
/// while it runs (keys pressed meanwhile are not applied one by one).
#[test]
fn a_long_seek_shows_progress_and_takes_new_targets() {
    use smfcouple::tui::replay::SeekTick;
    use std::time::Duration;
    let open = sample_replayer;
    let mut r = open();
    let mut seen = Vec::new();
    let u = r
        .seek_with(100, Duration::ZERO, |r, at, to| {
            seen.push((at, to, r.info().position));
            SeekTick::Continue
        })
        .unwrap();
    assert_eq!(u.replay.as_ref().unwrap().position, 100);
    assert_eq!(
        seen.len(),
        100,
        "a report between every two frames not shown"
    );
    assert_eq!(seen[0], (1, 100, 0));
    assert_eq!(seen[99], (100, 100, 99));
    assert_eq!(u.backfill.len(), 100);
    // Retargeted half-way (a key pressed during the seek): it ends there.
    let mut r = open();
    let u = r
        .seek_with(100, Duration::ZERO, |_, at, _| {
            if at == 40 {
                SeekTick::Retarget(20)
            } else {
                SeekTick::Continue
            }
        })
        .unwrap();
    assert_eq!(u.replay.as_ref().unwrap().position, 20);
    // Stopped: it shows where it got to.
    let mut r = open();
    let u = r
        .seek_with(100, Duration::ZERO, |_, at, _| {
            if at == 30 {
                SeekTick::Stop
            } else {
                SeekTick::Continue
            }
        })
        .unwrap();
    assert_eq!(u.replay.as_ref().unwrap().position, 29);
}
