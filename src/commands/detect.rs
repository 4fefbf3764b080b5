//! `detect`: blobs on one FITS frame, as a table, as JSON, and as a ds9
//! region file. With `--no-hot-pixel-fix` the blobs are exactly scikit-image
//! `blob_log`'s on the frame as stored.

use crate::core::detect::{self, HotPixelParams, HotPixels, LogParams};
use crate::io::fits::read_frames;
use crate::io::regions::{Region, write_regions};
use anyhow::Context;
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A FITS file (2-D image, cube or multi-extension file).
    pub file: PathBuf,
    /// Which frame of a cube or multi-extension file (0-based).
    #[arg(long, default_value_t = 0)]
    pub frame: usize,
    /// Smallest Gaussian σ of the scale space, pixels (blob_log's min_sigma;
    /// a blob's radius is √2·σ).
    #[arg(long, default_value_t = 1.0)]
    pub min_sigma: f64,
    /// Largest σ of the scale space, pixels (blob_log's max_sigma).
    #[arg(long, default_value_t = 6.0)]
    pub max_sigma: f64,
    /// Number of σ from min to max (blob_log's num_sigma).
    #[arg(long, default_value_t = 10)]
    pub num_sigma: usize,
    /// Absolute threshold on the scale-normalized LoG response, ADU.
    #[arg(long, default_value_t = 30.0)]
    pub threshold: f64,
    /// Blobs overlapping by more than this fraction of the smaller one's
    /// area are pruned to the larger (blob_log's overlap).
    #[arg(long, default_value_t = 0.5)]
    pub overlap: f64,
    /// Logarithmically spaced σ.
    #[arg(long)]
    pub log_scale: bool,
    /// Detect on the frame as stored (no hot-pixel correction).
    #[arg(long)]
    pub no_hot_pixel_fix: bool,
    /// Print one JSON object {"blobs": [...], "hot_pixels": [[x, y], ...]}.
    #[arg(long)]
    pub json: bool,
    /// Write a SAOImage ds9 region file (1-based image coordinates).
    #[arg(long)]
    pub regions: Option<PathBuf>,
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    let params = LogParams {
        min_sigma: a.min_sigma,
        max_sigma: a.max_sigma,
        num_sigma: a.num_sigma,
        threshold: a.threshold,
        overlap: a.overlap,
        log_scale: a.log_scale,
        ..LogParams::default()
    };
    params.validate()?;
    let frames = read_frames(&a.file)?;
    let frame = frames.get(a.frame).with_context(|| {
        format!(
            "{}: no frame {} (the file holds {} frame{})",
            a.file.display(),
            a.frame,
            frames.len(),
            if frames.len() == 1 { "" } else { "s" }
        )
    })?;
    let mut hot = HotPixels::new(HotPixelParams::default())?;
    let det = detect::detect(
        &frame.image,
        &params,
        (!a.no_hot_pixel_fix).then_some(&mut hot),
    )
    .with_context(|| format!("{} frame {}", a.file.display(), a.frame))?;
    if let Some(path) = &a.regions {
        let mut regs = Vec::new();
        for (k, b) in det.blobs.iter().enumerate() {
            let label = k.to_string();
            regs.push(Region::blob(
                crate::core::frame::Point::new(b.x as f64, b.y as f64),
                b.radius,
                Some(&label),
            ));
            regs.push(Region::centroid(b.centroid, None));
        }
        write_regions(path, &regs)?;
    }
    if a.json {
        let blobs: Vec<_> = det
            .blobs
            .iter()
            .map(|b| {
                json!({
                    "x": b.x, "y": b.y, "sigma": b.sigma, "radius": b.radius,
                    "brightness": b.brightness, "centroid_x": b.centroid.x,
                    "centroid_y": b.centroid.y,
                })
            })
            .collect();
        let hot: Vec<[usize; 2]> = det.hot_pixels.iter().map(|&(x, y)| [x, y]).collect();
        println!("{}", json!({ "blobs": blobs, "hot_pixels": hot }));
        return Ok(());
    }
    println!(
        "{}: {} blobs, {} hot pixels corrected (0-based pixels, x = column)",
        a.file.display(),
        det.blobs.len(),
        det.hot_pixels.len()
    );
    println!(
        "{:>4} {:>5} {:>5} {:>7} {:>7} {:>11} {:>10} {:>10}",
        "#", "x", "y", "sigma", "radius", "brightness", "centroid_x", "centroid_y"
    );
    for (k, b) in det.blobs.iter().enumerate() {
        println!(
            "{k:>4} {:>5} {:>5} {:>7.3} {:>7.3} {:>11.2} {:>10.3} {:>10.3}",
            b.x, b.y, b.sigma, b.radius, b.brightness, b.centroid.x, b.centroid.y
        );
    }
    if !det.hot_pixels.is_empty() {
        let list: Vec<String> = det
            .hot_pixels
            .iter()
            .map(|(x, y)| format!("({x}, {y})"))
            .collect();
        println!("hot pixels: {}", list.join(" "));
    }
    Ok(())
}
