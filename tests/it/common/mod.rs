//! Helpers the test modules share.

pub mod indiserver;
pub mod relay;
pub mod stage_process;
pub mod synth;
pub mod wire;

/// Whether the slow physics runs (long closed loops, whole-hour scenes,
/// many seeds): `SMFCOUPLE_SLOW=1`, which CI sets. A new user's `cargo
/// test` leaves them out to stay within minutes.
pub fn slow() -> bool {
    std::env::var_os("SMFCOUPLE_SLOW").is_some_and(|v| !v.is_empty() && v != "0")
}

/// At the top of a slow test: returns from it, saying so, unless
/// [`slow`] holds.
#[macro_export]
macro_rules! slow_test {
    () => {
        if !$crate::common::slow() {
            eprintln!("slow physics, left out: set SMFCOUPLE_SLOW=1 to run it");
            return;
        }
    };
}

static TWO_CORES: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Held by every test that runs on the wall clock against a real server
/// (indiserver, a paced camera driving a loop) and by the tests that keep
/// both cores busy with simulation: the harness runs two tests at a time,
/// and a wall-clock loop sharing two cores with a simulation that takes
/// both sees frames late (what the hard-world loop is about, not what
/// these tests measure). A test that panicked leaves it usable.
pub fn two_cores() -> std::sync::MutexGuard<'static, ()> {
    TWO_CORES.lock().unwrap_or_else(|e| e.into_inner())
}
