//! `validate PLANS.json [--map M.yaml]`: checks every plan with a plan in a plans file against
//! the reference checker and prints what it found. Exit 1 if any plan is invalid.

use anyhow::{Context, Result, bail};
use std::collections::HashMap;
use std::process::ExitCode;
use tandem_core::record::{MapRef, PlansFile};
use tandem_tests::reference::ReferenceChecker;

fn main() -> Result<ExitCode> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (file, map_override) = match args.as_slice() {
        [f] => (f.clone(), None),
        [f, flag, m] if flag == "--map" => (f.clone(), Some(m.clone())),
        _ => bail!("usage: validate PLANS.json [--map M.yaml]"),
    };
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
        }
    }
    println!("{checked} plans checked, {invalid} invalid, {} without a plan", records.len() - checked);
    Ok(if invalid == 0 { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}
