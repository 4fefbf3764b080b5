//! The subcommands behind the CLI, one module each. They are the shell:
//! they read files, print and write, and call the core.

pub mod ao;
pub mod bench;
pub mod contamination;
pub mod detect;
pub mod headless;
pub mod replay;
pub mod report;
pub mod run;
pub mod simulate;
pub mod stage_server;
