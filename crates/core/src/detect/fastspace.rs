//! The single-precision scale space behind [`blob_log`]'s screen, written
//! for AVX-512 with fused multiply-add (the generic code in [`log`] serves
//! other CPUs).
//!
//! Per σ it is the arithmetic of the generic fast path: the order-0 and
//! order-2 vertical passes share the folded sums `I[y−k] + I[y+k]`, the
//! horizontal passes `A = g₀ ∗ V₂` and `B = g₂ ∗ V₀` fold theirs, each
//! output accumulated in float32, then `−σ²(A + B)`. Only the evaluation
//! order of each output's sum differs, and the rounding-error bound
//! [`fast_tolerance`] holds for any order of the r + 1 folded products.
//!
//! What makes it fast is the memory order. The rows are split between the
//! cores (each does every σ on its share), in bands of 16 rows. A band's
//! vertical passes run over strips of 64 columns (eight accumulators of 16
//! lanes hide the FMA latency; a strip's 2r + 16 source rows stay in L1),
//! from a copy of the image with 64-byte aligned rows. Each 16×16 tile of
//! their output is transposed in registers, so that the horizontal passes
//! also run along aligned vectors, lanes being the band's 16 rows; the
//! 'reflect' border becomes a copy of whole vectors, and the results are
//! transposed back into the planes' rows.
//!
//! What makes it faster is not doing what cannot matter. Before a band's
//! horizontal passes, each 16-column tile gets an upper bound of its
//! response from the vertical passes alone (`tile_bounds`: the maxima of
//! V₀, −V₀ and −V₂ over the tile's rows, weighted by the horizontal taps);
//! a tile bounded below the caller's level is left at −∞. The level is
//! the threshold less three tolerances, so a left-out voxel is provably not
//! above the threshold in scipy's arithmetic, and neither a peak nor a
//! neighbour that could stop one. While storing, each row marks its
//! 16-column groups above the floor, so that the peak screen visits only
//! those. The shares run on `core::forkjoin`'s helpers: a thread started
//! per frame was woken too late to help.
//!
//! [`blob_log`]: super::log::blob_log
//! [`log`]: super::log
//! [`fast_tolerance`]: super::log::fast_tolerance

use super::kernels::{Kernels, reflect};

/// Rows per band: the lanes of one register.
const BAND: usize = 16;
/// Columns per vertical strip: four registers.
const STRIP: usize = 64;

/// Whether this CPU runs the kernels here (AVX-512F and FMA).
pub(crate) fn supported() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// One σ's kernels in float32 (weights rounded from scipy's double ones).
struct Taps {
    r: usize,
    g0: Vec<f32>,
    g2: Vec<f32>,
    /// −σ² (float32): `(A + B)·(−σ²)` is `−(A + B)·σ²` bit for bit.
    neg_s2: f32,
    /// The tile bound's weights over the offsets −r..=r (index d is the
    /// offset plus r), zero-padded to whole registers: max(−g₂, 0),
    /// max(g₂, 0) and g₀, for max V₀, max −V₀ and max −V₂.
    bound_w: [Vec<f32>; 3],
}

/// Sixteen floats on a 64-byte boundary.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Block([f32; 16]);

/// What every worker reads.
struct Shared<'a> {
    /// The image, rows padded to an odd number of blocks of 16 floats.
    img: &'a [Block],
    nx: usize,
    ny: usize,
    taps: Vec<Taps>,
    rmax: usize,
    /// `reflect(i − rmax, ny)·` (padded row length) for i in 0..ny + 2·rmax.
    row_off: Vec<usize>,
    /// `reflect(c − rmax, nx)` for c in 0..nx + 2·rmax + 64.
    col_src: Vec<usize>,
    /// Tiles whose bound is below this are not computed (−∞ when none).
    skip_below: f32,
    /// The level of the groups marked in a part's `hits`.
    floor: f32,
}

/// Offset of column 0 in a stored cube row; columns −1 and nx hold the
/// 'nearest' border (copies of columns 0 and nx − 1) for the peak screen.
const OFF: usize = 16;

/// Buffers kept between calls on one thread (allocating them afresh each
/// frame costs more than filling them: the pages come back zeroed from
/// the kernel every time).
#[derive(Default)]
struct Scratch {
    img: Vec<Block>,
    /// Each worker's cube, in blocks so that its rows (whose lengths are
    /// whole blocks) start on cache lines: a 64-byte store then touches
    /// one line, not two.
    /// (One lock each, for the helper thread that fills it.)
    parts: Vec<std::sync::Mutex<Vec<Block>>>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

/// One worker's rows of the single-precision cube: rows `lo..hi` are its
/// own, and it also holds their neighbour rows `lo − 1` and `hi` (when in
/// the image), so that it can screen its rows for peaks by itself.
pub(crate) struct Part<'a> {
    cube: &'a [f32],
    pub nx: usize,
    pub ny: usize,
    pub ns: usize,
    /// Own rows.
    pub lo: usize,
    pub hi: usize,
    /// Stored rows (own rows and their neighbours).
    elo: usize,
    ehi: usize,
    stride: usize,
    /// Per plane and stored row, a bit per 16-column group holding a value
    /// above the job's floor (`words` words a row).
    hits: &'a [u64],
    words: usize,
    /// Extremes over the own rows of every plane.
    min: f32,
    max: f32,
    floor: f32,
}

impl Part<'_> {
    #[inline]
    fn row_start(&self, s: usize, y: usize) -> usize {
        (s * (self.ehi - self.elo) + (y - self.elo)) * self.stride + OFF
    }

    /// The row `y` (in `elo..ehi`) of plane `s`.
    #[inline]
    pub fn row(&self, s: usize, y: usize) -> &[f32] {
        let a = self.row_start(s, y);
        &self.cube[a..a + self.nx]
    }

    /// The value of voxel (row y, column x, scale s); y within one row of
    /// the own rows.
    #[inline]
    pub fn at(&self, s: usize, y: usize, x: usize) -> f32 {
        self.cube[self.row_start(s, y) + x]
    }

    /// Voxels of the own rows above the job's floor with no neighbour of
    /// their 3×3×3 neighbourhood ('nearest' edges) above `v + slack`:
    /// (row, col, scale, single-precision value), in (scale, row, col)
    /// order; and the minimum and maximum over the own rows of every plane.
    pub fn screen(&self, slack: f32) -> Screen {
        let mut out = Screen {
            candidates: Vec::new(),
            min: f32::INFINITY,
            max: f32::NEG_INFINITY,
        };
        #[cfg(target_arch = "x86_64")]
        // SAFETY: a `Part` only exists when `supported()`.
        unsafe {
            x86::screen(self, slack, &mut out)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let _ = slack;
        out
    }
}

/// What [`Part::screen`] finds.
pub(crate) struct Screen {
    /// (row, col, scale, single-precision value).
    pub candidates: Vec<(usize, usize, usize, f32)>,
    pub min: f32,
    pub max: f32,
}

/// Build the single-precision cube of `img` (row-major, `nx` columns) for
/// `sigmas` (`kernels`: their `Kernels`) with the rows split over `threads`
/// workers, and run `f` on each
/// worker's [`Part`] in that worker. Results in row order. Call only when
/// [`supported`]; `img` must be finite and non-empty.
///
/// Tiles of 16 × 16 voxels of one plane whose response is bounded below
/// `skip_below` from their vertical passes alone are not computed: they
/// hold −∞. The bound (see `tile_bounds`) is on the single-precision
/// horizontal passes in exact arithmetic, so a caller that wants the exact
/// cube below some level passes that level less three times the
/// single-precision tolerance (one for the passes, one for the bound's own
/// rounding, one for the margin it asks). `f32::NEG_INFINITY` computes
/// every tile.
pub(crate) fn with_parts<R: Send>(job: &Job, f: impl Fn(&Part) -> R + Sync) -> Vec<R> {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut scratch) => build(job, &f, &mut scratch),
        // Re-entered on this thread (f calling back): fresh buffers.
        Err(_) => build(job, &f, &mut Scratch::default()),
    })
}

/// What [`with_parts`] computes: the image (row-major, `nx` columns), the
/// σ and their kernels, the number of workers, and two levels.
pub(crate) struct Job<'a> {
    pub img: &'a [f32],
    pub nx: usize,
    pub ny: usize,
    pub sigmas: &'a [f32],
    pub kernels: &'a [Kernels],
    pub threads: usize,
    /// Tiles bounded below this are left out (−∞; `f32::NEG_INFINITY`:
    /// none).
    pub skip_below: f32,
    /// [`Part::screen`] looks at the 16-column groups of a row holding a
    /// value above this (`f32::INFINITY` when the screen is not used).
    pub floor: f32,
}

fn build<R: Send>(job: &Job, f: &(impl Fn(&Part) -> R + Sync), scratch: &mut Scratch) -> Vec<R> {
    let Job {
        img,
        nx,
        ny,
        sigmas,
        kernels,
        threads,
        skip_below,
        floor,
    } = *job;
    let taps: Vec<Taps> = sigmas
        .iter()
        .zip(kernels)
        .map(|(&s, k)| {
            let g0: Vec<f32> = k.g0.iter().map(|&w| w as f32).collect();
            let g2: Vec<f32> = k.g2.iter().map(|&w| w as f32).collect();
            let n = (2 * k.r + 1).div_ceil(16) * 16;
            let at = |w: &[f32], d: usize| w[d.abs_diff(k.r)];
            let weights = |pick: &dyn Fn(usize) -> f32| {
                (0..n)
                    .map(|d| if d <= 2 * k.r { pick(d) } else { 0.0 })
                    .collect()
            };
            let bound_w = [
                weights(&|d| (-at(&g2, d)).max(0.0)),
                weights(&|d| at(&g2, d).max(0.0)),
                weights(&|d| at(&g0, d)),
            ];
            Taps {
                r: k.r,
                g0,
                g2,
                neg_s2: -(s * s),
                bound_w,
            }
        })
        .collect();
    let rmax = taps.iter().map(|t| t.r).max().unwrap_or(0);
    // Rows of an odd number of cache lines: with a power-of-two row length
    // (1 KiB at 256 columns) the 2r + 16 rows a strip reads would share a
    // quarter of the L1 sets and evict each other.
    let blocks = nx.div_ceil(16);
    let bpr = blocks | 1;
    let stride = 16 * bpr;
    let Scratch { img: padded, parts } = scratch;
    padded.resize(bpr * ny, Block([0.0; 16]));
    for (prow, row) in padded.chunks_exact_mut(bpr).zip(img.chunks_exact(nx)) {
        let (full, tail) = row.split_at(nx / 16 * 16);
        for (b, c) in prow.iter_mut().zip(full.chunks_exact(16)) {
            b.0.copy_from_slice(c);
        }
        if !tail.is_empty() {
            let b = &mut prow[blocks - 1].0;
            b[..tail.len()].copy_from_slice(tail);
            b[tail.len()..].fill(0.0);
        }
        prow[blocks..].fill(Block([0.0; 16]));
    }
    let sh = Shared {
        img: padded,
        nx,
        ny,
        rmax,
        row_off: (0..ny + 2 * rmax)
            .map(|i| reflect(i as isize - rmax as isize, ny) * stride)
            .collect(),
        col_src: (0..nx + 2 * rmax + 64)
            .map(|c| reflect(c as isize - rmax as isize, nx))
            .collect(),
        taps,
        skip_below,
        floor,
    };
    let threads = threads.clamp(1, ny);
    let ranges: Vec<(usize, usize)> = (0..threads)
        .map(|t| (ny * t / threads, ny * (t + 1) / threads))
        .collect();
    if parts.len() < threads {
        parts.resize_with(threads, Default::default);
    }
    let parts = &parts[..threads];
    let run = |t: usize| match parts[t].lock() {
        Ok(mut buf) => work(&sh, ranges[t], &mut buf, f),
        Err(_) => work(&sh, ranges[t], &mut Vec::new(), f),
    };
    let mut results = crate::forkjoin::run(threads, run);
    // A helper only runs the loops of `work`; if one panicked, its rows
    // are redone on this thread (the same panic would surface here).
    for (t, r) in results.iter_mut().enumerate() {
        if r.is_none() {
            *r = Some(run(t));
        }
    }
    results.into_iter().flatten().collect()
}

/// One worker: its rows (and their neighbours) of every plane into `buf`,
/// then `f` on them.
fn work<R>(
    sh: &Shared,
    (lo, hi): (usize, usize),
    buf: &mut Vec<Block>,
    f: &impl Fn(&Part) -> R,
) -> R {
    let (nx, ny, ns) = (sh.nx, sh.ny, sh.taps.len());
    let elo = lo.saturating_sub(1);
    let ehi = (hi + 1).min(ny);
    let stride = nx.div_ceil(16) * 16 + 2 * OFF;
    let need = ns * (ehi - elo) * stride;
    if buf.len() * 16 < need {
        buf.resize(need.div_ceil(16), Block([0.0; 16]));
    }
    // SAFETY: a Block is 16 f32 with no padding.
    let buf: &mut [f32] =
        unsafe { std::slice::from_raw_parts_mut(buf.as_mut_ptr() as *mut f32, buf.len() * 16) };
    let words = nx.div_ceil(16).div_ceil(64);
    let mut hits = vec![0u64; ns * (ehi - elo) * words];
    #[cfg(target_arch = "x86_64")]
    // SAFETY: only reached when `supported()` (AVX-512F and FMA); `buf`
    // holds every stored row, `hits` every row's words.
    let extremes = unsafe { x86::compute(sh, (lo, hi), (elo, ehi), stride, buf, &mut hits) };
    #[cfg(not(target_arch = "x86_64"))]
    let extremes = (f32::INFINITY, f32::NEG_INFINITY);
    f(&Part {
        cube: buf,
        nx,
        ny,
        ns,
        lo,
        hi,
        elo,
        ehi,
        stride,
        hits: &hits,
        words,
        min: extremes.0,
        max: extremes.1,
        floor: sh.floor,
    })
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{BAND, OFF, Part, STRIP, Shared, Taps};
    use std::arch::x86_64::*;

    /// Lane mask of `valid` leading lanes (0..=16).
    #[inline(always)]
    fn mask(valid: usize) -> __mmask16 {
        ((1u32 << valid.min(16)) - 1) as __mmask16
    }

    /// Transpose 16 registers (rows) into 16 registers (columns).
    #[inline(always)]
    pub(super) fn transpose(r: &mut [__m512; 16]) {
        // SAFETY: register-only AVX-512F operations; callers are compiled
        // with the feature enabled.
        unsafe {
            let mut t = [_mm512_setzero_ps(); 16];
            for k in 0..8 {
                t[2 * k] = _mm512_unpacklo_ps(r[2 * k], r[2 * k + 1]);
                t[2 * k + 1] = _mm512_unpackhi_ps(r[2 * k], r[2 * k + 1]);
            }
            for q in 0..4 {
                let b = 4 * q;
                r[b] = _mm512_shuffle_ps::<0x44>(t[b], t[b + 2]);
                r[b + 1] = _mm512_shuffle_ps::<0xEE>(t[b], t[b + 2]);
                r[b + 2] = _mm512_shuffle_ps::<0x44>(t[b + 1], t[b + 3]);
                r[b + 3] = _mm512_shuffle_ps::<0xEE>(t[b + 1], t[b + 3]);
            }
            for h in 0..2 {
                let b = 8 * h;
                for i in 0..4 {
                    t[b + i] = _mm512_shuffle_f32x4::<0x88>(r[b + i], r[b + 4 + i]);
                    t[b + 4 + i] = _mm512_shuffle_f32x4::<0xDD>(r[b + i], r[b + 4 + i]);
                }
            }
            for i in 0..8 {
                r[i] = _mm512_shuffle_f32x4::<0x88>(t[i], t[8 + i]);
                r[8 + i] = _mm512_shuffle_f32x4::<0xDD>(t[i], t[8 + i]);
            }
        }
    }

    /// Transpose for tests: 16 rows of 16 floats.
    #[cfg(test)]
    #[target_feature(enable = "avx512f")]
    pub(super) fn transpose_rows(m: &mut [[f32; 16]; 16]) {
        let mut r = [_mm512_setzero_ps(); 16];
        for (ri, row) in r.iter_mut().zip(m.iter()) {
            // SAFETY: `row` holds 16 floats.
            *ri = unsafe { _mm512_loadu_ps(row.as_ptr()) };
        }
        transpose(&mut r);
        for (ri, row) in r.iter().zip(m.iter_mut()) {
            // SAFETY: as above.
            unsafe { _mm512_storeu_ps(row.as_mut_ptr(), *ri) };
        }
    }

    /// Rows `elo..ehi` of every plane into `buf` (plane s, row y at
    /// `((s·(ehi − elo) + y − elo)·stride + OFF`), with the 'nearest'
    /// border columns −1 and nx; in `hits` the 16-column groups above the
    /// floor. Returns the extremes over the own rows `lo..hi`.
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn compute(
        sh: &Shared,
        (lo, hi): (usize, usize),
        (elo, ehi): (usize, usize),
        stride: usize,
        buf: &mut [f32],
        hits: &mut [u64],
    ) -> (f32, f32) {
        let (nx, ny, rmax) = (sh.nx, sh.ny, sh.rmax);
        let words = nx.div_ceil(16).div_ceil(64);
        let vfloor = _mm512_set1_ps(sh.floor);
        let mut vmin = _mm512_set1_ps(f32::INFINITY);
        let mut vmax = _mm512_set1_ps(f32::NEG_INFINITY);
        let rows_all = ehi - elo;
        let nxs = nx.div_ceil(STRIP) * STRIP;
        // Transposed band rows: entry rmax + x holds column x of the band's
        // 16 rows; columns −r..0 and nx..nx + r hold the reflected border,
        // and the tail up to a whole strip (+ rmax) is read but unused.
        let len = nxs + 2 * rmax + 16;
        let zero = _mm512_setzero_ps();
        let mut t0 = vec![zero; len];
        let mut t2 = vec![zero; len];
        let mut tile0 = [[zero; 4]; BAND];
        let mut tile2 = [[zero; 4]; BAND];
        // Per column of a band: max V₀, max −V₀, max −V₂ over its rows.
        let skip = sh.skip_below > f32::NEG_INFINITY;
        let mut colstat = [
            vec![zero; nxs / 16],
            vec![zero; nxs / 16],
            vec![zero; nxs / 16],
        ];
        let wlen = nx.div_ceil(16) * 16 + 2 * rmax + 32;
        let mut win = [vec![0.0f32; wlen], vec![0.0f32; wlen], vec![0.0f32; wlen]];
        let mut bounds = vec![0.0f32; nx.div_ceil(16)];
        let neg_inf = _mm512_set1_ps(f32::NEG_INFINITY);
        let img = sh.img.as_ptr() as *const f32;
        let stride_img = nx.div_ceil(16) * 16;
        for (si, t) in sh.taps.iter().enumerate() {
            let plane = &mut buf[si * rows_all * stride..(si + 1) * rows_all * stride];
            for y0 in (elo..ehi).step_by(BAND) {
                let rows = (ehi - y0).min(BAND);
                for x0 in (0..nx).step_by(STRIP) {
                    let mut m = [0; 4];
                    for (i, mi) in m.iter_mut().enumerate() {
                        *mi = mask(nx.saturating_sub(x0 + 16 * i));
                    }
                    // A whole strip inside the padded rows: plain loads.
                    let full = x0 + STRIP <= stride_img;
                    for (i, (a0, a2)) in tile0.iter_mut().zip(tile2.iter_mut()).enumerate() {
                        if i < rows {
                            // SAFETY: `row_off` names rows of the padded
                            // image, whose rows hold every unmasked lane.
                            unsafe {
                                if full {
                                    vertical::<false>(sh, img, t, y0 + i, x0, m, a0, a2)
                                } else {
                                    vertical::<true>(sh, img, t, y0 + i, x0, m, a0, a2)
                                }
                            };
                        } else {
                            // Past the stored rows: never stored.
                            *a0 = [zero; 4];
                            *a2 = [zero; 4];
                        }
                    }
                    if skip {
                        for q in 0..4 {
                            let (mut hi0, mut lo0, mut lo2) =
                                (tile0[0][q], tile0[0][q], tile2[0][q]);
                            for i in 1..rows {
                                hi0 = _mm512_max_ps(hi0, tile0[i][q]);
                                lo0 = _mm512_min_ps(lo0, tile0[i][q]);
                                lo2 = _mm512_min_ps(lo2, tile2[i][q]);
                            }
                            let b = x0 / 16 + q;
                            colstat[0][b] = hi0;
                            colstat[1][b] = _mm512_sub_ps(zero, lo0);
                            colstat[2][b] = _mm512_sub_ps(zero, lo2);
                        }
                    }
                    for q in 0..4 {
                        let mut r0 = [zero; 16];
                        let mut r2 = [zero; 16];
                        for i in 0..BAND {
                            r0[i] = tile0[i][q];
                            r2[i] = tile2[i][q];
                        }
                        transpose(&mut r0);
                        transpose(&mut r2);
                        let o = rmax + x0 + 16 * q;
                        // Register stores (a slice copy would call memmove).
                        for (c, (&v0, &v2)) in r0.iter().zip(&r2).enumerate() {
                            // SAFETY: o + 16 ≤ len (o ≤ rmax + nxs − 16).
                            unsafe {
                                _mm512_store_ps(t0.as_mut_ptr().add(o + c) as *mut f32, v0);
                                _mm512_store_ps(t2.as_mut_ptr().add(o + c) as *mut f32, v2);
                            }
                        }
                    }
                }
                for k in 1..=t.r {
                    let (l, rr) = (rmax - k, rmax + nx - 1 + k);
                    t0[l] = t0[rmax + sh.col_src[l]];
                    t2[l] = t2[rmax + sh.col_src[l]];
                    t0[rr] = t0[rmax + sh.col_src[rr]];
                    t2[rr] = t2[rmax + sh.col_src[rr]];
                }
                if skip {
                    tile_bounds(sh, t, &colstat, &mut win, &mut bounds);
                }
                for x0 in (0..nx).step_by(16) {
                    if skip && bounds[x0 / 16] < sh.skip_below {
                        let m = mask(nx - x0);
                        for i in 0..rows {
                            let at = (y0 + i - elo) * stride + OFF + x0;
                            let dst = &mut plane[at..at + 16];
                            // SAFETY: `dst` holds 16 floats.
                            unsafe { _mm512_mask_storeu_ps(dst.as_mut_ptr(), m, neg_inf) };
                        }
                        if y0 < hi && y0 + rows > lo {
                            vmin = neg_inf;
                        }
                        continue;
                    }
                    let mut o = [zero; 16];
                    for c in (0..16).step_by(4) {
                        let a = rmax + x0 + c - t.r;
                        let v = horizontal4(t, &t0[a..], &t2[a..]);
                        for (d, &w) in o[c..c + 4].iter_mut().zip(&v) {
                            *d = w;
                        }
                    }
                    transpose(&mut o);
                    let m = mask(nx - x0);
                    let (word, bit) = (x0 / 16 / 64, 1u64 << (x0 / 16 % 64));
                    for (i, v) in o.iter().enumerate().take(rows) {
                        let y = y0 + i;
                        let at = (y - elo) * stride + OFF + x0;
                        let dst = &mut plane[at..at + 16];
                        // SAFETY: `dst` holds 16 floats.
                        unsafe { _mm512_mask_storeu_ps(dst.as_mut_ptr(), m, *v) };
                        if _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(m, *v, vfloor) != 0 {
                            hits[(si * rows_all + y - elo) * words + word] |= bit;
                        }
                        if (lo..hi).contains(&y) {
                            vmin = _mm512_mask_min_ps(vmin, m, vmin, *v);
                            vmax = _mm512_mask_max_ps(vmax, m, vmax, *v);
                        }
                    }
                }
                for i in 0..rows {
                    let row = &mut plane[(y0 + i - elo) * stride..(y0 + i - elo + 1) * stride];
                    row[OFF - 1] = row[OFF];
                    row[OFF + nx] = row[OFF + nx - 1];
                }
            }
        }
        let _ = ny;
        (_mm512_reduce_min_ps(vmin), _mm512_reduce_max_ps(vmax))
    }

    /// Upper bounds of the response on each 16-column tile of a band, from
    /// its vertical passes `V₀`, `V₂` alone: with `A = g₀ ∗ V₂` and
    /// `B = g₂ ∗ V₀` along the row, `−A ≤ Σ g₀(j)·max(−V₂)` and
    /// `−B ≤ Σ max(−g₂(j), 0)·max V₀ + Σ max(g₂(j), 0)·max(−V₀)`, each
    /// maximum taken over the tile's rows and the 16 columns at offset j.
    /// So the response σ²(−A − B) of every voxel of the tile is at most
    /// σ² times that sum (in exact arithmetic on the single-precision
    /// passes; its own rounding is far below the passes' tolerance).
    /// `colstat` holds, per column, max V₀, max −V₀ and max −V₂ over the
    /// band's rows.
    #[target_feature(enable = "avx512f,fma")]
    fn tile_bounds(
        sh: &Shared,
        t: &Taps,
        colstat: &[Vec<__m512>; 3],
        win: &mut [Vec<f32>; 3],
        bounds: &mut [f32],
    ) {
        let (r, rmax) = (t.r, sh.rmax);
        let n = t.bound_w[0].len();
        for (w, st) in win.iter_mut().zip(colstat) {
            // SAFETY: a __m512 is 16 f32 in memory.
            let cols: &[f32] =
                unsafe { std::slice::from_raw_parts(st.as_ptr() as *const f32, st.len() * 16) };
            // Entry e is column e − r (reflected); then, by doubling, the
            // maximum of entries e..e + 16 (valid for e ≤ len − 16, which
            // covers every entry read below).
            let len = (bounds.len() - 1) * 16 + n + 16;
            for (e, v) in w[..len].iter_mut().enumerate() {
                *v = cols[sh.col_src[e + rmax - r]];
            }
            for step in [1, 2, 4, 8] {
                for e in 0..len - step {
                    w[e] = w[e].max(w[e + step]);
                }
            }
        }
        let s2 = -t.neg_s2;
        for (k, b) in bounds.iter_mut().enumerate() {
            let mut acc = _mm512_setzero_ps();
            for (wt, w) in t.bound_w.iter().zip(win.iter()) {
                for c in (0..n).step_by(16) {
                    // SAFETY: 16k + n + 16 ≤ the window's length; the
                    // weights hold n floats.
                    unsafe {
                        let a = _mm512_loadu_ps(w.as_ptr().add(16 * k + c));
                        let g = _mm512_loadu_ps(wt.as_ptr().add(c));
                        acc = _mm512_fmadd_ps(a, g, acc);
                    }
                }
            }
            *b = _mm512_reduce_add_ps(acc) * s2;
        }
    }

    /// [`Part::screen`], sixteen columns at a time, over the groups the
    /// part's `hits` mark.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn screen(p: &Part, slack: f32, out: &mut super::Screen) {
        let (nx, ns) = (p.nx, p.ns);
        let vfloor = _mm512_set1_ps(p.floor);
        let vslack = _mm512_set1_ps(slack);
        let rows_all = p.ehi - p.elo;
        for s in 0..ns {
            let (s_lo, s_hi) = (s.saturating_sub(1), (s + 1).min(ns - 1));
            for y in p.lo..p.hi {
                let (y_lo, y_hi) = (y.saturating_sub(1), (y + 1).min(p.ny - 1));
                let c = p.row_start(s, y);
                let row = &p.cube[c..c + nx];
                let words = &p.hits[(s * rows_all + y - p.elo) * p.words..][..p.words];
                for (w, &word) in words.iter().enumerate() {
                    let mut bits = word;
                    while bits != 0 {
                        let x0 = 16 * (64 * w + bits.trailing_zeros() as usize);
                        bits &= bits - 1;
                        let valid = mask(nx - x0);
                        // SAFETY: a stored row holds OFF + 16·⌈nx/16⌉ + OFF
                        // floats from its start, so the neighbour loads
                        // (columns x0 − 1 .. x0 + 17) stay inside it.
                        unsafe {
                            let v = _mm512_loadu_ps(p.cube.as_ptr().add(c + x0));
                            let above = _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(valid, v, vfloor);
                            if above == 0 {
                                continue;
                            }
                            let mut m = v;
                            for ss in s_lo..=s_hi {
                                for yy in y_lo..=y_hi {
                                    let q = p.cube.as_ptr().add(p.row_start(ss, yy) + x0);
                                    m = _mm512_max_ps(m, _mm512_loadu_ps(q.sub(1)));
                                    m = _mm512_max_ps(m, _mm512_loadu_ps(q));
                                    m = _mm512_max_ps(m, _mm512_loadu_ps(q.add(1)));
                                }
                            }
                            let lim = _mm512_add_ps(v, vslack);
                            let mut ok = _mm512_mask_cmp_ps_mask::<_CMP_LE_OQ>(above, m, lim);
                            while ok != 0 {
                                let l = ok.trailing_zeros() as usize;
                                ok &= ok - 1;
                                out.candidates.push((y, x0 + l, s, row[x0 + l]));
                            }
                        }
                    }
                }
            }
        }
        out.min = p.min;
        out.max = p.max;
    }

    /// Order-0 and order-2 vertical passes of row `y`, columns x0..x0 + 64
    /// (lanes past the row masked off, giving 0).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn vertical<const MASKED: bool>(
        sh: &Shared,
        img: *const f32,
        t: &Taps,
        y: usize,
        x0: usize,
        m: [__mmask16; 4],
        o0: &mut [__m512; 4],
        o2: &mut [__m512; 4],
    ) {
        let base = img.wrapping_add(x0);
        let yy = y + sh.rmax;
        // SAFETY (whole body): row offsets index rows of the padded image;
        // masked lanes are never read.
        unsafe {
            let pc = base.wrapping_add(sh.row_off[yy]);
            let (w00, w20) = (_mm512_set1_ps(t.g0[0]), _mm512_set1_ps(t.g2[0]));
            let mut a0 = [_mm512_setzero_ps(); 4];
            let mut a2 = [_mm512_setzero_ps(); 4];
            for i in 0..4 {
                let c = load::<MASKED>(m[i], pc.wrapping_add(16 * i));
                a0[i] = _mm512_mul_ps(c, w00);
                a2[i] = _mm512_mul_ps(c, w20);
            }
            for j in (1..=t.r).rev() {
                let pa = base.wrapping_add(*sh.row_off.get_unchecked(yy - j));
                let pb = base.wrapping_add(*sh.row_off.get_unchecked(yy + j));
                let w0 = _mm512_set1_ps(*t.g0.get_unchecked(j));
                let w2 = _mm512_set1_ps(*t.g2.get_unchecked(j));
                for i in 0..4 {
                    let s = _mm512_add_ps(
                        load::<MASKED>(m[i], pa.wrapping_add(16 * i)),
                        load::<MASKED>(m[i], pb.wrapping_add(16 * i)),
                    );
                    a0[i] = _mm512_fmadd_ps(s, w0, a0[i]);
                    a2[i] = _mm512_fmadd_ps(s, w2, a2[i]);
                }
            }
            *o0 = a0;
            *o2 = a2;
        }
    }

    /// An aligned load of 16 floats, masked (zeroing) when `MASKED`.
    #[inline(always)]
    unsafe fn load<const MASKED: bool>(m: __mmask16, p: *const f32) -> __m512 {
        // SAFETY: the caller guarantees the unmasked lanes are readable and
        // `p` is 64-byte aligned.
        unsafe {
            if MASKED {
                _mm512_maskz_load_ps(m, p)
            } else {
                _mm512_load_ps(p)
            }
        }
    }

    /// Horizontal passes of four consecutive columns, lanes = the band's
    /// rows: `A = g₀ ∗ V₂`, `B = g₂ ∗ V₀`, returned as `(A + B)·(−σ²)`.
    /// `p0`, `p2` start r entries left of the first column.
    #[inline(always)]
    fn horizontal4(t: &Taps, p0: &[__m512], p2: &[__m512]) -> [__m512; 4] {
        let r = t.r;
        let (p0, p2) = (&p0[..2 * r + 4], &p2[..2 * r + 4]);
        // SAFETY: register arithmetic (AVX-512F, FMA: callers are compiled
        // with both); the slices were bounds-checked above.
        unsafe {
            let (wa0, wb0) = (_mm512_set1_ps(t.g0[0]), _mm512_set1_ps(t.g2[0]));
            let mut aa = [_mm512_setzero_ps(); 4];
            let mut ab = [_mm512_setzero_ps(); 4];
            for i in 0..4 {
                aa[i] = _mm512_mul_ps(*p2.get_unchecked(r + i), wa0);
                ab[i] = _mm512_mul_ps(*p0.get_unchecked(r + i), wb0);
            }
            // Sliding windows: entries r + i − j (left) and r + i + j
            // (right) of the four columns; one new load per side and tap.
            let mut l2 = [
                *p2.get_unchecked(0),
                *p2.get_unchecked(1),
                *p2.get_unchecked(2),
                *p2.get_unchecked(3),
            ];
            let mut l0 = [
                *p0.get_unchecked(0),
                *p0.get_unchecked(1),
                *p0.get_unchecked(2),
                *p0.get_unchecked(3),
            ];
            let mut h2 = [
                *p2.get_unchecked(2 * r),
                *p2.get_unchecked(2 * r + 1),
                *p2.get_unchecked(2 * r + 2),
                *p2.get_unchecked(2 * r + 3),
            ];
            let mut h0 = [
                *p0.get_unchecked(2 * r),
                *p0.get_unchecked(2 * r + 1),
                *p0.get_unchecked(2 * r + 2),
                *p0.get_unchecked(2 * r + 3),
            ];
            for j in (1..=r).rev() {
                let wa = _mm512_set1_ps(*t.g0.get_unchecked(j));
                let wb = _mm512_set1_ps(*t.g2.get_unchecked(j));
                for i in 0..4 {
                    aa[i] = _mm512_fmadd_ps(_mm512_add_ps(l2[i], h2[i]), wa, aa[i]);
                    ab[i] = _mm512_fmadd_ps(_mm512_add_ps(l0[i], h0[i]), wb, ab[i]);
                }
                // Entries r − j + 4 ≤ r + 3 and r + j − 1 ≥ r: in range.
                l2 = [l2[1], l2[2], l2[3], *p2.get_unchecked(r - j + 4)];
                l0 = [l0[1], l0[2], l0[3], *p0.get_unchecked(r - j + 4)];
                h2 = [*p2.get_unchecked(r + j - 1), h2[0], h2[1], h2[2]];
                h0 = [*p0.get_unchecked(r + j - 1), h0[0], h0[1], h0[2]];
            }
            let ns2 = _mm512_set1_ps(t.neg_s2);
            for i in 0..4 {
                aa[i] = _mm512_mul_ps(_mm512_add_ps(aa[i], ab[i]), ns2);
            }
            aa
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    #[test]
    fn transpose_16x16() {
        if !supported() {
            return;
        }
        let mut m = [[0.0f32; 16]; 16];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (16 * i + j) as f32;
            }
        }
        // SAFETY: AVX-512F checked above.
        unsafe { x86::transpose_rows(&mut m) };
        for (i, row) in m.iter().enumerate() {
            for (j, &v) in row.iter().enumerate() {
                assert_eq!(v, (16 * j + i) as f32, "({i}, {j})");
            }
        }
    }
}
