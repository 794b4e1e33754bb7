//! Run records: `trajectory.csv` (streamed, flushed every step, so a crash loses at most the
//! step in progress), `summary.json` (written atomically: temporary file, then rename) and a
//! copy of the scenario. The in-process runner and the coordinator write the same files.
//!
//! `trajectory.csv` columns, one row per step and robot (docs/data-dictionary.md has them with
//! their units, and a test keeps the two in step):
//!
//! | column | meaning |
//! |---|---|
//! | `step` | sample index `u` |
//! | `t_s` | time `u Ts` (s) |
//! | `robot` | robot number, 1-based |
//! | `x1`, `x2` | true state: position, velocity |
//! | `y1`, `y2` | measured state used by the controller |
//! | `v1`, `v2`, `v` | feed-forward, feedback (before `/ k_hat`), applied command |
//! | `d1`, `d2` | consensus error, eq. (10) |
//! | `h_hat`, `k_hat` | fuzzy (or nominal) model at `y(u)` |
//! | `xi` | velocity prediction error of the last step (eq. 29) |
//! | `mpc` | MPC status: solved, reused, kept_last, fallback, idle, not_mpc |
//! | `flags` | bits ([`crate::trace::flags`]): 1 missing sample, 2 measurement not finite, 4 saturated, 8 fuzzy fallback, 16 learning skipped, 32 measurement missing, 64/128 measurement implausible/inconsistent, 256 measurement predicted, 512 measurement re-synchronised, 1024/2048 sample implausible/inconsistent, 4096 sample predicted, 8192 sample trimmed (W-MSR), 16384 sample re-synchronised, 32768 sample failed authentication |
//! | `gain_ratio` | true input gain over the divisor of `v2`: where the loop ran in Theorem 5.1's `gamma` polytope (ground truth) |

use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::eval::metrics::Metrics;
use crate::io::atomic::write_atomic;
use crate::math::mpc::MpcStatus;
use crate::trace::{AgentReport, Divergence, StepRecord};

/// Header of `trajectory.csv`: the fields of [`CsvRow`], in order.
pub const CSV_HEADER: &str =
    "step,t_s,robot,x1,x2,y1,y2,v1,v2,v,d1,d2,h_hat,k_hat,xi,mpc,flags,gain_ratio";

/// One row of `trajectory.csv`, column by column (the table above): the one type its writer
/// and every reader go through (floats in their shortest round-trip form, so the file is
/// bit-exact; the MPC status by its snake-case name).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct CsvRow {
    pub step: u64,
    pub t_s: f64,
    /// 1-based, as in the paper.
    pub robot: u16,
    pub x1: f64,
    pub x2: f64,
    pub y1: f64,
    pub y2: f64,
    pub v1: f64,
    pub v2: f64,
    pub v: f64,
    pub d1: f64,
    pub d2: f64,
    pub h_hat: f64,
    pub k_hat: f64,
    pub xi: f64,
    pub mpc: MpcStatus,
    pub flags: u32,
    pub gain_ratio: f64,
}

impl From<&StepRecord> for CsvRow {
    fn from(r: &StepRecord) -> Self {
        Self {
            step: r.step,
            t_s: r.t_s,
            robot: r.robot.0.saturating_add(1),
            x1: r.state[0],
            x2: r.state[1],
            y1: r.measured[0],
            y2: r.measured[1],
            v1: r.v1,
            v2: r.v2,
            v: r.v,
            d1: r.d[0],
            d2: r.d[1],
            h_hat: r.h_hat,
            k_hat: r.k_hat,
            xi: r.xi,
            mpc: r.mpc,
            flags: r.flags,
            gain_ratio: r.gain_ratio,
        }
    }
}

impl CsvRow {
    /// Back to a record (the solve's statistics are not in the CSV); `None` for robot 0.
    pub fn record(&self) -> Option<StepRecord> {
        Some(StepRecord {
            step: self.step,
            t_s: self.t_s,
            robot: crate::RobotId(self.robot.checked_sub(1)?),
            state: [self.x1, self.x2],
            measured: [self.y1, self.y2],
            v1: self.v1,
            v2: self.v2,
            v: self.v,
            d: [self.d1, self.d2],
            h_hat: self.h_hat,
            k_hat: self.k_hat,
            xi: self.xi,
            mpc: self.mpc,
            flags: self.flags,
            gain_ratio: self.gain_ratio,
            solve: None,
        })
    }
}

/// One CSV row, as [`TrajectoryWriter`] writes it (without the line break).
pub fn csv_row(r: &StepRecord) -> String {
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(Vec::new());
    w.serialize(CsvRow::from(r))
        .expect("a row always serialises");
    let bytes = w.into_inner().expect("writing to memory");
    String::from_utf8(bytes)
        .expect("a row is ASCII")
        .trim_end()
        .to_string()
}

/// One CSV row back into a record (the inverse of [`csv_row`]); `None` if the line is not a
/// whole, well-formed row.
pub fn parse_row(line: &str) -> Option<StepRecord> {
    csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(line.as_bytes())
        .deserialize::<CsvRow>()
        .next()?
        .ok()?
        .record()
}

/// Every row of a `trajectory.csv` text (header checked); `origin` names it in errors, with
/// the line.
pub fn read_rows(text: &str, origin: &str) -> std::io::Result<Vec<StepRecord>> {
    let bad = |what: String| std::io::Error::new(std::io::ErrorKind::InvalidData, what);
    if text.lines().next().map(str::trim_end) != Some(CSV_HEADER) {
        return Err(bad(format!("{origin}: not a trajectory.csv (header)")));
    }
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let mut rows = Vec::new();
    for (n, row) in reader.deserialize::<CsvRow>().enumerate() {
        let line = n + 2;
        let r = row.map_err(|e| bad(format!("{origin}:{line}: malformed row: {e}")))?;
        rows.push(
            r.record()
                .ok_or_else(|| bad(format!("{origin}:{line}: robot 0")))?,
        );
    }
    Ok(rows)
}

/// The complete steps of a `trajectory.csv` that a crash may have cut: rows up to the last
/// whole line, without the last step if it has fewer rows than the step before (a step cut in
/// the middle). For a summary of a run whose coordinator died.
pub fn read_complete_steps(path: &Path) -> std::io::Result<Vec<StepRecord>> {
    let text = std::fs::read_to_string(path)?;
    let whole = match text.rfind('\n') {
        Some(end) => &text[..=end],
        None => "",
    };
    let mut rows = read_rows(whole, &path.display().to_string())?;
    if let Some(last) = rows.last().map(|r| r.step) {
        let rows_of = |step: u64| rows.iter().filter(|r| r.step == step).count();
        if last > 0 && rows_of(last) < rows_of(last - 1) {
            rows.retain(|r| r.step < last);
        }
    }
    Ok(rows)
}

/// Streams `trajectory.csv`.
#[derive(Debug)]
pub struct TrajectoryWriter {
    out: csv::Writer<BufWriter<File>>,
}

impl TrajectoryWriter {
    /// Creates the file and writes the header.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let mut out = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(BufWriter::new(File::create(path)?));
        out.write_record(CSV_HEADER.split(','))?;
        Ok(Self { out })
    }

    /// Appends the rows of one step and flushes them to the OS.
    pub fn write_step(&mut self, rows: &[StepRecord]) -> std::io::Result<()> {
        for r in rows {
            self.out.serialize(CsvRow::from(r))?;
        }
        self.out.flush()
    }
}

/// What a finished run left, for [`Summary::of_run`].
#[derive(Debug, Clone, Copy)]
pub struct RunOutcome<'a> {
    /// Trajectory rows, step-major.
    pub records: &'a [StepRecord],
    /// The agents' end-of-run reports.
    pub reports: &'a [AgentReport],
    /// The attack script, if any.
    pub script: Option<&'a crate::security::attack::AttackScript>,
}

/// How a run's steps were driven (in `summary.json`: `in_process`, `lockstep`, `realtime`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunMode {
    /// Every robot in the launcher's process, one step after another.
    InProcess,
    /// Over processes, each step when every participant acknowledged the last.
    Lockstep,
    /// Over processes, a step every `Ts` of wall clock.
    Realtime,
}

impl RunMode {
    /// Over processes: real time or lockstep.
    pub fn over_processes(realtime: bool) -> Self {
        if realtime {
            Self::Realtime
        } else {
            Self::Lockstep
        }
    }
}

impl std::fmt::Display for RunMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::InProcess => "in_process",
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
        })
    }
}

/// How a run went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// How its steps were driven.
    pub mode: RunMode,
    /// Stopped by Ctrl-C or SIGTERM.
    pub interrupted: bool,
    /// Robots that died or missed their deadline (1-based numbers).
    pub failed_robots: Vec<usize>,
    /// Steps completed: in lockstep, those every live robot acknowledged; in real time, the
    /// ticks issued (a step of which no acknowledgement arrived by the end has no row, so
    /// `steps` can be smaller when the robots fell behind the clock).
    pub steps_completed: u64,
    /// Real-time mode: acknowledgements that arrived after the next tick (deadline misses).
    pub late_acks: u64,
    /// False for the periodic checkpoints written while the run is going.
    pub finished: bool,
    /// Why the run failed, when it did for a reason of its own rather than a process's (a
    /// robot's state went non-finite: the step and robot are named).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
    /// Set when the launcher rebuilt the summary from `trajectory.csv` because the coordinator
    /// died: what happened (solver timing and the agents' reports are then missing).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recovered: Option<String>,
    /// Over processes: seconds from the coordinator's header until every participant had
    /// joined (part of `wall_s`; the rest is the steps and the end of the run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub join_s: Option<f64>,
}

impl RunInfo {
    /// The run went to its end by itself: its final summary, not interrupted, no robot lost, no
    /// failure, not rebuilt after a crash (what a launcher exits 0 on).
    pub fn succeeded(&self) -> bool {
        self.finished
            && !self.interrupted
            && self.failed_robots.is_empty()
            && self.failure.is_none()
            && self.recovered.is_none()
    }
}

/// RMSE tables, per robot and state (the paper's Table 2 layout).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RmseTables {
    /// RMS of each true state (distance to the consensus point).
    #[serde(deserialize_with = "crate::nan_null::pairs")]
    pub state: Vec<[f64; 2]>,
    /// RMS of each consensus error.
    #[serde(deserialize_with = "crate::nan_null::pairs")]
    pub consensus: Vec<[f64; 2]>,
}

/// End-of-run figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FinalFigures {
    /// `max |a_l - a_m|` per state at the last step.
    #[serde(deserialize_with = "crate::nan_null::pair")]
    pub disagreement: [f64; 2],
    /// Largest disagreement over the tail window.
    #[serde(deserialize_with = "crate::nan_null::pair")]
    pub tail_disagreement: [f64; 2],
    /// Largest `|d_l,i|` per robot over the tail window.
    #[serde(deserialize_with = "crate::nan_null::pairs")]
    pub tail_max_consensus: Vec<[f64; 2]>,
    /// Tail window (s).
    pub tail_s: f64,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Steps recorded.
    pub steps: u64,
    /// Robots.
    pub robots: usize,
    /// RMSE tables.
    pub rmse: RmseTables,
    /// End-of-run figures.
    #[serde(rename = "final")]
    pub final_: FinalFigures,
    /// RMS command per robot.
    #[serde(deserialize_with = "crate::nan_null::many")]
    pub rms_input: Vec<f64>,
    /// Solver statistics.
    pub sdp: crate::eval::metrics::SdpSummary,
    /// How the run went.
    pub run: RunInfo,
    /// Wall time (s).
    pub wall_s: f64,
    /// Rows with a NaN or infinity.
    pub non_finite_rows: u64,
    /// Robots (1-based) with fewer rows than `steps`: they failed or fell behind, and their
    /// figures cover only the rows they sent (a tail without rows is NaN, written null).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub incomplete: Vec<usize>,
    /// Every agent's end-of-run report (missing for agents that died).
    pub agents: Vec<AgentReport>,
    /// What the attacks did and what the defences caught (runs with an attack script).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub attacks: Option<crate::eval::assess::AttackReport>,
    /// What the run computed with: BLAS, LAPACK and math library ([`crate::math::numerics`]).
    #[serde(default)]
    pub numerics: Option<crate::math::numerics::Numerics>,
    /// Whether Theorem 5.1's polytope held the running loop ([`crate::eval::certificate`]); absent
    /// without an LMI MPC.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certificate: Option<crate::eval::certificate::CertificateReport>,
    /// Control messages the coordinator refused (forged or malformed hellos, acknowledgements,
    /// reports); the agents' own are in `agents[].control`. Absent in-process.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control: Option<crate::security::auth::ControlRefusals>,
    /// Where the run came from: the run directory's `provenance.json` (commit and dirty flag,
    /// version, command line, host, start), when it has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::io::provenance::Provenance>,
}

impl Summary {
    /// From metrics and run information.
    pub fn new(scenario: &str, m: &Metrics, run: RunInfo, wall_s: f64) -> Self {
        Self {
            scenario: scenario.to_string(),
            steps: m.steps,
            robots: m.robots,
            rmse: RmseTables {
                state: m.rmse_state.clone(),
                consensus: m.rmse_consensus.clone(),
            },
            final_: FinalFigures {
                disagreement: m.final_disagreement,
                tail_disagreement: m.tail_disagreement,
                tail_max_consensus: m.tail_max_consensus.clone(),
                tail_s: m.tail_s,
            },
            rms_input: m.rms_input.clone(),
            sdp: m.sdp.clone(),
            run,
            wall_s,
            non_finite_rows: m.non_finite_rows,
            incomplete: (0..m.robots)
                .filter(|&l| m.rows.get(l).is_some_and(|&n| n < m.steps))
                .map(|l| l + 1)
                .collect(),
            agents: Vec::new(),
            attacks: None,
            numerics: Some(crate::math::numerics::describe()),
            certificate: None,
            control: None,
            provenance: None,
        }
    }

    /// The summary of a finished run, the same from every runtime: metrics, the attacks'
    /// assessment (with a script), the agents' reports and the certificate's coverage. The
    /// records go through a [`SummaryStream`], as the coordinator's do one step at a time.
    pub fn of_run(
        s: &crate::io::scenario::Scenario,
        run: RunOutcome<'_>,
        info: RunInfo,
        wall_s: f64,
    ) -> Self {
        let mut stream = SummaryStream::new(s, run.script);
        for rows in run.records.chunk_by(|a, b| a.step == b.step) {
            stream.push_step(rows);
        }
        stream.finish(s, run.reports, info, wall_s)
    }

    /// A plain-text table of the summary, for the terminal.
    pub fn table(&self) -> String {
        let mut s = String::new();
        s += &format!(
            "{} steps, {} robots, mode {}{}\n",
            self.steps,
            self.robots,
            self.run.mode,
            if self.run.interrupted {
                ", INTERRUPTED"
            } else {
                ""
            }
        );
        s += "robot | RMSE d1   RMSE d2  | RMSE x1   RMSE x2  | tail max|d1| |d2|\n";
        for l in 0..self.robots {
            let (c, a, t) = (
                self.rmse.consensus[l],
                self.rmse.state[l],
                self.final_.tail_max_consensus[l],
            );
            s += &format!(
                "{:>5} | {:>8.4}  {:>8.4} | {:>8.4}  {:>8.4} | {:>8.4} {:>8.4}\n",
                l + 1,
                c[0],
                c[1],
                a[0],
                a[1],
                t[0],
                t[1]
            );
        }
        let d = self.final_.disagreement;
        s += &format!(
            "final disagreement: position {:.4}, velocity {:.4}\n",
            d[0], d[1]
        );
        let sdp = &self.sdp;
        s += &format!(
            "SDP: {} solves, {} infeasible, {} fallback steps, median {} us\n",
            sdp.solves,
            sdp.infeasible,
            sdp.fallback,
            sdp.median_us.map_or("-".into(), |m| format!("{m:.0}"))
        );
        if !self.run.failed_robots.is_empty() {
            s += &format!("failed robots: {:?}\n", self.run.failed_robots);
        }
        if !self.incomplete.is_empty() {
            s += &format!(
                "incomplete robots (their rows stop early; figures cover what they sent): {:?}\n",
                self.incomplete
            );
        }
        if let Some(why) = &self.run.failure {
            s += &format!("FAILED: {why}\n");
        }
        s += &format!("wall time {:.2} s\n", self.wall_s);
        s
    }
}

/// Everything `summary.json` needs, accumulated one step at a time in bounded memory: the
/// metrics, the attacks' assessment and the certificate's coverage (the coordinator keeps this
/// instead of the records; [`Summary::of_run`] is this over a slice).
#[derive(Debug, Clone)]
pub struct SummaryStream {
    metrics: crate::eval::metrics::MetricsStream,
    attacks: Option<crate::eval::assess::AssessStream>,
    coverage: crate::eval::certificate::CoverageStream,
}

impl SummaryStream {
    /// For a run of `s`, under `script` if any.
    pub fn new(
        s: &crate::io::scenario::Scenario,
        script: Option<&crate::security::attack::AttackScript>,
    ) -> Self {
        let polytopes = s.polytopes();
        Self {
            metrics: crate::eval::metrics::MetricsStream::new(
                s.robots(),
                s.run.ts_s,
                crate::eval::metrics::tail_s(s.run.duration_s),
            ),
            attacks: script
                .zip(s.graph().ok())
                .map(|(a, g)| crate::eval::assess::AssessStream::new(a, &g, s.run.ts_s)),
            coverage: crate::eval::certificate::CoverageStream::new(&polytopes),
        }
    }

    /// Takes the rows of one step.
    pub fn push_step(&mut self, rows: &[StepRecord]) {
        self.metrics.push_step(rows);
        for r in rows {
            if let Some(a) = &mut self.attacks {
                a.push(r);
            }
            self.coverage.push(r);
        }
    }

    /// The metrics so far (for checkpoints).
    pub fn metrics(&self) -> Metrics {
        self.metrics.finish()
    }

    /// The summary of what was pushed, with the agents' `reports`.
    pub fn finish(
        &self,
        s: &crate::io::scenario::Scenario,
        reports: &[AgentReport],
        info: RunInfo,
        wall_s: f64,
    ) -> Summary {
        let mut summary = Summary::new(&s.name, &self.metrics.finish(), info, wall_s);
        summary.attacks = self.attacks.as_ref().map(|a| a.finish(reports));
        summary.agents = reports.to_vec();
        summary.certificate = self.coverage.finish();
        summary
    }
}

/// How often [`RunLog::checkpoint`] writes a partial summary while the run goes.
pub const CHECKPOINT: Duration = Duration::from_secs(2);

/// Records one run as it goes: the rows streamed to `trajectory.csv`, the summary accumulated
/// step by step (memory that does not grow with the run), a partial `summary.json` every
/// [`CHECKPOINT`] and the final one at the end. The coordinator, the in-process launcher and
/// the launcher's recovery of a dead coordinator's run all record through it.
#[derive(Debug)]
pub struct RunLog {
    csv: Option<TrajectoryWriter>,
    summary: SummaryStream,
    /// The run directory (`None`: nothing is written).
    dir: Option<PathBuf>,
    name: String,
    mode: RunMode,
    t0: Instant,
    last_checkpoint: Instant,
    diverged: Option<Divergence>,
}

impl RunLog {
    /// The log of a run of `s` (under `script`, if any) in `mode` that started at `t0`,
    /// writing into `dir` (creating `trajectory.csv`) if given.
    pub fn create(
        dir: Option<&Path>,
        s: &crate::io::scenario::Scenario,
        script: Option<&crate::security::attack::AttackScript>,
        mode: RunMode,
        t0: Instant,
    ) -> std::io::Result<Self> {
        let csv = dir
            .map(|d| TrajectoryWriter::create(&d.join("trajectory.csv")))
            .transpose()?;
        Ok(Self {
            csv,
            dir: dir.map(Path::to_path_buf),
            ..Self::summary_only(Path::new("."), s, script, mode, t0)
        })
    }

    /// A recorder that only accumulates the summary (rows that are already on disk), writing
    /// it into `dir`.
    pub fn summary_only(
        dir: &Path,
        s: &crate::io::scenario::Scenario,
        script: Option<&crate::security::attack::AttackScript>,
        mode: RunMode,
        t0: Instant,
    ) -> Self {
        Self {
            csv: None,
            summary: SummaryStream::new(s, script),
            dir: Some(dir.to_path_buf()),
            name: s.name.clone(),
            mode,
            t0,
            last_checkpoint: Instant::now(),
            diverged: None,
        }
    }

    /// Takes one step's rows, by robot (and notes the first that went non-finite).
    pub fn step(&mut self, rows: &[StepRecord]) -> std::io::Result<()> {
        if let Some(csv) = self.csv.as_mut() {
            csv.write_step(rows)?;
        }
        self.summary.push_step(rows);
        if self.diverged.is_none() {
            self.diverged = Divergence::find(rows);
        }
        Ok(())
    }

    /// What the run is so far, `completed` steps in: change what differs at the end.
    pub fn info(&self, completed: u64) -> RunInfo {
        RunInfo {
            mode: self.mode,
            interrupted: false,
            failed_robots: Vec::new(),
            steps_completed: completed,
            late_acks: 0,
            finished: false,
            failure: None,
            recovered: None,
            join_s: None,
        }
    }

    /// The first divergence of the rows taken so far ([`Divergence`]), if any.
    pub fn diverged(&self) -> Option<Divergence> {
        self.diverged
    }

    /// Writes a partial `summary.json` if the last one is older than [`CHECKPOINT`];
    /// `failed_robots` is asked only then.
    pub fn checkpoint(
        &mut self,
        completed: u64,
        failed_robots: impl FnOnce() -> Vec<usize>,
    ) -> std::io::Result<()> {
        let Some(dir) = &self.dir else { return Ok(()) };
        if self.last_checkpoint.elapsed() < CHECKPOINT {
            return Ok(());
        }
        self.last_checkpoint = Instant::now();
        let info = RunInfo {
            failed_robots: failed_robots(),
            ..self.info(completed)
        };
        let wall_s = self.t0.elapsed().as_secs_f64();
        write_summary(
            dir,
            &Summary::new(&self.name, &self.summary.metrics(), info, wall_s),
        )
    }

    /// The summary of the run, with the agents' `reports` and the control messages refused
    /// (distributed runs); written as the final `summary.json` if the recorder has a directory.
    /// A divergence in the rows is the run's failure, unless `info` names another.
    pub fn finish(
        &self,
        s: &crate::io::scenario::Scenario,
        reports: &[AgentReport],
        mut info: RunInfo,
        control: Option<crate::security::auth::ControlRefusals>,
    ) -> std::io::Result<Summary> {
        if info.failure.is_none() {
            info.failure = self.diverged.map(|d| d.to_string());
        }
        let wall_s = self.t0.elapsed().as_secs_f64();
        let mut summary = self.summary.finish(s, reports, info, wall_s);
        summary.control = control;
        if let Some(dir) = &self.dir {
            summary.provenance = crate::io::provenance::Provenance::read(dir);
            write_summary(dir, &summary)?;
        }
        Ok(summary)
    }
}

/// Writes `summary.json` atomically.
pub fn write_summary(dir: &Path, s: &Summary) -> std::io::Result<()> {
    let json = serde_json::to_vec_pretty(s).map_err(std::io::Error::other)?;
    write_atomic(&dir.join("summary.json"), &json)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::scenario::Scenario;
    use crate::sim::runner::run_in_process;
    use std::ops::ControlFlow;

    fn paper_rows(steps: u64) -> Vec<StepRecord> {
        let s = Scenario::paper_with(&[format!("run.duration_s={}", steps as f64 * 0.05)]).unwrap();
        run_in_process(
            &s.run_params().unwrap(),
            None,
            |_| ControlFlow::Continue(()),
        )
        .unwrap()
        .records
    }

    #[test]
    fn the_header_is_the_row_types_fields() {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.serialize(CsvRow::from(&paper_rows(1)[0])).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        assert_eq!(text.lines().next(), Some(CSV_HEADER));
        assert!(text.lines().nth(1).unwrap().contains(",solved,"), "{text}");
    }

    #[test]
    fn rows_read_back_bit_for_bit() {
        for r in paper_rows(5) {
            let back = parse_row(&csv_row(&r)).unwrap();
            // Everything but the solve statistics, which the CSV does not hold; NaN (xi at
            // step 0) compared by bits.
            assert_eq!(csv_row(&back), csv_row(&r));
            assert_eq!(back.xi.to_bits(), r.xi.to_bits());
            assert!(back.solve.is_none());
        }
        assert!(parse_row("1,0.05,1,0").is_none());
        assert!(parse_row(&csv_row(&paper_rows(1)[0]).replace("solved", "dreamt")).is_none());
    }

    #[test]
    fn a_cut_trajectory_keeps_its_complete_steps() {
        let rows = paper_rows(3);
        let dir = std::env::temp_dir().join(format!("record-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("trajectory.csv");
        let mut text = format!("{CSV_HEADER}\n");
        for r in &rows {
            text.push_str(&csv_row(r));
            text.push('\n');
        }
        // Whole file: every step. Cut inside the last line, and after the first row of step 2.
        std::fs::write(&path, &text).unwrap();
        assert_eq!(read_complete_steps(&path).unwrap().len(), 12);
        std::fs::write(&path, &text[..text.len() - 5]).unwrap();
        assert_eq!(read_complete_steps(&path).unwrap().len(), 8);
        let upto = text.match_indices('\n').nth(9).unwrap().0 + 1;
        std::fs::write(&path, &text[..upto]).unwrap();
        let kept = read_complete_steps(&path).unwrap();
        assert_eq!(kept.len(), 8);
        assert!(kept.iter().all(|r| r.step < 2));
        std::fs::write(&path, "not,a,header\n").unwrap();
        assert!(read_complete_steps(&path).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
