//! GuidanceNet at the planner's seam, with the shipped model on a real map: its inputs (the
//! prepared map's step masks, or the paper's egocentric image), one batch-1 prediction
//! (inputs included, as the guided planner pays it), its projection onto the prepared map's
//! free orientations, and guided vs plain RRT on the same feasible 6 m deviations. The map's
//! preparation time and memory are printed first.
//!
//! `cargo bench -p tandem-benches --bench guidance` (uses `../shared/maps/intel_lab/intel.yaml`,
//! or `TANDEM_BENCH_MAP`; the built-in floor plan when neither exists; the model in the
//! directory `TANDEM_BENCH_MODEL` instead of the shipped one when that is set).

#![allow(clippy::expect_used)] // a benchmark without its setup has nothing to measure

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use tandem::guidance::{NetPredictor, load_model, local_image, step_masks};
use tandem_core::Planner;
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::planner::projection::project;
use tandem_core::planner::{Guided, GuidedOptions, Lattice, LatticeOptions, Predictor, Rrt, RrtOptions, Search};
use tandem_core::prepared::PreparedMap;
use tandem_core::system::SystemParams;

fn benches(c: &mut Criterion) {
    let map = tandem_benches::bench_map("../shared/maps/intel_lab/intel.yaml");
    let checker =
        CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).expect("valid checker");
    let model_dir = std::env::var_os("TANDEM_BENCH_MODEL").map(std::path::PathBuf::from);
    let model = load_model(model_dir.as_deref()).expect("the model loads");
    let started = std::time::Instant::now();
    let prepared = PreparedMap::new(&checker, Default::default());
    prepared.prepare_all();
    let stats = prepared.stats();
    eprintln!(
        "map prepared in {:.0} ms, {:.1} MB; model: `{}`",
        started.elapsed().as_secs_f64() * 1e3,
        stats.bytes as f64 / 1e6,
        model.config().arch.name()
    );
    let predictor = NetPredictor { model: &model, map: &map, prepared: Some(&prepared) };
    let lattice = Lattice::new(&checker, LatticeOptions::default());
    let options = SamplingOptions { lengths: vec![6], ..SamplingOptions::default() };
    let deviations: Vec<_> = sample_cases(&map, &checker, 60, 3, &options)
        .expect("cases")
        .iter()
        .filter_map(|c| c.deviation())
        .filter(|d| lattice.solve(d).plan().is_some())
        .collect();
    assert!(!deviations.is_empty(), "no feasible 6 m deviation");
    // What the network is asked about: each path at the model's vertex spacing, as the
    // guided planner asks (the densifying is part of a prediction's cost).
    let queries: Vec<_> = deviations.iter().map(|d| predictor.query(d)).collect();
    let mut i = 0;
    c.bench_function("step_masks", |b| {
        b.iter(|| {
            i = (i + 1) % deviations.len();
            black_box(step_masks(&prepared, queries[i].path().points()))
        })
    });
    c.bench_function("egocentric_image", |b| {
        b.iter(|| {
            i = (i + 1) % deviations.len();
            black_box(local_image(&map, &deviations[i], model.conventions()))
        })
    });
    c.bench_function("guidancenet_predict_l6", |b| {
        b.iter(|| {
            i = (i + 1) % deviations.len();
            black_box(predictor.predict_thetas(&predictor.query(&deviations[i])).expect("prediction"))
        })
    });
    let predictions: Vec<Vec<f64>> = queries.iter().map(|q| predictor.predict_thetas(q).expect("prediction")).collect();
    c.bench_function("projection_l6", |b| {
        b.iter(|| {
            i = (i + 1) % deviations.len();
            black_box(project(&prepared, &queries[i], &predictions[i]))
        })
    });
    let mut group = c.benchmark_group("plan_l6");
    group.measurement_time(Duration::from_secs(10));
    let mut rrt = Rrt::new(&checker, RrtOptions::default());
    // As `tandem serve` runs it: following the prediction on the prepared map first.
    let mut guided = Guided::with_prepared(&checker, Some(&predictor), &prepared, GuidedOptions::default())
        .expect("a preparation of this checker");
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
