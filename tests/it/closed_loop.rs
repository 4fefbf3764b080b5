//! The closed loop on seeded simulator runs: the paper's Fig. 5 figures,
//! a star crossing a reference spot, binaries, the speed limit and the safe
//! stops.

use smfcouple::core::acquire::State;
use smfcouple::core::acquire::{
    AcquireConfig, Acquisition, AutoSelect, Command, Effect, Phase, SafeCause, TargetPoint,
};
use smfcouple::core::closed_loop::{ClosedLoop, Script};
use smfcouple::core::frame::Point;
use smfcouple::core::sim::scene::{Scene, TipTilt};
use smfcouple::core::telemetry::{Summary, TelemetryRow, summarize};

/// Run `f` over `seeds` on all cores, results in seed order.
fn par_map<T: Send>(seeds: std::ops::RangeInclusive<u64>, f: impl Fn(u64) -> T + Sync) -> Vec<T> {
    let seeds: Vec<u64> = seeds.collect();
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(4);
    let chunks: Vec<Vec<u64>> = (0..threads)
        .map(|t| seeds.iter().copied().skip(t).step_by(threads).collect())
        .collect();
    let mut out: Vec<(u64, T)> = std::thread::scope(|s| {
        let hs: Vec<_> = chunks
            .iter()
            .map(|c| s.spawn(|| c.iter().map(|&k| (k, f(k))).collect::<Vec<_>>()))
            .collect();
        hs.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    out.sort_by_key(|(k, _)| *k);
    out.into_iter().map(|(_, v)| v).collect()
}

fn run(scene: &str, seed: u64, cfg: AcquireConfig, frames: usize) -> (Summary, Vec<TelemetryRow>) {
    let scene = Scene::preset(scene).unwrap();
    let mut cl = ClosedLoop::new(scene, seed, cfg, Script::default()).unwrap();
    let rows = cl.run(frames);
    (summarize(&rows, 0), rows)
}

#[test]
fn default_single_star_reproduces_fig5_for_20_seeds() {
    let _cores = crate::common::two_cores();
    let res = par_map(1..=20, |seed| {
        run("single", seed, AcquireConfig::default(), 200).0
    });
    let mut worst_sep: f64 = 0.0;
    let mut worst_r: f64 = 1.0;
    for (k, s) in res.iter().enumerate() {
        println!(
            "seed {:2}: start {:.2} MFD, final {:.3} MFD, R {:.3}, locked at {:?}",
            k + 1,
            s.initial_separation_mfd,
            s.final_separation_mfd,
            s.r_mean_last50,
            s.locked_at_frame
        );
        assert!(
            (3.5..=4.3).contains(&s.initial_separation_mfd),
            "seed {}: starts at {} MFD",
            k + 1,
            s.initial_separation_mfd
        );
        assert!(s.final_separation_mfd <= 0.11, "seed {}: {s:?}", k + 1);
        assert!(s.r_mean_last50 >= 0.6, "seed {}: {s:?}", k + 1);
        assert_eq!(s.final_state, Some(State::Holding), "seed {}", k + 1);
        worst_sep = worst_sep.max(s.final_separation_mfd);
        worst_r = worst_r.min(s.r_mean_last50);
    }
    let mean_sep = res.iter().map(|s| s.final_separation_mfd).sum::<f64>() / 20.0;
    let mean_r = res.iter().map(|s| s.r_mean_last50).sum::<f64>() / 20.0;
    println!(
        "final separation mean {mean_sep:.3} worst {worst_sep:.3} MFD; R mean {mean_r:.3} worst {worst_r:.3}"
    );
}

#[test]
fn matched_target_and_tip_tilt_lift_r_towards_one() {
    let mut r = [[0.0f64; 2]; 2];
    for (i, matched) in [false, true].into_iter().enumerate() {
        for (j, tt) in [false, true].into_iter().enumerate() {
            let res = par_map(1..=4, |seed| {
                let mut scene = Scene::preset("single").unwrap();
                if tt {
                    scene.tip_tilt = Some(TipTilt { gain: 1.0 });
                }
                let cfg = AcquireConfig {
                    target_point: if matched {
                        TargetPoint::Matched
                    } else {
                        TargetPoint::Centroid
                    },
                    ..AcquireConfig::default()
                };
                let mut cl = ClosedLoop::new(scene, seed, cfg, Script::default()).unwrap();
                summarize(&cl.run(200), 0).r_mean_last50
            });
            r[i][j] = res.iter().sum::<f64>() / res.len() as f64;
        }
    }
    println!(
        "R: centroid {:.3}, centroid+tip/tilt {:.3}, matched {:.3}, matched+tip/tilt {:.3}",
        r[0][0], r[0][1], r[1][0], r[1][1]
    );
    assert!(r[1][1] >= 0.95, "{r:?}");
    assert!(r[0][1] > r[0][0], "tip/tilt helps the centroid loop: {r:?}");
    assert!(r[1][0] >= r[0][0] - 0.01, "matched is no worse: {r:?}");
}

#[test]
fn a_star_crossing_a_reference_spot_still_locks() {
    let _cores = crate::common::two_cores();
    // 100 seeds with the slow physics on, 20 otherwise (the bound scales).
    let n = if crate::common::slow() { 100 } else { 20 };
    let res = par_map(1..=n, |seed| {
        let (s, rows) = run("crossing", seed, AcquireConfig::default(), 160);
        let predicted = rows.iter().filter(|r| r.tracking == "predicted").count();
        (s.locked_at_frame.is_some(), predicted)
    });
    let locked = res.iter().filter(|r| r.0).count();
    let carried = res.iter().filter(|r| r.1 > 0).count();
    println!("crossing: {locked}/{n} locked; {carried} runs had predicted-only frames");
    assert!(locked * 100 >= 95 * n as usize, "{locked}/{n} locked");
}

#[test]
fn either_binary_component_can_be_selected_and_held() {
    let scene = Scene::preset("binary").unwrap();
    let stars = smfcouple::core::sim::simulator::Simulator::new(scene.clone(), 1)
        .unwrap()
        .star_positions();
    assert_eq!(stars.len(), 2);
    for (k, star) in stars.iter().enumerate() {
        for seed in [1, 2] {
            let script = Script {
                select: AutoSelect::Nearest(*star),
                ..Script::default()
            };
            let mut cl =
                ClosedLoop::new(scene.clone(), seed, AcquireConfig::default(), script).unwrap();
            let rows = cl.run(200);
            let s = summarize(&rows, 0);
            assert_eq!(
                s.final_state,
                Some(State::Holding),
                "star {k} seed {seed}: {s:?}"
            );
            // The true fiber ends on the chosen star, not the other one.
            let last = rows.last().unwrap();
            let fiber = Point::new(last.true_fiber_x, last.true_fiber_y);
            let other = stars[1 - k];
            assert!(
                fiber.dist(*star) < 3.0,
                "star {k}: fiber {fiber:?} star {star:?}"
            );
            assert!(fiber.dist(other) > 15.0);
            assert!(
                s.final_separation_mfd <= 0.11,
                "star {k} seed {seed}: {s:?}"
            );
        }
    }
}

#[test]
fn the_loop_never_commands_beyond_the_stage_speed_limit() {
    for scene in ["single", "crossing"] {
        let (_, rows) = run(scene, 7, AcquireConfig::default(), 200);
        let max_speed = Scene::preset(scene).unwrap().stage.max_speed;
        let vmax = rows.iter().map(|r| r.vx.hypot(r.vy)).fold(0.0, f64::max);
        assert!(vmax <= max_speed + 1e-9, "{scene}: {vmax} > {max_speed}");
        // The loop does use the speed it has while closing in.
        assert!(vmax > 0.5 * max_speed, "{scene}: {vmax}");
        // And the true stage moves no faster either.
        for w in rows.windows(2) {
            let d = (w[1].true_fiber_x - w[0].true_fiber_x)
                .hypot(w[1].true_fiber_y - w[0].true_fiber_y);
            assert!(
                d <= max_speed * 0.05 + 1e-9,
                "{scene}: moved {d} px in a frame"
            );
        }
    }
}

/// A closed loop brought to holding.
fn holding_loop(seed: u64) -> ClosedLoop {
    let scene = Scene::preset("single").unwrap();
    let mut cl = ClosedLoop::new(scene, seed, AcquireConfig::default(), Script::default()).unwrap();
    for _ in 0..120 {
        cl.step();
    }
    assert_eq!(cl.acq.phase(), &Phase::Holding);
    cl
}

#[test]
fn a_lost_target_stops_the_stage_on_the_same_frame_and_recovers() {
    let mut cl = holding_loop(5);
    let mut frame = cl.sim.step();
    // Blank the star: replace a disc around it by the frame's median.
    let star = cl.acq.snapshot().target.as_ref().unwrap().filtered;
    let mut v: Vec<f32> = frame.image.iter().copied().collect();
    v.sort_by(f32::total_cmp);
    let median = v[v.len() / 2];
    for ((y, x), p) in frame.image.indexed_iter_mut() {
        if (x as f64 - star.x).hypot(y as f64 - star.y) < 14.0 {
            *p = median;
        }
    }
    let fx = cl.acq.frame(&frame);
    assert!(fx.contains(&Effect::StopStage), "{fx:?}");
    assert!(!fx.iter().any(|e| matches!(e, Effect::SetVelocity(_))));
    let Phase::Safe(why) = cl.acq.phase().clone() else {
        panic!("{:?}", cl.acq.phase())
    };
    assert!(matches!(why, SafeCause::TargetLost { .. }), "{why:?}");
    assert!(why.to_string().starts_with("target lost near"), "{why}");
    ClosedLoop::apply(&mut cl.sim, &fx);
    assert_eq!(cl.sim.stage().command(), Point::default());
    // The star comes back: the loop resumes and holds again.
    for _ in 0..60 {
        cl.step();
    }
    assert_eq!(cl.acq.phase(), &Phase::Holding);
}

#[test]
fn a_dropped_stage_link_commands_no_motion_until_it_returns() {
    let mut cl = holding_loop(6);
    let fx = cl.command(Command::StageLinkDown("connection reset".into()));
    assert_eq!(
        cl.acq.phase(),
        &Phase::Safe(SafeCause::StageLinkDown {
            why: Some("connection reset".into())
        })
    );
    assert!(fx.iter().any(|e| matches!(e, Effect::Message(..))));
    for _ in 0..10 {
        cl.step();
        assert!(
            !cl.last_effects
                .iter()
                .any(|e| matches!(e, Effect::SetVelocity(_))),
            "{:?}",
            cl.last_effects
        );
    }
    cl.command(Command::StageLinkUp);
    assert_eq!(cl.acq.phase(), &Phase::Aligning);
    for _ in 0..40 {
        cl.step();
    }
    assert_eq!(cl.acq.phase(), &Phase::Holding);
}

/// No velocity among `fx`.
fn no_motion(fx: &[Effect]) -> bool {
    !fx.iter().any(|e| matches!(e, Effect::SetVelocity(_)))
}

#[test]
fn a_lost_camera_stops_the_stage_and_the_link_coming_back_does_not_resume_without_it() {
    let mut cl = holding_loop(7);
    let fx = cl.command(Command::CameraDown("device gone".into()));
    assert!(fx.contains(&Effect::StopStage), "{fx:?}");
    assert_eq!(
        cl.acq.phase(),
        &Phase::Safe(SafeCause::CameraLost {
            why: "device gone".into()
        })
    );
    // The stage link drops too, and comes back where it was: still no
    // frames, so the loop stays safe and says why.
    let fx = cl.command(Command::StageLinkDown("heartbeat refused".into()));
    assert!(no_motion(&fx));
    let fx = cl.command(Command::StageLinkUp);
    assert!(no_motion(&fx));
    assert_eq!(
        cl.acq.phase(),
        &Phase::Safe(SafeCause::CameraLost {
            why: "device gone".into()
        })
    );
    let fx = cl.command(Command::CameraUp);
    assert!(no_motion(&fx));
    assert_eq!(cl.acq.phase(), &Phase::Aligning);
    for _ in 0..40 {
        cl.step();
    }
    assert_eq!(cl.acq.phase(), &Phase::Holding);
}

#[test]
fn a_controller_restarted_at_home_while_the_camera_was_down_is_identified_again() {
    let mut cl = holding_loop(9);
    let held = cl.sim.stage().position();
    cl.command(Command::CameraDown("device gone".into()));
    cl.command(Command::StageLinkDown("device gone".into()));
    // The restarted controller comes up at its home position, 30 px away.
    let home = Point::new(held.x - 24.0, held.y + 18.0);
    cl.sim.set_stage_position(home);
    let fx = cl.command(Command::StageLinkUpMoved { distance: 30.0 });
    assert!(no_motion(&fx));
    assert!(
        matches!(cl.acq.phase(), Phase::Safe(w) if w.is_camera()),
        "{:?}",
        cl.acq.phase()
    );
    // Frames again: the references are found afresh where they are now
    // (the tracker's old positions are 30 px off) and the loop holds.
    cl.command(Command::CameraUp);
    assert_eq!(cl.acq.phase(), &Phase::ReferencesOn);
    let mut rows = Vec::new();
    for _ in 0..120 {
        rows.push(cl.step().1);
    }
    assert_eq!(cl.acq.phase(), &Phase::Holding);
    let last = rows.last().unwrap();
    assert!(last.separation_mfd <= 0.11, "{last:?}");
}

#[test]
fn abort_stops_switches_references_off_and_returns_to_detecting() {
    let mut cl = holding_loop(8);
    let fx = cl.command(Command::Abort);
    assert!(fx.contains(&Effect::StopStage));
    assert!(fx.contains(&Effect::SetRefs(false)));
    assert_eq!(cl.acq.phase(), &Phase::Detecting);
    assert!(!cl.sim.refs_on());
}

#[test]
fn threshold_keys_change_the_candidate_list_live() {
    let scene = Scene::preset("single").unwrap();
    let mut sim = smfcouple::core::sim::simulator::Simulator::new(scene, 3).unwrap();
    let mut acq = Acquisition::new(AcquireConfig::default()).unwrap();
    acq.frame(&sim.step());
    let n0 = acq.snapshot().candidates.len();
    for _ in 0..6 {
        acq.command(Command::RaiseThreshold);
    }
    acq.frame(&sim.step());
    let n1 = acq.snapshot().candidates.len();
    assert!(n1 < n0 || n0 == 1, "{n0} → {n1}");
    assert!(n1 >= 1, "the star survives a higher threshold");
    let t = acq.snapshot().params.threshold;
    assert!((t / AcquireConfig::default().detect.threshold - 1.25f64.powi(6)).abs() < 1e-9);
    // Raising the minimum σ above the maximum is clamped, never invalid.
    for _ in 0..100 {
        acq.command(Command::RaiseMinSigma);
    }
    let p = &acq.snapshot().params;
    assert!(p.min_sigma <= p.max_sigma);
    acq.frame(&sim.step());
}

/// A fast camera: the candidate list is searched every
/// `candidate_interval` (50 ms: every 50th 1 ms frame), at once after new
/// detection settings, and on every frame at the default 50 ms frames;
/// the target is followed on every frame in between, and the loop closes.
#[test]
fn fast_cameras_search_the_full_frame_at_the_candidate_interval() {
    let mut scene = Scene::preset("single").unwrap();
    // The same atmosphere seen 50 times as often: the wind per frame / 50.
    scene.set_frame_period(1e-3);
    assert_eq!(scene.turbulence.wind, Point::new(2.0, 1.3) * (1e-3 / 0.05));
    let mut sim = smfcouple::core::sim::simulator::Simulator::new(scene.clone(), 2).unwrap();
    let mut acq = Acquisition::new(AcquireConfig {
        frame_period: 1e-3,
        ..AcquireConfig::default()
    })
    .unwrap();
    // A list is new when any candidate moved: the star's centroid changes
    // with the turbulence from frame to frame.
    let key = |a: &Acquisition| {
        a.snapshot()
            .candidates
            .iter()
            .map(|b| (b.centroid.x.to_bits(), b.centroid.y.to_bits()))
            .collect::<Vec<_>>()
    };
    let mut searched = Vec::new();
    let mut last = Vec::new();
    for k in 0..130u64 {
        if k == 77 {
            acq.command(Command::LowerThreshold);
        }
        acq.frame(&sim.step());
        let now = key(&acq);
        if now != last {
            searched.push(k);
            last = now;
        }
    }
    assert_eq!(searched, vec![0, 50, 77, 127]);

    // At 50 ms frames every frame is searched.
    let mut sim = smfcouple::core::sim::simulator::Simulator::new(Scene::default(), 2).unwrap();
    let mut acq = Acquisition::new(AcquireConfig::default()).unwrap();
    let mut changes = 0;
    let mut last = Vec::new();
    for _ in 0..10 {
        acq.frame(&sim.step());
        let now = key(&acq);
        changes += usize::from(now != last);
        last = now;
    }
    assert_eq!(changes, 10);

    // The whole sequence on 1 ms frames: selected, identified, holding
    // (the stage's 50 px/s crosses the 35 px in under a second).
    let mut cl = ClosedLoop::new(scene, 2, AcquireConfig::default(), Script::default()).unwrap();
    let rows = cl.run(1500);
    let s = summarize(&rows, 0);
    println!(
        "1 kHz: holding from frame {:?}, final separation {:.3} MFD, R {:.3}",
        s.locked_at_frame, s.final_separation_mfd, s.r_mean_last50
    );
    assert_eq!(s.final_state, Some(State::Holding));
    assert!(s.final_separation_mfd < 0.11, "{}", s.final_separation_mfd);
    let bad = AcquireConfig {
        candidate_interval: -1.0,
        ..AcquireConfig::default()
    };
    assert_eq!(
        Acquisition::new(bad).unwrap_err().to_string(),
        "acquisition setting 'candidate_interval' is -1: a time in seconds, 0 or more"
    );
}

#[test]
fn bad_settings_are_refused_with_the_field_named() {
    let cfg = AcquireConfig {
        centroid_time: -0.2,
        ..AcquireConfig::default()
    };
    let e = Acquisition::new(cfg).unwrap_err().to_string();
    assert_eq!(
        e,
        "acquisition setting 'centroid_time' is -0.2: a positive time in seconds"
    );
    let cfg = AcquireConfig {
        lost_time: f64::NAN,
        ..AcquireConfig::default()
    };
    let e = Acquisition::new(cfg).unwrap_err().to_string();
    assert_eq!(
        e,
        "acquisition setting 'lost_time' is NaN: a positive time in seconds"
    );
    let mut cfg = AcquireConfig::default();
    cfg.detect.num_sigma = 0;
    let e = Acquisition::new(cfg).unwrap_err().to_string();
    assert!(
        e.starts_with("detection settings: invalid detection parameter num_sigma = 0"),
        "{e}"
    );
}

#[test]
fn same_seed_same_telemetry() {
    let (_, a) = run("single", 11, AcquireConfig::default(), 80);
    let (_, b) = run("single", 11, AcquireConfig::default(), 80);
    assert_eq!(
        a.iter().map(TelemetryRow::csv).collect::<Vec<_>>(),
        b.iter().map(TelemetryRow::csv).collect::<Vec<_>>()
    );
}

/// (time of identification, time of the lock, mean R over the last second)
/// of the default acquisition with frames of `period` seconds, the scripted
/// operator acting at the same times (0.5 s, 1.5 s).
fn timed_run(period: f64) -> (f64, f64, f64) {
    let mut scene = Scene::preset("single").unwrap();
    scene.set_frame_period(period);
    let per_s = (1.0 / period).round() as u64;
    let script = Script {
        select_at: per_s / 2,
        confirm_at: per_s * 3 / 2,
        ..Script::default()
    };
    let cfg = AcquireConfig {
        frame_period: period,
        ..AcquireConfig::default()
    };
    let mut cl = ClosedLoop::new(scene, 1, cfg, script).unwrap();
    let rows = cl.run((8.0 / period).round() as usize);
    let ident = rows.iter().find(|r| r.fiber_x.is_finite()).unwrap().t;
    let lock = rows.iter().find(|r| r.state == State::Holding).unwrap().t;
    let last = &rows[rows.len() - per_s as usize..];
    assert!(
        last.iter().all(|r| r.state == State::Holding),
        "{period} s frames"
    );
    let r = last.iter().map(|r| r.r).sum::<f64>() / last.len() as f64;
    (ident, lock, r)
}

#[test]
fn the_sequence_keeps_its_times_at_ten_times_the_frame_rate() {
    // Filters and timeouts are set in seconds: at 200 Hz the references are
    // averaged over the same 0.2 s and identified when they are at 20 Hz
    // (with per-frame counts it would be 0.2 s sooner). The loop itself is
    // faster at 200 Hz (its lag is a frame): holding comes no later.
    let (i20, l20, r20) = timed_run(0.05);
    let (i200, l200, r200) = timed_run(0.005);
    println!("20 Hz: identified {i20:.3} s, holding {l20:.3} s, R {r20:.3}");
    println!("200 Hz: identified {i200:.3} s, holding {l200:.3} s, R {r200:.3}");
    assert!(
        (i200 - i20).abs() < 0.06,
        "identified at {i20} and {i200} s"
    );
    assert!(l200 < l20 + 0.1, "holding from {l20} and {l200} s");
    assert!(r200 > 0.9 && r20 > 0.9, "R {r20} and {r200}");
}
