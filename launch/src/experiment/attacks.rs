//! Every example attack with the defences off and on, against the same run without attack;
//! and the alarms the defences raise where there is no attack, with the paper's noiseless
//! sensor and with a real one ([`super::REAL_SENSOR`]).

use anyhow::{Context, Result};

use common::eval::assess::AttackReport;
use common::eval::metrics::median;
use common::eval::stats::Estimate;
use common::io::script::KINDS;
use common::security::attack::AttackScript;

use super::verdicts::{Comparison, Family, Side};
use super::{cell, Case, Ctx, Member, Report, REAL_SENSOR};
use common::eval::compare::{Method, Paired, DEFAULT_MARGIN};
use common::trace::flags;

/// Every defence off, authentication included.
const OFF: [&str; 4] = [
    "security.authenticate=false",
    "security.plausibility=false",
    "security.consistency=false",
    "security.predict_max=0",
];

/// The attacks experiment: window RMSE of every robot's `d1` as a factor of the same window of
/// the same member without attack.
pub(super) fn attacks(ctx: &Ctx<'_>) -> Result<bool> {
    let mut kinds: Vec<String> = if ctx.args.kinds.is_empty() {
        KINDS.iter().map(|k| k.to_string()).collect()
    } else {
        ctx.args.kinds.clone()
    };
    if ctx.args.kinds.is_empty() {
        kinds.push("combined".into());
    }
    // The attacked runs are compared with `clean`; `clean-sensor` only counts alarms.
    let mut cases = vec![
        Case::new("clean", &[]),
        Case::new("clean-sensor", &[REAL_SENSOR]),
    ];
    let mut windows = Vec::new();
    for kind in &kinds {
        let path = ctx.script(kind);
        let s = ctx.scenario(&[])?;
        let script = AttackScript::load(&path, &s.graph()?, s.run.ts_s, s.steps())
            .with_context(|| format!("attack script {}", path.display()))?;
        let w = script.events[0].window;
        windows.push((w.from, w.to.unwrap_or(s.steps())));
        for defended in [false, true] {
            cases.push(Case {
                label: format!("{kind}-{}", if defended { "on" } else { "off" }),
                sets: if defended {
                    vec![]
                } else {
                    OFF.iter().map(|s| s.to_string()).collect()
                },
                script: Some(path.clone()),
                runtime: Default::default(),
                per_member: Vec::new(),
            });
        }
    }
    let Some(done) = ctx.run_cases(&cases)? else {
        return Ok(false);
    };
    let clean = &done[0];
    let first = 2;
    let header = [
        "attack",
        "no defence",
        "defences on",
        "verdict",
        "detections",
        "false alarms",
        "time to detect (s)",
        "outsider samples accepted (off / on)",
    ];
    let mut family = Family::new(
        "attacks: defences on against off (window RMSE factor of d1)",
        DEFAULT_MARGIN,
    );
    for (i, kind) in kinds.iter().enumerate() {
        let (off, on) = (&done[first + 2 * i], &done[first + 1 + 2 * i]);
        let f = |m: &[Member]| factors(m, clean, windows[i]);
        family.push(Comparison::new(
            kind,
            "window RMSE factor",
            Method::T,
            Side::from_values("defences", on, &f(on)),
            Side::from_values("no defence", off, &f(off)),
        ));
    }
    let decided = family.decide();
    let rows: Vec<Vec<String>> = kinds
        .iter()
        .enumerate()
        .map(|(i, kind)| {
            let (off, on) = (&done[first + 2 * i], &done[first + 1 + 2 * i]);
            attack_row(kind, windows[i], clean, off, on, decided.words(i))
        })
        .collect();
    let mut report = Report::new(format!(
        "Window RMSE of every robot's d1, as a factor of the same window of the same run without attack; defences off and on. Detections and false alarms: robot-steps with an alarm, with defences on (attributed as in `common/src/eval/assess.rs`). {}\n\n",
        ctx.provenance()
    ));
    report.table(&header, &rows);
    report.text("\n");
    report.family(&decided);
    report.text(&format!(
        "\nAlarms without attack, defences on: the paper's noiseless sensor (`clean`) and a real one (`clean-sensor`: {REAL_SENSOR}). Robot-steps with an alarm per run (mean and the 95% interval of a seeded bootstrap of the mean: counts are mostly 0), by guard, and when they fall.\n\n"
    ));
    report.part(
        "alarms",
        &ALARM_HEADER,
        &[
            alarm_row("clean", &done[0]),
            alarm_row("clean-sensor", &done[1]),
        ],
    );
    report.text("\nThe runs without attack that raise an alarm, one by one.\n\n");
    let mut runs = alarm_runs("clean", &done[0]);
    runs.extend(alarm_runs("clean-sensor", &done[1]));
    report.part("alarm_runs", &ALARM_RUN_HEADER, &runs);
    report.members_of(&done);
    ctx.write("attacks", &report)?;
    Ok(true)
}

/// One run's alarms without attack: robot-steps flagged by each guard, and when.
#[derive(Debug, Clone, Copy, Default)]
struct Alarms {
    /// Robot-steps with a measurement-guard alarm.
    measurement: u64,
    /// Robot-steps with a sample-guard alarm.
    sample: u64,
    /// Robot-steps with either.
    any: u64,
    /// Time of the first and last alarmed step (s).
    span: Option<(f64, f64)>,
}

impl Alarms {
    fn of(m: &Member) -> Self {
        let mut a = Alarms::default();
        for r in &m.rows {
            let (own, heard) = (
                r.flags & flags::MEASUREMENT_ALARM != 0,
                r.flags & flags::SAMPLE_ALARM != 0,
            );
            a.measurement += own as u64;
            a.sample += heard as u64;
            if own || heard {
                a.any += 1;
                let t = r.step as f64 * m.ts_s;
                a.span = Some(a.span.map_or((t, t), |(lo, hi)| (lo.min(t), hi.max(t))));
            }
        }
        a
    }
}

/// Seed of the alarm counts' bootstrap.
const ALARM_SEED: u64 = 29;

const ALARM_HEADER: [&str; 6] = [
    "case",
    "runs with an alarm",
    "alarm robot-steps per run",
    "of the measurement guard",
    "of a sample guard",
    "first alarm (s, median of the runs with one)",
];

/// The alarms of a case's runs without attack.
fn alarm_row(case: &str, members: &[Member]) -> Vec<String> {
    let alarms: Vec<Alarms> = members.iter().map(Alarms::of).collect();
    let per_run = |f: fn(&Alarms) -> u64| {
        let v: Vec<f64> = alarms.iter().map(|a| f(a) as f64).collect();
        // The mean's bootstrap is the paired one against a run of zeros.
        match Paired::bootstrap(&v, &vec![0.0; v.len()], ALARM_SEED) {
            Some(p) if v.len() > 1 => {
                format!("{:.1} [{:.1}, {:.1}]", p.mean, p.ci95[0], p.ci95[1])
            }
            _ => v.first().map_or("-".into(), |x| format!("{x:.0}")),
        }
    };
    let mut first: Vec<f64> = alarms.iter().filter_map(|a| a.span.map(|s| s.0)).collect();
    first.sort_by(f64::total_cmp);
    let robot_steps = members.first().map_or(0, |m| m.rows.len());
    vec![
        case.to_string(),
        format!("{} of {}", first.len(), members.len()),
        format!("{} (of {robot_steps})", per_run(|a| a.any)),
        per_run(|a| a.measurement),
        per_run(|a| a.sample),
        median(&first).map_or("-".into(), |t| format!("{t:.2}")),
    ]
}

const ALARM_RUN_HEADER: [&str; 6] = [
    "case",
    "member",
    "alarm robot-steps",
    "of the measurement guard",
    "of a sample guard",
    "alarms from - to (s)",
];

/// One row per run of the case that raised an alarm.
fn alarm_runs(case: &str, members: &[Member]) -> Vec<Vec<String>> {
    members
        .iter()
        .filter_map(|m| {
            let a = Alarms::of(m);
            let (lo, hi) = a.span?;
            Some(vec![
                case.to_string(),
                m.member.to_string(),
                a.any.to_string(),
                a.measurement.to_string(),
                a.sample.to_string(),
                format!("{lo:.2} - {hi:.2}"),
            ])
        })
        .collect()
}

/// Each member's window RMSE of `d1` as a factor of the clean member's (member k against
/// the clean member k: the same initial states).
fn factors(members: &[Member], clean: &[Member], (from, to): (u64, u64)) -> Vec<f64> {
    members
        .iter()
        .zip(clean)
        .map(|(m, c)| m.window_rms(from, to) / c.window_rms(from, to).max(1e-12))
        .collect()
}

/// One attack's row: the window factors with defences off and on, their verdict (decided
/// with the other attacks'), and what the defences detected.
fn attack_row(
    kind: &str,
    window: (u64, u64),
    clean: &[Member],
    off: &[Member],
    on: &[Member],
    verdict: String,
) -> Vec<String> {
    let f_off = Estimate::of(&factors(off, clean, window));
    let f_on = Estimate::of(&factors(on, clean, window));
    let reports: Vec<&AttackReport> = on
        .iter()
        .filter_map(|m| m.summary.attacks.as_ref())
        .collect();
    let mean = |f: &dyn Fn(&AttackReport) -> u64| {
        Estimate::of(&reports.iter().map(|a| f(a) as f64).collect::<Vec<_>>())
    };
    let detections =
        mean(&|a| a.measurement.detections + a.samples.detections + a.authentication.detections);
    let false_alarms = mean(&|a| {
        a.measurement.false_alarms + a.samples.false_alarms + a.authentication.false_alarms
    });
    let outsiders = |members: &[Member]| -> u64 {
        members
            .iter()
            .filter_map(|m| m.summary.attacks.as_ref())
            .map(|a| a.outsider_accepted)
            .sum()
    };
    vec![
        kind.to_string(),
        cell(f_off, 2),
        cell(f_on, 2),
        verdict,
        cell(detections, 1),
        cell(false_alarms, 1),
        time_to_detect(&reports),
        format!("{} / {}", outsiders(off), outsiders(on)),
    ]
}

/// The median time to detect the first window, and how many runs detected it at all.
fn time_to_detect(reports: &[&AttackReport]) -> String {
    let mut ttd: Vec<f64> = reports
        .iter()
        .filter_map(|a| a.windows.first().and_then(|w| w.time_to_detect_s))
        .collect();
    ttd.sort_by(f64::total_cmp);
    match median(&ttd) {
        Some(t) if ttd.len() == reports.len() => format!("{t:.2}"),
        Some(t) => format!("{t:.2} ({} of {} detected)", ttd.len(), reports.len()),
        None => "-".into(),
    }
}
