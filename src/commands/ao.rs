//! `ao`: the paper's Fig. 1 experiment, the peak intensity of the star with
//! AO off and on (the paper's r0 → r0′ model) over many turbulence
//! realizations.

use crate::core::sim::ao::{AoSetup, ao_experiment, find_d_over_r0_ao};
use crate::core::sim::scene::Turbulence;
use serde_json::json;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// D/r0 of the uncorrected atmosphere.
    #[arg(long, default_value_t = 11.0)]
    pub d_over_r0: f64,
    /// D/r0′ of the AO model (default: the scene default).
    #[arg(long)]
    pub d_over_r0_ao: Option<f64>,
    /// Number of independent phase screens.
    #[arg(long, default_value_t = 20)]
    pub realizations: usize,
    /// Seed of the turbulence realizations.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also search the D/r0′ whose mean on-axis intensity is 0.5.
    #[arg(long)]
    pub find_half: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.d_over_r0.is_finite() && a.d_over_r0 > 0.0,
        "--d-over-r0 must be a positive number, got {}",
        a.d_over_r0
    );
    anyhow::ensure!(a.realizations >= 2, "--realizations must be at least 2");
    let ao = a
        .d_over_r0_ao
        .or(Turbulence::default().d_over_r0_ao)
        .unwrap_or(a.d_over_r0 / 4.0);
    anyhow::ensure!(
        ao.is_finite() && ao > 0.0,
        "--d-over-r0-ao must be a positive number, got {ao}"
    );
    let setup = AoSetup::default();
    let rep = ao_experiment(&setup, a.d_over_r0, ao, a.realizations, a.seed);
    let half = a
        .find_half
        .then(|| find_d_over_r0_ao(&setup, a.d_over_r0, 0.5, a.realizations, a.seed));
    if a.json {
        let mut v = serde_json::to_value(&rep)?;
        v["r0_over_r0_ao"] = json!(a.d_over_r0 / ao);
        v["realizations"] = json!(a.realizations);
        if let Some(h) = half {
            v["d_over_r0_ao_for_half"] = json!(h);
        }
        println!("{v}");
        return Ok(());
    }
    println!(
        "Fig. 1: D/r0 = {}, AO model D/r0' = {:.3} (r0' = {:.2} r0), {} realizations",
        a.d_over_r0,
        ao,
        a.d_over_r0 / ao,
        a.realizations
    );
    println!("All figures are over the diffraction-limited peak (same flux, no turbulence).");
    println!("{:<28} {:>10} {:>10}", "", "AO off", "AO on");
    let row = |name: &str, off: f64, on: f64| println!("{name:<28} {off:>10.4} {on:>10.4}");
    row(
        "on-axis intensity, mean",
        rep.off.on_axis_mean,
        rep.on.on_axis_mean,
    );
    row(
        "on-axis intensity, std",
        rep.off.on_axis_std,
        rep.on.on_axis_std,
    );
    row(
        "image maximum, mean",
        rep.off.image_max_mean,
        rep.on.image_max_mean,
    );
    row(
        "peak of the mean PSF",
        rep.off.mean_psf_peak,
        rep.on.mean_psf_peak,
    );
    println!("on-axis: the image value at the star's position; image maximum: the");
    println!("brightest pixel anywhere; mean PSF: the peak of the average image.");
    if let Some(h) = half {
        println!("D/r0' giving a mean on-axis intensity of 0.5: {h:.3}");
    }
    Ok(())
}
