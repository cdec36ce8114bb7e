//! Hot paths of the planning core on a real map: one free-configuration check, one motion
//! check, one plain-RRT solve per deviation length, and the sweep planner (its preparation,
//! and its solves on 6 m deviations, feasible and infeasible alike, beside plain RRT).
//!
//! `cargo bench -p tandem-benches --bench core` (uses `../shared/maps/willow_garage/
//! willow-full-0.05.yaml`, or `TANDEM_BENCH_MAP`; the built-in floor plan when neither exists);
//! `-- sweep` runs the sweep groups alone and prints per-query p50/p99 on stderr.

#![allow(clippy::expect_used)] // a benchmark without its setup has nothing to measure

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use std::time::Instant;
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker, MotionChecker, State};
use tandem_core::planner::{Lattice, LatticeOptions, Rrt, RrtOptions, Search, Sweep, SweepOptions};
use tandem_core::prepared::{PrepareOptions, PreparedMap};
use tandem_core::stats::Tail;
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

/// The sweep: preparing the map, then solving 6 m deviations (feasible and infeasible alike)
/// beside plain RRT on the feasible ones.
fn sweep_benches(c: &mut Criterion) {
    let map = tandem_benches::bench_map("../shared/maps/willow_garage/willow-full-0.05.yaml");
    let checker =
        CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).expect("valid checker");
    let mut group = c.benchmark_group("sweep_prepare");
    group.sample_size(10).measurement_time(Duration::from_secs(10));
    group.bench_function("prepare_all", |b| {
        b.iter(|| {
            let prepared = PreparedMap::new(&checker, PrepareOptions::default());
            prepared.prepare_all();
            black_box(prepared.stats())
        })
    });
    group.finish();

    // Preparation of every shared map (once each): wall time and memory.
    let shared = format!("{}/../../shared/maps", env!("CARGO_MANIFEST_DIR"));
    let mut yamls: Vec<_> = std::fs::read_dir(&shared)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|b| std::fs::read_dir(b.path()).ok())
        .flat_map(|files| files.flatten().map(|f| f.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    yamls.sort();
    for path in yamls {
        let Ok(m) = tandem_core::map::ros::load(&path) else { continue };
        let Ok(ch) = CollisionChecker::new(&m, &SystemParams::default(), &CheckerOptions::default()) else { continue };
        let t = Instant::now();
        let p = PreparedMap::new(&ch, PrepareOptions::default());
        p.prepare_all();
        let s = p.stats();
        eprintln!(
            "prepare {} ({} x {} cells): {:.0} ms wall (base {:.0} ms, tiles {:.0} ms on 2 threads, {} tiles), {:.1} MB",
            path.display(),
            m.width(),
            m.height(),
            t.elapsed().as_secs_f64() * 1e3,
            s.base_ms,
            s.tiles_ms,
            s.tiles_total,
            s.bytes as f64 / 1e6
        );
    }

    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    prepared.prepare_all();
    eprintln!("sweep preparation: {:?}", prepared.stats());
    let options = SamplingOptions { lengths: vec![6], ..Default::default() };
    let cases = sample_cases(&map, &checker, 200, 11, &options).expect("cases");
    let deviations: Vec<_> = cases.iter().filter_map(|c| c.deviation()).collect();
    let lattice = Lattice::new(&checker, LatticeOptions::default());
    let feasible: Vec<_> = deviations.iter().filter(|d| lattice.solve(d).plan().is_some()).cloned().collect();
    let mut sweep = Sweep::new(&checker, &prepared, SweepOptions::default()).expect("matching preparation");
    let mut rrt = Rrt::new(&checker, RrtOptions::default());

    // Per-query tails (criterion reports means of batches).
    let search = || Search::within(Duration::from_millis(100));
    let tail = |name: &str,
                set: &[tandem_core::deviation::Deviation],
                solve: &mut dyn FnMut(&tandem_core::deviation::Deviation) -> bool| {
        let mut times = Vec::new();
        let mut ok = 0;
        for _ in 0..5 {
            for d in set {
                let t = Instant::now();
                ok += usize::from(solve(d));
                times.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
        if let Some(t) = Tail::of(&times) {
            eprintln!(
                "{name}: {} queries ({} with a plan): p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
                times.len(),
                ok,
                t.p50,
                t.p99,
                t.max
            );
        }
    };
    tail("sweep all l=6", &deviations, &mut |d| sweep.solve(d, &search()).plan().is_some());
    // The same queries split by how they were decided (timings of each class).
    let mut classes: std::collections::BTreeMap<&str, Vec<f64>> = Default::default();
    for d in &deviations {
        let before = sweep.counters();
        let t = Instant::now();
        let r = sweep.solve(d, &search());
        let us = t.elapsed().as_secs_f64() * 1e6;
        let class = match (&r.outcome, r.stats.band_checks) {
            (tandem_core::planner::PlanOutcome::Found(_), None) if sweep.counters().certified > before.certified => {
                "plan certified by the cell masks"
            }
            (tandem_core::planner::PlanOutcome::Found(_), None) => "plan certified by the query-time refinement",
            (tandem_core::planner::PlanOutcome::Found(_), Some(_)) => "band plan",
            (tandem_core::planner::PlanOutcome::NoPassage { .. }, _) => "proven no passage",
            _ => "other (undecided)",
        };
        classes.entry(class).or_default().push(us);
    }
    for (class, times) in &classes {
        if let Some(t) = Tail::of(times) {
            eprintln!("  {class}: {} queries, p50 {:.1} µs, p99 {:.1} µs", times.len(), t.p50, t.p99);
        }
    }
    tail("sweep feasible l=6", &feasible, &mut |d| sweep.solve(d, &search()).plan().is_some());
    let mut seed = 0u64;
    tail("plain rrt feasible l=6", &feasible, &mut |d| {
        seed += 1;
        rrt.solve(d, &search().with_seed(seed)).plan().is_some()
    });
    eprintln!("sweep counters: {:?}", sweep.counters());

    let mut group = c.benchmark_group("sweep");
    for (name, set) in [("all_l=6", &deviations), ("feasible_l=6", &feasible)] {
        let mut k = 0usize;
        group.bench_with_input(BenchmarkId::new("sweep", name), set, |b, set| {
            b.iter(|| {
                k += 1;
                black_box(sweep.solve(&set[k % set.len()], &search()))
            })
        });
    }
    let mut k = 0u64;
    group.bench_with_input(BenchmarkId::new("plain_rrt", "feasible_l=6"), &feasible, |b, set| {
        b.iter(|| {
            k += 1;
            black_box(rrt.solve(&set[k as usize % set.len()], &search().with_seed(k)))
        })
    });
    group.finish();
}

criterion_group! {
    name = core;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = benches, sweep_benches
}
criterion_main!(core);
