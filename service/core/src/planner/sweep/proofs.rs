//! The sweep's proofs of infeasibility: the outer propagation (see [`super`]) on the cell
//! masks, sharpened at query time, and the order in which the query-time ones are tried.
//!
//! Why a [`Prover`] of its own, borrowing nothing from the [`Sweep`](super::Sweep): with
//! [`SweepOptions::parallel_proofs`](super::SweepOptions::parallel_proofs) the query-time
//! proofs run on a second thread while the band's exact search looks for a plan on the
//! first (a valid plan and a proof of no passage cannot both exist, so whichever side
//! decides first has the answer, and stops the other).

use super::bins::*;
use super::{MAX_LEVELS, OuterLevel};
use crate::deviation::Deviation;
use crate::planner::Search;
use crate::prepared::{BIN_WIDTH, BINS, BinMask, PreparedMap, bin_of};
use nalgebra::Point2;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// How sharp an outer propagation is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Proof {
    /// The cell masks alone.
    Masks,
    /// Also the query-time test at the exact human positions.
    Refined,
    /// Also, near obstacles, the sub-bin test with the table's exact (shrunken) rectangle
    /// (where the earlier proof's set is at most [`SHARP_WIDTH`] bins wide).
    Sharp,
    /// That test on a lattice finer in θ and s (`fine_proof`).
    Fine,
}

/// The query-time proofs in the order a proof thread tries them: cheapest first.
pub(super) const QUERY_TIME_PROOFS: [Proof; 3] = [Proof::Refined, Proof::Sharp, Proof::Fine];

/// The sharp proof tests only levels where the earlier proof's sets (`within`) hold at most
/// this many bins (11°): a sharp test removes a bin or two at a passage's edges, which empties
/// a narrow set, seldom a wide one. Testing fewer levels proves less, never wrongly. The
/// same decisions on the sweep test's 2000 deviations and on the bench's and the soak's 200
/// each; instructions on the soak's six slowest −16.5 %, on all 200 −5.2 % (callgrind).
const SHARP_WIDTH: usize = 8;

/// Levels between two looks at the stop flag and the clock (a query-time level costs a
/// few microseconds).
const HALT_EVERY: usize = 4;

/// What one proof found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct ProofRun {
    /// Levels propagated (the solve's iterations).
    pub levels: u64,
    /// No passage: proven.
    pub proven: bool,
    /// The fewest bins the reachable set held at a level (the coarse proofs; `usize::MAX`
    /// for the fine one): where a passage is that close to closing, a sharper proof is the
    /// likelier answer than a plan.
    pub narrowest: usize,
}

impl ProofRun {
    pub(super) fn new(levels: usize, proven: bool, narrowest: usize) -> Self {
        Self { levels: levels as u64, proven, narrowest }
    }
}

/// Proves that one deviation has no passage, reading only the preparation.
pub(super) struct Prover<'p> {
    pub prepared: &'p PreparedMap,
    pub deviation: &'p Deviation,
    /// The turn-rate bound k (rad/m).
    pub k: f64,
    /// Its deadline ends a query-time proof, proving nothing.
    pub search: Search,
    /// Set when the answer is known otherwise (the band found a plan): the same.
    pub stop: &'p AtomicBool,
}

impl Prover<'_> {
    /// Runs one proof. A coarse one (not `Fine`, whose lattice is finer) runs within
    /// `within` (a bin set per outer level that holds every valid plan's bins, from an
    /// earlier proof; empty: everywhere) and, where it proves nothing but runs to the end,
    /// leaves in `sets` the backward-controllable part of its reachable sets: B_N = R_N,
    /// B_j = R_j ∩ grow₁(B_{j+1}) (else `sets` is empty). A valid plan's orientation at s_j
    /// lies in a bin of R_j and moves less than a bin a level, so it lies in a bin of B_j:
    /// the next proof need not test any other, nor the searches enter one
    /// ([`super::Sweep::narrow_goal_side`]).
    pub(super) fn run(&self, proof: Proof, within: &[BinMask], sets: &mut Vec<BinMask>) -> ProofRun {
        sets.clear();
        if proof == Proof::Fine {
            return self.fine();
        }
        let run = self.outer(proof, None, Some((within, &mut *sets)));
        // (A run that stopped early, or at the start, leaves no set per level.)
        if run.proven || sets.len() < 2 || sets.len() != run.levels as usize + 1 {
            sets.clear();
        }
        for j in (0..sets.len().saturating_sub(1)).rev() {
            sets[j] = and(sets[j], grow1(sets[j + 1]));
        }
        run
    }

    /// The query-time proofs in turn, but for the first `done` (taken already), until one
    /// proves: (levels run, the one that proved). Each coarse one runs within the sets of
    /// the one before (`within` for the first: those of the proofs taken already).
    pub(super) fn first_proof(&self, done: usize, mut within: Vec<BinMask>) -> (u64, Option<Proof>) {
        let mut levels = 0;
        let mut sets = Vec::new();
        for proof in QUERY_TIME_PROOFS.into_iter().skip(done) {
            if self.halted() {
                break;
            }
            let run = self.run(proof, &within, &mut sets);
            if !sets.is_empty() {
                std::mem::swap(&mut within, &mut sets);
            }
            levels += run.levels;
            if run.proven {
                return (levels, Some(proof));
            }
        }
        (levels, None)
    }

    /// Whether it should give up: stopped, or past the deadline.
    pub(super) fn halted(&self) -> bool {
        self.stop.load(Ordering::Relaxed) || Instant::now() >= self.search.deadline
    }

    /// The outer propagation, and what it found. A query-time one gives up, proving nothing,
    /// when the prover is halted. With `refined`, bins are also removed where the query-time
    /// test at the exact human position proves them blocked. That test costs up to ten
    /// distance lookups a bin, so (unless a trace is drawn) it runs only on bins from which
    /// the end is still reachable by the cell masks (backward: G_n = maybe(p_n),
    /// G_i = maybe(p_i) ∩ grow₁(G_{i+1})): the bin of a valid plan at s_i lies in both sets,
    /// so the proof stays sound. Nor on a bin the cell's inner mask certifies free: a free
    /// configuration at its centre keeps every sound test from blocking it (−16 % of a band
    /// solve's instructions, the same sets: `tests/tests/checker.rs` checks the premise).
    /// With `sets` = (within, out), each level's set is also restricted to `within`'s
    /// (where it has one per level: they hold every valid plan's bins) and pushed to `out`.
    pub(super) fn outer(
        &self,
        proof: Proof,
        mut trace: Option<&mut Vec<OuterLevel>>,
        sets: Option<(&[BinMask], &mut Vec<BinMask>)>,
    ) -> ProofRun {
        let (deviation, k, prepared) = (self.deviation, self.k, self.prepared);
        let path = deviation.path();
        let length = path.length();
        let x = length * k / BIN_WIDTH * (1.0 + 1e-6);
        if !(x.is_finite() && x < (MAX_LEVELS * 4) as f64) {
            return ProofRun::new(0, false, usize::MAX);
        }
        let n = (x.ceil() as usize).max(1);
        let ds = length / n as f64;
        let level = |i: usize| {
            let p = path.point_at(if i == n { length } else { i as f64 * ds });
            let (cx, cy) = prepared.cell_of(p);
            (p, prepared.masks(cx, cy).0)
        };
        let refined = proof != Proof::Masks;
        let backward = refined && trace.is_none();
        let mut levels: Vec<(Point2<f64>, &crate::prepared::CellMasks, BinMask)> = Vec::new();
        if backward {
            levels.extend((0..=n).map(|i| {
                let (p, masks) = level(i);
                (p, masks, masks.maybe_free)
            }));
            for i in (0..n).rev() {
                levels[i].2 = and(levels[i].2, grow1(levels[i + 1].2));
            }
        }
        let at = |i: usize| {
            if backward {
                levels[i]
            } else {
                let (p, masks) = level(i);
                (p, masks, masks.maybe_free)
            }
        };
        let (within, mut sets) = match sets {
            Some((within, sets)) => (within, Some(sets)),
            None => (&[][..], None),
        };
        // (Sets of other levels than these cannot restrict them.)
        let within = if within.len() == n + 1 { within } else { &[] };
        let discs = if refined { prepared.outer_discs() } else { 0 };
        let mut slack = vec![f64::NEG_INFINITY; BINS * discs];
        let mut tested = vec![0usize; BINS * discs];
        let mut retest = vec![0usize; BINS * discs];
        // Per bin: the first level at which one of its discs is due again (the least of
        // their `retest`), so that a bin none is due in costs one comparison.
        let mut due = [0usize; BINS];
        let (mut sharp_slack, mut sharp_tested) = ([f64::NEG_INFINITY; BINS], [0usize; BINS]);
        let mut sharp_open = [0u8; BINS];
        let sharp_near = prepared.sharp_near();
        let (b0, _) = bin_of(deviation.theta0());
        let (_, masks, allowed) = at(0);
        let mut r = and(single(b0), allowed);
        if let Some(w) = within.first() {
            r = and(r, *w);
        }
        if let Some(t) = trace.as_deref_mut() {
            t.push(OuterLevel { s: 0.0, cell: *masks, reach: r });
        }
        if let Some(sets) = sets.as_deref_mut() {
            sets.push(r);
        }
        if is_empty(r) {
            // The exact start check passed: the masks must agree. Claim nothing if not.
            return ProofRun::new(0, false, usize::MAX);
        }
        let mut narrowest = usize::MAX;
        for i in 1..=n {
            if refined && i % HALT_EVERY == 0 && self.halted() {
                return ProofRun::new(i, false, narrowest);
            }
            let (p, masks, allowed) = at(i);
            r = and(grow1(r), allowed);
            if let Some(w) = within.get(i) {
                r = and(r, *w);
            }
            let sharp_here = proof == Proof::Sharp && within.get(i).is_none_or(|w| count(*w) <= SHARP_WIDTH);
            if refined {
                // A disc tested at level j with slack L cannot block while the human has
                // moved less than L since (at most ds a level): no need to test it again.
                // (A bin the cell's inner mask certifies free cannot be blocked: not tested.)
                for b in bits(and_not(r, masks.free)) {
                    if i >= due[b] {
                        let mut next_due = usize::MAX;
                        let (bin_slack, bin_tested) = (&mut slack[b * discs..], &mut tested[b * discs..]);
                        for (c, retest) in retest[b * discs..(b + 1) * discs].iter_mut().enumerate() {
                            if i < *retest {
                                next_due = next_due.min(*retest);
                                continue;
                            }
                            let l = prepared.outer_disc_slack(p, b, c);
                            (bin_slack[c], bin_tested[c]) = (l, i);
                            // Untested while l − (j − i)·ds > 0, i.e. for j < i + l/ds.
                            *retest = if l > 0.0 { i + ceil_levels(l / ds) } else { i + 1 };
                            next_due = next_due.min(*retest);
                            if l < 0.0 {
                                // (Due again at i + 1, the earliest: the other discs need not count.)
                                r[b / 64] &= !(1 << (b % 64));
                                break;
                            }
                        }
                        due[b] = next_due;
                    }
                    if !sharp_here || !has(r, b) {
                        continue;
                    }
                    // Near an obstacle (a disc's slack below `sharp_near`, under which a sub-bin
                    // or the table's exact rectangle may block), the sharp test; its slack is
                    // kept alike, and the sub-bin it found open is tested first next time.
                    let near =
                        (0..discs).any(|c| slack[b * discs + c] - (i - tested[b * discs + c]) as f64 * ds < sharp_near);
                    if near && sharp_slack[b] - (i - sharp_tested[b]) as f64 * ds <= 0.0 {
                        let (l, open) = prepared.sharp_outer_slack(p, b, usize::from(sharp_open[b]));
                        (sharp_slack[b], sharp_tested[b], sharp_open[b]) = (l, i, open as u8);
                        if l < 0.0 {
                            r[b / 64] &= !(1 << (b % 64));
                        }
                    }
                }
            }
            if let Some(t) = trace.as_deref_mut() {
                t.push(OuterLevel { s: if i == n { length } else { i as f64 * ds }, cell: *masks, reach: r });
            }
            if let Some(sets) = sets.as_deref_mut() {
                sets.push(r);
            }
            if is_empty(r) {
                return ProofRun::new(i, true, 0);
            }
            narrowest = narrowest.min(count(r));
        }
        ProofRun::new(n, false, narrowest)
    }
}

/// ⌈x⌉ for a slack in levels x > 0, at most 10⁹, by a truncation: `f64::ceil` is a
/// library call on the default x86-64 target (no SSE4.1), 3.2 % of a band solve's
/// instructions (callgrind).
fn ceil_levels(x: f64) -> usize {
    let x = x.min(1e9);
    let t = x as u32;
    t as usize + usize::from(f64::from(t) < x)
}

#[cfg(test)]
mod tests {
    use super::ceil_levels;

    #[test]
    fn ceil_levels_is_the_ceiling_capped_at_a_billion() {
        for x in [1e-12, 0.3, 0.999_999_9, 1.0, 1.000_000_1, 2.5, 7.0, 123_456.000_1, 1e9 - 0.5, 1e9, 3e9, 1e300] {
            assert_eq!(ceil_levels(x), x.min(1e9).ceil() as usize, "{x}");
        }
        assert_eq!(ceil_levels(f64::INFINITY), 1_000_000_000);
    }
}
