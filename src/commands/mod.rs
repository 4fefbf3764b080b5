//! The subcommands behind the CLI, one module each. They are the shell:
//! they read files, print and write, and call the core.

pub mod ao;
pub mod bench;
pub mod camera;
pub mod contamination;
pub mod detect;
pub mod headless;
pub mod out;
pub mod progress;
pub mod recording;
pub mod replay;
pub mod report;
pub mod run;
pub mod scene;
pub mod simulate;
pub mod stage_server;
pub mod theme;

/// `--scene`'s help, the presets listed from the simulator's own table.
pub fn scene_help() -> String {
    format!(
        "A preset ({}) or a scene TOML file",
        crate::core::sim::scene::PRESETS.join(", ")
    )
}

/// `--theme`'s help, the built-in themes listed from their own table.
pub fn theme_help() -> String {
    let names: Vec<&str> = crate::tui::theme::BUILTIN.iter().map(|(n, _)| *n).collect();
    format!(
        "A theme name ({}, or a user theme) or a theme TOML file. NO_COLOR selects monochrome",
        names.join(", ")
    )
}

/// A run that ended but not as asked: its exit status and why. `main`
/// prints the reason and exits with the code (other errors exit 1).
#[derive(Debug, thiserror::Error)]
#[error("{reason}")]
pub struct Exit {
    pub code: u8,
    pub reason: String,
}

/// Exit status of a headless run that ended without the fiber held on the
/// star (never locked, or aligning again at the end), not stopped.
pub const EXIT_NOT_LOCKED: u8 = 2;

/// Exit status of a run that ended in the safe or failed state, or was
/// stopped from outside (a signal, the operator lost).
pub const EXIT_SAFE_OR_FAILED: u8 = 3;
