//! `tandem render`: draw a plans file.

use anyhow::{Context, Result, bail};
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::ExitCode;
use tandem::map::Map;
use tandem::record::{MapRef, PlansFile};
use tandem::render::{RenderOptions, write_picture};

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
}

pub fn run(args: RenderArgs) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&args.plans).with_context(|| format!("{}: cannot read", args.plans.display()))?;
    let records = match serde_json::from_str::<PlansFile>(&text) {
        Ok(file) => file.into_records(),
        Err(_) => vec![serde_json::from_str(&text).with_context(|| format!("{}: not a plans file (SPEC §10)", args.plans.display()))?],
    };
    let chosen: Vec<_> = if args.case.is_empty() {
        records.iter().take(args.max).collect()
    } else {
        args.case.iter().map(|&i| records.get(i).with_context(|| format!("no case {i}: the file has {}", records.len()))).collect::<Result<_>>()?
    };
    if chosen.is_empty() {
        bail!("{}: holds no plans", args.plans.display());
    }
    let mut maps: HashMap<String, Map> = HashMap::new();
    for r in &chosen {
        let map_ref = match (&args.map, &r.map) {
            (Some(p), _) => MapRef::File(p.clone()),
            (None, Some(label)) => MapRef::parse(label)?,
            (None, None) => MapRef::default_generated(),
        };
        if !maps.contains_key(&map_ref.label()) {
            maps.insert(map_ref.label(), super::load_map(&map_ref)?);
        }
    }
    let pairs: Vec<_> = chosen
        .iter()
        .map(|r| {
            let label = match (&args.map, &r.map) {
                (Some(p), _) => MapRef::File(p.clone()).label(),
                (None, Some(l)) => MapRef::parse(l).map(|m| m.label()).unwrap_or_default(),
                (None, None) => MapRef::default_generated().label(),
            };
            (*r, &maps[&label])
        })
        .collect();
    let options = RenderOptions { columns: if pairs.len() == 1 { 1 } else { 3 }, ..Default::default() };
    write_picture(&pairs, &options, &args.out)?;
    eprintln!("wrote {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
