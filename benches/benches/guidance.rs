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
use tandem::guidance::{NetPredictor, default_model, local_image};
use tandem_core::Planner;
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::planner::{Guided, GuidedOptions, Lattice, LatticeOptions, Rrt, RrtOptions, Search};
use tandem_core::system::SystemParams;

fn benches(c: &mut Criterion) {
    let map = tandem_benches::bench_map("../shared/maps/intel_lab/intel.yaml");
    let checker =
        CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).expect("valid checker");
    let model = default_model().expect("the shipped model loads");
    let predictor = NetPredictor { model: &model, map: &map };
    let lattice = Lattice::new(&checker, LatticeOptions::default());
    let options = SamplingOptions { lengths: vec![6], ..SamplingOptions::default() };
    let deviations: Vec<_> = sample_cases(&map, &checker, 60, 3, &options)
        .expect("cases")
        .iter()
        .filter_map(|c| c.deviation())
        .filter(|d| lattice.solve(d).plan().is_some())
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
    let mut rrt = Rrt::new(&checker, RrtOptions::default());
    let mut guided = Guided::new(&checker, Some(&predictor), GuidedOptions::default());
    for planner in [Planner::Rrt, Planner::Guided] {
        let mut k = 0u64;
        group.bench_function(planner.name(), |b| {
            b.iter(|| {
                k += 1;
                let search = Search::within(Duration::from_millis(100)).with_seed(k);
                let deviation = &deviations[k as usize % deviations.len()];
                black_box(match planner {
                    Planner::Guided => guided.solve(deviation, &search),
                    _ => rrt.solve(deviation, &search),
                })
            })
        });
    }
    group.finish();
}

criterion_group!(guidance, benches);
criterion_main!(guidance);
