//! A run in this process (`--in-process`): every robot stepped by `common::sim::runner`,
//! the records streamed as they come, the summary and plots at the end.

use anyhow::{Context, Result};
use std::ops::ControlFlow;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::plan::Plan;
use crate::plots::draw_plots;
use crate::progress_bar;
use common::io::exit::BadInput;
use common::io::record::{RunInfo, RunLog, RunMode};
use common::security::attack::AttackScript;
use common::sim::runner::run_in_process;

/// Carries out `p` here, with the script already loaded: records, summary and plots in `p.dir`.
pub(crate) fn run_here(
    p: &Plan<'_>,
    script: Option<&AttackScript>,
    stop: &AtomicBool,
) -> Result<ExitCode> {
    let (s, dir) = (p.s, p.dir);
    let rows = s.steps().saturating_mul(s.robots() as u64);
    if rows > common::limits::MAX_IN_PROCESS_ROWS {
        anyhow::bail!(BadInput(format!(
            "--in-process keeps every row in memory: {rows} rows (steps x robots) is more than \
             {}; run it over processes, which streams them",
            common::limits::MAX_IN_PROCESS_ROWS
        )));
    }
    let t0 = Instant::now();
    let mut run_log = RunLog::create(Some(dir), s, script, RunMode::InProcess, t0)
        .context("creating trajectory.csv")?;
    let bar = if p.verbose {
        progress_bar(s.steps())
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut io_error = None;
    let out = run_in_process(&s.run_params()?, script, |p| {
        let recorded = run_log
            .step(p.rows)
            .and_then(|()| run_log.checkpoint(p.done, Vec::new));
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
        ..run_log.info(out.metrics.steps)
    };
    let summary = run_log.finish(s, &out.reports, info, None)?;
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
