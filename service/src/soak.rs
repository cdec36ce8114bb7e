//! The accounting of a crash soak (`tandem soak`): clients send deviations while the service
//! is killed and restarted, and every request must end in exactly one of two ways — a usable
//! plan accepted by the client's [`DeadlineMonitor`](tandem_client::DeadlineMonitor) before
//! its deadline, or that monitor's stop action, fired exactly once. [`Ledger`] records both
//! sides per request and [`Ledger::verdict`] counts what did not add up; a [`Sample`] holds
//! the service's resident memory and iceoryx2's shared memory.

use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// One request, across client incarnations: (client session, request id).
pub type Key = (u64, u64);

#[derive(Debug, Default, Clone)]
struct Entry {
    accepted: bool,
    fires: u32,
}

/// Every request sent and what became of it.
#[derive(Debug, Default)]
pub struct Ledger {
    entries: HashMap<Key, Entry>,
    fire_reasons: BTreeMap<String, u64>,
    answers: BTreeMap<String, u64>,
    submit_failures: BTreeMap<String, u64>,
    invalid_plans: u64,
}

/// What the ledger adds up to.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct LedgerVerdict {
    /// Requests sent (submitted without error).
    pub requests: u64,
    /// A usable, well-formed plan accepted by the monitor before the deadline; no stop.
    pub answered_valid_before_deadline: u64,
    /// No usable plan in time, and the monitor fired exactly once.
    pub monitor_fired_once: u64,
    /// The monitor fired more than once for one request (must be 0).
    pub monitor_fired_more_than_once: u64,
    /// Accepted and also stopped (must be 0).
    pub accepted_and_fired: u64,
    /// Neither accepted nor stopped (must be 0).
    pub lost: u64,
    /// Accepted plans whose shape was wrong (must be 0).
    pub invalid_plans: u64,
    /// Why the monitor fired.
    pub fire_reasons: BTreeMap<String, u64>,
    /// Answers by status (what the client got), failures by kind.
    pub answers: BTreeMap<String, u64>,
    /// Submissions refused at once (the service was down): the robot knew without waiting.
    pub submit_failures: BTreeMap<String, u64>,
}

impl LedgerVerdict {
    /// Whether every request ended exactly one way.
    #[must_use]
    pub fn clean(&self) -> bool {
        self.monitor_fired_more_than_once == 0
            && self.accepted_and_fired == 0
            && self.lost == 0
            && self.invalid_plans == 0
    }
}

impl Ledger {
    /// A request was sent.
    pub fn sent(&mut self, key: Key) {
        self.entries.entry(key).or_default();
    }

    /// The monitor accepted its plan (a usable plan before the deadline); `well_formed`: the
    /// plan's shape passed [`plan_shape_error`].
    pub fn accepted(&mut self, key: Key, well_formed: bool) {
        self.entries.entry(key).or_default().accepted = true;
        self.invalid_plans += u64::from(!well_formed);
    }

    /// The monitor fired for it, for `reason`.
    pub fn fired(&mut self, key: Key, reason: &str) {
        self.entries.entry(key).or_default().fires += 1;
        *self.fire_reasons.entry(reason.to_owned()).or_default() += 1;
    }

    /// What the client got back for a request (a status, or an error kind).
    pub fn answer(&mut self, what: &str) {
        *self.answers.entry(what.to_owned()).or_default() += 1;
    }

    /// A submission failed at once.
    pub fn submit_failed(&mut self, what: &str) {
        *self.submit_failures.entry(what.to_owned()).or_default() += 1;
    }

    /// Requests sent so far.
    #[must_use]
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether nothing was sent.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Adds it all up.
    #[must_use]
    pub fn verdict(&self) -> LedgerVerdict {
        let mut v = LedgerVerdict {
            requests: self.entries.len() as u64,
            invalid_plans: self.invalid_plans,
            fire_reasons: self.fire_reasons.clone(),
            answers: self.answers.clone(),
            submit_failures: self.submit_failures.clone(),
            ..LedgerVerdict::default()
        };
        for e in self.entries.values() {
            match (e.accepted, e.fires) {
                (true, 0) => v.answered_valid_before_deadline += 1,
                (true, _) => v.accepted_and_fired += 1,
                (false, 0) => v.lost += 1,
                (false, 1) => v.monitor_fired_once += 1,
                (false, _) => v.monitor_fired_more_than_once += 1,
            }
        }
        v
    }
}

/// Why a usable plan is malformed for its deviation (SPEC §6 shape: starts at (0, θ0), s
/// strictly increasing to S, turn rate bounded), or `None`. Collisions are the reference
/// checker's job.
#[must_use]
pub fn plan_shape_error(theta0: f64, path_length: f64, max_turn_rate: f64, waypoints: &[(f64, f64)]) -> Option<String> {
    let (first, last) = (waypoints.first()?, waypoints.last()?);
    if first.0 != 0.0 || (first.1 - theta0).abs() > 1e-9 {
        return Some(format!("starts at {first:?}, not (0, {theta0})"));
    }
    if (last.0 - path_length).abs() > 1e-6 {
        return Some(format!("ends at s = {}, not S = {path_length}", last.0));
    }
    for w in waypoints.windows(2) {
        let (ds, dt) = (w[1].0 - w[0].0, (w[1].1 - w[0].1).abs());
        if ds <= 0.0 || dt > max_turn_rate * ds + 1e-9 {
            return Some(format!("step {:?} → {:?} goes back or turns too fast", w[0], w[1]));
        }
    }
    None
}

/// One sample of the resources the soak watches.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Sample {
    /// Seconds since the soak started.
    pub t_s: f64,
    /// The running service's resident memory (kB), if it is up.
    pub service_rss_kb: Option<u64>,
    /// Bytes allocated by iceoryx2's files in `/dev/shm` (`iox2_*`, every iceoryx2 user on the
    /// machine).
    pub shm_bytes: u64,
    /// How many such files.
    pub shm_files: u64,
}

/// Resident memory of process `pid` (kB), from `/proc/<pid>/status`.
#[must_use]
pub fn rss_kb(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Bytes allocated (not only sized) by the `iox2_*` files in `dir`, and how many there are.
#[must_use]
pub fn shm_usage(dir: &Path) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt;
    let Ok(entries) = std::fs::read_dir(dir) else { return (0, 0) };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("iox2_"))
        .filter_map(|e| e.metadata().ok())
        .fold((0, 0), |(bytes, files), m| (bytes + m.blocks() * 512, files + 1))
}

/// Start, end and largest value of a series.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Span {
    /// First value.
    pub start: u64,
    /// Last value.
    pub end: u64,
    /// Largest value.
    pub max: u64,
}

impl Span {
    /// Of `values`, in order; `None` when empty.
    pub fn of(values: impl IntoIterator<Item = u64>) -> Option<Self> {
        let mut it = values.into_iter();
        let first = it.next()?;
        Some(it.fold(Self { start: first, end: first, max: first }, |s, v| Self { end: v, max: s.max.max(v), ..s }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_request_must_end_exactly_one_way() {
        let mut l = Ledger::default();
        for k in 0..6 {
            l.sent((1, k));
        }
        l.accepted((1, 0), true);
        l.fired((1, 1), "deadline_missed");
        l.fired((1, 2), "deadline_missed");
        l.fired((1, 2), "request_failed");
        l.accepted((1, 3), true);
        l.fired((1, 3), "no_valid_plan");
        l.accepted((1, 4), false);
        let v = l.verdict();
        assert_eq!(v.requests, 6);
        assert_eq!(v.answered_valid_before_deadline, 2);
        assert_eq!(v.monitor_fired_once, 1);
        assert_eq!(v.monitor_fired_more_than_once, 1);
        assert_eq!(v.accepted_and_fired, 1);
        assert_eq!(v.lost, 1);
        assert_eq!(v.invalid_plans, 1);
        assert!(!v.clean());
    }

    #[test]
    fn plan_shapes_are_checked() {
        let ok = [(0.0, 1.0), (1.0, 1.5), (2.0, 1.5)];
        assert_eq!(plan_shape_error(1.0, 2.0, 0.8, &ok), None);
        assert!(plan_shape_error(0.5, 2.0, 0.8, &ok).is_some());
        assert!(plan_shape_error(1.0, 3.0, 0.8, &ok).is_some());
        assert!(plan_shape_error(1.0, 2.0, 0.1, &ok).is_some());
        assert!(plan_shape_error(1.0, 2.0, 0.8, &[(0.0, 1.0), (0.0, 1.0), (2.0, 1.0)]).is_some());
    }

    #[test]
    fn spans_follow_a_series() {
        let s = Span::of([3, 9, 4]).unwrap();
        assert_eq!((s.start, s.end, s.max), (3, 4, 9));
        assert!(Span::of([]).is_none());
    }
}
