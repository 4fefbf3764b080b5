//! A binary's separation (the panel's `comp` line): from the target's
//! filtered centroid to the companion's candidate, in pixels, in mode
//! field diameters and in λ/D, which says how much of the companion's
//! light the fiber's mode overlaps (Fig. 7). λ/D in pixels is the scene's
//! sampling, the SAMPLING key; without it (a replay whose files do not
//! carry it) the line gives pixels and MFD only.
//!
//! The nearest other candidate is not the companion: the target's own
//! Airy ring and speckles are detected as faint candidates a few pixels
//! out. The companion's candidate is found as the overlay's ◇ mark finds
//! it: frames that carry the stars' fields (simulated frames and their
//! recordings) say where the other star is, and the candidate on it
//! (within its radius and 2 px) is taken. The separation itself is
//! measured, centroid to centroid. Frames without the fields show no
//! line.

use crate::app::App;
use smfcouple_core::frame::Point;
use smfcouple_io::fits::KeyValue;

/// The target's separation from its companion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Separation {
    pub px: f64,
    pub mfd: f64,
    /// `None` when the sampling is unknown.
    pub lambda_d: Option<f64>,
}

/// λ/D in pixels (the SAMPLING scene key), if known.
pub fn sampling(app: &App) -> Option<f64> {
    app.scene_keys
        .iter()
        .find(|k| k.name == "SAMPLING")
        .and_then(|k| match k.value {
            KeyValue::F64(v) => Some(v),
            KeyValue::I64(v) => Some(v as f64),
            _ => None,
        })
        .filter(|v| v.is_finite() && *v > 0.0)
}

/// Where the target's companion is: of the stars the frame carries, the
/// one nearest the target that is not the target's own (two or more
/// stars: a binary).
fn other_star(app: &App, target: Point) -> Option<Point> {
    let f = app.frame.as_ref()?;
    if f.fields.len() < 2 {
        return None;
    }
    let mut stars: Vec<Point> = f.fields.iter().map(|sf| sf.position).collect();
    stars.sort_by(|a, b| a.dist(target).total_cmp(&b.dist(target)));
    stars.get(1).copied()
}

/// The separation from the target to its companion's candidate, once a
/// target is chosen, in a binary.
pub fn companion_separation(app: &App) -> Option<Separation> {
    let s = app.snapshot.as_ref()?;
    let t = s.target.as_ref()?;
    let star = other_star(app, t.filtered)?;
    let comp = s
        .candidates
        .iter()
        .enumerate()
        .filter(|(k, b)| Some(*k) != s.selected && b.centroid.dist(star) <= b.radius + 2.0)
        .map(|(_, b)| b.centroid)
        .min_by(|a, b| a.dist(star).total_cmp(&b.dist(star)))?;
    let px = comp.dist(t.filtered);
    px.is_finite().then(|| Separation {
        px,
        mfd: px / app.mfd,
        lambda_d: sampling(app).map(|l| px / l),
    })
}
