//! The paper scenario, in-process: 4 robots, delay 1, 20 s (issue: control core).

use std::ops::ControlFlow;

use common::io::scenario::{ControllerKind, Scenario};
use common::math::control::FeedbackKind;
use common::sim::runner::{run_in_process, RunOutput};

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

/// Every number of a trajectory, as bits (solve times, which are wall clock, left out).
fn bits(o: &RunOutput) -> Vec<u64> {
    o.records
        .iter()
        .flat_map(|r| {
            [
                r.state[0],
                r.state[1],
                r.measured[0],
                r.measured[1],
                r.v1,
                r.v2,
                r.v,
                r.d[0],
                r.d[1],
                r.k_hat,
                r.h_hat,
                r.xi,
                r.gain_ratio,
                r.mpc as u8 as f64,
                r.flags as f64,
            ]
        })
        .map(f64::to_bits)
        .collect()
}

#[test]
fn paper_scenario_reaches_position_consensus() {
    let s = Scenario::paper();
    assert_eq!((s.robots(), s.delay.samples, s.steps()), (4, 1, 400));
    let out = run_in_process(
        &s.run_params().unwrap(),
        None,
        |_| ControlFlow::Continue(()),
    )
    .unwrap();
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
    let a = run_in_process(
        &s.run_params().unwrap(),
        None,
        |_| ControlFlow::Continue(()),
    )
    .unwrap();
    let b = run_in_process(
        &s.run_params().unwrap(),
        None,
        |_| ControlFlow::Continue(()),
    )
    .unwrap();
    assert_eq!(a.records.len(), b.records.len());
    assert_eq!(bits(&a), bits(&b));
}

#[test]
fn every_fuzzy_kind_and_option_runs_without_nan() {
    let kinds = [
        ("proposed", vec![]),
        ("t2", vec!["fuzzy.kind=t2".to_string()]),
        ("t1", vec!["fuzzy.kind=t1".to_string()]),
        ("delay 5", vec!["delay.samples=5".to_string()]),
        ("triggered", vec!["mpc.resolve=triggered".to_string()]),
    ];
    for (name, mut set) in kinds {
        set.push("run.duration_s=3.0".into());
        let s = Scenario::paper_with(&set).unwrap();
        let out = run_in_process(
            &s.run_params().unwrap(),
            None,
            |_| ControlFlow::Continue(()),
        )
        .unwrap();
        assert_eq!(out.metrics.non_finite_rows, 0, "{name}");
        if s.control.kind == ControllerKind::Proposed {
            assert!(out.metrics.sdp.solves > 0, "{name}");
        }
    }
}

fn run(sets: &[String]) -> RunOutput {
    let s = Scenario::paper_with(sets).unwrap();
    run_in_process(
        &s.run_params().unwrap(),
        None,
        |_| ControlFlow::Continue(()),
    )
    .unwrap()
}

fn sets(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

#[test]
fn every_feedforward_and_feedback_pair_runs_and_presets_are_their_pairs() {
    for ff in ["none", "nominal", "learned"] {
        for fb in ["theorem51", "standard_mpc", "lqr", "sliding_mode"] {
            let out = run(&sets(&[
                &format!("control.feedforward={ff}"),
                &format!("control.feedback={fb}"),
                "run.duration_s=2.0",
            ]));
            assert_eq!(out.metrics.non_finite_rows, 0, "{ff} + {fb}");
            let mpc = fb == "theorem51" || fb == "standard_mpc";
            assert_eq!(out.metrics.sdp.solves > 0, mpc, "{ff} + {fb}");
        }
    }
    // A preset is exactly its pair, bit for bit.
    for (preset, ff, fb) in [
        ("proposed", "learned", "theorem51"),
        ("standard_mpc", "nominal", "standard_mpc"),
        ("lqr", "nominal", "lqr"),
        ("sliding_mode", "nominal", "sliding_mode"),
    ] {
        let a = run(&sets(&[
            &format!("control.kind={preset}"),
            "run.duration_s=3.0",
        ]));
        let b = run(&sets(&[
            "control.kind=lqr",
            &format!("control.feedforward={ff}"),
            &format!("control.feedback={fb}"),
            "run.duration_s=3.0",
        ]));
        assert_eq!(bits(&a), bits(&b), "{preset}");
    }
}

#[test]
fn certificate_coverage_inside_and_outside_the_polytope() {
    // Inside by construction: two robots that hear nobody (d = a), a linear plant that the
    // nominal model describes up to the integration rule, nominal v1 + Theorem 5.1.
    let alone = sets(&[
        "run.initial_states=[[1.0, 0.0], [-0.5, 0.2]]",
        "graph.adjacency=[[0, 0], [0, 0]]",
        "mpc.x_e=[0.2, 0.4]",
        "plant.cubic=0",
        "plant.delayed_position=0",
        "plant.delayed_position_sq=0",
        "plant.delayed_velocity=0",
        "plant.forcing_amplitude=0",
        "control.feedforward=nominal",
        "run.duration_s=5.0",
    ]);
    let s = Scenario::paper_with(&alone).unwrap();
    assert_eq!(s.control.parts().1, FeedbackKind::Theorem51);
    let out = run(&alone);
    let c = common::eval::certificate::coverage(
        &out.records,
        &[
            s.polytope(common::RobotId(0)),
            s.polytope(common::RobotId(1)),
        ],
    )
    .unwrap();
    assert_eq!((c.steps, c.steps_covered), (198, 198), "{c:?}");
    // The paper scenario: the learned k_hat puts the input gain at 0.5-0.65 of the design,
    // outside [0.8, 1.2], at every step.
    let paper = sets(&["run.duration_s=5.0"]);
    let s = Scenario::paper_with(&paper).unwrap();
    let out = run(&paper);
    let polytopes: Vec<_> = (0..4).map(|l| s.polytope(common::RobotId(l))).collect();
    let c = common::eval::certificate::coverage(&out.records, &polytopes).unwrap();
    assert_eq!((c.steps, c.gain_covered, c.steps_covered), (396, 0, 0));
    assert!(
        c.worst_gain_ratio.is_some_and(|g| g < 0.55),
        "{:?}",
        c.worst_gain_ratio
    );
    // With the divisor kept in the certified range, the gain premise holds wherever the
    // actuator does not saturate.
    let mut certified = paper.clone();
    certified.push("control.certify_gain=true".into());
    let out = run(&certified);
    let c = common::eval::certificate::coverage(&out.records, &polytopes).unwrap();
    let saturated = out.records.iter().filter(|r| r.gain_ratio == 0.0).count() as u64;
    assert_eq!(c.gain_covered + saturated, c.steps, "{c:?}");
    assert!(c.gain_covered >= c.steps - 4);
    // Without forcing and with the nominal model exact, the errors reach exactly zero on most
    // steps (the idle status): the delayed term's ratio is undefined there and left out, and
    // the report still round-trips through JSON (NaN was written as null and broke the reader).
    let exact = sets(&[
        "run.duration_s=20.0",
        "plant.forcing_amplitude=0",
        "control.feedforward=nominal",
    ]);
    let s = Scenario::paper_with(&exact).unwrap();
    let out = run(&exact);
    let idle = out
        .records
        .iter()
        .filter(|r| r.mpc == common::math::mpc::MpcStatus::Idle)
        .count();
    assert!(idle > 100, "{idle} idle steps");
    let polytopes: Vec<_> = (0..4).map(|l| s.polytope(common::RobotId(l))).collect();
    let c = common::eval::certificate::coverage(&out.records, &polytopes).unwrap();
    let json = serde_json::to_string(&c).unwrap();
    let back: common::eval::certificate::CertificateReport = serde_json::from_str(&json).unwrap();
    assert_eq!(back, c);
}
