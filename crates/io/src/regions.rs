//! SAOImage DS9 region files (format version 4.1, `image` coordinates), so
//! the blobs, the target centroid, the reference spots and the science
//! fiber can be overlaid on a frame in ds9.
//!
//! Positions are 0-based pixels in the core and 1-based in ds9's `image`
//! system (the centre of the first pixel is 1,1; x is the column): the
//! conversion happens here and nowhere else. Only a writer: the tool never
//! reads regions back.
//!
//! A blob is drawn at its intensity centroid ([`Region::candidate`]), by
//! `detect --regions` and by the interface alike, and the file says so in a
//! comment ([`BLOB_NOTE`]).

use smfcouple_core::detect::Blob;
use smfcouple_core::frame::Point;
use std::fmt::Write as _;
use std::path::Path;

/// The comment line of a region file with blobs: where its circles are.
pub const BLOB_NOTE: &str = "blobs: red circles at the intensity centroid (the position the candidate list shows and a selected target starts from), radius sqrt(2)*sigma, labelled with the list's number";

/// The marker drawn by a ds9 `point` region.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PointKind {
    Circle,
    Box,
    Diamond,
    Cross,
    X,
}

impl PointKind {
    fn ds9(self) -> &'static str {
        match self {
            PointKind::Circle => "circle",
            PointKind::Box => "box",
            PointKind::Diamond => "diamond",
            PointKind::Cross => "cross",
            PointKind::X => "x",
        }
    }
}

/// A region's geometry, in 0-based pixels.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    Circle { center: Point, radius: f64 },
    Point { at: Point, kind: PointKind },
}

/// One region: a shape, its colour (a ds9 colour name or `#rrggbb`) and
/// an optional text label.
#[derive(Clone, Debug, PartialEq)]
pub struct Region {
    pub shape: Shape,
    pub color: String,
    pub text: Option<String>,
}

impl Region {
    /// A detected blob: a red circle of the blob radius (√2·σ).
    pub fn blob(center: Point, radius: f64, text: Option<&str>) -> Self {
        Self::circle(center, radius, "red", text)
    }

    /// Detected blob number `k`: [`Region::blob`] at its centroid, the
    /// position `detect --regions` and the interface's region files share
    /// (see [`BLOB_NOTE`]).
    pub fn candidate(b: &Blob, k: usize) -> Self {
        Self::blob(b.centroid, b.radius, Some(&k.to_string()))
    }

    /// The target's filtered centroid: a cyan cross.
    pub fn centroid(at: Point, text: Option<&str>) -> Self {
        Self::point(at, PointKind::Cross, "cyan", text)
    }

    /// The inferred science-fiber position: a lime x.
    pub fn fiber(at: Point, text: Option<&str>) -> Self {
        Self::point(at, PointKind::X, "lime", text)
    }

    /// A reference-fiber spot: a lime circle.
    pub fn reference(center: Point, radius: f64, text: Option<&str>) -> Self {
        Self::circle(center, radius, "lime", text)
    }

    pub fn circle(center: Point, radius: f64, color: &str, text: Option<&str>) -> Self {
        Self {
            shape: Shape::Circle { center, radius },
            color: color.to_string(),
            text: text.map(str::to_string),
        }
    }

    pub fn point(at: Point, kind: PointKind, color: &str, text: Option<&str>) -> Self {
        Self {
            shape: Shape::Point { at, kind },
            color: color.to_string(),
            text: text.map(str::to_string),
        }
    }

    /// The region's line in a ds9 file (no newline).
    pub fn to_ds9(&self) -> String {
        // 0-based core pixels → 1-based ds9 image pixels.
        let one = |p: Point| (p.x + 1.0, p.y + 1.0);
        let mut line = match self.shape {
            Shape::Circle { center, radius } => {
                let (x, y) = one(center);
                format!("circle({x:.3},{y:.3},{radius:.3}) #")
            }
            Shape::Point { at, kind } => {
                let (x, y) = one(at);
                format!("point({x:.3},{y:.3}) # point={}", kind.ds9())
            }
        };
        let color = sanitize_color(&self.color);
        let _ = write!(line, " color={color}");
        if let Some(t) = &self.text {
            let _ = write!(line, " text={}", quote_text(t));
        }
        line
    }
}

/// A colour is one word: anything else would break the line's properties.
fn sanitize_color(c: &str) -> String {
    let c: String = c
        .chars()
        .filter(|ch| ch.is_ascii_alphanumeric() || *ch == '#')
        .collect();
    if c.is_empty() { "green".into() } else { c }
}

/// ds9 text is delimited by {}, "" or ''; none can be escaped, so pick a
/// pair the label does not contain (or drop the braces from it).
fn quote_text(t: &str) -> String {
    let t: String = t
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    if !t.contains(['{', '}']) {
        format!("{{{t}}}")
    } else if !t.contains('"') {
        format!("\"{t}\"")
    } else if !t.contains('\'') {
        format!("'{t}'")
    } else {
        format!("{{{}}}", t.replace(['{', '}'], ""))
    }
}

/// The whole region file: the version 4.1 header, `global color=green`,
/// `image`, then one line per region.
pub fn to_ds9_string(regions: &[Region]) -> String {
    let mut out =
        String::from("# Region file format: DS9 version 4.1\nglobal color=green\nimage\n");
    for r in regions {
        out.push_str(&r.to_ds9());
        out.push('\n');
    }
    out
}

/// [`to_ds9_string`] with comment lines (`# …`) after the format line.
pub fn to_ds9_string_noted(notes: &[&str], regions: &[Region]) -> String {
    let mut out = to_ds9_string(regions);
    let at = out.find('\n').map_or(out.len(), |i| i + 1);
    let mut lines = String::new();
    for n in notes {
        // One comment line each: a newline would start a region line.
        let n: String = n
            .chars()
            .map(|c| if c.is_control() { ' ' } else { c })
            .collect();
        let _ = writeln!(lines, "# {n}");
    }
    out.insert_str(at, &lines);
    out
}

/// Writes a region file, replacing an existing one.
pub fn write_regions(path: impl AsRef<Path>, regions: &[Region]) -> Result<(), RegionError> {
    write_regions_noted(path, &[], regions)
}

/// [`write_regions`] with comment lines after the format line.
pub fn write_regions_noted(
    path: impl AsRef<Path>,
    notes: &[&str],
    regions: &[Region],
) -> Result<(), RegionError> {
    let path = path.as_ref();
    std::fs::write(path, to_ds9_string_noted(notes, regions)).map_err(|e| RegionError {
        file: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// A region file could not be written.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("{file}: cannot write the region file: {reason}")]
pub struct RegionError {
    pub file: String,
    pub reason: String,
}
