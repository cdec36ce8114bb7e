//! Measures batch-1 inference latency and training throughput on random data.
//!
//! `CARGO_TARGET_DIR=... cargo run --release -p tandem-models --example speed`
//! (set `RAYON_NUM_THREADS=1` to pin candle's gemm to one thread).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;
use tandem_models::config::GuidanceNetConfig;
use tandem_models::model_dir::{CARD_FORMAT, ModelCard, NamedWeights};
use tandem_models::params::init_params;
use tandem_models::{GuidanceModel, InputConventions, Sample, TrainConfig, TrainProgress, train};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    tandem_types::stats::quantile(sorted, p).unwrap_or(f64::NAN)
}

fn time_calls(n: usize, mut f: impl FnMut()) -> (f64, f64) {
    for _ in 0..n / 10 {
        f();
    }
    let t = tandem_types::stats::sorted_finite((0..n).map(|_| {
        let s = Instant::now();
        f();
        s.elapsed().as_secs_f64() * 1e3
    }));
    (percentile(&t, 0.5), percentile(&t, 0.95))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cfg = GuidanceNetConfig::default();
    let conv = InputConventions::default();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let weights: NamedWeights = init_params(&cfg, 1).into_iter().map(|(n, s, v)| (n, (s, v))).collect();
    let card = ModelCard {
        format: CARD_FORMAT.into(),
        architecture: cfg.clone(),
        input_conventions: conv.clone(),
        seed: 1,
        val_error_deg: None,
        val_loss: None,
        best_epoch: None,
        training: serde_json::Value::Null,
    };
    let model = GuidanceModel::from_weights(card, weights)?;
    let image: Vec<f32> = (0..cfg.image_len()).map(|_| if rng.random_bool(0.3) { 1.0 } else { 0.0 }).collect();
    let theta0: f64 = 0.7;
    let path6: Vec<[f64; 2]> =
        (0..6).map(|i| [3.0 + i as f64 * theta0.cos(), -2.0 + i as f64 * theta0.sin()]).collect();
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    println!("rayon threads: {threads}");
    let only = std::env::var("SPEED_ONLY").unwrap_or_default();
    if only != "train" {
        let (med, p95) = time_calls(2000, || {
            let _ = std::hint::black_box(model.predict(tandem_models::MapInput::Image(&image), theta0, &path6));
        });
        println!("inference T=6 (predict): median {med:.3} ms, p95 {p95:.3} ms");
        let (med1, p951) = time_calls(2000, || {
            let _ = std::hint::black_box(model.predict(tandem_models::MapInput::Image(&image), theta0, &path6[..1]));
        });
        println!("inference T=1 (predict): median {med1:.3} ms, p95 {p951:.3} ms");
        let (medc, p95c) = time_calls(2000, || {
            let _ = std::hint::black_box(model.image_features(&image));
        });
        println!("  of which CNN (image → f): median {medc:.3} ms, p95 {p95c:.3} ms");
        let f = model.image_features(&image)?;
        let nz = f.iter().filter(|v| **v != 0.0).count();
        println!("  f has {nz} of {} features non-zero (the LSTM projection reads only their weights)", f.len());
    }
    if only == "infer" {
        return Ok(());
    }

    // Training throughput: 500 random samples with T = 2..=6 (the paper's lengths), batch 25.
    let samples: Vec<Sample> = (0..500)
        .map(|_| {
            let t = rng.random_range(2..=6);
            let img: Vec<u8> = (0..cfg.image_len()).map(|_| if rng.random_bool(0.3) { 255 } else { 0 }).collect();
            let th: f64 = rng.random_range(-3.0..3.0);
            let world: Vec<[f64; 2]> = (0..t).map(|i| [i as f64 * th.cos(), i as f64 * th.sin()]).collect();
            let labels: Vec<f64> = (0..t).map(|i| th + 0.1 * i as f64).collect();
            Sample::from_world(img, th, &world, &labels)
        })
        .collect();
    let tc = TrainConfig { epochs: 3, seed: 1, ..Default::default() };
    let run = train(&tc, &samples, &[], &mut |p| {
        if let TrainProgress::Epoch(r) = p {
            println!("training epoch {}: {:.0} samples/s (batch 25, T 2..6)", r.epoch, r.samples_per_s);
        }
    })?;
    let best = run.history.iter().map(|r| r.samples_per_s).fold(0.0, f64::max);
    println!("training: best epoch {best:.0} samples/s");
    Ok(())
}
