//! Adaptive Canny edge detection (paper section II.A.1, eq. 1-3).
//!
//! Takes a grayscale plane, gives the binary edge map E (1 = edge, one pixel wide) and the
//! thresholds it used. Steps: Gaussian smoothing (eq. 1), Sobel gradients (eq. 2), magnitude
//! M = sqrt(Gx^2 + Gy^2) and direction (eq. 3), non-maximum suppression along the gradient
//! direction quantized to four sectors, the adaptive double threshold
//! `T_high = max(mu_M + k sigma_M, floor)`, `T_low = ratio * T_high` (mu_M, sigma_M: mean and
//! standard deviation of M over all pixels), hysteresis linking (8-connected), and a final
//! topology-preserving thinning pass that removes the redundant pixels of staircase corners so
//! that the contour tracer sees a true one-pixel-wide 8-connected skeleton.

use ndarray::Array2;
use rayon::prelude::*;

use super::filter::{
    convolve_separable, gaussian_kernel, plane_slice, sobel_slices, ROWS_PER_TASK,
};
use super::StrokeOptions;
use crate::frame::GrayF32;
use crate::scratch::F1;
use crate::Result;

/// The gradient-magnitude statistics and the double threshold a Canny run used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CannyThresholds {
    /// Mean mu_M of the gradient magnitude over all pixels.
    pub mean: f32,
    /// Standard deviation sigma_M of the gradient magnitude over all pixels.
    pub std: f32,
    /// T_high = max(mu_M + k sigma_M, min_high_threshold).
    pub high: f32,
    /// T_low = low_ratio * T_high.
    pub low: f32,
}

impl CannyThresholds {
    /// The thresholds of the formula for given statistics and options.
    pub fn from_stats(mean: f32, std: f32, opts: &StrokeOptions) -> Self {
        let high = (mean + opts.canny_k * std).max(opts.min_high_threshold);
        CannyThresholds {
            mean,
            std,
            high,
            low: opts.low_ratio * high,
        }
    }
}

/// Adaptive Canny on a grayscale plane (values in [0, 1]): edge map (1 = edge) and thresholds.
///
/// Validates `opts` first. An empty, constant or 1x1 image gives an all-zero map.
pub fn canny(gray: &GrayF32, opts: &StrokeOptions) -> Result<(Array2<u8>, CannyThresholds)> {
    opts.validate()?;
    let (h, w) = gray.dim();
    let src = plane_slice(gray);
    let smooth = convolve_separable(&src, w, h, &gaussian_kernel(opts.gaussian_sigma), opts.cpu);
    let (gx, gy) = sobel_slices(&smooth, w, h);
    let (edges, th) = canny_from_gradients(&gx, &gy, w, h, opts);
    Ok((
        Array2::from_shape_vec((h, w), edges).expect("shape matches"),
        th,
    ))
}

/// Canny on a grayscale plane with thresholds given instead of derived from the plane (for
/// comparing two images at the same thresholds): the edge map (1 = edge) and the gradient
/// statistics `(mean, std)` of this plane's magnitude.
pub fn canny_at(
    gray: &GrayF32,
    high: f32,
    low: f32,
    opts: &StrokeOptions,
) -> Result<(Array2<u8>, (f32, f32))> {
    opts.validate()?;
    let (h, w) = gray.dim();
    let src = plane_slice(gray);
    let smooth = convolve_separable(&src, w, h, &gaussian_kernel(opts.gaussian_sigma), opts.cpu);
    let (gx, gy) = sobel_slices(&smooth, w, h);
    let mag = magnitude(&gx, &gy);
    let stats = mean_std(&mag);
    let th = CannyThresholds {
        mean: stats.0,
        std: stats.1,
        high,
        low,
    };
    let mut class = non_max_suppression(&mag, &gx, &gy, w, h, th, opts.cpu.fma());
    F1.give(mag);
    hysteresis(&mut class, w, h);
    thin(&mut class, w, h);
    Ok((
        Array2::from_shape_vec((h, w), class).expect("shape matches"),
        stats,
    ))
}

/// Canny from precomputed Sobel gradients (row-major planes of `w * h`).
pub(crate) fn canny_from_gradients(
    gx: &[f32],
    gy: &[f32],
    w: usize,
    h: usize,
    opts: &StrokeOptions,
) -> (Vec<u8>, CannyThresholds) {
    let mag = magnitude(gx, gy);
    let (mean, std) = mean_std(&mag);
    let th = CannyThresholds::from_stats(mean, std, opts);
    let mut class = non_max_suppression(&mag, gx, gy, w, h, th, opts.cpu.fma());
    F1.give(mag);
    hysteresis(&mut class, w, h);
    thin(&mut class, w, h);
    (class, th)
}

/// Gradient magnitude M of eq. 3.
pub(crate) fn magnitude(gx: &[f32], gy: &[f32]) -> Vec<f32> {
    let mut m = F1.take(gx.len());
    m.par_chunks_mut(4096)
        .zip(gx.par_chunks(4096).zip(gy.par_chunks(4096)))
        .for_each(|(m, (x, y))| {
            for ((m, &x), &y) in m.iter_mut().zip(x).zip(y) {
                *m = (x * x + y * y).sqrt();
            }
        });
    m
}

/// Mean and (population) standard deviation, accumulated in f64.
pub(crate) fn mean_std(v: &[f32]) -> (f32, f32) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    // Chunk sums in parallel, added in chunk order (a parallel reduce would group them by how
    // the work was split: the result would not be the same from run to run).
    let parts: Vec<(f64, f64)> = v
        .par_chunks(4096)
        .map(|c| {
            let (mut a, mut b) = (0.0f64, 0.0f64);
            for &x in c {
                a += x as f64;
                b += (x as f64) * (x as f64);
            }
            (a, b)
        })
        .collect();
    let (s, s2) = parts.iter().fold((0.0, 0.0), |p, q| (p.0 + q.0, p.1 + q.1));
    let n = v.len() as f64;
    let mean = s / n;
    let var = (s2 / n - mean * mean).max(0.0);
    (mean as f32, var.sqrt() as f32)
}

const WEAK: u8 = 1;
const STRONG: u8 = 2;

/// tan(22.5 deg) and tan(67.5 deg): the sector bounds of the quantized gradient direction.
const TAN_22_5: f32 = 0.414_213_57;
const TAN_67_5: f32 = 2.414_213_6;

/// Non-maximum suppression + classification: 0 (none), WEAK (T_low < M <= T_high, local max),
/// STRONG (M > T_high, local max). The comparison is `>` on one side and `>=` on the other, so a
/// plateau of two equal pixels keeps exactly one. Neighbours outside the image are the border
/// pixel itself (so a border pixel is never a maximum across the border).
fn non_max_suppression(
    mag: &[f32],
    gx: &[f32],
    gy: &[f32],
    w: usize,
    h: usize,
    th: CannyThresholds,
    avx2: bool,
) -> Vec<u8> {
    let mut out = vec![0u8; w * h];
    if w * h == 0 {
        return out;
    }
    out.par_chunks_mut(w * ROWS_PER_TASK)
        .enumerate()
        .for_each(|(ci, chunk)| {
            for (j, orow) in chunk.chunks_mut(w).enumerate() {
                let y = ci * ROWS_PER_TASK + j;
                let rows = NmsRows {
                    up: &mag[y.saturating_sub(1) * w..][..w],
                    mid: &mag[y * w..][..w],
                    dn: &mag[(y + 1).min(h - 1) * w..][..w],
                    gx: &gx[y * w..][..w],
                    gy: &gy[y * w..][..w],
                };
                nms_row(&rows, orow, th, avx2);
            }
        });
    out
}

/// The magnitude rows above, at and below one row, and the row's gradients.
struct NmsRows<'a> {
    up: &'a [f32],
    mid: &'a [f32],
    dn: &'a [f32],
    gx: &'a [f32],
    gy: &'a [f32],
}

/// Classification of one pixel from its magnitude, gradient and the 8 neighbouring magnitudes
/// (`n[k]` in the order up-left, up, up-right, left, right, down-left, down, down-right).
#[inline(always)]
fn nms_pixel(m: f32, gx: f32, gy: f32, n: [f32; 8], th: CannyThresholds) -> u8 {
    let (ax, ay) = (gx.abs(), gy.abs());
    let horiz = ay <= TAN_22_5 * ax;
    let vert = ay >= TAN_67_5 * ax;
    // Gradient along +x+y (down-right in image coordinates) or along +x-y.
    let diag_main = (gx > 0.0) == (gy > 0.0);
    let (da, db) = if diag_main {
        (n[0], n[7])
    } else {
        (n[2], n[5])
    };
    let (va, vb) = if vert { (n[1], n[6]) } else { (da, db) };
    let (a, b) = if horiz { (n[3], n[4]) } else { (va, vb) };
    let keep = m > th.low && m > a && m >= b;
    let strong = m > th.high;
    (keep as u8) * (1 + strong as u8)
}

#[inline(always)]
fn nms_row_body(r: &NmsRows, orow: &mut [u8], th: CannyThresholds) {
    let w = orow.len();
    let at = |row: &[f32], x: isize| row[x.clamp(0, w as isize - 1) as usize];
    let border = |x: usize| -> u8 {
        let xi = x as isize;
        let n = [
            at(r.up, xi - 1),
            r.up[x],
            at(r.up, xi + 1),
            at(r.mid, xi - 1),
            at(r.mid, xi + 1),
            at(r.dn, xi - 1),
            r.dn[x],
            at(r.dn, xi + 1),
        ];
        nms_pixel(r.mid[x], r.gx[x], r.gy[x], n, th)
    };
    orow[0] = border(0);
    if w > 1 {
        orow[w - 1] = border(w - 1);
    }
    if w > 2 {
        let (up, mid, dn) = (&r.up[..w], &r.mid[..w], &r.dn[..w]);
        let (gx, gy) = (&r.gx[..w], &r.gy[..w]);
        for x in 1..w - 1 {
            let n = [
                up[x - 1],
                up[x],
                up[x + 1],
                mid[x - 1],
                mid[x + 1],
                dn[x - 1],
                dn[x],
                dn[x + 1],
            ];
            orow[x] = nms_pixel(mid[x], gx[x], gy[x], n, th);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn nms_row_avx2(r: &NmsRows, orow: &mut [u8], th: CannyThresholds) {
    nms_row_body(r, orow, th)
}

fn nms_row(r: &NmsRows, orow: &mut [u8], th: CannyThresholds, avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only true when AVX2 and FMA were detected on this CPU.
        return unsafe { nms_row_avx2(r, orow, th) };
    }
    let _ = avx2;
    nms_row_body(r, orow, th)
}

/// Hysteresis: keeps WEAK pixels 8-connected to a STRONG one; the result is 0/1.
fn hysteresis(class: &mut [u8], w: usize, h: usize) {
    let mut stack: Vec<usize> = Vec::new();
    let strong: Vec<usize> = (0..class.len()).filter(|&i| class[i] == STRONG).collect();
    // Mark kept pixels as 3 while flooding, then map to 1.
    for start in strong {
        if class[start] != STRONG {
            continue;
        }
        class[start] = 3;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    let j = ny * w + nx;
                    if class[j] == WEAK || class[j] == STRONG {
                        class[j] = 3;
                        stack.push(j);
                    }
                }
            }
        }
    }
    class.iter_mut().for_each(|c| *c = (*c == 3) as u8);
}

/// Ring code of the 8 neighbours of (x, y), bit k set when neighbour k is foreground; order
/// N, NE, E, SE, S, SW, W, NW (clockwise, y down). Outside the image is background.
#[inline]
pub(crate) fn ring_code(map: &[u8], w: usize, h: usize, x: usize, y: usize) -> u8 {
    const OFF: [(isize, isize); 8] = [
        (0, -1),
        (1, -1),
        (1, 0),
        (1, 1),
        (0, 1),
        (-1, 1),
        (-1, 0),
        (-1, -1),
    ];
    let mut code = 0u8;
    for (k, &(dx, dy)) in OFF.iter().enumerate() {
        let nx = x as isize + dx;
        let ny = y as isize + dy;
        if nx >= 0
            && ny >= 0
            && (nx as usize) < w
            && (ny as usize) < h
            && map[ny as usize * w + nx as usize] != 0
        {
            code |= 1 << k;
        }
    }
    code
}

/// Number of 8-connected components formed by the foreground ring pixels of a code, where two
/// ring pixels are adjacent when they touch in the plane (consecutive in the ring, or two
/// 4-neighbours around a corner, e.g. N and E).
pub(crate) fn ring_components(code: u8) -> u32 {
    let bit = |k: usize| code >> (k % 8) & 1 == 1;
    let mut seen = [false; 8];
    let mut comps = 0;
    for s in 0..8 {
        if !bit(s) || seen[s] {
            continue;
        }
        comps += 1;
        let mut stack = vec![s];
        seen[s] = true;
        while let Some(k) = stack.pop() {
            let mut nbrs = vec![(k + 1) % 8, (k + 7) % 8];
            if k % 2 == 0 {
                // A 4-neighbour also touches the next 4-neighbours around the corner.
                nbrs.push((k + 2) % 8);
                nbrs.push((k + 6) % 8);
            }
            for n in nbrs {
                if bit(n) && !seen[n] {
                    seen[n] = true;
                    stack.push(n);
                }
            }
        }
    }
    comps
}

/// Table over ring codes: true when the centre pixel can be removed without changing the
/// 8-connectivity of the edge set and without shortening a line (at least two neighbours, all in
/// one component, and a background 4-neighbour).
fn removable_table() -> &'static [bool; 256] {
    static T: std::sync::OnceLock<[bool; 256]> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let mut t = [false; 256];
        for (code, v) in t.iter_mut().enumerate() {
            let c = code as u8;
            let has_bg4 = (0..4).any(|k| c >> (2 * k) & 1 == 0);
            *v = c.count_ones() >= 2 && ring_components(c) == 1 && has_bg4;
        }
        t
    })
}

/// Ring code of (x, y) by direct offsets: valid only for interior pixels (1 <= x < w - 1,
/// 1 <= y < h - 1). Same bit order as [`ring_code`].
#[inline]
fn ring_code_interior(map: &[u8], w: usize, i: usize) -> u8 {
    let b = |j: usize| (map[j] != 0) as u8;
    b(i - w)
        | b(i - w + 1) << 1
        | b(i + 1) << 2
        | b(i + w + 1) << 3
        | b(i + w) << 4
        | b(i + w - 1) << 5
        | b(i - 1) << 6
        | b(i - w - 1) << 7
}

/// Ring code of pixel index `i`, interior fast path or bounds-checked border path.
#[inline]
pub(crate) fn ring_code_at(map: &[u8], w: usize, h: usize, i: usize) -> u8 {
    let (x, y) = (i % w, i / w);
    if x >= 1 && y >= 1 && x + 1 < w && y + 1 < h {
        ring_code_interior(map, w, i)
    } else {
        ring_code(map, w, h, x, y)
    }
}

/// Sequential thinning in raster order until stable (at most a few passes): removes the
/// redundant pixels of staircase corners and two-pixel-thick runs left by non-maximum
/// suppression. Only the edge pixels (listed once, in raster order) are visited.
pub(crate) fn thin(map: &mut [u8], w: usize, h: usize) {
    let table = removable_table();
    let mut pixels: Vec<usize> = (0..map.len()).filter(|&i| map[i] != 0).collect();
    for _pass in 0..8 {
        let mut changed = false;
        for &i in &pixels {
            if map[i] != 0 && table[ring_code_at(map, w, h, i) as usize] {
                map[i] = 0;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        pixels.retain(|&i| map[i] != 0);
    }
}
