//! The integration tests of smfcouple, one harness: each module is one
//! area (the files were one test binary each); `common` holds the helpers
//! they share. The slow physics runs only with `SMFCOUPLE_SLOW=1`, which CI
//! sets (see `common::slow`).

// Helpers outside `#[test]` functions may fail the test too.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::print_stdout,
    clippy::print_stderr
)]

mod common;

mod architecture;
mod archive;
mod bands;
mod cli;
mod closed_loop;
mod contamination;
mod coupling;
mod detect_cli;
mod detect_degenerate;
mod detect_fast;
mod detect_parity;
mod detect_truth;
mod fits_fuzz;
mod fits_io;
mod fits_validate;
mod fourier_ao;
mod headless_safety;
mod identify;
mod identify_sim;
mod indi_driver;
mod indi_guider;
mod indi_loop;
mod indi_xml;
mod maintenance;
mod progress;
mod regions;
mod replay;
mod report_figures;
mod runtime;
mod sim_physics;
mod stage_hostile;
mod stage_link;
mod stage_server_log;
mod terminal_loss;
mod tui_app;
mod tui_observer;
mod tui_pty;
mod tui_render;
mod watch;
