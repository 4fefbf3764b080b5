//! The operator interface end to end through a real pseudo-terminal: the
//! built binary runs `run --seed 1` in a pty, keys are typed into it and
//! its output is parsed by a terminal emulator (vt100). The operator picks
//! the star (Enter on the default highlight), confirms (Enter again) and
//! the sequence reaches holding on its own; `q` quits and the terminal is
//! restored (main screen, mouse reporting off, cursor shown).

use portable_pty::{CommandBuilder, PtySize, native_pty_system};
use std::io::{Read, Write};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const ROWS: u16 = 40;
const COLS: u16 = 120;

fn nz(v: u16) -> std::num::NonZeroU16 {
    std::num::NonZeroU16::new(v).unwrap()
}

struct Pty {
    parser: Arc<Mutex<vt100::Parser>>,
    raw: Arc<Mutex<Vec<u8>>>,
    writer: Box<dyn Write + Send>,
    child: Box<dyn portable_pty::Child + Send + Sync>,
    /// Set by the reader once the child's side of the pty is closed and
    /// everything it wrote has been read.
    eof: Arc<std::sync::atomic::AtomicBool>,
}

impl Pty {
    fn spawn(args: &[&str]) -> Pty {
        let pty = native_pty_system()
            .openpty(PtySize {
                rows: ROWS,
                cols: COLS,
                pixel_width: 0,
                pixel_height: 0,
            })
            .unwrap();
        let mut cmd = CommandBuilder::new(env!("CARGO_BIN_EXE_smfcouple"));
        for a in args {
            cmd.arg(a);
        }
        cmd.env("TERM", "xterm-256color");
        cmd.env("COLORTERM", "truecolor");
        cmd.env_remove("NO_COLOR");
        let child = pty.slave.spawn_command(cmd).unwrap();
        drop(pty.slave);
        let mut reader = pty.master.try_clone_reader().unwrap();
        let writer = pty.master.take_writer().unwrap();
        let parser = Arc::new(Mutex::new(vt100::Parser::new(nz(ROWS), nz(COLS), 0)));
        let raw = Arc::new(Mutex::new(Vec::new()));
        let eof = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (p2, r2, e2) = (parser.clone(), raw.clone(), eof.clone());
        std::thread::spawn(move || {
            let mut buf = [0u8; 65536];
            loop {
                match reader.read(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        p2.lock().unwrap().process(&buf[..n]);
                        r2.lock().unwrap().extend_from_slice(&buf[..n]);
                    }
                }
            }
            e2.store(true, std::sync::atomic::Ordering::SeqCst);
        });
        // The master must outlive the child's session.
        std::mem::forget(pty.master);
        Pty {
            parser,
            raw,
            writer,
            child,
            eof,
        }
    }

    /// After the child exited: wait until its last output has been read
    /// (the reader sees the end of the pty), however slow the machine.
    fn drained(&self) {
        let t0 = Instant::now();
        while !self.eof.load(std::sync::atomic::Ordering::SeqCst) {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the pty never closed"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn screen(&self) -> String {
        self.parser.lock().unwrap().screen().contents()
    }

    /// Wait until the screen satisfies `ok`, or fail with the screen.
    fn wait_for(&self, what: &str, timeout: Duration, ok: impl Fn(&str) -> bool) {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if ok(&self.screen()) {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("no {what} after {timeout:?}; screen:\n{}", self.screen());
    }

    fn send(&mut self, bytes: &[u8]) {
        self.writer.write_all(bytes).unwrap();
        self.writer.flush().unwrap();
    }

    fn wait_exit(&mut self, timeout: Duration) -> portable_pty::ExitStatus {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        panic!("the interface did not exit; screen:\n{}", self.screen());
    }
}

fn state_is(screen: &str, state: &str) -> bool {
    screen
        .lines()
        .any(|l| l.contains("state") && l.contains(state))
}

#[test]
fn pick_the_star_confirm_and_reach_holding() {
    let mut p = Pty::spawn(&["run", "--seed", "1", "--frame-period", "0.02"]);
    let long = Duration::from_secs(120);
    p.wait_for("candidate list", long, |s| {
        state_is(s, "detecting") && s.contains(">  0 (")
    });
    // The default highlight is the brightest candidate: the star.
    p.send(b"\r");
    p.wait_for("target selected", long, |s| state_is(s, "target selected"));
    p.send(b"\r");
    p.wait_for("references on", long, |s| {
        s.lines().any(|l| l.contains("refs") && l.contains("on "))
    });
    p.wait_for("holding", long, |s| state_is(s, "holding"));
    let screen = p.screen();
    assert!(
        screen.contains("fiber  ") && screen.contains(" FITS "),
        "{screen}"
    );
    assert!(screen.contains("MFD"));
    assert!(p.parser.lock().unwrap().screen().alternate_screen());
    // Help on and off, then quit.
    p.send(b"?");
    p.wait_for("help", long, |s| s.contains("keys (? to close)"));
    p.send(b"?");
    // Quitting while holding asks first.
    p.send(b"q");
    p.wait_for("the quit question", long, |s| {
        s.contains("QUIT while holding?")
    });
    p.send(b"y");
    let status = p.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status:?}");
    p.drained();
    let parser = p.parser.lock().unwrap();
    assert!(
        !parser.screen().alternate_screen(),
        "left the alternate screen"
    );
    assert!(!parser.screen().hide_cursor(), "cursor shown again");
    assert_eq!(
        parser.screen().mouse_protocol_mode(),
        vt100::MouseProtocolMode::None,
        "mouse reporting off"
    );
    let raw = p.raw.lock().unwrap();
    // Every draw is a synchronized update (DEC mode 2026).
    let find = |pat: &[u8]| raw.windows(pat.len()).filter(|w| *w == pat).count();
    assert!(find(b"\x1b[?2026h") > 10);
    assert_eq!(find(b"\x1b[?2026h"), find(b"\x1b[?2026l"));
}

#[test]
fn terminal_is_restored_after_a_bad_theme_and_on_ctrl_c() {
    // A bad theme is refused before the terminal is touched.
    let mut p = Pty::spawn(&["run", "--theme", "no-such-theme"]);
    let status = p.wait_exit(Duration::from_secs(30));
    assert!(!status.success());
    p.drained();
    assert!(
        p.screen().contains("unknown theme `no-such-theme`"),
        "{}",
        p.screen()
    );
    assert!(!p.parser.lock().unwrap().screen().alternate_screen());

    // The bare command opens the interface; Ctrl-C in raw mode is a key:
    // it quits cleanly.
    let mut p = Pty::spawn(&[]);
    p.wait_for("first frame", Duration::from_secs(60), |s| {
        state_is(s, "detecting")
    });
    p.send(b"\x03");
    let status = p.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status:?}");
    p.drained();
    assert!(!p.parser.lock().unwrap().screen().alternate_screen());
}

#[test]
fn too_small_terminal_shows_the_message() {
    let pty = native_pty_system()
        .openpty(PtySize {
            rows: 15,
            cols: 50,
            pixel_width: 0,
            pixel_height: 0,
        })
        .unwrap();
    let mut cmd = CommandBuilder::new(env!("CARGO_BIN_EXE_smfcouple"));
    cmd.args(["run", "--frame-period", "0.05"]);
    cmd.env("TERM", "xterm-256color");
    let mut child = pty.slave.spawn_command(cmd).unwrap();
    drop(pty.slave);
    let mut reader = pty.master.try_clone_reader().unwrap();
    let mut writer = pty.master.take_writer().unwrap();
    let parser = Arc::new(Mutex::new(vt100::Parser::new(nz(15), nz(50), 0)));
    let p2 = parser.clone();
    std::thread::spawn(move || {
        let mut buf = [0u8; 8192];
        while let Ok(n) = reader.read(&mut buf) {
            if n == 0 {
                break;
            }
            p2.lock().unwrap().process(&buf[..n]);
        }
    });
    let t0 = Instant::now();
    loop {
        let s = parser.lock().unwrap().screen().contents();
        if s.contains("Terminal too small") {
            assert!(s.contains("50×15 cells"), "{s}");
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "screen:\n{s}");
        std::thread::sleep(Duration::from_millis(50));
    }
    // Growing the window brings the interface back.
    pty.master
        .resize(PtySize {
            rows: ROWS,
            cols: COLS,
            pixel_width: 0,
            pixel_height: 0,
        })
        .unwrap();
    parser.lock().unwrap().set_size(nz(ROWS), nz(COLS));
    let t0 = Instant::now();
    loop {
        let s = parser.lock().unwrap().screen().contents();
        if s.contains("sequence") && s.contains("state") {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "screen:\n{s}");
        std::thread::sleep(Duration::from_millis(50));
    }
    writer.write_all(b"q").unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The pixel readout on the image's bottom border, "x,y" (0-based).
fn readout_on_screen(screen: &str) -> Option<(u32, u32)> {
    let l = screen
        .lines()
        .find(|l| l.starts_with("└ ") && l.contains(" FITS ") && l.contains(" ADU"))?;
    let xy = l.trim_start_matches("└ ").split_whitespace().next()?;
    let (x, y) = xy.split_once(',')?;
    Some((x.parse().ok()?, y.parse().ok()?))
}

/// The pointer and the crosshair through a real terminal: mouse capture
/// asks for any-event tracking, an SGR motion report over the image puts
/// its pixel on the bottom border, and with the crosshair on an arrow and
/// a Shift-arrow (xterm's CSI 1;2 C) move it 1 and 10 pixels right.
#[test]
fn pointer_motion_and_crosshair_keys_through_a_terminal() {
    let mut p = Pty::spawn(&["run", "--seed", "1", "--frame-period", "0.05"]);
    let long = Duration::from_secs(120);
    p.wait_for("candidate list", long, |s| {
        state_is(s, "detecting") && s.contains(">  0 (")
    });
    assert_eq!(
        p.parser.lock().unwrap().screen().mouse_protocol_mode(),
        vt100::MouseProtocolMode::AnyMotion
    );
    // Motion with no button (32 + 3) at column 30, row 15 (1-based).
    p.send(b"\x1b[<35;30;15M");
    p.wait_for("the pointer's readout", long, |s| {
        readout_on_screen(s).is_some()
    });
    let (x0, y0) = readout_on_screen(&p.screen()).unwrap();
    // The crosshair starts on the pointer's pixel; → and Shift-→.
    p.send(b"p");
    p.send(b"\x1b[C");
    p.wait_for("the crosshair one pixel right", long, |s| {
        readout_on_screen(s) == Some((x0 + 1, y0))
    });
    p.send(b"\x1b[1;2C");
    p.wait_for("the crosshair ten pixels right", long, |s| {
        readout_on_screen(s) == Some((x0 + 11, y0))
    });
    p.send(b"q");
    let status = p.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status:?}");
}

use crate::common::stage_process;
use stage_process::spawn_stage_server as stage_server;

/// The panel's "fiber  x,y FITS x+1,y+1" as "x,y" (0-based).
fn fiber_on_screen(screen: &str) -> Option<String> {
    let l = screen
        .lines()
        .find(|l| l.contains("fiber  ") && l.contains(" FITS "))?;
    let after = l.split("fiber  ").nth(1)?;
    Some(after.split_whitespace().next()?.to_string())
}

/// `run --stage tcp://…`: the interface over a stage server in its own
/// process. Killing the server while holding puts the alarm on the screen
/// and the sequence in the safe state; a server restarted on the same port
/// (where the stage was left) brings the loop back to holding without a
/// new acquisition.
#[test]
fn run_over_a_stage_server_alarms_when_it_dies_and_resumes() {
    let (mut server, addr) = stage_server("127.0.0.1:0", None);
    let url = format!("tcp://{addr}");
    let mut p = Pty::spawn(&[
        "run",
        "--seed",
        "1",
        "--frame-period",
        "0.02",
        "--stage",
        &url,
        "--stage-timeout-ms",
        "500",
    ]);
    let long = Duration::from_secs(120);
    p.wait_for("candidate list", long, |s| {
        state_is(s, "detecting") && s.contains(">  0 (")
    });
    p.send(b"\r");
    p.wait_for("target selected", long, |s| state_is(s, "target selected"));
    p.send(b"\r");
    p.wait_for("holding", long, |s| state_is(s, "holding"));
    assert!(p.screen().contains("stage link up"), "{}", p.screen());
    assert!(!p.screen().contains("STAGE LINK DOWN"));

    let bells = |p: &Pty| p.raw.lock().unwrap().iter().filter(|b| **b == 0x07).count();
    assert_eq!(bells(&p), 0, "a bell during a normal acquisition");
    server.kill().unwrap();
    server.wait().unwrap();
    p.wait_for("the alarm", long, |s| {
        s.contains("STAGE LINK DOWN · no motion until it is back") && state_is(s, "safe")
    });
    // The terminal bell rang for it (BEL on the terminal).
    let t0 = Instant::now();
    while bells(&p) == 0 && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(bells(&p) >= 1);
    assert!(p.screen().contains("stage link DOWN"), "{}", p.screen());
    let at = fiber_on_screen(&p.screen()).expect("the fiber position on the panel");

    let (mut again, addr2) = stage_server(&addr, Some(&at));
    assert_eq!(addr2, addr);
    p.wait_for("the link back", long, |s| {
        s.contains("stage link up") && !s.contains("STAGE LINK DOWN")
    });
    p.wait_for("holding again", long, |s| state_is(s, "holding"));
    p.send(b"qq");
    let status = p.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status:?}");
    again.kill().unwrap();
    again.wait().unwrap();
}

/// A kill from outside (SIGTERM, or SIGHUP when the SSH session drops)
/// ends the interface as `q` does: terminal restored, stage stopped, and
/// the reason on stderr with a failing exit status.
#[test]
fn sigterm_restores_the_terminal_and_says_why() {
    for sig in ["-TERM", "-HUP"] {
        let mut p = Pty::spawn(&["run", "--frame-period", "0.05"]);
        p.wait_for("first frame", Duration::from_secs(60), |s| {
            state_is(s, "detecting")
        });
        assert!(p.parser.lock().unwrap().screen().alternate_screen());
        let pid = p.child.process_id().unwrap().to_string();
        let ok = std::process::Command::new("kill")
            .args([sig, &pid])
            .status()
            .unwrap();
        assert!(ok.success());
        let status = p.wait_exit(Duration::from_secs(30));
        assert!(!status.success(), "{sig}: {status:?}");
        p.drained();
        let parser = p.parser.lock().unwrap();
        let screen = parser.screen();
        assert!(
            !screen.alternate_screen(),
            "{sig}: left the alternate screen"
        );
        assert!(!screen.hide_cursor(), "{sig}: cursor shown again");
        assert_eq!(
            screen.mouse_protocol_mode(),
            vt100::MouseProtocolMode::None,
            "{sig}: mouse reporting off"
        );
        let name = &format!("SIG{}", &sig[1..]);
        assert!(
            screen.contents().contains(&format!("stopped by {name}")),
            "{sig}: {}",
            screen.contents()
        );
    }
}
