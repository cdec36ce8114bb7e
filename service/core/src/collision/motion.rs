//! Checking continuous motions along the human's path (SPEC §6).
//!
//! A motion from (s_a, θ_a) to (s_b, θ_b) is sampled, never swept, and still cannot miss a
//! collision: every sample that passes has a certified clearance c ≥ safety margin m, so all
//! configurations within a point move of c of it are free; the next sample is placed at a
//! point move of c + m − slack, where its own clearance (≥ m) takes over. In open space c is
//! large and a motion costs two or three checks; near walls samples are ~1.8 m apart in
//! point motion (3.6 cm with the default 2 cm margin).

use super::CollisionChecker;
use crate::deviation::HumanPath;
use crate::system::Configuration;

/// A point of the planning space: arc length along the human path and orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Arc length s along the human path (m), in [0, S].
    pub s: f64,
    /// Orientation θ (rad, from the human to the robot), unwrapped.
    pub theta: f64,
}

impl State {
    /// The state (s, θ).
    pub fn new(s: f64, theta: f64) -> Self {
        Self { s, theta }
    }
}

/// Configuration and motion checks along one human path, counting every configuration check.
#[derive(Debug)]
pub struct MotionChecker<'a> {
    checker: &'a CollisionChecker,
    path: &'a HumanPath,
    /// Configuration checks made so far.
    pub checks: u64,
}

impl<'a> MotionChecker<'a> {
    /// A checker of motions along `path`, with no checks counted yet.
    pub fn new(checker: &'a CollisionChecker, path: &'a HumanPath) -> Self {
        Self { checker, path, checks: 0 }
    }

    /// The configuration checker it counts calls to.
    pub fn checker(&self) -> &'a CollisionChecker {
        self.checker
    }
    /// The human path that s is measured along.
    pub fn path(&self) -> &'a HumanPath {
        self.path
    }

    /// The configuration (p_h(s), θ) of a state. Not counted: nothing is checked.
    pub fn configuration(&self, st: State) -> Configuration {
        Configuration::new(self.path.point_at(st.s), st.theta)
    }

    /// `None` if the state is blocked, else its certified clearance (≥ the margin).
    pub fn state_clearance(&mut self, st: State) -> Option<f64> {
        self.checks += 1;
        self.checker.free_clearance(&self.configuration(st))
    }

    /// Whether the straight motion `from → to` in (s, θ) is free, given `from`'s certified
    /// clearance. Returns `to`'s clearance when it is: `to` is checked last, and until then
    /// the walk counts on the least clearance a check certifies, the margin.
    pub fn motion_free(&mut self, from: State, from_clearance: f64, to: State) -> Option<f64> {
        let m = self.checker.safety_margin();
        if self.motion_free_to(from, from_clearance, to, m) { self.state_clearance(to) } else { None }
    }

    /// Whether the straight motion `from → to` is free, given both ends' certified clearances
    /// (for a search that has already checked `to`): `to` is not checked again, and the walk
    /// ends as soon as its clearance and the last sample's cover the stretch between them.
    /// Its samples are a prefix of those [`Self::motion_free`] takes.
    pub fn motion_free_to(&mut self, from: State, from_clearance: f64, to: State, to_clearance: f64) -> bool {
        let (ds, dtheta) = (to.s - from.s, to.theta - from.theta);
        let total = self.checker.system().max_point_move(ds, dtheta);
        let m = self.checker.safety_margin();
        let slack = 0.1 * m;
        let (mut t, mut c) = (0.0, from_clearance);
        // (A NaN or zero `total` ends it at once, at `to`: its reciprocal is NaN or ∞.)
        let per_total = 1.0 / total;
        while t + (c + to_clearance - slack) * per_total < 1.0 {
            // Short of `to`, whose clearance is at least m.
            t += (c + m - slack) * per_total;
            match self.state_clearance(State::new(from.s + t * ds, from.theta + t * dtheta)) {
                Some(next) => c = next,
                None => return false,
            }
        }
        true
    }

    /// Whether the human's own disc stays free along the whole path (the robot and table
    /// ignored). Err carries the arc length of the first blocked sample.
    pub fn human_path_free(&mut self) -> Result<(), f64> {
        let checker = self.checker;
        let r = checker.system().human_radius;
        let m = checker.safety_margin();
        let slack = 0.1 * m;
        let length = self.path.length();
        let mut s = 0.0;
        loop {
            self.checks += 1;
            let c = checker.disc_clearance(self.path.point_at(s), r).ok_or(s)?;
            if s >= length {
                return Ok(());
            }
            s = (s + c + m - slack).min(length);
        }
    }
}
