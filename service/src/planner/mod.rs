//! Planners: plain RRT and guided RRT (SPEC §7), the lattice reference search, and what
//! they share.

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
    /// RRT biased towards GuidanceNet's predicted orientations (the paper's method).
    Guided,
}

impl PlannerKind {
    pub fn name(self) -> &'static str {
        match self {
            PlannerKind::Rrt => "rrt",
            PlannerKind::Lattice => "lattice",
            PlannerKind::Guided => "guided",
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
    /// Set when the guided planner could not run and plain RRT answered instead: why.
    pub fallback: Option<String>,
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
    /// Options of the guided planner (its own RRT options included).
    pub guided: guided::GuidedOptions,
}

impl Default for PlanningSettings {
    fn default() -> Self {
        Self {
            kind: PlannerKind::Rrt,
            budget: Budget::default(),
            seed: 0,
            rrt: rrt::RrtOptions::default(),
            lattice: lattice::LatticeOptions::default(),
            guided: guided::GuidedOptions::default(),
        }
    }
}

/// Predicts the system's orientation at each vertex of a deviation's human path: the guided
/// planner's oracle (GuidanceNet in [`crate::guidance`]; anything else in tests).
pub trait Predictor: Sync {
    /// θ̂ at each path vertex, world frame, unwrapped, starting at θ0.
    fn predict(&self, deviation: &Deviation) -> Result<Vec<f64>, String>;
}

/// Plans one deviation with the chosen planner. The guided planner needs no predictor
/// here: without one it answers with plain RRT and says so in [`PlanResult::fallback`];
/// use [`plan_with`] to give it one.
pub fn plan(checker: &CollisionChecker, deviation: &Deviation, settings: &PlanningSettings) -> PlanResult {
    plan_with(checker, deviation, settings, None)
}

/// [`plan`], with the predictor the guided planner uses. The guided plan's time starts
/// before the inference, so it includes it (SPEC §7).
pub fn plan_with(checker: &CollisionChecker, deviation: &Deviation, settings: &PlanningSettings, predictor: Option<&dyn Predictor>) -> PlanResult {
    match settings.kind {
        PlannerKind::Rrt => rrt::plan(checker, deviation, &settings.rrt, settings.budget, settings.seed),
        PlannerKind::Lattice => lattice::plan(checker, deviation, &settings.lattice),
        PlannerKind::Guided => {
            let start = Instant::now();
            let guidance = match predictor {
                None => Err("no guidance model loaded".to_string()),
                Some(p) => p.predict(deviation).and_then(|theta| guided::Guidance::new(deviation, theta).map_err(|e| e.to_string())),
            };
            match guidance {
                Ok(g) => {
                    let inference_ms = elapsed_ms(start);
                    guided::plan(checker, deviation, &g, &settings.guided, settings.budget, settings.seed, start, inference_ms)
                }
                Err(why) => {
                    tracing::debug!(%why, "guided planner unavailable: plain RRT answers");
                    let mut result = rrt::plan_since(checker, deviation, &settings.guided.rrt, settings.budget, settings.seed, start);
                    result.fallback = Some(why);
                    result
                }
            }
        }
    }
}

/// Plans from raw input, turning malformed input into [`PlanOutcome::BadInput`].
pub fn plan_raw(checker: &CollisionChecker, theta0: f64, human_path: &[[f64; 2]], settings: &PlanningSettings) -> PlanResult {
    match Deviation::from_pairs(theta0, human_path) {
        Ok(d) => plan(checker, &d, settings),
        Err(e) => PlanResult { outcome: PlanOutcome::BadInput(e), stats: PlanStats::default(), fallback: None },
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
