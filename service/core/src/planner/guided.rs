//! Guided RRT (SPEC §7, the paper's method): the same tree as [`super::rrt`], but a share of
//! the samples is drawn near the predicted orientation, θ ~ N(θ̂(s), σ²), and the predicted
//! sequence itself is tried first. The prediction may come from GuidanceNet or anywhere else;
//! a wrong one only costs time — every edge is still checked, so plans stay valid.
//!
//! With a prepared map ([`Guided::with_prepared`]), where the predicted sequence itself is
//! not free, it is projected onto the map's free orientations ([`super::projection`]: each
//! θ̂ moved as little as the cell masks require, no search) and tried again; where that is
//! not free either, the prediction is followed on the sweep's inner lattice
//! ([`Sweep::follow`]): step by step, certified by the map's orientation masks
//! (microseconds where they decide), and where a stretch of it is blocked, the nearest
//! certified detour, searched depth first around the prediction — with a bounded number of
//! exact checks where the masks cannot decide. Only when that finds nothing does the tree
//! grow. A right prediction is answered at the cost of its motion checks, a nearly right one
//! at the projection's or the masks' cost, and a wrong one costs the lattice search around
//! it before plain RRT's work.

use super::projection;
use super::rrt::{Rrt, RrtOptions, Sampler, UniformSampler};
use super::sweep::{Sweep, SweepError, SweepOptions};
use super::{FallbackReason, PlanOutcome, PlanResult, Search, Timing, elapsed_ms};
use crate::collision::{CollisionChecker, State};
use crate::deviation::Deviation;
use crate::prepared::PreparedMap;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use tandem_types::Planner;

/// Settings of the guided RRT.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuidedOptions {
    /// Share of samples drawn near the prediction; the rest are plain RRT's.
    pub guided_share: f64,
    /// Standard deviation of θ around the prediction (rad).
    pub sigma: f64,
    /// The RRT it grows, and its fallback.
    pub rrt: RrtOptions,
    /// Follow the prediction on the prepared map's lattice before growing the tree (when
    /// the planner has a prepared map).
    pub follow: bool,
    /// Most exact motion checks that following may spend where the masks cannot decide.
    pub follow_checks: u64,
    /// Project the prediction onto the prepared map's free orientations before using it
    /// ([`super::projection`]; when the planner has a prepared map).
    pub project: bool,
}

impl Default for GuidedOptions {
    fn default() -> Self {
        // Chosen on the shipped model's validation buildings (generated seeds 113, 114;
        // `tandem eval --guided-share --sigma`): 0.7/0.25 concentrated the tree on a wrong
        // prediction (search 3× slower than plain RRT); 0.5/0.5 left the search as fast as
        // plain RRT's and was best on the slowest tenth.
        Self {
            guided_share: 0.5,
            sigma: 0.5,
            rrt: RrtOptions::default(),
            follow: true,
            follow_checks: SweepOptions::default().max_band_checks,
            project: true,
        }
    }
}

/// A prediction that does not fit its deviation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GuidanceError {
    /// Not one orientation per path vertex.
    #[error("the prediction has {got} orientations for a path of {want} vertices")]
    Length {
        /// Orientations given.
        got: usize,
        /// Path vertices.
        want: usize,
    },
    /// NaN or infinite.
    #[error("the prediction holds a non-finite orientation")]
    NotFinite,
}

/// θ̂(s): the predicted orientation at each vertex of the deviation the predictor was asked
/// about (the request's, or the same path densified: [`Predictor::vertex_spacing`]),
/// interpolated linearly in s.
#[derive(Debug, Clone, PartialEq)]
pub struct Guidance {
    /// The deviation whose vertices `theta` belongs to.
    query: Deviation,
    theta: Vec<f64>,
}

impl Guidance {
    /// Checks that `theta_at_vertices` fits `deviation`.
    ///
    /// # Errors
    /// [`GuidanceError`] when it does not.
    pub fn new(deviation: &Deviation, theta_at_vertices: Vec<f64>) -> Result<Self, GuidanceError> {
        Self::on_query(deviation.clone(), theta_at_vertices)
    }

    /// [`Self::new`] keeping `query`, the deviation the prediction was made on, as it is.
    fn on_query(query: Deviation, theta_at_vertices: Vec<f64>) -> Result<Self, GuidanceError> {
        let want = query.path().vertex_s().len();
        if theta_at_vertices.len() != want {
            return Err(GuidanceError::Length { got: theta_at_vertices.len(), want });
        }
        if theta_at_vertices.iter().any(|t| !t.is_finite()) {
            return Err(GuidanceError::NotFinite);
        }
        Ok(Self { query, theta: theta_at_vertices })
    }

    /// θ̂(s), clamped to the path's ends.
    pub fn at(&self, s: f64) -> f64 {
        let vertex_s = self.query.path().vertex_s();
        let i = vertex_s.partition_point(|&v| v < s).clamp(1, vertex_s.len() - 1);
        let (s0, s1) = (vertex_s[i - 1], vertex_s[i]);
        let t = if s1 > s0 { ((s - s0) / (s1 - s0)).clamp(0.0, 1.0) } else { 1.0 };
        self.theta[i - 1] + t * (self.theta[i] - self.theta[i - 1])
    }

    /// The predicted sequence as waypoints (the vertices after the start).
    fn waypoints(&self) -> Vec<State> {
        self.query.path().vertex_s().iter().zip(&self.theta).skip(1).map(|(&s, &t)| State::new(s, t)).collect()
    }
}

/// Draws near θ̂(s) with probability `share`, else like plain RRT.
#[derive(Debug)]
struct GuidedSampler<'a> {
    guidance: &'a Guidance,
    uniform: UniformSampler,
    share: f64,
    sigma: f64,
}

impl Sampler for GuidedSampler<'_> {
    fn sample(&mut self, rng: &mut ChaCha8Rng) -> State {
        if !rng.random_bool(self.share.clamp(0.0, 1.0)) {
            return self.uniform.sample(rng);
        }
        let s = rng.random_range(0.0..=self.uniform.length);
        // Box–Muller: one standard normal from two uniforms.
        let (u1, u2): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random());
        let normal = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        State::new(s, self.guidance.at(s) + self.sigma * normal)
    }
}

/// Predicts the system's orientation at each vertex of a deviation's human path: the guided
/// planner's oracle (GuidanceNet in the service crate; anything else in tests).
pub trait Predictor: Sync {
    /// θ̂ at each path vertex, world frame, unwrapped, starting at θ0.
    ///
    /// # Errors
    /// A sentence on why no prediction could be made; the guided planner then falls back.
    fn predict(&self, deviation: &Deviation) -> Result<Vec<f64>, String>;

    /// The largest spacing (m) between the vertices this predictor wants to be asked
    /// about: a planner asks it about the path [`Deviation::densified`] to that, and a
    /// sequence of that finer step follows the plan around what a straight line from vertex
    /// to vertex would cut through. `None` (the default): the request's own vertices.
    fn vertex_spacing(&self) -> Option<f64> {
        None
    }

    /// The deviation to ask this predictor about for `deviation`.
    fn query(&self, deviation: &Deviation) -> Deviation {
        deviation.at_vertex_spacing(self.vertex_spacing())
    }
}

/// Guided RRT: asks its predictor for θ̂, then grows plain RRT's tree with the guided
/// sampler. Without a predictor, or when the prediction fails, plain RRT with the same
/// options answers and the result says why ([`PlanResult::fallback`]).
#[derive(Debug)]
pub struct Guided<'a> {
    rrt: Rrt<'a>,
    predictor: Option<&'a dyn Predictor>,
    options: GuidedOptions,
    /// The lattice the prediction is followed on first (boxed: it holds its level buffers).
    sweep: Option<Box<Sweep<'a>>>,
    /// The map the prediction is projected on: `sweep`'s, held for `'a` so that it stays
    /// readable while the planner searches (`Sweep::prepared` borrows the sweep).
    prepared: Option<&'a PreparedMap>,
}

/// A sequence fixed in advance (a label, a test's guess): the same for every deviation.
impl Predictor for Vec<f64> {
    fn predict(&self, _: &Deviation) -> Result<Vec<f64>, String> {
        Ok(self.clone())
    }
}

impl std::fmt::Debug for dyn Predictor + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Predictor")
    }
}

impl<'a> Guided<'a> {
    /// A guided planner on `checker` that asks `predictor` (none: always plain RRT).
    pub fn new(checker: &'a CollisionChecker, predictor: Option<&'a dyn Predictor>, options: GuidedOptions) -> Self {
        Self { rrt: Rrt::new(checker, options.rrt), predictor, options, sweep: None, prepared: None }
    }

    /// A guided planner that projects the prediction onto `prepared`'s free orientations and
    /// follows it on `prepared`'s lattice before it grows the tree (unless `options.project`
    /// and `options.follow` are off).
    ///
    /// # Errors
    /// [`SweepError`] when `prepared` is not a preparation of `checker`'s map and footprint.
    pub fn with_prepared(
        checker: &'a CollisionChecker,
        predictor: Option<&'a dyn Predictor>,
        prepared: &'a PreparedMap,
        options: GuidedOptions,
    ) -> Result<Self, SweepError> {
        let sweep = Sweep::new(checker, prepared, SweepOptions::default())?;
        Ok(Self { sweep: Some(Box::new(sweep)), prepared: Some(prepared), ..Self::new(checker, predictor, options) })
    }

    /// Guided RRT on one deviation; its time includes the inference (SPEC §7).
    pub fn solve(&mut self, deviation: &Deviation, search: &Search) -> PlanResult {
        let started = Instant::now();
        match self.guidance(deviation) {
            Ok(mut guidance) => {
                let timing = Timing { started, inference_ms: Some(elapsed_ms(started)), planner: Planner::Guided };
                let prepared = self.prepared.filter(|_| self.options.follow || self.options.project);
                if let Some(prepared) = prepared {
                    // The sequence as predicted first (a few motion checks where it is free),
                    // then projected onto the map's free orientations where that moves it.
                    if let Some(found) = self.try_sequence(deviation, &guidance, search, timing) {
                        return found;
                    }
                    if self.options.project {
                        let projected = projection::project(prepared, &guidance.query, &guidance.theta);
                        if projected != guidance.theta {
                            guidance.theta = projected;
                            if let Some(found) = self.try_sequence(deviation, &guidance, search, timing) {
                                return found;
                            }
                        }
                    }
                }
                // Then the lattice around it, then the tree (without trying the sequence again).
                if let Some(sweep) = self.sweep.as_mut().filter(|_| self.options.follow)
                    && let Some(result) = sweep.follow(deviation, &guidance, self.options.follow_checks, search, timing)
                {
                    return result;
                }
                let guess = if prepared.is_some() { Vec::new() } else { guidance.waypoints() };
                let mut sampler = self.sampler(deviation, &guidance);
                self.rrt.search(deviation, search, &mut sampler, &guess, timing)
            }
            Err(why) => {
                tracing::debug!(%why, "guided planner unavailable: plain RRT answers");
                let mut sampler =
                    UniformSampler { length: deviation.path().length(), goal_bias: self.options.rrt.goal_bias };
                let timing = Timing { started, inference_ms: None, planner: Planner::Rrt };
                let mut result = self.rrt.search(deviation, search, &mut sampler, &[], timing);
                result.fallback = Some(why);
                result
            }
        }
    }

    /// The guided sampler around `guidance`.
    fn sampler<'g>(&self, deviation: &Deviation, guidance: &'g Guidance) -> GuidedSampler<'g> {
        GuidedSampler {
            guidance,
            uniform: UniformSampler { length: deviation.path().length(), goal_bias: self.options.rrt.goal_bias },
            share: self.options.guided_share,
            sigma: self.options.sigma,
        }
    }

    /// The sequence `guidance` itself as a plan, if its edges are legal and free (the tree's
    /// first try, with no search iteration).
    fn try_sequence(
        &mut self,
        deviation: &Deviation,
        guidance: &Guidance,
        search: &Search,
        timing: Timing,
    ) -> Option<PlanResult> {
        let sequence_only = Search { max_iterations: 0, ..*search };
        let mut sampler = self.sampler(deviation, guidance);
        let first = self.rrt.search(deviation, &sequence_only, &mut sampler, &guidance.waypoints(), timing);
        (!matches!(first.outcome, PlanOutcome::NoPlan { .. })).then_some(first)
    }

    fn guidance(&self, deviation: &Deviation) -> Result<Guidance, FallbackReason> {
        let predictor = self.predictor.ok_or(FallbackReason::NoModel)?;
        let query = predictor.query(deviation);
        let theta = predictor.predict(&query).map_err(FallbackReason::PredictionFailed)?;
        Ok(Guidance::on_query(query, theta)?)
    }
}
