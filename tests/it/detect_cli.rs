//! `detect` as a command-line tool, on frame 0 of the README's simulate
//! example (made by the built binary into a temporary directory, seeded):
//! the rows come brightest first and are numbered alike in the table, the
//! JSON and the region file; `--min-intensity` is the interface's minimum
//! intensity (the LoG threshold), giving the interface's candidates; every
//! centroid lies within its blob's radius of the peak; the region file's
//! circles sit at the table's centroids (1-based).

use smfcouple::core::acquire::{AcquireConfig, Acquisition};
use smfcouple::core::detect::LogParams;
use smfcouple::core::frame::Point;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn smf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn ok(o: Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Frame 0 of `simulate --scene single --seed 1 --dtype u16 --compress
/// --refs-on-at 40` in a fresh directory.
fn frame() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frames");
    let s = out.to_str().unwrap();
    ok(smf(&[
        "simulate",
        "--scene",
        "single",
        "--frames",
        "1",
        "--seed",
        "1",
        "--out",
        s,
        "--dtype",
        "u16",
        "--compress",
        "--refs-on-at",
        "40",
    ]));
    let f = out.join("frame_00000.fits");
    assert!(f.exists());
    (dir, f)
}

/// One row of the table.
#[derive(Debug)]
struct Row {
    k: usize,
    x: usize,
    y: usize,
    radius: f64,
    mean_adu: f64,
    log: f64,
    centroid: Point,
}

fn table(file: &Path, extra: &[&str]) -> Vec<Row> {
    let mut args = vec!["detect", file.to_str().unwrap()];
    args.extend(extra);
    let text = ok(smf(&args));
    let mut lines = text.lines();
    let head = lines.next().unwrap_or_default();
    assert!(head.contains("brightest first"), "{text}");
    let cols: Vec<&str> = lines
        .next()
        .unwrap_or_default()
        .split_whitespace()
        .collect();
    assert_eq!(
        cols,
        [
            "#",
            "x",
            "y",
            "sigma",
            "radius",
            "mean_ADU",
            "LoG",
            "centroid_x",
            "centroid_y"
        ],
        "{text}"
    );
    lines
        .take_while(|l| !l.starts_with("hot pixels:"))
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|w| w.parse().unwrap_or_else(|_| panic!("{l}")))
                .collect();
            assert_eq!(v.len(), 9, "{l}");
            Row {
                k: v[0] as usize,
                x: v[1] as usize,
                y: v[2] as usize,
                radius: v[4],
                mean_adu: v[5],
                log: v[6],
                centroid: Point::new(v[7], v[8]),
            }
        })
        .collect()
}

fn json(file: &Path, extra: &[&str]) -> Vec<serde_json::Value> {
    let mut args = vec!["detect", file.to_str().unwrap(), "--json"];
    args.extend(extra);
    let v: serde_json::Value = serde_json::from_str(&ok(smf(&args))).unwrap();
    v["blobs"].as_array().unwrap().clone()
}

fn f(b: &serde_json::Value, key: &str) -> f64 {
    b[key].as_f64().unwrap_or_else(|| panic!("{key} in {b}"))
}

#[test]
fn rows_come_brightest_first_and_the_json_in_the_same_order() {
    let (_dir, file) = frame();
    let rows = table(&file, &["--threshold", "30"]);
    assert!(rows.len() >= 10, "{rows:?}");
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r.k, k);
    }
    for w in rows.windows(2) {
        assert!(
            w[0].mean_adu >= w[1].mean_adu,
            "{:?} before {:?}",
            w[0],
            w[1]
        );
    }
    let blobs = json(&file, &["--threshold", "30"]);
    assert_eq!(blobs.len(), rows.len());
    for (r, b) in rows.iter().zip(&blobs) {
        assert_eq!(
            (b["x"].as_u64(), b["y"].as_u64()),
            (Some(r.x as u64), Some(r.y as u64))
        );
        assert!((f(b, "brightness") - r.mean_adu).abs() < 0.006, "{r:?} {b}");
        assert!((f(b, "response") - r.log).abs() < 0.006, "{r:?} {b}");
    }
}

#[test]
fn min_intensity_is_the_interfaces_log_threshold() {
    let (_dir, file) = frame();
    let low = json(&file, &["--threshold", "30"]);
    let by_name = json(&file, &["--min-intensity", "150"]);
    assert_eq!(by_name, json(&file, &["--threshold", "150"]));
    // A filter: fewer blobs, every one at least that LoG response.
    assert!(!by_name.is_empty() && by_name.len() < low.len());
    assert!(low.iter().any(|b| f(b, "response") < 150.0));
    for b in &by_name {
        assert!(f(b, "response") >= 150.0, "{b}");
    }
    // The interface at the same minimum intensity lists the same
    // candidates, in the same order, at the same positions.
    let frames = smfcouple::io::fits::read_frames(&file).unwrap();
    let mut acq = Acquisition::new(AcquireConfig {
        detect: LogParams {
            threshold: 150.0,
            ..LogParams::default()
        },
        ..AcquireConfig::default()
    })
    .unwrap();
    acq.frame(&frames[0]);
    let cands = &acq.snapshot().candidates;
    assert_eq!(cands.len(), by_name.len());
    for (c, b) in cands.iter().zip(&by_name) {
        assert_eq!((c.x as f64, c.y as f64), (f(b, "x"), f(b, "y")));
        assert!((c.brightness - f(b, "brightness")).abs() < 1e-9);
        assert!(
            c.centroid
                .dist(Point::new(f(b, "centroid_x"), f(b, "centroid_y")))
                < 1e-9
        );
    }
}

#[test]
fn every_centroid_lies_within_its_blob() {
    let (_dir, file) = frame();
    for threshold in ["30", "10"] {
        let blobs = json(&file, &["--threshold", threshold]);
        for b in &blobs {
            let peak = Point::new(f(b, "x"), f(b, "y"));
            let c = Point::new(f(b, "centroid_x"), f(b, "centroid_y"));
            assert!(
                c.dist(peak) <= f(b, "radius") + 1e-9,
                "threshold {threshold}: centroid {c:?} is {:.2} px from its peak, radius {:.2}",
                c.dist(peak),
                f(b, "radius")
            );
        }
    }
    // The blob whose centroid a wide aperture put at (126.9, 111.6), next
    // to the speckles around the star.
    let rows = table(&file, &["--threshold", "30"]);
    let r = rows
        .iter()
        .find(|r| (r.x, r.y) == (124, 106))
        .expect("the blob at (124, 106)");
    assert!((r.radius - 2.986).abs() < 1e-3, "{r:?}");
    assert!(
        r.centroid.dist(Point::new(124.0, 106.0)) <= r.radius,
        "{r:?}"
    );
}

#[test]
fn region_circles_sit_at_the_tables_centroids_one_based() {
    let (dir, file) = frame();
    let reg = dir.path().join("blobs.reg");
    let rows = table(
        &file,
        &["--threshold", "30", "--regions", reg.to_str().unwrap()],
    );
    let text = std::fs::read_to_string(&reg).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("# Region file format: DS9 version 4.1"));
    assert!(
        text.lines()
            .any(|l| l.starts_with('#') && l.contains("at the intensity centroid")),
        "{text}"
    );
    let circles: Vec<(f64, f64, f64, String)> = text
        .lines()
        .filter_map(|l| l.strip_prefix("circle("))
        .map(|l| {
            let (nums, rest) = l.split_once(')').unwrap();
            let v: Vec<f64> = nums.split(',').map(|n| n.parse().unwrap()).collect();
            let label = rest
                .split_once("text={")
                .and_then(|(_, t)| t.split_once('}'))
                .map(|(t, _)| t.to_string())
                .unwrap_or_default();
            (v[0], v[1], v[2], label)
        })
        .collect();
    assert_eq!(circles.len(), rows.len(), "{text}");
    assert_eq!(text.matches("point(").count(), 0, "{text}");
    // The table prints 3 decimals, the file too: equal to rounding.
    for (r, (x, y, radius, label)) in rows.iter().zip(&circles) {
        assert_eq!(label, &r.k.to_string());
        assert!((x - (r.centroid.x + 1.0)).abs() < 1.1e-3, "{r:?} vs {x}");
        assert!((y - (r.centroid.y + 1.0)).abs() < 1.1e-3, "{r:?} vs {y}");
        assert!((radius - r.radius).abs() < 1.1e-3, "{r:?} vs {radius}");
    }
}
