//! The I/O boundary: FITS frames in and out, ds9 regions, telemetry.
//! 1-based FITS and ds9 coordinates are converted to the core's 0-based
//! ones here.

pub mod archive;
pub mod fits;
pub mod indi;
pub mod record;
pub mod regions;
pub mod scene;
pub mod telemetry;
pub mod watch;
