//! docs/data-dictionary.md against the code: every trajectory column and flag bit, every field
//! of a `summary.json` with every section present and no documented field that is not there,
//! the refusal reasons and control kinds, `provenance.json`, and the experiments' CSV columns
//! (read from the files in docs/results, which the experiments wrote).

use std::collections::BTreeSet;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use common::io::provenance::Provenance;
use common::io::record::{RunInfo, RunMode, RunOutcome, Summary, CSV_HEADER};
use common::io::scenario::Scenario;
use common::math::lmi::LmiStatus;
use common::security::attack::AttackScript;
use common::security::auth::ControlRefusals;
use common::security::sample::Rejection;
use common::sim::runner::run_in_process;
use common::trace::{flags, StepSpan};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn dictionary() -> String {
    std::fs::read_to_string(root().join("docs/data-dictionary.md")).unwrap()
}

/// The lines under the heading `heading` (written with its `#`s), up to the next heading.
fn section<'a>(doc: &'a str, heading: &str) -> Vec<&'a str> {
    doc.lines()
        .skip_while(|l| *l != heading)
        .skip(1)
        .take_while(|l| !l.starts_with('#'))
        .collect()
}

/// The names a table's first column gives, each in backticks, in a section; a cell such as
/// "`network.edges[].sent`, `.lost`" names `network.edges[].lost` too.
fn first_column(lines: &[&str]) -> Vec<String> {
    let mut names = Vec::new();
    for line in lines.iter().filter(|l| l.starts_with("| `")) {
        let cell = line.split('|').nth(1).unwrap();
        let mut stem = String::new();
        for name in cell.split('`').skip(1).step_by(2) {
            match name.strip_prefix('.') {
                Some(last) => names.push(format!("{stem}.{last}")),
                None => {
                    stem = name.rsplit_once('.').map_or("", |(s, _)| s).to_string();
                    names.push(name.to_string());
                }
            }
        }
    }
    names
}

/// Every leaf of a JSON value as a path: objects by field, arrays of objects as `[]`; an
/// array of numbers (or of arrays of numbers) and a null are leaves.
fn paths(v: &serde_json::Value, at: &str, out: &mut BTreeSet<String>) {
    use serde_json::Value;
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let path = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                paths(x, &path, out);
            }
        }
        Value::Array(a) if a.iter().any(Value::is_object) => {
            for x in a {
                paths(x, &format!("{at}[]"), out);
            }
        }
        _ => {
            out.insert(at.to_string());
        }
    }
}

/// Whether a documented path names `path` or a field above it: `<name>` stands for any one
/// segment.
fn names(pattern: &str, path: &str) -> bool {
    let (p, q): (Vec<_>, Vec<_>) = (pattern.split('.').collect(), path.split('.').collect());
    p.len() <= q.len()
        && p.iter()
            .zip(&q)
            .all(|(a, b)| a == b || (a.starts_with('<') && a.ends_with('>') && !b.contains('[')))
}

/// Whether a documented path names `path` itself.
fn matches(pattern: &str, path: &str) -> bool {
    pattern.split('.').count() == path.split('.').count() && names(pattern, path)
}

/// A summary with every section the code can write: an attacked in-process run of an LMI
/// controller (attacks, certificate, agents), with the sections only other runtimes or
/// failures fill set by hand.
fn full_summary() -> serde_json::Value {
    let s = Scenario::paper_with(&["run.duration_s=2".into()]).unwrap();
    let script = AttackScript::parse(
        "[[event]]\nkind = \"sensor_bias\"\nrobot = 2\nfrom = \"0.5s\"\nto = \"1.5s\"\nbias = [1.0, 0.0]\n",
        "test",
        &s.graph().unwrap(),
        s.run.ts_s,
        s.steps(),
    )
    .unwrap();
    let out = run_in_process(&s.run_params().unwrap(), Some(&script), |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let mut reports = out.reports.clone();
    reports[0].injection_steps = Some(StepSpan { first: 3, last: 9 });
    reports[0].failed_by_status = vec![(LmiStatus::Infeasible, 1)];
    let info = RunInfo {
        mode: RunMode::Lockstep,
        interrupted: false,
        failed_robots: vec![],
        steps_completed: s.steps(),
        late_acks: 0,
        finished: true,
        failure: Some("robot 1's state is not finite at step 9".into()),
        recovered: Some("rebuilt".into()),
        join_s: Some(0.1),
    };
    let outcome = RunOutcome {
        records: &out.records,
        reports: &reports,
        script: Some(&script),
    };
    let mut summary = Summary::of_run(&s, outcome, info, 1.0);
    summary.incomplete = vec![2];
    summary.control = Some(ControlRefusals::default());
    summary.provenance = Some(provenance());
    assert!(summary.attacks.is_some() && summary.certificate.is_some());
    serde_json::to_value(&summary).unwrap()
}

fn provenance() -> Provenance {
    Provenance {
        commit: "0".repeat(40),
        dirty: false,
        version: "0.1.0".into(),
        command_line: vec!["launch".into(), "run".into()],
        hostname: "h".into(),
        started_utc: "2026-12-25T12:00:00Z".into(),
    }
}

#[test]
fn every_trajectory_column_and_flag_bit_is_documented() {
    let doc = dictionary();
    let trajectory = section(&doc, "## trajectory.csv");
    let columns = first_column(&trajectory);
    let header: Vec<&str> = CSV_HEADER.split(',').collect();
    let documented: Vec<&str> = columns.iter().map(String::as_str).collect();
    assert_eq!(documented, header, "the columns, in the file's order");
    let bits: Vec<(u32, u32, String)> = section(&doc, "### Flag bits")
        .iter()
        .filter(|l| l.starts_with("| ") && l.contains("| `"))
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let bit = cells.get(1)?.parse().ok()?;
            let value = cells.get(2)?.parse().ok()?;
            Some((bit, value, cells.get(3)?.trim_matches('`').to_string()))
        })
        .collect();
    let want: Vec<(u32, u32, String)> = flags::NAMES
        .iter()
        .map(|&(name, value)| (value.trailing_zeros(), value, name.to_string()))
        .collect();
    assert_eq!(bits, want, "every flag bit, its value and its name");
}

#[test]
fn every_summary_field_is_documented_and_every_documented_field_is_written() {
    let doc = dictionary();
    let documented = first_column(&section(&doc, "## summary.json"));
    let s = full_summary();
    let mut written = BTreeSet::new();
    paths(&s, "", &mut written);
    let undocumented: Vec<&String> = written
        .iter()
        .filter(|p| !documented.iter().any(|d| matches(d, p)))
        .collect();
    assert!(
        undocumented.is_empty(),
        "not in the dictionary: {undocumented:?}"
    );
    let unwritten: Vec<&String> = documented
        .iter()
        .filter(|d| !written.iter().any(|p| names(d, p)))
        .collect();
    assert!(
        unwritten.is_empty(),
        "documented, not written: {unwritten:?}"
    );
    // Every robot is numbered from 1.
    for (l, a) in s["agents"].as_array().unwrap().iter().enumerate() {
        assert_eq!(a["robot"], l as u64 + 1);
    }
    assert_eq!(s["attacks"]["windows"][0]["robot"], 2);
    assert_eq!(s["certificate"]["robots"][3]["robot"], 4);
}

#[test]
fn the_reasons_and_control_kinds_are_the_codes() {
    let doc = dictionary();
    let reasons_table = first_column(&section(&doc, "### Refusal reasons (`<reason>`)"));
    let control_tables = first_column(&section(
        &doc,
        "### Control messages (`<kind>`, `<outcome>`)",
    ));
    let reasons: Vec<&str> = Rejection::ALL.iter().map(|r| r.name()).collect();
    assert_eq!(reasons_table, reasons, "the reasons, in the counts' order");
    let control = serde_json::to_value(ControlRefusals::default()).unwrap();
    let kinds: Vec<&String> = control.as_object().unwrap().keys().collect();
    let outcomes: Vec<&String> = control["header"].as_object().unwrap().keys().collect();
    let codes: BTreeSet<&String> = kinds.into_iter().chain(outcomes).collect();
    let documented: BTreeSet<&String> = control_tables.iter().collect();
    assert_eq!(documented, codes, "the kinds and the outcomes");
}

#[test]
fn provenance_is_documented_field_by_field() {
    let doc = dictionary();
    let documented = first_column(&section(&doc, "## provenance.json"));
    let written = serde_json::to_value(provenance()).unwrap();
    let fields: Vec<&String> = written.as_object().unwrap().keys().collect();
    let mut fields: Vec<&str> = fields.iter().map(|s| s.as_str()).collect();
    let mut documented: Vec<&str> = documented.iter().map(String::as_str).collect();
    fields.sort_unstable();
    documented.sort_unstable();
    assert_eq!(documented, fields);
}

#[test]
fn the_experiments_csv_columns_are_documented() {
    let doc = dictionary();
    let documented = first_column(&section(&doc, "## Experiments"));
    let results = root().join("docs/results");
    for suffix in ["members.csv", "verdicts.csv"] {
        let mut seen = 0;
        for entry in std::fs::read_dir(&results).unwrap() {
            let path = entry.unwrap().path();
            if !path.to_string_lossy().ends_with(suffix) {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            for column in text.lines().next().unwrap().split(',') {
                assert!(
                    documented.iter().any(|d| d == column),
                    "{}: column {column} not in the dictionary",
                    path.display()
                );
            }
            seen += 1;
        }
        assert!(seen >= 5, "{suffix}: only {seen} files");
    }
}
