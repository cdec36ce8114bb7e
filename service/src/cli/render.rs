//! `tandem render`: draw a plans file.

use anyhow::{Context, Result, bail};
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::ExitCode;
use tandem::cspace::cspace_svg;
use tandem::render::{RenderOptions, write_picture, write_svg};
use tandem_core::map::Map;
use tandem_core::record::{MapRef, PlansFile};

#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Plans file (`{"cases": [...]}` or a list), or a single plan object.
    plans: PathBuf,
    /// Output picture (.png or .svg).
    #[arg(long)]
    out: PathBuf,
    /// Draw only these cases (indices into the file); at most `--max` otherwise.
    #[arg(long, num_args = 1..)]
    case: Vec<usize>,
    #[arg(long, default_value_t = 9)]
    max: usize,
    /// Map to draw on, overriding each plan's `map`.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Draw the sweep's s–θ picture of the first chosen plan instead: the free orientations
    /// F(s), the reachable set and the plan.
    #[arg(long)]
    cspace: bool,
    /// Safety margin for `--cspace` (m): the masks' margin plane.
    #[arg(long, default_value_t = tandem_core::collision::CheckerOptions::default().safety_margin)]
    margin: f64,
}

pub fn run(args: RenderArgs) -> Result<ExitCode> {
    let text =
        std::fs::read_to_string(&args.plans).with_context(|| format!("{}: cannot read", args.plans.display()))?;
    let records = match serde_json::from_str::<PlansFile>(&text) {
        Ok(file) => file.into_records(),
        Err(_) => vec![
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a plans file (SPEC §10)", args.plans.display()))?,
        ],
    };
    let chosen: Vec<_> = if args.case.is_empty() {
        records.iter().take(args.max).collect()
    } else {
        args.case
            .iter()
            .map(|&i| records.get(i).with_context(|| format!("no case {i}: the file has {}", records.len())))
            .collect::<Result<_>>()?
    };
    if chosen.is_empty() {
        bail!("{}: holds no plans", args.plans.display());
    }
    // Each plan names its map; load each map once.
    let refs: Vec<MapRef> =
        chosen.iter().map(|r| MapRef::resolve(args.map.as_deref(), r.map.as_deref())).collect::<Result<_, _>>()?;
    let mut maps: HashMap<String, Map> = HashMap::new();
    for map_ref in &refs {
        if let std::collections::hash_map::Entry::Vacant(slot) = maps.entry(map_ref.label()) {
            slot.insert(super::load_map(map_ref)?);
        }
    }
    let pairs: Vec<_> = chosen.iter().zip(&refs).map(|(r, m)| (*r, &maps[&m.label()])).collect();
    if args.cspace {
        let (record, map) = pairs[0];
        write_svg(&cspace_svg(record, map, args.margin)?, &args.out)?;
        eprintln!("wrote {}", args.out.display());
        return Ok(ExitCode::SUCCESS);
    }
    let options = RenderOptions { columns: if pairs.len() == 1 { 1 } else { 3 }, ..Default::default() };
    write_picture(&pairs, &options, &args.out)?;
    eprintln!("wrote {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
