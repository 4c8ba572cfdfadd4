//! The CPU's vector level, detected once and passed to the kernels in their options.
//!
//! Every hot kernel with an AVX2 (or AVX2 + FMA) form keeps a plain-Rust `reference` twin beside
//! it; which one runs is the [`CpuLevel`] in the stage's options (`FlowOptions::cpu`,
//! `SynthOptions::cpu`, `PostOptions::cpu`), by default [`CpuLevel::detect`]. A test compares
//! the two by running the same call with `CpuLevel::Reference` and with the detected level: no
//! process-wide switch, so tests running in parallel cannot change each other's path.

use std::sync::OnceLock;

/// Which kernel forms may run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum CpuLevel {
    /// The plain-Rust reference forms only.
    Reference,
    /// AVX2 copies of the scalar code (bit-identical to the reference).
    Avx2,
    /// AVX2 and the hand-written AVX2 + FMA kernels (within their stated tolerances).
    Avx2Fma,
}

impl CpuLevel {
    /// The best level this CPU supports (detected on first use).
    pub fn detect() -> CpuLevel {
        static LEVEL: OnceLock<CpuLevel> = OnceLock::new();
        *LEVEL.get_or_init(|| {
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx2") {
                    if std::arch::is_x86_feature_detected!("fma") {
                        return CpuLevel::Avx2Fma;
                    }
                    return CpuLevel::Avx2;
                }
            }
            CpuLevel::Reference
        })
    }

    /// True where the AVX2 copies run: asked for, and supported by this CPU.
    #[inline]
    pub fn avx2(self) -> bool {
        self.min(CpuLevel::detect()) >= CpuLevel::Avx2
    }

    /// True where the AVX2 + FMA kernels run: asked for, and supported by this CPU.
    #[inline]
    pub fn fma(self) -> bool {
        self.min(CpuLevel::detect()) >= CpuLevel::Avx2Fma
    }
}

impl Default for CpuLevel {
    /// [`CpuLevel::detect`].
    fn default() -> Self {
        CpuLevel::detect()
    }
}
