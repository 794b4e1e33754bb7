//! Comparisons of two cases of an ensemble, member by member.
//!
//! Member `k` of every case of an experiment starts from the same drawn state with the same
//! seeds (common random numbers), so members correlate strongly across cases (0.82-0.999 in
//! the paper scenario's experiments) and a comparison is the interval of the per-member
//! difference `d_k = a_k - b_k`, not the overlap of two separate intervals: the paired
//! interval is several times narrower. [`Paired`] holds the difference's mean, its 95% and 90%
//! intervals (Student's t, or a seeded percentile bootstrap for maxima and counts, whose
//! distribution t does not fit) and the two-sided p-value of "no difference".
//!
//! A verdict ([`Verdict`]) is one of four, never "holds" read from overlap:
//! - "A lower" / "B lower": the difference is called, at 5% after Holm's correction within the
//!   claim's family of comparisons ([`holm`]);
//! - "equivalent within M": not called, and two one-sided tests at 5% put the difference
//!   inside `+-M` (relative to B's mean), the margin fixed in the experiment's definition
//!   before it runs (TOST: the 90% interval inside the margin);
//! - "undecided at N runs": neither.

use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

use crate::eval::stats::Estimate;

/// The level of every test: 5%.
pub const ALPHA: f64 = 0.05;

/// The default equivalence margin, relative to the reference case's mean (5%), for claims that
/// fix none.
pub const DEFAULT_MARGIN: f64 = 0.05;

/// Bootstrap resamples (seeded, so a table is the same bytes every time it is made).
pub const RESAMPLES: usize = 10_000;

/// The smallest `|mean B| / |mean A|` at which a difference is also given relative to B.
pub const RELATIVE_FLOOR: f64 = 1e-3;

/// How a paired interval was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Student's t on the differences.
    T,
    /// Percentile bootstrap of the mean difference.
    Bootstrap,
}

/// The difference `A - B` over the members both cases ran.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    /// Members compared.
    pub n: usize,
    /// Mean of the differences.
    pub mean: f64,
    /// 95% interval of the mean difference.
    pub ci95: [f64; 2],
    /// 90% interval (the two one-sided tests of equivalence at 5%).
    pub ci90: [f64; 2],
    /// B's mean, which the relative form divides by.
    pub reference: f64,
    /// Two-sided p-value of "the mean difference is 0" (before any correction).
    pub p: f64,
    /// How the intervals and the p-value were made.
    pub method: Method,
}

/// `t_{1 - a/2}(df)` (`df >= 1`).
fn t_quantile(df: usize, two_sided: f64) -> f64 {
    match StudentsT::new(0.0, 1.0, df as f64) {
        Ok(t) => t.inverse_cdf(1.0 - two_sided / 2.0),
        Err(_) => f64::NAN,
    }
}

/// The differences of the members both ran (`a[k] - b[k]`), if there are two or more and all
/// are finite.
fn differences(a: &[f64], b: &[f64]) -> Option<Vec<f64>> {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    (d.len() >= 2 && d.iter().all(|v| v.is_finite())).then_some(d)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

impl Paired {
    /// Student's t on the per-member differences of `a` and `b` (member `k` of each); `None`
    /// with fewer than two members or a non-finite value.
    pub fn t(a: &[f64], b: &[f64]) -> Option<Self> {
        let d = differences(a, b)?;
        let e = Estimate::of(&d)?;
        let n = e.n;
        let se = e.sd / (n as f64).sqrt();
        let half = |level: f64| t_quantile(n - 1, level) * se;
        let p = if se == 0.0 {
            // Every member differs by the same amount: exactly that, or exactly nothing.
            if e.mean == 0.0 {
                1.0
            } else {
                0.0
            }
        } else {
            let t = StudentsT::new(0.0, 1.0, (n - 1) as f64).ok()?;
            2.0 * (1.0 - t.cdf((e.mean / se).abs()))
        };
        Some(Self {
            n,
            mean: e.mean,
            ci95: [e.mean - half(0.05), e.mean + half(0.05)],
            ci90: [e.mean - half(0.10), e.mean + half(0.10)],
            reference: mean(&b[..n]),
            p,
            method: Method::T,
        })
    }

    /// A percentile bootstrap of the mean difference (`RESAMPLES` resamples of the members,
    /// drawn from `seed`), for maxima and counts; the p-value is twice the smaller share of
    /// resampled means on either side of 0.
    pub fn bootstrap(a: &[f64], b: &[f64], seed: u64) -> Option<Self> {
        use rand::{RngExt, SeedableRng};
        let d = differences(a, b)?;
        let n = d.len();
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut means: Vec<f64> = (0..RESAMPLES)
            .map(|_| (0..n).map(|_| d[rng.random_range(0..n)]).sum::<f64>() / n as f64)
            .collect();
        means.sort_by(f64::total_cmp);
        let at = |q: f64| means[((q * RESAMPLES as f64) as usize).min(RESAMPLES - 1)];
        let below = means.iter().filter(|&&m| m <= 0.0).count();
        let above = means.iter().filter(|&&m| m >= 0.0).count();
        Some(Self {
            n,
            mean: mean(&d),
            ci95: [at(0.025), at(0.975)],
            ci90: [at(0.05), at(0.95)],
            reference: mean(&b[..n]),
            p: (2.0 * below.min(above) as f64 / RESAMPLES as f64).min(1.0),
            method: Method::Bootstrap,
        })
    }

    /// The difference relative to B's mean: `[mean, low, high]` of the 95% interval, as
    /// fractions; NaN when B's mean is below [`RELATIVE_FLOOR`] of A's (a share of a value that
    /// small says nothing: a model whose error is 1e-10 against one whose error is 1e-4).
    pub fn relative(&self) -> [f64; 3] {
        let r = self.reference.abs();
        let a = (self.reference + self.mean).abs();
        let shown = r > 0.0 && r >= RELATIVE_FLOOR * a;
        let f = |v: f64| if shown { v / r } else { f64::NAN };
        [f(self.mean), f(self.ci95[0]), f(self.ci95[1])]
    }

    /// True if two one-sided tests at 5% put the difference within `margin` (relative to B's
    /// mean): the 90% interval lies inside `(-margin |mean B|, margin |mean B|)`.
    pub fn equivalent(&self, margin: f64) -> bool {
        let m = margin * self.reference.abs();
        -m < self.ci90[0] && self.ci90[1] < m
    }
}

/// How a comparison of A with B comes out.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "verdict")]
pub enum Verdict {
    /// A's value is lower (the difference is called).
    ALower,
    /// B's value is lower.
    BLower,
    /// Within the margin (relative), by two one-sided tests.
    Equivalent {
        /// The margin, relative to B's mean.
        margin: f64,
    },
    /// Neither a difference nor equivalence at these many members.
    Undecided {
        /// Members compared.
        n: usize,
    },
}

impl Verdict {
    /// The verdict on `p` with its Holm-adjusted p-value `adjusted` and the claim's equivalence
    /// `margin`.
    pub fn of(p: &Paired, adjusted: f64, margin: f64) -> Self {
        if adjusted < ALPHA && p.mean < 0.0 {
            Verdict::ALower
        } else if adjusted < ALPHA && p.mean > 0.0 {
            Verdict::BLower
        } else if p.equivalent(margin) {
            Verdict::Equivalent { margin }
        } else {
            Verdict::Undecided { n: p.n }
        }
    }

    /// In words, with the cases' names: "T3 lower", "equivalent within 5%", "undecided at 10
    /// runs".
    pub fn words(&self, a: &str, b: &str) -> String {
        match self {
            Verdict::ALower => format!("{a} lower"),
            Verdict::BLower => format!("{b} lower"),
            Verdict::Equivalent { margin } => format!("equivalent within {:.0}%", 100.0 * margin),
            Verdict::Undecided { n } => format!("undecided at {n} runs"),
        }
    }
}

/// Holm's step-down adjustment of one family's p-values, in the order given: the `i`-th
/// smallest is multiplied by `m - i` (0-based `i`), made non-decreasing, and capped at 1. A
/// difference is called where the adjusted value is below [`ALPHA`]: the family's chance of
/// calling any false difference stays at most 5%.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| p[i].total_cmp(&p[j]));
    let mut adjusted = vec![0.0; m];
    let mut running = 0.0f64;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((m - rank) as f64 * p[i]).min(1.0));
        adjusted[i] = running;
    }
    adjusted
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paired_interval_by_hand() {
        // d = [0.5, 0.5, 1.0, 0.5]: mean 0.625, sd 0.25, se 0.125, t = 5 on 3 degrees of
        // freedom: two-sided p = 0.015392 (numerical integral of the t density); intervals
        // 0.625 -+ 3.182 * 0.125 (95%) and 0.625 -+ 2.353 * 0.125 (90%).
        let a = [1.0, 2.0, 3.0, 4.0];
        let b = [0.5, 1.5, 2.0, 3.5];
        let p = Paired::t(&a, &b).unwrap();
        assert_eq!(p.n, 4);
        assert!((p.mean - 0.625).abs() < 1e-15);
        assert!((p.p - 0.015_392).abs() < 2e-6, "{}", p.p);
        assert!(
            (p.ci95[0] - (0.625 - 3.182_446 * 0.125)).abs() < 1e-5,
            "{:?}",
            p.ci95
        );
        assert!(
            (p.ci90[1] - (0.625 + 2.353_363 * 0.125)).abs() < 1e-5,
            "{:?}",
            p.ci90
        );
        // Relative to B's mean 1.875: +33.3% [+12.1, +54.5].
        let r = p.relative();
        assert!((r[0] - 0.625 / 1.875).abs() < 1e-12);
        assert!((r[1] - p.ci95[0] / 1.875).abs() < 1e-12);
        // Against a B that is 0, or below 0.1% of A, no relative form.
        let tiny = Paired::t(&[1.0, 1.1, 0.9], &[1e-5, 2e-5, 0.0]).unwrap();
        assert!(tiny.relative().iter().all(|v| v.is_nan()));
        let small = Paired::t(&[1.0, 1.1, 0.9], &[2e-3, 2e-3, 2e-3]).unwrap();
        assert!((small.relative()[0] - (1.0 - 2e-3) / 2e-3).abs() < 1e-9);
        // The separate intervals of A and B overlap; the paired one excludes 0.
        let (ea, eb) = (Estimate::of(&a).unwrap(), Estimate::of(&b).unwrap());
        assert!(ea.ci95[0] < eb.ci95[1]);
        assert!(p.ci95[0] > 0.0);
        // Equal differences: exactly that amount; none: no difference.
        let same = Paired::t(&[2.0, 3.0], &[1.0, 2.0]).unwrap();
        assert_eq!((same.ci95, same.p), ([1.0, 1.0], 0.0));
        assert_eq!(Paired::t(&[1.0, 2.0], &[1.0, 2.0]).unwrap().p, 1.0);
        assert!(Paired::t(&[1.0], &[2.0]).is_none());
        assert!(Paired::t(&[1.0, f64::NAN], &[2.0, 1.0]).is_none());
    }

    #[test]
    fn p_values_match_the_t_table() {
        // The two-sided 5% points of the t table give p = 0.05 (to the table's 3 decimals).
        for (df, t) in [(1usize, 12.706), (4, 2.776), (10, 2.228), (30, 2.042)] {
            let n = df + 1;
            let se_unit: Vec<f64> = (0..n)
                .map(|k| if k % 2 == 0 { 1.0 } else { -1.0 })
                .collect();
            // Differences with mean t * se: shift a +-1 pattern.
            let e = Estimate::of(&se_unit).unwrap();
            let se = e.sd / (n as f64).sqrt();
            let a: Vec<f64> = se_unit.iter().map(|x| x - e.mean + t * se).collect();
            let p = Paired::t(&a, &vec![0.0; n]).unwrap().p;
            assert!((p - 0.05).abs() < 2e-4, "df {df}: p {p}");
        }
    }

    #[test]
    fn the_bootstrap_by_hand_and_seeded() {
        // Two members differing by 0 and 1: resampled means 0, 0.5, 1 with chances 1/4, 1/2,
        // 1/4, so the 95% interval is [0, 1] and p = 2 min(P(m <= 0), P(m >= 0)) = 1/2.
        let p = Paired::bootstrap(&[1.0, 3.0], &[1.0, 2.0], 7).unwrap();
        assert_eq!((p.mean, p.ci95), (0.5, [0.0, 1.0]));
        assert!((p.p - 0.5).abs() < 0.02, "{}", p.p);
        assert_eq!(p.method, Method::Bootstrap);
        // The same seed, the same bits; differences all positive: p = 0.
        let a = [3.0, 4.0, 3.5, 5.0, 4.2];
        let b = [1.0, 1.5, 1.2, 2.0, 1.1];
        assert_eq!(Paired::bootstrap(&a, &b, 3), Paired::bootstrap(&a, &b, 3));
        let q = Paired::bootstrap(&a, &b, 3).unwrap();
        assert_eq!(q.p, 0.0);
        assert!(q.ci95[0] >= 1.9 && q.ci95[1] <= 3.0, "{:?}", q.ci95);
    }

    #[test]
    fn holm_by_hand() {
        // Sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04 -> running
        // maximum 0.02, 0.03, 0.06, 0.06.
        let adj = holm(&[0.01, 0.04, 0.03, 0.005]);
        let want = [0.03, 0.06, 0.06, 0.02];
        for (x, y) in adj.iter().zip(want) {
            assert!((x - y).abs() < 1e-15, "{adj:?}");
        }
        // 0.02 x 2 = 0.04; 0.9 x 1 = 0.9. Capped at 1: 0.6 x 2.
        assert_eq!(holm(&[0.02, 0.9]), vec![0.04, 0.9]);
        assert_eq!(holm(&[0.6, 0.7]), vec![1.0, 1.0]);
        assert!(holm(&[]).is_empty());
    }

    #[test]
    fn the_four_verdicts_on_constructed_data() {
        let b = [10.0, 10.2, 9.8, 10.1, 9.9];
        let with = |d: [f64; 5]| -> Vec<f64> { b.iter().zip(d).map(|(x, e)| x + e).collect() };
        let verdict = |a: &[f64]| {
            let p = Paired::t(a, &b).unwrap();
            Verdict::of(&p, p.p, DEFAULT_MARGIN)
        };
        // Lower by about 1 (10%) in every member.
        assert_eq!(
            verdict(&with([-1.0, -1.1, -0.9, -1.0, -1.05])),
            Verdict::ALower
        );
        assert_eq!(verdict(&with([1.0, 1.1, 0.9, 1.0, 1.05])), Verdict::BLower);
        // Within 0.5% of B in every member: inside the 5% margin (0.5).
        assert_eq!(
            verdict(&with([0.01, -0.02, 0.015, 0.0, -0.01])),
            Verdict::Equivalent { margin: 0.05 }
        );
        // Spread across +-2: neither.
        assert_eq!(
            verdict(&with([-2.0, 2.0, -1.0, 1.0, 0.5])),
            Verdict::Undecided { n: 5 }
        );
        // A difference that would be called alone is not after Holm's correction in a family.
        let p = Paired::t(&with([0.3, 0.2, 0.5, 0.1, 0.4]), &b).unwrap();
        assert!(p.p < ALPHA);
        let family = holm(&[p.p, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1]);
        assert!(family[0] >= ALPHA, "{family:?}");
        assert!(!matches!(
            Verdict::of(&p, family[0], DEFAULT_MARGIN),
            Verdict::BLower
        ));
        assert_eq!(Verdict::ALower.words("T1", "T3"), "T1 lower");
        assert_eq!(
            Verdict::Equivalent { margin: 0.05 }.words("a", "b"),
            "equivalent within 5%"
        );
    }
}
