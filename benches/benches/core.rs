//! Hot paths of the planning core on a real map: one free-configuration check, one motion
//! check, one plain-RRT solve per deviation length.
//!
//! `cargo bench -p tandem-benches --bench core` (uses `../shared/maps/willow_garage/
//! willow-full-0.05.yaml`, or `TANDEM_BENCH_MAP`; the built-in floor plan when neither exists).

#![allow(clippy::expect_used)] // a benchmark without its setup has nothing to measure

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker, MotionChecker, State};
use tandem_core::planner::{Lattice, LatticeOptions, Rrt, RrtOptions, Search};
use tandem_core::system::Configuration;
use tandem_core::system::SystemParams;

fn benches(c: &mut Criterion) {
    let map = tandem_benches::bench_map("../shared/maps/willow_garage/willow-full-0.05.yaml");
    let checker =
        CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).expect("valid checker");
    let cases = sample_cases(&map, &checker, 500, 7, &SamplingOptions::default()).expect("cases");

    // Free-configuration checks at the sampled start states, and at the same positions
    // turned by 90° (often blocked: both outcomes matter).
    let configs: Vec<_> = cases
        .iter()
        .flat_map(|case| {
            let p = nalgebra::Point2::new(case.human_path[0][0], case.human_path[0][1]);
            [Configuration::new(p, case.theta0), Configuration::new(p, case.theta0 + 1.57)]
        })
        .collect();
    let mut i = 0;
    c.bench_function("free_configuration_check", |b| {
        b.iter(|| {
            i = (i + 1) % configs.len();
            black_box(checker.is_free(&configs[i]))
        })
    });

    // A 1 m motion turning by 0.3 rad from each free start.
    let deviations: Vec<_> = cases.iter().filter_map(|c| c.deviation()).collect();
    let mut j = 0;
    c.bench_function("motion_check_1m_0.3rad", |b| {
        b.iter(|| {
            j = (j + 1) % deviations.len();
            let d = &deviations[j];
            let mut motion = MotionChecker::new(&checker, d.path());
            let from = State::new(0.0, d.theta0());
            let c0 = checker
                .free_clearance(&Configuration::new(d.path().start(), d.theta0()))
                .unwrap_or(checker.safety_margin());
            black_box(motion.motion_free(from, c0, State::new(1.0, d.theta0() + 0.3)))
        })
    });

    // Plain RRT, per deviation length, on cases the lattice finds feasible.
    let mut group = c.benchmark_group("plain_rrt");
    let lattice = Lattice::new(&checker, LatticeOptions::default());
    let mut rrt = Rrt::new(&checker, RrtOptions::default());
    for length in [2.0, 3.0, 4.0, 5.0, 6.0] {
        let feasible: Vec<_> = cases
            .iter()
            .filter(|c| c.length == length)
            .filter_map(|c| c.deviation())
            .filter(|d| lattice.solve(d).plan().is_some())
            .take(30)
            .collect();
        let mut k = 0u64;
        group.bench_with_input(BenchmarkId::from_parameter(format!("l={length}")), &feasible, |b, feasible| {
            b.iter(|| {
                k += 1;
                let search = Search::within(Duration::from_millis(100)).with_seed(k);
                black_box(rrt.solve(&feasible[k as usize % feasible.len()], &search))
            })
        });
    }
    group.finish();
}

criterion_group! {
    name = core;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = benches
}
criterion_main!(core);
