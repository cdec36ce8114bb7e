//! `tandem cases`: sample deviation events on a map.

use super::{FootprintArgs, build_checker, load_map, write_json};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::process::ExitCode;
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::record::{CasesFile, MapRef};

#[derive(Debug, clap::Args)]
pub struct CasesArgs {
    /// ROS map YAML; the built-in floor plan when absent.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Number of deviations.
    #[arg(long, default_value_t = 150)]
    n: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output file; stdout when absent.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Side of the local windows (m).
    #[arg(long, default_value_t = SamplingOptions::default().window)]
    window: f64,
    #[command(flatten)]
    footprint: FootprintArgs,
}

pub fn run(args: CasesArgs) -> Result<ExitCode> {
    let map_ref = MapRef::from_option(args.map.as_deref());
    let map = load_map(&map_ref)?;
    let system = args.footprint.system()?.unwrap_or_default();
    let checker = build_checker(&map, &system, args.footprint.margin)?;
    let options = SamplingOptions { window: args.window, ..Default::default() };
    let cases = sample_cases(&map, &checker, args.n, args.seed, &options).context("cannot sample deviations")?;
    let file = CasesFile {
        map: Some(map_ref.label()),
        system: Some(system),
        seed: Some(args.seed),
        cases: cases.iter().map(serde_json::to_value).collect::<Result<_, _>>()?,
        source: Default::default(),
    };
    write_json(&file, args.out.as_deref())?;
    if let Some(out) = &args.out {
        eprintln!("wrote {} deviations to {}", cases.len(), out.display());
    }
    Ok(ExitCode::SUCCESS)
}
