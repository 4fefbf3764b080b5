//! Progress on stderr: a bar for a long headless run when stderr is a
//! terminal (a pseudo-terminal this test opens), none with `--quiet` or
//! when stderr is a pipe; the state changes are said either way, and
//! stdout (the summary) never carries the bar.

use std::io::Read;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs the binary with stderr on a new pty; returns (what the terminal
/// received, stdout, exit code). The child is waited for and ended.
fn with_terminal_stderr(args: &[&str]) -> (String, String, Option<i32>) {
    let (mut m, mut s) = (-1, -1);
    let ws = libc::winsize {
        ws_row: 24,
        ws_col: 120,
        ws_xpixel: 0,
        ws_ypixel: 0,
    };
    // SAFETY: openpty writes two descriptors; name and termios unused.
    let rc = unsafe { libc::openpty(&mut m, &mut s, std::ptr::null_mut(), std::ptr::null(), &ws) };
    assert_eq!(rc, 0, "openpty");
    // SAFETY: both descriptors were just opened and are owned here.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(m), OwnedFd::from_raw_fd(s)) };
    // SAFETY: the descriptor is ours; the child must not inherit it.
    unsafe {
        libc::fcntl(master.as_raw_fd(), libc::F_SETFD, libc::FD_CLOEXEC);
    }
    let mut child = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args(args)
        .env("TERM", "xterm-256color")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::from(slave))
        .spawn()
        .expect("the binary starts");
    let pid = child.id();
    // The terminal is read on a thread until the child's end of it closes.
    let reader = std::thread::spawn(move || {
        let mut f = std::fs::File::from(master);
        let mut all = Vec::new();
        let mut buf = [0u8; 4096];
        loop {
            match f.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => all.extend_from_slice(&buf[..n]),
            }
        }
        String::from_utf8_lossy(&all).into_owned()
    });
    let mut out = String::new();
    if let Some(mut o) = child.stdout.take() {
        o.read_to_string(&mut out).expect("stdout");
    }
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break st;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("pid {pid} did not end");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // SAFETY: signal 0 only asks whether the process exists.
    assert_ne!(unsafe { libc::kill(pid as i32, 0) }, 0, "pid {pid} ended");
    (reader.join().expect("reader"), out, status.code())
}

/// Three seconds at 100 Hz: the loop holds by about 1.5 s, so the run ends
/// holding (status 0) with time to spare on a busy machine.
const RUN: [&str; 6] = ["headless", "--frames", "300", "--paced-hz", "100", "--json"];

#[test]
fn a_terminal_shows_the_bar_with_frames_rate_and_late_frames() {
    let _cores = crate::common::two_cores();
    let (term, out, code) = with_terminal_stderr(&RUN);
    assert_eq!(code, Some(0), "{term}");
    assert!(term.contains("/300 frames"), "no bar: {term:?}");
    assert!(term.contains(" late · "), "no late count: {term:?}");
    assert!(
        term.contains("frames/s") || term.contains("/s "),
        "no rate: {term:?}"
    );
    // The state changes are said above the bar.
    assert!(
        term.contains("smfcouple: frame 10 t 0.100 s: detecting → target_selected"),
        "{term:?}"
    );
    // stdout is the summary alone.
    let v: serde_json::Value = serde_json::from_str(&out).expect("stdout is the JSON summary");
    assert_eq!(v["frames"], 300);
}

#[test]
fn quiet_or_a_pipe_shows_no_bar() {
    let _cores = crate::common::two_cores();
    let mut args = RUN.to_vec();
    args.push("--quiet");
    let (term, _, code) = with_terminal_stderr(&args);
    assert_eq!(code, Some(0), "{term}");
    assert!(!term.contains("frames ·"), "a bar with --quiet: {term:?}");
    assert!(term.contains("detecting → target_selected"), "{term:?}");

    let o = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args(RUN)
        .output()
        .expect("the binary runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(!err.contains("frames ·"), "a bar on a pipe: {err:?}");
    assert!(!err.contains('\r') && !err.contains('\u{1b}'), "{err:?}");
    assert!(err.contains("detecting → target_selected"), "{err}");
}
