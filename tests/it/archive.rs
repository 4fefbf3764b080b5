//! Archives: files written by other software (astropy fixtures) read
//! pixel-exact and in DATE-OBS / FRAMENUM / name order, and every kind of
//! bad input reported per frame while the archive and the headless run go
//! on.

use smfcouple::commands::headless::{self, Args};
use smfcouple::io::archive::{Archive, ArchiveError};
use std::path::{Path, PathBuf};

const NX: usize = 32;
const NY: usize = 24;

fn fixtures(dir: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(dir)
}

fn open(path: &Path) -> Archive {
    Archive::open(path.to_str().unwrap()).unwrap()
}

/// Every frame's pixels against `f(x, y)`, exactly.
fn assert_pixels(a: &mut Archive, k: usize, f: impl Fn(f64, f64) -> f64) {
    let frame = a.read(k).unwrap();
    assert_eq!(frame.image.dim(), (NY, NX), "frame {k}");
    for ((y, x), &v) in frame.image.indexed_iter() {
        let want = f(x as f64, y as f64) as f32;
        assert_eq!(v, want, "frame {k} at x={x}, y={y}");
    }
}

fn names(a: &Archive) -> Vec<String> {
    a.entries()
        .iter()
        .map(|e| {
            let n = e.file.file_name().unwrap().to_string_lossy().to_string();
            format!("{n}:{}", e.frame)
        })
        .collect()
}

#[test]
fn ordered_by_date_obs_before_framenum() {
    let mut a = open(&fixtures("archive/dated"));
    assert_eq!(names(&a), ["c.fits:0", "a.fits:0", "b.fits:0"]);
    assert!(a.problems().is_empty());
    for s in 0..3 {
        assert_pixels(&mut a, s, |x, y| 1000.0 * s as f64 + 10.0 * x + 0.5 * y);
    }
    let f = a.read(1).unwrap();
    assert_eq!(f.meta.date_obs.as_deref(), Some("2024-03-05T01:02:01.500"));
    assert!(
        f.meta
            .source
            .unwrap()
            .to_string()
            .ends_with("a.fits[HDU 0]")
    );
}

#[test]
fn ordered_by_framenum_without_date_obs_int16_uint16_cube() {
    let mut a = open(&fixtures("archive/numbered"));
    assert_eq!(names(&a), ["2.fits:0", "1.fits:0", "0.fits:0", "0.fits:1"]);
    // int16 with BZERO 1000, BSCALE 0.5.
    assert_pixels(&mut a, 0, |x, y| 1000.0 + 10.0 * x + 0.5 * y);
    // uint16 across 32768.
    assert_pixels(&mut a, 1, |x, y| 30000.0 + 100.0 * x + y);
    // The cube's planes in order, FRAMENUM 2 and 3.
    assert_pixels(&mut a, 2, |x, y| 3000.0 + 10.0 * x + 0.5 * y);
    assert_pixels(&mut a, 3, |x, y| 4000.0 + 10.0 * x + 0.5 * y);
    assert_eq!(a.read(3).unwrap().meta.index, 3);
    // Back to an earlier file after the cube.
    assert_pixels(&mut a, 1, |x, y| 30000.0 + 100.0 * x + y);
}

#[test]
fn ordered_by_name_otherwise_and_globs() {
    let a = open(&fixtures("archive/named"));
    assert_eq!(names(&a), ["f1.fits:0", "f2.fits:0"]);
    // Classes and alternatives as a shell has them.
    let glob = fixtures("archive/dated").join("[ab]*.fits");
    assert_eq!(names(&open(&glob)), ["a.fits:0", "b.fits:0"]);
    let glob = fixtures("archive/dated").join("{c,b}.fits");
    assert_eq!(names(&open(&glob)), ["c.fits:0", "b.fits:0"]);
    let glob = fixtures("archive/dated").join("[x-z].fits");
    assert!(matches!(
        Archive::open(glob.to_str().unwrap()),
        Err(ArchiveError::NoMatch { .. })
    ));
    let glob = fixtures("archive/dated").join("?.fits");
    let a = open(&glob);
    assert_eq!(names(&a), ["c.fits:0", "a.fits:0", "b.fits:0"]);
}

/// The astropy fixtures of the FITS reader as one archive: good frames
/// (float32, int16 scaled, uint16, a cube, a multi-extension file, Rice)
/// read pixel-exact, every bad file reported by name.
#[test]
fn other_softwares_files_in_one_archive() {
    let mut a = open(&fixtures("fits").join("*.fits"));
    let pattern = |x: f64, y: f64| 1000.0 + 10.0 * x + 0.5 * y;
    let find = |a: &Archive, name: &str, frame: usize| {
        a.entries()
            .iter()
            .position(|e| e.file.ends_with(name) && e.frame == frame)
            .unwrap_or_else(|| panic!("{name}:{frame} not in the archive"))
    };
    let k = find(&a, "float32.fits", 0);
    assert_pixels(&mut a, k, pattern);
    let k = find(&a, "int16_scaled.fits", 0);
    assert_pixels(&mut a, k, pattern);
    let k = find(&a, "uint16.fits", 0);
    assert_pixels(&mut a, k, |x, y| 30000.0 + 100.0 * x + y);
    for p in 0..3 {
        let k = find(&a, "cube.fits", p);
        assert_pixels(&mut a, k, |x, y| {
            1000.0 * (p + 1) as f64 + 10.0 * x + 0.5 * y
        });
    }
    let k = find(&a, "mef.fits", 0);
    assert_pixels(&mut a, k, |x, y| 2000.0 + 10.0 * x + 0.5 * y);
    let k = find(&a, "mef.fits", 1);
    assert_pixels(&mut a, k, |x, y| 4000.0 + 10.0 * x + 0.5 * y);
    let k = find(&a, "rice.fits", 0);
    assert_pixels(&mut a, k, |x, y| 100.0 * x + y);

    // Left out when opening, each named.
    let problems = a.problems().join("\n");
    for bad in ["one_d.fits", "tiny.fits"] {
        assert!(problems.contains(bad), "{bad} missing from {problems}");
    }
    // Bad frames give their message when read; the rest still read.
    let mut bad_frames = Vec::new();
    for k in 0..a.len() {
        if let Err(e) = a.read(k) {
            bad_frames.push(e.to_string());
        }
    }
    let joined = bad_frames.join("\n");
    assert_eq!(bad_frames.len(), 2, "{joined}");
    // A few NaN pixels are repaired, and said so.
    let k = find(&a, "nan.fits", 0);
    let (_, note) = a.read_noted(k).unwrap();
    assert!(
        note.unwrap()
            .contains("nan.fits[HDU 0]: 3 blank (NaN or infinite) pixels repaired"),
    );
    assert!(joined.contains("bad_field.fits[HDU 1]: star field"));
    assert!(joined.contains("bad_refson.fits[HDU 0]: key REFSON"));
}

// ---- bad input: one case per test, the archive and headless go on ----

/// A directory with three good frames (the `dated` fixtures) and `bad`.
fn with_bad(bad: impl FnOnce(&Path)) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for n in ["a", "b", "c"] {
        std::fs::copy(
            fixtures("archive/dated").join(format!("{n}.fits")),
            dir.path().join(format!("{n}.fits")),
        )
        .unwrap();
    }
    bad(dir.path());
    dir
}

/// Opens and reads the archive whole, then runs headless over it; both
/// must have the three good frames and a message containing `want`.
fn goes_on(dir: &Path, want: &str) {
    let mut a = open(dir);
    let mut messages: Vec<String> = a.problems().to_vec();
    let mut good = 0;
    for k in 0..a.len() {
        match a.read(k) {
            Ok(_) => good += 1,
            Err(e) => messages.push(e.to_string()),
        }
    }
    assert_eq!(good, 3, "{messages:?}");
    assert_eq!(messages.len(), 1, "{messages:?}");
    assert!(
        messages[0].contains(want),
        "{:?} lacks {want:?}",
        messages[0]
    );

    let out = headless::execute(&Args {
        fits: Some(dir.to_str().unwrap().to_string()),
        ..Args::default()
    })
    .unwrap();
    assert_eq!(out.summary.summary.frames, 3);
    assert_eq!(out.summary.problems, messages);
    let json = serde_json::to_value(&out.summary).unwrap();
    assert!(json["problems"][0].as_str().unwrap().contains(want));
}

#[test]
fn truncated_file() {
    let dir = with_bad(|d| {
        let full = std::fs::read(d.join("a.fits")).unwrap();
        std::fs::write(d.join("d.fits"), &full[..2880 + 1000]).unwrap();
    });
    goes_on(dir.path(), "d.fits: truncated FITS file");
}

#[test]
fn truncated_cube_plane() {
    let dir = with_bad(|d| {
        let cube = std::fs::read(fixtures("fits/cube.fits")).unwrap();
        std::fs::write(d.join("e.fits"), &cube[..2880 + 2 * NX * NY * 4 + 100]).unwrap();
    });
    // The header promises three planes; the file ends in the third
    // (cfitsio reads whole 2880-byte blocks, so the second may fail too).
    let mut a = open(dir.path());
    assert_eq!(a.len(), 6);
    let first = a
        .entries()
        .iter()
        .position(|e| e.file.ends_with("e.fits"))
        .unwrap();
    assert!(a.read(first).is_ok());
    let errs: Vec<String> = (0..6)
        .filter_map(|k| a.read(k).err())
        .map(|e| e.to_string())
        .collect();
    assert!(!errs.is_empty() && errs.len() <= 2, "{errs:?}");
    for e in &errs {
        assert!(e.contains("e.fits: truncated FITS file"), "{errs:?}");
    }
    assert!(errs.last().unwrap().contains("plane 2"), "{errs:?}");
}

#[test]
fn non_fits_file() {
    let dir = with_bad(|d| {
        std::fs::write(d.join("notes.fits"), "observing notes\n".repeat(300)).unwrap();
        // Not named as FITS: not part of the archive at all.
        std::fs::write(d.join("telemetry.csv"), "frame,t\n").unwrap();
    });
    goes_on(
        dir.path(),
        "notes.fits: not a FITS file (it starts with \"observing notes.\"",
    );
}

#[test]
fn one_dimensional_image() {
    let dir = with_bad(|d| {
        std::fs::copy(fixtures("fits/one_d.fits"), d.join("one_d.fits")).unwrap();
    });
    goes_on(dir.path(), "one_d.fits[HDU 0]: a 1-D image");
}

#[test]
fn three_by_three_image() {
    let dir = with_bad(|d| {
        std::fs::copy(fixtures("fits/tiny.fits"), d.join("tiny.fits")).unwrap();
    });
    goes_on(
        dir.path(),
        "tiny.fits[HDU 0]: image of 3×3 pixels is too small",
    );
}

#[test]
fn mostly_blank_frame() {
    let dir = with_bad(|d| {
        let mut image = ndarray::Array2::from_elem((24, 32), 100.0f32);
        image.slice_mut(ndarray::s![.., 10..]).fill(f32::NAN);
        let frame = smfcouple::core::frame::Frame::from_image(9, image);
        smfcouple::io::fits::write_frame(d.join("nan.fits"), &frame, &Default::default()).unwrap();
    });
    goes_on(
        dir.path(),
        "nan.fits[HDU 0]: 528 of 768 pixels are NaN or infinite (blank), more than 50%",
    );
}

#[test]
fn a_few_nan_pixels_are_repaired() {
    let dir = with_bad(|d| {
        std::fs::copy(fixtures("fits/nan.fits"), d.join("nan.fits")).unwrap();
    });
    let mut a = open(dir.path());
    assert_eq!(a.len(), 4);
    let notes: Vec<String> = (0..4).filter_map(|k| a.read_noted(k).unwrap().1).collect();
    assert_eq!(notes.len(), 1);
    assert!(
        notes[0].ends_with(
            "nan.fits[HDU 0]: 3 blank (NaN or infinite) pixels repaired with the median of finite neighbours, the first at x=5, y=2 (0-based)"
        ),
        "{notes:?}"
    );
}

#[test]
fn unreadable_file() {
    let dir = with_bad(|d| {
        // A name that cannot be opened: a link to nothing (permissions do
        // not stop every user).
        std::os::unix::fs::symlink(d.join("gone.fits"), d.join("link.fits")).unwrap();
    });
    goes_on(dir.path(), "link.fits: no such file");
}

#[test]
fn empty_directory() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("README.md"), "nothing here").unwrap();
    let a = open(dir.path());
    assert_eq!(a.len(), 0);
    assert_eq!(a.problems().len(), 1);
    assert!(a.problems()[0].ends_with(": the directory holds no FITS file"));
    // A run over it is refused, naming the directory and why.
    let e = headless::execute(&Args {
        fits: Some(dir.path().to_str().unwrap().to_string()),
        ..Args::default()
    })
    .unwrap_err()
    .to_string();
    assert_eq!(
        e,
        format!(
            "{}: no FITS frame to run over ({})",
            dir.path().display(),
            a.problems()[0]
        )
    );
}

#[test]
fn missing_path_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nothing");
    let e = Archive::open(p.to_str().unwrap()).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!("{}: no such file or directory", p.display())
    );
}
