//! Frames: the acquisition-camera image, its metadata and, when the frame
//! comes from the simulator, the complex focal-plane field of every star.
//!
//! Coordinates everywhere in the core are 0-based pixels, x = column,
//! y = row, pixel centres at integers. Images are `ndarray::Array2` indexed
//! `[[y, x]]` (row-major, the FITS NAXIS2 × NAXIS1 order). FITS and ds9
//! 1-based coordinates are converted at the I/O boundary, never here.

use ndarray::Array2;
use num_complex::Complex32;
use serde::{Deserialize, Serialize};

/// A camera image in ADU, indexed `[[y, x]]`.
pub type Image = Array2<f32>;

/// A position on the focal plane, in pixels (0-based, x = column, y = row).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
}

impl Point {
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }

    /// Euclidean distance to `other`, in pixels.
    pub fn dist(self, other: Point) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }

    /// Length, in pixels.
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
}

impl std::ops::Add for Point {
    type Output = Point;
    fn add(self, o: Point) -> Point {
        Point::new(self.x + o.x, self.y + o.y)
    }
}

impl std::ops::Sub for Point {
    type Output = Point;
    fn sub(self, o: Point) -> Point {
        Point::new(self.x - o.x, self.y - o.y)
    }
}

impl std::ops::Mul<f64> for Point {
    type Output = Point;
    fn mul(self, k: f64) -> Point {
        Point::new(self.x * k, self.y * k)
    }
}

/// What is known about a frame besides its pixels.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FrameMeta {
    /// Frame number in its sequence, 0-based (FITS key FRAMENUM).
    pub index: u64,
    /// Time since the start of the sequence, seconds.
    pub t: f64,
    /// Exposure time, seconds (EXPTIME).
    pub exptime: f64,
    /// Start of the exposure, UTC, `YYYY-MM-DDThh:mm:ss.sss` (DATE-OBS).
    pub date_obs: Option<String>,
    /// Whether the reference fibers were lit (REFSON).
    pub refs_on: Option<bool>,
    /// True science-fiber position, when known (simulator; FIBERX/FIBERY).
    pub fiber: Option<Point>,
    /// Simulator seed (SEED).
    pub seed: Option<u64>,
    /// Where the frame came from (a file's HDU and plane, the simulator, a
    /// camera), for messages, the header view and the regions beside it.
    pub source: Option<Origin>,
    /// The target's parallactic angle at the exposure's start, degrees
    /// (PARANG).
    pub parallactic: Option<f64>,
    /// How far the sky has turned on the detector since the sequence's
    /// start, at the exposure's start, degrees from +x towards +y
    /// (ROTANG).
    pub rotation: Option<f64>,
    /// Receiver readings that ended during this frame's exposure, oldest
    /// first (RECN, RECk, RECTk, RECEk).
    pub receiver: Vec<Reading>,
}

/// The most receiver readings one frame carries (and its FITS header
/// holds: RECk for k up to 999).
pub const MAX_READINGS: usize = 999;

/// One reading of the receiver that monitors the flux injected into the
/// science fiber (a photodiode or a spectrograph's exposure meter).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Reading {
    /// End of the reading's integration, seconds since the start.
    pub t: f64,
    /// Its integration time, seconds.
    pub exposure: f64,
    /// Counts, background subtracted (noise included).
    pub counts: f64,
}

/// The complex focal-plane field of one star, sampled on the image grid.
///
/// Scaled so that `Σ|E|²` equals the star's flux in ADU (before noise), so
/// `F·η` is `|Σ E·M*|² / Σ|M|²` directly. Exists only for simulated frames
/// (and replays of them); it is what the coupling calculation integrates.
#[derive(Clone, Debug, PartialEq)]
pub struct StarField {
    /// A short label: "star", "companion", ...
    pub name: String,
    /// The star's total flux, ADU.
    pub flux: f64,
    /// The star's true (input) position, pixels.
    pub position: Point,
    /// Position of the field's `[[0, 0]]` sample on the image, pixels.
    pub origin: (usize, usize),
    /// The field, indexed `[[y, x]]` like the image.
    pub field: Array2<Complex32>,
    /// Where the fiber's band sees this field relative to the sampled one,
    /// pixels (non-common-path and refraction offsets between the camera
    /// and the fiber): the mode at `p` overlaps the field at `p − offset`.
    pub offset: Point,
}

/// One acquisition-camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub meta: FrameMeta,
    pub image: Image,
    /// Complex fields of the stars (simulator only; empty otherwise).
    pub fields: Vec<StarField>,
}

impl Frame {
    /// A frame with only pixels and an index.
    pub fn from_image(index: u64, image: Image) -> Self {
        Self {
            meta: FrameMeta {
                index,
                ..FrameMeta::default()
            },
            image,
            fields: Vec::new(),
        }
    }

    /// Image width (number of columns).
    pub fn nx(&self) -> usize {
        self.image.ncols()
    }

    /// Image height (number of rows).
    pub fn ny(&self) -> usize {
        self.image.nrows()
    }
}

/// Where a frame of a FITS file is: the file, its HDU (0 is the primary)
/// and the plane of a cube. Written `file[HDU n]`, `file plane p` (a cube
/// in the primary HDU) or `file[HDU n] plane p`.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct FrameLocation {
    pub path: String,
    pub hdu: usize,
    pub plane: Option<usize>,
}

impl std::fmt::Display for FrameLocation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.plane, self.hdu) {
            (None, hdu) => write!(f, "{}[HDU {hdu}]", self.path),
            (Some(p), 0) => write!(f, "{} plane {p}", self.path),
            (Some(p), hdu) => write!(f, "{}[HDU {hdu}] plane {p}", self.path),
        }
    }
}

impl FrameLocation {
    /// Reads a location as [`Display`](std::fmt::Display) writes it (`None`
    /// for anything else), for locations an operator types. A file name
    /// never holds '[' (the reader refuses it), so `[HDU ` starts the HDU;
    /// ` plane ` is taken from the end.
    pub fn parse(text: &str) -> Option<FrameLocation> {
        let (rest, plane) = match text.rfind(" plane ") {
            Some(i) => match text[i + 7..].trim().parse::<usize>() {
                Ok(p) => (&text[..i], Some(p)),
                Err(_) => (text, None),
            },
            None => (text, None),
        };
        let (path, hdu) = match rest.find("[HDU ") {
            Some(i) => {
                let n = rest[i + 5..].strip_suffix(']')?.parse::<usize>().ok()?;
                (&rest[..i], n)
            }
            None if plane.is_some() => (rest, 0),
            None => return None,
        };
        (!path.is_empty()).then(|| FrameLocation {
            path: path.to_string(),
            hdu,
            plane,
        })
    }
}

/// Where a frame came from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// A FITS file's HDU (and plane).
    File(FrameLocation),
    /// The simulator, with its scene and seed.
    Simulator { scene: String, seed: u64 },
    /// A camera, by its name (an INDI device).
    Camera(String),
}

impl Origin {
    /// The file location, for a frame read from a file.
    pub fn location(&self) -> Option<&FrameLocation> {
        match self {
            Origin::File(loc) => Some(loc),
            _ => None,
        }
    }
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Origin::File(loc) => loc.fmt(f),
            Origin::Simulator { scene, seed } => write!(f, "simulator scene {scene} seed {seed}"),
            Origin::Camera(name) => f.write_str(name),
        }
    }
}
