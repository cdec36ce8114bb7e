//! Winograd F(2×2, 3×3) for conv2: 2.25× fewer multiplications than im2col + gemm.
//!
//! conv2 is most of GuidanceNet's arithmetic (10.6 M multiply-adds per sample of 11.6 M).
//! Winograd's minimal filtering (Lavin & Gray 2016) computes each 2×2 output tile from a 4×4
//! input tile with 16 products per channel pair instead of 36:
//! `Y = Aᵀ [ (G g Gᵀ) ⊙ (Bᵀ d B) ] A`. Summed over input channels, the element-wise
//! products become 16 independent matmuls `U[ξ] (O×C) · V[ξ] (C×tiles)` — one batched gemm.
//!
//! Layouts: input `[C, B, H, W]` with H = W = r + 2 (r even); `V`: `[16, C, B·P]`,
//! `M`: `[16, O, B·P]`, output `[O, B, r, r]`; P = (r/2)² tiles per image, tile index
//! `b·P + ty·(r/2) + tx`, ξ = 4i + j. The transforms are linear, and their custom ops'
//! backward passes are the transposed transforms, so gradients are exact.

use crate::ops::f32_data_len;
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

/// B·x, the adjoint of Bᵀ = [[1, 0, −1, 0], [0, 1, 1, 0], [0, −1, 1, 0], [0, 1, 0, −1]].
#[inline]
fn b(x: [f32; 4]) -> [f32; 4] {
    [x[0], x[1] - x[2] + x[3], x[2] + x[1] - x[0], -x[3]]
}

/// A·y: 2 → 4 (the adjoint of Aᵀ = [[1, 1, 1, 0], [0, 1, −1, −1]]).
#[inline]
fn a(y: [f32; 2]) -> [f32; 4] {
    [y[0], y[0] + y[1], y[0] - y[1], -y[1]]
}

/// G for the 3-tap filter: rows of the 4×3 matrix.
pub const G: [[f32; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];

/// The `[16, 9]` matrix that maps a flattened 3×3 kernel to its 4×4 transform `G g Gᵀ`.
pub fn kernel_transform_matrix() -> Vec<f32> {
    let mut m = vec![0f32; 16 * 9];
    for i in 0..4 {
        for j in 0..4 {
            for ky in 0..3 {
                for kx in 0..3 {
                    m[(i * 4 + j) * 9 + ky * 3 + kx] = G[i][ky] * G[j][kx];
                }
            }
        }
    }
    m
}

/// Sizes of one Winograd convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WinogradShape {
    /// Input channels.
    pub c: usize,
    /// Batch.
    pub b: usize,
    /// Output side r (even); the input side is r + 2.
    pub r: usize,
}

impl WinogradShape {
    fn side(&self) -> usize {
        self.r + 2
    }
    fn tiles(&self) -> usize {
        (self.r / 2) * (self.r / 2)
    }

    /// Input transform: `[C, B, r+2, r+2]` → `V` `[16, C, B·P]`.
    ///
    /// Per tile row: Bᵀ across the four input rows (whole rows at once), then each result
    /// row is split into even and odd columns, so that B across a tile's columns becomes
    /// four shifted slice operations over all tiles of the row.
    pub fn input(&self, d: &[f32], v: &mut [f32]) {
        let (s, t, p) = (self.side(), self.r / 2, self.tiles());
        let bp = self.b * p;
        let cbp = self.c * bp;
        let half = s / 2; // t + 1
        let mut rows = vec![0f32; 4 * s];
        let mut even = vec![0f32; half];
        let mut odd = vec![0f32; half];
        for c in 0..self.c {
            for bi in 0..self.b {
                let plane = &d[(c * self.b + bi) * s * s..][..s * s];
                for ty in 0..t {
                    let r = |a: usize| &plane[(2 * ty + a) * s..][..s];
                    bt_rows([r(0), r(1), r(2), r(3)], &mut rows, s);
                    for (i, row) in rows.chunks_exact(s).enumerate() {
                        for (k, pair) in row.chunks_exact(2).enumerate() {
                            even[k] = pair[0];
                            odd[k] = pair[1];
                        }
                        let (e0, e1) = (&even[..t], &even[1..=t]);
                        let (o0, o1) = (&odd[..t], &odd[1..=t]);
                        let base = c * bp + bi * p + ty * t;
                        let xi = &mut v[i * 4 * cbp..(i + 1) * 4 * cbp];
                        let (v0, rest) = xi.split_at_mut(cbp);
                        let (v1, rest) = rest.split_at_mut(cbp);
                        let (v2, v3) = rest.split_at_mut(cbp);
                        let outs = (
                            &mut v0[base..base + t],
                            &mut v1[base..base + t],
                            &mut v2[base..base + t],
                            &mut v3[base..base + t],
                        );
                        let ins = e0.iter().zip(e1).zip(o0).zip(o1);
                        let dsts =
                            outs.0.iter_mut().zip(outs.1.iter_mut()).zip(outs.2.iter_mut()).zip(outs.3.iter_mut());
                        for ((((a0, a1), a2), a3), (((x0, x2), x1), x3)) in dsts.zip(ins) {
                            // tile columns (x0, x1, x2, x3) = (even k, odd k, even k+1, odd k+1)
                            *a0 = x0 - x2;
                            *a1 = x1 + x2;
                            *a2 = x2 - x1;
                            *a3 = x1 - x3;
                        }
                    }
                }
            }
        }
    }

    /// Adjoint of [`Self::input`]: `dV` → `d(input)` (accumulated over overlapping tiles).
    pub fn input_adjoint(&self, dv: &[f32], dd: &mut [f32]) {
        let (s, t, p) = (self.side(), self.r / 2, self.tiles());
        let bp = self.b * p;
        for c in 0..self.c {
            for bi in 0..self.b {
                let plane = &mut dd[(c * self.b + bi) * s * s..][..s * s];
                for ty in 0..t {
                    for tx in 0..t {
                        let tile = bi * p + ty * t + tx;
                        let mut tmp = [[0f32; 4]; 4];
                        for (i, row) in tmp.iter_mut().enumerate() {
                            let x = [0, 1, 2, 3].map(|j| dv[((i * 4 + j) * self.c + c) * bp + tile]);
                            *row = b(x);
                        }
                        for col in 0..4 {
                            let colv = b([tmp[0][col], tmp[1][col], tmp[2][col], tmp[3][col]]);
                            for (row, val) in colv.iter().enumerate() {
                                plane[(2 * ty + row) * s + 2 * tx + col] += *val;
                            }
                        }
                    }
                }
            }
        }
    }

    /// Output transform: `M` `[16, O, B·P]` → `[O, B, r, r]`.
    ///
    /// Vectorised over tiles: Aᵀ M A is row additions over the 16 rows of `B·P` values,
    /// then the four outputs of each tile are scattered into place.
    pub fn output(&self, o: usize, m: &[f32], y: &mut [f32]) {
        let (r, t, p) = (self.r, self.r / 2, self.tiles());
        let bp = self.b * p;
        let mut s = vec![0f32; 8 * bp]; // (Aᵀ M)[p·4 + j][tile]
        let mut out = vec![0f32; 4 * bp]; // y[p·2 + q][tile]
        for oc in 0..o {
            let row = |i: usize, j: usize| &m[((i * 4 + j) * o + oc) * bp..][..bp];
            for j in 0..4 {
                let (m0, m1, m2, m3) = (row(0, j), row(1, j), row(2, j), row(3, j));
                let (s0, s1) = s.split_at_mut(4 * bp);
                let s0 = &mut s0[j * bp..(j + 1) * bp];
                let s1 = &mut s1[j * bp..(j + 1) * bp];
                for (k, (a, b)) in s0.iter_mut().zip(s1.iter_mut()).enumerate() {
                    *a = m0[k] + m1[k] + m2[k];
                    *b = m1[k] - m2[k] - m3[k];
                }
            }
            for pr in 0..2 {
                let sr = |j: usize| &s[(pr * 4 + j) * bp..][..bp];
                let (x0, x1, x2, x3) = (sr(0), sr(1), sr(2), sr(3));
                let (o0, o1) = out.split_at_mut((pr * 2 + 1) * bp);
                let o0 = &mut o0[pr * 2 * bp..];
                let o1 = &mut o1[..bp];
                for (k, (a, b)) in o0.iter_mut().zip(o1.iter_mut()).enumerate() {
                    *a = x0[k] + x1[k] + x2[k];
                    *b = x1[k] - x2[k] - x3[k];
                }
            }
            for bi in 0..self.b {
                let plane = &mut y[(oc * self.b + bi) * r * r..][..r * r];
                for ty in 0..t {
                    for pr in 0..2 {
                        let q0 = &out[(pr * 2) * bp + bi * p + ty * t..][..t];
                        let q1 = &out[(pr * 2 + 1) * bp + bi * p + ty * t..][..t];
                        let row = &mut plane[(2 * ty + pr) * r..][..r];
                        for (pair, (a, b)) in row.chunks_exact_mut(2).zip(q0.iter().zip(q1)) {
                            pair[0] = *a;
                            pair[1] = *b;
                        }
                    }
                }
            }
        }
    }

    /// Adjoint of [`Self::output`]: `dY` → `dM`, vectorised over tiles like the forward.
    pub fn output_adjoint(&self, o: usize, dy: &[f32], dm: &mut [f32]) {
        let (r, t, p) = (self.r, self.r / 2, self.tiles());
        let bp = self.b * p;
        let obp = o * bp;
        let mut g = vec![0f32; 4 * bp]; // g[p·2 + q][tile] = dY[2ty + p][2tx + q]
        for oc in 0..o {
            for bi in 0..self.b {
                let plane = &dy[(oc * self.b + bi) * r * r..][..r * r];
                for (pq, grow) in g.chunks_exact_mut(bp).enumerate() {
                    let (pr, q) = (pq / 2, pq % 2);
                    for ty in 0..t {
                        let src = &plane[(2 * ty + pr) * r + q..][..2 * t - 1];
                        let dst = &mut grow[bi * p + ty * t..][..t];
                        for (d, x) in dst.iter_mut().zip(src.iter().step_by(2)) {
                            *d = *x;
                        }
                    }
                }
            }
            let (y00, rest) = g.split_at(bp);
            let (y01, rest) = rest.split_at(bp);
            let (y10, y11) = rest.split_at(bp);
            // dM[i][j] = (A · dY · Aᵀ)[i][j] with A·y = [y0, y0 + y1, y0 − y1, −y1].
            for (k, (((u00, u01), u10), u11)) in y00.iter().zip(y01).zip(y10).zip(y11).enumerate() {
                let rows = [a([*u00, *u01]), a([*u10, *u11])];
                for j in 0..4 {
                    let col = a([rows[0][j], rows[1][j]]);
                    for (i, v) in col.iter().enumerate() {
                        dm[(i * 4 + j) * obp + oc * bp + k] = *v;
                    }
                }
            }
        }
    }
}

/// Bᵀ applied across four rows of `n` values: `out` receives the four result rows.
fn bt_rows(x: [&[f32]; 4], out: &mut [f32], n: usize) {
    let (o0, rest) = out.split_at_mut(n);
    let (o1, rest) = rest.split_at_mut(n);
    let (o2, o3) = rest.split_at_mut(n);
    let [x0, x1, x2, x3] = x;
    for (((((((a0, a1), a2), a3), y0), y1), y2), y3) in
        o0.iter_mut().zip(o1.iter_mut()).zip(o2.iter_mut()).zip(o3.iter_mut()).zip(x0).zip(x1).zip(x2).zip(x3)
    {
        *a0 = y0 - y2;
        *a1 = y1 + y2;
        *a2 = y2 - y1;
        *a3 = y1 - y3;
    }
}

/// Custom op: the input transform (its backward is [`WinogradShape::input_adjoint`]).
#[derive(Debug, Clone, Copy)]
pub struct WinogradInput(pub WinogradShape);

/// Custom op: the output transform for `o` output channels.
#[derive(Debug, Clone, Copy)]
pub struct WinogradOutput(pub WinogradShape, pub usize);

#[derive(Debug, Clone, Copy)]
struct WinogradInputAdjoint(WinogradShape);

#[derive(Debug, Clone, Copy)]
struct WinogradOutputAdjoint(WinogradShape, usize);

impl CustomOp1 for WinogradInput {
    fn name(&self) -> &'static str {
        "winograd_input"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let w = self.0;
        let d = f32_data_len(s, l, self.name(), w.c * w.b * w.side() * w.side())?;
        let mut v = vec![0f32; 16 * w.c * w.b * w.tiles()];
        w.input(d, &mut v);
        Ok((CpuStorage::F32(v), Shape::from((16, w.c, w.b * w.tiles()))))
    }
    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let g = grad.contiguous()?.apply_op1_no_bwd(&WinogradInputAdjoint(self.0))?;
        Ok(Some(g.reshape(arg.shape())?))
    }
}

impl CustomOp1 for WinogradInputAdjoint {
    fn name(&self) -> &'static str {
        "winograd_input_adjoint"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let w = self.0;
        let dv = f32_data_len(s, l, self.name(), 16 * w.c * w.b * w.tiles())?;
        let mut dd = vec![0f32; w.c * w.b * w.side() * w.side()];
        w.input_adjoint(dv, &mut dd);
        Ok((CpuStorage::F32(dd), Shape::from((w.c, w.b, w.side(), w.side()))))
    }
}

impl CustomOp1 for WinogradOutput {
    fn name(&self) -> &'static str {
        "winograd_output"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (w, o) = (self.0, self.1);
        let m = f32_data_len(s, l, self.name(), 16 * o * w.b * w.tiles())?;
        let mut y = vec![0f32; o * w.b * w.r * w.r];
        w.output(o, m, &mut y);
        Ok((CpuStorage::F32(y), Shape::from((o, w.b * w.r * w.r))))
    }
    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let g = grad.contiguous()?.apply_op1_no_bwd(&WinogradOutputAdjoint(self.0, self.1))?;
        Ok(Some(g.reshape(arg.shape())?))
    }
}

impl CustomOp1 for WinogradOutputAdjoint {
    fn name(&self) -> &'static str {
        "winograd_output_adjoint"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (w, o) = (self.0, self.1);
        let dy = f32_data_len(s, l, self.name(), o * w.b * w.r * w.r)?;
        let mut dm = vec![0f32; 16 * o * w.b * w.tiles()];
        w.output_adjoint(o, dy, &mut dm);
        Ok((CpuStorage::F32(dm), Shape::from((16, o, w.b * w.tiles()))))
    }
}

/// A 3×3, stride-1, unpadded convolution of `x` (`[C, B, r+2, r+2]`, r even) with
/// `w` (`[O, C, 3, 3]`), without bias, by Winograd F(2×2, 3×3): `[O, B·r·r]`. Differentiable
/// in both arguments.
pub fn conv3x3(x: &Tensor, w: &Tensor) -> Result<Tensor> {
    let (c, b, s, s2) = x.dims4()?;
    let (o, wc, kh, kw) = w.dims4()?;
    if s != s2 || s < 4 || s % 2 != 0 || wc != c || kh != 3 || kw != 3 {
        candle_core::bail!("winograd conv3x3: input {:?} / kernel {:?} unsupported", x.dims(), w.dims());
    }
    let shape = WinogradShape { c, b, r: s - 2 };
    let v = x.contiguous()?.apply_op1(WinogradInput(shape))?;
    let u = transform_kernel(w)?;
    u.matmul(&v)?.apply_op1(WinogradOutput(shape, o))
}

/// `G g Gᵀ` for every (output, input) channel pair: `[O, C, 3, 3]` → `[16, O, C]`.
pub fn transform_kernel(w: &Tensor) -> Result<Tensor> {
    let (o, c, _, _) = w.dims4()?;
    let gg = Tensor::from_vec(kernel_transform_matrix(), (16, 9), w.device())?;
    w.reshape((o * c, 9))?.matmul(&gg.t()?)?.reshape((o, c, 16))?.permute((2, 0, 1))?.contiguous()
}

/// What [`Conv2Pool`]'s forward keeps for its backward.
#[derive(Debug)]
struct Conv2PoolCache {
    /// The input transform `V`, `[16, C, B·P]`.
    v: Tensor,
    /// For each pooled output (in `[O, B, r/p, r/p]` order), the (row, column) of its
    /// maximum within its r×r plane.
    argmax: Vec<[u32; 2]>,
}

/// conv2 (Winograd, without bias) fused with the max-pool: `(x [C, B·(r+2)²], U [16, O, C])`
/// → `[O, B·(r/p)²]`.
///
/// Fusing keeps the large intermediates (`V`, `M`, the conv output) out of candle's graph:
/// candle's backward materialises a zero tensor and an addition for every graph node's
/// gradient, which for these 4–15 MB tensors cost more than the arithmetic. The pool's
/// gradient goes to the first maximum of each window (like PyTorch), and is pushed through
/// the output transform sparsely, straight from the pooled gradient.
#[derive(Debug)]
pub struct Conv2Pool {
    shape: WinogradShape,
    o: usize,
    pool: usize,
    cache: std::sync::Mutex<Option<Conv2PoolCache>>,
}

impl Conv2Pool {
    /// A fused op for `shape`, `o` output channels and a `pool`×`pool` pool (r % pool == 0).
    pub fn new(shape: WinogradShape, o: usize, pool: usize) -> Self {
        Self { shape, o, pool, cache: std::sync::Mutex::new(None) }
    }

    fn compute(&self, x: &[f32], u: &[f32]) -> Result<(Vec<f32>, Conv2PoolCache)> {
        let w = self.shape;
        let (o, c, r, p) = (self.o, w.c, w.r, self.pool);
        let bp = w.b * w.tiles();
        let mut v = vec![0f32; 16 * c * bp];
        w.input(x, &mut v);
        let v = Tensor::from_vec(v, (16, c, bp), &candle_core::Device::Cpu)?;
        let ut = Tensor::from_slice(u, (16, o, c), &candle_core::Device::Cpu)?;
        let m = ut.matmul(&v)?;
        let mut y = vec![0f32; o * w.b * r * r];
        with_f32(&m, |m| w.output(o, m, &mut y))?;
        let pool = crate::ops::MaxPool { n: o * w.b, h: r, w: r, p };
        let ps = r / p;
        let mut out = Vec::with_capacity(o * w.b * ps * ps);
        let mut argmax = Vec::with_capacity(o * w.b * ps * ps);
        for plane in y.chunks_exact(r * r) {
            for oy in 0..ps {
                for ox in 0..ps {
                    let i = pool.argmax(plane, oy, ox);
                    out.push(plane[i]);
                    argmax.push([(i / r) as u32, (i % r) as u32]);
                }
            }
        }
        Ok((out, Conv2PoolCache { v, argmax }))
    }
}

use crate::ops::with_f32;

impl candle_core::CustomOp2 for Conv2Pool {
    fn name(&self) -> &'static str {
        "conv2_pool"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let w = self.shape;
        let x = f32_data_len(s1, l1, self.name(), w.c * w.b * w.side() * w.side())?;
        let u = f32_data_len(s2, l2, self.name(), 16 * self.o * w.c)?;
        let (out, cache) = self.compute(x, u)?;
        let ps = w.r / self.pool;
        if let Ok(mut slot) = self.cache.lock() {
            *slot = Some(cache);
        }
        Ok((CpuStorage::F32(out), Shape::from((self.o, w.b * ps * ps))))
    }

    fn bwd(&self, x: &Tensor, u: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let w = self.shape;
        let (o, r) = (self.o, w.r);
        let cached = self.cache.lock().ok().and_then(|mut s| s.take());
        let cache = match cached {
            Some(c) => c,
            None => {
                let (xv, uv) = (x.flatten_all()?.to_vec1::<f32>()?, u.flatten_all()?.to_vec1::<f32>()?);
                self.compute(&xv, &uv)?.1
            }
        };
        let g = grad.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        if g.len() != cache.argmax.len() {
            candle_core::bail!("conv2_pool backward: gradient size mismatch");
        }
        // dM = adjoint of the output transform, applied only where the pool routed gradient.
        let (t, p) = (r / 2, w.tiles());
        let bp = w.b * p;
        let obp = o * bp;
        let mut dm = vec![0f32; 16 * obp];
        let per_plane = (r / self.pool) * (r / self.pool);
        let planes = g.chunks_exact(per_plane).zip(cache.argmax.chunks_exact(per_plane));
        for (n, (gp, ap)) in planes.enumerate() {
            let (oc, bi) = (n / w.b, n % w.b);
            let base = oc * bp + bi * p;
            for (&gi, &[yy, xx]) in gp.iter().zip(ap) {
                if gi == 0.0 {
                    continue;
                }
                let (yy, xx) = (yy as usize, xx as usize);
                let tile = base + (yy / 2) * t + xx / 2;
                let ai = a(if yy % 2 == 0 { [gi, 0.0] } else { [0.0, gi] });
                let aj = a(if xx % 2 == 0 { [1.0, 0.0] } else { [0.0, 1.0] });
                for (i, ri) in ai.iter().enumerate() {
                    for (j, cj) in aj.iter().enumerate() {
                        dm[(i * 4 + j) * obp + tile] += ri * cj;
                    }
                }
            }
        }
        let dm = Tensor::from_vec(dm, (16, o, bp), grad.device())?;
        let u = u.detach();
        let du = dm.matmul(&cache.v.t()?)?; // [16, O, C]
        let dv = u.t()?.matmul(&dm)?.contiguous()?; // [16, C, B·P]
        let dx = dv.apply_op1_no_bwd(&WinogradInputAdjoint(w))?.reshape(x.shape())?;
        Ok((Some(dx), Some(du)))
    }
}
