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
//! A step passing both is counted in `steps_covered`: an upper bound on coverage ("at most").
//! The exact figure is `exact_covered`: steps whose transition some member of the polytope
//! reproduces, `d(u+1) - alpha d(u) = g' gamma v2(u) + s x_e d(u-e)` for some `g'` in the gain
//! range and `s` in the delayed scales' range (to [`EXACT_TOL`] of `|d(u+1)|`).
//!
//! The bounded-disturbance certificate ([`crate::math::rpi`]) asks less: with the reference
//! gain `F*` ([`RpiPremise`]), the residual `w(u) = d(u+1) - (alpha + g(u) gamma F*) d(u)`
//! (the true `g(u)`; a controller whose gain is not `F*` has `g gamma (v2 - F* d)` in it) must
//! lie in the box, and `g(u)` in the gain range. Where it holds at every step from one inside
//! the certified ellipsoid on, `d` stays inside: each step that leaves it while its premise
//! held is counted as an escape (there should be none; a nonzero count is a wrong certificate).
//!
//! The last step of a run has no `d(u+1)` and is not counted.

use nalgebra::{Matrix2, RowVector2, Vector2};
use serde::{Deserialize, Serialize};

use crate::math::rpi::{Disturbance, RpiCertificate};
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
    /// `x_e [min s, max s]`: the delayed term's range (`(0, 0)` without one).
    pub delayed_range: (f64, f64),
    /// `e`.
    pub history: usize,
    /// The bounded-disturbance certificate's premise, if it has a reference gain.
    pub rpi: Option<RpiPremise>,
}

/// What the bounded-disturbance certificate assumes and gives for one robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpiPremise {
    /// The reference gain `F*`.
    pub gain: RowVector2<f64>,
    /// The box of `w`.
    pub disturbance: Disturbance,
    /// The certified ellipsoids; `None` if none is invariant.
    pub certificate: Option<RpiCertificate>,
}

/// Relative tolerance of the exact polytope test.
pub const EXACT_TOL: f64 = 1e-6;

/// The bounded-disturbance certificate's measurement on one robot's loop.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotRpi {
    /// `F*`.
    pub reference_gain: [f64; 2],
    /// The box `(w_pos_max, w_vel_max)`.
    pub disturbance: [f64; 2],
    /// The certified ultimate bound on `(|d1|, |d2|)`; `None` if no ellipsoid is invariant.
    pub bound: Option<[f64; 2]>,
    /// Steps with the premise (gain in range, `w` in the box).
    pub steps_covered: u64,
    /// Largest `|w_pos|` and `|w_vel|` seen.
    #[serde(deserialize_with = "crate::nan_null::pair")]
    pub w_max: [f64; 2],
    /// 95th percentiles of `|w_pos|` and `|w_vel|` (to 0.12%; NaN without steps).
    #[serde(deserialize_with = "crate::nan_null::pair")]
    pub w_q95: [f64; 2],
    /// 99th percentiles of `|w_pos|` and `|w_vel|`.
    #[serde(deserialize_with = "crate::nan_null::pair")]
    pub w_q99: [f64; 2],
    /// The first step with `d` inside the certified ellipsoids.
    pub first_inside: Option<u64>,
    /// Steps with `d` inside.
    pub steps_inside: u64,
    /// Steps inside, with the premise, whose successor is outside (a wrong certificate).
    pub escapes: u64,
    /// Steps inside, without the premise, whose successor is outside.
    pub exits_outside_premise: u64,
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
    /// Steps some member of the polytope reproduces (the exact coverage; `steps_covered` is
    /// at most this much more).
    #[serde(default)]
    pub exact_covered: u64,
    /// The bounded-disturbance certificate; `None` without a reference gain.
    #[serde(default)]
    pub rpi: Option<RobotRpi>,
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
    /// Robot-steps passing both necessary tests: at most this many are inside the polytope.
    pub steps_covered: u64,
    /// Robot-steps inside the polytope, exactly.
    #[serde(default)]
    pub exact_covered: u64,
    /// Robot-steps with the bounded-disturbance certificate's premise.
    #[serde(default)]
    pub rpi_covered: u64,
    /// Robot-steps assessed by the bounded-disturbance certificate.
    #[serde(default)]
    pub rpi_steps: u64,
    /// Escapes from the certified ellipsoids with the premise held (should be 0).
    #[serde(default)]
    pub rpi_escapes: u64,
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
    /// Delayed ratios.
    ratios: LogHistogram,
    /// `|w_pos|`, `|w_vel|` of the bounded-disturbance premise.
    w: [LogHistogram; 2],
}

/// Nonnegative values in logarithmic bins of `10^(1/BINS_PER_DECADE)` (and a count of
/// zeros): quantiles to 0.12% in bounded memory.
#[derive(Debug, Clone, Default)]
struct LogHistogram {
    zeros: u64,
    bins: std::collections::BTreeMap<i64, u64>,
}

impl LogHistogram {
    /// Counts `v` (negative and non-finite values are left out).
    fn push(&mut self, v: f64) {
        if v == 0.0 {
            self.zeros += 1;
        } else if v.is_finite() && v > 0.0 {
            let bin = (v.log10() * BINS_PER_DECADE).floor() as i64;
            *self.bins.entry(bin).or_default() += 1;
        }
    }

    /// The value of rank `floor(q n)` (0-based, at most `n - 1`; `q = 0.5` is the upper
    /// median), as the middle of its bin; `None` if empty.
    fn quantile(&self, q: f64) -> Option<f64> {
        let n = self.zeros + self.bins.values().sum::<u64>();
        if n == 0 {
            return None;
        }
        let k = ((q * n as f64).floor() as u64).min(n - 1);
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
                            rpi: p.rpi.map(|r| RobotRpi {
                                reference_gain: [r.gain[0], r.gain[1]],
                                disturbance: [r.disturbance.pos, r.disturbance.vel],
                                bound: r.certificate.map(|c| [c.bound()[0], c.bound()[1]]),
                                ..Default::default()
                            }),
                            ..Default::default()
                        },
                        ring: std::collections::VecDeque::with_capacity(p.history + 2),
                        first_d: None,
                        seen: 0,
                        worst: None,
                        ratios: LogHistogram::default(),
                        w: Default::default(),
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
            c.delayed_ratio_median = rs.ratios.quantile(0.5);
            if let Some(r) = &mut c.rpi {
                let q = |i: usize, p: f64| rs.w[i].quantile(p).unwrap_or(f64::NAN);
                r.w_q95 = [q(0, 0.95), q(1, 0.95)];
                r.w_q99 = [q(0, 0.99), q(1, 0.99)];
            }
            report.steps += c.steps;
            report.steps_covered += c.steps_covered;
            report.exact_covered += c.exact_covered;
            if let Some(r) = &c.rpi {
                report.rpi_steps += c.steps;
                report.rpi_covered += r.steps_covered;
                report.rpi_escapes += r.escapes;
            }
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
            let exact = reproduced(d_next - p.alpha * d_now, p.gamma * v2, past, p)
                <= EXACT_TOL * d_next.norm();
            let c = &mut self.c;
            c.steps += 1;
            c.gain_covered += gain_ok as u64;
            c.delayed_covered += delayed_ok as u64;
            c.steps_covered += (gain_ok && delayed_ok) as u64;
            c.exact_covered += exact as u64;
            if let (Some(premise), Some(m)) = (&p.rpi, &mut c.rpi) {
                let t = Transition {
                    u: u as u64,
                    d_now,
                    d_next,
                    g,
                    gain_ok,
                };
                let w = m.push(premise, p, &t);
                self.w[0].push(w[0].abs());
                self.w[1].push(w[1].abs());
            }
            if g.is_finite() {
                let [lo, hi] = c.gain_ratio.unwrap_or([g, g]);
                c.gain_ratio = Some([lo.min(g), hi.max(g)]);
                let o = outside(g, p.gain);
                if self.worst.is_none_or(|w| o > w.0) {
                    self.worst = Some((o, g));
                }
            }
            self.ratios.push(r.norm() / past.norm());
        }
        self.first_d.get_or_insert(d_next);
        self.ring.push_back((d_next, next.gain_ratio, next.v2));
        while self.ring.len() > self.p.history + 1 {
            self.ring.pop_front();
        }
        self.seen += 1;
    }
}

/// One step of a robot's loop, as the certificates see it.
struct Transition {
    /// Step `u`.
    u: u64,
    /// `d(u)`.
    d_now: State,
    /// `d(u+1)`.
    d_next: State,
    /// The true input gain ratio at `u`.
    g: f64,
    /// `g` is in the polytope's range.
    gain_ok: bool,
}

impl RobotRpi {
    /// Assesses one step against the premise; returns its residual `w`.
    fn push(&mut self, premise: &RpiPremise, p: &Polytope, t: &Transition) -> Vector2<f64> {
        let Transition {
            u,
            d_now,
            d_next,
            g,
            gain_ok,
        } = *t;
        let closed = p.alpha + p.gamma * g * premise.gain;
        let w = d_next - closed * d_now;
        let holds = gain_ok && premise.disturbance.contains(&w);
        self.steps_covered += holds as u64;
        if w.iter().all(|v| v.is_finite()) {
            self.w_max = [self.w_max[0].max(w[0].abs()), self.w_max[1].max(w[1].abs())];
        }
        if let Some(cert) = &premise.certificate {
            if cert.contains(&d_now) {
                self.first_inside.get_or_insert(u);
                self.steps_inside += 1;
                if !cert.contains(&d_next) {
                    if holds {
                        self.escapes += 1;
                    } else {
                        self.exits_outside_premise += 1;
                    }
                }
            }
        }
        w
    }
}

/// The distance from `r` to the polytope's transitions `{g a + s b}`, `g` in the gain range
/// and `s` in the delayed range (`a = gamma v2`, `b = d(u-e)`): a least-squares problem in two
/// variables over a box, whose optimum is the unconstrained one if it is inside, else on an
/// edge.
fn reproduced(r: State, a: State, b: State, p: &Polytope) -> f64 {
    let (g_range, s_range) = (p.gain, p.delayed_range);
    let dist = |g: f64, s: f64| (r - a * g - b * s).norm();
    // The best `t` in `[lo, hi]` for `|q - t v|`.
    let along = |q: State, v: State, (lo, hi): (f64, f64)| {
        let vv = v.norm_squared();
        if vv > 0.0 {
            (q.dot(&v) / vv).clamp(lo, hi)
        } else {
            lo
        }
    };
    let (aa, bb, ab) = (a.norm_squared(), b.norm_squared(), a.dot(&b));
    let det = aa * bb - ab * ab;
    if det > 1e-12 * aa * bb && det.is_finite() {
        let g = (bb * r.dot(&a) - ab * r.dot(&b)) / det;
        let s = (aa * r.dot(&b) - ab * r.dot(&a)) / det;
        let inside = |v: f64, (lo, hi): (f64, f64)| v >= lo && v <= hi;
        if inside(g, g_range) && inside(s, s_range) {
            return dist(g, s);
        }
    }
    let mut best = f64::INFINITY;
    for g in [g_range.0, g_range.1] {
        best = best.min(dist(g, along(r - a * g, b, s_range)));
    }
    for s in [s_range.0, s_range.1] {
        best = best.min(dist(along(r - b * s, a, g_range), s));
    }
    best
}

/// Signed distance of `g` outside `[lo, hi]` (negative inside).
fn outside(g: f64, (lo, hi): (f64, f64)) -> f64 {
    (lo - g).max(g - hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::mpc::MpcStatus;
    use crate::math::theorem::ErrorModel;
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
            // As if `alpha_e_scales = [0, 1]`.
            delayed_range: (0.0, m.alpha_e[(0, 0)]),
            history: 1,
            rpi: None,
        }
    }

    #[test]
    fn log_histogram_quantiles_by_hand() {
        let mut h = LogHistogram::default();
        assert_eq!(h.quantile(0.5), None);
        for v in 1..=100 {
            h.push(v as f64);
        }
        // Ranks 0..99 hold 1..100: rank floor(0.95 * 100) = 95 is 96, rank 99 (the cap) 100.
        for (q, want) in [(0.95, 96.0), (0.5, 51.0), (1.0, 100.0), (0.0, 1.0)] {
            let got = h.quantile(q).unwrap();
            assert!((got / want - 1.0).abs() < 1.2e-3, "q {q}: {got}");
        }
        // Zeros come first; NaN and negatives are not counted.
        for v in [0.0, 0.0, f64::NAN, -1.0] {
            h.push(v);
        }
        assert_eq!(h.quantile(0.0), Some(0.0));
        assert!((h.quantile(0.5).unwrap() / 50.0 - 1.0).abs() < 1.2e-3);
    }

    #[test]
    fn a_loop_built_inside_the_polytope_is_covered_at_every_step() {
        let m = ErrorModel::nominal(0.05, [0.1, 0.1], 0.4);
        let records = simulate(&m, 1.1, 0.7, 60);
        let c = coverage(&records, &[Some(polytope(&m))]).unwrap();
        assert_eq!((c.steps, c.steps_covered, c.exact_covered), (59, 59, 59));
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
            (
                c.gain_covered,
                c.delayed_covered,
                c.steps_covered,
                c.exact_covered
            ),
            (29, 0, 0, 0)
        );
        // A delayed term of the allowed size but turned by 90 degrees: the necessary test
        // passes at every step, but a member of the polytope reproduces a step only where some
        // other gain g' happens to make up the turn (the exact figure is what "at most" is
        // measured against).
        let turned = ErrorModel {
            alpha_e: Matrix2::new(0.0, -1.0, 1.0, 0.0) * m.alpha_e[(0, 0)],
            ..m
        };
        let records = simulate(&turned, 1.0, 0.7, 30);
        let c = coverage(&records, &[Some(polytope(&m))]).unwrap();
        assert_eq!(c.steps_covered, 29);
        assert!(c.exact_covered < 29 / 2, "{}", c.exact_covered);
        // No MPC robot: nothing to assess.
        assert!(coverage(&records, &[None]).is_none());
    }
}
