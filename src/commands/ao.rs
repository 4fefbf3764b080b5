//! `ao`: the paper's Fig. 1 experiment, the peak intensity of the star with
//! AO off and on over many turbulence realizations, with the paper's
//! r0 → r0′ model or the Fourier model of an AO loop; and `--strehl-curve`,
//! both models' Strehl against D/r0.

use crate::core::sim::ao::{AoReport, AoSetup, ao_experiment, find_d_over_r0_ao};
use crate::core::sim::fourier_ao::{FourierAo, ResidualPsd};
use crate::core::sim::scene::{AoModel, MAX_LOOP_RATE, Turbulence};
use serde_json::json;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// D/r0 of the uncorrected atmosphere.
    #[arg(long, default_value_t = 11.0)]
    pub d_over_r0: f64,
    /// The AO-on model: the paper's r0 → r0′ scaling or the Fourier model
    /// of an AO loop (the simulator's, with `turbulence.fourier`'s
    /// defaults unless the options below say otherwise).
    #[arg(long, value_enum, default_value_t = AoModel::Paper)]
    pub model: AoModel,
    /// D/r0′ of the paper's model (default: the scene default).
    #[arg(long)]
    pub d_over_r0_ao: Option<f64>,
    /// Fourier model: actuators across the pupil.
    #[arg(long)]
    pub actuators: Option<f64>,
    /// Fourier model: wavefront-sensor frame rate, Hz (the tip/tilt loop
    /// runs at it too).
    #[arg(long)]
    pub wfs_rate: Option<f64>,
    /// Fourier model: guide-star photons per subaperture per WFS frame.
    #[arg(long)]
    pub guide_photons: Option<f64>,
    /// Number of independent phase screens.
    #[arg(long, default_value_t = 20)]
    pub realizations: usize,
    /// Seed of the turbulence realizations.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also search the D/r0′ whose mean on-axis intensity is 0.5 (the
    /// paper's model).
    #[arg(long)]
    pub find_half: bool,
    /// Print both models' Strehl (mean on-axis intensity and peak of the
    /// mean PSF) against D/r0 from 2 to 20 instead; the paper's model keeps
    /// its r0′/r0 of the default (D/r0 11 → D/r0′ 2).
    #[arg(long)]
    pub strehl_curve: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The Fourier model's system from the defaults and the options.
fn fourier(a: &Args) -> FourierAo {
    let mut f = FourierAo::default();
    if let Some(n) = a.actuators {
        f.actuators = n;
    }
    if let Some(r) = a.wfs_rate {
        f.wfs_rate = r;
        f.tip_tilt.rate = r;
    }
    if let Some(p) = a.guide_photons {
        f.guide_photons = p;
    }
    f
}

fn check(a: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.d_over_r0.is_finite() && a.d_over_r0 > 0.0,
        "--d-over-r0 must be a positive number, got {}",
        a.d_over_r0
    );
    anyhow::ensure!(a.realizations >= 2, "--realizations must be at least 2");
    let f = fourier(a);
    let d = AoSetup::default().size as f64 / AoSetup::default().sampling;
    anyhow::ensure!(
        f.actuators.is_finite() && (0.0..=d).contains(&f.actuators),
        "--actuators must be from 0 to the pupil's {d:.1} samples across, got {}",
        f.actuators
    );
    anyhow::ensure!(
        f.wfs_rate.is_finite() && f.wfs_rate > 0.0 && f.wfs_rate <= MAX_LOOP_RATE,
        "--wfs-rate must be a rate from 0 to {MAX_LOOP_RATE} Hz, got {}",
        f.wfs_rate
    );
    anyhow::ensure!(
        f.noise_variance().is_finite(),
        "--guide-photons {} makes the WFS noise infinite",
        f.guide_photons
    );
    anyhow::ensure!(
        f.guide_photons > 0.0,
        "--guide-photons must be positive (inf: no noise), got {}",
        f.guide_photons
    );
    Ok(())
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    check(a)?;
    let ao = a
        .d_over_r0_ao
        .or(Turbulence::default().d_over_r0_ao)
        .unwrap_or(a.d_over_r0 / 4.0);
    anyhow::ensure!(
        ao.is_finite() && ao > 0.0,
        "--d-over-r0-ao must be a positive number, got {ao}"
    );
    let setup = AoSetup {
        model: a.model,
        fourier: fourier(a),
        ..AoSetup::default()
    };
    if a.strehl_curve {
        return strehl_curve(a, &setup, ao);
    }
    let rep = ao_experiment(&setup, a.d_over_r0, ao, a.realizations, a.seed);
    let half = (a.find_half && a.model == AoModel::Paper)
        .then(|| find_d_over_r0_ao(&setup, a.d_over_r0, 0.5, a.realizations, a.seed));
    if a.json {
        let mut v = serde_json::to_value(&rep)?;
        v["realizations"] = json!(a.realizations);
        match a.model {
            AoModel::Paper => v["r0_over_r0_ao"] = json!(a.d_over_r0 / ao),
            AoModel::Fourier => v["fourier"] = fourier_json(&setup, a.d_over_r0)?,
        }
        if let Some(h) = half {
            v["d_over_r0_ao_for_half"] = json!(h);
        }
        crate::outln!("{v}");
        return Ok(());
    }
    match a.model {
        AoModel::Paper => crate::outln!(
            "Fig. 1: D/r0 = {}, AO model D/r0' = {:.3} (r0' = {:.2} r0), {} realizations",
            a.d_over_r0,
            ao,
            a.d_over_r0 / ao,
            a.realizations
        ),
        AoModel::Fourier => {
            let f = &setup.fourier;
            crate::outln!(
                "Fig. 1: D/r0 = {}, Fourier AO model: {} actuators, {} Hz, delay {} frames, gain {}, {} photons/subaperture, {} realizations",
                a.d_over_r0,
                f.actuators,
                f.wfs_rate,
                f.loop_delay,
                f.loop_gain,
                f.guide_photons,
                a.realizations
            );
            let b = budget(&setup, a.d_over_r0);
            crate::outln!(
                "error budget over the pupil, piston and tilt removed (rad²): fitting {:.3}, servo lag {:.3}, noise {:.3}, aliasing {:.3}; exp(−Σ) {:.3}",
                b[0],
                b[1],
                b[2],
                b[3],
                (-b.iter().sum::<f64>()).exp()
            );
        }
    }
    print_table(&rep);
    if let Some(h) = half {
        crate::outln!("D/r0' giving a mean on-axis intensity of 0.5: {h:.3}");
    }
    Ok(())
}

/// The Fourier model's error budget on the experiment's pupil.
fn budget(setup: &AoSetup, d_over_r0: f64) -> [f64; 4] {
    let d = setup.size as f64 / setup.sampling;
    ResidualPsd::new(
        &setup.fourier,
        d / d_over_r0,
        setup.l0_over_d * d,
        d,
        (setup.wind.0 * d, setup.wind.1 * d),
    )
    .budget(512, d)
}

fn fourier_json(setup: &AoSetup, d_over_r0: f64) -> anyhow::Result<serde_json::Value> {
    let b = budget(setup, d_over_r0);
    let mut v = serde_json::to_value(&setup.fourier)?;
    v["budget_rad2"] = json!({
        "fitting": b[0], "servo_lag": b[1], "noise": b[2], "aliasing": b[3]
    });
    Ok(v)
}

fn print_table(rep: &AoReport) {
    crate::outln!("All figures are over the diffraction-limited peak (same flux, no turbulence).");
    crate::outln!("{:<28} {:>10} {:>10}", "", "AO off", "AO on");
    let row = |name: &str, off: f64, on: f64| crate::outln!("{name:<28} {off:>10.4} {on:>10.4}");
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
    crate::outln!("on-axis: the image value at the star's position; image maximum: the");
    crate::outln!("brightest pixel anywhere; mean PSF: the peak of the average image.");
}

/// D/r0 of the Strehl curve.
const CURVE: [f64; 10] = [2.0, 4.0, 6.0, 8.0, 10.0, 11.0, 12.0, 14.0, 17.0, 20.0];

fn strehl_curve(a: &Args, setup: &AoSetup, ao: f64) -> anyhow::Result<()> {
    // The paper's model improves r0 by a fixed factor: D/r0′ ∝ D/r0.
    let gain = a.d_over_r0 / ao;
    let paper = AoSetup {
        model: AoModel::Paper,
        ..setup.clone()
    };
    let four = AoSetup {
        model: AoModel::Fourier,
        ..setup.clone()
    };
    let rows: Vec<(f64, AoReport, AoReport)> = CURVE
        .iter()
        .map(|&x| {
            (
                x,
                ao_experiment(&paper, x, x / gain, a.realizations, a.seed),
                ao_experiment(&four, x, f64::NAN, a.realizations, a.seed),
            )
        })
        .collect();
    if a.json {
        let v: Vec<serde_json::Value> = rows
            .iter()
            .map(|(x, p, f)| {
                json!({
                    "d_over_r0": x,
                    "paper": { "on_axis_mean": p.on.on_axis_mean, "mean_psf_peak": p.on.mean_psf_peak },
                    "fourier": { "on_axis_mean": f.on.on_axis_mean, "mean_psf_peak": f.on.mean_psf_peak },
                })
            })
            .collect();
        crate::outln!(
            "{}",
            json!({ "realizations": a.realizations, "r0_gain": gain, "curve": v })
        );
        return Ok(());
    }
    let f = &four.fourier;
    crate::outln!(
        "Strehl against D/r0, {} realizations each: paper model r0' = {gain:.2} r0; Fourier model {} actuators, {} Hz, {} photons/subaperture",
        a.realizations,
        f.actuators,
        f.wfs_rate,
        f.guide_photons
    );
    crate::outln!(
        "{:>6} {:>14} {:>14} {:>14} {:>14}",
        "D/r0",
        "paper on-axis",
        "paper mean PSF",
        "Fourier on-ax.",
        "Fourier mean PSF"
    );
    for (x, p, f) in &rows {
        crate::outln!(
            "{x:>6.1} {:>14.4} {:>14.4} {:>14.4} {:>14.4}",
            p.on.on_axis_mean,
            p.on.mean_psf_peak,
            f.on.on_axis_mean,
            f.on.mean_psf_peak
        );
    }
    Ok(())
}
