//! A `stage-server` process of the built binary on loopback, with the
//! frame-time clock, for the tests that kill and restart it.

use std::io::BufRead;

/// Start `stage-server --listen LISTEN --clock client [--start X,Y]` and
/// return the child and the address it printed on its first line.
#[allow(dead_code)]
pub fn spawn_stage_server(listen: &str, start: Option<&str>) -> (std::process::Child, String) {
    let mut extra = Vec::new();
    if let Some(p) = start {
        extra.extend(["--start", p]);
    }
    spawn_stage_server_with(listen, &extra, false)
}

/// Start `stage-server --listen LISTEN --clock client EXTRA…` (EXTRA may
/// name another clock); its stderr is
/// kept (piped) when `stderr` is set, else dropped.
#[allow(dead_code)]
pub fn spawn_stage_server_with(
    listen: &str,
    extra: &[&str],
    stderr: bool,
) -> (std::process::Child, String) {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_smfcouple"));
    cmd.args(["stage-server", "--listen", listen]);
    if !extra.contains(&"--clock") {
        cmd.args(["--clock", "client"]);
    }
    cmd.args(extra);
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(if stderr {
            std::process::Stdio::piped()
        } else {
            std::process::Stdio::null()
        })
        .spawn()
        .expect("the stage server starts");
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().expect("its stdout"))
        .read_line(&mut line)
        .expect("its address line");
    let addr = line
        .trim()
        .rsplit(' ')
        .next()
        .unwrap_or_default()
        .to_string();
    (child, addr)
}
