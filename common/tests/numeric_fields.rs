//! Every float field of the paper scenario, fed the values that break programs (NaN, the
//! infinities, zero, a negative, 1e300 and the smallest subnormal) through `--set`: each is
//! either refused with the field named, or accepted and then runs without a panic (a run
//! whose plant diverges ends with the divergence named, never a panic), and every duration it
//! holds converts.

use std::ops::ControlFlow;

use common::io::fields::{float_fields, FloatField, HOSTILE};
use common::io::scenario::{Scenario, ScenarioError};
use common::sim::runner::run_in_process;

/// What the validation made of one value.
enum Verdict {
    Refused(String),
    Accepted(Box<Scenario>),
}

fn verdict(f: &FloatField, v: f64) -> Verdict {
    let paper = Scenario::paper();
    let mut sets = vec![f.set(&paper, v)];
    // Short runs (three steps) unless the run's length is what is tested.
    if f.key != "run.duration_s" && f.key != "run.ts_s" {
        sets.push("run.duration_s=0.15".into());
    }
    match Scenario::paper_with(&sets) {
        Ok(s) => Verdict::Accepted(Box::new(s)),
        Err(e @ ScenarioError::Invalid { .. }) => Verdict::Refused(e.to_string()),
        Err(other) => panic!("{}={v}: not a validation error: {other}", f.name()),
    }
}

#[test]
fn every_float_field_refuses_or_runs_each_hostile_value() {
    let fields = float_fields(&Scenario::paper());
    assert!(fields.len() > 60, "{} float fields", fields.len());
    let (mut refused, mut accepted, mut diverged) = (0, 0, 0);
    let mut wrong = Vec::new();
    for f in &fields {
        // The error names the field by its key's last part (the reason may be reported at a
        // neighbouring field it is checked against, as k_max_ts at k_init_ts).
        let leaf = f.key.rsplit('.').next().unwrap();
        for v in HOSTILE {
            match verdict(f, v) {
                Verdict::Refused(e) => {
                    if !e.contains(leaf) {
                        wrong.push(format!("{}={v}: refused without its name: {e}", f.name()));
                    }
                    refused += 1;
                }
                Verdict::Accepted(s) => {
                    accepted += 1;
                    // Every duration converts (the validator checked each one fits).
                    let _ = std::time::Instant::now()
                        + s.step_deadline()
                        + s.join_timeout()
                        + s.sample_period() * s.steps() as u32;
                    match run_in_process(&s.run_params().unwrap(), None, |_| {
                        ControlFlow::Continue(())
                    }) {
                        Ok(out) => diverged += out.diverged.is_some() as usize,
                        Err(e) => wrong.push(format!("{}={v}: accepted, but {e:?}", f.name())),
                    }
                }
            }
        }
    }
    // The counts, for the record (printed with --nocapture).
    println!(
        "{} fields x {} values: {refused} refused, {accepted} accepted ({diverged} diverged)",
        fields.len(),
        HOSTILE.len()
    );
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    assert!(refused > 0 && accepted > 0);
}

#[test]
fn the_values_that_once_panicked_or_passed_are_refused_by_name() {
    let paper = Scenario::paper();
    let fields = float_fields(&paper);
    let field = |name: &str| fields.iter().find(|f| f.name() == name).unwrap().clone();
    for (name, v, says) in [
        ("runtime.step_deadline_s", 1e20, "seconds in (0, 86400]"),
        ("runtime.step_deadline_s", 1e300, "seconds in (0, 86400]"),
        (
            "runtime.join_timeout_s",
            f64::INFINITY,
            "seconds in (0, 86400]",
        ),
        ("run.ts_s", 1e5, "seconds in (0, 86400]"),
        ("graph.p", f64::NAN, "probability in [0, 1], got NaN"),
        ("graph.p", f64::NEG_INFINITY, "probability"),
    ] {
        let Verdict::Refused(e) = verdict(&field(name), v) else {
            panic!("{name}={v} accepted");
        };
        assert!(e.contains(name) && e.contains(says), "{name}={v}: {e}");
    }
    // NaN as people write it is a number, not the string "NaN".
    for spelled in ["NaN", "nan", "-Infinity", "Inf"] {
        let e = Scenario::paper_with(&[format!("fuzzy.rate={spelled}")])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("fuzzy.rate") && !e.contains("string"),
            "{spelled}: {e}"
        );
    }
}

#[test]
fn a_diverging_plant_stops_the_run_and_names_robot_and_step() {
    let s = Scenario::paper_with(&["plant.forcing_amplitude=1e300".into()]).unwrap();
    let out = run_in_process(
        &s.run_params().unwrap(),
        None,
        |_| ControlFlow::Continue(()),
    )
    .unwrap();
    let d = out.diverged.expect("the plant diverges");
    assert!(
        out.records.len() < 4 * s.steps() as usize,
        "the run stopped"
    );
    let last = out.records.last().unwrap();
    assert_eq!(last.step, d.step);
    let text = d.to_string();
    assert!(
        text.contains(&format!("robot {}", d.robot.number()))
            && text.contains(&format!("step {}", d.step)),
        "{text}"
    );
}

#[test]
fn robot_lists_beyond_the_limit_are_refused_before_they_are_built() {
    let many = vec!["[0.0, 0.0]"; common::limits::MAX_ROBOTS + 1].join(", ");
    let e = Scenario::paper_with(&[format!("run.initial_states=[{many}]")])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("run.initial_states") && e.contains("at most 1000 robots"),
        "{e}"
    );
    let row = vec!["0"; common::limits::MAX_ROBOTS + 1].join(", ");
    let e = Scenario::paper_with(&[format!("graph.adjacency=[[{row}]]")])
        .unwrap_err()
        .to_string();
    assert!(e.contains("graph.adjacency[0]"), "{e}");
}
