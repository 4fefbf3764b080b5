//! The stage server under a hostile or broken network: idle and slow
//! connections, floods, overlong lines, a second client, a silent
//! controller, a frozen server, bad client times, and a server killed and
//! restarted under a running loop.
//!
//! Real sockets on 127.0.0.1 with ephemeral ports. Nothing passes or fails
//! on the speed of the machine: waits are for events with generous
//! deadlines, and the bounds asserted hold on a slow machine; every test
//! ends the servers, processes and tasks it started.

use smfcouple::core::acquire::State;
use smfcouple::core::acquire::{Phase, SafeCause};
use smfcouple::core::frame::Point;
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::sim::simulator::Simulator;
use smfcouple::core::sim::stage::StageParams;
use smfcouple::runtime::protocol::{ErrorKind, Reply, Request};
use smfcouple::runtime::server::{Clock, ServerConfig, ServerHandle, ServerStage};
use smfcouple::runtime::stage::{LinkTimeouts, Stage, StageError, TcpStage};
use smfcouple::runtime::{RunReport, Runtime, RuntimeConfig, Source, StageLink, View};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::common::relay::Relay;
use crate::common::stage_process;
use crate::common::wire::{Raw, kind, rt};

/// Deadline for anything the tests wait for.
const DEADLINE: Duration = Duration::from_secs(20);

fn client_clock() -> ServerConfig {
    ServerConfig {
        clock: Clock::Client,
        ..ServerConfig::default()
    }
}

/// A client with generous timeouts: it waits as long as a slow machine
/// needs, so only the server's behaviour decides.
fn patient() -> LinkTimeouts {
    LinkTimeouts {
        connect: DEADLINE,
        request: DEADLINE,
        ..LinkTimeouts::default()
    }
}

fn hello() -> Request {
    Request::Hello {
        client: "test".into(),
    }
}

/// Connect a well-behaved controller, send one velocity and one position:
/// the time all that took.
async fn good_client(addr: std::net::SocketAddr) -> (TcpStage, Duration) {
    let t0 = Instant::now();
    let mut st = TcpStage::new(&addr.to_string(), patient()).unwrap();
    st.connect().await.expect("the good client is served");
    st.set_velocity(Point::new(10.0, 0.0)).await.unwrap();
    st.position(0.05).await.unwrap();
    (st, t0.elapsed())
}

// ---- 1. one controller; idle, slow and flooding connections ----

#[test]
fn idle_connections_never_lock_out_a_real_client() {
    rt().block_on(async {
        let s = ServerHandle::bind("127.0.0.1:0", client_clock())
            .await
            .unwrap();
        let addr = s.addr();
        // 200 connections that never send anything, all open at once.
        let mut idle = Vec::new();
        for _ in 0..200 {
            idle.push(TcpStream::connect(addr).await.unwrap());
        }
        let (st, waited) = good_client(addr).await;
        println!("good client served in {waited:?} with 200 idle connections opened before it");
        assert!(waited < Duration::from_secs(5), "{waited:?}");
        assert!(s.controlled());
        assert!(s.connections() <= 16, "{} open", s.connections());
        // The idle ones are all closed by the server (none sent a line).
        let t0 = Instant::now();
        for c in idle.iter_mut() {
            let mut b = [0u8; 512];
            loop {
                let n = tokio::time::timeout(DEADLINE, c.read(&mut b))
                    .await
                    .expect("an idle connection is closed")
                    .unwrap_or(0);
                if n == 0 {
                    break;
                }
            }
        }
        println!("all 200 idle connections closed within {:?}", t0.elapsed());
        // The good client goes; once the server has seen it go (however
        // long a loaded machine takes), a new one is served at once.
        drop(st);
        let t0 = Instant::now();
        while s.controlled() {
            assert!(
                t0.elapsed() < DEADLINE,
                "the server never saw the controller go"
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let (st, waited) = good_client(addr).await;
        assert!(waited < Duration::from_secs(5), "{waited:?}");
        drop(st);
        s.kill().await;
    });
}

#[test]
fn slow_and_flooding_clients_never_delay_a_good_one_beyond_the_heartbeat_timeout() {
    rt().block_on(async {
        let s = ServerHandle::bind("127.0.0.1:0", client_clock())
            .await
            .unwrap();
        let addr = s.addr();
        // Slow clients: one byte every 20 ms, never a newline (at most 5 s).
        let mut slow = Vec::new();
        for _ in 0..5 {
            slow.push(tokio::spawn(async move {
                let mut c = TcpStream::connect(addr).await.unwrap();
                let t0 = Instant::now();
                for _ in 0..250 {
                    if c.write_all(b"{").await.is_err() {
                        return Some(t0.elapsed());
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                None
            }));
        }
        // A flood: 300 more connections opened and left idle, while the
        // good client works.
        let flood = tokio::spawn(async move {
            let mut held = Vec::new();
            for _ in 0..300 {
                if let Ok(c) = TcpStream::connect(addr).await {
                    held.push(c);
                }
            }
            held.len()
        });
        tokio::time::sleep(Duration::from_millis(50)).await;
        let (mut st, waited) = good_client(addr).await;
        // Then 100 requests as the runtime makes them; the slowest one.
        let mut worst = Duration::ZERO;
        for k in 0..100 {
            let t0 = Instant::now();
            st.position(0.05 + k as f64 * 0.01).await.unwrap();
            worst = worst.max(t0.elapsed());
        }
        let opened = flood.await.unwrap();
        println!(
            "good client served in {waited:?} beside 5 slow clients and a flood of {opened}; \
             slowest of 100 requests {worst:?}"
        );
        assert!(waited < Duration::from_secs(5), "{waited:?}");
        assert!(worst < Duration::from_secs(5), "{worst:?}");
        assert!(s.connections() <= 16, "{} open", s.connections());
        for h in slow {
            let closed = h.await.unwrap();
            let t = closed.expect("a slow client is closed by the server");
            println!("slow client closed after {t:?}");
            assert!(t < Duration::from_secs(5), "{t:?}");
        }
        drop(st);
        s.kill().await;
    });
}

#[test]
fn a_client_trickling_bytes_is_closed_at_the_heartbeat_timeout() {
    rt().block_on(async {
        let cfg = client_clock();
        let timeout = cfg.watchdog;
        let s = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
        let addr = s.addr();
        // One byte every 20 ms, never a newline, for at most 5 s.
        let slow = tokio::spawn(async move {
            let mut c = TcpStream::connect(addr).await.unwrap();
            let t0 = Instant::now();
            for _ in 0..250 {
                if c.write_all(b" ").await.is_err() {
                    return Some(t0.elapsed());
                }
                let mut b = [0u8; 256];
                let r = tokio::time::timeout(Duration::from_millis(20), c.read(&mut b)).await;
                if let Ok(Ok(0) | Err(_)) = r {
                    return Some(t0.elapsed());
                }
            }
            None
        });
        tokio::time::sleep(Duration::from_millis(50)).await;
        let (st, waited) = good_client(addr).await;
        let closed = slow.await.unwrap().expect("the trickling client is closed");
        println!("trickling client closed after {closed:?}; good client served in {waited:?}");
        assert!(closed >= timeout, "closed before the timeout: {closed:?}");
        assert!(closed < Duration::from_secs(5), "{closed:?}");
        assert!(waited < Duration::from_secs(5), "{waited:?}");
        drop(st);
        s.kill().await;
    });
}

#[test]
fn a_second_client_is_told_busy_at_once_and_served_read_only() {
    rt().block_on(async {
        let cfg = ServerConfig {
            // Long enough that the controller stays it between its lines.
            watchdog: Duration::from_secs(5),
            ..client_clock()
        };
        let s = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
        let mut a = Raw::connect(s.addr()).await;
        assert!(matches!(a.send(&hello()).await, Reply::Hello { .. }));
        let r = a.send(&Request::Velocity { vx: 10.0, vy: 0.0 }).await;
        assert!(matches!(r, Reply::Velocity { .. }), "{r:?}");

        let mut b = Raw::connect(s.addr()).await;
        let t0 = Instant::now();
        let r = b.send(&hello()).await;
        println!("second client answered in {:?}: {r:?}", t0.elapsed());
        match &r {
            Reply::Error { kind, detail } => {
                assert_eq!(*kind, ErrorKind::Busy);
                assert!(detail.contains("another client"), "{detail}");
            }
            _ => panic!("{r:?}"),
        }
        // Read-only: status and position are served, motion is not.
        let r = b.send(&Request::Status {}).await;
        assert!(matches!(r, Reply::Status { .. }), "{r:?}");
        let r = b.send(&Request::Position { t: None }).await;
        assert!(matches!(r, Reply::Position { .. }), "{r:?}");
        for req in [
            Request::Velocity { vx: -50.0, vy: 0.0 },
            Request::Move { x: 10.0, y: 10.0 },
            Request::Stop {},
            Request::Position { t: Some(3.0) },
        ] {
            let r = b.send(&req).await;
            assert_eq!(kind(&r), Some(ErrorKind::Busy), "{req:?}: {r:?}");
        }
        assert!(s.stage().moving(), "the controller's motion stands");
        // The controller goes: the stage stops and the next hello wins.
        drop(a);
        let t0 = Instant::now();
        loop {
            let r = b.send(&hello()).await;
            if matches!(r, Reply::Hello { .. }) {
                break;
            }
            assert_eq!(kind(&r), Some(ErrorKind::Busy));
            assert!(t0.elapsed() < DEADLINE, "control never released");
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert!(!s.stage().moving());
        let r = b.send(&Request::Velocity { vx: 1.0, vy: 0.0 }).await;
        assert!(matches!(r, Reply::Velocity { .. }), "{r:?}");
        drop(b);
        s.kill().await;
    });
}

#[test]
fn motion_before_hello_is_refused() {
    rt().block_on(async {
        let s = ServerHandle::bind("127.0.0.1:0", client_clock())
            .await
            .unwrap();
        let mut c = Raw::connect(s.addr()).await;
        let r = c.send(&Request::Velocity { vx: 10.0, vy: 0.0 }).await;
        assert_eq!(kind(&r), Some(ErrorKind::NotController), "{r:?}");
        assert!(!s.stage().moving());
        // A hello cut short by the end of the connection is no hello.
        c.wr.write_all(b"{\"op\":\"hel").await.unwrap();
        c.wr.shutdown().await.unwrap();
        let got = c.until_closed().await;
        assert_eq!(got.len(), 1);
        assert_eq!(kind(&got[0]), Some(ErrorKind::Malformed));
        assert!(!s.controlled());
        s.kill().await;
    });
}

#[test]
fn an_overlong_line_is_refused_and_the_connection_closed_without_reading_it_whole() {
    rt().block_on(async {
        let cfg = client_clock();
        let max = cfg.max_line;
        let s = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
        // One byte over the limit, no newline: refused at once.
        let mut c = Raw::connect(s.addr()).await;
        c.wr.write_all(&vec![b'x'; max + 1]).await.unwrap();
        let got = c.until_closed().await;
        match got.as_slice() {
            [Reply::Error { kind, detail }] => {
                assert_eq!(*kind, ErrorKind::TooLong);
                assert!(detail.contains(&max.to_string()), "{detail}");
            }
            _ => panic!("{got:?}"),
        }
        // A 256 MiB line: the server stops reading long before its end.
        let mut c = TcpStream::connect(s.addr()).await.unwrap();
        let chunk = vec![b'9'; 1 << 16];
        let mut sent = 0usize;
        let res = tokio::time::timeout(DEADLINE, async {
            while sent < 256 << 20 {
                if c.write_all(&chunk).await.is_err() {
                    return true;
                }
                sent += chunk.len();
            }
            false
        })
        .await;
        println!(
            "overlong line: the server closed after {} KiB were sent",
            sent >> 10
        );
        assert_eq!(res, Ok(true), "the server read on (sent {sent} bytes)");
        // Exactly the limit is still a line (refused as JSON, not for size).
        let mut c = Raw::connect(s.addr()).await;
        let mut edge = vec![b' '; max - 2];
        edge.insert(0, b'[');
        edge.push(b']');
        edge.push(b'\n');
        c.wr.write_all(&edge).await.unwrap();
        let r = c.reply().await.unwrap();
        assert_eq!(kind(&r), Some(ErrorKind::Malformed), "{r:?}");
        s.kill().await;
    });
}

#[test]
fn a_silent_controller_is_closed_and_the_stage_stopped() {
    rt().block_on(async {
        let s = ServerHandle::bind("127.0.0.1:0", client_clock())
            .await
            .unwrap();
        let mut a = Raw::connect(s.addr()).await;
        assert!(matches!(a.send(&hello()).await, Reply::Hello { .. }));
        a.send(&Request::Velocity { vx: 10.0, vy: 0.0 }).await;
        assert!(s.stage().moving());
        let t0 = Instant::now();
        let got = a.until_closed().await;
        let closed = t0.elapsed();
        println!("silent controller closed after {closed:?}: {got:?}");
        assert!(
            got.iter().all(|r| kind(r) == Some(ErrorKind::Timeout)),
            "{got:?}"
        );
        let st = s.stage();
        assert!(!st.moving() && st.watchdog_tripped(), "{st:?}");
        assert!(!s.controlled());
        let (st, _) = good_client(s.addr()).await;
        drop(st);
        s.kill().await;
    });
}

#[test]
fn connections_are_capped() {
    rt().block_on(async {
        let cfg = ServerConfig {
            max_conns: 8,
            watchdog: Duration::from_secs(10),
            ..client_clock()
        };
        let s = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
        let mut held = Vec::new();
        let mut most = 0;
        for _ in 0..100 {
            held.push(TcpStream::connect(s.addr()).await.unwrap());
            most = most.max(s.connections());
        }
        // Give the server the time it needs to accept what is queued.
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(200) {
            most = most.max(s.connections());
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        println!("100 connections opened: at most {most} open on the server");
        assert!(most <= 8, "{most}");
        // The controller is never the one closed to make room.
        let mut a = Raw::connect(s.addr()).await;
        assert!(matches!(a.send(&hello()).await, Reply::Hello { .. }));
        for _ in 0..50 {
            held.push(TcpStream::connect(s.addr()).await.unwrap());
        }
        assert_eq!(a.send(&Request::Heartbeat {}).await, Reply::Heartbeat);
        assert!(s.controlled());
        drop(held);
        drop(a);
        s.kill().await;
    });
}

// ---- 2. a frozen server ----

/// The server's core driven with explicit times, as a server frozen for
/// 3 s (SIGSTOP, or starved of the CPU) would run it when it resumes:
/// either its watchdog tick or the controller's buffered heartbeat comes
/// first. Motion is integrated up to the last line plus the heartbeat
/// timeout and no further.
#[test]
fn a_frozen_server_never_applies_motion_older_than_the_heartbeat_timeout() {
    let start = Point::new(110.0, 140.0);
    let watchdog = 0.25;
    let fresh = || {
        let mut st =
            ServerStage::new(StageParams::default(), start, watchdog).with_clock(Clock::Wall);
        st.begin_session(10.0);
        assert!(matches!(st.line(&hello(), 10.0), Reply::Hello { .. }));
        st.line(&Request::Velocity { vx: 40.0, vy: 0.0 }, 10.0);
        st.line(&Request::Heartbeat {}, 10.1);
        st
    };
    // The last line at 10.1, allowed to 10.35: 40 px/s × 0.35 s.
    let allowed = 40.0 * 0.35;
    let check = |st: &ServerStage, what: &str| {
        let drift = st.position().x - start.x;
        println!("{what}: drift {drift:.3} px (3 s frozen at 40 px/s would be 124 px)");
        assert!((drift - allowed).abs() < 1e-9, "{what}: {drift}");
        assert!(!st.moving() && st.watchdog_tripped(), "{what}: {st:?}");
    };
    // The watchdog tick first, then the buffered heartbeat (refused).
    let mut st = fresh();
    assert!(st.tick(13.1));
    check(&st, "tick first");
    let r = st.line(&Request::Heartbeat {}, 13.1);
    assert_eq!(kind(&r), Some(ErrorKind::Timeout), "{r:?}");
    check(&st, "tick first");
    // The buffered heartbeat first.
    let mut st = fresh();
    let r = st.line(&Request::Heartbeat {}, 13.1);
    assert_eq!(kind(&r), Some(ErrorKind::Timeout), "{r:?}");
    check(&st, "line first");
    // A buffered velocity after the freeze is refused too.
    let mut st = fresh();
    let r = st.line(&Request::Velocity { vx: 40.0, vy: 0.0 }, 13.1);
    assert_eq!(kind(&r), Some(ErrorKind::Timeout), "{r:?}");
    check(&st, "velocity first");
    // A move target is held to the same bound.
    let mut st = ServerStage::new(StageParams::default(), start, watchdog).with_clock(Clock::Wall);
    st.begin_session(0.0);
    st.line(&Request::Move { x: 250.0, y: 140.0 }, 0.0);
    st.tick(5.0);
    let drift = st.position().x - start.x;
    assert!(drift <= 200.0 * watchdog + 1e-9, "move: {drift}");
    // Lines on time keep it moving.
    let mut st = fresh();
    for k in 1..=10 {
        let r = st.line(&Request::Heartbeat {}, 10.1 + k as f64 * 0.2);
        assert_eq!(r, Reply::Heartbeat);
        assert!(!st.tick(10.1 + k as f64 * 0.2 + 0.1));
    }
    assert!(st.moving());
    // Lines up to 12.1, the last tick at 12.2.
    assert!((st.position().x - start.x - 40.0 * 2.2).abs() < 1e-6);
}

fn signal(pid: u32, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig} {pid}");
}

/// The same with a real process on the wall clock: SIGSTOP for 1.5 s (six
/// watchdog timeouts: the fault's length, nothing to wait for) while its
/// controller goes on sending heartbeats, then SIGCONT.
#[test]
fn a_stopped_and_continued_server_process_does_not_drift() {
    const STOPPED_FOR: Duration = Duration::from_millis(1500);
    let (mut child, addr) = stage_process::spawn_stage_server_with(
        "127.0.0.1:0",
        &["--clock", "wall", "--watchdog-ms", "250"],
        false,
    );
    let addr: std::net::SocketAddr = addr.parse().unwrap();
    let pid = child.id();
    let res = std::panic::catch_unwind(|| {
        rt().block_on(async {
            let mut a = Raw::connect(addr).await;
            let Reply::Hello { x: x0, .. } = a.send(&hello()).await else {
                panic!("no hello")
            };
            let t0 = Instant::now();
            let r = a.send(&Request::Velocity { vx: 20.0, vy: 0.0 }).await;
            assert!(matches!(r, Reply::Velocity { .. }), "{r:?}");
            signal(pid, "-STOP");
            let before_stop = t0.elapsed();
            // Heartbeats pile up in the socket while the server is stopped.
            let wr_task = {
                let mut wr = a.wr;
                tokio::spawn(async move {
                    for _ in 0..75 {
                        if wr
                            .write_all(Request::Heartbeat {}.to_line().as_bytes())
                            .await
                            .is_err()
                        {
                            break;
                        }
                        tokio::time::sleep(Duration::from_millis(20)).await;
                    }
                })
            };
            tokio::time::sleep(STOPPED_FOR).await;
            signal(pid, "-CONT");
            wr_task.await.unwrap();
            // The server answers (the replies before it noticed, then the
            // refusal) and closes the silent controller's connection.
            let mut rd = a.rd;
            let mut line = String::new();
            let mut replies = 0;
            loop {
                line.clear();
                let n = tokio::time::timeout(DEADLINE, rd.read_line(&mut line))
                    .await
                    .expect("the server resumes")
                    .unwrap_or(0);
                if n == 0 {
                    break;
                }
                replies += 1;
            }
            let mut b = Raw::connect(addr).await;
            let Reply::Status {
                x,
                vx,
                watchdog_tripped,
                ..
            } = b.send(&Request::Status {}).await
            else {
                panic!("no status")
            };
            let drift = x - x0;
            // Motion from the velocity to the stop, plus the timeout.
            let allowed = 20.0 * (before_stop.as_secs_f64() + 0.25) + 0.5;
            println!(
                "SIGSTOP {STOPPED_FOR:?}: drift {drift:.2} px (allowed {allowed:.2}; at 20 px/s \
                 that would be {:.0}), {replies} replies before the close",
                20.0 * STOPPED_FOR.as_secs_f64()
            );
            assert!(drift <= allowed, "{drift} > {allowed}");
            assert_eq!(vx, 0.0);
            assert!(watchdog_tripped);
        })
    });
    let _ = child.kill();
    let _ = child.wait();
    if let Err(e) = res {
        std::panic::resume_unwind(e);
    }
}

// ---- 3. times from a client ----

#[test]
fn client_times_are_validated_and_a_new_client_starts_fresh() {
    rt().block_on(async {
        let s = ServerHandle::bind("127.0.0.1:0", client_clock())
            .await
            .unwrap();
        let mut a = Raw::connect(s.addr()).await;
        a.send(&hello()).await;
        a.send(&Request::Velocity { vx: 10.0, vy: 0.0 }).await;
        let r = a.send(&Request::Position { t: Some(0.5) }).await;
        assert!(matches!(r, Reply::Position { t, .. } if t == 0.5), "{r:?}");
        let bad = |r: &Reply, what: &str| match r {
            Reply::Error { kind, detail } => {
                assert_eq!(*kind, ErrorKind::Invalid, "{what}");
                assert!(detail.contains("'t'"), "{what}: {detail}");
                assert!(detail.contains(what), "{what}: {detail}");
            }
            _ => panic!("{what}: {r:?}"),
        };
        let r = a.send(&Request::Position { t: Some(1e300) }).await;
        bad(&r, "within");
        assert!(!s.stage().moving(), "a bad time stops the stage");
        a.send(&Request::Velocity { vx: 10.0, vy: 0.0 }).await;
        let r = a.send(&Request::Position { t: Some(0.4) }).await;
        bad(&r, "never go back");
        a.send(&Request::Velocity { vx: 10.0, vy: 0.0 }).await;
        let r = a.send(&Request::Position { t: Some(2.0) }).await;
        bad(&r, "at most 1 s");
        // Non-finite numbers are not JSON at all.
        a.wr.write_all(b"{\"op\":\"position\",\"t\":1e999}\n")
            .await
            .unwrap();
        assert_eq!(kind(&a.reply().await.unwrap()), Some(ErrorKind::Malformed));
        let st = s.stage();
        assert!(st.time() <= 0.5, "{st:?}");
        drop(a);
        // The next client, its frame times from 0 again, moves the stage.
        let mut st = TcpStage::new(&s.addr().to_string(), patient()).unwrap();
        let t0 = Instant::now();
        let p0 = loop {
            match st.connect().await {
                Ok(p) => break p,
                Err(StageError::Refused {
                    kind: ErrorKind::Busy,
                    ..
                }) if t0.elapsed() < DEADLINE => tokio::time::sleep(Duration::from_millis(5)).await,
                Err(e) => panic!("{e}"),
            }
        };
        st.position(0.0).await.unwrap();
        st.set_velocity(Point::new(10.0, 0.0)).await.unwrap();
        let p = st.position(1.0).await.unwrap();
        assert!((p.x - p0.x - 10.0).abs() < 1e-9, "{p:?} from {p0:?}");
        drop(st);
        s.kill().await;
    });
}

// ---- 4. a server killed and restarted under a running loop ----

fn fast_link() -> LinkTimeouts {
    LinkTimeouts {
        connect: Duration::from_millis(200),
        request: Duration::from_millis(50),
        heartbeat: Duration::from_millis(20),
        retry: Duration::from_millis(20),
        guard_horizon: 0.1,
    }
}

/// Frames of 50 ms simulated time at 250 per wall-clock second.
const HZ: f64 = 250.0;

type ViewRx = tokio::sync::watch::Receiver<Option<Arc<View>>>;

/// Wait for a view satisfying `f`; panics on a failed run or the deadline.
async fn wait_view(view: &mut ViewRx, what: &str, f: impl Fn(&View) -> bool) -> Arc<View> {
    let t0 = Instant::now();
    loop {
        let left = DEADLINE.saturating_sub(t0.elapsed());
        tokio::time::timeout(left, view.changed())
            .await
            .unwrap_or_else(|_| panic!("{what}: not within {DEADLINE:?}"))
            .unwrap();
        let v = view.borrow_and_update().clone().unwrap();
        if f(&v) {
            return v;
        }
    }
}

fn paced_run_cfg(addr: &str, limit: f64) -> RuntimeConfig {
    RuntimeConfig {
        frames: 200_000,
        paced_hz: Some(HZ),
        lockstep: true,
        stage: StageLink::Tcp {
            addr: addr.to_string(),
            timeouts: fast_link(),
        },
        link_outage_limit: limit,
        ..RuntimeConfig::default()
    }
}

fn never_failed(rep: &RunReport) {
    assert!(
        rep.rows.iter().all(|r| r.state != State::Failed),
        "failed: {:?}",
        rep.messages.iter().rev().take(5).collect::<Vec<_>>()
    );
}

#[test]
fn a_killed_server_process_restarted_with_its_state_resumes_holding() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("stage.json");
    let state_s = state.to_str().unwrap().to_string();
    let (a, first) =
        stage_process::spawn_stage_server_with("127.0.0.1:0", &["--state", &state_s], false);
    // The client's address is the relay's: the restarted server gets a
    // port of its own (the old one may be taken by then).
    let relay = Relay::start(Some(first.parse().unwrap()));
    let addr = relay.addr().to_string();
    let mut children = vec![a];
    let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        rt().block_on(async {
            let scene = Scene::preset("single").unwrap();
            let sim = Simulator::new(scene, 1).unwrap();
            let run = Runtime::start(Source::Simulator(Box::new(sim)), paced_run_cfg(&addr, 30.0))
                .await
                .unwrap();
            let mut view = run.display.clone();
            wait_view(&mut view, "holding", |v| v.snapshot.phase == Phase::Holding).await;
            // While holding the stage moves a little: wait for the state
            // file to have been written since the start (every 0.5 s).
            let t0 = Instant::now();
            let start = std::fs::read(&state).unwrap();
            while std::fs::read(&state).unwrap() == start {
                assert!(t0.elapsed() < DEADLINE, "the state file is never rewritten");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            // Kill it by its PID; it ends.
            let a = &mut children[0];
            signal(a.id(), "-KILL");
            let status = a.wait().unwrap();
            assert!(!status.success(), "{status:?}");
            let down = wait_view(&mut view, "link down", |v| !v.snapshot.stage_link_up).await;
            let saved: serde_json::Value =
                serde_json::from_slice(&std::fs::read(&state).unwrap()).unwrap();
            println!(
                "killed at frame {}; state file {saved}",
                down.snapshot.frame
            );
            relay.set_backend(None);
            // The same state file, behind the same address.
            let (b, again) = stage_process::spawn_stage_server_with(
                "127.0.0.1:0",
                &["--state", &state_s],
                false,
            );
            children.push(b);
            relay.set_backend(Some(again.parse().unwrap()));
            let up = wait_view(&mut view, "holding again", |v| {
                v.snapshot.stage_link_up && v.snapshot.phase == Phase::Holding
            })
            .await;
            println!("holding again at frame {}", up.snapshot.frame);
            run.control.stop();
            let rep = run.finish().await.unwrap();
            never_failed(&rep);
            assert_eq!(rep.commands_while_down, 0);
            assert!(rep.link_downs >= 1);
            assert_eq!(rep.rows.last().unwrap().state, State::Holding);
            let restored = rep
                .messages
                .iter()
                .find(|m| m.text.contains("stage link restored"))
                .expect("a restored message");
            println!("{}: {}", restored.frame, restored.text);
        })
    }));
    for c in children.iter_mut() {
        let _ = c.kill();
        let _ = c.wait();
    }
    if let Err(e) = res {
        std::panic::resume_unwind(e);
    }
}

#[test]
fn a_stage_moved_while_the_link_was_down_is_identified_again() {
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
        let relay = Relay::start(Some(server.addr()));
        let addr = relay.addr().to_string();
        let sim = Simulator::new(scene, 1).unwrap();
        let run = Runtime::start(Source::Simulator(Box::new(sim)), paced_run_cfg(&addr, 30.0))
            .await
            .unwrap();
        let mut view = run.display.clone();
        wait_view(&mut view, "holding", |v| v.snapshot.phase == Phase::Holding).await;
        let left_at = server.kill().await;
        relay.set_backend(None);
        wait_view(&mut view, "link down", |v| !v.snapshot.stage_link_up).await;
        // It comes back 7 px away (moved by hand, or a controller that
        // lost its position).
        let moved = ServerConfig {
            start: left_at + Point::new(5.0, -5.0),
            ..cfg
        };
        let server = ServerHandle::bind("127.0.0.1:0", moved).await.unwrap();
        relay.set_backend(Some(server.addr()));
        wait_view(&mut view, "identifying again", |v| {
            v.snapshot.stage_link_up && v.snapshot.phase == Phase::ReferencesOn
        })
        .await;
        wait_view(&mut view, "holding again", |v| {
            v.snapshot.phase == Phase::Holding
        })
        .await;
        run.control.stop();
        let rep = run.finish().await.unwrap();
        server.kill().await;
        never_failed(&rep);
        assert_eq!(rep.commands_while_down, 0);
        let again = rep
            .messages
            .iter()
            .find(|m| m.text.contains("identifying the references again"))
            .expect("re-identification announced");
        println!("{}: {}", again.frame, again.text);
        assert!(again.text.contains("7.1 px"), "{}", again.text);
        // No motion between the link coming back and the references found
        // again.
        let ident = rep
            .messages
            .iter()
            .find(|m| m.frame >= again.frame && m.text.contains("references identified"))
            .expect("identified again");
        for r in rep
            .rows
            .iter()
            .filter(|r| r.frame > again.frame && r.frame < ident.frame)
        {
            assert_eq!((r.vx, r.vy), (0.0, 0.0), "frame {}", r.frame);
        }
    });
}

#[test]
fn an_outage_beyond_the_limit_fails_the_run_with_the_reason() {
    rt().block_on(async {
        let scene = Scene::preset("single").unwrap();
        let cfg = ServerConfig {
            stage: scene.stage.clone(),
            start: scene.fiber_start,
            ..client_clock()
        };
        let server = ServerHandle::bind("127.0.0.1:0", cfg).await.unwrap();
        let addr = server.addr().to_string();
        let sim = Simulator::new(scene, 1).unwrap();
        let run = Runtime::start(Source::Simulator(Box::new(sim)), paced_run_cfg(&addr, 1.0))
            .await
            .unwrap();
        let mut view = run.display.clone();
        wait_view(&mut view, "aligning", |v| {
            matches!(v.snapshot.phase, Phase::Aligning | Phase::Holding)
        })
        .await;
        server.kill().await;
        wait_view(&mut view, "safe", |v| {
            matches!(v.snapshot.phase, Phase::Safe(_))
        })
        .await;
        let t0 = Instant::now();
        let v = wait_view(&mut view, "failed", |v| {
            matches!(v.snapshot.phase, Phase::Failed(_))
        })
        .await;
        let after = t0.elapsed();
        let Phase::Failed(why) = &v.snapshot.phase else {
            unreachable!()
        };
        println!("failed {after:?} after going safe: {why}");
        assert!(matches!(why, SafeCause::StageLinkLost { .. }), "{why:?}");
        assert!(why.to_string().contains("1 s outage limit"), "{why}");
        // Never before the limit (the link went down before it went safe).
        assert!(after <= DEADLINE);
        run.control.stop();
        let rep = run.finish().await.unwrap();
        assert_eq!(rep.commands_while_down, 0);
        let down = rep
            .messages
            .iter()
            .find(|m| m.text.contains("stage link down"))
            .unwrap();
        let failed = rep
            .messages
            .iter()
            .find(|m| m.text.contains("outage limit"))
            .unwrap();
        // 1 s of wall time at 250 frames per second: at least a few frames.
        assert!(
            failed.frame > down.frame,
            "{} vs {}",
            failed.frame,
            down.frame
        );
    });
}

#[test]
fn the_server_reports_and_saves_its_position_on_exit() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("stage.json");
    let state_s = state.to_str().unwrap().to_string();
    let (a, addr) =
        stage_process::spawn_stage_server_with("127.0.0.1:0", &["--state", &state_s], true);
    let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        rt().block_on(async {
            let mut st = TcpStage::new(&addr, patient()).unwrap();
            assert_eq!(st.connect().await.unwrap(), Point::new(110.0, 140.0));
            st.position(0.0).await.unwrap();
            st.set_velocity(Point::new(10.0, 0.0)).await.unwrap();
            let p = st.position(1.0).await.unwrap();
            assert_eq!(p, Point::new(120.0, 140.0));
            st.stop().await.unwrap();
        })
    }));
    signal(a.id(), "-TERM");
    let out = a.wait_with_output().unwrap();
    if let Err(e) = res {
        std::panic::resume_unwind(e);
    }
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("stage left at (120, 140)"), "{err}");
    let saved: serde_json::Value = serde_json::from_slice(&std::fs::read(&state).unwrap()).unwrap();
    assert_eq!(saved["x"], 120.0);
    assert_eq!(saved["y"], 140.0);
    // A new server on the same file starts there.
    let (mut b, addr) =
        stage_process::spawn_stage_server_with("127.0.0.1:0", &["--state", &state_s], false);
    let p = rt().block_on(async {
        let mut st = TcpStage::new(&addr, patient()).unwrap();
        st.connect().await
    });
    let _ = b.kill();
    let _ = b.wait();
    assert_eq!(p.unwrap(), Point::new(120.0, 140.0));
}
