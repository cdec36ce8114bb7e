//! Real-time scheduling for the threads that must be on time when the machine is busy.
//!
//! Under the normal (CFS) scheduler a thread that wakes while every core runs a CPU hog
//! waits for its turn: measured here with `stress-ng --cpu 2`, the fail-safe fired 2–4 ms
//! after 50 ms deadlines. A `SCHED_FIFO` thread preempts every normal one at once. It needs
//! the privilege to (root, `CAP_SYS_NICE`, or an `rtprio` limit); where the process lacks it,
//! [`make_current_thread_realtime`] says so and the caller warns, because a fail-safe that is
//! late under load must not be late silently.

use serde::Serialize;
use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    set_thread_priority_and_policy, thread_native_id,
};

/// `SCHED_FIFO` priority of the deadline monitor's thread (1..=99 on Linux; above the
/// service's workers, below the kernel's own threads at 99).
pub const MONITOR_PRIORITY: u8 = 80;
/// `SCHED_FIFO` priority of `tandem load --realtime`'s clients, standing in for the robot's
/// controller (below the monitor that guards it, above the service it calls).
pub const CONTROLLER_PRIORITY: u8 = 75;
/// `SCHED_FIFO` priority of `tandem serve --realtime`'s threads.
pub const SERVICE_PRIORITY: u8 = 70;

/// How a thread is scheduled.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "scheduling", rename_all = "snake_case")]
pub enum Scheduling {
    /// `SCHED_FIFO` at this priority.
    RealTime {
        /// The priority asked for (the library maps it onto the policy's range).
        priority: u8,
    },
    /// The normal scheduler: real-time scheduling was not asked for.
    Normal,
    /// The normal scheduler because the system refused real-time scheduling.
    Refused {
        /// The system's answer.
        error: String,
    },
}

impl Scheduling {
    /// Whether the thread runs real-time.
    pub fn is_real_time(&self) -> bool {
        matches!(self, Scheduling::RealTime { .. })
    }

    /// What to tell the operator when real-time scheduling was refused.
    pub fn warning(&self) -> Option<String> {
        match self {
            Scheduling::Refused { error } => Some(format!(
                "real-time scheduling refused ({error}): under full CPU load this thread may be milliseconds late; \
                 run as root, grant CAP_SYS_NICE (`setcap cap_sys_nice+ep BINARY`) or an rtprio limit \
                 (`@robot - rtprio 90` in /etc/security/limits.conf)"
            )),
            _ => None,
        }
    }
}

/// Puts the calling thread under `SCHED_FIFO` at `priority` (clamped to 1..=99).
pub fn make_current_thread_realtime(priority: u8) -> Scheduling {
    let priority = priority.clamp(1, 99);
    let value = match ThreadPriorityValue::try_from(priority) {
        Ok(value) => value,
        Err(e) => return Scheduling::Refused { error: e.to_owned() },
    };
    match set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        Ok(()) => Scheduling::RealTime { priority },
        Err(e) => Scheduling::Refused { error: e.to_string() },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_is_made_realtime_or_told_why_not() {
        let scheduling = std::thread::spawn(|| make_current_thread_realtime(MONITOR_PRIORITY)).join().unwrap();
        match &scheduling {
            Scheduling::RealTime { priority } => assert_eq!(*priority, MONITOR_PRIORITY),
            Scheduling::Refused { error } => {
                assert!(!error.is_empty());
                assert!(scheduling.warning().is_some_and(|w| w.contains("CAP_SYS_NICE")));
            }
            Scheduling::Normal => panic!("asked for real time"),
        }
    }
}
