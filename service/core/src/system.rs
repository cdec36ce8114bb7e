//! The human–table–robot system (SPEC §4): its footprint and configurations.

use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

/// The footprint and motion limit of the system. Serialised in every plan (SPEC §10).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SystemParams {
    /// Distance L between the human's and the robot's pivots (m).
    pub pivot_distance: f64,
    /// Table rectangle along θ, centred at the pivots' midpoint (m).
    pub table_length: f64,
    /// Table rectangle across θ (m).
    pub table_width: f64,
    /// Disc at the human's pivot (m).
    pub human_radius: f64,
    /// Disc at the robot's pivot (m).
    pub robot_radius: f64,
    /// Bound on |dθ/ds| (rad per metre walked by the human).
    pub max_turn_rate: f64,
}

impl Default for SystemParams {
    fn default() -> Self {
        Self {
            pivot_distance: 2.2,
            table_length: 1.6,
            table_width: 0.8,
            human_radius: 0.3,
            robot_radius: 0.35,
            max_turn_rate: std::f64::consts::FRAC_PI_4,
        }
    }
}

/// A footprint parameter that is not a positive finite number.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("system: `{field}` must be a finite number > 0 (got {value})")]
pub struct SystemError {
    /// The parameter's name in [`SystemParams`].
    pub field: &'static str,
    /// What it was.
    pub value: f64,
}

impl SystemParams {
    /// Checks that every parameter is a positive finite number.
    pub fn validate(&self) -> Result<(), SystemError> {
        for (field, value) in [
            ("pivot_distance", self.pivot_distance),
            ("table_length", self.table_length),
            ("table_width", self.table_width),
            ("human_radius", self.human_radius),
            ("robot_radius", self.robot_radius),
            ("max_turn_rate", self.max_turn_rate),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SystemError { field, value });
            }
        }
        Ok(())
    }

    /// The largest distance of any footprint point from the human's pivot: how far a point
    /// can move per radian of rotation (SPEC §6).
    pub fn reach(&self) -> f64 {
        let corner = Vector2::new(0.5 * self.pivot_distance + 0.5 * self.table_length, 0.5 * self.table_width).norm();
        (self.pivot_distance + self.robot_radius).max(corner).max(self.human_radius)
    }

    /// Bound on how far any footprint point moves between two configurations whose human
    /// positions are `ds` apart along the path and whose orientations differ by `dtheta`.
    pub fn max_point_move(&self, ds: f64, dtheta: f64) -> f64 {
        ds.abs() + self.reach() * dtheta.abs()
    }

    /// The robot's pivot p_h + L·u with the human's at `human` and the unit heading `u` (for
    /// callers that already have the heading: it costs a `sin_cos`).
    pub fn robot_at(&self, human: Point2<f64>, u: Vector2<f64>) -> Point2<f64> {
        human + self.pivot_distance * u
    }

    /// The table's centre (the pivots' midpoint) with the human at `human`, heading `u`.
    pub fn table_center_at(&self, human: Point2<f64>, u: Vector2<f64>) -> Point2<f64> {
        human + 0.5 * self.pivot_distance * u
    }
}

/// A configuration q = (p_h, θ): the human's pivot and the direction from human to robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Configuration {
    /// The human's pivot p_h, world frame (m).
    pub human: Point2<f64>,
    /// θ: direction from the human to the robot (rad, counter-clockwise from +x).
    pub theta: f64,
}

impl Configuration {
    /// The configuration (p_h, θ).
    pub fn new(human: Point2<f64>, theta: f64) -> Self {
        Self { human, theta }
    }

    /// Unit vector from the human towards the robot.
    pub fn heading(&self) -> Vector2<f64> {
        Vector2::new(self.theta.cos(), self.theta.sin())
    }

    /// The robot's pivot p_r = p_h + L·(cos θ, sin θ).
    pub fn robot(&self, system: &SystemParams) -> Point2<f64> {
        system.robot_at(self.human, self.heading())
    }

    /// The centre of the table (the pivots' midpoint).
    pub fn table_center(&self, system: &SystemParams) -> Point2<f64> {
        system.table_center_at(self.human, self.heading())
    }
}

/// Wraps an angle into (−π, π].
///
/// Hot: the RRT's nearest-neighbour scan wraps one difference per node. `rem_euclid` is a
/// software `fmod` on the default x86-64 target (no SSE4.1 rounding either), and took 27 % of
/// plain RRT's time at the exact model on intel; a multiple of 2π found with an integer cast
/// costs a few instructions. Angles beyond ±10⁹ rad (never reached from a valid θ0) keep the
/// exact remainder.
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if a > -PI && a <= PI {
        return a;
    }
    if a.is_nan() || a.abs() >= 1e9 {
        let w = a.rem_euclid(TAU);
        return if w > PI { w - TAU } else { w };
    }
    let turns = crate::map::floor_to_i64(a / TAU + 0.5) as f64;
    let w = a - turns * TAU;
    if w > PI {
        w - TAU
    } else if w <= -PI {
        w + TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reach_is_the_far_edge_of_the_robot_disc_by_default() {
        assert!((SystemParams::default().reach() - 2.55).abs() < 1e-12);
    }

    #[test]
    fn validation_names_the_field() {
        let s = SystemParams { table_width: f64::NAN, ..Default::default() };
        assert_eq!(s.validate().unwrap_err().field, "table_width");
    }

    #[test]
    fn wrap_angle_agrees_with_the_exact_remainder() {
        use std::f64::consts::{PI, TAU};
        let exact = |a: f64| {
            let w = a.rem_euclid(TAU);
            if w > PI { w - TAU } else { w }
        };
        let mut a = -1e4;
        while a < 1e4 {
            let (w, e) = (wrap_angle(a), exact(a));
            let diff = (w - e).abs();
            assert!(w > -PI && w <= PI, "{a}: {w}");
            assert!(diff < 1e-9 || (diff - TAU).abs() < 1e-9, "{a}: {w} vs {e}");
            a += 0.37;
        }
        for a in [PI, -PI, 3.0 * PI, -3.0 * PI, 1e12, -1e12, f64::MAX] {
            let w = wrap_angle(a);
            assert!(w > -PI - 1e-12 && w <= PI + 1e-12, "{a}: {w}");
        }
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for a in [-10.0, -3.2, 0.0, 3.2, 7.0, std::f64::consts::PI] {
            let w = wrap_angle(a);
            assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI + 1e-12);
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }
}
