//! `smfcouple-indi`: the simulator as an INDI driver. indiserver starts it
//! with no arguments and speaks INDI XML on its stdin and stdout; it ends
//! when stdin does. The devices and their properties:
//! `smfcouple::runtime::indi_driver` and `docs/indi.md`.

use smfcouple::runtime::indi_driver::{Settings, serve};

fn main() -> std::process::ExitCode {
    let stdout = std::io::BufWriter::with_capacity(1 << 16, std::io::stdout().lock());
    match serve(std::io::stdin(), stdout, Settings::default()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // indiserver's log; a closed stderr must not turn into a panic.
            use std::io::Write as _;
            let _ = writeln!(std::io::stderr(), "smfcouple-indi: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
