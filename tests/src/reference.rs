//! The reference validity checker (SPEC §4, §6), written for obviousness, not speed.
//!
//! A configuration is free when no blocking cell (closed square; everything outside the image
//! blocks) shares an interior point with the human disc, the robot disc or the table
//! rectangle. A plan is valid when its waypoints are well formed, every segment obeys the
//! turn-rate bound, and a fine sweep — no footprint point moving more than `sweep` (5 mm)
//! between samples — finds only free configurations.

use tandem_core::map::Map;
use tandem_core::system::SystemParams;

/// Tolerance on equalities of s and θ (floating point).
const EPS: f64 = 1e-9;

/// Why a plan is not valid.
#[derive(Debug, Clone, PartialEq)]
pub enum Violation {
    /// The plan is not well formed — a bad human path, no waypoints, not from (0, θ0), not to
    /// s = S, a non-finite value, s not strictly increasing: which.
    Malformed(String),
    /// A segment turns faster than `max_turn_rate` (SPEC §6, rule 2).
    TurnRate {
        /// Index k of the segment (θ_k → θ_{k+1}).
        segment: usize,
        /// Its |Δθ|/Δs (rad per metre).
        rate: f64,
    },
    /// The sweep found a configuration that is not free (SPEC §6, rule 1).
    Collision {
        /// Arc length of the blocked sample (m).
        s: f64,
        /// Its orientation (rad).
        theta: f64,
    },
}

/// The slow checker of one map and footprint.
#[derive(Debug)]
pub struct ReferenceChecker<'a> {
    /// The map whose cells it reads.
    pub map: &'a Map,
    /// The footprint.
    pub system: SystemParams,
    /// Largest footprint-point move between sweep samples (m).
    pub sweep: f64,
}

/// The largest clearance (m) [`ReferenceChecker::plan_clearance`] looks for.
pub const CLEARANCE_CAP: f64 = 0.2;
/// The resolution (m) of [`ReferenceChecker::plan_clearance`].
pub const CLEARANCE_STEP: f64 = 1e-4;

impl<'a> ReferenceChecker<'a> {
    /// A checker with the default 5 mm sweep.
    pub fn new(map: &'a Map, system: SystemParams) -> Self {
        Self { map, system, sweep: 0.005 }
    }

    /// Whether the configuration (x, y, θ) is free, exactly per SPEC §4.
    pub fn is_free(&self, x: f64, y: f64, theta: f64) -> bool {
        if !(x.is_finite() && y.is_finite() && theta.is_finite()) {
            return false;
        }
        let s = &self.system;
        let (c, sn) = (theta.cos(), theta.sin());
        let robot = (x + s.pivot_distance * c, y + s.pivot_distance * sn);
        let mid = (x + 0.5 * s.pivot_distance * c, y + 0.5 * s.pivot_distance * sn);
        let disc_hits =
            |cx: f64, cy: f64, r: f64| self.blocking_cells_near(cx, cy, r).any(|sq| disc_meets_square(cx, cy, r, &sq));
        if !self.is_human_free(x, y) || disc_hits(robot.0, robot.1, s.robot_radius) {
            return false;
        }
        let (hl, hw) = (0.5 * s.table_length, 0.5 * s.table_width);
        let reach = hl.hypot(hw);
        let rect = Rect { cx: mid.0, cy: mid.1, ux: c, uy: sn, hl, hw };
        !self.blocking_cells_near(mid.0, mid.1, reach).any(|sq| rect_meets_square(&rect, &sq))
    }

    /// Whether the human's own disc, centred at (x, y), is free (the robot and table ignored).
    pub fn is_human_free(&self, x: f64, y: f64) -> bool {
        let r = self.system.human_radius;
        x.is_finite() && y.is_finite() && !self.blocking_cells_near(x, y, r).any(|sq| disc_meets_square(x, y, r, &sq))
    }

    /// Every blocking square whose cell lies in the box of half-side `r` (+1 cell) around (x, y).
    fn blocking_cells_near(&self, x: f64, y: f64, r: f64) -> impl Iterator<Item = Square> + '_ {
        let res = self.map.resolution();
        let o = self.map.origin();
        let lo_x = ((x - r - o.x) / res).floor() as i64 - 1;
        let hi_x = ((x + r - o.x) / res).floor() as i64 + 1;
        let lo_y = ((y - r - o.y) / res).floor() as i64 - 1;
        let hi_y = ((y + r - o.y) / res).floor() as i64 + 1;
        (lo_y..=hi_y).flat_map(move |iy| {
            (lo_x..=hi_x).filter_map(move |ix| {
                let inside =
                    ix >= 0 && iy >= 0 && (ix as usize) < self.map.width() && (iy as usize) < self.map.height();
                let blocks = !inside || self.map.cell(ix, iy) != tandem_core::map::CellState::Free;
                blocks.then(|| {
                    let x0 = o.x + ix as f64 * res;
                    let y0 = o.y + iy as f64 * res;
                    Square { x0, y0, x1: x0 + res, y1: y0 + res }
                })
            })
        })
    }

    /// Whether the system is free with the human at arc length `s` of `human_path` and the
    /// orientation `theta` (`false` for a malformed path).
    pub fn is_free_along(&self, human_path: &[[f64; 2]], s: f64, theta: f64) -> bool {
        Polyline::new(human_path).is_some_and(|path| {
            let p = path.at(s);
            self.is_free(p[0], p[1], theta)
        })
    }

    /// A valid plan's clearance: the largest inflation d (m, to within [`CLEARANCE_STEP`], at
    /// most [`CLEARANCE_CAP`]) of the human's and the robot's radii and of each side of the
    /// table with which it still passes [`Self::check_plan`]; `None` for an invalid plan.
    /// (The planners report the clearance they certify, which may be less.)
    pub fn plan_clearance(&self, theta0: f64, human_path: &[[f64; 2]], waypoints: &[[f64; 2]]) -> Option<f64> {
        let passes = |d: f64| {
            let mut system = self.system;
            system.human_radius += d;
            system.robot_radius += d;
            system.table_length += 2.0 * d;
            system.table_width += 2.0 * d;
            Self { system, ..*self }.check_plan(theta0, human_path, waypoints).is_ok()
        };
        if !passes(0.0) {
            return None;
        }
        let (mut lo, mut hi) = (0.0, CLEARANCE_CAP);
        if passes(hi) {
            return Some(hi);
        }
        while hi - lo > CLEARANCE_STEP {
            let mid = 0.5 * (lo + hi);
            if passes(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(lo)
    }

    /// Checks a plan against SPEC §6.
    pub fn check_plan(&self, theta0: f64, human_path: &[[f64; 2]], waypoints: &[[f64; 2]]) -> Result<(), Violation> {
        let malformed = |m: &str| Err(Violation::Malformed(m.into()));
        let path = Polyline::new(human_path).ok_or(Violation::Malformed("bad human path".into()))?;
        let (Some(first), Some(last)) = (waypoints.first(), waypoints.last()) else { return malformed("no waypoints") };
        if first[0].abs() > EPS || (first[1] - theta0).abs() > EPS {
            return malformed("the plan must start at (0, θ0)");
        }
        if (last[0] - path.length()).abs() > 1e-6 {
            return malformed("the plan must end at s = S");
        }
        if waypoints.iter().any(|w| !(w[0].is_finite() && w[1].is_finite())) {
            return malformed("non-finite waypoint");
        }
        for (k, w) in waypoints.windows(2).enumerate() {
            let (ds, dtheta) = (w[1][0] - w[0][0], w[1][1] - w[0][1]);
            if ds <= 0.0 {
                return malformed("s must increase strictly");
            }
            if dtheta.abs() > self.system.max_turn_rate * ds + EPS {
                return Err(Violation::TurnRate { segment: k, rate: dtheta.abs() / ds });
            }
        }
        // The farthest footprint point from the human's pivot: how far a point moves per radian.
        let sys = &self.system;
        let table_corner = (0.5 * sys.pivot_distance + 0.5 * sys.table_length).hypot(0.5 * sys.table_width);
        let lever = (sys.pivot_distance + sys.robot_radius).max(table_corner).max(sys.human_radius);
        for w in waypoints.windows(2) {
            let (ds, dtheta) = (w[1][0] - w[0][0], w[1][1] - w[0][1]);
            let moves = ds + lever * dtheta.abs();
            let n = (moves / self.sweep).ceil().max(1.0) as usize;
            for i in 0..=n {
                let t = i as f64 / n as f64;
                let (s, theta) = (w[0][0] + t * ds, w[0][1] + t * dtheta);
                let p = path.at(s);
                if !self.is_free(p[0], p[1], theta) {
                    return Err(Violation::Collision { s, theta });
                }
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Square {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

/// The table: centre, unit axis (ux, uy), half length along it, half width across.
#[derive(Debug)]
struct Rect {
    cx: f64,
    cy: f64,
    ux: f64,
    uy: f64,
    hl: f64,
    hw: f64,
}

/// The open disc meets the closed square iff the square's nearest point is closer than r.
fn disc_meets_square(cx: f64, cy: f64, r: f64, sq: &Square) -> bool {
    let nx = cx.clamp(sq.x0, sq.x1);
    let ny = cy.clamp(sq.y0, sq.y1);
    (nx - cx).powi(2) + (ny - cy).powi(2) < r * r
}

/// The open rectangle meets the closed square iff their projections overlap with positive
/// length on all four candidate separating axes (both shapes' edge normals).
fn rect_meets_square(rect: &Rect, sq: &Square) -> bool {
    let (vx, vy) = (-rect.uy, rect.ux);
    let rect_corners: Vec<(f64, f64)> = [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)]
        .iter()
        .map(|(a, b)| {
            (rect.cx + a * rect.hl * rect.ux + b * rect.hw * vx, rect.cy + a * rect.hl * rect.uy + b * rect.hw * vy)
        })
        .collect();
    let square_corners = [(sq.x0, sq.y0), (sq.x1, sq.y0), (sq.x0, sq.y1), (sq.x1, sq.y1)];
    for (ax, ay) in [(1.0, 0.0), (0.0, 1.0), (rect.ux, rect.uy), (vx, vy)] {
        let project = |pts: &[(f64, f64)]| {
            pts.iter()
                .map(|(x, y)| x * ax + y * ay)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
        };
        let (a_lo, a_hi) = project(&rect_corners);
        let (b_lo, b_hi) = project(&square_corners);
        if a_hi.min(b_hi) - a_lo.max(b_lo) <= 0.0 {
            return false;
        }
    }
    true
}

/// The human path by arc length, written independently of the planner's.
struct Polyline {
    points: Vec<[f64; 2]>,
    lengths: Vec<f64>,
}

impl Polyline {
    fn new(points: &[[f64; 2]]) -> Option<Self> {
        if points.len() < 2 {
            return None;
        }
        let lengths = points.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).collect();
        Some(Self { points: points.to_vec(), lengths })
    }
    fn length(&self) -> f64 {
        self.lengths.iter().sum()
    }
    fn at(&self, s: f64) -> [f64; 2] {
        let mut rest = s.max(0.0);
        for (i, &l) in self.lengths.iter().enumerate() {
            if rest <= l || i == self.lengths.len() - 1 {
                let t = if l > 0.0 { (rest / l).min(1.0) } else { 0.0 };
                let (a, b) = (self.points[i], self.points[i + 1]);
                return [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
            }
            rest -= l;
        }
        self.points[self.points.len() - 1]
    }
}
