//! Ensemble statistics: the mean of `n` runs with its standard deviation and a 95% confidence
//! interval (Student's t). Comparisons of two cases are not made from these intervals (members
//! are paired across cases): [`crate::eval::compare`].

use serde::{Deserialize, Serialize};

/// Two-sided 95% quantiles `t_{0.975}(df)` of Student's t for `df = 1..=30`.
const T975: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
    2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
    2.052, 2.048, 2.045, 2.042,
];
/// `(df, t_{0.975})` beyond the table; linear in `1 / df` between them, 1.960 at infinity.
const T975_TAIL: [(f64, f64); 4] = [(30.0, 2.042), (40.0, 2.021), (60.0, 2.000), (120.0, 1.980)];

/// `t_{0.975}(df)`: the table for `df <= 30`, interpolated in `1 / df` above (error below 0.002).
pub fn t975(df: usize) -> f64 {
    match df {
        0 => f64::INFINITY,
        1..=30 => T975[df - 1],
        _ => {
            let x = 1.0 / df as f64;
            let mut pts: Vec<(f64, f64)> = T975_TAIL.iter().map(|&(d, t)| (1.0 / d, t)).collect();
            pts.push((0.0, 1.960));
            // pts run from 1/30 down to 0; find the segment holding x.
            let i = pts
                .iter()
                .position(|p| p.0 <= x)
                .unwrap_or(pts.len() - 1)
                .max(1);
            let ((x0, t0), (x1, t1)) = (pts[i - 1], pts[i]);
            t1 + (t0 - t1) * (x - x1) / (x0 - x1)
        }
    }
}

/// Mean, sample standard deviation and 95% confidence interval of the mean.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Number of runs.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (`n - 1` in the denominator); 0 for one run.
    pub sd: f64,
    /// 95% confidence interval of the mean, `mean -+ t_{0.975}(n - 1) sd / sqrt(n)`; for one
    /// run, the point itself (no interval can be stated).
    pub ci95: [f64; 2],
}

impl Estimate {
    /// From the runs' values; `None` if there are none or any is not finite.
    pub fn of(values: &[f64]) -> Option<Self> {
        let n = values.len();
        if n == 0 || !values.iter().all(|v| v.is_finite()) {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let half = if n > 1 {
            t975(n - 1) * sd / (n as f64).sqrt()
        } else {
            0.0
        };
        Some(Self {
            n,
            mean,
            sd,
            ci95: [mean - half, mean + half],
        })
    }

    /// Half-width of the interval.
    pub fn half_width(&self) -> f64 {
        0.5 * (self.ci95[1] - self.ci95[0])
    }

    /// `mean +- half-width` with `digits` decimals (just the mean for one run).
    pub fn show(&self, digits: usize) -> String {
        if self.n > 1 {
            format!(
                "{:.*} ± {:.*}",
                digits,
                self.mean,
                digits,
                self.half_width()
            )
        } else {
            format!("{:.*}", digits, self.mean)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimate_by_hand() {
        // 1, 2, 3, 4, 5: mean 3, sample variance 10 / 4 = 2.5, sd 1.5811;
        // half-width t(4) sd / sqrt 5 = 2.776 * 1.58114 / 2.23607 = 1.96293.
        let e = Estimate::of(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        assert_eq!(e.n, 5);
        assert!((e.mean - 3.0).abs() < 1e-15);
        assert!((e.sd - 2.5f64.sqrt()).abs() < 1e-15);
        assert!(
            (e.half_width() - 1.962_93).abs() < 1e-5,
            "{}",
            e.half_width()
        );
        assert_eq!(e.show(2), "3.00 ± 1.96");
        // One run: no spread, no interval.
        let one = Estimate::of(&[0.5]).unwrap();
        assert_eq!((one.sd, one.ci95), (0.0, [0.5, 0.5]));
        assert!(Estimate::of(&[]).is_none());
        assert!(Estimate::of(&[1.0, f64::NAN]).is_none());
    }

    #[test]
    fn t_quantiles_against_tables() {
        assert_eq!(t975(1), 12.706);
        assert_eq!(t975(19), 2.093);
        assert!((t975(40) - 2.021).abs() < 1e-12);
        // df = 50: tables give 2.009; interpolation in 1/df between 40 and 60.
        assert!((t975(50) - 2.009).abs() < 0.002, "{}", t975(50));
        assert!((t975(1000) - 1.962).abs() < 0.002, "{}", t975(1000));
        assert!(t975(0).is_infinite());
    }
}
