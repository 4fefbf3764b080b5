//! The acquisition-camera simulator (paper §2): turbulence, AO, PSFs,
//! reference fibers, the fiber stage and the detector.
pub mod ao;
pub mod ao_residual;
pub mod detector;
pub mod fourier_ao;
pub mod optics;
pub mod receiver;
pub mod refraction;
pub mod rotation;
pub mod scene;
pub mod scene_doc;
pub mod screen;
pub mod simulator;
pub mod stage;
