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
}
