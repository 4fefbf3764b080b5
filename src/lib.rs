//! smfcouple: couple starlight into a single-mode fiber behind adaptive
//! optics, from the terminal.
//!
//! The application crate: the subcommands and the figures, over the
//! workspace's floors, re-exported here under their layer names:
//! - [`core`] (`smfcouple-core`): the pure science (simulator, detection,
//!   identification, control, coupling, the acquisition state machine).
//! - [`io`] (`smfcouple-io`): FITS frames in and out, archives, ds9
//!   regions, telemetry, scene files, the INDI protocol and client.
//! - [`runtime`] (`smfcouple-runtime`): tokio tasks around the core, the
//!   stage link (in-process, TCP, INDI) and the stage server, the INDI
//!   driver.
//! - [`tui`] (`smfcouple-tui`): the terminal interface.
//! - [`commands`]: the subcommands behind the CLI; [`plot`]: the figures.

pub use smfcouple_core as core;
pub use smfcouple_io as io;
pub use smfcouple_runtime as runtime;
pub use smfcouple_tui as tui;

pub mod commands;
pub mod plot;
