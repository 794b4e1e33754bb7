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
//!
//! | module | holds |
//! |---|---|
//! | this file | the command line, a case and its members' variants, `run` |
//! | `runner` | the members as child `launch run`s, `--jobs` at a time, their commands, `--resume` |
//! | `members` | what a member left (rows, summary) read back, slimming a swarm member |
//! | `report` | the tables, verdicts and members as data, the figure, where they are written |
//! | `verdicts` | paired comparisons: families, Holm, the verdict words |
//! | `paper`, `design`, `baselines`, `attacks`, `network`, `resilience` | the experiments |

mod attacks;
mod baselines;
mod design;
mod members;
mod network;
mod paper;
mod report;
mod resilience;
mod runner;
mod verdicts;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

use members::*;
use report::*;
use runner::*;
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
    use common::io::scenario::Scenario;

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
