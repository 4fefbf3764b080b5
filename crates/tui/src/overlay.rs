//! Overlay marks drawn over the image: candidates, references, the
//! filtered centroid, the science fiber, a binary companion and the
//! operator's selection, placed in image pixel coordinates and
//! scaled with the viewport.
//!
//! Marks are rasterized into the widget's dot grid (1×2 dots per cell in
//! half-block mode, 2×4 in braille), so a circle of radius `r` image pixels
//! is drawn at `r·zoom` dots. The widget then decides how a marked dot
//! reaches the terminal (half-block: the fg or bg half; braille: the cell's
//! glyph is replaced by the overlay's own dots).

use ratatui::style::Color;
use smfcouple_core::frame::Point;

/// What a mark stands for; each role has a theme colour slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    /// A detected blob (red circle).
    Candidate,
    /// The filtered centroid of the chosen star (cyan +).
    Target,
    /// A reference-fiber spot (lime circle).
    Reference,
    /// The inferred science fiber (lime X).
    Fiber,
    /// A binary companion (diamond).
    Companion,
    /// The candidate under selection (a ring outside its circle).
    Selection,
}

/// The geometry of a mark.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// A circle of radius `r` image pixels (at least 1.5 dots on screen).
    Circle { r: f64 },
    /// A '+' whose arms are `arm` image pixels (at least 2 dots).
    Plus { arm: f64 },
    /// An 'X' whose arms are `arm` image pixels (at least 2 dots).
    Cross { arm: f64 },
    /// A diamond of half-diagonal `r` image pixels (at least 2 dots).
    Diamond { r: f64 },
    /// A double ring just outside a circle of radius `r`: the selection.
    Ring { r: f64 },
    /// A dotted circle (every other dot of a circle): a position predicted,
    /// not measured on this frame.
    Dotted { r: f64 },
    /// A '+' whose arms start just outside the pixel it points at, so the
    /// pixel itself stays visible: the readout crosshair. Arms of `arm`
    /// image pixels (at least 3 dots).
    Crosshair { arm: f64 },
}

/// One overlay mark.
#[derive(Clone, Debug, PartialEq)]
pub struct Mark {
    /// Centre, image pixels (0-based, x = column, y = row).
    pub at: Point,
    pub shape: Shape,
    pub role: Role,
    /// A short label drawn to the right of the mark (e.g. candidate index).
    pub label: Option<String>,
}

impl Mark {
    pub fn new(at: Point, shape: Shape, role: Role) -> Self {
        Self {
            at,
            shape,
            role,
            label: None,
        }
    }

    /// A detection candidate: circle of the blob radius.
    pub fn candidate(at: Point, r: f64) -> Self {
        Self::new(at, Shape::Circle { r }, Role::Candidate)
    }

    /// A reference-fiber spot.
    pub fn reference(at: Point, r: f64) -> Self {
        Self::new(at, Shape::Circle { r }, Role::Reference)
    }

    /// A reference-fiber spot where the tracker predicts it (not measured
    /// on this frame): dotted, so the two never look alike.
    pub fn predicted_reference(at: Point, r: f64) -> Self {
        Self::new(at, Shape::Dotted { r }, Role::Reference)
    }

    /// The filtered target centroid.
    pub fn centroid(at: Point) -> Self {
        Self::new(at, Shape::Plus { arm: 1.5 }, Role::Target)
    }

    /// The science-fiber position.
    pub fn fiber(at: Point) -> Self {
        Self::new(at, Shape::Cross { arm: 1.5 }, Role::Fiber)
    }

    /// A binary companion.
    pub fn companion(at: Point) -> Self {
        Self::new(at, Shape::Diamond { r: 2.0 }, Role::Companion)
    }

    /// The pixel readout's crosshair on the pixel centred at `at`.
    pub fn crosshair(at: Point) -> Self {
        Self::new(at, Shape::Crosshair { arm: 2.0 }, Role::Selection)
    }

    /// The highlight around the candidate under selection (circle radius `r`).
    pub fn selection(at: Point, r: f64) -> Self {
        Self::new(at, Shape::Ring { r }, Role::Selection)
    }

    /// The same mark with a label.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = Some(label.into());
        self
    }

    /// Dots of the mark on a dot grid, given the mark centre in continuous
    /// dot coordinates (`cu`, `cv`: dot `(i, j)` spans `i..i+1`, `j..j+1`)
    /// and the zoom in dots per image pixel. All shapes are symmetric, so
    /// the view's orientation does not matter here.
    pub fn dots(&self, cu: f64, cv: f64, zoom: f64, out: &mut Vec<(i32, i32)>) {
        let put = |out: &mut Vec<(i32, i32)>, u: f64, v: f64| {
            out.push((u.floor() as i32, v.floor() as i32));
        };
        match self.shape {
            Shape::Circle { r } => circle(cu, cv, (r * zoom).max(1.5), out),
            Shape::Dotted { r } => {
                let start = out.len();
                circle(cu, cv, (r * zoom).max(2.5), out);
                let mut k = 0;
                let mut i = start;
                out.retain(|_| {
                    let keep = i < start || {
                        k += 1;
                        k % 2 == 1
                    };
                    i += 1;
                    keep
                });
            }
            Shape::Ring { r } => {
                let rr = (r * zoom).max(1.5);
                circle(cu, cv, rr + 2.0, out);
                circle(cu, cv, rr + 3.0, out);
            }
            Shape::Plus { arm } => {
                let l = arm_dots(arm * zoom);
                for k in -l..=l {
                    put(out, cu + k as f64, cv);
                    put(out, cu, cv + k as f64);
                }
            }
            Shape::Cross { arm } => {
                let l = arm_dots(arm * zoom);
                for k in -l..=l {
                    put(out, cu + k as f64, cv + k as f64);
                    put(out, cu + k as f64, cv - k as f64);
                }
            }
            Shape::Crosshair { arm } => {
                // The pixel spans [c - zoom/2, c + zoom/2) in dots; the arms
                // start on the first dot outside it on each side, never on
                // the dot of its centre.
                let half = 0.5 * zoom.clamp(0.0, MAX_SAMPLES as f64);
                let l = arm_dots(arm * zoom).max(3);
                let (u0, v0) = (cu.floor() as i32, cv.floor() as i32);
                let left = ((cu - half).floor() as i32 - 1).min(u0 - 1);
                let right = ((cu + half).ceil() as i32).max(u0 + 1);
                let up = ((cv - half).floor() as i32 - 1).min(v0 - 1);
                let down = ((cv + half).ceil() as i32).max(v0 + 1);
                for k in 0..l {
                    out.push((left - k, v0));
                    out.push((right + k, v0));
                    out.push((u0, up - k));
                    out.push((u0, down + k));
                }
            }
            Shape::Diamond { r } => {
                let l = arm_dots(r * zoom);
                for k in 0..l {
                    let (a, b) = (k as f64, (l - k) as f64);
                    put(out, cu + a, cv - b);
                    put(out, cu + b, cv + a);
                    put(out, cu - a, cv + b);
                    put(out, cu - b, cv - a);
                }
            }
        }
    }

    /// The mark's outer radius in dots (where a label starts).
    pub fn extent_dots(&self, zoom: f64) -> f64 {
        match self.shape {
            Shape::Circle { r } => (r * zoom).max(1.5),
            Shape::Dotted { r } => (r * zoom).max(2.5),
            Shape::Ring { r } => (r * zoom).max(1.5) + 3.0,
            Shape::Plus { arm } | Shape::Cross { arm } => (arm * zoom).max(2.0).round(),
            Shape::Crosshair { arm } => (0.5 * zoom + (arm * zoom).max(3.0)).round(),
            Shape::Diamond { r } => (r * zoom).max(2.0).round(),
        }
    }
}

/// The most dots one mark may produce.
const MAX_SAMPLES: usize = 1 << 14;

/// Arm length in dots, at least 2, capped.
fn arm_dots(len: f64) -> i32 {
    if len.is_finite() {
        len.clamp(2.0, MAX_SAMPLES as f64 / 4.0).round() as i32
    } else {
        2
    }
}

/// Dots of a circle of radius `r` dots around (`cu`, `cv`), sampled densely
/// enough (≥ 1.5 samples per dot of circumference) to leave no gaps.
fn circle(cu: f64, cv: f64, r: f64, out: &mut Vec<(i32, i32)>) {
    // Capped so an absurd radius cannot stall a draw (such a circle is far
    // larger than any terminal anyway).
    let n = ((std::f64::consts::TAU * r * 1.5).ceil() as usize).clamp(12, MAX_SAMPLES);
    let mut last = None;
    for k in 0..n {
        let th = std::f64::consts::TAU * k as f64 / n as f64;
        let d = (
            (cu + r * th.cos()).floor() as i32,
            (cv + r * th.sin()).floor() as i32,
        );
        if last != Some(d) {
            out.push(d);
            last = Some(d);
        }
    }
}

/// The colours of the overlay roles and of the image background (taken
/// from the theme's semantic slots).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OverlayColors {
    pub candidate: Color,
    pub target: Color,
    pub reference: Color,
    pub fiber: Color,
    pub companion: Color,
    pub selection: Color,
    /// Cells outside the image, NaN pixels, unlit braille cells.
    pub background: Color,
}

impl OverlayColors {
    pub fn role(&self, role: Role) -> Color {
        match role {
            Role::Candidate => self.candidate,
            Role::Target => self.target,
            Role::Reference => self.reference,
            Role::Fiber => self.fiber,
            Role::Companion => self.companion,
            Role::Selection => self.selection,
        }
    }
}

impl Default for OverlayColors {
    /// The default colours: red candidates, cyan centroid, lime
    /// references and fiber.
    fn default() -> Self {
        Self {
            candidate: Color::Rgb(255, 64, 64),
            target: Color::Rgb(0, 229, 255),
            reference: Color::Rgb(50, 255, 50),
            fiber: Color::Rgb(50, 255, 50),
            companion: Color::Rgb(255, 102, 255),
            selection: Color::Rgb(255, 215, 0),
            background: Color::Reset,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_predicted_reference_is_dotted_and_a_measured_one_solid() {
        let (mut solid, mut dotted) = (Vec::new(), Vec::new());
        Mark::reference(Point::new(0.0, 0.0), 2.5).dots(20.0, 20.0, 2.0, &mut solid);
        Mark::predicted_reference(Point::new(0.0, 0.0), 2.5).dots(20.0, 20.0, 2.0, &mut dotted);
        // Half the dots of the same circle, every other one: no two
        // neighbours are both drawn.
        assert_eq!(dotted.len(), solid.len().div_ceil(2));
        assert!(dotted.iter().all(|d| solid.contains(d)));
        for w in dotted.windows(2) {
            let (a, b) = (w[0], w[1]);
            assert!((a.0 - b.0).abs() + (a.1 - b.1).abs() > 1, "{a:?} {b:?}");
        }
    }

    #[test]
    fn circle_dots_lie_on_the_radius() {
        let mut d = Vec::new();
        Mark::candidate(Point::new(0.0, 0.0), 5.0).dots(20.0, 20.0, 2.0, &mut d);
        assert!(d.len() > 40);
        for &(i, j) in &d {
            let r = ((i as f64 + 0.5 - 20.0).powi(2) + (j as f64 + 0.5 - 20.0).powi(2)).sqrt();
            assert!((r - 10.0).abs() < 1.0, "{i},{j} at {r}");
        }
    }

    #[test]
    fn the_crosshair_leaves_its_pixel_visible() {
        // Zoom 4: the pixel centred at dot 10.0 covers dots 8..=11.
        let mut d = Vec::new();
        Mark::crosshair(Point::new(0.0, 0.0)).dots(10.0, 10.0, 4.0, &mut d);
        for i in 8..12 {
            for j in 8..12 {
                assert!(!d.contains(&(i, j)), "{i},{j} covered");
            }
        }
        assert!(d.contains(&(7, 10)) && d.contains(&(12, 10)));
        assert!(d.contains(&(10, 7)) && d.contains(&(10, 12)));
        // Binned (a pixel smaller than a dot): the centre dot stays free,
        // its four neighbours carry the arms.
        let mut d = Vec::new();
        Mark::crosshair(Point::new(0.0, 0.0)).dots(5.3, 5.6, 0.25, &mut d);
        assert!(!d.contains(&(5, 5)));
        for n in [(4, 5), (6, 5), (5, 4), (5, 6)] {
            assert!(d.contains(&n), "{n:?} in {d:?}");
        }
        assert_eq!(d.len(), 12);
    }

    #[test]
    fn plus_is_centred() {
        let mut d = Vec::new();
        Mark::centroid(Point::new(0.0, 0.0)).dots(5.5, 5.5, 1.0, &mut d);
        assert!(d.contains(&(5, 5)) && d.contains(&(3, 5)) && d.contains(&(5, 7)));
        assert!(!d.contains(&(4, 4)));
    }
}
