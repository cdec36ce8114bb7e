//! Absolute monotonic time shared by every process on one machine.
//!
//! Deadlines travel on the wire as absolute `CLOCK_MONOTONIC` nanoseconds. On Linux that clock
//! is system-wide: every process on the machine reads the same value at the same moment, it never
//! jumps (NTP slews it, never steps it) and it is what [`std::time::Instant`] reads too. A
//! deadline written by the client is therefore directly comparable with the server's own clock,
//! without any synchronisation — but only between processes on **one** machine.

use core::time::Duration;
use std::sync::OnceLock;
use std::time::Instant;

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

    /// The same moment as an [`Instant`] (both read `CLOCK_MONOTONIC` on Linux; the conversion
    /// goes through one anchor pair taken once per process, so it is exact up to the few
    /// nanoseconds between the two reads of that pair).
    #[must_use]
    pub fn to_instant(self) -> Instant {
        let (anchor_instant, anchor_mono) = anchor();
        if self.0 >= anchor_mono.0 {
            let ahead = Duration::from_nanos(self.0 - anchor_mono.0);
            anchor_instant.checked_add(ahead).unwrap_or(anchor_instant)
        } else {
            let behind = Duration::from_nanos(anchor_mono.0 - self.0);
            anchor_instant.checked_sub(behind).unwrap_or(anchor_instant)
        }
    }

    /// The same moment as a [`MonoTime`]; see [`MonoTime::to_instant`].
    #[must_use]
    pub fn from_instant(instant: Instant) -> Self {
        let (anchor_instant, anchor_mono) = anchor();
        if instant >= anchor_instant {
            anchor_mono.saturating_add(instant.duration_since(anchor_instant))
        } else {
            Self(anchor_mono.0.saturating_sub(duration_nanos(anchor_instant.duration_since(instant))))
        }
    }
}

impl From<Instant> for MonoTime {
    fn from(instant: Instant) -> Self {
        Self::from_instant(instant)
    }
}

impl From<MonoTime> for Instant {
    fn from(t: MonoTime) -> Self {
        t.to_instant()
    }
}

/// A duration in whole nanoseconds, saturating at `u64::MAX`.
pub(crate) fn duration_nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

fn anchor() -> (Instant, MonoTime) {
    static ANCHOR: OnceLock<(Instant, MonoTime)> = OnceLock::new();
    *ANCHOR.get_or_init(|| (Instant::now(), MonoTime::now()))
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
    fn instant_conversion_round_trips_within_a_microsecond() {
        let now = Instant::now();
        let later = now + Duration::from_millis(3);
        for instant in [now, later] {
            let back = MonoTime::from_instant(instant).to_instant();
            let diff = if back > instant { back - instant } else { instant - back };
            assert!(diff < Duration::from_micros(1), "{diff:?}");
        }
        // Both clocks are CLOCK_MONOTONIC: a fresh read agrees with a converted Instant.
        let direct = MonoTime::now();
        let via_instant = MonoTime::from_instant(Instant::now());
        assert!(via_instant.saturating_duration_since(direct) < Duration::from_secs(1));
    }

    #[test]
    fn remaining_is_zero_for_the_past() {
        let past = MonoTime::from_nanos(1);
        assert!(past.has_passed());
        assert_eq!(past.remaining(), Duration::ZERO);
        assert!(!MonoTime::after(Duration::from_secs(60)).has_passed());
    }
}
