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
