//! Adam with a fused, in-place update.
//!
//! candle's `AdamW` (with `weight_decay` 0 it is Adam) spends ~14 full-size tensor ops per
//! variable and step, each allocating a fresh buffer; with GuidanceNet's 1.2 M-weight LSTM
//! input projection that was a quarter of a training step. This does the same arithmetic in
//! two passes over each variable, in place.

use crate::ops::{f32_data, f32_data_mut};
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp2, Layout, Result, Tensor, Var};

/// Adam's hyper-parameters (PyTorch's defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator guard.
    pub eps: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        Self { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

/// Adam over a set of variables: θ ← θ − lr · m̂ / (√v̂ + ε), m̂ and v̂ bias-corrected.
#[derive(Debug)]
pub struct Adam {
    vars: Vec<Var>,
    /// Per variable, `[2, N]`: first moments, then second moments.
    state: Vec<Tensor>,
    params: AdamParams,
    t: i32,
}

/// m ← β1 m + (1 − β1) g; v ← β2 v + (1 − β2) g².
struct Moments {
    beta1: f32,
    beta2: f32,
}

impl InplaceOp2 for Moments {
    fn name(&self) -> &'static str {
        "adam_moments"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let state = f32_data_mut(s1, l1, "adam")?;
        let g = f32_data(s2, l2, "adam")?;
        if state.len() != 2 * g.len() {
            candle_core::bail!("adam: state/gradient size mismatch");
        }
        let (m, v) = state.split_at_mut(g.len());
        for ((m, v), &g) in m.iter_mut().zip(v.iter_mut()).zip(g) {
            *m = self.beta1 * *m + (1.0 - self.beta1) * g;
            *v = self.beta2 * *v + (1.0 - self.beta2) * g * g;
        }
        Ok(())
    }
}

/// θ ← θ − lr · (m / c1) / (√(v / c2) + ε).
struct Apply {
    lr: f32,
    c1: f32,
    c2: f32,
    eps: f32,
}

impl InplaceOp2 for Apply {
    fn name(&self) -> &'static str {
        "adam_apply"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let theta = f32_data_mut(s1, l1, "adam")?;
        let state = f32_data(s2, l2, "adam")?;
        if state.len() != 2 * theta.len() {
            candle_core::bail!("adam: state/variable size mismatch");
        }
        let (m, v) = state.split_at(theta.len());
        for ((p, &m), &v) in theta.iter_mut().zip(m).zip(v) {
            *p -= self.lr * (m / self.c1) / ((v / self.c2).sqrt() + self.eps);
        }
        Ok(())
    }
}

impl Adam {
    /// Adam over `vars` (f32, CPU), moments starting at zero.
    pub fn new(vars: Vec<Var>, params: AdamParams) -> Result<Self> {
        let state = vars
            .iter()
            .map(|v| Tensor::zeros((2, v.elem_count()), v.dtype(), v.device()))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { vars, state, params, t: 0 })
    }

    /// One update from the gradients in `grads`; variables without a gradient are skipped.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let p = self.params;
        let c1 = 1.0 - p.beta1.powi(self.t);
        let c2 = 1.0 - p.beta2.powi(self.t);
        let moments = Moments { beta1: p.beta1 as f32, beta2: p.beta2 as f32 };
        let apply = Apply { lr: p.lr as f32, c1: c1 as f32, c2: c2 as f32, eps: p.eps as f32 };
        for (var, state) in self.vars.iter().zip(&self.state) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.contiguous()?;
            state.inplace_op2(&g, &moments)?;
            var.as_tensor().inplace_op2(state, &apply)?;
        }
        Ok(())
    }

    /// Backward pass of `loss` and one update.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }
}
