//! The JSON interchange formats: plan records (SPEC §10) and case files.

use crate::deviation::Deviation;
use crate::map::{self, Map};
use crate::plan::PlanStats;
use crate::planner::{PlanOutcome, PlanResult};
use crate::system::SystemParams;
use serde::{Deserialize, Deserializer, Serialize};
use std::path::{Path, PathBuf};

/// Plan status, as SPEC §10 names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ok,
    Fallback,
    Infeasible,
    NoPlan,
    BadRequest,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Fallback => "fallback",
            Status::Infeasible => "infeasible",
            Status::NoPlan => "no_plan",
            Status::BadRequest => "bad_request",
        }
    }
    /// Whether the record carries a plan the robot may follow.
    pub fn has_plan(self) -> bool {
        matches!(self, Status::Ok | Status::Fallback)
    }
}

/// One plan object of SPEC §10, plus optional fields that commands add.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanRecord {
    /// The map's YAML path, or `generated:seed=N` for a built-in floor plan.
    pub map: Option<String>,
    pub system: SystemParams,
    #[serde(deserialize_with = "nullable_f64")]
    pub theta0: f64,
    pub human_path: Vec<[f64; 2]>,
    pub status: Status,
    pub planner: String,
    pub waypoints: Vec<[f64; 2]>,
    pub robot_path: Vec<[f64; 2]>,
    pub theta_at_vertices: Vec<f64>,
    pub stats: PlanStats,
    /// Why there is no plan (any status but ok/fallback).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub reason: Option<String>,
    /// Index of the case in its cases file.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub case: Option<usize>,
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
    pub fn from_result(map: &MapRef, system: &SystemParams, deviation: &Deviation, planner: &str, result: &PlanResult) -> Self {
        let human_path = deviation.path.points().iter().map(|p| [p.x, p.y]).collect();
        let mut record = Self::new(map, system, deviation.theta0, human_path, Status::Ok, planner);
        record.stats = result.stats.clone();
        match &result.outcome {
            PlanOutcome::Found(plan) => {
                if let Some(why) = &result.fallback {
                    record.status = Status::Fallback;
                    record.reason = Some(format!("found by plain RRT: {why}"));
                }
                record.waypoints = plan.waypoints.iter().map(|w| [w.s, w.theta]).collect();
                record.robot_path = plan.robot_path(deviation, system).iter().map(|p| [p.x, p.y]).collect();
                record.theta_at_vertices = plan.theta_at_vertices(deviation);
            }
            PlanOutcome::StartInCollision => {
                record.status = Status::Infeasible;
                record.reason = Some("the start configuration is not free".into());
            }
            PlanOutcome::HumanPathBlocked { s } => {
                record.status = Status::Infeasible;
                record.reason = Some(format!("the human's own path is blocked at s = {s:.2} m"));
            }
            PlanOutcome::NoPlan { reason } => {
                record.status = Status::NoPlan;
                record.reason = Some(reason.describe().into());
            }
            PlanOutcome::BadInput(e) => {
                record.status = Status::BadRequest;
                record.reason = Some(e.to_string());
            }
        }
        record
    }

    /// A `bad_request` record for input that never became a [`Deviation`].
    pub fn bad_request(map: &MapRef, system: &SystemParams, theta0: f64, human_path: Vec<[f64; 2]>, planner: &str, reason: String) -> Self {
        let mut r = Self::new(map, system, theta0, human_path, Status::BadRequest, planner);
        r.reason = Some(reason);
        r
    }

    /// A record with no plan and no stats yet.
    pub fn new(map: &MapRef, system: &SystemParams, theta0: f64, human_path: Vec<[f64; 2]>, status: Status, planner: &str) -> Self {
        Self {
            map: Some(map.label()),
            system: *system,
            theta0,
            human_path,
            status,
            planner: planner.into(),
            waypoints: Vec::new(),
            robot_path: Vec::new(),
            theta_at_vertices: Vec::new(),
            stats: PlanStats::default(),
            reason: None,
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
    Cases { cases: Vec<PlanRecord> },
    Plans { plans: Vec<PlanRecord> },
    List(Vec<PlanRecord>),
}

impl PlansFile {
    pub fn into_records(self) -> Vec<PlanRecord> {
        match self {
            PlansFile::Cases { cases: plans } | PlansFile::Plans { plans } | PlansFile::List(plans) => plans,
        }
    }
}

/// Where a map came from, so that plans can name it and readers can load it again.
#[derive(Debug, Clone, PartialEq)]
pub enum MapRef {
    File(PathBuf),
    /// A built-in floor plan: [`map::generate::generate`] with default options and this seed.
    Generated { seed: u64 },
}

/// A map reference that cannot be resolved.
#[derive(Debug, thiserror::Error)]
pub enum MapRefError {
    #[error(transparent)]
    Map(#[from] map::ros::MapError),
    #[error("cannot generate floor plan: {0}")]
    Generate(#[from] map::GridError),
    #[error("bad map reference `{0}`: expected a YAML path or `generated:seed=N`")]
    Bad(String),
}

impl MapRef {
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

    pub fn label(&self) -> String {
        match self {
            MapRef::File(p) => p.display().to_string(),
            MapRef::Generated { seed } => format!("generated:seed={seed}"),
        }
    }

    pub fn load(&self) -> Result<Map, MapRefError> {
        match self {
            MapRef::File(p) => Ok(map::ros::load(p)?),
            MapRef::Generated { seed } => Ok(map::generate::generate(*seed, &map::generate::FloorPlanOptions::default())?),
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
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub system: Option<SystemParams>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    pub cases: Vec<serde_json::Value>,
}

/// One case, as far as planning needs it (extra fields are ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseSpec {
    pub theta0: f64,
    pub human_path: Vec<[f64; 2]>,
}
