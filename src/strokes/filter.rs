//! Pixel filters of the stroke analysis: BT.601 grayscale, CIE Lab lightness, separable Gaussian
//! smoothing (eq. 1) and the Sobel gradient (eq. 2).
//!
//! All filters take and give (height, width) `f32` planes, replicate the border pixels, work on
//! contiguous row slices and run rows in parallel with rayon. `super::reference` holds the plain
//! per-pixel versions the tests compare these with.

use ndarray::{Array2, ArrayView3};
use rayon::prelude::*;

use crate::cpu::CpuLevel;
use crate::frame::{GrayF32, RgbF32};
use crate::scratch::F1;

/// Rows per rayon task: big enough to amortize scheduling, small enough to balance two cores.
pub(crate) const ROWS_PER_TASK: usize = 8;

/// Normalized 1D Gaussian taps for `sigma`, radius `ceil(3 sigma)` (at least 1).
///
/// The 2D kernel of eq. 1 is the outer product of these taps with themselves.
pub fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = ((3.0 * sigma).ceil() as usize).max(1);
    let s2 = 2.0 * (sigma as f64) * (sigma as f64);
    let mut k: Vec<f64> = (0..=2 * r)
        .map(|i| {
            let d = i as f64 - r as f64;
            (-d * d / s2).exp()
        })
        .collect();
    let sum: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    k.into_iter().map(|v| v as f32).collect()
}

/// Contiguous (height, width) data of a plane, copying only when the array is not in standard
/// layout.
pub(crate) fn plane_slice(a: &Array2<f32>) -> std::borrow::Cow<'_, [f32]> {
    match a.as_slice() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(a.iter().copied().collect()),
    }
}

/// True when the CPU runs the AVX2 variants of the row kernels ([`CpuLevel::detect`]; the
/// portable variant is the same code compiled for the baseline target).
///

/// Lanes of the register-blocked row kernels: one AVX2 register (two SSE registers).
const LANES: usize = 8;

/// One output row of the vertical pass: `out = sum_k taps[k] * src[clamp(y + k - r)]`.
/// Register-blocked: each block of `LANES` outputs is accumulated over all taps before it is
/// stored, so the inner work per tap is one load and one multiply-add.
#[inline(always)]
fn vrow_body(out: &mut [f32], src: &[f32], w: usize, h: usize, y: usize, taps: &[f32]) {
    let r = taps.len() / 2;
    if taps.len() > 128 {
        // Very wide kernels (sigma > 21): plain tap-by-tap accumulation.
        out.fill(0.0);
        for (k, &wk) in taps.iter().enumerate() {
            let yy = (y + k).saturating_sub(r).min(h - 1);
            for (o, &v) in out.iter_mut().zip(&src[yy * w..yy * w + w]) {
                *o += wk * v;
            }
        }
        return;
    }
    // The row slices of all taps (at most 128) in a small fixed array.
    let mut rows: [&[f32]; 128] = [&[]; 128];
    let nt = taps.len();
    for (k, row) in rows.iter_mut().enumerate().take(nt) {
        let yy = (y + k).saturating_sub(r).min(h - 1);
        *row = &src[yy * w..yy * w + w];
    }
    let rows = &rows[..nt];
    let blocks = w / LANES;
    for b in 0..blocks {
        let x0 = b * LANES;
        let mut acc = [0.0f32; LANES];
        for (row, &wk) in rows.iter().zip(taps) {
            let v = &row[x0..x0 + LANES];
            for j in 0..LANES {
                acc[j] += wk * v[j];
            }
        }
        out[x0..x0 + LANES].copy_from_slice(&acc);
    }
    for x in blocks * LANES..w {
        out[x] = rows.iter().zip(taps).map(|(row, &wk)| wk * row[x]).sum();
    }
}

/// One output row of the horizontal pass on a padded row: `out[x] = sum_k taps[k] pad[x + k]`,
/// register-blocked like [`vrow_body`].
#[inline(always)]
fn hrow_body(out: &mut [f32], pad: &[f32], taps: &[f32]) {
    let w = out.len();
    let blocks = w / LANES;
    for b in 0..blocks {
        let x0 = b * LANES;
        let mut acc = [0.0f32; LANES];
        for (k, &wk) in taps.iter().enumerate() {
            let v = &pad[x0 + k..x0 + k + LANES];
            for j in 0..LANES {
                acc[j] += wk * v[j];
            }
        }
        out[x0..x0 + LANES].copy_from_slice(&acc);
    }
    for x in blocks * LANES..w {
        out[x] = taps
            .iter()
            .enumerate()
            .map(|(k, &wk)| wk * pad[x + k])
            .sum();
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn vrow_avx2(out: &mut [f32], src: &[f32], w: usize, h: usize, y: usize, taps: &[f32]) {
    vrow_body(out, src, w, h, y, taps)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn hrow_avx2(out: &mut [f32], pad: &[f32], taps: &[f32]) {
    hrow_body(out, pad, taps)
}

fn vrow(out: &mut [f32], src: &[f32], w: usize, h: usize, y: usize, taps: &[f32], avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only true when the CPU level the CPU level allows AVX2 and FMA on this CPU.
        return unsafe { vrow_avx2(out, src, w, h, y, taps) };
    }
    let _ = avx2;
    vrow_body(out, src, w, h, y, taps)
}

fn hrow(out: &mut [f32], pad: &[f32], taps: &[f32], avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: as in `vrow`.
        return unsafe { hrow_avx2(out, pad, taps) };
    }
    let _ = avx2;
    hrow_body(out, pad, taps)
}

/// Separable convolution with a symmetric kernel, border replicated.
pub(crate) fn convolve_separable(
    src: &[f32],
    w: usize,
    h: usize,
    taps: &[f32],
    cpu: CpuLevel,
) -> Vec<f32> {
    convolve_separable_with(src, w, h, taps, cpu.fma())
}

/// [`convolve_separable`] with the kernel variant chosen by the caller (tests compare both).
pub(crate) fn convolve_separable_with(
    src: &[f32],
    w: usize,
    h: usize,
    taps: &[f32],
    avx2: bool,
) -> Vec<f32> {
    let n = w * h;
    if n == 0 {
        return Vec::new();
    }
    let r = taps.len() / 2;
    // Vertical pass: each output row is a weighted sum of whole (clamped) input rows.
    let mut tmp = F1.take(n);
    tmp.par_chunks_mut(w * ROWS_PER_TASK)
        .enumerate()
        .for_each(|(ci, chunk)| {
            for (j, out) in chunk.chunks_mut(w).enumerate() {
                vrow(out, src, w, h, ci * ROWS_PER_TASK + j, taps, avx2);
            }
        });
    // Horizontal pass on a padded copy of each row.
    let mut dst = F1.take(n);
    dst.par_chunks_mut(w * ROWS_PER_TASK)
        .enumerate()
        .for_each(|(ci, chunk)| {
            let mut pad = vec![0.0f32; w + 2 * r];
            for (j, out) in chunk.chunks_mut(w).enumerate() {
                let y = ci * ROWS_PER_TASK + j;
                let row = &tmp[y * w..y * w + w];
                pad[..r].fill(row[0]);
                pad[r..r + w].copy_from_slice(row);
                pad[r + w..].fill(row[w - 1]);
                hrow(out, &pad, taps, avx2);
            }
        });
    F1.give(tmp);
    dst
}

/// Gaussian smoothing `I * G` of eq. 1 (separable, radius `ceil(3 sigma)`, border replicated).
///
/// `sigma <= 0` (or not finite) returns a copy of the input.
pub fn gaussian_blur(img: &GrayF32, sigma: f32) -> GrayF32 {
    gaussian_blur_at(img, sigma, CpuLevel::detect())
}

/// [`gaussian_blur`] with the kernels of `cpu` (`CpuLevel::Reference`: the plain-Rust rows).
pub fn gaussian_blur_at(img: &GrayF32, sigma: f32, cpu: CpuLevel) -> GrayF32 {
    let (h, w) = img.dim();
    if sigma.is_nan() || sigma <= 0.0 || !sigma.is_finite() || w * h == 0 {
        return img.clone();
    }
    let taps = gaussian_kernel(sigma);
    let out = convolve_separable(&plane_slice(img), w, h, &taps, cpu);
    Array2::from_shape_vec((h, w), out).expect("shape matches")
}

/// Sobel gradients `(G_x, G_y)` of eq. 2 (unnormalized kernels as in the paper, border
/// replicated). `G_x` grows to the right (+x = columns), `G_y` downwards (+y = rows).
pub fn sobel(img: &GrayF32) -> (GrayF32, GrayF32) {
    let (h, w) = img.dim();
    let (gx, gy) = sobel_slices(&plane_slice(img), w, h);
    (
        Array2::from_shape_vec((h, w), gx).expect("shape matches"),
        Array2::from_shape_vec((h, w), gy).expect("shape matches"),
    )
}

/// Sobel on a contiguous plane; returns `(gx, gy)` row-major.
pub(crate) fn sobel_slices(src: &[f32], w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
    let n = w * h;
    let mut gx = F1.take(n);
    let mut gy = F1.take(n);
    if n == 0 {
        return (gx, gy);
    }
    gx.par_chunks_mut(w * ROWS_PER_TASK)
        .zip(gy.par_chunks_mut(w * ROWS_PER_TASK))
        .enumerate()
        .for_each(|(ci, (cx, cy))| {
            // s = vertical [1 2 1] smoothing, d = vertical [-1 0 1] difference, padded by one.
            let mut s = vec![0.0f32; w + 2];
            let mut d = vec![0.0f32; w + 2];
            for (j, (ox, oy)) in cx.chunks_mut(w).zip(cy.chunks_mut(w)).enumerate() {
                let y = ci * ROWS_PER_TASK + j;
                let up = &src[y.saturating_sub(1) * w..][..w];
                let mid = &src[y * w..][..w];
                let dn = &src[(y + 1).min(h - 1) * w..][..w];
                for x in 0..w {
                    s[x + 1] = up[x] + 2.0 * mid[x] + dn[x];
                    d[x + 1] = dn[x] - up[x];
                }
                s[0] = s[1];
                s[w + 1] = s[w];
                d[0] = d[1];
                d[w + 1] = d[w];
                for x in 0..w {
                    ox[x] = s[x + 2] - s[x];
                    oy[x] = d[x] + 2.0 * d[x + 1] + d[x + 2];
                }
            }
        });
    (gx, gy)
}

/// BT.601 luma of a working image as a contiguous plane (the `I_gray` of section II.A).
pub(crate) fn gray_slice(img: ArrayView3<f32>) -> Vec<f32> {
    let (h, w, _) = img.dim();
    let n = w * h;
    let mut out = F1.take(n);
    if n == 0 {
        return out;
    }
    match img.as_slice() {
        Some(src) => out
            .par_chunks_mut(w * ROWS_PER_TASK)
            .zip(src.par_chunks(3 * w * ROWS_PER_TASK))
            .for_each(|(o, s)| {
                for (v, p) in o.iter_mut().zip(s.chunks_exact(3)) {
                    *v = 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
                }
            }),
        None => {
            for ((y, x), v) in ndarray::indices((h, w)).into_iter().zip(out.iter_mut()) {
                *v = 0.299 * img[[y, x, 0]] + 0.587 * img[[y, x, 1]] + 0.114 * img[[y, x, 2]];
            }
        }
    }
    out
}

/// BT.601 grayscale (same values as [`crate::frame::luma`], computed in parallel).
pub fn gray(img: &RgbF32) -> GrayF32 {
    let (h, w, _) = img.dim();
    Array2::from_shape_vec((h, w), gray_slice(img.view())).expect("shape matches")
}

/// Intervals of the lookup tables below (nearest-entry lookup).
const LUT_N: usize = 65535;

/// Lookup tables for sRGB decoding (`LUT_N + 1` points of [0, 1], and the 256 8-bit codes).
struct LabLuts {
    srgb_to_linear: Vec<f32>,
    /// Exact decoding of the 256 codes k / 255 (the values 8-bit sources give).
    srgb8: [f32; 256],
}

fn lab_luts() -> &'static LabLuts {
    static LUTS: std::sync::OnceLock<LabLuts> = std::sync::OnceLock::new();
    LUTS.get_or_init(|| {
        let grid = |f: fn(f64) -> f64| -> Vec<f32> {
            (0..=LUT_N)
                .map(|i| f(i as f64 / LUT_N as f64) as f32)
                .collect()
        };
        LabLuts {
            srgb_to_linear: grid(srgb_to_linear_exact),
            srgb8: std::array::from_fn(|k| srgb_to_linear_exact(k as f64 / 255.0) as f32),
        }
    })
}

/// Exact sRGB electro-optical transfer function (IEC 61966-2-1).
pub(crate) fn srgb_to_linear_exact(c: f64) -> f64 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Exact CIE 1976 lightness L* in [0, 100] of the relative luminance Y in [0, 1] (Yn = 1).
pub(crate) fn y_to_lstar_exact(y: f64) -> f64 {
    const E: f64 = 216.0 / 24389.0;
    const K: f64 = 24389.0 / 27.0;
    if y <= E {
        K * y
    } else {
        116.0 * y.cbrt() - 16.0
    }
}

#[inline]
fn lut_lookup(lut: &[f32], v: f32) -> f32 {
    // NaN maps to entry 0; the index is at most LUT_N.
    let i = (v.clamp(0.0, 1.0) * LUT_N as f32 + 0.5) as usize;
    lut[i.min(LUT_N)]
}

/// CIE Lab lightness L* in [0, 100] of an sRGB working image (D65 white, the L channel that
/// eq. 6-7 are computed on). sRGB decoding by table (exact for 8-bit codes, a 65536-entry
/// nearest-entry table otherwise), cube root by Newton steps; within 0.03 L* of the exact
/// formula (see `reference::lab_l`).
pub fn lab_l(img: &RgbF32) -> GrayF32 {
    let (h, w, _) = img.dim();
    let mut out = lab_l_slice(img.view(), CpuLevel::detect());
    out.iter_mut().for_each(|v| *v *= 100.0);
    Array2::from_shape_vec((h, w), out).expect("shape matches")
}

/// L* / 100 (in [0, 1]) as a contiguous plane.
///
/// Two passes per row block: the relative luminance Y from table-decoded sRGB (8-bit codes hit
/// an exact 256-entry table, other values a 65536-entry one), then L* from Y by a cube root
/// (bit-level first guess and three Newton steps, branch-free so it vectorizes).
pub(crate) fn lab_l_slice(img: ArrayView3<f32>, cpu: CpuLevel) -> Vec<f32> {
    let (h, w, _) = img.dim();
    let n = w * h;
    let mut out = F1.take(n);
    if n == 0 {
        return out;
    }
    let luts = lab_luts();
    let decode = |v: f32| -> f32 {
        let t = v * 255.0;
        let k = (t + 0.5).clamp(0.0, 255.0) as u8;
        if (t - k as f32).abs() < 1e-3 {
            luts.srgb8[k as usize]
        } else {
            lut_lookup(&luts.srgb_to_linear, v)
        }
    };
    let lum = |r: f32, g: f32, b: f32| -> f32 {
        0.212_672_9 * decode(r) + 0.715_152_2 * decode(g) + 0.072_175 * decode(b)
    };
    let avx2 = cpu.fma();
    match img.as_slice() {
        Some(src) => out
            .par_chunks_mut(w * ROWS_PER_TASK)
            .zip(src.par_chunks(3 * w * ROWS_PER_TASK))
            .for_each(|(o, s)| {
                for (v, p) in o.iter_mut().zip(s.chunks_exact(3)) {
                    *v = lum(p[0], p[1], p[2]);
                }
                y_to_l01(o, avx2);
            }),
        None => {
            for ((y, x), v) in ndarray::indices((h, w)).into_iter().zip(out.iter_mut()) {
                *v = lum(img[[y, x, 0]], img[[y, x, 1]], img[[y, x, 2]]);
            }
            y_to_l01(&mut out, avx2);
        }
    }
    out
}

/// In place: relative luminance Y -> L* / 100 (Y clamped to [0, 1]).
fn y_to_l01(v: &mut [f32], avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only true when AVX2 and FMA were detected on this CPU.
        return unsafe { y_to_l01_avx2(v) };
    }
    let _ = avx2;
    y_to_l01_body(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn y_to_l01_avx2(v: &mut [f32]) {
    y_to_l01_body(v)
}

#[inline(always)]
fn y_to_l01_body(v: &mut [f32]) {
    const E: f32 = 216.0 / 24389.0;
    const K: f32 = 24389.0 / 27.0 / 100.0;
    for y in v.iter_mut() {
        // max / min (not clamp) map NaN to 0.
        #[allow(clippy::manual_clamp)]
        let yy = y.max(0.0).min(1.0);
        // Cube root for yy in [E, 1]: the bit pattern / 3 guess, then Newton c = (2c + y / c^2) / 3.
        let z = yy.max(E);
        let mut c = f32::from_bits(z.to_bits() / 3 + 709_921_077);
        for _ in 0..3 {
            c = (2.0 * c + z / (c * c)) * (1.0 / 3.0);
        }
        let l = 1.16 * c - 0.16;
        *y = if yy <= E { K * yy } else { l };
    }
}
