//! The statistics of the paper's Fig. 2 protocol (SPEC §9): per deviation length and
//! planner, time to a valid plan, success within the budget, tree size and collision
//! checks, and the speedup of guided over plain RRT.
//!
//! A run that finds no plan within the budget counts with the budget as its time (the time
//! is censored, not dropped), so that a planner cannot look fast by failing on hard cases.

use serde::Serialize;
use std::collections::BTreeMap;
use tandem_core::Planner;
pub use tandem_core::stats::Quantiles;
use tandem_core::stats::{quantile, sorted_finite};

/// One planner run on one deviation with one seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// Index of the deviation.
    pub case: usize,
    /// Its length, rounded to whole metres.
    pub length: u32,
    /// The planner's seed.
    pub seed: u64,
    /// Which planner ran.
    pub planner: Planner,
    /// A guided run with the paper's network beside the evaluated model (`--paper-model`).
    pub paper_network: bool,
    /// Whether it found a plan itself (a fallback's plan does not count).
    pub success: bool,
    /// Time to the plan (or to giving up), inference included.
    pub time_ms: f64,
    /// Its inference time (guided only).
    pub inference_ms: Option<f64>,
    /// Search iterations.
    pub iterations: u64,
    /// Configuration checks.
    pub collision_checks: u64,
}

/// One planner at one deviation length.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannerStats {
    /// Runs (deviations × seeds).
    pub runs: usize,
    /// Share of runs in which the planner found a plan itself (a fallback's plan does not count).
    pub success_rate: f64,
    /// Share of runs solved with no search iteration: for the guided planner, by the
    /// predicted sequence alone.
    pub solved_without_search: f64,
    /// Time to a valid plan (ms); failures count as the budget.
    pub time_ms: Option<Quantiles>,
    /// Time of the successful runs only (ms).
    pub time_ms_successful: Option<Quantiles>,
    /// The search alone: time minus inference (failures count as the budget), to show
    /// where a guided run's time goes.
    pub search_ms: Option<Quantiles>,
    /// Search iterations per run.
    pub iterations: Option<Quantiles>,
    /// Configuration checks per run.
    pub collision_checks: Option<Quantiles>,
    /// GuidanceNet inference, image rendering included (guided only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inference_ms: Option<Quantiles>,
}

impl PlannerStats {
    fn of(runs: &[&Run], budget_ms: f64) -> Self {
        let censored: Vec<f64> =
            runs.iter().map(|r| if r.success { r.time_ms } else { r.time_ms.max(budget_ms) }).collect();
        let ok: Vec<f64> = runs.iter().filter(|r| r.success).map(|r| r.time_ms).collect();
        let search: Vec<f64> = runs
            .iter()
            .map(|r| if r.success { r.time_ms - r.inference_ms.unwrap_or(0.0) } else { budget_ms })
            .collect();
        let inference: Vec<f64> = runs.iter().filter_map(|r| r.inference_ms).collect();
        Self {
            runs: runs.len(),
            success_rate: if runs.is_empty() { 0.0 } else { ok.len() as f64 / runs.len() as f64 },
            solved_without_search: if runs.is_empty() {
                0.0
            } else {
                runs.iter().filter(|r| r.success && r.iterations == 0).count() as f64 / runs.len() as f64
            },
            time_ms: Quantiles::of(&censored),
            time_ms_successful: Quantiles::of(&ok),
            search_ms: Quantiles::of(&search),
            iterations: Quantiles::of(&runs.iter().map(|r| r.iterations as f64).collect::<Vec<_>>()),
            collision_checks: Quantiles::of(&runs.iter().map(|r| r.collision_checks as f64).collect::<Vec<_>>()),
            inference_ms: Quantiles::of(&inference),
        }
    }
}

/// Both planners on the feasible deviations of one length (or of all lengths).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    /// Deviation length (m); `None` for all lengths together.
    pub length: Option<u32>,
    /// Deviations compared (those the sweep does not prove infeasible).
    pub cases: usize,
    /// Plain RRT.
    pub rrt: PlannerStats,
    /// Guided RRT, inference included.
    pub guided: PlannerStats,
    /// Guided RRT with the paper's network beside it (no runs when it was not evaluated).
    pub guided_paper: PlannerStats,
    /// Median plain-RRT time over that run's median time.
    pub paper_speedup: Option<f64>,
    /// The sweep planner (no runs when it was not evaluated).
    pub sweep: PlannerStats,
    /// Median plain-RRT time over the sweep's median time.
    pub sweep_speedup: Option<f64>,
    /// Median plain-RRT time over median guided time.
    pub speedup: Option<f64>,
    /// The same without the guided planner's inference: what the guidance does to the search.
    pub search_speedup: Option<f64>,
    /// The same on the deviations where plain RRT is slowest: those whose median time over
    /// seeds is at or above the median of these per-case medians.
    pub slowest_half: Option<Slowest>,
    /// The same on the slowest tenth (per-case median at or above the 90th percentile).
    pub slowest_tenth: Option<Slowest>,
}

/// The speedup where plain RRT needs the most time.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Slowest {
    /// Deviations in the selection.
    pub cases: usize,
    /// Plain RRT's median time on them (ms; failures count as the budget).
    pub rrt_median_ms: f64,
    /// Guided RRT's median time on them (ms; failures count as the budget).
    pub guided_median_ms: f64,
    /// `rrt_median_ms / guided_median_ms`.
    pub speedup: f64,
    /// Plain RRT's success rate on them.
    pub rrt_success_rate: f64,
    /// Guided RRT's success rate on them.
    pub guided_success_rate: f64,
}

fn ratio(a: Option<Quantiles>, b: Option<Quantiles>) -> Option<f64> {
    let (a, b) = (a?.median, b?.median);
    (b > 0.0).then(|| a / b)
}

/// Compares the planners on `runs` (feasible cases only), per length and over all.
pub fn compare(runs: &[Run], budget_ms: f64) -> Vec<Comparison> {
    let mut lengths: Vec<Option<u32>> = runs.iter().map(|r| Some(r.length)).collect();
    lengths.sort();
    lengths.dedup();
    lengths.push(None);
    lengths
        .into_iter()
        .map(|length| {
            let sel: Vec<&Run> = runs.iter().filter(|r| length.is_none_or(|l| r.length == l)).collect();
            comparison(length, &sel, budget_ms)
        })
        .collect()
}

fn comparison(length: Option<u32>, runs: &[&Run], budget_ms: f64) -> Comparison {
    let by = |planner: Planner, paper: bool| -> Vec<&Run> {
        runs.iter().copied().filter(|r| r.planner == planner && r.paper_network == paper).collect()
    };
    let (rrt, guided, sweep) = (by(Planner::Rrt, false), by(Planner::Guided, false), by(Planner::Sweep, false));
    let paper_stats = PlannerStats::of(&by(Planner::Guided, true), budget_ms);
    let cases: std::collections::BTreeSet<usize> = runs.iter().map(|r| r.case).collect();
    let rrt_stats = PlannerStats::of(&rrt, budget_ms);
    let guided_stats = PlannerStats::of(&guided, budget_ms);
    let sweep_stats = PlannerStats::of(&sweep, budget_ms);
    Comparison {
        length,
        cases: cases.len(),
        speedup: ratio(rrt_stats.time_ms, guided_stats.time_ms),
        search_speedup: ratio(rrt_stats.search_ms, guided_stats.search_ms),
        slowest_half: slowest(&rrt, &guided, budget_ms, 0.5),
        slowest_tenth: slowest(&rrt, &guided, budget_ms, 0.9),
        sweep_speedup: ratio(rrt_stats.time_ms, sweep_stats.time_ms),
        paper_speedup: ratio(rrt_stats.time_ms, paper_stats.time_ms),
        rrt: rrt_stats,
        guided: guided_stats,
        guided_paper: paper_stats,
        sweep: sweep_stats,
    }
}

/// Both planners on the cases whose plain-RRT median time is at or above the `quantile`
/// of those medians.
fn slowest(rrt: &[&Run], guided: &[&Run], budget_ms: f64, cut_at: f64) -> Option<Slowest> {
    let mut per_case: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for r in rrt {
        per_case.entry(r.case).or_default().push(if r.success { r.time_ms } else { r.time_ms.max(budget_ms) });
    }
    let medians: BTreeMap<usize, f64> =
        per_case.iter().filter_map(|(&c, t)| Some((c, Quantiles::of(t)?.median))).collect();
    let cut = quantile(&sorted_finite(medians.values().copied()), cut_at)?;
    let slow: std::collections::BTreeSet<usize> = medians.iter().filter(|(_, m)| **m >= cut).map(|(&c, _)| c).collect();
    let slow_rrt: Vec<&Run> = rrt.iter().copied().filter(|r| slow.contains(&r.case)).collect();
    let slow_guided: Vec<&Run> = guided.iter().copied().filter(|r| slow.contains(&r.case)).collect();
    let (r, g) = (PlannerStats::of(&slow_rrt, budget_ms), PlannerStats::of(&slow_guided, budget_ms));
    Some(Slowest {
        cases: slow.len(),
        rrt_median_ms: r.time_ms?.median,
        guided_median_ms: g.time_ms?.median,
        speedup: ratio(r.time_ms, g.time_ms)?,
        rrt_success_rate: r.success_rate,
        guided_success_rate: g.success_rate,
    })
}

/// Mean and median absolute angular difference (degrees) between predictions and labels,
/// over the vertices after the first (θ̂(0) = θ0 by construction).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AngularError {
    /// Vertices compared.
    pub vertices: usize,
    /// Mean error (degrees).
    pub mean_deg: f64,
    /// Median error (degrees).
    pub median_deg: f64,
}

impl AngularError {
    /// The error over `(predicted, label)` θ sequences; `None` when no vertex is compared.
    pub fn of(pairs: &[(Vec<f64>, Vec<f64>)]) -> Option<Self> {
        let errors: Vec<f64> = pairs
            .iter()
            .flat_map(|(pred, label)| {
                pred.iter().zip(label).skip(1).map(|(p, l)| tandem_core::system::wrap_angle(p - l).abs().to_degrees())
            })
            .collect();
        let q = Quantiles::of(&errors)?;
        Some(Self {
            vertices: errors.len(),
            mean_deg: errors.iter().sum::<f64>() / errors.len() as f64,
            median_deg: q.median,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn run(case: usize, planner: &str, success: bool, time_ms: f64) -> Run {
        let planner = planner.parse().unwrap();
        Run {
            case,
            length: 2,
            seed: 0,
            planner,
            paper_network: false,
            success,
            time_ms,
            inference_ms: None,
            iterations: 1,
            collision_checks: 1,
        }
    }

    #[test]
    fn failures_count_as_the_budget_and_the_slowest_half_is_plain_rrts() {
        // Plain RRT: fast on cases 0, 1, slow on 2, 3. Guided: 1 ms everywhere but fails on case 3.
        let mut runs = vec![
            run(0, "rrt", true, 0.1),
            run(1, "rrt", true, 0.2),
            run(2, "rrt", true, 8.0),
            run(3, "rrt", true, 20.0),
        ];
        runs.extend([
            run(0, "guided", true, 1.0),
            run(1, "guided", true, 1.0),
            run(2, "guided", true, 1.0),
            run(3, "guided", false, 5.0),
        ]);
        let all = compare(&runs, 100.0);
        assert_eq!(all.len(), 2, "length 2 and all lengths");
        let c = &all[0];
        assert_eq!(c.guided.success_rate, 0.75);
        assert_eq!(c.guided.time_ms.unwrap().p95, 100.0, "the failure counts as the budget");
        assert_eq!(c.guided.time_ms_successful.unwrap().p95, 1.0);
        let slow = c.slowest_half.as_ref().unwrap();
        assert_eq!(slow.cases, 2);
        assert_eq!((slow.rrt_median_ms, slow.guided_median_ms), (20.0, 100.0));
        assert_eq!(c.slowest_tenth.as_ref().unwrap().cases, 1);
    }

    #[test]
    fn angular_error_skips_the_first_vertex_and_wraps() {
        let e = AngularError::of(&[(vec![0.0, 0.1, 3.1], vec![1.0, 0.0, -3.1])]).unwrap();
        assert_eq!(e.vertices, 2);
        assert!(
            (e.mean_deg - (0.1f64.to_degrees() + (2.0 * std::f64::consts::PI - 6.2).to_degrees()) / 2.0).abs() < 1e-9
        );
    }
}
