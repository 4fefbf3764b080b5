//! Centre and zoom on the target (`C`): the viewport centred on the
//! target's filtered centroid (the highlighted candidate's centroid before
//! a target is chosen) at the zoom that shows about [`MFD_ACROSS`] mode
//! field diameters across the image area, where the star, the fiber's
//! mark and the first Airy rings can be judged; the same key again fits
//! the whole image. The view is set once, not kept on the target: a view
//! that follows would repaint every cell on every frame. It works on the
//! pieces of the interface state it needs, not on the state itself.

use crate::image_view::{RenderMode, ViewMap, Viewport};
use ratatui::layout::Rect;
use smfcouple_core::acquire::Snapshot;
use smfcouple_core::frame::Point;

/// Mode field diameters across the smaller side of the image area.
pub const MFD_ACROSS: f64 = 8.0;

/// The point to centre on: the target's filtered centroid, or before a
/// target is chosen the centroid of candidate `highlight`.
pub fn target_point(snapshot: Option<&Snapshot>, highlight: usize) -> Option<Point> {
    let s = snapshot?;
    s.target
        .as_ref()
        .map(|t| t.filtered)
        .or_else(|| s.candidates.get(highlight).map(|b| b.centroid))
        .filter(|p| p.x.is_finite() && p.y.is_finite())
}

/// The zoom (dots per pixel) at which `MFD_ACROSS` MFD of `mfd` pixels
/// span the smaller side of `area` (cells) drawn in `mode`: rounded to
/// whole dots per pixel when it is at least 1 (pixels then sit on whole
/// dots), and within the drawable range.
pub fn zoom_for(area: Rect, mode: RenderMode, mfd: f64) -> f64 {
    let (dx, dy) = mode.dots_per_cell();
    let side = (area.width as f64 * dx as f64).min(area.height as f64 * dy as f64);
    let want = side / (MFD_ACROSS * mfd);
    let zoom = if !want.is_finite() || want <= 0.0 {
        1.0
    } else if want >= 1.0 {
        want.round()
    } else {
        want
    };
    zoom.clamp(Viewport::MIN_ZOOM, Viewport::MAX_ZOOM)
}

/// The viewport `from` centred on `point` ([`target_point`]) and zoomed
/// for the image area of the last draw (`map`) drawn in `mode` with MFDs
/// of `mfd` pixels, or why there is none.
pub fn target_view(
    map: Option<ViewMap>,
    point: Option<Point>,
    from: Viewport,
    mode: RenderMode,
    mfd: f64,
) -> Result<Viewport, String> {
    let map = map.ok_or_else(|| "no image drawn yet to centre".to_string())?;
    let p = point.ok_or_else(|| "no target or candidate to centre on".to_string())?;
    let mut v = from;
    v.center = p;
    v.zoom = zoom_for(map.area, mode, mfd);
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eight_mfd_across_the_smaller_side() {
        // 80×36 cells: 80×72 half-block dots, 72 / (8 × 9 px) = 1.
        let area = Rect::new(1, 1, 80, 36);
        assert_eq!(zoom_for(area, RenderMode::HalfBlock, 9.0), 1.0);
        // Braille doubles the dots: zoom 2.
        assert_eq!(zoom_for(area, RenderMode::BRAILLE, 9.0), 2.0);
        // A wide MFD on a small area: under one dot per pixel, not rounded.
        let z = zoom_for(Rect::new(0, 0, 40, 10), RenderMode::HalfBlock, 20.0);
        assert!((z - 20.0 / 160.0).abs() < 1e-12, "{z}");
        assert_eq!(zoom_for(area, RenderMode::HalfBlock, 0.0), 1.0);
    }
}
