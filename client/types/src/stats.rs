//! The one place quantiles are computed: nearest rank on the sorted finite values, so that
//! every table, summary and benchmark in the project means the same thing by "p99".

use serde::Serialize;

/// The value at quantile `p` ∈ [0, 1] of `sorted` (ascending), by nearest rank:
/// `sorted[round((n − 1)·p)]`; `None` when empty.
pub fn quantile(sorted: &[f64], p: f64) -> Option<f64> {
    let last = sorted.len().checked_sub(1)?;
    let rank = ((last as f64) * p.clamp(0.0, 1.0)).round() as usize;
    sorted.get(rank.min(last)).copied()
}

/// The finite values of `values`, sorted ascending.
pub fn sorted_finite(values: impl IntoIterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v
}

/// Median, quartiles and tail of a sample (nearest rank on the sorted finite values).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantiles {
    /// 50th percentile.
    pub median: f64,
    /// 25th percentile.
    pub q1: f64,
    /// 75th percentile.
    pub q3: f64,
    /// 95th percentile.
    pub p95: f64,
}

impl Quantiles {
    /// The quantiles of the finite values; `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Self> {
        let v = sorted_finite(values.iter().copied());
        Some(Self {
            median: quantile(&v, 0.5)?,
            q1: quantile(&v, 0.25)?,
            q3: quantile(&v, 0.75)?,
            p95: quantile(&v, 0.95)?,
        })
    }
}

/// Latency-style summary: median and tail (what `tandem load` and the benches report).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tail {
    /// 50th percentile.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest value.
    pub max: f64,
}

impl Tail {
    /// The tail of the finite values; `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Self> {
        let v = sorted_finite(values.iter().copied());
        Some(Self { p50: quantile(&v, 0.5)?, p99: quantile(&v, 0.99)?, p999: quantile(&v, 0.999)?, max: *v.last()? })
    }
}

/// Margin-style summary: median and the lower tail, where a margin runs out.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LowerTail {
    /// 50th percentile.
    pub p50: f64,
    /// 1st percentile.
    pub p1: f64,
    /// 0.1th percentile.
    pub p01: f64,
    /// Smallest value.
    pub min: f64,
}

impl LowerTail {
    /// The lower tail of the finite values; `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Self> {
        let v = sorted_finite(values.iter().copied());
        Some(Self { p50: quantile(&v, 0.5)?, p1: quantile(&v, 0.01)?, p01: quantile(&v, 0.001)?, min: *v.first()? })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_on_finite_values() {
        assert_eq!(quantile(&[], 0.5), None);
        assert_eq!(quantile(&[3.0], 0.99), Some(3.0));
        let q = Quantiles::of(&[5.0, f64::NAN, 1.0, 2.0, 4.0, 3.0]).unwrap();
        assert_eq!((q.q1, q.median, q.q3, q.p95), (2.0, 3.0, 4.0, 5.0));
        let t = Tail::of(&(1..=1000).map(f64::from).collect::<Vec<_>>()).unwrap();
        assert_eq!((t.p50, t.p99, t.p999, t.max), (501.0, 990.0, 999.0, 1000.0));
        let m = LowerTail::of(&(1..=1000).map(f64::from).collect::<Vec<_>>()).unwrap();
        assert_eq!((m.p50, m.p1, m.p01, m.min), (501.0, 11.0, 2.0, 1.0));
    }
}
