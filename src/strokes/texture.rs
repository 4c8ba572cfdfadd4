//! Local texture statistics of the Lab lightness: variance (eq. 6), Shannon entropy (eq. 7),
//! transparency alpha and particle density rho (eq. 8) (paper section II.A.3).
//!
//! Takes L = L* / 100 in [0, 1] as a plane and a square window of odd side (clipped at the image
//! border, so border windows hold fewer pixels), gives per pixel:
//! - `variance`: (1/|W|) sum (L - mu)^2 from f64 box sums of L and L^2 (running sums);
//! - `entropy`: H = -sum p_k log2 p_k over a `bins`-bin histogram of L in the window, in bits,
//!   from sliding histograms: per-column histograms move down the image one row at a time and
//!   the window histogram moves along the row by adding one column histogram and removing one
//!   (no recount per pixel);
//! - `alpha` = 1 / (1 + exp(-kappa1 (sqrt(variance) - tau1))) and
//!   `density` = H / log2(bins) * alpha.
//!
//! `super::reference` recounts every window per pixel; the tests compare both.

use rayon::prelude::*;

/// Local variance with a window of side `win` (odd), clipped at the borders.
///
/// Box sums of L and L^2 (centred on 0.5 to keep them small) in f64: running column sums move
/// down the image one row at a time (whole-row vector adds), and a running sum along each row
/// turns them into window sums. Rows are split into bands, one rayon task each.
pub(crate) fn local_variance(l: &[f32], w: usize, h: usize, win: usize) -> Vec<f32> {
    let n = w * h;
    let mut out = vec![0.0f32; n];
    if n == 0 {
        return out;
    }
    let r = win / 2;
    let inv: Vec<f64> = (0..=win * win).map(|c| 1.0 / c.max(1) as f64).collect();
    let tasks = 4 * rayon::current_num_threads().max(1);
    let band = h.div_ceil(tasks).max(16);
    out.par_chunks_mut(w * band)
        .enumerate()
        .for_each(|(bi, chunk)| {
            let ys = bi * band;
            let mut c1 = vec![0.0f64; w];
            let mut c2 = vec![0.0f64; w];
            let add_row = |c1: &mut [f64], c2: &mut [f64], yy: usize, sign: f64| {
                for ((a, b), &v) in c1.iter_mut().zip(c2.iter_mut()).zip(&l[yy * w..yy * w + w]) {
                    let c = v as f64 - 0.5;
                    *a += sign * c;
                    *b += sign * c * c;
                }
            };
            let (mut y0, mut y1) = (ys.saturating_sub(r), (ys + r + 1).min(h));
            for yy in y0..y1 {
                add_row(&mut c1, &mut c2, yy, 1.0);
            }
            for (j, orow) in chunk.chunks_mut(w).enumerate() {
                let y = ys + j;
                let (ny0, ny1) = (y.saturating_sub(r), (y + r + 1).min(h));
                if ny0 > y0 {
                    add_row(&mut c1, &mut c2, y0, -1.0);
                }
                if ny1 > y1 {
                    add_row(&mut c1, &mut c2, y1, 1.0);
                }
                (y0, y1) = (ny0, ny1);
                let rows = y1 - y0;
                let (mut s1, mut s2) = (0.0f64, 0.0f64);
                let first = (r + 1).min(w);
                for x in 0..first {
                    s1 += c1[x];
                    s2 += c2[x];
                }
                let mut cols = first;
                for x in 0..w {
                    let ic = inv[rows * cols];
                    let m = s1 * ic;
                    orow[x] = (s2 * ic - m * m).max(0.0) as f32;
                    if x + r + 1 < w {
                        s1 += c1[x + r + 1];
                        s2 += c2[x + r + 1];
                        cols += 1;
                    }
                    if x >= r {
                        s1 -= c1[x - r];
                        s2 -= c2[x - r];
                        cols -= 1;
                    }
                }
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

/// Local Shannon entropy (bits) with a window of side `win` (odd), `bins` gray levels (<= 256).
///
/// Rows are split into bands (one rayon task each). A band keeps one histogram per column over
/// the window's rows, moved down by one pixel removal and one addition per column and row; the
/// window histogram slides along the row by adding the entering column's histogram and
/// subtracting the leaving one (bin-wise vector adds), and H = log2 N - (1/N) sum c log2 c with
/// c log2 c from a table.
pub(crate) fn local_entropy(l: &[f32], w: usize, h: usize, win: usize, bins: usize) -> Vec<f32> {
    let n = w * h;
    let mut out = vec![0.0f32; n];
    if n == 0 {
        return out;
    }
    let r = win / 2;
    let qb: Vec<u8> = l.par_iter().map(|&v| bin_of(v, bins)).collect();
    let maxc = win * win;
    // c log2 c in 16.16 fixed point: the window sum stays below N log2 N * 2^16 < 2^32 for
    // N <= 63^2; an integer sum has no serial float-add latency chain.
    // Indexed by a u16 count, so a 65536-entry table needs no bounds checks.
    let mut clogc: Box<[u32; 65536]> = vec![0u32; 65536]
        .into_boxed_slice()
        .try_into()
        .expect("65536 entries");
    for (c, v) in clogc.iter_mut().enumerate().take(maxc + 1).skip(2) {
        *v = ((c as f64) * (c as f64).log2() * 65536.0).round() as u32;
    }
    let inv_n: Vec<f32> = (0..=maxc).map(|c| 1.0 / c.max(1) as f32).collect();
    let tasks = 4 * rayon::current_num_threads().max(1);
    let band = h.div_ceil(tasks).max(16);
    out.par_chunks_mut(w * band)
        .enumerate()
        .for_each(|(bi, chunk)| {
            let ys = bi * band;
            let mut col = vec![0u16; w * bins];
            let mut kh = vec![0u16; bins];
            let (mut y0, mut y1) = (ys.saturating_sub(r), (ys + r + 1).min(h));
            for yy in y0..y1 {
                for (x, &b) in qb[yy * w..yy * w + w].iter().enumerate() {
                    col[x * bins + b as usize] += 1;
                }
            }
            for (j, orow) in chunk.chunks_mut(w).enumerate() {
                let y = ys + j;
                let (ny0, ny1) = (y.saturating_sub(r), (y + r + 1).min(h));
                if ny0 > y0 {
                    for (x, &b) in qb[y0 * w..y0 * w + w].iter().enumerate() {
                        col[x * bins + b as usize] -= 1;
                    }
                }
                if ny1 > y1 {
                    for (x, &b) in qb[y1 * w..y1 * w + w].iter().enumerate() {
                        col[x * bins + b as usize] += 1;
                    }
                }
                (y0, y1) = (ny0, ny1);
                let row = EntropyRow {
                    col: &col,
                    bins,
                    r,
                    rows: y1 - y0,
                    clogc: &clogc,
                    inv_n: &inv_n,
                };
                entropy_row(&row, &mut kh, orow);
            }
        });
    out
}

/// Inputs of one row of the sliding entropy.
struct EntropyRow<'a> {
    /// Column histograms, `bins` counts per column.
    col: &'a [u16],
    bins: usize,
    r: usize,
    /// Rows in the (clipped) window.
    rows: usize,
    clogc: &'a [u32; 65536],
    /// 1 / N per window count N.
    inv_n: &'a [f32],
}

#[inline(always)]
fn entropy_row_body(e: &EntropyRow, kh: &mut [u16], orow: &mut [f32]) {
    let (w, bins, r) = (orow.len(), e.bins, e.r);
    kh.fill(0);
    let first = (r + 1).min(w);
    for x in 0..first {
        for (k, &c) in kh.iter_mut().zip(&e.col[x * bins..x * bins + bins]) {
            *k += c;
        }
    }
    let mut cols = first;
    for x in 0..w {
        let cnt = e.rows * cols;
        // Four independent partial sums (bins is a multiple of nothing in particular).
        let mut acc = [0u32; 4];
        let mut chunks = kh.chunks_exact(4);
        for q in &mut chunks {
            acc[0] += e.clogc[q[0] as usize];
            acc[1] += e.clogc[q[1] as usize];
            acc[2] += e.clogc[q[2] as usize];
            acc[3] += e.clogc[q[3] as usize];
        }
        for &c in chunks.remainder() {
            acc[0] += e.clogc[c as usize];
        }
        let s = acc[0] + acc[1] + acc[2] + acc[3];
        // H = (N log2 N - sum c log2 c) / N, both sums from the same table, so a window of one
        // gray level gives exactly 0.
        let diff = e.clogc[cnt].saturating_sub(s);
        orow[x] = diff as f32 * (1.0 / 65536.0) * e.inv_n[cnt];
        if x + r + 1 < w {
            let a = &e.col[(x + r + 1) * bins..(x + r + 2) * bins];
            for (k, &c) in kh.iter_mut().zip(a) {
                *k = k.wrapping_add(c);
            }
            cols += 1;
        }
        if x >= r {
            let b = &e.col[(x - r) * bins..(x - r + 1) * bins];
            for (k, &c) in kh.iter_mut().zip(b) {
                *k = k.wrapping_sub(c);
            }
            cols -= 1;
        }
    }
}

fn entropy_row(e: &EntropyRow, kh: &mut [u16], orow: &mut [f32]) {
    // No AVX2 variant: gathers made the table lookups slower than scalar loads (measured).
    entropy_row_body(e, kh, orow)
}

/// alpha = sigmoid(kappa1 (sqrt(variance) - tau1)) and rho = H / log2(bins) * alpha (eq. 8).
pub(crate) fn alpha_density(
    variance: &[f32],
    entropy: &[f32],
    kappa1: f32,
    tau1: f32,
    bins: usize,
    cpu: crate::cpu::CpuLevel,
) -> (Vec<f32>, Vec<f32>) {
    let n = variance.len();
    let mut alpha = vec![0.0f32; n];
    let mut dens = vec![0.0f32; n];
    let inv_hmax = 1.0 / (bins as f32).log2().max(1e-6);
    const CH: usize = 4096;
    let avx2 = cpu.fma();
    alpha
        .par_chunks_mut(CH)
        .zip(dens.par_chunks_mut(CH))
        .zip(variance.par_chunks(CH).zip(entropy.par_chunks(CH)))
        .for_each(|((a, d), (v, e))| {
            let p = AlphaParams {
                kappa1,
                tau1,
                inv_hmax,
            };
            alpha_chunk(a, d, v, e, p, avx2)
        });
    (alpha, dens)
}

#[derive(Clone, Copy)]
struct AlphaParams {
    kappa1: f32,
    tau1: f32,
    inv_hmax: f32,
}

#[inline(always)]
fn alpha_body(a: &mut [f32], d: &mut [f32], v: &[f32], e: &[f32], p: AlphaParams) {
    let n = a.len().min(d.len()).min(v.len()).min(e.len());
    let (a, d, v, e) = (&mut a[..n], &mut d[..n], &v[..n], &e[..n]);
    for i in 0..n {
        let s = v[i].sqrt();
        let al = 1.0 / (1.0 + fast_exp(-p.kappa1 * (s - p.tau1)));
        a[i] = al;
        d[i] = (e[i] * p.inv_hmax).min(1.0) * al;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn alpha_avx2(a: &mut [f32], d: &mut [f32], v: &[f32], e: &[f32], p: AlphaParams) {
    alpha_body(a, d, v, e, p)
}

fn alpha_chunk(a: &mut [f32], d: &mut [f32], v: &[f32], e: &[f32], p: AlphaParams, avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only true when AVX2 and FMA were detected on this CPU.
        return unsafe { alpha_avx2(a, d, v, e, p) };
    }
    let _ = avx2;
    alpha_body(a, d, v, e, p)
}

/// e^x for f32, branch-free (vectorizes): 2^n e^f with n = round(x / ln 2), |f| <= ln(2) / 2,
/// and a degree-7 Taylor polynomial for e^f (relative error < 2e-7 before rounding). Inputs are
/// clamped to [-87, 88] (NaN to -87), so the result is always finite and positive.
#[inline]
pub fn fast_exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
                                     // max / min (not clamp) so that NaN maps to a bound.
    #[allow(clippy::manual_clamp)]
    let x = x.max(-87.0).min(88.0);
    let n = (x * LOG2E + ROUND) - ROUND;
    let f = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + f * (1.0
            + f * (0.5
                + f * (1.0 / 6.0
                    + f * (1.0 / 24.0
                        + f * (1.0 / 120.0 + f * (1.0 / 720.0 + f * (1.0 / 5040.0)))))));
    let scale = f32::from_bits(((n as i32 + 127) as u32) << 23);
    p * scale
}
