//! A seeded mutation fuzzer for the FITS reader and detection: frames of
//! every encoding the writer produces (f32, u16 with BZERO, Rice and GZIP
//! compressed, with star-field cubes, a plain cube) and the sample frames,
//! mutated (bit flips, truncation, header values set to 0, negative, huge,
//! NaN, a missing END, compression keys garbled), each read and detected in
//! process: no panic, no signal, bounded memory.
//!
//! The cases run in child processes (this test binary, re-run on one
//! batch), so a signal inside cfitsio is reported with the case that
//! raised it. Time is not asserted (it depends on the machine): the
//! slowest case is printed; the work is bounded by the reader's pixel
//! limit, and the growth of the peak RSS is asserted.
//!
//! `FUZZ_CASES=100000 cargo test --test fits_fuzz -- --nocapture` (or
//! `scripts/fuzz-fits`) runs longer; `FUZZ_SEED` changes the seed.

use ndarray::Array2;
use num_complex::Complex32;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smfcouple::core::detect::{HotPixelParams, HotPixels, LogParams, detect};
use smfcouple::core::frame::{Frame, Point, StarField};
use smfcouple::io::fits::{FitsReader, PixelType, ReadOptions, WriteOptions, write_frame};
use std::panic::AssertUnwindSafe;
use std::path::Path;
use std::time::Instant;

const DEFAULT_CASES: usize = 2000;
const BATCH: usize = 500;
/// Pixels a mutated frame may have: 4 Mpixel, 16 MB as f32.
const MAX_PIXELS: usize = 1 << 22;
const MAX_RSS_GROWTH_KB: u64 = 200 * 1024;

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The files mutated: the writer's every encoding and two sample frames.
fn corpus() -> Vec<(String, Vec<u8>)> {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (nx, ny) = (48, 40);
    let image = Array2::from_shape_fn((ny, nx), |(y, x)| {
        let d2 = (x as f32 - 20.0).powi(2) + (y as f32 - 17.0).powi(2);
        900.0 + 5000.0 * (-d2 / 8.0).exp() + rng.random::<f32>() * 30.0
    });
    let field = Array2::from_shape_fn((10, 12), |(y, x)| Complex32::new(x as f32, y as f32));
    let with_field = Frame {
        fields: vec![StarField {
            name: "star".into(),
            flux: 1.0e4,
            position: Point::new(20.0, 17.0),
            origin: (14, 12),
            field,
            offset: Point::default(),
        }],
        ..Frame::from_image(4, image.clone())
    };
    let mut out = Vec::new();
    for (name, dtype, compress, frame) in [
        (
            "f32",
            PixelType::F32,
            false,
            &Frame::from_image(1, image.clone()),
        ),
        (
            "u16",
            PixelType::U16,
            false,
            &Frame::from_image(2, image.clone()),
        ),
        (
            "rice",
            PixelType::U16,
            true,
            &Frame::from_image(3, image.clone()),
        ),
        (
            "gzip",
            PixelType::F32,
            true,
            &Frame::from_image(3, image.clone()),
        ),
        ("f32_fields", PixelType::F32, false, &with_field),
        ("rice_fields", PixelType::U16, true, &with_field),
    ] {
        let path = dir.path().join(format!("{name}.fits"));
        let opts = WriteOptions {
            dtype,
            compress,
            ..WriteOptions::default()
        };
        write_frame(&path, frame, &opts).unwrap();
        out.push((name.to_string(), std::fs::read(&path).unwrap()));
    }
    out.push(("cube".into(), cube(24, 20, 3)));
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames");
    for s in ["single/frame_00000.fits", "binary/frame_00050.fits"] {
        out.push((s.into(), std::fs::read(root.join(s)).unwrap()));
    }
    out
}

/// A plain float32 cube written by hand (the writer makes 2-D frames).
fn cube(nx: usize, ny: usize, planes: usize) -> Vec<u8> {
    let mut h = String::new();
    for c in [
        "SIMPLE  =                    T".to_string(),
        "BITPIX  =                  -32".into(),
        "NAXIS   =                    3".into(),
        format!("NAXIS1  = {nx:>20}"),
        format!("NAXIS2  = {ny:>20}"),
        format!("NAXIS3  = {planes:>20}"),
        "EXPTIME =                 0.05".into(),
        "END".into(),
    ] {
        h.push_str(&format!("{c:<80}"));
    }
    let mut b = h.into_bytes();
    b.resize(2880, b' ');
    for k in 0..nx * ny * planes {
        b.extend_from_slice(&(100.0 + (k % 97) as f32).to_be_bytes());
    }
    b.resize(b.len().div_ceil(2880) * 2880, 0);
    b
}

/// Offsets of the value cards (`KEY     = ...`) in the headers, walking the
/// file's HDUs loosely (by END cards and block boundaries).
fn value_cards(b: &[u8]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut i = 0;
    while i + 80 <= b.len() {
        if &b[i + 8..i + 10] == b"= " && b[i].is_ascii_uppercase() {
            out.push(i);
        }
        i += 80;
    }
    out
}

const VALUES: &[&str] = &[
    "0",
    "-1",
    "1",
    "-32",
    "7",
    "65536",
    "2147483647",
    "2147483648",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "99999999999999999999",
    "1.0E300",
    "-1.0E39",
    "1.0E-300",
    "NAN",
    "INF",
    "2.5",
    "T",
    "F",
    "'garbage '",
    "'RICE_1  '",
    "'GZIP_1  '",
    "'HCOMPRESS_1'",
    "'PLIO_1  '",
    "'NOCOMPRESS'",
    "''",
    "",
];

fn set_value(b: &mut [u8], at: usize, v: &str) {
    let key = String::from_utf8_lossy(&b[at..at + 8]).to_string();
    let card = format!("{:<80}", format!("{key}= {v:>20}"));
    b[at..at + 80].copy_from_slice(&card.as_bytes()[..80]);
}

/// One mutated file: which mutation, applied to which corpus file.
fn mutate(rng: &mut ChaCha8Rng, src: &[u8]) -> (Vec<u8>, String) {
    let mut b = src.to_vec();
    let cards = value_cards(&b);
    let header_end = cards.last().map_or(2880, |&c| c + 80);
    match rng.random_range(0..9u32) {
        0 => {
            let n = rng.random_range(1..=8);
            for _ in 0..n {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
            (b, format!("{n} bit flips"))
        }
        1 => {
            let n = rng.random_range(1..=4);
            for _ in 0..n {
                let i = rng.random_range(0..header_end.min(b.len()));
                b[i] ^= 1 << rng.random_range(0..8);
            }
            (b, format!("{n} bit flips in the headers"))
        }
        2 => {
            let len = rng.random_range(0..b.len());
            b.truncate(len);
            (b, format!("truncated to {len} bytes"))
        }
        3 | 4 => {
            let at = cards[rng.random_range(0..cards.len())];
            let v = VALUES[rng.random_range(0..VALUES.len())];
            let key = String::from_utf8_lossy(&b[at..at + 8])
                .trim_end()
                .to_string();
            set_value(&mut b, at, v);
            (b, format!("{key} = {v}"))
        }
        5 => {
            // A compression or tile-table key garbled.
            let z: Vec<usize> = cards
                .iter()
                .copied()
                .filter(|&c| {
                    let k = &b[c..c + 8];
                    k[0] == b'Z'
                        || k.starts_with(b"NAXIS")
                        || k.starts_with(b"TFORM")
                        || k.starts_with(b"TTYPE")
                        || k.starts_with(b"TFIELDS")
                        || k.starts_with(b"PCOUNT")
                        || k.starts_with(b"THEAP")
                })
                .collect();
            let at = z[rng.random_range(0..z.len())];
            let key = String::from_utf8_lossy(&b[at..at + 8])
                .trim_end()
                .to_string();
            let v = VALUES[rng.random_range(0..VALUES.len())];
            set_value(&mut b, at, v);
            (b, format!("{key} = {v}"))
        }
        6 => {
            // A missing END.
            let ends: Vec<usize> = (0..b.len() / 80)
                .map(|i| i * 80)
                .filter(|&i| &b[i..i + 4] == b"END ")
                .collect();
            if let Some(&at) = ends.get(rng.random_range(0..ends.len().max(1))) {
                b[at..at + 3].copy_from_slice(b"   ");
            }
            (b, "an END removed".into())
        }
        7 => {
            // Bytes after the first header (data, tile table, heap) randomised.
            let n = rng.random_range(1..=16);
            for _ in 0..n {
                let i = rng.random_range(2880.min(b.len() - 1)..b.len());
                b[i] = rng.random();
            }
            (b, format!("{n} data bytes randomised"))
        }
        _ => {
            // A card copied over another (duplicate keys).
            let from = cards[rng.random_range(0..cards.len())];
            let to = cards[rng.random_range(0..cards.len())];
            let card = b[from..from + 80].to_vec();
            b[to..to + 80].copy_from_slice(&card);
            (b, "a card duplicated".into())
        }
    }
}

/// Peak and current resident set (kB) of this process.
fn rss() -> (u64, u64) {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let get = |k: &str| {
        s.lines()
            .find(|l| l.starts_with(k))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    };
    (get("VmHWM:"), get("VmRSS:"))
}

/// Reads every frame and detects on it; returns the pixels read.
fn run_case(path: &Path, opts: &ReadOptions) -> usize {
    let Ok(mut r) = FitsReader::open_with(path, opts) else {
        return 0;
    };
    let mut pixels = 0;
    let params = LogParams::default();
    let mut hot = HotPixels::new(HotPixelParams::default()).unwrap();
    for k in 0..r.len().min(4) {
        let _ = r.file();
        if let Ok((f, _)) = r.read_frame_noted(k) {
            assert!(f.image.len() <= opts.max_pixels);
            pixels += f.image.len();
            let _ = detect(&f.image, &params, Some(&mut hot));
        }
    }
    pixels
}

/// The child's side: runs cases `FUZZ_FROM..FUZZ_TO`, printing each case
/// before it runs (so a signal can be traced) and a summary line.
#[test]
fn fuzz_batch() {
    let (Ok(from), Ok(to)) = (std::env::var("FUZZ_FROM"), std::env::var("FUZZ_TO")) else {
        return; // only in a child
    };
    let (from, to): (usize, usize) = (from.parse().unwrap(), to.parse().unwrap());
    let seed = env_usize("FUZZ_SEED", 1) as u64;
    let corpus = corpus();
    let dir = tempfile::tempdir().unwrap();
    let opts = ReadOptions {
        max_pixels: MAX_PIXELS,
        ..ReadOptions::default()
    };
    let path = dir.path().join("case.fits");
    let (hwm0, _) = rss();
    let (mut slowest, mut slow_case) = (0f64, String::new());
    let mut panics = Vec::new();
    for case in from..to {
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(case as u64));
        let (name, src) = &corpus[rng.next_u32() as usize % corpus.len()];
        let (bytes, what) = mutate(&mut rng, src);
        let label = format!("case {case} (seed {seed}): {name}: {what}");
        eprintln!("{label}");
        std::fs::write(&path, &bytes).unwrap();
        let t = Instant::now();
        let got = std::panic::catch_unwind(AssertUnwindSafe(|| run_case(&path, &opts)));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if ms > slowest {
            (slowest, slow_case) = (ms, label.clone());
        }
        if got.is_err() {
            panics.push(label);
        }
    }
    let (hwm1, _) = rss();
    println!(
        "SUMMARY slowest_ms={slowest:.2} rss_growth_kb={} panics={} slowest_case={slow_case}",
        hwm1.saturating_sub(hwm0),
        panics.len()
    );
    for p in &panics {
        println!("PANIC {p}");
    }
}

#[test]
fn mutated_files_neither_crash_nor_exhaust_the_reader() {
    let cases = env_usize("FUZZ_CASES", DEFAULT_CASES);
    let exe = std::env::current_exe().unwrap();
    let mut slowest = (0f64, String::new());
    let mut growth = 0u64;
    let mut failures = Vec::new();
    let mut from = 0;
    while from < cases {
        let to = (from + BATCH).min(cases);
        let out = std::process::Command::new(&exe)
            .args([
                "--exact",
                "fits_fuzz::fuzz_batch",
                "--nocapture",
                "--test-threads",
                "1",
            ])
            .env("FUZZ_FROM", from.to_string())
            .env("FUZZ_TO", to.to_string())
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        if !out.status.success() {
            let last = stderr
                .lines()
                .rev()
                .find(|l| l.starts_with("case "))
                .unwrap_or("?");
            failures.push(format!(
                "batch {from}..{to} died ({}) at {last}",
                out.status
            ));
        }
        // libtest may print "test fuzz_batch ... " before the first line.
        let mut summaries = 0;
        for l in stdout.lines() {
            if let Some((_, p)) = l.split_once("PANIC ") {
                failures.push(format!("panic in {p}"));
            }
            if let Some((_, s)) = l.split_once("SUMMARY ") {
                summaries += 1;
                let field = |k: &str| {
                    s.split_whitespace()
                        .find_map(|w| w.strip_prefix(k))
                        .unwrap_or("0")
                        .to_string()
                };
                let ms: f64 = field("slowest_ms=").parse().unwrap_or(0.0);
                let kb: u64 = field("rss_growth_kb=").parse().unwrap_or(0);
                growth = growth.max(kb);
                if ms > slowest.0 {
                    let case = s.split("slowest_case=").nth(1).unwrap_or("").to_string();
                    slowest = (ms, case);
                }
            }
        }
        if out.status.success() && summaries != 1 {
            failures.push(format!("batch {from}..{to} printed no summary"));
        }
        from = to;
    }
    println!(
        "{cases} cases: slowest {:.1} ms ({}), peak RSS growth {} kB in a batch of {BATCH}",
        slowest.0, slowest.1, growth
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert!(growth <= MAX_RSS_GROWTH_KB, "peak RSS grew by {growth} kB");
}
