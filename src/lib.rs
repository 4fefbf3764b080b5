//! smfcouple: couple starlight into a single-mode fiber behind adaptive
//! optics, from the terminal.
//!
//! - [`core`]: the pure science (simulator, detection, identification,
//!   control, coupling, the acquisition state machine).
//! - [`io`]: FITS frames in and out, ds9 regions, telemetry.
//! - [`tui`]: the terminal interface's image widget, overlays and themes.
//! - [`runtime`]: tokio tasks around the core, the stage link (in-process
//!   or TCP) and the stage server.
//! - [`commands`]: the subcommands behind the CLI.

pub mod commands;
pub mod core;
pub mod io;
pub mod runtime;
pub mod tui;
