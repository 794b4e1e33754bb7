//! `launch replay RUN_DIR [--robot L] [--set KEY=VALUE]... [--out DIR]`: a recorded run's
//! robots through their controller sides again, open loop (`recorder::counterfactual`), from
//! `messages.mcap`. Writes `replay.csv` (what each robot would have decided, step by step) and
//! `summary.json` (per robot: the first departing step, the guards' counters, the MPC's
//! statistics), and says, per robot, whether the decisions are the recording bit for bit or
//! from which step they depart.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use common::io::atomic::write_replacing;
use common::io::exit::BadInput;
use common::io::scenario::Scenario;
use common::security::auth::{RunKey, Signer};
use common::sim::robot::RobotNode;
use common::RobotId;

/// `launch replay` arguments.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recorded run's directory (holds `messages.mcap`, `scenario.toml`, `run.key`).
    dir: PathBuf,
    /// Replay only this robot (1-based); default every robot.
    #[arg(long)]
    robot: Option<usize>,
    /// Override a scenario field for the replay, e.g. `--set security.plausibility=false`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Where `replay.csv` goes (default: `replay/` in the run directory).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Replays and reports; exit 0 whether or not the decisions differ (that is the answer).
pub fn run(a: ReplayArgs) -> Result<ExitCode> {
    let mcap = a.dir.join(recorder::capture::FILE);
    let bytes = std::fs::read(&mcap).map_err(|e| {
        BadInput(format!(
            "{}: {e} (record a run with `launch run --record`)",
            mcap.display()
        ))
    })?;
    let s = Scenario::load(&a.dir.join("scenario.toml"), &a.overrides)?;
    let robots: Vec<RobotId> = match a.robot {
        Some(l) if l == 0 || l > s.robots() => {
            bail!(BadInput(format!(
                "--robot {l} is not a robot of this run (1..={})",
                s.robots()
            )))
        }
        Some(l) => vec![RobotId::from_index(l - 1)],
        None => (0..s.robots()).map(RobotId::from_index).collect(),
    };
    // The recording's key checks its telemetry always, its samples' tags when the replayed
    // robots authenticate.
    let path = a.dir.join("run.key");
    let run_key = RunKey::from_bytes(
        common::io::keys::read(&path)
            .map_err(|e| BadInput(format!("{e}: the recorded tags cannot be checked")))?,
    );
    let key = s.security.authenticate.then_some(&run_key);
    let graph = s.graph()?;
    let mut csv = String::from("step,robot,v1,v2,v,d1,d2,mpc,flags\n");
    let mut summary = Vec::new();
    for l in robots {
        let robot_key = run_key.control_key(Signer::Robot(l));
        let rec = recorder::read::robot_recording(&bytes, l, &robot_key)
            .with_context(|| format!("reading {}", mcap.display()))?;
        check_tags(&mcap, l, &rec.tags)?;
        let node = RobotNode::new(&s.robot_params(l), &graph)?.with_key(key);
        summary.push(replay_robot(&s, node, &rec, &mut csv));
    }
    let out = a.out.unwrap_or_else(|| a.dir.join("replay"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    write_replacing(&out.join("replay.csv"), csv.as_bytes())?;
    let summary = serde_json::json!({ "overrides": a.overrides, "robots": summary });
    write_replacing(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    println!(
        "decisions: {}; counters and MPC statistics: {}",
        out.join("replay.csv").display(),
        out.join("summary.json").display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Refuses a recording whose telemetry for robot `l` was altered (a replay of it would answer
/// for a run that never happened); warns of messages whose tags JSON cannot carry.
fn check_tags(mcap: &std::path::Path, l: RobotId, tags: &recorder::read::TagCheck) -> Result<()> {
    if let Some(first) = tags.refused.first() {
        bail!(BadInput(format!(
            "{}: {l}'s telemetry does not verify at {} step(s), the first {first}: the recording \
             was altered after the run (its tags are under the run's key, run.key)",
            mcap.display(),
            tags.refused.len()
        )));
    }
    if let Some(first) = tags.unverifiable.first() {
        tracing::warn!(
            "{l}: {} telemetry message(s) held NaN or an infinity, which JSON writes as null: \
             their tags cannot be checked (the first at step {first})",
            tags.unverifiable.len()
        );
    }
    Ok(())
}

/// Replays `node` from `rec`, appends its decisions to `csv`, says whether they are the
/// recording's (commands, consensus error, flags, MPC status), and returns its part of the
/// summary.
fn replay_robot(
    s: &Scenario,
    mut node: RobotNode,
    rec: &recorder::read::RobotRecording,
    csv: &mut String,
) -> serde_json::Value {
    let l = node.id();
    let outputs = recorder::counterfactual::replay(&mut node, rec, s.steps());
    let mut first_difference = None;
    for (u, o) in &outputs {
        let c = &o.control;
        let _ = writeln!(
            csv,
            "{},{},{:?},{:?},{:?},{:?},{:?},{:?},{}",
            u.0,
            l.number(),
            c.v1,
            c.v2,
            c.v,
            o.d[0],
            o.d[1],
            c.mpc,
            o.flags
        );
        let row = &rec.rows[&u.0];
        let same = [c.v1, c.v2, c.v, o.d[0], o.d[1]]
            .iter()
            .zip(row.input.iter().chain(&row.d))
            .all(|(a, b)| a.to_bits() == b.to_bits())
            && o.flags == row.flags
            && c.mpc as u8 == row.mpc;
        if !same && first_difference.is_none() {
            first_difference = Some(u.0);
        }
    }
    match first_difference {
        None => println!(
            "{l}: {} steps replayed, the same decisions as recorded, bit for bit",
            outputs.len()
        ),
        Some(u) => println!(
            "{l}: {} steps replayed, departs from the recording at step {u} ({:.2} s)",
            outputs.len(),
            u as f64 * s.run.ts_s
        ),
    }
    let report = common::sim::runner::node_report(&node, Default::default());
    serde_json::json!({
        "robot": l.number(),
        "steps": outputs.len(),
        "telemetry_tags": rec.tags,
        "first_departure": first_difference,
        "counters": report.counters,
        "failed_by_status": report.failed_by_status,
        "mpc": common::sim::runner::node_mpc_stats(&node),
    })
}
