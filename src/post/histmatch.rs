//! Local histogram matching in YCbCr (paper eq. 25).
//!
//! The frame is covered by `block` x `block` tiles overlapping by `overlap` (stride
//! block (1 - overlap), the last tile of a row/column flush with the border). In each tile and for
//! each channel k of Y, Cb, Cr (BT.601, full range) the mapping M^k(v) = F_ref^{k,-1}(F_gen^k(v))
//! is built, piecewise linear over `bins` bins, where F_gen is the CDF of the frame to correct and
//! F_ref that of the keyframes' histograms mixed by (1 - t, t). Each pixel's value is mapped by the
//! four tiles whose centres surround it and the results are blended bilinearly in the pixel's
//! position between those centres, so no seams appear.

use super::{check_rgb, PostOptions};
use crate::error::{Error, Result};
use crate::frame::RgbF32;
use rayon::prelude::*;

fn to_ycbcr(img: &RgbF32) -> Vec<[f32; 3]> {
    img.as_standard_layout()
        .as_slice()
        .expect("standard layout")
        .chunks_exact(3)
        .map(|p| {
            let y = 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
            [y, 0.5 + (p[2] - y) * 0.564, 0.5 + (p[0] - y) * 0.713]
        })
        .collect()
}

fn from_ycbcr(p: [f32; 3]) -> [f32; 3] {
    let y = p[0];
    let cb = p[1] - 0.5;
    let cr = p[2] - 0.5;
    let r = y + cr / 0.713;
    let b = y + cb / 0.564;
    let g = (y - 0.299 * r - 0.114 * b) / 0.587;
    [r, g, b]
}

/// Tile origins along one axis of length `len`.
fn origins(len: usize, block: usize, stride: usize) -> Vec<usize> {
    if len <= block {
        return vec![0];
    }
    let mut o: Vec<usize> = (0..)
        .map(|k| k * stride)
        .take_while(|&x| x + block < len)
        .collect();
    o.push(len - block);
    o.dedup();
    o
}

/// Piecewise-linear inverse of a CDF given at `bins + 1` bin edges, for q in [0, 1].
fn inverse_cdf(f: &[f32], q: f32, j: &mut usize) -> f32 {
    let bins = f.len() - 1;
    while *j + 1 < bins && f[*j + 1] < q {
        *j += 1;
    }
    let (a, b) = (f[*j], f[*j + 1]);
    let frac = if b > a {
        ((q - a) / (b - a)).clamp(0.0, 1.0)
    } else {
        0.5
    };
    (*j as f32 + frac) / bins as f32
}

/// The eq. 25 mapping of one tile and channel, as a displacement at the `bins` bin centres:
/// the centre of gen bin k, at CDF q_k = (F_gen(k) + F_gen(k + 1)) / 2, moves by
/// F_ref^-1(q_k) - F_gen^-1(q_k), both inverses piecewise linear inside the bins, so
/// M(v) = v + d(v) is F_ref^-1(F_gen(v)) and exactly the identity when the histograms agree.
fn mapping(gen: &[f32], refh: &[f32]) -> Vec<f32> {
    let bins = gen.len();
    let cdf = |h: &[f32]| {
        let tot: f32 = h.iter().sum::<f32>().max(1e-12);
        let mut c = Vec::with_capacity(bins + 1);
        c.push(0.0f32);
        let mut s = 0.0;
        for &v in h {
            s += v / tot;
            c.push(s.min(1.0));
        }
        c
    };
    let (fg, fr) = (cdf(gen), cdf(refh));
    let (mut jr, mut jg) = (0usize, 0usize);
    (0..bins)
        .map(|k| {
            let q = 0.5 * (fg[k] + fg[k + 1]);
            inverse_cdf(&fr, q, &mut jr) - inverse_cdf(&fg, q, &mut jg)
        })
        .collect()
}

#[inline]
fn apply_lut(lut: &[f32], v: f32) -> f32 {
    let bins = lut.len();
    let x = (v.clamp(0.0, 1.0) * bins as f32 - 0.5).clamp(0.0, (bins - 1) as f32);
    let k = (x as usize).min(bins.saturating_sub(2));
    let f = x - k as f32;
    if bins == 1 {
        return lut[0];
    }
    lut[k] * (1.0 - f) + lut[k + 1] * f
}

/// Matches `img` locally to the keyframes' distributions weighted by (1 - t, t) (eq. 25).
pub fn histogram_match(
    img: &RgbF32,
    i0: &RgbF32,
    i1: &RgbF32,
    t: f32,
    opts: &PostOptions,
) -> Result<RgbF32> {
    opts.validate()?;
    let (w, h) = check_rgb("image to colour-correct", img)?;
    for (name, k) in [("keyframe I0", i0), ("keyframe I1", i1)] {
        if check_rgb(name, k)? != (w, h) {
            return Err(Error::mismatch(
                "histogram matching",
                format!(
                    "{name} is {}x{}, expected {w}x{h} like the frame to correct",
                    k.dim().1,
                    k.dim().0
                ),
            ));
        }
    }
    if !(0.0..=1.0).contains(&t) {
        return Err(Error::out_of_range("t", t, 0, 1));
    }
    let bins = opts.bins;
    let (g, r0, r1) = (to_ycbcr(img), to_ycbcr(i0), to_ycbcr(i1));
    let bw = opts.block.min(w);
    let bh = opts.block.min(h);
    let stride = |b: usize| ((b as f32 * (1.0 - opts.overlap)).round() as usize).max(1);
    let (ox, oy) = (origins(w, bw, stride(bw)), origins(h, bh, stride(bh)));
    let (nx, ny) = (ox.len(), oy.len());
    // One LUT per tile and channel.
    let luts: Vec<[Vec<f32>; 3]> = (0..nx * ny)
        .into_par_iter()
        .map(|k| {
            let (x0, y0) = (ox[k % nx], oy[k / nx]);
            let mut hg = vec![[0f32; 3]; bins];
            let mut hr = vec![[0f32; 3]; bins];
            let bin = |v: f32| ((v.clamp(0.0, 1.0) * bins as f32) as usize).min(bins - 1);
            for y in y0..y0 + bh {
                for x in x0..x0 + bw {
                    let i = y * w + x;
                    for c in 0..3 {
                        hg[bin(g[i][c])][c] += 1.0;
                        hr[bin(r0[i][c])][c] += 1.0 - t;
                        hr[bin(r1[i][c])][c] += t;
                    }
                }
            }
            let ch = |c: usize| {
                let a: Vec<f32> = hg.iter().map(|b| b[c]).collect();
                let b: Vec<f32> = hr.iter().map(|b| b[c]).collect();
                mapping(&a, &b)
            };
            [ch(0), ch(1), ch(2)]
        })
        .collect();
    let cx: Vec<f32> = ox
        .iter()
        .map(|&o| o as f32 + (bw as f32 - 1.0) / 2.0)
        .collect();
    let cy: Vec<f32> = oy
        .iter()
        .map(|&o| o as f32 + (bh as f32 - 1.0) / 2.0)
        .collect();
    // Index of the centre at or left of p and the weight of the next one.
    let locate = |c: &[f32], p: f32| -> (usize, usize, f32) {
        if c.len() == 1 || p <= c[0] {
            return (0, 0, 0.0);
        }
        if p >= c[c.len() - 1] {
            return (c.len() - 1, c.len() - 1, 0.0);
        }
        let k = c.partition_point(|&v| v <= p) - 1;
        (k, k + 1, (p - c[k]) / (c[k + 1] - c[k]))
    };
    let s = opts.hist_strength;
    let mut out = vec![0f32; w * h * 3];
    let cols: Vec<(usize, usize, f32)> = (0..w).map(|x| locate(&cx, x as f32)).collect();
    out.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
        let (ya, yb, fy) = locate(&cy, y as f32);
        for (x, &(xa, xb, fx)) in cols.iter().enumerate() {
            let p = g[y * w + x];
            let mut q = [0f32; 3];
            for (c, qc) in q.iter_mut().enumerate() {
                // M(v) = v + d(v): blend the four tiles' displacements.
                let m = |tx: usize, ty: usize| apply_lut(&luts[ty * nx + tx][c], p[c]);
                let top = m(xa, ya) * (1.0 - fx) + m(xb, ya) * fx;
                let bot = m(xa, yb) * (1.0 - fx) + m(xb, yb) * fx;
                *qc = p[c] + s * (top * (1.0 - fy) + bot * fy);
            }
            let rgb = from_ycbcr(q);
            for c in 0..3 {
                row[x * 3 + c] = rgb[c].clamp(0.0, 1.0);
            }
        }
    });
    Ok(RgbF32::from_shape_vec((h, w, 3), out).expect("shape"))
}
