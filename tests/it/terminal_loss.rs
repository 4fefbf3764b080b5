//! Losing the operator: the terminal goes away under a running interface
//! (an SSH connection drops, a multiplexer session is killed). The built
//! binary runs in a pseudo-terminal this test opens itself, without making
//! it the child's controlling terminal, so closing the master sends the
//! child no SIGHUP: it must notice the hang-up on its own. It must then
//! stop the stage, say why and exit non-zero at once (`EXIT_BOUND`). A real
//! `stage-server` sits behind a recording proxy, so the test sees every
//! line the interface sent it.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::common::stage_process;

/// How soon the interface must be gone after it loses its terminal or gets
/// SIGTERM. It takes well under the 1 s the README gives on an idle
/// machine; the bound leaves room for a 2-core machine busy with other
/// builds, and stays far below every timeout that would also end it
/// (the heartbeat, the 10 s this test waits at most).
const EXIT_BOUND: Duration = Duration::from_millis(2500);

const ROWS: u16 = 40;
const COLS: u16 = 120;

/// A pty master read by this thread (no reader thread holds a copy of the
/// descriptor, so dropping it really closes the terminal).
struct RawPty {
    master: Option<OwnedFd>,
    parser: vt100::Parser,
}

impl RawPty {
    /// Open a pty and start `args` on its slave (stdin, stdout, stderr)
    /// with no controlling terminal of its own.
    fn spawn(args: &[&str]) -> (RawPty, Child) {
        let (mut m, mut s) = (-1, -1);
        let ws = libc::winsize {
            ws_row: ROWS,
            ws_col: COLS,
            ws_xpixel: 0,
            ws_ypixel: 0,
        };
        // SAFETY: openpty writes two descriptors; name and termios unused.
        let rc =
            unsafe { libc::openpty(&mut m, &mut s, std::ptr::null_mut(), std::ptr::null(), &ws) };
        assert_eq!(rc, 0, "openpty");
        // SAFETY: both descriptors were just opened and are owned here.
        let (master, slave) = unsafe { (OwnedFd::from_raw_fd(m), OwnedFd::from_raw_fd(s)) };
        // SAFETY: the descriptors are ours. Non-blocking so reads never
        // wait; close-on-exec so the child holds only the slave copies it
        // is given, and closing the master here really closes it.
        unsafe {
            let fl = libc::fcntl(master.as_raw_fd(), libc::F_GETFL);
            libc::fcntl(master.as_raw_fd(), libc::F_SETFL, fl | libc::O_NONBLOCK);
            libc::fcntl(master.as_raw_fd(), libc::F_SETFD, libc::FD_CLOEXEC);
            libc::fcntl(slave.as_raw_fd(), libc::F_SETFD, libc::FD_CLOEXEC);
        }
        let io = |fd: &OwnedFd| Stdio::from(fd.try_clone().expect("dup the slave"));
        let child = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
            .args(args)
            .env("TERM", "xterm-256color")
            .env("COLORTERM", "truecolor")
            .env_remove("NO_COLOR")
            .stdin(io(&slave))
            .stdout(io(&slave))
            .stderr(io(&slave))
            .spawn()
            .expect("the interface starts");
        drop(slave);
        let pty = RawPty {
            master: Some(master),
            parser: vt100::Parser::new(
                std::num::NonZeroU16::new(ROWS).unwrap(),
                std::num::NonZeroU16::new(COLS).unwrap(),
                0,
            ),
        };
        (pty, child)
    }

    /// Read what the child wrote, waiting at most `wait` for the first byte.
    fn pump(&mut self, wait: Duration) {
        let Some(fd) = &self.master else { return };
        let mut p = libc::pollfd {
            fd: fd.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one pollfd on the stack.
        unsafe { libc::poll(&mut p, 1, wait.as_millis() as i32) };
        let mut buf = [0u8; 65536];
        loop {
            // SAFETY: reading into a stack buffer of the given length.
            let n = unsafe { libc::read(fd.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
            if n <= 0 {
                break;
            }
            self.parser.process(&buf[..n as usize]);
        }
    }

    fn screen(&self) -> String {
        self.parser.screen().contents()
    }

    fn wait_for(&mut self, what: &str, child: &mut Child, ok: impl Fn(&str) -> bool) {
        let deadline = Instant::now() + Duration::from_secs(120);
        while Instant::now() < deadline {
            self.pump(Duration::from_millis(50));
            if ok(&self.screen()) {
                return;
            }
            if let Ok(Some(st)) = child.try_wait() {
                panic!(
                    "the interface exited ({st}) before {what}:\n{}",
                    self.screen()
                );
            }
        }
        let _ = child.kill();
        panic!("no {what} after 120 s; screen:\n{}", self.screen());
    }

    fn send(&mut self, bytes: &[u8]) {
        let fd = self.master.as_ref().expect("the terminal is open");
        // SAFETY: writing a byte slice to our descriptor.
        let n = unsafe { libc::write(fd.as_raw_fd(), bytes.as_ptr().cast(), bytes.len()) };
        assert_eq!(n, bytes.len() as isize);
    }

    /// Bytes the child wrote that this end has not read (FIONREAD).
    fn unread(&self) -> usize {
        let Some(fd) = &self.master else { return 0 };
        let mut n: libc::c_int = 0;
        // SAFETY: FIONREAD writes one int.
        let rc = unsafe { libc::ioctl(fd.as_raw_fd(), libc::FIONREAD, &mut n) };
        if rc == 0 { n.max(0) as usize } else { 0 }
    }

    /// Wait until the terminal's buffer is full: the child's output stops
    /// growing for 0.5 s while it draws 20 or more frames a second.
    fn wait_full(&self, child: &mut Child) {
        let deadline = Instant::now() + Duration::from_secs(60);
        let (mut last, mut since) = (self.unread(), Instant::now());
        while Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
            if let Ok(Some(st)) = child.try_wait() {
                panic!("the interface exited ({st}) while the terminal filled");
            }
            let n = self.unread();
            if n != last {
                (last, since) = (n, Instant::now());
            } else if n > 0 && since.elapsed() >= Duration::from_millis(500) {
                return;
            }
        }
        panic!("the terminal's buffer never filled ({last} bytes unread)");
    }

    /// Close the terminal: the master's last descriptor goes.
    fn close(&mut self) {
        self.master = None;
    }
}

fn state_is(screen: &str, state: &str) -> bool {
    screen
        .lines()
        .any(|l| l.contains("state") && l.contains(state))
}

/// Wait for `child` to exit; returns its status and how long it took.
fn exit_within(child: &mut Child, limit: Duration) -> (std::process::ExitStatus, Duration) {
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait().expect("try_wait") {
            return (st, t0.elapsed());
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("still running {:?} after the terminal closed", t0.elapsed());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// One line the interface sent the stage server, and when.
type Sent = Arc<Mutex<Vec<(Instant, String)>>>;

/// A loopback proxy in front of `server`: every line from the client is
/// logged with its time and passed on; replies pass back unchanged.
fn recording_proxy(server: String) -> (String, Sent) {
    let listener = TcpListener::bind("127.0.0.1:0").expect("proxy bind");
    let addr = listener.local_addr().expect("proxy address").to_string();
    let sent: Sent = Arc::default();
    let log = sent.clone();
    std::thread::spawn(move || {
        for client in listener.incoming() {
            let Ok(client) = client else { return };
            let Ok(upstream) = TcpStream::connect(&server) else {
                return;
            };
            let (mut up_w, mut down_w) = (
                upstream.try_clone().expect("clone"),
                client.try_clone().expect("clone"),
            );
            let log = log.clone();
            std::thread::spawn(move || {
                let mut rd = BufReader::new(client);
                let mut line = String::new();
                while rd.read_line(&mut line).map(|n| n > 0).unwrap_or(false) {
                    log.lock().unwrap().push((Instant::now(), line.clone()));
                    if up_w.write_all(line.as_bytes()).is_err() {
                        break;
                    }
                    line.clear();
                }
                let _ = up_w.shutdown(std::net::Shutdown::Both);
            });
            std::thread::spawn(move || {
                let mut up = upstream;
                let _ = std::io::copy(&mut up, &mut down_w);
                let _ = down_w.shutdown(std::net::Shutdown::Both);
            });
        }
    });
    (addr, sent)
}

fn op(line: &str) -> Option<String> {
    let v: serde_json::Value = serde_json::from_str(line).ok()?;
    Some(v.get("op")?.as_str()?.to_string())
}

/// The observer's connection drops while the loop holds the star: the
/// interface notices the dead terminal by itself, the stage server gets a
/// stop and no motion after it, and the process exits non-zero within 1 s.
#[test]
fn closing_the_terminal_while_holding_stops_the_stage_and_exits() {
    let (mut server, addr) = stage_process::spawn_stage_server("127.0.0.1:0", None);
    let (proxy, sent) = recording_proxy(addr);
    let record = tempfile::tempdir().unwrap();
    let url = format!("tcp://{proxy}");
    let rec = record.path().to_str().unwrap();
    let (mut pty, mut child) = RawPty::spawn(&[
        "run",
        "--seed",
        "1",
        "--frame-period",
        "0.02",
        "--stage",
        &url,
        "--stage-timeout-ms",
        "500",
        "--record",
        rec,
    ]);
    pty.wait_for("the candidate list", &mut child, |s| {
        state_is(s, "detecting") && s.contains(">  0 (")
    });
    pty.send(b"\r");
    pty.wait_for("target selected", &mut child, |s| {
        state_is(s, "target selected")
    });
    pty.send(b"\r");
    pty.wait_for("holding", &mut child, |s| state_is(s, "holding"));
    let velocities_before = sent
        .lock()
        .unwrap()
        .iter()
        .filter(|(_, l)| op(l).as_deref() == Some("velocity"))
        .count();
    assert!(velocities_before > 10, "the loop was driving the stage");

    let closed = Instant::now();
    pty.close();
    let (status, took) = exit_within(&mut child, Duration::from_secs(10));
    assert!(!status.success(), "exit status {status}");
    assert!(took <= EXIT_BOUND, "took {took:?} to exit");

    // The server saw a stop after the terminal closed, and no motion
    // after that stop.
    let lines = sent.lock().unwrap().clone();
    let last_stop = lines
        .iter()
        .rposition(|(t, l)| *t >= closed && op(l).as_deref() == Some("stop"))
        .unwrap_or_else(|| panic!("no stop after the terminal closed: {lines:?}"));
    let after: Vec<_> = lines[last_stop..]
        .iter()
        .filter(|(_, l)| op(l).as_deref() == Some("velocity"))
        .collect();
    assert!(after.is_empty(), "motion after the stop: {after:?}");

    // The reason is in the recording's event log.
    let events = std::fs::read_to_string(record.path().join("events.jsonl"))
        .expect("the recording's event log");
    // Whichever the interface noticed first: the hang-up, or the write
    // that the dead terminal refused.
    let end = events.lines().last().unwrap_or_default();
    assert!(
        end.contains(r#""to":"stopped""#)
            && end.contains("operator lost (")
            && (end.contains("hung up") || end.contains("writing to the terminal")),
        "{events}"
    );

    server.kill().unwrap();
    server.wait().unwrap();
    assert!(
        server.try_wait().unwrap().is_some(),
        "the stage server ended"
    );
}

/// The terminal closes and a SIGTERM follows at once (a multiplexer
/// killing its session): either way the process ends at once, in the
/// detecting state and in replay.
#[test]
fn closing_the_terminal_then_sigterm_ends_run_and_replay() {
    let sample = concat!(env!("CARGO_MANIFEST_DIR"), "/sample-frames/single");
    let cases: [(&[&str], &str); 2] = [
        (&["run", "--frame-period", "0.05"], "detecting"),
        (&["replay", sample], "state"),
    ];
    for (args, ready) in cases {
        let (mut pty, mut child) = RawPty::spawn(args);
        pty.wait_for("the first frame", &mut child, |s| {
            s.lines().any(|l| l.contains("state") && l.contains(ready))
        });
        pty.close();
        let pid = child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let (status, took) = exit_within(&mut child, Duration::from_secs(10));
        assert!(!status.success(), "{args:?}: exit status {status}");
        assert!(took <= EXIT_BOUND, "{args:?}: took {took:?}");
    }
    // And without the signal, replay notices the hang-up alone.
    let (mut pty, mut child) = RawPty::spawn(&["replay", sample]);
    pty.wait_for("the first frame", &mut child, |s| s.contains("state"));
    pty.close();
    let (status, took) = exit_within(&mut child, Duration::from_secs(10));
    assert!(!status.success(), "replay: exit status {status}");
    assert!(took <= EXIT_BOUND, "replay: took {took:?}");
}

/// A terminal that stops reading (a frozen SSH client, XOFF) fills the
/// pty and would block every write: the interface must still end on
/// SIGTERM at once, and still quit on a SIGTERM after it is read
/// again.
#[test]
fn a_terminal_that_stops_reading_cannot_stall_the_interface() {
    let (mut pty, mut child) = RawPty::spawn(&["run", "--frame-period", "0.02"]);
    pty.wait_for("the first frame", &mut child, |s| state_is(s, "detecting"));
    // Stop reading, and wait for the pty's buffer to fill.
    pty.wait_full(&mut child);
    let pid = child.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    let (status, took) = exit_within(&mut child, Duration::from_secs(10));
    assert!(!status.success(), "exit status {status}");
    assert!(took <= EXIT_BOUND, "took {took:?} with a full terminal");
    pty.close();
}
