//! The plan of least cost through one plane's certified steps: least total rotation
//! ([`Objective::Rotation`](super::Objective::Rotation)), or farthest in angle from the
//! orientations the plane does not certify ([`Objective::Centre`](super::Objective::Centre)).
//!
//! Why not the walk that [`Objective::Clearance`](super::Objective::Clearance) takes: keeping
//! the bin while that still reaches S and otherwise turning the least is lazy, not least.
//! Where a passage can be passed on either side, the nearer side at one level can cost a
//! long turn later. The exact minimum is a shortest path: backwards, the rotation still
//! needed from each (level, bin) to S, in bins, D_n = 0 and D_i(b) = min over the certified
//! steps b → b' of |b' − b| + D_{i+1}(b'); then forwards from θ0 along the steps that
//! achieve it. A level is `m` unit relaxations of 256 saturating lanes (a step of t bins is
//! t unit moves through certified bins), which the compiler vectorises. Per masks-certified
//! solve of the bench's willow deviations (callgrind): 444 000 instructions in all, against
//! 170 000 with the lazy walk and 1.13 M with a relaxation per reachable state and step.
//!
//! The centre objective adds to each state (i, b) a penalty: how many of `CENTRE_BINS` bins
//! (11.25°) its angular clearance falls short, the bins to the nearest one that level's step
//! does not certify. A bin short for one level costs as much as a bin turned, so the plan
//! keeps to the middle of every passage and turns least where it is open. Why: a network
//! that learns these plans (`tandem dataset --labels centre`) is off by degrees, and the
//! safest plan (largest smallest clearance) passes at its threshold wherever the passage is
//! not the narrowest: held-out Intel lab's safest plans, turned by 3° (Gaussian, per
//! vertex), stay valid for 64 % of the deviations, against 80 % unturned (README).

use super::bins::*;
use super::inner::start_set;
use super::{Levels, Sweep};
use crate::prepared::{BIN_WIDTH, BINS, BinMask};

/// Rotation still needed where S cannot be reached (saturating: no sum reaches it, since a
/// plan turns at most one bin a level and levels are far fewer). Signed lanes, because the
/// baseline x86-64 target has signed 16-bit min and saturating add only.
const UNREACHABLE: i16 = i16::MAX;

/// The angular clearance, in bins, beyond which the centre objective asks no more
/// (11.25°). Networks trained on labels centred up to 22.5° were valid as predicted more
/// often still, but turned so far from the least-rotation plans that on held-out UT ACES
/// their angular error (20.9°) exceeded that of θ0 throughout (15.7°); at 11.25°, 14.2°
/// (README, "Leave one building out").
const CENTRE_BINS: i16 = 8;

impl Sweep<'_> {
    /// Fills `bins` with the states of least cost from θ0 to S over `plane`'s certified steps
    /// (the plane holds a plan, [`Self::controllable`]): total rotation, plus with
    /// `centre` the angular clearance short of `CENTRE_BINS` at every level (then only where
    /// the costs cannot overflow: n·(m + 8) < 32 767, paths up to ~110 m). A tie goes to the
    /// first candidate in a fixed order (from level 1 on, keeping the bin first), so the
    /// answer is deterministic.
    pub(super) fn least_cost_walk(&mut self, lv: &Levels, plane: usize, centre: bool) {
        let n = lv.n;
        debug_assert!(n * lv.m < UNREACHABLE as usize);
        let centre = centre && n * (lv.m + CENTRE_BINS as usize) < UNREACHABLE as usize;
        self.to_go.clear();
        self.to_go.resize(n + 1, [0; BINS]);
        // (Consecutive segments often share their cells' masks: their lanes are made once.)
        let (mut allowed, mut penalty, mut last_seg) = ([0; BINS], [0; BINS], None);
        for i in (1..n).rev() {
            let seg = self.seg[i][plane];
            if last_seg != Some(seg) {
                allowed = lanes(seg);
                if centre {
                    penalty = shortfall(&allowed);
                }
                last_seg = Some(seg);
            }
            let mut d = self.to_go[i + 1];
            for _ in 0..lv.m {
                relax(&mut d, &allowed);
            }
            if centre {
                for (d, p) in d.iter_mut().zip(&penalty) {
                    *d = d.saturating_add(*p);
                }
            }
            self.to_go[i] = d;
        }
        self.bins.clear();
        self.bins.push(lv.b0);
        // Level 1: from θ0 itself, which lies `f` off its bin's centre.
        let first = start_set(lv, self.seg[0][plane]);
        let total = |j: i64, b: usize| (j as f64 * BIN_WIDTH - lv.f).abs() + f64::from(self.to_go[1][b]) * BIN_WIDTH;
        let mut best = (f64::INFINITY, lv.b0);
        for j in -(lv.m as i64 + 1)..=(lv.m as i64 + 1) {
            let b = wrap_bin(lv.b0 as i64 + j);
            if has(first, b) && self.to_go[1][b] != UNREACHABLE && total(j, b) < best.0 - 1e-12 {
                best = (total(j, b), b);
            }
        }
        // (The plane holds a plan through these same steps, so some start reaches S.)
        debug_assert!(best.0.is_finite(), "no least-cost start although S was reached");
        self.bins.push(best.1);
        for i in 1..n {
            let (here, seg, next) = (self.bins[i], self.seg[i][plane], &self.to_go[i + 1]);
            let mut chosen = (i32::MAX, here);
            for sign in [1i64, -1] {
                // Outwards while every bin swept is certified.
                for t in 0..=lv.m as i64 {
                    let b = wrap_bin(here as i64 + sign * t);
                    if !has(seg, b) {
                        break;
                    }
                    let cost = t as i32 + i32::from(next[b]);
                    if next[b] != UNREACHABLE && cost < chosen.0 {
                        chosen = (cost, b);
                    }
                }
            }
            self.bins.push(chosen.1);
        }
    }
}

/// Per bin: all ones where `m` holds it, zero elsewhere (a byte of the mask at a time).
fn lanes(m: BinMask) -> [i16; BINS] {
    let mut out = [0i16; BINS];
    for (k, chunk) in out.chunks_exact_mut(8).enumerate() {
        chunk.copy_from_slice(&BYTE_LANES[(m[k / 8] >> (8 * (k % 8)) & 0xff) as usize]);
    }
    out
}

/// Per bin: how many bins its angular clearance within `allowed` falls short of
/// `CENTRE_BINS` (the bins to the nearest bin outside it, on the circle); 0 outside.
fn shortfall(allowed: &[i16; BINS]) -> [i16; BINS] {
    let mut clearance = [0i16; BINS];
    for (c, a) in clearance.iter_mut().zip(allowed) {
        *c = CENTRE_BINS & a;
    }
    for _ in 0..CENTRE_BINS {
        relax(&mut clearance, &[-1; BINS]);
    }
    let mut out = [0i16; BINS];
    for ((o, c), a) in out.iter_mut().zip(&clearance).zip(allowed) {
        *o = (CENTRE_BINS - c) & a;
    }
    out
}

/// Bit t of byte x as lane t: all ones or zero.
const BYTE_LANES: [[i16; 8]; 256] = {
    let mut table = [[0i16; 8]; 256];
    let mut x = 0;
    while x < 256 {
        let mut t = 0;
        while t < 8 {
            table[x][t] = if x >> t & 1 == 1 { -1 } else { 0 };
            t += 1;
        }
        x += 1;
    }
    table
};

/// One unit move within `allowed` (a move starts and ends there): D(b) = min(D(b),
/// D(b ± 1) + 1) on the circle, unreachable outside `allowed`.
fn relax(d: &mut [i16; BINS], allowed: &[i16; BINS]) {
    let masked = |v: i16, a: i16| (v & a) | (UNREACHABLE & !a);
    // The masked values with their neighbours across the wrap: pad[b + 1] is bin b's.
    let mut pad = [UNREACHABLE; BINS + 2];
    for b in 0..BINS {
        pad[b + 1] = masked(d[b], allowed[b]);
    }
    (pad[0], pad[BINS + 1]) = (pad[BINS], pad[1]);
    for b in 0..BINS {
        let v = pad[b + 1].min(pad[b].saturating_add(1)).min(pad[b + 2].saturating_add(1));
        d[b] = masked(v, allowed[b]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_relaxation_moves_one_bin_within_the_allowed_bins_around_the_circle() {
        let mut d = [UNREACHABLE; BINS];
        d[0] = 5;
        let allowed = lanes([u64::MAX, 0, 0, 1 << 63]); // bins 0..64 and 255
        relax(&mut d, &allowed);
        assert_eq!((d[0], d[1], d[255], d[2], d[64]), (5, 6, 6, UNREACHABLE, UNREACHABLE));
        relax(&mut d, &allowed);
        assert_eq!((d[2], d[254]), (7, UNREACHABLE));
    }

    #[test]
    fn the_shortfall_counts_the_bins_missing_to_the_nearest_uncertified_one() {
        let short = shortfall(&lanes([u64::MAX, 0, 0, 1 << 63])); // bins 255 and 0..64
        // Bin 0 is 2 bins from bin 254, bin 31 is 33 from both 64 and 254, bin 60 is 4 from 64.
        assert_eq!((short[255], short[0], short[31], short[60], short[63]), (7, 6, 0, 4, 7));
        assert_eq!((short[64], short[200]), (0, 0));
        assert_eq!(shortfall(&[-1; BINS]), [0; BINS]);
    }
}
