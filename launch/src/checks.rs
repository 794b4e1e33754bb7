//! `launch check-graph` and `launch check-lmi`: what a scenario's graph and Theorem 5.1 allow, before a run.

use anyhow::{Context, Result};
use std::process::ExitCode;

use crate::cli::CheckArgs;
use common::io::scenario::Scenario;
use common::math::theorem::check_feasibility;
use common::RobotId;

pub(crate) fn check_graph(s: &Scenario, trim: usize) -> Result<ExitCode> {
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

pub(crate) fn check_lmi(a: CheckArgs) -> Result<ExitCode> {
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
    reports: &[(RobotId, common::State, common::math::theorem::Feasibility)],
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
