//! Test helpers: reading the parity fixtures (FITS frames, JSON) and a
//! seeded generator of synthetic frames (Gaussian spots + noise).

#![allow(dead_code)]

use std::path::PathBuf;

use fitsio::FitsFile;
use ndarray::Array2;

/// Path of a file in `tests/fixtures/parity/`.
pub fn parity_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/parity")
        .join(name)
}

/// The primary image of a fixture FITS file, indexed `[[y, x]]`.
pub fn read_frame(name: &str) -> Array2<f32> {
    let mut f = FitsFile::open(parity_path(name)).expect("open fixture");
    let hdu = f.primary_hdu().expect("primary HDU");
    let dims = match &hdu.info {
        fitsio::hdu::HduInfo::ImageInfo { shape, .. } => shape.clone(),
        _ => panic!("{name}: primary HDU is not an image"),
    };
    let data: Vec<f32> = hdu.read_image(&mut f).expect("read image");
    Array2::from_shape_vec((dims[0], dims[1]), data).expect("shape")
}

/// A JSON fixture.
pub fn read_json(name: &str) -> serde_json::Value {
    let s = std::fs::read_to_string(parity_path(name)).expect("read json");
    serde_json::from_str(&s).expect("parse json")
}

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A Gaussian spot: position (0-based, x = column), total flux (ADU) and
/// FWHM (pixels).
#[derive(Clone, Copy, Debug)]
pub struct Spot {
    pub x: f64,
    pub y: f64,
    pub flux: f64,
    pub fwhm: f64,
}

/// erf, Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let e = 1.0 - poly * (-x * x).exp();
    if x >= 0.0 { e } else { -e }
}

/// Fraction of a unit 1-D Gaussian (centre `c`, width `s`) falling in the
/// pixel centred at `i`.
fn pixel_fraction(i: f64, c: f64, s: f64) -> f64 {
    let k = 1.0 / (s * std::f64::consts::SQRT_2);
    0.5 * (erf((i + 0.5 - c) * k) - erf((i - 0.5 - c) * k))
}

/// Add pixel-integrated Gaussian spots to `img`.
pub fn add_spots(img: &mut Array2<f32>, spots: &[Spot]) {
    let (ny, nx) = img.dim();
    for s in spots {
        let sigma = s.fwhm / (8.0 * 2f64.ln()).sqrt();
        let h = (6.0 * sigma).ceil() as isize;
        let (cx, cy) = (s.x.round() as isize, s.y.round() as isize);
        let fy: Vec<(usize, f64)> = (cy - h..=cy + h)
            .filter(|&y| y >= 0 && y < ny as isize)
            .map(|y| (y as usize, pixel_fraction(y as f64, s.y, sigma)))
            .collect();
        let fx: Vec<(usize, f64)> = (cx - h..=cx + h)
            .filter(|&x| x >= 0 && x < nx as isize)
            .map(|x| (x as usize, pixel_fraction(x as f64, s.x, sigma)))
            .collect();
        for &(y, wy) in &fy {
            for &(x, wx) in &fx {
                img[[y, x]] += (s.flux * wy * wx) as f32;
            }
        }
    }
}

/// A `ny × nx` frame: bias + spots + Gaussian read noise, seeded.
pub fn frame(
    nx: usize,
    ny: usize,
    spots: &[Spot],
    bias: f64,
    read_noise: f64,
    rng: &mut ChaCha8Rng,
) -> Array2<f32> {
    let mut img = Array2::from_elem((ny, nx), bias as f32);
    add_spots(&mut img, spots);
    let noise = Normal::new(0.0f64, read_noise).expect("valid σ");
    for v in img.iter_mut() {
        *v += noise.sample(rng) as f32;
    }
    img
}

/// A seeded generator.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}
