//! The `smfcouple` command line: parses arguments, runs a subcommand and
//! reports errors (anyhow at this edge; the library's errors name the file,
//! frame or field at fault).

use clap::{CommandFactory, Parser, Subcommand};
use smfcouple::commands;

/// Couple starlight into a single-mode fiber behind adaptive optics.
///
/// Run with no subcommand to open the operator interface on the simulator;
/// the bare command takes `run`'s options.
#[derive(Parser, Debug)]
#[command(
    name = "smfcouple",
    version = env!("SMFCOUPLE_VERSION"),
    about,
    long_about = None,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// `run`'s options, for the bare command.
    #[command(flatten)]
    run: commands::run::Args,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Write a simulated acquisition sequence as FITS frames.
    Simulate(commands::simulate::Args),
    /// The operator interface on the simulator (the default).
    Run(commands::run::Args),
    /// The paper's Fig. 1: peak intensity with AO off and on.
    Ao(commands::ao::Args),
    /// Detect blobs on one FITS frame (LoG, as scikit-image's blob_log).
    Detect(commands::detect::Args),
    /// Run the whole acquisition without a terminal; print a summary.
    Headless(commands::headless::Args),
    /// The operator interface over recorded FITS frames (or a camera's
    /// directory with --watch).
    Replay(commands::replay::Args),
    /// The paper's Fig. 7: binary-companion contamination against separation.
    Contamination(commands::contamination::Args),
    /// Write the paper's figures (1, 5, 7) as PNG and SVG with a summary.
    Report(commands::report::Args),
    /// Time each stage of the pipeline (medians over repeated runs).
    Bench(commands::bench::Args),
    /// Serve the simulated fiber stage over TCP (JSON lines).
    StageServer(commands::stage_server::Args),
    /// Scenes: print a preset as complete, commented TOML; list them.
    Scene(commands::scene::Args),
    /// Themes: print a theme's TOML; list them.
    Theme(commands::theme::Args),
    /// Print a shell completion script (bash, zsh, fish, elvish,
    /// powershell) on stdout, e.g. `smfcouple completions bash >
    /// ~/.local/share/bash-completion/completions/smfcouple`.
    Completions {
        /// The shell to complete in.
        shell: clap_complete::Shell,
    },
    /// Print the manual page (roff) on stdout, e.g. `smfcouple man >
    /// smfcouple.1; man ./smfcouple.1`.
    Man,
}

fn main() -> std::process::ExitCode {
    fixed_mmap_threshold();
    let cli = Cli::parse();
    // Every command's result goes through `commands::out`, which ends the
    // command quietly (status 0) when its reader closed the pipe.
    let result = match cli.command {
        None => commands::run::run(&cli.run),
        Some(Command::Run(a)) => commands::run::run(&a),
        Some(Command::Simulate(a)) => commands::simulate::run(&a),
        Some(Command::Ao(a)) => commands::ao::run(&a),
        Some(Command::Detect(a)) => commands::detect::run(&a),
        Some(Command::Headless(a)) => commands::headless::run(&a),
        Some(Command::Replay(a)) => commands::replay::run(&a),
        Some(Command::Contamination(a)) => commands::contamination::run(&a),
        Some(Command::Report(a)) => commands::report::run(&a),
        Some(Command::Bench(a)) => commands::bench::run(&a),
        Some(Command::StageServer(a)) => commands::stage_server::run(&a),
        Some(Command::Scene(a)) => commands::scene::run(&a),
        Some(Command::Theme(a)) => commands::theme::run(&a),
        Some(Command::Completions { shell }) => {
            clap_complete::generate(
                shell,
                &mut Cli::command(),
                "smfcouple",
                &mut commands::out::Stdout,
            );
            Ok(())
        }
        Some(Command::Man) => clap_mangen::Man::new(Cli::command())
            .render(&mut commands::out::Stdout)
            .map_err(anyhow::Error::from),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            say(format!("smfcouple: {e:#}"));
            match e.downcast_ref::<commands::Exit>() {
                Some(x) => std::process::ExitCode::from(x.code),
                None => std::process::ExitCode::FAILURE,
            }
        }
    }
}

/// The last line on stderr. Not eprintln!: stderr may be a terminal that is
/// gone (a failed write must not turn into a panic) or one that no longer
/// reads (the write must not hold the process): it is written from a
/// thread of its own, waited for at most 300 ms.
fn say(line: String) {
    let (tx, rx) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new().spawn(move || {
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), "{line}");
        let _ = tx.send(());
    });
    if spawned.is_ok() {
        let _ = rx.recv_timeout(std::time::Duration::from_millis(300));
    }
}

/// Fix glibc's mmap threshold at 1 MiB. By default glibc raises it each
/// time a large block is freed, so frame-sized buffers (256–512 KiB) move
/// from mmap into the heap one size at a time and a long run's resident
/// memory climbs in steps (29.6 → 36.2 MB over 165,000 frames at 100 Hz).
/// Setting it explicitly turns the adjustment off (mallopt(3)); at 1 MiB
/// the frame buffers live in the heap from the first frames on (the run
/// stayed at 22.5–23.2 MB), without the page faults a 128 KiB threshold
/// costs on every frame.
fn fixed_mmap_threshold() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets an allocator parameter; called first thing
    // in main, before any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
    }
}
