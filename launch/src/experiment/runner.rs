//! Running a case's members: each a child `launch run` with its own starts and seeds, up to
//! `--jobs` at a time, the commands they ran recorded, and a stopped experiment resumed from
//! the members that finished.

use anyhow::{bail, Context, Result};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use common::io::record::Summary;
use common::io::scenario::Scenario;

use crate::supervise::{spawn_logged, Proc};
use crate::RunArgs;

use super::*;

/// Everything an experiment needs: its arguments, where it writes, the stop flag.
pub(super) struct Ctx<'a> {
    pub(super) args: &'a ExperimentArgs,
    pub(super) out: PathBuf,
    pub(super) stop: &'a AtomicBool,
}

/// A run waiting to start or running.
pub(super) struct Job {
    pub(super) case: usize,
    pub(super) member: usize,
    pub(super) dir: PathBuf,
    pub(super) run: RunArgs,
    /// An earlier run of the experiment left this member finished (`--resume`).
    pub(super) finished: bool,
}

/// A member's `launch run` command, one argument per line, written before it starts: what
/// `--resume` compares.
pub(super) const COMMAND_FILE: &str = "command.txt";

impl Job {
    /// Its `launch` command line.
    pub(super) fn args(&self) -> Vec<String> {
        let mut args = vec!["run".to_string()];
        args.extend(self.run.to_args());
        args
    }

    /// Its command as [`COMMAND_FILE`] holds it.
    pub(super) fn command(&self) -> String {
        self.args().join("\n")
    }

    /// Whether [`COMMAND_FILE`] in its directory is its command: the same run, whatever the
    /// order of the arguments.
    pub(super) fn ran_as_recorded(&self) -> bool {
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
    pub(super) fn finished_before(&self, s: &Scenario, script: Option<&Path>) -> Result<bool> {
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
    pub(super) fn clear(&self) -> Result<()> {
        let _ = std::fs::remove_dir_all(&self.dir);
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("creating {}", self.dir.display()))?;
        std::fs::write(self.dir.join(COMMAND_FILE), self.command())
            .with_context(|| format!("writing {}/{COMMAND_FILE}", self.dir.display()))
    }
}

impl Ctx<'_> {
    /// Members per case.
    pub(super) fn n(&self) -> usize {
        self.args.ensemble as usize
    }

    /// The scenario of a case (overrides of the command line, then the case's).
    pub(super) fn scenario(&self, sets: &[String]) -> Result<Scenario> {
        let mut all = self.args.overrides.clone();
        if let Some(d) = self.args.duration_s {
            all.push(format!("run.duration_s={d}"));
        }
        all.extend_from_slice(sets);
        Ok(Scenario::paper_with(&all)?)
    }

    pub(super) fn script(&self, kind: &str) -> PathBuf {
        self.args.attacks_dir.join(format!("{kind}.toml"))
    }

    /// The seed of member `k`'s start offsets, `None` without an ensemble (every case shares it).
    pub(super) fn member_seed(&self, k: usize) -> Option<u64> {
        (self.n() > 1).then(|| {
            self.args
                .ensemble_seed
                .wrapping_mul(1_000_003)
                .wrapping_add(k as u64)
        })
    }

    /// The overrides of member `k` of a case: the case's and the member's own, then (in an
    /// ensemble) the initial states moved in the start box and the moved noise seed.
    pub(super) fn member_sets(&self, case: &Case, k: usize) -> Result<Vec<String>> {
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
    pub(super) fn member_script(&self, case: &Case, k: usize) -> Result<Option<PathBuf>> {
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
    pub(super) fn queue(&self, cases: &[Case]) -> Result<VecDeque<Job>> {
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
    pub(super) fn jobs(&self, cases: &[Case]) -> usize {
        let realtime = cases.iter().any(|c| c.runtime.realtime);
        match (self.args.jobs, realtime) {
            (Some(j), _) => j as usize,
            (None, true) => 1,
            (None, false) => std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }

    /// Runs every member of every case, `--jobs` at a time, with a progress bar; the members
    /// of case `i` are `result[i]`. `Ok(None)` when interrupted.
    pub(super) fn run_cases(&self, cases: &[Case]) -> Result<Option<Vec<Vec<Member>>>> {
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
    pub(super) fn member_of(&self, cases: &[Case], job: &Job) -> Result<Member> {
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
}

/// The script's text with every `seed = N` moved to `N + k`.
pub(super) fn reseeded(text: &str, k: u64) -> String {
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
