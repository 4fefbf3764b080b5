//! FITS frames in and out: exact round trips of simulated frames (f32 and
//! u16, compressed or not), files written by astropy read pixel-exact with
//! x = column, and every kind of bad input reported with the file named.

use ndarray::Array2;
use num_complex::Complex32;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smfcouple::core::frame::{Frame, FrameMeta, Point, StarField};
use smfcouple::io::fits::{
    FitsError, FitsReader, HeaderKey, KeyValue, PixelType, WriteOptions, read_frame_keys,
    read_frames, write_frame,
};
use std::path::{Path, PathBuf};

const NX: usize = 32;
const NY: usize = 24;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/fits")
        .join(name)
}

fn field(rng: &mut ChaCha8Rng, ny: usize, nx: usize) -> Array2<Complex32> {
    Array2::from_shape_fn((ny, nx), |_| {
        Complex32::new(rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5)
    })
}

/// A 40×30 frame with noisy float pixels, full metadata and two fields of
/// different shapes.
fn sample_frame(integer_pixels: bool) -> Frame {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (nx, ny) = (40, 30);
    let image = Array2::from_shape_fn((ny, nx), |(y, x)| {
        if integer_pixels {
            // Spans the whole u16 range, including both ends and 32768.
            match (x, y) {
                (0, 0) => 0.0,
                (1, 0) => 65535.0,
                (2, 0) => 32767.0,
                (3, 0) => 32768.0,
                _ => (rng.random::<u32>() % 65536) as f32,
            }
        } else {
            // Arbitrary mantissas: any rounding on the way would show.
            (rng.random::<f32>() - 0.2) * 3.0e4 + x as f32 * 0.1
        }
    });
    let mut f1 = field(&mut rng, 10, 12);
    f1[[0, 0]] = Complex32::new(1.0e-30, -3.5e12);
    let f2 = field(&mut rng, 11, 9);
    Frame {
        meta: FrameMeta {
            index: 17,
            t: 0.85,
            exptime: 0.05,
            date_obs: Some("2026-12-13T21:00:00.850".into()),
            refs_on: Some(true),
            fiber: Some(Point::new(120.4, 98.7)),
            seed: Some(u64::MAX - 5),
            source: None,
            ..FrameMeta::default()
        },
        image,
        fields: vec![
            StarField {
                name: "star".into(),
                flux: 123456.789,
                position: Point::new(100.37, 87.91),
                origin: (94, 81),
                field: f1,
                offset: Point::default(),
            },
            StarField {
                name: "companion's".into(),
                flux: 0.1,
                position: Point::new(75.5, 110.125),
                origin: (71, 105),
                field: f2,
                offset: Point::default(),
            },
        ],
    }
}

fn scene_keys() -> Vec<HeaderKey> {
    vec![
        HeaderKey::new("DR0", 11.0, "D/r0"),
        HeaderKey::new("LAMBDAD", 6.3, "lambda/D in pixels"),
        HeaderKey::new("THIRD", 1.0 / 3.0, "needs 16 digits"),
        HeaderKey::new("TINY", 1.25e-300, "tiny"),
        HeaderKey::new("NACT", 12i64, "actuators across"),
        HeaderKey::new("NEG", -9_000_000_000i64, "beyond 32 bits"),
        HeaderKey::new("AO", true, "AO on"),
        HeaderKey::new("SCENE", "binary", "scene name"),
        HeaderKey::new("QUOTE", "it's", "a quote"),
    ]
}

fn round_trip(dtype: PixelType, compress: bool) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame.fits");
    let frame = sample_frame(dtype == PixelType::U16);
    let opts = WriteOptions {
        dtype,
        compress,
        extra_keys: scene_keys(),
    };
    write_frame(&path, &frame, &opts).unwrap();
    // Overwrites an existing file.
    write_frame(&path, &frame, &opts).unwrap();

    let back = read_frames(&path).unwrap();
    assert_eq!(back.len(), 1);
    let mut got = back[0].clone();
    let hdu = if compress { 1 } else { 0 };
    assert_eq!(
        got.meta.source.take().map(|s| s.to_string()),
        Some(format!("{}[HDU {hdu}]", path.display()))
    );
    // Bit-exact: pixels, fields, every key.
    assert_eq!(got, frame);
    for (a, b) in got.image.iter().zip(frame.image.iter()) {
        assert_eq!(a.to_bits(), b.to_bits());
    }
    assert_eq!(read_frame_keys(&path).unwrap(), scene_keys());

    let bytes = std::fs::read(&path).unwrap();
    let text = String::from_utf8_lossy(&bytes);
    if compress {
        let algo = if dtype == PixelType::U16 {
            "'RICE_1"
        } else {
            "'GZIP_2"
        };
        assert!(text.contains(algo), "expected {algo} in the header");
    } else {
        assert!(!text.contains("ZCMPTYPE"));
    }
    let bitpix = if dtype == PixelType::U16 { 16 } else { -32 };
    let card = if compress {
        format!("ZBITPIX = {bitpix:>20}")
    } else {
        format!("BITPIX  = {bitpix:>20}")
    };
    assert!(text.contains(&card), "expected {card}");
}

#[test]
fn f32_round_trip_is_exact() {
    round_trip(PixelType::F32, false);
}

#[test]
fn f32_round_trip_is_exact_compressed() {
    round_trip(PixelType::F32, true);
}

#[test]
fn u16_round_trip_is_exact() {
    round_trip(PixelType::U16, false);
}

#[test]
fn u16_round_trip_is_exact_compressed() {
    round_trip(PixelType::U16, true);
}

#[test]
fn header_cards_are_fits_style() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame.fits");
    write_frame(
        &path,
        &sample_frame(false),
        &WriteOptions {
            extra_keys: scene_keys(),
            ..WriteOptions::default()
        },
    )
    .unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let cards: Vec<String> = bytes[..2880]
        .chunks(80)
        .map(|c| String::from_utf8_lossy(c).trim_end().to_string())
        .collect();
    let has = |prefix: &str| {
        let found = cards.iter().any(|c| c.starts_with(prefix));
        if !found {
            eprintln!("{}", cards.join("\n"));
        }
        found
    };
    // 1-based fiber position, shortest exact reals, logical, unsigned seed.
    assert!(has(
        "FIBERX  =                121.4 / science fiber x, 1-based"
    ));
    assert!(has("FIBERY  =                 99.7 /"));
    assert!(has("EXPTIME =                 0.05 /"));
    assert!(has("REFSON  =                    T /"));
    assert!(has("SEED    = 18446744073709551610 /"));
    assert!(has("FRAMENUM=                   17 /"));
    assert!(has("DATE-OBS= '2026-12-13T21:00:00.850'"));
    assert!(has("DR0     =                  11. / D/r0"));
    assert!(has("THIRD   =   0.3333333333333333 /"));
    assert!(has("QUOTE   = 'it''s   '"));
}

#[test]
fn u16_pixels_are_rounded_and_clipped() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("u16.fits");
    let values = [-3.7f32, 70000.0, 12.5, 12.49, f32::NAN, 65535.4, 0.5];
    let expect = [0.0f32, 65535.0, 13.0, 12.0, 0.0, 65535.0, 1.0];
    let mut image = Array2::<f32>::zeros((8, 8));
    for (i, v) in values.iter().enumerate() {
        image[[1, i]] = *v;
    }
    let frame = Frame::from_image(0, image);
    let opts = WriteOptions {
        dtype: PixelType::U16,
        ..WriteOptions::default()
    };
    write_frame(&path, &frame, &opts).unwrap();
    let got = &read_frames(&path).unwrap()[0];
    for (i, e) in expect.iter().enumerate() {
        assert_eq!(got.image[[1, i]], *e, "pixel x={i}");
    }
}

#[test]
fn sub_pixel_positions_survive_the_one_based_shift() {
    // x + 1 − 1 is exact except for the last bits of values just below a
    // power of two: within 1e-13 px everywhere on a frame.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pos.fits");
    for p in [
        Point::new(0.1, 0.7),
        Point::new(255.9, 127.3),
        Point::new(1.0 / 3.0, 2.0 / 3.0),
    ] {
        let mut frame = Frame::from_image(0, Array2::zeros((8, 8)));
        frame.meta.fiber = Some(p);
        write_frame(&path, &frame, &WriteOptions::default()).unwrap();
        let got = read_frames(&path).unwrap()[0].meta.fiber.unwrap();
        assert!((got.x - p.x).abs() < 1e-13 && (got.y - p.y).abs() < 1e-13);
    }
}

#[test]
fn bad_output_is_refused_before_writing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.fits");
    let frame = Frame::from_image(0, Array2::zeros((8, 8)));
    let try_key = |k: HeaderKey| {
        let opts = WriteOptions {
            extra_keys: vec![k],
            ..WriteOptions::default()
        };
        write_frame(&path, &frame, &opts).unwrap_err().to_string()
    };
    let msg = try_key(HeaderKey::new("TOOLONGKEY", 1.0, ""));
    assert!(
        msg.contains("bad.fits") && msg.contains("TOOLONGKEY"),
        "{msg}"
    );
    let msg = try_key(HeaderKey::new("NAXIS1", 1i64, ""));
    assert!(msg.contains("reserved"), "{msg}");
    let msg = try_key(HeaderKey::new("REFSON", true, ""));
    assert!(msg.contains("reserved"), "{msg}");
    let msg = try_key(HeaderKey::new("X", f64::NAN, ""));
    assert!(msg.contains("not finite"), "{msg}");
    let msg = try_key(HeaderKey::new("S", "é", ""));
    assert!(msg.contains("ASCII"), "{msg}");
    assert!(!path.exists());
}

// ---- files written by astropy (tests/fixtures/fits/make_fixtures.py) ----

fn read_one(name: &str) -> Frame {
    let frames = read_frames(fixture(name)).unwrap();
    assert_eq!(frames.len(), 1, "{name}");
    frames.into_iter().next().unwrap()
}

fn assert_pattern(frame: &Frame, name: &str, f: impl Fn(usize, usize) -> f64) {
    assert_eq!(frame.image.dim(), (NY, NX), "{name}: [[y, x]] shape");
    assert_eq!((frame.nx(), frame.ny()), (NX, NY));
    for y in 0..NY {
        for x in 0..NX {
            assert_eq!(
                frame.image[[y, x]],
                f(x, y) as f32,
                "{name} at x={x}, y={y}"
            );
        }
    }
}

fn pattern(x: usize, y: usize) -> f64 {
    1000.0 + 10.0 * x as f64 + 0.5 * y as f64
}

#[test]
fn astropy_float32_with_frame_keys() {
    let f = read_one("float32.fits");
    assert_pattern(&f, "float32", pattern);
    assert_eq!(f.meta.date_obs.as_deref(), Some("2024-03-05T01:02:03.250"));
    assert_eq!(f.meta.exptime, 0.05);
    assert_eq!(f.meta.index, 7);
    assert_eq!(f.meta.refs_on, Some(false));
    // FIBERX/FIBERY are 1-based in the file.
    assert_eq!(f.meta.fiber, Some(Point::new(100.5, 87.25)));
    assert_eq!(f.meta.seed, Some(42));
    let source = f.meta.source.unwrap().to_string();
    assert!(source.ends_with("float32.fits[HDU 0]"), "{source}");
    assert!(f.fields.is_empty());
    let keys = read_frame_keys(fixture("float32.fits")).unwrap();
    assert_eq!(
        keys,
        vec![HeaderKey::new(
            "OBSERVER",
            KeyValue::Str("fixture".into()),
            ""
        )]
    );
}

#[test]
fn astropy_other_bitpix() {
    assert_pattern(&read_one("float64.fits"), "float64", |x, y| {
        pattern(x, y) + 0.25
    });
    assert_pattern(&read_one("int16_scaled.fits"), "int16", pattern);
    assert_pattern(&read_one("uint16.fits"), "uint16", |x, y| {
        30000.0 + 100.0 * x as f64 + y as f64
    });
    assert_pattern(&read_one("uint8.fits"), "uint8", |x, y| {
        x as f64 + 5.0 * y as f64
    });
    assert_pattern(&read_one("int32.fits"), "int32", |x, y| {
        -50000.0 + 1000.0 * x as f64 + y as f64
    });
}

#[test]
fn degenerate_trailing_axes_are_a_2d_frame() {
    assert_pattern(&read_one("four_d.fits"), "four_d", pattern);
}

#[test]
fn astropy_compressed() {
    let f = read_one("rice.fits");
    assert_pattern(&f, "rice", |x, y| 100.0 * x as f64 + y as f64);
    assert!(
        f.meta
            .source
            .unwrap()
            .to_string()
            .ends_with("rice.fits[HDU 1]")
    );
    assert_pattern(&read_one("gzip_float.fits"), "gzip", pattern);
}

#[test]
fn astropy_cube_gives_one_frame_per_plane() {
    let frames = read_frames(fixture("cube.fits")).unwrap();
    assert_eq!(frames.len(), 3);
    for (k, f) in frames.iter().enumerate() {
        assert_pattern(f, "cube", |x, y| {
            1000.0 * (k + 1) as f64 + pattern(x, y) - 1000.0
        });
        assert_eq!(f.meta.index, 10 + k as u64);
        assert_eq!(f.meta.t, k as f64 * 0.05);
        let source = f.meta.source.clone().unwrap().to_string();
        assert!(
            source.ends_with(&format!("cube.fits plane {k}")),
            "{source}"
        );
    }
    // Stepping through a reader gives the same frames.
    let mut reader = FitsReader::open(fixture("cube.fits")).unwrap();
    assert_eq!(reader.len(), 3);
    assert_eq!(reader.read_frame(2).unwrap(), frames[2]);
    let msg = reader.read_frame(3).unwrap_err().to_string();
    assert!(
        msg.contains("cube.fits") && msg.contains("frame 3"),
        "{msg}"
    );
}

#[test]
fn astropy_multi_extension_skips_tables() {
    let frames = read_frames(fixture("mef.fits")).unwrap();
    assert_eq!(frames.len(), 2);
    assert_pattern(&frames[0], "mef 1", |x, y| pattern(x, y) + 1000.0);
    assert_pattern(&frames[1], "mef 3", |x, y| pattern(x, y) + 3000.0);
    assert_eq!(frames[0].meta.refs_on, Some(false));
    assert_eq!(frames[1].meta.refs_on, Some(true));
    assert_eq!((frames[0].meta.index, frames[1].meta.index), (0, 1));
    assert!(
        frames[1]
            .meta
            .source
            .as_ref()
            .unwrap()
            .to_string()
            .ends_with("mef.fits[HDU 3]")
    );
    // HDU 3 inherits the primary's DATE-OBS and EXPTIME; HDU 1 does not.
    assert_eq!(frames[0].meta.date_obs, None);
    assert_eq!((frames[0].meta.exptime, frames[0].meta.t), (0.0, 0.0));
    assert_eq!(
        frames[1].meta.date_obs.as_deref(),
        Some("2024-03-05T01:02:03.000")
    );
    assert_eq!((frames[1].meta.exptime, frames[1].meta.t), (0.1, 0.1));
}

// ---- bad input: a clear error naming the file ----

fn err_of(path: &Path) -> (FitsError, String) {
    let e = read_frames(path).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains(&path.display().to_string()),
        "message does not name the file: {msg}"
    );
    (e, msg)
}

#[test]
fn missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let (e, msg) = err_of(&dir.path().join("nope.fits"));
    assert!(matches!(e, FitsError::Missing { .. }));
    assert!(msg.ends_with("nope.fits: no such file"), "{msg}");
}

#[test]
fn not_a_fits_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notes.fits");
    std::fs::write(
        &path,
        "these are observing notes, not an image\n".repeat(100),
    )
    .unwrap();
    let (e, msg) = err_of(&path);
    assert!(matches!(e, FitsError::NotFits { .. }));
    assert!(msg.contains("not a FITS file"), "{msg}");
    assert!(msg.contains("these are observ"), "{msg}");

    std::fs::write(&path, "").unwrap();
    let (_, msg) = err_of(&path);
    assert!(msg.contains("not a FITS file (the file is empty)"), "{msg}");

    let (_, msg) = err_of(dir.path());
    assert!(msg.contains("not a FITS file (it is a directory)"), "{msg}");
}

#[test]
fn truncated_files() {
    let dir = tempfile::tempdir().unwrap();
    let full = std::fs::read(fixture("float32.fits")).unwrap();
    // Cut inside the data, inside the first header block, and a cube
    // cut in its last plane.
    for (name, bytes) in [
        ("data.fits", &full[..2880 + 1000]),
        ("header.fits", &full[..1500]),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let (e, msg) = err_of(&path);
        assert!(matches!(e, FitsError::Truncated { .. }), "{name}: {msg}");
        assert!(msg.contains("truncated FITS file"), "{msg}");
    }
    let cube = std::fs::read(fixture("cube.fits")).unwrap();
    let path = dir.path().join("cube_cut.fits");
    std::fs::write(&path, &cube[..2880 + 2 * NX * NY * 4 + 100]).unwrap();
    let (e, msg) = err_of(&path);
    assert!(matches!(e, FitsError::Truncated { .. }), "{msg}");
}

#[test]
fn one_dimensional_image() {
    let (e, msg) = err_of(&fixture("one_d.fits"));
    assert!(matches!(e, FitsError::BadDimensions { naxis: 1, .. }));
    assert!(msg.contains("one_d.fits[HDU 0]: a 1-D image"), "{msg}");
    assert!(msg.contains("needs a 2-D image or a 3-D cube"), "{msg}");
}

#[test]
fn image_too_small() {
    let (e, msg) = err_of(&fixture("tiny.fits"));
    assert!(matches!(e, FitsError::TooSmall { nx: 3, ny: 3, .. }));
    assert!(
        msg.contains(
            "tiny.fits[HDU 0]: image of 3×3 pixels is too small for a frame (at least 8×8)"
        ),
        "{msg}"
    );
}

#[test]
fn nan_pixels() {
    // Three blank pixels of 768 (NaN at (5, 2) and (10, 20), +Inf at the
    // corner (31, 23)) are repaired with their finite neighbours' median.
    let path = fixture("nan.fits");
    let mut r = FitsReader::open(&path).unwrap();
    let (f, note) = r.read_frame_noted(0).unwrap();
    assert_eq!(
        note.unwrap(),
        format!(
            "{}[HDU 0]: 3 blank (NaN or infinite) pixels repaired with the median of finite neighbours, the first at x=5, y=2 (0-based)",
            path.display()
        )
    );
    // On the plane 1000 + 10x + 0.5y the median of 8 neighbours is the
    // centre's value; the corner's 3 neighbours give that of (30, 23).
    assert_eq!(f.image[[2, 5]], pattern(5, 2) as f32);
    assert_eq!(f.image[[20, 10]], pattern(10, 20) as f32);
    assert_eq!(f.image[[23, 31]], pattern(30, 23) as f32);
    assert_eq!(f.image[[2, 6]], pattern(6, 2) as f32);
    // Mostly blank frames are refused: tests/fits_validate.rs.
}

#[test]
fn bad_key_value() {
    let (e, msg) = err_of(&fixture("bad_refson.fits"));
    assert!(matches!(e, FitsError::BadKey { .. }));
    assert!(
        msg.contains(
            "bad_refson.fits[HDU 0]: key REFSON = 'yes': expected a logical value, T or F"
        ),
        "{msg}"
    );
}

#[test]
fn header_only_file_has_no_image() {
    let dir = tempfile::tempdir().unwrap();
    // A primary header with NAXIS = 0 and nothing after it.
    let mut block = String::new();
    for card in [
        "SIMPLE  =                    T",
        "BITPIX  =                    8",
        "NAXIS   =                    0",
        "END",
    ] {
        block.push_str(&format!("{card:<80}"));
    }
    let mut bytes = block.into_bytes();
    bytes.resize(2880, b' ');
    let path = dir.path().join("empty.fits");
    std::fs::write(&path, bytes).unwrap();
    let (e, msg) = err_of(&path);
    assert!(matches!(e, FitsError::NoImage { hdus: 1, .. }), "{msg}");
    assert!(msg.contains("no image data"), "{msg}");
}

#[test]
fn malformed_star_field() {
    let (e, msg) = err_of(&fixture("bad_field.fits"));
    assert!(matches!(e, FitsError::BadField { hdu: 1, .. }), "{msg}");
    assert!(
        msg.contains("bad_field.fits[HDU 1]: star field \"STAR\": expected a 2 × ny × nx cube"),
        "{msg}"
    );
}

#[test]
fn gzipped_file_reads_like_the_original() {
    let f = read_one("float32.fits.gz");
    assert_pattern(&f, "float32.fits.gz", pattern);
    assert_eq!(f.meta.index, 7);
}

#[test]
fn corrupt_size_is_refused_without_allocating() {
    // A header claiming 100000 × 100000 pixels in a file of two blocks.
    let dir = tempfile::tempdir().unwrap();
    let mut block = String::new();
    for card in [
        "SIMPLE  =                    T",
        "BITPIX  =                  -32",
        "NAXIS   =                    2",
        "NAXIS1  =               100000",
        "NAXIS2  =               100000",
        "END",
    ] {
        block.push_str(&format!("{card:<80}"));
    }
    let mut bytes = block.into_bytes();
    bytes.resize(2 * 2880, b' ');
    let path = dir.path().join("huge.fits");
    std::fs::write(&path, bytes).unwrap();
    let (e, msg) = err_of(&path);
    assert!(matches!(e, FitsError::TooLarge { .. }), "{msg}");
}

#[test]
fn reader_can_move_between_threads() {
    fn is_send<T: Send>(_: &T) {}
    let reader = FitsReader::open(fixture("mef.fits")).unwrap();
    is_send(&reader);
    let frames = std::thread::spawn(move || {
        let mut r = reader;
        (0..r.len()).map(|k| r.read_frame(k).unwrap()).count()
    })
    .join()
    .unwrap();
    assert_eq!(frames, 2);
}

#[test]
fn minimal_frame_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("min.fits");
    let image = Array2::from_shape_fn((9, 11), |(y, x)| (x * 100 + y) as f32 - 0.375);
    let frame = Frame::from_image(3, image);
    write_frame(&path, &frame, &WriteOptions::default()).unwrap();
    let mut got = read_frames(&path).unwrap().remove(0);
    got.meta.source = None;
    assert_eq!(got, frame);
    assert!(read_frame_keys(&path).unwrap().is_empty());
}

#[test]
fn unwritable_path_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no-such-dir").join("f.fits");
    let frame = Frame::from_image(0, Array2::zeros((8, 8)));
    let msg = write_frame(&path, &frame, &WriteOptions::default())
        .unwrap_err()
        .to_string();
    assert!(msg.starts_with(&path.display().to_string()), "{msg}");
    assert!(msg.contains("creating the file failed"), "{msg}");
}
