//! A budget for log lines that clients cause: a client sending garbage at the rate the fuzz
//! run reaches (~3 000 requests/s through one `tandem serve`) would otherwise write 3 000 warning
//! lines a second into the robot's log. The first [`LogBudget::PER_SECOND`] in each second are
//! logged; the rest are counted and the count goes out with the next logged line.
//!
//! Hand-written (30 lines, lock-free) rather than a rate-limiting crate: what is needed is a
//! count of what was left out, which a plain token bucket does not give.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Admits up to [`LogBudget::PER_SECOND`] lines per second; see the [module docs](self).
#[derive(Debug)]
pub struct LogBudget {
    epoch: Instant,
    /// The current one-second window, in seconds since `epoch`.
    window: AtomicU64,
    /// Lines admitted in the current window.
    admitted: AtomicU64,
    /// Lines refused since the last admitted one.
    left_out: AtomicU64,
}

impl Default for LogBudget {
    fn default() -> Self {
        Self {
            epoch: Instant::now(),
            window: AtomicU64::new(0),
            admitted: AtomicU64::new(0),
            left_out: AtomicU64::new(0),
        }
    }
}

impl LogBudget {
    /// Lines per second that are logged.
    pub const PER_SECOND: u64 = 10;

    /// `Some(n)` when this line may be logged, `n` lines having been left out before it;
    /// `None` when it is to be left out (and counted).
    pub fn admit(&self) -> Option<u64> {
        let now = self.epoch.elapsed().as_secs();
        let window = self.window.load(Ordering::Relaxed);
        if now > window && self.window.compare_exchange(window, now, Ordering::Relaxed, Ordering::Relaxed).is_ok() {
            self.admitted.store(0, Ordering::Relaxed);
        }
        if self.admitted.fetch_add(1, Ordering::Relaxed) < Self::PER_SECOND {
            Some(self.left_out.swap(0, Ordering::Relaxed))
        } else {
            self.left_out.fetch_add(1, Ordering::Relaxed);
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn admits_a_burst_up_to_the_budget_and_counts_the_rest() {
        let budget = LogBudget::default();
        let admitted: Vec<Option<u64>> = (0..25).map(|_| budget.admit()).collect();
        // A second boundary may fall inside the burst: then the next window admits again and
        // reports what was left out before it.
        let logged = admitted.iter().filter(|a| a.is_some()).count() as u64;
        let reported: u64 = admitted.iter().flatten().sum();
        let left_out = 25 - logged;
        assert!(logged >= LogBudget::PER_SECOND);
        assert_eq!(reported + budget.left_out.load(Ordering::Relaxed), left_out);
        assert_eq!(admitted[0], Some(0));
    }
}
