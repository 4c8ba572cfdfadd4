//! Exact Euclidean distance transform (thickness field T, paper section II.A.2).
//!
//! Takes a binary mask, gives for every pixel the Euclidean distance (pixels) to the nearest
//! pixel where the mask is 0 (0 on those pixels; `f32::INFINITY` everywhere when the mask has no
//! 0 pixel), the convention of `scipy.ndimage.distance_transform_edt`. Linear time after
//! Felzenszwalb & Huttenlocher ("Distance transforms of sampled functions", 2012): a 1D pass
//! down every column (for a binary input the 1D transform is the distance to the nearest 0 in
//! the column, found by two scans, run over column blocks in parallel), then the 1D squared
//! transform of those values along every row by the lower envelope of parabolas (rows in
//! parallel). Squared distances are exact integers held in f64.

use ndarray::Array2;
use rayon::prelude::*;

/// Euclidean distance from every pixel to the nearest 0 pixel of `mask` (see the module docs).
pub fn edt(mask: &Array2<u8>) -> Array2<f32> {
    let (h, w) = mask.dim();
    let m: Vec<u8> = match mask.as_slice() {
        Some(s) => s.to_vec(),
        None => mask.iter().copied().collect(),
    };
    Array2::from_shape_vec((h, w), edt_slice(&m, w, h)).expect("shape matches")
}

/// "No zero pixel in reach" for the squared 1D values: larger than any real squared distance.
const FAR: f64 = 1e30;

pub(crate) fn edt_slice(mask: &[u8], w: usize, h: usize) -> Vec<f32> {
    let n = w * h;
    if n == 0 {
        return Vec::new();
    }
    // Pass 1: vertical distance (in rows) to the nearest 0 in the column, as f64 squares.
    let mut col = vec![0.0f64; n];
    {
        // Column blocks: each task owns a range of columns and scans all rows for them.
        const BLK: usize = 64;
        let blocks: Vec<(usize, usize)> = (0..w)
            .step_by(BLK)
            .map(|x0| (x0, (x0 + BLK).min(w)))
            .collect();
        let parts: Vec<Vec<f64>> = blocks
            .par_iter()
            .map(|&(x0, x1)| {
                let bw = x1 - x0;
                let mut d = vec![0u32; bw * h];
                let inf = u32::MAX;
                for y in 0..h {
                    let row = &mask[y * w + x0..y * w + x1];
                    for k in 0..bw {
                        d[y * bw + k] = if row[k] == 0 {
                            0
                        } else if y == 0 || d[(y - 1) * bw + k] == inf {
                            inf
                        } else {
                            d[(y - 1) * bw + k] + 1
                        };
                    }
                }
                for y in (0..h.saturating_sub(1)).rev() {
                    for k in 0..bw {
                        let below = d[(y + 1) * bw + k];
                        if below != inf && below + 1 < d[y * bw + k] {
                            d[y * bw + k] = below + 1;
                        }
                    }
                }
                d.into_iter()
                    .map(|v| {
                        if v == inf {
                            FAR
                        } else {
                            (v as f64) * (v as f64)
                        }
                    })
                    .collect()
            })
            .collect();
        for (&(x0, x1), part) in blocks.iter().zip(&parts) {
            let bw = x1 - x0;
            for y in 0..h {
                col[y * w + x0..y * w + x1].copy_from_slice(&part[y * bw..y * bw + bw]);
            }
        }
    }
    // Pass 2: squared 1D transform along every row (lower envelope of parabolas).
    let mut out = vec![0.0f32; n];
    out.par_chunks_mut(w).zip(col.par_chunks(w)).for_each_init(
        || (vec![0usize; w], vec![0.0f64; w + 1], vec![0.0f64; w]),
        |(v, z, dst), (orow, f)| {
            dt1d_sq(f, v, z, dst);
            for (o, &d2) in orow.iter_mut().zip(dst.iter()) {
                *o = if d2 >= FAR * 0.5 {
                    f32::INFINITY
                } else {
                    d2.sqrt() as f32
                };
            }
        },
    );
    out
}

/// 1D squared distance transform of sampled function `f` (Felzenszwalb-Huttenlocher):
/// `dst[q] = min_p (q - p)^2 + f[p]`. `v`, `z` are scratch of lengths n and n + 1.
fn dt1d_sq(f: &[f64], v: &mut [usize], z: &mut [f64], dst: &mut [f64]) {
    let n = f.len();
    // Only samples with a finite value can be parabola apexes.
    let mut k: isize = -1;
    for q in 0..n {
        if f[q] >= FAR {
            continue;
        }
        if k < 0 {
            k = 0;
            v[0] = q;
            z[0] = f64::NEG_INFINITY;
            z[1] = f64::INFINITY;
            continue;
        }
        loop {
            let p = v[k as usize];
            let s =
                ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k as usize] {
                k -= 1;
                if k < 0 {
                    break;
                }
            } else {
                k += 1;
                v[k as usize] = q;
                z[k as usize] = s;
                z[k as usize + 1] = f64::INFINITY;
                break;
            }
        }
        if k < 0 {
            k = 0;
            v[0] = q;
            z[0] = f64::NEG_INFINITY;
            z[1] = f64::INFINITY;
        }
    }
    if k < 0 {
        dst.iter_mut().for_each(|d| *d = FAR);
        return;
    }
    let mut j = 0usize;
    for q in 0..n {
        while z[j + 1] < q as f64 {
            j += 1;
        }
        let p = v[j];
        let dq = q as f64 - p as f64;
        dst[q] = dq * dq + f[p];
    }
}
