//! Sampling deviation events per the paper's protocol (SPEC §9): local windows, free start
//! configurations in each, straight human paths of l ∈ {2..6} m at 1 m per step whose human
//! disc stays free. Seeded: the same map, options and seed give the same cases.

use crate::collision::{CollisionChecker, MotionChecker};
use crate::deviation::Deviation;
use crate::map::{DEFAULT_WINDOW_M, Map};
use crate::system::Configuration;
use nalgebra::{Point2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// How deviations are drawn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplingOptions {
    /// Side of the local windows (m).
    pub window: f64,
    /// A window must be at least this free to be used.
    pub min_window_free: f64,
    /// Deviation lengths (m), used in turn.
    pub lengths: Vec<u32>,
    /// Start configurations per window and paths per start.
    pub starts_per_window: usize,
    /// Deviated paths drawn from each start configuration.
    pub paths_per_start: usize,
    /// Give up on a window or start after this many rejected draws.
    pub max_tries: usize,
}

impl Default for SamplingOptions {
    fn default() -> Self {
        Self {
            window: DEFAULT_WINDOW_M,
            min_window_free: 0.2,
            lengths: vec![2, 3, 4, 5, 6],
            starts_per_window: 10,
            paths_per_start: 1,
            max_tries: 500,
        }
    }
}

/// One sampled deviation event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampledCase {
    /// The start orientation θ0 (rad, from the human to the robot); the start configuration is free.
    pub theta0: f64,
    /// The human's deviated path p_h(0..T), world frame (m), 1 m per step.
    pub human_path: Vec<[f64; 2]>,
    /// Deviation length l (m).
    pub length: f64,
    /// Centre of the local window it was drawn in.
    pub window_center: [f64; 2],
}

impl SampledCase {
    /// The case as a validated [`Deviation`]; `None` if it is not a well-formed one (a case
    /// read back from an edited file, say).
    pub fn deviation(&self) -> Option<Deviation> {
        Deviation::from_pairs(self.theta0, &self.human_path).ok()
    }
}

/// Why no cases could be drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamplingError {
    /// Every cell blocks: there is nowhere to put a window or a start.
    #[error("the map has no free cell")]
    NoFreeSpace,
    /// The draws gave up before `wanted` cases were found.
    #[error(
        "found only {found} of {wanted} cases after {tries} windows: the map has too little free space for the footprint"
    )]
    TooFewCases {
        /// Cases drawn.
        found: usize,
        /// Cases asked for.
        wanted: usize,
        /// Windows tried.
        tries: usize,
    },
    /// [`SamplingOptions::lengths`] is empty.
    #[error("no deviation lengths given")]
    NoLengths,
}

/// Draws `n` deviation events on `map`.
pub fn sample_cases(
    map: &Map,
    checker: &CollisionChecker,
    n: usize,
    seed: u64,
    options: &SamplingOptions,
) -> Result<Vec<SampledCase>, SamplingError> {
    if options.lengths.is_empty() {
        return Err(SamplingError::NoLengths);
    }
    let free = free_cells(map);
    if free.is_empty() {
        return Err(SamplingError::NoFreeSpace);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cases = Vec::with_capacity(n);
    let max_windows = n.max(1) * 20;
    let mut windows = 0;
    while cases.len() < n {
        if windows >= max_windows {
            return Err(SamplingError::TooFewCases { found: cases.len(), wanted: n, tries: windows });
        }
        windows += 1;
        if let Some(center) = draw_window(map, &free, &mut rng, options, 1) {
            cases_in_window(map, checker, &mut rng, center, options, &mut cases, n);
        }
    }
    Ok(cases)
}

/// The free cells of `map`, where window centres are drawn.
pub fn free_cells(map: &Map) -> Vec<(i64, i64)> {
    (0..map.height() as i64)
        .flat_map(|iy| (0..map.width() as i64).map(move |ix| (ix, iy)))
        .filter(|&(ix, iy)| !map.blocked(ix, iy))
        .collect()
}

/// A window centre: a free cell whose window is at least `min_window_free` free, within
/// `tries` draws.
pub fn draw_window(
    map: &Map,
    free_cells: &[(i64, i64)],
    rng: &mut ChaCha8Rng,
    options: &SamplingOptions,
    tries: usize,
) -> Option<Point2<f64>> {
    if free_cells.is_empty() {
        return None;
    }
    (0..tries).find_map(|_| {
        let (cx, cy) = free_cells[rng.random_range(0..free_cells.len())];
        let center = map.cell_center(cx, cy);
        (window_free_fraction(map, center, options.window) >= options.min_window_free).then_some(center)
    })
}

/// Draws up to `starts_per_window × paths_per_start` cases in the window around `center`,
/// appending to `out` until it holds `limit`. Lengths cycle with `out.len()`.
pub fn cases_in_window(
    map: &Map,
    checker: &CollisionChecker,
    rng: &mut ChaCha8Rng,
    center: Point2<f64>,
    options: &SamplingOptions,
    out: &mut Vec<SampledCase>,
    limit: usize,
) {
    let half = 0.5 * options.window;
    for _ in 0..options.starts_per_window {
        let Some(start) = sample_start(map, checker, rng, center, half, options.max_tries) else { break };
        for _ in 0..options.paths_per_start {
            if out.len() >= limit || options.lengths.is_empty() {
                return;
            }
            let length = options.lengths[out.len() % options.lengths.len()];
            let Some(path) = sample_path(checker, rng, start, length, center, half, options.max_tries) else {
                continue;
            };
            out.push(SampledCase {
                theta0: start.theta,
                human_path: path,
                length: f64::from(length),
                window_center: [center.x, center.y],
            });
        }
    }
}

fn window_free_fraction(map: &Map, center: Point2<f64>, size: f64) -> f64 {
    map.crop(center, size).map_or(0.0, |w| w.free_fraction())
}

/// A free configuration with the human inside the window.
fn sample_start(
    map: &Map,
    checker: &CollisionChecker,
    rng: &mut ChaCha8Rng,
    center: Point2<f64>,
    half: f64,
    tries: usize,
) -> Option<Configuration> {
    (0..tries).find_map(|_| {
        let p = center + Vector2::new(rng.random_range(-half..half), rng.random_range(-half..half));
        let q = Configuration::new(p, rng.random_range(-PI..PI));
        (map.point_free(p) && checker.is_free(&q)).then_some(q)
    })
}

/// A straight path of `length` m from the start, one point per metre, inside the window,
/// along which the human's disc stays free.
fn sample_path(
    checker: &CollisionChecker,
    rng: &mut ChaCha8Rng,
    start: Configuration,
    length: u32,
    center: Point2<f64>,
    half: f64,
    tries: usize,
) -> Option<Vec<[f64; 2]>> {
    (0..tries).find_map(|_| {
        let a = rng.random_range(-PI..PI);
        let dir = Vector2::new(a.cos(), a.sin());
        let points: Vec<Point2<f64>> = (0..=length).map(|i| start.human + f64::from(i) * dir).collect();
        let inside = points.iter().all(|p| (p.x - center.x).abs() <= half && (p.y - center.y).abs() <= half);
        if !inside {
            return None;
        }
        let deviation = Deviation::new(start.theta, points).ok()?;
        let mut motion = MotionChecker::new(checker, deviation.path());
        motion.human_path_free().ok()?;
        Some(deviation.path().points().iter().map(|p| [p.x, p.y]).collect())
    })
}
