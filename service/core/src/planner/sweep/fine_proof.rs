//! The sweep's last proof: the outer propagation on a lattice [`FINE_RESOLUTION`] times
//! finer in θ and in s, with the sharp query-time test at every level.
//!
//! Why: the outer sets are unions of whole bins, so at each level they hold up to a bin
//! (1.4°, 5.4 cm of the robot's travel at 2.2 m) more on either side than the orientations
//! a plan can really have there; a passage that closes by less than that is never proven
//! closed, however sharp the per-bin test. Here a set element is a quarter bin and a level a
//! quarter of the coarse one (k·Δs below a quarter bin, so a plan moves at most one element
//! a level, as in the coarse proof). It costs about 16 times the coarse proof and runs only
//! where the coarse band found no plan: on the bench's willow deviations it proves the ones
//! that neither the coarse proofs nor a long RRT or a fine lattice decide.

use super::MAX_LEVELS;
use super::bins::has;
use super::depth_first::FINE_RESOLUTION;
use super::proofs::{ProofRun, Prover};
use crate::prepared::{BIN_WIDTH, BINS, BinMask, FINE_SPLIT};
use nalgebra::Point2;
use std::f64::consts::PI;

// The proof's elements are the states of the band's finer lattice, whose unit vectors the
// preparation holds.
const _: () = assert!(FINE_RESOLUTION == FINE_SPLIT);

/// Words of a fine orientation set.
const WORDS: usize = BINS * FINE_RESOLUTION / 64;
type FineMask = [u64; WORDS];

impl Prover<'_> {
    /// The fine outer propagation (its sets' width is not tracked). It gives up (proving
    /// nothing) when halted.
    pub(super) fn fine(&self) -> ProofRun {
        let (deviation, k, prepared) = (self.deviation, self.k, self.prepared);
        let path = deviation.path();
        let length = path.length();
        let states = BINS * FINE_RESOLUTION;
        let width = BIN_WIDTH / FINE_RESOLUTION as f64;
        let x = length * k / width * (1.0 + 1e-6);
        if !(x.is_finite() && x < (MAX_LEVELS * 4 * FINE_RESOLUTION) as f64) {
            return ProofRun::new(0, false, usize::MAX);
        }
        let n = (x.ceil() as usize).max(1);
        let ds = length / n as f64;
        // Per level: the human's position, the bins from which the end may still be reached
        // by the masks (backward, as in the coarse proof), and the bins its cell's inner mask
        // certifies free (they cannot be blocked: never tested).
        let mut levels: Vec<(Point2<f64>, FineMask, BinMask)> = (0..=n)
            .map(|i| {
                let p = path.point_at(if i == n { length } else { i as f64 * ds });
                let (cx, cy) = prepared.cell_of(p);
                let masks = prepared.masks(cx, cy).0;
                (p, expand(&masks.maybe_free), masks.free)
            })
            .collect();
        for i in (0..n).rev() {
            levels[i].1 = and(&levels[i].1, &grow1(&levels[i + 1].1));
        }
        let f0 = (((deviation.theta0() + PI).rem_euclid(2.0 * PI) / width).floor().max(0.0) as usize).min(states - 1);
        let mut r = [0u64; WORDS];
        r[f0 / 64] |= 1 << (f0 % 64);
        r = and(&r, &levels[0].1);
        if r.iter().all(|&w| w == 0) {
            return ProofRun::new(0, false, usize::MAX);
        }
        // A state tested at level j with slack L stays unblocked while the human has moved
        // less than L since.
        let mut slack = vec![f64::NEG_INFINITY; states];
        let mut tested = vec![0usize; states];
        for (i, &(p, allowed, free)) in levels.iter().enumerate().skip(1) {
            if i % 32 == 0 && self.halted() {
                return ProofRun::new(i, false, usize::MAX);
            }
            r = and(&grow1(&r), &allowed);
            for (w, bits) in r.iter_mut().enumerate() {
                let mut word = *bits;
                while word != 0 {
                    let f = w * 64 + word.trailing_zeros() as usize;
                    word &= word - 1;
                    if slack[f] - (i - tested[f]) as f64 * ds > 0.0 {
                        continue;
                    }
                    // (Its bin certified free by the cell's inner mask: it cannot be blocked.)
                    if has(free, f / FINE_RESOLUTION) {
                        continue;
                    }
                    let l = prepared.fine_element_slack(p, f);
                    (slack[f], tested[f]) = (l, i);
                    if l < 0.0 {
                        *bits &= !(1 << (f % 64));
                    }
                }
            }
            if r.iter().all(|&w| w == 0) {
                return ProofRun::new(i, true, 0);
            }
        }
        ProofRun::new(n, false, usize::MAX)
    }
}

/// Each bin of `coarse` as its `FINE_RESOLUTION` (= 4) lattice elements.
fn expand(coarse: &BinMask) -> FineMask {
    let mut fine = [0u64; WORDS];
    for (j, word) in fine.iter_mut().enumerate() {
        let bits = (coarse[j / 4] >> ((j % 4) * 16)) & 0xFFFF;
        for b in 0..16 {
            if bits >> b & 1 == 1 {
                *word |= 0xF << (4 * b);
            }
        }
    }
    fine
}

fn and(a: &FineMask, b: &FineMask) -> FineMask {
    std::array::from_fn(|i| a[i] & b[i])
}

/// Every element next to one of `m` (the circle wraps).
fn grow1(m: &FineMask) -> FineMask {
    std::array::from_fn(|i| {
        let prev = m[(i + WORDS - 1) % WORDS];
        let next = m[(i + 1) % WORDS];
        m[i] | m[i] << 1 | prev >> 63 | m[i] >> 1 | next << 63
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fine_sets_expand_bins_and_wrap() {
        let mut coarse = [0u64; 4];
        coarse[0] = 1 | 1 << 17;
        coarse[3] = 1 << 63;
        let fine = expand(&coarse);
        assert_eq!(fine[0], 0xF);
        assert_eq!(fine[1], 0xF << 4);
        assert_eq!(fine[WORDS - 1], 0xF << 60);
        let mut one = [0u64; WORDS];
        one[0] = 1;
        let grown = grow1(&one);
        assert_eq!(grown[0], 0b11);
        assert_eq!(grown[WORDS - 1], 1 << 63);
    }
}
