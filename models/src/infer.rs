//! [`GuidanceModel`]: batch-1 inference without autograd, for the service.
//!
//! The weights are loaded once into plain f32 arrays, conv2's kernel (the paper's network)
//! already Winograd-transformed. The convolutions' products are candle matmuls (gemm's runtime-dispatched
//! AVX2/FMA kernels beat any loop the compiler can vectorise for the baseline x86-64
//! target); transforms, pooling, the LSTM input projection (a row-sparse product that skips
//! the weights of zero features) and the LSTM steps are plain loops over pre-transposed
//! weights, free of per-op dispatch (where the time goes: the crate's README).
//!
//! It computes the same function as [`crate::net::GuidanceNet::forward`]; tests check that
//! the outputs agree within 1e-5.

use crate::config::{GuidanceNetConfig, InputConventions, STEP_INPUTS};
use crate::features::{StepMasks, decode_angles, decode_bins, encode_path, encode_theta0, orientation_profile};
use crate::model_dir::{
    InputError, ModelCard, ModelError, NamedWeights, load_card, load_weights, parse_card, parse_weights,
};
use crate::net::GuidanceNet;
use crate::ops::{Im2Col, with_f32};
use crate::winograd::WinogradShape;
use candle_core::{Device, Tensor};
use std::collections::HashMap;
use std::path::Path;

/// One LSTM direction, laid out for the per-step loops.
#[derive(Debug, Clone)]
struct FastLstm {
    /// `W_hh` transposed: `[H, 4H]`, so that `gates += h[j] · row j`.
    w_hh_t: Vec<f32>,
}

/// The paper's CNN and its share of the LSTM input projection.
#[derive(Debug, Clone)]
struct FastCnn {
    /// conv1's kernel, `[O, k²]`.
    w1: Tensor,
    b1: Vec<f32>,
    /// conv2's kernel: `[O, C·9]` for im2col, or `[16, O, C]` transformed for Winograd.
    w2: Tensor,
    b2: Vec<f32>,
    /// `[F, 8H]`: both directions' image-feature columns of `W_ih`, transposed, so that
    /// row j is what feature j adds to the 8H gate pre-activations.
    wf_t: Vec<f32>,
}

/// What a model reads of the map for one query.
#[derive(Debug, Clone, Copy)]
pub enum MapInput<'a> {
    /// The paper's network: the egocentric image ([`crate::features::egocentric_image`]).
    Image(&'a [f32]),
    /// The map-prepared network: the masks at every path vertex.
    Masks(&'a [StepMasks]),
}

impl MapInput<'_> {
    fn kind(&self) -> &'static str {
        match self {
            MapInput::Image(_) => "an image",
            MapInput::Masks(_) => "step masks",
        }
    }
}

/// A loaded GuidanceNet for inference.
#[derive(Debug, Clone)]
pub struct GuidanceModel {
    card: ModelCard,
    weights: NamedWeights,
    /// The paper's network only.
    cnn: Option<FastCnn>,
    /// `[step_input_len, 8H]`: both directions' per-step columns of `W_ih`, transposed.
    wx_t: Vec<f32>,
    /// `b_ih + b_hh`, both directions: `[8H]`.
    bias: Vec<f32>,
    fwd: FastLstm,
    rev: FastLstm,
    /// `[2H, outputs]`: the head's weights, transposed so that its product vectorises over
    /// the outputs (64 for a binned head).
    head_w_t: Vec<f32>,
    head_b: Vec<f32>,
}

fn get<'a>(w: &'a NamedWeights, name: &str) -> Result<&'a [f32], ModelError> {
    w.get(name)
        .map(|(_, v)| v.as_slice())
        .ok_or_else(|| ModelError::Compute(candle_core::Error::Msg(format!("weight {name} missing"))))
}

/// Transposes a row-major `[rows, cols]` matrix.
fn transpose(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0f32; m.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = m[r * cols + c];
        }
    }
    t
}

impl GuidanceModel {
    /// Loads `model.json` and `model.safetensors` from `dir`, checking that the weights
    /// match the architecture the card names.
    pub fn load(dir: &Path) -> Result<Self, ModelError> {
        let card = load_card(dir)?;
        let weights = load_weights(dir, &card.architecture)?;
        Self::from_weights(card, weights)
    }

    /// Builds the model from the bytes of `model.json` and `model.safetensors` (e.g. a model
    /// embedded in a binary); `origin` names them in errors.
    pub fn from_bytes(card: &[u8], weights: &[u8], origin: &Path) -> Result<Self, ModelError> {
        let card = parse_card(card, &origin.join(crate::model_dir::CARD_FILE))?;
        let weights = parse_weights(weights, &origin.join(crate::model_dir::WEIGHTS_FILE), &card.architecture)?;
        Self::from_weights(card, weights)
    }

    /// Builds the model from a card and already-checked weights (see [`load_weights`]).
    pub fn from_weights(card: ModelCard, weights: NamedWeights) -> Result<Self, ModelError> {
        let cfg = &card.architecture;
        let (h, fl, sl) = (cfg.lstm_hidden, cfg.feature_len(), cfg.step_input_len());
        let in_len = cfg.lstm_input_len();
        let split = |name: &str| -> Result<(Vec<f32>, Vec<f32>), ModelError> {
            let w = get(&weights, name)?;
            let mut f = Vec::with_capacity(4 * h * fl);
            let mut x = Vec::with_capacity(4 * h * sl);
            for row in w.chunks_exact(in_len) {
                f.extend_from_slice(&row[..fl]);
                x.extend_from_slice(&row[fl..]);
            }
            Ok((f, x))
        };
        let (ff, xf) = split("lstm.weight_ih_l0")?;
        let (fr, xr) = split("lstm.weight_ih_l0_reverse")?;
        let wf: Vec<f32> = ff.into_iter().chain(fr).collect(); // [8H, F]
        let wx: Vec<f32> = xf.into_iter().chain(xr).collect(); // [8H, step_input_len]
        let mut bias = Vec::with_capacity(8 * h);
        for suffix in ["", "_reverse"] {
            let bi = get(&weights, &format!("lstm.bias_ih_l0{suffix}"))?;
            let bh = get(&weights, &format!("lstm.bias_hh_l0{suffix}"))?;
            bias.extend(bi.iter().zip(bh).map(|(a, b)| a + b));
        }
        let lstm = |suffix: &str| -> Result<FastLstm, ModelError> {
            let w = get(&weights, &format!("lstm.weight_hh_l0{suffix}"))?;
            Ok(FastLstm { w_hh_t: transpose(w, 4 * h, h) })
        };
        let cnn = if cfg.has_cnn() { Some(FastCnn::new(cfg, &weights, transpose(&wf, 8 * h, fl))?) } else { None };
        Ok(Self {
            cnn,
            wx_t: transpose(&wx, 8 * h, sl),
            bias,
            fwd: lstm("")?,
            rev: lstm("_reverse")?,
            head_w_t: transpose(get(&weights, "head.weight")?, cfg.step_outputs(), 2 * h),
            head_b: get(&weights, "head.bias")?.to_vec(),
            weights,
            card,
        })
    }

    /// The model card (architecture, input conventions, training metadata).
    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// The architecture.
    pub fn config(&self) -> &GuidanceNetConfig {
        &self.card.architecture
    }

    /// The conventions the inputs must follow.
    pub fn conventions(&self) -> &InputConventions {
        &self.card.input_conventions
    }

    /// A trainable copy (the training graph), e.g. to fine-tune or to cross-check.
    pub fn to_net(&self) -> Result<GuidanceNet, ModelError> {
        let dev = Device::Cpu;
        let tensors = self
            .weights
            .iter()
            .map(|(n, (s, v))| Ok((n.clone(), Tensor::from_slice(v, s.as_slice(), &dev)?)))
            .collect::<Result<HashMap<_, _>, candle_core::Error>>()?;
        Ok(GuidanceNet::from_pytorch(self.config(), &tensors)?)
    }

    /// Predicts world θ at each vertex of `path` (world frame, `path[0]` = p_h(0)), unwrapped,
    /// starting at θ0 exactly. `input` is what the architecture reads: the egocentric image
    /// built with [`crate::features::egocentric_image`] under [`Self::conventions`], or the
    /// masks at every vertex.
    pub fn predict(&self, input: MapInput<'_>, theta0: f64, path: &[[f64; 2]]) -> Result<Vec<f64>, ModelError> {
        let raw = self.predict_raw(input, theta0, path)?;
        Ok(decode_angles(&raw, theta0))
    }

    /// The network's raw outputs, (cos, sin) of θ(t) − θ0 per vertex, not normalised (a binned
    /// head's: of its decoded angle, unit length).
    pub fn predict_raw(
        &self,
        input: MapInput<'_>,
        theta0: f64,
        path: &[[f64; 2]],
    ) -> Result<Vec<[f32; 2]>, ModelError> {
        self.check_path(theta0, path)?;
        let positions = encode_path(path, theta0, self.conventions());
        let th = encode_theta0(theta0, self.conventions());
        let cfg = self.config();
        let (f, profile) = match (input, &self.cnn) {
            (MapInput::Image(image), Some(cnn)) => {
                if image.len() != cfg.image_len() {
                    let (found, expected, side) = (image.len(), cfg.image_len(), cfg.image_side);
                    return Err(InputError::ImageSize { found, expected, side }.into());
                }
                if image.iter().any(|v| !v.is_finite()) {
                    return Err(InputError::NotFinite("an image pixel").into());
                }
                (self.features(cnn, image)?, Vec::new())
            }
            (MapInput::Masks(masks), None) => {
                if masks.len() != path.len() {
                    return Err(InputError::MaskCount { found: masks.len(), vertices: path.len() }.into());
                }
                (Vec::new(), step_profiles(masks, theta0, cfg))
            }
            (input, cnn) => {
                let expected = if cnn.is_some() { "an image" } else { "step masks" };
                return Err(InputError::WrongInput { arch: cfg.arch.name(), expected, given: input.kind() }.into());
            }
        };
        Ok(self.sequence(&f, th, &positions, &profile))
    }

    fn check_path(&self, theta0: f64, path: &[[f64; 2]]) -> Result<(), InputError> {
        let cfg = self.config();
        if path.is_empty() {
            return Err(InputError::EmptyPath);
        }
        if path.len() > cfg.max_steps {
            return Err(InputError::TooManySteps { len: path.len(), max: cfg.max_steps });
        }
        if !theta0.is_finite() {
            return Err(InputError::NotFinite("theta0"));
        }
        if path.iter().flatten().any(|v| !v.is_finite()) {
            return Err(InputError::NotFinite("a path coordinate"));
        }
        Ok(())
    }

    /// The CNN alone: image → f (`F` values, channel-major). For profiling and tests;
    /// `image` must have `image_side²` finite values, and the model must have a CNN.
    pub fn image_features(&self, image: &[f32]) -> Result<Vec<f32>, ModelError> {
        let cfg = self.config();
        let Some(cnn) = &self.cnn else {
            let arch = cfg.arch.name();
            return Err(InputError::WrongInput { arch, expected: "step masks", given: "an image" }.into());
        };
        if image.len() != cfg.image_len() {
            return Err(
                InputError::ImageSize { found: image.len(), expected: cfg.image_len(), side: cfg.image_side }.into()
            );
        }
        Ok(self.features(cnn, image)?)
    }

    /// CNN: image → f (`F` values, channel-major).
    fn features(&self, cnn: &FastCnn, image: &[f32]) -> Result<Vec<f32>, candle_core::Error> {
        let cfg = self.config();
        let (c1, c2, k) = (cfg.conv1_filters, cfg.conv2_filters, cfg.kernel);
        let (side, off, h1) = (cfg.image_side, cfg.crop_offset(), cfg.conv1_side());
        let plane = h1 * h1;
        // conv1 + bias + ReLU as one small gemm over the crop's im2col.
        let crop = cfg.crop_side();
        let mut img = Vec::with_capacity(crop * crop);
        for y in 0..crop {
            img.extend_from_slice(&image[(off + y) * side + off..][..crop]);
        }
        let mut cols1 = vec![0f32; k * k * plane];
        Im2Col { c: 1, b: 1, h: crop, w: crop, k }.run(&img, &mut cols1);
        let cols1 = Tensor::from_vec(cols1, (k * k, plane), &Device::Cpu)?;
        let y1t = cnn.w1.matmul(&cols1)?;
        let mut y1 = Vec::with_capacity(c1 * plane);
        with_f32(&y1t, |v| {
            for (row, b) in v.chunks_exact(plane).zip(&cnn.b1) {
                y1.extend(row.iter().map(|x| (x + b).max(0.0)));
            }
        })?;
        let r = cfg.pooled_region_side();
        let y2 = if cfg.uses_winograd() {
            // conv2 by Winograd F(2×2, 3×3): transforms in plain loops, one batched gemm.
            let shape = WinogradShape { c: c1, b: 1, r };
            let tiles = (r / 2) * (r / 2);
            let mut v = vec![0f32; 16 * c1 * tiles];
            shape.input(&y1, &mut v);
            let v = Tensor::from_vec(v, (16, c1, tiles), &Device::Cpu)?;
            let m = cnn.w2.matmul(&v)?;
            let mut y2 = vec![0f32; c2 * r * r];
            with_f32(&m, |m| shape.output(c2, m, &mut y2))?;
            y2
        } else {
            // conv2 as one gemm over im2col.
            let im2col = Im2Col { c: c1, b: 1, h: h1, w: h1, k };
            let mut cols = vec![0f32; c1 * k * k * r * r];
            im2col.run(&y1, &mut cols);
            let cols = Tensor::from_vec(cols, (c1 * k * k, r * r), &Device::Cpu)?;
            cnn.w2.matmul(&cols)?.flatten_all()?.to_vec1::<f32>()?
        };
        // pool, then bias and ReLU (both commute with max).
        let ps = cfg.pooled_side();
        let mut f = vec![0f32; c2 * ps * ps];
        max_pool(&y2, r, cfg.pool, &mut f);
        for (o, chunk) in f.chunks_exact_mut(ps * ps).enumerate() {
            for v in chunk {
                *v = (*v + cnn.b2[o]).max(0.0);
            }
        }
        Ok(f)
    }

    /// Bi-LSTM and head over the encoded positions; `f` is empty without a CNN, `profile`
    /// holds `profile_len` values per step (none for the paper's network).
    fn sequence(&self, f: &[f32], th: [f32; 2], positions: &[[f32; 2]], profile: &[f32]) -> Vec<[f32; 2]> {
        let h = self.config().lstm_hidden;
        let g4 = 4 * h;
        // Image share of the input projection, once for all steps and both directions.
        // f comes out of a ReLU, so typically half of it is zero: only the rows of
        // non-zero features are read (this product is bound by reading 4.7 MB of weights).
        let mut pf = self.bias.clone();
        if let Some(cnn) = &self.cnn {
            add_matvec(&mut pf, f, &cnn.wf_t);
        }
        let t_len = positions.len();
        let pl = self.config().profile_len();
        // Per-step pre-activations, both directions: [T, 8H]. Profile values of 0 (blocked
        // everywhere in that bin) are skipped like zero features.
        let mut pre = vec![0f32; t_len * 2 * g4];
        let mut x = vec![0f32; STEP_INPUTS + pl];
        for (t, p) in positions.iter().enumerate() {
            x[..STEP_INPUTS].copy_from_slice(&[th[0], th[1], p[0], p[1]]);
            x[STEP_INPUTS..].copy_from_slice(&profile[t * pl..(t + 1) * pl]);
            let row = &mut pre[t * 2 * g4..(t + 1) * 2 * g4];
            row.copy_from_slice(&pf);
            add_matvec(row, &x, &self.wx_t);
        }
        let mut hs = vec![0f32; t_len * 2 * h];
        for (d, lstm) in [&self.fwd, &self.rev].into_iter().enumerate() {
            let mut hcur = vec![0f32; h];
            let mut c = vec![0f32; h];
            let mut gates = vec![0f32; g4];
            for step in 0..t_len {
                let t = if d == 0 { step } else { t_len - 1 - step };
                gates.copy_from_slice(&pre[t * 2 * g4 + d * g4..][..g4]);
                if step > 0 {
                    add_matvec(&mut gates, &hcur, &lstm.w_hh_t);
                } else {
                    c.fill(0.0);
                }
                lstm_cell(&gates, &mut c, &mut hcur);
                hs[t * 2 * h + d * h..][..h].copy_from_slice(&hcur);
            }
        }
        let mut scores = vec![0f32; self.config().step_outputs()];
        hs.chunks_exact(2 * h)
            .map(|ht| {
                scores.copy_from_slice(&self.head_b);
                add_matvec(&mut scores, ht, &self.head_w_t);
                if self.config().output_bins > 0 { decode_bins(&scores) } else { [scores[0], scores[1]] }
            })
            .collect()
    }
}

impl FastCnn {
    /// conv1, conv2 (Winograd-transformed when it applies) and `wf_t`, the image share of
    /// the input projection (`[F, 8H]`).
    fn new(cfg: &GuidanceNetConfig, weights: &NamedWeights, wf_t: Vec<f32>) -> Result<Self, ModelError> {
        let dev = Device::Cpu;
        let c2 = cfg.conv2_filters;
        let k2c1 = cfg.conv1_filters * cfg.kernel * cfg.kernel;
        Ok(Self {
            w1: Tensor::from_slice(get(weights, "conv1.weight")?, (cfg.conv1_filters, cfg.kernel * cfg.kernel), &dev)?,
            b1: get(weights, "conv1.bias")?.to_vec(),
            w2: if cfg.uses_winograd() {
                let w = Tensor::from_slice(get(weights, "conv2.weight")?, (c2, cfg.conv1_filters, 3, 3), &dev)?;
                crate::winograd::transform_kernel(&w)?
            } else {
                Tensor::from_slice(get(weights, "conv2.weight")?, (c2, k2c1), &dev)?
            },
            b2: get(weights, "conv2.bias")?.to_vec(),
            wf_t,
        })
    }
}

/// The orientation profiles of every vertex, `T × profile_len` values.
pub fn step_profiles(masks: &[StepMasks], theta0: f64, cfg: &GuidanceNetConfig) -> Vec<f32> {
    let pl = cfg.profile_len();
    let mut out = vec![0f32; masks.len() * pl];
    for (m, dst) in masks.iter().zip(out.chunks_exact_mut(pl.max(1))) {
        orientation_profile(m, theta0, cfg.orientation_bins, dst);
    }
    out
}

/// Non-overlapping p×p max-pool of `[N, r, r]` planes (r a multiple of p), row-wise so
/// that it vectorises; the same values as [`crate::ops::MaxPool`].
fn max_pool(input: &[f32], r: usize, p: usize, out: &mut [f32]) {
    let o = r / p;
    let mut rowmax = vec![0f32; r];
    for (plane, dst) in input.chunks_exact(r * r).zip(out.chunks_exact_mut(o * o)) {
        for (oy, dst_row) in dst.chunks_exact_mut(o).enumerate() {
            rowmax.copy_from_slice(&plane[oy * p * r..][..r]);
            for dy in 1..p {
                for (m, v) in rowmax.iter_mut().zip(&plane[(oy * p + dy) * r..][..r]) {
                    *m = m.max(*v);
                }
            }
            for (d, w) in dst_row.iter_mut().zip(rowmax.chunks_exact(p)) {
                *d = w.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            }
        }
    }
}

/// `out += Σ_j x[j] · w_t[j, ·]`, with `w_t` row-major `[x.len(), out.len()]`, row by row so
/// that the inner loop vectorises; zero inputs (ReLU features, blocked profile bins) are
/// skipped. (Sixteen outputs accumulated in registers over all of x measured slower here:
/// 214 vs 150 µs for a map-prepared prediction, T = 7, H = 64.)
#[inline(always)]
fn add_matvec(out: &mut [f32], x: &[f32], w_t: &[f32]) {
    for (xj, row) in x.iter().zip(w_t.chunks_exact(out.len().max(1))) {
        if *xj != 0.0 {
            for (o, w) in out.iter_mut().zip(row) {
                *o += xj * w;
            }
        }
    }
}

/// One LSTM cell update from its gate pre-activations (i, f, g, o blocks of H): c ← f·c + i·g,
/// h ← o·tanh(c). Straight-line over slices, so that it vectorises.
#[inline(always)]
fn lstm_cell(gates: &[f32], c: &mut [f32], h: &mut [f32]) {
    let n = c.len();
    let (i, rest) = gates.split_at(n);
    let (f, rest) = rest.split_at(n);
    let (g, o) = rest.split_at(n);
    for u in 0..n.min(o.len()).min(h.len()) {
        c[u] = sigmoid(f[u]) * c[u] + sigmoid(i[u]) * tanh(g[u]);
        h[u] = sigmoid(o[u]) * tanh(c[u]);
    }
}

/// e^x for the gates, without a libm call, so that the cell loop vectorises: libm's expf and
/// tanhf took ~40 % of a map-prepared prediction (246 µs → 146 µs with them stubbed out,
/// T = 7, H = 64). x = n·ln 2 + r with n the nearest integer, |r| ≤ ln 2 / 2; e^r by its
/// degree-6 Taylor polynomial (relative error ≤ 1.2e-7 there), 2^n by the exponent bits.
#[inline(always)]
fn fast_exp(x: f32) -> f32 {
    let t = x.clamp(-86.0, 86.0) * std::f32::consts::LOG2_E;
    let rounded = t + 0.5;
    let mut n = rounded as i32; // truncates towards zero
    if (n as f32) > rounded {
        n -= 1; // floor for negative values
    }
    let r = (t - n as f32) * std::f32::consts::LN_2;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits(((n + 127) as u32) << 23)
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + fast_exp(-x))
}

#[inline(always)]
fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (fast_exp(2.0 * x) + 1.0)
}
