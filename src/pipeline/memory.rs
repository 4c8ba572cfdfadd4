//! The working set of a run, estimated from the frame size, and its check against the memory
//! the operating system lets the process use (`RLIMIT_AS`, the cgroup's limit). On stable Rust
//! a failed allocation aborts the process, so a run that cannot fit is refused up front, with
//! a message naming the need and the limit, before anything frame-sized is allocated.
//!
//! The estimate is measured, not derived: peak resident memory of `interp` (CPU backend) on
//! 640x360 and 1280x720 y4m clips was 149 / 538 MiB at `--quality balanced` and 244 / 1008 MiB
//! at `best` (which `live` also reaches: its ladder times every composite level on the first
//! pair), i.e. about 700 and 1200 bytes per pixel with a small fixed part. No paper equation
//! lives here.

use crate::os::MemoryLimits;
use crate::{Error, Result};

/// The fixed part of a run's working set (code, thread stacks, pools), bytes.
pub const BASE_BYTES: u64 = 64 << 20;

/// Bytes per pixel of the working set at the `fast` and `balanced` presets.
pub const PER_PIXEL: u64 = 700;

/// Bytes per pixel of the working set of `live` (the ladder's methods side by side; once also
/// of the removed `best` preset, whence the name).
pub const PER_PIXEL_BEST: u64 = 1200;

/// Room an address-space limit must leave beyond the estimate (threads started later, their
/// stacks, libraries loaded on demand), bytes.
pub const ADDRESS_SPACE_SLACK: u64 = 64 << 20;

/// The estimated working set of a run on `width` x `height` frames at `per_pixel` bytes per
/// pixel ([`PER_PIXEL`], [`PER_PIXEL_BEST`]); 16-bit sources (`deep`) need a quarter more.
pub fn working_set(width: usize, height: usize, per_pixel: u64, deep: bool) -> u64 {
    let pixels = (width as u64).saturating_mul(height as u64);
    let per = if deep {
        per_pixel + per_pixel / 4
    } else {
        per_pixel
    };
    BASE_BYTES.saturating_add(pixels.saturating_mul(per))
}

const MIB: u64 = 1 << 20;

/// Refuses a run whose working set `need` (bytes) for `width` x `height` frames of `what` is
/// over what the operating system lets this process use now ([`crate::os::memory_limits`]).
pub fn check(what: &str, width: usize, height: usize, need: u64) -> Result<()> {
    check_against(&crate::os::memory_limits(), what, width, height, need)
}

/// [`check`] against given limits: the address-space limit less what is in use must hold the
/// need plus [`ADDRESS_SPACE_SLACK`]; the cgroup limit must hold the need plus the process's
/// resident memory now.
pub fn check_against(
    limits: &MemoryLimits,
    what: &str,
    width: usize,
    height: usize,
    need: u64,
) -> Result<()> {
    let refuse = |limit: String| Error::MemoryLimit {
        what: what.to_string(),
        width,
        height,
        need_mib: need.div_ceil(MIB),
        limit,
    };
    if let Some((limit, used)) = limits.address_space {
        if used
            .saturating_add(need)
            .saturating_add(ADDRESS_SPACE_SLACK)
            > limit
        {
            return Err(refuse(format!(
                "the address-space limit (RLIMIT_AS, `ulimit -v`) is {} MiB with {} MiB of it in \
                 use: raise the limit or give smaller frames",
                limit / MIB,
                used.div_ceil(MIB)
            )));
        }
    }
    if let Some((limit, path, resident)) = &limits.cgroup {
        if resident.saturating_add(need) > *limit {
            return Err(refuse(format!(
                "the cgroup memory limit ({}) is {} MiB with {} MiB resident in this process: \
                 raise the limit or give smaller frames",
                path.display(),
                limit / MIB,
                resident.div_ceil(MIB)
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_over_either_limit_naming_need_and_limit() {
        let need = working_set(3840, 2160, PER_PIXEL_BEST, false);
        assert_eq!(need, BASE_BYTES + 3840 * 2160 * 1200);
        let none = MemoryLimits::default();
        assert!(check_against(&none, "in.y4m", 3840, 2160, need).is_ok());
        let as_limit = MemoryLimits {
            address_space: Some((2048 * MIB, 300 * MIB)),
            cgroup: None,
        };
        let e = check_against(&as_limit, "in.y4m", 3840, 2160, need)
            .unwrap_err()
            .to_string();
        assert!(e.contains("in.y4m") && e.contains("3840x2160"), "{e}");
        assert!(e.contains(&format!("{} MiB", need.div_ceil(MIB))), "{e}");
        assert!(e.contains("RLIMIT_AS") && e.contains("2048 MiB"), "{e}");
        // Small frames fit the same limit.
        let small = working_set(640, 360, PER_PIXEL_BEST, false);
        assert!(check_against(&as_limit, "in.y4m", 640, 360, small).is_ok());
        let cg = MemoryLimits {
            address_space: None,
            cgroup: Some((1024 * MIB, "/sys/fs/cgroup/x/memory.max".into(), 100 * MIB)),
        };
        let e = check_against(&cg, "in.y4m", 3840, 2160, need)
            .unwrap_err()
            .to_string();
        assert!(e.contains("memory.max") && e.contains("1024 MiB"), "{e}");
        assert!(check_against(&cg, "in.y4m", 640, 360, small).is_ok());
    }

    #[test]
    fn the_limits_of_this_process_read_without_error() {
        // Whatever this machine has; a limit read must be a real one.
        let l = crate::os::memory_limits();
        if let Some((limit, used)) = l.address_space {
            assert!(limit > 0 && used > 0);
        }
        if let Some((limit, _, _)) = l.cgroup {
            assert!(limit > 0);
        }
    }
}
