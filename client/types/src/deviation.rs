//! Deviation events (SPEC §5): the start orientation and the human's deviated path,
//! validated once — by the client before it sends, by the server when it reads — into a type
//! that every planner trusts without checking again.

use crate::vocabulary::ErrorReason;
use nalgebra::Point2;
use serde::ser::{Serialize, SerializeStruct, Serializer};

/// Most points a human path may have (SPEC §5): what a request carries and a planner takes.
pub const MAX_PATH_POINTS: usize = 64;

/// Largest |x| or |y| of a path point (m): 100 km covers any building's map frame, and keeps
/// every sum and product of the planners far from floating-point overflow.
pub const MAX_COORDINATE: f64 = 1e5;

/// Largest |θ0| (rad). θ0 is unwrapped (SPEC §2) but at |θ| ≳ 1e16 adding a turn no longer
/// changes it; 1e4 rad leaves turns of 1e-9 rad exact.
pub const MAX_THETA0: f64 = 1e4;

/// Shortest path (m): below a millimetre a deviation has nothing to plan, and steps of a few
/// ulps would make arc lengths meaningless.
pub const MIN_PATH_LENGTH: f64 = 1e-3;

/// Why a deviation event is not a well-formed request.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    /// A number is NaN or infinite.
    #[error("`{field}` must be finite (got {value})")]
    NotFinite {
        /// `theta0` or `human_path`.
        what: &'static str,
        /// The exact value's name, e.g. `human_path[3].y`.
        field: String,
        /// What it was.
        value: f64,
    },
    /// The path has fewer than 2 points: a start and at least one point to walk to.
    #[error("the human path needs at least 2 points, its start p_h(0) and one more (got {0})")]
    TooFewPoints(usize),
    /// The path has more than [`MAX_PATH_POINTS`] points.
    #[error("the human path has {0} points; at most {MAX_PATH_POINTS} are allowed")]
    TooManyPoints(usize),
    /// The path is shorter than [`MIN_PATH_LENGTH`] (all points equal, or steps of a few ulps).
    #[error("the human path is {0} m long; it must be at least {MIN_PATH_LENGTH} m")]
    ZeroLength(f64),
    /// A number is finite but outside the range a deviation may have.
    #[error("`{field}` = {value} is out of range (|value| ≤ {limit})")]
    OutOfRange {
        /// The exact value's name, e.g. `human_path[3].y` or `theta0`.
        field: String,
        /// What it was.
        value: f64,
        /// The bound on its magnitude ([`MAX_COORDINATE`], [`MAX_THETA0`]).
        limit: f64,
    },
}

impl InputError {
    /// The reason a server sends back with `bad_request` for this error.
    #[must_use]
    pub fn reason(&self) -> ErrorReason {
        match self {
            Self::NotFinite { .. } => ErrorReason::NonFinite,
            Self::OutOfRange { .. } => ErrorReason::OutOfRange,
            Self::ZeroLength(_) => ErrorReason::ZeroLength,
            Self::TooFewPoints(0) => ErrorReason::EmptyPath,
            Self::TooFewPoints(_) => ErrorReason::TooFewPoints,
            Self::TooManyPoints(_) => ErrorReason::PathTooLong,
        }
    }
}

/// The human's deviated path: a polyline with its arc-length parametrisation.
#[derive(Debug, Clone, PartialEq)]
pub struct HumanPath {
    points: Vec<Point2<f64>>,
    /// `cumulative[i]` = arc length from the start to vertex i.
    cumulative: Vec<f64>,
}

impl HumanPath {
    /// Validates a polyline: 2 to [`MAX_PATH_POINTS`] finite points and a finite positive
    /// length.
    ///
    /// # Errors
    /// The first [`InputError`] that applies.
    pub fn new(points: Vec<Point2<f64>>) -> Result<Self, InputError> {
        if points.len() < 2 {
            return Err(InputError::TooFewPoints(points.len()));
        }
        if points.len() > MAX_PATH_POINTS {
            return Err(InputError::TooManyPoints(points.len()));
        }
        for (i, p) in points.iter().enumerate() {
            for (axis, value) in [("x", p.x), ("y", p.y)] {
                let field = || format!("human_path[{i}].{axis}");
                if !value.is_finite() {
                    return Err(InputError::NotFinite { what: "human_path", field: field(), value });
                }
                if value.abs() > MAX_COORDINATE {
                    return Err(InputError::OutOfRange { field: field(), value, limit: MAX_COORDINATE });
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
        // Finite: every point is within MAX_COORDINATE.
        if s < MIN_PATH_LENGTH {
            return Err(InputError::ZeroLength(s));
        }
        Ok(Self { points, cumulative })
    }

    /// The vertices p_h(0), …, p_h(T).
    #[inline]
    pub fn points(&self) -> &[Point2<f64>] {
        &self.points
    }

    /// Total arc length S.
    #[inline]
    pub fn length(&self) -> f64 {
        self.cumulative.last().copied().unwrap_or(0.0)
    }

    /// Arc length at each vertex.
    #[inline]
    pub fn vertex_s(&self) -> &[f64] {
        &self.cumulative
    }

    /// p_h(s), clamped to [0, S].
    #[inline]
    pub fn point_at(&self, s: f64) -> Point2<f64> {
        let s = s.clamp(0.0, self.length());
        // First vertex whose arc length reaches s; the segment ending there contains s.
        let i = self.cumulative.partition_point(|&c| c < s).clamp(1, self.points.len() - 1);
        self.on_piece(i, s)
    }

    /// p_h(s) on the piece ending at vertex i (s clamped to [0, S] already).
    #[inline]
    fn on_piece(&self, i: usize, s: f64) -> Point2<f64> {
        self.piece(i).at(s)
    }

    /// The piece ending at vertex i (1 ≤ i < the vertex count).
    #[inline]
    fn piece(&self, i: usize) -> Piece {
        Piece { s0: self.cumulative[i - 1], s1: self.cumulative[i], p0: self.points[i - 1], p1: self.points[i] }
    }

    /// Appends p_h(s) for each of `arc_lengths` to `out`, in one pass over the vertices where
    /// they do not decrease (the sweep asks for ~200 levels a solve, and a binary search each
    /// was a twentieth of a certified solve, `perf`); the same values as [`Self::point_at`].
    /// A loop that pushes, not an iterator: collected, the iterator's step was an
    /// out-of-line call per point (callgrind). The current piece is held in locals rather
    /// than read from the vertices per point (a quarter fewer instructions, callgrind).
    pub fn points_at_into(&self, arc_lengths: impl IntoIterator<Item = f64>, out: &mut Vec<Point2<f64>>) {
        let (last, length) = (self.points.len() - 1, self.length());
        let mut i = 1;
        let mut piece = self.piece(i);
        for s in arc_lengths {
            let s = s.clamp(0.0, length);
            if piece.s0 >= s && i > 1 {
                out.push(self.point_at(s)); // a decrease: not the one-pass order
                continue;
            }
            // Every vertex before i is below s, as point_at's partition point requires.
            while i < last && piece.s1 < s {
                i += 1;
                piece = self.piece(i);
            }
            out.push(piece.at(s));
        }
    }

    /// p_h(0), the human's position when the deviation begins.
    #[inline]
    pub fn start(&self) -> Point2<f64> {
        self.points[0]
    }

    /// The vertices as `[x, y]` pairs, as JSON and the wire carry them.
    pub fn to_pairs(&self) -> Vec<[f64; 2]> {
        self.points.iter().map(|p| [p.x, p.y]).collect()
    }

    /// The same polyline with points spread evenly over every piece longer than
    /// `max_spacing`, so that no piece is longer: where a predictor works per vertex, a
    /// finer sequence of the same path. The vertices are kept; `None` when the result would
    /// have more than [`MAX_PATH_POINTS`] points or `max_spacing` is not a positive number.
    pub fn densified(&self, max_spacing: f64) -> Option<Self> {
        if !(max_spacing.is_finite() && max_spacing > 0.0) {
            return None;
        }
        let pieces: Vec<usize> = self
            .cumulative
            .windows(2)
            .map(|c| ((c[1] - c[0]) / max_spacing).ceil().max(1.0).min(MAX_PATH_POINTS as f64) as usize)
            .collect();
        if pieces.iter().sum::<usize>() + 1 > MAX_PATH_POINTS {
            return None;
        }
        let mut points = Vec::with_capacity(MAX_PATH_POINTS);
        let mut cumulative = Vec::with_capacity(MAX_PATH_POINTS);
        points.push(self.points[0]);
        cumulative.push(0.0);
        for (i, &n) in pieces.iter().enumerate() {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let (s0, s1) = (self.cumulative[i], self.cumulative[i + 1]);
            for k in 1..n {
                let t = k as f64 / n as f64;
                points.push(a + t * (b - a));
                cumulative.push(s0 + t * (s1 - s0));
            }
            points.push(b);
            cumulative.push(s1);
        }
        Some(Self { points, cumulative })
    }
}

/// A deviation event: the system's orientation when it begins and the human's deviated path.
/// Only [`Deviation::new`] and [`Deviation::from_pairs`] make one, so every value is valid.
#[derive(Debug, Clone, PartialEq)]
pub struct Deviation {
    theta0: f64,
    path: HumanPath,
}

impl Deviation {
    /// Validates raw input (θ0 and the path's points).
    ///
    /// # Errors
    /// The first [`InputError`] that applies.
    pub fn new(theta0: f64, points: Vec<Point2<f64>>) -> Result<Self, InputError> {
        if !theta0.is_finite() {
            return Err(InputError::NotFinite { what: "theta0", field: "theta0".into(), value: theta0 });
        }
        if theta0.abs() > MAX_THETA0 {
            return Err(InputError::OutOfRange { field: "theta0".into(), value: theta0, limit: MAX_THETA0 });
        }
        Ok(Self { theta0, path: HumanPath::new(points)? })
    }

    /// From `[[x, y], ...]` pairs as they come in JSON or over the wire.
    ///
    /// # Errors
    /// The first [`InputError`] that applies.
    pub fn from_pairs(theta0: f64, points: &[[f64; 2]]) -> Result<Self, InputError> {
        Self::new(theta0, points.iter().map(|&p| Point2::from(p)).collect())
    }

    /// θ0, the orientation when the deviation begins (rad).
    pub fn theta0(&self) -> f64 {
        self.theta0
    }

    /// The human's path.
    pub fn path(&self) -> &HumanPath {
        &self.path
    }

    /// The same deviation with its path [`HumanPath::densified`] to `max_spacing`; a
    /// copy of this one where that gives nothing.
    #[must_use]
    pub fn densified(&self, max_spacing: f64) -> Self {
        let path = self.path.densified(max_spacing).unwrap_or_else(|| self.path.clone());
        Self { theta0: self.theta0, path }
    }

    /// What a predictor of vertex spacing `max_spacing` is asked about: this deviation
    /// [`Self::densified`] to it, or a copy where there is none.
    #[must_use]
    pub fn at_vertex_spacing(&self, max_spacing: Option<f64>) -> Self {
        max_spacing.map_or_else(|| self.clone(), |m| self.densified(m))
    }
}

impl Serialize for Deviation {
    /// As SPEC §10 names the fields: `theta0` and `human_path`.
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut s = serializer.serialize_struct("Deviation", 2)?;
        s.serialize_field("theta0", &self.theta0)?;
        s.serialize_field("human_path", &self.path.to_pairs())?;
        s.end()
    }
}

/// One piece of a path: its two vertices and their arc lengths.
#[derive(Clone, Copy)]
struct Piece {
    s0: f64,
    s1: f64,
    p0: Point2<f64>,
    p1: Point2<f64>,
}

impl Piece {
    /// The point at arc length s (within the piece, or its start where it has no length).
    #[inline]
    fn at(&self, s: f64) -> Point2<f64> {
        let t = if self.s1 > self.s0 { (s - self.s0) / (self.s1 - self.s0) } else { 0.0 };
        self.p0 + t * (self.p1 - self.p0)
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
    fn points_at_agrees_with_point_at_in_any_order() {
        // A repeated vertex (a zero-length piece) and arc lengths on, between and beyond them.
        let p = HumanPath::new(vec![
            Point2::new(0.0, 0.0),
            Point2::new(3.0, 0.0),
            Point2::new(3.0, 0.0),
            Point2::new(3.0, 4.0),
            Point2::new(-1.0, 4.0),
        ])
        .unwrap();
        let increasing = [-1.0, 0.0, 0.0, 1.5, 3.0, 3.0, 5.0, 7.0, 7.0 + 1e-12, 9.5, 11.0, 40.0];
        let shuffled = [5.0, 0.0, 11.0, 3.0, 9.5, -1.0, 7.0];
        for order in [&increasing[..], &shuffled[..]] {
            let mut along = Vec::new();
            p.points_at_into(order.iter().copied(), &mut along);
            let one_by_one: Vec<_> = order.iter().map(|&s| p.point_at(s)).collect();
            assert_eq!(along, one_by_one, "{order:?}");
        }
    }

    #[test]
    fn densified_keeps_the_vertices_and_the_arc_lengths() {
        let p = HumanPath::new(vec![Point2::new(0.0, 0.0), Point2::new(1.2, 0.0), Point2::new(1.2, 0.3)]).unwrap();
        let d = p.densified(0.5).unwrap();
        assert_eq!(d.points().len(), 5, "{:?}", d.points());
        assert_eq!(d.points()[3], p.points()[1]);
        assert_eq!(d.points().last(), p.points().last());
        assert!((d.vertex_s()[1] - 0.4).abs() < 1e-12 && (d.length() - p.length()).abs() < 1e-12);
        for w in d.vertex_s().windows(2) {
            assert!(w[1] - w[0] <= 0.5 + 1e-12);
        }
        for s in [0.1, 0.7, 1.25] {
            assert!((d.point_at(s) - p.point_at(s)).norm() < 1e-12);
        }
        // More than MAX_PATH_POINTS, or a spacing that is no length: nothing.
        assert!(p.densified(0.01).is_none());
        assert!(p.densified(0.0).is_none() && p.densified(f64::NAN).is_none());
        let dev = Deviation::new(0.3, p.points().to_vec()).unwrap();
        assert_eq!(dev.densified(0.01), dev);
        assert_eq!(dev.densified(0.5).theta0(), 0.3);
    }

    #[test]
    fn bad_paths_are_typed_errors() {
        assert_eq!(HumanPath::new(vec![Point2::origin()]).unwrap_err(), InputError::TooFewPoints(1));
        assert_eq!(HumanPath::new(vec![Point2::origin(); 65]).unwrap_err(), InputError::TooManyPoints(65));
        assert_eq!(HumanPath::new(vec![Point2::origin(); 3]).unwrap_err(), InputError::ZeroLength(0.0));
        assert!(matches!(
            HumanPath::new(vec![Point2::origin(), Point2::new(f64::NAN, 0.0)]),
            Err(InputError::NotFinite { ref field, .. }) if field == "human_path[1].x"
        ));
        assert!(matches!(Deviation::new(f64::INFINITY, vec![]), Err(InputError::NotFinite { what: "theta0", .. })));
        // Huge coordinates, huge θ0 and steps of an ulp are refused with their real reason.
        assert!(matches!(
            Deviation::from_pairs(0.0, &[[-f64::MAX, 0.0], [f64::MAX, 0.0]]),
            Err(InputError::OutOfRange { ref field, .. }) if field == "human_path[0].x"
        ));
        assert!(matches!(Deviation::from_pairs(1e16, &[[0.0, 0.0], [1.0, 0.0]]), Err(InputError::OutOfRange { .. })));
        // (A subnormal step's length underflows to 0.)
        assert!(matches!(Deviation::from_pairs(0.0, &[[0.0, 0.0], [5e-324, 0.0]]), Err(InputError::ZeroLength(_))));
        assert!(Deviation::from_pairs(-9999.0, &[[-1e5, 1e5], [-99_999.0, 1e5]]).is_ok());
    }

    #[test]
    fn reasons_name_what_is_wrong() {
        assert_eq!(InputError::TooFewPoints(0).reason(), ErrorReason::EmptyPath);
        assert_eq!(InputError::TooFewPoints(1).reason(), ErrorReason::TooFewPoints);
        assert_eq!(InputError::TooManyPoints(65).reason(), ErrorReason::PathTooLong);
        assert_eq!(InputError::ZeroLength(0.0).reason(), ErrorReason::ZeroLength);
    }
}
