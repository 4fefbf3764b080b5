//! Nothing but a home for the criterion benchmarks in `core.rs`
//! (`cargo bench -p smfcouple-bench`); `smfcouple bench` reports the same
//! stages with medians.
