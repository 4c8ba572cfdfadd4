//! Run-time choice between the portable form of a hot kernel and an AVX2-enabled copy of the
//! same scalar code (the compiler then vectorizes it 8 lanes wide). No FMA is enabled and Rust
//! never contracts or reorders float operations, so both copies compute identical values; the
//! tests switch the AVX2 copies off ([`set_simd`]) to check that. The few hand-written AVX2 +
//! FMA kernels ([`use_avx2_fma`]) round differently and are tested within a tolerance.

use std::sync::atomic::{AtomicBool, Ordering};

/// Whether the AVX2 copies may run (where the CPU has AVX2).
static SIMD: AtomicBool = AtomicBool::new(true);

/// Enables or disables the AVX2 kernels (process-wide; both forms give the same numbers).
#[cfg(test)]
pub(crate) fn set_simd(on: bool) {
    SIMD.store(on, Ordering::Relaxed);
}

/// True where the AVX2 kernels are used.
#[cfg(target_arch = "x86_64")]
pub(crate) fn use_avx2() -> bool {
    SIMD.load(Ordering::Relaxed) && std::arch::is_x86_feature_detected!("avx2")
}

/// True where the AVX2 + FMA kernels (hand-written, tested against the portable forms within
/// a stated tolerance) are used.
#[cfg(target_arch = "x86_64")]
pub(crate) fn use_avx2_fma() -> bool {
    use_avx2() && std::arch::is_x86_feature_detected!("fma")
}

/// Calls `$fast(args)` (the same body compiled with AVX2 enabled) where [`use_avx2`], else the
/// portable `$plain(args)`.
macro_rules! dispatch {
    ($plain:ident, $fast:ident, ($($a:expr),*)) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if $crate::flow::simd::use_avx2() {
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
