//! `validate PLANS.json [--map M.yaml] [--clearance]`: checks every plan with a plan in a plans
//! file against the reference checker and prints what it found. Exit 1 if any plan is
//! invalid. With `--clearance`, also each valid plan's clearance under the reference checker:
//! the largest inflation of every part of the footprint (the discs' radii, the table's sides)
//! with which the plan still passes, to 0.1 mm; the planners report only what they certify.

use anyhow::{Context, Result, bail};
use std::collections::HashMap;
use std::process::ExitCode;
use tandem_core::record::{MapRef, PlansFile};
use tandem_core::stats::Quantiles;
use tandem_tests::reference::ReferenceChecker;

fn main() -> Result<ExitCode> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    const USAGE: &str = "usage: validate PLANS.json [--map M.yaml] [--clearance]";
    if args.iter().any(|a| a == "--help" || a == "-h") {
        println!("{USAGE}");
        return Ok(ExitCode::SUCCESS);
    }
    let clearance = args.iter().any(|a| a == "--clearance");
    args.retain(|a| a != "--clearance");
    let (file, map_override) = match args.as_slice() {
        [f] => (f.clone(), None),
        [f, flag, m] if flag == "--map" => (f.clone(), Some(m.clone())),
        _ => bail!(USAGE),
    };
    let mut clearances = Clearances::default();
    let text = std::fs::read_to_string(&file).with_context(|| format!("{file}: cannot read"))?;
    let records =
        serde_json::from_str::<PlansFile>(&text).with_context(|| format!("{file}: not a plans file"))?.into_records();
    let mut maps = HashMap::new();
    let (mut checked, mut invalid) = (0, 0);
    for (i, r) in records.iter().enumerate() {
        if !r.status.is_usable() {
            continue;
        }
        let label =
            map_override.clone().or_else(|| r.map.clone()).unwrap_or_else(|| MapRef::default_generated().label());
        if !maps.contains_key(&label) {
            maps.insert(label.clone(), MapRef::parse(&label)?.load()?);
        }
        let checker = ReferenceChecker::new(&maps[&label], r.system);
        checked += 1;
        if let Err(v) = checker.check_plan(r.theta0, &r.human_path, &r.waypoints) {
            invalid += 1;
            println!("plan {i} (case {:?}): INVALID: {v:?}", r.case);
        } else if clearance && let Some(c) = checker.plan_clearance(r.theta0, &r.human_path, &r.waypoints) {
            println!("plan {i} (case {:?}): clearance {:.1} mm", r.case, c * 1e3);
            clearances.add(c, r.stats.band_checks.is_some());
        }
    }
    println!("{checked} plans checked, {invalid} invalid, {} without a plan", records.len() - checked);
    if clearance {
        clearances.print();
    }
    Ok(if invalid == 0 { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

/// The valid plans' clearances, all and those the sweep's band found (`band_checks` set).
#[derive(Default)]
struct Clearances {
    all: Vec<f64>,
    band: Vec<f64>,
}

impl Clearances {
    fn add(&mut self, c: f64, band: bool) {
        self.all.push(c);
        if band {
            self.band.push(c);
        }
    }
    fn print(&self) {
        for (name, values) in [("all plans", &self.all), ("band plans", &self.band)] {
            // (The bisection's clearances are finite: the quantiles see them all.)
            let Some(q) = Quantiles::of(values) else { continue };
            let min = values.iter().copied().fold(f64::INFINITY, f64::min);
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            println!(
                "clearance of {name} ({}): median {:.1} mm, mean {:.1} mm, 25th percentile {:.1} mm, min {:.1} mm",
                values.len(),
                q.median * 1e3,
                mean * 1e3,
                q.q1 * 1e3,
                min * 1e3
            );
        }
    }
}
