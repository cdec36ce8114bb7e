//! The fast checker against the reference checker: never "free" where the reference says
//! "blocked", on generated floor plans and on every real map.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestRunner};
use tandem_core::collision::{CheckerOptions, CollisionChecker, MotionChecker, State};
use tandem_core::deviation::HumanPath;
use tandem_core::map::Map;
use tandem_core::prepared::{BIN_WIDTH, FINE_SPLIT, SHARP_SPLIT};
use tandem_core::system::{Configuration, SystemParams};
use tandem_tests::reference::ReferenceChecker;

/// A runner of `cases` cases with a fixed seed: the same configurations every run.
fn runner(cases: u32) -> TestRunner {
    TestRunner::new(Config { cases, failure_persistence: None, rng_seed: RngSeed::Fixed(1), ..Config::default() })
}

/// Random configurations with the human near a free cell (uniform configurations on real
/// maps would mostly fall in unknown space and test nothing).
fn fast_never_frees_a_blocked_configuration(map: &Map, cases: u32, name: &str) {
    let system = SystemParams::default();
    let fast = CollisionChecker::new(map, &system, &CheckerOptions::default()).unwrap();
    let reference = ReferenceChecker::new(map, system);
    let free = tandem_core::cases::free_cells(map);
    let res = map.resolution();
    let mut runner = runner(cases);
    let strategy = (0..free.len(), -1.0..1.0f64, -1.0..1.0f64, -std::f64::consts::PI..std::f64::consts::PI);
    let agree_free = std::cell::Cell::new(0u32);
    let reference_free = std::cell::Cell::new(0u32);
    runner
        .run(&strategy, |(i, dx, dy, theta)| {
            let c = map.cell_center(free[i].0, free[i].1);
            let (x, y) = (c.x + dx * 4.0 * res, c.y + dy * 4.0 * res);
            let fast_free = fast.is_free(&Configuration::new(nalgebra::Point2::new(x, y), theta));
            let ref_free = reference.is_free(x, y, theta);
            prop_assert!(!fast_free || ref_free, "{name}: fast calls ({x}, {y}, {theta}) free, the reference does not");
            reference_free.set(reference_free.get() + u32::from(ref_free));
            agree_free.set(agree_free.get() + u32::from(fast_free));
            Ok(())
        })
        .unwrap();
    // Conservative, but not uselessly so.
    let (agree, free) = (agree_free.get(), reference_free.get());
    assert!(agree as f64 >= 0.8 * free as f64, "{name}: fast frees {agree} of {free}");
}

#[test]
fn on_generated_floor_plans() {
    for seed in 0..3 {
        let opts = tandem_core::map::generate::FloorPlanOptions { noise: 0.5 * seed as f64, ..Default::default() };
        let map = tandem_core::map::generate::generate(seed, &opts).unwrap();
        fast_never_frees_a_blocked_configuration(&map, 3000, &format!("generated seed {seed}"));
    }
}

#[test]
fn on_every_shared_map() {
    let Some(maps) = tandem_tests::shared_maps() else { return };
    for path in maps {
        let map = tandem_core::map::ros::load(&path).unwrap();
        fast_never_frees_a_blocked_configuration(&map, 3000, &path.display().to_string());
    }
}

/// A 5 × 6 m free map with a wall across it at y ∈ [5.00, 5.05].
fn map_with_a_wall() -> Map {
    let mut map = Map::filled(100, 120, 0.05, nalgebra::Point2::origin(), tandem_core::map::CellState::Free).unwrap();
    for i in 0..100 {
        map.set_cell(i, 100, tandem_core::map::CellState::Occupied);
    }
    map
}

/// Configurations a hair away from a wall: where the narrow phase decides.
#[test]
fn at_contact_distance_from_a_wall() {
    let map = map_with_a_wall();
    let system = SystemParams::default();
    let fast = CollisionChecker::new(&map, &system, &CheckerOptions::default()).unwrap();
    let reference = ReferenceChecker::new(&map, system);
    // Human disc below the wall, robot straight below it, at gaps from −1 cm to +8 cm, with
    // the default margin and one beyond the narrow phase's 4 cm reach.
    let down = -std::f64::consts::FRAC_PI_2;
    for margin in [0.02, 0.05] {
        let fast = fast.with_safety_margin(margin).unwrap();
        for k in -10..=80 {
            let gap = k as f64 * 0.001;
            let y = 5.0 - 0.3 - gap;
            let q = Configuration::new(nalgebra::Point2::new(1.0, y), down);
            assert!(!fast.is_free(&q) || reference.is_free(1.0, y, down), "gap {gap}");
            // Free beyond the margin by the fast check, blocked at contact.
            if gap > margin + 0.0001 {
                assert!(fast.is_free(&q), "margin {margin}: gap {gap} should be free");
            }
            if gap < 0.0 {
                assert!(!reference.is_free(1.0, y, down), "gap {gap} should be blocked");
            }
        }
    }
}

/// `plan_clearance` measures the gap a plan keeps: the human walking parallel to a wall at a
/// known gap, the robot and the table turned away from it, keeps that gap (to the reference's
/// resolution); a plan through the wall has none.
#[test]
fn a_plan_keeps_the_clearance_the_reference_measures() {
    let map = map_with_a_wall();
    let system = SystemParams::default();
    let reference = ReferenceChecker::new(&map, system);
    let down = -std::f64::consts::FRAC_PI_2;
    for gap in [-0.005, 0.005, 0.012, 0.03] {
        let y = 5.0 - system.human_radius - gap;
        let path = [[1.0, y], [4.0, y]];
        let plan = [[0.0, down], [3.0, down]];
        match reference.plan_clearance(down, &path, &plan) {
            Some(c) => assert!((c - gap).abs() <= 2.0 * tandem_tests::reference::CLEARANCE_STEP, "gap {gap}: {c}"),
            None => assert!(gap < 0.0, "gap {gap}: a valid plan"),
        }
    }
}

/// The clearance the fast check certifies (what the motion check steps by) is a true lower
/// bound: moving every footprint point by less than it — a translation in any direction, or a
/// turn — stays free under the reference checker. With a 1 mm margin the narrow phase decides
/// nearly everywhere near walls.
#[test]
fn certified_clearance_is_a_lower_bound_on_the_true_one() {
    let Some(map) = tandem_tests::shared_maps()
        .and_then(|maps| maps.into_iter().next())
        .map(|path| tandem_core::map::ros::load(&path).unwrap())
        .or_else(|| tandem_core::map::generate::generate(1, &Default::default()).ok())
    else {
        panic!("no map");
    };
    let system = SystemParams::default();
    let reference = ReferenceChecker::new(&map, system);
    let free = tandem_core::cases::free_cells(&map);
    let res = map.resolution();
    for margin in [0.02, 0.001] {
        let fast = CollisionChecker::new(&map, &system, &CheckerOptions { safety_margin: margin }).unwrap();
        let mut runner = runner(8000);
        let strategy =
            (0..free.len(), -1.0..1.0f64, -1.0..1.0f64, -std::f64::consts::PI..std::f64::consts::PI, 0.0..1.0f64);
        let checked = std::cell::Cell::new(0u32);
        runner
            .run(&strategy, |(i, dx, dy, theta, phi)| {
                let c = map.cell_center(free[i].0, free[i].1);
                let (x, y) = (c.x + dx * 4.0 * res, c.y + dy * 4.0 * res);
                let Some(clearance) = fast.free_clearance(&Configuration::new(nalgebra::Point2::new(x, y), theta))
                else {
                    return Ok(());
                };
                let step = 0.999 * clearance;
                let angle = phi * std::f64::consts::TAU;
                let (tx, ty) = (x + step * angle.cos(), y + step * angle.sin());
                prop_assert!(
                    reference.is_free(tx, ty, theta),
                    "margin {margin}: ({x}, {y}, {theta}) certified {clearance}, blocked a translation away"
                );
                let turn = step / system.reach();
                for t in [theta + turn, theta - turn] {
                    prop_assert!(
                        reference.is_free(x, y, t),
                        "margin {margin}: ({x}, {y}, {theta}) certified {clearance}, blocked a turn away"
                    );
                }
                checked.set(checked.get() + 1);
                Ok(())
            })
            .unwrap();
        assert!(checked.get() > 300, "margin {margin}: only {} free configurations", checked.get());
    }
}

/// What the checks of the sweep's outer tests share: the default footprint's preparation of
/// a map, the reference checker, and the free cells near which they draw the human.
struct OuterTests<'m> {
    map: &'m Map,
    prepared: tandem_core::prepared::PreparedMap,
    reference: ReferenceChecker<'m>,
    free: Vec<(i64, i64)>,
}

impl<'m> OuterTests<'m> {
    fn new(map: &'m Map) -> Self {
        let system = SystemParams::default();
        let fast = CollisionChecker::new(map, &system, &CheckerOptions::default()).unwrap();
        let prepared = tandem_core::prepared::PreparedMap::new(&fast, Default::default());
        Self { map, prepared, reference: ReferenceChecker::new(map, system), free: tandem_core::cases::free_cells(map) }
    }

    /// The human's position within four cells of free cell `i` (offsets in [−1, 1]).
    fn near(&self, i: usize, dx: f64, dy: f64) -> nalgebra::Point2<f64> {
        let (c, res) = (self.map.cell_center(self.free[i].0, self.free[i].1), self.map.resolution());
        nalgebra::Point2::new(c.x + dx * 4.0 * res, c.y + dy * 4.0 * res)
    }
}

/// The sweep's sharpest proof test never calls a configuration blocked that the reference
/// calls free: where `orientation_slack` is negative for θ ± δ, every θ' in that range is
/// blocked under the reference (δ of the sharp test's sub-bins or the fine proof's elements).
fn sharp_proof_test_is_sound(map: &Map, cases: u32, name: &str) {
    let tests = OuterTests::new(map);
    let OuterTests { prepared, reference, free, .. } = &tests;
    let mut runner = runner(cases);
    let strategy = (
        0..free.len(),
        -1.0..1.0f64,
        -1.0..1.0f64,
        -std::f64::consts::PI..std::f64::consts::PI,
        -1.0..1.0f64,
        proptest::sample::select(vec![SHARP_SPLIT, FINE_SPLIT]),
    );
    let blocked = std::cell::Cell::new(0u32);
    runner
        .run(&strategy, |(i, dx, dy, theta, t, split)| {
            let delta = 0.5 * BIN_WIDTH / split as f64;
            let p = tests.near(i, dx, dy);
            let (x, y) = (p.x, p.y);
            if prepared.orientation_slack(p, theta, delta) < 0.0 {
                blocked.set(blocked.get() + 1);
                for theta2 in [theta - delta, theta + t * delta, theta + delta] {
                    prop_assert!(
                        !reference.is_free(x, y, theta2),
                        "{name}: sharp test blocks ({x}, {y}, {theta} ± {delta}), the reference frees θ = {theta2}"
                    );
                }
            }
            Ok(())
        })
        .unwrap();
    assert!(blocked.get() > 0, "{name}: the test never blocked anything (nothing tested)");
}

/// Runs `test(map, cases, name)` on two generated maps (4000 cases each) and on every shared
/// map (2000 each).
fn on_generated_and_shared_maps(test: fn(&Map, u32, &str)) {
    for seed in 0..2 {
        let map = tandem_core::map::generate::generate(seed, &Default::default()).unwrap();
        test(&map, 4000, &format!("generated seed {seed}"));
    }
    // At 10 cm, whose cells the preparation splits in four.
    let coarse = tandem_core::map::generate::FloorPlanOptions { resolution: 0.1, ..Default::default() };
    test(&tandem_core::map::generate::generate(2, &coarse).unwrap(), 4000, "generated seed 2 at 10 cm");
    let Some(maps) = tandem_tests::shared_maps() else { return };
    for path in maps {
        let map = tandem_core::map::ros::load(&path).unwrap();
        test(&map, 2000, &path.display().to_string());
    }
}

#[test]
fn the_sweeps_sharp_proof_test_is_sound() {
    on_generated_and_shared_maps(sharp_proof_test_is_sound);
}

/// The query-time proofs skip every bin that its cell's inner mask certifies free, on the
/// grounds that no sound outer test can block it. Checked here directly: where the `free`
/// bit of the human's cell is set for a bin, neither the lattice test, nor the sharp one (nor
/// its test of any sub-bin), nor the fine proof's of any of its elements blocks it, and the
/// bin's centre is free under the reference wherever the human's own disc is.
fn inner_bins_are_never_blocked_by_the_outer_tests(map: &Map, cases: u32, name: &str) {
    let tests = OuterTests::new(map);
    let OuterTests { prepared, reference, free, .. } = &tests;
    let mut runner = runner(cases);
    let strategy = (0..free.len(), -1.0..1.0f64, -1.0..1.0f64, 0..tandem_core::prepared::BINS);
    let (inner, near) = (std::cell::Cell::new(0u32), std::cell::Cell::new(0u32));
    runner
        .run(&strategy, |(i, dx, dy, b)| {
            let p = tests.near(i, dx, dy);
            let (cx, cy) = prepared.cell_of(p);
            let (masks, _) = prepared.masks(cx, cy);
            if masks.free[b / 64] >> (b % 64) & 1 == 0 {
                return Ok(());
            }
            inner.set(inner.get() + 1);
            let slack =
                (0..prepared.outer_discs()).map(|d| prepared.outer_disc_slack(p, b, d)).fold(f64::MAX, f64::min);
            near.set(near.get() + u32::from(slack < prepared.sharp_near()));
            prop_assert!(!prepared.certainly_blocked_at(p, b), "{name}: the lattice test blocks inner bin {b} at {p}");
            prop_assert!(
                prepared.sharp_outer_slack(p, b, 0).0 >= 0.0,
                "{name}: the sharp test blocks inner bin {b} at {p}"
            );
            for f in b * SHARP_SPLIT..(b + 1) * SHARP_SPLIT {
                let l = prepared.sub_bin_slack(p, f);
                prop_assert!(l >= 0.0, "{name}: the sharp test blocks sub-bin {f} of inner bin {b} at {p}");
            }
            for f in b * FINE_SPLIT..(b + 1) * FINE_SPLIT {
                let l = prepared.fine_element_slack(p, f);
                prop_assert!(l >= 0.0, "{name}: the fine proof's test blocks element {f} of inner bin {b} at {p}");
            }
            let centre = -std::f64::consts::PI + (b as f64 + 0.5) * BIN_WIDTH;
            let human_free = reference.is_human_free(p.x, p.y);
            prop_assert!(!human_free || reference.is_free(p.x, p.y, centre), "{name}: inner bin {b} blocked at {p}");
            Ok(())
        })
        .unwrap();
    assert!(near.get() > 0, "{name}: no inner bin near an obstacle among {} (nothing tested)", inner.get());
}

#[test]
fn inner_bins_are_never_blocked_by_the_sweeps_outer_tests() {
    on_generated_and_shared_maps(inner_bins_are_never_blocked_by_the_outer_tests);
}

/// The two-ended motion check (what the band and the lattice use once they have checked the
/// destination) passes every motion the one-ended check passes, with no more checks, and
/// every motion it passes is free under the reference (SPEC §6's sampling) — near walls, with
/// the 1 mm checker those searches use.
#[test]
fn a_motion_checked_from_both_ends_is_free() {
    let map = tandem_core::map::generate::generate(3, &Default::default()).unwrap();
    let system = SystemParams::default();
    let reference = ReferenceChecker::new(&map, system);
    let fast = CollisionChecker::new(&map, &system, &CheckerOptions { safety_margin: 0.001 }).unwrap();
    let free = tandem_core::cases::free_cells(&map);
    let res = map.resolution();
    let mut runner = runner(6000);
    let tau = std::f64::consts::TAU;
    let strategy = (0..free.len(), -1.0..1.0f64, -1.0..1.0f64, 0.0..tau, 0.0..tau, 0.005..0.3f64, -1.0..1.0f64);
    let (passed, gained) = (std::cell::Cell::new(0u32), std::cell::Cell::new(0u32));
    runner
        .run(&strategy, |(i, dx, dy, theta, heading, ds, turn)| {
            let c = map.cell_center(free[i].0, free[i].1);
            let a = nalgebra::Point2::new(c.x + dx * 4.0 * res, c.y + dy * 4.0 * res);
            let b = a + ds * nalgebra::Vector2::new(heading.cos(), heading.sin());
            let Ok(path) = HumanPath::new(vec![a, b]) else { return Ok(()) };
            let (from, to) =
                (State::new(0.0, theta), State::new(path.length(), theta + turn * system.max_turn_rate * ds));
            let mut motion = MotionChecker::new(&fast, &path);
            let (Some(ca), Some(cb)) = (motion.state_clearance(from), motion.state_clearance(to)) else {
                return Ok(());
            };
            let (mut one, mut two) = (MotionChecker::new(&fast, &path), MotionChecker::new(&fast, &path));
            let old = one.motion_free(from, ca, to).is_some();
            let new = two.motion_free_to(from, ca, to, cb);
            prop_assert!(new || !old, "({a}, {theta}) → ({b}, {}): passed one-ended only", to.theta);
            prop_assert!(two.checks <= one.checks, "more checks: {} against {}", two.checks, one.checks);
            if new {
                let waypoints = [[0.0, from.theta], [to.s, to.theta]];
                let pairs = path.to_pairs();
                let checked = reference.check_plan(theta, &pairs, &waypoints);
                prop_assert!(checked.is_ok(), "({a}, {theta}) → ({b}, {}): {checked:?}", to.theta);
                passed.set(passed.get() + 1);
                gained.set(gained.get() + u32::from(!old));
            }
            Ok(())
        })
        .unwrap();
    eprintln!("two-ended motion checks: {} passed, {} of them failed one-ended", passed.get(), gained.get());
    assert!(passed.get() > 300, "only {} motions passed", passed.get());
}
