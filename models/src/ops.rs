//! Custom candle ops for the training graph's CNN: im2col and max-pool, each with an exact,
//! cheap backward.
//!
//! Why not `conv2d`/`max_pool2d`: candle's conv2d backward computes the input gradient
//! with a slow direct transposed convolution, and `max_pool2d`'s backward is wrong when
//! the side is not a multiple of the kernel. Here a convolution is `W · im2col(x)` — one
//! large matmul (gemm) whose gradients candle already does well — and im2col's backward
//! (col2im) and the pool's backward (route to the first maximum, like PyTorch) are plain
//! loops that touch each element once.
//!
//! Layout: activations are `[C, B, H, W]` ("channel-major over the batch"), so that a
//! whole batch's convolution is a single `[O, C·k²] × [C·k², B·Ho·Wo]` matmul.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Error, Layout, Result, Shape, Tensor};

pub(crate) fn f32_data<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        return Err(Error::Msg(format!("{op}: expects f32")));
    };
    let (start, end) =
        layout.contiguous_offsets().ok_or_else(|| Error::Msg(format!("{op}: expects a contiguous input")))?;
    data.get(start..end).ok_or_else(|| Error::Msg(format!("{op}: layout out of bounds")))
}

/// [`f32_data`] for writing in place (custom in-place ops such as Adam's).
pub(crate) fn f32_data_mut<'a>(storage: &'a mut CpuStorage, layout: &Layout, op: &str) -> Result<&'a mut [f32]> {
    let CpuStorage::F32(data) = storage else {
        return Err(Error::Msg(format!("{op}: expects f32")));
    };
    let (start, end) =
        layout.contiguous_offsets().ok_or_else(|| Error::Msg(format!("{op}: expects a contiguous input")))?;
    data.get_mut(start..end).ok_or_else(|| Error::Msg(format!("{op}: layout out of bounds")))
}

/// [`f32_data`] that must hold exactly `len` values.
pub(crate) fn f32_data_len<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str, len: usize) -> Result<&'a [f32]> {
    let data = f32_data(storage, layout, op)?;
    check_len(data, len, op)?;
    Ok(data)
}

fn check_len(data: &[f32], expected: usize, op: &str) -> Result<()> {
    if data.len() == expected {
        Ok(())
    } else {
        Err(Error::Msg(format!("{op}: expected {expected} elements, got {}", data.len())))
    }
}

/// im2col for a stride-1, unpadded k×k convolution over `[C, B, H, W]`.
///
/// Output `[C·k², B·Ho·Wo]` with row `c·k² + ky·k + kx` (PyTorch's weight order) and column
/// `b·Ho·Wo + y·Wo + x` holding `x[c, b, y + ky, x + kx]`.
#[derive(Debug, Clone, Copy)]
pub struct Im2Col {
    /// Channels.
    pub c: usize,
    /// Batch.
    pub b: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Kernel side.
    pub k: usize,
}

impl Im2Col {
    fn out_hw(&self) -> (usize, usize) {
        (self.h + 1 - self.k, self.w + 1 - self.k)
    }

    /// Plain-slice im2col; `out` must hold `C·k² · B·Ho·Wo` values.
    pub fn run(&self, input: &[f32], out: &mut [f32]) {
        let (ho, wo) = self.out_hw();
        let cols = self.b * ho * wo;
        let k = self.k;
        for c in 0..self.c {
            for ky in 0..k {
                for kx in 0..k {
                    let row = (c * k + ky) * k + kx;
                    let dst_row = &mut out[row * cols..(row + 1) * cols];
                    for b in 0..self.b {
                        let plane = &input[(c * self.b + b) * self.h * self.w..][..self.h * self.w];
                        let dst_img = &mut dst_row[b * ho * wo..(b + 1) * ho * wo];
                        for y in 0..ho {
                            let src = &plane[(y + ky) * self.w + kx..][..wo];
                            dst_img[y * wo..(y + 1) * wo].copy_from_slice(src);
                        }
                    }
                }
            }
        }
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = f32_data(storage, layout, "im2col")?;
        check_len(input, self.c * self.b * self.h * self.w, "im2col")?;
        let (ho, wo) = self.out_hw();
        let rows = self.c * self.k * self.k;
        let cols = self.b * ho * wo;
        let mut out = vec![0f32; rows * cols];
        self.run(input, &mut out);
        Ok((CpuStorage::F32(out), Shape::from((rows, cols))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let g = grad_res.contiguous()?.apply_op1_no_bwd(&Col2Im(*self))?.reshape(arg.shape())?;
        Ok(Some(g))
    }
}

/// Backward of [`Im2Col`]: sums each column entry back into the input position it came from.
#[derive(Debug, Clone, Copy)]
struct Col2Im(Im2Col);

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let p = self.0;
        let (ho, wo) = p.out_hw();
        let cols = p.b * ho * wo;
        let grad = f32_data(storage, layout, "col2im")?;
        check_len(grad, p.c * p.k * p.k * cols, "col2im")?;
        let mut out = vec![0f32; p.c * p.b * p.h * p.w];
        for c in 0..p.c {
            for ky in 0..p.k {
                for kx in 0..p.k {
                    let row = (c * p.k + ky) * p.k + kx;
                    let src_row = &grad[row * cols..(row + 1) * cols];
                    for b in 0..p.b {
                        let plane = &mut out[(c * p.b + b) * p.h * p.w..][..p.h * p.w];
                        let src_img = &src_row[b * ho * wo..(b + 1) * ho * wo];
                        for y in 0..ho {
                            let dst = &mut plane[(y + ky) * p.w + kx..][..wo];
                            for (d, s) in dst.iter_mut().zip(&src_img[y * wo..(y + 1) * wo]) {
                                *d += *s;
                            }
                        }
                    }
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((p.c, p.b, p.h, p.w))))
    }
}

/// Non-overlapping p×p max-pool over `[N, H, W]` with H and W multiples of p.
#[derive(Debug, Clone, Copy)]
pub struct MaxPool {
    /// Planes.
    pub n: usize,
    /// Input height (a multiple of `p`).
    pub h: usize,
    /// Input width (a multiple of `p`).
    pub w: usize,
    /// Window side and stride.
    pub p: usize,
}

impl MaxPool {
    /// Index (within its plane) of the first maximum of window (oy, ox).
    pub(crate) fn argmax(&self, plane: &[f32], oy: usize, ox: usize) -> usize {
        let mut best = oy * self.p * self.w + ox * self.p;
        let mut best_v = f32::NEG_INFINITY;
        for dy in 0..self.p {
            let row = (oy * self.p + dy) * self.w + ox * self.p;
            for (dx, &v) in plane[row..row + self.p].iter().enumerate() {
                if v > best_v {
                    best_v = v;
                    best = row + dx;
                }
            }
        }
        best
    }

    /// Plain-slice forward; `out` must hold `N · (H/p) · (W/p)` values.
    pub fn run(&self, input: &[f32], out: &mut [f32]) {
        let (oh, ow) = (self.h / self.p, self.w / self.p);
        for n in 0..self.n {
            let plane = &input[n * self.h * self.w..(n + 1) * self.h * self.w];
            for oy in 0..oh {
                for ox in 0..ow {
                    out[(n * oh + oy) * ow + ox] = plane[self.argmax(plane, oy, ox)];
                }
            }
        }
    }

    fn check(&self) -> Result<()> {
        if self.p == 0 || !self.h.is_multiple_of(self.p) || !self.w.is_multiple_of(self.p) {
            return Err(Error::Msg(format!("max_pool: {}×{} is not a multiple of {}", self.h, self.w, self.p)));
        }
        Ok(())
    }
}

impl CustomOp1 for MaxPool {
    fn name(&self) -> &'static str {
        "max_pool"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        self.check()?;
        let input = f32_data(storage, layout, "max_pool")?;
        check_len(input, self.n * self.h * self.w, "max_pool")?;
        let (oh, ow) = (self.h / self.p, self.w / self.p);
        let mut out = vec![0f32; self.n * oh * ow];
        self.run(input, &mut out);
        Ok((CpuStorage::F32(out), Shape::from((self.n, oh, ow))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let g = arg
            .contiguous()?
            .apply_op2_no_bwd(&grad_res.contiguous()?, &MaxPoolBackward(*self))?
            .reshape(arg.shape())?;
        Ok(Some(g))
    }
}

/// Backward of [`MaxPool`]: each window's gradient goes to its first maximum.
#[derive(Debug, Clone, Copy)]
struct MaxPoolBackward(MaxPool);

impl CustomOp2 for MaxPoolBackward {
    fn name(&self) -> &'static str {
        "max_pool_backward"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let p = self.0;
        p.check()?;
        let input = f32_data(s1, l1, "max_pool_backward")?;
        let grad = f32_data(s2, l2, "max_pool_backward")?;
        let (oh, ow) = (p.h / p.p, p.w / p.p);
        check_len(input, p.n * p.h * p.w, "max_pool_backward")?;
        check_len(grad, p.n * oh * ow, "max_pool_backward")?;
        let mut out = vec![0f32; p.n * p.h * p.w];
        for n in 0..p.n {
            let plane = &input[n * p.h * p.w..(n + 1) * p.h * p.w];
            let dst = &mut out[n * p.h * p.w..(n + 1) * p.h * p.w];
            for oy in 0..oh {
                for ox in 0..ow {
                    dst[p.argmax(plane, oy, ox)] += grad[(n * oh + oy) * ow + ox];
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((p.n, p.h, p.w))))
    }
}

/// Runs `f` on a contiguous f32 CPU tensor's values without copying them out.
pub(crate) fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let (storage, layout) = t.storage_and_layout();
    let (a, b) = layout.contiguous_offsets().ok_or_else(|| Error::Msg("expected a contiguous tensor".into()))?;
    match &*storage {
        candle_core::Storage::Cpu(CpuStorage::F32(v)) => {
            v.get(a..b).map(f).ok_or_else(|| Error::Msg("tensor layout out of bounds".into()))
        }
        _ => Err(Error::Msg("expected an f32 CPU tensor".into())),
    }
}

/// conv1 with bias and ReLU over a constant im2col: `(w [O, K], b [O])` →
/// `relu(w · cols + b)` `[O, N]`.
///
/// One graph node instead of four (matmul, broadcast add, ReLU and their gradients'
/// zero-and-add buffers of `O·N` values each), and no gradient for the constant image.
#[derive(Debug, Clone)]
pub struct Conv1 {
    /// The im2col of the (constant) images, `[K, N]`.
    pub cols: Tensor,
}

impl CustomOp2 for Conv1 {
    fn name(&self) -> &'static str {
        "conv1_bias_relu"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (k, n) = self.cols.dims2()?;
        let w = f32_data(s1, l1, "conv1")?;
        let b = f32_data(s2, l2, "conv1")?;
        let o = b.len();
        check_len(w, o * k, "conv1")?;
        let y = Tensor::from_slice(w, (o, k), self.cols.device())?.matmul(&self.cols)?;
        let mut out = with_f32(&y, <[f32]>::to_vec)?;
        for (row, bias) in out.chunks_exact_mut(n).zip(b) {
            for v in row {
                *v = (*v + bias).max(0.0);
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((o, n))))
    }

    fn bwd(&self, _w: &Tensor, _b: &Tensor, res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (o, n) = res.dims2()?;
        let grad = grad.contiguous()?;
        let masked = with_f32(res, |r| {
            with_f32(&grad, |g| r.iter().zip(g).map(|(r, g)| if *r > 0.0 { *g } else { 0.0 }).collect::<Vec<f32>>())
        })??;
        let db: Vec<f32> = masked.chunks_exact(n).map(|row| row.iter().sum()).collect();
        let gm = Tensor::from_vec(masked, (o, n), res.device())?;
        let dw = gm.matmul(&self.cols.t()?)?;
        Ok((Some(dw), Some(Tensor::from_vec(db, o, res.device())?)))
    }
}
