//! `compare PLANNER.json LATTICE.json`: how many of the deviations that the lattice search
//! finds feasible the planner solved, and its time per deviation length.

use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::process::ExitCode;
use tandem_core::record::{PlanRecord, PlansFile};
use tandem_core::stats::{quantile, sorted_finite};

fn load(path: &str) -> Result<Vec<PlanRecord>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{path}: cannot read"))?;
    Ok(serde_json::from_str::<PlansFile>(&text).with_context(|| format!("{path}: not a plans file"))?.into_records())
}

fn main() -> Result<ExitCode> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [planner, lattice] = args.as_slice() else { bail!("usage: compare PLANNER.json LATTICE.json") };
    let (p, l) = (load(planner)?, load(lattice)?);
    if p.len() != l.len() {
        bail!("the files hold {} and {} cases", p.len(), l.len());
    }
    let (mut feasible, mut solved, mut extra) = (0, 0, 0);
    let mut times: BTreeMap<i64, Vec<f64>> = BTreeMap::new();
    for (a, b) in p.iter().zip(&l) {
        let length: f64 = a.human_path.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
        if b.status.is_usable() {
            feasible += 1;
            if a.status.is_usable() {
                solved += 1;
            }
        } else if a.status.is_usable() {
            extra += 1;
        }
        if a.status.is_usable() {
            times.entry(length.round() as i64).or_default().push(a.stats.time_ms);
        }
    }
    println!(
        "{} cases, {feasible} feasible by the lattice ({:.1}%), planner solved {solved} of them ({:.1}%), plus {extra} the lattice missed",
        p.len(),
        100.0 * feasible as f64 / p.len().max(1) as f64,
        100.0 * solved as f64 / feasible.max(1) as f64
    );
    for (length, t) in times {
        let t = sorted_finite(t);
        let q = |x: f64| quantile(&t, x).unwrap_or(f64::NAN);
        println!("  l = {length} m: {:3} plans, median {:.2} ms, p95 {:.2} ms", t.len(), q(0.5), q(0.95));
    }
    Ok(ExitCode::SUCCESS)
}
