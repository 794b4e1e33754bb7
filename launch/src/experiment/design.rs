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
                    let f = common::math::theorem::check_feasibility(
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
        format!("feasible in how many of {n} initial errors (the ensembles' starts, drawn in the start box), and lambda (the bound on the cost) over the feasible ones")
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
        "The triggered re-solve (`mpc.resolve = \"triggered\"`: keep the last gain while the state stays in its certified set) and the offline sets (`mpc.resolve = \"offline\"`: nested invariant sets computed before the run, the innermost one holding the history applied, the fallback gain outside them) against solving Theorem 5.1 every step. (What they save in time is a benchmark's to say, not a table's: `launch bench`, and docs/performance.md.) {}\n\n",
        ctx.provenance()
    ));
    report.table(&header, &rows);
    report.text("\nTriggered against every step:\n\n");
    report.headline_verdicts(&done[1], &done[0], "triggered", "every step");
    report.text("\nOffline against every step:\n\n");
    report.headline_verdicts(&done[2], &done[0], "offline", "every step");
    report.members_of(&done);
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
        "both necessary tests (at most, %)",
        "inside the polytope (exact, %)",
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
                cell(estimate(m, share(|c| c.exact_covered)), 1),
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
    let base = ctx.scenario(&[])?;
    report.text(&format!(
        "\nThe bounded-disturbance certificate (`common/src/math/rpi.rs`): an ellipsoid robust positively invariant for `d(u+1) = (alpha + g gamma F*) d(u) + w(u)`, `g` in [0.8, 1.2], `w` in the box `mpc.disturbance` = ({}, {}) (calibrated on a run that is not evaluated: docs/CERTIFICATE.md), `F*` the offline design's innermost gain. Premise: `g` in the range and `w` in the box at the step. Escapes: steps inside the ellipsoid, with the premise, whose successor is outside (a wrong certificate if any). Tail: the last {} s. {}\n\n",
        base.mpc.disturbance[0],
        base.mpc.disturbance[1],
        common::eval::metrics::tail_s(base.run.duration_s),
        ctx.provenance()
    ));
    let (header, rows) = rpi_rows(&done);
    report.part("rpi", &header, &rows);
    report.members_of(&done);
    ctx.write("certificate", &report)?;
    Ok(true)
}

/// The bounded-disturbance certificate per case and robot: premise, certified bounds against
/// the observed tail.
fn rpi_rows(done: &[Vec<Member>]) -> ([&'static str; 9], Vec<Vec<String>>) {
    let header = [
        "v2 divided by",
        "robot",
        "premise held (% of steps)",
        "certified bound abs(d1)",
        "tail max abs(d1)",
        "members with the tail within the bound",
        "certified bound abs(d2)",
        "tail max abs(d2)",
        "escapes",
    ];
    let mut rows = Vec::new();
    for (label, m) in ["k_hat (paper)", "k_hat kept in the certified range"]
        .iter()
        .zip(done)
    {
        let robots = m
            .first()
            .map_or(0, |m| m.summary.final_.tail_max_consensus.len());
        for l in 0..robots {
            let rpi = |m: &Member| {
                m.summary
                    .certificate
                    .as_ref()
                    .and_then(|c| c.robots.get(l))
                    .and_then(|r| r.rpi.clone().map(|x| (r.steps, x)))
            };
            let Some((_, first)) = m.first().and_then(rpi) else {
                continue;
            };
            let bound = first.bound.unwrap_or([f64::NAN; 2]);
            let tail = |i: usize| move |m: &Member| m.summary.final_.tail_max_consensus[l][i];
            let within = m
                .iter()
                .filter(|m| (0..2).all(|i| tail(i)(m) <= bound[i]))
                .count();
            let premise = |m: &Member| {
                rpi(m).map_or(f64::NAN, |(steps, r)| {
                    100.0 * r.steps_covered as f64 / steps.max(1) as f64
                })
            };
            let escapes: u64 = m.iter().filter_map(rpi).map(|(_, r)| r.escapes).sum();
            rows.push(vec![
                label.to_string(),
                (l + 1).to_string(),
                cell(estimate(m, premise), 1),
                format!("{:.4}", bound[0]),
                cell(estimate(m, tail(0)), 4),
                format!("{within} of {}", m.len()),
                format!("{:.3}", bound[1]),
                cell(estimate(m, tail(1)), 3),
                escapes.to_string(),
            ]);
        }
    }
    (header, rows)
}
