//! Argument parsing and dispatch of the subcommands.

mod cases;
mod dataset;
mod eval;
mod fuzz;
mod load;
mod map;
mod monitor;
mod plan;
mod render;
mod serve;
mod soak;
mod train;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::map::Map;
use tandem_core::record::MapRef;
use tandem_core::system::SystemParams;

/// Real-time backup paths for a human and a robot carrying a table.
#[derive(Debug, Parser)]
#[command(name = "tandem", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Plan backup paths: one deviation, or every case of a cases file.
    Plan(plan::PlanArgs),
    /// Draw plans from a plans file as PNG or SVG.
    Render(render::RenderArgs),
    /// Sample deviation events on a map (the paper's protocol).
    Cases(cases::CasesArgs),
    /// Run the planner daemon (iceoryx2 service) on a map.
    Serve(serve::ServeArgs),
    /// Send deviation events to a running service and measure latency.
    Load(load::LoadArgs),
    /// Hostile requests through a running service: every one must get a typed answer.
    Fuzz(fuzz::FuzzArgs),
    /// Clients coming and going while the service is killed (`kill -9`) and restarted.
    Soak(soak::SoakArgs),
    /// Run the fail-safe deadline monitor as its own process.
    Monitor(monitor::MonitorArgs),
    /// Make GuidanceNet training data (the paper's protocol).
    Dataset(dataset::DatasetArgs),
    /// Plain vs guided RRT on unseen buildings: the paper's Fig. 2.
    Eval(eval::EvalArgs),
    /// Train GuidanceNet on a dataset.
    Train(train::TrainArgs),
    /// Generated floor plans.
    #[command(subcommand)]
    Map(map::MapCommand),
}

pub fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    if let Command::Train(args) = &cli.command {
        train::set_compute_threads(args.compute_threads());
    }
    match cli.command {
        Command::Plan(args) => plan::run(args),
        Command::Render(args) => render::run(args),
        Command::Cases(args) => cases::run(args),
        Command::Map(cmd) => map::run(cmd),
        Command::Serve(args) => serve::run(args),
        Command::Load(args) => load::run(args),
        Command::Fuzz(args) => fuzz::run(args),
        Command::Soak(args) => soak::run(args),
        Command::Monitor(args) => monitor::run(args),
        Command::Dataset(args) => dataset::run(args),
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
    }
}

pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}

/// Options shared by commands that check collisions.
#[derive(Debug, Clone, clap::Args)]
struct FootprintArgs {
    /// JSON file with a `system` footprint (SPEC §4); defaults to the SPEC's footprint.
    #[arg(long)]
    system: Option<PathBuf>,
    /// Safety margin of the collision checker (m).
    #[arg(long, default_value_t = CheckerOptions::default().safety_margin)]
    margin: f64,
}

impl FootprintArgs {
    fn system(&self) -> Result<Option<SystemParams>> {
        let Some(path) = &self.system else { return Ok(None) };
        let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
        #[derive(serde::Deserialize)]
        struct Wrapper {
            system: SystemParams,
        }
        let parsed: Result<Wrapper, _> = serde_json::from_str(&text);
        let system = match parsed {
            Ok(w) => w.system,
            Err(_) => serde_json::from_str(&text).with_context(|| format!("{}: not a footprint", path.display()))?,
        };
        Ok(Some(system))
    }
}

/// Loads a map reference with a message that names it.
/// A client of `service`, waiting up to 10 s for the service to appear (it may still be
/// preparing its map).
fn open_client(service: &str) -> Result<tandem_client::Client> {
    use tandem_client::{Client, ClientError};
    let give_up = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        match Client::builder().service(service).open() {
            Ok(c) => return Ok(c),
            Err(ClientError::NoService { .. }) if std::time::Instant::now() < give_up => {
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            Err(e) => {
                return Err(e).with_context(|| {
                    format!("cannot reach service `{service}` (is `tandem serve --service {service}` running?)")
                });
            }
        }
    }
}

fn load_map(map: &MapRef) -> Result<Map> {
    map.load().with_context(|| format!("cannot load map {}", map.label()))
}

fn build_checker(map: &Map, system: &SystemParams, margin: f64) -> Result<CollisionChecker> {
    CollisionChecker::new(map, system, &CheckerOptions { safety_margin: margin })
        .context("invalid footprint or checker options")
}

/// Writes JSON to `out`, or to stdout when `out` is None.
fn write_json<T: serde::Serialize>(value: &T, out: Option<&Path>) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    match out {
        Some(path) => {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
            }
            std::fs::write(path, text + "\n").with_context(|| format!("{}: cannot write", path.display()))
        }
        None => {
            // A reader that stops early (`tandem plan | head`) is not an error, and must
            // not be a panic either, as `println!` would make it.
            use std::io::Write;
            match writeln!(std::io::stdout().lock(), "{text}") {
                Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e).context("cannot write to stdout"),
                _ => Ok(()),
            }
        }
    }
}

/// This process's command line, recorded in the files it writes so that they can be made again.
fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// A progress bar on stderr with an ETA.
fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(&format!(
        "{what} [{{bar:30}}] {{pos}}/{{len}} ({{per_sec}}, eta {{eta}})"
    ))
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
    .progress_chars("=> ");
    bar.set_style(style);
    bar
}
