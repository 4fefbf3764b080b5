//! The acquisition-camera simulator (paper §2): turbulence, AO, PSFs,
//! reference fibers, the fiber stage and the detector.
pub mod stage;
