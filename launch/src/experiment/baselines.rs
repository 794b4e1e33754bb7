//! What the learning buys and what the MPC buys: every feed-forward with every feedback, with
//! and without the forcing that only the learning can cancel.

use anyhow::Result;
use std::path::{Path, PathBuf};

use common::io::scenario::Scenario;
use common::{RobotId, State};

use super::verdicts::{Comparison, Family, Side};
use super::{cell, estimate, Case, Ctx, Member, Report};
use common::eval::compare::{Method, DEFAULT_MARGIN};

const FEEDFORWARDS: [&str; 3] = ["learned", "nominal", "none"];
const FEEDBACKS: [&str; 4] = ["theorem51", "standard_mpc", "lqr", "sliding_mode"];
const FORCING: [(&str, &[&str]); 2] = [("on", &[]), ("off", &["plant.forcing_amplitude=0"])];

/// `|d1|` below this for good counts as converged.
const CONVERGED_TOL: f64 = 0.1;

/// The cases, in the order `at` indexes them: forcing, then feed-forward, then feedback.
fn cases() -> Vec<Case> {
    let mut cases = Vec::new();
    for (forcing, extra) in FORCING {
        for ff in FEEDFORWARDS {
            for fb in FEEDBACKS {
                let mut sets = vec![
                    format!("control.feedforward={ff}"),
                    format!("control.feedback={fb}"),
                ];
                sets.extend(extra.iter().map(|s| s.to_string()));
                cases.push(Case {
                    label: format!("forcing-{forcing}-{ff}-{fb}"),
                    sets,
                    script: None,
                    runtime: Default::default(),
                    per_member: Vec::new(),
                });
            }
        }
    }
    cases
}

/// The members of one cell of the factorial.
fn at(done: &[Vec<Member>], forcing: usize, ff: usize, fb: usize) -> &[Member] {
    &done[(forcing * FEEDFORWARDS.len() + ff) * FEEDBACKS.len() + fb]
}

/// The factorial experiment.
pub(super) fn baselines(ctx: &Ctx<'_>) -> Result<bool> {
    let Some(done) = ctx.run_cases(&cases())? else {
        return Ok(false);
    };
    let mut report = Report::new(format!(
        "Every feed-forward `v1` with every feedback `v2`, with the paper's forcing 62.5 cos(1.29 t) and without it. Converged: every robot's abs(d1) below {CONVERGED_TOL} from then to the end (runs that converged, and their median time). {}\n\n",
        ctx.provenance()
    ));
    factorial_table(&mut report, &done);
    verdict_tables(&mut report, &done);
    figures(ctx, &done);
    report.members_of(&done);
    ctx.write("baselines", &report)?;
    Ok(true)
}

/// Every cell of the factorial: convergence, consensus error, command.
fn factorial_table(report: &mut Report, done: &[Vec<Member>]) {
    let header = [
        "forcing",
        "feed-forward",
        "feedback",
        "converged",
        "mean RMSE d1",
        "mean RMSE d2",
        "mean RMS v",
        "tail max abs(d1)",
    ];
    let mut rows = Vec::new();
    for (fi, (forcing, _)) in FORCING.iter().enumerate() {
        for (ffi, ff) in FEEDFORWARDS.iter().enumerate() {
            for (fbi, fb) in FEEDBACKS.iter().enumerate() {
                let m = at(done, fi, ffi, fbi);
                rows.push(vec![
                    forcing.to_string(),
                    ff.to_string(),
                    fb.to_string(),
                    converged(m),
                    cell(estimate(m, |m| m.rmse_d(0)), 4),
                    cell(estimate(m, |m| m.rmse_d(1)), 4),
                    cell(estimate(m, Member::rms_v), 1),
                    cell(estimate(m, Member::tail_d1), 4),
                ]);
            }
        }
    }
    report.table(&header, &rows);
}

/// What the learning buys (the same feedback, another feed-forward) and what the feedback buys
/// (the same feed-forward, another feedback), on mean RMSE d1: two families, each a table of
/// verdicts and the differences behind them.
fn verdict_tables(report: &mut Report, done: &[Vec<Member>]) {
    let d1 = |m: &Member| m.rmse_d(0);
    let compare = |context: String, a: Side, b: Side| {
        Comparison::new(&context, "mean RMSE d1", Method::T, a, b)
    };
    // Feed-forward pairs (indices into FEEDFORWARDS) and feedback pairs (into FEEDBACKS).
    let ff_pairs = [(0, 1), (0, 2), (1, 2)];
    let fb_pairs = [(0, 1), (0, 2), (1, 2), (0, 3)];
    let mut learning = Family::new("baselines: what the feed-forward buys", DEFAULT_MARGIN);
    for (fi, (forcing, _)) in FORCING.iter().enumerate() {
        for (fbi, fb) in FEEDBACKS.iter().enumerate() {
            for (x, y) in ff_pairs {
                let side = |ff: usize| Side::of(FEEDFORWARDS[ff], at(done, fi, ff, fbi), d1);
                learning.push(compare(format!("{forcing} / {fb}"), side(x), side(y)));
            }
        }
    }
    let mut feedback = Family::new("baselines: what the feedback buys", DEFAULT_MARGIN);
    for (fi, (forcing, _)) in FORCING.iter().enumerate() {
        for (ffi, ff) in FEEDFORWARDS.iter().enumerate() {
            for (x, y) in fb_pairs {
                let side = |fb: usize| Side::of(FEEDBACKS[fb], at(done, fi, ffi, fb), d1);
                feedback.push(compare(format!("{forcing} / {ff}"), side(x), side(y)));
            }
        }
    }
    let (learning, feedback) = (learning.decide(), feedback.decide());
    let rows = |d: &super::verdicts::Decided, outer: &[&str], per: usize| -> Vec<Vec<String>> {
        d.decisions
            .chunks(per)
            .map(|chunk| {
                let mut row: Vec<String> = chunk[0]
                    .comparison
                    .context
                    .split(" / ")
                    .map(String::from)
                    .collect();
                row.extend(chunk.iter().map(|c| c.words()));
                debug_assert_eq!(row.len(), outer.len());
                row
            })
            .collect()
    };
    report.text("\nWhat the feed-forward buys (mean RMSE d1, the same feedback; paired):\n\n");
    let header = [
        "forcing",
        "feedback",
        "learned vs nominal",
        "learned vs none",
        "nominal vs none",
    ];
    report.part(
        "feedforward",
        &header,
        &rows(&learning, &header, ff_pairs.len()),
    );
    report.text("\n");
    report.family(&learning);
    report.text("\nWhat the feedback buys (mean RMSE d1, the same feed-forward; paired):\n\n");
    let header = [
        "forcing",
        "feed-forward",
        "theorem51 vs standard_mpc",
        "theorem51 vs lqr",
        "standard_mpc vs lqr",
        "theorem51 vs sliding_mode",
    ];
    report.part(
        "feedback",
        &header,
        &rows(&feedback, &header, fb_pairs.len()),
    );
    report.text("\n");
    report.family(&feedback);
}

/// `k/N` runs converged, and the median time of those that did.
fn converged(members: &[Member]) -> String {
    let mut t: Vec<f64> = members
        .iter()
        .filter_map(|m| m.converged_s(CONVERGED_TOL))
        .collect();
    if t.is_empty() {
        return format!("0/{}", members.len());
    }
    t.sort_by(f64::total_cmp);
    format!(
        "{}/{}, {:.2} s",
        t.len(),
        members.len(),
        common::eval::metrics::median(&t).unwrap_or(f64::NAN)
    )
}

/// The presets' consensus errors (forcing on, first run), the proposed controller's phase
/// portrait and its Lyapunov-Krasovskii functional.
fn figures(ctx: &Ctx<'_>, done: &[Vec<Member>]) {
    let presets = [
        ("proposed", 0, 0),
        ("standard_mpc", 1, 1),
        ("lqr", 1, 2),
        ("sliding_mode", 1, 3),
    ];
    let runs: Vec<(String, Vec<PathBuf>)> = presets
        .iter()
        .map(|(name, ff, fb)| {
            let members = at(done, 0, *ff, *fb).iter().map(|m| m.dir.clone());
            (name.to_string(), members.collect())
        })
        .collect();
    let proposed = &done[0][0].dir;
    let figures = crate::plots::compare_runs(
        &ctx.out.join("baselines.png"),
        "Consensus error d_l1 by preset (forcing on)",
        "d1",
        "d_l1 (m)",
        &runs,
    )
    .and_then(|()| crate::plots::phase_portrait(proposed, &ctx.out.join("phase.png")))
    .and_then(|()| lyapunov_figure(proposed, &ctx.out.join("lyapunov.png")));
    if let Err(e) = figures {
        tracing::warn!("no baselines figures: {e:#}");
    }
}

/// The Lyapunov-Krasovskii functional of Theorem 5.1 along a run (the paper's Figures 17-18):
/// for each robot, the first solution found along its recorded consensus error is kept, and
/// `V(u) = d(u)' A^-1 d(u) + sum_k d(u-k)' B^-1 d(u-k)` (k = 1..e) is evaluated with it at every
/// step. Inside the certified set `V <= 1`; its decrease shows the certificate at work. Drawn as
/// log10 V.
fn lyapunov_figure(dir: &Path, out: &Path) -> Result<()> {
    use common::math::theorem::{solve_theorem, Invariance};
    let s = Scenario::load(&dir.join("scenario.toml"), &[])?;
    let rows = super::read_rows(&dir.join("trajectory.csv"))?;
    let e = s.mpc_history();
    let params = s.theorem_params();
    let mut series = Vec::new();
    for l in 0..s.robots() {
        let d: Vec<State> = rows
            .iter()
            .filter(|r| r.robot == l)
            .map(|r| State::new(r.d[0], r.d[1]))
            .collect();
        // history[0] = d(u), history[k] = d(u - k); before the start, d(0).
        let history =
            |u: usize| -> Vec<State> { (0..=e).map(|k| d[u.saturating_sub(k)]).collect() };
        let vertices = s.vertices(RobotId::from_index(l));
        let first = (0..d.len()).find_map(|u| {
            solve_theorem(&vertices, &params, Invariance::History(&history(u)))
                .ok()
                .flatten()
                .and_then(|o| o.solution)
                .map(|sol| (u, sol))
        });
        let Some((from, sol)) = first else {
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
        out,
        "Lyapunov-Krasovskii functional of Theorem 5.1 along the run",
        "log10 V",
        "log10 V(u) of the first run of the proposed controller, per robot, with the first Theorem 5.1 solution found along its recorded consensus error (the step it was solved at in the legend); inside the certified set V <= 1 (log10 V <= 0), and a decrease shows the certificate at work (the paper's Figures 17-18).",
        &series,
    )
}
