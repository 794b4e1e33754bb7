//! `network`: the paper scenario in real time across two emulated hosts, at link delays of 0,
//! 10, 50 and 100 ms and losses of 0, 5 and 20%, beside Table 2's modelled sample delays of 1,
//! 5 and 10 on one host (also in real time): does the controller tolerate a real network's
//! delay as well as the modelled one?
//!
//! A link's delay is not a sample delay: a sample that crosses late is used one or more steps
//! later than it was taken (Ts = 50 ms, so 100 ms is about two samples more), and a lost one
//! leaves its receiver holding the last sample it has (counted as `samples_missing`).

use anyhow::Result;
use serde_json::Value;

use common::eval::stats::Estimate;

use super::verdicts::{Comparison, Family, Side};
use super::{cell, estimate, Case, Ctx, Member, Report, Runtime};
use common::eval::compare::{Method, DEFAULT_MARGIN};

/// The link delays (ms) and losses (%) of the experiment.
pub const LINK_DELAYS_MS: [u32; 4] = [0, 10, 50, 100];
/// The link losses (%) of the experiment.
pub const LINK_LOSSES_PCT: [u32; 3] = [0, 5, 20];
/// Table 2's modelled sample delays, on one host.
pub const SAMPLE_DELAYS: [u32; 3] = [1, 5, 10];

/// The `netem` words of a link (none for an ideal one).
pub fn netem(delay_ms: u32, loss_pct: u32) -> Option<String> {
    (delay_ms > 0 || loss_pct > 0).then(|| format!("delay {delay_ms}ms loss {loss_pct}%"))
}

/// The experiment's cases: the modelled delays first, then every link, delay-major.
fn cases() -> Vec<Case> {
    let mut cases: Vec<Case> = SAMPLE_DELAYS
        .iter()
        .map(|d| {
            let mut c = Case::new(
                format!("sample-delay-{d}"),
                &[&format!("delay.samples={d}")],
            );
            c.runtime.realtime = true;
            c
        })
        .collect();
    for d in LINK_DELAYS_MS {
        for p in LINK_LOSSES_PCT {
            let mut c = Case::new(format!("link-{d}ms-{p}pct"), &[]);
            c.runtime = Runtime {
                realtime: true,
                hosts: Some(2),
                netem: netem(d, p),
            };
            cases.push(c);
        }
    }
    cases
}

/// What a member's records say of the network and of the samples its robots went without.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
struct Traffic {
    /// Edge samples sent across hosts.
    sent: f64,
    /// Of those, lost on the link.
    lost: f64,
    /// Mean over crossing edges of the median latency (ms); NaN without crossing edges.
    latency_median_ms: f64,
    /// Largest 99th percentile latency of any crossing edge (ms).
    latency_p99_ms: f64,
    /// Neighbour terms that used a held sample, summed over robots.
    missing: f64,
    /// Telemetry that came after its step was written (the coordinator's late count).
    late: f64,
}

impl Traffic {
    /// From a run's `summary.json` (its `network` section, absent on one host).
    fn of(summary: &Value) -> Self {
        let edges = summary["network"]["edges"].as_array();
        let sum = |f: &str| {
            edges
                .into_iter()
                .flatten()
                .filter_map(|e| e[f].as_f64())
                .sum::<f64>()
        };
        let medians: Vec<f64> = edges
            .into_iter()
            .flatten()
            .filter_map(|e| e["latency_median_ms"].as_f64())
            .collect();
        let missing = summary["agents"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|a| a["counters"]["samples_missing"].as_f64())
            .sum();
        Self {
            sent: sum("sent"),
            lost: sum("lost"),
            latency_median_ms: if medians.is_empty() {
                f64::NAN
            } else {
                medians.iter().sum::<f64>() / medians.len() as f64
            },
            latency_p99_ms: edges
                .into_iter()
                .flatten()
                .filter_map(|e| e["latency_p99_ms"].as_f64())
                .fold(f64::NAN, f64::max),
            missing,
            late: summary["run"]["late_acks"].as_f64().unwrap_or(f64::NAN),
        }
    }

    /// A member's traffic (NaN-filled if its summary cannot be read).
    fn of_member(m: &Member) -> Self {
        std::fs::read(m.dir.join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
            .map_or(
                Self {
                    sent: f64::NAN,
                    lost: f64::NAN,
                    latency_median_ms: f64::NAN,
                    latency_p99_ms: f64::NAN,
                    missing: f64::NAN,
                    late: f64::NAN,
                },
                |v| Self::of(&v),
            )
    }
}

/// A mean over a case's members, NaN members left out (a one-host case has no latency).
fn mean_finite(values: impl Iterator<Item = f64>) -> Option<Estimate> {
    Estimate::of(&values.filter(|v| v.is_finite()).collect::<Vec<_>>())
}

/// Runs the experiment and writes `network.md`, `network.csv` and `network.png`.
pub(super) fn network(ctx: &Ctx<'_>) -> Result<bool> {
    if ctx.args.in_process {
        anyhow::bail!(common::io::exit::BadInput(
            "the network experiment runs over processes and hosts: drop --in-process".into()
        ));
    }
    let cases = cases();
    let Some(done) = ctx.run_cases(&cases)? else {
        return Ok(false);
    };
    let mut report = Report::new(format!(
        "The paper scenario in real time: on one host with Table 2's modelled sample delays, and across two emulated hosts (robots 1-2 and 3-4, the coordinator with host 0) with the link delayed and lossy as netem would make it (applied by the bridges: `common::sim::link`; sample delay 1 on every link case). Missing: neighbour terms that used a held sample, all robots; late: telemetry after its step was written. {}\n\n",
        ctx.provenance()
    ));
    let header = [
        "case",
        "mean RMSE d1",
        "mean RMSE d2",
        "tail max abs(d1)",
        "samples lost (%)",
        "latency median (ms)",
        "latency p99 max (ms)",
        "missing",
        "late",
    ];
    let rows: Vec<Vec<String>> = cases
        .iter()
        .zip(&done)
        .map(|(c, m)| row(&c.label, m))
        .collect();
    report.table(&header, &rows);
    report.text(
        "\nEach case against the ideal link across hosts (link-0ms-0pct), and the ideal link against one host (sample-delay-1): mean RMSE of d1 and d2.\n\n",
    );
    let ideal = 3;
    let mut family = Family::new(
        "network: each case against the ideal link across hosts",
        DEFAULT_MARGIN,
    );
    for i in (0..cases.len()).filter(|&i| i != ideal) {
        let (a, b) = if i == 0 { (i, ideal) } else { (ideal, i) };
        for (metric, k) in [("mean RMSE d1", 0), ("mean RMSE d2", 1)] {
            let side = |c: usize| Side::of(&cases[c].label, &done[c], |m| m.rmse_d(k));
            family.push(Comparison::new("", metric, Method::T, side(a), side(b)));
        }
    }
    report.family(&family.decide());
    let first = cases.iter().map(|c| c.label.clone()).zip(&done);
    ctx.d1_figure("network", "by network", first);
    report.members_of(&done);
    ctx.write("network", &report)?;
    Ok(true)
}

/// One case's row of the table.
fn row(label: &str, members: &[Member]) -> Vec<String> {
    let traffic: Vec<Traffic> = members.iter().map(Traffic::of_member).collect();
    let of = |f: fn(&Traffic) -> f64| mean_finite(traffic.iter().map(f));
    vec![
        label.to_string(),
        cell(estimate(members, |m| m.rmse_d(0)), 4),
        cell(estimate(members, |m| m.rmse_d(1)), 4),
        cell(estimate(members, Member::tail_d1), 4),
        cell(
            of(|t| {
                if t.sent > 0.0 {
                    100.0 * t.lost / t.sent
                } else {
                    f64::NAN
                }
            }),
            1,
        ),
        cell(of(|t| t.latency_median_ms), 1),
        cell(of(|t| t.latency_p99_ms), 1),
        cell(of(|t| t.missing), 0),
        cell(of(|t| t.late), 0),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_link_and_every_modelled_delay_is_a_case() {
        let c = cases();
        assert_eq!(c.len(), 3 + 4 * 3);
        assert_eq!(c[0].sets, ["delay.samples=1"]);
        assert!(c[0].runtime.realtime && c[0].runtime.hosts.is_none());
        assert_eq!(c[3].label, "link-0ms-0pct");
        assert_eq!(
            c[3].runtime,
            Runtime {
                realtime: true,
                hosts: Some(2),
                netem: None
            }
        );
        assert_eq!(c[14].label, "link-100ms-20pct");
        assert_eq!(c[14].runtime.netem.as_deref(), Some("delay 100ms loss 20%"));
        for spec in c.iter().filter_map(|c| c.runtime.netem.as_ref()) {
            common::sim::link::LinkSpec::parse(spec).expect("netem words parse");
        }
    }

    #[test]
    fn traffic_from_a_summary_by_hand() {
        let v: Value = serde_json::from_str(
            r#"{"run": {"late_acks": 3},
                "agents": [{"counters": {"samples_missing": 4}},
                           {"counters": {"samples_missing": 6}}],
                "network": {"edges": [
                    {"sent": 100, "lost": 5, "latency_median_ms": 10.0, "latency_p99_ms": 30.0},
                    {"sent": 100, "lost": 15, "latency_median_ms": 20.0, "latency_p99_ms": 25.0}]}}"#,
        )
        .unwrap();
        let t = Traffic::of(&v);
        assert_eq!(
            t,
            Traffic {
                sent: 200.0,
                lost: 20.0,
                latency_median_ms: 15.0,
                latency_p99_ms: 30.0,
                missing: 10.0,
                late: 3.0,
            }
        );
        // One host: no network section, no latency.
        let one: Value =
            serde_json::from_str(r#"{"run": {"late_acks": 0}, "agents": []}"#).unwrap();
        let t = Traffic::of(&one);
        assert!(t.latency_median_ms.is_nan() && t.latency_p99_ms.is_nan());
        assert_eq!((t.sent, t.lost, t.missing, t.late), (0.0, 0.0, 0.0, 0.0));
    }
}
