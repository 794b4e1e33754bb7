//! `launch bench`: the control path's speed, from one sitting. Medians with p90 and p99:
//! one Theorem 5.1 solve with each solver (clarabel, dense); one controller step per re-solve
//! policy (`every_step` with each solver, `triggered`, `offline`), on the inputs the paper run's controllers saw; the paper scenario end to end as a
//! user runs it (a child `launch run`, from start to exit, plots included) per policy, in-process
//! and over processes; and a ring swarm per policy, with its cost per robot-step against four
//! robots on the same ring; and swarms on the wall clock, with their late acknowledgements.
//! Timings are wall clock on a shared machine: read ratios measured in
//! the same sitting, not single numbers.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::hint::black_box;
use std::ops::ControlFlow;
use std::path::Path;
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use common::io::scenario::Scenario;
use common::math::control::Controller;
use common::math::ipm::Workspace;
use common::math::theorem::{solve_theorem, solve_theorem_in, Invariance};
use common::sim::runner::run_in_process;
use common::{RobotId, State};
use std::sync::atomic::AtomicBool;

use crate::distributed::{release_hosts, ChildRun};
use crate::rundir::{hosts_of, RunKeys};
use crate::{emulated_hosts, supervise};
use common::io::atomic::write_replacing;
use common::io::exit::BadInput;

/// The re-solve policies measured, with the solver after a `/` where it is not clarabel.
const MODES: [&str; 4] = ["every_step", "every_step/dense", "triggered", "offline"];

/// The scenario overrides of a [`MODES`] entry.
fn mode_overrides(mode: &str) -> Vec<String> {
    let (resolve, solver) = mode.split_once('/').unwrap_or((mode, "clarabel"));
    vec![
        format!("mpc.resolve={resolve}"),
        format!("mpc.solver={solver}"),
    ]
}

/// [`mode_overrides`] as `--set` arguments.
fn mode_args(mode: &str) -> Vec<String> {
    mode_overrides(mode)
        .into_iter()
        .flat_map(|o| ["--set".to_string(), o])
        .collect()
}

/// `launch bench` arguments.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// End-to-end runs per policy and runtime (the median is reported).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=100))]
    runs: u64,
    /// Robots of the swarm rows (ring topology, 5 s simulated).
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u64).range(4..=512))]
    swarm: u64,
    /// Leave out the every-step rows of the end-to-end runs and the swarm (the slow ones).
    #[arg(long)]
    quick: bool,
}

/// Median, p90, p99 (nearest rank) of some durations.
struct Spread {
    p50: Duration,
    p90: Duration,
    p99: Duration,
    n: usize,
}

impl Spread {
    fn of(mut v: Vec<Duration>) -> Self {
        v.sort();
        let at = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Self {
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
            n: v.len(),
        }
    }

    fn print(&self, what: &str) {
        println!(
            "{what:<58} median {:>9}  p90 {:>9}  p99 {:>9}  (n = {})",
            show(self.p50),
            show(self.p90),
            show(self.p99),
            self.n
        );
    }
}

/// A duration in the unit that suits it.
fn show(d: Duration) -> String {
    let us = d.as_secs_f64() * 1e6;
    match us {
        u if u < 10.0 => format!("{u:.2} us"),
        u if u < 10_000.0 => format!("{u:.0} us"),
        u if u < 10_000_000.0 => format!("{:.1} ms", u / 1e3),
        u => format!("{:.2} s", u / 1e6),
    }
}

/// Runs the benchmark and prints its figures.
pub fn run(a: BenchArgs) -> Result<ExitCode> {
    let cache = std::env::temp_dir().join(format!("sc-bench-cache-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&cache);
    println!("secure-consensus control benchmark (one sitting; wall clock)\n");
    one_solve();
    controller_steps();
    let modes: Vec<&str> = MODES
        .iter()
        .copied()
        .filter(|m| !(a.quick && m.starts_with("every_step")))
        .collect();
    let result = end_to_end(&a, &modes, &cache)
        .and_then(|()| swarm(&a, &modes, &cache))
        .and_then(|()| realtime(&a, &cache));
    let _ = std::fs::remove_dir_all(&cache);
    result?;
    Ok(ExitCode::SUCCESS)
}

/// One Theorem 5.1 solve for robot 4 of the paper, at the bench history of `cargo bench`,
/// with each solver.
fn one_solve() {
    for solver in ["clarabel", "dense"] {
        let Ok(s) = Scenario::paper_with(&[format!("mpc.solver={solver}")]) else {
            continue;
        };
        let vs = s.vertices(RobotId(3));
        let p = s.theorem_params();
        let e = s.mpc_history();
        let hist: Vec<State> = (0..=e)
            .map(|k| State::new(0.05 - 0.002 * k as f64, -0.02 + 0.001 * k as f64))
            .collect();
        let mut iterations = 0;
        let times = (0..100)
            .map(|_| {
                let t = Instant::now();
                let o = solve_theorem(&vs, &p, Invariance::History(&hist));
                let dt = t.elapsed();
                if let Ok(Some(o)) = o {
                    iterations = o.iterations;
                }
                dt
            })
            .collect();
        Spread::of(times).print(&format!(
            "one MPC solve, {solver}, paper robot 4, e = {e} ({iterations} it)"
        ));
    }
}

/// One controller step per policy, on the measured states and consensus errors of the paper
/// run (every robot, every step), through fresh controllers.
fn controller_steps() {
    let s = Scenario::paper();
    let Ok(params) = s.run_params() else {
        return;
    };
    let Ok(out) = run_in_process(&params, None, |_| ControlFlow::Continue(())) else {
        return;
    };
    paper_solves(&out.records);
    for mode in MODES {
        let Ok(sc) = Scenario::paper_with(&mode_overrides(mode)) else {
            continue;
        };
        let mut times = Vec::with_capacity(out.records.len());
        for l in 0..sc.robots() as u16 {
            // The offline sets are built (or loaded) here, before the clock starts.
            let Ok(mut c) = Controller::new(sc.controller_params(RobotId(l))) else {
                continue;
            };
            let mut hist: Vec<State> = Vec::new();
            for r in out.records.iter().filter(|r| r.robot.0 == l) {
                hist.insert(0, State::new(r.d[0], r.d[1]));
                hist.truncate(sc.mpc_history() + 1);
                let y = State::new(r.measured[0], r.measured[1]);
                let t = Instant::now();
                black_box(c.step(&y, &hist));
                times.push(t.elapsed());
            }
        }
        Spread::of(times).print(&format!("controller step, {mode}"));
    }
}

/// Every Theorem 5.1 problem of the paper run (each robot's history at each step, as its
/// every-step controller poses it), solved by each solver: the issue's "paper scenario's
/// problems". The dense solver runs each problem twice, interleaved: in a fresh work space and
/// in one kept for the robot (as the controller does).
fn paper_solves(records: &[common::trace::StepRecord]) {
    for solver in ["clarabel", "dense"] {
        let Ok(s) = Scenario::paper_with(&[format!("mpc.solver={solver}")]) else {
            continue;
        };
        let p = s.theorem_params();
        let dense = solver == "dense";
        let (mut fresh, mut kept, mut iterations) = (Vec::new(), Vec::new(), 0u64);
        for l in 0..s.robots() as u16 {
            let vs = s.vertices(RobotId(l));
            let mut ws = Workspace::default();
            let mut hist: Vec<State> = Vec::new();
            for r in records.iter().filter(|r| r.robot.0 == l) {
                hist.insert(0, State::new(r.d[0], r.d[1]));
                hist.truncate(s.mpc_history() + 1);
                let t = Instant::now();
                let o = solve_theorem(&vs, &p, Invariance::History(&hist));
                fresh.push(t.elapsed());
                if let Ok(Some(o)) = o {
                    iterations += u64::from(o.iterations);
                }
                if dense {
                    let t = Instant::now();
                    let o = solve_theorem_in(&mut ws, &vs, &p, Invariance::History(&hist), None);
                    kept.push(t.elapsed());
                    black_box(o.ok());
                }
            }
        }
        let mean = iterations as f64 / fresh.len().max(1) as f64;
        Spread::of(fresh).print(&format!(
            "MPC solve, {solver}, the paper run's problems ({mean:.1} it)"
        ));
        if dense {
            Spread::of(kept).print("the same, dense, in a work space kept per robot");
        }
    }
}

/// Wall time of one child `launch run` from spawn to exit, and its summary.
fn timed_run(args: &[String], out: &Path, cache: &Path) -> Result<(Duration, serde_json::Value)> {
    let exe = std::env::current_exe().context("locating the launcher")?;
    let _ = std::fs::remove_dir_all(out);
    let t = Instant::now();
    let o = Command::new(&exe)
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(out)
        .env(common::io::offline_cache::CACHE_ENV, cache)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .context("running launch run")?;
    let wall = t.elapsed();
    if !o.status.success() {
        bail!(
            "launch run {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let summary = serde_json::from_slice(&std::fs::read(out.join("summary.json"))?)?;
    Ok((wall, summary))
}

/// The paper scenario end to end per policy, in-process and over processes; the offline
/// policy also with an empty cache (its sets computed in the run).
fn end_to_end(a: &BenchArgs, modes: &[&str], cache: &Path) -> Result<()> {
    println!();
    let out = cache.with_extension("run");
    for mode in modes {
        for in_process in [true, false] {
            let mut args = mode_args(mode);
            if in_process {
                args.push("--in-process".into());
            }
            let runtime = if in_process {
                "in-process"
            } else {
                "over processes"
            };
            if *mode == "offline" {
                let cold = cache.join(format!("cold-{runtime}"));
                let (t, _) = timed_run(&args, &out, &cold)?;
                println!(
                    "paper scenario end to end, offline (sets computed), {runtime:<14} {:>9}",
                    show(t)
                );
            }
            let times = (0..a.runs)
                .map(|_| timed_run(&args, &out, cache).map(|(t, _)| t))
                .collect::<Result<Vec<_>>>()?;
            Spread::of(times).print(&format!("paper scenario end to end, {mode}, {runtime}"));
        }
    }
    let _ = std::fs::remove_dir_all(&out);
    Ok(())
}

/// The overrides of a ring of `n` robots for 5 s: initial states spread over [-1, 1] x
/// [-0.5, 0.5], the paper's four `x_e` in turn.
fn ring(n: u64) -> Vec<String> {
    let states: Vec<String> = (0..n)
        .map(|k| {
            let k = k as f64;
            format!("[{:?}, {:?}]", (1.7 * k).sin(), 0.5 * (1.3 * k).cos())
        })
        .collect();
    let x_e: Vec<&str> = (0..n)
        .map(|k| ["0.2", "0.25", "0.4", "0.6"][k as usize % 4])
        .collect();
    [
        format!("run.initial_states=[{}]", states.join(", ")),
        format!("mpc.x_e=[{}]", x_e.join(", ")),
        "graph.topology=ring".into(),
        "run.duration_s=5".into(),
    ]
    .into_iter()
    .flat_map(|s| ["--set".to_string(), s])
    .collect()
}

/// A ring of `--swarm` robots against a ring of four, per policy: wall time and the cost per
/// robot-step of the steps alone (the summary's `wall_s` less its `join_s` over processes).
fn swarm(a: &BenchArgs, modes: &[&str], cache: &Path) -> Result<()> {
    println!();
    let out = cache.with_extension("swarm");
    for mode in modes {
        for in_process in [true, false] {
            let mut per_robot_step = Vec::new();
            for n in [4, a.swarm] {
                let mut args = ring(n);
                args.extend(mode_args(mode));
                if in_process {
                    args.push("--in-process".into());
                }
                // Once to fill the cache, once measured.
                if *mode == "offline" {
                    timed_run(&args, &out, cache)?;
                }
                let (wall, summary) = timed_run(&args, &out, cache)?;
                let steps = summary["steps"].as_f64().unwrap_or(f64::NAN);
                let run_s = summary["wall_s"].as_f64().unwrap_or(f64::NAN)
                    - summary["run"]["join_s"].as_f64().unwrap_or(0.0);
                let cost = Duration::from_secs_f64((run_s / (steps * n as f64)).max(0.0));
                per_robot_step.push(cost);
                println!(
                    "ring of {n:>3}, 5 s, {mode:<16} {:<14} wall {:>9}  join {:>9}  per robot-step {:>9}",
                    if in_process { "in-process" } else { "over processes" },
                    show(wall),
                    show(Duration::from_secs_f64(summary["run"]["join_s"].as_f64().unwrap_or(0.0))),
                    show(cost)
                );
            }
            println!(
                "  per robot-step, {} robots / 4 robots: {:.2}x",
                a.swarm,
                per_robot_step[1].as_secs_f64() / per_robot_step[0].as_secs_f64()
            );
        }
    }
    let _ = std::fs::remove_dir_all(&out);
    Ok(())
}

/// Swarms on the wall clock (`--realtime`, Ts = 0.05 s, 5 s, offline policy): late
/// acknowledgements (an agent's step reported after the next tick) and steps recorded, for 16
/// robots and `--swarm`.
fn realtime(a: &BenchArgs, cache: &Path) -> Result<()> {
    println!();
    let out = cache.with_extension("realtime");
    for n in [16, a.swarm] {
        let mut args = ring(n);
        args.extend(["--set".into(), "mpc.resolve=offline".into()]);
        // Fill the cache in-process first: the timed run should not build sets.
        let mut fill = args.clone();
        fill.push("--in-process".into());
        timed_run(&fill, &out, cache)?;
        args.push("--realtime".into());
        let (_, summary) = timed_run(&args, &out, cache)?;
        let late = summary["run"]["late_acks"].as_u64().unwrap_or(u64::MAX);
        let completed = summary["run"]["steps_completed"].as_u64().unwrap_or(0);
        let recorded = summary["steps"].as_u64().unwrap_or(0);
        println!(
            "ring of {n:>3} in real time, Ts = 0.05 s, offline: {late} late acks of {}, {recorded} of {completed} steps recorded, join {}",
            completed * n,
            show(Duration::from_secs_f64(summary["run"]["join_s"].as_f64().unwrap_or(0.0)))
        );
    }
    let _ = std::fs::remove_dir_all(&out);
    Ok(())
}

/// `launch bench-rounds`: the lockstep runtime's rounds per second with echo agents.
#[derive(Debug, clap::Args)]
pub(crate) struct BenchRoundsArgs {
    /// Rounds to run.
    #[arg(long, default_value_t = 20_000)]
    pub rounds: u64,
    /// Robots (agents).
    #[arg(long, default_value_t = 4)]
    pub robots: usize,
    /// Their topology (the edges each agent opens; echo agents send nothing on them).
    #[arg(long, default_value = "complete")]
    pub topology: common::io::swarm::TopologySpec,
    /// Write the records as a run does (trajectory.csv, summary), to measure the
    /// coordinator's memory over a long run (a soak); the files go to a temporary directory,
    /// removed after.
    #[arg(long)]
    pub soak: bool,
    /// Record every message with the message recorder (`messages.mcap`, in the same
    /// temporary directory), a lockstep participant like the agents.
    #[arg(long)]
    pub record: bool,
    /// iceoryx2 prefix of the run's services (default: unique), so that `launch top --prefix`
    /// can watch it.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Split the agents over this many emulated hosts joined by zenoh bridges (as `launch
    /// run --hosts`).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=64))]
    pub hosts: Option<u64>,
    /// The emulated link between hosts (as `launch run --netem`).
    #[arg(long, value_name = "SPEC", requires = "hosts")]
    pub netem: Option<String>,
}

pub(crate) fn bench_rounds(a: BenchRoundsArgs) -> Result<ExitCode> {
    let swarm = common::io::swarm::SwarmSpec {
        robots: a.robots,
        topology: a.topology,
        seed: 1,
    };
    let mut s = Scenario::paper_with(&swarm.overrides())?;
    // Echo agents exchange no samples: nothing to authenticate.
    s.security.authenticate = false;
    if let Some(h) = a.hosts {
        s.hosts = hosts_of(a.robots, h)?;
    }
    let prefix = a.prefix.clone().unwrap_or_else(wire::unique_prefix);
    wire::valid_prefix(&prefix).map_err(|e| BadInput(format!("--prefix: {e}")))?;
    let dir = std::env::temp_dir().join(format!("sc-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let scenario = dir.join("scenario.toml");
    write_replacing(&scenario, s.to_toml().as_bytes())?;
    let bin = supervise::bin_dir()?;
    // The control plane is signed in the benchmark too: its rounds/s include that cost.
    let key = common::security::auth::RunKey::random().context("generating the run key")?;
    let keys = RunKeys::write(&dir, &key, false)?;
    let key_file = keys.run_key();
    let run = ChildRun {
        prefix: &prefix,
        dir: &dir,
        scenario: scenario.clone(),
        key_file: key_file.to_path_buf(),
        attack: None,
        record: a.record,
        echo: true,
        remote: None,
    };
    let c = coordinator::Args {
        steps: Some(a.rounds),
        no_record: !a.soak,
        ..run.coordinator()
    };
    let placement = emulated_hosts::Placement::of(&s);
    let stop = AtomicBool::new(false);
    let mut procs = run.spawn(&placement, &s, &bin, &c, a.netem.as_deref(), &stop)?;
    let outcome = supervise::supervise(
        &mut procs,
        &stop,
        Duration::from_secs(5),
        Some(Duration::from_secs(5)),
    );
    release_hosts(s.hosts.hosts(), &prefix);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(if outcome.coordinator.is_some_and(|s| s.success()) {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
