//! GuidanceNet: the network that predicts the human–table–robot system's orientation along
//! a deviated human path (SPEC §8), built with candle.
//!
//! - [`config`]: architecture ([`GuidanceNetConfig`]) and input conventions ([`InputConventions`]);
//! - [`features`]: world-frame query → network inputs, outputs → unwrapped world θ;
//! - [`net`]: the training graph, with its parameters in [`params`], its batches in
//!   [`batch`] and its custom im2col / max-pool ops in [`ops`] and
//!   [`winograd`];
//! - [`infer`]: [`GuidanceModel`], the fast, autograd-free batch-1 inference path, loaded
//!   from a model directory ([`model_dir`]);
//! - [`dataset`]: the on-disk dataset (manifest + safetensors shards);
//! - [`train`](mod@train): training with Adam ([`adam`]: fused, in place), validation and checkpoint saving.

#![warn(missing_docs)]

pub mod adam;
pub mod batch;
pub mod config;
pub mod dataset;
pub mod features;
pub mod infer;
pub mod model_dir;
pub mod net;
pub mod ops;
pub mod params;
pub mod train;
pub mod winograd;

pub use config::{Arch, GuidanceNetConfig, InputConventions};
pub use dataset::{DatasetError, DatasetInfo, Manifest, Sample, ShardWriter, read_dataset, read_datasets};
pub use features::{StepMasks, decode_angles, egocentric_image, encode_path, orientation_profile};
pub use infer::{GuidanceModel, MapInput};
pub use model_dir::{InputError, ModelCard, ModelError, SaveError};
pub use net::GuidanceNet;
pub use train::{EpochReport, TrainConfig, TrainError, TrainProgress, TrainedModel, train};
