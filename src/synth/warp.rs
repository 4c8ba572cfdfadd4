//! Backward warping kernels: bilinear and bicubic (Keys, parameter `a`) samplers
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
    let mut out = crate::scratch::F4.take_dirty(img.len() / 3); // every element is written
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

/// The bicubic sampler of [`sample_rgba`] with AVX2 and FMA, across pixels: the positions,
/// window offsets and Keys weights of eight output pixels one pixel per lane, then each
/// interior 4x4 window as eight 256-bit multiply-adds (two pixels of a row per register);
/// windows that touch the border take the portable path. Differs from [`sample_rgba`] only by
/// rounding (fused multiply-adds, another summation order): below 4e-6 for values in [0, 1]
/// (unit test).
#[cfg(target_arch = "x86_64")]
pub(crate) mod fma {
    use std::arch::x86_64::*;

    /// Per-call constants: the Horner coefficients of the Keys kernel per tap and the image's
    /// largest coordinates.
    #[derive(Clone, Copy)]
    pub(crate) struct Cubic {
        a: f32,
        /// (w - 1, h - 1) as floats.
        wm: f32,
        hm: f32,
        /// Per tap -1, 0, 1, 2: the sign and offset of its distance from the fraction f
        /// (1 + f, f, 1 - f, 2 - f) and the coefficients c3, c2, c1, c0 of its cubic.
        taps: [[f32; 6]; 4],
    }

    impl Cubic {
        /// The constants for Keys parameter `a` and a w x h image (both sides below 2^24).
        pub(crate) fn new(a: f32, w: usize, h: usize) -> Self {
            // near(x) = ((a + 2) x - (a + 3)) x^2 + 1, far(x) = ((a x - 5 a) x + 8 a) x - 4 a.
            Cubic {
                a,
                wm: (w.max(1) - 1) as f32,
                hm: (h.max(1) - 1) as f32,
                taps: [
                    [1.0, 1.0, a, -5.0 * a, 8.0 * a, -4.0 * a],
                    [1.0, 0.0, a + 2.0, -(a + 3.0), 0.0, 1.0],
                    [-1.0, 1.0, a + 2.0, -(a + 3.0), 0.0, 1.0],
                    [-1.0, 2.0, a, -5.0 * a, 8.0 * a, -4.0 * a],
                ],
            }
        }
    }

    /// The flows `ft[g .. g + m]` (`1 <= m <= 8`) one lane per pixel, x and y components apart
    /// (lanes past `m` repeat the last pixel).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn group_flows(ft: &[[f32; 2]], g: usize, m: usize) -> (__m256, __m256) {
        if m == 8 {
            let p = ft[g..g + 8].as_ptr() as *const f32;
            // SAFETY: eight two-float pixels are 16 floats.
            let (a, b) = unsafe { (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))) };
            let order =
                |v: __m256| _mm256_castpd_ps(_mm256_permute4x64_pd::<0xD8>(_mm256_castps_pd(v)));
            (
                order(_mm256_shuffle_ps::<0x88>(a, b)),
                order(_mm256_shuffle_ps::<0xDD>(a, b)),
            )
        } else {
            let (mut u, mut v) = ([0f32; 8], [0f32; 8]);
            for j in 0..8 {
                let f = ft[g + j.min(m - 1)];
                (u[j], v[j]) = (f[0], f[1]);
            }
            // SAFETY: both arrays hold eight floats.
            unsafe { (_mm256_loadu_ps(u.as_ptr()), _mm256_loadu_ps(v.as_ptr())) }
        }
    }

    /// Bilinear samples of the image at the pixels `x0 ..` of row `py` displaced by `ft` (one
    /// flow per output pixel; `out` as long), borders replicated: eight pixels at a time, their
    /// positions, taps and weights one pixel per lane, then per pixel the four taps as one
    /// multiply and three multiply-adds of four channels. The expressions of
    /// [`super::sample_rgba`]'s bilinear case; differs from it by the fused rounding only
    /// (unit test: below 1e-6).
    #[target_feature(enable = "avx2,fma")]
    pub(crate) fn bilinear_run(
        img: &[[f32; 4]],
        w: usize,
        h: usize,
        x0: usize,
        py: f32,
        ft: &[[f32; 2]],
        out: &mut [[f32; 4]],
    ) {
        let n = ft.len().min(out.len());
        assert!(img.len() >= w * h && w > 0 && h > 0);
        let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let (wm, hm) = ((w - 1) as f32, (h - 1) as f32);
        let (wmi, hmi) = (
            _mm256_set1_epi32(w as i32 - 1),
            _mm256_set1_epi32(h as i32 - 1),
        );
        let wi = _mm256_set1_epi32(w as i32);
        let (one, ione) = (_mm256_set1_ps(1.0), _mm256_set1_epi32(1));
        let mut g = 0;
        while g < n {
            let m = (n - g).min(8);
            let (fx, fy) = group_flows(ft, g, m);
            let sx = _mm256_add_ps(_mm256_add_ps(_mm256_set1_ps((x0 + g) as f32), lanes), fx);
            let sy = _mm256_add_ps(_mm256_set1_ps(py), fy);
            // `f32::clamp` (a NaN coordinate gives NaN there and 0 from max here: the scalar
            // form would index with `NaN as usize` = 0 as well).
            let xc = _mm256_min_ps(_mm256_max_ps(sx, _mm256_setzero_ps()), _mm256_set1_ps(wm));
            let yc = _mm256_min_ps(_mm256_max_ps(sy, _mm256_setzero_ps()), _mm256_set1_ps(hm));
            let (xi, yi) = (_mm256_cvttps_epi32(xc), _mm256_cvttps_epi32(yc));
            let fxv = _mm256_sub_ps(xc, _mm256_cvtepi32_ps(xi));
            let fyv = _mm256_sub_ps(yc, _mm256_cvtepi32_ps(yi));
            let x1 = _mm256_min_epi32(_mm256_add_epi32(xi, ione), wmi);
            let y1 = _mm256_min_epi32(_mm256_add_epi32(yi, ione), hmi);
            let (r0, r1) = (_mm256_mullo_epi32(yi, wi), _mm256_mullo_epi32(y1, wi));
            let (gx, gy) = (_mm256_sub_ps(one, fxv), _mm256_sub_ps(one, fyv));
            let mut k = [[0i32; 8]; 4];
            let mut wt = [[0f32; 8]; 4];
            // SAFETY: every store writes eight lanes into an eight-element array.
            unsafe {
                for (t, v) in [
                    _mm256_add_epi32(r0, xi),
                    _mm256_add_epi32(r0, x1),
                    _mm256_add_epi32(r1, xi),
                    _mm256_add_epi32(r1, x1),
                ]
                .into_iter()
                .enumerate()
                {
                    _mm256_storeu_si256(k[t].as_mut_ptr() as *mut __m256i, v);
                }
                for (t, v) in [
                    _mm256_mul_ps(gx, gy),
                    _mm256_mul_ps(fxv, gy),
                    _mm256_mul_ps(gx, fyv),
                    _mm256_mul_ps(fxv, fyv),
                ]
                .into_iter()
                .enumerate()
                {
                    _mm256_storeu_ps(wt[t].as_mut_ptr(), v);
                }
            }
            for j in 0..m {
                // Every tap index is y w + x with x < w, y < h (clamped above): inside `img`.
                let px = |t: usize| {
                    let i = k[t][j] as usize;
                    debug_assert!(i < w * h);
                    // SAFETY: i < w h <= img.len() (asserted on entry), one four-float pixel.
                    unsafe { _mm_loadu_ps(img.get_unchecked(i).as_ptr()) }
                };
                let b = |t: usize| _mm_set1_ps(wt[t][j]);
                let v = _mm_fmadd_ps(
                    b(3),
                    px(3),
                    _mm_fmadd_ps(
                        b(2),
                        px(2),
                        _mm_fmadd_ps(b(1), px(1), _mm_mul_ps(b(0), px(0))),
                    ),
                );
                // SAFETY: one four-float pixel.
                unsafe { _mm_storeu_ps(out[g + j].as_mut_ptr(), v) };
            }
            g += m;
        }
    }

    /// Bicubic samples of the padded image at the pixels `x0 ..` of row `py` displaced by
    /// `ft` (one flow per output pixel; `out` as long), borders replicated, clamped to [0, 1]:
    /// eight pixels at a time, first their positions, window offsets and Keys weights one
    /// pixel per lane, then per pixel the 4x4 window summed down the columns (eight
    /// multiply-adds over two pixels per register, the row weights broadcast) and across (four
    /// on one pixel).
    /// Windows that touch the border take the portable path. Differs from
    /// [`super::sample_rgba`] by rounding only (unit test: below 4e-6).
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn bicubic_run(
        img: &[[f32; 4]],
        w: usize,
        h: usize,
        k: &Cubic,
        x0: usize,
        py: f32,
        ft: &[[f32; 2]],
        out: &mut [[f32; 4]],
    ) {
        let n = ft.len().min(out.len());
        let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let (wi, hi) = (_mm256_set1_epi32(w as i32), _mm256_set1_epi32(h as i32));
        let ione = _mm256_set1_epi32(1);
        let mut g = 0;
        while g < n {
            let m = (n - g).min(8);
            let (fx, fy) = group_flows(ft, g, m);
            // x as f32 is exact below 2^24; the scalar forms add px + f the same way.
            let sx = _mm256_add_ps(_mm256_add_ps(_mm256_set1_ps((x0 + g) as f32), lanes), fx);
            let sy = _mm256_add_ps(_mm256_set1_ps(py), fy);
            let xc = _mm256_min_ps(_mm256_max_ps(sx, _mm256_setzero_ps()), _mm256_set1_ps(k.wm));
            let yc = _mm256_min_ps(_mm256_max_ps(sy, _mm256_setzero_ps()), _mm256_set1_ps(k.hm));
            let (xi, yi) = (_mm256_cvttps_epi32(xc), _mm256_cvttps_epi32(yc));
            let fxv = _mm256_sub_ps(xc, _mm256_cvtepi32_ps(xi));
            let fyv = _mm256_sub_ps(yc, _mm256_cvtepi32_ps(yi));
            // Interior: x0 >= 1, y0 >= 1, x0 + 2 < w, y0 + 2 < h.
            let two = _mm256_set1_epi32(2);
            let inner = _mm256_and_si256(
                _mm256_and_si256(
                    _mm256_cmpgt_epi32(xi, _mm256_setzero_si256()),
                    _mm256_cmpgt_epi32(yi, _mm256_setzero_si256()),
                ),
                _mm256_and_si256(
                    _mm256_cmpgt_epi32(wi, _mm256_add_epi32(xi, two)),
                    _mm256_cmpgt_epi32(hi, _mm256_add_epi32(yi, two)),
                ),
            );
            let inner = _mm256_movemask_ps(_mm256_castsi256_ps(inner));
            // Window origin (y0 - 1) w + x0 - 1 (w h < 2^31).
            let off = _mm256_sub_epi32(
                _mm256_add_epi32(_mm256_mullo_epi32(_mm256_sub_epi32(yi, ione), wi), xi),
                ione,
            );
            let mut offs = [0i32; 8];
            let mut wts = [[0f32; 8]; 8]; // wx taps 0..4, then wy taps 0..4
            let (mut sxs, mut sys) = ([0f32; 8], [0f32; 8]);
            // SAFETY: every store writes eight lanes into an eight-element array.
            unsafe {
                _mm256_storeu_si256(offs.as_mut_ptr() as *mut __m256i, off);
                _mm256_storeu_ps(sxs.as_mut_ptr(), sx);
                _mm256_storeu_ps(sys.as_mut_ptr(), sy);
                for (t, c) in k.taps.iter().enumerate() {
                    let s = _mm256_set1_ps(c[0]);
                    let o = _mm256_set1_ps(c[1]);
                    for (f, row) in [(fxv, t), (fyv, t + 4)] {
                        let d = _mm256_fmadd_ps(f, s, o);
                        let p = _mm256_fmadd_ps(_mm256_set1_ps(c[2]), d, _mm256_set1_ps(c[3]));
                        let p = _mm256_fmadd_ps(p, d, _mm256_set1_ps(c[4]));
                        let p = _mm256_fmadd_ps(p, d, _mm256_set1_ps(c[5]));
                        _mm256_storeu_ps(wts[row].as_mut_ptr(), p);
                    }
                }
            }
            for j in 0..m {
                if inner & (1 << j) == 0 {
                    out[g + j] = super::sample_rgba(
                        img,
                        w,
                        h,
                        sxs[j],
                        sys[j],
                        crate::synth::Kernel::Bicubic,
                        k.a,
                    );
                    continue;
                }
                let o = offs[j] as usize;
                // The last row's four pixels end at o + 3 w + 4 <= w h (interior window).
                let win = &img[o..o + 3 * w + 4];
                let p = win.as_ptr() as *const f32;
                let b = |r: usize| _mm256_set1_ps(wts[r][j]);
                // SAFETY: row r of the window is win[r w .. r w + 4], inside `win`.
                let v = unsafe {
                    let ld = |r: usize, c: usize| _mm256_loadu_ps(p.add(r * w * 4 + c));
                    // Down the columns: (x0 - 1, x0) and (x0 + 1, x0 + 2), rows 0, 1 and 2, 3
                    // in two chains each.
                    let col = |c: usize| {
                        let top = _mm256_fmadd_ps(ld(1, c), b(5), _mm256_mul_ps(ld(0, c), b(4)));
                        let bot = _mm256_fmadd_ps(ld(3, c), b(7), _mm256_mul_ps(ld(2, c), b(6)));
                        _mm256_add_ps(top, bot)
                    };
                    let (va, vb) = (col(0), col(8));
                    let bx = |r: usize| _mm_set1_ps(wts[r][j]);
                    let (lo, hi) = (_mm256_castps256_ps128, |v| _mm256_extractf128_ps::<1>(v));
                    let s0 = _mm_fmadd_ps(hi(va), bx(1), _mm_mul_ps(lo(va), bx(0)));
                    let s1 = _mm_fmadd_ps(hi(vb), bx(3), _mm_mul_ps(lo(vb), bx(2)));
                    let v = _mm_add_ps(s0, s1);
                    _mm_min_ps(_mm_max_ps(v, _mm_setzero_ps()), _mm_set1_ps(1.0))
                };
                // SAFETY: one four-float pixel.
                unsafe { _mm_storeu_ps(out[g + j].as_mut_ptr(), v) };
            }
            g += m;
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
        return Err(crate::Error::mismatch(
            "warp",
            format!(
                "image is {w}x{h}x{c}, flow {}x{}; expected a non-empty RGB image and a flow \
             of the same size",
                fu.ncols(),
                fu.nrows()
            ),
        ));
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

    /// The across-pixels AVX2 / FMA runs (bicubic and bilinear) against the portable sampler:
    /// within 4e-6 and 1e-6 (rounding), borders, runs shorter than a group and strong
    /// displacements included.
    #[test]
    fn fma_run_matches_portable() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            for (w, h) in [(23, 17), (4, 4), (1, 1), (5, 2), (70, 9)] {
                let img: Vec<f32> = (0..w * h * 3)
                    .map(|k| ((k * 7919) % 251) as f32 / 250.0)
                    .collect();
                let rgba = to_rgba(&img);
                for a in [-0.5, -0.75, 0.0] {
                    let kc = fma::Cubic::new(a, w, h);
                    for y in 0..h {
                        for (x0, n) in [(0, w), (w / 3, w - w / 3), (w - 1, 1)] {
                            let ft: Vec<[f32; 2]> = (0..n)
                                .map(|j| {
                                    let k = (y * w + x0 + j) as f32;
                                    [(k * 0.377) % 9.0 - 4.5, (k * 0.611) % 7.0 - 3.5]
                                })
                                .collect();
                            let mut out = vec![[9f32; 4]; n];
                            let mut lin = vec![[9f32; 4]; n];
                            // SAFETY: as above.
                            unsafe {
                                fma::bicubic_run(&rgba, w, h, &kc, x0, y as f32, &ft, &mut out);
                                fma::bilinear_run(&rgba, w, h, x0, y as f32, &ft, &mut lin);
                            };
                            for j in 0..n {
                                let (sx, sy) = ((x0 + j) as f32 + ft[j][0], y as f32 + ft[j][1]);
                                let p = sample_rgba(&rgba, w, h, sx, sy, Kernel::Bicubic, a);
                                let q = sample_rgba(&rgba, w, h, sx, sy, Kernel::Bilinear, a);
                                for c in 0..4 {
                                    assert!(
                                        (p[c] - out[j][c]).abs() < 4e-6,
                                        "{w}x{h} a={a} ({sx}, {sy}): {p:?} {:?}",
                                        out[j]
                                    );
                                    assert!(
                                        (q[c] - lin[j][c]).abs() < 1e-6,
                                        "bilinear {w}x{h} ({sx}, {sy}): {q:?} {:?}",
                                        lin[j]
                                    );
                                }
                            }
                        }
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
