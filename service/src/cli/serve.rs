//! `tandem serve`: the planner daemon on a map.

use super::{FootprintArgs, build_checker, load_map};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::Duration;
use tandem::daemon::{DaemonOptions, serve};
use tandem::guidance::NetPredictor;
use tandem_core::Planner;
use tandem_core::planner::{Objective, Predictor, SweepOptions};
use tandem_core::prepared::{PrepareOptions, PreparedMap};
use tandem_core::record::MapRef;

#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// ROS map YAML; the built-in floor plan when absent.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Service name clients connect to.
    #[arg(long, default_value = "tandem")]
    service: String,
    #[arg(long, default_value_t = DaemonOptions::default().max_clients)]
    max_clients: usize,
    /// Answers leave at least this long before their deadline (ms).
    #[arg(long, default_value_t = DaemonOptions::default().response_margin.as_secs_f64() * 1e3)]
    response_margin_ms: f64,
    /// Cap on planning time per request (ms); 0 = none, the deadline alone decides.
    #[arg(long, default_value_t = 10.0)]
    max_budget_ms: f64,
    /// Planning threads (default: one per core).
    #[arg(long)]
    workers: Option<usize>,
    /// Plan under SCHED_FIFO (priority 70, below `tandem monitor`'s 80), so that answers keep
    /// their margin when every core is busy. Give it fewer workers than cores (`--workers 1`
    /// on two) so that the machine keeps a core for everything else.
    #[arg(long)]
    realtime: bool,
    /// GuidanceNet model directory (default: the shipped model).
    #[arg(long, conflicts_with = "no_model")]
    model: Option<PathBuf>,
    /// Load no model: guided requests are answered by plain RRT as `fallback`.
    #[arg(long)]
    no_model: bool,
    /// Where the sweep needs its band, run its proofs on a second thread meanwhile (same
    /// answers; faster where idle cores wake at once, slower on a VM whose do not: README).
    #[arg(long)]
    parallel_proofs: bool,
    /// What the sweep's plans are best at: clearance (the safest, then little rotation),
    /// rotation (the least total rotation, keeping the margin where a plan can) or centre
    /// (the safest plan's plane, as far in angle from its blocked orientations as it can).
    #[arg(long, default_value_t = Objective::Clearance)]
    objective: Objective,
    /// Planner for requests that leave the choice to the service.
    #[arg(long, default_value_t = DaemonOptions::default().default_planner)]
    default_planner: Planner,
    #[command(flatten)]
    footprint: FootprintArgs,
}

pub fn run(args: ServeArgs) -> Result<ExitCode> {
    let map_ref = MapRef::from_option(args.map.as_deref());
    let map = load_map(&map_ref)?;
    let system = args.footprint.system()?.unwrap_or_default();
    let checker = build_checker(&map, &system, args.footprint.margin)?;
    let options = DaemonOptions {
        service: args.service.clone(),
        max_clients: args.max_clients,
        response_margin: Duration::try_from_secs_f64(args.response_margin_ms / 1e3)
            .context("--response-margin-ms must be ≥ 0")?,
        max_budget: match args.max_budget_ms {
            0.0 => None,
            ms => Some(Duration::try_from_secs_f64(ms / 1e3).context("--max-budget-ms must be ≥ 0")?),
        },
        workers: args.workers,
        default_planner: args.default_planner,
        realtime: args.realtime.then_some(tandem_client::realtime::SERVICE_PRIORITY),
        sweep: SweepOptions {
            parallel_proofs: args.parallel_proofs,
            objective: args.objective,
            ..SweepOptions::default()
        },
        ..Default::default()
    };
    if options.default_planner == Planner::Lattice {
        anyhow::bail!("--default-planner lattice: the lattice has no time bound and never serves requests");
    }
    let started = std::time::Instant::now();
    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    prepared.prepare_all();
    let stats = prepared.stats();
    eprintln!(
        "tandem serve: map prepared (sweep, GuidanceNet) in {:.0} ms ({} of {} tiles of {:.1} cm cells, {:.1} MB)",
        started.elapsed().as_secs_f64() * 1e3,
        stats.tiles_built,
        stats.tiles_total,
        prepared.resolution() * 100.0,
        stats.bytes as f64 / 1e6
    );
    let model = if args.no_model { None } else { super::plan::guidance_model(Planner::Guided, args.model.as_deref())? };
    let predictor = model.as_ref().map(|model| NetPredictor { model, map: &map, prepared: Some(&prepared) });
    eprintln!(
        "tandem serve: map {}, service `{}`, guidance {} (Ctrl-C to stop)",
        map_ref.label(),
        args.service,
        args.model.as_ref().map_or_else(
            || if args.no_model { "off".to_string() } else { "shipped model".to_string() },
            |d| d.display().to_string()
        )
    );
    let summary =
        serve(&checker, &prepared, predictor.as_ref().map(|p| p as &dyn Predictor), &options, &AtomicBool::new(false))
            .context("the planner service failed")?;
    eprintln!("served {} requests, answered {}", summary.requests, summary.answered);
    Ok(ExitCode::SUCCESS)
}
