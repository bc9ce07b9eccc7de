//! Real-time execution of the FRI loop: memory locked, SCHED_FIFO.
//!
//! The controller expects the reply to each monitoring message before it sends the next one (one
//! FRI cycle, 1 to 10 ms); more than one late reply in ten drops the connection quality below GOOD
//! and ends commanding (the core then latches `RobotLinkLost`). Two things keep a process off the
//! CPU for longer than that on a loaded Linux machine: the normal scheduler sharing the cores with
//! other work, and page faults on memory the kernel paged out (file-backed code pages included;
//! proactive reclaim such as DAMON's `pageout` does that every few seconds). So on the cart the
//! process locks all its memory (`mlockall`, current and future pages) and the loop runs at a
//! fixed SCHED_FIFO priority above everything the process does off the cycle (the event log's
//! writer, the cart I/O and the link threads stay at normal priority). Linux grants both to root,
//! or to a binary with `CAP_IPC_LOCK` and `CAP_SYS_NICE` (or matching `RLIMIT_MEMLOCK` and
//! `RLIMIT_RTPRIO`).

extern crate std;

use std::format;
use std::string::String;

use nix::sys::mman::{MlockAllFlags, mlockall};
use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    set_thread_priority_and_policy, thread_native_id,
};

/// Locks the process's memory and puts the calling thread (and the threads it spawns afterwards,
/// which inherit it) under SCHED_FIFO at `priority` (1 to 99); an error names what the OS refused
/// and how to grant it.
pub fn enter_real_time(priority: u8) -> Result<(), String> {
    let value = ThreadPriorityValue::try_from(priority)
        .map_err(|e| format!("real-time priority {priority}: {e}"))?;
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).map_err(|e| {
        format!(
            "the OS refused to lock the process's memory ({e}): run as root, give the binary \
             CAP_IPC_LOCK, or raise RLIMIT_MEMLOCK"
        )
    })?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| {
        format!(
            "the OS refused SCHED_FIFO priority {priority} ({e:?}): run as root, give the \
             binary CAP_SYS_NICE, or raise RLIMIT_RTPRIO"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_priority_outside_1_to_99_is_refused_before_the_os_is_asked() {
        let e = enter_real_time(100).expect_err("refused");
        assert!(e.contains("priority 100"), "{e}");
    }

    #[test]
    fn a_granted_priority_is_the_threads_policy_afterwards() {
        // Run on a thread of its own so that the test harness's threads keep their policy.
        let outcome = std::thread::spawn(|| {
            enter_real_time(10).map(|()| thread_priority::thread_schedule_policy())
        })
        .join()
        .unwrap_or_else(|_| panic!("the thread panicked"));
        match outcome {
            Ok(policy) => assert!(
                matches!(
                    policy,
                    Ok(ThreadSchedulePolicy::Realtime(
                        RealtimeThreadSchedulePolicy::Fifo
                    ))
                ),
                "{policy:?}"
            ),
            // Without the privilege the refusal must say what to do.
            Err(e) => assert!(e.contains("run as root"), "{e}"),
        }
    }
}
