//! Every way a model directory or a query can be bad gives its typed error, never a panic.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use std::path::Path;
use tandem_models::config::GuidanceNetConfig;
use tandem_models::model_dir::{CARD_FILE, WEIGHTS_FILE};
use tandem_models::params::init_params;
use tandem_models::{GuidanceModel, InputError, MapInput, ModelError, StepMasks, TrainedModel};

fn saved(dir: &Path, cfg: &GuidanceNetConfig) {
    TrainedModel { card: common::card_for(cfg), weights: init_params(cfg, 1), history: vec![] }.save(dir).unwrap();
}

#[test]
fn missing_files() {
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(GuidanceModel::load(dir.path()), Err(ModelError::MissingFile { .. })));
    saved(dir.path(), &common::small_config());
    std::fs::remove_file(dir.path().join(WEIGHTS_FILE)).unwrap();
    let err = GuidanceModel::load(dir.path()).unwrap_err();
    assert!(matches!(&err, ModelError::MissingFile { path } if path.ends_with(WEIGHTS_FILE)), "{err}");
}

#[test]
fn truncated_weights() {
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path(), &common::small_config());
    let p = dir.path().join(WEIGHTS_FILE);
    let bytes = std::fs::read(&p).unwrap();
    for cut in [0, 4, 8, 100, bytes.len() / 2, bytes.len() - 1] {
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let err = GuidanceModel::load(dir.path()).unwrap_err();
        assert!(matches!(err, ModelError::Corrupt { .. }), "cut at {cut}: {err}");
    }
}

#[test]
fn corrupt_weights() {
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path(), &common::small_config());
    let p = dir.path().join(WEIGHTS_FILE);
    let mut bytes = std::fs::read(&p).unwrap();
    bytes[8] = b'!'; // the JSON header must start with `{`
    std::fs::write(&p, &bytes).unwrap();
    assert!(matches!(GuidanceModel::load(dir.path()), Err(ModelError::Corrupt { .. })));
    std::fs::write(&p, b"this is not a safetensors file at all").unwrap();
    assert!(matches!(GuidanceModel::load(dir.path()), Err(ModelError::Corrupt { .. })));
}

#[test]
fn wrong_architecture() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::small_config();
    saved(dir.path(), &cfg);
    // The card claims a bigger LSTM than the weights have.
    let bigger = GuidanceNetConfig { lstm_hidden: 16, ..cfg.clone() };
    std::fs::write(dir.path().join(CARD_FILE), serde_json::to_string(&common::card_for(&bigger)).unwrap()).unwrap();
    let err = GuidanceModel::load(dir.path()).unwrap_err();
    assert!(matches!(err, ModelError::TensorMismatch { .. }), "{err}");
    // A tensor is missing.
    let mut weights = init_params(&cfg, 1);
    weights.retain(|(n, _, _)| n != "head.bias");
    TrainedModel { card: common::card_for(&cfg), weights, history: vec![] }.save(dir.path()).unwrap();
    let err = GuidanceModel::load(dir.path()).unwrap_err();
    assert!(matches!(&err, ModelError::MissingTensor { name, .. } if name == "head.bias"), "{err}");
    // An unusable card.
    std::fs::write(dir.path().join(CARD_FILE), "{\"format\": 3}").unwrap();
    assert!(matches!(GuidanceModel::load(dir.path()), Err(ModelError::Card { .. })));
}

#[test]
fn bad_inputs() {
    let cfg = common::small_config();
    let model = common::random_model(&cfg, 2);
    let img = vec![0.0f32; cfg.image_len()];
    let path = [[0.0, 0.0], [1.0, 0.0]];
    let bad = |r: Result<Vec<f64>, ModelError>| match r {
        Err(ModelError::BadInput(e)) => e,
        other => panic!("expected BadInput, got {other:?}"),
    };
    assert_eq!(bad(model.predict(MapInput::Image(&img), 0.0, &[])), InputError::EmptyPath);
    assert_eq!(bad(model.predict(MapInput::Image(&img), f64::NAN, &path)), InputError::NotFinite("theta0"));
    assert_eq!(
        bad(model.predict(MapInput::Image(&img), 0.0, &[[0.0, f64::INFINITY]])),
        InputError::NotFinite("a path coordinate")
    );
    let long: Vec<[f64; 2]> = (0..65).map(|i| [i as f64, 0.0]).collect();
    assert_eq!(bad(model.predict(MapInput::Image(&img), 0.0, &long)), InputError::TooManySteps { len: 65, max: 64 });
    assert!(matches!(bad(model.predict(MapInput::Image(&img[1..]), 0.0, &path)), InputError::ImageSize { .. }));
    let mut nan_img = img.clone();
    nan_img[3] = f32::NAN;
    assert_eq!(bad(model.predict(MapInput::Image(&nan_img), 0.0, &path)), InputError::NotFinite("an image pixel"));
    let ok = model.predict(MapInput::Image(&img), 0.5, &path).unwrap();
    assert_eq!(ok.len(), 2);
    assert_eq!(ok[0], 0.5, "a prediction starts at θ0 exactly");
    // The paper's network reads an image, the map-prepared one masks: each refuses the other.
    let masks: Vec<StepMasks> = vec![Default::default(); 2];
    assert!(matches!(bad(model.predict(MapInput::Masks(&masks), 0.0, &path)), InputError::WrongInput { .. }));
    let cspace = common::random_model(&common::small_cspace_config(), 2);
    assert!(matches!(bad(cspace.predict(MapInput::Image(&img), 0.0, &path)), InputError::WrongInput { .. }));
    assert_eq!(
        bad(cspace.predict(MapInput::Masks(&masks[..1]), 0.0, &path)),
        InputError::MaskCount { found: 1, vertices: 2 }
    );
    assert_eq!(cspace.predict(MapInput::Masks(&masks), 0.5, &path).unwrap()[0], 0.5);
}
