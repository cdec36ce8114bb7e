//! Planners: plain RRT (SPEC §7), the lattice reference search, and what they share.

pub mod guided;
pub mod lattice;
pub mod rrt;

use crate::collision::{CollisionChecker, MotionChecker, State};
use crate::deviation::{Deviation, InputError};
use crate::plan::{Plan, PlanStats};
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// Which planner to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PlannerKind {
    /// Plain RRT in (s, θ), the paper's baseline and the service's fallback.
    Rrt,
    /// Resolution-complete dynamic programming over a fine (s, θ) lattice: the yardstick.
    Lattice,
}

impl PlannerKind {
    pub fn name(self) -> &'static str {
        match self {
            PlannerKind::Rrt => "rrt",
            PlannerKind::Lattice => "lattice",
        }
    }
}

/// How much a planner may spend on one deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    pub time: Duration,
    pub max_iterations: u64,
}

impl Default for Budget {
    fn default() -> Self {
        Self { time: Duration::from_millis(100), max_iterations: 100_000 }
    }
}

/// How a planning request ended.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanOutcome {
    /// A valid plan.
    Found(Plan),
    /// q0 itself is not free: no plan exists.
    StartInCollision,
    /// The human's own disc hits an obstacle at arc length `s`: no plan exists.
    HumanPathBlocked { s: f64 },
    /// The planner ran out of time or iterations (or, for the lattice, found none).
    NoPlan { reason: NoPlanReason },
    /// The request itself is malformed.
    BadInput(InputError),
}

/// Why no plan came back although the deviation may be feasible.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoPlanReason {
    TimeBudget,
    IterationBudget,
    /// The lattice search exhausted every reachable state.
    Exhausted,
    /// The lattice would exceed its node limit.
    TooLarge,
}

impl NoPlanReason {
    pub fn describe(self) -> &'static str {
        match self {
            NoPlanReason::TimeBudget => "time budget exhausted",
            NoPlanReason::IterationBudget => "iteration budget exhausted",
            NoPlanReason::Exhausted => "no backup path exists at the lattice's resolution",
            NoPlanReason::TooLarge => "the lattice would exceed its node limit",
        }
    }
}

/// A planner's answer: the outcome and what it cost.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanResult {
    pub outcome: PlanOutcome,
    pub stats: PlanStats,
}

impl PlanResult {
    pub fn plan(&self) -> Option<&Plan> {
        match &self.outcome {
            PlanOutcome::Found(p) => Some(p),
            _ => None,
        }
    }
}

/// Everything a planner needs besides its own options.
#[derive(Debug, Clone, Copy)]
pub struct PlanningSettings {
    pub kind: PlannerKind,
    pub budget: Budget,
    pub seed: u64,
    pub rrt: rrt::RrtOptions,
    pub lattice: lattice::LatticeOptions,
}

impl Default for PlanningSettings {
    fn default() -> Self {
        Self {
            kind: PlannerKind::Rrt,
            budget: Budget::default(),
            seed: 0,
            rrt: rrt::RrtOptions::default(),
            lattice: lattice::LatticeOptions::default(),
        }
    }
}

/// Plans one deviation with the chosen planner.
pub fn plan(checker: &CollisionChecker, deviation: &Deviation, settings: &PlanningSettings) -> PlanResult {
    match settings.kind {
        PlannerKind::Rrt => rrt::plan(checker, deviation, &settings.rrt, settings.budget, settings.seed),
        PlannerKind::Lattice => lattice::plan(checker, deviation, &settings.lattice),
    }
}

/// Plans from raw input, turning malformed input into [`PlanOutcome::BadInput`].
pub fn plan_raw(checker: &CollisionChecker, theta0: f64, human_path: &[[f64; 2]], settings: &PlanningSettings) -> PlanResult {
    match Deviation::from_pairs(theta0, human_path) {
        Ok(d) => plan(checker, &d, settings),
        Err(e) => PlanResult { outcome: PlanOutcome::BadInput(e), stats: PlanStats::default() },
    }
}

/// The checks that decide "no plan exists" before any search: q0 free, the human's path free.
/// Returns the start's certified clearance when the search may go on.
pub(crate) fn precheck(motion: &mut MotionChecker, deviation: &Deviation) -> Result<f64, PlanOutcome> {
    let c0 = motion
        .state_clearance(State::new(0.0, deviation.theta0))
        .ok_or(PlanOutcome::StartInCollision)?;
    motion.human_path_free().map_err(|s| PlanOutcome::HumanPathBlocked { s })?;
    Ok(c0)
}

/// Milliseconds since `start`.
pub(crate) fn elapsed_ms(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}
