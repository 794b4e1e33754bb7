//! Run metrics: the paper's Table 2 layout (per-robot RMSE of state and consensus error), tail
//! errors, disagreement, RMS input and solver statistics, accumulated step by step
//! ([`MetricsStream`]) so a run of any length is summarised in bounded memory; and the small
//! statistics (median, RMS) they use.

use serde::{Deserialize, Serialize};

use crate::math::graph::disagreement;
use crate::math::mpc::MpcStatus;
use crate::trace::{flags, StepRecord};
use crate::State;

/// Median of a sample (mean of the two middle values for even sizes); `None` if empty.
pub fn median(xs: &[f64]) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// Root mean square; `None` if empty.
pub fn rms(xs: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (sum, n) = xs
        .into_iter()
        .fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    root_mean_square(sum, n)
}

/// The root mean square from a running sum of squares over `n` values; `None` if `n == 0`.
pub fn root_mean_square(sum_sq: f64, n: usize) -> Option<f64> {
    (n > 0).then(|| (sum_sq / n as f64).sqrt())
}

/// The longest tail window for convergence metrics: the last 5 s.
pub const TAIL_S: f64 = 5.0;

/// The tail window of a run of `duration_s` seconds: the last 5 s, or the last quarter of a run
/// shorter than 20 s (so that a short run's tail is not its start).
pub fn tail_s(duration_s: f64) -> f64 {
    TAIL_S.min(duration_s / 4.0)
}

/// Solver statistics over all robots.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SdpSummary {
    /// Solves attempted.
    pub solves: u64,
    /// Solves without a usable solution.
    pub infeasible: u64,
    /// Steps that applied the fallback gain.
    pub fallback: u64,
    /// Steps that kept the last good gain after a failure.
    pub kept_last: u64,
    /// Steps that reused the last gain (triggered policy).
    pub reused: u64,
    /// Steps that applied an offline set's gain (offline policy; its `fallback` steps are the
    /// ones outside every set).
    #[serde(default)]
    pub offline: u64,
    /// Steps with `v2` saturated.
    pub saturated: u64,
    /// Median solve time (microseconds).
    pub median_us: Option<f64>,
    /// Mean interior-point iterations per solve.
    pub mean_iterations: Option<f64>,
}

impl SdpSummary {
    /// From the per-step records (the same computation in-process and distributed).
    pub fn from_records(records: &[StepRecord]) -> Self {
        let mut stream = SdpStream::default();
        for r in records {
            stream.push(r);
        }
        stream.finish()
    }
}

/// [`SdpSummary`] accumulated row by row in bounded memory: the solve times are kept as a
/// histogram of whole microseconds (the values the records hold), so the median is exact.
#[derive(Debug, Clone, Default)]
pub struct SdpStream {
    solves: u64,
    infeasible: u64,
    fallback: u64,
    kept_last: u64,
    reused: u64,
    offline: u64,
    saturated: u64,
    iterations: f64,
    us: std::collections::BTreeMap<u32, u64>,
}

impl SdpStream {
    /// Takes one row.
    pub fn push(&mut self, r: &StepRecord) {
        if let Some(solve) = &r.solve {
            self.solves += 1;
            self.infeasible += !solve.ok as u64;
            self.iterations += solve.iterations as f64;
            *self.us.entry(solve.us).or_default() += 1;
        }
        self.fallback += (r.mpc == MpcStatus::Fallback) as u64;
        self.kept_last += (r.mpc == MpcStatus::KeptLast) as u64;
        self.reused += (r.mpc == MpcStatus::Reused) as u64;
        self.offline += (r.mpc == MpcStatus::Offline) as u64;
        self.saturated += (r.flags & flags::SATURATED != 0) as u64;
    }

    /// The `k`-th smallest solve time (0-based).
    fn us_at(&self, k: u64) -> f64 {
        let mut seen = 0;
        for (&us, &n) in &self.us {
            seen += n;
            if seen > k {
                return us as f64;
            }
        }
        f64::NAN
    }

    /// The summary so far.
    pub fn finish(&self) -> SdpSummary {
        let n = self.solves;
        SdpSummary {
            solves: n,
            infeasible: self.infeasible,
            fallback: self.fallback,
            kept_last: self.kept_last,
            reused: self.reused,
            offline: self.offline,
            saturated: self.saturated,
            // As `metrics::median`: the middle value, or the mean of the two middle ones.
            median_us: (n > 0).then(|| {
                if n % 2 == 1 {
                    self.us_at(n / 2)
                } else {
                    0.5 * (self.us_at(n / 2 - 1) + self.us_at(n / 2))
                }
            }),
            mean_iterations: (n > 0).then(|| self.iterations / n as f64),
        }
    }
}

/// Metrics of a run (the paper's Table 2 layout: per robot, per state).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Steps recorded.
    pub steps: u64,
    /// Robots.
    pub robots: usize,
    /// RMS of each robot's true state over the run (distance to the consensus point, the origin).
    pub rmse_state: Vec<[f64; 2]>,
    /// RMS of each robot's consensus error `d_l` over the run.
    pub rmse_consensus: Vec<[f64; 2]>,
    /// Largest `|d_l,i|` over the last `tail_s` seconds (NaN for a robot with no row there:
    /// one that failed before).
    pub tail_max_consensus: Vec<[f64; 2]>,
    /// Rows recorded per robot (fewer than `steps` for a robot that failed or fell behind:
    /// its figures cover only the rows it sent).
    pub rows: Vec<u64>,
    /// Length of that tail window in seconds.
    pub tail_s: f64,
    /// Plain disagreement `max |a_l - a_m|` per state at the last step.
    pub final_disagreement: [f64; 2],
    /// Largest plain disagreement over the tail window.
    pub tail_disagreement: [f64; 2],
    /// RMS of `v` per robot (control effort).
    pub rms_input: Vec<f64>,
    /// Solver statistics.
    pub sdp: SdpSummary,
    /// Rows with any non-finite value.
    pub non_finite_rows: u64,
}

impl Metrics {
    /// Computes the metrics of a trajectory; `records` holds `steps x robots` rows, step-major.
    pub fn compute(records: &[StepRecord], robots: usize, ts_s: f64, tail_s: f64) -> Self {
        let mut stream = MetricsStream::new(robots, ts_s, tail_s);
        for rows in records.chunk_by(|a, b| a.step == b.step) {
            stream.push_step(rows);
        }
        stream.finish()
    }
}

/// One step of the tail window: its step, its disagreement, each robot's `|d|`.
type TailStep = (u64, State, Vec<(usize, [f64; 2])>);

/// [`Metrics`] accumulated step by step in bounded memory (what the coordinator keeps instead
/// of the records): running sums, and the rows of the last `tail_s` seconds for the tail
/// figures. [`Metrics::compute`] is this over a slice, so both give the same bits.
#[derive(Debug, Clone)]
pub struct MetricsStream {
    robots: usize,
    tail_s: f64,
    tail_steps: usize,
    sq_state: Vec<[f64; 2]>,
    sq_d: Vec<[f64; 2]>,
    sq_v: Vec<f64>,
    count: Vec<usize>,
    non_finite_rows: u64,
    /// The steps of the tail window.
    tail: std::collections::VecDeque<TailStep>,
    sdp: SdpStream,
}

impl MetricsStream {
    /// For a run of `robots` robots with sample period `ts_s`; tail window `tail_s`.
    pub fn new(robots: usize, ts_s: f64, tail_s: f64) -> Self {
        Self {
            robots,
            tail_s,
            tail_steps: (tail_s / ts_s).round() as usize,
            sq_state: vec![[0.0; 2]; robots],
            sq_d: vec![[0.0; 2]; robots],
            sq_v: vec![0.0; robots],
            count: vec![0; robots],
            non_finite_rows: 0,
            tail: std::collections::VecDeque::new(),
            sdp: SdpStream::default(),
        }
    }

    /// Takes the rows of one step (a failed robot's may be missing).
    pub fn push_step(&mut self, rows: &[StepRecord]) {
        let Some(first) = rows.first() else { return };
        let states: Vec<State> = rows
            .iter()
            .map(|r| State::new(r.state[0], r.state[1]))
            .collect();
        let mut tail_d = Vec::with_capacity(rows.len());
        for r in rows {
            self.sdp.push(r);
            let finite = r
                .state
                .iter()
                .chain(&r.measured)
                .chain(&r.d)
                .chain([&r.v1, &r.v2, &r.v])
                .all(|v| v.is_finite());
            self.non_finite_rows += !finite as u64;
            let l = r.robot.index();
            if l >= self.robots {
                continue;
            }
            self.count[l] += 1;
            self.sq_v[l] += r.v * r.v;
            for i in 0..2 {
                self.sq_state[l][i] += r.state[i] * r.state[i];
                self.sq_d[l][i] += r.d[i] * r.d[i];
            }
            tail_d.push((l, [r.d[0].abs(), r.d[1].abs()]));
        }
        self.tail
            .push_back((first.step, disagreement(&states), tail_d));
        while self.tail.len() > self.tail_steps {
            self.tail.pop_front();
        }
    }

    /// The metrics of what was pushed so far.
    pub fn finish(&self) -> Metrics {
        let robots = self.robots;
        let steps = self.tail.back().map_or(0, |t| t.0 + 1);
        let tail_from = steps.saturating_sub(self.tail_steps as u64);
        let mut tail_d: Vec<Option<[f64; 2]>> = vec![None; robots];
        let mut tail_dis = [0.0f64; 2];
        let mut final_dis = [0.0f64; 2];
        for (step, dis, ds) in self.tail.iter().filter(|t| t.0 >= tail_from) {
            tail_dis = [tail_dis[0].max(dis[0]), tail_dis[1].max(dis[1])];
            if step + 1 == steps {
                final_dis = [dis[0], dis[1]];
            }
            for (l, d) in ds {
                let most = tail_d[*l].get_or_insert([0.0; 2]);
                for i in 0..2 {
                    most[i] = most[i].max(d[i]);
                }
            }
        }
        let root = |sum: f64, n: usize| root_mean_square(sum, n).unwrap_or(f64::NAN);
        let (sq_state, sq_d, count) = (&self.sq_state, &self.sq_d, &self.count);
        Metrics {
            steps,
            robots,
            rmse_state: (0..robots)
                .map(|l| {
                    [
                        root(sq_state[l][0], count[l]),
                        root(sq_state[l][1], count[l]),
                    ]
                })
                .collect(),
            rmse_consensus: (0..robots)
                .map(|l| [root(sq_d[l][0], count[l]), root(sq_d[l][1], count[l])])
                .collect(),
            tail_max_consensus: tail_d
                .into_iter()
                .map(|d| d.unwrap_or([f64::NAN; 2]))
                .collect(),
            rows: count.iter().map(|&n| n as u64).collect(),
            tail_s: self.tail_s,
            final_disagreement: final_dis,
            tail_disagreement: tail_dis,
            rms_input: (0..robots).map(|l| root(self.sq_v[l], count[l])).collect(),
            sdp: self.sdp.finish(),
            non_finite_rows: self.non_finite_rows,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tail_is_five_seconds_or_the_last_quarter() {
        assert_eq!(tail_s(20.0), 5.0);
        assert_eq!(tail_s(60.0), 5.0);
        assert_eq!(tail_s(5.0), 1.25);
        assert_eq!(tail_s(1.0), 0.25);
        // A 5 s run's tail no longer holds its start: 25 of its 100 steps at Ts = 0.05.
        let m = MetricsStream::new(1, 0.05, tail_s(5.0));
        assert_eq!(m.tail_steps, 25);
    }

    #[test]
    fn median_and_rms_by_hand() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
        // rms(3, 4) = sqrt((9 + 16) / 2) = sqrt(12.5)
        assert_eq!(rms([3.0, 4.0]), Some(12.5f64.sqrt()));
        assert_eq!(rms([]), None);
    }
}
