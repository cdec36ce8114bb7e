//! Whether the planner is there, judged from its heartbeat: the one verdict that both the
//! [`Client`](crate::Client) and the [`DeadlineMonitor`](crate::DeadlineMonitor) give.
//!
//! The server notifies the heartbeat event service every
//! [`DEFAULT_HEARTBEAT_PERIOD`](crate::transport::DEFAULT_HEARTBEAT_PERIOD) and sends a
//! goodbye event when it shuts down gracefully. A peer calls the planner gone
//! ([`PlannerGone`]) after its heartbeat timeout of silence, at once on a goodbye, and — for a
//! client's request — when iceoryx2 reports the server's end of the request closed.

use core::time::Duration;

use crate::clock::MonoTime;
use crate::transport::{EventSet, event};

/// Why the planner is considered gone (down, dead).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlannerGone {
    /// No heartbeat since watching started: the planner was never seen alive (a monitor that
    /// started before the daemon, or a daemon that never beat).
    NeverSeen {
        /// How long the watcher waited.
        waited: Duration,
    },
    /// Heartbeats stopped: the daemon hangs, crashed or was killed (`kill -9`). A client
    /// reports this one also when it never saw a beat since it opened: opening the service
    /// showed that the planner was there.
    HeartbeatLost {
        /// Time since the last heartbeat (or since the client opened).
        silent_for: Duration,
    },
    /// The daemon said goodbye (graceful shutdown).
    ShutDown,
    /// iceoryx2 reports the server's end of a request closed without an answer (clients only).
    Disconnected,
}

impl core::fmt::Display for PlannerGone {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::NeverSeen { waited } => write!(f, "no heartbeat ever seen in {waited:?}"),
            Self::HeartbeatLost { silent_for } => write!(f, "no heartbeat for {silent_for:?}"),
            Self::ShutDown => f.write_str("it shut down"),
            Self::Disconnected => f.write_str("it dropped the request without an answer"),
        }
    }
}

/// The heartbeat bookkeeping behind a [`PlannerGone`] verdict, fed with the events a heartbeat
/// listener returned.
#[derive(Debug, Clone)]
pub(crate) struct Liveness {
    /// `None`: heartbeats are ignored, only a goodbye counts.
    timeout: Option<Duration>,
    /// When watching started.
    since: MonoTime,
    /// Whether the planner is known to have been there when watching started.
    present_at_start: bool,
    last_beat: Option<MonoTime>,
    shut_down: bool,
}

impl Liveness {
    /// Watching starts now. `present_at_start`: the caller knows the planner was there (a
    /// client that opened its service), so silence from now on is a lost heartbeat rather
    /// than a planner never seen.
    pub(crate) fn new(timeout: Option<Duration>, present_at_start: bool) -> Self {
        Self { timeout, since: MonoTime::now(), present_at_start, last_beat: None, shut_down: false }
    }

    /// Takes in what one drain of the heartbeat listener returned. A goodbye in the same
    /// drain as a beat wins; a later beat (a restarted daemon) revives the planner.
    pub(crate) fn observe(&mut self, seen: EventSet) {
        if seen.contains(event::SIGNAL) || seen.contains(event::SHUTDOWN) {
            self.last_beat = Some(MonoTime::now());
        }
        if seen.contains(event::SIGNAL) {
            self.shut_down = false;
        }
        if seen.contains(event::SHUTDOWN) {
            self.shut_down = true;
        }
    }

    /// Whether a heartbeat (not only the start of watching) vouches for the planner now.
    pub(crate) fn seen_alive(&self) -> bool {
        self.last_beat.is_some() && self.verdict().is_none()
    }

    /// `None` while the planner counts as alive, else why it does not.
    pub(crate) fn verdict(&self) -> Option<PlannerGone> {
        if self.shut_down {
            return Some(PlannerGone::ShutDown);
        }
        let timeout = self.timeout?;
        let since = self.last_beat.unwrap_or(self.since);
        let silent_for = MonoTime::now().saturating_duration_since(since);
        if silent_for <= timeout {
            return None;
        }
        Some(if self.last_beat.is_some() || self.present_at_start {
            PlannerGone::HeartbeatLost { silent_for }
        } else {
            PlannerGone::NeverSeen { waited: silent_for }
        })
    }

    /// When the current silence turns into a verdict (`None` when heartbeats are ignored).
    pub(crate) fn silence_ends(&self) -> Option<MonoTime> {
        let timeout = self.timeout?;
        Some(self.last_beat.unwrap_or(self.since).saturating_add(timeout))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(ids: &[usize]) -> EventSet {
        let mut set = EventSet::default();
        for &id in ids {
            set.insert(id);
        }
        set
    }

    #[test]
    fn silence_is_never_seen_or_lost_depending_on_what_was_known() {
        let short = Some(Duration::from_millis(1));
        let monitor = Liveness::new(short, false);
        let client = Liveness::new(short, true);
        std::thread::sleep(Duration::from_millis(3));
        assert!(
            matches!(monitor.verdict(), Some(PlannerGone::NeverSeen { waited }) if waited > Duration::from_millis(1))
        );
        assert!(matches!(client.verdict(), Some(PlannerGone::HeartbeatLost { .. })));
        assert!(!monitor.seen_alive());
    }

    #[test]
    fn a_beat_revives_and_a_goodbye_wins() {
        let mut l = Liveness::new(Some(Duration::from_secs(60)), false);
        assert_eq!(l.verdict(), None);
        assert!(!l.seen_alive(), "not seen yet, only not timed out");
        l.observe(seen(&[event::SIGNAL]));
        assert!(l.seen_alive());
        l.observe(seen(&[event::SIGNAL, event::SHUTDOWN]));
        assert_eq!(l.verdict(), Some(PlannerGone::ShutDown));
        l.observe(seen(&[event::PEER_DEAD]));
        assert_eq!(l.verdict(), Some(PlannerGone::ShutDown));
        l.observe(seen(&[event::SIGNAL]));
        assert!(l.seen_alive());
    }

    #[test]
    fn ignored_heartbeats_only_hear_the_goodbye() {
        let mut l = Liveness::new(None, true);
        std::thread::sleep(Duration::from_millis(2));
        assert_eq!(l.verdict(), None);
        assert_eq!(l.silence_ends(), None);
        l.observe(seen(&[event::SHUTDOWN]));
        assert_eq!(l.verdict(), Some(PlannerGone::ShutDown));
    }
}
