//! The model directory: `model.safetensors` (f32 weights, PyTorch-style names) and
//! `model.json` (the [`ModelCard`]: architecture, input conventions, training metadata).

use crate::config::{ConfigError, ConventionsError, GuidanceNetConfig, InputConventions};
use crate::params::param_shapes;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// File name of the weights inside a model directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// File name of the model card inside a model directory.
pub const CARD_FILE: &str = "model.json";
/// Value of [`ModelCard::format`] written by this crate.
pub const CARD_FORMAT: &str = "tandem-guidancenet/1";

/// Contents of `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    /// Always [`CARD_FORMAT`]; lets readers refuse files from an incompatible version.
    pub format: String,
    /// The architecture the weights belong to.
    pub architecture: GuidanceNetConfig,
    /// How to build inputs for this model.
    pub input_conventions: InputConventions,
    /// Seed of initialisation and shuffling.
    pub seed: u64,
    /// Mean angular error on the validation set, degrees, of the saved weights.
    pub val_error_deg: Option<f64>,
    /// Validation loss (MSE) of the saved weights.
    pub val_loss: Option<f64>,
    /// Epoch whose weights were kept (1-based).
    pub best_epoch: Option<usize>,
    /// Free-form description of the training data and run, passed in by the caller.
    pub training: serde_json::Value,
}

/// Why a model directory could not be loaded, or an input could not be predicted on.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A required file does not exist.
    #[error("{}: file not found (a model directory holds {WEIGHTS_FILE} and {CARD_FILE})", path.display())]
    MissingFile {
        /// The missing file.
        path: PathBuf,
    },
    /// Reading a file failed.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// `model.json` is not a valid model card.
    #[error("{}: not a valid model card: {source}", path.display())]
    Card {
        /// The file.
        path: PathBuf,
        /// The JSON error.
        source: serde_json::Error,
    },
    /// `model.json` names another format.
    #[error("{}: format {found:?}, expected {CARD_FORMAT:?}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// The format it names.
        found: String,
    },
    /// The architecture in `model.json` is unusable.
    #[error("{}: {source}", path.display())]
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: ConfigError,
    },
    /// The input conventions in `model.json` are unusable.
    #[error("{}: {source}", path.display())]
    Conventions {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: ConventionsError,
    },
    /// The weights file is corrupt or truncated.
    #[error("{}: corrupt or truncated safetensors file: {source}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        source: safetensors::SafeTensorError,
    },
    /// A tensor that the architecture needs is missing.
    #[error("{}: tensor `{name}` missing: the weights do not match the architecture in {CARD_FILE}", path.display())]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// Tensor name.
        name: String,
    },
    /// A tensor that the architecture does not have is present.
    #[error("{}: unexpected tensor `{name}`: the weights do not match the architecture in {CARD_FILE}", path.display())]
    UnexpectedTensor {
        /// The file.
        path: PathBuf,
        /// Tensor name.
        name: String,
    },
    /// A tensor has the wrong shape or dtype.
    #[error("{}: tensor `{name}` is {found}, expected f32 {expected:?}: the weights do not match the architecture in {CARD_FILE}", path.display())]
    TensorMismatch {
        /// The file.
        path: PathBuf,
        /// Tensor name.
        name: String,
        /// Expected shape.
        expected: Vec<usize>,
        /// What was found (dtype and shape).
        found: String,
    },
    /// The query cannot be fed to the network.
    #[error("bad input: {0}")]
    BadInput(#[from] InputError),
    /// A tensor operation failed (a bug, not a user error).
    #[error("tensor computation failed: {0}")]
    Compute(#[from] candle_core::Error),
}

/// Why a query is not a valid network input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    /// The path has no vertex.
    #[error("the human path is empty")]
    EmptyPath,
    /// The path is longer than the network supports.
    #[error("the human path has {len} vertices; this model supports at most {max}")]
    TooManySteps {
        /// Vertices given.
        len: usize,
        /// Model maximum.
        max: usize,
    },
    /// A value is NaN or infinite.
    #[error("{0} is not finite")]
    NotFinite(&'static str),
    /// The image has the wrong number of pixels.
    #[error("image has {found} pixels, expected {expected} ({side}×{side})")]
    ImageSize {
        /// Pixels given.
        found: usize,
        /// Pixels expected.
        expected: usize,
        /// Image side.
        side: usize,
    },
    /// The input is not what the model's architecture reads (an image for `paper`,
    /// masks for `cspace`).
    #[error("this `{arch}` model reads {expected}, not {given}")]
    WrongInput {
        /// The model's architecture.
        arch: &'static str,
        /// What it reads.
        expected: &'static str,
        /// What was given.
        given: &'static str,
    },
    /// Not one set of masks per path vertex.
    #[error("{found} step masks for a path of {vertices} vertices")]
    MaskCount {
        /// Masks given.
        found: usize,
        /// Path vertices.
        vertices: usize,
    },
}

/// Weights by name: shape and row-major values.
pub type NamedWeights = HashMap<String, (Vec<usize>, Vec<f32>)>;

/// Why writing a model directory failed.
#[derive(Debug, thiserror::Error)]
pub enum SaveError {
    /// Creating the directory or writing a file failed.
    #[error("{}: cannot write: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Serialising failed.
    #[error("{}: cannot serialise: {reason}", path.display())]
    Serialise {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes `model.safetensors` and `model.json` into `dir` (created if needed).
pub fn save_model_dir(
    dir: &Path,
    card: &ModelCard,
    weights: &[(String, Vec<usize>, Vec<f32>)],
) -> Result<(), SaveError> {
    std::fs::create_dir_all(dir).map_err(|source| SaveError::Io { path: dir.to_path_buf(), source })?;
    let wpath = dir.join(WEIGHTS_FILE);
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> =
        weights.iter().map(|(n, s, v)| (n.clone(), s.clone(), f32_bytes(v))).collect();
    let views = bytes
        .iter()
        .map(|(n, s, b)| TensorView::new(Dtype::F32, s.clone(), b).map(|v| (n.clone(), v)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| SaveError::Serialise { path: wpath.clone(), reason: e.to_string() })?;
    let buf = safetensors::serialize(views, None)
        .map_err(|e| SaveError::Serialise { path: wpath.clone(), reason: e.to_string() })?;
    std::fs::write(&wpath, buf).map_err(|source| SaveError::Io { path: wpath.clone(), source })?;
    let cpath = dir.join(CARD_FILE);
    let json = serde_json::to_string_pretty(card)
        .map_err(|e| SaveError::Serialise { path: cpath.clone(), reason: e.to_string() })?;
    std::fs::write(&cpath, json).map_err(|source| SaveError::Io { path: cpath, source })
}

fn read(path: &Path) -> Result<Vec<u8>, ModelError> {
    std::fs::read(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            ModelError::MissingFile { path: path.to_path_buf() }
        } else {
            ModelError::Io { path: path.to_path_buf(), source }
        }
    })
}

/// Reads and checks `model.json`.
pub fn load_card(dir: &Path) -> Result<ModelCard, ModelError> {
    let path = dir.join(CARD_FILE);
    parse_card(&read(&path)?, &path)
}

/// Parses and checks the bytes of a `model.json`; `path` names them in errors.
pub fn parse_card(bytes: &[u8], path: &Path) -> Result<ModelCard, ModelError> {
    let path = path.to_path_buf();
    let card: ModelCard =
        serde_json::from_slice(bytes).map_err(|source| ModelError::Card { path: path.clone(), source })?;
    if card.format != CARD_FORMAT {
        return Err(ModelError::Format { path, found: card.format });
    }
    card.architecture.validate().map_err(|source| ModelError::Config { path: path.clone(), source })?;
    card.input_conventions.validate(&card.architecture).map_err(|source| ModelError::Conventions { path, source })?;
    Ok(card)
}

/// Reads `model.safetensors` and checks it holds exactly the tensors of `cfg`.
pub fn load_weights(dir: &Path, cfg: &GuidanceNetConfig) -> Result<NamedWeights, ModelError> {
    let path = dir.join(WEIGHTS_FILE);
    parse_weights(&read(&path)?, &path, cfg)
}

/// Parses the bytes of a `model.safetensors` and checks they hold exactly the tensors of
/// `cfg`; `path` names them in errors.
pub fn parse_weights(bytes: &[u8], path: &Path, cfg: &GuidanceNetConfig) -> Result<NamedWeights, ModelError> {
    let path = path.to_path_buf();
    let st = SafeTensors::deserialize(bytes).map_err(|source| ModelError::Corrupt { path: path.clone(), source })?;
    let expected = param_shapes(cfg);
    for name in st.names() {
        if !expected.iter().any(|(n, _)| n == name) {
            return Err(ModelError::UnexpectedTensor { path, name: name.to_string() });
        }
    }
    let mut out = HashMap::new();
    for (name, shape) in expected {
        let view =
            st.tensor(&name).map_err(|_| ModelError::MissingTensor { path: path.clone(), name: name.clone() })?;
        if view.dtype() != Dtype::F32 || view.shape() != shape.as_slice() {
            return Err(ModelError::TensorMismatch {
                path,
                found: format!("{:?} {:?}", view.dtype(), view.shape()),
                name,
                expected: shape,
            });
        }
        let values: Vec<f32> =
            view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        out.insert(name, (shape, values));
    }
    Ok(out)
}
