//! GuidanceNet's training graph (SPEC §8), built from candle ops so that autograd works.
//!
//! CNN: two 3×3 stride-1 convolutions (32, 64 filters) with ReLU and one max-pool → f.
//! At each step z_t = [f, θ0 encoding, p_h(t)] feeds a bidirectional LSTM; a linear head on
//! both directions' hidden states gives (cos, sin) of θ(t) − θ0.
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
use crate::config::{GuidanceNetConfig, STEP_INPUTS, STEP_OUTPUTS};
use crate::ops::{Conv1, Im2Col, MaxPool};
use crate::params::{WeightList, init_params, param_shapes};
use crate::winograd;
use candle_core::{Device, Result, Tensor, Var};
use std::collections::HashMap;

/// Index of each variable in [`GuidanceNet::vars`].
mod ix {
    pub const CONV1_W: usize = 0;
    pub const CONV1_B: usize = 1;
    pub const CONV2_W: usize = 2;
    pub const CONV2_B: usize = 3;
    /// `[F, 8H]`: both directions' image-feature columns of `W_ih`, transposed (forward
    /// direction's gates first). Kept transposed so that the product with f needs no
    /// transpose node, whose gradient would cost another 4.7 MB zero-and-add per step.
    pub const FEATURE_PROJ: usize = 4;
    /// `[8H, 4]`: both directions' per-step columns of `W_ih`.
    pub const STEP_PROJ: usize = 5;
    /// Then per direction (forward, reverse): `W_hh`, `b_ih`, `b_hh`.
    pub const DIR: [usize; 2] = [6, 9];
    pub const HEAD_W: usize = 12;
    pub const HEAD_B: usize = 13;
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
    /// All variables in [`ix`] order, with their (internal) names.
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
        let fl = cfg.feature_len();
        let (wf, wr) = (get("lstm.weight_ih_l0")?, get("lstm.weight_ih_l0_reverse")?);
        let mut vars = Vec::with_capacity(14);
        let mut push = |name: &str, t: Tensor| -> Result<()> {
            vars.push((name.to_string(), Var::from_tensor(&t.contiguous()?)?));
            Ok(())
        };
        for name in ["conv1.weight", "conv1.bias", "conv2.weight", "conv2.bias"] {
            push(name, get(name)?.clone())?;
        }
        push("lstm.feature_proj", Tensor::cat(&[wf.narrow(1, 0, fl)?, wr.narrow(1, 0, fl)?], 0)?.t()?)?;
        push("lstm.step_proj", Tensor::cat(&[wf.narrow(1, fl, STEP_INPUTS)?, wr.narrow(1, fl, STEP_INPUTS)?], 0)?)?;
        for suffix in ["", "_reverse"] {
            for part in ["weight_hh_l0", "bias_ih_l0", "bias_hh_l0"] {
                let name = format!("lstm.{part}{suffix}");
                push(&name, get(&name)?.clone())?;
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
                    Tensor::cat(
                        &[
                            self.var(ix::FEATURE_PROJ)?.narrow(1, d * g4, g4)?.t()?,
                            self.var(ix::STEP_PROJ)?.narrow(0, d * g4, g4)?,
                        ],
                        1,
                    )?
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

    fn var(&self, i: usize) -> Result<&Var> {
        self.vars.get(i).map(|(_, v)| v).ok_or_else(|| candle_core::Error::Msg(format!("variable {i} missing")))
    }

    /// Image features f: `[B, F]`, channel-major (PyTorch's flatten of `[B, C, H, W]`).
    pub fn features(&self, batch: &Batch) -> Result<Tensor> {
        let c = &self.cfg;
        let (c1, c2, k) = (c.conv1_filters, c.conv2_filters, c.kernel);
        let (h1, r, ps, b) = (c.conv1_side(), c.pooled_region_side(), c.pooled_side(), batch.b);
        let w1 = self.var(ix::CONV1_W)?.reshape((c1, k * k))?;
        let y1 = w1.apply_op2(self.var(ix::CONV1_B)?, Conv1 { cols: batch.cols1.clone() })?;
        let pooled = if c.uses_winograd() {
            let u = winograd::transform_kernel(self.var(ix::CONV2_W)?)?;
            let op = winograd::Conv2Pool::new(winograd::WinogradShape { c: c1, b, r }, c2, c.pool);
            y1.apply_op2(&u, op)?
        } else {
            let cols2 = y1.apply_op1(Im2Col { c: c1, b, h: h1, w: h1, k })?;
            let y2 = self.var(ix::CONV2_W)?.reshape((c2, c1 * k * k))?.matmul(&cols2)?;
            y2.apply_op1(MaxPool { n: c2 * b, h: r, w: r, p: c.pool })?
        };
        let pooled =
            pooled.reshape((c2, b, ps * ps))?.broadcast_add(&self.var(ix::CONV2_B)?.reshape((c2, 1, 1))?)?.relu()?;
        pooled.transpose(0, 1)?.contiguous()?.reshape((b, c2 * ps * ps))
    }

    /// Forward pass: `[T, B, 2]`, (cos, sin) of θ(t) − θ0 (not normalised).
    pub fn forward(&self, batch: &Batch) -> Result<Tensor> {
        let f = self.features(batch)?;
        let (t, b) = (batch.t, batch.b);
        let hid = self.cfg.lstm_hidden;
        let mut bias = Vec::with_capacity(2);
        for d in ix::DIR {
            bias.push((self.var(d + 1)?.as_tensor() + self.var(d + 2)?.as_tensor())?);
        }
        let bias = Tensor::cat(&bias, 0)?;
        let pf = f.matmul(self.var(ix::FEATURE_PROJ)?.as_tensor())?; // [B, 8H]: once per sample
        let px = batch.steps.reshape((t * b, STEP_INPUTS))?.matmul(&self.var(ix::STEP_PROJ)?.t()?)?.reshape((
            t,
            b,
            8 * hid,
        ))?;
        let pre = px.broadcast_add(&(pf.broadcast_add(&bias)?).unsqueeze(0)?)?;
        let [df, dr] = ix::DIR;
        let hs_f = run_direction(&pre.narrow(2, 0, 4 * hid)?.contiguous()?, self.var(df)?, hid, false)?;
        let hs_r = run_direction(&pre.narrow(2, 4 * hid, 4 * hid)?.contiguous()?, self.var(dr)?, hid, true)?;
        let h = Tensor::cat(&[Tensor::stack(&hs_f, 0)?, Tensor::stack(&hs_r, 0)?], 2)?;
        let out = h
            .reshape((t * b, 2 * hid))?
            .matmul(&self.var(ix::HEAD_W)?.t()?)?
            .broadcast_add(self.var(ix::HEAD_B)?.as_tensor())?;
        out.reshape((t, b, STEP_OUTPUTS))
    }

    /// Mean squared error of the forward pass against the batch's targets.
    pub fn loss(&self, batch: &Batch) -> Result<Tensor> {
        candle_nn::loss::mse(&self.forward(batch)?, &batch.targets)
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
