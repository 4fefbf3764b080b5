//! Headers that would crash cfitsio or make the reader allocate without
//! bound are refused by name before cfitsio reads them: every
//! tile-compression key (ZTILEn = 0 divided by zero inside cfitsio), sizes
//! against the file, scalings beyond f32; blank pixels are repaired, a
//! mostly blank frame refused.

use ndarray::Array2;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smfcouple::core::frame::Frame;
use smfcouple::io::archive::Archive;
use smfcouple::io::fits::{
    FitsError, FitsReader, PixelType, ReadOptions, WriteOptions, read_frames, write_frame,
};
use smfcouple::io::watch::{Arrival, Watcher};
use std::path::{Path, PathBuf};

fn noisy(nx: usize, ny: usize, seed: u64) -> Array2<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Array2::from_shape_fn((ny, nx), |_| 1000.0 + (rng.random::<u32>() % 200) as f32)
}

/// Writes a 32×24 frame as `dtype`, compressed or not.
fn write(dir: &Path, name: &str, dtype: PixelType, compress: bool) -> PathBuf {
    let path = dir.join(name);
    let frame = Frame::from_image(3, noisy(32, 24, 5));
    let opts = WriteOptions {
        dtype,
        compress,
        ..WriteOptions::default()
    };
    write_frame(&path, &frame, &opts).unwrap();
    path
}

/// Index of the card called `key` in the header of HDU `hdu` (card 0 is
/// the first of the file); headers are walked by their END cards, data
/// skipped by NAXISn (enough for the files written here).
fn card_index(bytes: &[u8], hdu: usize, key: &str) -> Option<usize> {
    let cards = bytes.len() / 80;
    let mut h = 0;
    let mut i = 0;
    let name = |i: usize| {
        String::from_utf8_lossy(&bytes[i * 80..i * 80 + 8])
            .trim_end()
            .to_string()
    };
    let int = |i: usize| {
        String::from_utf8_lossy(&bytes[i * 80 + 10..i * 80 + 30])
            .trim()
            .parse::<u64>()
            .unwrap_or(0)
    };
    while i < cards {
        let start = i;
        let (mut bitpix, mut dims, mut pcount) = (8u64, Vec::new(), 0u64);
        while i < cards && name(i) != "END" {
            if h == hdu && name(i) == key {
                return Some(i);
            }
            match name(i).as_str() {
                "BITPIX" => {
                    bitpix = String::from_utf8_lossy(&bytes[i * 80 + 10..i * 80 + 30])
                        .trim()
                        .parse::<i64>()
                        .unwrap()
                        .unsigned_abs()
                }
                "PCOUNT" => pcount = int(i),
                n if n.starts_with("NAXIS") && n.len() > 5 => dims.push(int(i)),
                _ => {}
            }
            i += 1;
        }
        let data = if dims.is_empty() {
            0
        } else {
            (dims.iter().product::<u64>() + pcount) * bitpix / 8
        };
        let header_cards = (i - start + 1).div_ceil(36) * 36;
        i = start + header_cards + (data.div_ceil(2880) * 36) as usize;
        h += 1;
    }
    None
}

/// Sets `key` in HDU `hdu` to the raw value text `value` (a new card at
/// the place of the old one).
fn set_key(path: &Path, hdu: usize, key: &str, value: &str) {
    let mut bytes = std::fs::read(path).unwrap();
    let i = card_index(&bytes, hdu, key).unwrap_or_else(|| panic!("no {key} in HDU {hdu}"));
    let card = format!("{key:<8}= {value:>20}");
    let card = format!("{card:<80}");
    bytes[i * 80..i * 80 + 80].copy_from_slice(card.as_bytes());
    std::fs::write(path, bytes).unwrap();
}

fn key_error(path: &Path, hdu: usize, key: &str, found: &str, expected: &str) {
    let e = read_frames(path).unwrap_err();
    assert_eq!(
        e,
        FitsError::BadKey {
            file: path.display().to_string(),
            hdu,
            key: key.into(),
            found: found.into(),
            expected: expected.into(),
        },
        "{e}"
    );
    assert_eq!(
        e.to_string(),
        format!(
            "{}[HDU {hdu}]: key {key} = {found}: expected {expected}",
            path.display()
        )
    );
}

// ---- item 1: tile-compression keys, checked before cfitsio reads them ----

/// The four algorithms: RICE_1 as written, GZIP_2 as written, GZIP_1 and
/// HCOMPRESS_1 by renaming (the keys are checked before any tile is).
fn compressed_files(dir: &Path) -> Vec<(String, PathBuf)> {
    let rice = write(dir, "rice.fits", PixelType::U16, true);
    let gzip2 = write(dir, "gzip2.fits", PixelType::F32, true);
    let gzip1 = write(dir, "gzip1.fits", PixelType::U16, true);
    set_key(&gzip1, 1, "ZCMPTYPE", "'GZIP_1  '");
    let hcomp = write(dir, "hcomp.fits", PixelType::U16, true);
    set_key(&hcomp, 1, "ZCMPTYPE", "'HCOMPRESS_1'");
    set_key(&hcomp, 1, "ZVAL1", "0");
    set_key(&hcomp, 1, "ZVAL2", "0");
    vec![
        ("RICE_1".into(), rice),
        ("GZIP_2".into(), gzip2),
        ("GZIP_1".into(), gzip1),
        ("HCOMPRESS_1".into(), hcomp),
    ]
}

#[test]
fn the_written_compressed_files_read() {
    let dir = tempfile::tempdir().unwrap();
    for (algo, path) in compressed_files(dir.path()).into_iter().take(2) {
        let f = read_frames(&path).unwrap();
        assert_eq!(f[0].image, noisy(32, 24, 5), "{algo}");
    }
}

#[test]
fn a_zero_tile_size_is_refused_by_name_for_every_algorithm() {
    for key in ["ZTILE1", "ZTILE2"] {
        for value in ["0", "-32"] {
            let dir = tempfile::tempdir().unwrap();
            for (algo, path) in compressed_files(dir.path()) {
                set_key(&path, 1, key, value);
                eprintln!("{algo} {key} = {value}");
                key_error(&path, 1, key, value, "an integer ≥ 1");
            }
        }
    }
}

#[test]
fn a_zero_tile_size_does_not_stop_an_archive_or_a_watcher() {
    let dir = tempfile::tempdir().unwrap();
    let good = write(dir.path(), "a.fits", PixelType::U16, true);
    let bad = write(dir.path(), "b.fits", PixelType::U16, true);
    set_key(&bad, 1, "ZTILE1", "0");
    write(dir.path(), "c.fits", PixelType::F32, false);
    let archive = Archive::open(&dir.path().display().to_string()).unwrap();
    assert_eq!(archive.len(), 2);
    assert_eq!(
        archive.problems(),
        [format!(
            "{}[HDU 1]: key ZTILE1 = 0: expected an integer ≥ 1",
            bad.display()
        )]
    );
    let mut w = Watcher::new(dir.path()).unwrap();
    assert!(w.poll().is_empty()); // sizes seen once
    let got: Vec<String> = w
        .poll()
        .into_iter()
        .map(|a| match a {
            Arrival::Frame(f) => format!("frame {}", f.meta.source.unwrap()),
            Arrival::Problem(p) | Arrival::Repaired(p) => p,
        })
        .collect();
    assert_eq!(
        got,
        [
            format!("frame {}[HDU 1]", good.display()),
            format!(
                "{}[HDU 1]: key ZTILE1 = 0: expected an integer ≥ 1",
                bad.display()
            ),
            format!("frame {}[HDU 0]", dir.path().join("c.fits").display()),
        ]
    );
}

#[test]
fn every_compression_key_is_checked() {
    let cases: &[(&str, &str, &str, &str)] = &[
        (
            "ZCMPTYPE",
            "'LZW_9   '",
            "'LZW_9'",
            "one of RICE_1, GZIP_1, GZIP_2, HCOMPRESS_1, PLIO_1, NOCOMPRESS",
        ),
        ("ZBITPIX", "7", "7", "one of 8, 16, 32, 64, -32, -64"),
        ("ZNAXIS", "0", "0", "an integer from 1 to 6"),
        ("ZNAXIS", "7", "7", "an integer from 1 to 6"),
        ("ZNAXIS1", "-32", "-32", "an integer ≥ 1"),
        ("ZNAXIS2", "0", "0", "an integer ≥ 1"),
        ("ZNAXIS2", "2.5", "2.5", "an integer ≥ 1"),
        ("ZVAL1", "0", "0", "16 or 32 (the Rice BLOCKSIZE)"),
        ("ZVAL2", "3", "3", "1, 2, 4 or 8 (the Rice BYTEPIX)"),
        ("TFIELDS", "0", "0", "an integer from 1 to 999"),
        ("NAXIS1", "7", "7", "the sum of the column widths, 8"),
        (
            "NAXIS2",
            "25",
            "25",
            "one row per tile: 24 tiles of 32×1 in an image of 32×24",
        ),
        ("PCOUNT", "-1", "-1", "an integer ≥ 0"),
        ("GCOUNT", "2", "2", "1"),
    ];
    for &(key, value, found, expected) in cases {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), "f.fits", PixelType::U16, true);
        set_key(&path, 1, key, value);
        key_error(&path, 1, key, found, expected);
    }
    // Keys cfitsio finds by name must appear once.
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "f.fits", PixelType::U16, true);
    let mut bytes = std::fs::read(&path).unwrap();
    let i = card_index(&bytes, 1, "ZNAME1").unwrap();
    let card = format!("{:<80}", format!("{:<8}= {:>20}", "ZTILE1", "32"));
    bytes[i * 80..i * 80 + 80].copy_from_slice(card.as_bytes());
    std::fs::write(&path, bytes).unwrap();
    key_error(&path, 1, "ZTILE1", "(given twice)", "the key once");
}

#[test]
fn the_gzip_2_keys_are_checked_too() {
    let cases: &[(&str, &str, &str, &str)] = &[
        (
            "ZQUANTIZ",
            "'DITHER_9'",
            "'DITHER_9'",
            "one of NO_DITHER, SUBTRACTIVE_DITHER_1, SUBTRACTIVE_DITHER_2, NONE",
        ),
        (
            "TTYPE1",
            "'TILES   '",
            "(no COMPRESSED_DATA column)",
            "a column named COMPRESSED_DATA holding the tiles",
        ),
        (
            "TFORM1",
            "'1J      '",
            "(COMPRESSED_DATA column)",
            "a variable-length array column such as 1PB or 1QB",
        ),
    ];
    for &(key, value, found, expected) in cases {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), "f.fits", PixelType::F32, true);
        set_key(&path, 1, key, value);
        let k = if key.starts_with("TTYPE") {
            "TTYPE"
        } else if key.starts_with("TFORM") {
            "TFORM"
        } else {
            key
        };
        if key == "TFORM1" {
            // The row is then 4 bytes short of NAXIS1.
            key_error(&path, 1, "NAXIS1", "8", "the sum of the column widths, 4");
            continue;
        }
        key_error(&path, 1, k, found, expected);
    }
}

#[test]
fn a_tile_descriptor_outside_the_heap_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "f.fits", PixelType::U16, true);
    let mut bytes = std::fs::read(&path).unwrap();
    // HDU 1's table starts after the empty primary (1 block) and its
    // header; row 3's descriptor: count then offset, 32-bit big-endian.
    let naxis2 = card_index(&bytes, 1, "NAXIS2").unwrap();
    let end = (naxis2..)
        .find(|&i| &bytes[i * 80..i * 80 + 3] == b"END")
        .unwrap();
    let table = (end * 80 + 80).div_ceil(2880) * 2880;
    let row = table + 2 * 8;
    bytes[row + 4..row + 8].copy_from_slice(&(1_000_000i32).to_be_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let e = read_frames(&path).unwrap_err();
    assert!(
        matches!(
            e,
            FitsError::BadTile {
                hdu: 1,
                row: 3,
                offset: 1_000_000,
                ..
            }
        ),
        "{e}"
    );
    assert!(
        e.to_string().starts_with(&format!(
            "{}[HDU 1]: tile 3 of column COMPRESSED_DATA: ",
            path.display()
        )),
        "{e}"
    );
}

// ---- item 2: sizes from the header, checked before allocating ----

#[test]
fn a_cube_of_two_to_the_32_planes_is_refused_without_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cube.fits");
    let mut block = String::new();
    for card in [
        "SIMPLE  =                    T",
        "BITPIX  =                   16",
        "NAXIS   =                    3",
        "NAXIS1  =                   64",
        "NAXIS2  =                   64",
        "NAXIS3  =           4294967296",
        "END",
    ] {
        block.push_str(&format!("{card:<80}"));
    }
    let mut bytes = block.into_bytes();
    bytes.resize((2880 + 64 * 64 * 2 * 8usize).div_ceil(2880) * 2880, 0);
    std::fs::write(&path, &bytes).unwrap();
    // The 8 planes present, then the first missing one, which reads as
    // truncated: not 2^32 frames.
    let mut r = FitsReader::open(&path).unwrap();
    assert_eq!(r.len(), 9);
    if let Err(e) = r.read_frame(7) {
        panic!("{e}");
    }
    let e = r.read_frame(8).unwrap_err();
    assert!(matches!(e, FitsError::Truncated { .. }), "{e}");
    assert!(
        e.to_string()
            .starts_with(&format!("{}: truncated FITS file", path.display())),
        "{e}"
    );
}

#[test]
fn a_compressed_image_larger_than_the_pixel_limit_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "f.fits", PixelType::U16, true);
    let small = ReadOptions {
        max_pixels: 32 * 23,
        ..ReadOptions::default()
    };
    let e = FitsReader::open_with(&path, &small).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}[HDU 1]: the compressed image's frame (ZNAXIS1 × ZNAXIS2 = 32×24) is more than the reader's limit of 736 pixels",
            path.display()
        )
    );
    // A tile of 2^31 × 1 pixels in an image of 2^31 × 24, under the
    // default limit of 2^26 pixels.
    set_key(&path, 1, "ZNAXIS1", "2147483648");
    set_key(&path, 1, "ZTILE1", "2147483648");
    let e = read_frames(&path).unwrap_err();
    assert!(
        matches!(e, FitsError::OverLimit { hdu: 1, limit, .. } if limit == 1 << 26),
        "{e}"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "f.fits", PixelType::U16, true);
    set_key(&path, 1, "ZTILE1", "2147483648");
    set_key(&path, 1, "ZTILE2", "2147483648");
    let e = read_frames(&path).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}[HDU 1]: a compression tile (ZTILEn = 2147483648×2147483648) is more than the reader's limit of 67108864 pixels",
            path.display()
        )
    );
}

// ---- item 3: scalings ----

#[test]
fn a_scaling_beyond_f32_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    for (key, value) in [("BZERO", "1.0E39"), ("BSCALE", "1.0E35")] {
        let path = write(dir.path(), "u.fits", PixelType::U16, false);
        set_key(&path, 0, key, value);
        key_error(
            &path,
            0,
            key,
            value,
            "a scaling that keeps 16-bit values within a 32-bit float (|BZERO| + |BSCALE|·2^15 ≤ 3.4e38)",
        );
    }
    let path = write(dir.path(), "u.fits", PixelType::U16, false);
    set_key(&path, 0, "BSCALE", "NAN");
    key_error(&path, 0, "BSCALE", "NAN", "a finite number");
    // A float image scaled beyond f32 by cfitsio.
    let path = write(dir.path(), "f.fits", PixelType::F32, false);
    let mut bytes = std::fs::read(&path).unwrap();
    let end = (0..)
        .find(|&i| &bytes[i * 80..i * 80 + 4] == b"END ")
        .unwrap();
    bytes.copy_within(end * 80..end * 80 + 80, end * 80 + 80);
    let card = format!("{:<80}", "BSCALE  =               1.0E37");
    bytes[end * 80..end * 80 + 80].copy_from_slice(card.as_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let e = read_frames(&path).unwrap_err();
    assert!(
        matches!(&e, FitsError::Scaling { location, .. } if *location == format!("{}[HDU 0]", path.display())),
        "{e}"
    );
    assert_eq!(
        e.to_string(),
        format!(
            "{}[HDU 0]: BSCALE = 10000000000000000000000000000000000000, BZERO = 0 take 768 finite pixel values beyond the range of a 32-bit float",
            path.display()
        )
    );
}

#[test]
fn bscale_zero_reads_as_a_flat_frame() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "u.fits", PixelType::U16, false);
    set_key(&path, 0, "BSCALE", "0");
    let f = read_frames(&path).unwrap();
    assert!(f[0].image.iter().all(|&v| v == 32768.0));
}

// ---- item 4: blank pixels ----

fn with_blanks(dir: &Path, blanks: &[(usize, usize)]) -> PathBuf {
    let path = dir.join("blank.fits");
    let mut image = noisy(32, 24, 9);
    for &(x, y) in blanks {
        image[[y, x]] = f32::NAN;
    }
    write_frame(
        &path,
        &Frame::from_image(0, image),
        &WriteOptions::default(),
    )
    .unwrap();
    path
}

#[test]
fn a_few_blank_pixels_are_repaired_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let path = with_blanks(dir.path(), &[(5, 2), (6, 2), (0, 0)]);
    let mut r = FitsReader::open(&path).unwrap();
    let (f, note) = r.read_frame_noted(0).unwrap();
    let clean = noisy(32, 24, 9);
    let med = |x: usize, y: usize, skip: &[(usize, usize)]| {
        let mut v: Vec<f32> = (y.saturating_sub(1)..=(y + 1).min(23))
            .flat_map(|yy| (x.saturating_sub(1)..=(x + 1).min(31)).map(move |xx| (xx, yy)))
            .filter(|p| *p != (x, y) && !skip.contains(p))
            .map(|(xx, yy)| clean[[yy, xx]])
            .collect();
        v.sort_by(f32::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    };
    assert_eq!(f.image[[2, 5]], med(5, 2, &[(6, 2)]));
    assert_eq!(f.image[[2, 6]], med(6, 2, &[(5, 2)]));
    assert_eq!(f.image[[0, 0]], med(0, 0, &[]));
    assert_eq!(f.image[[10, 10]], clean[[10, 10]]);
    assert_eq!(
        note.unwrap(),
        format!(
            "{}[HDU 0]: 3 blank (NaN or infinite) pixels repaired with the median of finite neighbours, the first at x=0, y=0 (0-based)",
            path.display()
        )
    );
}

#[test]
fn a_mostly_blank_frame_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let blanks: Vec<(usize, usize)> = (0..24)
        .flat_map(|y| (0..32).map(move |x| (x, y)))
        .filter(|&(x, y)| x >= 15 || y == 0)
        .collect();
    assert_eq!(blanks.len(), 17 * 24 + 15);
    let path = with_blanks(dir.path(), &blanks);
    let e = read_frames(&path).unwrap_err();
    assert_eq!(
        e,
        FitsError::NonFinite {
            location: format!("{}[HDU 0]", path.display()),
            count: 423,
            total: 768,
            max_percent: 50,
            x: 0,
            y: 0,
        }
    );
    assert_eq!(
        e.to_string(),
        format!(
            "{}[HDU 0]: 423 of 768 pixels are NaN or infinite (blank), more than 50% (a frame needs most of its pixels); the first at x=0, y=0 (0-based)",
            path.display()
        )
    );
    // Exactly half is still repaired, the big patch filled from its edge.
    let blanks: Vec<(usize, usize)> = (0..24)
        .flat_map(|y| (16..32).map(move |x| (x, y)))
        .collect();
    let path = with_blanks(dir.path(), &blanks);
    let f = read_frames(&path).unwrap();
    assert!(f[0].image.iter().all(|v| v.is_finite()));
    assert!(f[0].image.iter().all(|&v| (1000.0..1200.0).contains(&v)));
}

#[test]
fn a_gzipped_file_is_checked_like_a_plain_one() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "r.fits", PixelType::U16, true);
    set_key(&path, 1, "ZTILE2", "0");
    let gz = dir.path().join("r.fits.gz");
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    std::io::Write::write_all(&mut enc, &std::fs::read(&path).unwrap()).unwrap();
    std::fs::write(&gz, enc.finish().unwrap()).unwrap();
    key_error(&gz, 1, "ZTILE2", "0", "an integer ≥ 1");
    let small = ReadOptions {
        max_unpacked_bytes: 5_000,
        ..ReadOptions::default()
    };
    let e = FitsReader::open_with(&gz, &small).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}: cannot be read: it unpacks to more than 5000 bytes, the reader's limit",
            gz.display()
        )
    );
}
