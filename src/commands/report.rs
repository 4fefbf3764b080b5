//! `report`: the paper's figures from fresh seeded runs — Fig. 1 (AO off
//! and on), Fig. 5 (a closed-loop single-star acquisition) and Fig. 7
//! (binary contamination) — as PNG and SVG, with a markdown summary of
//! their numbers.

use crate::commands::progress::Progress;
use crate::core::acquire::AcquireConfig;
use crate::core::closed_loop::{ClosedLoop, Script};
use crate::core::contamination::{ContaminationSetup, contamination};
use crate::core::frame::Point;
use crate::core::sim::ao::{AoSetup, AoStats, ao_experiment, realization};
use crate::core::sim::optics::{PsfEngine, Pupil};
use crate::core::sim::scene::{AoModel, Scene, Turbulence};
use crate::core::telemetry::summarize;
use crate::plot;
use anyhow::Context;
use ndarray::Array2;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the simulated runs and turbulence realizations.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No progress on stderr (there is none when stderr is not a
    /// terminal).
    #[arg(long, short)]
    pub quiet: bool,
}

/// The images of Fig. 1: the first realization of [`ao_experiment`] (its
/// screen from `seed`, its AO model and tilt removal), each over the
/// diffraction-limited peak.
#[derive(Clone, Debug)]
pub struct Fig1Images {
    /// The central half of the AO-off and AO-on images.
    pub off: Array2<f32>,
    pub on: Array2<f32>,
    /// Their values at the star's position (before cropping).
    pub off_on_axis: f64,
    pub on_on_axis: f64,
}

/// One AO-off and one AO-on image of the screen from `seed`, processed as
/// [`ao_experiment`] processes its first realization, so the figure is one
/// of the realizations the table averages.
pub fn fig1_images(setup: &AoSetup, d_over_r0: f64, d_over_r0_ao: f64, seed: u64) -> Fig1Images {
    let n = setup.size;
    let pupil = Pupil::new(n, setup.sampling, setup.obstruction);
    let peak = pupil.peak_fraction();
    let mut engine = PsfEngine::new(pupil.clone());
    let (ph_off, ph_on) = realization(setup, &pupil, d_over_r0, d_over_r0_ao, seed);
    let c = (n / 2) as f64;
    let star = Point::new(c, c);
    let mut image = |ph: &Array2<f32>| {
        let mut img = Array2::<f32>::zeros((n, n));
        engine.intensity(ph.view(), star, 1.0, &mut img);
        let on_axis = img[[n / 2, n / 2]] as f64 / peak;
        img.mapv_inplace(|v| (v as f64 / peak) as f32);
        (img, on_axis)
    };
    let (off, off_on_axis) = image(&ph_off);
    let (on, on_on_axis) = image(&ph_on);
    // Show the central half.
    let (a, b) = (n / 4, n - n / 4);
    let crop = |img: &Array2<f32>| img.slice(ndarray::s![a..b, a..b]).to_owned();
    Fig1Images {
        off: crop(&off),
        on: crop(&on),
        off_on_axis,
        on_on_axis,
    }
}

/// Realizations averaged in the Fig. 1 table.
const FIG1_REALIZATIONS: usize = 20;

/// A Fig. 1 panel's title, two lines: `name` and that the image is one
/// realization (the first of the `realizations` that `stats` sums up), then
/// its on-axis intensity beside the mean ± std the table reports.
pub fn fig1_title(name: &str, on_axis: f64, stats: &AoStats, realizations: usize) -> String {
    format!(
        "{name}: one realization (1 of {realizations})\n\
         on-axis {on_axis:.4}; mean of {realizations}: {:.4} ± {:.4}",
        stats.on_axis_mean, stats.on_axis_std
    )
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create the output directory", a.out.display()))?;
    let mut md = String::new();
    writeln!(md, "# smfcouple report (seed {})\n", a.seed)?;
    let progress = Progress::new(
        2,
        "report [{bar:2}] {pos}/{len} models · {msg} · {elapsed}",
        a.quiet,
    );

    for (k, model) in [AoModel::Paper, AoModel::Fourier].into_iter().enumerate() {
        if k > 0 {
            progress.inc(1);
        }
        let name = match model {
            AoModel::Paper => "the paper's AO model (r0 → r0′)",
            AoModel::Fourier => "the Fourier model of an AO loop",
        };
        writeln!(md, "# With {name}\n")?;
        progress.set_message(format!("Fig. 1 with {name}"));
        fig1(a, model, &mut md)?;
        progress.set_message(format!("Fig. 5 with {name}"));
        fig5(a, model, &mut md)?;
        progress.set_message(format!("Fig. 7 with {name}"));
        fig7(a, model, &mut md, &progress)?;
    }
    progress.finish();
    let path = a.out.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("{}: cannot write", path.display()))?;
    crate::outln!(
        "wrote {} (figures 1, 5 and 7 with both AO models as PNG and SVG)",
        path.display()
    );
    Ok(())
}

/// File-name suffix of a model's figures (none for the paper's).
fn suffix(model: AoModel) -> &'static str {
    match model {
        AoModel::Paper => "",
        AoModel::Fourier => "_fourier",
    }
}

fn fig1(a: &Args, model: AoModel, md: &mut String) -> anyhow::Result<()> {
    let t = Turbulence::default();
    let ao = t.d_over_r0_ao.unwrap_or(t.d_over_r0);
    let setup = AoSetup {
        model,
        ..AoSetup::default()
    };
    let rep = ao_experiment(&setup, t.d_over_r0, ao, FIG1_REALIZATIONS, a.seed);
    let img = fig1_images(&setup, t.d_over_r0, ao, a.seed);
    let off_title = fig1_title(
        &format!("AO off, D/r0 = {}", t.d_over_r0),
        img.off_on_axis,
        &rep.off,
        FIG1_REALIZATIONS,
    );
    let on_title = fig1_title(
        &match model {
            AoModel::Paper => format!("AO on, D/r0' = {ao}"),
            AoModel::Fourier => format!("AO on, {} actuators", setup.fourier.actuators),
        },
        img.on_on_axis,
        &rep.on,
        FIG1_REALIZATIONS,
    );
    for ext in ["png", "svg"] {
        plot::image_pair(
            &a.out.join(format!("fig1_ao{}.{ext}", suffix(model))),
            (&img.off, &off_title),
            (&img.on, &on_title),
        )?;
    }
    match model {
        AoModel::Paper => writeln!(
            md,
            "## Fig. 1: AO off and on (D/r0 = {}, D/r0' = {ao})\n",
            t.d_over_r0
        )?,
        AoModel::Fourier => {
            let f = &setup.fourier;
            writeln!(
                md,
                "## Fig. 1: AO off and on (D/r0 = {}; {} actuators, {} Hz, {} photons per subaperture)\n",
                t.d_over_r0, f.actuators, f.wfs_rate, f.guide_photons
            )?
        }
    }
    writeln!(
        md,
        "Over the diffraction-limited peak, {FIG1_REALIZATIONS} realizations:\n"
    )?;
    writeln!(md, "| figure | AO off | AO on |\n|---|---|---|")?;
    writeln!(
        md,
        "| on-axis intensity (mean ± std) | {:.4} ± {:.4} | {:.4} ± {:.4} |",
        rep.off.on_axis_mean, rep.off.on_axis_std, rep.on.on_axis_mean, rep.on.on_axis_std
    )?;
    writeln!(
        md,
        "| image maximum (mean) | {:.4} | {:.4} |",
        rep.off.image_max_mean, rep.on.image_max_mean
    )?;
    writeln!(
        md,
        "| peak of the mean PSF | {:.4} | {:.4} |\n",
        rep.off.mean_psf_peak, rep.on.mean_psf_peak
    )?;
    writeln!(
        md,
        "The figure shows realization 1 of the {FIG1_REALIZATIONS}: on-axis {:.4} (off) and \
         {:.4} (on), each image on its own colour scale.\n",
        img.off_on_axis, img.on_on_axis
    )?;
    writeln!(md, "The paper: 0.029 (off) and 0.496 (on).\n")?;

    Ok(())
}

fn fig5(a: &Args, model: AoModel, md: &mut String) -> anyhow::Result<()> {
    let mut scene = Scene::preset("single").context("the single preset")?;
    scene.turbulence.ao_model = model;
    let mut cl = ClosedLoop::new(scene, a.seed, AcquireConfig::default(), Script::default())?;
    let rows = cl.run(200);
    let s = summarize(&rows, 0);
    for ext in ["png", "svg"] {
        plot::acquisition(
            &a.out
                .join(format!("fig5_acquisition{}.{ext}", suffix(model))),
            &rows,
            9.0,
        )?;
    }
    writeln!(
        md,
        "## Fig. 5: single-star acquisition (200 frames of 50 ms)\n"
    )?;
    let frame_t = |k: Option<u64>| {
        k.map_or("never".into(), |k| {
            format!("frame {k} (t = {:.2} s)", k as f64 * 0.05)
        })
    };
    writeln!(
        md,
        "- references identified: {}",
        frame_t(s.identified_at_frame)
    )?;
    writeln!(md, "- holding from: {}", frame_t(s.locked_at_frame))?;
    writeln!(
        md,
        "- separation at identification: {:.2} MFD",
        s.initial_separation_mfd
    )?;
    writeln!(
        md,
        "- final separation (median of the last 50 frames): {:.3} MFD",
        s.final_separation_mfd
    )?;
    writeln!(
        md,
        "- R, 10-sample average, mean of the last 50 frames: {:.3}",
        s.r_mean_last50
    )?;
    writeln!(
        md,
        "- η, mean of the last 50 frames: {:.3}\n",
        s.eta_mean_last50
    )?;
    writeln!(
        md,
        "The paper: 3.9 MFD down to about 0.11 MFD, smoothed R near 0.6–0.8.\n"
    )?;

    Ok(())
}

fn fig7(a: &Args, model: AoModel, md: &mut String, progress: &Progress) -> anyhow::Result<()> {
    let seps: Vec<f64> = (2..=20).map(|k| 0.5 * k as f64).collect();
    let setup = ContaminationSetup {
        seed: a.seed,
        model,
        ..ContaminationSetup::default()
    };
    let pts = contamination(&setup, &seps, |done, total| {
        progress.set_message(format!(
            "Fig. 7: binary contamination, realization {done} of {total}"
        ))
    })?;
    for ext in ["png", "svg"] {
        plot::contamination(
            &a.out
                .join(format!("fig7_contamination{}.{ext}", suffix(model))),
            &pts,
            1.0,
        )?;
    }
    writeln!(
        md,
        "## Fig. 7: equal-brightness binary, fiber on the target ({} realizations)\n",
        setup.realizations
    )?;
    writeln!(md, "| separation / MFD | mean | std |\n|---|---|---|")?;
    for p in &pts {
        writeln!(
            md,
            "| {:.1} | {:.3e} | {:.3e} |",
            p.separation_mfd, p.mean, p.std
        )?;
    }
    writeln!(md, "\nThe paper: about 1e-3 near 5 MFD.\n")?;
    Ok(())
}
