//! The parameter set of GuidanceNet: names, shapes and seeded initialisation.
//!
//! Names and shapes follow PyTorch (`nn.Conv2d`, bidirectional `nn.LSTM` with gate order
//! i, f, g, o, `nn.Linear`), so that a state dict maps one to one. Two layout choices differ
//! from a naïve PyTorch port and are recorded in the README: the pool covers a *centred*
//! square of conv2's output (PyTorch's floor mode drops the last rows instead), and f is
//! flattened channel-major like PyTorch's `flatten(1)` of `[B, C, H, W]`.

use crate::config::GuidanceNetConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Named weights in PyTorch layout: (name, shape, row-major values), in [`param_shapes`] order.
pub type WeightList = Vec<(String, Vec<usize>, Vec<f32>)>;

/// Name and shape of every tensor, in a fixed order (no convolutions without a CNN).
pub fn param_shapes(cfg: &GuidanceNetConfig) -> Vec<(String, Vec<usize>)> {
    let k = cfg.kernel;
    let h = cfg.lstm_hidden;
    let mut v = Vec::new();
    if cfg.has_cnn() {
        v.push(("conv1.weight".to_string(), vec![cfg.conv1_filters, 1, k, k]));
        v.push(("conv1.bias".to_string(), vec![cfg.conv1_filters]));
        v.push(("conv2.weight".to_string(), vec![cfg.conv2_filters, cfg.conv1_filters, k, k]));
        v.push(("conv2.bias".to_string(), vec![cfg.conv2_filters]));
    }
    for suffix in ["", "_reverse"] {
        v.push((format!("lstm.weight_ih_l0{suffix}"), vec![4 * h, cfg.lstm_input_len()]));
        v.push((format!("lstm.weight_hh_l0{suffix}"), vec![4 * h, h]));
        v.push((format!("lstm.bias_ih_l0{suffix}"), vec![4 * h]));
        v.push((format!("lstm.bias_hh_l0{suffix}"), vec![4 * h]));
    }
    v.push(("head.weight".to_string(), vec![cfg.step_outputs(), 2 * h]));
    v.push(("head.bias".to_string(), vec![cfg.step_outputs()]));
    v
}

/// Half-width of the uniform initialisation of one tensor.
///
/// PyTorch's defaults (1/√fan_in for conv and linear, 1/√H for the LSTM), except the
/// LSTM's input weights, which use 1/√(input width): with 2304 image features PyTorch's
/// 1/√H saturates every gate at the start and learning crawls.
fn init_bound(name: &str, shape: &[usize], cfg: &GuidanceNetConfig) -> f64 {
    let k2 = cfg.kernel * cfg.kernel;
    let fan_in = |n: usize| 1.0 / (n.max(1) as f64).sqrt();
    if name.starts_with("conv1") {
        fan_in(k2)
    } else if name.starts_with("conv2") {
        fan_in(cfg.conv1_filters * k2)
    } else if name.starts_with("lstm.weight_ih") {
        fan_in(shape.get(1).copied().unwrap_or(1))
    } else if name.starts_with("lstm") {
        fan_in(cfg.lstm_hidden)
    } else {
        fan_in(2 * cfg.lstm_hidden)
    }
}

/// Seeded initial values for every tensor of [`param_shapes`], deterministic for a seed.
pub fn init_params(cfg: &GuidanceNetConfig, seed: u64) -> WeightList {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    param_shapes(cfg)
        .into_iter()
        .map(|(name, shape)| {
            let bound = init_bound(&name, &shape, cfg);
            let n: usize = shape.iter().product();
            let data = (0..n).map(|_| rng.random_range(-bound..bound) as f32).collect();
            (name, shape, data)
        })
        .collect()
}
