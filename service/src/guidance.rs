//! GuidanceNet at the planner's seam: builds the network's inputs from a [`Map`] and a
//! [`Deviation`] and hands its prediction to the guided planner as plain θ values. The
//! models crate knows no map type and the planner no tensor; this module joins them.

use nalgebra::Point2;
use std::path::Path;
use tandem_core::deviation::Deviation;
use tandem_core::map::Map;
use tandem_core::planner::Predictor;
use tandem_core::prepared::{BINS, CellMasks, PreparedMap};
use tandem_models::config::{MASK_BINS, MASK_PLANES};
use tandem_models::features::MASK_WORDS;
use tandem_models::{GuidanceModel, InputConventions, MapInput, ModelError, StepMasks, egocentric_image};

// The network's masks are the prepared map's, bit for bit.
const _: () = assert!(BINS == MASK_BINS && MASK_PLANES == 3);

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

/// What the map-prepared network reads at each vertex of `path` (see [`StepMasks`]): the
/// prepared cell's wide-clear and maybe-free masks at the vertex, and the maybe-free masks
/// intersected over the cells the path crosses from the previous vertex (sampled every
/// cell). Reads only: about 20 cell lookups per metre of path.
pub fn step_masks(prepared: &PreparedMap, path: &[Point2<f64>]) -> Vec<StepMasks> {
    let cell = |p: Point2<f64>| -> &CellMasks {
        let (ix, iy) = prepared.cell_of(p);
        prepared.masks(ix, iy).0
    };
    let cell_size = prepared.resolution();
    let mut out = Vec::with_capacity(path.len());
    for (k, &p) in path.iter().enumerate() {
        let here = cell(p);
        let mut along = here.maybe_free;
        if let Some(&prev) = k.checked_sub(1).and_then(|j| path.get(j)) {
            let samples = ((p - prev).norm() / cell_size).ceil().clamp(1.0, 1e4) as usize;
            let mut last = prepared.cell_of(prev);
            for i in 0..samples {
                let q = prev + (p - prev) * (i as f64 / samples as f64);
                let c = prepared.cell_of(q);
                if i == 0 || c != last {
                    let m = &prepared.masks(c.0, c.1).0.maybe_free;
                    for (a, b) in along.iter_mut().zip(m) {
                        *a &= b;
                    }
                    last = c;
                }
            }
        }
        let mut masks: StepMasks = [0; MASK_PLANES * MASK_WORDS];
        for (plane, words) in [here.free_wide, here.maybe_free, along].iter().enumerate() {
            masks[plane * MASK_WORDS..(plane + 1) * MASK_WORDS].copy_from_slice(words);
        }
        out.push(masks);
    }
    out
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
    /// The map the paper's network's images are cropped from.
    pub map: &'a Map,
    /// The map prepared at load, which the map-prepared network reads (the paper's does not).
    pub prepared: Option<&'a PreparedMap>,
}

/// Why a [`NetPredictor`] cannot predict.
#[derive(Debug, thiserror::Error)]
pub enum PredictError {
    /// The network refused its input.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A map-prepared network without a prepared map.
    #[error("the `cspace` model reads the prepared map, and none was given")]
    NotPrepared,
}

impl NetPredictor<'_> {
    /// θ̂ at each vertex of `deviation`'s path (world frame, unwrapped, θ̂(0) = θ0). A model
    /// trained at a finer vertex spacing is asked about [`Predictor::query`]`(deviation)`.
    pub fn predict_thetas(&self, deviation: &Deviation) -> Result<Vec<f64>, PredictError> {
        let path = path_pairs(deviation);
        let theta0 = deviation.theta0();
        if self.model.config().has_cnn() {
            let image = local_image(self.map, deviation, self.model.conventions());
            Ok(self.model.predict(MapInput::Image(&image), theta0, &path)?)
        } else {
            let prepared = self.prepared.ok_or(PredictError::NotPrepared)?;
            let masks = step_masks(prepared, deviation.path().points());
            Ok(self.model.predict(MapInput::Masks(&masks), theta0, &path)?)
        }
    }
}

impl Predictor for NetPredictor<'_> {
    fn predict(&self, deviation: &Deviation) -> Result<Vec<f64>, String> {
        self.predict_thetas(deviation).map_err(|e| e.to_string())
    }

    fn vertex_spacing(&self) -> Option<f64> {
        self.model.conventions().vertex_spacing_m
    }
}
