//! Backup plans (SPEC §6): polylines in (s, θ) and what they imply for the robot.

use crate::collision::State;
use crate::deviation::Deviation;
use crate::system::{Configuration, SystemParams};
use nalgebra::Point2;
use serde::{Deserialize, Serialize};

/// A backup plan: waypoints (s_k, θ_k) with s_0 = 0, θ_0 = θ0, s strictly increasing and
/// s_K = S; θ is unwrapped (SPEC §2).
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The waypoints, from (0, θ0) to s = S.
    pub waypoints: Vec<State>,
}

impl Plan {
    /// θ(s) by linear interpolation between waypoints (clamped to the ends).
    pub fn theta_at(&self, s: f64) -> f64 {
        let w = &self.waypoints;
        let Some(first) = w.first() else { return 0.0 };
        let i = w.partition_point(|p| p.s < s);
        if i == 0 {
            return first.theta;
        }
        let Some(b) = w.get(i) else { return w[w.len() - 1].theta };
        let a = w[i - 1];
        let t = if b.s > a.s { (s - a.s) / (b.s - a.s) } else { 0.0 };
        a.theta + t * (b.theta - a.theta)
    }

    /// θ at each vertex of the human path (SPEC §10 `theta_at_vertices`).
    pub fn theta_at_vertices(&self, deviation: &Deviation) -> Vec<f64> {
        deviation.path().vertex_s().iter().map(|&s| self.theta_at(s)).collect()
    }

    /// The robot's pivot at each waypoint (SPEC §10 `robot_path`).
    pub fn robot_path(&self, deviation: &Deviation, system: &SystemParams) -> Vec<Point2<f64>> {
        self.waypoints
            .iter()
            .map(|w| Configuration::new(deviation.path().point_at(w.s), w.theta).robot(system))
            .collect()
    }
}

/// What a planner did, for the plan's `stats` (SPEC §10).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanStats {
    /// Wall time of the whole request, inference included.
    pub time_ms: f64,
    /// Time of the network's inference (guided planner only).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub inference_ms: Option<f64>,
    /// Search iterations (RRT) or expanded states (lattice).
    pub iterations: u64,
    /// Nodes in the tree (RRT) or states (lattice).
    pub tree_size: u64,
    /// Configuration checks.
    pub collision_checks: u64,
    /// A certified lower bound (m) on the plan's clearance from every blocking square, over
    /// the whole footprint and the whole motion (sweep planner).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub min_clearance: Option<f64>,
    /// True when the plan is not certified to keep the safety margin: none that does was
    /// found, so this is the safest exactly valid plan found (SPEC §6).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub below_margin: Option<bool>,
    /// Σ|Δθ| over the plan (rad).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub total_rotation: Option<f64>,
    /// Exact motion checks the sweep planner spent resolving the band (configurations its
    /// masks call neither certainly free nor certainly blocked); absent when it needed none.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub band_checks: Option<u64>,
}
