//! The launcher: the user's entry point to runs and checks.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use common::mpc::check_feasibility;
use common::record::{write_atomic, write_summary, RunInfo, Summary, TrajectoryWriter};
use common::runner::run_in_process;
use common::scenario::Scenario;
use common::RobotId;

/// Secure consensus of delayed multi-robot networks: runs and checks.
#[derive(Debug, Parser)]
#[command(version, about)]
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
}

/// Where the scenario comes from.
#[derive(Debug, Args)]
struct ScenarioArgs {
    /// Scenario TOML file; without it, the bundled paper scenario.
    scenario: Option<PathBuf>,
    /// Override a scenario field, e.g. `--set fuzzy.kind=t1 --set delay.samples=5`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
}

impl ScenarioArgs {
    fn load(&self) -> Result<Scenario> {
        Ok(match &self.scenario {
            Some(p) => Scenario::load(p, &self.overrides)?,
            None => Scenario::paper_with(&self.overrides)?,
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
    #[arg(long)]
    in_process: bool,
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
    }
}

fn run_dir(out: Option<PathBuf>, name: &str) -> Result<PathBuf> {
    let dir = match out {
        Some(d) => d,
        None => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let base = PathBuf::from("runs").join(format!(
                "{}-{secs}",
                if name.is_empty() { "run" } else { name }
            ));
            let mut dir = base.clone();
            let mut k = 1;
            while dir.exists() {
                dir = PathBuf::from(format!("{}-{k}", base.display()));
                k += 1;
            }
            dir
        }
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

fn progress_bar(steps: u64) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} steps ({eta})",
        )
        .expect("static template"),
    );
    bar
}

fn run_scenario(a: RunArgs) -> Result<ExitCode> {
    let s = a.scenario.load()?;
    if !a.in_process {
        bail!("the multi-process runtime is not built yet; run with --in-process");
    }
    let dir = run_dir(a.out, &s.name)?;
    write_atomic(&dir.join("scenario.toml"), s.to_toml().as_bytes())?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the signal handler")?;
    }
    let mut csv = TrajectoryWriter::create(&dir.join("trajectory.csv"))?;
    let bar = progress_bar(s.steps());
    let t0 = Instant::now();
    let mut io_error = None;
    let out = run_in_process(&s, |p| {
        if let Err(e) = csv.write_step(p.rows) {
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
        return Err(e).context("writing trajectory.csv");
    }
    let info = RunInfo {
        mode: "in_process".into(),
        interrupted: out.interrupted,
        failed_robots: vec![],
        steps_completed: out.metrics.steps,
    };
    let summary = Summary::new(&s.name, &out.metrics, info, t0.elapsed().as_secs_f64());
    write_summary(&dir, &summary)?;
    print!("{}", summary.table());
    println!("records: {}", dir.display());
    Ok(if out.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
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
    let all = reports.iter().all(|(_, _, f)| f.feasible);
    Ok(if all {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

fn print_check(
    s: &Scenario,
    e: usize,
    reports: &[(RobotId, common::State, common::mpc::Feasibility)],
) {
    println!(
        "Theorem 5.1 at the initial consensus error, e = {e}, vmax = {}, {} vertices per robot",
        s.mpc.v_max,
        s.mpc.gamma_scales.len() * s.mpc.alpha_e_scales.len()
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
