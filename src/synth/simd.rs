//! Run-time choice of the hot synthesis / post kernels written with AVX2 and FMA intrinsics
//! ([`use_fma`]). Each keeps its portable form as the reference (and the fallback elsewhere);
//! those that only reorder or fuse float operations differ by rounding, within the tolerance
//! their unit tests state, and those that only skip provably unchanged work or restructure
//! memory traffic are bit-identical to it (their unit tests compare bits).

use std::sync::atomic::{AtomicBool, Ordering};

/// Set by [`force_portable`]: every kernel takes its portable form.
static PORTABLE: AtomicBool = AtomicBool::new(false);

/// True where the AVX2 + FMA kernels run (x86-64 with both, unless [`force_portable`]).
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn use_fma() -> bool {
    !PORTABLE.load(Ordering::Relaxed)
        && std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
}

/// Makes the synthesis and post kernels take their portable (reference) forms from now on,
/// process-wide (`true`), or the fast ones again (`false`): for comparing the two paths.
pub fn force_portable(on: bool) {
    PORTABLE.store(on, Ordering::Relaxed);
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
