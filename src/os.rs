//! What the operating system gives a live stream: a higher scheduling priority for the threads
//! that must wake on time, and memory locked against paging. No paper equation lives here.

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

#[cfg(target_os = "linux")]
mod imp {
    use super::Priority;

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
