//! The training graph's hand-fused bidirectional LSTM equals two `candle_nn` LSTMs (the
//! reverse one stepped over reversed time), so the weight names and gate order are
//! PyTorch's `nn.LSTM(bidirectional=True)`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use candle_nn::rnn::{Direction, LSTMConfig, RNN, lstm};
use std::collections::HashMap;
use tandem_models::GuidanceNet;
use tandem_models::batch::{Batch, EncodedItem, ImageRef};
use tandem_models::features::encode_path;

#[test]
fn fused_lstm_equals_candle_nn_lstm() {
    let cfg = common::small_config();
    let conv = common::conventions_for(&cfg);
    let dev = Device::Cpu;
    let net = GuidanceNet::new(&cfg, 13, &dev).unwrap();
    let samples = common::synthetic_samples(3, cfg.image_side, &[5], 8);
    let items: Vec<EncodedItem<'_>> = samples
        .iter()
        .map(|s| {
            let world: Vec<[f64; 2]> = s.path.iter().map(|p| [f64::from(p[0]) * 1.3, f64::from(p[1]) - 0.5]).collect();
            EncodedItem {
                image: ImageRef::U8(&s.image),
                theta0: f64::from(s.theta0),
                positions: encode_path(&world, 0.2, &conv),
                targets: vec![],
                profile: vec![],
            }
        })
        .collect();
    let batch = Batch::new(&items, &cfg, &conv, &dev).unwrap();
    let ours = net.forward(&batch).unwrap(); // [T, B, 2]

    // Reference: z_t = [f, steps_t] batch-first, two candle_nn LSTMs, linear head.
    let f = net.features(&batch).unwrap(); // [B, F]
    let (t, b) = (batch.t, batch.b);
    let steps = batch.steps.transpose(0, 1).unwrap(); // [B, T, 4]
    let z = Tensor::cat(&[f.unsqueeze(1).unwrap().repeat((1, t, 1)).unwrap(), steps], 2).unwrap();
    let weights = net.pytorch_weights().unwrap();
    let tensors: HashMap<String, Tensor> = weights
        .iter()
        .filter_map(|(n, s, v)| {
            n.strip_prefix("lstm.").map(|k| (k.to_string(), Tensor::from_slice(v, s.as_slice(), &dev).unwrap()))
        })
        .collect();
    let vb = VarBuilder::from_tensors(tensors, DType::F32, &dev);
    let (inp, hid) = (cfg.lstm_input_len(), cfg.lstm_hidden);
    let fwd = lstm(inp, hid, LSTMConfig::default(), vb.clone()).unwrap();
    let rev = lstm(inp, hid, LSTMConfig { direction: Direction::Backward, ..Default::default() }, vb).unwrap();
    let hf: Vec<Tensor> = fwd.seq(&z).unwrap().iter().map(|s| s.h().clone()).collect();
    let mut state = rev.zero_state(b).unwrap();
    let mut hr = vec![None; t];
    for i in (0..t).rev() {
        state = rev.step(&z.narrow(1, i, 1).unwrap().squeeze(1).unwrap(), &state).unwrap();
        hr[i] = Some(state.h().clone());
    }
    let hr: Vec<Tensor> = hr.into_iter().map(Option::unwrap).collect();
    let h = Tensor::cat(&[Tensor::stack(&hf, 0).unwrap(), Tensor::stack(&hr, 0).unwrap()], 2).unwrap(); // [T, B, 2H]
    let head_w = net.vars().iter().find(|(n, _)| n == "head.weight").unwrap().1.as_tensor().clone();
    let head_b = net.vars().iter().find(|(n, _)| n == "head.bias").unwrap().1.as_tensor().clone();
    // The PyTorch-named export round-trips.
    let back = GuidanceNet::from_pytorch(
        &cfg,
        &weights.iter().map(|(n, s, v)| (n.clone(), Tensor::from_slice(v, s.as_slice(), &dev).unwrap())).collect(),
    )
    .unwrap();
    assert_eq!(back.pytorch_weights().unwrap(), weights);
    let reference = h
        .reshape((t * b, 2 * hid))
        .unwrap()
        .matmul(&head_w.t().unwrap())
        .unwrap()
        .broadcast_add(&head_b)
        .unwrap()
        .reshape((t, b, 2))
        .unwrap();
    let diff = (ours - reference).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(diff < 1e-5, "max difference {diff}");
}
