//! Plain RRT and the lattice search: valid plans (by the reference checker), determinism,
//! and the right typed outcome for every kind of bad input.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use nalgebra::Point2;
use tandem_core::Planner;
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::deviation::{Deviation, InputError};
use tandem_core::map::{CellState, Map};
use tandem_core::planner::{AnyPlanner, NoPlanReason, PlanOutcome, PlanResult, PlannerConfig, Predictor, Search};
use tandem_core::system::SystemParams;
use tandem_tests::reference::ReferenceChecker;

/// A generous budget in iterations only: tests never depend on the machine's speed.
fn search(seed: u64) -> Search {
    Search::iterations(20_000).with_seed(seed)
}

/// `planner` with its default options on one deviation.
fn plan(checker: &CollisionChecker, dev: &Deviation, planner: Planner, seed: u64) -> PlanResult {
    plan_with(checker, dev, planner, seed, None)
}

fn plan_with(
    checker: &CollisionChecker,
    dev: &Deviation,
    planner: Planner,
    seed: u64,
    predictor: Option<&dyn Predictor>,
) -> PlanResult {
    AnyPlanner::new(checker, &PlannerConfig::default_for(planner), predictor).solve(dev, &search(seed))
}

fn assert_valid(map: &Map, deviation: &Deviation, outcome: &PlanOutcome, what: &str) {
    let PlanOutcome::Found(plan) = outcome else { return };
    let reference = ReferenceChecker::new(map, SystemParams::default());
    let path: Vec<[f64; 2]> = deviation.path().points().iter().map(|p| [p.x, p.y]).collect();
    let waypoints: Vec<[f64; 2]> = plan.waypoints.iter().map(|w| [w.s, w.theta]).collect();
    if let Err(v) = reference.check_plan(deviation.theta0(), &path, &waypoints) {
        panic!("{what}: invalid plan {v:?}: θ0 {}, path {path:?}, waypoints {waypoints:?}", deviation.theta0());
    }
}

/// Plans sampled deviations with both planners; every plan valid, and RRT solves what the
/// lattice finds feasible.
fn plans_are_valid_and_complete(map: &Map, n: usize, seed: u64, name: &str) {
    let checker = CollisionChecker::new(map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
    let cases = sample_cases(map, &checker, n, seed, &SamplingOptions::default()).unwrap();
    let (mut feasible, mut solved) = (0, 0);
    for (i, case) in cases.iter().enumerate() {
        let dev = case.deviation().unwrap();
        let rrt = plan(&checker, &dev, Planner::Rrt, i as u64);
        let lattice = plan(&checker, &dev, Planner::Lattice, 0);
        assert_valid(map, &dev, &rrt.outcome, &format!("{name} case {i} rrt (seed {i})"));
        assert_valid(map, &dev, &lattice.outcome, &format!("{name} case {i} lattice"));
        if lattice.plan().is_some() {
            feasible += 1;
            solved += usize::from(rrt.plan().is_some());
        }
    }
    assert!(feasible > n / 2, "{name}: only {feasible} of {n} feasible");
    assert!(solved as f64 >= 0.95 * feasible as f64, "{name}: RRT solved {solved} of {feasible} feasible");
}

#[test]
fn plans_on_a_generated_floor_plan_are_valid() {
    let map = tandem_core::map::generate::default_map();
    plans_are_valid_and_complete(&map, 60, 11, "generated");
}

#[test]
fn plans_on_every_shared_map_are_valid() {
    let Some(maps) = tandem_tests::shared_maps() else { return };
    for path in maps {
        let map = tandem_core::map::ros::load(&path).unwrap();
        plans_are_valid_and_complete(&map, 15, 3, &path.display().to_string());
    }
}

#[test]
fn same_seed_same_plan() {
    let map = tandem_core::map::generate::default_map();
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
    let cases = sample_cases(&map, &checker, 10, 5, &SamplingOptions::default()).unwrap();
    assert_eq!(cases, sample_cases(&map, &checker, 10, 5, &SamplingOptions::default()).unwrap());
    for case in &cases {
        let dev = case.deviation().unwrap();
        let a = plan(&checker, &dev, Planner::Rrt, 42);
        let b = plan(&checker, &dev, Planner::Rrt, 42);
        assert_eq!(a.outcome, b.outcome);
        assert_eq!((a.stats.iterations, a.stats.collision_checks), (b.stats.iterations, b.stats.collision_checks));
    }
}

/// An empty 20 × 10 m room with a wall across x ∈ [10, 10.5] except for a gap.
fn room_with_wall(gap: bool) -> Map {
    let mut map = Map::filled(400, 200, 0.05, Point2::origin(), CellState::Free).unwrap();
    for iy in 0..200 {
        for ix in 200..210 {
            if !(gap && (80..120).contains(&iy)) {
                map.set_cell(ix, iy, CellState::Occupied);
            }
        }
    }
    map
}

fn outcome(map: &Map, theta0: f64, path: &[[f64; 2]], planner: Planner) -> PlanOutcome {
    let checker = CollisionChecker::new(map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
    plan(&checker, &Deviation::from_pairs(theta0, path).unwrap(), planner, 0).outcome
}

/// Every planner takes only a validated [`Deviation`]: bad input is refused, typed, before
/// any planner runs.
#[test]
fn bad_inputs_get_typed_outcomes() {
    {
        let bad = |theta0: f64, path: &[[f64; 2]]| match Deviation::from_pairs(theta0, path) {
            Err(e) => e,
            Ok(d) => panic!("expected bad input, got {d:?}"),
        };
        assert!(matches!(bad(f64::NAN, &[[2.0, 5.0], [4.0, 5.0]]), InputError::NotFinite { what: "theta0", .. }));
        assert!(matches!(bad(0.0, &[[2.0, 5.0], [f64::INFINITY, 5.0]]), InputError::NotFinite { .. }));
        assert!(matches!(bad(0.0, &[[2.0, f64::NAN], [4.0, 5.0]]), InputError::NotFinite { .. }));
        assert_eq!(bad(0.0, &[]), InputError::TooFewPoints(0));
        let long: Vec<[f64; 2]> = (0..65).map(|i| [2.0 + 0.05 * i as f64, 5.0]).collect();
        assert_eq!(bad(0.0, &long), InputError::TooManyPoints(65));
        assert_eq!(bad(0.0, &[[2.0, 5.0], [2.0, 5.0]]), InputError::ZeroLength(0.0));
    }
}

#[test]
fn a_start_in_collision_and_a_path_through_a_wall_are_infeasible() {
    let map = room_with_wall(false);
    for kind in [Planner::Rrt, Planner::Lattice] {
        // Robot disc inside the wall.
        let start_blocked = outcome(&map, 0.0, &[[8.0, 5.0], [8.0, 7.0]], kind);
        assert_eq!(start_blocked, PlanOutcome::StartInCollision, "{kind:?}");
        // Human walks into the wall.
        let through = outcome(&map, std::f64::consts::PI, &[[7.0, 5.0], [12.0, 5.0]], kind);
        assert!(matches!(through, PlanOutcome::HumanPathBlocked { s } if s > 2.0 && s < 3.0), "{kind:?}: {through:?}");
        // Outside the map.
        assert_eq!(outcome(&map, 0.0, &[[-5.0, 5.0], [-3.0, 5.0]], kind), PlanOutcome::StartInCollision);
    }
}

#[test]
fn a_robot_pushed_into_a_wall_faster_than_it_can_turn_has_no_plan() {
    // Wall x ∈ [4.6, 5.0]; the robot's disc starts 5 cm from it, θ0 = 0, the human walks 2 m
    // towards it. After 1 m the robot needs cos θ ≤ 1 − 0.95/2.2, i.e. |θ| ≥ 1.02 rad, but it
    // can have turned at most π/4: no backup path exists, though start and human path are free.
    let mut map = Map::filled(400, 200, 0.05, Point2::origin(), CellState::Free).unwrap();
    for iy in 0..200 {
        for ix in 92..100 {
            map.set_cell(ix, iy, CellState::Occupied);
        }
    }
    let path = [[2.0, 5.0], [4.0, 5.0]];
    assert_eq!(outcome(&map, 0.0, &path, Planner::Lattice), PlanOutcome::NoPlan { reason: NoPlanReason::Exhausted });
    assert_eq!(outcome(&map, 0.0, &path, Planner::Rrt), PlanOutcome::NoPlan { reason: NoPlanReason::IterationBudget });
    // Walking away from the wall is easy.
    let away = [[2.0, 5.0], [0.5, 5.0]];
    assert!(matches!(outcome(&map, 0.0, &away, Planner::Rrt), PlanOutcome::Found(_)));
}

/// Guided RRT stays valid whatever the guidance says: guided by the lattice's own plan, and
/// guided by a prediction pointing the wrong way — growing the tree alone, and following
/// the prediction on the prepared map first.
#[test]
fn guided_plans_are_valid_with_good_and_with_wrong_guidance() {
    use tandem_core::planner::{Guided, GuidedOptions};
    use tandem_core::prepared::PreparedMap;
    let map = tandem_core::map::generate::default_map();
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
    let prepared = PreparedMap::new(&checker, Default::default());
    let cases = sample_cases(&map, &checker, 30, 17, &SamplingOptions::default()).unwrap();
    let (mut feasible, mut solved_good, mut followed_good, mut followed_wrong) = (0, 0, 0, 0);
    fn guided<'a>(
        checker: &'a CollisionChecker,
        prepared: &'a PreparedMap,
        predictor: &'a dyn Predictor,
        follow: bool,
    ) -> Guided<'a> {
        let options = GuidedOptions { follow, ..GuidedOptions::default() };
        Guided::with_prepared(checker, Some(predictor), prepared, options).unwrap()
    }
    for (i, case) in cases.iter().enumerate() {
        let dev = case.deviation().unwrap();
        let lattice = plan(&checker, &dev, Planner::Lattice, 0);
        // Predictions fixed in advance: the opposite orientation throughout, a plan's own.
        let wrong = vec![dev.theta0() + std::f64::consts::PI; dev.path().points().len()];
        for follow in [false, true] {
            let bad = guided(&checker, &prepared, &wrong, follow).solve(&dev, &search(i as u64));
            assert_valid(&map, &dev, &bad.outcome, &format!("case {i} guided wrong (follow {follow})"));
            assert!(bad.stats.inference_ms.is_some());
            assert_eq!((bad.planner, bad.fallback.clone()), (Planner::Guided, None));
            followed_wrong += usize::from(follow && bad.plan().is_some());
        }
        if let Some(plan) = lattice.plan() {
            feasible += 1;
            let good = plan.theta_at_vertices(&dev);
            let result = guided(&checker, &prepared, &good, false).solve(&dev, &search(i as u64));
            assert_valid(&map, &dev, &result.outcome, &format!("case {i} guided good"));
            solved_good += usize::from(result.plan().is_some());
            let followed = guided(&checker, &prepared, &good, true).solve(&dev, &search(i as u64));
            assert_valid(&map, &dev, &followed.outcome, &format!("case {i} guided good, followed"));
            followed_good += usize::from(followed.plan().is_some());
        }
    }
    assert!(feasible > 0 && solved_good as f64 >= 0.95 * feasible as f64, "{solved_good} of {feasible}");
    assert!(followed_good as f64 >= 0.95 * feasible as f64, "followed: {followed_good} of {feasible}");
    assert!(followed_wrong as f64 >= 0.95 * feasible as f64, "followed wrong: {followed_wrong} of {feasible}");
}

/// Following the prediction on the prepared map: where the prediction is a certified plan
/// (the sweep's own), it is taken as it is — no step beyond it tried; where it points the
/// wrong way, the lattice search around it still plans.
#[test]
fn following_a_certified_prediction_takes_it_as_it_is() {
    use tandem_core::planner::guided::Guidance;
    use tandem_core::planner::{Sweep, SweepOptions, Timing};
    use tandem_core::prepared::PreparedMap;
    let map = tandem_core::map::generate::default_map();
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
    let prepared = PreparedMap::new(&checker, Default::default());
    let mut sweep = Sweep::new(&checker, &prepared, SweepOptions::default()).unwrap();
    let cases = sample_cases(&map, &checker, 40, 23, &SamplingOptions::default()).unwrap();
    let (mut certified, mut as_is) = (0, 0);
    for (i, case) in cases.iter().enumerate() {
        let dev = case.deviation().unwrap();
        let own = sweep.solve(&dev, &search(0));
        let Some(plan) = own.plan() else { continue };
        if own.stats.band_checks.is_some() {
            continue; // planned by exact checks: not on the masks' terms
        }
        certified += 1;
        let guidance = Guidance::new(&dev, plan.theta_at_vertices(&dev)).unwrap();
        let followed = sweep.follow(&dev, &guidance, 0, &search(0), Timing::from_now()).expect("certified plan");
        assert_valid(&map, &dev, &followed.outcome, &format!("case {i} followed"));
        let again = sweep.follow(&dev, &guidance, 0, &search(7), Timing::from_now()).expect("certified plan");
        assert_eq!(followed.outcome, again.outcome, "case {i}: following is deterministic");
        as_is += usize::from(followed.stats.iterations == followed.stats.tree_size);
        let wrong = Guidance::new(&dev, vec![dev.theta0() + 2.0; dev.path().points().len()]).unwrap();
        if let Some(detour) = sweep.follow(&dev, &wrong, 20_000, &search(0), Timing::from_now()) {
            assert_valid(&map, &dev, &detour.outcome, &format!("case {i} followed wrong"));
        }
    }
    assert!(certified > 10, "{certified}");
    // The sweep's plan bends between path vertices, the guidance interpolates linearly:
    // most, not all, are taken without a detour.
    assert!(as_is as f64 >= 0.8 * certified as f64, "{as_is} of {certified} taken as they are");
}

/// A plan taken at whatever vertices it is asked about, by a predictor that wants them
/// `spacing` apart: a label sequence at a finer step.
struct PlanAt {
    plan: tandem_core::plan::Plan,
    spacing: Option<f64>,
    /// The arc lengths of the vertices it was last asked about.
    asked: std::sync::Mutex<Vec<f64>>,
}

impl Predictor for PlanAt {
    fn predict(&self, deviation: &Deviation) -> Result<Vec<f64>, String> {
        *self.asked.lock().map_err(|e| e.to_string())? = deviation.path().vertex_s().to_vec();
        Ok(self.plan.theta_at_vertices(deviation))
    }

    fn vertex_spacing(&self) -> Option<f64> {
        self.spacing
    }
}

/// A predictor with a vertex spacing is asked about the densified path, whose sequence the
/// guided planner tries first: the sweep's plans taken every 0.5 m pass as they are at least
/// as often as taken at the path's vertices, and what it returns is valid.
#[test]
fn a_finer_vertex_spacing_is_what_the_guided_planner_asks_about() {
    use tandem_core::planner::{Guided, GuidedOptions, Sweep, SweepOptions};
    use tandem_core::prepared::PreparedMap;
    let map = tandem_core::map::generate::default_map();
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
    let prepared = PreparedMap::new(&checker, Default::default());
    let mut sweep = Sweep::new(&checker, &prepared, SweepOptions::default()).unwrap();
    let cases = sample_cases(&map, &checker, 60, 29, &SamplingOptions::default()).unwrap();
    let sequence_only = GuidedOptions { follow: false, project: false, ..GuidedOptions::default() };
    let (mut at_vertices, mut finer, mut planned) = (0, 0, 0);
    for (i, case) in cases.iter().enumerate() {
        let dev = case.deviation().unwrap();
        let Some(plan) = sweep.solve(&dev, &search(0)).plan().cloned() else { continue };
        planned += 1;
        for spacing in [None, Some(0.5)] {
            let predictor = PlanAt { plan: plan.clone(), spacing, asked: Default::default() };
            let result = Guided::new(&checker, Some(&predictor), sequence_only)
                .solve(&dev, &Search { max_iterations: 0, ..search(0) });
            let asked = predictor.asked.lock().unwrap().clone();
            let want = spacing.map_or(dev.clone(), |m| dev.densified(m));
            assert_eq!(asked, want.path().vertex_s(), "case {i}: asked about the path at {spacing:?}");
            if result.plan().is_none() {
                continue;
            }
            assert_valid(&map, &dev, &result.outcome, &format!("case {i}, spacing {spacing:?}"));
            if spacing.is_some() { finer += 1 } else { at_vertices += 1 }
        }
    }
    assert!(planned > 20, "{planned}");
    assert!(finer >= at_vertices && finer > 0, "valid at 0.5 m: {finer}, at the vertices: {at_vertices}");
}

#[test]
fn guidance_must_fit_the_path() {
    use tandem_core::planner::guided::{Guidance, GuidanceError};
    let dev = Deviation::from_pairs(0.0, &[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]).unwrap();
    assert_eq!(Guidance::new(&dev, vec![0.0; 2]).unwrap_err(), GuidanceError::Length { got: 2, want: 3 });
    assert_eq!(Guidance::new(&dev, vec![0.0, f64::NAN, 0.0]).unwrap_err(), GuidanceError::NotFinite);
    let g = Guidance::new(&dev, vec![0.0, 1.0, 3.0]).unwrap();
    assert_eq!((g.at(0.5), g.at(1.5), g.at(9.0)), (0.5, 2.0, 3.0));
}

/// The paper's method end to end: the shipped GuidanceNet predicts, the guided RRT plans;
/// every plan valid under the reference checker, on a generated floor plan and on every
/// shared map, and the guided planner solves what the lattice finds feasible.
#[test]
fn guided_plans_with_the_shipped_guidancenet_are_valid() {
    use tandem::guidance::{NetPredictor, default_model};
    let model = default_model().unwrap();
    let mut maps = vec![("generated:seed=1".to_string(), tandem_core::map::generate::default_map())];
    for path in tandem_tests::shared_maps().unwrap_or_default() {
        maps.push((path.display().to_string(), tandem_core::map::ros::load(&path).unwrap()));
    }
    for (name, map) in &maps {
        let checker = CollisionChecker::new(map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
        let prepared = tandem_core::prepared::PreparedMap::new(&checker, Default::default());
        let predictor = NetPredictor { model: &model, map, prepared: Some(&prepared) };
        let cases = sample_cases(map, &checker, 12, 5, &SamplingOptions::default()).unwrap();
        let (mut feasible, mut solved) = (0, 0);
        for (i, case) in cases.iter().enumerate() {
            let dev = case.deviation().unwrap();
            let result = plan_with(&checker, &dev, Planner::Guided, i as u64, Some(&predictor));
            assert_eq!(result.fallback, None, "{name} case {i}: the model predicts");
            assert!(result.stats.inference_ms.is_some_and(|t| t > 0.0 && t <= result.stats.time_ms));
            assert_valid(map, &dev, &result.outcome, &format!("{name} case {i} guided"));
            // Following the prediction on the prepared map first.
            let config = PlannerConfig::default_for(Planner::Guided);
            let followed = AnyPlanner::with_prepared(&checker, &config, Some(&predictor), Some(&prepared))
                .unwrap()
                .solve(&dev, &search(i as u64));
            assert_eq!(followed.fallback, None, "{name} case {i}: the model predicts");
            assert_valid(map, &dev, &followed.outcome, &format!("{name} case {i} guided, followed"));
            assert!(followed.plan().is_some() || result.plan().is_none(), "{name} case {i}: following lost a plan");
            if plan(&checker, &dev, Planner::Lattice, 0).plan().is_some() {
                feasible += 1;
                solved += usize::from(result.plan().is_some());
            }
        }
        assert!(solved as f64 >= 0.9 * feasible as f64, "{name}: guided solved {solved} of {feasible} feasible");
    }
}

/// The shipped GuidanceNet's prediction projected onto the prepared map: the sequence alone
/// (no search iteration) is a valid plan at least as often as the raw one — on the built-in
/// floor plan clearly more often — and every such plan passes the reference checker.
#[test]
fn projecting_the_prediction_makes_the_sequence_alone_valid_more_often() {
    use tandem::guidance::{NetPredictor, default_model};
    use tandem_core::planner::projection::Projected;
    use tandem_core::planner::{EXACT_MARGIN, Guided, GuidedOptions};
    let model = default_model().unwrap();
    let map = tandem_core::map::generate::default_map();
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
    let exact = checker.with_safety_margin(EXACT_MARGIN).unwrap();
    let prepared = tandem_core::prepared::PreparedMap::new(&checker, Default::default());
    let net = NetPredictor { model: &model, map: &map, prepared: Some(&prepared) };
    let projected = Projected { predictor: &net, prepared: &prepared };
    let alone = GuidedOptions { follow: false, ..GuidedOptions::default() };
    let cases = sample_cases(&map, &checker, 60, 11, &SamplingOptions::default()).unwrap();
    let (mut raw_valid, mut projected_valid) = (0, 0);
    for (i, case) in cases.iter().enumerate() {
        let dev = case.deviation().unwrap();
        let valid = |p: &dyn Predictor, what: &str| {
            let result = Guided::new(&exact, Some(p), alone).solve(&dev, &Search { max_iterations: 0, ..search(0) });
            assert_valid(&map, &dev, &result.outcome, &format!("case {i}, {what} sequence"));
            usize::from(result.plan().is_some())
        };
        raw_valid += valid(&net, "raw");
        projected_valid += valid(&projected, "projected");
    }
    assert!(projected_valid > raw_valid, "projected {projected_valid}, raw {raw_valid} of {}", cases.len());
}

/// Without a model the guided planner still answers, by plain RRT, and says so.
#[test]
fn guided_without_a_model_falls_back_to_plain_rrt_and_says_so() {
    let map = tandem_core::map::generate::default_map();
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
    let case = &sample_cases(&map, &checker, 1, 3, &SamplingOptions::default()).unwrap()[0];
    let dev = case.deviation().unwrap();
    let result = plan(&checker, &dev, Planner::Guided, 0);
    assert_eq!(result.fallback, Some(tandem_core::planner::FallbackReason::NoModel));
    assert_eq!(result.status(), tandem_core::PlanStatus::Fallback);
    assert_valid(&map, &dev, &result.outcome, "fallback");
}
