//! GuidanceNet at the planner's seam: builds the network's inputs from a [`Map`] and a
//! [`Deviation`] and hands its prediction to the guided planner as plain θ values. The
//! models crate knows no map type and the planner no tensor; this module joins them.

use nalgebra::Point2;
use std::path::Path;
use tandem_core::deviation::Deviation;
use tandem_core::map::Map;
use tandem_core::planner::Predictor;
use tandem_models::{GuidanceModel, InputConventions, ModelError, egocentric_image};

/// Where the shipped model lives in the source tree (and how errors and plans name it).
pub const DEFAULT_MODEL_DIR: &str = "models/default";

/// The shipped model, compiled into the binary so that every command finds it without a
/// path. Trained by `tandem train` on generated floor plans; `models/default/model.json`
/// holds the exact commands and seeds.
static DEFAULT_CARD: &[u8] = include_bytes!("../../models/default/model.json");
static DEFAULT_WEIGHTS: &[u8] = include_bytes!("../../models/default/model.safetensors");

/// The shipped default model.
pub fn default_model() -> Result<GuidanceModel, ModelError> {
    GuidanceModel::from_bytes(DEFAULT_CARD, DEFAULT_WEIGHTS, Path::new(DEFAULT_MODEL_DIR))
}

/// The model in `dir`, or the shipped one when `dir` is `None`.
pub fn load_model(dir: Option<&Path>) -> Result<GuidanceModel, ModelError> {
    match dir {
        Some(dir) => GuidanceModel::load(dir),
        None => default_model(),
    }
}

/// The egocentric image of `map` around the human's start, as the model's conventions
/// render it: 1 where a cell blocks (unknown and outside the map included, SPEC §3).
pub fn local_image(map: &Map, deviation: &Deviation, conventions: &InputConventions) -> Vec<f32> {
    let occupancy = |x: f64, y: f64| {
        let (ix, iy) = map.cell_of(Point2::new(x, y));
        if map.blocked(ix, iy) { 1.0 } else { 0.0 }
    };
    let start = deviation.path().start();
    egocentric_image(&occupancy, [start.x, start.y], deviation.theta0(), conventions)
}

/// The human path as the model takes it: world-frame pairs.
fn path_pairs(deviation: &Deviation) -> Vec<[f64; 2]> {
    deviation.path().points().iter().map(|p| [p.x, p.y]).collect()
}

/// GuidanceNet on one map: what the guided planner calls once per deviation.
#[derive(Debug, Clone, Copy)]
pub struct NetPredictor<'a> {
    /// The trained network.
    pub model: &'a GuidanceModel,
    /// The map its input images are cropped from.
    pub map: &'a Map,
}

impl NetPredictor<'_> {
    /// θ̂ at each path vertex (world frame, unwrapped, θ̂(0) = θ0).
    pub fn predict_thetas(&self, deviation: &Deviation) -> Result<Vec<f64>, ModelError> {
        let image = local_image(self.map, deviation, self.model.conventions());
        self.model.predict(&image, deviation.theta0(), &path_pairs(deviation))
    }
}

impl Predictor for NetPredictor<'_> {
    fn predict(&self, deviation: &Deviation) -> Result<Vec<f64>, String> {
        self.predict_thetas(deviation).map_err(|e| e.to_string())
    }
}
