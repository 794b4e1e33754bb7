//! Experiments on the method's design: Theorem 5.1 offline, the re-solve rule, and how much of
//! the loop the theorem's polytope covers.

use anyhow::Result;

use common::eval::certificate::CertificateReport;
use common::RobotId;

use super::{cell, estimate, Case, Ctx, Member, Report};

/// Theorem 5.1 offline at each robot's initial consensus error (of each ensemble member):
/// feasible how often, and lambda, by delay `e` and input bound `v_max`.
pub(super) fn lmi(ctx: &Ctx<'_>) -> Result<()> {
    let delays = [1usize, 2, 5, 10, 20, 50];
    let bounds = [5.0, 20.0, 100.0];
    let base = ctx.scenario(&[])?;
    let mut header = vec!["v_max".to_string(), "e".into()];
    header.extend((1..=base.robots()).map(|l| format!("robot {l}")));
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut rows = Vec::new();
    let n = ctx.n();
    for v_max in bounds {
        for e in delays {
            let case = Case::new(
                format!("lmi-{v_max}-{e}"),
                &[&format!("mpc.v_max={v_max}"), &format!("mpc.history={e}")],
            );
            let members = (0..n)
                .map(|k| ctx.scenario(&ctx.member_sets(&case, k)?))
                .collect::<Result<Vec<_>>>()?;
            let mut row = vec![v_max.to_string(), e.to_string()];
            for l in (0..base.robots()).map(RobotId::from_index) {
                let mut lambdas = Vec::new();
                for s in &members {
                    let f = common::math::mpc::check_feasibility(
                        &s.vertices(l),
                        &s.theorem_params(),
                        s.initial_state(l),
                        e,
                        e,
                    )?;
                    if f.feasible {
                        lambdas.push(f.lambda.unwrap_or(0.0));
                    }
                }
                row.push(match (lambdas.len(), n) {
                    (0, 1) => "infeasible".into(),
                    (1, 1) => format!("{:.4}", lambdas[0]),
                    (0, _) => format!("0/{n}"),
                    (k, _) => format!(
                        "{k}/{n}: {}",
                        cell(common::eval::stats::Estimate::of(&lambdas), 4)
                    ),
                });
            }
            rows.push(row);
        }
    }
    let what = if n > 1 {
        format!("feasible in how many of {n} initial errors (jittered as the ensembles' are), and lambda (the bound on the cost) over the feasible ones")
    } else {
        "feasible, and lambda (the bound on the cost)".into()
    };
    let mut report = Report::new(format!(
        "Theorem 5.1 at each robot's initial consensus error: {what}, by delay e and input bound v_max.\n\n"
    ));
    report.table(&header, &rows);
    ctx.write("lmi", &report)
}

/// The triggered re-solve and the offline sets against solving every step.
pub(super) fn resolve(ctx: &Ctx<'_>) -> Result<bool> {
    let cases = [
        Case::new("every-step", &["mpc.resolve=every_step"]),
        Case::new("triggered", &["mpc.resolve=triggered"]),
        Case::new("offline", &["mpc.resolve=offline"]),
    ];
    let Some(done) = ctx.run_cases(&cases)? else {
        return Ok(false);
    };
    let header = [
        "re-solve",
        "solves",
        "steps outside every offline set",
        "mean RMSE d1",
        "mean RMSE d2",
        "tail max abs(d1)",
    ];
    let rows: Vec<Vec<String>> = ["every step", "triggered", "offline"]
        .iter()
        .zip(&done)
        .map(|(label, m)| {
            let outside = |m: &Member| m.summary.sdp.fallback as f64;
            vec![
                label.to_string(),
                cell(estimate(m, |m| m.summary.sdp.solves as f64), 0),
                match *label {
                    "offline" => cell(estimate(m, outside), 1),
                    _ => "-".into(),
                },
                cell(estimate(m, |m| m.rmse_d(0)), 4),
                cell(estimate(m, |m| m.rmse_d(1)), 4),
                cell(estimate(m, Member::tail_d1), 4),
            ]
        })
        .collect();
    let mut report = Report::new(format!(
        "The triggered re-solve (`mpc.resolve = \"triggered\"`: keep the last gain while the state stays in its certified set) and the offline sets (`mpc.resolve = \"offline\"`: nested invariant sets computed before the run, the innermost one holding the history applied, the fallback gain outside them) against solving Theorem 5.1 every step. (What they save in time is a benchmark's to say, not a table's: `launch bench`, and the README's performance table.) {}\n\n",
        ctx.provenance()
    ));
    report.table(&header, &rows);
    report.text("\nTriggered against every step:\n\n");
    report.headline_verdicts(&done[1], &done[0], "triggered", "every step");
    report.text("\nOffline against every step:\n\n");
    report.headline_verdicts(&done[2], &done[0], "offline", "every step");
    ctx.write("resolve", &report)?;
    Ok(true)
}

/// Coverage of the loop by Theorem 5.1's polytope, with `v2`'s divisor learned (the paper's)
/// and kept in the certified range.
pub(super) fn certificate(ctx: &Ctx<'_>) -> Result<bool> {
    let cases = [
        Case::new("learned", &["control.certify_gain=false"]),
        Case::new("certified", &["control.certify_gain=true"]),
    ];
    let Some(done) = ctx.run_cases(&cases)? else {
        return Ok(false);
    };
    let share = |f: fn(&CertificateReport) -> u64| {
        move |m: &Member| {
            m.summary
                .certificate
                .as_ref()
                .map_or(f64::NAN, |c| 100.0 * f(c) as f64 / c.steps.max(1) as f64)
        }
    };
    let header = [
        "v2 divided by",
        "gain in polytope (% of steps)",
        "delayed-term bound held (%)",
        "both (%)",
        "input-gain ratio seen",
        "mean RMSE d1",
        "mean RMSE d2",
        "tail max abs(d1)",
    ];
    let rows: Vec<Vec<String>> = ["k_hat (paper)", "k_hat kept in the certified range"]
        .iter()
        .zip(&done)
        .map(|(label, m)| {
            let range = m
                .iter()
                .filter_map(|m| m.summary.certificate.as_ref())
                .fold([f64::INFINITY, f64::NEG_INFINITY], |acc, c| {
                    c.robots.iter().fold(acc, |a, r| {
                        r.gain_ratio.map_or(a, |g| [a[0].min(g[0]), a[1].max(g[1])])
                    })
                });
            vec![
                label.to_string(),
                cell(estimate(m, share(|c| c.gain_covered)), 1),
                cell(estimate(m, share(|c| c.delayed_covered)), 1),
                cell(estimate(m, share(|c| c.steps_covered)), 1),
                format!("{:.3}-{:.3}", range[0], range[1]),
                cell(estimate(m, |m| m.rmse_d(0)), 4),
                cell(estimate(m, |m| m.rmse_d(1)), 4),
                cell(estimate(m, Member::tail_d1), 4),
            ]
        })
        .collect();
    let mut report = Report::new(format!(
        "Does Theorem 5.1's polytope hold the loop that runs (`common/src/eval/certificate.rs`)? Input gain: the true discrete gain over the number `v2` is divided by must lie in `mpc.gamma_scales` = [0.8, 1.2]. Delayed term: what the nominal model leaves unexplained must be no larger than `x_e |d(u-e)|` (necessary for coverage). The paper divides by the learned `k_hat`; `control.certify_gain` keeps the divisor in the range where every gain within the prior (+-20%) stays in the polytope. {}\n\n",
        ctx.provenance()
    ));
    report.table(&header, &rows);
    report.text("\n");
    report.headline_verdicts(&done[1], &done[0], "certified", "learned");
    ctx.write("certificate", &report)?;
    Ok(true)
}
