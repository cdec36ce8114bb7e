//! Query-time bounds from the half-cell distance transform: sharper than the cell masks (no
//! cell radius, exact rounding), for the sweep's refinements, proofs and band.

use super::{BIN_WIDTH, BINS, FINE_SPLIT, PreparedMap, RECT_SLACK, SHARP_SPLIT, round_hint};
use nalgebra::{Point2, Vector2};

/// One disc of the query-time outer test, in the frame of the human's pivot and θ.
#[derive(Debug, Clone, Copy)]
pub(super) struct OuterDisc {
    /// Its centre's offset along θ and to the left of it (m).
    pub(super) along: f64,
    pub(super) left: f64,
    pub(super) radius: f64,
    /// |offset|: how far its centre moves per radian of θ.
    pub(super) lever: f64,
    /// lever·δ + 10 µm − radius, with δ half a bin: the lattice test's tolerance over a bin.
    pub(super) tolerance: f64,
}

impl PreparedMap {
    /// The distance (m) from `x`'s nearest half-cell lattice point y to the blocking set, and
    /// |x − y| (m): d(y) − |x − y| ≤ dist(x) ≤ d(y) + |x − y|, up to 10 µm of f32 rounding
    /// (callers add it). Outside the lattice everything blocks: (0, 0).
    fn lattice_distance(&self, x: Point2<f64>) -> (f64, f64) {
        let (half, per_half) = (0.5 * self.res, 2.0 * self.inv_res);
        let (fx, fy) = ((x.x - self.origin.x) * per_half, (x.y - self.origin.y) * per_half);
        // Nearest lattice point (no libm rounding: the default target lacks SSE4.1), ties to
        // even; any lattice point gives a valid bound, and a value off the grid fails the
        // range test. Two `floor_to_i64` here cost 5.4 % of the sweep's instructions on the
        // bench's 200 (callgrind).
        let (i, j) = (round_hint(fx), round_hint(fy));
        // (A negative index is past any width as unsigned: one test a coordinate.)
        if !((i as u64) < self.lattice_w as u64 && (j as u64) < self.lattice_h as u64) {
            return (0.0, 0.0);
        }
        let d = self.dist.get(j as usize * self.lattice_w + i as usize).map_or(0.0, |&d| f64::from(d));
        let (ex, ey) = (fx - i as f64, fy - j as f64);
        (d, (ex * ex + ey * ey).sqrt() * half)
    }

    /// A lower bound (m) on the distance from `p` to the blocking set (the half-cell
    /// transform's: within about res/(2√2) of the truth, sharper than the cell clearance).
    pub fn point_clearance(&self, p: Point2<f64>) -> f64 {
        let (d, e) = self.lattice_distance(p);
        d - e - 1e-5
    }

    /// Query-time inner bound: a lower bound (m) on the clearance of the robot disc and the
    /// table over every configuration with the human within `rho` of `c` and θ in bin `b`
    /// (≤ 0: not certified). Sharper than the cell masks: no cell radius, exact rounding.
    /// With `whole_bin` false, θ is exactly the bin's centre (a step that keeps its bin).
    pub fn inner_clearance(&self, c: Point2<f64>, rho: f64, b: usize, whole_bin: bool) -> f64 {
        let delta = if whole_bin { self.delta } else { 1e-12 };
        let u = self.units[b % BINS];
        let mut best = f64::INFINITY;
        for &(o, r) in &self.inner_circles {
            let (d, e) = self.lattice_distance(c + o * u);
            best = best.min(d - e - rho - o * delta - r - 1e-5);
            if best <= 0.0 {
                break;
            }
        }
        best
    }

    /// Query-time outer test: true when every configuration with the human at `p` and θ in
    /// bin `b` is certainly blocked (an inscribed disc reaches into the blocking set).
    pub fn certainly_blocked_at(&self, p: Point2<f64>, b: usize) -> bool {
        (0..self.outer_discs.len()).any(|c| self.outer_disc_slack(p, b, c) < 0.0)
    }

    /// Discs of the query-time outer test ([`Self::outer_disc_slack`]).
    pub fn outer_discs(&self) -> usize {
        self.outer_discs.len()
    }

    /// The query-time outer test of one inscribed disc `c`: negative when it reaches into the
    /// blocking set for every configuration with the human at `p` and θ in bin `b` (then
    /// all of them are blocked); otherwise a lower bound L ≥ 0 such that the test also fails
    /// with the human anywhere within L of `p`, θ in the same bin. (The test reads d(y) +
    /// |x − y|, an upper bound on the true distance D(x) of the disc's centre x; D(x) ≥
    /// d(y) − |x − y|, D is 1-Lipschitz and x moves with the human.)
    pub fn outer_disc_slack(&self, p: Point2<f64>, b: usize, c: usize) -> f64 {
        let u = self.units[b % BINS];
        let Some(disc) = self.outer_discs.get(c) else { return f64::INFINITY };
        let (d, e) = self.lattice_distance(p + disc.along * u + disc.left * Vector2::new(-u.y, u.x));
        let tolerance = disc.tolerance;
        if d + e + tolerance < 0.0 { d + e + tolerance - 1e-12 } else { (d - e + tolerance).max(0.0) }
    }

    /// Slack (m) of [`Self::outer_disc_slack`] below which [`Self::sharp_outer_slack`] can
    /// block a bin.
    pub fn sharp_near(&self) -> f64 {
        self.sharp_near
    }

    /// The query-time outer test made sharp, for bins [`Self::outer_disc_slack`] leaves open
    /// near an obstacle: bin `b` split into `SHARP_SPLIT` sub-bins, each with its own δ
    /// (1/`SHARP_SPLIT` of the bin's o·δ), and each disc's distance exact (the checker's)
    /// instead of the lattice's. Negative when every sub-bin is certainly blocked with the
    /// human at `p`; otherwise a lower bound L ≥ 0 such that the test also fails with the
    /// human anywhere within L of `p` (the exact distances of a sub-bin that is not blocked,
    /// each 1-Lipschitz). The sub-bins are tested from `first` on (cyclically), and the one
    /// found open comes back with L (`first` where none): where a bin stays open from one
    /// level to the next, it is mostly through the same sub-bin, found at the first test.
    pub fn sharp_outer_slack(&self, p: Point2<f64>, b: usize, first: usize) -> (f64, usize) {
        for q in (first..SHARP_SPLIT).chain(0..first) {
            let slack = self.sub_bin_slack(p, (b % BINS) * SHARP_SPLIT + q);
            if slack >= 0.0 {
                return (slack, q);
            }
        }
        (-1.0, first)
    }

    /// The sharp outer test for the orientations within `delta` of `theta`: negative when
    /// every configuration with the human at `p` and such an orientation is certainly
    /// blocked (a disc by the lattice distance, or the table's exact rectangle shrunk by how
    /// far its points move within `delta`); otherwise a slack L ≥ 0 as in
    /// [`Self::outer_disc_slack`].
    pub fn orientation_slack(&self, p: Point2<f64>, theta: f64, delta: f64) -> f64 {
        let (sin, cos) = theta.sin_cos();
        self.heading_slack(p, Vector2::new(cos, sin), delta)
    }

    /// [`Self::orientation_slack`] over the sharp test's sub-bin `f` (b·[`SHARP_SPLIT`] + q):
    /// its centre ± half its width, widened for floating point.
    pub fn sub_bin_slack(&self, p: Point2<f64>, f: usize) -> f64 {
        self.split_slack(p, &self.sharp_units, SHARP_SPLIT, f)
    }

    /// [`Self::orientation_slack`] over the fine proof's lattice element `f` (b·[`FINE_SPLIT`]
    /// + q), as [`Self::sub_bin_slack`] over the sharp test's.
    pub fn fine_element_slack(&self, p: Point2<f64>, f: usize) -> f64 {
        self.split_slack(p, &self.fine_units, FINE_SPLIT, f)
    }

    /// Sub-bin `f` of bins split into `split`, whose centres' unit vectors are `units` (the
    /// same angles as `sub_bin_center`, up to a rounding that δ's 10⁻¹² padding covers). They
    /// are computed at preparation: a `sin_cos` per test was 2 % of the fine proof's
    /// instructions on the bench's slowest deviation (callgrind).
    fn split_slack(&self, p: Point2<f64>, units: &[Vector2<f64>], split: usize, f: usize) -> f64 {
        let delta = 0.5 * (BIN_WIDTH / split as f64) * (1.0 + 1e-6) + 1e-12;
        self.heading_slack(p, units[f % (BINS * split)], delta)
    }

    /// [`Self::orientation_slack`] for the orientation of unit vector `u`.
    fn heading_slack(&self, p: Point2<f64>, u: Vector2<f64>, delta: f64) -> f64 {
        let v = Vector2::new(-u.y, u.x);
        let mut slack = f64::INFINITY;
        // The least lower bound on D − r over the table's discs.
        let mut table_near = f64::INFINITY;
        for (c, disc) in self.outer_discs.iter().enumerate() {
            let (x, r) = (p + disc.along * u + disc.left * v, disc.radius);
            let (mut d, mut e) = self.lattice_distance(x);
            let tolerance = disc.lever * delta + 1e-5 - r;
            if d + e + tolerance >= 0.0 && d - e + tolerance < 0.0 {
                // Undecided at the lattice's rounding: the exact distance decides.
                (d, e) = (self.band.exact_distance_within(x, r), 0.0);
            }
            if d + e + tolerance < 0.0 {
                return d + e + tolerance - 1e-12;
            }
            slack = slack.min((d - e + tolerance).max(0.0));
            if c > 0 {
                table_near = table_near.min(d - e - r);
            }
        }
        // The table itself where a disc is close enough that the discs' cover gap may hide an
        // overlap (a square overlapping the table lies within the gap of some disc).
        if table_near < self.table_gap {
            let sys = &self.system;
            let (hl, hw) = (0.5 * sys.table_length, 0.5 * sys.table_width);
            let erosion = self.table_lever * delta + 1e-5;
            let center = sys.table_center_at(p, u);
            if hl <= erosion || hw <= erosion {
                return 0.0;
            }
            // The shrunk rectangle moves with the human (θ fixed): it stays clear while the
            // human moves less than its clearance, so that is the test's slack too (a
            // slack of 0 had it tested again at every level).
            let gap = self.band.exact_rect_clearance(center, u, hl - erosion, hw - erosion, RECT_SLACK);
            if gap < 0.0 {
                return -1.0;
            }
            return slack.min((gap - 1e-9).max(0.0));
        }
        slack.min(table_near - self.table_gap)
    }
}
