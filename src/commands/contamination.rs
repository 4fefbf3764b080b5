//! `contamination`: the paper's Fig. 7, the fraction of a binary
//! companion's light coupled into the fiber placed on the target, against
//! the separation in MFD.

use crate::commands::progress::Progress;
use crate::core::contamination::{ContaminationSetup, contamination, parse_range};
use crate::core::sim::scene::AoModel;
use crate::plot;
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Separations in MFD as START:STOP:STEP.
    #[arg(long, default_value = "1:10:0.5")]
    pub separations: String,
    /// Turbulence realizations per separation.
    #[arg(long, default_value_t = 15)]
    pub realizations: usize,
    /// Companion flux over target flux.
    #[arg(long, default_value_t = 1.0)]
    pub flux_ratio: f64,
    /// D/r0′ of the AO-corrected residual (default: the scene default).
    #[arg(long)]
    pub d_over_r0_ao: Option<f64>,
    /// The AO residual: the paper's r0 → r0′ model or the Fourier model
    /// of an AO loop (the simulator's, at the scene's D/r0 and defaults).
    #[arg(long, value_enum, default_value_t = AoModel::Paper)]
    pub model: AoModel,
    /// Seed of the turbulence realizations.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the table as CSV.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Write the figure (.svg or .png).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Print a JSON array of {"separation_mfd", "mean", "std"}.
    #[arg(long)]
    pub json: bool,
    /// No progress bar on stderr (there is none when stderr is not a
    /// terminal).
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    let seps = parse_range(&a.separations).map_err(anyhow::Error::msg)?;
    let mut setup = ContaminationSetup {
        flux_ratio: a.flux_ratio,
        realizations: a.realizations,
        seed: a.seed,
        model: a.model,
        ..ContaminationSetup::default()
    };
    if let Some(v) = a.d_over_r0_ao {
        setup.d_over_r0_ao = v;
    }
    setup.validate()?;
    let bar = Progress::new(
        a.realizations as u64,
        "contamination [{bar:30}] {pos}/{len} realizations · {elapsed}, {eta} left",
        a.quiet,
    );
    let points = contamination(&setup, &seps, |done, _| bar.set_position(done as u64))?;
    bar.finish();
    if let Some(path) = &a.csv {
        let mut f = std::fs::File::create(path)
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))?;
        writeln!(f, "separation_mfd,mean,std")?;
        for p in &points {
            writeln!(f, "{},{:e},{:e}", p.separation_mfd, p.mean, p.std)?;
        }
    }
    if let Some(path) = &a.plot {
        plot::contamination(path, &points, setup.flux_ratio)?;
    }
    if a.json {
        crate::outln!("{}", serde_json::to_string(&points)?);
        return Ok(());
    }
    let model = match setup.model {
        AoModel::Paper => format!("paper AO model D/r0' = {}", setup.d_over_r0_ao),
        AoModel::Fourier => format!(
            "Fourier AO model at D/r0 = {}, {} actuators",
            setup.d_over_r0, setup.fourier.actuators
        ),
    };
    crate::outln!(
        "Fig. 7: contamination F_c·η_c / (F_t·η_t), fiber on the target, flux ratio {}, {model}, {} realizations",
        setup.flux_ratio,
        setup.realizations
    );
    crate::outln!("{:>14} {:>12} {:>12}", "separation/MFD", "mean", "std");
    for p in &points {
        crate::outln!(
            "{:>14.2} {:>12.3e} {:>12.3e}",
            p.separation_mfd,
            p.mean,
            p.std
        );
    }
    Ok(())
}
