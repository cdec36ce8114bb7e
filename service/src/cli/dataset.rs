//! `tandem dataset`: GuidanceNet training data by the paper's protocol (SPEC §9).

use super::{FootprintArgs, build_checker, load_map, progress_bar};
use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use tandem::dataset::{DatasetOptions, LabelPlanner, WindowSamples, generated_map_seeds, shard_plan, window_samples};
use tandem_core::cases::{SamplingOptions, free_cells};
use tandem_core::prepared::PreparedMap;
use tandem_core::record::MapRef;
use tandem_models::{DatasetInfo, GuidanceNetConfig, InputConventions, ShardWriter};

#[derive(Debug, clap::Args)]
pub struct DatasetArgs {
    /// Floor plans to sample from (ROS YAML paths or `generated:seed=N`); generated floor
    /// plans when absent.
    #[arg(long, num_args = 1..)]
    maps: Vec<String>,
    /// Without --maps: how many generated floor plans.
    #[arg(long, default_value_t = 8)]
    generated: usize,
    /// Without --maps: seed of the first generated floor plan.
    #[arg(long, default_value_t = 101)]
    first_map_seed: u64,
    /// Output directory (manifest.json + safetensors shards).
    #[arg(long)]
    out: PathBuf,
    /// Local windows (30 × 30 m) per map.
    #[arg(long, default_value_t = 20)]
    windows: usize,
    /// Start configurations per window.
    #[arg(long, default_value_t = 25)]
    starts: usize,
    /// Deviated paths per start configuration.
    #[arg(long, default_value_t = 4)]
    paths: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Planner whose smooth valid plans give the labels (shortcut-RRT plans guided best in
    /// the README's comparison; the shipped model's data uses `sweep`).
    #[arg(long, value_enum, default_value_t = LabelPlanner::Rrt)]
    labels: LabelPlanner,
    /// Make only part i of n (0-based), e.g. `--shard 0/4`; the parts' directories read
    /// together (`tandem train --data D0 D1 ...`) are the full dataset.
    #[arg(long, value_parser = parse_shard)]
    shard: Option<(usize, usize)>,
    /// Windows per shard file.
    #[arg(long, default_value_t = 4)]
    windows_per_shard: usize,
    /// Image pixel size (m): the image covers 30 × this metres around the human.
    #[arg(long, default_value_t = InputConventions::default().pixel_size_m)]
    pixel_size: f64,
    /// Label the path at points no more than this far apart (m), vertices included, for a
    /// network that predicts at that finer step (recorded in the manifest's input
    /// conventions and from there in the model); the path's own vertices when absent.
    #[arg(long)]
    vertex_spacing: Option<f64>,
    /// Worker threads (default: one per core).
    #[arg(long)]
    jobs: Option<usize>,
    #[command(flatten)]
    footprint: FootprintArgs,
}

fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s.split_once('/').ok_or_else(|| format!("expected I/N, got `{s}`"))?;
    let (i, n): (usize, usize) = (
        i.trim().parse().map_err(|_| format!("`{i}` is not a number"))?,
        n.trim().parse().map_err(|_| format!("`{n}` is not a number"))?,
    );
    if n == 0 || i >= n {
        return Err(format!("shard {i}/{n}: need 0 ≤ I < N"));
    }
    Ok((i, n))
}

pub fn run(args: DatasetArgs) -> Result<ExitCode> {
    if args.windows == 0 || args.starts == 0 || args.paths == 0 {
        bail!("--windows, --starts and --paths must be > 0");
    }
    let map_refs: Vec<MapRef> = if args.maps.is_empty() {
        generated_map_seeds(args.generated, args.first_map_seed)
            .into_iter()
            .map(|seed| MapRef::Generated { seed })
            .collect()
    } else {
        args.maps.iter().map(|m| MapRef::parse(m)).collect::<Result<_, _>>()?
    };
    if map_refs.is_empty() {
        bail!("no maps: give --maps or --generated N > 0");
    }
    let system = args.footprint.system()?.unwrap_or_default();
    if !(args.pixel_size.is_finite() && args.pixel_size > 0.0) {
        bail!("--pixel-size must be a positive number of metres");
    }
    if args.vertex_spacing.is_some_and(|m| !(m.is_finite() && m > 0.0)) {
        bail!("--vertex-spacing must be a positive number of metres");
    }
    let conventions = InputConventions {
        pixel_size_m: args.pixel_size,
        vertex_spacing_m: args.vertex_spacing,
        ..InputConventions::default()
    };
    let max_steps = GuidanceNetConfig::default().max_steps;
    let options = DatasetOptions {
        windows_per_map: args.windows,
        sampling: SamplingOptions {
            starts_per_window: args.starts,
            paths_per_start: args.paths,
            ..SamplingOptions::default()
        },
        labels: args.labels,
        seed: args.seed,
        windows_per_shard: args.windows_per_shard,
    };
    eprintln!("loading {} maps", map_refs.len());
    let maps = map_refs
        .par_iter()
        .map(|r| {
            let map = load_map(r)?;
            let checker = build_checker(&map, &system, args.footprint.margin)?;
            let free = free_cells(&map);
            // The map prepared once (tiles built as windows need them): sweep labels and the
            // step masks read it.
            let prepared = PreparedMap::new(&checker, Default::default());
            Ok((map, checker, free, prepared))
        })
        .collect::<Result<Vec<_>>>()?;
    let shard = args.shard.unwrap_or((0, 1));
    let plan = shard_plan(maps.len(), &options, shard);
    let windows: usize = plan.iter().map(|(_, w)| w.len()).sum();
    let jobs = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs.max(1)).build()?;
    let bar = progress_bar(windows as u64, "windows");
    let started = Instant::now();
    // Every window in parallel; results come back in order, so files do not depend on timing.
    let results: Vec<(usize, Vec<WindowSamples>)> = pool.install(|| {
        plan.par_iter()
            .map(|(k, tasks)| {
                let got = tasks
                    .par_iter()
                    .map(|&task| {
                        let (map, checker, free, prepared) = &maps[task.map];
                        let w = window_samples(map, free, checker, prepared, task, &options, &conventions);
                        bar.inc(1);
                        w
                    })
                    .collect();
                (*k, got)
            })
            .collect()
    });
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();
    let drawn: usize = results.iter().flat_map(|(_, w)| w).map(|w| w.drawn).sum();
    let unlabelled: usize = results.iter().flat_map(|(_, w)| w).map(|w| w.unlabelled).sum();
    let mut counts = BTreeMap::new();
    for (name, value) in [
        ("windows_per_map", args.windows),
        ("starts_per_window", args.starts),
        ("paths_per_start", args.paths),
        ("windows_per_shard", args.windows_per_shard),
        ("shard_index", shard.0),
        ("shard_count", shard.1),
        ("windows", windows),
        ("deviations_drawn", drawn),
        ("unlabelled_infeasible", unlabelled),
    ] {
        counts.insert(name.to_string(), value as u64);
    }
    let info = DatasetInfo {
        maps: map_refs.iter().map(MapRef::label).collect(),
        counts,
        seed: args.seed,
        footprint: serde_json::to_value(Footprint { system, safety_margin: args.footprint.margin })?,
        label_planner: args.labels.name().to_string(),
        input_conventions: conventions,
        max_steps,
        command: Some(super::command_line()),
    };
    let mut writer = ShardWriter::create(&args.out, info, usize::MAX)
        .with_context(|| format!("{}: cannot create dataset", args.out.display()))?;
    for (k, windows) in results {
        writer.write_shard(k, windows.into_iter().flat_map(|w| w.samples).collect())?;
    }
    let manifest = writer.finish()?;
    eprintln!(
        "{} labelled samples ({} of {} drawn deviations had no plan) from {} windows in {:.1} s: {:.0} labelled samples/s; wrote {}",
        manifest.num_samples,
        unlabelled,
        drawn,
        windows,
        elapsed,
        manifest.num_samples as f64 / elapsed.max(1e-9),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// The footprint a dataset's labels were planned for, as its manifest records it.
#[derive(Debug, serde::Serialize)]
struct Footprint {
    system: tandem_core::system::SystemParams,
    safety_margin: f64,
}
