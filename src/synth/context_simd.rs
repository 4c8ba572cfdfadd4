//! AVX2 forms of the pair context's per-pixel passes: the scene-cut statistics (histogram bins,
//! the photometric support count) and the rigidity inputs (flow magnitude, keyframe
//! difference). Each computes the same operations in the same order as its portable twin in
//! `super` (no FMA: every product and sum rounds as there), so the results are bit-identical;
//! `super::tests` compares them on random data with NaN, infinite, negative and out-of-range
//! values where the portable form defines them.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Histogram bins of `src` (16 bins of [0, 1]) into `dst`, as
/// `((v.clamp(0, 1) * 16) as u32).min(15)` (NaN -> 0): `min(max(16 v, 0), 15)` truncated, the
/// same value (16 v is exact, the clamp commutes with it, and truncation is monotone with
/// `trunc(15) = 15`); `max_ps(x, 0)` returns 0 for a NaN `x`.
///
/// # Safety
/// AVX2 must be available; `dst.len() >= src.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn hist_bins_avx2(src: &[f32], dst: &mut [u8]) {
    let n = src.len();
    assert!(dst.len() >= n);
    let (s16, zero, top) = (
        _mm256_set1_ps(16.0),
        _mm256_setzero_ps(),
        _mm256_set1_ps(15.0),
    );
    let mut i = 0;
    while i + 8 <= n {
        // SAFETY: i + 8 <= n <= both lengths.
        unsafe {
            let v = _mm256_loadu_ps(src.as_ptr().add(i));
            let x = _mm256_min_ps(_mm256_max_ps(_mm256_mul_ps(v, s16), zero), top);
            let k = _mm256_cvttps_epi32(x);
            let p16 = _mm_packus_epi32(_mm256_castsi256_si128(k), _mm256_extracti128_si256::<1>(k));
            let p8 = _mm_packus_epi16(p16, p16);
            _mm_storel_epi64(dst.as_mut_ptr().add(i) as *mut __m128i, p8);
        }
        i += 8;
    }
    for (d, &v) in dst[i..n].iter_mut().zip(&src[i..]) {
        *d = super::hist_bin(v);
    }
}

/// The support count of row `y` (even pixels `x = 0, 2, ...`): pixels whose forward-backward
/// error `e0` is below `occ` and whose luma `l0` differs by less than 0.1 from `l1` sampled
/// bilinearly (clamped) at `(x + u, y + v)`, as `super::supported_row`. Flows must be finite.
///
/// # Safety
/// AVX2 must be available; the row slices hold `w` values, `l1` holds `w * h`, and
/// `w * h < 2^31`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn supported_row_avx2(
    l1: &[f32],
    w: usize,
    h: usize,
    y: usize,
    (u, v, e0, l0): (&[f32], &[f32], &[f32], &[f32]),
    occ: f32,
) -> usize {
    assert!(u.len() >= w && v.len() >= w && e0.len() >= w && l0.len() >= w);
    assert!(l1.len() >= w * h && w * h < (1 << 31));
    // Even lanes of two 8-pixel loads (pixel order is irrelevant to a count).
    #[inline(always)]
    unsafe fn evens(p: *const f32) -> __m256 {
        // SAFETY: the caller reads 16 floats at p.
        unsafe { _mm256_shuffle_ps::<0b10_00_10_00>(_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))) }
    }
    let (wm1, hm1) = ((w - 1) as f32, (h - 1) as f32);
    let (vw, vwm1i, vhm1i) = (
        _mm256_set1_epi32(w as i32),
        _mm256_set1_epi32(w as i32 - 1),
        _mm256_set1_epi32(h as i32 - 1),
    );
    let (zero, one, vwm1, vhm1) = (
        _mm256_setzero_ps(),
        _mm256_set1_ps(1.0),
        _mm256_set1_ps(wm1),
        _mm256_set1_ps(hm1),
    );
    let (vocc, lim, sign) = (
        _mm256_set1_ps(occ),
        _mm256_set1_ps(0.1),
        _mm256_set1_ps(-0.0),
    );
    let yf = _mm256_set1_ps(y as f32);
    // The pixel offsets in the order `evens` gives them.
    let lanes = _mm256_setr_ps(0.0, 2.0, 8.0, 10.0, 4.0, 6.0, 12.0, 14.0);
    let mut count = 0usize;
    let mut x = 0;
    while x + 16 <= w {
        // SAFETY: x + 16 <= w: 16 readable values in every row slice; the gather indices are
        // clamped into the frame.
        unsafe {
            let xs = _mm256_add_ps(_mm256_set1_ps(x as f32), lanes);
            let sx = _mm256_add_ps(xs, evens(u.as_ptr().add(x)));
            let sy = _mm256_add_ps(yf, evens(v.as_ptr().add(x)));
            let sx = _mm256_min_ps(_mm256_max_ps(sx, zero), vwm1);
            let sy = _mm256_min_ps(_mm256_max_ps(sy, zero), vhm1);
            let x0 = _mm256_cvttps_epi32(sx);
            let y0 = _mm256_cvttps_epi32(sy);
            let x1 = _mm256_min_epi32(_mm256_add_epi32(x0, _mm256_set1_epi32(1)), vwm1i);
            let y1 = _mm256_min_epi32(_mm256_add_epi32(y0, _mm256_set1_epi32(1)), vhm1i);
            let fx = _mm256_sub_ps(sx, _mm256_cvtepi32_ps(x0));
            let fy = _mm256_sub_ps(sy, _mm256_cvtepi32_ps(y0));
            let r0 = _mm256_mullo_epi32(y0, vw);
            let r1 = _mm256_mullo_epi32(y1, vw);
            let g = |i: __m256i| _mm256_i32gather_ps::<4>(l1.as_ptr(), i);
            let (a, b) = (g(_mm256_add_epi32(r0, x0)), g(_mm256_add_epi32(r0, x1)));
            let (c, d) = (g(_mm256_add_epi32(r1, x0)), g(_mm256_add_epi32(r1, x1)));
            let gx = _mm256_sub_ps(one, fx);
            let top = _mm256_add_ps(_mm256_mul_ps(a, gx), _mm256_mul_ps(b, fx));
            let bot = _mm256_add_ps(_mm256_mul_ps(c, gx), _mm256_mul_ps(d, fx));
            let s = _mm256_add_ps(
                _mm256_mul_ps(top, _mm256_sub_ps(one, fy)),
                _mm256_mul_ps(bot, fy),
            );
            let diff = _mm256_andnot_ps(sign, _mm256_sub_ps(s, evens(l0.as_ptr().add(x))));
            let ok = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_LT_OQ>(evens(e0.as_ptr().add(x)), vocc),
                _mm256_cmp_ps::<_CMP_LT_OQ>(diff, lim),
            );
            count += (_mm256_movemask_ps(ok) as u32).count_ones() as usize;
        }
        x += 16;
    }
    count + super::supported_row(l1, w, h, y, x, (u, v, e0, l0), occ)
}

/// The rigidity inputs of one row (as `super::rigid_inputs_row`): the larger flow magnitude of
/// the two directions and the largest absolute keyframe difference over the three channels.
/// The portable body compiled with AVX2 enabled (it vectorizes over the row's slices).
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn rigid_inputs_row_avx2(
    flows: [&[f32]; 4],
    i0: &[f32],
    i1: &[f32],
    mag: &mut [f32],
    diff: &mut [f32],
) {
    super::rigid_inputs_row(flows, i0, i1, mag, diff)
}
