//! Reading and writing ROS `map_server` maps (YAML + PGM/PNG), exactly per SPEC §3.

use super::{CellState, GridError, Map};
use nalgebra::Point2;
use serde_yaml_ng::Value;
use std::path::{Path, PathBuf};

/// Everything that can be wrong with a map file. Each variant names the file, and the field
/// where one is at fault.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// A file could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The YAML file does not parse, or is not a mapping.
    #[error("{path}: not valid YAML: {message}")]
    Yaml {
        /// The YAML file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A required field is absent.
    #[error("{path}: missing field `{field}`")]
    MissingField {
        /// The YAML file.
        path: PathBuf,
        /// The field's name.
        field: &'static str,
    },
    /// A field has a value SPEC §3 does not allow.
    #[error("{path}: `{field}` {message}")]
    BadField {
        /// The YAML file.
        path: PathBuf,
        /// The field's name.
        field: &'static str,
        /// What is wrong with it and what it got.
        message: String,
    },
    /// `origin` has a yaw other than 0, which SPEC §3 lets us refuse.
    #[error("{path}: `origin` yaw must be 0 (got {yaw}); rotated maps are not supported — rotate the image instead")]
    UnsupportedYaw {
        /// The YAML file.
        path: PathBuf,
        /// The yaw given (rad).
        yaw: f64,
    },
    /// A `mode` other than `trinary` or `scale` (e.g. `raw`).
    #[error("{path}: `mode: {mode}` is not supported (use trinary or scale)")]
    UnsupportedMode {
        /// The YAML file.
        path: PathBuf,
        /// The mode given.
        mode: String,
    },
    /// The image that `image` names does not exist.
    #[error("{path}: image file not found (named by `image` in {yaml})")]
    MissingImage {
        /// Where the image was looked for (relative paths resolved against the YAML's folder).
        path: PathBuf,
        /// The YAML file that names it.
        yaml: PathBuf,
    },
    /// The image exists but does not decode, or is not 8-bit grey or RGB.
    #[error("{path}: unreadable image: {message}")]
    BadImage {
        /// The image file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// The image and metadata do not make a valid grid.
    #[error("{path}: {source}")]
    Grid {
        /// The image file.
        path: PathBuf,
        /// What is wrong with the grid.
        source: GridError,
    },
}

/// The fields of a map YAML that matter, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct MapMetadata {
    /// The image file, as written in the YAML (relative to the YAML's folder unless absolute).
    pub image: PathBuf,
    /// Cell side (m), > 0.
    pub resolution: f64,
    /// `[x, y, yaw]`: world position of the lower-left corner of the lower-left pixel (m), and
    /// a yaw that must be 0.
    pub origin: [f64; 3],
    /// Whether occupancy is v/255 rather than (255 − v)/255.
    pub negate: bool,
    /// Occupancy above which a pixel is occupied.
    pub occupied_thresh: f64,
    /// Occupancy below which a pixel is free; in between, unknown.
    pub free_thresh: f64,
}

/// Loads a ROS map from its YAML file.
pub fn load(yaml_path: &Path) -> Result<Map, MapError> {
    let text =
        std::fs::read_to_string(yaml_path).map_err(|source| MapError::Io { path: yaml_path.to_path_buf(), source })?;
    let meta = parse_metadata(yaml_path, &text)?;
    let image_path = if meta.image.is_absolute() {
        meta.image.clone()
    } else {
        yaml_path.parent().unwrap_or(Path::new(".")).join(&meta.image)
    };
    if !image_path.exists() {
        return Err(MapError::MissingImage { path: image_path, yaml: yaml_path.to_path_buf() });
    }
    let mut map = load_image(&image_path, &meta)?;
    map.source = Some(yaml_path.to_path_buf());
    Ok(map)
}

/// Parses and validates the YAML text of a map file.
pub fn parse_metadata(path: &Path, text: &str) -> Result<MapMetadata, MapError> {
    let p = || path.to_path_buf();
    let doc: Value = serde_yaml_ng::from_str(text).map_err(|e| MapError::Yaml { path: p(), message: e.to_string() })?;
    let Value::Mapping(fields) = doc else {
        return Err(MapError::Yaml { path: p(), message: "expected a mapping of fields".into() });
    };
    let get = |field: &'static str| fields.get(field);
    let required = |field: &'static str| get(field).ok_or(MapError::MissingField { path: p(), field });
    let number = |field: &'static str, v: &Value| -> Result<f64, MapError> {
        v.as_f64().filter(|x| x.is_finite()).ok_or_else(|| MapError::BadField {
            path: p(),
            field,
            message: format!("must be a finite number (got {})", show(v)),
        })
    };

    let image = match required("image")? {
        Value::String(s) if !s.trim().is_empty() => PathBuf::from(s.trim()),
        other => {
            return Err(MapError::BadField {
                path: p(),
                field: "image",
                message: format!("must be a file name (got {})", show(other)),
            });
        }
    };
    let resolution = number("resolution", required("resolution")?)?;
    if resolution <= 0.0 {
        return Err(MapError::BadField {
            path: p(),
            field: "resolution",
            message: format!("must be > 0 (got {resolution})"),
        });
    }
    let origin = match required("origin")? {
        Value::Sequence(items) if items.len() == 3 => {
            let mut o = [0.0; 3];
            for (slot, item) in o.iter_mut().zip(items) {
                *slot = number("origin", item)?;
            }
            o
        }
        other => {
            return Err(MapError::BadField {
                path: p(),
                field: "origin",
                message: format!("must be [x, y, yaw] (got {})", show(other)),
            });
        }
    };
    if origin[2].abs() > 1e-9 {
        return Err(MapError::UnsupportedYaw { path: p(), yaw: origin[2] });
    }
    let negate = match get("negate") {
        None => false,
        Some(Value::Number(n)) if n.as_i64() == Some(0) => false,
        Some(Value::Number(n)) if n.as_i64() == Some(1) => true,
        Some(Value::Bool(b)) => *b,
        Some(other) => {
            return Err(MapError::BadField {
                path: p(),
                field: "negate",
                message: format!("must be 0 or 1 (got {})", show(other)),
            });
        }
    };
    let occupied_thresh = number("occupied_thresh", required("occupied_thresh")?)?;
    let free_thresh = number("free_thresh", required("free_thresh")?)?;
    for (field, v) in [("occupied_thresh", occupied_thresh), ("free_thresh", free_thresh)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(MapError::BadField { path: p(), field, message: format!("must be in [0, 1] (got {v})") });
        }
    }
    if free_thresh > occupied_thresh {
        return Err(MapError::BadField {
            path: p(),
            field: "free_thresh",
            message: format!("must not exceed occupied_thresh ({free_thresh} > {occupied_thresh})"),
        });
    }
    if let Some(mode) = get("mode") {
        match mode.as_str() {
            Some("trinary") | Some("scale") => {}
            _ => return Err(MapError::UnsupportedMode { path: p(), mode: show(mode) }),
        }
    }
    Ok(MapMetadata { image, resolution, origin, negate, occupied_thresh, free_thresh })
}

fn show(v: &Value) -> String {
    serde_yaml_ng::to_string(v).map(|s| s.trim().to_string()).unwrap_or_else(|_| "?".into())
}

/// Classifies one pixel value per SPEC §3.
pub fn classify(v: u8, meta: &MapMetadata) -> CellState {
    let p = if meta.negate { f64::from(v) / 255.0 } else { (255.0 - f64::from(v)) / 255.0 };
    if p > meta.occupied_thresh {
        CellState::Occupied
    } else if p < meta.free_thresh {
        CellState::Free
    } else {
        CellState::Unknown
    }
}

fn load_image(path: &Path, meta: &MapMetadata) -> Result<Map, MapError> {
    let bad = |message: String| MapError::BadImage { path: path.to_path_buf(), message };
    let img = image::ImageReader::open(path)
        .map_err(|e| bad(e.to_string()))?
        .with_guessed_format()
        .map_err(|e| bad(e.to_string()))?
        .decode()
        .map_err(|e| bad(e.to_string()))?;
    use image::DynamicImage as D;
    // Grey values; colour is averaged over RGB as map_server does.
    let (w, h, grey): (u32, u32, Vec<u8>) = match img {
        D::ImageLuma8(g) => (g.width(), g.height(), g.into_raw()),
        D::ImageLumaA8(g) => (g.width(), g.height(), g.pixels().map(|p| p.0[0]).collect()),
        D::ImageRgb8(g) => (g.width(), g.height(), g.pixels().map(|p| avg(&p.0)).collect()),
        D::ImageRgba8(g) => (g.width(), g.height(), g.pixels().map(|p| avg(&p.0[..3])).collect()),
        other => return Err(bad(format!("only 8-bit grey or RGB images are supported (got {:?})", other.color()))),
    };
    let (w, h) = (w as usize, h as usize);
    let mut cells = vec![CellState::Unknown; w * h];
    for row in 0..h {
        // Image row 0 is the top of the map; our row 0 is the bottom.
        let iy = h - 1 - row;
        for ix in 0..w {
            cells[iy * w + ix] = classify(grey[row * w + ix], meta);
        }
    }
    let origin = Point2::new(meta.origin[0], meta.origin[1]);
    Map::from_cells(w, h, meta.resolution, origin, cells)
        .map_err(|source| MapError::Grid { path: path.to_path_buf(), source })
}

fn avg(c: &[u8]) -> u8 {
    let sum: u32 = c.iter().map(|&v| u32::from(v)).sum();
    (sum / c.len().max(1) as u32) as u8
}

/// Grey value written for each state: the gmapping convention (free 254, occupied 0,
/// unknown 205), which reads back to the same states under the default thresholds.
pub fn pixel_value(state: CellState) -> u8 {
    match state {
        CellState::Free => 254,
        CellState::Occupied => 0,
        CellState::Unknown => 205,
    }
}

/// Writes `map` as `yaml_path` plus a PGM image beside it (same stem).
pub fn save(map: &Map, yaml_path: &Path) -> Result<(), MapError> {
    let io = |path: &Path, source| MapError::Io { path: path.to_path_buf(), source };
    let stem = yaml_path.file_stem().and_then(|s| s.to_str()).unwrap_or("map");
    let image_name = format!("{stem}.pgm");
    let image_path = yaml_path.with_file_name(&image_name);
    let (w, h) = (map.width(), map.height());
    let mut pgm = format!("P5\n{w} {h}\n255\n").into_bytes();
    pgm.reserve(w * h);
    for row in 0..h {
        let iy = (h - 1 - row) as i64;
        pgm.extend((0..w as i64).map(|ix| pixel_value(map.cell(ix, iy))));
    }
    if let Some(dir) = yaml_path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    }
    std::fs::write(&image_path, pgm).map_err(|e| io(&image_path, e))?;
    let o = map.origin();
    let yaml = format!(
        "image: {image_name}\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        map.resolution(),
        o.x,
        o.y
    );
    std::fs::write(yaml_path, yaml).map_err(|e| io(yaml_path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(negate: bool) -> MapMetadata {
        MapMetadata {
            image: "x.pgm".into(),
            resolution: 0.05,
            origin: [0.0; 3],
            negate,
            occupied_thresh: 0.65,
            free_thresh: 0.196,
        }
    }

    #[test]
    fn thresholds_follow_map_server() {
        let m = meta(false);
        assert_eq!(classify(254, &m), CellState::Free);
        assert_eq!(classify(0, &m), CellState::Occupied);
        assert_eq!(classify(205, &m), CellState::Unknown);
        let n = meta(true);
        assert_eq!(classify(0, &n), CellState::Free);
        assert_eq!(classify(255, &n), CellState::Occupied);
    }
}
