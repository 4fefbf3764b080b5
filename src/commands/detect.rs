//! `detect`: blobs on one FITS frame, as a table, as JSON, and as a ds9
//! region file. With `--no-hot-pixel-fix` the blobs are exactly scikit-image
//! `blob_log`'s on the frame as stored.
//!
//! The blobs come brightest first (by mean ADU within the blob radius), as
//! the interface lists its candidates, and are numbered so in all three
//! outputs. `--min-intensity` is the interface's minimum intensity: the
//! threshold on the LoG response (`LoG ≥` in its panel), the same option as
//! `--threshold`.

use crate::core::detect::{self, HotPixelParams, HotPixels, LogParams};
use crate::io::fits::read_frames;
use crate::io::regions::{BLOB_NOTE, Region, write_regions_noted};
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
    /// Minimum intensity: the threshold on the scale-normalized LoG
    /// response, ADU (the LoG column) — the interface's minimum intensity
    /// (keys T/t, `LoG ≥` in its panel). Not the mean ADU the rows are
    /// sorted by.
    #[arg(long, visible_alias = "min-intensity", default_value_t = 30.0)]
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
    /// Print one JSON object {"blobs": [...], "hot_pixels": [[x, y], ...]},
    /// the blobs brightest first as in the table.
    #[arg(long)]
    pub json: bool,
    /// Write a SAOImage ds9 region file (1-based image coordinates): a
    /// circle of the blob radius at each blob's centroid, labelled with its
    /// number in the table.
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
    // Brightest first, as the interface's candidate list (a stable sort:
    // equal brightness keeps blob_log's order).
    let mut blobs = det.blobs;
    blobs.sort_by(|a, b| b.brightness.total_cmp(&a.brightness));
    if let Some(path) = &a.regions {
        let regs: Vec<Region> = blobs
            .iter()
            .enumerate()
            .map(|(k, b)| Region::candidate(b, k))
            .collect();
        write_regions_noted(path, &[BLOB_NOTE], &regs)?;
    }
    if a.json {
        let blobs: Vec<_> = blobs
            .iter()
            .map(|b| {
                json!({
                    "x": b.x, "y": b.y, "sigma": b.sigma, "radius": b.radius,
                    "brightness": b.brightness, "response": b.response,
                    "centroid_x": b.centroid.x, "centroid_y": b.centroid.y,
                })
            })
            .collect();
        let hot: Vec<[usize; 2]> = det.hot_pixels.iter().map(|&(x, y)| [x, y]).collect();
        crate::outln!("{}", json!({ "blobs": blobs, "hot_pixels": hot }));
        return Ok(());
    }
    crate::outln!(
        "{}: {} blobs with LoG ≥ {}, brightest first; {} hot pixels corrected (0-based pixels, x = column; mean_ADU within the radius)",
        a.file.display(),
        blobs.len(),
        a.threshold,
        det.hot_pixels.len()
    );
    crate::outln!(
        "{:>4} {:>5} {:>5} {:>7} {:>7} {:>11} {:>10} {:>10} {:>10}",
        "#",
        "x",
        "y",
        "sigma",
        "radius",
        "mean_ADU",
        "LoG",
        "centroid_x",
        "centroid_y"
    );
    for (k, b) in blobs.iter().enumerate() {
        crate::outln!(
            "{k:>4} {:>5} {:>5} {:>7.3} {:>7.3} {:>11.2} {:>10.2} {:>10.3} {:>10.3}",
            b.x,
            b.y,
            b.sigma,
            b.radius,
            b.brightness,
            b.response,
            b.centroid.x,
            b.centroid.y
        );
    }
    if !det.hot_pixels.is_empty() {
        let list: Vec<String> = det
            .hot_pixels
            .iter()
            .map(|(x, y)| format!("({x}, {y})"))
            .collect();
        crate::outln!("hot pixels: {}", list.join(" "));
    }
    Ok(())
}
