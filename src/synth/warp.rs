//! Backward warping kernels (issue item 2): bilinear and bicubic (Keys, parameter `a`) samplers
//! of an interleaved RGB f32 image, borders replicated, plus a plain whole-image reference.

use crate::frame::RgbF32;
use crate::synth::Kernel;

/// Keys cubic convolution weights for taps at offsets -1, 0, 1, 2 around a fraction `f`.
#[inline]
pub(crate) fn cubic_weights(f: f32, a: f32) -> [f32; 4] {
    let near = |x: f32| ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
    let far = |x: f32| ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a;
    [far(1.0 + f), near(f), near(1.0 - f), far(2.0 - f)]
}

/// Samples RGB image `img` (w x h, interleaved) at (x, y) with `kernel`; borders replicated.
/// The bicubic result is clamped to [0, 1].
#[inline(always)]
pub(crate) fn sample_rgb(
    img: &[f32],
    w: usize,
    h: usize,
    x: f32,
    y: f32,
    kernel: Kernel,
    a: f32,
) -> [f32; 3] {
    let xc = x.clamp(0.0, (w - 1) as f32);
    let yc = y.clamp(0.0, (h - 1) as f32);
    // xc, yc >= 0: truncation is the floor (no libm call on baseline x86-64).
    let x0 = (xc as usize) as f32;
    let y0 = (yc as usize) as f32;
    let (fx, fy) = (xc - x0, yc - y0);
    let (x0, y0) = (x0 as isize, y0 as isize);
    let (wm, hm) = (w as isize - 1, h as isize - 1);
    match kernel {
        Kernel::Bilinear => {
            let x1 = (x0 + 1).min(wm) as usize;
            let y1 = (y0 + 1).min(hm) as usize;
            let (x0, y0) = (x0 as usize, y0 as usize);
            let mut out = [0f32; 3];
            let r0 = y0 * w;
            let r1 = y1 * w;
            for (c, o) in out.iter_mut().enumerate() {
                let top = img[(r0 + x0) * 3 + c] * (1.0 - fx) + img[(r0 + x1) * 3 + c] * fx;
                let bot = img[(r1 + x0) * 3 + c] * (1.0 - fx) + img[(r1 + x1) * 3 + c] * fx;
                *o = top * (1.0 - fy) + bot * fy;
            }
            out
        }
        Kernel::Bicubic => {
            let wx = cubic_weights(fx, a);
            let wy = cubic_weights(fy, a);
            if x0 >= 1 && y0 >= 1 && x0 + 2 <= wm && y0 + 2 <= hm {
                // Interior: the 4x4 window needs no clamping; fixed-size rows, no bounds checks.
                let (xb, yb) = (x0 as usize - 1, y0 as usize - 1);
                let mut out = [0f32; 3];
                for (j, &wyj) in wy.iter().enumerate() {
                    let o = ((yb + j) * w + xb) * 3;
                    let r: &[f32; 12] = img[o..o + 12].try_into().expect("12 floats");
                    let mut acc = [0f32; 3];
                    for k in 0..4 {
                        acc[0] += wx[k] * r[k * 3];
                        acc[1] += wx[k] * r[k * 3 + 1];
                        acc[2] += wx[k] * r[k * 3 + 2];
                    }
                    out[0] += wyj * acc[0];
                    out[1] += wyj * acc[1];
                    out[2] += wyj * acc[2];
                }
                return out.map(|v| v.clamp(0.0, 1.0));
            }
            let xs = [
                (x0 - 1).clamp(0, wm) as usize,
                x0 as usize,
                (x0 + 1).min(wm) as usize,
                (x0 + 2).min(wm) as usize,
            ];
            let mut out = [0f32; 3];
            for (j, &wyj) in wy.iter().enumerate() {
                let yy = (y0 + j as isize - 1).clamp(0, hm) as usize;
                let row = &img[yy * w * 3..(yy + 1) * w * 3];
                let mut acc = [0f32; 3];
                for (k, &xx) in xs.iter().enumerate() {
                    let p = &row[xx * 3..xx * 3 + 3];
                    acc[0] += wx[k] * p[0];
                    acc[1] += wx[k] * p[1];
                    acc[2] += wx[k] * p[2];
                }
                out[0] += wyj * acc[0];
                out[1] += wyj * acc[1];
                out[2] += wyj * acc[2];
            }
            out.map(|v| v.clamp(0.0, 1.0))
        }
    }
}

/// The keyframe as padded RGBA-like pixels `[r, g, b, 0]` (the synthesis' sampling layout: a
/// pixel is one 4-lane vector).
pub(crate) fn to_rgba(img: &[f32]) -> Vec<[f32; 4]> {
    use rayon::prelude::*;
    let mut out = super::scratch::F4.take_dirty(img.len() / 3); // every element is written
    out.par_iter_mut()
        .zip(img.par_chunks_exact(3))
        .for_each(|(o, p)| *o = [p[0], p[1], p[2], 0.0]);
    out
}

/// [`sample_rgb`] on the padded layout of [`to_rgba`] (same kernels, same clamping; the fourth
/// lane stays 0). The interior bicubic case is 16 four-lane multiply-adds.
#[inline(always)]
pub(crate) fn sample_rgba(
    img: &[[f32; 4]],
    w: usize,
    h: usize,
    x: f32,
    y: f32,
    kernel: Kernel,
    a: f32,
) -> [f32; 4] {
    let xc = x.clamp(0.0, (w - 1) as f32);
    let yc = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (xc as usize, yc as usize);
    let (fx, fy) = (xc - x0 as f32, yc - y0 as f32);
    let mad = |acc: &mut [f32; 4], wgt: f32, p: &[f32; 4]| {
        for c in 0..4 {
            acc[c] += wgt * p[c];
        }
    };
    match kernel {
        Kernel::Bilinear => {
            let x1 = (x0 + 1).min(w - 1);
            let y1 = (y0 + 1).min(h - 1);
            let mut out = [0f32; 4];
            mad(&mut out, (1.0 - fx) * (1.0 - fy), &img[y0 * w + x0]);
            mad(&mut out, fx * (1.0 - fy), &img[y0 * w + x1]);
            mad(&mut out, (1.0 - fx) * fy, &img[y1 * w + x0]);
            mad(&mut out, fx * fy, &img[y1 * w + x1]);
            out
        }
        Kernel::Bicubic => {
            let wx = cubic_weights(fx, a);
            let wy = cubic_weights(fy, a);
            let mut out = [0f32; 4];
            if x0 >= 1 && y0 >= 1 && x0 + 2 < w && y0 + 2 < h {
                for (j, &wyj) in wy.iter().enumerate() {
                    let o = (y0 + j - 1) * w + x0 - 1;
                    let r: &[[f32; 4]; 4] = img[o..o + 4].try_into().expect("4 pixels");
                    let mut acc = [0f32; 4];
                    for k in 0..4 {
                        mad(&mut acc, wx[k], &r[k]);
                    }
                    mad(&mut out, wyj, &acc);
                }
            } else {
                let (wm, hm) = (w as isize - 1, h as isize - 1);
                let (x0, y0) = (x0 as isize, y0 as isize);
                for (j, &wyj) in wy.iter().enumerate() {
                    let yy = (y0 + j as isize - 1).clamp(0, hm) as usize;
                    let mut acc = [0f32; 4];
                    for (k, &wxk) in wx.iter().enumerate() {
                        let xx = (x0 + k as isize - 1).clamp(0, wm) as usize;
                        mad(&mut acc, wxk, &img[yy * w + xx]);
                    }
                    mad(&mut out, wyj, &acc);
                }
            }
            out.map(|v| v.clamp(0.0, 1.0))
        }
    }
}

/// Plain reference backward warp: out(y, x) = img(y + fv(y, x), x + fu(y, x)), written with
/// ndarray indexing and the kernel formulas spelled out (for tests of the fast paths).
pub fn warp_reference(
    img: &RgbF32,
    fu: &ndarray::Array2<f32>,
    fv: &ndarray::Array2<f32>,
    kernel: Kernel,
    a: f32,
) -> RgbF32 {
    let (h, w, _) = img.dim();
    let px = |yy: isize, xx: isize, c: usize| {
        img[[
            yy.clamp(0, h as isize - 1) as usize,
            xx.clamp(0, w as isize - 1) as usize,
            c,
        ]]
    };
    let cubic = |d: f32| {
        let d = d.abs();
        if d <= 1.0 {
            (a + 2.0) * d.powi(3) - (a + 3.0) * d * d + 1.0
        } else if d < 2.0 {
            a * d.powi(3) - 5.0 * a * d * d + 8.0 * a * d - 4.0 * a
        } else {
            0.0
        }
    };
    RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
        let sx = (x as f32 + fu[[y, x]]).clamp(0.0, (w - 1) as f32);
        let sy = (y as f32 + fv[[y, x]]).clamp(0.0, (h - 1) as f32);
        let (x0, y0) = (sx.floor() as isize, sy.floor() as isize);
        let (fx, fy) = (sx - x0 as f32, sy - y0 as f32);
        match kernel {
            Kernel::Bilinear => {
                (1.0 - fy) * ((1.0 - fx) * px(y0, x0, c) + fx * px(y0, x0 + 1, c))
                    + fy * ((1.0 - fx) * px(y0 + 1, x0, c) + fx * px(y0 + 1, x0 + 1, c))
            }
            Kernel::Bicubic => {
                let mut s = 0.0;
                for j in -1..=2isize {
                    for k in -1..=2isize {
                        s += cubic(fy - j as f32) * cubic(fx - k as f32) * px(y0 + j, x0 + k, c);
                    }
                }
                s.clamp(0.0, 1.0)
            }
        }
    })
}

/// Backward warp of `img` by the per-pixel displacement (fu, fv), rows in parallel:
/// out(y, x) = img(y + fv, x + fu) with `kernel`, borders replicated (the fast path of
/// [`warp_reference`]).
pub fn warp(
    img: &RgbF32,
    fu: &ndarray::Array2<f32>,
    fv: &ndarray::Array2<f32>,
    kernel: Kernel,
    a: f32,
) -> crate::Result<RgbF32> {
    use rayon::prelude::*;
    let (h, w, c) = img.dim();
    if c != 3 || w == 0 || h == 0 || fu.dim() != (h, w) || fv.dim() != (h, w) {
        return Err(crate::Error::invalid(format!(
            "warp: image is {w}x{h}x{c}, flow {}x{}; expected a non-empty RGB image and a flow \
             of the same size",
            fu.ncols(),
            fu.nrows()
        )));
    }
    let src: Vec<f32> = img.as_standard_layout().iter().copied().collect();
    let (fu, fv) = (fu.as_standard_layout(), fv.as_standard_layout());
    let (fu, fv) = (fu.as_slice().unwrap(), fv.as_slice().unwrap());
    let mut out = vec![0f32; w * h * 3];
    out.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let i = y * w + x;
            let p = sample_rgb(&src, w, h, x as f32 + fu[i], y as f32 + fv[i], kernel, a);
            row[x * 3..x * 3 + 3].copy_from_slice(&p);
        }
    });
    Ok(RgbF32::from_shape_vec((h, w, 3), out).expect("shape"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgba_sampler_matches_rgb_sampler() {
        let (w, h) = (23, 17);
        let img: Vec<f32> = (0..w * h * 3)
            .map(|k| ((k * 7919) % 251) as f32 / 250.0)
            .collect();
        let rgba = to_rgba(&img);
        for kernel in [Kernel::Bilinear, Kernel::Bicubic] {
            for k in 0..3000 {
                let x = (k as f32 * 0.377) % (w as f32 + 4.0) - 2.0;
                let y = (k as f32 * 0.611) % (h as f32 + 4.0) - 2.0;
                let a = sample_rgb(&img, w, h, x, y, kernel, -0.5);
                let b = sample_rgba(&rgba, w, h, x, y, kernel, -0.5);
                for c in 0..3 {
                    assert!(
                        (a[c] - b[c]).abs() < 1e-5,
                        "{kernel:?} ({x}, {y}): {a:?} {b:?}"
                    );
                }
                assert_eq!(b[3], 0.0);
            }
        }
    }
}
