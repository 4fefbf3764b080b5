//! What `stage-server` logs on stderr: the built binary on 127.0.0.1 port
//! 0, driven by raw line clients. Each event (connection, hello, busy,
//! motion before hello, a line over the limit, the watchdog, disconnect)
//! must appear with the peer's address, and the exit on SIGTERM must report
//! where the stage was left; `-v` and `RUST_LOG` change what is shown.
//!
//! Nothing waits a fixed time: the replies order the events, and log lines
//! are waited for with a deadline.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Generous bound for anything to show up on a loaded machine.
const DEADLINE: Duration = Duration::from_secs(20);

/// The server's stderr, line by line as it comes, with a flag set at its end.
#[derive(Default)]
struct Log {
    lines: Mutex<(Vec<String>, bool)>,
    grew: Condvar,
}

impl Log {
    /// Wait until a line contains every one of `parts`; returns it.
    fn wait_for(&self, parts: &[&str]) -> String {
        let end = Instant::now() + DEADLINE;
        let mut g = self.lines.lock().unwrap();
        loop {
            if let Some(l) = g.0.iter().find(|l| parts.iter().all(|p| l.contains(p))) {
                return l.clone();
            }
            let left = end.saturating_duration_since(Instant::now());
            assert!(
                !g.1 && !left.is_zero(),
                "no line with {parts:?} on stderr:\n{}",
                g.0.join("\n")
            );
            g = self.grew.wait_timeout(g, left).unwrap().0;
        }
    }

    /// Wait for the end of stderr; returns all of it.
    fn wait_end(&self) -> String {
        let end = Instant::now() + DEADLINE;
        let mut g = self.lines.lock().unwrap();
        while !g.1 {
            let left = end.saturating_duration_since(Instant::now());
            assert!(!left.is_zero(), "stderr never ended:\n{}", g.0.join("\n"));
            g = self.grew.wait_timeout(g, left).unwrap().0;
        }
        g.0.join("\n")
    }
}

/// A running `stage-server`; dropping it kills the process by its PID.
struct Server {
    child: Child,
    addr: SocketAddr,
    log: Arc<Log>,
}

impl Server {
    fn start(extra: &[&str], rust_log: Option<&str>) -> Server {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_smfcouple"));
        cmd.args(["stage-server", "--listen", "127.0.0.1:0"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        match rust_log {
            Some(v) => cmd.env("RUST_LOG", v),
            None => cmd.env_remove("RUST_LOG"),
        };
        let mut child = cmd.spawn().expect("the stage server starts");
        let log = Arc::new(Log::default());
        let err = child.stderr.take().expect("its stderr");
        let l = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines() {
                let Ok(line) = line else { break };
                l.lines.lock().unwrap().0.push(line);
                l.grew.notify_all();
            }
            l.lines.lock().unwrap().1 = true;
            l.grew.notify_all();
        });
        let mut first = String::new();
        BufReader::new(child.stdout.take().expect("its stdout"))
            .read_line(&mut first)
            .expect("its address line");
        let addr = first
            .trim()
            .rsplit(' ')
            .next()
            .and_then(|a| a.parse().ok())
            .unwrap_or_else(|| panic!("no address in {first:?}"));
        Server { child, addr, log }
    }

    /// SIGTERM, then wait (with the deadline) for the process to end;
    /// returns its stderr.
    fn terminate(mut self) -> String {
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: kill(2) on our own child's PID.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0, "kill -TERM");
        let end = Instant::now() + DEADLINE;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(Instant::now() < end, "the server did not end on SIGTERM");
            std::thread::sleep(Duration::from_millis(10));
        };
        assert!(status.success(), "exit on SIGTERM: {status}");
        self.log.wait_end()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A raw line client.
struct Client {
    sock: TcpStream,
    rd: BufReader<TcpStream>,
}

impl Client {
    fn connect(addr: SocketAddr) -> Client {
        let sock = TcpStream::connect(addr).unwrap();
        sock.set_read_timeout(Some(DEADLINE)).unwrap();
        let rd = BufReader::new(sock.try_clone().unwrap());
        Client { sock, rd }
    }

    /// The address the server sees.
    fn peer(&self) -> String {
        self.sock.local_addr().unwrap().to_string()
    }

    /// Send one line, return the reply.
    fn send(&mut self, line: &str) -> serde_json::Value {
        self.sock.write_all(line.as_bytes()).unwrap();
        self.sock.write_all(b"\n").unwrap();
        self.reply()
    }

    fn reply(&mut self) -> serde_json::Value {
        let mut line = String::new();
        let n = self.rd.read_line(&mut line).expect("a reply");
        assert!(n > 0, "connection closed instead of a reply");
        serde_json::from_str(line.trim_end()).unwrap()
    }

    /// Wait until the server closes the connection.
    fn wait_closed(&mut self) {
        let mut rest = Vec::new();
        let _ = self.rd.read_to_end(&mut rest);
    }
}

fn error_kind(r: &serde_json::Value) -> &str {
    assert_eq!(r["reply"], "error", "{r}");
    r["kind"].as_str().unwrap_or_default()
}

#[test]
fn every_event_is_logged_with_its_peer_and_the_exit_with_the_position() {
    // Client clock: the stage moves only by the frame times sent, so its
    // position is exact. The 1 s watchdog is far above the time the few
    // lines below take, however loaded the machine.
    let server = Server::start(&["--clock", "client", "--watchdog-ms", "1000"], None);
    let log = server.log.clone();

    // Motion before anyone said hello.
    let mut c = Client::connect(server.addr);
    log.wait_for(&["connection from ", &c.peer()]);
    let r = c.send(r#"{"op":"move","x":100,"y":100}"#);
    assert_eq!(error_kind(&r), "not_controller");
    log.wait_for(&["refused from ", &c.peer(), "move before hello"]);

    // The controller, moving the stage 10 px in x over 1 s of frame time.
    let mut a = Client::connect(server.addr);
    let r = a.send(r#"{"op":"hello","client":"log-test"}"#);
    assert_eq!(r["reply"], "hello", "{r}");
    a.send(r#"{"op":"position","t":0}"#);
    a.send(r#"{"op":"velocity","vx":10,"vy":0}"#);
    let r = a.send(r#"{"op":"position","t":1}"#);
    assert_eq!(
        (r["x"].as_f64(), r["y"].as_f64()),
        (Some(120.0), Some(140.0))
    );

    // A second hello is told busy; its line over 4 KiB closes it.
    let mut b = Client::connect(server.addr);
    let r = b.send(r#"{"op":"hello","client":"second"}"#);
    assert_eq!(error_kind(&r), "busy");
    // One byte over, no newline: the server reads all of it (no reset
    // before its reply).
    b.sock.write_all(&[b'x'; 4097]).unwrap();
    let r = b.reply();
    assert_eq!(error_kind(&r), "too_long");
    b.wait_closed();

    let (pa, pb, pc) = (a.peer(), b.peer(), c.peer());
    log.wait_for(&["connection from ", &pa]);
    log.wait_for(&["connection from ", &pb]);
    log.wait_for(&["hello from ", &pa, ": controller", "log-test"]);
    log.wait_for(&["hello from ", &pb, "busy (controller is ", &pa]);
    log.wait_for(&["line over 4 KiB from ", &pb, "closed"]);
    log.wait_for(&["disconnect ", &pb]);

    // Silence: the watchdog takes the stage from the controller.
    let l = log.wait_for(&["watchdog: no line from controller ", &pa]);
    assert!(l.contains("stage stopped at (120, 140)"), "{l}");
    a.wait_closed();
    log.wait_for(&["disconnect ", &pa]);
    drop(c);
    log.wait_for(&["disconnect ", &pc]);

    // No request lines at the default level.
    let err = server.terminate();
    assert!(!err.contains("request from"), "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(
        last.contains("stage left at (120, 140)") && last.contains("--start 120,140"),
        "{err}"
    );
}

#[test]
fn verbose_shows_each_request_and_rust_log_overrides_it() {
    let server = Server::start(&["--clock", "client", "-v"], None);
    let mut a = Client::connect(server.addr);
    a.send(r#"{"op":"status"}"#);
    let l = server.log.wait_for(&["request from ", &a.peer()]);
    assert!(l.contains(r#"{"op":"status"}"#), "{l}");
    assert!(l.contains("DEBUG"), "{l}");
    drop(a);
    server.terminate();

    // RUST_LOG=warn: refusals only, even with -v.
    let server = Server::start(&["--clock", "client", "-v"], Some("warn"));
    let mut a = Client::connect(server.addr);
    let r = a.send(r#"{"op":"stop"}"#);
    assert_eq!(error_kind(&r), "not_controller");
    server
        .log
        .wait_for(&["refused from ", &a.peer(), "stop before hello"]);
    drop(a);
    let err = server.terminate();
    assert!(!err.contains("connection from"), "{err}");
    assert!(!err.contains("request from"), "{err}");
    assert!(err.contains("stage left at (110, 140)"), "{err}");
}
