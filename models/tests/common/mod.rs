//! Helpers shared by the integration tests: seeded synthetic samples and small configs.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tandem_models::config::GuidanceNetConfig;
use tandem_models::features::{MASK_WORDS, StepMasks};
use tandem_models::model_dir::{CARD_FORMAT, ModelCard, NamedWeights};
use tandem_models::params::init_params;
use tandem_models::{GuidanceModel, InputConventions, Sample};

/// A small network so that tests run fast; shapes still exercise the crop (14 → 10 → pool 4 → 8).
pub fn small_config() -> GuidanceNetConfig {
    GuidanceNetConfig {
        image_side: 14,
        conv1_filters: 4,
        conv2_filters: 6,
        kernel: 3,
        pool: 4,
        lstm_hidden: 8,
        max_steps: 64,
        ..GuidanceNetConfig::default()
    }
}

/// A small map-prepared network: 8 orientation bins per plane, a regressing head.
pub fn small_cspace_config() -> GuidanceNetConfig {
    GuidanceNetConfig { lstm_hidden: 8, orientation_bins: 8, output_bins: 0, ..GuidanceNetConfig::cspace() }
}

pub fn conventions_for(cfg: &GuidanceNetConfig) -> InputConventions {
    InputConventions { image_side_px: cfg.image_side, ..Default::default() }
}

pub fn card_for(cfg: &GuidanceNetConfig) -> ModelCard {
    ModelCard {
        format: CARD_FORMAT.to_string(),
        architecture: cfg.clone(),
        input_conventions: conventions_for(cfg),
        seed: 7,
        val_error_deg: None,
        val_loss: None,
        best_epoch: None,
        training: serde_json::json!({"test": true}),
    }
}

pub fn random_model(cfg: &GuidanceNetConfig, seed: u64) -> GuidanceModel {
    let weights: NamedWeights = init_params(cfg, seed).into_iter().map(|(n, s, v)| (n, (s, v))).collect();
    GuidanceModel::from_weights(card_for(cfg), weights).unwrap()
}

/// Synthetic task: a blocked blob on the left or the right of the human; the system turns
/// away from it by 0.3 rad per metre walked. Learnable only from the image.
pub fn synthetic_samples(n: usize, side: usize, t_choices: &[usize], seed: u64) -> Vec<Sample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let left = rng.random_bool(0.5);
            let mut image = vec![0u8; side * side];
            let rows = if left { 0..side / 2 - 1 } else { side / 2 + 1..side };
            for r in rows {
                for c in side / 4..3 * side / 4 {
                    image[r * side + c] = 255;
                }
            }
            let t = t_choices[rng.random_range(0..t_choices.len())];
            let theta0: f64 = rng.random_range(-3.0..3.0);
            let sign = if left { -1.0 } else { 1.0 };
            let world: Vec<[f64; 2]> = (0..t).map(|i| [i as f64 * theta0.cos(), i as f64 * theta0.sin()]).collect();
            let labels: Vec<f64> = (0..t).map(|i| theta0 + sign * 0.3 * i as f64).collect();
            Sample::from_world(image, theta0, &world, &labels)
        })
        .collect()
}

/// The synthetic task's samples with step masks that tell the side of the blob instead of
/// the image: every plane blocks the quarter turn centred on the blob's side (θ0 ± π/2).
pub fn synthetic_mask_samples(n: usize, side: usize, t_choices: &[usize], seed: u64) -> Vec<Sample> {
    synthetic_samples(n, side, t_choices, seed)
        .into_iter()
        .map(|s| {
            let left = s.image[side / 2] == 255; // row 0, mid column: inside the blob when it is left
            let blob =
                f64::from(s.theta0) + if left { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 };
            let width = std::f64::consts::TAU / 256.0;
            let mut plane = [u64::MAX; MASK_WORDS];
            for k in -32i64..32 {
                let b = (((blob + std::f64::consts::PI) / width).floor() as i64 + k).rem_euclid(256) as usize;
                plane[b / 64] &= !(1 << (b % 64));
            }
            let mut masks: StepMasks = Default::default();
            for p in 0..3 {
                masks[p * MASK_WORDS..(p + 1) * MASK_WORDS].copy_from_slice(&plane);
            }
            let n = s.path.len();
            s.with_step_masks(vec![masks; n])
        })
        .collect()
}
