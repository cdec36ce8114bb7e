//! `tandem train`: GuidanceNet on a dataset, validated on buildings held apart.

use anyhow::{Context, Result, bail};
use std::collections::BTreeSet;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use tandem_models::{
    Arch, EpochReport, GuidanceNetConfig, Manifest, Sample, TrainConfig, TrainProgress, read_datasets, train,
};

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Dataset directories (`tandem dataset`); several are read as one (e.g. shards).
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// Validation datasets (other buildings). Without it, whole buildings of --data are
    /// held apart (see --val-maps).
    #[arg(long, num_args = 1..)]
    val_data: Vec<PathBuf>,
    /// Buildings of --data to validate on, as the manifest names them (default: the last
    /// fifth of its maps, at least one when it has two or more).
    #[arg(long, num_args = 1.., conflicts_with = "val_data")]
    val_maps: Vec<String>,
    /// Buildings of --data to leave out entirely, neither trained nor validated on (e.g. the
    /// test building of a leave-one-building-out fold), as the manifest names them.
    #[arg(long, num_args = 1..)]
    exclude_maps: Vec<String>,
    /// Model directory to write (model.safetensors, model.json, metrics.csv, metrics.json).
    #[arg(long)]
    out: PathBuf,
    /// Epochs at most.
    #[arg(long, default_value_t = 10)]
    epochs: usize,
    /// Stop after this many epochs without a better validation error (0: run every epoch).
    #[arg(long, default_value_t = 0)]
    patience: usize,
    #[arg(long, default_value_t = 25)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Network: `cspace` reads the map prepared at load (microseconds per query), `paper`
    /// the paper's CNN over an egocentric image rendered per query.
    #[arg(long, default_value = "cspace", value_parser = ["cspace", "paper"])]
    arch: String,
    /// Hidden size of each LSTM direction (default: the arch's, 16 for `cspace`, 64 for `paper`).
    #[arg(long)]
    hidden: Option<usize>,
    /// `cspace`: orientation bins per mask plane (divides 256).
    #[arg(long, default_value_t = GuidanceNetConfig::cspace().orientation_bins)]
    bins: usize,
    /// The head: 0 regresses (cos, sin) of the turn from θ0, K ≥ 4 scores K bins of it and
    /// decodes the best (picks one way round an obstacle where a regression averages two).
    /// Default: the arch's, 64 for `cspace`, 0 (the paper's regression) for `paper`.
    #[arg(long)]
    output_bins: Option<usize>,
    /// Threads for the tensor operations (0: candle's default, one per core). Default: 1 for
    /// `cspace`, whose matrices are too small to split (13 400 against 6 800 samples/s with
    /// candle's default on the 2-core VM, and two trainings side by side at 12 400 samples/s
    /// each instead of 2 400: README, "Training speed"); 0 for `paper`'s convolutions.
    #[arg(long)]
    threads: Option<usize>,
}

impl TrainArgs {
    /// The threads `--threads` asks for, or the arch's default.
    pub fn compute_threads(&self) -> usize {
        self.threads.unwrap_or(if self.arch == "paper" { 0 } else { 1 })
    }
}

/// Sizes candle's thread pools. candle reads them from the environment only
/// (`CANDLE_NUM_THREADS` for its barrier pool, `RAYON_NUM_THREADS` for its matmuls), once
/// or at every op, so they are set here, before any thread of this process exists. Values
/// already in the environment win.
#[allow(unsafe_code)]
pub fn set_compute_threads(threads: usize) {
    if threads == 0 {
        return;
    }
    for var in ["CANDLE_NUM_THREADS", "RAYON_NUM_THREADS"] {
        if std::env::var_os(var).is_none() {
            // SAFETY: called by `cli::run` right after parsing the arguments, before this
            // process starts any thread, so nothing reads the environment concurrently.
            unsafe { std::env::set_var(var, threads.to_string()) };
        }
    }
}

/// Splits samples by building: validation gets every sample of the `val` maps.
fn split_by_building(samples: Vec<Sample>, maps: &[String], val: &BTreeSet<String>) -> (Vec<Sample>, Vec<Sample>) {
    samples.into_iter().partition(|s| maps.get(s.map_index as usize).is_none_or(|m| !val.contains(m)))
}

/// What a model card records of the data it was trained on.
#[derive(Debug, serde::Serialize)]
struct DataSummary<'a> {
    dirs: &'a [PathBuf],
    commands: Vec<String>,
    maps: &'a [String],
    seed: u64,
    label_planner: &'a str,
    footprint: &'a serde_json::Value,
    samples: usize,
    counts: Vec<&'a std::collections::BTreeMap<String, u64>>,
}

fn manifest_summary<'a>(dirs: &'a [PathBuf], manifests: &'a [Manifest]) -> Option<DataSummary<'a>> {
    let m = manifests.first()?;
    Some(DataSummary {
        dirs,
        commands: manifests.iter().filter_map(|m| m.command.clone()).collect(),
        maps: &m.maps,
        seed: m.seed,
        label_planner: &m.label_planner,
        footprint: &m.footprint,
        samples: manifests.iter().map(|m| m.num_samples).sum(),
        counts: manifests.iter().map(|m| &m.counts).collect(),
    })
}

/// The `metadata` of the model card: how the model came about.
#[derive(Debug, serde::Serialize)]
struct TrainingRecord<'a> {
    command: String,
    data: Option<DataSummary<'a>>,
    validation_data: &'a serde_json::Value,
    train_maps: Vec<&'a str>,
    validation_maps: Vec<&'a str>,
    excluded_maps: &'a [String],
    train_samples: usize,
    validation_samples: usize,
}

pub fn run(args: TrainArgs) -> Result<ExitCode> {
    let (manifests, mut samples) = read_datasets(&args.data).context("cannot read the training data")?;
    let Some(manifest) = manifests.first() else { bail!("no dataset given") };
    for m in args.exclude_maps.iter().chain(&args.val_maps) {
        if !manifest.maps.contains(m) {
            bail!("{m}: not a map of the dataset (its maps: {})", manifest.maps.join(", "));
        }
    }
    let excluded: BTreeSet<&String> = args.exclude_maps.iter().collect();
    samples.retain(|s| manifest.maps.get(s.map_index as usize).is_none_or(|m| !excluded.contains(m)));
    let (train_set, val_set, val_maps, val_summary) = if args.val_data.is_empty() {
        let val: BTreeSet<String> = if args.val_maps.is_empty() {
            let kept: Vec<&String> = manifest.maps.iter().filter(|m| !excluded.contains(m)).collect();
            let n = kept.len();
            let k = if n >= 2 { n.div_ceil(5) } else { 0 };
            kept[n - k..].iter().map(|m| (*m).clone()).collect()
        } else {
            args.val_maps.iter().cloned().collect()
        };
        let (t, v) = split_by_building(samples, &manifest.maps, &val);
        (t, v, val.into_iter().collect::<Vec<_>>(), serde_json::Value::Null)
    } else {
        let (val_manifests, val_samples) = read_datasets(&args.val_data).context("cannot read the validation data")?;
        let vm = val_manifests.first().map(|m| m.maps.clone()).unwrap_or_default();
        if let Some(shared) = vm.iter().find(|m| manifest.maps.contains(m)) {
            bail!("validation map {shared} is also a training map: validation must be on other buildings");
        }
        if val_manifests.first().is_some_and(|m| m.input_conventions != manifest.input_conventions) {
            bail!("the validation data was rendered with other input conventions");
        }
        let summary = serde_json::to_value(manifest_summary(&args.val_data, &val_manifests))?;
        (samples, val_samples, vm, summary)
    };
    if val_set.is_empty() {
        eprintln!("warning: no validation buildings (one map only): the best epoch is chosen by training loss");
    }
    let train_maps: Vec<&String> =
        manifest.maps.iter().filter(|m| !val_maps.contains(m) && !excluded.contains(m)).collect();
    eprintln!(
        "training on {} samples from {} buildings, validating on {} samples from {:?}",
        train_set.len(),
        train_maps.len(),
        val_set.len(),
        val_maps
    );
    let arch = if args.arch == "paper" { Arch::Paper } else { Arch::Cspace };
    let mut net = GuidanceNetConfig::for_arch(arch);
    net.lstm_hidden = args.hidden.unwrap_or(net.lstm_hidden);
    if arch == Arch::Cspace {
        net.orientation_bins = args.bins;
    }
    net.output_bins = args.output_bins.unwrap_or(net.output_bins);
    net.validate().context("--arch/--hidden/--bins/--output-bins")?;
    let config = TrainConfig {
        net,
        conventions: manifest.input_conventions.clone(),
        epochs: args.epochs,
        patience: (args.patience > 0).then_some(args.patience),
        batch_size: args.batch,
        learning_rate: args.lr,
        seed: args.seed,
        metadata: serde_json::to_value(TrainingRecord {
            command: super::command_line(),
            data: manifest_summary(&args.data, &manifests),
            validation_data: &val_summary,
            train_maps: train_maps.iter().map(|m| m.as_str()).collect(),
            validation_maps: val_maps.iter().map(|m| m.as_str()).collect(),
            excluded_maps: &args.exclude_maps,
            train_samples: train_set.len(),
            validation_samples: val_set.len(),
        })?,
        ..TrainConfig::default()
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let csv_path = args.out.join("metrics.csv");
    let mut csv = std::fs::File::create(&csv_path).with_context(|| format!("{}: cannot create", csv_path.display()))?;
    writeln!(csv, "epoch,train_loss,val_loss,val_error_deg,samples_per_s,epoch_s,is_best")?;
    let total = (train_set.len() * args.epochs) as u64;
    let bar = super::progress_bar(total, "training samples");
    let mut history: Vec<EpochReport> = Vec::new();
    let mut io_error = None;
    let trained = train(&config, &train_set, &val_set, &mut |p| match p {
        TrainProgress::Batch { epoch, samples_done, samples_total, loss } => {
            bar.set_position(((epoch - 1) * samples_total + samples_done) as u64);
            bar.set_message(format!("epoch {epoch}, batch loss {loss:.4}"));
        }
        TrainProgress::Epoch(r) => {
            let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
            if let Err(e) = writeln!(
                csv,
                "{},{:.6},{},{},{:.1},{:.2},{}",
                r.epoch,
                r.train_loss,
                opt(r.val_loss),
                opt(r.val_error_deg),
                r.samples_per_s,
                r.epoch_s,
                r.is_best
            ) {
                io_error.get_or_insert(e);
            }
            bar.suspend(|| {
                eprintln!(
                    "epoch {}/{}: train loss {:.4}, validation loss {}, angular error {}°, {:.0} samples/s{}",
                    r.epoch,
                    r.epochs,
                    r.train_loss,
                    opt(r.val_loss),
                    r.val_error_deg.map_or("-".into(), |e| format!("{e:.1}")),
                    r.samples_per_s,
                    if r.is_best { " (best so far, kept)" } else { "" }
                )
            });
            history.push(r.clone());
        }
    })?;
    bar.finish_and_clear();
    if let Some(e) = io_error {
        return Err(e).with_context(|| format!("{}: cannot write", csv_path.display()));
    }
    trained.save(&args.out).with_context(|| format!("{}: cannot save the model", args.out.display()))?;
    super::write_json(&history, Some(&args.out.join("metrics.json")))?;
    let validation = match val_maps.len() {
        0 => "no validation buildings".to_string(),
        1 | 2 => format!("validation on {} samples of {}", val_set.len(), val_maps.join(", ")),
        n => format!("validation on {} samples of {n} other buildings", val_set.len()),
    };
    let subtitle = format!(
        "{} network, {} training samples from {} buildings, {validation}",
        config.net.arch.name(),
        train_set.len(),
        train_maps.len(),
    );
    let svg = tandem::plot::learning_curves_svg(&history, "GuidanceNet learning curves", &subtitle);
    let curves = args.out.join("learning_curves.svg");
    std::fs::write(&curves, &svg).with_context(|| format!("{}: cannot write", curves.display()))?;
    let png = tandem::render::rasterize(&svg).context("cannot draw the learning curves")?;
    let curves = args.out.join("learning_curves.png");
    std::fs::write(&curves, png).with_context(|| format!("{}: cannot write", curves.display()))?;
    let best_rate = history.iter().map(|r| r.samples_per_s).fold(0.0, f64::max);
    eprintln!(
        "saved {} (best epoch {:?}, validation angular error {}°; up to {best_rate:.0} training samples/s)",
        args.out.display(),
        trained.card.best_epoch,
        trained.card.val_error_deg.map_or("-".into(), |e| format!("{e:.1}"))
    );
    Ok(ExitCode::SUCCESS)
}
