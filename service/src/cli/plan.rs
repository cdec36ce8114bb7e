//! `tandem plan`: one deviation from the command line, or every case of a cases file.

use super::{FootprintArgs, build_checker, load_map, progress_bar, write_json};
use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use tandem::guidance::{NetPredictor, load_model};
use tandem_core::PlanStatus;
use tandem_core::Planner;
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::deviation::Deviation;
use tandem_core::map::Map;
use tandem_core::planner::{
    AnyPlanner, DEFAULT_MAX_ITERATIONS, GuidedOptions, Objective, PlannerConfig, Predictor, RrtOptions, Search,
    SweepOptions,
};
use tandem_core::prepared::{PrepareOptions, PreparedMap};
use tandem_core::record::{CasesFile, MapRef, PlanRecord, PlansFile};
use tandem_core::stats::{quantile, sorted_finite};
use tandem_core::system::SystemParams;
use tandem_models::GuidanceModel;

#[derive(Debug, clap::Args)]
pub struct PlanArgs {
    /// ROS map YAML; the built-in floor plan when absent (a cases file's `map` otherwise).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Start configuration X,Y,THETA (the human's pivot and θ0).
    #[arg(long, value_parser = parse_start, allow_hyphen_values = true)]
    start: Option<[f64; 3]>,
    /// The human's deviated path after the start: X,Y X,Y ...
    #[arg(long, num_args = 1.., value_parser = parse_point, allow_hyphen_values = true)]
    path: Vec<[f64; 2]>,
    /// Plan every case of this file (`{"cases": [{"theta0", "human_path"}, ...]}`).
    #[arg(long, conflicts_with_all = ["start", "path"])]
    cases: Option<PathBuf>,
    /// Output file; stdout when absent.
    #[arg(long)]
    out: Option<PathBuf>,
    /// rrt, guided, lattice or sweep.
    #[arg(long, default_value_t = Planner::Rrt)]
    planner: Planner,
    /// GuidanceNet model directory for `--planner guided` (default: the shipped model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// What the sweep's plan is best at: clearance (the safest, then little rotation),
    /// rotation (the least total rotation, keeping the margin where a plan can) or centre
    /// (the safest plan's plane, as far in angle from its blocked orientations as it can);
    /// sweep only.
    #[arg(long)]
    objective: Option<Objective>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Time budget per deviation (ms); the lattice ignores it.
    #[arg(long, default_value_t = 100.0)]
    budget_ms: f64,
    /// Plain RRT's (and the guided RRT's) largest advance in s per extension (m).
    #[arg(long, default_value_t = RrtOptions::default().step)]
    rrt_step: f64,
    /// Iteration budget per deviation.
    #[arg(long, default_value_t = DEFAULT_MAX_ITERATIONS)]
    max_iterations: u64,
    /// Parallel planners for a cases file (timings are cleanest with 1).
    #[arg(long)]
    jobs: Option<usize>,
    #[command(flatten)]
    footprint: FootprintArgs,
}

fn parse_numbers<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != N {
        return Err(format!("expected {N} comma-separated numbers, got `{s}`"));
    }
    let mut out = [0.0; N];
    for (slot, p) in out.iter_mut().zip(parts) {
        // NaN and infinities parse here on purpose: the planner answers them with bad_request.
        *slot = p.trim().parse().map_err(|_| format!("`{p}` is not a number"))?;
    }
    Ok(out)
}

fn parse_start(s: &str) -> Result<[f64; 3], String> {
    parse_numbers::<3>(s)
}
fn parse_point(s: &str) -> Result<[f64; 2], String> {
    parse_numbers::<2>(s)
}

/// What every deviation of one command gets: the planner, its time and iteration budget, and
/// the first seed.
#[derive(Debug, Clone, Copy)]
struct Job {
    config: PlannerConfig,
    budget: Duration,
    max_iterations: u64,
    seed: u64,
}

impl Job {
    /// The search for one deviation, starting now, with `seed`.
    fn search(&self, seed: u64) -> Search {
        Search { max_iterations: self.max_iterations, ..Search::within(self.budget) }.with_seed(seed)
    }
}

pub fn run(args: PlanArgs) -> Result<ExitCode> {
    if args.objective.is_some() && args.planner != Planner::Sweep {
        bail!("--objective chooses among the sweep's plans: use it with --planner sweep");
    }
    let job = Job {
        config: match PlannerConfig::default_for(args.planner) {
            PlannerConfig::Rrt(o) => PlannerConfig::Rrt(RrtOptions { step: args.rrt_step, ..o }),
            PlannerConfig::Guided(o) => {
                PlannerConfig::Guided(GuidedOptions { rrt: RrtOptions { step: args.rrt_step, ..o.rrt }, ..o })
            }
            PlannerConfig::Sweep(o) => {
                PlannerConfig::Sweep(SweepOptions { objective: args.objective.unwrap_or_default(), ..o })
            }
            other => other,
        },
        budget: Duration::try_from_secs_f64(args.budget_ms / 1e3)
            .context("--budget-ms must be a non-negative number")?,
        max_iterations: args.max_iterations,
        seed: args.seed,
    };
    let model = guidance_model(args.planner, args.model.as_deref())?;
    match &args.cases {
        Some(path) => plan_cases(&args, path.clone(), job, model.as_ref()),
        None => plan_one(&args, job, model.as_ref()),
    }
}

/// The model the guided planner needs (`None` for the other planners); a missing or
/// corrupt model directory is an error, never a silent fallback.
pub(super) fn guidance_model(planner: Planner, dir: Option<&std::path::Path>) -> Result<Option<GuidanceModel>> {
    if planner != Planner::Guided {
        return Ok(None);
    }
    let label = dir.map_or_else(|| "the shipped model".to_string(), |d| d.display().to_string());
    load_model(dir).map(Some).with_context(|| format!("cannot load GuidanceNet from {label}"))
}

fn predictor<'a>(
    model: Option<&'a GuidanceModel>,
    map: &'a Map,
    prepared: Option<&'a PreparedMap>,
) -> Option<NetPredictor<'a>> {
    model.map(|model| NetPredictor { model, map, prepared })
}

fn plan_one(args: &PlanArgs, job: Job, model: Option<&GuidanceModel>) -> Result<ExitCode> {
    let map_ref = MapRef::from_option(args.map.as_deref());
    let map = load_map(&map_ref)?;
    let system = args.footprint.system()?.unwrap_or_default();
    let checker = build_checker(&map, &system, args.footprint.margin)?;
    let (theta0, human_path) = match (args.start, args.path.is_empty()) {
        (Some([x, y, theta]), false) => {
            let mut points = vec![[x, y]];
            points.extend(args.path.iter().copied().skip_while(|p| *p == [x, y]));
            (theta, points)
        }
        (None, true) => {
            // No deviation given: draw one on the map, so the command runs on defaults alone.
            let case = sample_cases(&map, &checker, 1, job.seed, &SamplingOptions::default())
                .context("cannot sample a deviation on this map")?
                .into_iter()
                .next()
                .context("cannot sample a deviation on this map")?;
            eprintln!("no --start/--path given: planning a sampled {} m deviation (seed {})", case.length, job.seed);
            (case.theta0, case.human_path)
        }
        _ => bail!("give both --start X,Y,THETA and --path X,Y ..., or neither"),
    };
    let prepared = prepare(&checker, &job, model, false);
    let predictor = predictor(model, &map, prepared.as_ref());
    let mut planner = AnyPlanner::with_prepared(
        &checker,
        &job.config,
        predictor.as_ref().map(|p| p as &dyn Predictor),
        prepared.as_ref(),
    )?;
    let record = plan_record(&mut planner, &job, &map_ref, &system, theta0, human_path, job.seed);
    write_json(&record, args.out.as_deref())?;
    Ok(ExitCode::SUCCESS)
}

/// The prepared map that the sweep and the map-prepared GuidanceNet read, `None` for the
/// other planners and models. For a cases file it is prepared whole before the first case,
/// so that no plan's time holds the preparation; a single plan prepares only the tiles it
/// touches.
fn prepare(
    checker: &tandem_core::collision::CollisionChecker,
    job: &Job,
    model: Option<&GuidanceModel>,
    whole: bool,
) -> Option<PreparedMap> {
    let net_reads_it = model.is_some_and(|m| !m.config().has_cnn());
    if !matches!(job.config, PlannerConfig::Sweep(_)) && !net_reads_it {
        return None;
    }
    let started = std::time::Instant::now();
    let prepared = PreparedMap::new(checker, PrepareOptions::default());
    if whole {
        prepared.prepare_all();
        let stats = prepared.stats();
        eprintln!(
            "map prepared in {:.0} ms: {} tiles, {:.1} MB",
            started.elapsed().as_secs_f64() * 1e3,
            stats.tiles_built,
            stats.bytes as f64 / 1e6
        );
    }
    Some(prepared)
}

/// Validates one deviation (once) and plans it, or records why it is a bad request.
fn plan_record(
    planner: &mut AnyPlanner<'_>,
    job: &Job,
    map_ref: &MapRef,
    system: &SystemParams,
    theta0: f64,
    human_path: Vec<[f64; 2]>,
    seed: u64,
) -> PlanRecord {
    match Deviation::from_pairs(theta0, &human_path) {
        Ok(dev) => PlanRecord::from_result(map_ref, system, &dev, &planner.solve(&dev, &job.search(seed))),
        Err(e) => PlanRecord::bad_request(map_ref, system, theta0, human_path, job.config.planner(), e.to_string()),
    }
}

fn plan_cases(args: &PlanArgs, path: PathBuf, job: Job, model: Option<&GuidanceModel>) -> Result<ExitCode> {
    let file = CasesFile::read(&path)?;
    let map_ref = file.map_ref(args.map.as_deref())?;
    let map = load_map(&map_ref)?;
    let system = file.system_for(args.footprint.system()?)?;
    let checker = build_checker(&map, &system, args.footprint.margin)?;
    // One preparation for every worker, built whole before the first case.
    let prepared = prepare(&checker, &job, model, true);
    let predictor = predictor(model, &map, prepared.as_ref());
    let predictor = predictor.as_ref().map(|p| p as &dyn Predictor);
    AnyPlanner::with_prepared(&checker, &job.config, predictor, prepared.as_ref())?;
    let jobs = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs.max(1)).build()?;
    let specs = file.specs();
    let bar = progress_bar(specs.len() as u64, "planning");
    let records: Vec<PlanRecord> = pool.install(|| {
        specs
            .into_par_iter()
            .enumerate()
            .map_init(
                || {
                    AnyPlanner::with_prepared(&checker, &job.config, predictor, prepared.as_ref())
                        .unwrap_or_else(|_| AnyPlanner::new(&checker, &job.config, predictor))
                },
                |planner, (i, spec)| {
                    let seed = job.seed.wrapping_add(i as u64);
                    let mut record = match spec {
                        Ok(c) => plan_record(planner, &job, &map_ref, &system, c.theta0, c.human_path, seed),
                        Err(e) => {
                            PlanRecord::bad_request(&map_ref, &system, f64::NAN, Vec::new(), job.config.planner(), e)
                        }
                    };
                    record.case = Some(i);
                    record.seed = Some(seed);
                    bar.inc(1);
                    record
                },
            )
            .collect()
    });
    bar.finish_and_clear();
    print_summary(&records);
    write_json(&PlansFile::Cases { cases: records }, args.out.as_deref())?;
    Ok(ExitCode::SUCCESS)
}

/// Statuses, and the time to plan per deviation length, on stderr.
fn print_summary(records: &[PlanRecord]) {
    let mut statuses: BTreeMap<PlanStatus, usize> = BTreeMap::new();
    let mut times: BTreeMap<i64, Vec<f64>> = BTreeMap::new();
    for r in records {
        *statuses.entry(r.status).or_default() += 1;
        if r.status.is_usable() {
            let length: f64 = r.human_path.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
            times.entry(length.round() as i64).or_default().push(r.stats.time_ms);
        }
    }
    let counts: Vec<String> = statuses.iter().map(|(s, n)| format!("{s} {n}")).collect();
    eprintln!("{} deviations: {}", records.len(), counts.join(", "));
    for (length, t) in times {
        let t = sorted_finite(t);
        let q = |p: f64| quantile(&t, p).unwrap_or(f64::NAN);
        eprintln!("  l = {length} m: {} plans, time median {:.2} ms, p95 {:.2} ms", t.len(), q(0.5), q(0.95));
    }
}
