//! Does Theorem 5.1's certificate cover the loop that ran? The theorem is robust over a
//! polytope of error models `d(u+1) = alpha d(u) + alpha_e d(u-e) + g gamma v2(u)`, `g` in
//! `mpc.gamma_scales`, `alpha_e = s x_e I`, `s` in `mpc.alpha_e_scales`. Its guarantees hold
//! for the running loop only if the loop's own model lies in that polytope. Two premises are
//! measured at every step, from the records (ground truth the controller never sees):
//!
//! - **input gain**: the loop's `g` is the true discrete input gain over the number `v2` was
//!   divided by (`gain_ratio` in the records). Covered when it lies in
//!   `[min gamma_scales, max gamma_scales]`.
//! - **delayed term**: what the nominal part does not explain,
//!   `r(u) = d(u+1) - alpha d(u) - g(u) gamma v2(u)`, must be a delayed term the polytope
//!   allows. A vector `s x_e d(u-e)` has norm at most `x_e max|s| |d(u-e)|`, so
//!   `|r(u)| <= x_e max|s| |d(u-e)|` is *necessary* for coverage (not sufficient: the polytope
//!   only holds multiples of `d(u-e)`). Steps that fail it are certainly outside.
//!
//! A step is covered when both hold; the last step of a run has no `d(u+1)` and is not counted.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::trace::StepRecord;
use crate::State;

/// What the certificate assumes about one robot's loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Polytope {
    /// `alpha` (the nominal closed loop after `v1`).
    pub alpha: Matrix2<f64>,
    /// `gamma` at scale 1.
    pub gamma: Vector2<f64>,
    /// `[min, max]` of the `gamma` scales.
    pub gain: (f64, f64),
    /// `x_e max|s|`: the largest delayed gain the polytope allows (0 without a delayed term).
    pub delayed_gain: f64,
    /// `e`.
    pub history: usize,
}

/// Coverage of one robot's loop.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotCoverage {
    /// Robot number (1-based).
    pub robot: usize,
    /// Steps assessed.
    pub steps: u64,
    /// Steps with both premises.
    pub steps_covered: u64,
    /// Steps with the input gain in the polytope.
    pub gain_covered: u64,
    /// Smallest and largest (finite) input-gain ratio seen; `None` if none was.
    pub gain_ratio: Option<[f64; 2]>,
    /// Steps with the unmodelled part within the delayed term's bound.
    pub delayed_covered: u64,
    /// Median of `|r(u)| / |d(u-e)|` over the steps with `d(u-e) != 0` (compare with
    /// `x_e max|s|`), to [`BINS_PER_DECADE`]'s resolution; `None` if there were none
    /// (consensus held exactly).
    pub delayed_ratio_median: Option<f64>,
}

/// `summary.json`'s `certificate`: coverage over every robot whose feedback is an LMI MPC.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CertificateReport {
    /// Robot-steps assessed.
    pub steps: u64,
    /// Robot-steps inside the polytope (both premises).
    pub steps_covered: u64,
    /// Robot-steps with the input gain in the polytope.
    pub gain_covered: u64,
    /// Robot-steps with the unmodelled part within the delayed term's bound.
    pub delayed_covered: u64,
    /// The input-gain ratio farthest outside `[min, max] gamma_scales` (inside: the extreme
    /// nearest a bound); `None` without a finite one.
    pub worst_gain_ratio: Option<f64>,
    /// The polytope's gain range.
    pub gain_range: [f64; 2],
    /// Per robot.
    pub robots: Vec<RobotCoverage>,
}

/// Coverage of a run; `polytopes[l]` is `None` for a robot without an LMI MPC. `None` if no
/// robot has one.
pub fn coverage(
    records: &[StepRecord],
    polytopes: &[Option<Polytope>],
) -> Option<CertificateReport> {
    let mut stream = CoverageStream::new(polytopes);
    for r in records {
        stream.push(r);
    }
    stream.finish()
}

/// Resolution of the median of the delayed ratios: bins of `10^(1/BINS_PER_DECADE)`, so the
/// reported median is within 0.12% of the sample median.
pub const BINS_PER_DECADE: f64 = 1000.0;

/// [`coverage`] row by row in bounded memory (what the coordinator keeps instead of the
/// records): per robot, the last `e + 1` rows, and the delayed ratios as a histogram of
/// logarithmic bins; [`coverage`] is this over a slice.
#[derive(Debug, Clone)]
pub struct CoverageStream {
    robots: Vec<Option<RobotStream>>,
}

#[derive(Debug, Clone)]
struct RobotStream {
    p: Polytope,
    c: RobotCoverage,
    /// The robot's last `e + 1` rows: `d`, gain ratio, `v2`.
    ring: std::collections::VecDeque<(State, f64, f64)>,
    first_d: Option<State>,
    seen: usize,
    worst: Option<(f64, f64)>,
    /// Delayed ratios: zeros, and counts per logarithmic bin.
    zeros: u64,
    bins: std::collections::BTreeMap<i64, u64>,
}

impl CoverageStream {
    /// For robots whose polytope is given.
    pub fn new(polytopes: &[Option<Polytope>]) -> Self {
        Self {
            robots: polytopes
                .iter()
                .enumerate()
                .map(|(l, p)| {
                    p.map(|p| RobotStream {
                        p,
                        c: RobotCoverage {
                            robot: l + 1,
                            ..Default::default()
                        },
                        ring: std::collections::VecDeque::with_capacity(p.history + 2),
                        first_d: None,
                        seen: 0,
                        worst: None,
                        zeros: 0,
                        bins: std::collections::BTreeMap::new(),
                    })
                })
                .collect(),
        }
    }

    /// Takes one row (each robot's rows in step order).
    pub fn push(&mut self, r: &StepRecord) {
        if let Some(Some(rs)) = self.robots.get_mut(r.robot.index()) {
            rs.push(r);
        }
    }

    /// The report of what was pushed; `None` if no robot has an LMI MPC.
    pub fn finish(&self) -> Option<CertificateReport> {
        let mut report = CertificateReport::default();
        let mut worst: Option<(f64, f64)> = None; // (distance outside, ratio)
        for rs in self.robots.iter().flatten() {
            let mut c = rs.c.clone();
            c.delayed_ratio_median = rs.median();
            report.steps += c.steps;
            report.steps_covered += c.steps_covered;
            report.gain_covered += c.gain_covered;
            report.delayed_covered += c.delayed_covered;
            report.gain_range = [rs.p.gain.0, rs.p.gain.1];
            if let Some(w) = rs.worst {
                if worst.is_none_or(|best| w.0 > best.0) {
                    worst = Some(w);
                }
            }
            report.robots.push(c);
        }
        if report.robots.is_empty() {
            return None;
        }
        report.worst_gain_ratio = worst.map(|w| w.1);
        Some(report)
    }
}

impl RobotStream {
    /// Assesses the previous row (step `u`) now that its successor `next` is here.
    fn push(&mut self, next: &StepRecord) {
        let d_next = State::new(next.d[0], next.d[1]);
        if let Some(&(d_now, g, v2)) = self.ring.back() {
            let p = &self.p;
            let u = self.seen - 1;
            // Before the start the error is held at d(0), as the controller holds it.
            let past = if u >= p.history {
                self.ring.front().map_or(d_now, |x| x.0)
            } else {
                self.first_d.unwrap_or(d_now)
            };
            let r = d_next - p.alpha * d_now - p.gamma * (g * v2);
            let gain_ok = g >= p.gain.0 && g <= p.gain.1;
            let delayed_ok = r.norm() <= p.delayed_gain * past.norm();
            let c = &mut self.c;
            c.steps += 1;
            c.gain_covered += gain_ok as u64;
            c.delayed_covered += delayed_ok as u64;
            c.steps_covered += (gain_ok && delayed_ok) as u64;
            if g.is_finite() {
                let [lo, hi] = c.gain_ratio.unwrap_or([g, g]);
                c.gain_ratio = Some([lo.min(g), hi.max(g)]);
                let o = outside(g, p.gain);
                if self.worst.is_none_or(|w| o > w.0) {
                    self.worst = Some((o, g));
                }
            }
            let ratio = r.norm() / past.norm();
            if ratio == 0.0 {
                self.zeros += 1;
            } else if ratio.is_finite() {
                let bin = (ratio.log10() * BINS_PER_DECADE).floor() as i64;
                *self.bins.entry(bin).or_default() += 1;
            }
        }
        self.first_d.get_or_insert(d_next);
        self.ring.push_back((d_next, next.gain_ratio, next.v2));
        while self.ring.len() > self.p.history + 1 {
            self.ring.pop_front();
        }
        self.seen += 1;
    }

    /// The upper median of the delayed ratios (the middle of the bin it falls in).
    fn median(&self) -> Option<f64> {
        let n = self.zeros + self.bins.values().sum::<u64>();
        if n == 0 {
            return None;
        }
        let k = n / 2;
        if k < self.zeros {
            return Some(0.0);
        }
        let mut seen = self.zeros;
        for (&bin, &count) in &self.bins {
            seen += count;
            if seen > k {
                return Some(10f64.powf((bin as f64 + 0.5) / BINS_PER_DECADE));
            }
        }
        None
    }
}

/// Signed distance of `g` outside `[lo, hi]` (negative inside).
fn outside(g: f64, (lo, hi): (f64, f64)) -> f64 {
    (lo - g).max(g - hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::mpc::{ErrorModel, MpcStatus};
    use crate::RobotId;

    fn row(step: u64, d: State, v2: f64, g: f64) -> StepRecord {
        StepRecord {
            step,
            robot: RobotId(0),
            t_s: step as f64 * 0.05,
            state: [0.0; 2],
            measured: [0.0; 2],
            v1: 0.0,
            v2,
            v: 0.0,
            d: [d[0], d[1]],
            h_hat: 0.0,
            k_hat: 0.05,
            gain_ratio: g,
            xi: 0.0,
            mpc: MpcStatus::Solved,
            flags: 0,
            solve: None,
        }
    }

    /// Simulates the polytope's own model at gain scale `g` and delayed scale `s`, with a
    /// stabilising feedback, and returns the records.
    fn simulate(m: &ErrorModel, g: f64, s: f64, steps: u64) -> Vec<StepRecord> {
        let e = 1;
        let mut hist = vec![State::new(0.4, -0.2); e + 1];
        let mut out = Vec::new();
        for u in 0..steps {
            let v2 = -10.0 * hist[0][0] - 0.2 * hist[0][1];
            out.push(row(u, hist[0], v2, g));
            let next = m.alpha * hist[0] + m.alpha_e * s * hist[e] + m.gamma * g * v2;
            hist.rotate_right(1);
            hist[0] = next;
        }
        out
    }

    fn polytope(m: &ErrorModel) -> Polytope {
        Polytope {
            alpha: m.alpha,
            gamma: m.gamma,
            gain: (0.8, 1.2),
            delayed_gain: m.alpha_e[(0, 0)],
            history: 1,
        }
    }

    #[test]
    fn a_loop_built_inside_the_polytope_is_covered_at_every_step() {
        let m = ErrorModel::nominal(0.05, [0.1, 0.1], 0.4);
        let records = simulate(&m, 1.1, 0.7, 60);
        let c = coverage(&records, &[Some(polytope(&m))]).unwrap();
        assert_eq!((c.steps, c.steps_covered), (59, 59));
        assert_eq!(c.worst_gain_ratio, Some(1.1));
        // The unmodelled part is exactly 0.7 x_e d(u-e): its ratio is 0.7 x_e = 0.28.
        // Within the histogram's resolution (0.12%).
        assert!((c.robots[0].delayed_ratio_median.unwrap() / 0.28 - 1.0).abs() < 1.2e-3);
    }

    #[test]
    fn a_loop_outside_reports_the_steps_outside() {
        let m = ErrorModel::nominal(0.05, [0.1, 0.1], 0.4);
        // Input gain 0.6 of the design (outside [0.8, 1.2]) for the first 20 steps, then 1.
        let mut records = simulate(&m, 0.6, 0.7, 20);
        let tail = simulate(&m, 1.0, 0.7, 40);
        records.extend(tail.into_iter().map(|r| StepRecord {
            step: r.step + 20,
            ..r
        }));
        let c = coverage(&records, &[Some(polytope(&m))]).unwrap();
        assert_eq!(c.steps, 59);
        assert_eq!(c.gain_covered, 39);
        assert_eq!(c.worst_gain_ratio, Some(0.6));
        assert_eq!(c.robots[0].gain_ratio, Some([0.6, 1.0]));
        // A delayed term twice what the polytope allows fails the necessary test everywhere.
        let records = simulate(&m, 1.0, 2.0, 30);
        let c = coverage(&records, &[Some(polytope(&m))]).unwrap();
        assert_eq!(
            (c.gain_covered, c.delayed_covered, c.steps_covered),
            (29, 0, 0)
        );
        // No MPC robot: nothing to assess.
        assert!(coverage(&records, &[None]).is_none());
    }
}
