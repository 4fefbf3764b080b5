//! The functional core: plain, synchronous, deterministic science.
//!
//! Nothing in here touches a terminal, a clock, a socket or tokio. Every
//! function is driven by frames and commands and returns values or effects,
//! so the same code runs in the TUI, headless and in tests.

pub mod acquire;
pub mod closed_loop;
pub mod contamination;
pub mod control;
pub mod coupling;
pub mod detect;
pub mod events;
pub mod forkjoin;
pub mod frame;
pub mod identify;
pub mod maintain;
pub mod matched;
pub mod replay;
pub mod sim;
pub mod telemetry;
pub mod time;
