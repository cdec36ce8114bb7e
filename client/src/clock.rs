//! Absolute monotonic time shared by every process on one machine.
//!
//! Deadlines travel on the wire as absolute `CLOCK_MONOTONIC` nanoseconds. On Linux that clock
//! is system-wide: every process on the machine reads the same value at the same moment, it never
//! jumps (NTP slews it, never steps it) and it is what [`std::time::Instant`] reads too. A
//! deadline written by the client is therefore directly comparable with the server's own clock,
//! without any synchronisation — but only between processes on **one** machine.

use core::time::Duration;

use serde::{Deserialize, Serialize};

/// A point in time on the machine-wide monotonic clock, in nanoseconds since an unspecified
/// origin (the boot, on Linux).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct MonoTime(u64);

impl MonoTime {
    /// The current monotonic time.
    #[must_use]
    pub fn now() -> Self {
        let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
        // CLOCK_MONOTONIC is never negative; u64 nanoseconds last 584 years of uptime.
        let secs = u64::try_from(ts.tv_sec).unwrap_or(0);
        let nanos = u64::try_from(ts.tv_nsec).unwrap_or(0);
        Self(secs.saturating_mul(1_000_000_000).saturating_add(nanos))
    }

    /// The time `d` from now (saturating).
    #[must_use]
    pub fn after(d: Duration) -> Self {
        Self::now().saturating_add(d)
    }

    /// Wraps a raw nanosecond count, as read from the wire.
    #[must_use]
    pub const fn from_nanos(nanos: u64) -> Self {
        Self(nanos)
    }

    /// The raw nanosecond count, as written to the wire.
    #[must_use]
    pub const fn as_nanos(self) -> u64 {
        self.0
    }

    /// `self + d`, saturating at the end of time.
    #[must_use]
    pub fn saturating_add(self, d: Duration) -> Self {
        Self(self.0.saturating_add(duration_nanos(d)))
    }

    /// `self - earlier`, or zero when `earlier` is later.
    #[must_use]
    pub fn saturating_duration_since(self, earlier: Self) -> Duration {
        Duration::from_nanos(self.0.saturating_sub(earlier.0))
    }

    /// How long until this time is reached; zero when it has passed.
    #[must_use]
    pub fn remaining(self) -> Duration {
        self.saturating_duration_since(Self::now())
    }

    /// Whether this time has been reached.
    #[must_use]
    pub fn has_passed(self) -> bool {
        Self::now() >= self
    }
}

/// A duration in whole nanoseconds, saturating at `u64::MAX`.
pub(crate) fn duration_nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_time_never_goes_back() {
        let a = MonoTime::now();
        let b = MonoTime::now();
        assert!(b >= a);
        assert!(a.as_nanos() > 0);
    }

    #[test]
    fn remaining_is_zero_for_the_past() {
        let past = MonoTime::from_nanos(1);
        assert!(past.has_passed());
        assert_eq!(past.remaining(), Duration::ZERO);
        assert!(!MonoTime::after(Duration::from_secs(60)).has_passed());
    }
}
