//! The sweep's solves by how they are decided, for profilers: the core bench's 200 willow
//! deviations (l = 6 m) are solved once and classed (certified by the masks, certified at
//! query time, proven by the masks, the band, other), then one class is solved in a loop
//! and its per-query p50 / p99 / max printed. Timings on a noisy machine drift by a third
//! between runs; instruction counts do not, so compare builds with callgrind:
//!
//! ```sh
//! cargo build --release -p tandem-benches --no-default-features --example sweep_classes
//! CLASS=certified ITERS=0 target/release/examples/sweep_classes   # prints INDICES=...
//! INDICES=... ITERS=3 valgrind --tool=callgrind \
//!     --toggle-collect='tandem_core::planner::sweep::Sweep::solve' \
//!     target/release/examples/sweep_classes                       # Ir / (queries × 3)
//! ```
//!
//! (The full name: a pattern such as `*Sweep*solve*` also matches `Sweep::resolve`, and in a
//! build where that is not inlined, collection toggles off inside it.) Add
//! `--dump-after='tandem_core::planner::sweep::Sweep::solve'` for one profile per solve,
//! whose `totals:` line is that solve's count.
//!
//! `CLASS`: certified | refined | proof | band | other (empty: all); `INDICES`: solve these
//! deviations instead of classing (nothing outside the loop is solved then, unless
//! `OUTCOMES`); `SECS` (default 5) or `ITERS` (passes over the class) bound the loop;
//! `OUTCOMES` set: each chosen deviation's status, band checks and time first (`plans`: and
//! its plan and stats, to compare two builds' answers);
//! `PROOFS=parallel`: the query-time proofs on a second thread (`SweepOptions::parallel_proofs`;
//! callgrind's `--toggle-collect` then counts only the calling thread's share);
//! `OBJECTIVE=rotation`: the least-rotation plans (`SweepOptions::objective`).
//! `POLLUTE_KB`: write that much memory between solves (untimed), so that each starts with
//! the caches another solve leaves, as in the service and the bench (e.g. 8192);
//! `PER_INDEX` set: each chosen deviation's own p50 over the passes too;
//! `TANDEM_BENCH_MAP` picks another map, `CASES` a cases file's deviations on it (e.g. a soak's
//! slowest) instead of the bench's.

use std::time::{Duration, Instant};
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::deviation::Deviation;
use tandem_core::planner::sweep::{Objective, Sweep, SweepCounters, SweepOptions};
use tandem_core::planner::{PlanOutcome, PlanResult, Search};
use tandem_core::prepared::{PrepareOptions, PreparedMap};
use tandem_core::record::CasesFile;
use tandem_core::stats::Tail;
use tandem_core::system::SystemParams;

type Error = Box<dyn std::error::Error>;

fn main() -> Result<(), Error> {
    let env = |name: &str| std::env::var(name).ok().filter(|v| !v.is_empty());
    let map = tandem_benches::bench_map("../shared/maps/willow_garage/willow-full-0.05.yaml");
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default())?;
    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    prepared.prepare_all();
    let deviations: Vec<Deviation> = match env("CASES") {
        Some(path) => CasesFile::read(path.as_ref())?
            .specs()
            .into_iter()
            .map(|spec| {
                let spec = spec?;
                Ok(Deviation::from_pairs(spec.theta0, &spec.human_path)?)
            })
            .collect::<Result<_, Error>>()?,
        None => {
            let options = SamplingOptions { lengths: vec![6], ..Default::default() };
            sample_cases(&map, &checker, 200, 11, &options)?.iter().filter_map(|c| c.deviation()).collect()
        }
    };
    let parallel_proofs = env("PROOFS").as_deref() == Some("parallel");
    let objective = env("OBJECTIVE").map(|o| o.parse::<Objective>()).transpose()?.unwrap_or_default();
    let mut sweep =
        Sweep::new(&checker, &prepared, SweepOptions { parallel_proofs, objective, ..SweepOptions::default() })?;
    // Generous, so that no solve ends on the clock under valgrind (~50× slower): the band's
    // own check budget bounds it, and instruction counts stay deterministic.
    let search = || Search::within(Duration::from_secs(10));

    let chosen: Vec<usize> = match env("INDICES") {
        Some(list) => list.split(',').map(str::parse).collect::<Result<_, _>>()?,
        None => {
            let class = env("CLASS");
            let mut chosen = Vec::new();
            for (k, d) in deviations.iter().enumerate() {
                let before = sweep.counters();
                let result = sweep.solve(d, &search());
                if class.as_deref().is_none_or(|c| c == class_of(&result, before, sweep.counters())) {
                    chosen.push(k);
                }
            }
            let list: Vec<String> = chosen.iter().map(usize::to_string).collect();
            eprintln!("{} deviations; INDICES={}", chosen.len(), list.join(","));
            chosen
        }
    };
    if env("OUTCOMES").is_some() {
        for &k in &chosen {
            let d = deviations.get(k).ok_or("an index beyond the deviations")?;
            let t = Instant::now();
            let r = sweep.solve(d, &search());
            let us = t.elapsed().as_secs_f64() * 1e6;
            eprintln!("{k}: {:?} band checks {:?}, {us:.0} µs", r.status(), r.stats.band_checks);
            if let (Some("plans"), PlanOutcome::Found(p)) = (env("OUTCOMES").as_deref(), &r.outcome) {
                eprintln!("{k}: plan {:?}, {:?}", p.waypoints, r.stats);
            }
        }
    }
    let secs: f64 = env("SECS").map(|s| s.parse()).transpose()?.unwrap_or(5.0);
    let passes: Option<usize> = env("ITERS").map(|s| s.parse()).transpose()?;
    // Written between solves, so that each starts with the caches another solve would leave.
    let mut pollute = vec![0u8; env("POLLUTE_KB").map(|s| s.parse::<usize>()).transpose()?.unwrap_or(0) * 1024];
    let started = Instant::now();
    let mut times = Vec::new();
    let mut pass = 0;
    while passes.map_or(started.elapsed().as_secs_f64() < secs, |k| pass < k) {
        pass += 1;
        for &k in &chosen {
            let d = deviations.get(k).ok_or("an index beyond the deviations")?;
            for (i, byte) in pollute.iter_mut().enumerate().step_by(64) {
                *byte = byte.wrapping_add(i as u8);
            }
            std::hint::black_box(&pollute);
            let t = Instant::now();
            std::hint::black_box(sweep.solve(d, &search()));
            times.push(t.elapsed().as_secs_f64() * 1e6);
        }
    }
    if env("PER_INDEX").is_some() {
        for (j, &k) in chosen.iter().enumerate() {
            let mine: Vec<f64> = times.iter().skip(j).step_by(chosen.len()).copied().collect();
            if let Some(t) = Tail::of(&mine) {
                eprintln!("{k}: p50 {:.1} µs", t.p50);
            }
        }
    }
    if let Some(t) = Tail::of(&times) {
        eprintln!("{} queries: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs", times.len(), t.p50, t.p99, t.max);
    }
    Ok(())
}

/// How a solve was decided, from what the sweep's counters say it did.
fn class_of(result: &PlanResult, before: SweepCounters, after: SweepCounters) -> &'static str {
    match result.outcome {
        PlanOutcome::Found(_) if after.certified > before.certified => "certified",
        PlanOutcome::Found(_) if after.refined > before.refined => "refined",
        PlanOutcome::NoPassage { .. } if after.refined_no_passage == before.refined_no_passage => "proof",
        _ if result.stats.band_checks.is_some() => "band",
        _ => "other",
    }
}
