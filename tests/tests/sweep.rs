//! The sweep planner: every plan valid under the reference checker, `infeasible` only where
//! no other planner finds a plan, the preparation keyed to its map, and the exact start and
//! path rules on handmade maps.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use nalgebra::Point2;
use tandem_core::PlanStatus;
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::deviation::Deviation;
use tandem_core::map::generate::FloorPlanOptions;
use tandem_core::map::{CellState, Map};
use tandem_core::planner::{
    AnyPlanner, Lattice, LatticeOptions, Objective, PlanOutcome, PlanResult, PlannerConfig, Rrt, RrtOptions, Search,
    Sweep, SweepError, SweepOptions,
};
use tandem_core::prepared::{PrepareOptions, PreparedMap};
use tandem_core::system::SystemParams;
use tandem_tests::reference::ReferenceChecker;

fn checker(map: &Map) -> CollisionChecker {
    CollisionChecker::new(map, &SystemParams::default(), &CheckerOptions::default()).unwrap()
}

fn assert_valid(map: &Map, dev: &Deviation, result: &PlanResult, what: &str) {
    let PlanOutcome::Found(plan) = &result.outcome else { return };
    let reference = ReferenceChecker::new(map, SystemParams::default());
    let path: Vec<[f64; 2]> = dev.path().points().iter().map(|p| [p.x, p.y]).collect();
    let waypoints: Vec<[f64; 2]> = plan.waypoints.iter().map(|w| [w.s, w.theta]).collect();
    if let Err(v) = reference.check_plan(dev.theta0(), &path, &waypoints) {
        panic!("{what}: invalid sweep plan {v:?}: θ0 {}, path {path:?}, waypoints {waypoints:?}", dev.theta0());
    }
}

#[derive(Debug, Default)]
struct Counts {
    cases: usize,
    found: usize,
    found_below_margin: usize,
    proven: usize,
    band: usize,
    band_found: usize,
    undecided: usize,
    /// Neither the lattice nor a long RRT found a plan.
    others_failed: usize,
    others_failed_proven: usize,
    others_failed_found_by_sweep: usize,
}

/// Sweeps `n` sampled deviations on `map`; every plan is checked by the reference checker,
/// and every case the sweep does not certify is compared with the lattice and a long RRT.
fn sweep_map(map: &Map, n: usize, seed: u64, name: &str) -> Counts {
    let checker = checker(map);
    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    let mut sweep = Sweep::new(&checker, &prepared, SweepOptions::default()).unwrap();
    let lattice = Lattice::new(&checker, LatticeOptions::default());
    let mut rrt = Rrt::new(&checker, RrtOptions::default());
    let options = SamplingOptions { starts_per_window: 20, ..Default::default() };
    let cases = sample_cases(map, &checker, n, seed, &options).unwrap();
    let mut c = Counts { cases: cases.len(), ..Default::default() };
    for (i, case) in cases.iter().enumerate() {
        let dev = case.deviation().unwrap();
        let result = sweep.solve(&dev, &Search::iterations(20_000));
        assert_valid(map, &dev, &result, &format!("{name} case {i}"));
        let status = result.status();
        let certified = result.stats.band_checks.is_none();
        match &result.outcome {
            PlanOutcome::Found(_) => {
                c.found += 1;
                c.found_below_margin += usize::from(result.stats.below_margin == Some(true));
                c.band_found += usize::from(!certified);
            }
            PlanOutcome::NoPassage { .. } => c.proven += 1,
            PlanOutcome::NoPlan { .. } => c.undecided += 1,
            other => panic!("{name} case {i}: sampled cases have free starts and paths, got {other:?}"),
        }
        c.band += usize::from(!certified);
        if status == PlanStatus::Ok && certified {
            continue;
        }
        // Not certified by the masks alone: compare with the lattice and a long RRT.
        let by_lattice = lattice.solve(&dev).plan().is_some();
        let by_rrt = !by_lattice && rrt.solve(&dev, &Search::iterations(20_000).with_seed(i as u64)).plan().is_some();
        if status == PlanStatus::Infeasible {
            assert!(!by_lattice && !by_rrt, "{name} case {i}: sweep says infeasible, another planner found a plan");
        }
        if !by_lattice && !by_rrt {
            c.others_failed += 1;
            c.others_failed_proven += usize::from(status == PlanStatus::Infeasible);
            c.others_failed_found_by_sweep += usize::from(status == PlanStatus::Ok);
        }
    }
    let stats = prepared.stats();
    eprintln!(
        "{name}: {c:?}; counters {:?}; preparation {:.0} ms + tiles {:.0} ms ({} of {} tiles), {:.1} MB",
        sweep.counters(),
        stats.base_ms,
        stats.tiles_ms,
        stats.tiles_built,
        stats.tiles_total,
        stats.bytes as f64 / 1e6
    );
    c
}

fn assert_sensible(c: &Counts, name: &str) {
    assert!(c.found as f64 >= 0.5 * c.cases as f64, "{name}: {c:?}");
    // Where neither the lattice nor a long RRT finds a plan, the sweep proves a good share
    // of them infeasible (the rest lie in its band: planned there, or left undecided).
    if c.others_failed >= 10 {
        assert!(c.others_failed_proven as f64 >= 0.4 * c.others_failed as f64, "{name}: {c:?}");
    }
}

#[test]
fn sweep_plans_on_generated_maps_are_valid_and_infeasible_only_when_proven() {
    for seed in [1, 2] {
        let map = tandem_core::map::generate::generate(seed, &Default::default()).unwrap();
        let c = sweep_map(&map, 400, seed, &format!("generated seed {seed}"));
        assert_sensible(&c, "generated");
    }
    // At 10 cm, whose cells the preparation splits in four: the same obstacles, finer masks.
    let coarse = FloorPlanOptions { resolution: 0.1, ..Default::default() };
    let map = tandem_core::map::generate::generate(3, &coarse).unwrap();
    let c = sweep_map(&map, 400, 3, "generated seed 3 at 10 cm");
    assert_sensible(&c, "generated at 10 cm");
}

#[test]
fn sweep_plans_on_every_shared_map_are_valid_and_infeasible_only_when_proven() {
    let Some(maps) = tandem_tests::shared_maps() else { return };
    for path in maps {
        let map = tandem_core::map::ros::load(&path).unwrap();
        let c = sweep_map(&map, 150, 5, &path.display().to_string());
        assert_sensible(&c, &path.display().to_string());
    }
}

/// The query-time proofs on a second thread, racing the band's search, answer exactly as
/// when they take turns with it on one thread: the same outcome (plan, proof and its
/// `reach_s`) for every deviation, and the same counts of how each was decided.
#[test]
fn proofs_racing_the_band_answer_as_taking_turns() {
    let map = tandem_core::map::generate::generate(1, &Default::default()).unwrap();
    let checker = checker(&map);
    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    let sweep = |parallel_proofs| {
        Sweep::new(&checker, &prepared, SweepOptions { parallel_proofs, ..SweepOptions::default() }).unwrap()
    };
    let (mut racing, mut turns) = (sweep(true), sweep(false));
    let options = SamplingOptions { starts_per_window: 20, ..Default::default() };
    for (i, case) in sample_cases(&map, &checker, 400, 1, &options).unwrap().iter().enumerate() {
        let dev = case.deviation().unwrap();
        let (a, b) = (racing.solve(&dev, &Search::iterations(20_000)), turns.solve(&dev, &Search::iterations(20_000)));
        assert_eq!(a.outcome, b.outcome, "case {i}");
    }
    let counters = turns.counters();
    assert!(counters.band_found > 0 && counters.refined_no_passage > 0, "nothing raced: {counters:?}");
    assert_eq!(racing.counters(), counters);
}

/// The least-rotation objective decides every deviation as the default one does (same
/// status), its plans are valid, never turn more in all than the safest plan, keep the
/// margin wherever the safest plan does, and some turn less (the wide plane is not
/// preferred, and the least is exact where the default's walk is lazy).
#[test]
fn least_rotation_plans_turn_no_more_than_the_safest_and_stay_valid() {
    let map = tandem_core::map::generate::generate(2, &Default::default()).unwrap();
    let checker = checker(&map);
    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    let sweep =
        |objective| Sweep::new(&checker, &prepared, SweepOptions { objective, ..SweepOptions::default() }).unwrap();
    let (mut safest, mut least) = (sweep(Objective::Clearance), sweep(Objective::Rotation));
    let options = SamplingOptions { starts_per_window: 20, ..Default::default() };
    let mut turned_less = 0;
    for (i, case) in sample_cases(&map, &checker, 300, 3, &options).unwrap().iter().enumerate() {
        let dev = case.deviation().unwrap();
        let (a, b) = (safest.solve(&dev, &Search::iterations(20_000)), least.solve(&dev, &Search::iterations(20_000)));
        assert_eq!(a.status(), b.status(), "case {i}");
        assert_valid(&map, &dev, &b, &format!("least rotation, case {i}"));
        let (Some(ra), Some(rb)) = (a.stats.total_rotation, b.stats.total_rotation) else { continue };
        assert!(rb <= ra + 1e-9, "case {i}: least rotation {rb} > the safest plan's {ra}");
        turned_less += usize::from(rb < ra - 1e-9);
        if a.stats.below_margin == Some(false) {
            assert_eq!(b.stats.below_margin, Some(false), "case {i}: the margin was kept by the safest plan only");
        }
    }
    assert!(turned_less > 0, "no plan turned less");
}

/// The centre objective decides every deviation as the default one does, its plans are
/// valid, and they are the less hurt by an orientation a few degrees off: along the plans,
/// more of the states turned by ±4° are still free (the reference checker's test).
#[test]
fn centred_plans_stay_valid_and_keep_farther_from_the_blocked_orientations() {
    let map = tandem_core::map::generate::generate(2, &Default::default()).unwrap();
    let checker = checker(&map);
    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    let reference = ReferenceChecker::new(&map, SystemParams::default());
    let sweep =
        |objective| Sweep::new(&checker, &prepared, SweepOptions { objective, ..SweepOptions::default() }).unwrap();
    let (mut safest, mut centred) = (sweep(Objective::Clearance), sweep(Objective::Centre));
    // States along a plan, every 5 cm, whose orientation turned by ±4° is still free.
    let robust = |dev: &Deviation, result: &PlanResult| {
        let PlanOutcome::Found(plan) = &result.outcome else { return 0 };
        let path: Vec<[f64; 2]> = dev.path().points().iter().map(|p| [p.x, p.y]).collect();
        let mut count = 0;
        for w in plan.waypoints.windows(2) {
            let n = ((w[1].s - w[0].s) / 0.05).ceil().max(1.0) as usize;
            for i in 0..n {
                let t = i as f64 / n as f64;
                let (s, theta) = (w[0].s + t * (w[1].s - w[0].s), w[0].theta + t * (w[1].theta - w[0].theta));
                let turned = [-4.0f64, 4.0].map(|d| reference.is_free_along(&path, s, theta + d.to_radians()));
                count += usize::from(turned == [true, true]);
            }
        }
        count
    };
    let options = SamplingOptions { starts_per_window: 20, ..Default::default() };
    let (mut robust_safest, mut robust_centred) = (0, 0);
    for (i, case) in sample_cases(&map, &checker, 200, 3, &options).unwrap().iter().enumerate() {
        let dev = case.deviation().unwrap();
        let (a, b) =
            (safest.solve(&dev, &Search::iterations(20_000)), centred.solve(&dev, &Search::iterations(20_000)));
        assert_eq!(a.status(), b.status(), "case {i}");
        assert_valid(&map, &dev, &b, &format!("centred, case {i}"));
        robust_safest += robust(&dev, &a);
        robust_centred += robust(&dev, &b);
    }
    assert!(robust_centred > robust_safest, "centred {robust_centred} vs safest {robust_safest} states robust to ±4°");
}

/// An empty 20 × 10 m room with a wall across x ∈ [10, 10.5].
fn room_with_wall() -> Map {
    let mut map = Map::filled(400, 200, 0.05, Point2::origin(), CellState::Free).unwrap();
    for iy in 0..200 {
        for ix in 200..210 {
            map.set_cell(ix, iy, CellState::Occupied);
        }
    }
    map
}

fn sweep_outcome(map: &Map, theta0: f64, path: &[[f64; 2]]) -> (PlanResult, Deviation) {
    let checker = checker(map);
    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    let mut sweep = Sweep::new(&checker, &prepared, SweepOptions::default()).unwrap();
    let dev = Deviation::from_pairs(theta0, path).unwrap();
    (sweep.solve(&dev, &Search::iterations(20_000)), dev)
}

#[test]
fn a_preparation_of_another_map_is_refused() {
    let map = room_with_wall();
    let checker_a = checker(&map);
    let prepared = PreparedMap::new(&checker_a, PrepareOptions::default());
    assert!(Sweep::new(&checker_a, &prepared, SweepOptions::default()).is_ok());
    let mut changed = map.clone();
    changed.set_cell(50, 50, CellState::Occupied);
    let checker_b = checker(&changed);
    assert!(matches!(Sweep::new(&checker_b, &prepared, SweepOptions::default()), Err(SweepError::KeyMismatch { .. })));
    // Another margin is another preparation too.
    let checker_c =
        CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions { safety_margin: 0.05 }).unwrap();
    assert!(Sweep::new(&checker_c, &prepared, SweepOptions::default()).is_err());
    let config = PlannerConfig::Sweep(SweepOptions::default());
    assert!(AnyPlanner::with_prepared(&checker_b, &config, None, Some(&prepared)).is_err());
}

#[test]
fn a_start_within_a_centimetre_of_a_wall_is_planned_not_refused() {
    let map = room_with_wall();
    // θ0 = 0: the robot disc's right edge at 7.44 + 2.2 + 0.35 = 9.99, 1 cm from the wall.
    let path = [[7.44, 5.0], [5.44, 5.0]];
    let (result, dev) = sweep_outcome(&map, 0.0, &path);
    assert_eq!(result.status(), PlanStatus::Ok, "{result:?}");
    assert_valid(&map, &dev, &result, "start near a wall");
    assert_eq!(result.stats.below_margin, Some(true));
    assert!(result.stats.min_clearance.is_some_and(|c| c < 0.02));
    // The 2 cm checker calls that start blocked, but the margin is a preference for plain RRT
    // too: it plans with the 1 mm checker and says so.
    let checker = checker(&map);
    let rrt = AnyPlanner::new(&checker, &PlannerConfig::default_for(tandem_core::Planner::Rrt), None)
        .solve(&dev, &Search::iterations(5000));
    assert_eq!(rrt.status(), PlanStatus::Ok, "{rrt:?}");
    assert_eq!(rrt.stats.below_margin, Some(true));
    assert_valid(&map, &dev, &rrt, "plain RRT, start near a wall");
}

#[test]
fn blocked_starts_blocked_paths_and_no_passage_have_their_reasons() {
    let map = room_with_wall();
    let (start, _) = sweep_outcome(&map, 0.0, &[[8.0, 5.0], [8.0, 7.0]]);
    assert_eq!(start.outcome, PlanOutcome::StartInCollision);
    let (outside, _) = sweep_outcome(&map, 0.0, &[[-5.0, 5.0], [-3.0, 5.0]]);
    assert_eq!(outside.outcome, PlanOutcome::StartInCollision);
    let (through, _) = sweep_outcome(&map, std::f64::consts::PI, &[[7.0, 5.0], [12.0, 5.0]]);
    assert!(matches!(through.outcome, PlanOutcome::HumanPathBlocked { s } if s > 2.6 && s < 2.75), "{through:?}");
    assert_eq!(through.status(), PlanStatus::Infeasible);
    assert_eq!(through.infeasible_reason(), Some(tandem_core::ErrorReason::PathBlocked));

    // The robot pushed into a wall faster than it can turn (tests/planners.rs): proven.
    let mut wall = Map::filled(400, 200, 0.05, Point2::origin(), CellState::Free).unwrap();
    for iy in 0..200 {
        for ix in 92..100 {
            wall.set_cell(ix, iy, CellState::Occupied);
        }
    }
    let (pushed, _) = sweep_outcome(&wall, 0.0, &[[2.0, 5.0], [4.0, 5.0]]);
    let PlanOutcome::NoPassage { reach_s } = pushed.outcome else { panic!("{pushed:?}") };
    assert!((0.0..1.0).contains(&reach_s), "{reach_s}");
    assert_eq!(pushed.status(), PlanStatus::Infeasible);
    assert_eq!(pushed.infeasible_reason(), Some(tandem_core::ErrorReason::NoPassage));
    assert!(pushed.reason().is_some_and(|r| r.contains("no passage")));
    // Walking away is certified without exact checks (5 cm from the wall at the start).
    let (away, dev) = sweep_outcome(&wall, 0.0, &[[2.0, 5.0], [0.5, 5.0]]);
    assert_valid(&wall, &dev, &away, "away");
    assert_eq!(away.status(), PlanStatus::Ok);
    assert!(away.stats.band_checks.is_none() && away.stats.min_clearance.is_some_and(|c| c > 0.0), "{away:?}");
    // Far from any wall, the plan keeps the wide clearance.
    let (open, dev) = sweep_outcome(&wall, 0.0, &[[8.0, 5.0], [8.0, 8.0]]);
    assert_valid(&wall, &dev, &open, "open");
    assert_eq!(open.stats.below_margin, Some(false));
    assert!(open.stats.min_clearance.is_some_and(|c| c >= 0.1), "{open:?}");
}

#[test]
fn the_sweep_is_deterministic_and_reachable_by_name() {
    let map = tandem_core::map::generate::default_map();
    let checker = checker(&map);
    let config = PlannerConfig::default_for("sweep".parse().unwrap());
    let mut a = AnyPlanner::new(&checker, &config, None);
    let cases = sample_cases(&map, &checker, 20, 9, &SamplingOptions::default()).unwrap();
    for case in &cases {
        let dev = case.deviation().unwrap();
        let (x, y) = (a.solve(&dev, &Search::iterations(5000)), a.solve(&dev, &Search::iterations(5000)));
        assert_eq!(x.outcome, y.outcome);
        assert_eq!(x.planner, tandem_core::Planner::Sweep);
    }
}

/// Regression: a path of ~440 m (64 points back and forth, all within the room) once sized the
/// sweep's per-level buffers by its length — hundreds of MB for one request. It is refused as
/// too large for the sweep (the service's RRT takes it), with nothing allocated for it.
#[test]
fn a_path_hundreds_of_metres_long_is_too_large_for_the_sweep_not_a_memory_hog() {
    let map = room_with_wall();
    let path: Vec<[f64; 2]> = (0..64).map(|i| [if i % 2 == 0 { 1.0 } else { 8.0 }, 5.0]).collect();
    let (result, _) = sweep_outcome(&map, std::f64::consts::FRAC_PI_2, &path);
    assert_eq!(result.outcome, PlanOutcome::NoPlan { reason: tandem_core::planner::NoPlanReason::TooLarge });
}
