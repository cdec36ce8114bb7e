//! `tandem eval`: the paper's Fig. 2 protocol — plain vs guided RRT on buildings the
//! network never saw, same budget, same machine, interleaved, several seeds each.

use super::{build_checker, load_map, progress_bar, write_json};
use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;
use tandem::dataset::{self, LabelPlanner};
use tandem::eval::{AngularError, Comparison, Run, compare};
use tandem::guidance::NetPredictor;
use tandem::plot::fig2_svg;
use tandem_core::Planner;
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::CollisionChecker;
use tandem_core::deviation::Deviation;
use tandem_core::plan::Plan;
use tandem_core::planner::guided::Guidance;
use tandem_core::planner::projection::Projected;
use tandem_core::planner::{
    DEFAULT_MAX_ITERATIONS, EXACT_MARGIN, Guided, GuidedOptions, Lattice, LatticeOptions, Predictor, Rrt, Search,
    Sweep, SweepOptions,
};
use tandem_core::prepared::{PrepareOptions, PreparedMap};
use tandem_core::record::{CaseSpec, CasesFile, MapRef, PlanRecord};
use tandem_core::system::SystemParams;
use tandem_models::GuidanceModel;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Buildings the model was trained on (default: those its model.json names); a test
    /// map among them is refused.
    #[arg(long, num_args = 1..)]
    train_maps: Vec<String>,
    /// Buildings to test on (ROS YAML or `generated:seed=N`); the built-in floor plan when absent.
    #[arg(long, num_args = 1..)]
    test_maps: Vec<String>,
    /// GuidanceNet model directory (default: the shipped model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// A second model whose guided RRT runs beside the first, drawn as "the paper's
    /// network" in Fig. 2 (e.g. one trained with `tandem train --arch paper`).
    #[arg(long)]
    paper_model: Option<PathBuf>,
    /// Deviations to use (the format of `tandem plan --cases`; one test map only) instead
    /// of sampled ones.
    #[arg(long)]
    cases: Option<PathBuf>,
    /// Sampled deviations per test map.
    #[arg(long, default_value_t = 150)]
    n: usize,
    /// Seed of the deviation sampling.
    #[arg(long, default_value_t = 1)]
    case_seed: u64,
    /// Planner seeds per deviation (each planner runs once per seed).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Time budget per run (ms), inference included.
    #[arg(long, default_value_t = 100.0)]
    budget_ms: f64,
    /// Results file.
    #[arg(long, default_value = "tandem-eval/results.json")]
    out: PathBuf,
    /// The figure (SVG, or PNG when the name ends in .png).
    #[arg(long, default_value = "tandem-eval/fig2.svg")]
    plot: PathBuf,
    /// Guided RRT: share of samples drawn near the prediction.
    #[arg(long, default_value_t = GuidedOptions::default().guided_share)]
    guided_share: f64,
    /// Guided RRT: standard deviation of θ around the prediction (rad).
    #[arg(long, default_value_t = GuidedOptions::default().sigma)]
    sigma: f64,
    /// Guided RRT: most exact motion checks that following the prediction on the prepared
    /// map may spend before the tree grows.
    #[arg(long, default_value_t = GuidedOptions::default().follow_checks)]
    follow_checks: u64,
    /// Guided RRT as in the paper: the prediction as the network gives it, no following on
    /// the prepared map, the tree alone.
    #[arg(long)]
    no_follow: bool,
    /// Guided RRT without projecting the prediction onto the prepared map (it still follows
    /// it there, unless --no-follow).
    #[arg(long)]
    no_project: bool,
    /// Parallel runs; 1 (the default) keeps timings clean.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
}

/// What one test map gave.
struct MapOutcome {
    label: String,
    cases: usize,
    feasible: usize,
    /// Of those, the deviations whose predicted sequence alone is a valid plan, as the
    /// network gives it and projected onto the prepared map, and whose sweep plan (the
    /// labels) is one when taken at the vertices alike: what a perfect network would reach.
    sequence_valid: usize,
    projected_valid: usize,
    label_valid: usize,
    undecided: usize,
    runs: Vec<Run>,
    plans: Vec<PlanRecord>,
    predictions: Vec<(Vec<f64>, Vec<f64>)>,
}

pub fn run(args: EvalArgs) -> Result<ExitCode> {
    let model = super::plan::guidance_model(Planner::Guided, args.model.as_deref())?.context("no model")?;
    let paper_model = match &args.paper_model {
        Some(dir) => Some(super::plan::guidance_model(Planner::Guided, Some(dir))?.context("no model")?),
        None => None,
    };
    let train_maps = if args.train_maps.is_empty() { card_train_maps(&model) } else { args.train_maps.clone() };
    let test_maps: Vec<MapRef> = if args.test_maps.is_empty() {
        vec![MapRef::default_generated()]
    } else {
        args.test_maps.iter().map(|m| MapRef::parse(m)).collect::<Result<_, _>>()?
    };
    for t in &test_maps {
        if train_maps.iter().any(|m| same_map(m, &t.label())) {
            bail!("test map {} is a training map of this model: test on a building it never saw", t.label());
        }
    }
    if args.cases.is_some() && test_maps.len() != 1 {
        bail!("--cases goes with exactly one test map");
    }
    let budget =
        Duration::try_from_secs_f64(args.budget_ms / 1e3).context("--budget-ms must be a non-negative number")?;
    if !((0.0..=1.0).contains(&args.guided_share) && args.sigma.is_finite() && args.sigma > 0.0) {
        bail!("--guided-share must be in [0, 1] and --sigma a positive angle");
    }
    let guided = GuidedOptions {
        guided_share: args.guided_share,
        sigma: args.sigma,
        follow: !args.no_follow,
        project: !(args.no_follow || args.no_project),
        follow_checks: args.follow_checks,
        ..GuidedOptions::default()
    };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(args.jobs.max(1)).build()?;
    let mut outcomes = Vec::new();
    for map_ref in &test_maps {
        let map = load_map(map_ref)?;
        let system = SystemParams::default();
        let checker = build_checker(&map, &system, tandem_core::collision::CheckerOptions::default().safety_margin)?;
        let cases = match &args.cases {
            Some(path) => read_cases(path)?,
            None => sample_cases(&map, &checker, args.n, args.case_seed, &SamplingOptions::default())
                .with_context(|| format!("cannot sample deviations on {}", map_ref.label()))?
                .into_iter()
                .map(|c| CaseSpec { theta0: c.theta0, human_path: c.human_path })
                .collect(),
        };
        let prepare_started = std::time::Instant::now();
        let prepared = PreparedMap::new(&checker, PrepareOptions::default());
        prepared.prepare_all();
        let predictor = NetPredictor { model: &model, map: &map, prepared: Some(&prepared) };
        let paper = paper_model.as_ref().map(|model| NetPredictor { model, map: &map, prepared: Some(&prepared) });
        eprintln!(
            "{}: map prepared (sweep, GuidanceNet) in {:.0} ms, {:.1} MB",
            map_ref.label(),
            prepare_started.elapsed().as_secs_f64() * 1e3,
            prepared.stats().bytes as f64 / 1e6
        );
        let exact = checker.with_safety_margin(EXACT_MARGIN)?;
        let contenders = Contenders {
            checker: &checker,
            exact: &exact,
            prepared: &prepared,
            predictor: &predictor,
            paper: paper.as_ref(),
            guided,
            budget,
        };
        let bar = progress_bar(cases.len() as u64, &format!("eval {}", map_ref.label()));
        let per_case: Vec<CaseOutcome> = pool.install(|| {
            cases
                .par_iter()
                .enumerate()
                .map(|(i, c)| {
                    let got = contenders.eval_case(map_ref, i, c, args.seeds);
                    bar.inc(1);
                    got
                })
                .collect()
        });
        bar.finish_and_clear();
        let mut outcome = MapOutcome {
            label: map_ref.label(),
            cases: cases.len(),
            feasible: 0,
            sequence_valid: 0,
            projected_valid: 0,
            label_valid: 0,
            undecided: 0,
            runs: Vec::new(),
            plans: Vec::new(),
            predictions: Vec::new(),
        };
        for c in per_case {
            outcome.undecided += usize::from(c.undecided);
            if let Some(p) = c.prediction {
                outcome.feasible += 1;
                outcome.sequence_valid += usize::from(c.sequence_valid);
                outcome.projected_valid += usize::from(c.projected_valid);
                outcome.label_valid += usize::from(c.label_valid);
                outcome.predictions.push(p);
            }
            outcome.runs.extend(c.runs);
            outcome.plans.extend(c.plans);
        }
        print_map(&outcome, args.budget_ms);
        outcomes.push(outcome);
    }
    // Over all maps, cases are numbered on: case k of the second map is not case k of the first.
    let mut all_runs: Vec<Run> = Vec::new();
    let mut offset = 0;
    for o in &outcomes {
        all_runs.extend(o.runs.iter().map(|r| Run { case: r.case + offset, ..r.clone() }));
        offset += o.cases;
    }
    let all = compare(&all_runs, args.budget_ms);
    let all_predictions: Vec<(Vec<f64>, Vec<f64>)> =
        outcomes.iter().flat_map(|o| o.predictions.iter().cloned()).collect();
    let results = EvalResults {
        command: super::command_line(),
        model: ModelSummary {
            dir: args
                .model
                .as_ref()
                .map_or_else(|| tandem::guidance::DEFAULT_MODEL_DIR.to_string(), |d| d.display().to_string()),
            val_error_deg: model.card().val_error_deg,
            training: &model.card().training,
        },
        train_maps: &train_maps,
        test_maps: test_maps.iter().map(MapRef::label).collect(),
        budget_ms: args.budget_ms,
        guided_options: guided,
        seeds: args.seeds,
        protocol: "per deviation: the sweep's proof marks infeasible (skipped); then for each seed plain RRT, guided RRT (and with --paper-model the paper's network's) and the sweep, order alternating; a deviation that no planner of the run nor the lattice plans is undecided and left out; time includes inference; a failure counts as the budget; angular error against the lattice's least-rotation plans",
        machine: Machine { cpus: std::thread::available_parallelism().map_or(1, |n| n.get()), jobs: args.jobs },
        angular_error: AngularError::of(&all_predictions),
        angular_error_of_theta0_throughout: AngularError::of(&theta0_baseline(&all_predictions)),
        comparisons: all.clone(),
        per_map: outcomes
            .iter()
            .map(|o| MapResults {
                map: &o.label,
                cases: o.cases,
                feasible: o.feasible,
                undecided: o.undecided,
                sequence_valid: o.sequence_valid,
                sequence_projected_valid: o.projected_valid,
                label_sequence_valid: o.label_valid,
                angular_error: AngularError::of(&o.predictions),
                angular_error_of_theta0_throughout: AngularError::of(&theta0_baseline(&o.predictions)),
                comparisons: compare(&o.runs, args.budget_ms),
            })
            .collect(),
        plans: outcomes.iter().flat_map(|o| o.plans.iter()).collect(),
    };
    write_json(&results, Some(&args.out))?;
    let maps: Vec<String> = test_maps.iter().map(|m| short_name(&m.label())).collect();
    let guided_is = match (guided.project, guided.follow) {
        (true, true) => "guided: the prediction projected on the prepared map, the lattice around it, then the tree",
        (false, true) => "guided: the predicted sequence, the prepared lattice around it, then the tree",
        (true, false) => "guided: the prediction projected on the prepared map, then the tree",
        (false, false) => "guided: the paper's RRT",
    };
    let subtitle = format!(
        "test: {} — {} deviations, {} seeds, budget {} ms; {guided_is}",
        maps.join(", "),
        outcomes.iter().map(|o| o.feasible).sum::<usize>(),
        args.seeds,
        args.budget_ms
    );
    write_plot(&fig2_svg(&all, "Time to a valid backup plan on unseen buildings", &subtitle), &args.plot)?;
    eprintln!("wrote {} and {}", args.out.display(), args.plot.display());
    Ok(ExitCode::SUCCESS)
}

/// `results.json` of `tandem eval`.
#[derive(Debug, Serialize)]
struct EvalResults<'a> {
    command: String,
    model: ModelSummary<'a>,
    train_maps: &'a [String],
    test_maps: Vec<String>,
    budget_ms: f64,
    guided_options: GuidedOptions,
    seeds: u64,
    protocol: &'static str,
    machine: Machine,
    angular_error: Option<AngularError>,
    angular_error_of_theta0_throughout: Option<AngularError>,
    comparisons: Vec<Comparison>,
    per_map: Vec<MapResults<'a>>,
    plans: Vec<&'a PlanRecord>,
}

#[derive(Debug, Serialize)]
struct ModelSummary<'a> {
    dir: String,
    val_error_deg: Option<f64>,
    training: &'a serde_json::Value,
}

#[derive(Debug, Serialize)]
struct Machine {
    cpus: usize,
    jobs: usize,
}

#[derive(Debug, Serialize)]
struct MapResults<'a> {
    map: &'a str,
    cases: usize,
    /// Deviations with a known plan: the ones compared.
    feasible: usize,
    /// Neither planned by any planner of the run nor proven infeasible: left out.
    undecided: usize,
    /// Deviations with a plan whose predicted sequence alone is valid.
    sequence_valid: usize,
    /// The same for the prediction projected onto the prepared map.
    sequence_projected_valid: usize,
    /// The same for the sweep's centred plan (the shipped model's labels, `tandem dataset
    /// --labels centre`) taken at the vertices: the ceiling of `sequence_valid`.
    label_sequence_valid: usize,
    angular_error: Option<AngularError>,
    angular_error_of_theta0_throughout: Option<AngularError>,
    comparisons: Vec<Comparison>,
}

/// The results of one deviation: `prediction` (θ̂, lattice label) is `None` when the sweep
/// proves it infeasible (then nothing runs) or when it is `undecided`: no planner of the run
/// (nor the lattice) found a plan and none is proven impossible, so that no time to a plan
/// can be compared on it.
struct CaseOutcome {
    prediction: Option<(Vec<f64>, Vec<f64>)>,
    /// The predicted sequence alone (turn-clamped) is valid: it passes the motion checks of
    /// the exact model (SPEC §6, the 1 mm checker).
    sequence_valid: bool,
    /// The same for the prediction projected onto the prepared map.
    projected_valid: bool,
    /// The same for the sweep's centred plan taken at the vertices (the labels the shipped
    /// GuidanceNet learns).
    label_valid: bool,
    undecided: bool,
    runs: Vec<Run>,
    plans: Vec<PlanRecord>,
}

/// The planners `eval` compares on one deviation, built once per test map.
struct Contenders<'a> {
    checker: &'a CollisionChecker,
    /// The same at the exact model (margin [`EXACT_MARGIN`]): what "valid" means.
    exact: &'a CollisionChecker,
    prepared: &'a PreparedMap,
    predictor: &'a NetPredictor<'a>,
    /// The paper's network beside it, when evaluated.
    paper: Option<&'a NetPredictor<'a>>,
    guided: GuidedOptions,
    budget: Duration,
}

impl<'a> Contenders<'a> {
    fn eval_case(&self, map_ref: &MapRef, case: usize, spec: &CaseSpec, seeds: u64) -> CaseOutcome {
        let empty = CaseOutcome {
            prediction: None,
            sequence_valid: false,
            projected_valid: false,
            label_valid: false,
            undecided: false,
            runs: Vec::new(),
            plans: Vec::new(),
        };
        let Ok(deviation) = Deviation::from_pairs(spec.theta0, &spec.human_path) else { return empty };
        let Ok(mut sweep) = Sweep::new(self.checker, self.prepared, SweepOptions::default()) else { return empty };
        let search = || Search { max_iterations: DEFAULT_MAX_ITERATIONS, ..Search::within(self.budget) };
        // The sweep's proof marks a deviation infeasible: then no planner can succeed.
        let first = sweep.solve(&deviation, &search());
        if first.status() == tandem_core::PlanStatus::Infeasible {
            return empty;
        }
        // The angular error is measured against the lattice's least-rotation plans.
        let lattice = Lattice::new(self.checker, LatticeOptions::default()).solve(&deviation);
        let label = lattice.plan().map(|p| p.theta_at_vertices(&deviation)).unwrap_or_default();
        // The network's sequence, at the request's vertices (where the labels are).
        let query = self.predictor.query(&deviation);
        let prediction = self
            .predictor
            .predict_thetas(&query)
            .ok()
            .and_then(|theta| Guidance::new(&query, theta).ok())
            .map(|g| deviation.path().vertex_s().iter().map(|&s| g.at(s)).collect())
            .unwrap_or_default();
        let length = deviation.path().length().round() as u32;
        let planned = first.plan().is_some() || lattice.plan().is_some();
        // The sequence alone: the tree's first try, with no search iteration allowed, as the
        // network gives it, as the guided planner projects it, and the sweep's plan taken alike.
        let sequence_only = GuidedOptions { follow: false, ..self.guided };
        let alone = |p: &dyn Predictor| {
            Guided::new(self.exact, Some(p), sequence_only)
                .solve(&deviation, &Search { max_iterations: 0, ..search() })
                .plan()
                .is_some()
        };
        let projected = Projected { predictor: self.predictor, prepared: self.prepared };
        let mut out = CaseOutcome {
            prediction: Some((prediction, label)),
            sequence_valid: alone(self.predictor),
            projected_valid: alone(&projected),
            label_valid: first.plan().is_some()
                && dataset::label(self.checker, Some(self.prepared), &deviation, LabelPlanner::Centre, 0)
                    .is_some_and(|plan| alone(&PlanSequence { plan: &plan, spacing: self.predictor.vertex_spacing() })),
            undecided: false,
            runs: Vec::new(),
            plans: Vec::new(),
        };
        let mut rrt = Rrt::new(self.checker, self.guided.rrt);
        let guided_on =
            |p: &'a NetPredictor<'a>| Guided::with_prepared(self.checker, Some(p), self.prepared, self.guided);
        let Ok(mut guided) = guided_on(self.predictor) else { return empty };
        let Ok(mut paper) = self.paper.map(guided_on).transpose() else { return empty };
        // (planner, with the paper's network)
        let mut order = vec![(Planner::Rrt, false), (Planner::Guided, false), (Planner::Sweep, false)];
        if paper.is_some() {
            order.insert(2, (Planner::Guided, true));
        }
        for seed in 0..seeds {
            // The order alternates from seed to seed and case to case.
            let forward = (case as u64 + seed).is_multiple_of(2);
            let runs: Vec<(Planner, bool)> =
                if forward { order.clone() } else { order.iter().rev().copied().collect() };
            for (planner, with_paper) in runs {
                let search = search().with_seed(seed);
                let result = match (planner, paper.as_mut()) {
                    (Planner::Guided, Some(p)) if with_paper => p.solve(&deviation, &search),
                    (Planner::Guided, _) => guided.solve(&deviation, &search),
                    (Planner::Sweep, _) => sweep.solve(&deviation, &search),
                    _ => rrt.solve(&deviation, &search),
                };
                out.runs.push(Run {
                    case,
                    length,
                    seed,
                    planner,
                    paper_network: with_paper,
                    success: result.plan().is_some() && result.fallback.is_none(),
                    time_ms: result.stats.time_ms,
                    inference_ms: result.stats.inference_ms,
                    iterations: result.stats.iterations,
                    collision_checks: result.stats.collision_checks,
                });
                if with_paper {
                    continue; // its plans are the same planner's; the file keeps the evaluated model's
                }
                let mut record = PlanRecord::from_result(map_ref, self.checker.system(), &deviation, &result);
                record.case = Some(case);
                record.seed = Some(seed);
                out.plans.push(record);
            }
        }
        if !planned && !out.runs.iter().any(|r| r.success) && out.plans.iter().all(|p| p.waypoints.is_empty()) {
            return CaseOutcome { undecided: true, ..empty };
        }
        out
    }
}

/// A plan taken at the vertices it is asked about, as a predictor whose vertex spacing is
/// `spacing`: the labels, sampled like the network's sequence.
struct PlanSequence<'p> {
    plan: &'p Plan,
    spacing: Option<f64>,
}

impl Predictor for PlanSequence<'_> {
    fn predict(&self, deviation: &Deviation) -> Result<Vec<f64>, String> {
        Ok(self.plan.theta_at_vertices(deviation))
    }

    fn vertex_spacing(&self) -> Option<f64> {
        self.spacing
    }
}

fn read_cases(path: &Path) -> Result<Vec<CaseSpec>> {
    let file = CasesFile::read(path)?;
    file.specs().into_iter().map(|c| c.map_err(|e| anyhow::anyhow!("{}: {e} (malformed)", path.display()))).collect()
}

/// The trivial prediction "no rotation" (θ0 at every vertex) beside each label: the
/// yardstick for the network's angular error.
fn theta0_baseline(predictions: &[(Vec<f64>, Vec<f64>)]) -> Vec<(Vec<f64>, Vec<f64>)> {
    predictions
        .iter()
        .map(|(_, label)| (vec![label.first().copied().unwrap_or(0.0); label.len()], label.clone()))
        .collect()
}

/// The training maps a model card records (`tandem train` writes `training.train_maps`).
fn card_train_maps(model: &GuidanceModel) -> Vec<String> {
    model.card().training.get("train_maps").and_then(|v| serde_json::from_value(v.clone()).ok()).unwrap_or_default()
}

/// Whether two map labels name the same map file (paths compared after resolving).
fn same_map(a: &str, b: &str) -> bool {
    let canon = |s: &str| std::fs::canonicalize(s).map_or_else(|_| s.to_string(), |p| p.display().to_string());
    a == b || canon(a) == canon(b)
}

fn short_name(label: &str) -> String {
    Path::new(label).file_stem().map_or_else(|| label.to_string(), |s| s.to_string_lossy().into_owned())
}

fn write_plot(svg: &str, path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    let bytes = if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
        tandem::render::rasterize(svg)?
    } else {
        svg.as_bytes().to_vec()
    };
    std::fs::write(path, bytes).with_context(|| format!("{}: cannot write", path.display()))
}

/// Per-length summary on stderr.
fn print_map(o: &MapOutcome, budget_ms: f64) {
    eprintln!(
        "{}: {} deviations, {} with a plan (compared), {} proven infeasible by the sweep, {} undecided (no planner found a plan, none proven impossible: left out)",
        o.label,
        o.cases,
        o.feasible,
        o.cases - o.feasible - o.undecided,
        o.undecided
    );
    let share = |n: usize| 100.0 * n as f64 / o.feasible.max(1) as f64;
    eprintln!(
        "  the predicted sequence alone is a valid plan for {} of {} ({:.0} %; projected onto the prepared map: {}, {:.0} %; the sweep's centred plans, the labels, taken alike: {}, {:.0} %)",
        o.sequence_valid,
        o.feasible,
        share(o.sequence_valid),
        o.projected_valid,
        share(o.projected_valid),
        o.label_valid,
        share(o.label_valid)
    );
    if let Some(e) = AngularError::of(&o.predictions) {
        let base = AngularError::of(&theta0_baseline(&o.predictions)).map_or(f64::NAN, |b| b.mean_deg);
        eprintln!(
            "  GuidanceNet angular error vs lattice plans: mean {:.1}°, median {:.1}° (θ0 throughout: mean {base:.1}°)",
            e.mean_deg, e.median_deg
        );
    }
    for c in compare(&o.runs, budget_ms) {
        print_comparison(&c);
    }
}

fn print_comparison(c: &Comparison) {
    let med = |s: &tandem::eval::PlannerStats| s.time_ms.map_or("-".into(), |q| format!("{:.2}", q.median));
    let slow = |name: &str, s: &Option<tandem::eval::Slowest>| {
        s.as_ref().map_or(String::new(), |s| {
            format!(
                ", slowest {name} ({} cases) {:.2} vs {:.2} ms = {:.2}×",
                s.cases, s.rrt_median_ms, s.guided_median_ms, s.speedup
            )
        })
    };
    let slow = slow("half", &c.slowest_half) + &slow("tenth", &c.slowest_tenth);
    eprintln!(
        "  l = {}: {} cases, median rrt {} ms ({:.0} %), guided {} ms ({:.0} %, inference {} ms), sweep {} ms ({:.0} %, {} × plain), speedup {} (search alone {}){}",
        c.length.map_or("all".into(), |l| l.to_string()),
        c.cases,
        med(&c.rrt),
        c.rrt.success_rate * 100.0,
        med(&c.guided),
        c.guided.success_rate * 100.0,
        c.guided.inference_ms.map_or("-".into(), |q| format!("{:.2}", q.median)),
        c.sweep.time_ms.map_or("-".into(), |q| format!("{:.4}", q.median)),
        c.sweep.success_rate * 100.0,
        c.sweep_speedup.map_or("-".into(), |s| format!("{s:.0}")),
        c.speedup.map_or("-".into(), |s| format!("{s:.2}×")),
        c.search_speedup.map_or("-".into(), |s| format!("{s:.2}×")),
        slow
    );
    if c.guided_paper.runs > 0 {
        eprintln!(
            "        paper's network: guided {} ms ({:.0} %, inference {} ms), speedup {}",
            med(&c.guided_paper),
            c.guided_paper.success_rate * 100.0,
            c.guided_paper.inference_ms.map_or("-".into(), |q| format!("{:.2}", q.median)),
            c.paper_speedup.map_or("-".into(), |s| format!("{s:.2}×")),
        );
    }
}
