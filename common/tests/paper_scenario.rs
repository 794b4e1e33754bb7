//! The paper scenario, in-process: 4 robots, delay 1, 20 s (issue: control core).

use std::ops::ControlFlow;

use common::runner::{run_in_process, RunOutput};
use common::scenario::{ControllerKind, Scenario};

fn print_table(name: &str, out: &RunOutput) {
    let m = &out.metrics;
    println!(
        "{name}: consensus-error RMSE (Table 2 layout), tail = last {} s",
        m.tail_s
    );
    println!("state  rmse(d)   rmse(a)   tail max|d|");
    for l in 0..m.robots {
        for i in 0..2 {
            println!(
                "a{}{}    {:.4}    {:.4}    {:.4}",
                l + 1,
                i + 1,
                m.rmse_consensus[l][i],
                m.rmse_state[l][i],
                m.tail_max_consensus[l][i]
            );
        }
    }
    println!(
        "final disagreement {:?}; sdp {:?}",
        m.final_disagreement, m.sdp
    );
}

#[test]
fn paper_scenario_reaches_position_consensus() {
    let s = Scenario::paper();
    assert_eq!((s.robots(), s.delay.samples, s.steps()), (4, 1, 400));
    let out = run_in_process(&s, None, |_| ControlFlow::Continue(())).unwrap();
    print_table("paper", &out);
    let m = &out.metrics;
    assert_eq!(out.records.len(), 4 * 400);
    assert_eq!(m.non_finite_rows, 0, "NaN or infinity in the trajectory");
    for l in 0..4 {
        assert!(
            m.tail_max_consensus[l][0] < 0.1,
            "robot {}: position consensus error {} over the last 5 s",
            l + 1,
            m.tail_max_consensus[l][0]
        );
    }
    // Every robot actually moved towards agreement: the tail is far below the start.
    assert!(
        m.tail_disagreement[0] < 0.1 * 2.0,
        "position disagreement {:?}",
        m.tail_disagreement
    );
    // The MPC ran: one solve per robot and step, and the invariant set held the state.
    assert_eq!(m.sdp.solves, 1600);
    assert!(m.sdp.infeasible + m.sdp.fallback <= 16, "{:?}", m.sdp);
}

#[test]
fn in_process_run_is_deterministic_to_the_bit() {
    let s = Scenario::paper_with(&["run.duration_s=4.0".into()]).unwrap();
    let a = run_in_process(&s, None, |_| ControlFlow::Continue(())).unwrap();
    let b = run_in_process(&s, None, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(a.records.len(), b.records.len());
    let bits = |o: &RunOutput| -> Vec<u64> {
        o.records
            .iter()
            .flat_map(|r| {
                [
                    r.state[0], r.state[1], r.v1, r.v2, r.v, r.d[0], r.d[1], r.k_hat, r.h_hat,
                ]
            })
            .map(f64::to_bits)
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
}

#[test]
fn every_controller_and_fuzzy_kind_runs_without_nan() {
    let kinds = [
        ("proposed", vec![]),
        (
            "standard_mpc",
            vec!["control.kind=standard_mpc".to_string()],
        ),
        ("lqr", vec!["control.kind=lqr".to_string()]),
        (
            "sliding_mode",
            vec!["control.kind=sliding_mode".to_string()],
        ),
        ("t2", vec!["fuzzy.kind=t2".to_string()]),
        ("t1", vec!["fuzzy.kind=t1".to_string()]),
        ("delay 5", vec!["delay.samples=5".to_string()]),
        ("triggered", vec!["mpc.resolve=triggered".to_string()]),
    ];
    for (name, mut set) in kinds {
        set.push("run.duration_s=3.0".into());
        let s = Scenario::paper_with(&set).unwrap();
        let out = run_in_process(&s, None, |_| ControlFlow::Continue(())).unwrap();
        assert_eq!(out.metrics.non_finite_rows, 0, "{name}");
        if s.control.kind == ControllerKind::Proposed {
            assert!(out.metrics.sdp.solves > 0, "{name}");
        }
    }
}
