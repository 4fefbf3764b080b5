//! `blob_log` against scikit-image 0.26 on the stored fixture frames: the
//! same blobs, in the same order, with the same σ.

#[path = "common/synth.rs"]
mod synth;

use smfcouple::core::detect::{LogParams, blob_log};
use synth::{read_frame, read_json};

fn params_of(p: &serde_json::Value) -> LogParams {
    LogParams {
        min_sigma: p["min_sigma"].as_f64().unwrap(),
        max_sigma: p["max_sigma"].as_f64().unwrap(),
        num_sigma: p["num_sigma"].as_u64().unwrap() as usize,
        threshold: p["threshold"].as_f64().unwrap(),
        threshold_rel: p.get("threshold_rel").and_then(|v| v.as_f64()),
        overlap: p["overlap"].as_f64().unwrap(),
        log_scale: p["log_scale"].as_bool().unwrap(),
    }
}

/// Compare every case of a reference file; returns the number of cases.
fn check_reference(file: &str) -> usize {
    let reference = read_json(file);
    let cases = reference["cases"].as_array().unwrap();
    for (ci, case) in cases.iter().enumerate() {
        let frame = case["frame"].as_str().unwrap();
        let image = read_frame(frame);
        let params = params_of(&case["params"]);
        let got = blob_log(&image, &params).unwrap();
        let want = case["blobs"].as_array().unwrap();
        let ctx = format!("{file} case {ci} ({frame}, {params:?})");
        assert_eq!(got.len(), want.len(), "{ctx}: blob count");
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let w = w.as_array().unwrap();
            let (row, col, sigma) = (
                w[0].as_f64().unwrap(),
                w[1].as_f64().unwrap(),
                w[2].as_f64().unwrap(),
            );
            assert_eq!(
                (g.row as f64, g.col as f64),
                (row, col),
                "{ctx}: blob {i} position"
            );
            assert!(
                (g.sigma as f64 - sigma).abs() < 1e-5,
                "{ctx}: blob {i} σ {} vs {sigma}",
                g.sigma
            );
        }
    }
    cases.len()
}

#[test]
fn blob_log_equals_skimage_on_the_fixture_frames() {
    // 4 parameter sets on each of the two frames.
    assert_eq!(check_reference("blob_log_reference.json"), 8);
}
