//! `drive --realtime-priority N`: the control loop and the DDS threads under `SCHED_FIFO`, as ros2_control's
//! realtime_tools sets it up, so that a busy machine (a flood of messages, the simulator and a viewer sharing the
//! cores) cannot keep them waiting for a time slice. A lower nice value does not do it: the kernel's fair
//! scheduler still lets a running process finish its slice (BENCHMARKS.md `faults`: under a flood the p99 went
//! from about 2 ms to 0.14 ms under `SCHED_FIFO`, and stayed at 2 ms at nice -19).
//!
//! A thread starts with the policy of the thread that starts it. So the node raises its control thread just
//! before it starts DDS; the threads that must not preempt the simulator (recorder, Foxglove viewer) start before
//! that, and the checkpoint loader leaves the policy as it starts.
use std::io;

/// Puts the calling thread under `SCHED_FIFO` at `priority` (1 to 99). Needs CAP_SYS_NICE or an
/// `RLIMIT_RTPRIO` of at least `priority` (`ulimit -r`; `/etc/security/limits.conf` for a user).
pub fn enter_fifo(priority: i32) -> io::Result<()> {
    set(libc::SCHED_FIFO, priority)
}

/// Puts the calling thread back under the ordinary policy; always permitted, and harmless when it was there.
pub fn leave() {
    let _ = set(libc::SCHED_OTHER, 0);
}

fn set(policy: i32, priority: i32) -> io::Result<()> {
    let param = libc::sched_param { sched_priority: priority };
    // Safety: on Linux pid 0 is the calling thread (not the whole process); `param` outlives the call.
    match unsafe { libc::sched_setscheduler(0, policy, &param) } {
        0 => Ok(()),
        _ => Err(io::Error::last_os_error()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's policy and priority.
    fn current() -> (i32, i32) {
        let mut param = libc::sched_param { sched_priority: 0 };
        // Safety: pid 0 is the calling thread; `param` is a valid out-pointer.
        let policy = unsafe { libc::sched_getscheduler(0) };
        unsafe { libc::sched_getparam(0, &mut param) };
        (policy, param.sched_priority)
    }

    #[test]
    fn a_thread_enters_fifo_where_permitted_and_leaves_it() {
        std::thread::spawn(|| {
            match enter_fifo(5) {
                Ok(()) => assert_eq!(current(), (libc::SCHED_FIFO, 5)),
                Err(e) => assert_eq!(e.kind(), io::ErrorKind::PermissionDenied, "{e}"),
            }
            // A thread started from it inherits the policy, which is why the node's helpers leave it.
            let inherited = std::thread::spawn(current).join().unwrap();
            assert_eq!(inherited, current());
            leave();
            assert_eq!(current(), (libc::SCHED_OTHER, 0));
        })
        .join()
        .unwrap();
        assert!(enter_fifo(0).is_err() && enter_fifo(100).is_err(), "FIFO priorities are 1 to 99");
    }
}
