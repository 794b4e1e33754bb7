//! The launcher: the user's entry point to runs and checks.

pub mod bench;
pub mod experiment;
pub mod hosts;
pub mod plots;
pub mod remote;
pub mod replay;
pub mod supervise;
pub mod top;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use std::io::IsTerminal;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::io::exit::BadInput;
use common::io::record::{write_replacing, Recorder, RunInfo, Summary};
use common::io::scenario::{FailurePolicy, Scenario};
use common::math::mpc::check_feasibility;
use common::security::attack::AttackScript;
use common::sim::runner::run_in_process;
use common::RobotId;

/// Secure consensus of delayed multi-robot networks: runs and checks.
#[derive(Debug, Parser)]
#[command(version, about, after_help = common::io::exit::HELP)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scenario and write its records (default: the bundled paper scenario).
    Run(RunArgs),
    /// Offline feasibility check of Theorem 5.1 for every robot (Remark 5.3).
    CheckLmi(CheckArgs),
    /// Can the W-MSR resilient filter work on the scenario's graph? (r-robustness check)
    CheckGraph {
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Byzantine robots to tolerate (W-MSR's F).
        #[arg(long, default_value_t = 1)]
        trim: usize,
    },
    /// Run one of the paper's experiments and write its table (see `experiment`).
    Experiment(experiment::ExperimentArgs),
    /// Measure lockstep rounds per second: coordinator and agents with no control work.
    BenchRounds(BenchArgs),
    /// Measure the control path: one solve, one controller step and whole runs per re-solve
    /// policy, and a swarm against four robots.
    Bench(bench::BenchArgs),
    /// Print a scenario as TOML (the bundled one, a file, or a generated one with `--robots`),
    /// with the overrides applied: `launch scenario --robots 64 --topology robust:2 > s.toml`.
    Scenario(ScenarioArgs),
    /// Replay a recorded run's robots open loop: their recorded inputs through their
    /// controller sides, with `--set` overrides (a defence on or off); writes what they would
    /// have decided and says where it departs from the recording.
    Replay(replay::ReplayArgs),
    /// A live view of a running run (read-only): per robot its step, consensus error, MPC,
    /// alarms and refused samples; for the run, progress, rounds/s and attacks active.
    Top(top::TopArgs),
    /// On a host other than the coordinator's: wait for this host's part of a run over
    /// several machines (`launch run --hosts-file` on the coordinator's), run it, exit with
    /// its outcome.
    Host(remote::HostArgs),
    /// Draw (again) the plots of a run directory.
    Plot {
        /// Run directory holding trajectory.csv.
        dir: PathBuf,
    },
}

#[derive(Debug, Args)]
struct BenchArgs {
    /// Rounds to run.
    #[arg(long, default_value_t = 20_000)]
    rounds: u64,
    /// Robots (agents).
    #[arg(long, default_value_t = 4)]
    robots: usize,
    /// Their topology (the edges each agent opens; echo agents send nothing on them).
    #[arg(long, default_value = "complete")]
    topology: common::io::swarm::TopologySpec,
    /// Write the records as a run does (trajectory.csv, summary), to measure the
    /// coordinator's memory over a long run (a soak); the files go to a temporary directory,
    /// removed after.
    #[arg(long)]
    soak: bool,
    /// Record every message with the message recorder (`messages.mcap`, in the same
    /// temporary directory), a lockstep participant like the agents.
    #[arg(long)]
    record: bool,
    /// iceoryx2 prefix of the run's services (default: unique), so that `launch top --prefix`
    /// can watch it.
    #[arg(long)]
    prefix: Option<String>,
    /// Split the agents over this many emulated hosts joined by zenoh bridges (as `launch
    /// run --hosts`).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=64))]
    hosts: Option<u64>,
    /// The emulated link between hosts (as `launch run --netem`).
    #[arg(long, value_name = "SPEC", requires = "hosts")]
    netem: Option<String>,
}

/// Where the scenario comes from.
#[derive(Debug, Args)]
struct ScenarioArgs {
    /// Scenario TOML file; without it, the bundled paper scenario.
    scenario: Option<PathBuf>,
    #[command(flatten)]
    swarm: SwarmArgs,
    /// Override a scenario field, e.g. `--set fuzzy.kind=t1 --set delay.samples=5`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
}

/// A generated scenario: the paper's parameters with N robots (`common::io::swarm`).
#[derive(Debug, Args)]
pub struct SwarmArgs {
    /// Generate a scenario of this many robots (the paper's parameters; initial states and
    /// x_e drawn from --seed).
    #[arg(long, value_parser = clap::value_parser!(u64).range(2..=1000))]
    pub robots: Option<u64>,
    /// Topology of the generated scenario: ring, complete, circulant:K, random:P, robust:R, or custom (the
    /// scenario file's graph.adjacency, which must then be N x N).
    #[arg(long, requires = "robots", default_value = "ring")]
    pub topology: common::io::swarm::TopologySpec,
    /// Seed of the generated scenario's initial states, x_e and random topology.
    #[arg(long, requires = "robots", default_value_t = 1)]
    pub seed: u64,
}

impl SwarmArgs {
    /// The generated scenario's overrides (none without `--robots`).
    pub fn overrides(&self) -> Vec<String> {
        self.robots.map_or_else(Vec::new, |robots| {
            common::io::swarm::SwarmSpec {
                robots: robots as usize,
                topology: self.topology,
                seed: self.seed,
            }
            .overrides()
        })
    }
}

impl ScenarioArgs {
    fn load(&self) -> Result<Scenario> {
        let mut overrides = self.swarm.overrides();
        overrides.extend_from_slice(&self.overrides);
        Ok(match &self.scenario {
            Some(p) => Scenario::load(p, &overrides)?,
            None => Scenario::paper_with(&overrides)?,
        })
    }
}

#[derive(Debug, Args)]
struct RunArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Run directory (default: runs/<scenario>-<unix time>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run the whole scenario in this process (the deterministic oracle).
    #[arg(long, conflicts_with = "realtime")]
    in_process: bool,
    /// Tick every Ts of wall clock instead of lockstep.
    #[arg(long)]
    realtime: bool,
    /// Attack script (TOML `[[event]]`s): over processes the attacker process runs it as a
    /// registered participant; in-process the runner applies it.
    #[arg(long, value_name = "SCRIPT")]
    attack: Option<PathBuf>,
    /// iceoryx2 prefix for the run's services (default: unique per run).
    #[arg(long, hide = true)]
    prefix: Option<String>,
    /// Record every message that crosses the wire into `messages.mcap` in the run directory
    /// (a recorder process joins the run; over processes only). On by default for attacked
    /// runs over processes.
    #[arg(long, conflicts_with = "in_process")]
    record: bool,
    /// Do not record, not even an attacked run.
    #[arg(long, conflicts_with = "record")]
    no_record: bool,
    /// Split the robots over this many hosts (contiguous groups, host 0 also runs the
    /// coordinator), emulated on this machine in network namespaces joined by zenoh bridges;
    /// the scenario's `[hosts]` groups otherwise.
    #[arg(long, conflicts_with = "in_process", value_parser = clap::value_parser!(u64).range(1..=64))]
    hosts: Option<u64>,
    /// The emulated link between hosts, in netem's words: `delay 20ms 5ms loss 2%` (applied
    /// by the bridges: see `common::sim::link`).
    #[arg(long, value_name = "SPEC")]
    netem: Option<String>,
    /// Run over real machines: which robots run where, and the hosts' secret
    /// (`common::io::hosts`); each host other than this one runs `launch host`.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["in_process", "hosts", "netem"])]
    hosts_file: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct CheckArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Largest delay searched for the delay margin.
    #[arg(long, default_value_t = 200)]
    e_max: usize,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Run(a) => run_scenario(a),
        Command::CheckLmi(a) => check_lmi(a),
        Command::BenchRounds(a) => bench_rounds(a),
        Command::Bench(a) => bench::run(a),
        Command::Replay(a) => replay::run(a),
        Command::Top(a) => top::run(a),
        Command::Host(a) => remote::host(a),
        Command::Scenario(a) => {
            print!("{}", a.load()?.to_toml());
            Ok(ExitCode::SUCCESS)
        }
        Command::Experiment(a) => {
            let stop = wire::stop_on_signals()?;
            experiment::run(a, &stop)
        }
        Command::CheckGraph { scenario, trim } => check_graph(&scenario.load()?, trim),
        Command::Plot { dir } => {
            remove_stale_keys(&dir)?;
            let files = plots::plot_run(&dir)?;
            println!("wrote {} in {}", files.join(", "), dir.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn check_graph(s: &Scenario, trim: usize) -> Result<ExitCode> {
    let g = s.graph()?;
    for l in 0..g.robots() {
        let hears: Vec<String> = g
            .in_neighbours(RobotId::from_index(l))
            .iter()
            .map(|m| m.number().to_string())
            .collect();
        println!("robot {} hears [{}]", l + 1, hears.join(", "));
    }
    let answer = g.resilience(trim);
    println!("{}", answer.explain(&g, trim));
    Ok(if answer.is_robust() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// The run directory: `out`, or a new `runs/<name>-<unix time>[-k]` that no other run has taken
/// (each candidate is claimed with an atomic `create_dir`, so runs started in the same second,
/// even concurrently, get different directories). An `out` that is not a directory, or cannot
/// be made one, is bad input; keys a killed launcher left in it are removed.
fn run_dir(out: Option<PathBuf>, name: &str) -> Result<PathBuf> {
    if let Some(dir) = out {
        if dir.exists() && !dir.is_dir() {
            anyhow::bail!(BadInput(format!(
                "--out {}: exists and is not a directory",
                dir.display()
            )));
        }
        std::fs::create_dir_all(&dir).map_err(|e| {
            BadInput(format!(
                "--out {}: cannot be created ({e}); give a directory you can write",
                dir.display()
            ))
        })?;
        remove_stale_keys(&dir)?;
        return Ok(dir);
    }
    let root = PathBuf::from("runs");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let base = format!("{}-{secs}", if name.is_empty() { "run" } else { name });
    for k in 0..10_000 {
        let dir = root.join(if k == 0 {
            base.clone()
        } else {
            format!("{base}-{k}")
        });
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("creating {}", dir.display())),
        }
    }
    anyhow::bail!("no free run directory {}/{base}-k", root.display())
}

/// Removes the keys a launcher that died (SIGKILL) left in the run directory `dir`, saying so;
/// every command that touches a run directory calls it.
pub(crate) fn remove_stale_keys(dir: &Path) -> Result<()> {
    if let Some(pid) = common::io::keys::remove_stale(dir)? {
        tracing::warn!(
            "removed the keys left in {} by a launcher (pid {pid}) that died",
            dir.display()
        );
    }
    Ok(())
}

/// A run's keys, in a key directory of its own (`common::io::keys::KeyDir`, `keys/` in the run
/// directory, mode 0700): the run key (`run.key`) for the coordinator, the agents and the
/// recorder, the attacker's derived key (`attacker.key`) and the bridges' (`bridges.key`).
/// All go when it drops, on every way out of a run, except that a recorded run keeps
/// `run.key` beside its recording (a replay checks the recorded tags with it; a per-run
/// random key, worthless once the run is over).
struct RunKeys {
    dir: common::io::keys::KeyDir,
    run: PathBuf,
    keep_run_key: bool,
}

impl RunKeys {
    /// Writes `key` and the keys derived from it into a new key directory of `run_dir`.
    fn write(
        run_dir: &Path,
        key: &common::security::auth::RunKey,
        keep_run_key: bool,
    ) -> Result<Self> {
        use common::security::auth::Signer;
        let (dir, stale) = common::io::keys::KeyDir::create(run_dir)?;
        if let Some(pid) = stale {
            tracing::warn!(
                "removed the keys left in {} by a launcher (pid {pid}) that died",
                run_dir.display()
            );
        }
        let run = dir.write("run.key", key.bytes())?;
        dir.write("attacker.key", key.control_key(Signer::Attacker).bytes())?;
        dir.write("bridges.key", key.control_key(Signer::Bridges).bytes())?;
        Ok(Self {
            dir,
            run,
            keep_run_key,
        })
    }

    /// The run key's file, for the children's `--key-file`.
    fn run_key(&self) -> &Path {
        &self.run
    }
}

impl Drop for RunKeys {
    fn drop(&mut self) {
        if self.keep_run_key {
            if let Some(run_dir) = self.dir.path().parent() {
                if let Err(e) = self.dir.keep("run.key", &run_dir.join("run.key")) {
                    tracing::warn!("the recording's run.key could not be kept: {e}");
                }
            }
        }
    }
}

/// `--hosts N`: the robots in contiguous groups over `hosts` hosts, at most one host per robot.
fn hosts_of(robots: usize, hosts: u64) -> Result<common::io::scenario::HostsSection> {
    if hosts as usize > robots {
        anyhow::bail!(BadInput(format!(
            "--hosts {hosts}: more hosts than the scenario's {robots} robots"
        )));
    }
    Ok(common::io::scenario::HostsSection::even(
        robots,
        hosts as usize,
    ))
}

/// The bridges' key file beside the run key `run_key` (`bridges.key`).
fn bridges_key_of(run_key: &Path) -> PathBuf {
    run_key.with_file_name("bridges.key")
}

fn progress_bar(steps: u64) -> indicatif::ProgressBar {
    progress(steps, "{pos}/{len} steps ({eta})")
}

/// A progress bar on standard error (hidden when it is not a terminal) with `what` after the bar.
pub(crate) fn progress(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    let template = format!("{{spinner}} [{{elapsed_precise}}] {{bar:40}} {what}");
    if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
        bar.set_style(style);
    }
    bar
}

fn run_scenario(a: RunArgs) -> Result<ExitCode> {
    let mut s = a.scenario.load()?;
    if let Some(h) = a.hosts {
        s.hosts = hosts_of(s.robots(), h)?;
    }
    let remote = match &a.hosts_file {
        Some(path) => {
            let r = remote::Remote::load(path, s.robots())?;
            s.hosts.groups = r.file.groups();
            Some(r)
        }
        None => None,
    };
    if let Some(spec) = &a.netem {
        common::sim::link::LinkSpec::parse(spec)
            .map_err(|e| common::io::exit::BadInput(e.to_string()))?;
        if s.hosts.is_single() {
            anyhow::bail!(common::io::exit::BadInput(
                "--netem shapes the links between hosts: give --hosts (or [hosts] groups)".into()
            ));
        }
    }
    if s.security.resilient && !s.security.require_robust {
        let (g, f) = (s.graph()?, s.security.trim);
        let answer = g.resilience(f);
        if !answer.is_robust() {
            tracing::warn!("security.require_robust = false: {}", answer.explain(&g, f));
        }
    }
    let dir = run_dir(a.out, &s.name)?;
    let stop = wire::stop_on_signals()?;
    execute(
        &Plan {
            s: &s,
            dir: &dir,
            attack: a.attack.as_deref(),
            in_process: a.in_process,
            realtime: a.realtime,
            prefix: a.prefix,
            // Attacked runs are the ones whose messages matter (forgeries, replays, commands).
            record: a.record || (a.attack.is_some() && !a.in_process && !a.no_record),
            verbose: true,
            netem: a.netem,
            remote: remote.as_ref(),
        },
        &stop,
    )
}

/// One run to carry out into a directory.
pub(crate) struct Plan<'a> {
    pub s: &'a Scenario,
    pub dir: &'a Path,
    pub attack: Option<&'a Path>,
    pub in_process: bool,
    pub realtime: bool,
    pub prefix: Option<String>,
    /// Record the messages (over processes).
    pub record: bool,
    /// Print the summary table and where the records are.
    pub verbose: bool,
    /// The emulated link between hosts (runs over several hosts).
    pub netem: Option<String>,
    /// The real machines of a run over several (`--hosts-file`).
    pub remote: Option<&'a remote::Remote>,
}

/// Carries out a run: records, summary and plots in `p.dir`.
pub(crate) fn execute(p: &Plan<'_>, stop: &AtomicBool) -> Result<ExitCode> {
    let (s, dir) = (p.s, p.dir);
    write_replacing(&dir.join("scenario.toml"), s.to_toml().as_bytes())?;
    let script = match p.attack {
        Some(path) => {
            let script = AttackScript::load(path, &s.graph()?, s.run.ts_s, s.steps())?;
            std::fs::copy(path, dir.join("attack.toml"))
                .with_context(|| format!("copying {}", path.display()))?;
            Some(script)
        }
        None => None,
    };
    if !p.in_process {
        let prefix = p.prefix.clone().unwrap_or_else(wire::unique_prefix);
        wire::valid_prefix(&prefix).map_err(|e| BadInput(format!("--prefix: {e}")))?;
        let longest = wire::host_prefix(&prefix, s.hosts.hosts() - 1);
        if longest.len() > wire::MAX_PREFIX {
            anyhow::bail!(common::io::exit::BadInput(format!(
                "--prefix {prefix}: too long ({} characters with the host's part; at most {})",
                longest.len(),
                wire::MAX_PREFIX
            )));
        }
        let attack = script.is_some().then(|| dir.join("attack.toml"));
        return run_distributed(p, &prefix, attack.as_deref(), stop);
    }
    let rows = s.steps().saturating_mul(s.robots() as u64);
    if rows > common::limits::MAX_IN_PROCESS_ROWS {
        anyhow::bail!(BadInput(format!(
            "--in-process keeps every row in memory: {rows} rows (steps x robots) is more than \
             {}; run it over processes, which streams them",
            common::limits::MAX_IN_PROCESS_ROWS
        )));
    }
    let t0 = Instant::now();
    let mut recorder = Recorder::create(Some(dir), s, script.as_ref(), "in_process", t0)
        .context("creating trajectory.csv")?;
    let bar = if p.verbose {
        progress_bar(s.steps())
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut io_error = None;
    let out = run_in_process(&s.run_params()?, script.as_ref(), |p| {
        let recorded = recorder
            .step(p.rows)
            .and_then(|()| recorder.checkpoint(p.done, Vec::new));
        if let Err(e) = recorded {
            io_error = Some(e);
            return ControlFlow::Break(());
        }
        bar.set_position(p.done);
        if stop.load(Ordering::Relaxed) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })?;
    bar.finish_and_clear();
    if let Some(e) = io_error {
        return Err(e).context("writing the records");
    }
    let info = RunInfo {
        interrupted: out.interrupted,
        finished: true,
        ..recorder.info(out.metrics.steps)
    };
    let summary = recorder.finish(s, &out.reports, info, None)?;
    draw_plots(dir);
    if p.verbose {
        print!("{}", summary.table());
        println!("records: {}", dir.display());
    }
    if let Some(why) = &summary.run.failure {
        tracing::error!("the run failed: {why}");
    }
    Ok(if out.interrupted {
        ExitCode::from(common::io::exit::INTERRUPTED)
    } else if summary.run.failure.is_some() {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

/// Spawns the coordinator, one agent per robot and, with a script, the attacker; supervises
/// them, cleans up, reports.
fn run_distributed(
    p: &Plan<'_>,
    prefix: &str,
    attack: Option<&Path>,
    stop: &AtomicBool,
) -> Result<ExitCode> {
    let (s, dir, realtime, verbose) = (p.s, p.dir, p.realtime, p.verbose);
    let t0 = Instant::now();
    // What killed launchers left behind in shared memory goes first.
    let stale = wire::remove_stale_runs();
    if stale > 0 && verbose {
        tracing::info!("removed {stale} shared-memory files of runs whose launcher died");
    }
    let bin = supervise::bin_dir()?;
    // So that `attacker --run DIR` can join this run.
    write_replacing(&dir.join("prefix"), prefix.as_bytes())?;
    let key = match p.remote {
        Some(r) => r.run_key(),
        None => common::security::auth::RunKey::random().context("generating the run key")?,
    };
    let keys = RunKeys::write(dir, &key, p.record)?;
    let key_file = keys.run_key();
    let run = ChildRun {
        prefix,
        dir,
        scenario: dir.join("scenario.toml").display().to_string(),
        key_file: key_file.display().to_string(),
        attack,
        record: p.record,
        echo: false,
        remote: p.remote,
    };
    let progress = verbose && std::io::stderr().is_terminal();
    // Several hosts: their network first (namespaces, or the loopback), removed on return.
    let placement = match p.remote {
        // Real machines: this one is host 0, the others start their own processes.
        Some(_) => hosts::Placement { network: None },
        None => hosts::Placement::of(s),
    };
    let coordinator = run.coordinator_args(realtime, progress);
    let mut procs = run.spawn(&placement, s, &bin, coordinator, p.netem.as_deref(), stop)?;
    supervise::write_pids(&dir.join("processes.txt"), &procs)?;
    let failure_grace = match s.runtime.on_failure {
        FailurePolicy::Stop => Some(s.step_deadline() + Duration::from_secs(5)),
        FailurePolicy::Continue => None,
    };
    let outcome = supervise::supervise(&mut procs, stop, Duration::from_secs(5), failure_grace);
    // Every child has exited: release the run's iceoryx2 resources of every host (on real
    // machines only host 0's are here; the others' hosts release theirs, and their next
    // `launch host` removes what a killed one left).
    release_hosts(s.hosts.hosts(), prefix);
    drop(placement);
    let coordinator_ok = outcome.coordinator.is_some_and(|s| s.success());
    if !outcome.interrupted {
        report_failures(&procs, &outcome);
    }
    let summary = final_summary(s, dir, &outcome, realtime, attack, t0);
    if !s.hosts.is_single() && summary.is_some() {
        if let Err(e) = hosts::add_network_summary(dir, s.hosts.hosts(), p.netem.as_deref()) {
            tracing::warn!("no network section in summary.json: {e:#}");
        }
    }
    if let (Some(summary), true) = (&summary, verbose) {
        print!("{}", summary.table());
    }
    draw_plots(dir);
    if verbose {
        println!("records: {}", dir.display());
    }
    Ok(if outcome.interrupted {
        ExitCode::from(common::io::exit::INTERRUPTED)
    } else if coordinator_ok && outcome.failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Removes what the run under `prefix` left in shared memory, on each of its hosts.
fn release_hosts(hosts: usize, prefix: &str) {
    for k in 0..hosts {
        let prefix = wire::host_prefix(prefix, k);
        let _ = wire::cleanup_dead_nodes(&prefix);
        let _ = wire::remove_leftovers(&prefix);
    }
}

/// What the processes of one distributed run are told: where the run is, its scenario, its
/// key, its script.
struct ChildRun<'a> {
    prefix: &'a str,
    dir: &'a Path,
    scenario: String,
    key_file: String,
    attack: Option<&'a Path>,
    record: bool,
    /// Agents that acknowledge without any work (`bench-rounds`).
    echo: bool,
    /// Real machines: only host 0's processes start here.
    remote: Option<&'a remote::Remote>,
}

impl ChildRun<'_> {
    /// Where the run is: its prefix, scenario and directory (the coordinator's and the
    /// recorder's first arguments).
    fn run_args(&self) -> Vec<String> {
        vec![
            "--prefix".to_string(),
            self.prefix.to_string(),
            "--scenario".into(),
            self.scenario.clone(),
            "--out".into(),
            self.dir.display().to_string(),
        ]
    }

    /// The coordinator's arguments.
    fn coordinator_args(&self, realtime: bool, progress: bool) -> Vec<String> {
        let mut args = self.run_args();
        if realtime {
            args.push("--realtime".into());
        }
        if let Some(script) = self.attack {
            args.extend(["--attack".into(), script.display().to_string()]);
        }
        if progress {
            args.push("--progress".into());
        }
        if self.record {
            args.push("--recorder".into());
        }
        args.extend(["--key-file".into(), self.key_file.clone()]);
        args
    }

    /// Every agent's (on its host, under its host's prefix), then the attacker's (with a
    /// script) and the recorder's (when recording), both on host 0: name, host, program,
    /// arguments.
    /// On a host other than 0, an agent watches `stand_in[host]` (its bridge's pid) for the
    /// coordinator's liveness.
    fn participants(&self, s: &Scenario, bin: &Path, stand_in: &[Option<u32>]) -> Vec<Child> {
        let mut out: Vec<_> = (1..=s.robots())
            .map(|l| {
                let host = s.hosts.host_of(RobotId::from_index(l - 1));
                let prefix = wire::host_prefix(self.prefix, host);
                let stand_in = stand_in.get(host).copied().flatten().filter(|_| host > 0);
                let mut args = agent_args(l, &prefix, &self.scenario, &self.key_file, stand_in);
                if self.echo {
                    args.push("--echo".into());
                }
                (format!("agent-{l}"), host, bin.join("agent"), args)
            })
            .collect();
        if let Some(script) = self.attack {
            let args = vec![
                "--run".to_string(),
                self.dir.display().to_string(),
                "--script".into(),
                script.display().to_string(),
            ];
            out.push(("attacker".to_string(), 0, bin.join("attacker"), args));
        }
        if self.record {
            let mut args = self.run_args();
            args.extend(["--key-file".into(), self.key_file.clone()]);
            out.push(("recorder".to_string(), 0, bin.join("recorder"), args));
        }
        out
    }

    /// Spawns the run's processes, each on its host: the coordinator (with `coordinator`'s
    /// arguments) first, then the bridges, the agents, the attacker and the recorder. If one
    /// cannot be started, those already running are stopped.
    fn spawn(
        &self,
        placement: &hosts::Placement,
        s: &Scenario,
        bin: &Path,
        coordinator: Vec<String>,
        netem: Option<&str>,
        stop: &AtomicBool,
    ) -> Result<Vec<supervise::Proc>> {
        let mut procs =
            vec![placement.spawn("coordinator", 0, &bin.join("coordinator"), coordinator)?];
        let bridges = match (&placement.network, self.remote) {
            (Some(n), _) => self.bridges(s, bin, n, netem),
            (None, Some(r)) => vec![self.hub_bridge(s, bin, r)],
            (None, None) => Vec::new(),
        };
        let mut stand_in = vec![None; s.hosts.hosts()];
        let started = spawn_all(placement, &mut procs, bridges, |host, pid| {
            stand_in[host] = Some(pid);
        })
        .and_then(|()| {
            let mut local = self.participants(s, bin, &stand_in);
            if self.remote.is_some() {
                local.retain(|(_, host, _, _)| *host == 0);
            }
            spawn_all(placement, &mut procs, local, |_, _| {})
        });
        if let Err(e) = started {
            stop.store(true, Ordering::Relaxed);
            supervise::supervise(&mut procs, stop, Duration::from_secs(2), None);
            return Err(e);
        }
        Ok(procs)
    }

    /// One bridge per host: each listens on its endpoint and connects to those of the hosts
    /// before it.
    fn bridges(
        &self,
        s: &Scenario,
        bin: &Path,
        n: &hosts::Network,
        netem: Option<&str>,
    ) -> Vec<Child> {
        (0..s.hosts.hosts())
            .map(|k| {
                let mut args = self.bridge_args(s, k);
                args.extend(["--listen".into(), n.endpoints[k].clone()]);
                for e in &n.endpoints[..k] {
                    args.extend(["--connect".into(), e.clone()]);
                }
                if let Some(spec) = netem {
                    args.extend(["--netem".into(), spec.to_string()]);
                }
                (format!("bridge-{k}"), k, bin.join("bridge"), args)
            })
            .collect()
    }

    /// Host 0's bridge of a run over real machines: it offers the other hosts their parts.
    fn hub_bridge(&self, s: &Scenario, bin: &Path, r: &remote::Remote) -> Child {
        let mut args = self.bridge_args(s, 0);
        args.extend(r.bridge_args());
        ("bridge-0".into(), 0, bin.join("bridge"), args)
    }

    /// What every bridge of the run is told: the run, its host, its timeouts and seed.
    fn bridge_args(&self, s: &Scenario, k: usize) -> Vec<String> {
        let mut args = vec![
            "--prefix".to_string(),
            self.prefix.to_string(),
            "--host".into(),
            k.to_string(),
            "--scenario".into(),
            self.scenario.clone(),
            "--out".into(),
            self.dir.display().to_string(),
            "--join-timeout-s".into(),
            s.runtime.join_timeout_s.to_string(),
            "--seed".into(),
            (s.plant.noise_seed ^ k as u64).to_string(),
            "--key-file".into(),
            bridges_key_of(Path::new(&self.key_file))
                .display()
                .to_string(),
        ];
        if self.attack.is_some() {
            args.push("--attacker".into());
        }
        if self.record {
            args.push("--recorder".into());
        }
        args
    }
}

/// Robot `l`'s agent's arguments: its prefix (its host's), scenario and key files and, on a
/// host other than 0, the pid that stands for the coordinator there (its bridge).
pub(crate) fn agent_args(
    l: usize,
    prefix: &str,
    scenario: &str,
    key_file: &str,
    stand_in: Option<u32>,
) -> Vec<String> {
    let mut args = vec![
        "--id".to_string(),
        l.to_string(),
        "--prefix".into(),
        prefix.to_string(),
        "--scenario".into(),
        scenario.to_string(),
        "--key-file".into(),
        key_file.to_string(),
    ];
    if let Some(pid) = stand_in {
        args.extend(["--coordinator-pid".into(), pid.to_string()]);
    }
    args
}

/// A process to start: name, host, program, arguments.
type Child = (String, usize, PathBuf, Vec<String>);

/// Spawns `children` into `procs`, each on its host, telling `started` each one's host and pid;
/// stops at the first that cannot be started.
fn spawn_all(
    placement: &hosts::Placement,
    procs: &mut Vec<supervise::Proc>,
    children: Vec<Child>,
    mut started: impl FnMut(usize, u32),
) -> Result<()> {
    for (name, host, program, args) in children {
        let p = placement.spawn(&name, host, &program, args)?;
        started(host, p.pid());
        procs.push(p);
    }
    Ok(())
}

/// The run's final summary: the coordinator's, or, if it died before writing it, one rebuilt
/// from the records (said on standard error).
fn final_summary(
    s: &Scenario,
    dir: &Path,
    outcome: &supervise::Outcome,
    realtime: bool,
    attack: Option<&Path>,
    t0: Instant,
) -> Option<Summary> {
    let stale = match read_summary(dir) {
        Some(summary) if summary.run.finished => return Some(summary),
        stale => stale,
    };
    let why = match outcome.coordinator {
        Some(st) if !st.success() => {
            format!("the coordinator failed ({})", supervise::describe(st))
        }
        _ => "the coordinator wrote no final summary".to_string(),
    };
    if stale.is_none() && !dir.join("trajectory.csv").exists() {
        tracing::info!("no records: the run did not start");
        return None;
    }
    match recover_summary(s, dir, realtime, attack, &why, t0) {
        Ok(summary) => {
            tracing::warn!(
                "{why}; summary.json rebuilt from the {} complete steps of trajectory.csv",
                summary.steps
            );
            Some(summary)
        }
        Err(e) => {
            tracing::error!("{why}, and no summary could be rebuilt: {e:#}");
            stale
        }
    }
}

/// Says which child broke the run first, and which stopped after it.
fn report_failures(procs: &[supervise::Proc], outcome: &supervise::Outcome) {
    let Some((first, rest)) = outcome.failed.split_first() else {
        return;
    };
    let status = procs
        .iter()
        .find(|p| &p.name == first)
        .and_then(supervise::Proc::status)
        .map(supervise::describe)
        .unwrap_or_default();
    tracing::error!("{first} failed first ({status})");
    if !rest.is_empty() {
        tracing::error!("then stopped: {}", rest.join(", "));
    }
}

fn read_summary(dir: &Path) -> Option<Summary> {
    let bytes = std::fs::read(dir.join("summary.json")).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// The summary of a run whose coordinator died, from the complete steps of `trajectory.csv`
/// (no solver timing, no agents' reports), written in place of a missing or stale checkpoint.
fn recover_summary(
    s: &Scenario,
    dir: &Path,
    realtime: bool,
    attack: Option<&Path>,
    why: &str,
    t0: Instant,
) -> Result<Summary> {
    let records = common::io::record::read_complete_steps(&dir.join("trajectory.csv"))
        .context("reading trajectory.csv")?;
    let script = attack
        .map(|p| {
            AttackScript::load(p, &s.graph()?, s.run.ts_s, s.steps()).map_err(anyhow::Error::from)
        })
        .transpose()?;
    let steps_completed = records.last().map_or(0, |r| r.step + 1);
    let mode = if realtime { "realtime" } else { "lockstep" };
    let mut recorder = Recorder::summary_only(dir, s, script.as_ref(), mode, t0);
    for step in records.chunk_by(|a, b| a.step == b.step) {
        recorder.step(step)?;
    }
    let info = RunInfo {
        finished: true,
        recovered: Some(format!(
            "{why}: rebuilt by the launcher from trajectory.csv (no solver timing, no agents' reports)"
        )),
        ..recorder.info(steps_completed)
    };
    Ok(recorder.finish(s, &[], info, None)?)
}

/// Draws the plots; a failure (no font, no rows) is reported, not fatal: the records are what counts.
fn draw_plots(dir: &Path) {
    if !dir.join("trajectory.csv").exists() {
        return;
    }
    if let Err(e) = plots::plot_run(dir) {
        tracing::warn!("no plots: {e:#}");
    }
}

fn bench_rounds(a: BenchArgs) -> Result<ExitCode> {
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
        scenario: scenario.display().to_string(),
        key_file: key_file.display().to_string(),
        attack: None,
        record: a.record,
        echo: true,
        remote: None,
    };
    let mut c = run.run_args();
    c.extend(["--steps".into(), a.rounds.to_string()]);
    c.extend(["--key-file".into(), run.key_file.clone()]);
    if !a.soak {
        c.push("--no-record".into());
    }
    if a.record {
        c.push("--recorder".into());
    }
    let placement = hosts::Placement::of(&s);
    let stop = AtomicBool::new(false);
    let mut procs = run.spawn(&placement, &s, &bin, c, a.netem.as_deref(), &stop)?;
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

fn check_lmi(a: CheckArgs) -> Result<ExitCode> {
    let s = a.scenario.load()?;
    let params = s.theorem_params();
    let e = s.mpc_history();
    let mut reports = Vec::new();
    for l in (0..s.robots()).map(RobotId::from_index) {
        // Initial consensus error: neighbours' terms are zero before any sample is due.
        let d0 = s.initial_state(l);
        let f = check_feasibility(&s.vertices(l), &params, d0, e, a.e_max)
            .with_context(|| format!("checking {l}"))?;
        reports.push((l, d0, f));
    }
    if a.json {
        let json: Vec<serde_json::Value> = reports
            .iter()
            .map(|(l, d0, f)| serde_json::json!({ "robot": l.number(), "d0": [d0[0], d0[1]], "check": f }))
            .collect();
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print_check(&s, e, &reports);
    }
    // An infeasible robot is a check that did not pass (1), not bad input (2).
    let all = reports.iter().all(|(_, _, f)| f.feasible);
    Ok(if all {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn print_check(
    s: &Scenario,
    e: usize,
    reports: &[(RobotId, common::State, common::math::mpc::Feasibility)],
) {
    let what = match s.control.parts().1 {
        common::math::control::FeedbackKind::StandardMpc => "The LMI MPC without delayed term",
        _ => "Theorem 5.1",
    };
    println!(
        "{what} at the initial consensus error, e = {e}, vmax = {}, {} vertices per robot",
        s.mpc.v_max,
        s.vertices(RobotId(0)).len()
    );
    println!("robot | x_e  | |d0|   | feasible | lambda     | F = C A^-1          | radius | max e   | fallback F");
    for (l, d0, f) in reports {
        let opt = |v: Option<f64>, w: usize| v.map_or("-".to_string(), |x| format!("{x:>w$.4}"));
        let gain = f.gain.map_or("-".to_string(), |g| {
            format!("({:>8.3}, {:>7.3})", g[0], g[1])
        });
        let md = match f.max_delay {
            None => "none".to_string(),
            Some(m) if m >= f.e_max => format!(">= {m}"),
            Some(m) => m.to_string(),
        };
        println!(
            "{:>5} | {:.2} | {:.4} | {:>8} | {:>10} | {:<19} | {:>6} | {:<7} | ({:.3}, {:.3})",
            l.number(),
            s.mpc.x_e[l.index()],
            d0.norm(),
            if f.feasible { "yes" } else { "no" },
            opt(f.lambda, 10),
            gain,
            opt(f.closed_loop_radius, 6),
            md,
            f.fallback_gain[0],
            f.fallback_gain[1]
        );
    }
}
