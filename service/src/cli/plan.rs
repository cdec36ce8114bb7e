//! `tandem plan`: one deviation from the command line, or every case of a cases file.

use super::{FootprintArgs, build_checker, load_map, progress_bar, write_json};
use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use tandem::cases::{SamplingOptions, sample_cases};
use tandem::collision::CollisionChecker;
use tandem::deviation::Deviation;
use tandem::guidance::{NetPredictor, load_model};
use tandem::map::Map;
use tandem::planner::{self, Budget, PlannerKind, PlanningSettings, Predictor};
use tandem_models::GuidanceModel;
use tandem::record::{CaseSpec, CasesFile, MapRef, PlanRecord, Status};
use tandem::system::SystemParams;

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
    #[arg(long, value_enum, default_value_t = PlannerKind::Rrt)]
    planner: PlannerKind,
    /// GuidanceNet model directory for `--planner guided` (default: the shipped model).
    #[arg(long)]
    model: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Time budget per deviation (ms); the lattice ignores it.
    #[arg(long, default_value_t = 100.0)]
    budget_ms: f64,
    /// Iteration budget per deviation.
    #[arg(long, default_value_t = Budget::default().max_iterations)]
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

pub fn run(args: PlanArgs) -> Result<ExitCode> {
    let budget = Budget {
        time: Duration::try_from_secs_f64(args.budget_ms / 1e3).context("--budget-ms must be a non-negative number")?,
        max_iterations: args.max_iterations,
    };
    let settings = PlanningSettings { kind: args.planner, budget, seed: args.seed, ..Default::default() };
    let model = guidance_model(args.planner, args.model.as_deref())?;
    match &args.cases {
        Some(path) => plan_cases(&args, path.clone(), settings, model.as_ref()),
        None => plan_one(&args, settings, model.as_ref()),
    }
}

/// The model the guided planner needs (`None` for the other planners); a missing or
/// corrupt model directory is an error, never a silent fallback.
pub(super) fn guidance_model(kind: PlannerKind, dir: Option<&std::path::Path>) -> Result<Option<GuidanceModel>> {
    if kind != PlannerKind::Guided {
        return Ok(None);
    }
    let label = dir.map_or_else(|| "the shipped model".to_string(), |d| d.display().to_string());
    load_model(dir).map(Some).with_context(|| format!("cannot load GuidanceNet from {label}"))
}

fn predictor<'a>(model: Option<&'a GuidanceModel>, map: &'a Map) -> Option<NetPredictor<'a>> {
    model.map(|model| NetPredictor { model, map })
}

fn plan_one(args: &PlanArgs, settings: PlanningSettings, model: Option<&GuidanceModel>) -> Result<ExitCode> {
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
            let case = sample_cases(&map, &checker, 1, settings.seed, &SamplingOptions::default())
                .context("cannot sample a deviation on this map")?
                .into_iter()
                .next()
                .context("cannot sample a deviation on this map")?;
            eprintln!("no --start/--path given: planning a sampled {} m deviation (seed {})", case.length, settings.seed);
            (case.theta0, case.human_path)
        }
        _ => bail!("give both --start X,Y,THETA and --path X,Y ..., or neither"),
    };
    let predictor = predictor(model, &map);
    let record = plan_record(&checker, predictor.as_ref().map(|p| p as &dyn Predictor), &map_ref, &system, theta0, human_path, &settings);
    write_json(&record, args.out.as_deref())?;
    Ok(ExitCode::SUCCESS)
}

fn plan_record(checker: &CollisionChecker, predictor: Option<&dyn Predictor>, map_ref: &MapRef, system: &SystemParams, theta0: f64, human_path: Vec<[f64; 2]>, settings: &PlanningSettings) -> PlanRecord {
    match Deviation::from_pairs(theta0, &human_path) {
        Ok(dev) => PlanRecord::from_result(map_ref, system, &dev, settings.kind.name(), &planner::plan_with(checker, &dev, settings, predictor)),
        Err(e) => PlanRecord::bad_request(map_ref, system, theta0, human_path, settings.kind.name(), e.to_string()),
    }
}

fn plan_cases(args: &PlanArgs, path: PathBuf, settings: PlanningSettings, model: Option<&GuidanceModel>) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
    let file: CasesFile = serde_json::from_str(&text).with_context(|| format!("{}: not a cases file (expected {{\"cases\": [...]}})", path.display()))?;
    let map_ref = MapRef::resolve(args.map.as_deref(), file.map.as_deref())?;
    let map = load_map(&map_ref)?;
    let system = match args.footprint.system()? {
        Some(s) => s,
        None => file.system.unwrap_or_default(),
    };
    let checker = build_checker(&map, &system, args.footprint.margin)?;
    let predictor = predictor(model, &map);
    let predictor = predictor.as_ref().map(|p| p as &dyn Predictor);
    let jobs = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs.max(1)).build()?;
    let bar = progress_bar(file.cases.len() as u64, "planning");
    let records: Vec<PlanRecord> = pool.install(|| {
        file.cases
            .par_iter()
            .enumerate()
            .map(|(i, raw)| {
                let case_settings = PlanningSettings { seed: settings.seed.wrapping_add(i as u64), ..settings };
                let mut record = match serde_json::from_value::<CaseSpec>(raw.clone()) {
                    Ok(c) => plan_record(&checker, predictor, &map_ref, &system, c.theta0, c.human_path, &case_settings),
                    Err(e) => PlanRecord::bad_request(&map_ref, &system, f64::NAN, Vec::new(), settings.kind.name(), format!("case {i}: {e}")),
                };
                record.case = Some(i);
                record.seed = Some(case_settings.seed);
                bar.inc(1);
                record
            })
            .collect()
    });
    bar.finish_and_clear();
    print_summary(&records);
    write_json(&serde_json::json!({ "cases": records }), args.out.as_deref())?;
    Ok(ExitCode::SUCCESS)
}

/// Statuses, and the time to plan per deviation length, on stderr.
fn print_summary(records: &[PlanRecord]) {
    let mut statuses: BTreeMap<Status, usize> = BTreeMap::new();
    let mut times: BTreeMap<i64, Vec<f64>> = BTreeMap::new();
    for r in records {
        *statuses.entry(r.status).or_default() += 1;
        if r.status.has_plan() {
            let length: f64 = r.human_path.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
            times.entry(length.round() as i64).or_default().push(r.stats.time_ms);
        }
    }
    let counts: Vec<String> = statuses.iter().map(|(s, n)| format!("{} {n}", s.name())).collect();
    eprintln!("{} deviations: {}", records.len(), counts.join(", "));
    for (length, mut t) in times {
        t.sort_by(f64::total_cmp);
        let q = |p: f64| t[((t.len() - 1) as f64 * p).round() as usize];
        eprintln!("  l = {length} m: {} plans, time median {:.2} ms, p95 {:.2} ms", t.len(), q(0.5), q(0.95));
    }
}
