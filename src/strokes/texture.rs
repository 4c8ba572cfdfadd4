//! Local texture statistics of the Lab lightness: variance (eq. 6), Shannon entropy (eq. 7),
//! transparency alpha and particle density rho (eq. 8) (paper section II.A.3).
//!
//! Takes L = L* / 100 in [0, 1] as a plane and a square window of odd side (clipped at the image
//! border, so border windows hold fewer pixels), gives per pixel:
//! - `variance`: (1/|W|) sum (L - mu)^2 from box sums of L and L^2 over f64 integral images;
//! - `entropy`: H = -sum p_k log2 p_k over a `bins`-bin histogram of L in the window, in bits,
//!   from a histogram slid along each row (one column added, one removed per step; a pixel pair
//!   that falls in the same bin cancels without touching the histogram). Sum c log2 c is kept in
//!   exact fixed point from a table, so the running value never drifts;
//! - `alpha` = 1 / (1 + exp(-kappa1 (sqrt(variance) - tau1))) and
//!   `density` = H / log2(bins) * alpha.
//!
//! `super::reference` recounts every window per pixel; the tests compare both.

use rayon::prelude::*;

use super::filter::ROWS_PER_TASK;

/// Local variance with a window of side `win` (odd), clipped at the borders.
pub(crate) fn local_variance(l: &[f32], w: usize, h: usize, win: usize) -> Vec<f32> {
    let n = w * h;
    let mut out = vec![0.0f32; n];
    if n == 0 {
        return out;
    }
    let r = win / 2;
    let stride = w + 1;
    // Integral images of (L - 0.5) and (L - 0.5)^2: centring keeps the f64 sums small.
    let mut s1 = vec![0.0f64; stride * (h + 1)];
    let mut s2 = vec![0.0f64; stride * (h + 1)];
    s1[stride..]
        .par_chunks_mut(stride)
        .zip(s2[stride..].par_chunks_mut(stride))
        .zip(l.par_chunks(w))
        .for_each(|((a, b), row)| {
            let (mut p, mut q) = (0.0f64, 0.0f64);
            for (x, &v) in row.iter().enumerate() {
                let c = v as f64 - 0.5;
                p += c;
                q += c * c;
                a[x + 1] = p;
                b[x + 1] = q;
            }
        });
    for y in 1..=h {
        let (prev, cur) = s1.split_at_mut(y * stride);
        let prev = &prev[(y - 1) * stride..];
        for (c, p) in cur[..stride].iter_mut().zip(prev) {
            *c += p;
        }
        let (prev, cur) = s2.split_at_mut(y * stride);
        let prev = &prev[(y - 1) * stride..];
        for (c, p) in cur[..stride].iter_mut().zip(prev) {
            *c += p;
        }
    }
    out.par_chunks_mut(w).enumerate().for_each(|(y, orow)| {
        let y0 = y.saturating_sub(r);
        let y1 = (y + r + 1).min(h);
        let (t, b) = (y0 * stride, y1 * stride);
        for (x, o) in orow.iter_mut().enumerate() {
            let x0 = x.saturating_sub(r);
            let x1 = (x + r + 1).min(w);
            let cnt = ((x1 - x0) * (y1 - y0)) as f64;
            let a = s1[b + x1] - s1[t + x1] - s1[b + x0] + s1[t + x0];
            let q = s2[b + x1] - s2[t + x1] - s2[b + x0] + s2[t + x0];
            let m = a / cnt;
            *o = (q / cnt - m * m).max(0.0) as f32;
        }
    });
    out
}

/// Histogram bin of L in [0, 1] (values outside are clamped).
#[inline]
pub(crate) fn bin_of(v: f32, bins: usize) -> u8 {
    let b = (v * bins as f32) as isize; // NaN -> 0
    b.clamp(0, bins as isize - 1) as u8
}

/// Fixed-point scale of the c log2 c table.
const FIX: f64 = 4_294_967_296.0; // 2^32

/// Local Shannon entropy (bits) with a window of side `win` (odd), `bins` gray levels (<= 256).
pub(crate) fn local_entropy(l: &[f32], w: usize, h: usize, win: usize, bins: usize) -> Vec<f32> {
    let n = w * h;
    let mut out = vec![0.0f32; n];
    if n == 0 {
        return out;
    }
    let r = win / 2;
    let qb: Vec<u8> = l.par_iter().map(|&v| bin_of(v, bins)).collect();
    let maxc = win * win;
    // f[c] = round(c log2 c * 2^32); step[c] = f[c + 1] - f[c].
    let f: Vec<i64> = (0..=maxc + 1)
        .map(|c| {
            if c < 2 {
                0
            } else {
                ((c as f64) * (c as f64).log2() * FIX).round() as i64
            }
        })
        .collect();
    let step: Vec<i64> = f.windows(2).map(|p| p[1] - p[0]).collect();
    let log2n: Vec<f32> = (0..=maxc)
        .map(|c| (c.max(1) as f64).log2() as f32)
        .collect();
    out.par_chunks_mut(w * ROWS_PER_TASK)
        .enumerate()
        .for_each(|(ci, chunk)| {
            let mut hist = vec![0u16; bins];
            for (j, orow) in chunk.chunks_mut(w).enumerate() {
                let y = ci * ROWS_PER_TASK + j;
                let y0 = y.saturating_sub(r);
                let y1 = (y + r + 1).min(h);
                let rows = y1 - y0;
                hist.iter_mut().for_each(|c| *c = 0);
                let mut s: i64 = 0;
                let add = |hist: &mut [u16], b: u8, s: &mut i64| {
                    let c = &mut hist[b as usize];
                    *s += step[*c as usize];
                    *c += 1;
                };
                let x1 = (r + 1).min(w);
                for yy in y0..y1 {
                    for &b in &qb[yy * w..yy * w + x1] {
                        add(&mut hist, b, &mut s);
                    }
                }
                let mut cols = x1;
                for x in 0..w {
                    let cnt = rows * cols;
                    orow[x] = (log2n[cnt] - (s as f64 / FIX) as f32 / cnt as f32).max(0.0);
                    // Slide to x + 1: remove column x - r, add column x + r + 1.
                    let rem = (x >= r).then(|| x - r);
                    let ins = (x + r + 1 < w).then(|| x + r + 1);
                    match (rem, ins) {
                        (Some(xr), Some(xi)) => {
                            for yy in y0..y1 {
                                let (br, bi) = (qb[yy * w + xr], qb[yy * w + xi]);
                                if br != bi {
                                    let c = &mut hist[br as usize];
                                    *c -= 1;
                                    s -= step[*c as usize];
                                    let c = &mut hist[bi as usize];
                                    s += step[*c as usize];
                                    *c += 1;
                                }
                            }
                        }
                        (Some(xr), None) => {
                            for yy in y0..y1 {
                                let c = &mut hist[qb[yy * w + xr] as usize];
                                *c -= 1;
                                s -= step[*c as usize];
                            }
                            cols -= 1;
                        }
                        (None, Some(xi)) => {
                            for yy in y0..y1 {
                                add(&mut hist, qb[yy * w + xi], &mut s);
                            }
                            cols += 1;
                        }
                        (None, None) => {}
                    }
                }
            }
        });
    out
}

/// alpha = sigmoid(kappa1 (sqrt(variance) - tau1)) and rho = H / log2(bins) * alpha (eq. 8).
pub(crate) fn alpha_density(
    variance: &[f32],
    entropy: &[f32],
    kappa1: f32,
    tau1: f32,
    bins: usize,
) -> (Vec<f32>, Vec<f32>) {
    let n = variance.len();
    let mut alpha = vec![0.0f32; n];
    let mut dens = vec![0.0f32; n];
    let inv_hmax = 1.0 / (bins as f32).log2().max(1e-6);
    const CH: usize = 4096;
    alpha
        .par_chunks_mut(CH)
        .zip(dens.par_chunks_mut(CH))
        .zip(variance.par_chunks(CH).zip(entropy.par_chunks(CH)))
        .for_each(|((a, d), (v, e))| {
            for i in 0..a.len() {
                let s = v[i].sqrt();
                let al = 1.0 / (1.0 + (-kappa1 * (s - tau1)).exp());
                a[i] = al;
                d[i] = (e[i] * inv_hmax).min(1.0) * al;
            }
        });
    (alpha, dens)
}
