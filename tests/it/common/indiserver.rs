//! A real `indiserver` (Debian's `indi-bin`) on a free loopback port, with
//! the drivers a test names, stopped by PID when the test ends.
//!
//! Where indiserver is not installed the tests say so and pass, except in
//! CI (`CI` set), where `.ci/run` installs it and a missing one fails.

#![allow(dead_code)]

use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The simulator's driver, as built for the tests.
pub const DRIVER: &str = env!("CARGO_BIN_EXE_smfcouple-indi");

/// Whether indiserver is here; panics in CI when it is not.
pub fn have_indiserver() -> bool {
    let found = Command::new("indiserver")
        .arg("-h")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok();
    if !found {
        assert!(
            std::env::var_os("CI").is_none(),
            "indiserver is missing in CI: .ci/run installs indi-bin"
        );
        eprintln!("indiserver is not installed (apt-get install indi-bin): test skipped");
    }
    found
}

/// A free TCP port on loopback (bound, then released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// Process ids of the children of `pid` (the drivers indiserver started).
pub fn children(pid: u32) -> Vec<u32> {
    let path = format!("/proc/{pid}/task/{pid}/children");
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|s| s.parse().ok())
        .collect()
}

/// Whether a process is still running (not a zombie).
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => s
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state != "Z" && state != "X"),
        Err(_) => false,
    }
}

pub struct IndiServer {
    pub child: Child,
    pub port: u16,
    /// The drivers' processes once started.
    pub drivers: Vec<u32>,
}

impl IndiServer {
    /// `indiserver -p PORT DRIVERS…` on a free port; returns once it takes
    /// connections and has started its local drivers.
    pub fn start(drivers: &[&str]) -> IndiServer {
        Self::start_on(free_port(), drivers)
    }

    pub fn start_on(port: u16, drivers: &[&str]) -> IndiServer {
        let child = Command::new("indiserver")
            // -r 10: restart a driver that dies, up to 10 times.
            .args(["-p", &port.to_string(), "-r", "10", "-v"])
            // Its local socket (abstract namespace) is per server, so that
            // tests run side by side.
            .args(["-u", &format!("smfcouple-indiserver-{port}")])
            .args(drivers)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start indiserver");
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if TcpStream::connect(("127.0.0.1", port)).is_ok() {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "indiserver did not listen on {port}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let local = drivers.iter().filter(|d| !d.contains('@')).count();
        let mut s = IndiServer {
            child,
            port,
            drivers: Vec::new(),
        };
        while s.drivers.len() < local && Instant::now() < deadline {
            s.drivers = children(s.child.id());
            std::thread::sleep(Duration::from_millis(20));
        }
        s
    }

    /// `indi://127.0.0.1:PORT/DEVICE`, the device name's spaces as `%20`.
    pub fn url(&self, device: &str) -> String {
        format!(
            "indi://127.0.0.1:{}/{}",
            self.port,
            device.replace(' ', "%20")
        )
    }

    /// Stop it by PID and check that it and its drivers ended.
    pub fn stop(mut self) {
        self.stop_inner();
    }

    fn stop_inner(&mut self) {
        let drivers = children(self.child.id());
        let _ = self.child.kill();
        let status = self.child.wait().expect("wait for indiserver");
        assert!(!status.success() || status.code().is_some());
        // Its drivers see their stdin close and must end by themselves.
        let deadline = Instant::now() + Duration::from_secs(5);
        for d in drivers.iter().chain(&self.drivers) {
            while alive(*d) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(20));
            }
            if alive(*d) {
                // SAFETY: signalling a pid we saw as a child.
                unsafe { libc::kill(*d as i32, libc::SIGKILL) };
                panic!("driver {d} outlived its indiserver by 5 s");
            }
        }
        self.drivers.clear();
    }
}

impl Drop for IndiServer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            if std::thread::panicking() {
                let _ = self.child.kill();
                let _ = self.child.wait();
                for d in children(self.child.id()).iter().chain(&self.drivers) {
                    // SAFETY: signalling a pid we saw as a child.
                    unsafe { libc::kill(*d as i32, libc::SIGKILL) };
                }
            } else {
                self.stop_inner();
            }
        }
    }
}

/// Run `indi_getprop`/`indi_setprop` against the server, returning stdout.
pub fn indi_tool(tool: &str, port: u16, args: &[&str]) -> String {
    let out = Command::new(tool)
        .args(["-h", "127.0.0.1", "-p", &port.to_string(), "-t", "5"])
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{tool}: {e}"));
    assert!(
        out.status.success(),
        "{tool} {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A run's `--json` summary, after checking that it succeeded (else its
/// stderr is shown).
pub fn json(o: &std::process::Output) -> serde_json::Value {
    json_with(o, 0)
}

/// The same for a run expected to exit with `code` (2: it did not lock).
pub fn json_with(o: &std::process::Output, code: i32) -> serde_json::Value {
    assert!(
        o.status.code() == Some(code),
        "status {:?}, expected {code}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\nstderr:\n{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    })
}
