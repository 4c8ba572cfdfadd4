//! Run-time choice between the portable form of a hot synthesis / post kernel and an
//! AVX2-enabled copy of the same scalar code (the compiler then uses VEX three-operand and wider
//! vector forms). No FMA is enabled and Rust never contracts or reorders float operations, so
//! both copies compute bit-identical values; the unit tests run both and compare them. Kernels
//! written with AVX2 / FMA intrinsics ([`use_fma`]) differ by rounding only, within the
//! tolerance their unit tests state, and keep the portable form as the reference.

/// True where the AVX2 copies run (x86-64 with AVX2).
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn use_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// True where the AVX2 + FMA kernels run (x86-64 with both); those differ from the portable
/// ones by rounding only, each within the tolerance its unit test states.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn use_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// Calls `$fast(args)` (the same body compiled with AVX2 enabled) where [`use_avx2`], else the
/// portable `$plain(args)`.
macro_rules! dispatch {
    ($plain:ident, $fast:ident, ($($a:expr),*)) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if $crate::synth::simd::use_avx2() {
                // SAFETY: `use_avx2` checked that the CPU supports AVX2.
                unsafe { $fast($($a),*) }
            } else {
                $plain($($a),*)
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            $plain($($a),*)
        }
    }};
}

/// Defines `$fast`, an AVX2-enabled copy of the `#[inline(always)]` kernel `$plain`.
macro_rules! avx2_copy {
    ($plain:ident, $fast:ident, ($($a:ident: $t:ty),*) $(-> $r:ty)?) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn $fast($($a: $t),*) $(-> $r)? {
            $plain($($a),*)
        }
    };
}

pub(crate) use {avx2_copy, dispatch};
