//! Summary statistics of timing series (quantiles by `statrs`).

use serde::{Deserialize, Serialize};
use statrs::statistics::{Data, OrderStatistics};

/// Summary of a series of durations in milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeStats {
    pub total: f64,
    pub mean: f64,
    pub p50: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
}

impl TimeStats {
    /// Statistics of `ms` (all zero for an empty series); non-finite values are ignored.
    /// Quantiles are statrs's `OrderStatistics::quantile` (the median-unbiased estimator,
    /// R type 8).
    pub fn of(ms: &[f64]) -> TimeStats {
        let finite: Vec<f64> = ms.iter().copied().filter(|v| v.is_finite()).collect();
        let ms = finite.as_slice();
        if ms.is_empty() {
            return TimeStats::default();
        }
        let total: f64 = ms.iter().sum();
        let max = ms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut data = Data::new(ms.to_vec());
        TimeStats {
            total,
            mean: total / ms.len() as f64,
            p50: data.quantile(0.5),
            p95: data.quantile(0.95),
            p99: data.quantile(0.99),
            max,
        }
    }
}

/// `v` with three significant digits (at most six decimals).
pub fn sig3(v: f64) -> String {
    if !v.is_finite() || v == 0.0 {
        return format!("{v}");
    }
    let mut e = v.abs().log10().floor() as i32;
    // 0.09999 rounds to 0.100: count digits from the rounded value's decade.
    if (v.abs() / 10f64.powi(e - 2)).round() >= 1000.0 {
        e += 1;
    }
    let d = (2 - e).clamp(0, 6) as usize;
    format!("{v:.d$}")
}

/// `n` with its digits grouped by threes with spaces (`41 125`), as the tables print counts.
pub fn grouped(n: usize) -> String {
    let d = n.to_string();
    let mut out = String::with_capacity(d.len() + d.len() / 3);
    for (i, c) in d.chars().enumerate() {
        if i > 0 && (d.len() - i) % 3 == 0 {
            out.push(' ');
        }
        out.push(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_a_known_series() {
        let v: Vec<f64> = (1..=100).map(|k| k as f64).collect();
        let s = TimeStats::of(&v);
        assert_eq!(s.total, 5050.0);
        assert_eq!(s.mean, 50.5);
        assert_eq!(s.max, 100.0);
        assert!((s.p50 - 50.5).abs() < 1e-9);
        assert!(s.p95 > 94.0 && s.p95 < 97.0);
        assert!(s.p99 > 98.0 && s.p99 <= 100.0);
        assert_eq!(TimeStats::of(&[]), TimeStats::default());
        assert_eq!(TimeStats::of(&[f64::NAN, 2.0, f64::INFINITY]).max, 2.0);
    }
}
