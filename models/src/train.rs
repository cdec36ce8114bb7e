//! Training: Adam on the MSE of (cos, sin) targets, seeded, with validation every epoch and
//! the best checkpoint kept.

use crate::adam::{Adam, AdamParams};
use crate::batch::{Batch, EncodedItem, ImageRef};
use crate::config::{ConfigError, ConventionsError, GuidanceNetConfig, InputConventions};
use crate::dataset::{Sample, SampleError};
use crate::features::{decode_bins, encode_angles, wrap_angle};
use crate::infer::{GuidanceModel, step_profiles};
use crate::model_dir::{CARD_FORMAT, ModelCard, ModelError, NamedWeights, SaveError, save_model_dir};
use crate::net::GuidanceNet;
use crate::params::WeightList;
use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Settings of one training run. `Default` is the paper's (Adam, lr 1e-3, β 0.9/0.999, batch 25).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Architecture to train.
    pub net: GuidanceNetConfig,
    /// Input conventions (must match the dataset's).
    pub conventions: InputConventions,
    /// Passes over the training set (at most, with `patience`).
    pub epochs: usize,
    /// Stop once this many epochs in a row did not improve the validation measure (the
    /// best epoch's weights are kept either way); `None` runs every epoch.
    pub patience: Option<usize>,
    /// Samples per batch (a batch never mixes path lengths, so the last one of each
    /// length may be smaller).
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Adam β1.
    pub beta1: f64,
    /// Adam β2.
    pub beta2: f64,
    /// Adam ε.
    pub eps: f64,
    /// Seed of initialisation and shuffling: the same seed and data give the same model.
    pub seed: u64,
    /// Stored in the model card as `training` (e.g. the dataset manifest, the command line).
    pub metadata: serde_json::Value,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            net: GuidanceNetConfig::default(),
            conventions: InputConventions::default(),
            epochs: 20,
            patience: None,
            batch_size: 25,
            learning_rate: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            seed: 0,
            metadata: serde_json::Value::Null,
        }
    }
}

/// Progress after one epoch.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpochReport {
    /// 1-based epoch.
    pub epoch: usize,
    /// Total epochs.
    pub epochs: usize,
    /// Mean training loss over the epoch.
    pub train_loss: f64,
    /// Validation loss (MSE); `None` without validation data.
    pub val_loss: Option<f64>,
    /// Mean angular error on validation, degrees, over the vertices after the first
    /// (the first is θ0 by construction).
    pub val_error_deg: Option<f64>,
    /// Training throughput of this epoch (forward, backward and update; no validation).
    pub samples_per_s: f64,
    /// Wall time of this epoch, seconds, validation included.
    pub epoch_s: f64,
    /// Whether this epoch's weights are the best so far (and so are kept).
    pub is_best: bool,
}

/// What [`train`] reports while it runs: every batch (for a progress bar) and every epoch.
#[derive(Debug, Clone, Copy)]
pub enum TrainProgress<'a> {
    /// A training batch is done.
    Batch {
        /// 1-based epoch.
        epoch: usize,
        /// Samples of this epoch done so far.
        samples_done: usize,
        /// Samples per epoch.
        samples_total: usize,
        /// Loss of this batch.
        loss: f64,
    },
    /// An epoch (training and validation) is done.
    Epoch(&'a EpochReport),
}

/// Why training failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The architecture is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The conventions are unusable.
    #[error(transparent)]
    Conventions(#[from] ConventionsError),
    /// A setting is out of range.
    #[error("train config: {0}")]
    Setting(&'static str),
    /// No training samples.
    #[error("the training set is empty")]
    NoData,
    /// The network reads step masks that a sample lacks.
    #[error(
        "{set} sample {index} has no step masks, which the `cspace` network reads: make the dataset with a `tandem dataset` that writes them"
    )]
    NoStepMasks {
        /// "train" or "validation".
        set: &'static str,
        /// Index in that set.
        index: usize,
    },
    /// A sample is invalid.
    #[error("{set} sample {index}: {source}")]
    Sample {
        /// "train" or "validation".
        set: &'static str,
        /// Index in that set.
        index: usize,
        /// What is wrong.
        source: SampleError,
    },
    /// A tensor operation failed.
    #[error("tensor computation failed: {0}")]
    Compute(#[from] candle_core::Error),
    /// Building the inference model from the trained weights failed.
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// The result of [`train`]: the best weights and their model card.
#[derive(Debug, Clone)]
pub struct TrainedModel {
    /// Model card to be written as `model.json`.
    pub card: ModelCard,
    /// The kept weights, in parameter order.
    pub weights: WeightList,
    /// Every epoch's report.
    pub history: Vec<EpochReport>,
}

impl TrainedModel {
    /// Writes `model.safetensors` and `model.json` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), SaveError> {
        save_model_dir(dir, &self.card, &self.weights)
    }

    /// The inference model for these weights (no file round trip).
    pub fn to_model(&self) -> Result<GuidanceModel, ModelError> {
        let weights: NamedWeights = self.weights.iter().map(|(n, s, v)| (n.clone(), (s.clone(), v.clone()))).collect();
        GuidanceModel::from_weights(self.card.clone(), weights)
    }
}

/// Encodes a sample into network units under `conv`, with the orientation profile `net`
/// reads (from the sample's step masks; none for the paper's network).
pub fn encode_sample<'a>(s: &'a Sample, conv: &InputConventions, net: &GuidanceNetConfig) -> EncodedItem<'a> {
    let scale = (1.0 / conv.position_scale_m) as f32;
    let theta0 = f64::from(s.theta0);
    let labels: Vec<f64> = s.labels.iter().map(|&l| f64::from(l)).collect();
    EncodedItem {
        image: ImageRef::U8(&s.image),
        theta0,
        positions: s.path.iter().map(|p| [p[0] * scale, p[1] * scale]).collect(),
        targets: encode_angles(&labels, theta0),
        profile: if net.profile_len() == 0 { Vec::new() } else { step_profiles(&s.step_masks, theta0, net) },
    }
}

/// Splits sample indices into batches of at most `size`, each of a single path length.
/// With an rng, lengths' members and the batch order are shuffled.
fn make_batches(samples: &[Sample], size: usize, rng: Option<&mut ChaCha8Rng>) -> Vec<Vec<usize>> {
    let mut by_len: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (i, s) in samples.iter().enumerate() {
        by_len.entry(s.path.len()).or_default().push(i);
    }
    let mut batches = Vec::new();
    match rng {
        Some(rng) => {
            for idx in by_len.values_mut() {
                idx.shuffle(rng);
                batches.extend(idx.chunks(size).map(<[usize]>::to_vec));
            }
            batches.shuffle(rng);
        }
        None => {
            for idx in by_len.values() {
                batches.extend(idx.chunks(size).map(<[usize]>::to_vec));
            }
        }
    }
    batches
}

fn build_batch(samples: &[Sample], idx: &[usize], cfg: &TrainConfig, dev: &Device) -> candle_core::Result<Batch> {
    let items: Vec<EncodedItem<'_>> =
        idx.iter().filter_map(|&i| samples.get(i)).map(|s| encode_sample(s, &cfg.conventions, &cfg.net)).collect();
    Batch::new(&items, &cfg.net, &cfg.conventions, dev)
}

/// Validation loss and mean angular error (degrees, vertices after the first).
fn evaluate(net: &GuidanceNet, samples: &[Sample], cfg: &TrainConfig, dev: &Device) -> candle_core::Result<(f64, f64)> {
    let mut loss_sum = 0.0;
    let mut loss_n = 0usize;
    let mut err_sum = 0.0;
    let mut err_n = 0usize;
    for idx in make_batches(samples, cfg.batch_size.max(1), None) {
        let batch = build_batch(samples, &idx, cfg, dev)?;
        let out = net.forward(&batch)?;
        let n = batch.b * batch.t;
        loss_sum += f64::from(crate::net::loss_of(&out, &batch)?.to_scalar::<f32>()?) * n as f64;
        loss_n += n;
        let o = out.flatten_all()?.to_vec1::<f32>()?;
        let g = batch.targets.flatten_all()?.to_vec1::<f32>()?;
        let k = cfg.net.step_outputs();
        let binned = cfg.net.output_bins > 0;
        // Time-major: skip t = 0, the first B entries.
        for (po, pg) in o.chunks_exact(k).zip(g.chunks_exact(2)).skip(batch.b) {
            let po = if binned { decode_bins(po) } else { [po[0], po[1]] };
            let a = f64::from(po[1]).atan2(f64::from(po[0]));
            let b = f64::from(pg[1]).atan2(f64::from(pg[0]));
            err_sum += wrap_angle(a - b).abs().to_degrees();
            err_n += 1;
        }
    }
    Ok((loss_sum / loss_n.max(1) as f64, if err_n == 0 { 0.0 } else { err_sum / err_n as f64 }))
}

fn snapshot(net: &GuidanceNet) -> candle_core::Result<WeightList> {
    net.pytorch_weights()
}

/// The best epoch so far: its score (validation error, or training loss without
/// validation data), validation (loss, error) and weights.
struct Best {
    score: f64,
    epoch: usize,
    val: Option<(f64, f64)>,
    weights: WeightList,
}

/// Trains GuidanceNet on `train`, validating on `val` after each epoch, and returns the
/// weights of the epoch with the lowest validation angular error (the lowest training loss
/// when `val` is empty). `progress` is called after every batch and every epoch.
pub fn train(
    config: &TrainConfig,
    train: &[Sample],
    val: &[Sample],
    progress: &mut dyn FnMut(TrainProgress<'_>),
) -> Result<TrainedModel, TrainError> {
    config.net.validate()?;
    config.conventions.validate(&config.net)?;
    if config.batch_size == 0 {
        return Err(TrainError::Setting("batch_size must be > 0"));
    }
    if !(config.learning_rate.is_finite() && config.learning_rate > 0.0) {
        return Err(TrainError::Setting("learning_rate must be finite and > 0"));
    }
    if train.is_empty() {
        return Err(TrainError::NoData);
    }
    for (set, data) in [("train", train), ("validation", val)] {
        for (index, s) in data.iter().enumerate() {
            s.validate(config.net.image_side, config.net.max_steps).map_err(|source| TrainError::Sample {
                set,
                index,
                source,
            })?;
            if config.net.profile_len() > 0 && s.step_masks.is_empty() {
                return Err(TrainError::NoStepMasks { set, index });
            }
        }
    }
    let dev = Device::Cpu;
    let net = GuidanceNet::new(&config.net, config.seed, &dev)?;
    let vars = net.vars().iter().map(|(_, v)| v.clone()).collect();
    let mut opt = Adam::new(
        vars,
        AdamParams { lr: config.learning_rate, beta1: config.beta1, beta2: config.beta2, eps: config.eps },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed_ba7c);
    let mut best: Option<Best> = None;
    let mut history = Vec::with_capacity(config.epochs);
    for epoch in 1..=config.epochs {
        let start = Instant::now();
        let mut loss_sum = 0.0;
        let mut n_seen = 0usize;
        for idx in make_batches(train, config.batch_size, Some(&mut rng)) {
            let batch = build_batch(train, &idx, config, &dev)?;
            let loss = net.loss(&batch)?;
            opt.backward_step(&loss)?;
            let batch_loss = f64::from(loss.to_scalar::<f32>()?);
            loss_sum += batch_loss * idx.len() as f64;
            n_seen += idx.len();
            progress(TrainProgress::Batch {
                epoch,
                samples_done: n_seen,
                samples_total: train.len(),
                loss: batch_loss,
            });
        }
        let train_s = start.elapsed().as_secs_f64();
        let train_loss = loss_sum / n_seen.max(1) as f64;
        let val_stats = if val.is_empty() { None } else { Some(evaluate(&net, val, config, &dev)?) };
        let score = val_stats.map_or(train_loss, |(_, err)| err);
        let is_best = best.as_ref().is_none_or(|b| score < b.score);
        if is_best {
            best = Some(Best { score, epoch, val: val_stats, weights: snapshot(&net)? });
        }
        let report = EpochReport {
            epoch,
            epochs: config.epochs,
            train_loss,
            val_loss: val_stats.map(|v| v.0),
            val_error_deg: val_stats.map(|v| v.1),
            samples_per_s: n_seen as f64 / train_s.max(1e-9),
            epoch_s: start.elapsed().as_secs_f64(),
            is_best,
        };
        tracing::debug!(epoch, train_loss, ?report.val_error_deg, "epoch done");
        progress(TrainProgress::Epoch(&report));
        history.push(report);
        let since_best = best.as_ref().map_or(0, |b| epoch - b.epoch);
        if config.patience.is_some_and(|p| since_best >= p.max(1)) {
            tracing::info!(epoch, since_best, "validation stopped improving: training ends");
            break;
        }
    }
    let (best_epoch, val_stats, weights) = match best {
        Some(b) => (Some(b.epoch), b.val, b.weights),
        None => (None, None, snapshot(&net)?), // zero epochs: the initial weights
    };
    let card = ModelCard {
        format: CARD_FORMAT.to_string(),
        architecture: config.net.clone(),
        input_conventions: config.conventions.clone(),
        seed: config.seed,
        val_error_deg: val_stats.map(|v| v.1),
        val_loss: val_stats.map(|v| v.0),
        best_epoch,
        training: config.metadata.clone(),
    };
    Ok(TrainedModel { card, weights, history })
}

/// The loss of one batch on fresh weights — a helper for benchmarks and gradient checks.
pub fn batch_loss(net: &GuidanceNet, samples: &[Sample], conv: &InputConventions) -> candle_core::Result<Tensor> {
    let items: Vec<EncodedItem<'_>> = samples.iter().map(|s| encode_sample(s, conv, net.config())).collect();
    let batch = Batch::new(&items, net.config(), conv, &Device::Cpu)?;
    net.loss(&batch)
}
