//! `launch experiment NAME`: the paper's experiments on the real system, over processes by
//! default (lockstep, so every number is reproducible bit for bit) or in-process on request.
//! Each case is a full run in `OUT/cases/<label>/` (records, summary, plots); the experiment
//! writes `OUT/<name>.md` (a markdown table, with the paper's numbers where it has some) and
//! `OUT/<name>.csv`, and prints the table.
//!
//! - `delays`: the paper's Table 2, RMS of each robot's state for delays of 1, 5, 10 samples;
//! - `fls`: Table 3, T3 vs T2 vs T1 fuzzy systems under the same MPC;
//! - `baselines`: the proposed controller against standard MPC, LQR and sliding mode, without and
//!   with the combined attack: time to converge, consensus RMSE, control effort;
//! - `attacks`: every example attack with and without the defences (random ones over `--seeds`);
//! - `lmi`: Theorem 5.1 offline: feasibility and lambda at each robot's initial error against the
//!   delay `e` and the input bound `v_max`.

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

use common::attack::{AttackScript, KINDS};
use common::record::Summary;
use common::scenario::Scenario;
use common::RobotId;

use crate::{execute, Plan};

/// Which experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Name {
    /// Table 2: delays of 1, 5, 10 samples.
    Delays,
    /// Table 3: T3, T2, T1 fuzzy systems.
    Fls,
    /// Proposed vs standard MPC, LQR, sliding mode, with and without attack.
    Baselines,
    /// Every attack kind with and without defences.
    Attacks,
    /// Theorem 5.1 feasibility against e and v_max.
    Lmi,
}

impl Name {
    fn as_str(self) -> &'static str {
        match self {
            Name::Delays => "delays",
            Name::Fls => "fls",
            Name::Baselines => "baselines",
            Name::Attacks => "attacks",
            Name::Lmi => "lmi",
        }
    }
}

/// `launch experiment` arguments.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// The experiment.
    #[arg(value_enum)]
    pub name: Name,
    /// Run each case in this process instead of over processes.
    #[arg(long)]
    pub in_process: bool,
    /// Seeds per random attack (attacks): mean and spread are reported.
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Output directory (default: experiments/<name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Shorter runs (seconds), for smoke tests; the attack windows need at least 12 s.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Attack kinds to include (attacks; default: every example script).
    #[arg(long, value_delimiter = ',')]
    pub kinds: Vec<String>,
    /// Where the example attack scripts are.
    #[arg(long, default_value = "attacks")]
    pub attacks_dir: PathBuf,
    /// Scenario overrides applied to every case.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

/// The paper's Table 2 (delay 1, 5, 10) and Table 3 (T3, T2, T1), rows a11, a12, ..., a42.
const PAPER_TABLE2: [[f64; 3]; 8] = [
    [1.2651, 1.2670, 1.3021],
    [1.0137, 1.0172, 1.0201],
    [1.3560, 1.3641, 1.3692],
    [1.0200, 1.0205, 1.0212],
    [1.5083, 1.5302, 1.6301],
    [1.0290, 1.0322, 1.0392],
    [2.4010, 2.4105, 2.4532],
    [1.0738, 1.0802, 1.0890],
];
const PAPER_TABLE3: [[f64; 3]; 8] = [
    [1.2651, 1.8710, 2.0678],
    [1.0137, 1.9850, 2.2001],
    [1.3560, 1.5101, 1.7041],
    [1.0200, 1.8501, 2.0254],
    [1.5083, 1.5241, 1.6950],
    [1.0290, 1.7014, 2.0025],
    [2.4010, 2.5155, 2.6036],
    [1.0738, 1.7408, 1.9052],
];

/// One run of an experiment.
struct Case {
    label: String,
    sets: Vec<String>,
    script: Option<PathBuf>,
}

/// What a case left behind.
struct Done {
    summary: Summary,
    /// `(step, robot index, d1, d2)` per row of `trajectory.csv`.
    rows: Vec<(u64, usize, f64, f64)>,
    ts_s: f64,
}

struct Ctx<'a> {
    args: &'a ExperimentArgs,
    out: PathBuf,
    stop: &'a AtomicBool,
}

impl Ctx<'_> {
    fn scenario(&self, sets: &[String]) -> Result<Scenario> {
        let mut all = self.args.overrides.clone();
        if let Some(d) = self.args.duration_s {
            all.push(format!("run.duration_s={d}"));
        }
        all.extend_from_slice(sets);
        Ok(Scenario::paper_with(&all)?)
    }

    fn run(&self, c: &Case) -> Result<Done> {
        let s = self.scenario(&c.sets)?;
        let dir = self.out.join("cases").join(&c.label);
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)?;
        eprintln!("experiment {}: {}", self.args.name.as_str(), c.label);
        let code = execute(
            &Plan {
                s: &s,
                dir: &dir,
                attack: c.script.as_deref(),
                in_process: self.args.in_process,
                realtime: false,
                prefix: None,
                verbose: false,
            },
            self.stop,
        )?;
        if code != ExitCode::SUCCESS {
            bail!("case {} failed (records in {})", c.label, dir.display());
        }
        let summary: Summary = serde_json::from_slice(
            &std::fs::read(dir.join("summary.json")).context("reading summary.json")?,
        )?;
        Ok(Done {
            summary,
            rows: read_rows(&dir.join("trajectory.csv"))?,
            ts_s: s.run.ts_s,
        })
    }

    fn script(&self, kind: &str) -> PathBuf {
        self.args.attacks_dir.join(format!("{kind}.toml"))
    }

    /// Writes the table as markdown and CSV, and prints it.
    fn write(&self, name: &str, md: &str, csv: &str) -> Result<()> {
        std::fs::write(self.out.join(format!("{name}.md")), md)?;
        std::fs::write(self.out.join(format!("{name}.csv")), csv)?;
        print!("{md}");
        println!("tables: {}", self.out.display());
        Ok(())
    }
}

fn read_rows(path: &Path) -> Result<Vec<(u64, usize, f64, f64)>> {
    let text = std::fs::read_to_string(path)?;
    let mut out = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok());
        match (num(0), num(2), num(10), num(11)) {
            (Some(u), Some(r), Some(d1), Some(d2)) if r >= 1.0 => {
                out.push((u as u64, r as usize - 1, d1, d2))
            }
            _ => bail!("{}: malformed row `{line}`", path.display()),
        }
    }
    Ok(out)
}

/// Runs an experiment.
pub fn run(args: ExperimentArgs, stop: &AtomicBool) -> Result<ExitCode> {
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
    match args.name {
        Name::Delays => table_cases(
            &ctx,
            "delays",
            "delay (samples)",
            &[
                ("1", "delay.samples=1"),
                ("5", "delay.samples=5"),
                ("10", "delay.samples=10"),
            ],
            &PAPER_TABLE2,
        )?,
        Name::Fls => table_cases(
            &ctx,
            "fls",
            "fuzzy system",
            &[
                ("T3", "fuzzy.kind=t3"),
                ("T2", "fuzzy.kind=t2"),
                ("T1", "fuzzy.kind=t1"),
            ],
            &PAPER_TABLE3,
        )?,
        Name::Baselines => baselines(&ctx)?,
        Name::Attacks => attacks(&ctx)?,
        Name::Lmi => lmi(&ctx)?,
    }
    Ok(ExitCode::SUCCESS)
}

/// Tables 2 and 3: RMS of each robot's state (its distance to the consensus point, the origin)
/// for three cases, beside the paper's numbers.
fn table_cases(
    ctx: &Ctx<'_>,
    name: &str,
    what: &str,
    cases: &[(&str, &str); 3],
    paper: &[[f64; 3]; 8],
) -> Result<()> {
    let done: Vec<Done> = cases
        .iter()
        .map(|(label, set)| {
            ctx.run(&Case {
                label: format!("{name}-{label}"),
                sets: vec![set.to_string()],
                script: None,
            })
        })
        .collect::<Result<_>>()?;
    let labels: Vec<&str> = cases.iter().map(|c| c.0).collect();
    let mut md = format!(
        "RMS of each state over the run, ours and the paper's, by {what}.\n\n| state | {} | paper {} |\n|---|{}\n",
        labels.join(" | "),
        labels.join(" | paper "),
        "---|".repeat(6)
    );
    let mut csv = format!(
        "state,{},paper_{}\n",
        labels.join(","),
        labels.join(",paper_")
    );
    for (row, p) in paper.iter().enumerate() {
        let (l, i) = (row / 2, row % 2);
        let ours: Vec<String> = done
            .iter()
            .map(|d| {
                d.summary
                    .rmse
                    .state
                    .get(l)
                    .map_or("-".into(), |r| format!("{:.4}", r[i]))
            })
            .collect();
        let theirs: Vec<String> = p.iter().map(|v| format!("{v:.4}")).collect();
        writeln!(
            md,
            "| a{}{} | {} | {} |",
            l + 1,
            i + 1,
            ours.join(" | "),
            theirs.join(" | ")
        )?;
        writeln!(
            csv,
            "a{}{},{},{}",
            l + 1,
            i + 1,
            ours.join(","),
            theirs.join(",")
        )?;
    }
    // What the paper's tables do not show: the consensus error and how it ends.
    writeln!(
        md,
        "\n| {what} | mean RMSE d1 | mean RMSE d2 | tail max abs(d1) | solves failed |"
    )?;
    writeln!(md, "|---|---|---|---|---|")?;
    for (label, d) in labels.iter().zip(&done) {
        let s = &d.summary;
        let mean = |i: usize| {
            s.rmse.consensus.iter().map(|r| r[i]).sum::<f64>()
                / s.rmse.consensus.len().max(1) as f64
        };
        let tail = s
            .final_
            .tail_max_consensus
            .iter()
            .map(|r| r[0])
            .fold(0.0, f64::max);
        writeln!(
            md,
            "| {label} | {:.4} | {:.4} | {tail:.4} | {} of {} |",
            mean(0),
            mean(1),
            s.sdp.infeasible,
            s.sdp.solves
        )?;
    }
    let runs: Vec<(String, PathBuf)> = labels
        .iter()
        .map(|l| {
            (
                format!("{what} {l}"),
                ctx.out.join("cases").join(format!("{name}-{l}")),
            )
        })
        .collect();
    if let Err(e) = crate::plots::compare_runs(
        &ctx.out.join(format!("{name}.png")),
        &format!("Consensus error d_l1 by {what}"),
        "d1",
        "d_l1 (m)",
        &runs,
    ) {
        eprintln!("experiment: no {name}.png: {e:#}");
    }
    ctx.write(name, &md, &csv)
}

/// First time after which every robot's `|d1|` stays below `tol` to the end (None: never).
fn convergence_time(rows: &[(u64, usize, f64, f64)], ts_s: f64, tol: f64) -> Option<f64> {
    let last_bad = rows.iter().filter(|r| r.2.abs() >= tol).map(|r| r.0).max();
    let end = rows.iter().map(|r| r.0).max()?;
    match last_bad {
        None => Some(0.0),
        Some(u) if u < end => Some((u + 1) as f64 * ts_s),
        Some(_) => None,
    }
}

fn baselines(ctx: &Ctx<'_>) -> Result<()> {
    let kinds = ["proposed", "standard_mpc", "lqr", "sliding_mode"];
    let combined = ctx.script("combined");
    let mut md = String::from(
        "Each controller on the paper scenario, without attack and under `attacks/combined.toml` (defences on).\n\
         Converged: from when every robot's abs(d1) stays below 0.1 to the end.\n\n\
         | controller | attack | converged (s) | mean RMSE d1 | mean RMSE d2 | mean RMS v | tail max abs(d1) |\n|---|---|---|---|---|---|---|\n",
    );
    let mut csv = String::from("controller,attack,converged_s,rmse_d1,rmse_d2,rms_v,tail_max_d1\n");
    for k in kinds {
        for attacked in [false, true] {
            let d = ctx.run(&Case {
                label: format!("{k}{}", if attacked { "-attacked" } else { "" }),
                sets: vec![format!("control.kind={k}")],
                script: attacked.then(|| combined.clone()),
            })?;
            let s = &d.summary;
            let n = s.rmse.consensus.len().max(1) as f64;
            let mean = |i: usize| s.rmse.consensus.iter().map(|r| r[i]).sum::<f64>() / n;
            let effort = s.rms_input.iter().sum::<f64>() / n;
            let tail = s
                .final_
                .tail_max_consensus
                .iter()
                .map(|r| r[0])
                .fold(0.0, f64::max);
            let conv = convergence_time(&d.rows, d.ts_s, 0.1)
                .map_or("never".into(), |t| format!("{t:.2}"));
            let attack = if attacked { "combined" } else { "none" };
            writeln!(
                md,
                "| {k} | {attack} | {conv} | {:.4} | {:.4} | {effort:.1} | {tail:.4} |",
                mean(0),
                mean(1)
            )?;
            writeln!(
                csv,
                "{k},{attack},{conv},{},{},{effort},{tail}",
                mean(0),
                mean(1)
            )?;
        }
    }
    let runs: Vec<(String, PathBuf)> = kinds
        .iter()
        .map(|k| (k.to_string(), ctx.out.join("cases").join(k)))
        .collect();
    let figures = crate::plots::compare_runs(
        &ctx.out.join("baselines.png"),
        "Consensus error d_l1 by controller (no attack)",
        "d1",
        "d_l1 (m)",
        &runs,
    )
    .and_then(|()| {
        crate::plots::phase_portrait(
            &ctx.out.join("cases").join("proposed"),
            &ctx.out.join("phase.png"),
        )
    })
    .and_then(|()| lyapunov_figure(ctx, &ctx.out.join("cases").join("proposed")));
    if let Err(e) = figures {
        eprintln!("experiment: no baselines figures: {e:#}");
    }
    ctx.write("baselines", &md, &csv)
}

/// The Lyapunov-Krasovskii functional of Theorem 5.1 along a run (the paper's Figures 17-18):
/// for each robot, the first solution found along its recorded consensus error is kept, and
/// `V(u) = d(u)' A^-1 d(u) + sum_k d(u-k)' B^-1 d(u-k)` (k = 1..e) is evaluated with it at every
/// step. Inside the certified set `V <= 1`; its decrease shows the certificate at work. Drawn as
/// log10 V in `lyapunov.png`.
fn lyapunov_figure(ctx: &Ctx<'_>, dir: &Path) -> Result<()> {
    use common::mpc::{solve_theorem, Invariance};
    let s = ctx.scenario(&[])?;
    let rows = read_rows(&dir.join("trajectory.csv"))?;
    let e = s.mpc_history();
    let params = s.theorem_params();
    let mut series = Vec::new();
    for l in 0..s.robots() {
        let d: Vec<common::State> = rows
            .iter()
            .filter(|r| r.1 == l)
            .map(|r| common::State::new(r.2, r.3))
            .collect();
        // history[0] = d(u), history[k] = d(u - k); before the start, d(0).
        let history =
            |u: usize| -> Vec<common::State> { (0..=e).map(|k| d[u.saturating_sub(k)]).collect() };
        let vertices = s.vertices(RobotId::from_index(l));
        let mut solution = None;
        for u in 0..d.len() {
            let h = history(u);
            if let Ok(Some(o)) = solve_theorem(&vertices, &params, Invariance::History(&h)) {
                if let Some(sol) = o.solution {
                    solution = Some((u, sol));
                    break;
                }
            }
        }
        let Some((from, sol)) = solution else {
            continue;
        };
        let pts: Vec<(f64, f64)> = (from..d.len())
            .map(|u| {
                let v = sol.lk_value(&history(u));
                (u as f64 * s.run.ts_s, v.max(1e-300).log10())
            })
            .collect();
        series.push((format!("robot {} (solution of step {from})", l + 1), pts));
    }
    crate::plots::lines(
        &ctx.out.join("lyapunov.png"),
        "Lyapunov-Krasovskii functional of Theorem 5.1 along the run",
        "log10 V",
        &series,
    )
}

/// RMS of every robot's `d1` over steps `[from, to)`.
fn window_rms(d: &Done, from: u64, to: u64) -> f64 {
    let v: Vec<f64> = d
        .rows
        .iter()
        .filter(|r| r.0 >= from && r.0 < to)
        .map(|r| r.2)
        .collect();
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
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

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}

fn attacks(ctx: &Ctx<'_>) -> Result<()> {
    let mut kinds: Vec<String> = if ctx.args.kinds.is_empty() {
        KINDS.iter().map(|k| k.to_string()).collect()
    } else {
        ctx.args.kinds.clone()
    };
    if ctx.args.kinds.is_empty() {
        kinds.push("combined".into());
    }
    let off = [
        "security.authenticate=false",
        "security.plausibility=false",
        "security.consistency=false",
        "security.predict_max=0",
    ]
    .map(String::from)
    .to_vec();
    let clean = ctx.run(&Case {
        label: "clean".into(),
        sets: vec![],
        script: None,
    })?;
    let scripts_dir = ctx.out.join("scripts");
    std::fs::create_dir_all(&scripts_dir)?;
    let mut md = format!(
        "Window RMSE of every robot's d1, as a factor of the same window without attack; defences off and on; {} seed(s) for random attacks (mean +- sd).\n\n\
         | attack | no defence | defences on | detections | false alarms | time to detect (s) | outsider samples accepted (off / on) |\n|---|---|---|---|---|---|---|\n",
        ctx.args.seeds
    );
    let mut csv = String::from(
        "attack,off_mean,off_sd,on_mean,on_sd,detections,false_alarms,time_to_detect_s,outsider_off,outsider_on\n",
    );
    for kind in &kinds {
        let path = ctx.script(kind);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let random = text.lines().any(|l| l.trim_start().starts_with("seed"));
        let seeds = if random { ctx.args.seeds.max(1) } else { 1 };
        let s = ctx.scenario(&[])?;
        let script = AttackScript::load(&path, &s.graph()?, s.run.ts_s)?;
        let w = script.events[0].window;
        let to = w.to.unwrap_or(s.steps());
        let base = window_rms(&clean, w.from, to).max(1e-12);
        let (mut f_off, mut f_on) = (Vec::new(), Vec::new());
        let (mut det, mut fa, mut ttd, mut out_off, mut out_on) = (0, 0, None, 0, 0);
        for k in 0..seeds {
            let seeded = scripts_dir.join(format!("{kind}-{k}.toml"));
            std::fs::write(&seeded, reseeded(&text, k))?;
            for defended in [false, true] {
                let d = ctx.run(&Case {
                    label: format!("{kind}-{}-{k}", if defended { "on" } else { "off" }),
                    sets: if defended { vec![] } else { off.clone() },
                    script: Some(seeded.clone()),
                })?;
                let factor = window_rms(&d, w.from, to) / base;
                let a = d.summary.attacks.as_ref().context("no attacks section")?;
                if defended {
                    f_on.push(factor);
                    if k == 0 {
                        det = a.measurement.detections
                            + a.samples.detections
                            + a.authentication.detections;
                        fa = a.measurement.false_alarms
                            + a.samples.false_alarms
                            + a.authentication.false_alarms;
                        ttd = a.windows[0].time_to_detect_s;
                    }
                    out_on += a.outsider_accepted;
                } else {
                    f_off.push(factor);
                    out_off += a.outsider_accepted;
                }
            }
        }
        let (m_off, sd_off) = mean_sd(&f_off);
        let (m_on, sd_on) = mean_sd(&f_on);
        let pm = |m: f64, sd: f64| {
            if seeds > 1 {
                format!("x{m:.2} +- {sd:.2}")
            } else {
                format!("x{m:.2}")
            }
        };
        let ttd_s = ttd.map_or("-".into(), |t: f64| format!("{t:.2}"));
        writeln!(
            md,
            "| {kind} | {} | {} | {det} | {fa} | {ttd_s} | {out_off} / {out_on} |",
            pm(m_off, sd_off),
            pm(m_on, sd_on)
        )?;
        writeln!(
            csv,
            "{kind},{m_off},{sd_off},{m_on},{sd_on},{det},{fa},{ttd_s},{out_off},{out_on}"
        )?;
    }
    ctx.write("attacks", &md, &csv)
}

fn lmi(ctx: &Ctx<'_>) -> Result<()> {
    let delays = [1usize, 2, 5, 10, 20, 50];
    let bounds = [5.0, 20.0, 100.0];
    let mut md = String::from(
        "Theorem 5.1 at each robot's initial consensus error: feasible, and lambda (the bound on the cost), by delay e and input bound v_max.\n\n| v_max | e |",
    );
    let base = ctx.scenario(&[])?;
    for l in 0..base.robots() {
        write!(md, " robot {} |", l + 1)?;
    }
    md.push('\n');
    md.push_str(&"|---".repeat(2 + base.robots()));
    md.push_str("|\n");
    let mut csv = String::from("v_max,e,robot,feasible,lambda\n");
    for v_max in bounds {
        for e in delays {
            let s = ctx.scenario(&[format!("mpc.v_max={v_max}"), format!("mpc.history={e}")])?;
            let params = s.theorem_params();
            write!(md, "| {v_max} | {e} |")?;
            for l in (0..s.robots()).map(RobotId::from_index) {
                let f = common::mpc::check_feasibility(
                    &s.vertices(l),
                    &params,
                    s.initial_state(l),
                    e,
                    e,
                )?;
                let cell = match (f.feasible, f.lambda) {
                    (true, Some(lambda)) => format!("{lambda:.4}"),
                    (true, None) => "yes".into(),
                    (false, _) => "infeasible".into(),
                };
                write!(md, " {cell} |")?;
                writeln!(
                    csv,
                    "{v_max},{e},{},{},{}",
                    l.number(),
                    f.feasible,
                    f.lambda.map_or(String::new(), |x| x.to_string())
                )?;
            }
            md.push('\n');
        }
    }
    ctx.write("lmi", &md, &csv)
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

    #[test]
    fn convergence_time_by_hand() {
        let rows = [
            (0, 0, 1.0, 0.0),
            (1, 0, 0.05, 0.0),
            (2, 0, 0.2, 0.0),
            (3, 0, 0.01, 0.0),
            (4, 0, 0.0, 0.0),
        ];
        // The last step at or above 0.1 is 2: converged from step 3, 1.5 s.
        assert_eq!(convergence_time(&rows, 0.5, 0.1), Some(1.5));
        assert_eq!(convergence_time(&rows, 0.5, 2.0), Some(0.0));
        assert_eq!(convergence_time(&rows, 0.5, 0.001), Some(2.0));
        // Still at or above the tolerance at the last step: never converged.
        assert_eq!(convergence_time(&rows, 0.5, 0.0), None);
        assert_eq!(mean_sd(&[1.0, 3.0]), (2.0, 1.0));
    }
}
