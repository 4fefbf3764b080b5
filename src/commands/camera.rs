//! The `--camera` options `run` and `headless` share: frames from an INDI
//! CCD instead of the simulator.

use crate::io::indi::camera::{CameraOptions, IndiCamera};
use crate::io::indi::client::Address;
use crate::io::record::Window;

/// Where frames come from when not from the simulator.
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct CameraArgs {
    /// Take frames from an INDI CCD, `indi://HOST[:PORT]/DEVICE` (spaces
    /// in the device name as %20, or quote the whole address); --scene
    /// then gives what the frames do not (pixel scale in λ/D, MFD).
    /// Without --stage no motion is commanded: the run shows what would be
    /// sent.
    #[arg(long, value_name = "indi://HOST:PORT/DEVICE")]
    pub camera: Option<String>,
    /// Exposure time of each camera frame, seconds (default: the scene's
    /// frame period).
    #[arg(long, value_name = "SECONDS", requires = "camera")]
    pub exposure: Option<f64>,
    /// Read out only this window of the camera, `X0,Y0,WIDTH,HEIGHT`
    /// (0-based pixels).
    #[arg(long, value_name = "X0,Y0,W,H", requires = "camera", value_parser = Window::parse)]
    pub camera_window: Option<Window>,
    /// A frame later than the exposure time by this many seconds counts
    /// as a lost camera (stage stopped until frames come again).
    #[arg(long, value_name = "SECONDS", default_value_t = 5.0)]
    pub camera_timeout: f64,
}

impl CameraArgs {
    /// The camera these options name, exposing `default_exposure` seconds
    /// unless told otherwise.
    pub fn camera(&self, default_exposure: f64) -> anyhow::Result<Option<IndiCamera>> {
        let Some(url) = &self.camera else {
            return Ok(None);
        };
        let addr = Address::parse(url)?;
        let exposure = self.exposure.unwrap_or(default_exposure);
        anyhow::ensure!(
            exposure.is_finite() && (0.0..=3600.0).contains(&exposure),
            "--exposure is a time in seconds from 0 to 3600, got {exposure}"
        );
        anyhow::ensure!(
            self.camera_timeout.is_finite()
                && self.camera_timeout > 0.0
                && self.camera_timeout <= 3600.0,
            "--camera-timeout is a time in seconds above 0 and at most 3600, got {}",
            self.camera_timeout
        );
        let window = self.camera_window.map(|w| {
            let c = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
            (c(w.x0), c(w.y0), c(w.width), c(w.height))
        });
        Ok(Some(IndiCamera::new(
            addr,
            CameraOptions {
                exposure,
                window,
                timeout: self.camera_timeout,
                ..CameraOptions::default()
            },
        )))
    }
}
