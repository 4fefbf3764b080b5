//! ds9 region files: a known set of overlays gives exactly the expected
//! text, with 0-based positions shifted to ds9's 1-based image pixels.

use smfcouple::core::frame::Point;
use smfcouple::io::regions::{PointKind, Region, to_ds9_string, write_regions};

fn overlays() -> Vec<Region> {
    vec![
        Region::blob(Point::new(80.7, 60.3), 2.0f64.sqrt() * 2.0, Some("star")),
        Region::blob(Point::new(0.0, 255.0), 1.5, None),
        Region::centroid(Point::new(80.654, 60.25), Some("target")),
        Region::reference(Point::new(120.0, 98.5), 4.24264, Some("ref 1")),
        Region::fiber(Point::new(110.1234, 95.0), Some("fiber")),
        Region::point(
            Point::new(-0.5, -0.5),
            PointKind::Circle,
            "#ff8800",
            Some("a {b}"),
        ),
        Region::circle(Point::new(10.0, 20.0), 3.0, "yellow", Some("{\"x\"}")),
    ]
}

const EXPECTED: &str = "\
# Region file format: DS9 version 4.1
global color=green
image
circle(81.700,61.300,2.828) # color=red text={star}
circle(1.000,256.000,1.500) # color=red
point(81.654,61.250) # point=cross color=cyan text={target}
circle(121.000,99.500,4.243) # color=lime text={ref 1}
point(111.123,96.000) # point=x color=lime text={fiber}
point(0.500,0.500) # point=circle color=#ff8800 text=\"a {b}\"
circle(11.000,21.000,3.000) # color=yellow text='{\"x\"}'
";

#[test]
fn region_text_is_exact() {
    assert_eq!(to_ds9_string(&overlays()), EXPECTED);
}

#[test]
fn empty_region_file_has_the_header() {
    assert_eq!(
        to_ds9_string(&[]),
        "# Region file format: DS9 version 4.1\nglobal color=green\nimage\n"
    );
}

#[test]
fn region_file_is_written_and_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame.reg");
    write_regions(&path, &overlays()).unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), EXPECTED);

    let bad = dir.path().join("missing-dir").join("frame.reg");
    let msg = write_regions(&bad, &overlays()).unwrap_err().to_string();
    assert!(msg.starts_with(&bad.display().to_string()), "{msg}");
    assert!(msg.contains("cannot write the region file"), "{msg}");
}
