//! Sets of orientation bins (256-bit masks, the circle wraps) and the few operations the
//! sweep's propagations need.

use crate::prepared::{BINS, BinMask};

// --- bin sets --------------------------------------------------------------------------------

pub(super) fn single(b: usize) -> BinMask {
    set([0; 4], b)
}
pub(super) fn set(mut m: BinMask, b: usize) -> BinMask {
    m[(b / 64) & 3] |= 1 << (b % 64);
    m
}
pub(crate) fn has(m: BinMask, b: usize) -> bool {
    m[(b / 64) & 3] >> (b % 64) & 1 == 1
}
pub(super) fn and(a: BinMask, b: BinMask) -> BinMask {
    [a[0] & b[0], a[1] & b[1], a[2] & b[2], a[3] & b[3]]
}
pub(super) fn or(a: BinMask, b: BinMask) -> BinMask {
    [a[0] | b[0], a[1] | b[1], a[2] | b[2], a[3] | b[3]]
}
/// The bins of `a` not in `b`.
pub(super) fn and_not(a: BinMask, b: BinMask) -> BinMask {
    [a[0] & !b[0], a[1] & !b[1], a[2] & !b[2], a[3] & !b[3]]
}
pub(super) fn count(m: BinMask) -> usize {
    m.iter().map(|w| w.count_ones() as usize).sum()
}
pub(super) fn is_empty(m: BinMask) -> bool {
    (m[0] | m[1] | m[2] | m[3]) == 0
}
/// Every bin next to a bin of `m` (the circle wraps).
pub(super) fn grow1(m: BinMask) -> BinMask {
    let up = [m[0] << 1 | m[3] >> 63, m[1] << 1 | m[0] >> 63, m[2] << 1 | m[1] >> 63, m[3] << 1 | m[2] >> 63];
    let down = [m[0] >> 1 | m[1] << 63, m[1] >> 1 | m[2] << 63, m[2] >> 1 | m[3] << 63, m[3] >> 1 | m[0] << 63];
    [m[0] | up[0] | down[0], m[1] | up[1] | down[1], m[2] | up[2] | down[2], m[3] | up[3] | down[3]]
}
/// Bins reachable from `from ∩ within` by up to `steps` single-bin moves that stay in `within`:
/// one level step of the inner propagation (every bin a step sweeps certified).
pub(super) fn dilate_within(from: BinMask, steps: usize, within: BinMask) -> BinMask {
    let mut m = and(from, within);
    for _ in 0..steps {
        m = and(grow1(m), within);
    }
    m
}
pub(super) fn wrap_bin(b: i64) -> usize {
    b.rem_euclid(BINS as i64) as usize
}
/// The signed circular difference b − a in bins, in [−128, 128).
pub(super) fn signed(b: usize, a: usize) -> i64 {
    (b as i64 - a as i64 + BINS as i64 / 2).rem_euclid(BINS as i64) - BINS as i64 / 2
}
/// The bins swept from bin a to bin b the short way, both included.
pub(super) fn sweep_range(a: usize, b: usize) -> BinMask {
    let d = signed(b, a);
    let mut m = single(a);
    for t in 1..=d.unsigned_abs() {
        m = set(m, wrap_bin(a as i64 + d.signum() * t as i64));
    }
    m
}
/// The middle of the run of set bins of `m` (the circle wraps) that holds bin `c`, or, where
/// `c` is clear, of the run nearest it (the one above at equal distance); `c` where `m` is
/// empty or full. A run of even length takes the lower of its two middles.
pub(super) fn run_middle(m: BinMask, c: usize) -> usize {
    if is_empty(m) {
        return c;
    }
    let r = rotated_to(m, c);
    if r[0] & 1 == 0 {
        // The nearest set bin: up by the clear bins from c, or down by those below c + 1.
        let (up, down) = (trailing_zeros(r), leading_zeros(r) + 1);
        let near = if up <= down { c + up } else { c + BINS - down };
        return run_middle(m, near % BINS);
    }
    let (above, below) = (trailing_zeros(not(r)), leading_zeros(not(r)));
    if above == BINS {
        return c;
    }
    // The run spans c − below ..= c + above − 1.
    let (lo, hi) = (-(below as i64), above as i64 - 1);
    wrap_bin(c as i64 + (lo + hi).div_euclid(2))
}
/// `m` rotated so that bin `k` becomes bin 0.
fn rotated_to(m: BinMask, k: usize) -> BinMask {
    let (w, b) = (k / 64, k % 64);
    std::array::from_fn(|i| {
        let (lo, hi) = (m[(i + w) & 3], m[(i + w + 1) & 3]);
        if b == 0 { lo } else { lo >> b | hi << (64 - b) }
    })
}
fn not(m: BinMask) -> BinMask {
    [!m[0], !m[1], !m[2], !m[3]]
}
/// Clear bins from bin 0 up to the first set one (BINS when none is).
fn trailing_zeros(m: BinMask) -> usize {
    m.iter().enumerate().find(|(_, w)| **w != 0).map_or(BINS, |(i, w)| i * 64 + w.trailing_zeros() as usize)
}
/// Clear bins from bin BINS − 1 down to the first set one (BINS when none is).
fn leading_zeros(m: BinMask) -> usize {
    m.iter().rev().enumerate().find(|(_, w)| **w != 0).map_or(BINS, |(i, w)| i * 64 + w.leading_zeros() as usize)
}
/// The bins of `m`, ascending.
pub(super) fn bits(m: BinMask) -> impl Iterator<Item = usize> {
    (0..4).flat_map(move |w| {
        let mut word = m[w];
        std::iter::from_fn(move || {
            if word == 0 {
                return None;
            }
            let t = word.trailing_zeros() as usize;
            word &= word - 1;
            Some(w * 64 + t)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bin_sets_wrap_around() {
        assert_eq!(grow1(single(0)), set(set(single(0), 1), 255));
        assert_eq!(signed(1, 255), 2);
        assert_eq!(signed(255, 1), -2);
        assert_eq!(sweep_range(254, 1), set(set(set(single(254), 255), 0), 1));
        assert_eq!(dilate_within(single(10), 3, set(set(single(10), 11), 13)), set(single(10), 11));
        assert_eq!(bits(set(single(3), 200)).collect::<Vec<_>>(), vec![3, 200]);
    }

    /// `run_middle` against a bin-by-bin walk, on runs that wrap, cross words and are apart.
    #[test]
    fn run_middles_match_a_walk() {
        let walk = |m: BinMask, c: usize| -> usize {
            if is_empty(m) || count(m) == BINS {
                return c;
            }
            let near =
                (0..BINS as i64).flat_map(|d| [c as i64 + d, c as i64 - d]).map(wrap_bin).find(|&b| has(m, b)).unwrap();
            let (mut lo, mut hi) = (0i64, 0i64);
            while has(m, wrap_bin(near as i64 + hi + 1)) {
                hi += 1;
            }
            while has(m, wrap_bin(near as i64 + lo - 1)) {
                lo -= 1;
            }
            wrap_bin(near as i64 + (lo + hi).div_euclid(2))
        };
        let range = |a: usize, b: usize| (a..=b).fold([0; 4], |m, x| set(m, x % BINS));
        let masks = [
            [0; 4],
            [u64::MAX; 4],
            range(10, 20),
            range(60, 70),
            range(250, 260),
            or(range(5, 8), range(100, 140)),
            or(range(0, 0), range(128, 129)),
            or(range(30, 31), range(200, 255)),
        ];
        for m in masks {
            for c in [0, 1, 7, 9, 15, 63, 64, 65, 100, 127, 128, 129, 180, 254, 255] {
                assert_eq!(run_middle(m, c), walk(m, c), "{m:x?} from {c}");
            }
        }
    }
}
