//! GuidanceNet at the planner's seam, with the shipped model on a real map: rendering the
//! egocentric image, one batch-1 prediction (image included, as the guided planner pays
//! it), and guided vs plain RRT on the same feasible 6 m deviations.
//!
//! `cargo bench -p tandem-benches --bench guidance` (uses `../shared/maps/intel_lab/intel.yaml`,
//! or `TANDEM_BENCH_MAP`; the built-in floor plan when neither exists).

#![allow(clippy::expect_used)] // a benchmark without its setup has nothing to measure

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use tandem::cases::{SamplingOptions, sample_cases};
use tandem::collision::{CheckerOptions, CollisionChecker};
use tandem::guidance::{NetPredictor, default_model, local_image};
use tandem::planner::{self, Budget, PlannerKind, PlanningSettings};
use tandem::system::SystemParams;

fn benches(c: &mut Criterion) {
    let map = tandem_benches::bench_map("../shared/maps/intel_lab/intel.yaml");
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).expect("valid checker");
    let model = default_model().expect("the shipped model loads");
    let predictor = NetPredictor { model: &model, map: &map };
    let lattice = PlanningSettings { kind: PlannerKind::Lattice, ..Default::default() };
    let options = SamplingOptions { lengths: vec![6], ..SamplingOptions::default() };
    let deviations: Vec<_> = sample_cases(&map, &checker, 60, 3, &options)
        .expect("cases")
        .iter()
        .filter_map(|c| c.deviation())
        .filter(|d| planner::plan(&checker, d, &lattice).plan().is_some())
        .collect();
    assert!(!deviations.is_empty(), "no feasible 6 m deviation");
    let mut i = 0;
    c.bench_function("egocentric_image", |b| {
        b.iter(|| {
            i = (i + 1) % deviations.len();
            black_box(local_image(&map, &deviations[i], model.conventions()))
        })
    });
    c.bench_function("guidancenet_predict_l6", |b| {
        b.iter(|| {
            i = (i + 1) % deviations.len();
            black_box(predictor.predict_thetas(&deviations[i]).expect("prediction"))
        })
    });
    let mut group = c.benchmark_group("plan_l6");
    group.measurement_time(Duration::from_secs(10));
    for kind in [PlannerKind::Rrt, PlannerKind::Guided] {
        let mut k = 0u64;
        group.bench_function(kind.name(), |b| {
            b.iter(|| {
                k += 1;
                let settings = PlanningSettings { kind, seed: k, budget: Budget { time: Duration::from_millis(100), ..Budget::default() }, ..Default::default() };
                black_box(planner::plan_with(&checker, &deviations[k as usize % deviations.len()], &settings, Some(&predictor)))
            })
        });
    }
    group.finish();
}

criterion_group!(guidance, benches);
criterion_main!(guidance);
