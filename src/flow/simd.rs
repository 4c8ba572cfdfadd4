//! The AVX2 copies of the flow kernels: [`avx2_copy`] compiles the same scalar code with AVX2
//! enabled (the compiler then vectorizes it 8 lanes wide), [`dispatch`] calls it where the
//! [`CpuLevel`](crate::cpu::CpuLevel) in the options allows, else the plain form. No FMA is
//! enabled and Rust never contracts or reorders float operations, so both copies compute
//! identical values (the tests run both levels and compare bits). The few hand-written AVX2 +
//! FMA kernels round differently and are tested within a tolerance.

/// Calls `$fast(args)` (the same body compiled with AVX2 enabled) where the level `$cpu`
/// allows AVX2, else the portable `$plain(args)`.
macro_rules! dispatch {
    ($cpu:expr, $plain:ident, $fast:ident, ($($a:expr),*)) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if $cpu.avx2() {
                // SAFETY: `avx2()` checked that the CPU supports AVX2.
                unsafe { $fast($($a),*) }
            } else {
                $plain($($a),*)
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = $cpu;
            $plain($($a),*)
        }
    }};
}

/// Defines `$fast`, an AVX2-enabled copy of the `#[inline(always)]` kernel `$plain`.
macro_rules! avx2_copy {
    ($plain:ident, $fast:ident, ($($a:ident: $t:ty),*)) => {
        $crate::flow::simd::avx2_copy!($plain, $fast, ($($a: $t),*) -> ());
    };
    ($plain:ident, $fast:ident, ($($a:ident: $t:ty),*) -> $r:ty) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        unsafe fn $fast($($a: $t),*) -> $r {
            $plain($($a),*)
        }
    };
}

pub(crate) use {avx2_copy, dispatch};

/// All-ones lanes where `0 <= xs <= xm` and `0 <= ys <= ym` (false for NaN), as the scalar
/// `xs >= 0.0 && xs <= xm && ys >= 0.0 && ys <= ym` of the flow kernels.
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) unsafe fn in_frame_avx2(
    xs: std::arch::x86_64::__m256,
    ys: std::arch::x86_64::__m256,
    xm: std::arch::x86_64::__m256,
    ym: std::arch::x86_64::__m256,
) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let zero = _mm256_setzero_ps();
    _mm256_and_ps(
        _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(xs, zero),
            _mm256_cmp_ps::<_CMP_LE_OQ>(xs, xm),
        ),
        _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(ys, zero),
            _mm256_cmp_ps::<_CMP_LE_OQ>(ys, ym),
        ),
    )
}
