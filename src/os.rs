//! What the operating system gives a live stream: a higher scheduling priority for the threads
//! that must wake on time, and memory locked against paging; and what it lets a process use:
//! the address-space limit and the cgroup's memory limit ([`memory_limits`]). No paper
//! equation lives here.

/// Niceness asked for the time-critical threads of a live stream (capture and the `encode`
/// stage's deadline guard): they sleep almost all the time and do little when they wake, so a
/// higher priority costs the compute threads nothing but lets them run at once on a busy
/// machine.
pub const PRIORITY_NICE: i32 = -10;

/// The priority a time-critical thread got from [`raise_thread_priority`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Priority {
    /// Real-time round-robin at the lowest real-time priority (`SCHED_RR` 1): it runs as soon
    /// as it wakes, ahead of every ordinary thread (needs CAP_SYS_NICE, e.g. root).
    RealTime,
    /// Ordinary scheduling at niceness [`PRIORITY_NICE`].
    Nice,
    /// Unchanged (an unprivileged process, or not Linux).
    Unchanged,
}

/// Asks the scheduler to run the calling thread first when it wakes: `SCHED_RR` priority 1,
/// else niceness [`PRIORITY_NICE`], else nothing changes. For threads that sleep almost all the
/// time and do little when they wake (their real-time share stays far under the kernel's
/// real-time throttling limit).
pub fn raise_thread_priority() -> Priority {
    imp::raise(PRIORITY_NICE)
}

/// Keeps every page the process touches resident from now on (`mlockall` with `MCL_CURRENT |
/// MCL_FUTURE | MCL_ONFAULT`: pages are locked as they are touched, nothing is read in ahead,
/// so libraries and reserved heaps that are never used stay out). For streams under deadlines:
/// a kernel that pages out cold pages (proactive reclaim) makes the next use of a rarely run
/// code path wait for the disk. Returns false when refused (an `RLIMIT_MEMLOCK` too small for
/// a non-root user) or unsupported; nothing else changes then.
pub fn lock_memory() -> bool {
    imp::lock_memory()
}

/// The memory the operating system lets this process use, as far as it says.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct MemoryLimits {
    /// `RLIMIT_AS` (the soft limit, bytes) and the address space in use now (`VmSize`).
    pub address_space: Option<(u64, u64)>,
    /// The memory limit of the process's cgroup (bytes; v2 `memory.max`, v1
    /// `memory.limit_in_bytes`), the file it was read from, and the process's resident memory
    /// now (`VmRSS`).
    pub cgroup: Option<(u64, std::path::PathBuf, u64)>,
}

/// Limits of no practical size (`RLIMIT_AS` unlimited, cgroup `max`, or v1's "no limit", a
/// page-rounded 2^63) are left out.
pub fn memory_limits() -> MemoryLimits {
    imp::memory_limits()
}

/// A limit this large is none (cgroup v1 writes 2^63 rounded down to a page for "no limit").
const NO_LIMIT: u64 = 1 << 62;

#[cfg(target_os = "linux")]
mod imp {
    use super::{MemoryLimits, Priority, NO_LIMIT};
    use std::path::{Path, PathBuf};

    /// A `/proc/self/status` field in bytes (`VmSize`, `VmRSS`; the file gives kB).
    fn status_bytes(field: &str) -> Option<u64> {
        let text = std::fs::read_to_string("/proc/self/status").ok()?;
        let line = text.lines().find(|l| l.starts_with(field))?;
        let kb: u64 = line[field.len()..]
            .trim_start_matches(':')
            .split_whitespace()
            .next()?
            .parse()
            .ok()?;
        Some(kb.saturating_mul(1024))
    }

    fn read_limit(path: &Path) -> Option<u64> {
        let text = std::fs::read_to_string(path).ok()?;
        let v: u64 = text.trim().parse().ok()?; // `max` (v2: none) does not parse
        (v < NO_LIMIT).then_some(v)
    }

    /// The cgroup memory limit file of this process: v2 (`0::/path`), else v1 (`N:memory:/path`),
    /// each at the cgroup's own path or, inside a container whose mount is the cgroup itself,
    /// at the mount's root.
    fn cgroup_limit() -> Option<(u64, PathBuf)> {
        let own = std::fs::read_to_string("/proc/self/cgroup").ok()?;
        let root = Path::new("/sys/fs/cgroup");
        let mut candidates = Vec::new();
        for line in own.lines() {
            let mut parts = line.splitn(3, ':');
            let (Some(_), Some(ctrl), Some(path)) = (parts.next(), parts.next(), parts.next())
            else {
                continue;
            };
            let rel = path.trim_start_matches('/');
            if ctrl.is_empty() {
                candidates.push(root.join(rel).join("memory.max"));
                candidates.push(root.join("memory.max"));
            } else if ctrl.split(',').any(|c| c == "memory") {
                candidates.push(root.join("memory").join(rel).join("memory.limit_in_bytes"));
                candidates.push(root.join("memory/memory.limit_in_bytes"));
            }
        }
        candidates
            .into_iter()
            .find_map(|p| read_limit(&p).map(|v| (v, p)))
    }

    pub fn memory_limits() -> MemoryLimits {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit writes the struct it is given and reports failure by its result.
        let got = unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut lim) } == 0;
        let address_space = (got && lim.rlim_cur != libc::RLIM_INFINITY && lim.rlim_cur < NO_LIMIT)
            .then(|| (lim.rlim_cur, status_bytes("VmSize").unwrap_or(0)));
        let cgroup = cgroup_limit().map(|(v, p)| (v, p, status_bytes("VmRSS").unwrap_or(0)));
        MemoryLimits {
            address_space,
            cgroup,
        }
    }

    pub fn lock_memory() -> bool {
        // MCL_ONFAULT (Linux 4.4+); the libc crate names it only for some targets.
        const MCL_ONFAULT: libc::c_int = 4;
        // SAFETY: mlockall takes flags only and reports failure by its return value.
        unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | MCL_ONFAULT) == 0 }
    }

    pub fn raise(nice: i32) -> Priority {
        // SAFETY: gettid has no preconditions; sched_setscheduler and setpriority on the
        // calling thread's own id only change its scheduling class or weight, with a valid
        // parameter struct, and report failure (EPERM, EACCES) by their return values.
        unsafe {
            let tid = libc::syscall(libc::SYS_gettid) as libc::pid_t;
            let param = libc::sched_param { sched_priority: 1 };
            if libc::sched_setscheduler(tid, libc::SCHED_RR, &param) == 0 {
                return Priority::RealTime;
            }
            if libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice) == 0 {
                return Priority::Nice;
            }
        }
        Priority::Unchanged
    }
}

#[cfg(not(target_os = "linux"))]
mod imp {
    pub fn memory_limits() -> super::MemoryLimits {
        super::MemoryLimits::default()
    }
    pub fn raise(_nice: i32) -> super::Priority {
        super::Priority::Unchanged
    }
    pub fn lock_memory() -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(target_os = "linux")]
    fn priority_reported_is_the_priority_the_thread_has() {
        // Granted or not (root or not), the answer must match what the kernel says of the thread.
        let h = std::thread::spawn(|| {
            let got = raise_thread_priority();
            // SAFETY: plain queries on the calling thread's own id.
            let (policy, nice) = unsafe {
                let tid = libc::syscall(libc::SYS_gettid) as libc::pid_t;
                (
                    libc::sched_getscheduler(tid),
                    libc::getpriority(libc::PRIO_PROCESS, tid as libc::id_t),
                )
            };
            (got, policy, nice)
        });
        let (got, policy, nice) = h.join().unwrap();
        match got {
            Priority::RealTime => assert_eq!(policy, libc::SCHED_RR),
            Priority::Nice => {
                assert_eq!(policy, libc::SCHED_OTHER);
                assert_eq!(nice, PRIORITY_NICE);
            }
            Priority::Unchanged => assert_eq!(policy, libc::SCHED_OTHER),
        }
    }
}
