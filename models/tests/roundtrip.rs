//! Save → load: the fast inference path gives the training graph's outputs; training is
//! deterministic for a seed and lowers the validation loss.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use candle_core::Device;
use tandem_models::batch::{Batch, EncodedItem, ImageRef};
use tandem_models::config::GuidanceNetConfig;
use tandem_models::features::StepMasks;
use tandem_models::features::{decode_bins, encode_path, image_from_u8};
use tandem_models::infer::step_profiles;
use tandem_models::train::{TrainConfig, batch_loss};
use tandem_models::{GuidanceModel, GuidanceNet, MapInput, TrainProgress, train};

fn compare_fast_and_graph(model: &GuidanceModel, image: &[f32], theta0: f64, path: &[[f64; 2]]) -> f32 {
    compare(model, MapInput::Image(image), theta0, path)
}

fn compare(model: &GuidanceModel, input: MapInput<'_>, theta0: f64, path: &[[f64; 2]]) -> f32 {
    let fast = model.predict_raw(input, theta0, path).unwrap();
    let net = model.to_net().unwrap();
    let (image, profile) = match input {
        MapInput::Image(image) => (image, vec![]),
        MapInput::Masks(masks) => (&[][..], step_profiles(masks, theta0, model.config())),
    };
    let item = EncodedItem {
        image: ImageRef::F32(image),
        theta0,
        positions: encode_path(path, theta0, model.conventions()),
        targets: vec![],
        profile,
    };
    let batch = Batch::new(&[item], model.config(), model.conventions(), &Device::Cpu).unwrap();
    let mut graph = net.forward(&batch).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    if model.config().output_bins > 0 {
        // A binned head's scores, decoded as the fast path decodes them.
        graph = graph.chunks_exact(model.config().output_bins).flat_map(decode_bins).collect();
    }
    assert_eq!(graph.len(), fast.len() * 2);
    fast.iter().flatten().zip(&graph).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max)
}

#[test]
fn loaded_model_matches_training_graph_paper_shapes() {
    let cfg = GuidanceNetConfig::default();
    let model = common::random_model(&cfg, 21);
    let dir = tempfile::tempdir().unwrap();
    let trained = tandem_models::TrainedModel {
        card: model.card().clone(),
        weights: tandem_models::params::init_params(&cfg, 21),
        history: vec![],
    };
    trained.save(dir.path()).unwrap();
    let loaded = GuidanceModel::load(dir.path()).unwrap();
    assert_eq!(loaded.card(), model.card());
    let samples = common::synthetic_samples(3, cfg.image_side, &[1, 6, 64], 4);
    for (i, s) in samples.iter().enumerate() {
        let image = image_from_u8(&s.image);
        let path: Vec<[f64; 2]> = (0..[1, 6, 64][i]).map(|k| [10.0 + 0.7 * k as f64, -3.0 + 0.4 * k as f64]).collect();
        let diff = compare_fast_and_graph(&loaded, &image, 1.1, &path);
        assert!(diff < 1e-5, "T={}: max difference {diff}", path.len());
    }
}

#[test]
fn loaded_model_matches_training_graph_im2col_path() {
    // A 3×3 pool over conv2's 9×9 output: odd side, so conv2 runs as im2col, not Winograd.
    let cfg = GuidanceNetConfig {
        image_side: 13,
        conv1_filters: 4,
        conv2_filters: 5,
        kernel: 3,
        pool: 3,
        lstm_hidden: 8,
        max_steps: 64,
        ..GuidanceNetConfig::default()
    };
    assert!(!cfg.uses_winograd());
    let model = common::random_model(&cfg, 5);
    let samples = common::synthetic_samples(2, cfg.image_side, &[4], 6);
    for s in &samples {
        let path: Vec<[f64; 2]> = (0..4).map(|k| [1.0 + k as f64, 2.0 - 0.5 * k as f64]).collect();
        let diff = compare_fast_and_graph(&model, &image_from_u8(&s.image), -2.0, &path);
        assert!(diff < 1e-5, "max difference {diff}");
    }
}

#[test]
fn loaded_cspace_model_matches_training_graph() {
    let binned = GuidanceNetConfig { output_bins: 32, ..common::small_cspace_config() };
    for cfg in [GuidanceNetConfig::cspace(), common::small_cspace_config(), binned] {
        let model = common::random_model(&cfg, 8);
        let dir = tempfile::tempdir().unwrap();
        let weights = tandem_models::params::init_params(&cfg, 8);
        assert!(weights.iter().all(|(n, _, _)| !n.starts_with("conv")), "no CNN tensors");
        tandem_models::TrainedModel { card: model.card().clone(), weights, history: vec![] }.save(dir.path()).unwrap();
        let loaded = GuidanceModel::load(dir.path()).unwrap();
        for s in common::synthetic_mask_samples(4, 14, &[1, 3, 7], 3) {
            let path: Vec<[f64; 2]> = (0..s.path.len()).map(|k| [2.0 + k as f64, 1.0 - 0.3 * k as f64]).collect();
            let masks: &[StepMasks] = &s.step_masks;
            let diff = compare(&loaded, MapInput::Masks(masks), f64::from(s.theta0), &path);
            assert!(diff < 1e-5, "T={}: max difference {diff}", path.len());
        }
    }
}

#[test]
fn cspace_training_learns_from_the_masks_alone() {
    learns_from_the_masks_alone(common::small_cspace_config(), 12);
}

/// The same with a binned head (cross-entropy over 32 bins of the turn).
#[test]
fn a_binned_head_learns_from_the_masks_alone() {
    learns_from_the_masks_alone(GuidanceNetConfig { output_bins: 32, ..common::small_cspace_config() }, 40);
}

fn learns_from_the_masks_alone(cfg: GuidanceNetConfig, epochs: usize) {
    let conv = common::conventions_for(&cfg);
    // Blank images: what tells the sides apart is in the masks only.
    let blank = |mut v: Vec<tandem_models::Sample>| {
        v.iter_mut().for_each(|s| s.image.fill(0));
        v
    };
    let train_set = blank(common::synthetic_mask_samples(150, cfg.image_side, &[2, 4, 6], 1));
    let val_set = blank(common::synthetic_mask_samples(50, cfg.image_side, &[3, 5], 2));
    let tc = TrainConfig { net: cfg.clone(), conventions: conv, epochs, seed: 4, ..Default::default() };
    let mut first = None;
    let run = train(&tc, &train_set, &val_set, &mut |p| {
        if let TrainProgress::Epoch(r) = p {
            first.get_or_insert(r.val_error_deg.unwrap());
        }
    })
    .unwrap();
    let best = run.card.val_error_deg.unwrap();
    // Predicting θ0 throughout errs by 0.3 rad per metre walked.
    let steps = val_set.iter().flat_map(|s| 1..s.path.len());
    let (sum, n) = steps.fold((0.0, 0.0), |(sum, n), i| (sum + (0.3 * i as f64).to_degrees(), n + 1.0));
    let theta0_throughout = sum / n;
    assert!(best < 0.7 * first.unwrap() && best < 0.5 * theta0_throughout, "{first:?} → {best} ({theta0_throughout})");
    let again = train(&tc, &train_set, &val_set, &mut |_| {}).unwrap();
    assert_eq!(run.weights, again.weights, "same seed, same data → same weights");
    // Samples without masks are refused with a typed error, not trained on zeros.
    let bare = common::synthetic_samples(10, cfg.image_side, &[2], 5);
    let err = train(&tc, &bare, &[], &mut |_| {}).unwrap_err();
    assert!(matches!(err, tandem_models::TrainError::NoStepMasks { set: "train", index: 0 }), "{err}");
}

#[test]
fn training_is_deterministic_and_lowers_validation_loss() {
    let cfg = common::small_config();
    let conv = common::conventions_for(&cfg);
    let train_set = common::synthetic_samples(150, cfg.image_side, &[2, 4, 6], 1);
    let val_set = common::synthetic_samples(50, cfg.image_side, &[3, 5], 2);
    let tc = TrainConfig { net: cfg.clone(), conventions: conv.clone(), epochs: 6, seed: 9, ..Default::default() };
    // Initial validation loss: train() starts from GuidanceNet::new with the same seed.
    let net0 = GuidanceNet::new(&cfg, tc.seed, &Device::Cpu).unwrap();
    let mut initial = 0.0;
    let mut n = 0.0;
    for t in [3, 5] {
        let group: Vec<_> = val_set.iter().filter(|s| s.path.len() == t).cloned().collect();
        let l = f64::from(batch_loss(&net0, &group, &conv).unwrap().to_scalar::<f32>().unwrap());
        initial += l * (group.len() * t) as f64;
        n += (group.len() * t) as f64;
    }
    initial /= n;
    let mut reports = vec![];
    let run = train(&tc, &train_set, &val_set, &mut |p| {
        if let TrainProgress::Epoch(r) = p {
            reports.push(r.clone());
        }
    })
    .unwrap();
    assert_eq!(reports.len(), 6);
    let best = run.card.val_loss.unwrap();
    assert!(best < 0.8 * initial, "validation loss {initial} → {best}");
    assert!(run.card.val_error_deg.unwrap() < reports[0].val_error_deg.unwrap() + 1e-9);
    let again = train(&tc, &train_set, &val_set, &mut |_| {}).unwrap();
    assert_eq!(run.weights, again.weights, "same seed, same data → same weights");
    // The kept weights are the best epoch's, and the card says which.
    let best_epoch = run.card.best_epoch.unwrap();
    assert!(reports[best_epoch - 1].is_best);
}
