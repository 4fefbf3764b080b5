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
