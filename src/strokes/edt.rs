//! Exact Euclidean distance transform (thickness field T, paper section II.A.2).
//!
//! Takes a binary mask, gives for every pixel the Euclidean distance (pixels) to the nearest
//! pixel where the mask is 0 (0 on those pixels; `f32::INFINITY` everywhere when the mask has no
//! 0 pixel), the convention of `scipy.ndimage.distance_transform_edt`. Linear time after
//! Felzenszwalb & Huttenlocher ("Distance transforms of sampled functions", 2012): a 1D pass
//! down every column (for a binary input the 1D transform is the distance to the nearest 0 in
//! //! the column, found by a downward and an upward scan that run over whole rows at once), then
//! the 1D squared transform of those values along every row by the lower envelope of parabolas
//! (rows in parallel). Blocks of 32 pixels whose distances are bounded by 48 take an exact
//! windowed minimum instead, which vectorizes. Squared distances are exact integers (i64, or
//! f32 below 2^24).

use ndarray::Array2;
use rayon::prelude::*;

use crate::cpu::CpuLevel;

/// Euclidean distance from every pixel to the nearest 0 pixel of `mask` (see the module docs).
pub fn edt(mask: &Array2<u8>) -> Array2<f32> {
    let (h, w) = mask.dim();
    let m: Vec<u8> = match mask.as_slice() {
        Some(s) => s.to_vec(),
        None => mask.iter().copied().collect(),
    };
    Array2::from_shape_vec((h, w), edt_slice(&m, w, h, CpuLevel::detect())).expect("shape matches")
}

/// Column distance of a column without any 0 pixel.
const BIG: u32 = 1 << 30;

/// "No zero pixel in the column" for the squared 1D values: larger than any real squared
/// distance (images are at most 2^31 pixels a side), small enough that sums never overflow.
const FAR: i64 = 1 << 62;

pub(crate) fn edt_slice(mask: &[u8], w: usize, h: usize, cpu: CpuLevel) -> Vec<f32> {
    let n = w * h;
    if n == 0 {
        return Vec::new();
    }
    // Pass 1: vertical distance (in rows) to the nearest 0 in the column: a downward and an
    // upward scan, each a whole-row vector operation, then squared into f64.
    let mut d = vec![0u32; n];
    for y in 0..h {
        let row = &mask[y * w..y * w + w];
        if y == 0 {
            for (o, &m) in d[..w].iter_mut().zip(row) {
                *o = if m == 0 { 0 } else { BIG };
            }
        } else {
            let (prev, cur) = d.split_at_mut(y * w);
            let prev = &prev[(y - 1) * w..];
            for ((o, &p), &m) in cur[..w].iter_mut().zip(prev).zip(row) {
                *o = if m == 0 { 0 } else { (p + 1).min(BIG) };
            }
        }
    }
    for y in (0..h.saturating_sub(1)).rev() {
        let (cur, next) = d.split_at_mut((y + 1) * w);
        let cur = &mut cur[y * w..];
        for (o, &b) in cur.iter_mut().zip(&next[..w]) {
            *o = (*o).min(b + 1);
        }
    }
    // Pass 2: squared 1D transform along every row, rows in parallel. Blocks of a row whose
    // pixels all have a near zero take an exact windowed minimum (vectorized); the lower
    // envelope of parabolas serves the rest of the row when any block needs it.
    let avx2 = cpu.fma();
    let mut out = vec![0.0f32; n];
    out.par_chunks_mut(w).zip(d.par_chunks(w)).for_each_init(
        || Scratch {
            f: vec![0; w],
            v: vec![0; w],
            zn: vec![0; w + 1],
            zd: vec![0; w + 1],
            dst: vec![0; w],
            pad: vec![f32::INFINITY; w + 2 * PAD],
            bound: vec![0; w],
        },
        |sc, (orow, drow)| row_transform(sc, drow, orow, avx2),
    );
    out
}

/// Pixels per block of the windowed path.
const BLOCK: usize = 32;
/// Largest window radius of the windowed path (and the padding of its row copy). A block of
/// radius R costs 2R + 1 vector passes over the block; the envelope costs a fixed but branchy
/// ~30 cycles per pixel.
const PAD: usize = 48;

/// One row of pass 2: squared column distances `g` in, distances out.
fn row_transform(sc: &mut Scratch, g: &[u32], out: &mut [f32], avx2: bool) {
    let w = g.len();
    // bound[x] = min_x' |x - x'| + g(x') >= the true distance of x (triangle inequality), so the
    // nearest zero of x lies within bound[x] columns: two running-minimum scans.
    let mut run = BIG;
    for (b, &v) in sc.bound.iter_mut().zip(g) {
        run = (run.saturating_add(1)).min(v);
        *b = run;
    }
    run = BIG;
    for (b, &v) in sc.bound.iter_mut().zip(g).rev() {
        run = (run.saturating_add(1)).min(v);
        *b = (*b).min(run);
    }
    for (p, &v) in sc.pad[PAD..PAD + w].iter_mut().zip(g) {
        *p = if v >= BIG {
            f32::INFINITY
        } else {
            (v as f32) * (v as f32)
        };
    }
    let mut envelope_done = false;
    for x0 in (0..w).step_by(BLOCK) {
        let x1 = (x0 + BLOCK).min(w);
        let r = sc.bound[x0..x1].iter().copied().max().unwrap_or(0);
        if (r as usize) <= PAD {
            window_block(&sc.pad, &mut out[x0..x1], x0, r as usize, avx2);
        } else {
            if !envelope_done {
                for (f, &v) in sc.f.iter_mut().zip(g) {
                    *f = if v >= BIG { FAR } else { v as i64 * v as i64 };
                }
                dt1d_sq(sc);
                envelope_done = true;
            }
            for (o, &d2) in out[x0..x1].iter_mut().zip(&sc.dst[x0..x1]) {
                *o = if d2 >= FAR { f32::INFINITY } else { d2 as f32 };
            }
        }
    }
    for o in out.iter_mut() {
        *o = o.sqrt();
    }
}

/// Squared distances of pixels `x0..x0 + out.len()` by direct minimum over `|dx| <= r`:
/// `d^2(x) = min dx^2 + g(x + dx)^2`. Exact: the nearest zero is at most r columns away, and the
/// values are integers below 2^24, which f32 holds exactly.
fn window_block(pad: &[f32], out: &mut [f32], x0: usize, r: usize, avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only true when AVX2 and FMA were detected on this CPU.
        return unsafe { window_block_avx2(pad, out, x0, r) };
    }
    let _ = avx2;
    window_block_body(pad, out, x0, r)
}

#[inline(always)]
fn window_block_body(pad: &[f32], out: &mut [f32], x0: usize, r: usize) {
    let n = out.len();
    let c = PAD + x0;
    out.copy_from_slice(&pad[c..c + n]);
    for dx in 1..=r {
        let d2 = (dx * dx) as f32;
        let (left, right) = (&pad[c - dx..c - dx + n], &pad[c + dx..c + dx + n]);
        for ((o, &l), &rr) in out.iter_mut().zip(left).zip(right) {
            *o = o.min(d2 + l.min(rr));
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn window_block_avx2(pad: &[f32], out: &mut [f32], x0: usize, r: usize) {
    window_block_body(pad, out, x0, r)
}

/// Per-row buffers of the 1D transform.
struct Scratch {
    /// Sampled function (squared column distances; `FAR` = no 0 in the column).
    f: Vec<i64>,
    /// Apex positions of the parabolas of the lower envelope.
    v: Vec<usize>,
    /// Envelope breakpoints z[k] = zn[k] / zd[k] (zd > 0), kept as exact integer fractions.
    zn: Vec<i64>,
    zd: Vec<i64>,
    /// Result: squared distances.
    dst: Vec<i64>,
    /// Squared column distances as f32, padded by `PAD` infinities on each side.
    pad: Vec<f32>,
    /// Upper bound of every pixel's distance (running minimum of |dx| + g).
    bound: Vec<u32>,
}

/// 1D squared distance transform `dst[q] = min_p (q - p)^2 + f[p]` (Felzenszwalb-Huttenlocher).
/// The breakpoints are compared as integer cross products, so there is no division and no
/// rounding: every squared distance is exact.
fn dt1d_sq(sc: &mut Scratch) {
    let Scratch {
        f, v, zn, zd, dst, ..
    } = sc;
    let n = f.len();
    let mut k: usize = 0;
    let mut any = false;
    for q in 0..n {
        if f[q] >= FAR {
            continue;
        }
        if !any {
            any = true;
            v[0] = q;
            continue;
        }
        let fq = f[q] + (q * q) as i64;
        loop {
            let p = v[k];
            let num = fq - (f[p] + (p * p) as i64);
            let den = 2 * (q - p) as i64;
            // Pop while the new breakpoint s = num / den lies at or before z[k] (z[0] = -inf).
            if k > 0 && num * zd[k] <= zn[k] * den {
                k -= 1;
            } else {
                k += 1;
                v[k] = q;
                zn[k] = num;
                zd[k] = den;
                break;
            }
        }
    }
    if !any {
        dst.iter_mut().for_each(|d| *d = FAR);
        return;
    }
    let mut j = 0usize;
    for q in 0..n {
        // Advance while z[j + 1] < q (z[k + 1] = +inf).
        while j < k && zn[j + 1] < q as i64 * zd[j + 1] {
            j += 1;
        }
        let p = v[j];
        let dq = q as i64 - p as i64;
        dst[q] = dq * dq + f[p];
    }
}
