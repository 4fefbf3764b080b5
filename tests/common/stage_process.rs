//! A `stage-server` process of the built binary on loopback, with the
//! frame-time clock, for the tests that kill and restart it.

use std::io::BufRead;

/// Start `stage-server --listen LISTEN --clock client [--start X,Y]` and
/// return the child and the address it printed on its first line.
pub fn spawn_stage_server(listen: &str, start: Option<&str>) -> (std::process::Child, String) {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_smfcouple"));
    cmd.args(["stage-server", "--listen", listen, "--clock", "client"]);
    if let Some(p) = start {
        cmd.args(["--start", p]);
    }
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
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
