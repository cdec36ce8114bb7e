//! `tandem map generate`.

use anyhow::{Context, Result};
use clap::Subcommand;
use std::path::PathBuf;
use std::process::ExitCode;
use tandem_core::map::{generate, ros};

#[derive(Debug, Subcommand)]
pub enum MapCommand {
    /// Write a seeded office floor plan as a ROS map (YAML + PGM).
    Generate {
        #[arg(long, default_value_t = generate::DEFAULT_SEED)]
        seed: u64,
        /// Output YAML path; the PGM is written beside it.
        #[arg(long)]
        out: PathBuf,
        /// Scan-like noise, 0 (clean) to 1.
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Image size in metres, as WIDTHxHEIGHT.
        #[arg(long, value_parser = parse_size)]
        size: Option<(f64, f64)>,
        /// Furnish the rooms.
        #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
        furniture: bool,
    },
}

fn parse_size(s: &str) -> Result<(f64, f64), String> {
    let (w, h) = s.split_once('x').ok_or("expected WIDTHxHEIGHT, e.g. 48x40")?;
    let parse = |v: &str| v.trim().parse::<f64>().ok().filter(|x| x.is_finite() && *x >= 10.0);
    match (parse(w), parse(h)) {
        (Some(w), Some(h)) => Ok((w, h)),
        _ => Err("sizes must be numbers ≥ 10 (m)".into()),
    }
}

pub fn run(cmd: MapCommand) -> Result<ExitCode> {
    match cmd {
        MapCommand::Generate { seed, out, noise, size, furniture } => {
            let mut opts = generate::FloorPlanOptions { noise, furniture, ..Default::default() };
            if let Some((w, h)) = size {
                (opts.width, opts.height) = (w, h);
            }
            let map = generate::generate(seed, &opts).context("cannot generate floor plan")?;
            ros::save(&map, &out)?;
            eprintln!(
                "wrote {} ({} x {} cells, {:.0}% free)",
                out.display(),
                map.width(),
                map.height(),
                100.0 * map.free_fraction()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}
