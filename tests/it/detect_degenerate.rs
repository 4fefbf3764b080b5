//! Degenerate but valid frames: flat, saturated, or a huge constant. The
//! LoG of a constant is zero, so they hold no blobs, and detection costs
//! what any frame of that size costs (a plateau used to make each of its
//! voxels a peak, then a pair for every two of them).

use ndarray::Array2;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smfcouple::core::detect::{
    HotPixelParams, HotPixels, LogParams, blob_log, blob_log_exact, detect,
};
use std::time::Instant;

const N: usize = 256;

#[test]
fn flat_frames_have_no_blobs() {
    let p = LogParams::default();
    for level in [0.0f32, 32768.0, 65535.0, 9.0e18, -3.0e30] {
        let img = Array2::from_elem((N, N), level);
        let t = Instant::now();
        let mut hot = HotPixels::new(HotPixelParams::default()).unwrap();
        let det = detect(&img, &p, Some(&mut hot)).unwrap();
        eprintln!("flat {level:e}: {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
        assert!(det.blobs.is_empty(), "{level}: {} blobs", det.blobs.len());
        assert!(det.hot_pixels.is_empty(), "{level}");
        assert!(blob_log_exact(&img, &p).unwrap().is_empty(), "{level}");
    }
}

/// A noisy left half with one star, a saturated right half: blobs only
/// near the star and the edge of the plateau, none inside it, and the
/// fast path equal to the exact one.
#[test]
fn a_saturated_plateau_holds_no_blobs() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let img = Array2::from_shape_fn((N, N), |(y, x)| {
        if x >= N / 2 {
            65535.0
        } else {
            let d2 =
                ((x as f32 - 60.0).powi(2) + (y as f32 - 100.0).powi(2)) / (2.0 * 2.0f32.powi(2));
            1000.0 + 3000.0 * (-d2).exp() + (rng.random::<f32>() - 0.5) * 20.0
        }
    });
    let p = LogParams::default();
    let t = Instant::now();
    let fast = blob_log(&img, &p).unwrap();
    eprintln!(
        "half plateau: {} blobs in {:.1} ms",
        fast.len(),
        t.elapsed().as_secs_f64() * 1e3
    );
    assert_eq!(fast, blob_log_exact(&img, &p).unwrap());
    // The kernel radius of σ = 6 is 24: deeper inside, the window is flat.
    assert!(fast.iter().all(|b| b.col < N / 2 + 25), "{fast:?}");
    assert!(
        fast.iter()
            .any(|b| b.col.abs_diff(60) <= 1 && b.row.abs_diff(100) <= 1),
        "{fast:?}"
    );
    assert!(fast.len() < 200, "{} blobs", fast.len());
}
