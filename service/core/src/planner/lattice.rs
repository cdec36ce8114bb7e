//! The resolution-complete reference search: dynamic programming over a fine (s, θ) lattice.
//!
//! Levels s_i = i·Δs; at each level the orientations θ0 + j·Δθ that are reachable from the
//! start by legal, free motions. Δθ = max_turn·Δs / k (a hair less, for floating point), and a
//! transition may change j by at most k, so every lattice edge obeys the turn-rate bound. If
//! no state at s = S is reachable, no backup path exists at this resolution — which tells a
//! deviation without a backup path from a planner's failure. Among reachable end states it
//! returns the plan with the least total rotation (smooth plans make good training labels).
//! The lattice ignores time budgets: it is a yardstick, not a real-time planner.

use super::{EXACT_MARGIN, NoPlanReason, PlanOutcome, PlanResult, Timing, exactly_blocked, precheck};
use crate::collision::{CollisionChecker, MotionChecker, State};
use crate::deviation::Deviation;
use crate::plan::Plan;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use tandem_types::Planner;

/// Resolution of the lattice.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LatticeOptions {
    /// Target spacing of levels in s (m); the real one divides S evenly.
    pub ds: f64,
    /// Orientation steps per level at the full turn rate.
    pub turn_steps: u32,
    /// Refuse lattices with more states than this.
    pub max_states: u64,
}

impl Default for LatticeOptions {
    fn default() -> Self {
        Self { ds: 0.05, turn_steps: 2, max_states: 20_000_000 }
    }
}

const UNREACHED: u32 = u32::MAX;

/// The lattice search on one checker's map and footprint.
#[derive(Debug, Clone, Copy)]
pub struct Lattice<'a> {
    checker: &'a CollisionChecker,
    options: LatticeOptions,
}

impl<'a> Lattice<'a> {
    /// A lattice search on `checker`.
    pub fn new(checker: &'a CollisionChecker, options: LatticeOptions) -> Self {
        Self { checker, options }
    }

    /// Runs the lattice search on one deviation (no time bound: it is a yardstick). Where
    /// the start or the human's path is closer than the margin but exactly free, it searches
    /// with the 1 mm [`EXACT_MARGIN`] instead and flags the plan `below_margin`.
    pub fn solve(&self, deviation: &Deviation) -> PlanResult {
        let result = plan(self.checker, deviation, &self.options);
        if !matches!(result.outcome, PlanOutcome::StartInCollision | PlanOutcome::HumanPathBlocked { .. }) {
            return result;
        }
        if let Some(proven) = exactly_blocked(self.checker, deviation) {
            return PlanResult { outcome: proven, ..result };
        }
        let Ok(exact) = self.checker.with_safety_margin(EXACT_MARGIN) else { return result };
        let mut result = plan(&exact, deviation, &self.options);
        match result.outcome {
            PlanOutcome::Found(_) => result.stats.below_margin = Some(true),
            // Exactly free, but within the exact checker's hair: not a proof.
            PlanOutcome::StartInCollision | PlanOutcome::HumanPathBlocked { .. } => {
                result.outcome = PlanOutcome::NoPlan { reason: NoPlanReason::WithinExactMargin };
            }
            _ => {}
        }
        result
    }
}

fn plan(checker: &CollisionChecker, deviation: &Deviation, options: &LatticeOptions) -> PlanResult {
    let timing = Timing { started: Instant::now(), inference_ms: None, planner: Planner::Lattice };
    let mut motion = MotionChecker::new(checker, deviation.path());
    let finish = |outcome, motion: &MotionChecker, states| PlanResult {
        outcome,
        stats: timing.stats(states, states, motion.checks),
        planner: Planner::Lattice,
        fallback: None,
    };
    let c0 = match precheck(&mut motion, deviation) {
        Ok(c) => c,
        Err(outcome) => return finish(outcome, &motion, 0),
    };
    let length = deviation.path().length();
    let levels = (length / options.ds.max(1e-3)).ceil().max(1.0) as usize;
    let k = options.turn_steps.max(1) as usize;
    let ds = length / levels as f64;
    let dtheta = checker.system().max_turn_rate * ds / k as f64 * (1.0 - 1e-9);
    // Level i holds j ∈ [−k·i, k·i], stored at offset j + k·i.
    let states: u64 = (0..=levels as u64).map(|i| 2 * k as u64 * i + 1).sum();
    if states > options.max_states {
        return finish(PlanOutcome::NoPlan { reason: NoPlanReason::TooLarge }, &motion, 0);
    }
    let theta = |j: i64| deviation.theta0() + j as f64 * dtheta;

    // cost = total |Δj|, parent = predecessor's offset, per level.
    let mut cost: Vec<Vec<u32>> = vec![vec![0]];
    let mut clearance: Vec<Vec<f64>> = vec![vec![c0]];
    let mut parent: Vec<Vec<u32>> = vec![vec![UNREACHED]];
    let mut expanded = 1u64;
    for i in 1..=levels {
        let width = 2 * k * i + 1;
        let (mut lc, mut lcl, mut lp) = (vec![UNREACHED; width], vec![0.0; width], vec![UNREACHED; width]);
        let prev_half = (k * (i - 1)) as i64;
        let s = if i == levels { length } else { i as f64 * ds };
        let s_prev = (i - 1) as f64 * ds;
        let mut candidates: Vec<(u32, usize)> = Vec::with_capacity(2 * k + 1);
        for (slot, j) in (-((k * i) as i64)..=(k * i) as i64).enumerate() {
            candidates.clear();
            for pj in (j - k as i64).max(-prev_half)..=(j + k as i64).min(prev_half) {
                let po = (pj + prev_half) as usize;
                let pc = cost[i - 1][po];
                if pc != UNREACHED {
                    candidates.push((pc + (j - pj).unsigned_abs() as u32, po));
                }
            }
            if candidates.is_empty() {
                continue;
            }
            let here = State::new(s, theta(j));
            expanded += 1;
            let Some(here_clearance) = motion.state_clearance(here) else {
                continue;
            };
            candidates.sort_unstable();
            for &(c, po) in candidates.iter() {
                let from = State::new(s_prev, theta(po as i64 - prev_half));
                if motion.motion_free_to(from, clearance[i - 1][po], here, here_clearance) {
                    (lc[slot], lcl[slot], lp[slot]) = (c, here_clearance, po as u32);
                    break;
                }
            }
        }
        if lc.iter().all(|&c| c == UNREACHED) {
            return finish(PlanOutcome::NoPlan { reason: NoPlanReason::Exhausted }, &motion, expanded);
        }
        cost.push(lc);
        clearance.push(lcl);
        parent.push(lp);
    }

    // Cheapest end state (ties: least net rotation), then walk back.
    let half = (k * levels) as i64;
    let Some(mut slot) = (0..cost[levels].len())
        .filter(|&o| cost[levels][o] != UNREACHED)
        .min_by_key(|&o| (cost[levels][o], (o as i64 - half).unsigned_abs()))
    else {
        return finish(PlanOutcome::NoPlan { reason: NoPlanReason::Exhausted }, &motion, expanded);
    };
    let mut js = vec![0i64; levels + 1];
    for i in (1..=levels).rev() {
        js[i] = slot as i64 - (k * i) as i64;
        slot = parent[i][slot] as usize;
    }
    let mut waypoints = vec![State::new(0.0, deviation.theta0())];
    for i in 1..=levels {
        let s = if i == levels { length } else { i as f64 * ds };
        let here = State::new(s, theta(js[i]));
        // Drop the previous waypoint when it lies on the straight line (same Δj twice).
        if i >= 2 && waypoints.len() >= 2 && js[i] - js[i - 1] == js[i - 1] - js[i - 2] {
            waypoints.pop();
        }
        waypoints.push(here);
    }
    finish(PlanOutcome::Found(Plan { waypoints }), &motion, expanded)
}
