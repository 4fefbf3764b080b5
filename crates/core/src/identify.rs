//! Reference-spot identification (paper §2.3).
//!
//! Average K frames before and K after the reference fibers switch on,
//! subtract, and detect on the difference: the star cancels (up to its
//! frame-to-frame variation) and the three reference spots remain. Exactly
//! three blobs settle it. More than three: every combination of three is
//! scored by [`triplet_cost`] (the references form an equilateral triangle
//! of equal spots) and the cheapest wins. Fewer: a typed failure carrying
//! the count. The science fiber sits at the triangle's centre plus a
//! calibrated offset.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::detect::{Blob, DetectError, LogParams, MetricParams, blob_log, measure_blob};
use crate::frame::{Image, Point};

/// Why identification failed.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum IdentifyError {
    /// Fewer than three blobs on the difference image.
    #[error("found {found} reference spot{s}, need 3", s = if *found == 1 { "" } else { "s" })]
    TooFew { found: usize },
    /// No frames on one side of the switch.
    #[error("no frames {side} the reference fibers switched on: need at least one")]
    NoFrames { side: &'static str },
    /// Frames of different sizes.
    #[error("frame {index} {side} the switch is {got_ny}×{got_nx} pixels, expected {ny}×{nx}")]
    Shape {
        side: &'static str,
        index: usize,
        got_nx: usize,
        got_ny: usize,
        nx: usize,
        ny: usize,
    },
    /// Blobs enough, but no three of them look like the asterism.
    #[error(
        "no three of the {found} spots on the difference image look like the reference asterism (best triplet cost {best_cost:.3}, limit {max_cost:.3})"
    )]
    NoTriplet {
        found: usize,
        best_cost: f64,
        max_cost: f64,
    },
    #[error(transparent)]
    Detect(#[from] DetectError),
}

/// Weights of the triplet cost and the optional expected side length.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TripletCost {
    /// Weight of the side-length spread (std/mean of the three sides).
    pub side: f64,
    /// Weight of the radius spread (std/mean of the blob radii).
    pub radius: f64,
    /// Weight of the brightness spread (std/mean of |brightness − background|).
    pub intensity: f64,
    /// Weight of |mean side − expected| / expected, when expected is given.
    pub expected: f64,
    /// The asterism's side length, pixels, when calibrated.
    pub expected_side: Option<f64>,
}

impl Default for TripletCost {
    fn default() -> Self {
        Self {
            side: 1.0,
            radius: 1.0,
            intensity: 1.0,
            expected: 1.0,
            expected_side: None,
        }
    }
}

/// Parameters of [`identify`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentifyParams {
    /// Detection on the difference image.
    pub log: LogParams,
    pub metrics: MetricParams,
    pub cost: TripletCost,
    /// Science fiber = triangle centre + this offset, pixels.
    pub fiber_offset: Point,
    /// At most this many blobs (the strongest) enter the triplet search.
    pub max_candidates: usize,
    /// The best triplet must cost less than this. Three real reference
    /// spots cost ~0.02 (equal spots on an equilateral triangle, slightly
    /// different static aberrations); a triplet that borrows a star residual
    /// or a transient costs ≳ 0.2.
    pub max_cost: f64,
}

impl Default for IdentifyParams {
    fn default() -> Self {
        Self {
            log: LogParams::default(),
            metrics: MetricParams::default(),
            cost: TripletCost::default(),
            fiber_offset: Point::new(0.0, 0.0),
            max_candidates: 40,
            max_cost: 0.1,
        }
    }
}

/// The identified asterism.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Identification {
    /// The three reference blobs, ordered by angle about the centre
    /// (atan2(y − cy, x − cx), ascending from −π).
    pub refs: [Blob; 3],
    /// Mean of the three centroids.
    pub centre: Point,
    /// Inferred science-fiber position: centre + offset.
    pub fiber: Point,
    /// Cost of the chosen triplet.
    pub cost: f64,
    /// Blobs found on the difference image.
    pub candidates: usize,
}

/// Relative spread (population std / mean) of three values; 0 for a zero mean.
fn spread(v: [f64; 3]) -> f64 {
    let m = (v[0] + v[1] + v[2]) / 3.0;
    if m.abs() < f64::EPSILON {
        return 0.0;
    }
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / 3.0;
    var.sqrt() / m.abs()
}

/// Cost of a candidate triplet: side uniformity + radius similarity +
/// intensity similarity (+ deviation from the expected side), each a
/// relative spread, weighted. 0 for three identical spots on an equilateral
/// triangle of the expected size.
pub fn triplet_cost(a: &Blob, b: &Blob, c: &Blob, w: &TripletCost) -> f64 {
    let sides = [
        a.centroid.dist(b.centroid),
        b.centroid.dist(c.centroid),
        c.centroid.dist(a.centroid),
    ];
    let amp = |x: &Blob| (x.brightness - x.background).abs();
    let mut cost = w.side * spread(sides)
        + w.radius * spread([a.radius, b.radius, c.radius])
        + w.intensity * spread([amp(a), amp(b), amp(c)]);
    if let Some(e) = w.expected_side
        && e > 0.0
    {
        let mean = (sides[0] + sides[1] + sides[2]) / 3.0;
        cost += w.expected * (mean - e).abs() / e;
    }
    cost
}

/// Choose the reference triplet among `blobs` (the first `max_candidates`
/// in order) and build the identification.
pub fn select_triplet(
    blobs: &[Blob],
    cost: &TripletCost,
    fiber_offset: Point,
    max_candidates: usize,
) -> Result<Identification, IdentifyError> {
    let n = blobs.len().min(max_candidates.max(3));
    if blobs.len() < 3 {
        return Err(IdentifyError::TooFew { found: blobs.len() });
    }
    let mut best: Option<(f64, [usize; 3])> = None;
    for i in 0..n {
        for j in i + 1..n {
            for k in j + 1..n {
                let c = triplet_cost(&blobs[i], &blobs[j], &blobs[k], cost);
                // Strictly lower wins: ties keep the earlier (stronger) set.
                if c.is_finite() && best.is_none_or(|(bc, _)| c < bc) {
                    best = Some((c, [i, j, k]));
                }
            }
        }
    }
    let (c, idx) = best.ok_or(IdentifyError::TooFew { found: blobs.len() })?;
    let mut refs = idx.map(|i| blobs[i]);
    let centre = Point::new(
        refs.iter().map(|b| b.centroid.x).sum::<f64>() / 3.0,
        refs.iter().map(|b| b.centroid.y).sum::<f64>() / 3.0,
    );
    let angle = |b: &Blob| (b.centroid.y - centre.y).atan2(b.centroid.x - centre.x);
    refs.sort_by(|a, b| angle(a).total_cmp(&angle(b)));
    Ok(Identification {
        refs,
        centre,
        fiber: centre + fiber_offset,
        cost: c,
        candidates: blobs.len(),
    })
}

/// A running mean of frames, accumulated in double precision.
#[derive(Clone, Debug)]
pub struct Averager {
    /// "before" or "after" the switch, for messages.
    side: &'static str,
    sum: Option<ndarray::Array2<f64>>,
    n: usize,
}

impl Averager {
    /// An empty mean of the frames `side` ("before"/"after") the switch.
    pub fn new(side: &'static str) -> Self {
        Self {
            side,
            sum: None,
            n: 0,
        }
    }

    /// Add a frame; refuses a frame of another size than the first.
    pub fn add(&mut self, image: &Image) -> Result<(), IdentifyError> {
        let side = self.side;
        match &mut self.sum {
            None => self.sum = Some(image.mapv(|v| v as f64)),
            Some(s) => {
                if s.dim() != image.dim() {
                    let (ny, nx) = s.dim();
                    let (got_ny, got_nx) = image.dim();
                    return Err(IdentifyError::Shape {
                        side,
                        index: self.n,
                        got_nx,
                        got_ny,
                        nx,
                        ny,
                    });
                }
                ndarray::Zip::from(s)
                    .and(image)
                    .for_each(|a, &b| *a += b as f64);
            }
        }
        self.n += 1;
        Ok(())
    }

    /// Frames added so far.
    pub fn count(&self) -> usize {
        self.n
    }

    /// The mean frame (`None` before the first frame).
    pub fn mean(&self) -> Option<ndarray::Array2<f64>> {
        self.sum.as_ref().map(|s| s / self.n as f64)
    }
}

/// mean(after) − mean(before), as a float32 image.
pub fn difference_image(before: &[Image], after: &[Image]) -> Result<Image, IdentifyError> {
    let mut b = Averager::new("before");
    for f in before {
        b.add(f)?;
    }
    let mut a = Averager::new("after");
    for f in after {
        a.add(f)?;
    }
    difference_of(&b, &a)
}

/// mean(after) − mean(before) from two averagers.
pub fn difference_of(before: &Averager, after: &Averager) -> Result<Image, IdentifyError> {
    let mb = before
        .mean()
        .ok_or(IdentifyError::NoFrames { side: "before" })?;
    let ma = after
        .mean()
        .ok_or(IdentifyError::NoFrames { side: "after" })?;
    if mb.dim() != ma.dim() {
        let (ny, nx) = mb.dim();
        let (got_ny, got_nx) = ma.dim();
        return Err(IdentifyError::Shape {
            side: after.side,
            index: 0,
            got_nx,
            got_ny,
            nx,
            ny,
        });
    }
    Ok(ndarray::Zip::from(&ma)
        .and(&mb)
        .map_collect(|a, b| (a - b) as f32))
}

/// Detect on a difference image and pick the reference triplet.
pub fn identify_difference(
    diff: &Image,
    p: &IdentifyParams,
) -> Result<Identification, IdentifyError> {
    let peaks = blob_log(diff, &p.log)?;
    // The references switch on: only spots brighter than their surroundings
    // on the difference image can be references (a star that moved leaves a
    // negative residual beside a positive one).
    let blobs: Vec<Blob> = peaks
        .iter()
        .map(|pk| measure_blob(diff, pk, &p.metrics))
        .filter(|b| b.brightness > b.background)
        .collect();
    let id = select_triplet(&blobs, &p.cost, p.fiber_offset, p.max_candidates)?;
    if id.cost.partial_cmp(&p.max_cost) != Some(std::cmp::Ordering::Less) {
        return Err(IdentifyError::NoTriplet {
            found: blobs.len(),
            best_cost: id.cost,
            max_cost: p.max_cost,
        });
    }
    Ok(id)
}

/// The whole step: average, subtract, detect, pick.
pub fn identify(
    before: &[Image],
    after: &[Image],
    p: &IdentifyParams,
) -> Result<Identification, IdentifyError> {
    let diff = difference_image(before, after)?;
    identify_difference(&diff, p)
}
