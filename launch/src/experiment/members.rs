//! One member's outputs as the experiments read them: its rows (from trajectory.csv, or from
//! the rows a slimmed swarm member keeps), its summary, and the per-member metrics.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

use common::eval::stats::Estimate;
use common::io::record::Summary;

/// One row of a run's trajectory, as the experiments read it.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub(super) struct Row {
    pub(super) step: u64,
    pub(super) robot: usize,
    pub(super) x: [f64; 2],
    pub(super) d: [f64; 2],
    pub(super) xi: f64,
    /// The step's `trace::flags` bits.
    pub(super) flags: u32,
}

/// What one run of a case left behind.
#[derive(Debug)]
pub(super) struct Member {
    pub(super) dir: PathBuf,
    /// The case's label.
    pub(super) case: String,
    /// Member index `k`.
    pub(super) member: usize,
    /// The start-offset seed of member `k` (`None` without an ensemble).
    pub(super) seed: Option<u64>,
    pub(super) summary: Summary,
    pub(super) rows: Vec<Row>,
    pub(super) ts_s: f64,
}

impl Member {
    /// Mean over robots of the RMSE of `d_i`.
    pub(super) fn rmse_d(&self, i: usize) -> f64 {
        let c = &self.summary.rmse.consensus;
        c.iter().map(|r| r[i]).sum::<f64>() / c.len().max(1) as f64
    }

    /// Largest `|d1|` of any robot over the tail window.
    pub(super) fn tail_d1(&self) -> f64 {
        self.summary
            .final_
            .tail_max_consensus
            .iter()
            .map(|r| r[0])
            .fold(0.0, f64::max)
    }

    /// Mean over robots of the RMS command.
    pub(super) fn rms_v(&self) -> f64 {
        let v = &self.summary.rms_input;
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }

    /// RMS of every robot's velocity prediction error `xi` from `from_s` on.
    pub(super) fn rms_xi(&self, from_s: f64) -> f64 {
        let from = (from_s / self.ts_s).round() as u64;
        rms(self
            .rows
            .iter()
            .filter(|r| r.step >= from && r.xi.is_finite())
            .map(|r| r.xi))
    }

    /// RMS of every robot's `d1` over steps `[from, to)`.
    pub(super) fn window_rms(&self, from: u64, to: u64) -> f64 {
        rms(self
            .rows
            .iter()
            .filter(|r| r.step >= from && r.step < to)
            .map(|r| r.d[0]))
    }

    /// First time after which every robot's `|d1|` stays below `tol` to the end.
    pub(super) fn converged_s(&self, tol: f64) -> Option<f64> {
        convergence_time(&self.rows, self.ts_s, tol)
    }
}

/// RMS of the values (NaN for none).
pub(super) fn rms(values: impl Iterator<Item = f64>) -> f64 {
    common::eval::metrics::rms(values).unwrap_or(f64::NAN)
}

/// First time after which every robot's `|d1|` stays below `tol` to the end (None: never).
pub(super) fn convergence_time(rows: &[Row], ts_s: f64, tol: f64) -> Option<f64> {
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
pub(super) fn estimate(members: &[Member], f: impl Fn(&Member) -> f64) -> Option<Estimate> {
    Estimate::of(&members.iter().map(f).collect::<Vec<_>>())
}

/// A table cell: `mean ± half-width`, or `-`.
pub(super) fn cell(e: Option<Estimate>, digits: usize) -> String {
    e.map_or("-".into(), |e| e.show(digits))
}

/// A slimmed member's trajectory rows as the experiments read them (postcard), in place of its
/// `trajectory.csv` ([`slim`]).
pub(super) const ROWS_FILE: &str = "rows.postcard";

/// Ensemble members of runs with at most this many robots (the paper's four) keep all their
/// records; of larger swarms only the first member of each case does ([`slim`]).
pub(super) const KEEP_ALL_UP_TO_ROBOTS: usize = 4;

/// Replaces a swarm member's trajectory by the rows the experiments read ([`ROWS_FILE`], about
/// a ninth of its size) and removes its plots once it has been read (the first member of each
/// case keeps its full records): a 64-robot run writes about 10 MB, and an ensemble of them
/// would fill a disk. Its command, scenario and summary stay.
pub(super) fn slim(dir: &Path, rows: &[Row]) -> Result<()> {
    let bytes = postcard::to_stdvec(rows).context("encoding the rows")?;
    common::io::atomic::write_atomic(&dir.join(ROWS_FILE), &bytes)?;
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name == "trajectory.csv"
            || [".png", ".svg", ".caption.md"]
                .iter()
                .any(|e| name.ends_with(e))
        {
            let _ = std::fs::remove_file(entry.path());
        }
    }
    Ok(())
}

/// Refuses a path that is not UTF-8 (a member's command names it).
pub(super) fn utf8(p: &Path) -> Result<&str> {
    p.to_str()
        .with_context(|| format!("{} is not UTF-8", p.display()))
}

pub(super) fn read_member(dir: &Path, ts_s: f64) -> Result<Member> {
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

pub(super) fn read_rows(path: &Path) -> Result<Vec<Row>> {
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
