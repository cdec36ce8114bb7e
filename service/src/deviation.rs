//! Deviation events (SPEC §5): the start configuration and the human's deviated path,
//! validated once into types the planners can trust.

use crate::system::Configuration;
use nalgebra::Point2;

/// Most points a human path may have (SPEC §5).
pub const MAX_PATH_POINTS: usize = 64;

/// Why a deviation event is not a well-formed request.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    #[error("`{what}` must be finite (got {value})")]
    NotFinite { what: &'static str, value: f64 },
    #[error("the human path needs at least 2 points (got {0})")]
    TooFewPoints(usize),
    #[error("the human path has {0} points; at most {MAX_PATH_POINTS} are allowed")]
    TooManyPoints(usize),
    #[error("the human path has zero length")]
    ZeroLength,
}

/// The human's deviated path: a polyline with its arc-length parametrisation.
#[derive(Debug, Clone, PartialEq)]
pub struct HumanPath {
    points: Vec<Point2<f64>>,
    /// `cumulative[i]` = arc length from the start to vertex i.
    cumulative: Vec<f64>,
}

impl HumanPath {
    /// Validates a polyline: 2 to 64 finite points and a positive length.
    pub fn new(points: Vec<Point2<f64>>) -> Result<Self, InputError> {
        if points.len() < 2 {
            return Err(InputError::TooFewPoints(points.len()));
        }
        if points.len() > MAX_PATH_POINTS {
            return Err(InputError::TooManyPoints(points.len()));
        }
        for p in &points {
            for value in [p.x, p.y] {
                if !value.is_finite() {
                    return Err(InputError::NotFinite { what: "human_path", value });
                }
            }
        }
        let mut cumulative = Vec::with_capacity(points.len());
        let mut s = 0.0;
        cumulative.push(0.0);
        for w in points.windows(2) {
            s += (w[1] - w[0]).norm();
            cumulative.push(s);
        }
        if !(s > 0.0 && s.is_finite()) {
            return Err(InputError::ZeroLength);
        }
        Ok(Self { points, cumulative })
    }

    pub fn points(&self) -> &[Point2<f64>] {
        &self.points
    }
    /// Total arc length S.
    pub fn length(&self) -> f64 {
        self.cumulative.last().copied().unwrap_or(0.0)
    }
    /// Arc length at each vertex.
    pub fn vertex_s(&self) -> &[f64] {
        &self.cumulative
    }

    /// p_h(s), clamped to [0, S].
    pub fn point_at(&self, s: f64) -> Point2<f64> {
        let s = s.clamp(0.0, self.length());
        // First vertex whose arc length reaches s; the segment ending there contains s.
        let i = self.cumulative.partition_point(|&c| c < s).clamp(1, self.points.len() - 1);
        let (s0, s1) = (self.cumulative[i - 1], self.cumulative[i]);
        let t = if s1 > s0 { (s - s0) / (s1 - s0) } else { 0.0 };
        self.points[i - 1] + t * (self.points[i] - self.points[i - 1])
    }

    pub fn start(&self) -> Point2<f64> {
        self.points[0]
    }
}

/// A deviation event: the system's current configuration and the human's deviated path.
#[derive(Debug, Clone, PartialEq)]
pub struct Deviation {
    pub theta0: f64,
    pub path: HumanPath,
}

impl Deviation {
    /// Validates raw input (θ0 and the path's points).
    pub fn new(theta0: f64, points: Vec<Point2<f64>>) -> Result<Self, InputError> {
        if !theta0.is_finite() {
            return Err(InputError::NotFinite { what: "theta0", value: theta0 });
        }
        Ok(Self { theta0, path: HumanPath::new(points)? })
    }

    /// From `[[x, y], ...]` pairs as they come in JSON or over the wire.
    pub fn from_pairs(theta0: f64, points: &[[f64; 2]]) -> Result<Self, InputError> {
        Self::new(theta0, points.iter().map(|p| Point2::new(p[0], p[1])).collect())
    }

    /// The configuration at arc length s with orientation θ.
    pub fn configuration(&self, s: f64, theta: f64) -> Configuration {
        Configuration::new(self.path.point_at(s), theta)
    }

    pub fn start(&self) -> Configuration {
        Configuration::new(self.path.start(), self.theta0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_length_interpolation() {
        let p = HumanPath::new(vec![Point2::new(0.0, 0.0), Point2::new(3.0, 0.0), Point2::new(3.0, 4.0)]).unwrap();
        assert_eq!(p.length(), 7.0);
        assert_eq!(p.point_at(1.5), Point2::new(1.5, 0.0));
        assert_eq!(p.point_at(5.0), Point2::new(3.0, 2.0));
        assert_eq!(p.point_at(99.0), Point2::new(3.0, 4.0));
        assert_eq!(p.point_at(0.0), Point2::new(0.0, 0.0));
    }

    #[test]
    fn bad_paths_are_typed_errors() {
        assert_eq!(HumanPath::new(vec![Point2::origin()]).unwrap_err(), InputError::TooFewPoints(1));
        assert_eq!(HumanPath::new(vec![Point2::origin(); 65]).unwrap_err(), InputError::TooManyPoints(65));
        assert_eq!(HumanPath::new(vec![Point2::origin(); 3]).unwrap_err(), InputError::ZeroLength);
        assert!(matches!(
            HumanPath::new(vec![Point2::origin(), Point2::new(f64::NAN, 0.0)]),
            Err(InputError::NotFinite { .. })
        ));
        assert!(matches!(Deviation::new(f64::INFINITY, vec![]), Err(InputError::NotFinite { what: "theta0", .. })));
    }
}
