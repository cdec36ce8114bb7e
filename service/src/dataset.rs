//! GuidanceNet's training data (SPEC §9): in local windows of each floor plan, free start
//! configurations, straight deviations of 2..6 m per start, each labelled with θ at every
//! path vertex of a valid, smooth backup plan.
//!
//! Work is cut into *windows*, each drawn from its own random stream (seed, map, window),
//! and windows into fixed blocks, one per shard file. A shard run (`i/n`) computes exactly
//! the blocks `k ≡ i (mod n)` with the same contents and file names as the full run, so
//! the shard directories together are the full dataset.

use crate::guidance::{local_image, step_masks};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tandem_core::cases::{SamplingOptions, cases_in_window, draw_window};
use tandem_core::collision::CollisionChecker;
use tandem_core::deviation::Deviation;
use tandem_core::map::Map;
use tandem_core::plan::Plan;
use tandem_core::planner::{Lattice, LatticeOptions, Objective, Rrt, RrtOptions, Search, Sweep, SweepOptions};
use tandem_core::prepared::PreparedMap;
use tandem_models::features::image_to_u8;
use tandem_models::{InputConventions, Sample};

/// Which planner labels the samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LabelPlanner {
    /// The lattice's least-rotation plan: smooth and the same for every seed.
    Lattice,
    /// RRT with many shortcut attempts, bounded by iterations only (deterministic).
    Rrt,
    /// The sweep's safest plan: the largest certified clearance, then the least rotation
    /// (deterministic, no seed).
    Sweep,
    /// The sweep's plan on the safest plan's plane that keeps farthest in angle from the
    /// blocked orientations ([`Objective::Centre`]; deterministic, no seed).
    Centre,
}

impl LabelPlanner {
    /// The name the dataset's manifest records as `label_planner`.
    pub fn name(self) -> &'static str {
        match self {
            LabelPlanner::Lattice => "lattice",
            LabelPlanner::Rrt => "rrt-shortcut",
            LabelPlanner::Sweep => "sweep-safest",
            LabelPlanner::Centre => "sweep-centre",
        }
    }
}

/// How a dataset is drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetOptions {
    /// Local windows drawn in each floor plan.
    pub windows_per_map: usize,
    /// Window size, start and path counts per window, and deviation lengths.
    pub sampling: SamplingOptions,
    /// The planner that labels the samples.
    pub labels: LabelPlanner,
    /// Seed of every window's random stream (with the map and window index).
    pub seed: u64,
    /// Windows per shard file.
    pub windows_per_shard: usize,
}

/// One unit of work: window `window` of map `map`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowTask {
    /// Index of the map in the run's map list.
    pub map: usize,
    /// Index of the window in that map.
    pub window: usize,
}

/// The shard files of a run and the windows each holds, in order. With `shard = (i, n)`
/// only the files `k ≡ i (mod n)` are kept.
pub fn shard_plan(maps: usize, options: &DatasetOptions, shard: (usize, usize)) -> Vec<(usize, Vec<WindowTask>)> {
    let tasks: Vec<WindowTask> =
        (0..maps).flat_map(|map| (0..options.windows_per_map).map(move |window| WindowTask { map, window })).collect();
    let (i, n) = (shard.0, shard.1.max(1));
    tasks
        .chunks(options.windows_per_shard.max(1))
        .enumerate()
        .filter(|(k, _)| k % n == i)
        .map(|(k, chunk)| (k, chunk.to_vec()))
        .collect()
}

/// What one window produced.
#[derive(Debug, Clone, Default)]
pub struct WindowSamples {
    /// The labelled samples.
    pub samples: Vec<Sample>,
    /// Deviations drawn (labelled or not).
    pub drawn: usize,
    /// Deviations the label planner found no plan for (infeasible): left out.
    pub unlabelled: usize,
}

/// Draws and labels the deviations of one window; each sample carries both inputs, the
/// image the paper's network reads and the masks of `prepared` (the checker's prepared map)
/// that the map-prepared one reads.
pub fn window_samples(
    map: &Map,
    free: &[(i64, i64)],
    checker: &CollisionChecker,
    prepared: &PreparedMap,
    task: WindowTask,
    options: &DatasetOptions,
    conventions: &InputConventions,
) -> WindowSamples {
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    rng.set_stream(((task.map as u64) << 32) | task.window as u64);
    let mut out = WindowSamples::default();
    let Some(center) = draw_window(map, free, &mut rng, &options.sampling, options.sampling.max_tries) else {
        return out;
    };
    let mut cases = Vec::new();
    let limit = options.sampling.starts_per_window * options.sampling.paths_per_start;
    cases_in_window(map, checker, &mut rng, center, &options.sampling, &mut cases, limit);
    out.drawn = cases.len();
    for (k, case) in cases.iter().enumerate() {
        let Some(deviation) = case.deviation() else { continue };
        let label_seed = options.seed ^ (((task.map as u64) << 40) | ((task.window as u64) << 16) | k as u64);
        match label(checker, Some(prepared), &deviation, options.labels, label_seed) {
            Some(plan) => {
                // The network's sequence: at the path's vertices, or at a finer spacing.
                let query = deviation.at_vertex_spacing(conventions.vertex_spacing_m);
                let image = image_to_u8(&local_image(map, &deviation, conventions));
                let sample = Sample::from_world(
                    image,
                    deviation.theta0(),
                    &query.path().to_pairs(),
                    &plan.theta_at_vertices(&query),
                )
                .with_map_index(task.map as u32)
                .with_step_masks(step_masks(prepared, query.path().points()));
                out.samples.push(sample);
            }
            None => out.unlabelled += 1,
        }
    }
    out
}

/// A smooth valid plan (its θ at the vertices is a label), or `None` when the planner finds
/// none (or, for sweep labels, when `prepared` is missing or of another map).
pub fn label(
    checker: &CollisionChecker,
    prepared: Option<&PreparedMap>,
    deviation: &Deviation,
    planner: LabelPlanner,
    seed: u64,
) -> Option<Plan> {
    let result = match planner {
        LabelPlanner::Lattice => Lattice::new(checker, LatticeOptions::default()).solve(deviation),
        LabelPlanner::Rrt => {
            // Iterations only, no clock: the same seed gives the same label on any machine.
            let options = RrtOptions { shortcut_attempts: 64, ..Default::default() };
            Rrt::new(checker, options).solve(deviation, &Search::iterations(5_000).with_seed(seed))
        }
        LabelPlanner::Sweep | LabelPlanner::Centre => {
            let objective = if planner == LabelPlanner::Centre { Objective::Centre } else { Objective::Clearance };
            // Iterations only: the band's budget, no clock, the same label on any machine.
            let mut sweep =
                Sweep::new(checker, prepared?, SweepOptions { objective, ..SweepOptions::default() }).ok()?;
            sweep.solve(deviation, &Search::iterations(20_000))
        }
    };
    result.plan().cloned()
}

/// The map list when none is given: generated floor plans, seeds `first_seed..first_seed+n`
/// (apart from the built-in map's seed 1, so that the demo map stays unseen).
pub fn generated_map_seeds(n: usize, first_seed: u64) -> Vec<u64> {
    (0..n as u64).map(|k| first_seed + k).collect()
}
