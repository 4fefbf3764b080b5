//! The `--camera` options `run` and `headless` share: frames from an INDI
//! CCD instead of the simulator.

use crate::io::indi::camera::{CameraOptions, IndiCamera};
use crate::io::indi::client::Address;
use crate::io::record::Window;
use crate::runtime::guider::GuiderCalibration;
use crate::runtime::indi_guider::{CalibrationPlan, calibrate};
use crate::runtime::{StageLink, indi_stage};
use std::path::PathBuf;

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
    /// With --stage naming an INDI guider (a mount or tip/tilt unit with
    /// TELESCOPE_TIMED_GUIDE_NS/WE): its pulse-to-pixel calibration. When
    /// the file does not exist the calibration is made first (pulses north
    /// and west, the star measured on --camera) and saved there; later runs
    /// reuse it.
    #[arg(long, value_name = "FILE", requires = "camera")]
    pub guider_calibration: Option<PathBuf>,
    /// Length of each calibration pulse, seconds.
    #[arg(long, value_name = "SECONDS", default_value_t = 0.5)]
    pub guide_pulse: f64,
    /// The device whose REFERENCE_FIBERS switch lights the reference
    /// fibers, `indi://HOST:PORT/DEVICE`, when the stage does not carry
    /// them (a guider).
    #[arg(long, value_name = "indi://HOST:PORT/DEVICE")]
    pub refs: Option<String>,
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

    /// The stage link `--stage` names, with these options: a guider with
    /// its calibration (made now and saved when its file does not exist),
    /// else as [`StageLink::from_option`] gives it.
    pub fn stage_link(
        &self,
        stage: Option<&str>,
        timeout_ms: u64,
        default_exposure: f64,
    ) -> anyhow::Result<StageLink> {
        let Some(path) = &self.guider_calibration else {
            anyhow::ensure!(
                self.refs.is_none(),
                "--refs is for a guider stage: give --guider-calibration too"
            );
            return Ok(StageLink::from_option(stage, timeout_ms));
        };
        let Some(addr) = stage.filter(|s| s.starts_with("indi://")) else {
            anyhow::bail!(
                "--guider-calibration needs --stage indi://HOST:PORT/DEVICE naming the guider"
            );
        };
        let calibration = if path.exists() {
            let cal = GuiderCalibration::load(path)?;
            tracing::info!(
                "guider calibration {} ({}) reused",
                path.display(),
                cal.device
            );
            cal
        } else {
            anyhow::ensure!(
                self.guide_pulse.is_finite() && self.guide_pulse > 0.0 && self.guide_pulse <= 60.0,
                "--guide-pulse is a time in seconds above 0 and at most 60, got {}",
                self.guide_pulse
            );
            let Some(mut camera) = self.camera(default_exposure)? else {
                anyhow::bail!("a guider calibration needs --camera");
            };
            let guider = Address::parse(addr)?;
            crate::noteln!(
                "smfcouple: calibrating guider {guider}: {} s pulses north and west",
                self.guide_pulse
            );
            let plan = CalibrationPlan {
                pulse_s: self.guide_pulse,
                ..CalibrationPlan::default()
            };
            let cal = calibrate(&mut camera, &guider, &plan)?;
            for s in &cal.measured {
                crate::noteln!(
                    "smfcouple: {} pulse {} s: star ({:.2}, {:.2}) → ({:.2}, {:.2}) px, back at ({:.2}, {:.2}): shift ({:.2}, {:.2}) px",
                    s.direction,
                    s.pulse_s,
                    s.star_before[0],
                    s.star_before[1],
                    s.star_after[0],
                    s.star_after[1],
                    s.star_back[0],
                    s.star_back[1],
                    s.shift[0],
                    s.shift[1]
                );
            }
            cal.save(path)?;
            crate::noteln!("smfcouple: guider calibration saved to {}", path.display());
            cal
        };
        Ok(StageLink::IndiGuider {
            addr: addr.to_string(),
            refs: self.refs.clone(),
            calibration,
            timeouts: indi_stage::indi_timeouts(),
        })
    }
}
