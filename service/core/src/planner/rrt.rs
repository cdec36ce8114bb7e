//! RRT in (s, θ) (SPEC §7), with the sampler as a seam so that plain and guided RRT share
//! one tree.
//!
//! The tree only grows forwards in s: the nearest node is taken among nodes with smaller s,
//! under d² = Δs² + (L·Δθ)² (θ weighted by the lever arm), and steering moves at most one
//! step in s with the rotation clamped to the turn-rate bound, so every edge is a legal
//! motion and the search wastes nothing on backward or too-fast steps.

use super::{EXACT_MARGIN, NoPlanReason, PlanOutcome, PlanResult, Search, Timing, exactly_blocked, precheck};
use crate::collision::{CollisionChecker, MotionChecker, State};
use crate::deviation::Deviation;
use crate::plan::Plan;
use crate::system::wrap_angle;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::time::Instant;

/// Settings of the RRT.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RrtOptions {
    /// Largest advance in s per extension (m).
    pub step: f64,
    /// Share of samples drawn at s = S.
    pub goal_bias: f64,
    /// Random shortcut attempts on the found path (0 = keep the raw tree path).
    pub shortcut_attempts: u32,
}

impl Default for RrtOptions {
    fn default() -> Self {
        Self { step: 0.5, goal_bias: 0.1, shortcut_attempts: 8 }
    }
}

/// Where the tree grows next: the seam between plain and guided RRT.
pub trait Sampler {
    /// The next target state.
    fn sample(&mut self, rng: &mut ChaCha8Rng) -> State;
}

/// Plain RRT's sampler: uniform in [0, S] × [−π, π) with a goal bias towards s = S.
#[derive(Debug, Clone, Copy)]
pub struct UniformSampler {
    /// S, the path's length.
    pub length: f64,
    /// Share of samples drawn at s = S.
    pub goal_bias: f64,
}

impl Sampler for UniformSampler {
    fn sample(&mut self, rng: &mut ChaCha8Rng) -> State {
        let theta = rng.random_range(-PI..PI);
        if rng.random_bool(self.goal_bias.clamp(0.0, 1.0)) {
            State::new(self.length, theta)
        } else {
            State::new(rng.random_range(0.0..=self.length), theta)
        }
    }
}

/// Plain RRT (and, through [`Rrt::search`], any sampler on its tree), built once per
/// checker and reused across requests: its buffers keep the capacity the largest tree so far
/// needed, so a worker allocates nothing per request once warm.
#[derive(Debug)]
pub struct Rrt<'a> {
    checker: &'a CollisionChecker,
    /// The same map with the 1 mm [`EXACT_MARGIN`], built on first need: where the start or
    /// the human's path is closer than the margin, the RRT plans with it (SPEC §6: the margin
    /// is a preference) and flags the plan `below_margin`.
    exact: Option<CollisionChecker>,
    options: RrtOptions,
    nodes: Vec<Node>,
    path: Vec<Node>,
}

impl<'a> Rrt<'a> {
    /// A planner on `checker`'s map and footprint.
    pub fn new(checker: &'a CollisionChecker, options: RrtOptions) -> Self {
        Self { checker, exact: None, options, nodes: Vec::new(), path: Vec::new() }
    }

    /// The options it plans with.
    pub fn options(&self) -> &RrtOptions {
        &self.options
    }

    /// Plain RRT on one deviation, deterministic for `search.seed`.
    pub fn solve(&mut self, deviation: &Deviation, search: &Search) -> PlanResult {
        let mut sampler = UniformSampler { length: deviation.path().length(), goal_bias: self.options.goal_bias };
        self.search(deviation, search, &mut sampler, &[], Timing::from_now())
    }

    /// The shared RRT loop. `guess` (waypoints from s = 0, e.g. a network's prediction) is
    /// tried first as a chain of edges; `timing` says when the request began, so that time
    /// spent before the search (inference) shows in `time_ms`.
    pub fn search(
        &mut self,
        deviation: &Deviation,
        search: &Search,
        sampler: &mut dyn Sampler,
        guess: &[State],
        timing: Timing,
    ) -> PlanResult {
        let planner = timing.planner;
        let mut below_margin = false;
        let finish = |outcome, motion: &MotionChecker, iterations, tree_size: usize, below_margin: bool| {
            let mut stats = timing.stats(iterations, tree_size as u64, motion.checks);
            if matches!(outcome, PlanOutcome::Found(_)) {
                stats.below_margin = Some(below_margin);
            }
            PlanResult { outcome, stats, planner, fallback: None }
        };
        let mut motion = MotionChecker::new(self.checker, deviation.path());
        if let Err(outcome) = precheck(&mut motion, deviation) {
            // Within the margin of the start or of the human's path: refuse only what the
            // exact rule blocks, plan the rest closer than the margin.
            if let Some(proven) = exactly_blocked(self.checker, deviation) {
                return finish(proven, &motion, 0, 0, false);
            }
            if self.exact.is_none() {
                self.exact = self.checker.with_safety_margin(EXACT_MARGIN).ok();
            }
            let Some(exact) = self.exact.as_ref() else { return finish(outcome, &motion, 0, 0, false) };
            below_margin = true;
            let checks = motion.checks;
            motion = MotionChecker::new(exact, deviation.path());
            motion.checks = checks;
        }
        let c0 = match precheck(&mut motion, deviation) {
            Ok(c) => c,
            Err(_) => {
                let outcome = PlanOutcome::NoPlan { reason: NoPlanReason::WithinExactMargin };
                return finish(outcome, &motion, 0, 0, below_margin);
            }
        };
        let options = self.options;
        let length = deviation.path().length();
        let max_turn = self.checker.system().max_turn_rate;
        let lever = self.checker.system().pivot_distance;
        let mut rng = ChaCha8Rng::seed_from_u64(search.seed);
        let nodes = &mut self.nodes;
        nodes.clear();
        nodes.push(Node { state: State::new(0.0, deviation.theta0()), parent: u32::MAX, clearance: c0 });

        // The guess first: follow it as far as it stays free.
        if let Some(goal) = follow_guess(&mut motion, nodes, guess, length) {
            let plan = extract_plan(&mut motion, nodes, &mut self.path, goal, &options, &mut rng);
            return finish(PlanOutcome::Found(plan), &motion, 0, nodes.len(), below_margin);
        }

        let mut iterations = 0u64;
        while iterations < search.max_iterations {
            if iterations.is_multiple_of(16) && Instant::now() >= search.deadline {
                let outcome = PlanOutcome::NoPlan { reason: NoPlanReason::TimeBudget };
                return finish(outcome, &motion, iterations, nodes.len(), below_margin);
            }
            iterations += 1;
            let target = sampler.sample(&mut rng);
            let Some(near) = nearest(nodes, target, lever) else { continue };
            let from = nodes[near];
            let new = steer(from.state, target, options.step, max_turn, length);
            let Some(clearance) = motion.motion_free(from.state, from.clearance, new) else { continue };
            nodes.push(Node { state: new, parent: near as u32, clearance });
            if new.s >= length {
                let goal = nodes.len() - 1;
                let plan = extract_plan(&mut motion, nodes, &mut self.path, goal, &options, &mut rng);
                return finish(PlanOutcome::Found(plan), &motion, iterations, nodes.len(), below_margin);
            }
        }
        let outcome = PlanOutcome::NoPlan { reason: NoPlanReason::IterationBudget };
        finish(outcome, &motion, iterations, nodes.len(), below_margin)
    }
}

#[derive(Debug, Clone, Copy)]
struct Node {
    state: State,
    parent: u32,
    clearance: f64,
}

/// The node nearest to `target` among those strictly behind it in s.
fn nearest(nodes: &[Node], target: State, lever: f64) -> Option<usize> {
    let mut best = None;
    let mut best_d = f64::INFINITY;
    for (i, n) in nodes.iter().enumerate() {
        let ds = target.s - n.state.s;
        if ds <= 1e-9 {
            continue;
        }
        let dtheta = lever * wrap_angle(target.theta - n.state.theta);
        let d = ds * ds + dtheta * dtheta;
        if d < best_d {
            best_d = d;
            best = Some(i);
        }
    }
    best
}

/// One step from `from` towards `target`: at most `step` in s, rotation within the bound.
fn steer(from: State, target: State, step: f64, max_turn: f64, length: f64) -> State {
    let ds = (target.s - from.s).min(step);
    let s = if from.s + ds >= length - 1e-9 { length } else { from.s + ds };
    let limit = max_turn * (s - from.s) * (1.0 - 1e-9);
    let dtheta = wrap_angle(target.theta - from.theta).clamp(-limit, limit);
    State::new(s, from.theta + dtheta)
}

/// Adds the guess's waypoints as a chain while each edge is legal and free; returns the goal
/// node if the chain reaches s = S.
fn follow_guess(motion: &mut MotionChecker, nodes: &mut Vec<Node>, guess: &[State], length: f64) -> Option<usize> {
    let max_turn = motion.checker().system().max_turn_rate;
    for w in guess.iter().skip_while(|w| w.s <= 0.0) {
        let from = *nodes.last()?;
        let ds = w.s.min(length) - from.state.s;
        if ds <= 1e-9 {
            continue;
        }
        let limit = max_turn * ds * (1.0 - 1e-9);
        let to = State::new(from.state.s + ds, from.state.theta + (w.theta - from.state.theta).clamp(-limit, limit));
        let clearance = motion.motion_free(from.state, from.clearance, to)?;
        nodes.push(Node { state: to, parent: (nodes.len() - 1) as u32, clearance });
        if to.s >= length - 1e-9 {
            return Some(nodes.len() - 1);
        }
    }
    None
}

/// The root-to-goal path, shortcut by random re-connections that stay free.
fn extract_plan(
    motion: &mut MotionChecker,
    nodes: &[Node],
    path: &mut Vec<Node>,
    goal: usize,
    options: &RrtOptions,
    rng: &mut ChaCha8Rng,
) -> Plan {
    path.clear();
    let mut i = goal;
    while i != u32::MAX as usize {
        path.push(nodes[i]);
        i = nodes[i].parent as usize;
    }
    path.reverse();
    // Skipping nodes keeps the turn rate legal: |Σ Δθ| ≤ Σ |Δθ| ≤ max_turn · Σ Δs.
    for _ in 0..options.shortcut_attempts {
        if path.len() < 3 {
            break;
        }
        let a = rng.random_range(0..path.len() - 2);
        let b = rng.random_range(a + 2..path.len());
        if let Some(c) = motion.motion_free(path[a].state, path[a].clearance, path[b].state) {
            path[b].clearance = c;
            path.drain(a + 1..b);
        }
    }
    let mut waypoints: Vec<State> = path.iter().map(|n| n.state).collect();
    if let Some(last) = waypoints.last_mut() {
        last.s = motion.path().length();
    }
    Plan { waypoints }
}
