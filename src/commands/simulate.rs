//! `simulate`: write a simulated acquisition sequence as FITS frames, one
//! file per frame, with the scene parameters and each star's complex field.

use crate::core::sim::simulator::Simulator;
use crate::io::fits::{PixelType, WriteOptions, scene_keys, write_frame};
use anyhow::Context;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long, default_value = "single", help = crate::commands::scene_help())]
    pub scene: String,
    /// Number of frames.
    #[arg(long, default_value_t = 100)]
    pub frames: usize,
    /// Simulator seed: the same seed gives bit-identical frames.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Pixel type of the images.
    #[arg(long, value_enum, default_value_t = Dtype::F32)]
    pub dtype: Dtype,
    /// Lossless tile compression (Rice for u16, GZIP for f32).
    #[arg(long)]
    pub compress: bool,
    /// Light the reference fibers from this frame on (default: never).
    #[arg(long)]
    pub refs_on_at: Option<u64>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Dtype {
    #[default]
    F32,
    U16,
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    let scene = crate::io::scene::load(&a.scene)?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create the output directory", a.out.display()))?;
    let opts = WriteOptions {
        dtype: match a.dtype {
            Dtype::F32 => PixelType::F32,
            Dtype::U16 => PixelType::U16,
        },
        compress: a.compress,
        extra_keys: scene_keys(&scene),
    };
    let mut sim = Simulator::new(scene, a.seed)?;
    for k in 0..a.frames {
        if a.refs_on_at == Some(k as u64) {
            sim.set_refs(true);
        }
        let frame = sim.step();
        let path = a.out.join(format!("frame_{k:05}.fits"));
        write_frame(&path, &frame, &opts)?;
    }
    crate::outln!(
        "wrote {} frames to {} ({}{})",
        a.frames,
        a.out.display(),
        match a.dtype {
            Dtype::F32 => "float32",
            Dtype::U16 => "uint16",
        },
        if a.compress { ", tile-compressed" } else { "" }
    );
    Ok(())
}
