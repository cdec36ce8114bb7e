//! Packing samples into the training graph's input tensors.
//!
//! A batch holds samples with the same number of path vertices T (candle has no packed
//! sequences); tensors are time-major (`[T, B, ·]`) so that each LSTM step reads one
//! contiguous slice.

use crate::config::{GuidanceNetConfig, InputConventions};
use crate::features::{bin_targets, encode_theta0};
use candle_core::{Device, Result, Tensor};

/// An input image, as stored in a dataset (u8) or as built by the service (f32 in [0, 1]).
#[derive(Debug, Clone, Copy)]
pub enum ImageRef<'a> {
    /// 0 free … 255 blocked.
    U8(&'a [u8]),
    /// 0.0 free … 1.0 blocked.
    F32(&'a [f32]),
}

impl ImageRef<'_> {
    fn get(&self, i: usize) -> f32 {
        match self {
            ImageRef::U8(v) => v.get(i).map_or(1.0, |&x| f32::from(x) / 255.0),
            ImageRef::F32(v) => v.get(i).copied().unwrap_or(1.0),
        }
    }
}

/// One sample already in network units (positions encoded, targets as (cos, sin) of Δθ).
#[derive(Debug, Clone)]
pub struct EncodedItem<'a> {
    /// The egocentric image (`image_side²` values; unread by a network without a CNN).
    pub image: ImageRef<'a>,
    /// World θ0 (only used when the θ0 slot holds the world heading).
    pub theta0: f64,
    /// Positions p_h(t) in the egocentric frame, divided by the position scale.
    pub positions: Vec<[f32; 2]>,
    /// Targets (cos, sin) of θ(t) − θ0; empty for inference.
    pub targets: Vec<[f32; 2]>,
    /// The orientation profile of every step, `T × profile_len` values (empty for the paper's
    /// network).
    pub profile: Vec<f32>,
}

/// Input tensors of one batch.
#[derive(Debug)]
pub struct Batch {
    /// im2col of the cropped images for conv1: `[k², B·h1·h1]` (`None` without a CNN).
    pub cols1: Option<Tensor>,
    /// Per-step inputs `[T, B, step_input_len]`: θ0 encoding, encoded position, profile.
    pub steps: Tensor,
    /// Targets `[T, B, 2]` (zeros when the items had none).
    pub targets: Tensor,
    /// For a binned head: the targets spread over its bins, `[T, B, K]` ([`bin_targets`]).
    pub target_bins: Option<Tensor>,
    /// Batch size.
    pub b: usize,
    /// Steps.
    pub t: usize,
}

impl Batch {
    /// Packs items that all have `t` positions (and `t` targets, or none).
    pub fn new(
        items: &[EncodedItem<'_>],
        cfg: &GuidanceNetConfig,
        conv: &InputConventions,
        device: &Device,
    ) -> Result<Self> {
        let b = items.len();
        let t = items.first().map_or(0, |i| i.positions.len());
        if b == 0 || t == 0 || items.iter().any(|i| i.positions.len() != t) {
            candle_core::bail!("batch: needs ≥ 1 item, all with the same T ≥ 1");
        }
        let pl = cfg.profile_len();
        if items.iter().any(|i| i.profile.len() != t * pl) {
            candle_core::bail!("batch: every item needs {pl} profile values per step");
        }
        let cols1 = if cfg.has_cnn() { Some(image_columns(items, cfg, device)?) } else { None };
        let width = cfg.step_input_len();
        let mut steps = vec![0f32; t * b * width];
        let mut targets = vec![0f32; t * b * 2];
        let k = cfg.output_bins;
        let kappa = bin_target_kappa(k);
        let mut target_bins = vec![0f32; if k > 0 { t * b * k } else { 0 }];
        for (bi, item) in items.iter().enumerate() {
            let th = encode_theta0(item.theta0, conv);
            for ti in 0..t {
                let s = &mut steps[(ti * b + bi) * width..][..width];
                s[..4].copy_from_slice(&[th[0], th[1], item.positions[ti][0], item.positions[ti][1]]);
                s[4..].copy_from_slice(&item.profile[ti * pl..(ti + 1) * pl]);
                if let Some(tg) = item.targets.get(ti) {
                    targets[(ti * b + bi) * 2] = tg[0];
                    targets[(ti * b + bi) * 2 + 1] = tg[1];
                    if k > 0 {
                        bin_targets(*tg, k, kappa, &mut target_bins[(ti * b + bi) * k..][..k]);
                    }
                }
            }
        }
        Ok(Self {
            cols1,
            steps: Tensor::from_vec(steps, (t, b, width), device)?,
            targets: Tensor::from_vec(targets, (t, b, 2), device)?,
            target_bins: if k > 0 { Some(Tensor::from_vec(target_bins, (t, b, k), device)?) } else { None },
            b,
            t,
        })
    }
}

/// Concentration of a binned head's targets: a spread of about one bin (σ = 2π/K).
fn bin_target_kappa(k: usize) -> f64 {
    (k as f64 / std::f64::consts::TAU).powi(2)
}

/// im2col of the items' cropped images for conv1: `[k², B·h1·h1]`.
fn image_columns(items: &[EncodedItem<'_>], cfg: &GuidanceNetConfig, device: &Device) -> Result<Tensor> {
    let b = items.len();
    let k = cfg.kernel;
    let side = cfg.image_side;
    let off = cfg.crop_offset();
    let h1 = cfg.conv1_side();
    let plane = h1 * h1;
    let mut cols1 = vec![0f32; k * k * b * plane];
    for ky in 0..k {
        for kx in 0..k {
            let row = &mut cols1[(ky * k + kx) * b * plane..][..b * plane];
            for (bi, item) in items.iter().enumerate() {
                for y in 0..h1 {
                    for x in 0..h1 {
                        let src = (off + y + ky) * side + off + x + kx;
                        row[bi * plane + y * h1 + x] = item.image.get(src);
                    }
                }
            }
        }
    }
    Tensor::from_vec(cols1, (k * k, b * plane), device)
}
