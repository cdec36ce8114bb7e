//! GuidanceNet's training graph (SPEC §8), built from candle ops so that autograd works.
//!
//! The paper's network: two 3×3 stride-1 convolutions (32, 64 filters) with ReLU and one
//! max-pool → f. At each step z_t = [f, θ0 encoding, p_h(t)] feeds a bidirectional LSTM; a
//! linear head on both directions' hidden states gives (cos, sin) of θ(t) − θ0. The
//! map-prepared network ([`crate::config::Arch::Cspace`]) has no CNN: z_t = [θ0 encoding,
//! p_h(t), orientation profile at p_h(t)], the same LSTM and head.
//!
//! Where the time goes and what is done about it:
//! - conv1 (+ bias + ReLU) is one fused op, one gemm over the whole batch's im2col
//!   ([`crate::ops::Conv1`]); conv2 is Winograd F(2×2, 3×3) fused with the pool, one
//!   batched gemm with 2.25× fewer products ([`crate::winograd::Conv2Pool`]). Fusing keeps
//!   multi-megabyte intermediates out of candle's graph, whose backward allocates a zero
//!   tensor and an addition per node;
//! - the pool is applied before conv2's bias and ReLU (max commutes with both), so those
//!   run on 16× fewer values;
//! - f is the same at every step, so its share of the LSTM input projection,
//!   `W_ih[:, :F] · f`, is computed once per sample for both directions (one matmul);
//!   the per-step inputs' share is one matmul for all steps;
//! - the four gates of a step come from one `[B, H] × [H, 4H]` matmul.

use crate::batch::Batch;
use crate::config::GuidanceNetConfig;
use crate::ops::{Conv1, Im2Col, MaxPool};
use crate::params::{WeightList, init_params, param_shapes};
use crate::winograd;
use candle_core::{Device, Result, Tensor, Var};
use std::collections::HashMap;

/// Internal names of the variables that differ from PyTorch's.
mod name {
    /// `[F, 8H]`: both directions' image-feature columns of `W_ih`, transposed (forward
    /// direction's gates first). Kept transposed so that the product with f needs no
    /// transpose node, whose gradient would cost another 4.7 MB zero-and-add per step.
    /// Only with a CNN.
    pub const FEATURE_PROJ: &str = "lstm.feature_proj";
    /// `[8H, step_input_len]`: both directions' per-step columns of `W_ih`.
    pub const STEP_PROJ: &str = "lstm.step_proj";
    /// Per direction (forward, reverse): `W_hh`.
    pub const W_HH: [&str; 2] = ["lstm.weight_hh_l0", "lstm.weight_hh_l0_reverse"];
    /// Per direction: `b_ih`, `b_hh`.
    pub const BIASES: [[&str; 2]; 2] =
        [["lstm.bias_ih_l0", "lstm.bias_hh_l0"], ["lstm.bias_ih_l0_reverse", "lstm.bias_hh_l0_reverse"]];
}

/// GuidanceNet with trainable variables.
///
/// Internally each direction's `W_ih` is kept split by columns and both directions are
/// stacked (`lstm.feature_proj`, `lstm.step_proj`), so that the image share of the input
/// projection is a single matmul with no per-step slicing; [`Self::pytorch_weights`] and
/// [`Self::from_pytorch`] convert to and from PyTorch's names and shapes.
#[derive(Debug, Clone)]
pub struct GuidanceNet {
    cfg: GuidanceNetConfig,
    /// All variables with their (internal) names: the convolutions (with a CNN), the
    /// projections of [`name`], then PyTorch's LSTM and head tensors.
    vars: Vec<(String, Var)>,
}

fn pt<'a>(t: &'a HashMap<String, Tensor>, name: &str, shape: &[usize]) -> Result<&'a Tensor> {
    let x = t.get(name).ok_or_else(|| candle_core::Error::Msg(format!("missing tensor {name}")))?;
    if x.dims() != shape {
        candle_core::bail!("tensor {name}: shape {:?}, expected {shape:?}", x.dims());
    }
    Ok(x)
}

impl GuidanceNet {
    /// A freshly initialised network (seeded: the same seed gives the same weights).
    pub fn new(cfg: &GuidanceNetConfig, seed: u64, device: &Device) -> Result<Self> {
        cfg.validate().map_err(candle_core::Error::wrap)?;
        let tensors = init_params(cfg, seed)
            .into_iter()
            .map(|(name, shape, data)| Ok((name, Tensor::from_vec(data, shape, device)?)))
            .collect::<Result<HashMap<_, _>>>()?;
        Self::from_pytorch(cfg, &tensors)
    }

    /// A network whose variables start from PyTorch-named tensors (e.g. loaded weights).
    /// Every tensor of [`param_shapes`] must be present with its shape.
    pub fn from_pytorch(cfg: &GuidanceNetConfig, tensors: &HashMap<String, Tensor>) -> Result<Self> {
        cfg.validate().map_err(candle_core::Error::wrap)?;
        let shapes: HashMap<String, Vec<usize>> = param_shapes(cfg).into_iter().collect();
        let get = |name: &str| -> Result<&Tensor> {
            let shape = shapes.get(name).map(Vec::as_slice).unwrap_or(&[]);
            pt(tensors, name, shape)
        };
        let (fl, sl) = (cfg.feature_len(), cfg.step_input_len());
        let (wf, wr) = (get("lstm.weight_ih_l0")?, get("lstm.weight_ih_l0_reverse")?);
        let mut vars = Vec::with_capacity(14);
        let mut push = |name: &str, t: Tensor| -> Result<()> {
            vars.push((name.to_string(), Var::from_tensor(&t.contiguous()?)?));
            Ok(())
        };
        if cfg.has_cnn() {
            for name in ["conv1.weight", "conv1.bias", "conv2.weight", "conv2.bias"] {
                push(name, get(name)?.clone())?;
            }
            push(name::FEATURE_PROJ, Tensor::cat(&[wf.narrow(1, 0, fl)?, wr.narrow(1, 0, fl)?], 0)?.t()?)?;
        }
        push(name::STEP_PROJ, Tensor::cat(&[wf.narrow(1, fl, sl)?, wr.narrow(1, fl, sl)?], 0)?)?;
        for d in 0..2 {
            for name in [name::W_HH[d], name::BIASES[d][0], name::BIASES[d][1]] {
                push(name, get(name)?.clone())?;
            }
        }
        push("head.weight", get("head.weight")?.clone())?;
        push("head.bias", get("head.bias")?.clone())?;
        Ok(Self { cfg: cfg.clone(), vars })
    }

    /// The current weights under PyTorch's names and shapes, in [`param_shapes`] order.
    pub fn pytorch_weights(&self) -> Result<WeightList> {
        let g4 = 4 * self.cfg.lstm_hidden;
        let mut out = Vec::new();
        for (name, shape) in param_shapes(&self.cfg) {
            let t = match name.as_str() {
                "lstm.weight_ih_l0" | "lstm.weight_ih_l0_reverse" => {
                    let d = usize::from(name.ends_with("_reverse"));
                    let steps = self.var(name::STEP_PROJ)?.narrow(0, d * g4, g4)?;
                    if self.cfg.has_cnn() {
                        Tensor::cat(&[self.var(name::FEATURE_PROJ)?.narrow(1, d * g4, g4)?.t()?, steps], 1)?
                    } else {
                        steps
                    }
                }
                _ => self
                    .vars
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, v)| v.as_tensor().clone())
                    .ok_or_else(|| candle_core::Error::Msg(format!("variable {name} missing")))?,
            };
            if t.dims() != shape.as_slice() {
                candle_core::bail!("{name}: shape {:?}, expected {shape:?}", t.dims());
            }
            out.push((name, shape, t.flatten_all()?.to_vec1::<f32>()?));
        }
        Ok(out)
    }

    /// The architecture.
    pub fn config(&self) -> &GuidanceNetConfig {
        &self.cfg
    }

    /// The trainable variables with their internal names (see the type's docs).
    pub fn vars(&self) -> &[(String, Var)] {
        &self.vars
    }

    fn var(&self, name: &str) -> Result<&Var> {
        self.vars
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v)
            .ok_or_else(|| candle_core::Error::Msg(format!("variable {name} missing")))
    }

    /// Image features f: `[B, F]`, channel-major (PyTorch's flatten of `[B, C, H, W]`).
    pub fn features(&self, batch: &Batch) -> Result<Tensor> {
        let c = &self.cfg;
        let Some(cols1) = &batch.cols1 else { candle_core::bail!("features: the batch has no images") };
        let (c1, c2, k) = (c.conv1_filters, c.conv2_filters, c.kernel);
        let (h1, r, ps, b) = (c.conv1_side(), c.pooled_region_side(), c.pooled_side(), batch.b);
        let w1 = self.var("conv1.weight")?.reshape((c1, k * k))?;
        let y1 = w1.apply_op2(self.var("conv1.bias")?, Conv1 { cols: cols1.clone() })?;
        let pooled = if c.uses_winograd() {
            let u = winograd::transform_kernel(self.var("conv2.weight")?)?;
            let op = winograd::Conv2Pool::new(winograd::WinogradShape { c: c1, b, r }, c2, c.pool);
            y1.apply_op2(&u, op)?
        } else {
            let cols2 = y1.apply_op1(Im2Col { c: c1, b, h: h1, w: h1, k })?;
            let y2 = self.var("conv2.weight")?.reshape((c2, c1 * k * k))?.matmul(&cols2)?;
            y2.apply_op1(MaxPool { n: c2 * b, h: r, w: r, p: c.pool })?
        };
        let pooled =
            pooled.reshape((c2, b, ps * ps))?.broadcast_add(&self.var("conv2.bias")?.reshape((c2, 1, 1))?)?.relu()?;
        pooled.transpose(0, 1)?.contiguous()?.reshape((b, c2 * ps * ps))
    }

    /// Forward pass: `[T, B, 2]`, (cos, sin) of θ(t) − θ0 (not normalised), or `[T, B, K]`,
    /// the scores of a binned head.
    pub fn forward(&self, batch: &Batch) -> Result<Tensor> {
        let (t, b) = (batch.t, batch.b);
        let hid = self.cfg.lstm_hidden;
        let mut bias = Vec::with_capacity(2);
        for [bi, bh] in name::BIASES {
            bias.push((self.var(bi)?.as_tensor() + self.var(bh)?.as_tensor())?);
        }
        let bias = Tensor::cat(&bias, 0)?;
        let width = self.cfg.step_input_len();
        let px =
            batch.steps.reshape((t * b, width))?.matmul(&self.var(name::STEP_PROJ)?.t()?)?.reshape((t, b, 8 * hid))?;
        let per_sample = if self.cfg.has_cnn() {
            let f = self.features(batch)?;
            let pf = f.matmul(self.var(name::FEATURE_PROJ)?.as_tensor())?; // [B, 8H]: once per sample
            pf.broadcast_add(&bias)?
        } else {
            bias.unsqueeze(0)?
        };
        let pre = px.broadcast_add(&per_sample.unsqueeze(0)?)?;
        let [wf, wr] = name::W_HH;
        let hs_f = run_direction(&pre.narrow(2, 0, 4 * hid)?.contiguous()?, self.var(wf)?, hid, false)?;
        let hs_r = run_direction(&pre.narrow(2, 4 * hid, 4 * hid)?.contiguous()?, self.var(wr)?, hid, true)?;
        let h = Tensor::cat(&[Tensor::stack(&hs_f, 0)?, Tensor::stack(&hs_r, 0)?], 2)?;
        let out = h
            .reshape((t * b, 2 * hid))?
            .matmul(&self.var("head.weight")?.t()?)?
            .broadcast_add(self.var("head.bias")?.as_tensor())?;
        out.reshape((t, b, self.cfg.step_outputs()))
    }

    /// The training loss: the mean squared error of (cos, sin) against the batch's targets,
    /// or for a binned head the cross-entropy of its scores against the spread targets.
    pub fn loss(&self, batch: &Batch) -> Result<Tensor> {
        loss_of(&self.forward(batch)?, batch)
    }
}

/// [`GuidanceNet::loss`] of outputs already computed for `batch`.
pub fn loss_of(out: &Tensor, batch: &Batch) -> Result<Tensor> {
    match &batch.target_bins {
        None => candle_nn::loss::mse(out, &batch.targets),
        Some(spread) => (candle_nn::ops::log_softmax(out, 2)? * spread)?.sum(2)?.mean_all()?.neg(),
    }
}

/// Runs one LSTM direction over precomputed input projections `pre` (`[T, B, 4H]`, biases
/// included). Returns the hidden state at each time index (in time order either way).
fn run_direction(pre: &Tensor, w_hh: &Var, hid: usize, reverse: bool) -> Result<Vec<Tensor>> {
    let t_len = pre.dim(0)?;
    let w_hh_t = w_hh.t()?;
    let mut out: Vec<Option<Tensor>> = vec![None; t_len];
    let mut state: Option<(Tensor, Tensor)> = None;
    for step in 0..t_len {
        let t = if reverse { t_len - 1 - step } else { step };
        let x = pre.get(t)?;
        let gates = match &state {
            None => x,
            Some((h, _)) => (x + h.matmul(&w_hh_t)?)?,
        };
        let sig = candle_nn::ops::sigmoid(&gates)?;
        let i = sig.narrow(1, 0, hid)?;
        let f = sig.narrow(1, hid, hid)?;
        let g = gates.narrow(1, 2 * hid, hid)?.tanh()?;
        let o = sig.narrow(1, 3 * hid, hid)?;
        let c = match &state {
            None => (i * g)?,
            Some((_, c)) => ((f * c)? + (i * g)?)?,
        };
        let h = (o * c.tanh()?)?;
        out[t] = Some(h.clone());
        state = Some((h, c));
    }
    out.into_iter().map(|h| h.ok_or_else(|| candle_core::Error::Msg("lstm: missing step".into()))).collect()
}
