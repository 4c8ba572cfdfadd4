//! Process-wide allocator settings for streaming work.
//!
//! The pipeline allocates and frees frame-sized buffers (planes of 0.2 to 30 MB) for every pair.
//! glibc's malloc serves such blocks with `mmap` and gives them back with `munmap` (or trims the
//! heap top), so each new buffer is faulted in page by page again: about 4 ms per 640x360
//! bidirectional flow call was page faults. [`retain_freed_memory`] keeps freed memory in the
//! process for reuse instead (resident memory then stays at its peak rather than following the
//! working set). The binary calls it first thing; a library user may call it too. Elsewhere than
//! glibc it does nothing. No paper equation lives here.

/// Tells glibc's malloc to serve blocks up to 32 MB from its heaps (no per-block `mmap`), never
/// to trim freed memory from the heap top, and to grow the heap in 64 MB steps. Returns whether
/// the settings were taken (false off glibc).
pub fn retain_freed_memory() -> bool {
    imp::retain()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod imp {
    use std::os::raw::c_int;

    extern "C" {
        fn mallopt(param: c_int, value: c_int) -> c_int;
    }
    // From glibc's malloc.h.
    const M_TRIM_THRESHOLD: c_int = -1;
    const M_TOP_PAD: c_int = -2;
    const M_MMAP_THRESHOLD: c_int = -3;

    pub fn retain() -> bool {
        // SAFETY: mallopt only changes allocator parameters; it is called with documented
        // parameter codes and in-range values, and is thread-safe in glibc.
        unsafe {
            let a = mallopt(M_MMAP_THRESHOLD, 32 << 20);
            let b = mallopt(M_TRIM_THRESHOLD, c_int::MAX);
            let c = mallopt(M_TOP_PAD, 64 << 20);
            a == 1 && b == 1 && c == 1
        }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
mod imp {
    pub fn retain() -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn settings_are_taken_on_glibc() {
        let ok = super::retain_freed_memory();
        if cfg!(all(target_os = "linux", target_env = "gnu")) {
            assert!(ok, "mallopt refused the settings");
        } else {
            assert!(!ok);
        }
        // Allocation still works afterwards, large and small.
        let v = vec![1u8; 40 << 20];
        assert_eq!(v[v.len() - 1], 1);
        drop(v);
        let w = vec![2u16; 1 << 18];
        assert_eq!(w.iter().map(|&x| x as u64).sum::<u64>(), 2 << 18);
    }
}
