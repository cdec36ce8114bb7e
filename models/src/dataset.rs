//! The on-disk training set: a directory with `manifest.json` and safetensors shards.
//!
//! Each shard `shard-NNNNN.safetensors` holds N samples as five tensors:
//!
//! | name | dtype | shape | meaning |
//! |---|---|---|---|
//! | `images` | U8 | `[N, side, side]` | egocentric image, 0 free … 255 blocked (see [`crate::features`]) |
//! | `theta0` | F32 | `[N]` | world θ0, radians |
//! | `path_len` | U32 | `[N]` | vertices of each path, 1..=max_steps |
//! | `paths` | F32 | `[N, max_steps, 2]` | p_h(t) in the egocentric frame, **metres** (not scaled), zero-padded |
//! | `labels` | F32 | `[N, max_steps]` | world θ at each vertex, unwrapped, zero-padded |
//! | `map_index` | U32 | `[N]` | index into the manifest's `maps` of the building the sample was cut from (optional on read: 0) |
//! | `step_masks` | U8 | `[V, 96]` | the [`StepMasks`] of every vertex (V = Σ `path_len`, sample after sample, each mask's u64 words little-endian), which the map-prepared network reads; absent from datasets made without them |
//!
//! Positions are stored unscaled so that the position scale stays a model choice; images
//! are stored already rendered, so the pixel size and frame are fixed by the manifest's
//! input conventions.

use crate::config::InputConventions;
use crate::features::StepMasks;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File name of the manifest.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Value of [`Manifest::format`] written by this crate.
pub const DATASET_FORMAT: &str = "tandem-guidance-dataset/1";

/// One training sample (plain data, as stored in a shard).
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Egocentric image, `side²` values, 0 free … 255 blocked.
    pub image: Vec<u8>,
    /// World θ0, radians.
    pub theta0: f32,
    /// Human positions p_h(t) in the egocentric frame, metres; `path[0]` is (0, 0).
    pub path: Vec<[f32; 2]>,
    /// World θ at each vertex, unwrapped; `labels.len() == path.len()`.
    pub labels: Vec<f32>,
    /// Index into [`Manifest::maps`] of the building the sample was cut from, so that
    /// validation can hold whole buildings apart.
    pub map_index: u32,
    /// The prepared map's masks at every vertex (the map-prepared network's input), or none.
    pub step_masks: Vec<StepMasks>,
}

impl Sample {
    /// Builds a sample from a world-frame query and its labels (SPEC §9), converting the
    /// path to the egocentric frame (metres).
    pub fn from_world(image: Vec<u8>, theta0: f64, world_path: &[[f64; 2]], labels: &[f64]) -> Self {
        let (s, c) = theta0.sin_cos();
        let origin = world_path.first().copied().unwrap_or([0.0, 0.0]);
        let path = world_path
            .iter()
            .map(|p| {
                let (dx, dy) = (p[0] - origin[0], p[1] - origin[1]);
                [(c * dx + s * dy) as f32, (-s * dx + c * dy) as f32]
            })
            .collect();
        Self {
            image,
            theta0: theta0 as f32,
            path,
            labels: labels.iter().map(|&l| l as f32).collect(),
            map_index: 0,
            step_masks: Vec::new(),
        }
    }

    /// The same sample with the masks at its vertices.
    pub fn with_step_masks(self, step_masks: Vec<StepMasks>) -> Self {
        Self { step_masks, ..self }
    }

    /// The same sample, marked as cut from building `map_index` of the manifest.
    pub fn with_map_index(self, map_index: u32) -> Self {
        Self { map_index, ..self }
    }

    /// Checks the sample against the image side and the step limit.
    pub fn validate(&self, side: usize, max_steps: usize) -> Result<(), SampleError> {
        if self.image.len() != side * side {
            return Err(SampleError::ImageSize { found: self.image.len(), expected: side * side });
        }
        if self.path.is_empty() {
            return Err(SampleError::EmptyPath);
        }
        if self.path.len() > max_steps {
            return Err(SampleError::TooLong { len: self.path.len(), max: max_steps });
        }
        if self.labels.len() != self.path.len() {
            return Err(SampleError::LabelCount { labels: self.labels.len(), vertices: self.path.len() });
        }
        if !self.step_masks.is_empty() && self.step_masks.len() != self.path.len() {
            return Err(SampleError::MaskCount { masks: self.step_masks.len(), vertices: self.path.len() });
        }
        let finite = self.theta0.is_finite()
            && self.path.iter().flatten().all(|v| v.is_finite())
            && self.labels.iter().all(|v| v.is_finite());
        if !finite {
            return Err(SampleError::NotFinite);
        }
        Ok(())
    }
}

/// Why a sample is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    /// Image of the wrong size.
    #[error("image has {found} pixels, expected {expected}")]
    ImageSize {
        /// Pixels found.
        found: usize,
        /// Pixels expected.
        expected: usize,
    },
    /// No vertex.
    #[error("path is empty")]
    EmptyPath,
    /// Too many vertices.
    #[error("path has {len} vertices, at most {max} allowed")]
    TooLong {
        /// Vertices.
        len: usize,
        /// Limit.
        max: usize,
    },
    /// Labels and vertices differ in number.
    #[error("{labels} labels for {vertices} vertices")]
    LabelCount {
        /// Labels.
        labels: usize,
        /// Vertices.
        vertices: usize,
    },
    /// Step masks, but not one per vertex.
    #[error("{masks} step masks for {vertices} vertices")]
    MaskCount {
        /// Masks.
        masks: usize,
        /// Vertices.
        vertices: usize,
    },
    /// NaN or infinity.
    #[error("a value is not finite")]
    NotFinite,
}

/// Bytes of one vertex's [`StepMasks`] in a shard.
const MASK_BYTES: usize = std::mem::size_of::<StepMasks>();

/// One entry of [`Manifest::shards`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardInfo {
    /// File name, relative to the dataset directory.
    pub file: String,
    /// Samples in the shard.
    pub samples: usize,
}

/// Contents of `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`DATASET_FORMAT`].
    pub format: String,
    /// Maps the samples were cut from (paths or names).
    pub maps: Vec<String>,
    /// Total number of samples.
    pub num_samples: usize,
    /// Free-form counts (e.g. crops, initial configurations, paths per configuration).
    pub counts: BTreeMap<String, u64>,
    /// Seed of the generator.
    pub seed: u64,
    /// The system footprint used for labelling (SPEC §4), as the planner serialises it.
    pub footprint: serde_json::Value,
    /// Name of the planner that produced the labels.
    pub label_planner: String,
    /// How the images were rendered.
    pub input_conventions: InputConventions,
    /// Padded length of `paths` and `labels`.
    pub max_steps: usize,
    /// The shards, in order.
    pub shards: Vec<ShardInfo>,
    /// The command line that made the dataset, so that anyone can make it again.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command: Option<String>,
}

/// What the writer needs to know up front; the rest of the manifest it fills in.
#[derive(Debug, Clone)]
pub struct DatasetInfo {
    /// See [`Manifest::maps`].
    pub maps: Vec<String>,
    /// See [`Manifest::counts`].
    pub counts: BTreeMap<String, u64>,
    /// See [`Manifest::seed`].
    pub seed: u64,
    /// See [`Manifest::footprint`].
    pub footprint: serde_json::Value,
    /// See [`Manifest::label_planner`].
    pub label_planner: String,
    /// See [`Manifest::input_conventions`].
    pub input_conventions: InputConventions,
    /// See [`Manifest::max_steps`].
    pub max_steps: usize,
    /// See [`Manifest::command`].
    pub command: Option<String>,
}

/// Why reading or writing a dataset failed. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// I/O failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The manifest is not valid JSON for a [`Manifest`].
    #[error("{}: not a valid dataset manifest: {source}", path.display())]
    Manifest {
        /// The file.
        path: PathBuf,
        /// The JSON error.
        source: serde_json::Error,
    },
    /// The manifest names another format.
    #[error("{}: format {found:?}, expected {DATASET_FORMAT:?}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// The format it names.
        found: String,
    },
    /// A shard is not a readable safetensors file.
    #[error("{}: corrupt or truncated safetensors file: {source}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        source: safetensors::SafeTensorError,
    },
    /// A shard's tensor is missing or has the wrong dtype or shape.
    #[error("{}: tensor `{name}`: {problem}", path.display())]
    Tensor {
        /// The file.
        path: PathBuf,
        /// Tensor name.
        name: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// A sample is invalid.
    #[error("{}: sample {index}: {source}", path.display())]
    Sample {
        /// The shard (or the dataset directory, when writing).
        path: PathBuf,
        /// Index within the shard (or overall, when writing).
        index: usize,
        /// What is wrong.
        source: SampleError,
    },
    /// Datasets read together do not belong together.
    #[error("{}: cannot be read with {}: {what} differ", path.display(), other.display())]
    Mismatch {
        /// The dataset that disagrees.
        path: PathBuf,
        /// The first dataset.
        other: PathBuf,
        /// What differs.
        what: &'static str,
    },
    /// The manifest's counts disagree with the shards.
    #[error("{}: manifest says {expected} samples, shards hold {found}", path.display())]
    Count {
        /// The manifest.
        path: PathBuf,
        /// Count in the manifest.
        expected: usize,
        /// Count found.
        found: usize,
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

/// Writes samples into shards of at most `shard_size` samples, then the manifest.
#[derive(Debug)]
pub struct ShardWriter {
    dir: PathBuf,
    info: DatasetInfo,
    shard_size: usize,
    pending: Vec<Sample>,
    shards: Vec<ShardInfo>,
    written: usize,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

impl ShardWriter {
    /// Creates `dir` (if needed) for a new dataset.
    pub fn create(dir: &Path, info: DatasetInfo, shard_size: usize) -> Result<Self, DatasetError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            info,
            shard_size: shard_size.max(1),
            pending: Vec::new(),
            shards: Vec::new(),
            written: 0,
        })
    }

    /// Adds one sample, writing a shard when `shard_size` are pending.
    pub fn push(&mut self, sample: Sample) -> Result<(), DatasetError> {
        self.add_pending(sample)?;
        if self.pending.len() >= self.shard_size {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes `samples` as shard file number `index` at once (after any pending samples),
    /// for writers that number shards themselves, e.g. one of several machines that each
    /// write every n-th shard of one dataset.
    pub fn write_shard(&mut self, index: usize, samples: Vec<Sample>) -> Result<(), DatasetError> {
        self.flush()?;
        for sample in samples {
            self.add_pending(sample)?;
        }
        self.write_pending(index)
    }

    /// Checks a sample against the dataset's image side and step limit, then queues it.
    fn add_pending(&mut self, sample: Sample) -> Result<(), DatasetError> {
        let side = self.info.input_conventions.image_side_px;
        sample.validate(side, self.info.max_steps).map_err(|source| DatasetError::Sample {
            path: self.dir.clone(),
            index: self.written + self.pending.len(),
            source,
        })?;
        self.pending.push(sample);
        Ok(())
    }

    fn flush(&mut self) -> Result<(), DatasetError> {
        let index = self.shards.len();
        self.write_pending(index)
    }

    fn write_pending(&mut self, index: usize) -> Result<(), DatasetError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let file = format!("shard-{index:05}.safetensors");
        let path = self.dir.join(&file);
        let n = self.pending.len();
        let side = self.info.input_conventions.image_side_px;
        let m = self.info.max_steps;
        let mut images = Vec::with_capacity(n * side * side);
        let mut theta0 = Vec::with_capacity(n * 4);
        let mut lens = Vec::with_capacity(n * 4);
        let mut paths = vec![0f32; n * m * 2];
        let mut labels = vec![0f32; n * m];
        let mut map_index = Vec::with_capacity(n * 4);
        for (i, s) in self.pending.iter().enumerate() {
            map_index.extend_from_slice(&s.map_index.to_le_bytes());
            images.extend_from_slice(&s.image);
            theta0.extend_from_slice(&s.theta0.to_le_bytes());
            lens.extend_from_slice(&(s.path.len() as u32).to_le_bytes());
            for (t, p) in s.path.iter().enumerate() {
                paths[(i * m + t) * 2] = p[0];
                paths[(i * m + t) * 2 + 1] = p[1];
            }
            labels[i * m..i * m + s.labels.len()].copy_from_slice(&s.labels);
        }
        let paths: Vec<u8> = paths.iter().flat_map(|v| v.to_le_bytes()).collect();
        let labels: Vec<u8> = labels.iter().flat_map(|v| v.to_le_bytes()).collect();
        let with_masks = self.pending.iter().filter(|s| !s.step_masks.is_empty()).count();
        if with_masks != 0 && with_masks != n {
            let problem = format!("{with_masks} of {n} samples have step masks: all or none must");
            return Err(DatasetError::Tensor { path, name: "step_masks", problem });
        }
        let masks: Vec<u8> =
            self.pending.iter().flat_map(|s| &s.step_masks).flatten().flat_map(|w| w.to_le_bytes()).collect();
        let vertices: usize = self.pending.iter().map(|s| s.step_masks.len()).sum();
        let ser =
            |e: safetensors::SafeTensorError| DatasetError::Serialise { path: path.clone(), reason: e.to_string() };
        let mut views = vec![
            ("images", TensorView::new(Dtype::U8, vec![n, side, side], &images).map_err(ser)?),
            ("theta0", TensorView::new(Dtype::F32, vec![n], &theta0).map_err(ser)?),
            ("path_len", TensorView::new(Dtype::U32, vec![n], &lens).map_err(ser)?),
            ("paths", TensorView::new(Dtype::F32, vec![n, m, 2], &paths).map_err(ser)?),
            ("labels", TensorView::new(Dtype::F32, vec![n, m], &labels).map_err(ser)?),
            ("map_index", TensorView::new(Dtype::U32, vec![n], &map_index).map_err(ser)?),
        ];
        if with_masks != 0 {
            views.push(("step_masks", TensorView::new(Dtype::U8, vec![vertices, MASK_BYTES], &masks).map_err(ser)?));
        }
        let buf = safetensors::serialize(views, None).map_err(ser)?;
        std::fs::write(&path, buf).map_err(io(&path))?;
        self.shards.push(ShardInfo { file, samples: n });
        self.written += n;
        self.pending.clear();
        Ok(())
    }

    /// Writes the last shard and `manifest.json`; returns the manifest.
    pub fn finish(mut self) -> Result<Manifest, DatasetError> {
        self.flush()?;
        let info = self.info;
        let manifest = Manifest {
            format: DATASET_FORMAT.to_string(),
            maps: info.maps,
            num_samples: self.written,
            counts: info.counts,
            seed: info.seed,
            footprint: info.footprint,
            label_planner: info.label_planner,
            input_conventions: info.input_conventions,
            max_steps: info.max_steps,
            shards: self.shards,
            command: info.command,
        };
        let path = self.dir.join(MANIFEST_FILE);
        let json = serde_json::to_string_pretty(&manifest)
            .map_err(|e| DatasetError::Serialise { path: path.clone(), reason: e.to_string() })?;
        std::fs::write(&path, json).map_err(io(&path))?;
        Ok(manifest)
    }
}

/// Reads `manifest.json` alone.
pub fn read_manifest(dir: &Path) -> Result<Manifest, DatasetError> {
    let path = dir.join(MANIFEST_FILE);
    let bytes = std::fs::read(&path).map_err(io(&path))?;
    let manifest: Manifest =
        serde_json::from_slice(&bytes).map_err(|source| DatasetError::Manifest { path: path.clone(), source })?;
    if manifest.format != DATASET_FORMAT {
        return Err(DatasetError::Format { path, found: manifest.format });
    }
    Ok(manifest)
}

/// Loads every shard of the dataset in `dir` into memory, checking every sample.
pub fn read_dataset(dir: &Path) -> Result<(Manifest, Vec<Sample>), DatasetError> {
    let (manifests, samples) = read_datasets(&[dir.to_path_buf()])?;
    // read_datasets returns one manifest per directory; the error branch cannot be taken.
    let Some(manifest) = manifests.into_iter().next() else {
        return Err(io(dir)(std::io::Error::other("no manifest read")));
    };
    if samples.len() != manifest.num_samples {
        return Err(DatasetError::Count {
            path: dir.join(MANIFEST_FILE),
            expected: manifest.num_samples,
            found: samples.len(),
        });
    }
    Ok((manifest, samples))
}

/// Reads several dataset directories as one, e.g. the shards of a dataset made by several
/// machines (`--shard i/n`). They must share maps, footprint, label planner, input
/// conventions and step limit. Shard files are taken in the order of their names across
/// all directories, so the shard runs of one dataset read exactly like the full run.
pub fn read_datasets(dirs: &[PathBuf]) -> Result<(Vec<Manifest>, Vec<Sample>), DatasetError> {
    let mut manifests: Vec<Manifest> = Vec::with_capacity(dirs.len());
    let mut files: Vec<(String, PathBuf, usize)> = Vec::new();
    for dir in dirs {
        let m = read_manifest(dir)?;
        if let (Some(first), Some(first_dir)) = (manifests.first(), dirs.first()) {
            let what = if m.maps != first.maps {
                Some("maps")
            } else if m.footprint != first.footprint {
                Some("footprints")
            } else if m.label_planner != first.label_planner {
                Some("label planners")
            } else if m.input_conventions != first.input_conventions {
                Some("input conventions")
            } else if m.max_steps != first.max_steps {
                Some("step limits")
            } else {
                None
            };
            if let Some(what) = what {
                return Err(DatasetError::Mismatch { path: dir.clone(), other: first_dir.clone(), what });
            }
        }
        for shard in &m.shards {
            if files.iter().any(|(name, _, _)| *name == shard.file) {
                return Err(DatasetError::Mismatch {
                    path: dir.join(&shard.file),
                    other: dir.clone(),
                    what: "shard file names (the same shard twice)",
                });
            }
            files.push((shard.file.clone(), dir.join(&shard.file), shard.samples));
        }
        manifests.push(m);
    }
    files.sort();
    let Some(manifest) = manifests.first() else {
        return Ok((manifests, Vec::new()));
    };
    let mut samples = Vec::new();
    for (_, path, expected) in &files {
        let got = read_shard(path, manifest)?;
        if got.len() != *expected {
            return Err(DatasetError::Count { path: path.clone(), expected: *expected, found: got.len() });
        }
        samples.extend(got);
    }
    Ok((manifests, samples))
}

fn tensor<'a>(
    st: &'a SafeTensors<'a>,
    path: &Path,
    name: &'static str,
    dtype: Dtype,
    shape: &[usize],
) -> Result<&'a [u8], DatasetError> {
    let bad = |problem: String| DatasetError::Tensor { path: path.to_path_buf(), name, problem };
    let view = st.tensor(name).map_err(|_| bad("missing".to_string()))?;
    if view.dtype() != dtype || view.shape() != shape {
        return Err(bad(format!("is {:?} {:?}, expected {dtype:?} {shape:?}", view.dtype(), view.shape())));
    }
    Ok(view.data())
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

fn u32s(b: &[u8]) -> Vec<u32> {
    b.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

fn parse_masks(bytes: &[u8]) -> StepMasks {
    let mut m: StepMasks = Default::default();
    for (w, chunk) in m.iter_mut().zip(bytes.chunks_exact(8)) {
        *w = u64::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3], chunk[4], chunk[5], chunk[6], chunk[7]]);
    }
    m
}

fn read_shard(path: &Path, manifest: &Manifest) -> Result<Vec<Sample>, DatasetError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|source| DatasetError::Corrupt { path: path.to_path_buf(), source })?;
    let n = st
        .tensor("theta0")
        .map_err(|_| DatasetError::Tensor { path: path.to_path_buf(), name: "theta0", problem: "missing".into() })?
        .shape()
        .first()
        .copied()
        .unwrap_or(0);
    let side = manifest.input_conventions.image_side_px;
    let m = manifest.max_steps;
    let images = tensor(&st, path, "images", Dtype::U8, &[n, side, side])?;
    let theta0 = f32s(tensor(&st, path, "theta0", Dtype::F32, &[n])?);
    let lens = u32s(tensor(&st, path, "path_len", Dtype::U32, &[n])?);
    let paths = f32s(tensor(&st, path, "paths", Dtype::F32, &[n, m, 2])?);
    let labels = f32s(tensor(&st, path, "labels", Dtype::F32, &[n, m])?);
    let map_index: Vec<u32> = if st.names().contains(&"map_index") {
        u32s(tensor(&st, path, "map_index", Dtype::U32, &[n])?)
    } else {
        vec![0; n]
    };
    let masks = if st.names().contains(&"step_masks") {
        let vertices = lens.iter().map(|&l| l as usize).sum::<usize>();
        let bytes = tensor(&st, path, "step_masks", Dtype::U8, &[vertices, MASK_BYTES])?;
        Some(bytes.chunks_exact(MASK_BYTES).map(parse_masks).collect::<Vec<_>>())
    } else {
        None
    };
    let mut next_vertex = 0usize;
    let mut out = Vec::with_capacity(n);
    for (i, ((image, &th), &len)) in images.chunks_exact(side * side).zip(&theta0).zip(&lens).enumerate() {
        let len = len as usize;
        if len == 0 || len > m {
            let source = if len == 0 { SampleError::EmptyPath } else { SampleError::TooLong { len, max: m } };
            return Err(DatasetError::Sample { path: path.to_path_buf(), index: i, source });
        }
        let sample = Sample {
            image: image.to_vec(),
            theta0: th,
            path: paths[i * m * 2..(i * m + len) * 2].chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
            labels: labels[i * m..i * m + len].to_vec(),
            map_index: map_index[i],
            step_masks: masks.as_ref().map_or(Vec::new(), |all| all[next_vertex..next_vertex + len].to_vec()),
        };
        next_vertex += len;
        sample.validate(side, m).map_err(|source| DatasetError::Sample {
            path: path.to_path_buf(),
            index: i,
            source,
        })?;
        out.push(sample);
    }
    Ok(out)
}
