//! The JSON interchange formats: plan records (SPEC §10) and case files.

use crate::deviation::Deviation;
use crate::map::{self, Map};
use crate::plan::PlanStats;
use crate::planner::PlanResult;
use crate::system::SystemParams;
use serde::{Deserialize, Deserializer, Serialize};
use std::path::{Path, PathBuf};
use tandem_types::{PlanStatus, Planner};

/// One plan object of SPEC §10, plus optional fields that commands add.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanRecord {
    /// The map's YAML path, or `generated:seed=N` for a built-in floor plan.
    pub map: Option<String>,
    /// The footprint it was planned for.
    pub system: SystemParams,
    /// θ0 (`null` when the request had none that parses).
    #[serde(deserialize_with = "nullable_f64")]
    pub theta0: f64,
    /// The human's path, as given.
    pub human_path: Vec<[f64; 2]>,
    /// The outcome.
    pub status: PlanStatus,
    /// The planner that answered (the one asked for when none ran).
    pub planner: Option<Planner>,
    /// (s, θ) waypoints of the plan; empty without one.
    pub waypoints: Vec<[f64; 2]>,
    /// The robot's pivot at each waypoint.
    pub robot_path: Vec<[f64; 2]>,
    /// θ at each human path vertex.
    pub theta_at_vertices: Vec<f64>,
    /// What it cost.
    pub stats: PlanStats,
    /// Why there is no plan (any status but ok/fallback).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub reason: Option<String>,
    /// The reason in words, where `reason` is a code.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub detail: Option<String>,
    /// With `infeasible`: how far the system can get (SPEC §10, [`PlanResult::reach_s`]).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub reach_s: Option<f64>,
    /// Index of the case in its cases file.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub case: Option<usize>,
    /// The planner's seed, so that a run can be repeated.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub seed: Option<u64>,
    /// End-to-end latency seen by a client (`tandem load`).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub latency_ms: Option<f64>,
}

/// JSON has no NaN: a θ0 that could not be parsed is written as `null` and read back as NaN.
fn nullable_f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

impl PlanRecord {
    /// The record of a planner's result on `deviation`.
    pub fn from_result(map: &MapRef, system: &SystemParams, deviation: &Deviation, result: &PlanResult) -> Self {
        let human_path = deviation.path().to_pairs();
        let mut record = Self::new(map, system, deviation.theta0(), human_path, result.status(), Some(result.planner));
        record.stats = result.stats.clone();
        // SPEC §10: an infeasible plan's `reason` is its code; the sentence goes to `detail`.
        match result.infeasible_reason() {
            Some(code) => (record.reason, record.detail) = (Some(code.name().into()), result.reason()),
            None => record.reason = result.reason(),
        }
        record.reach_s = result.reach_s();
        if let Some(plan) = result.plan() {
            record.waypoints = plan.waypoints.iter().map(|w| [w.s, w.theta]).collect();
            record.robot_path = plan.robot_path(deviation, system).iter().map(|p| [p.x, p.y]).collect();
            record.theta_at_vertices = plan.theta_at_vertices(deviation);
        }
        record
    }

    /// A `bad_request` record for input that never became a [`Deviation`].
    pub fn bad_request(
        map: &MapRef,
        system: &SystemParams,
        theta0: f64,
        human_path: Vec<[f64; 2]>,
        planner: Planner,
        reason: String,
    ) -> Self {
        let mut r = Self::new(map, system, theta0, human_path, PlanStatus::BadRequest, Some(planner));
        r.reason = Some(reason);
        r
    }

    /// A record with no plan and no stats yet.
    pub fn new(
        map: &MapRef,
        system: &SystemParams,
        theta0: f64,
        human_path: Vec<[f64; 2]>,
        status: PlanStatus,
        planner: Option<Planner>,
    ) -> Self {
        Self {
            map: Some(map.label()),
            system: *system,
            theta0,
            human_path,
            status,
            planner,
            waypoints: Vec::new(),
            robot_path: Vec::new(),
            theta_at_vertices: Vec::new(),
            stats: PlanStats::default(),
            reason: None,
            detail: None,
            reach_s: None,
            case: None,
            seed: None,
            latency_ms: None,
        }
    }
}

/// A file of plans: `{"cases": [...]}` (`tandem plan`), `{"plans": [...]}` (`tandem load`,
/// `tandem eval`) or a bare list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PlansFile {
    /// `{"cases": [...]}`.
    Cases {
        /// The plans.
        cases: Vec<PlanRecord>,
    },
    /// `{"plans": [...]}`.
    Plans {
        /// The plans.
        plans: Vec<PlanRecord>,
    },
    /// A bare JSON list.
    List(Vec<PlanRecord>),
}

impl PlansFile {
    /// The plans, whichever shape held them.
    pub fn into_records(self) -> Vec<PlanRecord> {
        match self {
            PlansFile::Cases { cases: plans } | PlansFile::Plans { plans } | PlansFile::List(plans) => plans,
        }
    }
}

/// Where a map came from, so that plans can name it and readers can load it again.
#[derive(Debug, Clone, PartialEq)]
pub enum MapRef {
    /// A ROS map YAML file.
    File(PathBuf),
    /// A built-in floor plan: [`map::generate::generate`] with default options and this seed.
    Generated {
        /// The floor plan's seed.
        seed: u64,
    },
}

/// A map reference that cannot be resolved.
#[derive(Debug, thiserror::Error)]
pub enum MapRefError {
    /// The map file cannot be loaded.
    #[error(transparent)]
    Map(#[from] map::ros::MapError),
    /// The floor plan generator refused its options.
    #[error("cannot generate floor plan: {0}")]
    Generate(#[from] map::GridError),
    /// A `generated:` label that is not `generated:seed=N`.
    #[error("bad map reference `{0}`: expected a YAML path or `generated:seed=N`")]
    Bad(String),
}

impl MapRef {
    /// Reads a label: `generated:seed=N`, else a YAML path. The inverse of [`MapRef::label`].
    pub fn parse(s: &str) -> Result<Self, MapRefError> {
        match s.strip_prefix("generated:") {
            Some(rest) => rest
                .strip_prefix("seed=")
                .and_then(|n| n.parse().ok())
                .map(|seed| MapRef::Generated { seed })
                .ok_or_else(|| MapRefError::Bad(s.into())),
            None => Ok(MapRef::File(PathBuf::from(s))),
        }
    }

    /// What a plan's `map` field holds for this map: the path, or `generated:seed=N`.
    pub fn label(&self) -> String {
        match self {
            MapRef::File(p) => p.display().to_string(),
            MapRef::Generated { seed } => format!("generated:seed={seed}"),
        }
    }

    /// Loads the file, or generates the floor plan again (same seed, same map).
    pub fn load(&self) -> Result<Map, MapRefError> {
        match self {
            MapRef::File(p) => Ok(map::ros::load(p)?),
            MapRef::Generated { seed } => {
                Ok(map::generate::generate(*seed, &map::generate::FloorPlanOptions::default())?)
            }
        }
    }

    /// The built-in default map.
    pub fn default_generated() -> Self {
        MapRef::Generated { seed: map::generate::DEFAULT_SEED }
    }

    /// The map a command uses: `--map` if given, else the map a file names, else the
    /// built-in floor plan.
    pub fn resolve(map_arg: Option<&Path>, named: Option<&str>) -> Result<Self, MapRefError> {
        match (map_arg, named) {
            (Some(p), _) => Ok(MapRef::File(p.to_path_buf())),
            (None, Some(label)) => MapRef::parse(label),
            (None, None) => Ok(MapRef::default_generated()),
        }
    }

    /// `path` if given, else the built-in floor plan.
    pub fn from_option(path: Option<&Path>) -> Self {
        path.map_or_else(Self::default_generated, |p| MapRef::File(p.to_path_buf()))
    }
}

/// A cases file (`tandem cases` writes it, `tandem plan --cases` reads it): deviation events
/// and, optionally, the map and footprint they belong to. Cases stay raw JSON so that one
/// malformed case becomes one `bad_request` plan, not a failed file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CasesFile {
    /// The map the cases were drawn on, as a [`MapRef`] label.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<String>,
    /// The footprint the cases were drawn for (their start and path are free for it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub system: Option<SystemParams>,
    /// The seed the cases were drawn with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The deviation events, each a JSON object with `theta0` and `human_path`.
    pub cases: Vec<serde_json::Value>,
    /// Where it was read from, for errors (empty for a file made in memory).
    #[serde(skip)]
    pub source: PathBuf,
}

/// A cases file that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum CasesError {
    /// The file cannot be read.
    #[error("{path}: cannot read: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a cases file.
    #[error("{path}: not a cases file (expected {{\"cases\": [...]}}): {source}")]
    Format {
        /// The file.
        path: PathBuf,
        /// serde's verdict.
        source: serde_json::Error,
    },
    /// The file names no map of its own and its cases name different ones (or different
    /// footprints): which one to plan on is the caller's choice (`--map`, `--system`).
    #[error("{path}: its cases name different {what}s and the file names none: choose one (--{what})")]
    Mixed {
        /// The file.
        path: PathBuf,
        /// `map` or `system`.
        what: &'static str,
    },
    /// The map label the file or its cases give names no map.
    #[error(transparent)]
    Map(#[from] MapRefError),
}

impl CasesFile {
    /// Reads a cases file; each case stays raw until [`CasesFile::specs`].
    ///
    /// # Errors
    /// [`CasesError`] when the file cannot be read or is no cases file.
    pub fn read(path: &Path) -> Result<Self, CasesError> {
        let text = std::fs::read_to_string(path).map_err(|source| CasesError::Read { path: path.into(), source })?;
        let mut file: Self =
            serde_json::from_str(&text).map_err(|source| CasesError::Format { path: path.into(), source })?;
        file.source = path.into();
        Ok(file)
    }

    /// The map to plan the cases on: `given` (`--map`) if any, else the file's own, else the
    /// one its cases all name (a plans file, `tandem plan --out`, names it per case, so that
    /// planning one again never falls back to the built-in floor plan unnoticed), else the
    /// built-in floor plan.
    ///
    /// # Errors
    /// [`CasesError::Mixed`] when none is given, the file names none and its cases name
    /// different ones; [`CasesError::Map`] for a label that names no map.
    pub fn map_ref(&self, given: Option<&Path>) -> Result<MapRef, CasesError> {
        let named = match (given, &self.map) {
            (Some(_), _) => None,
            (None, Some(map)) => Some(map.clone()),
            (None, None) => self.common("map")?,
        };
        Ok(MapRef::resolve(given, named.as_deref())?)
    }

    /// The footprint to plan the cases for: `given` (`--system`) if any, else found as
    /// [`CasesFile::map_ref`] finds the map, else the SPEC's.
    ///
    /// # Errors
    /// [`CasesError::Mixed`] when none is given, the file names none and its cases name
    /// different ones.
    pub fn system_for(&self, given: Option<SystemParams>) -> Result<SystemParams, CasesError> {
        let named = match (given, self.system) {
            (Some(system), _) | (None, Some(system)) => Some(system),
            (None, None) => self.common("system")?,
        };
        Ok(named.unwrap_or_default())
    }

    /// The value of `field` that every case giving it agrees on (None: no case gives one
    /// that parses).
    fn common<T: serde::de::DeserializeOwned + PartialEq>(&self, field: &'static str) -> Result<Option<T>, CasesError> {
        let mut found: Option<T> = None;
        for value in self.cases.iter().filter_map(|case| case.get(field)) {
            let Ok(value) = T::deserialize(value) else { continue };
            match &found {
                Some(known) if *known != value => {
                    return Err(CasesError::Mixed { path: self.source.clone(), what: field });
                }
                Some(_) => {}
                None => found = Some(value),
            }
        }
        Ok(found)
    }

    /// Every case, parsed as far as planning needs it; a malformed one is an error message
    /// naming its index, so that the caller decides whether it fails the file or one plan.
    pub fn specs(&self) -> Vec<Result<CaseSpec, String>> {
        self.cases
            .iter()
            .enumerate()
            .map(|(i, raw)| CaseSpec::deserialize(raw).map_err(|e| format!("case {i}: {e}")))
            .collect()
    }
}

/// One case, as far as planning needs it (extra fields are ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseSpec {
    /// θ0 (rad).
    pub theta0: f64,
    /// The human's path.
    pub human_path: Vec<[f64; 2]>,
}
