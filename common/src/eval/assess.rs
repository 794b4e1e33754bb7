//! What the attacks did and what the defences caught: the `attacks` section of `summary.json`,
//! computed from the trajectory records (the same in every runtime) and the agents' counters.
//!
//! An alarm is a step at which a guard flagged a robot's measurement or one of its neighbour
//! samples ([`crate::trace::flags`]). It counts as a detection when an attack that can explain
//! it is active then or ended less than [`GRACE_S`] before (the loop needs time to settle back):
//! - a measurement alarm on robot `l`: any attack on robot `l`'s sensor or actuator;
//! - a sample alarm on robot `l`: any attack on a robot `l` hears (its sensor, actuator or
//!   messages), since what a neighbour sends is its own measurement.
//!
//! Every other alarm is a false alarm. The time to detect an event is from its start to the
//! first alarm it explains.

use serde::{Deserialize, Serialize};

use crate::eval::metrics::root_mean_square;
use crate::math::graph::Graph;
use crate::security::attack::{Attack, AttackScript};
use crate::security::sample::RejectionCounts;
use crate::trace::flags;
use crate::trace::AgentReport;
use crate::trace::StepRecord;
use crate::RobotId;

/// How long after an attack's window its alarms still count as detections (s).
pub const GRACE_S: f64 = 1.0;

/// One attack window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WindowReport {
    /// Event index in the script (0-based).
    pub event: usize,
    /// Its kind.
    pub kind: String,
    /// Target robot (1-based; the sender for message attacks).
    pub robot: usize,
    /// Window start (s).
    pub from_s: f64,
    /// Window end (s; the run's end if open).
    pub to_s: f64,
    /// RMS of the target's consensus error `[d1, d2]` over the window.
    #[serde(deserialize_with = "crate::nan_null::pair")]
    pub rmse_target: [f64; 2],
    /// RMS over the window and every robot.
    #[serde(deserialize_with = "crate::nan_null::pair")]
    pub rmse_all: [f64; 2],
    /// Largest `|d_l,1|` of any robot over the window.
    #[serde(deserialize_with = "crate::nan_null::one")]
    pub max_abs_d1: f64,
    /// Alarms this event explains.
    pub detections: u64,
    /// From the start to the first alarm it explains (s).
    pub time_to_detect_s: Option<f64>,
}

/// One detector's alarms over the run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DetectorReport {
    /// Robot-steps with an alarm.
    pub alarms: u64,
    /// Alarms an attack explains.
    pub detections: u64,
    /// The others.
    pub false_alarms: u64,
    /// False alarms per robot-step.
    pub false_alarm_rate: f64,
}

/// The `attacks` section of `summary.json`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct AttackReport {
    /// Per event.
    pub windows: Vec<WindowReport>,
    /// Measurement guard.
    pub measurement: DetectorReport,
    /// Neighbour-sample guards.
    pub samples: DetectorReport,
    /// Authentication (steps at which a sample failed its tag or sequence check).
    pub authentication: DetectorReport,
    /// Samples refused, summed over robots, by reason.
    pub rejected: RejectionCounts,
    /// Spoofed or replayed samples accepted (made by an outsider): authentication's misses.
    pub outsider_accepted: u64,
    /// Samples corrupted by a compromised sender and accepted.
    pub insider_accepted: u64,
    /// Steps that used a prediction instead of the measurement, and neighbour terms that used
    /// one instead of a sample.
    pub predicted: GuardCounts,
    /// Re-synchronisations of the measurement guard and of the sample guards.
    pub resyncs: GuardCounts,
    /// Neighbour values removed by W-MSR.
    pub trimmed: u64,
}

/// A count for the measurement guard and one for the sample guards (`{"measurement": n,
/// "samples": m}`; an older summary's `[n, m]` still reads).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GuardCounts {
    /// The measurement guard's.
    pub measurement: u64,
    /// The sample guards', summed over the robot's streams.
    pub samples: u64,
}

/// Assesses a run: `records` step-major, `reports` the agents' end-of-run reports.
pub fn assess(
    records: &[StepRecord],
    reports: &[AgentReport],
    script: &AttackScript,
    graph: &Graph,
    ts_s: f64,
) -> AttackReport {
    let mut stream = AssessStream::new(script, graph, ts_s);
    for r in records {
        stream.push(r);
    }
    stream.finish(reports)
}

/// Sums over one event's window.
#[derive(Debug, Clone, Default)]
struct WindowSums {
    all: [f64; 2],
    n_all: usize,
    target: [f64; 2],
    n_target: usize,
    max_abs_d1: f64,
}

/// [`assess`] row by row in bounded memory (what the coordinator keeps instead of the
/// records); [`assess`] is this over a slice, so both give the same bits.
#[derive(Debug, Clone)]
pub struct AssessStream {
    script: AttackScript,
    graph: Graph,
    ts_s: f64,
    grace: u64,
    measurement: DetectorReport,
    samples: DetectorReport,
    authentication: DetectorReport,
    detections: Vec<u64>,
    first: Vec<Option<u64>>,
    windows: Vec<WindowSums>,
    rows: u64,
    steps: u64,
}

impl AssessStream {
    /// For a run under `script` on `graph` with sample period `ts_s`.
    pub fn new(script: &AttackScript, graph: &Graph, ts_s: f64) -> Self {
        let n = script.events.len();
        Self {
            script: script.clone(),
            graph: graph.clone(),
            ts_s,
            grace: (GRACE_S / ts_s).round() as u64,
            measurement: DetectorReport::default(),
            samples: DetectorReport::default(),
            authentication: DetectorReport::default(),
            detections: vec![0; n],
            first: vec![None; n],
            windows: vec![WindowSums::default(); n],
            rows: 0,
            steps: 0,
        }
    }

    /// Whether event `e` can explain an alarm of this kind on robot `l` at step `u` (an open
    /// window lasts to the end of the run, so every later step is in it).
    fn explains(&self, e: usize, l: RobotId, u: u64, measurement: bool) -> bool {
        let ev = &self.script.events[e];
        if u < ev.window.from || ev.window.to.is_some_and(|t| u >= t + self.grace) {
            return false;
        }
        if measurement {
            matches!(ev.attack, Attack::Plant(_)) && ev.robot == l
        } else {
            self.graph.hears(l, ev.robot) && ev.receiver.is_none_or(|r| r == l)
        }
    }

    /// Takes one row (rows in step-major order).
    pub fn push(&mut self, r: &StepRecord) {
        self.rows += 1;
        self.steps = self.steps.max(r.step + 1);
        for (kind, is_measurement, bits) in [
            (0, true, flags::MEASUREMENT_ALARM),
            (1, false, flags::SAMPLE_ALARM),
            (2, false, flags::SAMPLE_FORGED),
        ] {
            if r.flags & bits == 0 {
                continue;
            }
            let mut explained = false;
            for e in 0..self.script.events.len() {
                if self.explains(e, r.robot, r.step, is_measurement) {
                    explained = true;
                    self.detections[e] += 1;
                    self.first[e] = Some(self.first[e].map_or(r.step, |f| f.min(r.step)));
                }
            }
            let report = match kind {
                0 => &mut self.measurement,
                1 => &mut self.samples,
                _ => &mut self.authentication,
            };
            report.alarms += 1;
            if explained {
                report.detections += 1;
            } else {
                report.false_alarms += 1;
            }
        }
        for (ev, w) in self.script.events.iter().zip(&mut self.windows) {
            if r.step < ev.window.from || ev.window.to.is_some_and(|t| r.step >= t) {
                continue;
            }
            w.n_all += 1;
            w.max_abs_d1 = w.max_abs_d1.max(r.d[0].abs());
            for i in 0..2 {
                w.all[i] += r.d[i] * r.d[i];
            }
            if r.robot == ev.robot {
                w.n_target += 1;
                for i in 0..2 {
                    w.target[i] += r.d[i] * r.d[i];
                }
            }
        }
    }

    /// The report of what was pushed, with the agents' end-of-run `reports`.
    pub fn finish(&self, reports: &[AgentReport]) -> AttackReport {
        let robot_steps = self.rows.max(1) as f64;
        let (mut measurement, mut samples, mut authentication) = (
            self.measurement.clone(),
            self.samples.clone(),
            self.authentication.clone(),
        );
        for d in [&mut measurement, &mut samples, &mut authentication] {
            d.false_alarm_rate = d.false_alarms as f64 / robot_steps;
        }
        let ts_s = self.ts_s;
        let windows = self
            .script
            .events
            .iter()
            .zip(&self.windows)
            .enumerate()
            .map(|(e, (ev, w))| {
                let (from, to) = (ev.window.from, ev.window.to.unwrap_or(self.steps));
                let rms = |sum: f64, n: usize| root_mean_square(sum, n).unwrap_or(0.0);
                WindowReport {
                    event: e,
                    kind: ev.kind(),
                    robot: ev.robot.number(),
                    from_s: from as f64 * ts_s,
                    to_s: to as f64 * ts_s,
                    rmse_target: [rms(w.target[0], w.n_target), rms(w.target[1], w.n_target)],
                    rmse_all: [rms(w.all[0], w.n_all), rms(w.all[1], w.n_all)],
                    max_abs_d1: w.max_abs_d1,
                    detections: self.detections[e],
                    time_to_detect_s: self.first[e].map(|f| (f - from) as f64 * ts_s),
                }
            })
            .collect();
        let sum = |f: &dyn Fn(&AgentReport) -> u64| reports.iter().map(f).sum::<u64>();
        let mut rejected = RejectionCounts::default();
        for a in reports {
            rejected += a.counters.samples_rejected;
        }
        AttackReport {
            windows,
            measurement,
            samples,
            authentication,
            rejected,
            outsider_accepted: sum(&|a| a.counters.outsider_accepted),
            insider_accepted: sum(&|a| a.counters.insider_accepted),
            predicted: GuardCounts {
                measurement: sum(&|a| a.counters.measurements_predicted),
                samples: sum(&|a| a.counters.samples_predicted),
            },
            resyncs: GuardCounts {
                measurement: sum(&|a| a.counters.measurement_resyncs),
                samples: sum(&|a| a.counters.sample_resyncs),
            },
            trimmed: sum(&|a| a.counters.samples_trimmed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::mpc::MpcStatus;
    use crate::security::attack::{AttackEvent, PlantAttack, Window};

    fn row(step: u64, robot: u16, d1: f64, flags: u32) -> StepRecord {
        StepRecord {
            step,
            robot: RobotId(robot),
            t_s: step as f64 * 0.05,
            state: [0.0; 2],
            measured: [0.0; 2],
            v1: 0.0,
            v2: 0.0,
            v: 0.0,
            d: [d1, 0.0],
            h_hat: 0.0,
            k_hat: 0.05,
            gain_ratio: 1.0,
            xi: 0.0,
            mpc: MpcStatus::Solved,
            flags,
            solve: None,
        }
    }

    #[test]
    fn alarms_are_attributed_by_hand() {
        // Robot 2 (index 1) has a sensor bias over steps 10..20; the paper's graph: robot 1
        // hears robot 2, robot 4 hears nobody.
        let script = AttackScript {
            events: vec![AttackEvent {
                robot: RobotId(1),
                receiver: None,
                window: Window {
                    from: 10,
                    to: Some(20),
                },
                attack: Attack::Plant(PlantAttack::SensorBias { bias: [2.0, 0.0] }),
            }],
        };
        let m = flags::MEASUREMENT_INCONSISTENT;
        let s = flags::SAMPLE_INCONSISTENT;
        let mut records = Vec::new();
        for u in 0..100u64 {
            for l in 0..4u16 {
                let f = match (u, l) {
                    (12, 1) => m, // detection, 2 steps after the start
                    (25, 1) => m, // within the 1 s (20 step) grace: detection
                    (13, 0) => s, // robot 1 hears robot 2: detection
                    (14, 3) => s, // robot 4 hears nobody: false alarm
                    (5, 1) => m,  // before the attack: false alarm
                    (50, 1) => m, // after the grace: false alarm
                    _ => 0,
                };
                let d1 = if (10..20).contains(&u) && l == 1 {
                    3.0
                } else {
                    0.0
                };
                records.push(row(u, l, d1, f));
            }
        }
        let a = assess(&records, &[], &script, &Graph::paper(), 0.05);
        assert_eq!(
            (
                a.measurement.alarms,
                a.measurement.detections,
                a.measurement.false_alarms
            ),
            (4, 2, 2)
        );
        assert_eq!((a.samples.detections, a.samples.false_alarms), (1, 1));
        assert_eq!(a.measurement.false_alarm_rate, 2.0 / 400.0);
        let w = &a.windows[0];
        assert_eq!((w.detections, w.time_to_detect_s), (3, Some(0.1)));
        assert_eq!(w.rmse_target, [3.0, 0.0]);
        // Over all 4 robots in the window: sqrt(9 / 4) = 1.5.
        assert_eq!(w.rmse_all, [1.5, 0.0]);
        assert_eq!((w.from_s, w.to_s, w.max_abs_d1), (0.5, 1.0, 3.0));
    }
}
