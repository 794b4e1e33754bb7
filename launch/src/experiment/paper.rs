//! The paper's Tables 2 and 3: delays, and the three fuzzy systems.

use anyhow::Result;

use super::verdicts::{Comparison, Family, Side};
use super::{cell, estimate, Case, Ctx, Member, Report};
use common::eval::compare::{Method, DEFAULT_MARGIN};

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

/// Our RMS of each state per robot beside the paper's table: rows a11 ... a42.
fn state_table(labels: &[&str], done: &[Vec<Member>], paper: &[[f64; 3]; 8]) -> Vec<Vec<String>> {
    paper
        .iter()
        .enumerate()
        .map(|(row, p)| {
            let (l, i) = (row / 2, row % 2);
            let mut cells = vec![format!("a{}{}", l + 1, i + 1)];
            for members in done {
                cells.push(cell(
                    estimate(members, |m| {
                        m.summary.rmse.state.get(l).map_or(f64::NAN, |r| r[i])
                    }),
                    4,
                ));
            }
            cells.extend(p.iter().map(|v| format!("{v:.4}")));
            debug_assert_eq!(cells.len(), 1 + 2 * labels.len());
            cells
        })
        .collect()
}

/// Table 2: RMS of each robot's state for delays of 1, 5, 10 samples, beside the paper's.
pub(super) fn delays(ctx: &Ctx<'_>) -> Result<bool> {
    let labels = ["1", "5", "10"];
    let cases: Vec<Case> = labels
        .iter()
        .map(|d| Case::new(format!("delays-{d}"), &[&format!("delay.samples={d}")]))
        .collect();
    let Some(done) = ctx.run_cases(&cases)? else {
        return Ok(false);
    };
    let mut header = vec!["state"];
    header.extend(labels);
    let paper_cols: Vec<String> = labels.iter().map(|l| format!("paper {l}")).collect();
    header.extend(paper_cols.iter().map(String::as_str));
    let rows = state_table(&labels, &done, &PAPER_TABLE2);
    let mut report = Report::new(format!(
        "RMS of each state over the run, ours and the paper's, by delay (samples). {}\n\n",
        ctx.provenance()
    ));
    report.table(&header, &rows);
    report.text("\n");
    consensus_table(&mut report, "delay (samples)", &labels, &done);
    report.text("\n");
    comparisons(&mut report, &labels, &done, "delay");
    let first = labels.iter().map(|l| format!("delay {l}")).zip(&done);
    ctx.d1_figure("delays", "by delay", first);
    report.members_of(&done);
    ctx.write("delays", &report)?;
    Ok(true)
}

/// What the paper's tables do not show: the consensus error and how it ends, per case.
fn consensus_table(report: &mut Report, what: &str, labels: &[&str], done: &[Vec<Member>]) {
    let header = [
        what,
        "mean RMSE d1",
        "mean RMSE d2",
        "tail max abs(d1)",
        "solves failed",
    ];
    let rows: Vec<Vec<String>> = labels
        .iter()
        .zip(done)
        .map(|(l, m)| {
            vec![
                l.to_string(),
                cell(estimate(m, |m| m.rmse_d(0)), 4),
                cell(estimate(m, |m| m.rmse_d(1)), 4),
                cell(estimate(m, Member::tail_d1), 4),
                cell(estimate(m, |m| m.summary.sdp.infeasible as f64), 1),
            ]
        })
        .collect();
    report.part("consensus", &header, &rows);
}

/// Every later case against the first (the paper's delay 1), paired, on mean RMSE d1 and d2
/// and each robot's RMS velocity (Table 2's own rows a_l2): one family.
fn comparisons(report: &mut Report, labels: &[&str], done: &[Vec<Member>], what: &str) {
    let mut family = Family::new(
        format!("{what}: each against {what} {}", labels[0]),
        DEFAULT_MARGIN,
    );
    let name = |i: usize| format!("{what} {}", labels[i]);
    let robots = done[0].first().map_or(0, |m| m.summary.rmse.state.len());
    for b in 1..labels.len() {
        let pair = |metric: &str, f: &dyn Fn(&Member) -> f64| {
            Comparison::new(
                "",
                metric,
                Method::T,
                Side::of(&name(b), &done[b], f),
                Side::of(&name(0), &done[0], f),
            )
        };
        family.push(pair("mean RMSE d1", &|m| m.rmse_d(0)));
        family.push(pair("mean RMSE d2", &|m| m.rmse_d(1)));
        for l in 0..robots {
            let velocity = |m: &Member| m.summary.rmse.state.get(l).map_or(f64::NAN, |r| r[1]);
            family.push(pair(&format!("RMS a{}2", l + 1), &velocity));
        }
    }
    report.family(&family.decide());
}

/// One condition of the fuzzy-system experiment.
struct Condition {
    label: &'static str,
    what: &'static str,
    sets: &'static [&'static str],
}

const CONDITIONS: [Condition; 5] = [
    Condition {
        label: "paper",
        what: "the paper scenario (forcing 62.5 cos 1.29t), rate 1",
        sets: &[],
    },
    Condition {
        label: "state-0.1",
        what: "no forcing (the unknown is a function of the state), rate 0.1",
        sets: &["plant.forcing_amplitude=0", "fuzzy.rate=0.1"],
    },
    Condition {
        label: "state-0.3",
        what: "no forcing, rate 0.3",
        sets: &["plant.forcing_amplitude=0", "fuzzy.rate=0.3"],
    },
    Condition {
        label: "state-1",
        what: "no forcing, rate 1",
        sets: &["plant.forcing_amplitude=0", "fuzzy.rate=1.0"],
    },
    Condition {
        label: "noise-0.3",
        what: "no forcing, rate 0.3, sensor noise sd 0.005 m and 0.1 m/s (consistency test off)",
        sets: &[
            "plant.forcing_amplitude=0",
            "fuzzy.rate=0.3",
            super::REAL_SENSOR,
            "security.consistency=false",
        ],
    },
];

/// RMS of `xi` is taken from this time on (the learning's transient excluded).
const XI_FROM_S: f64 = 5.0;

/// Table 3: T3 vs T2 vs T1 in the paper scenario, then under the other conditions.
pub(super) fn fls(ctx: &Ctx<'_>) -> Result<bool> {
    let kinds = ["T3", "T2", "T1"];
    let mut cases = Vec::new();
    for c in &CONDITIONS {
        for k in kinds {
            let mut sets = vec![format!("fuzzy.kind={}", k.to_lowercase())];
            sets.extend(c.sets.iter().map(|s| s.to_string()));
            cases.push(Case {
                label: format!("fls-{}-{k}", c.label),
                sets,
                script: None,
                runtime: Default::default(),
                per_member: Vec::new(),
            });
        }
    }
    let Some(done) = ctx.run_cases(&cases)? else {
        return Ok(false);
    };
    let paper = &done[..3];
    let mut header = vec!["state"];
    header.extend(kinds);
    header.extend(["paper T3", "paper T2", "paper T1"]);
    let mut report = Report::new(format!(
        "RMS of each state over the run in the paper scenario, ours and the paper's, by fuzzy system. {}\n\n",
        ctx.provenance()
    ));
    report.table(&header, &state_table(&kinds, paper, &PAPER_TABLE3));
    report.text(&format!(
        "\nEvery condition: consensus error and the velocity model's one-step prediction error xi (RMS from {XI_FROM_S} s on).\n\n"
    ));
    condition_tables(&mut report, &kinds, &done);
    report.text("\nConditions:\n");
    for c in &CONDITIONS {
        report.text(&format!("- `{}`: {}\n", c.label, c.what));
    }
    let first = kinds.iter().map(|k| format!("fuzzy {k}")).zip(paper);
    ctx.d1_figure("fls", "by fuzzy system, paper scenario", first);
    report.members_of(&done);
    ctx.write("fls", &report)?;
    Ok(true)
}

/// Every condition of the fuzzy-system experiment: each kind's consensus error and `xi`, then
/// T3 against each of the others.
fn condition_tables(report: &mut Report, kinds: &[&str; 3], done: &[Vec<Member>]) {
    let header = [
        "condition",
        "fuzzy",
        "mean RMSE d1",
        "mean RMSE d2",
        "RMS xi",
    ];
    let mut rows = Vec::new();
    let mut verdicts = Vec::new();
    for (ci, c) in CONDITIONS.iter().enumerate() {
        let group = &done[3 * ci..3 * ci + 3];
        for (k, m) in kinds.iter().zip(group) {
            rows.push(vec![
                c.label.to_string(),
                k.to_string(),
                cell(estimate(m, |m| m.rmse_d(0)), 4),
                cell(estimate(m, |m| m.rmse_d(1)), 4),
                cell(estimate(m, |m| m.rms_xi(XI_FROM_S)), 4),
            ]);
        }
        for other in [1, 2] {
            let pair = |metric: &str, f: &dyn Fn(&Member) -> f64| {
                Comparison::new(
                    c.label,
                    metric,
                    Method::T,
                    Side::of("T3", &group[0], f),
                    Side::of(kinds[other], &group[other], f),
                )
            };
            verdicts.push(pair("mean RMSE d1", &|m| m.rmse_d(0)));
            verdicts.push(pair("mean RMSE d2", &|m| m.rmse_d(1)));
            verdicts.push(pair("RMS xi", &|m| m.rms_xi(XI_FROM_S)));
        }
    }
    report.part("conditions", &header, &rows);
    report.text("\n");
    let mut family = Family::new("fuzzy systems: T3 against T2 and T1", DEFAULT_MARGIN);
    for c in verdicts {
        family.push(c);
    }
    report.family(&family.decide());
}
