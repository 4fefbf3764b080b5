//! The stage link: the server's answers to bad input, its watchdog and
//! travel limits, random command sequences, and the closed loop through a
//! server that is killed or stops answering mid-alignment.
//!
//! Servers bind port 0 on 127.0.0.1. Nothing here passes or fails on the
//! speed of the machine: waits are for events, with generous bounds.

use proptest::prelude::*;
use smfcouple::core::acquire::Phase;
use smfcouple::core::acquire::State;
use smfcouple::core::frame::Point;
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::sim::simulator::Simulator;
use smfcouple::core::sim::stage::StageParams;
use smfcouple::runtime::protocol::{ErrorKind, Reply, Request};
use smfcouple::runtime::server::{Clock, ServerConfig, ServerHandle, ServerStage};
use smfcouple::runtime::stage::{LinkTimeouts, Stage, StageError, TcpStage, guard_velocity};
use smfcouple::runtime::{RunReport, Runtime, RuntimeConfig, Source, StageLink};
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt};

use crate::common::wire::{Raw, kind, rt};

/// A server on the frame-time clock. Its watchdog is 1 s, 50 times the
/// client's 20 ms heartbeat, so a loaded machine that delays a heartbeat
/// does not trip it.
fn client_clock() -> ServerConfig {
    ServerConfig {
        clock: Clock::Client,
        watchdog: Duration::from_secs(1),
        ..ServerConfig::default()
    }
}

#[test]
fn garbage_is_answered_with_an_error_and_serving_goes_on() {
    rt().block_on(async {
        let s = ServerHandle::bind("127.0.0.1:0", client_clock())
            .await
            .unwrap();
        let mut c = Raw::connect(s.addr()).await;
        let r = c.send_bytes(b"\x00\xffnot json at all\n").await;
        assert_eq!(kind(&r), Some(ErrorKind::Malformed), "{r:?}");
        let r = c.send_bytes(b"[1, 2, 3]\n").await;
        assert_eq!(kind(&r), Some(ErrorKind::Malformed), "{r:?}");
        // The same connection still works.
        let r = c.send_bytes(b"{\"op\":\"heartbeat\"}\n").await;
        assert_eq!(r, Reply::Heartbeat);
        s.kill().await;
    });
}

#[test]
fn truncated_lines_are_refused_both_mid_stream_and_at_the_end() {
    rt().block_on(async {
        let s = ServerHandle::bind("127.0.0.1:0", client_clock())
            .await
            .unwrap();
        let mut c = Raw::connect(s.addr()).await;
        let r = c.send_bytes(b"{\"op\":\"velocity\",\"vx\":1.0,\n").await;
        assert_eq!(kind(&r), Some(ErrorKind::Malformed), "{r:?}");
        let r = c.send_bytes(b"{\"op\":\"position\"}\n").await;
        assert!(matches!(r, Reply::Position { .. }), "{r:?}");
        // A line cut short by the end of the connection (write side shut).
        c.wr.write_all(b"{\"op\":\"sta").await.unwrap();
        c.wr.shutdown().await.unwrap();
        let r = c.reply().await.expect("a reply");
        match &r {
            Reply::Error { kind, detail } => {
                assert_eq!(*kind, ErrorKind::Malformed);
                assert!(detail.contains("cut short"), "{detail}");
            }
            _ => panic!("{r:?}"),
        }
        // And the next client is served.
        let mut d = Raw::connect(s.addr()).await;
        assert_eq!(
            d.send_bytes(b"{\"op\":\"heartbeat\"}\n").await,
            Reply::Heartbeat
        );
        s.kill().await;
    });
}

#[test]
fn huge_lines_are_refused_and_the_connection_closed() {
    rt().block_on(async {
        let cfg = client_clock();
        let max = cfg.max_line;
        let s = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
        let mut c = Raw::connect(s.addr()).await;
        // One byte over the limit on one line, a valid JSON prefix
        // included (all of it is read: no reset before the reply).
        let mut huge = b"{\"op\":\"move\",\"x\":\"".to_vec();
        huge.extend(std::iter::repeat_n(b'9', max + 1 - huge.len()));
        let r = c.send_bytes(&huge).await;
        match &r {
            Reply::Error { kind, detail } => {
                assert_eq!(*kind, ErrorKind::TooLong);
                assert!(detail.contains(&max.to_string()), "{detail}");
            }
            _ => panic!("{r:?}"),
        }
        let mut line = String::new();
        assert_eq!(c.rd.read_line(&mut line).await.unwrap_or(0), 0, "closed");
        // The next connection is served.
        let mut d = Raw::connect(s.addr()).await;
        let r = d.send_bytes(b"{\"op\":\"status\"}\n").await;
        assert!(matches!(r, Reply::Status { clients: 2, .. }), "{r:?}");
        // Exactly the limit is still a line (refused as JSON, not as size).
        let mut edge = vec![b' '; max - 2];
        edge.insert(0, b'[');
        edge.push(b']');
        edge.push(b'\n');
        let r = d.send_bytes(&edge).await;
        assert_eq!(kind(&r), Some(ErrorKind::Malformed), "{r:?}");
        s.kill().await;
    });
}

#[test]
fn unknown_and_invalid_commands_get_errors_naming_what_was_expected() {
    rt().block_on(async {
        let s = ServerHandle::bind("127.0.0.1:0", client_clock())
            .await
            .unwrap();
        let mut c = Raw::connect(s.addr()).await;
        let r = c.send_bytes(b"{\"op\":\"hello\"}\n").await;
        assert!(matches!(r, Reply::Hello { .. }), "{r:?}");
        let r = c.send_bytes(b"{\"op\":\"teleport\",\"x\":1}\n").await;
        match &r {
            Reply::Error { kind, detail } => {
                assert_eq!(*kind, ErrorKind::UnknownOp);
                assert!(detail.contains("teleport") && detail.contains("velocity"));
            }
            _ => panic!("{r:?}"),
        }
        let r = c.send_bytes(b"{\"op\":\"velocity\",\"vx\":1}\n").await;
        assert_eq!(kind(&r), Some(ErrorKind::Invalid), "{r:?}");
        let r = c
            .send_bytes(b"{\"op\":\"move\",\"x\":300,\"y\":10}\n")
            .await;
        assert_eq!(kind(&r), Some(ErrorKind::OutOfTravel), "{r:?}");
        // Speed limit: 200 px/s by default, direction kept.
        let r = c
            .send_bytes(b"{\"op\":\"velocity\",\"vx\":600,\"vy\":-800}\n")
            .await;
        match r {
            Reply::Velocity { vx, vy } => {
                assert!((vx - 120.0).abs() < 1e-9 && (vy + 160.0).abs() < 1e-9)
            }
            _ => panic!("{r:?}"),
        }
        // Client clock: 0.1 s at (120, -160) px/s from (110, 140).
        let r = c.send_bytes(b"{\"op\":\"position\",\"t\":0.1}\n").await;
        match r {
            Reply::Position { x, y, t, .. } => {
                assert!(
                    (x - 122.0).abs() < 1e-9 && (y - 124.0).abs() < 1e-9,
                    "{x} {y}"
                );
                assert_eq!(t, 0.1);
            }
            _ => panic!("{r:?}"),
        }
        s.kill().await;
    });
}

#[test]
fn watchdog_stops_the_stage_when_lines_stop_and_not_before() {
    rt().block_on(async {
        let cfg = ServerConfig {
            clock: Clock::Wall,
            // 50 heartbeat periods: a loaded machine's delays never reach it.
            watchdog: Duration::from_secs(1),
            ..ServerConfig::default()
        };
        let s = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
        let mut c = Raw::connect(s.addr()).await;
        let r = c.send_bytes(b"{\"op\":\"hello\"}\n").await;
        assert!(matches!(r, Reply::Hello { .. }), "{r:?}");
        let r = c.send_bytes(b"{\"op\":\"velocity\",\"vx\":1.0,\"vy\":0.5}\n").await;
        assert!(matches!(r, Reply::Velocity { .. }));
        // Heartbeats every 20 ms for 2.4 watchdog periods: still moving.
        for _ in 0..120 {
            tokio::time::sleep(Duration::from_millis(20)).await;
            assert_eq!(c.send_bytes(b"{\"op\":\"heartbeat\"}\n").await, Reply::Heartbeat);
        }
        let st = s.stage();
        assert!(st.moving() && !st.watchdog_tripped(), "{st:?}");
        // Silence: the watchdog stops it (waiting up to 10 s).
        let mut stopped = false;
        for _ in 0..1000 {
            tokio::time::sleep(Duration::from_millis(10)).await;
            let st = s.stage();
            if !st.moving() {
                assert!(st.watchdog_tripped());
                stopped = true;
                break;
            }
        }
        assert!(stopped, "the watchdog never fired");
        // The silent controller's connection is closed; anyone may read
        // the status.
        let mut line = String::new();
        while c.rd.read_line(&mut line).await.unwrap_or(0) > 0 {
            assert!(line.contains("timeout"), "{line}");
            line.clear();
        }
        let mut c = Raw::connect(s.addr()).await;
        let r = c.send_bytes(b"{\"op\":\"status\"}\n").await;
        assert!(
            matches!(r, Reply::Status { watchdog_tripped: true, vx, vy, .. } if vx == 0.0 && vy == 0.0),
            "{r:?}"
        );
        s.kill().await;
    });
}

#[test]
fn client_refuses_moves_out_of_travel_and_a_dead_server_is_an_error() {
    rt().block_on(async {
        let s = ServerHandle::bind("127.0.0.1:0", client_clock())
            .await
            .unwrap();
        let mut st =
            TcpStage::new(&format!("tcp://{}", s.addr()), LinkTimeouts::default()).unwrap();
        let p = st.connect().await.unwrap();
        assert_eq!(p, Point::new(110.0, 140.0));
        let lines = s.lines();
        let e = st.move_to(Point::new(-1.0, 10.0)).await.unwrap_err();
        assert!(
            matches!(
                e,
                StageError::Refused {
                    kind: ErrorKind::OutOfTravel,
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(s.lines(), lines, "refused before it reached the server");
        st.move_to(Point::new(120.0, 140.0)).await.unwrap();
        // 200 px/s: 10 px in 0.05 s.
        let p = st.position(0.05).await.unwrap();
        assert!((p.x - 120.0).abs() < 1e-9, "{p:?}");
        s.kill().await;
        let e = st.heartbeat().await.unwrap_err();
        assert!(
            matches!(e, StageError::Closed { .. } | StageError::Io { .. }),
            "{e}"
        );
        assert!(!st.is_connected());
        let e = st.connect().await.unwrap_err();
        assert!(e.to_string().contains("cannot connect"), "{e}");
    });
}

#[derive(Clone, Debug)]
enum Op {
    Velocity(f64, f64),
    Move(f64, f64),
    Stop,
    Wait(f64),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        4 => (-1000.0..1000.0f64, -1000.0..1000.0f64).prop_map(|(x, y)| Op::Velocity(x, y)),
        2 => (-100.0..400.0f64, -100.0..400.0f64).prop_map(|(x, y)| Op::Move(x, y)),
        1 => Just(Op::Stop),
        4 => (0.0..3.0f64).prop_map(Op::Wait),
    ]
}

fn small_travel() -> StageParams {
    StageParams {
        max_speed: 300.0,
        max_accel: 2000.0,
        travel_min: 20.0,
        travel_max: 80.0,
        ..StageParams::default()
    }
}

fn inside(p: Point, s: &StageParams) -> bool {
    let r = s.travel_min..=s.travel_max;
    r.contains(&p.x) && r.contains(&p.y)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// The server's stage: any sequence of requests and waits keeps the
    /// fiber inside the travel range (sampled finely, not only at the ends).
    #[test]
    fn server_never_leaves_travel(start in (20.0..80.0f64, 20.0..80.0f64),
                                  ops in proptest::collection::vec(op(), 1..40)) {
        let params = small_travel();
        let mut st = ServerStage::new(params.clone(), Point::new(start.0, start.1), 0.25);
        let mut t = 0.0;
        for o in ops {
            let req = match o {
                Op::Velocity(vx, vy) => Request::Velocity { vx, vy },
                Op::Move(x, y) => Request::Move { x, y },
                Op::Stop => Request::Stop {},
                Op::Wait(dt) => {
                    for _ in 0..10 {
                        t += dt / 10.0;
                        st.handle(&Request::Position { t: Some(t) }, None);
                        prop_assert!(inside(st.position(), &params), "{:?}", st.position());
                    }
                    continue;
                }
            };
            let r = st.handle(&req, None);
            if let Request::Move { x, y } = req {
                let ok = inside(Point::new(x, y), &params);
                prop_assert_eq!(kind(&r).is_none(), ok, "{:?}", r);
            }
            prop_assert!(inside(st.position(), &params));
        }
    }

    /// The client's guard: from anywhere inside, the guarded velocity held
    /// for the horizon stays inside, and it is never faster than asked.
    #[test]
    fn client_guard_never_aims_past_travel(p in (20.0..80.0f64, 20.0..80.0f64),
                                           v in (-1000.0..1000.0f64, -1000.0..1000.0f64),
                                           h in 0.001..2.0f64) {
        let params = small_travel();
        let p = Point::new(p.0, p.1);
        let v = Point::new(v.0, v.1);
        let g = guard_velocity(p, v, &params, h);
        let end = p + g * h;
        let eps = 1e-9;
        prop_assert!(end.x >= params.travel_min - eps && end.x <= params.travel_max + eps, "{:?}", end);
        prop_assert!(end.y >= params.travel_min - eps && end.y <= params.travel_max + eps, "{:?}", end);
        prop_assert!(g.x.hypot(g.y) <= v.x.hypot(v.y).min(params.max_speed) + eps);
        prop_assert!(g.x * v.x >= 0.0 && g.y * v.y >= 0.0, "same direction per axis");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    /// Client and server together over TCP: random velocity, move and stop
    /// commands through `TcpStage` never take the server's stage out of
    /// range, and moves out of range are refused by the client.
    #[test]
    fn client_and_server_over_tcp_keep_travel(ops in proptest::collection::vec(op(), 1..30)) {
        let params = small_travel();
        let res: Result<(), TestCaseError> = rt().block_on(async {
            let cfg = ServerConfig {
                stage: params.clone(),
                start: Point::new(50.0, 50.0),
                ..client_clock()
            };
            let s = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
            let mut st = TcpStage::new(&s.addr().to_string(), LinkTimeouts {
                request: Duration::from_secs(5),
                ..LinkTimeouts::default()
            }).unwrap();
            st.connect().await.unwrap();
            let mut t = 0.0;
            for o in ops {
                match o {
                    Op::Velocity(vx, vy) => {
                        st.set_velocity(Point::new(vx, vy)).await.unwrap();
                    }
                    Op::Move(x, y) => {
                        let r = st.move_to(Point::new(x, y)).await;
                        prop_assert_eq!(r.is_ok(), inside(Point::new(x, y), &params));
                    }
                    Op::Stop => st.stop().await.unwrap(),
                    Op::Wait(dt) => {
                        for _ in 0..5 {
                            t += dt / 5.0;
                            let p = st.position(t).await.unwrap();
                            prop_assert!(inside(p, &params), "{:?}", p);
                        }
                    }
                }
                prop_assert!(inside(s.position(), &params));
            }
            drop(st);
            s.kill().await;
            Ok(())
        });
        res?;
    }
}

// ---- the closed loop through the server ----

fn fast_link() -> LinkTimeouts {
    LinkTimeouts {
        connect: Duration::from_millis(200),
        request: Duration::from_millis(50),
        heartbeat: Duration::from_millis(20),
        retry: Duration::from_millis(20),
        guard_horizon: 0.1,
    }
}

/// Period of the paced camera in these runs (frames of 50 ms simulated
/// time, 4 ms of wall time each).
const HZ: f64 = 250.0;

enum Fault {
    Kill,
    Freeze,
}

struct Outcome {
    rep: RunReport,
    /// Last frame the display showed before the fault.
    fault_frame: u64,
    fault_phase: String,
}

fn run_with_fault(fault: Fault) -> Outcome {
    rt().block_on(async {
        let scene = Scene::preset("single").unwrap();
        let cfg = ServerConfig {
            stage: scene.stage.clone(),
            start: scene.fiber_start,
            ..client_clock()
        };
        let server = ServerHandle::bind("127.0.0.1:0", cfg.clone())
            .await
            .unwrap();
        // The client's address is the relay's: a restarted server gets a
        // port of its own.
        let relay = Relay::start(Some(server.addr()));
        let addr = relay.addr();
        let sim = Simulator::new(scene, 1).unwrap();
        let run = Runtime::start(
            Source::Simulator(Box::new(sim)),
            RuntimeConfig {
                frames: 20_000,
                paced_hz: Some(HZ),
                lockstep: true,
                stage: StageLink::Tcp {
                    addr: format!("tcp://{addr}"),
                    timeouts: fast_link(),
                },
                ..RuntimeConfig::default()
            },
        )
        .await
        .unwrap();
        let mut view = run.display.clone();
        // Wait for the loop to be closed and the stage commanded to move.
        let (fault_frame, fault_phase) = loop {
            view.changed().await.unwrap();
            let v = view.borrow_and_update().clone().unwrap();
            if v.snapshot.phase == Phase::Aligning && v.snapshot.velocity != Point::default() {
                break (v.snapshot.frame, v.snapshot.phase.name().to_string());
            }
        };
        let server = match fault {
            Fault::Kill => {
                let left_at = server.kill().await;
                relay.set_backend(None);
                wait_link(&mut view, false).await;
                // Restart where the stage was left, behind the same address.
                let cfg = ServerConfig {
                    start: left_at,
                    ..cfg
                };
                let again = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
                relay.set_backend(Some(again.addr()));
                again
            }
            Fault::Freeze => {
                // Hang the server while the stage is moving.
                for _ in 0..5000 {
                    if server.stage().moving() {
                        break;
                    }
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                server.set_frozen(true);
                assert!(server.stage().moving());
                wait_link(&mut view, false).await;
                // The watchdog stopped the stage meanwhile.
                for _ in 0..1000 {
                    if !server.stage().moving() {
                        break;
                    }
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
                let st = server.stage();
                assert!(!st.moving() && st.watchdog_tripped(), "{st:?}");
                server.set_frozen(false);
                server
            }
        };
        // However long the machine takes (the camera is paced on the wall
        // clock): the link comes back, the loop reaches holding, the run
        // is ended.
        wait_link(&mut view, true).await;
        loop {
            view.changed().await.unwrap();
            let v = view.borrow_and_update().clone().unwrap();
            if v.snapshot.phase == Phase::Holding {
                run.control.stop();
                break;
            }
        }
        let rep = run.finish().await.unwrap();
        server.kill().await;
        Outcome {
            rep,
            fault_frame,
            fault_phase,
        }
    })
}

async fn wait_link(
    view: &mut tokio::sync::watch::Receiver<Option<std::sync::Arc<smfcouple::runtime::View>>>,
    up: bool,
) {
    loop {
        view.changed().await.unwrap();
        if let Some(v) = view.borrow_and_update().clone()
            && v.snapshot.stage_link_up == up
        {
            return;
        }
    }
}

fn check_safe_stop_and_recovery(o: &Outcome, what: &str) {
    let rep = &o.rep;
    let rows = &rep.rows;
    assert_eq!(rep.frames_dropped(), 0);
    assert_eq!(rows.len() as u64, rep.processed);
    assert!(rows.len() < 20_000, "ended once holding again");
    assert_eq!(o.fault_phase, "aligning");
    assert!(rep.link_downs >= 1, "{what}: no link down seen");
    assert_eq!(
        rep.commands_while_down, 0,
        "{what}: motion commanded while down"
    );
    let down_msg = rep
        .messages
        .iter()
        .find(|m| m.text.contains("stage link down"))
        .unwrap_or_else(|| panic!("{what}: no link-down message"));
    let up_msg = rep
        .messages
        .iter()
        .find(|m| m.text.contains("stage link restored"))
        .unwrap_or_else(|| panic!("{what}: no recovery message"));
    println!(
        "{what}: fault after frame {}, down at frame {} ({}), up at frame {}; \
         {} command(s) in flight dropped",
        o.fault_frame, down_msg.frame, down_msg.text, up_msg.frame, rep.commands_in_flight_dropped
    );
    // The core stops commanding at once: the first frame it processes
    // after the failure is in the safe state (a handful of frames at most
    // between the last frame seen before the fault and the failure
    // reaching the core: the frames in flight).
    let first_safe = rows
        .iter()
        .find(|r| r.frame > o.fault_frame && r.state == State::Safe)
        .unwrap_or_else(|| panic!("{what}: never safe"))
        .frame;
    assert!(
        first_safe <= o.fault_frame + 3,
        "{what}: safe only at frame {first_safe}, fault after {}",
        o.fault_frame
    );
    // No motion while down, in the telemetry too.
    for r in rows
        .iter()
        .filter(|r| r.frame >= first_safe && r.frame < up_msg.frame)
    {
        assert_eq!((r.vx, r.vy), (0.0, 0.0), "{what}: frame {}", r.frame);
        assert_eq!(r.state, State::Safe, "{what}: frame {}", r.frame);
    }
    // The acquisition was not restarted: the references stay identified
    // throughout, and the loop resumes and reaches holding.
    assert!(
        rows.iter()
            .filter(|r| r.frame > o.fault_frame)
            .all(|r| r.fiber_x.is_finite()),
        "{what}: identification lost"
    );
    let resumed = rows
        .iter()
        .filter(|r| r.frame > up_msg.frame)
        .any(|r| r.state == State::Holding);
    assert!(resumed, "{what}: never holding after the link came back");
    assert_eq!(rows.last().unwrap().state, State::Holding, "{what}");
}

#[test]
fn killing_the_server_mid_alignment_stops_then_resumes_to_holding() {
    let o = run_with_fault(Fault::Kill);
    check_safe_stop_and_recovery(&o, "killed server");
}

#[test]
fn a_server_that_stops_answering_is_treated_like_a_dead_one() {
    let o = run_with_fault(Fault::Freeze);
    check_safe_stop_and_recovery(&o, "frozen server");
}

#[test]
fn headless_over_tcp_reaches_holding_like_in_process() {
    let o = rt().block_on(async {
        let scene = Scene::preset("single").unwrap();
        let cfg = ServerConfig {
            stage: scene.stage.clone(),
            start: scene.fiber_start,
            ..client_clock()
        };
        let server = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
        let sim = Simulator::new(scene, 2).unwrap();
        let run = Runtime::start(
            Source::Simulator(Box::new(sim)),
            RuntimeConfig {
                frames: 200,
                stage: StageLink::Tcp {
                    addr: server.addr().to_string(),
                    timeouts: LinkTimeouts {
                        request: Duration::from_secs(2),
                        ..fast_link()
                    },
                },
                ..RuntimeConfig::default()
            },
        )
        .await
        .unwrap();
        let rep = run.finish().await.unwrap();
        let p = server.kill().await;
        (rep, p)
    });
    let (rep, last) = o;
    assert_eq!(rep.link_downs, 0);
    assert_eq!(rep.rows.last().unwrap().state, State::Holding);
    let tail: Vec<f64> = rep.rows[150..].iter().map(|r| r.separation_mfd).collect();
    let worst = tail.iter().cloned().fold(0.0, f64::max);
    println!("over TCP: worst separation in the last 50 frames {worst:.3} MFD");
    assert!(worst < 0.3, "{worst}");
    // The simulator took its stage position from the server: the frames'
    // fiber is where the server put it.
    let r = rep.rows.last().unwrap();
    assert!((r.true_fiber_x - last.x).abs() < 5.0 && (r.true_fiber_y - last.y).abs() < 5.0);
    assert!(r.true_fiber_x != 110.0, "the fiber moved");
}

// ---- the stage server as its own process ----

use crate::common::relay::Relay;
use crate::common::stage_process;

fn spawn_server(listen: &str, start: Option<Point>) -> (std::process::Child, std::net::SocketAddr) {
    let start = start.map(|p| format!("{},{}", p.x, p.y));
    let (child, addr) = stage_process::spawn_stage_server(listen, start.as_deref());
    (child, addr.parse().unwrap())
}

#[test]
fn stage_server_process_is_killed_and_restarted_where_it_was_left() {
    let (mut a, first) = spawn_server("127.0.0.1:0", None);
    let relay = Relay::start(Some(first));
    let addr = relay.addr();
    rt().block_on(async {
        let mut st = TcpStage::new(&format!("tcp://{addr}"), LinkTimeouts::default()).unwrap();
        assert_eq!(st.connect().await.unwrap(), Point::new(110.0, 140.0));
        st.set_velocity(Point::new(10.0, 0.0)).await.unwrap();
        // Client clock: 10 px/s for 1 s of frame time.
        let p = st.position(1.0).await.unwrap();
        assert!(
            (p.x - 120.0).abs() < 1e-9 && (p.y - 140.0).abs() < 1e-9,
            "{p:?}"
        );
        a.kill().unwrap();
        a.wait().unwrap();
        relay.set_backend(None);
        assert!(st.heartbeat().await.is_err(), "a killed server is an error");
        assert!(st.connect().await.is_err());
        // A port of its own (the old one may be taken by now), behind the
        // address the client knows.
        let (mut b, again) = spawn_server("127.0.0.1:0", Some(p));
        relay.set_backend(Some(again));
        assert_eq!(
            st.connect().await.unwrap(),
            p,
            "restarted where it was left"
        );
        b.kill().unwrap();
        b.wait().unwrap();
    });
}

#[test]
fn stage_server_refuses_a_network_address_without_the_flag() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args(["stage-server", "--listen", "0.0.0.0:0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--allow-remote") && err.contains("0.0.0.0"),
        "{err}"
    );
}

#[test]
fn a_server_that_comes_up_late_is_waited_for_in_the_safe_state() {
    let rep = rt().block_on(async {
        // An address with no server behind it yet.
        let relay = Relay::start(None);
        let addr = relay.addr();
        let scene = Scene::preset("single").unwrap();
        let cfg = ServerConfig {
            stage: scene.stage.clone(),
            start: scene.fiber_start,
            ..client_clock()
        };
        let sim = Simulator::new(scene, 1).unwrap();
        let run = Runtime::start(
            Source::Simulator(Box::new(sim)),
            RuntimeConfig {
                frames: 20_000,
                paced_hz: Some(HZ),
                stage: StageLink::Tcp {
                    addr: addr.to_string(),
                    timeouts: fast_link(),
                },
                ..RuntimeConfig::default()
            },
        )
        .await
        .unwrap();
        let mut view = run.display.clone();
        // The references get identified without a stage; the loop then
        // waits, safe, for the link.
        loop {
            view.changed().await.unwrap();
            let v = view.borrow_and_update().clone().unwrap();
            if let Phase::Safe(why) = &v.snapshot.phase {
                assert!(why.is_stage_link(), "{why:?}");
                assert!(why.to_string().starts_with("stage link down"), "{why}");
                break;
            }
            assert!(
                !matches!(v.snapshot.phase, Phase::Aligning | Phase::Holding),
                "closed the loop without a stage"
            );
        }
        let server = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
        relay.set_backend(Some(server.addr()));
        // However long the machine takes to get there (the camera is
        // paced on the wall clock): the loop reaches holding, then the run
        // is ended.
        loop {
            if view.changed().await.is_err() {
                break;
            }
            let v = view.borrow_and_update().clone().unwrap();
            if v.snapshot.phase == Phase::Holding {
                run.control.stop();
                break;
            }
        }
        let rep = run.finish().await.unwrap();
        server.kill().await;
        rep
    });
    assert_eq!(rep.commands_while_down, 0);
    assert_eq!(rep.frames_dropped(), 0);
    assert!(
        rep.messages
            .iter()
            .any(|m| m.text.contains("stage link restored"))
    );
    assert_eq!(rep.rows.last().unwrap().state, State::Holding);
}
