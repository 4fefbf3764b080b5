//! Blank pixels: NaN or infinite values (a pipeline's bad-pixel mask, BLANK
//! in an integer image) repaired like hot pixels, each by the median of its
//! finite 8 neighbours.
//!
//! A blank pixel with no finite neighbour (inside a blank patch) takes the
//! median of its neighbours once they are repaired: the patch is filled from
//! its edge inwards, one ring at a time, each ring from the values before
//! it, so the result does not depend on the order pixels are visited. Every
//! pixel is visited a bounded number of times: the cost is linear in the
//! image size. Too many blanks (more than the reader's
//! `max_blank_fraction`) and there is no frame to repair: the caller
//! refuses it.

/// Median of a few values (mean of the middle two for an even count).
fn median(v: &mut [f32]) -> f32 {
    v.sort_unstable_by(f32::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        ((v[n / 2 - 1] as f64 + v[n / 2] as f64) / 2.0) as f32
    }
}

/// The 8-neighbours of pixel `i` of an `nx`-wide, `ny`-tall image.
fn neighbours(i: usize, nx: usize, ny: usize) -> impl Iterator<Item = usize> {
    let (x, y) = ((i % nx) as isize, (i / nx) as isize);
    (-1..=1isize)
        .flat_map(move |dy| (-1..=1isize).map(move |dx| (x + dx, y + dy)))
        .filter(move |&(xx, yy)| {
            (xx, yy) != (x, y) && xx >= 0 && yy >= 0 && xx < nx as isize && yy < ny as isize
        })
        .map(move |(xx, yy)| yy as usize * nx + xx as usize)
}

/// Replaces every non-finite pixel of the row-major `nx × ny` image. The
/// image must hold at least one finite pixel. Returns how many were
/// replaced.
pub(super) fn repair(pixels: &mut [f32], nx: usize, ny: usize) -> usize {
    let mut blank: Vec<bool> = pixels.iter().map(|v| !v.is_finite()).collect();
    let total = blank.iter().filter(|&&b| b).count();
    if total == 0 || total == pixels.len() {
        return 0;
    }
    let mut queued = vec![false; pixels.len()];
    // The first ring: blank pixels with a finite neighbour.
    let mut ring: Vec<usize> = (0..pixels.len())
        .filter(|&i| blank[i] && neighbours(i, nx, ny).any(|j| !blank[j]))
        .collect();
    for &i in &ring {
        queued[i] = true;
    }
    let mut fixed = 0;
    let mut vals = [0f32; 8];
    while !ring.is_empty() {
        let values: Vec<f32> = ring
            .iter()
            .map(|&i| {
                let mut n = 0;
                for j in neighbours(i, nx, ny) {
                    if !blank[j] {
                        vals[n] = pixels[j];
                        n += 1;
                    }
                }
                median(&mut vals[..n])
            })
            .collect();
        for (&i, v) in ring.iter().zip(values) {
            pixels[i] = v;
            blank[i] = false;
        }
        fixed += ring.len();
        let mut next = Vec::new();
        for &i in &ring {
            for j in neighbours(i, nx, ny) {
                if blank[j] && !queued[j] {
                    queued[j] = true;
                    next.push(j);
                }
            }
        }
        ring = next;
    }
    fixed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lone_blank_takes_its_neighbours_median() {
        #[rustfmt::skip]
        let mut px = vec![
            1.0, 2.0, 3.0,
            4.0, f32::NAN, 6.0,
            7.0, 8.0, 100.0,
        ];
        assert_eq!(repair(&mut px, 3, 3), 1);
        // Median of 1 2 3 4 6 7 8 100 = (4 + 6) / 2.
        assert_eq!(px[4], 5.0);
    }

    #[test]
    fn a_blank_patch_fills_from_its_edge() {
        let (nx, ny) = (7, 7);
        let mut px: Vec<f32> = (0..nx * ny).map(|_| 10.0).collect();
        for y in 1..6 {
            for x in 1..6 {
                px[y * nx + x] = f32::INFINITY;
            }
        }
        px[0] = 20.0;
        assert_eq!(repair(&mut px, nx, ny), 25);
        assert!(px.iter().all(|v| v.is_finite()));
        // The corner next to the 20 takes the median of 20 and two 10s.
        assert_eq!(px[nx + 1], 10.0);
        assert_eq!(px[3 * nx + 3], 10.0);
    }
}
