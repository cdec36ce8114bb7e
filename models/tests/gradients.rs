//! Gradient checks: every parameter receives a gradient, and the custom conv/pool ops'
//! gradients agree with finite differences.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use candle_core::{Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tandem_models::GuidanceNet;
use tandem_models::ops::{Im2Col, MaxPool};
use tandem_models::train::batch_loss;

#[test]
fn every_parameter_gets_a_nonzero_gradient() {
    let cfg = common::small_config();
    let conv = common::conventions_for(&cfg);
    let net = GuidanceNet::new(&cfg, 3, &Device::Cpu).unwrap();
    let samples = common::synthetic_samples(4, cfg.image_side, &[5], 11);
    let loss = batch_loss(&net, &samples, &conv).unwrap();
    let grads = loss.backward().unwrap();
    for (name, var) in net.vars() {
        let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("no gradient for {name}"));
        let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(norm > 0.0 && norm.is_finite(), "{name}: gradient norm {norm}");
    }
}

/// Central finite differences of `f` at `x` for a few coordinates, against autograd.
fn check_fd(x0: &[f32], shape: &[usize], f: &dyn Fn(&Tensor) -> Tensor, seed: u64) {
    let dev = Device::Cpu;
    let x = Var::from_tensor(&Tensor::from_slice(x0, shape, &dev).unwrap()).unwrap();
    let y = f(x.as_tensor());
    let grads = y.backward().unwrap();
    let g = grads.get(x.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let eps = 1e-2f32;
    for _ in 0..40 {
        let i = rng.random_range(0..x0.len());
        let eval = |d: f32| {
            let mut v = x0.to_vec();
            v[i] += d;
            f64::from(f(&Tensor::from_slice(&v, shape, &dev).unwrap()).to_scalar::<f32>().unwrap())
        };
        let fd = (eval(eps) - eval(-eps)) / (2.0 * f64::from(eps));
        assert!(
            (fd - f64::from(g[i])).abs() < 1e-2,
            "coordinate {i}: finite difference {fd}, autograd {} (seed {seed})",
            g[i]
        );
    }
}

#[test]
fn max_pool_gradient_matches_finite_differences_on_the_papers_crop() {
    // conv2's 26×26 output is cropped to 24×24 before the 4×4 pool (the paper's shape).
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (n, s) = (3, 24);
    // Well-separated values, so that ±eps never changes which element is the maximum.
    let mut x: Vec<f32> = (0..n * s * s).map(|i| i as f32 * 0.05).collect();
    for i in (1..x.len()).rev() {
        let j = rng.random_range(0..=i);
        x.swap(i, j);
    }
    let w: Vec<f32> = (0..n * 36).map(|_| rng.random_range(-1.0..1.0)).collect();
    let wt = Tensor::from_slice(&w, (n, 6, 6), &Device::Cpu).unwrap();
    let f =
        move |x: &Tensor| x.apply_op1(MaxPool { n, h: s, w: s, p: 4 }).unwrap().mul(&wt).unwrap().sum_all().unwrap();
    check_fd(&x, &[n, s, s], &f, 5);
}

#[test]
fn im2col_conv_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let (c, b, h, k, o) = (2, 2, 7, 3, 3);
    let ho = h + 1 - k;
    let x: Vec<f32> = (0..c * b * h * h).map(|_| rng.random_range(-1.0..1.0)).collect();
    let w: Vec<f32> = (0..o * c * k * k).map(|_| rng.random_range(-1.0..1.0)).collect();
    let r: Vec<f32> = (0..o * b * ho * ho).map(|_| rng.random_range(-1.0..1.0)).collect();
    let dev = Device::Cpu;
    let wt = Tensor::from_slice(&w, (o, c * k * k), &dev).unwrap();
    let rt = Tensor::from_slice(&r, (o, b * ho * ho), &dev).unwrap();
    let f = move |x: &Tensor| {
        let cols = x.apply_op1(Im2Col { c, b, h, w: h, k }).unwrap();
        wt.matmul(&cols).unwrap().mul(&rt).unwrap().sum_all().unwrap()
    };
    check_fd(&x, &[c, b, h, h], &f, 6);
}

#[test]
fn im2col_conv_equals_candle_conv2d() {
    // Reference: candle's own conv2d on [B, C, H, W]; ours works on [C, B, H, W].
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (c, b, h, k, o) = (3, 2, 9, 3, 4);
    let ho = h + 1 - k;
    let dev = Device::Cpu;
    let x: Vec<f32> = (0..c * b * h * h).map(|_| rng.random_range(-1.0..1.0)).collect();
    let w: Vec<f32> = (0..o * c * k * k).map(|_| rng.random_range(-1.0..1.0)).collect();
    let xt = Tensor::from_slice(&x, (c, b, h, h), &dev).unwrap();
    let wt = Tensor::from_slice(&w, (o, c, k, k), &dev).unwrap();
    let ours = wt
        .reshape((o, c * k * k))
        .unwrap()
        .matmul(&xt.apply_op1(Im2Col { c, b, h, w: h, k }).unwrap())
        .unwrap()
        .reshape((o, b, ho, ho))
        .unwrap()
        .transpose(0, 1)
        .unwrap();
    let reference = xt.transpose(0, 1).unwrap().contiguous().unwrap().conv2d(&wt, 0, 1, 1, 1).unwrap();
    let diff = (ours - reference).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(diff < 1e-5, "max difference {diff}");
}

#[test]
fn fused_adam_matches_candle_adamw_without_decay() {
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};
    use tandem_models::adam::{Adam, AdamParams};
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let init: Vec<f32> = (0..50).map(|_| rng.random_range(-1.0..1.0)).collect();
    let target =
        Tensor::from_vec((0..50).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<_>>(), 50, &dev).unwrap();
    let a = Var::from_tensor(&Tensor::from_slice(&init, 50, &dev).unwrap()).unwrap();
    let b = Var::from_tensor(&Tensor::from_slice(&init, 50, &dev).unwrap()).unwrap();
    let mut ours = Adam::new(vec![a.clone()], AdamParams { lr: 0.05, ..Default::default() }).unwrap();
    let mut reference =
        AdamW::new(vec![b.clone()], ParamsAdamW { lr: 0.05, weight_decay: 0.0, ..Default::default() }).unwrap();
    for _ in 0..5 {
        ours.backward_step(&(a.as_tensor() - &target).unwrap().sqr().unwrap().sum_all().unwrap()).unwrap();
        reference.backward_step(&(b.as_tensor() - &target).unwrap().sqr().unwrap().sum_all().unwrap()).unwrap();
    }
    let diff = (a.as_tensor() - b.as_tensor()).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(diff < 1e-5, "max difference {diff} (f32 rounding differs: candle scales in f64)");
}

#[test]
fn winograd_conv_equals_candle_conv2d() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (c, b, s, o) = (3, 2, 10, 4);
    let dev = Device::Cpu;
    let x: Vec<f32> = (0..c * b * s * s).map(|_| rng.random_range(-1.0..1.0)).collect();
    let w: Vec<f32> = (0..o * c * 9).map(|_| rng.random_range(-1.0..1.0)).collect();
    let xt = Tensor::from_slice(&x, (c, b, s, s), &dev).unwrap();
    let wt = Tensor::from_slice(&w, (o, c, 3, 3), &dev).unwrap();
    let ours = tandem_models::winograd::conv3x3(&xt, &wt)
        .unwrap()
        .reshape((o, b, s - 2, s - 2))
        .unwrap()
        .transpose(0, 1)
        .unwrap();
    let reference = xt.transpose(0, 1).unwrap().contiguous().unwrap().conv2d(&wt, 0, 1, 1, 1).unwrap();
    let diff = (ours - reference).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(diff < 1e-5, "max difference {diff}");
}

#[test]
fn winograd_conv_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let (c, b, s, o) = (2, 2, 8, 3);
    let dev = Device::Cpu;
    let x: Vec<f32> = (0..c * b * s * s).map(|_| rng.random_range(-1.0..1.0)).collect();
    let w: Vec<f32> = (0..o * c * 9).map(|_| rng.random_range(-1.0..1.0)).collect();
    let r: Vec<f32> = (0..o * b * (s - 2) * (s - 2)).map(|_| rng.random_range(-1.0..1.0)).collect();
    let rt = Tensor::from_slice(&r, (o, b * (s - 2) * (s - 2)), &dev).unwrap();
    let wt = Tensor::from_slice(&w, (o, c, 3, 3), &dev).unwrap();
    let (rt2, xt) = (rt.clone(), Tensor::from_slice(&x, (c, b, s, s), &dev).unwrap());
    // With respect to the input…
    let f = move |x: &Tensor| tandem_models::winograd::conv3x3(x, &wt).unwrap().mul(&rt).unwrap().sum_all().unwrap();
    check_fd(&x, &[c, b, s, s], &f, 10);
    // …and to the kernel.
    let g = move |w: &Tensor| tandem_models::winograd::conv3x3(&xt, w).unwrap().mul(&rt2).unwrap().sum_all().unwrap();
    check_fd(&w, &[o, c, 3, 3], &g, 11);
}

#[test]
fn fused_conv2_pool_equals_unfused_forward_and_gradients() {
    use tandem_models::winograd::{Conv2Pool, WinogradShape, conv3x3, transform_kernel};
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let (c, b, s, o, p) = (3, 2, 10, 4, 4);
    let r = s - 2;
    let dev = Device::Cpu;
    let x0: Vec<f32> = (0..c * b * s * s).map(|_| rng.random_range(-1.0..1.0)).collect();
    let w0: Vec<f32> = (0..o * c * 9).map(|_| rng.random_range(-1.0..1.0)).collect();
    let wr: Vec<f32> = (0..o * b * (r / p) * (r / p)).map(|_| rng.random_range(-1.0..1.0)).collect();
    let rt = Tensor::from_slice(&wr, (o, b * (r / p) * (r / p)), &dev).unwrap();
    let run = |fused: bool| {
        let x = Var::from_tensor(&Tensor::from_slice(&x0, (c, b, s, s), &dev).unwrap()).unwrap();
        let w = Var::from_tensor(&Tensor::from_slice(&w0, (o, c, 3, 3), &dev).unwrap()).unwrap();
        let pooled = if fused {
            let u = transform_kernel(w.as_tensor()).unwrap();
            x.as_tensor().apply_op2(&u, Conv2Pool::new(WinogradShape { c, b, r }, o, p)).unwrap()
        } else {
            conv3x3(x.as_tensor(), w.as_tensor())
                .unwrap()
                .apply_op1(MaxPool { n: o * b, h: r, w: r, p })
                .unwrap()
                .reshape((o, b * (r / p) * (r / p)))
                .unwrap()
        };
        let loss = pooled.mul(&rt).unwrap().sum_all().unwrap();
        let g = loss.backward().unwrap();
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        (flat(&pooled), flat(g.get(x.as_tensor()).unwrap()), flat(g.get(w.as_tensor()).unwrap()))
    };
    let (a, b_) = (run(true), run(false));
    let maxdiff = |u: &[f32], v: &[f32]| u.iter().zip(v).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    assert!(maxdiff(&a.0, &b_.0) < 1e-5, "forward");
    assert!(maxdiff(&a.1, &b_.1) < 1e-5, "input gradient");
    assert!(maxdiff(&a.2, &b_.2) < 1e-4, "kernel gradient");
}

#[test]
fn fused_conv1_equals_unfused_forward_and_gradients() {
    use tandem_models::ops::Conv1;
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let (o, k, n) = (5, 9, 40);
    let dev = Device::Cpu;
    let cols =
        Tensor::from_vec((0..k * n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<_>>(), (k, n), &dev).unwrap();
    let w0: Vec<f32> = (0..o * k).map(|_| rng.random_range(-1.0..1.0)).collect();
    let b0: Vec<f32> = (0..o).map(|_| rng.random_range(-0.5..0.5)).collect();
    let r =
        Tensor::from_vec((0..o * n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<_>>(), (o, n), &dev).unwrap();
    let run = |fused: bool| {
        let w = Var::from_tensor(&Tensor::from_slice(&w0, (o, k), &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&Tensor::from_slice(&b0, o, &dev).unwrap()).unwrap();
        let y = if fused {
            w.as_tensor().apply_op2(b.as_tensor(), Conv1 { cols: cols.clone() }).unwrap()
        } else {
            w.matmul(&cols).unwrap().broadcast_add(&b.reshape((o, 1)).unwrap()).unwrap().relu().unwrap()
        };
        let g = y.mul(&r).unwrap().sum_all().unwrap().backward().unwrap();
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        (flat(&y), flat(g.get(w.as_tensor()).unwrap()), flat(g.get(b.as_tensor()).unwrap()))
    };
    let (a, b) = (run(true), run(false));
    let maxdiff = |u: &[f32], v: &[f32]| u.iter().zip(v).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    assert!(maxdiff(&a.0, &b.0) < 1e-5 && maxdiff(&a.1, &b.1) < 1e-5 && maxdiff(&a.2, &b.2) < 1e-5);
}
