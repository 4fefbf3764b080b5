//! The 1-D kernels of the scale space and scipy's border rule, shared by
//! the exact path (`log`) and the single-precision one (`fastspace`):
//! Gaussian (order 0) and second-derivative (order 2) taps built as scipy's
//! `_gaussian_kernel1d` builds them (numpy's pairwise sum included), and
//! the 'reflect' border.

/// Gaussian (order 0) and second-derivative (order 2) kernels for one σ,
/// as scipy's `_gaussian_kernel1d` builds them; half kernels, `w[k]` is
/// the weight at offset ±k.
#[derive(Clone, Debug)]
pub(crate) struct Kernels {
    pub r: usize,
    pub g0: Vec<f64>,
    pub g2: Vec<f64>,
}

impl Kernels {
    pub(crate) fn new(sigma: f32) -> Self {
        // lw = int(truncate·sd + 0.5) with sd = float(sigma).
        let r = (4.0 * sigma as f64 + 0.5) as usize;
        // sigma is a numpy float32 scalar: sigma² and −0.5/sigma² in float32,
        // times the integer x² array in float64.
        let s2 = sigma * sigma;
        let c = (-0.5f32 / s2) as f64;
        let n = 2 * r + 1;
        let phi: Vec<f64> = (0..n)
            .map(|i| {
                let x = i as i64 - r as i64;
                (c * (x * x) as f64).exp()
            })
            .collect();
        let sum = pairwise_sum(&phi);
        let full0: Vec<f64> = phi.iter().map(|p| p / sum).collect();
        // q(x) = p + x²·p², p = −1/σ² (double of the float32 σ²).
        let p = 1.0 / -(s2 as f64);
        let pp = p * p;
        let g0: Vec<f64> = full0[r..].to_vec();
        let g2: Vec<f64> = (0..=r)
            .map(|k| {
                let x2 = (k * k) as f64;
                (p + x2 * pp) * full0[r + k]
            })
            .collect();
        Self { r, g0, g2 }
    }
}

/// numpy's pairwise summation for a short contiguous float64 array.
fn pairwise_sum(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        return a.iter().fold(0.0, |s, v| s + v);
    }
    if n > 128 {
        let half = (n / 2) & !7;
        return pairwise_sum(&a[..half]) + pairwise_sum(&a[half..]);
    }
    let mut r = [0.0f64; 8];
    r.copy_from_slice(&a[..8]);
    let mut i = 8;
    while i < n - n % 8 {
        for j in 0..8 {
            r[j] += a[i + j];
        }
        i += 8;
    }
    let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    while i < n {
        res += a[i];
        i += 1;
    }
    res
}

/// scipy's 'reflect' border: index `i` of a line of length `n`
/// (d c b a | a b c d | d c b a ...).
#[inline]
pub(crate) fn reflect(i: isize, n: usize) -> usize {
    let n2 = 2 * n as isize;
    let m = i.rem_euclid(n2);
    if m >= n as isize {
        (n2 - 1 - m) as usize
    } else {
        m as usize
    }
}
