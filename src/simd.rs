//! AVX2 + FMA building blocks shared by the synthesis and post kernels: pixel transposes
//! between four-lane pixels and one register per lane, and a vector `exp`. Which kernels run is
//! the caller's [`CpuLevel`](crate::cpu::CpuLevel); these helpers assume it allowed FMA.

/// Eight four-lane pixels from `p` as one register per lane (pixel order kept).
///
/// # Safety
/// `p` must point to eight readable pixels; AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(crate) unsafe fn load_aos4(p: *const [f32; 4]) -> [std::arch::x86_64::__m256; 4] {
    use std::arch::x86_64::*;
    let f = p as *const f32;
    // SAFETY: the caller guarantees 32 readable floats at `f`.
    let (a, b, c, d) = unsafe {
        (
            _mm256_loadu_ps(f),
            _mm256_loadu_ps(f.add(8)),
            _mm256_loadu_ps(f.add(16)),
            _mm256_loadu_ps(f.add(24)),
        )
    };
    // (p0 | p4), (p1 | p5), (p2 | p6), (p3 | p7), then a 4x4 transpose in each half.
    let q0 = _mm256_permute2f128_ps::<0x20>(a, c);
    let q1 = _mm256_permute2f128_ps::<0x31>(a, c);
    let q2 = _mm256_permute2f128_ps::<0x20>(b, d);
    let q3 = _mm256_permute2f128_ps::<0x31>(b, d);
    let t0 = _mm256_unpacklo_ps(q0, q1);
    let t1 = _mm256_unpackhi_ps(q0, q1);
    let t2 = _mm256_unpacklo_ps(q2, q3);
    let t3 = _mm256_unpackhi_ps(q2, q3);
    [
        _mm256_shuffle_ps::<0x44>(t0, t2),
        _mm256_shuffle_ps::<0xEE>(t0, t2),
        _mm256_shuffle_ps::<0x44>(t1, t3),
        _mm256_shuffle_ps::<0xEE>(t1, t3),
    ]
}

/// The inverse of [`load_aos4`]: one register per lane stored as eight four-lane pixels.
///
/// # Safety
/// `p` must point to eight writable pixels; AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(crate) unsafe fn store_aos4(p: *mut [f32; 4], [x, y, z, w]: [std::arch::x86_64::__m256; 4]) {
    use std::arch::x86_64::*;
    let t0 = _mm256_unpacklo_ps(x, y);
    let t1 = _mm256_unpackhi_ps(x, y);
    let t2 = _mm256_unpacklo_ps(z, w);
    let t3 = _mm256_unpackhi_ps(z, w);
    // (p0 | p4), (p1 | p5), (p2 | p6), (p3 | p7)
    let q0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let q1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
    let q2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let q3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
    let f = p as *mut f32;
    // SAFETY: the caller guarantees 32 writable floats at `f`.
    unsafe {
        _mm256_storeu_ps(f, _mm256_permute2f128_ps::<0x20>(q0, q1));
        _mm256_storeu_ps(f.add(8), _mm256_permute2f128_ps::<0x20>(q2, q3));
        _mm256_storeu_ps(f.add(16), _mm256_permute2f128_ps::<0x31>(q0, q1));
        _mm256_storeu_ps(f.add(24), _mm256_permute2f128_ps::<0x31>(q2, q3));
    }
}

/// Three registers (r, g, b of eight pixels) as eight four-lane pixels `[r, g, b, 0]`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(crate) fn soa3_to_pixels(
    [x, y, z]: [std::arch::x86_64::__m256; 3],
) -> [std::arch::x86_64::__m128; 8] {
    use std::arch::x86_64::*;
    let w = _mm256_setzero_ps();
    let t0 = _mm256_unpacklo_ps(x, y);
    let t1 = _mm256_unpackhi_ps(x, y);
    let t2 = _mm256_unpacklo_ps(z, w);
    let t3 = _mm256_unpackhi_ps(z, w);
    // (p0 | p4), (p1 | p5), (p2 | p6), (p3 | p7)
    let q = [
        _mm256_shuffle_ps::<0x44>(t0, t2),
        _mm256_shuffle_ps::<0xEE>(t0, t2),
        _mm256_shuffle_ps::<0x44>(t1, t3),
        _mm256_shuffle_ps::<0xEE>(t1, t3),
    ];
    let lo = |v: __m256| _mm256_castps256_ps128(v);
    let hi = |v: __m256| _mm256_extractf128_ps::<1>(v);
    [
        lo(q[0]),
        lo(q[1]),
        lo(q[2]),
        lo(q[3]),
        hi(q[0]),
        hi(q[1]),
        hi(q[2]),
        hi(q[3]),
    ]
}

/// Two registers (x and y of eight pixels) stored as eight two-lane pixels.
///
/// # Safety
/// `p` must point to eight writable pixels; AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(crate) unsafe fn store_aos2(
    p: *mut [f32; 2],
    x: std::arch::x86_64::__m256,
    y: std::arch::x86_64::__m256,
) {
    use std::arch::x86_64::*;
    let lo = _mm256_unpacklo_ps(x, y); // p0 p1 | p4 p5
    let hi = _mm256_unpackhi_ps(x, y); // p2 p3 | p6 p7
    let f = p as *mut f32;
    // SAFETY: the caller guarantees 16 writable floats at `f`.
    unsafe {
        _mm256_storeu_ps(f, _mm256_permute2f128_ps::<0x20>(lo, hi));
        _mm256_storeu_ps(f.add(8), _mm256_permute2f128_ps::<0x31>(lo, hi));
    }
}

/// Lane-wise e^x (AVX2 / FMA); see the body for the method.
#[cfg(target_arch = "x86_64")]
pub(crate) use fma_exp::exp256;

#[cfg(target_arch = "x86_64")]
mod fma_exp {
    use std::arch::x86_64::*;

    /// e^x for |x| <= 88 (Cephes-style: x = n ln 2 + r, |r| <= ln 2 / 2, a degree-5 polynomial
    /// for (e^r - 1 - r) / r^2, 2^n through the exponent bits): relative error about 2e-7.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(crate) fn exp256(x: __m256) -> __m256 {
        let x = _mm256_min_ps(
            _mm256_max_ps(x, _mm256_set1_ps(-87.0)),
            _mm256_set1_ps(88.0),
        );
        let n = _mm256_round_ps(
            _mm256_mul_ps(x, _mm256_set1_ps(std::f32::consts::LOG2_E)),
            _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC,
        );
        // ln 2 split in two parts so that n * hi is exact.
        let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693_359_4), x);
        let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.121_944_4e-4), r);
        let mut p = _mm256_set1_ps(1.987_569_1e-4);
        for c in [1.398_2e-3, 8.333_452e-3, 4.166_579_6e-2, 0.166_666_65, 0.5] {
            p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
        }
        let e = _mm256_fmadd_ps(
            p,
            _mm256_mul_ps(r, r),
            _mm256_add_ps(r, _mm256_set1_ps(1.0)),
        );
        let pow2 = _mm256_castsi256_ps(_mm256_slli_epi32(
            _mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)),
            23,
        ));
        _mm256_mul_ps(e, pow2)
    }
}
