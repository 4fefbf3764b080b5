//! The matched-filter target point: where the fiber mode best overlaps the
//! star's light on the camera.
//!
//! The intensity centroid of an aberrated PSF is pulled by its halo and
//! asymmetric speckles, while the fiber couples the core (paper §3.1 names
//! this as one reason R stays below 1). Correlating the frame with the mode's
//! intensity profile |M|² = exp(−2r²/w²) (w = MFD/2) weights the light as the
//! fiber does; its peak, refined to sub-pixel by a parabola through the
//! neighbours on each axis, is the aim point.

use crate::frame::{Image, Point};

/// The correlation peak within `half` pixels of `near`, or `None` when the
/// window leaves the image or holds no signal.
pub fn peak_near(image: &Image, near: Point, mfd: f64, half: usize) -> Option<Point> {
    if !(near.x.is_finite() && near.y.is_finite()) || mfd <= 0.0 {
        return None;
    }
    let (ny, nx) = image.dim();
    let w = mfd / 2.0;
    // |M|² = exp(−2r²/w²) is a Gaussian of σ = w/2; 3σ holds 99% of it.
    let kr = (1.5 * w).ceil() as isize;
    let g: Vec<f64> = (-kr..=kr)
        .map(|d| (-2.0 * (d * d) as f64 / (w * w)).exp())
        .collect();
    let cx = near.x.round() as isize;
    let cy = near.y.round() as isize;
    let h = half as isize;
    let reach = h + kr + 1;
    if cx - reach < 0 || cy - reach < 0 || cx + reach >= nx as isize || cy + reach >= ny as isize {
        return None;
    }
    // Background: median of the outer ring of the search area.
    let mut ring = Vec::new();
    for y in (cy - reach)..=(cy + reach) {
        for x in (cx - reach)..=(cx + reach) {
            if (y - cy).abs() == reach || (x - cx).abs() == reach {
                ring.push(image[[y as usize, x as usize]] as f64);
            }
        }
    }
    ring.sort_by(f64::total_cmp);
    let bg = ring[ring.len() / 2];
    // Separable correlation over the (2h+3)² positions (one extra each side
    // for the parabola).
    let span = (2 * h + 3) as usize;
    let x0 = cx - h - 1;
    let y0 = cy - h - 1;
    let rows = span + 2 * kr as usize;
    let mut tmp = vec![0.0f64; rows * span];
    for (r, y) in ((y0 - kr)..(y0 - kr + rows as isize)).enumerate() {
        for j in 0..span {
            let xc = x0 + j as isize;
            let mut acc = 0.0;
            for (k, gk) in g.iter().enumerate() {
                let x = xc - kr + k as isize;
                acc += gk * (image[[y as usize, x as usize]] as f64 - bg);
            }
            tmp[r * span + j] = acc;
        }
    }
    let mut corr = vec![0.0f64; span * span];
    for i in 0..span {
        for j in 0..span {
            let mut acc = 0.0;
            for (k, gk) in g.iter().enumerate() {
                acc += gk * tmp[(i + k) * span + j];
            }
            corr[i * span + j] = acc;
        }
    }
    let (mut bi, mut bj, mut best) = (1, 1, f64::NEG_INFINITY);
    for i in 1..span - 1 {
        for j in 1..span - 1 {
            let c = corr[i * span + j];
            if c > best {
                best = c;
                bi = i;
                bj = j;
            }
        }
    }
    if !(best.is_finite() && best > 0.0) {
        return None;
    }
    let at = |i: usize, j: usize| corr[i * span + j];
    let dx = parabola(at(bi, bj - 1), at(bi, bj), at(bi, bj + 1));
    let dy = parabola(at(bi - 1, bj), at(bi, bj), at(bi + 1, bj));
    Some(Point::new(
        (x0 + bj as isize) as f64 + dx,
        (y0 + bi as isize) as f64 + dy,
    ))
}

/// Vertex offset of the parabola through (−1, a), (0, b), (1, c), in [−0.5, 0.5].
fn parabola(a: f64, b: f64, c: f64) -> f64 {
    let d = a - 2.0 * b + c;
    if d >= 0.0 {
        return 0.0;
    }
    (0.5 * (a - c) / d).clamp(-0.5, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn gaussian_spot(nx: usize, ny: usize, p: Point, sigma: f64) -> Image {
        Array2::from_shape_fn((ny, nx), |(y, x)| {
            let r2 = (x as f64 - p.x).powi(2) + (y as f64 - p.y).powi(2);
            (100.0 + 1000.0 * (-r2 / (2.0 * sigma * sigma)).exp()) as f32
        })
    }

    #[test]
    fn finds_a_symmetric_spot_at_sub_pixel_precision() {
        let truth = Point::new(40.3, 37.8);
        let img = gaussian_spot(80, 80, truth, 1.8);
        let p = peak_near(&img, Point::new(38.0, 39.0), 9.0, 6).unwrap();
        assert!(p.dist(truth) < 0.05, "{p:?}");
    }

    #[test]
    fn ignores_a_faint_halo_that_pulls_the_centroid() {
        // A core plus a broad one-sided wing: the centroid moves towards the
        // wing, the matched point stays on the core.
        let core = Point::new(40.0, 40.0);
        let mut img = gaussian_spot(80, 80, core, 1.8);
        for ((y, x), v) in img.indexed_iter_mut() {
            let r2 = (x as f64 - 47.0).powi(2) + (y as f64 - 40.0).powi(2);
            *v += (120.0 * (-r2 / (2.0 * 16.0)).exp()) as f32;
        }
        let p = peak_near(&img, core, 9.0, 6).unwrap();
        assert!(p.dist(core) < 0.35, "{p:?}");
        let (mut sx, mut sw) = (0.0, 0.0);
        for ((y, x), v) in img.indexed_iter() {
            if (x as f64 - 40.0).hypot(y as f64 - 40.0) < 8.0 {
                let w = (*v - 100.0) as f64;
                sx += w * x as f64;
                sw += w;
            }
        }
        assert!(sx / sw - 40.0 > 2.0 * (p.x - 40.0).abs());
    }

    #[test]
    fn refuses_windows_off_the_image() {
        let img = gaussian_spot(40, 40, Point::new(2.0, 2.0), 1.5);
        assert_eq!(peak_near(&img, Point::new(2.0, 2.0), 9.0, 6), None);
        assert_eq!(peak_near(&img, Point::new(f64::NAN, 2.0), 9.0, 6), None);
    }
}
