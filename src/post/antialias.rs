//! Edge-direction adaptive anti-aliasing (paper eq. 23-24).
//!
//! At a pixel whose Sobel luma gradient magnitude M exceeds the threshold, a 1-D neighbourhood
//! is laid along the gradient direction theta (across the edge), half-length
//! L = 1 + round((max_len - 1) * clamp((M - thr) / (1 - thr))) growing with the local contrast;
//! samples (bilinear) at offsets k in -L..=L get the weight of eq. 24,
//! exp(-k^2 / 2 sigma_s^2) exp(-|I(u) - I(x)|^2 / 2 sigma_c^2), and the pixel becomes their
//! weighted mean (eq. 23). Pixels under the threshold are copied unchanged.

use super::{check_rgb, PostOptions};
use crate::error::Result;
use crate::frame::RgbF32;
use rayon::prelude::*;

#[inline]
fn lum(p: &[f32]) -> f32 {
    0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]
}

#[inline(always)]
fn bilinear(img: &[f32], w: usize, h: usize, x: f32, y: f32) -> [f32; 3] {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let mut o = [0f32; 3];
    for (c, oc) in o.iter_mut().enumerate() {
        let a = img[(y0 * w + x0) * 3 + c] * (1.0 - fx) + img[(y0 * w + x1) * 3 + c] * fx;
        let b = img[(y1 * w + x0) * 3 + c] * (1.0 - fx) + img[(y1 * w + x1) * 3 + c] * fx;
        *oc = a * (1.0 - fy) + b * fy;
    }
    o
}

/// Half-length of the neighbourhood for gradient magnitude `m` (0 = pixel untouched).
#[inline]
fn half_len(m: f32, opts: &PostOptions) -> usize {
    if m <= opts.aa_threshold {
        return 0;
    }
    let s = ((m - opts.aa_threshold) / (1.0 - opts.aa_threshold).max(1e-6)).clamp(0.0, 1.0);
    1 + ((opts.aa_max_len - 1) as f32 * s).round() as usize
}

/// Anti-aliases `img` (eq. 23-24); see the module text.
pub fn antialias(img: &RgbF32, opts: &PostOptions) -> Result<RgbF32> {
    opts.validate()?;
    let (w, h) = check_rgb("image to anti-alias", img)?;
    let std = img.as_standard_layout();
    let src = std.as_slice().expect("standard layout");
    let y: Vec<f32> = src.par_chunks_exact(3).map(lum).collect();
    // Every row starts as a copy of the input (flat pixels stay bit-identical); rows in
    // parallel, so the copy and its page faults are spread over the threads too (no zero fill
    // first: each row is written whole by its copy).
    let mut out: Vec<f32> = Vec::with_capacity(src.len());
    let k = AaConsts {
        w,
        h,
        inv_s: 1.0 / (2.0 * opts.sigma_s * opts.sigma_s),
        inv_c: 1.0 / (2.0 * opts.sigma_c * opts.sigma_c),
    };
    out.spare_capacity_mut()[..src.len()]
        .par_chunks_mut(w * 3)
        .enumerate()
        .for_each(|(r, row)| {
            let inp = &src[r * w * 3..(r + 1) * w * 3];
            for (o, &v) in row.iter_mut().zip(inp) {
                o.write(v);
            }
            // SAFETY: every element of `row` was just written.
            let row =
                unsafe { std::slice::from_raw_parts_mut(row.as_mut_ptr() as *mut f32, row.len()) };
            #[cfg(target_arch = "x86_64")]
            if opts.cpu.fma() {
                // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
                unsafe { aa_row_fma(src, &y, opts, &k, r, row) };
                return;
            }
            aa_row(src, &y, opts, &k, r, row)
        });
    // SAFETY: the rows above wrote all src.len() elements.
    unsafe { out.set_len(src.len()) };
    Ok(RgbF32::from_shape_vec((h, w, 3), out).expect("shape"))
}

/// The per-call constants of [`aa_row`].
struct AaConsts {
    w: usize,
    h: usize,
    inv_s: f32,
    inv_c: f32,
}

/// Anti-aliases output row `r` (`row` holds the input row on entry) of the interleaved RGB
/// image `src` with luma `y`.
#[inline(always)]
fn aa_row(src: &[f32], y: &[f32], opts: &PostOptions, k: &AaConsts, r: usize, row: &mut [f32]) {
    for x in 0..k.w {
        aa_pixel(src, y, opts, k, r, x, row);
    }
}

/// Sobel gradient (gx, gy) of luma `y` at (x, r), borders replicated.
#[inline(always)]
fn sobel(y: &[f32], w: usize, h: usize, r: usize, x: usize) -> (f32, f32) {
    let (rm, rp) = (r.saturating_sub(1), (r + 1).min(h - 1));
    let (xm, xp) = (x.saturating_sub(1), (x + 1).min(w - 1));
    let p = |yy: usize, xx: usize| y[yy * w + xx];
    let gx = (p(rm, xp) + 2.0 * p(r, xp) + p(rp, xp)) - (p(rm, xm) + 2.0 * p(r, xm) + p(rp, xm));
    let gy = (p(rp, xm) + 2.0 * p(rp, x) + p(rp, xp)) - (p(rm, xm) + 2.0 * p(rm, x) + p(rm, xp));
    (gx, gy)
}

/// Pixel x of [`aa_row`].
#[inline(always)]
fn aa_pixel(
    src: &[f32],
    y: &[f32],
    opts: &PostOptions,
    k: &AaConsts,
    r: usize,
    x: usize,
    row: &mut [f32],
) {
    let AaConsts { w, h, inv_s, inv_c } = *k;
    let (gx, gy) = sobel(y, w, h, r, x);
    let m = 0.25 * (gx * gx + gy * gy).sqrt();
    let l = half_len(m, opts);
    if l == 0 {
        return;
    }
    let (nx, ny) = (gx / (4.0 * m), gy / (4.0 * m));
    let c0 = &src[(r * w + x) * 3..(r * w + x) * 3 + 3];
    let mut acc = [c0[0], c0[1], c0[2]];
    let mut wsum = 1.0;
    for k in 1..=l as i32 {
        for sgn in [-1.0f32, 1.0] {
            let d = sgn * k as f32;
            let q = bilinear(src, w, h, x as f32 + d * nx, r as f32 + d * ny);
            let dc = (q[0] - c0[0]).powi(2) + (q[1] - c0[1]).powi(2) + (q[2] - c0[2]).powi(2);
            let wt = (-(d * d) * inv_s - dc * inv_c).exp();
            acc[0] += wt * q[0];
            acc[1] += wt * q[1];
            acc[2] += wt * q[2];
            wsum += wt;
        }
    }
    for c in 0..3 {
        row[x * 3 + c] = acc[c] / wsum;
    }
}

/// Up to eight pixels of one row that [`aa_row_fma`] filters together: x, the Sobel gradient,
/// its magnitude and the half-length of the neighbourhood.
#[derive(Default)]
struct Batch {
    n: usize,
    x: [i32; 8],
    gx: [f32; 8],
    gy: [f32; 8],
    m: [f32; 8],
    l: [i32; 8],
}

impl Batch {
    /// Adds pixel x (with `l` = `half_len(m)` > 0); true when the batch is full.
    #[inline(always)]
    fn push(&mut self, x: usize, gx: f32, gy: f32, m: f32, l: usize) -> bool {
        let j = self.n;
        (self.x[j], self.gx[j], self.gy[j], self.m[j], self.l[j]) = (x as i32, gx, gy, m, l as i32);
        self.n += 1;
        self.n == 8
    }
}

/// [`aa_row`] with AVX2 and FMA: the Sobel magnitude of eight interior pixels at once (the
/// same operations in the same order, so the same values), the pixels above the threshold
/// collected into batches of eight and each batch filtered one pixel per lane
/// ([`aa_batch_fma`]); flat pixels are left unchanged. Differs from [`aa_row`] only through
/// the polynomial `exp` of the weights (relative error about 2e-7; unit test: within 2e-6).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn aa_row_fma(src: &[f32], y: &[f32], opts: &PostOptions, k: &AaConsts, r: usize, row: &mut [f32]) {
    use std::arch::x86_64::*;
    let (w, h) = (k.w, k.h);
    let (rm, rp) = (r.saturating_sub(1), (r + 1).min(h - 1));
    let (ym, y0, yp) = (
        &y[rm * w..rm * w + w],
        &y[r * w..r * w + w],
        &y[rp * w..rp * w + w],
    );
    let thr = _mm256_set1_ps(opts.aa_threshold);
    let two = _mm256_set1_ps(2.0);
    let mut batch = Batch::default();
    // One pixel by the scalar Sobel (the borders).
    let one = |x: usize, batch: &mut Batch, row: &mut [f32]| {
        let (gx, gy) = sobel(y, w, h, r, x);
        let m = 0.25 * (gx * gx + gy * gy).sqrt();
        let l = half_len(m, opts);
        if l > 0 && batch.push(x, gx, gy, m, l) {
            aa_batch_fma(src, k, r, batch, row);
        }
    };
    // Pixel 0 (left border) alone, then groups of eight with x - 1 and x + 8 inside the row.
    one(0, &mut batch, row);
    let mut x = 1;
    while x + 9 <= w {
        let (mut gxa, mut gya, mut ma) = ([0f32; 8], [0f32; 8], [0f32; 8]);
        // SAFETY: x - 1 >= 0 and x + 8 < w: every load reads 8 floats inside a row slice;
        // the stores write eight floats into eight-float arrays.
        let busy = unsafe {
            let ld = |s: &[f32], o: usize| _mm256_loadu_ps(s.as_ptr().add(o));
            let (a, b, c) = (ld(ym, x - 1), ld(ym, x), ld(ym, x + 1));
            let (d, e) = (ld(y0, x - 1), ld(y0, x + 1));
            let (f, g, i) = (ld(yp, x - 1), ld(yp, x), ld(yp, x + 1));
            let add = |p, q| _mm256_add_ps(p, q);
            let mul2 = |p| _mm256_mul_ps(two, p);
            // gx = (ym[x+1] + 2 y0[x+1] + yp[x+1]) - (ym[x-1] + 2 y0[x-1] + yp[x-1])
            let gx = _mm256_sub_ps(add(add(c, mul2(e)), i), add(add(a, mul2(d)), f));
            // gy = (yp[x-1] + 2 yp[x] + yp[x+1]) - (ym[x-1] + 2 ym[x] + ym[x+1])
            let gy = _mm256_sub_ps(add(add(f, mul2(g)), i), add(add(a, mul2(b)), c));
            let m = _mm256_mul_ps(
                _mm256_set1_ps(0.25),
                _mm256_sqrt_ps(add(_mm256_mul_ps(gx, gx), _mm256_mul_ps(gy, gy))),
            );
            _mm256_storeu_ps(gxa.as_mut_ptr(), gx);
            _mm256_storeu_ps(gya.as_mut_ptr(), gy);
            _mm256_storeu_ps(ma.as_mut_ptr(), m);
            // Not (m <= thr), NaN included: what `half_len` filters.
            _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NLE_UQ>(m, thr))
        };
        if busy != 0 {
            for j in 0..8 {
                if busy & (1 << j) != 0 {
                    let l = half_len(ma[j], opts);
                    if l > 0 && batch.push(x + j, gxa[j], gya[j], ma[j], l) {
                        aa_batch_fma(src, k, r, &mut batch, row);
                    }
                }
            }
        }
        x += 8;
    }
    while x < w {
        one(x, &mut batch, row);
        x += 1;
    }
    if batch.n > 0 {
        aa_batch_fma(src, k, r, &mut batch, row);
    }
}

/// The filter of [`aa_pixel`] for the pixels of a batch, one per lane (lanes past `n` repeat
/// the last pixel and are not stored): direction, the bilinear samples at offsets -1, 1, -2,
/// 2, ... (gathers), their eq. 24 weights (`exp` polynomial) and the weighted mean, each sum in
/// the scalar order. Empties the batch.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn aa_batch_fma(src: &[f32], k: &AaConsts, r: usize, b: &mut Batch, row: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = b.n;
    for j in n..8 {
        (b.x[j], b.gx[j], b.gy[j], b.m[j], b.l[j]) =
            (b.x[n - 1], b.gx[n - 1], b.gy[n - 1], b.m[n - 1], 0);
    }
    b.n = 0;
    let (w, h) = (k.w, k.h);
    // SAFETY: every load reads eight lanes of an eight-element array; the gathers read
    // (y w + x) 3 + c for x < w, y < h, c < 3 (positions clamped to the image), inside `src`
    // (w h 3 floats, checked by the caller's shapes).
    unsafe {
        let ldf = |a: &[f32; 8]| _mm256_loadu_ps(a.as_ptr());
        let ldi = |a: &[i32; 8]| _mm256_loadu_si256(a.as_ptr() as *const __m256i);
        let (gx, gy, m) = (ldf(&b.gx), ldf(&b.gy), ldf(&b.m));
        let xi = ldi(&b.x);
        let li = ldi(&b.l);
        let lmax = b.l.iter().copied().max().unwrap_or(0);
        let four_m = _mm256_mul_ps(_mm256_set1_ps(4.0), m);
        let (nx, ny) = (_mm256_div_ps(gx, four_m), _mm256_div_ps(gy, four_m));
        let xf = _mm256_cvtepi32_ps(xi);
        let rf = _mm256_set1_ps(r as f32);
        let three = _mm256_set1_epi32(3);
        let wi = _mm256_set1_epi32(w as i32);
        let base = src.as_ptr();
        let g = |idx: __m256i, c: i32| _mm256_i32gather_ps::<4>(base.add(c as usize), idx);
        let centre = _mm256_mullo_epi32(
            _mm256_add_epi32(_mm256_mullo_epi32(_mm256_set1_epi32(r as i32), wi), xi),
            three,
        );
        let c0 = [g(centre, 0), g(centre, 1), g(centre, 2)];
        let mut acc = c0;
        let mut wsum = _mm256_set1_ps(1.0);
        let (wm, hm) = (
            _mm256_set1_ps((w - 1) as f32),
            _mm256_set1_ps((h - 1) as f32),
        );
        let (wmi, hmi) = (
            _mm256_set1_epi32(w as i32 - 1),
            _mm256_set1_epi32(h as i32 - 1),
        );
        let one = _mm256_set1_ps(1.0);
        let ione = _mm256_set1_epi32(1);
        let zero = _mm256_setzero_ps();
        for kk in 1..=lmax {
            // Lanes whose neighbourhood reaches offset kk.
            let active = _mm256_castsi256_ps(_mm256_cmpgt_epi32(li, _mm256_set1_epi32(kk - 1)));
            for sgn in [-1.0f32, 1.0] {
                let d = sgn * kk as f32;
                let dv = _mm256_set1_ps(d);
                let sx = _mm256_add_ps(xf, _mm256_mul_ps(dv, nx));
                let sy = _mm256_add_ps(rf, _mm256_mul_ps(dv, ny));
                let xc = _mm256_min_ps(_mm256_max_ps(sx, zero), wm);
                let yc = _mm256_min_ps(_mm256_max_ps(sy, zero), hm);
                let (x0, y0) = (_mm256_cvttps_epi32(xc), _mm256_cvttps_epi32(yc));
                let x1 = _mm256_min_epi32(_mm256_add_epi32(x0, ione), wmi);
                let y1 = _mm256_min_epi32(_mm256_add_epi32(y0, ione), hmi);
                let fx = _mm256_sub_ps(xc, _mm256_cvtepi32_ps(x0));
                let fy = _mm256_sub_ps(yc, _mm256_cvtepi32_ps(y0));
                let (gxw, gyw) = (_mm256_sub_ps(one, fx), _mm256_sub_ps(one, fy));
                let at = |yy: __m256i, xx: __m256i| {
                    _mm256_mullo_epi32(_mm256_add_epi32(_mm256_mullo_epi32(yy, wi), xx), three)
                };
                let (i00, i01, i10, i11) = (at(y0, x0), at(y0, x1), at(y1, x0), at(y1, x1));
                let mut q = [zero; 3];
                for (c, qc) in q.iter_mut().enumerate() {
                    let c = c as i32;
                    let a =
                        _mm256_add_ps(_mm256_mul_ps(g(i00, c), gxw), _mm256_mul_ps(g(i01, c), fx));
                    let bb =
                        _mm256_add_ps(_mm256_mul_ps(g(i10, c), gxw), _mm256_mul_ps(g(i11, c), fx));
                    *qc = _mm256_add_ps(_mm256_mul_ps(a, gyw), _mm256_mul_ps(bb, fy));
                }
                let sq = |c: usize| {
                    let e = _mm256_sub_ps(q[c], c0[c]);
                    _mm256_mul_ps(e, e)
                };
                let dc = _mm256_add_ps(_mm256_add_ps(sq(0), sq(1)), sq(2));
                let e = _mm256_sub_ps(
                    _mm256_set1_ps(-(d * d) * k.inv_s),
                    _mm256_mul_ps(dc, _mm256_set1_ps(k.inv_c)),
                );
                let wt = _mm256_and_ps(crate::simd::exp256(e), active);
                for c in 0..3 {
                    acc[c] = _mm256_add_ps(acc[c], _mm256_mul_ps(wt, q[c]));
                }
                wsum = _mm256_add_ps(wsum, wt);
            }
        }
        let mut o = [[0f32; 8]; 3];
        for c in 0..3 {
            _mm256_storeu_ps(o[c].as_mut_ptr(), _mm256_div_ps(acc[c], wsum));
        }
        for (j, &xj) in b.x[..n].iter().enumerate() {
            let x = xj as usize;
            for c in 0..3 {
                row[x * 3 + c] = o[c][j];
            }
        }
    }
}

/// Plain reference of [`antialias`] (ndarray indexing, one pixel at a time, no threads).
pub fn antialias_reference(img: &RgbF32, opts: &PostOptions) -> Result<RgbF32> {
    opts.validate()?;
    let (w, h) = check_rgb("image to anti-alias", img)?;
    let yl = |yy: isize, xx: isize| {
        let (yy, xx) = (
            yy.clamp(0, h as isize - 1) as usize,
            xx.clamp(0, w as isize - 1) as usize,
        );
        0.299 * img[[yy, xx, 0]] + 0.587 * img[[yy, xx, 1]] + 0.114 * img[[yy, xx, 2]]
    };
    let samp = |sx: f32, sy: f32, c: usize| {
        let sx = sx.clamp(0.0, (w - 1) as f32);
        let sy = sy.clamp(0.0, (h - 1) as f32);
        let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (sx - x0 as f32, sy - y0 as f32);
        (1.0 - fy) * ((1.0 - fx) * img[[y0, x0, c]] + fx * img[[y0, x1, c]])
            + fy * ((1.0 - fx) * img[[y1, x0, c]] + fx * img[[y1, x1, c]])
    };
    let mut out = img.clone();
    for r in 0..h as isize {
        for x in 0..w as isize {
            let gx = yl(r - 1, x + 1) + 2.0 * yl(r, x + 1) + yl(r + 1, x + 1)
                - yl(r - 1, x - 1)
                - 2.0 * yl(r, x - 1)
                - yl(r + 1, x - 1);
            let gy = yl(r + 1, x - 1) + 2.0 * yl(r + 1, x) + yl(r + 1, x + 1)
                - yl(r - 1, x - 1)
                - 2.0 * yl(r - 1, x)
                - yl(r - 1, x + 1);
            let m = 0.25 * (gx * gx + gy * gy).sqrt();
            let l = half_len(m, opts) as i32;
            if l == 0 {
                continue;
            }
            let theta = gy.atan2(gx);
            let (ru, cu) = (r as usize, x as usize);
            let mut num = [0f32; 3];
            let mut den = 0f32;
            for k in -l..=l {
                let d = k as f32;
                let (sx, sy) = (x as f32 + d * theta.cos(), r as f32 + d * theta.sin());
                let q: Vec<f32> = (0..3).map(|c| samp(sx, sy, c)).collect();
                let dc: f32 = (0..3).map(|c| (q[c] - img[[ru, cu, c]]).powi(2)).sum();
                let wt = (-(d * d) / (2.0 * opts.sigma_s.powi(2))).exp()
                    * (-dc / (2.0 * opts.sigma_c.powi(2))).exp();
                for c in 0..3 {
                    num[c] += wt * q[c];
                }
                den += wt;
            }
            for c in 0..3 {
                out[[ru, cu, c]] = num[c] / den;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The batched AVX2 row kernel against the portable row: within 2e-6 (the polynomial
    /// `exp` of the weights), at the default and the longest neighbourhood; flat pixels
    /// untouched in both.
    #[test]
    fn aa_row_fma_matches_portable() {
        #[cfg(target_arch = "x86_64")]
        if crate::cpu::CpuLevel::detect().fma() {
            // Noisy (most pixels filtered) and nearly flat with one step (most groups skipped),
            // widths around the group size.
            for (w, h, noise) in [
                (53, 19, 500.0),
                (61, 7, 50000.0),
                (9, 3, 500.0),
                (10, 4, 1e5),
                (1, 2, 500.0),
                (2, 1, 500.0),
                (130, 5, 20.0),
            ] {
                let src: Vec<f32> = (0..w * h * 3)
                .map(|i| if (i / 3) % w > w / 2 { 0.8 } else { 0.1 } + ((i * 7919) % 97) as f32 / noise)
                .collect();
                let y: Vec<f32> = src.chunks_exact(3).map(lum).collect();
                for max_len in [3, 16] {
                    let opts = PostOptions {
                        aa_max_len: max_len,
                        aa_threshold: 0.05,
                        ..PostOptions::default()
                    };
                    let k = AaConsts {
                        w,
                        h,
                        inv_s: 1.0 / (2.0 * opts.sigma_s * opts.sigma_s),
                        inv_c: 1.0 / (2.0 * opts.sigma_c * opts.sigma_c),
                    };
                    let mut changed = 0;
                    for r in 0..h {
                        let inp = &src[r * w * 3..(r + 1) * w * 3];
                        let mut a = inp.to_vec();
                        let mut b = a.clone();
                        aa_row(&src, &y, &opts, &k, r, &mut a);
                        // SAFETY: AVX2 and FMA checked above.
                        unsafe { aa_row_fma(&src, &y, &opts, &k, r, &mut b) };
                        for (i, (p, q)) in a.iter().zip(&b).enumerate() {
                            assert!(
                                (p - q).abs() <= 2e-6,
                                "{w}x{h} L{max_len} ({}, {r}): {p} vs {q}",
                                i / 3
                            );
                            // Untouched in one means untouched in the other.
                            assert_eq!(
                                *p == inp[i],
                                *q == inp[i],
                                "{w}x{h} L{max_len} ({}, {r})",
                                i / 3
                            );
                            changed += (*p != inp[i]) as usize;
                        }
                    }
                    assert!(changed > 0 || w < 3, "{w}x{h}: nothing filtered");
                }
            }
        }
    }
}
