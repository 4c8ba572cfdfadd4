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

/// The bicubic sampler of [`sample_rgba`] with AVX2 and FMA: the interior 4x4 window as eight
/// 256-bit multiply-adds (two pixels of a row per register), the Keys weights of the four taps
/// evaluated as one vector; windows that touch the border take the portable path. Differs from
/// [`sample_rgba`] only by rounding (fused multiply-adds, another summation order): below 4e-6
/// for values in [0, 1] (unit test).
#[cfg(target_arch = "x86_64")]
pub(crate) mod fma {
    use std::arch::x86_64::*;

    /// Per-call constants: the Horner coefficients of the Keys kernel for the four taps (far,
    /// near, near, far) and the tap offsets, as vectors.
    #[derive(Clone, Copy)]
    pub(crate) struct Cubic {
        c3: __m128,
        c2: __m128,
        c1: __m128,
        c0: __m128,
        a: f32,
        /// (w - 1, h - 1) as floats.
        pub(crate) wm: f32,
        pub(crate) hm: f32,
    }

    impl Cubic {
        /// The constants for Keys parameter `a` and a w x h image (both sides below 2^24).
        #[target_feature(enable = "avx2,fma")]
        pub(crate) fn new(a: f32, w: usize, h: usize) -> Self {
            // near(x) = ((a + 2) x - (a + 3)) x^2 + 1, far(x) = ((a x - 5 a) x + 8 a) x - 4 a.
            Cubic {
                c3: _mm_setr_ps(a, a + 2.0, a + 2.0, a),
                c2: _mm_setr_ps(-5.0 * a, -(a + 3.0), -(a + 3.0), -5.0 * a),
                c1: _mm_setr_ps(8.0 * a, 0.0, 0.0, 8.0 * a),
                c0: _mm_setr_ps(-4.0 * a, 1.0, 1.0, -4.0 * a),
                a,
                wm: (w.max(1) - 1) as f32,
                hm: (h.max(1) - 1) as f32,
            }
        }
        /// The Keys parameter.
        pub(crate) fn a(&self) -> f32 {
            self.a
        }
        /// Weights of the taps -1, 0, 1, 2 for the fraction `f` (distances 1 + f, f, 1 - f,
        /// 2 - f).
        #[target_feature(enable = "avx2,fma")]
        #[inline]
        pub(crate) fn weights(&self, f: f32) -> __m128 {
            let d = _mm_fmadd_ps(
                _mm_set1_ps(f),
                _mm_setr_ps(1.0, 1.0, -1.0, -1.0),
                _mm_setr_ps(1.0, 0.0, 1.0, 2.0),
            );
            let p = _mm_fmadd_ps(self.c3, d, self.c2);
            let p = _mm_fmadd_ps(p, d, self.c1);
            _mm_fmadd_ps(p, d, self.c0)
        }
    }

    /// Bicubic sample of the padded image at (x, y), borders replicated, clamped to [0, 1]
    /// (`k` made for this image's size): [`bicubic_inline!`] as a function.
    #[cfg(test)]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(crate) fn sample_bicubic(
        img: &[[f32; 4]],
        w: usize,
        h: usize,
        x: f32,
        y: f32,
        k: &Cubic,
    ) -> [f32; 4] {
        bicubic_inline!(img, w, h, x, y, k)
    }

    /// The body of [`sample_bicubic`], expanded in place (a `#[target_feature]` function
    /// cannot be forced inline, and the hot row loop must not pay a call per sample); only
    /// inside functions with AVX2 and FMA enabled, with `std::arch::x86_64::*` in scope.
    macro_rules! bicubic_inline {
        ($img:expr, $w:expr, $h:expr, $x:expr, $y:expr, $k:expr) => {{
            let (img, w, h, x, y, k): (&[[f32; 4]], usize, usize, f32, f32, &Cubic) =
                ($img, $w, $h, $x, $y, $k);
            let xc = x.clamp(0.0, k.wm);
            let yc = y.clamp(0.0, k.hm);
            // 0 <= xc, yc < 2^24: the 32-bit conversions are exact and cheaper than usize's.
            let (x0, y0) = (xc as i32, yc as i32);
            let (fx, fy) = (xc - x0 as f32, yc - y0 as f32);
            let (x0, y0) = (x0 as usize, y0 as usize);
            if !(x0 >= 1 && y0 >= 1 && x0 + 2 < w && y0 + 2 < h) {
                $crate::synth::warp::sample_rgba(
                    img,
                    w,
                    h,
                    x,
                    y,
                    $crate::synth::Kernel::Bicubic,
                    k.a(),
                )
            } else {
                let wx = _mm256_castps128_ps256(k.weights(fx));
                let wy = _mm256_castps128_ps256(k.weights(fy));
                // [wx0 x4, wx1 x4] and [wx2 x4, wx3 x4]: two adjacent pixels per register.
                let wx01 = _mm256_permutevar8x32_ps(wx, _mm256_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1));
                let wx23 = _mm256_permutevar8x32_ps(wx, _mm256_setr_epi32(2, 2, 2, 2, 3, 3, 3, 3));
                let o = (y0 - 1) * w + x0 - 1;
                // The last row's four pixels end at o + 3 w + 4 <= w h (interior window).
                let win = &img[o..o + 3 * w + 4];
                let p = win.as_ptr() as *const f32;
                // SAFETY: row j of the window is win[j w .. j w + 4], inside `win`.
                let ld = |j: usize| unsafe {
                    let r = p.add(j * w * 4);
                    (_mm256_loadu_ps(r), _mm256_loadu_ps(r.add(8)))
                };
                let ((a0, b0), (a1, b1)) = (ld(0), ld(1));
                let ((a2, b2), (a3, b3)) = (ld(2), ld(3));
                let s0 = _mm256_fmadd_ps(b0, wx23, _mm256_mul_ps(a0, wx01));
                let s1 = _mm256_fmadd_ps(b1, wx23, _mm256_mul_ps(a1, wx01));
                let s2 = _mm256_fmadd_ps(b2, wx23, _mm256_mul_ps(a2, wx01));
                let s3 = _mm256_fmadd_ps(b3, wx23, _mm256_mul_ps(a3, wx01));
                let wyj = |j: i32| _mm256_permutevar8x32_ps(wy, _mm256_set1_epi32(j));
                // Two independent chains (rows 0, 1 and rows 2, 3).
                let top = _mm256_fmadd_ps(s1, wyj(1), _mm256_mul_ps(s0, wyj(0)));
                let bot = _mm256_fmadd_ps(s3, wyj(3), _mm256_mul_ps(s2, wyj(2)));
                let acc = _mm256_add_ps(top, bot);
                let v = _mm_add_ps(_mm256_castps256_ps128(acc), _mm256_extractf128_ps(acc, 1));
                let v = _mm_min_ps(_mm_max_ps(v, _mm_setzero_ps()), _mm_set1_ps(1.0));
                let mut out = [0f32; 4];
                // SAFETY: `out` holds four floats.
                unsafe { _mm_storeu_ps(out.as_mut_ptr(), v) };
                out
            }
        }};
    }
    pub(crate) use bicubic_inline;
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

    /// The AVX2 / FMA bicubic sampler against the portable one: the same values up to
    /// rounding (4e-6, 1e-3 grey levels), borders included.
    #[test]
    fn fma_sampler_matches_portable() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            for (w, h) in [(23, 17), (4, 4), (1, 1), (5, 2)] {
                let img: Vec<f32> = (0..w * h * 3)
                    .map(|k| ((k * 7919) % 251) as f32 / 250.0)
                    .collect();
                let rgba = to_rgba(&img);
                for a in [-0.5, -0.75, -1.0, 0.0] {
                    // SAFETY: AVX2 and FMA checked above.
                    let kc = unsafe { fma::Cubic::new(a, w, h) };
                    for k in 0..3000 {
                        let x = (k as f32 * 0.377) % (w as f32 + 4.0) - 2.0;
                        let y = (k as f32 * 0.611) % (h as f32 + 4.0) - 2.0;
                        let p = sample_rgba(&rgba, w, h, x, y, Kernel::Bicubic, a);
                        // SAFETY: as above.
                        let q = unsafe { fma::sample_bicubic(&rgba, w, h, x, y, &kc) };
                        for c in 0..4 {
                            assert!((p[c] - q[c]).abs() < 4e-6, "a={a} ({x}, {y}): {p:?} {q:?}");
                        }
                        assert_eq!(q[3], 0.0);
                    }
                }
            }
        }
    }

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
