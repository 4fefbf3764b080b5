//! Where the image is locally constant: a voxel whose whole kernel window
//! holds one value has a Laplacian of Gaussian of exactly zero, so it is
//! no blob.
//!
//! scipy's truncated kernels do not sum to exactly zero (the sampled second
//! derivative of a Gaussian cut at 4σ sums to −7·10⁻⁵ at σ = 1 and
//! −1.9·10⁻⁴ at σ ≈ 2.1), so on a plateau (a flat or saturated frame,
//! BSCALE = 0) the response is a residue times the plateau's level: 1.4·10⁻⁴
//! to 1.7·10⁻³ per ADU over the default σ 1–6, i.e. up to 56 ADU at 32768
//! and 112 ADU at 65535, above the 30 ADU threshold. It is constant over a
//! plane, so every voxel of the plane with the largest residue equals its
//! neighbourhood maximum. skimage
//! reports each as a blob, and pruning them costs the square of their
//! number. The windows are tested only for candidates with an equal
//! neighbour in their plane (never the case on a frame with noise), with
//! summed-area tables of the differences between adjacent pixels built on
//! first need: O(1) per test, O(image) once.

use std::sync::OnceLock;

/// Summed-area tables of "differs from the next pixel" along rows and
/// along columns, `(ny + 1) × (nx + 1)`, built on first use.
pub(crate) struct Flat<'a> {
    img: &'a [f32],
    nx: usize,
    ny: usize,
    tables: OnceLock<(Vec<u32>, Vec<u32>)>,
}

impl<'a> Flat<'a> {
    pub(crate) fn new(img: &'a [f32], nx: usize, ny: usize) -> Self {
        Self {
            img,
            nx,
            ny,
            tables: OnceLock::new(),
        }
    }

    fn tables(&self) -> &(Vec<u32>, Vec<u32>) {
        self.tables.get_or_init(|| {
            let (nx, ny, img) = (self.nx, self.ny, self.img);
            let w = nx + 1;
            let mut h = vec![0u32; w * (ny + 1)];
            let mut v = vec![0u32; w * (ny + 1)];
            for y in 0..ny {
                let (mut rh, mut rv) = (0u32, 0u32);
                for x in 0..nx {
                    let p = img[y * nx + x];
                    rh += (x + 1 < nx && img[y * nx + x + 1] != p) as u32;
                    rv += (y + 1 < ny && img[(y + 1) * nx + x] != p) as u32;
                    h[(y + 1) * w + x + 1] = h[y * w + x + 1] + rh;
                    v[(y + 1) * w + x + 1] = v[y * w + x + 1] + rv;
                }
            }
            (h, v)
        })
    }

    /// Sum of a table over rows `y0..y1` and columns `x0..x1` (half open).
    fn sum(t: &[u32], w: usize, (y0, y1): (usize, usize), (x0, x1): (usize, usize)) -> u32 {
        t[y1 * w + x1] + t[y0 * w + x0] - t[y0 * w + x1] - t[y1 * w + x0]
    }

    /// Whether every pixel within `r` of (y, x) (the window clipped to the
    /// image, which scipy's 'reflect' border only repeats) is equal.
    pub(crate) fn constant_around(&self, y: usize, x: usize, r: usize) -> bool {
        let (h, v) = self.tables();
        let w = self.nx + 1;
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(self.ny));
        let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(self.nx));
        // Horizontal differences between columns x0..x1−1, vertical ones
        // between rows y0..y1−1.
        Self::sum(h, w, (y0, y1), (x0, x1 - 1)) == 0 && Self::sum(v, w, (y0, y1 - 1), (x0, x1)) == 0
    }

    /// Whether candidate (y, x) of scale radius `r` is a plateau voxel:
    /// `tied` says whether a neighbour in its plane has the same response
    /// (cheap, checked first), then the window is tested.
    pub(crate) fn is_plateau(&self, y: usize, x: usize, r: usize, tied: bool) -> bool {
        tied && self.constant_around(y, x, r)
    }
}

/// Whether every pixel equals the first.
pub(crate) fn is_constant(img: &[f32]) -> bool {
    img.first().is_none_or(|&a| img.iter().all(|&v| v == a))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_are_constant_only_where_every_pixel_is_equal() {
        let (nx, ny) = (9, 7);
        let mut img = vec![5.0f32; nx * ny];
        img[3 * nx + 8] = 6.0; // one pixel on the right edge
        let f = Flat::new(&img, nx, ny);
        assert!(f.constant_around(3, 2, 2));
        assert!(!f.constant_around(3, 5, 3)); // reaches x = 8
        assert!(f.constant_around(3, 4, 3)); // x 1..=7
        assert!(!f.constant_around(0, 8, 3)); // reaches y = 3
        assert!(f.constant_around(0, 0, 2));
        assert!(!f.constant_around(6, 6, 100));
        assert!(is_constant(&[1.0, 1.0]) && !is_constant(&[1.0, 2.0]));
    }
}
