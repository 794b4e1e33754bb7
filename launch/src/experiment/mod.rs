//! `launch experiment NAME`: the paper's experiments, and the ones its claims call for, on the
//! real system. Each run is a child `launch run` (over processes by default: lockstep, so
//! bit-identical to in-process; or in-process on request), up to `--jobs` at a time; its
//! records stay in `OUT/cases/<label>/` (in an ensemble, only the first member's trajectory and
//! plots: the others keep their scenario and summary). The experiment writes `OUT/<name>.md` (tables, the
//! paper's numbers beside ours where it has some, and every comparison's verdict),
//! `OUT/<name>.csv` and figures, and prints the markdown.
//!
//! **Ensembles** (`--ensemble N`): every case runs `N` times. Member `k` starts from the
//! case's initial states moved by an offset drawn uniformly from the start box
//! `[-p, p] x [-v, v]` on each robot's position and velocity (`--start-box p,v`, default
//! [`START_BOX`]; seeded by `--ensemble-seed` and `k`, the same for every case, so cases are
//! compared on the same starts), with the sensor-noise seed and every random attack's seed
//! moved by `k`; a case may also vary what its claim is about per member (the resilience
//! experiment draws each member's graph and insiders). Each metric is reported as the mean and the half-width of its
//! 95% confidence interval (Student's t, [`common::eval::stats`]). Two cases are compared
//! member by member (`verdicts`): the interval of the per-member difference (t for means, a
//! seeded bootstrap for maxima and counts), Holm's correction within the claim's named family,
//! and one of "A lower", "B lower", "equivalent within M" (two one-sided tests against the
//! family's margin, 5% of B unless the claim fixes one) or "undecided at N runs". Besides
//! `<name>.md` and `<name>.csv`, an experiment with verdicts writes `<name>.verdicts.csv`
//! (every comparison: difference, intervals, p-values, verdict) and `<name>.members.csv` (the
//! per-member values they come from, long format). Without `--ensemble` every case runs once,
//! unperturbed, and no verdict can be given.
//!
//! - `delays`: the paper's Table 2, delays of 1, 5, 10 samples;
//! - `fls`: Table 3, T3 vs T2 vs T1, in the paper scenario and where the unknown is a function
//!   of the state (forcing off) at learning rates 0.1, 0.3, 1, and with sensor noise;
//! - `baselines`: every feed-forward (none, nominal, learned) with every feedback (Theorem 5.1,
//!   the LMI MPC without delayed term, LQR, sliding mode), with and without the forcing;
//! - `attacks`: every example attack with and without the defences;
//! - `lmi`: Theorem 5.1 offline: feasibility and lambda against `e` and `v_max`;
//! - `resolve`: the triggered re-solve and the offline sets against solving every step;
//! - `certificate`: how much of the loop Theorem 5.1's polytope covers, with `v2`'s divisor
//!   learned and kept in the certified range;
//! - `resilience`: W-MSR with F Byzantine insiders in swarms of 16 and 64 robots, on graphs
//!   where it is and is not shown to work;
//! - `network`: real time across two emulated hosts at link delays of 0, 10, 50, 100 ms and
//!   losses of 0, 5, 20%, beside Table 2's sample delays on one host (one run at a time).

mod attacks;
mod baselines;
mod design;
mod network;
mod paper;
mod resilience;
mod verdicts;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use common::eval::stats::Estimate;
use common::io::record::Summary;
use common::io::scenario::Scenario;

use crate::supervise::{spawn_logged, Proc};
use crate::RunArgs;
use verdicts::{Comparison, Decided, Family, Side};

/// The start box: an ensemble member's offset from the case's initial position and velocity
/// of each robot is uniform in `[-position, position] x [-velocity, velocity]` (default 0.5 m
/// and 0.5 m/s: the paper's initial states lie in [-1, 1], so the members start anywhere in
/// [-1.5, 1.5] m and m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartBox {
    /// Half-width on each position (m).
    pub position: f64,
    /// Half-width on each velocity (m/s).
    pub velocity: f64,
}

/// The sensor noise of the experiments' claims about a real sensor: standard deviations of
/// 0.005 m and 0.1 m/s (`plant.sensor_noise`).
const REAL_SENSOR: &str = "plant.sensor_noise=[0.005, 0.1]";

/// Which experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Name {
    /// Table 2: delays of 1, 5, 10 samples.
    Delays,
    /// Table 3: T3, T2, T1 fuzzy systems, and where the unknown is a function of the state.
    Fls,
    /// Every feed-forward with every feedback, with and without the forcing.
    Baselines,
    /// Every attack kind with and without defences.
    Attacks,
    /// Theorem 5.1 feasibility against e and v_max.
    Lmi,
    /// Triggered re-solve against every step.
    Resolve,
    /// Coverage of the loop by Theorem 5.1's polytope.
    Certificate,
    /// W-MSR with F Byzantine insiders at 16 and 64 robots.
    Resilience,
    /// Real time across two emulated hosts: link delays and losses beside Table 2's delays.
    Network,
}

impl Name {
    fn as_str(self) -> &'static str {
        match self {
            Name::Delays => "delays",
            Name::Fls => "fls",
            Name::Baselines => "baselines",
            Name::Attacks => "attacks",
            Name::Lmi => "lmi",
            Name::Resolve => "resolve",
            Name::Certificate => "certificate",
            Name::Resilience => "resilience",
            Name::Network => "network",
        }
    }
}

/// `launch experiment` arguments.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// The experiment.
    #[arg(value_enum)]
    pub name: Name,
    /// Run each case in-process instead of over processes (the same numbers, bit for bit).
    #[arg(long)]
    pub in_process: bool,
    /// Runs per case, each from initial states drawn in the start box with reseeded noise and
    /// attacks; the tables give means with 95% confidence intervals.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub ensemble: u64,
    /// Seed of the ensemble's start offsets.
    #[arg(long, default_value_t = 1)]
    pub ensemble_seed: u64,
    /// Half-widths of the ensemble's start box: position (m), velocity (m/s).
    #[arg(long, value_name = "P,V", default_value = "0.5,0.5", value_parser = start_box)]
    pub start_box: StartBox,
    /// Runs at a time (default: the machine's cores).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub jobs: Option<u64>,
    /// Output directory (default: experiments/<name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Keep the members an earlier, stopped run of this experiment into the same `--out`
    /// finished with the very command, scenario and attack script (run only the others).
    #[arg(long)]
    pub resume: bool,
    /// Shorter runs (seconds), for smoke tests; the attack windows need at least 12 s.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Attack kinds to include (attacks; default: every example script).
    #[arg(long, value_delimiter = ',')]
    pub kinds: Vec<String>,
    /// Where the example attack scripts are.
    #[arg(long, default_value = "attacks")]
    pub attacks_dir: PathBuf,
    /// The MPC's re-solve policy in every case (`mpc.resolve`; a case that sets its own keeps
    /// it, as the `resolve` experiment's do).
    #[arg(long, value_parser = ["every_step", "triggered", "offline"])]
    pub resolve: Option<String>,
    #[command(flatten)]
    pub swarm: crate::SwarmArgs,
    /// Scenario overrides applied to every case.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

/// `--start-box P,V`: two finite half-widths, not negative.
fn start_box(s: &str) -> std::result::Result<StartBox, String> {
    let half = |v: &str| match v.trim().parse::<f64>() {
        Ok(h) if h.is_finite() && h >= 0.0 => Ok(h),
        _ => Err(format!("{v:?} is not a finite half-width >= 0")),
    };
    match s.split(',').collect::<Vec<_>>().as_slice() {
        [p, v] => Ok(StartBox {
            position: half(p)?,
            velocity: half(v)?,
        }),
        _ => Err(format!("{s:?} is not P,V (two half-widths: m, m/s)")),
    }
}

/// One case of an experiment: a label, its overrides and its attack script.
#[derive(Debug, Clone)]
struct Case {
    label: String,
    sets: Vec<String>,
    script: Option<PathBuf>,
    /// How its members run beyond the experiment's common settings.
    runtime: Runtime,
    /// What member `k` varies beyond its start and seeds (empty: nothing).
    per_member: Vec<MemberVariant>,
}

/// How a case's members run beyond the experiment's common settings (`launch run`'s flags).
#[derive(Debug, Clone, Default, PartialEq)]
struct Runtime {
    /// A step every `Ts` of wall clock (such runs keep the machine to themselves).
    realtime: bool,
    /// Over this many emulated hosts.
    hosts: Option<u64>,
    /// The emulated link between the hosts, in netem's words.
    netem: Option<String>,
}

/// One member's own part of a case: overrides after the case's, and its own attack script.
#[derive(Debug, Clone, Default)]
struct MemberVariant {
    sets: Vec<String>,
    script: Option<PathBuf>,
}

impl Case {
    fn new(label: impl Into<String>, sets: &[&str]) -> Self {
        Self {
            label: label.into(),
            sets: sets.iter().map(|s| s.to_string()).collect(),
            script: None,
            runtime: Runtime::default(),
            per_member: Vec::new(),
        }
    }

    /// The overrides of member `k`: the case's, then the member's own.
    fn sets_of(&self, k: usize) -> Vec<String> {
        let mut sets = self.sets.clone();
        if let Some(v) = self.per_member.get(k) {
            sets.extend_from_slice(&v.sets);
        }
        sets
    }
}

/// One row of a run's trajectory, as the experiments read it.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Row {
    step: u64,
    robot: usize,
    x: [f64; 2],
    d: [f64; 2],
    xi: f64,
    /// The step's `trace::flags` bits.
    flags: u32,
}

/// What one run of a case left behind.
#[derive(Debug)]
struct Member {
    dir: PathBuf,
    /// The case's label.
    case: String,
    /// Member index `k`.
    member: usize,
    /// The start-offset seed of member `k` (`None` without an ensemble).
    seed: Option<u64>,
    summary: Summary,
    rows: Vec<Row>,
    ts_s: f64,
}

impl Member {
    /// Mean over robots of the RMSE of `d_i`.
    fn rmse_d(&self, i: usize) -> f64 {
        let c = &self.summary.rmse.consensus;
        c.iter().map(|r| r[i]).sum::<f64>() / c.len().max(1) as f64
    }

    /// Largest `|d1|` of any robot over the tail window.
    fn tail_d1(&self) -> f64 {
        self.summary
            .final_
            .tail_max_consensus
            .iter()
            .map(|r| r[0])
            .fold(0.0, f64::max)
    }

    /// Mean over robots of the RMS command.
    fn rms_v(&self) -> f64 {
        let v = &self.summary.rms_input;
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }

    /// RMS of every robot's velocity prediction error `xi` from `from_s` on.
    fn rms_xi(&self, from_s: f64) -> f64 {
        let from = (from_s / self.ts_s).round() as u64;
        rms(self
            .rows
            .iter()
            .filter(|r| r.step >= from && r.xi.is_finite())
            .map(|r| r.xi))
    }

    /// RMS of every robot's `d1` over steps `[from, to)`.
    fn window_rms(&self, from: u64, to: u64) -> f64 {
        rms(self
            .rows
            .iter()
            .filter(|r| r.step >= from && r.step < to)
            .map(|r| r.d[0]))
    }

    /// First time after which every robot's `|d1|` stays below `tol` to the end.
    fn converged_s(&self, tol: f64) -> Option<f64> {
        convergence_time(&self.rows, self.ts_s, tol)
    }
}

/// RMS of the values (NaN for none).
fn rms(values: impl Iterator<Item = f64>) -> f64 {
    common::eval::metrics::rms(values).unwrap_or(f64::NAN)
}

/// First time after which every robot's `|d1|` stays below `tol` to the end (None: never).
fn convergence_time(rows: &[Row], ts_s: f64, tol: f64) -> Option<f64> {
    let last_bad = rows
        .iter()
        .filter(|r| r.d[0].abs() >= tol)
        .map(|r| r.step)
        .max();
    let end = rows.iter().map(|r| r.step).max()?;
    match last_bad {
        None => Some(0.0),
        Some(u) if u < end => Some((u + 1) as f64 * ts_s),
        Some(_) => None,
    }
}

/// The estimate of `f` over a case's members (NaN-valued members make it `None`).
fn estimate(members: &[Member], f: impl Fn(&Member) -> f64) -> Option<Estimate> {
    Estimate::of(&members.iter().map(f).collect::<Vec<_>>())
}

/// A table cell: `mean ± half-width`, or `-`.
fn cell(e: Option<Estimate>, digits: usize) -> String {
    e.map_or("-".into(), |e| e.show(digits))
}

/// Everything an experiment needs: its arguments, where it writes, the stop flag.
struct Ctx<'a> {
    args: &'a ExperimentArgs,
    out: PathBuf,
    stop: &'a AtomicBool,
}

/// A run waiting to start or running.
struct Job {
    case: usize,
    member: usize,
    dir: PathBuf,
    run: RunArgs,
    /// An earlier run of the experiment left this member finished (`--resume`).
    finished: bool,
}

/// A member's `launch run` command, one argument per line, written before it starts: what
/// `--resume` compares.
const COMMAND_FILE: &str = "command.txt";

/// A slimmed member's trajectory rows as the experiments read them (postcard), in place of its
/// `trajectory.csv` ([`slim`]).
const ROWS_FILE: &str = "rows.postcard";

impl Job {
    /// Its `launch` command line.
    fn args(&self) -> Vec<String> {
        let mut args = vec!["run".to_string()];
        args.extend(self.run.to_args());
        args
    }

    /// Its command as [`COMMAND_FILE`] holds it.
    fn command(&self) -> String {
        self.args().join("\n")
    }

    /// Whether [`COMMAND_FILE`] in its directory is its command: the same run, whatever the
    /// order of the arguments.
    fn ran_as_recorded(&self) -> bool {
        let Ok(text) = std::fs::read_to_string(self.dir.join(COMMAND_FILE)) else {
            return false;
        };
        let argv = std::iter::once("launch").chain(text.lines());
        match <crate::Cli as clap::Parser>::try_parse_from(argv) {
            Ok(crate::Cli {
                command: crate::Command::Run(run),
                ..
            }) => run == self.run,
            _ => false,
        }
    }

    /// Whether an earlier run left this job finished: its directory holds the summary of a
    /// run that succeeded and the same command, and the scenario and attack script it ran are
    /// the ones it would run now (the command names them; their contents may have changed).
    fn finished_before(&self, s: &Scenario, script: Option<&Path>) -> Result<bool> {
        let holds = |file: &str, want: &[u8]| {
            std::fs::read(self.dir.join(file)).is_ok_and(|have| have == want)
        };
        let same_script = match script {
            Some(p) => holds("attack.toml", &std::fs::read(p)?),
            None => !self.dir.join("attack.toml").exists(),
        };
        let succeeded = std::fs::read(self.dir.join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<Summary>(&b).ok())
            .is_some_and(|s| s.run.succeeded());
        Ok(succeeded
            && self.ran_as_recorded()
            && holds("scenario.toml", s.to_toml().as_bytes())
            && same_script)
    }

    /// A fresh directory for the job, holding only its command.
    fn clear(&self) -> Result<()> {
        let _ = std::fs::remove_dir_all(&self.dir);
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("creating {}", self.dir.display()))?;
        std::fs::write(self.dir.join(COMMAND_FILE), self.command())
            .with_context(|| format!("writing {}/{COMMAND_FILE}", self.dir.display()))
    }
}

impl Ctx<'_> {
    /// Members per case.
    fn n(&self) -> usize {
        self.args.ensemble as usize
    }

    /// The scenario of a case (overrides of the command line, then the case's).
    fn scenario(&self, sets: &[String]) -> Result<Scenario> {
        let mut all = self.args.overrides.clone();
        if let Some(d) = self.args.duration_s {
            all.push(format!("run.duration_s={d}"));
        }
        all.extend_from_slice(sets);
        Ok(Scenario::paper_with(&all)?)
    }

    fn script(&self, kind: &str) -> PathBuf {
        self.args.attacks_dir.join(format!("{kind}.toml"))
    }

    /// The seed of member `k`'s start offsets, `None` without an ensemble (every case shares it).
    fn member_seed(&self, k: usize) -> Option<u64> {
        (self.n() > 1).then(|| {
            self.args
                .ensemble_seed
                .wrapping_mul(1_000_003)
                .wrapping_add(k as u64)
        })
    }

    /// The overrides of member `k` of a case: the case's and the member's own, then (in an
    /// ensemble) the initial states moved in the start box and the moved noise seed.
    fn member_sets(&self, case: &Case, k: usize) -> Result<Vec<String>> {
        let mut sets = self.args.overrides.clone();
        if let Some(d) = self.args.duration_s {
            sets.push(format!("run.duration_s={d}"));
        }
        let own = case.sets_of(k);
        sets.extend_from_slice(&own);
        if let Some(seed) = self.member_seed(k) {
            let s = self.scenario(&own)?;
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            let mut offset = |h: f64| h * (2.0 * rng.random::<f64>() - 1.0);
            let StartBox {
                position: p,
                velocity: v,
            } = self.args.start_box;
            let states: Vec<String> = s
                .run
                .initial_states
                .iter()
                .map(|x| format!("[{:?}, {:?}]", x[0] + offset(p), x[1] + offset(v)))
                .collect();
            sets.push(format!("run.initial_states=[{}]", states.join(", ")));
            sets.push(format!(
                "plant.noise_seed={}",
                s.plant.noise_seed.wrapping_add(k as u64)
            ));
        }
        Ok(sets)
    }

    /// The attack script of member `k`: its own or the case's, with its seeds moved by `k` in
    /// an ensemble.
    fn member_script(&self, case: &Case, k: usize) -> Result<Option<PathBuf>> {
        let own = case.per_member.get(k).and_then(|v| v.script.as_ref());
        let Some(path) = own.or(case.script.as_ref()) else {
            return Ok(None);
        };
        if self.n() == 1 {
            return Ok(Some(path.clone()));
        }
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let dir = self.out.join("scripts");
        std::fs::create_dir_all(&dir)?;
        let moved = dir.join(format!("{}-{k}.toml", case.label));
        std::fs::write(&moved, reseeded(&text, k as u64))?;
        Ok(Some(moved))
    }

    /// Every member of every case as a `launch run` job, in a fresh directory each.
    fn queue(&self, cases: &[Case]) -> Result<VecDeque<Job>> {
        let mut pending = VecDeque::new();
        for (i, case) in cases.iter().enumerate() {
            for k in 0..self.n() {
                let label = if self.n() > 1 {
                    format!("{}/{k}", case.label)
                } else {
                    case.label.clone()
                };
                let dir = self.out.join("cases").join(&label);
                utf8(&dir)?;
                let sets = self.member_sets(case, k)?;
                let script = self.member_script(case, k)?;
                if let Some(script) = &script {
                    utf8(script)?;
                }
                let scenario = Scenario::paper_with(&sets)?;
                let Runtime {
                    realtime,
                    hosts,
                    netem,
                } = case.runtime.clone();
                let run = RunArgs {
                    in_process: self.args.in_process,
                    // An ensemble's members are read through their summaries: no recordings.
                    no_record: !self.args.in_process,
                    realtime,
                    hosts,
                    netem,
                    attack: script.clone(),
                    ..RunArgs::paper(dir.clone(), sets)
                };
                let mut job = Job {
                    case: i,
                    member: k,
                    dir,
                    run,
                    finished: false,
                };
                job.finished =
                    self.args.resume && job.finished_before(&scenario, script.as_deref())?;
                if !job.finished {
                    job.clear()?;
                }
                pending.push_back(job);
            }
        }
        Ok(pending)
    }

    /// Runs at a time: `--jobs`, else the machine's cores, except that real-time runs keep
    /// the machine to themselves (runs beside them would make their steps late).
    fn jobs(&self, cases: &[Case]) -> usize {
        let realtime = cases.iter().any(|c| c.runtime.realtime);
        match (self.args.jobs, realtime) {
            (Some(j), _) => j as usize,
            (None, true) => 1,
            (None, false) => std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }

    /// Runs every member of every case, `--jobs` at a time, with a progress bar; the members
    /// of case `i` are `result[i]`. `Ok(None)` when interrupted.
    fn run_cases(&self, cases: &[Case]) -> Result<Option<Vec<Vec<Member>>>> {
        let exe = std::env::current_exe().context("locating the launcher")?;
        let mut pending = self.queue(cases)?;
        let total = pending.len() as u64;
        let jobs = self.jobs(cases);
        let bar = crate::progress(
            total,
            &format!(
                "{} {{pos}}/{{len}} runs ({{eta}}) {{msg}}",
                self.args.name.as_str()
            ),
        );
        let mut done: Vec<Vec<Option<Member>>> = cases
            .iter()
            .map(|_| (0..self.n()).map(|_| None).collect())
            .collect();
        let mut running: Vec<(Job, Proc)> = Vec::new();
        let mut again = VecDeque::new();
        for job in std::mem::take(&mut pending) {
            if !job.finished {
                again.push_back(job);
                continue;
            }
            match self.member_of(cases, &job) {
                Ok(m) => {
                    done[job.case][job.member] = Some(m);
                    bar.inc(1);
                }
                Err(e) => {
                    tracing::warn!("{} runs again: {e:#}", job.dir.display());
                    job.clear()?;
                    again.push_back(job);
                }
            }
        }
        pending = again;
        loop {
            if self.stop.load(Ordering::Relaxed) {
                for (_, p) in &running {
                    p.interrupt();
                }
                for (_, p) in &mut running {
                    p.wait();
                }
                bar.abandon_with_message("interrupted");
                return Ok(None);
            }
            while running.len() < jobs {
                let Some(job) = pending.pop_front() else {
                    break;
                };
                let log = job.dir.join("stderr.txt");
                let p = spawn_logged(&job.dir.display().to_string(), &exe, &job.args(), &log)?;
                running.push((job, p));
            }
            if running.is_empty() {
                break;
            }
            let mut i = 0;
            while i < running.len() {
                let Some(status) = running[i].1.try_status() else {
                    i += 1;
                    continue;
                };
                let (job, _) = running.swap_remove(i);
                if !status.success() {
                    for (_, p) in &running {
                        p.interrupt();
                    }
                    bail!(
                        "{} failed ({status}); its log: {}",
                        job.dir.display(),
                        job.dir.join("stderr.txt").display()
                    );
                }
                done[job.case][job.member] = Some(self.member_of(cases, &job)?);
                bar.inc(1);
                bar.set_message(cases[job.case].label.clone());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        bar.finish_and_clear();
        Ok(Some(
            done.into_iter()
                .map(|c| c.into_iter().map(|m| m.expect("every job ran")).collect())
                .collect(),
        ))
    }

    /// What the finished `job` left behind; a swarm's members after the first are slimmed.
    fn member_of(&self, cases: &[Case], job: &Job) -> Result<Member> {
        let s = self.scenario(&cases[job.case].sets_of(job.member))?;
        let mut m = read_member(&job.dir, s.run.ts_s)?;
        m.case = cases[job.case].label.clone();
        m.member = job.member;
        m.seed = self.member_seed(job.member);
        // A resumed member may have been slimmed already (its rows read from ROWS_FILE).
        let slimmed = !job.dir.join("trajectory.csv").exists();
        if job.member > 0 && s.robots() > KEEP_ALL_UP_TO_ROBOTS && !slimmed {
            slim(&job.dir, &m.rows)?;
        }
        Ok(m)
    }

    /// Writes the report's CSV, verdicts and members, then its markdown (last: an experiment
    /// whose `.md` is there is complete), and prints the markdown.
    fn write(&self, name: &str, report: &Report) -> Result<()> {
        std::fs::write(self.out.join(format!("{name}.csv")), &report.csv)?;
        if !report.verdicts.is_empty() {
            let mut v = String::from(verdicts::VERDICT_HEADER) + "\n";
            for row in &report.verdicts {
                v += row;
                v.push('\n');
            }
            std::fs::write(self.out.join(format!("{name}.verdicts.csv")), v)?;
        }
        if !report.members.is_empty() {
            let mut m = String::from(verdicts::MEMBER_HEADER) + "\n";
            for ((case, metric, member), (seed, value)) in &report.members {
                let seed = seed.map_or(String::new(), |s| s.to_string());
                let _ = writeln!(
                    m,
                    "{},{member},{seed},{},{value:e}",
                    verdicts::quoted(case),
                    verdicts::quoted(metric)
                );
            }
            std::fs::write(self.out.join(format!("{name}.members.csv")), m)?;
        }
        std::fs::write(self.out.join(format!("{name}.md")), &report.md)?;
        print!("{}", report.md);
        println!("tables: {}", self.out.display());
        Ok(())
    }

    /// `OUT/<name>.png`: every robot's `d1` in the first run of each case, overlaid (a figure
    /// that cannot be drawn is a warning, not a failed experiment).
    fn d1_figure<'m>(
        &self,
        name: &str,
        what: &str,
        cases: impl Iterator<Item = (String, &'m Vec<Member>)>,
    ) {
        let runs: Vec<(String, PathBuf)> = cases.map(|(l, m)| (l, m[0].dir.clone())).collect();
        if let Err(e) = crate::plots::compare_runs(
            &self.out.join(format!("{name}.png")),
            &format!("Consensus error d_l1 {what} (first run of each case)"),
            "d1",
            "d_l1 (m)",
            &runs,
        ) {
            tracing::warn!("no {name}.png: {e:#}");
        }
    }

    /// The line that says how the numbers were made.
    fn provenance(&self) -> String {
        if self.n() > 1 {
            format!(
                "{} runs per case (each robot's initial position and velocity moved by U(-{p}, {p}) m and U(-{v}, {v}) m/s, the same in every case; noise and random attacks reseeded; ensemble seed {}): mean ± half-width of the 95% confidence interval.",
                self.n(),
                self.args.ensemble_seed,
                p = self.args.start_box.position,
                v = self.args.start_box.velocity,
            )
        } else {
            "One run per case (no ensemble: no interval, no difference can be called).".into()
        }
    }
}

/// Ensemble members of runs with at most this many robots (the paper's four) keep all their
/// records; of larger swarms only the first member of each case does ([`slim`]).
const KEEP_ALL_UP_TO_ROBOTS: usize = 4;

/// Replaces a swarm member's trajectory by the rows the experiments read ([`ROWS_FILE`], about
/// a ninth of its size) and removes its plots once it has been read (the first member of each
/// case keeps its full records): a 64-robot run writes about 10 MB, and an ensemble of them
/// would fill a disk. Its command, scenario and summary stay.
fn slim(dir: &Path, rows: &[Row]) -> Result<()> {
    let bytes = postcard::to_stdvec(rows).context("encoding the rows")?;
    common::io::atomic::write_atomic(&dir.join(ROWS_FILE), &bytes)?;
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name == "trajectory.csv" || name.ends_with(".png") {
            let _ = std::fs::remove_file(entry.path());
        }
    }
    Ok(())
}

/// Refuses a path that is not UTF-8 (a member's command names it).
fn utf8(p: &Path) -> Result<&str> {
    p.to_str()
        .with_context(|| format!("{} is not UTF-8", p.display()))
}

fn read_member(dir: &Path, ts_s: f64) -> Result<Member> {
    let summary: Summary = serde_json::from_slice(
        &std::fs::read(dir.join("summary.json"))
            .with_context(|| format!("reading {}/summary.json", dir.display()))?,
    )
    .with_context(|| format!("parsing {}/summary.json", dir.display()))?;
    Ok(Member {
        dir: dir.to_path_buf(),
        case: String::new(),
        member: 0,
        seed: None,
        summary,
        rows: match std::fs::read(dir.join(ROWS_FILE)) {
            Ok(bytes) => postcard::from_bytes(&bytes)
                .with_context(|| format!("decoding {}/{ROWS_FILE}", dir.display()))?,
            Err(_) => read_rows(&dir.join("trajectory.csv"))?,
        },
        ts_s,
    })
}

fn read_rows(path: &Path) -> Result<Vec<Row>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let rows = common::io::record::read_rows(&text, &path.display().to_string())?;
    Ok(rows
        .iter()
        .map(|r| Row {
            step: r.step,
            robot: r.robot.index(),
            x: [r.state[0], r.state[1]],
            d: r.d,
            xi: r.xi,
            flags: r.flags,
        })
        .collect())
}

/// The script's text with every `seed = N` moved to `N + k`.
fn reseeded(text: &str, k: u64) -> String {
    text.lines()
        .map(|l| match l.trim().strip_prefix("seed") {
            Some(rest) => match rest
                .trim()
                .strip_prefix('=')
                .and_then(|v| v.trim().parse::<u64>().ok())
            {
                Some(n) => format!("seed = {}", n + k),
                None => l.to_string(),
            },
            None => l.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// An experiment's output: the markdown (prose and tables), the CSV of its tables, the rows of
/// its verdict table and the per-member values behind the verdicts.
#[derive(Debug, Default)]
struct Report {
    md: String,
    csv: String,
    verdicts: Vec<String>,
    /// `(case, metric, member) -> (seed, value)`, sorted.
    members: std::collections::BTreeMap<(String, String, usize), (Option<u64>, f64)>,
}

impl Report {
    /// A report that opens with `intro`.
    fn new(intro: impl Into<String>) -> Self {
        Self {
            md: intro.into(),
            ..Self::default()
        }
    }

    /// Every member's standard figures into the tidy data: per robot (in runs of at most
    /// [`KEEP_ALL_UP_TO_ROBOTS`] robots) or as the mean over robots (larger swarms), the RMSE of
    /// `d1`, `d2`, the RMS of each state and of the command, the tail's largest `|d1|`, `|d2|`;
    /// and the solves that failed.
    fn members_of(&mut self, done: &[Vec<Member>]) {
        for m in done.iter().flatten() {
            let s = &m.summary;
            let robots = s.rmse.consensus.len();
            let mut put = |metric: String, value: f64| {
                self.members
                    .insert((m.case.clone(), metric, m.member), (m.seed, value));
            };
            let at = |v: &[[f64; 2]], l: usize, i: usize| v.get(l).map_or(f64::NAN, |r| r[i]);
            let per_robot: [(&str, &dyn Fn(usize) -> f64); 7] = [
                ("RMSE d1", &|l| at(&s.rmse.consensus, l, 0)),
                ("RMSE d2", &|l| at(&s.rmse.consensus, l, 1)),
                ("RMS a1", &|l| at(&s.rmse.state, l, 0)),
                ("RMS a2", &|l| at(&s.rmse.state, l, 1)),
                ("RMS v", &|l| {
                    s.rms_input.get(l).copied().unwrap_or(f64::NAN)
                }),
                ("tail max abs(d1)", &|l| {
                    at(&s.final_.tail_max_consensus, l, 0)
                }),
                ("tail max abs(d2)", &|l| {
                    at(&s.final_.tail_max_consensus, l, 1)
                }),
            ];
            for (name, f) in per_robot {
                if robots <= KEEP_ALL_UP_TO_ROBOTS {
                    for l in 0..robots {
                        put(format!("{name} (robot {})", l + 1), f(l));
                    }
                } else {
                    let mean = (0..robots).map(f).sum::<f64>() / robots.max(1) as f64;
                    put(format!("{name} (mean over robots)"), mean);
                }
            }
            put("solves failed".into(), s.sdp.infeasible as f64);
        }
    }

    /// A decided family: its table into the markdown, its rows into the verdict data, its
    /// members' values into the tidy data.
    fn family(&mut self, d: &Decided) {
        self.md += &d.markdown();
        self.verdicts.extend(d.csv_rows());
        for (case, v, metric) in d.member_values() {
            self.members
                .insert((case, metric, v.member), (v.seed, v.value));
        }
    }

    /// Prose, into the markdown only.
    fn text(&mut self, text: &str) {
        self.md += text;
    }

    /// A table into the markdown and the CSV (the CSV's tables apart by a blank line).
    fn table(&mut self, header: &[&str], rows: &[Vec<String>]) {
        if !self.csv.is_empty() {
            self.csv.push('\n');
        }
        self.csv += &csv(header, rows);
        self.md_table(header, rows);
    }

    /// A table into the markdown only (the verdicts, which the CSV leaves out).
    fn md_table(&mut self, header: &[&str], rows: &[Vec<String>]) {
        self.md += &table(header, rows);
    }

    /// Case `a` against case `b` on the headline metrics (mean RMSE d1 and d2, tail max
    /// `|d1|`), paired, as one family of three.
    fn headline_verdicts(&mut self, a: &[Member], b: &[Member], a_name: &str, b_name: &str) {
        let mut family = Family::new(
            format!("{a_name} vs {b_name}"),
            common::eval::compare::DEFAULT_MARGIN,
        );
        for (metric, f) in HEADLINE {
            family.push(Comparison::new(
                "",
                metric,
                f.method,
                Side::of(a_name, a, f.f),
                Side::of(b_name, b, f.f),
            ));
        }
        self.family(&family.decide());
    }
}

/// The headline metrics and how each is compared.
const HEADLINE: [(&str, Metric); 3] = [
    ("mean RMSE d1", Metric::mean(|m| m.rmse_d(0))),
    ("mean RMSE d2", Metric::mean(|m| m.rmse_d(1))),
    ("tail max abs(d1)", Metric::extreme(Member::tail_d1)),
];

/// A per-member metric and its kind: a mean (Student's t on the differences) or a maximum or
/// count (the bootstrap).
#[derive(Clone, Copy)]
struct Metric {
    f: fn(&Member) -> f64,
    method: common::eval::compare::Method,
}

impl Metric {
    const fn mean(f: fn(&Member) -> f64) -> Self {
        Self {
            f,
            method: common::eval::compare::Method::T,
        }
    }

    const fn extreme(f: fn(&Member) -> f64) -> Self {
        Self {
            f,
            method: common::eval::compare::Method::Bootstrap,
        }
    }
}

/// A markdown table from a header and rows of cells.
fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut md = format!(
        "| {} |\n|{}\n",
        header.join(" | "),
        "---|".repeat(header.len())
    );
    for r in rows {
        let _ = writeln!(md, "| {} |", r.join(" | "));
    }
    md
}

/// The same rows as CSV (cells with `±` split into mean and half-width columns by the reader).
fn csv(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut out = header.join(",") + "\n";
    for r in rows {
        out += &r.join(",").replace(" ± ", " +- ");
        out.push('\n');
    }
    out
}

/// Runs an experiment.
pub fn run(mut args: ExperimentArgs, stop: &AtomicBool) -> Result<ExitCode> {
    if let Some(mode) = &args.resolve {
        args.overrides.insert(0, format!("mpc.resolve={mode}"));
    }
    // A generated scenario first: the command line's own overrides win over it.
    let mut generated = args.swarm.overrides();
    generated.append(&mut args.overrides);
    args.overrides = generated;
    let name = args.name.as_str();
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("experiments").join(name));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let ctx = Ctx {
        args: &args,
        out,
        stop,
    };
    let finished = match args.name {
        Name::Delays => paper::delays(&ctx)?,
        Name::Fls => paper::fls(&ctx)?,
        Name::Baselines => baselines::baselines(&ctx)?,
        Name::Attacks => attacks::attacks(&ctx)?,
        Name::Lmi => design::lmi(&ctx).map(|()| true)?,
        Name::Resolve => design::resolve(&ctx)?,
        Name::Certificate => design::certificate(&ctx)?,
        Name::Resilience => resilience::resilience(&ctx)?,
        Name::Network => network::network(&ctx)?,
    };
    Ok(if finished {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(common::io::exit::INTERRUPTED)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reseeding_moves_every_seed_and_nothing_else() {
        let t = "[[event]]\nkind = \"sensor_noise\"\nseed = 11\nstd = [0.2, 1.0]\n  seed=3";
        assert_eq!(
            reseeded(t, 2),
            "[[event]]\nkind = \"sensor_noise\"\nseed = 13\nstd = [0.2, 1.0]\nseed = 5"
        );
    }

    fn row(step: u64, d1: f64) -> Row {
        Row {
            step,
            robot: 0,
            x: [0.0, 0.0],
            d: [d1, 0.0],
            xi: 0.0,
            flags: 0,
        }
    }

    /// `launch experiment delays ARGS...` parsed as the CLI does.
    fn args_of(extra: &[&str]) -> std::result::Result<ExperimentArgs, clap::Error> {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            args: ExperimentArgs,
        }
        let argv = ["experiment", "delays"].iter().chain(extra);
        Cli::try_parse_from(argv).map(|c| c.args)
    }

    /// The initial states member `k` of `case` runs from.
    fn starts(ctx: &Ctx<'_>, case: &Case, k: usize) -> Vec<[f64; 2]> {
        let sets = ctx.member_sets(case, k).unwrap();
        ctx.scenario(&sets).unwrap().run.initial_states
    }

    #[test]
    fn members_start_in_the_box_the_same_in_every_case() {
        let stop = AtomicBool::new(false);
        let paper = Scenario::paper_with(&[]).unwrap().run.initial_states;
        let a = Case::new("a", &[]);
        let b = Case::new("b", &["delay.samples=5"]);
        let args = args_of(&["--ensemble", "40", "--start-box", "0.5,0.25"]).unwrap();
        let ctx = Ctx {
            args: &args,
            out: PathBuf::new(),
            stop: &stop,
        };
        let mut widest = [0.0f64; 2];
        for k in 0..40 {
            let s = starts(&ctx, &a, k);
            assert_eq!(s, starts(&ctx, &b, k), "member {k}");
            for (x, x0) in s.iter().zip(&paper) {
                for (i, half) in [0.5, 0.25].into_iter().enumerate() {
                    let off = (x[i] - x0[i]).abs();
                    assert!(off <= half, "member {k}: offset {off} outside {half}");
                    widest[i] = widest[i].max(off);
                }
            }
        }
        // 160 uniform draws reach near the box's edges.
        assert!(widest[0] > 0.45 && widest[1] > 0.22, "{widest:?}");
        assert_ne!(starts(&ctx, &a, 0), starts(&ctx, &a, 1));
        // A box of zero keeps the case's states; a negative one is bad input.
        let args = args_of(&["--ensemble", "2", "--start-box", "0,0"]).unwrap();
        let ctx = Ctx {
            args: &args,
            out: PathBuf::new(),
            stop: &stop,
        };
        assert_eq!(starts(&ctx, &a, 1), paper);
        assert!(args_of(&["--start-box", "-1,0"]).is_err());
        assert!(args_of(&["--start-box", "0.5"]).is_err());
        assert!(args_of(&["--start-box", "nan,0"]).is_err());
    }

    #[test]
    fn convergence_time_by_hand() {
        let rows = [
            row(0, 1.0),
            row(1, 0.05),
            row(2, 0.2),
            row(3, 0.01),
            row(4, 0.0),
        ];
        // The last step at or above 0.1 is 2: converged from step 3, 1.5 s.
        assert_eq!(convergence_time(&rows, 0.5, 0.1), Some(1.5));
        assert_eq!(convergence_time(&rows, 0.5, 2.0), Some(0.0));
        assert_eq!(convergence_time(&rows, 0.5, 0.001), Some(2.0));
        // Still at or above the tolerance at the last step: never converged.
        assert_eq!(convergence_time(&rows, 0.5, 0.0), None);
    }

    #[test]
    fn markdown_and_csv_tables() {
        let rows = vec![vec!["a".to_string(), "1.00 ± 0.10".into()]];
        assert_eq!(
            table(&["case", "x"], &rows),
            "| case | x |\n|---|---|\n| a | 1.00 ± 0.10 |\n"
        );
        assert_eq!(csv(&["case", "x"], &rows), "case,x\na,1.00 +- 0.10\n");
    }
}
