//! Structure-aware corruptions of deviation requests, to fuzz the service's request path
//! (`tandem fuzz` against a running `tandem serve`, and the tests in-process).
//!
//! Random bytes alone almost never get past the first check of the decoder, so most requests
//! here are a *valid* request with exactly one field set to a hostile value — each f64 to NaN,
//! ±∞, ±1e300, a subnormal or −0; `path_len` to 0, 1, 65, `u32::MAX`; every planner code;
//! reserved bytes set; deadlines in the past, 0, `u64::MAX` or 1 ns ahead; budgets of 0 or
//! huge — so that each later check is reached too. The rest are payloads of random bits
//! (every bit pattern is a value of these plain fields) and, as a control, valid requests.
//! Seeded: one seed, one sequence.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tandem_client::{DeviationRequest, MAX_PATH_POINTS, MonoTime};

/// Which field a corruption hit (the summary's key), or `random` / `valid`.
pub type MutationKind = &'static str;

/// Hostile f64 values: non-finite, huge, tiny and signed zero.
pub const HOSTILE_F64: [f64; 12] = [
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    1e300,
    -1e300,
    f64::MAX,
    f64::MIN,
    5e-324, // the smallest subnormal
    -5e-324,
    f64::MIN_POSITIVE,
    -0.0,
    1e15,
];

/// A seeded source of corrupted requests.
#[derive(Debug, Clone)]
pub struct Mutator {
    rng: ChaCha8Rng,
    /// Share of fully random payloads.
    pub random_share: f64,
    /// Share of valid requests left as they are.
    pub valid_share: f64,
}

impl Mutator {
    /// A mutator seeded with `seed`: 10 % random payloads, 5 % valid requests, the rest one
    /// corrupted field each.
    #[must_use]
    pub fn new(seed: u64) -> Self {
        Self { rng: ChaCha8Rng::seed_from_u64(seed), random_share: 0.10, valid_share: 0.05 }
    }

    /// The next request, made from `valid` (a request the service accepts) at time `now`.
    pub fn next(&mut self, valid: &DeviationRequest, now: MonoTime) -> (DeviationRequest, MutationKind) {
        let roll: f64 = self.rng.random();
        if roll < self.random_share {
            return (self.random_payload(), "random");
        }
        if roll < self.random_share + self.valid_share {
            return (*valid, "valid");
        }
        let mut r = *valid;
        let kind = self.corrupt_one(&mut r, now);
        (r, kind)
    }

    fn hostile_f64(&mut self) -> f64 {
        if self.rng.random_bool(0.15) {
            f64::from_bits(self.rng.random())
        } else {
            HOSTILE_F64[self.rng.random_range(0..HOSTILE_F64.len())]
        }
    }

    fn hostile_u64(&mut self, now: u64) -> u64 {
        match self.rng.random_range(0..7) {
            0 => 0,
            1 => 1,
            2 => u64::MAX,
            3 => now.saturating_sub(self.rng.random_range(1..1_000_000_000)),
            4 => now.saturating_add(1),
            5 => now.saturating_add(self.rng.random_range(1..10_000_000)),
            _ => self.rng.random(),
        }
    }

    /// Sets one field of `r` to a hostile value; returns which.
    fn corrupt_one(&mut self, r: &mut DeviationRequest, now: MonoTime) -> MutationKind {
        let now = now.as_nanos();
        let len = (r.path_len as usize).clamp(1, MAX_PATH_POINTS);
        match self.rng.random_range(0..13) {
            0 => {
                r.theta0 = self.hostile_f64();
                "theta0"
            }
            1 => {
                let i = self.rng.random_range(0..len);
                r.path[i][0] = self.hostile_f64();
                "path.x"
            }
            2 => {
                let i = self.rng.random_range(0..len);
                r.path[i][1] = self.hostile_f64();
                "path.y"
            }
            3 => {
                // Beyond path_len: not part of the path, must be ignored.
                let i = self.rng.random_range(len.min(MAX_PATH_POINTS - 1)..MAX_PATH_POINTS);
                r.path[i] = [self.hostile_f64(), self.hostile_f64()];
                "path.beyond_len"
            }
            4 => {
                r.path_len = match self.rng.random_range(0..7) {
                    0 => 0,
                    1 => 1,
                    2 => 65,
                    3 => u32::MAX,
                    4 => MAX_PATH_POINTS as u32,
                    5 => self.rng.random_range(2..=MAX_PATH_POINTS as u32),
                    _ => self.rng.random(),
                };
                "path_len"
            }
            5 => {
                r.planner = self.rng.random();
                "planner"
            }
            6 => {
                let i = self.rng.random_range(0..3);
                r.reserved[i] = self.rng.random_range(1..=u8::MAX);
                "reserved"
            }
            7 => {
                r.deadline_ns = self.hostile_u64(now);
                "deadline_ns"
            }
            8 => {
                r.budget_ns = self.hostile_u64(now);
                "budget_ns"
            }
            9 => {
                r.sent_at_ns = self.hostile_u64(now);
                "sent_at_ns"
            }
            10 => {
                r.seed = self.rng.random();
                "seed"
            }
            11 => {
                // Every point the same: a path of no length.
                let p = r.path[0];
                for slot in r.path.iter_mut().take(len) {
                    *slot = p;
                }
                "path.zero_length"
            }
            _ => {
                // A far-away but finite point: inside or outside the coordinate range.
                let i = self.rng.random_range(0..len);
                let scale = [1e3, 1e5, 1e6, 1e12][self.rng.random_range(0..4)];
                r.path[i] = [scale * self.rng.random_range(-1.0..1.0), scale * self.rng.random_range(-1.0..1.0)];
                "path.far"
            }
        }
    }

    /// A payload of random bits in every field.
    pub fn random_payload(&mut self) -> DeviationRequest {
        let mut r = DeviationRequest {
            request_id: self.rng.random(),
            sent_at_ns: self.rng.random(),
            deadline_ns: self.rng.random(),
            seed: self.rng.random(),
            budget_ns: self.rng.random(),
            theta0: f64::from_bits(self.rng.random()),
            path_len: self.rng.random(),
            planner: self.rng.random(),
            reserved: self.rng.random(),
            ..DeviationRequest::ZEROED
        };
        for p in &mut r.path {
            *p = [f64::from_bits(self.rng.random()), f64::from_bits(self.rng.random())];
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_requests() {
        let valid = DeviationRequest { path_len: 3, planner: 1, deadline_ns: 10, ..DeviationRequest::ZEROED };
        let now = MonoTime::from_nanos(1_000_000_000);
        let (mut a, mut b) = (Mutator::new(7), Mutator::new(7));
        for _ in 0..200 {
            let (ra, ka) = a.next(&valid, now);
            let (rb, kb) = b.next(&valid, now);
            assert_eq!(ka, kb);
            assert_eq!(format!("{ra:?}"), format!("{rb:?}"));
        }
    }

    #[test]
    fn every_kind_of_corruption_comes_up() {
        let valid = DeviationRequest { path_len: 3, planner: 1, deadline_ns: 10, ..DeviationRequest::ZEROED };
        let mut m = Mutator::new(1);
        let mut kinds = std::collections::BTreeSet::new();
        for _ in 0..5000 {
            kinds.insert(m.next(&valid, MonoTime::from_nanos(5)).1);
        }
        assert_eq!(kinds.len(), 15, "{kinds:?}");
    }
}
