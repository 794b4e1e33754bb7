//! Every example attack script measurably changes the trajectory (no defences yet), compared
//! with the same run without attack; the small slow actuator sinusoid is learned away.

use std::ops::ControlFlow;
use std::path::Path;

use common::attack::AttackScript;
use common::runner::{run_in_process, RunOutput};
use common::scenario::Scenario;

fn scenario() -> Scenario {
    // 14 s covers the scripts' window (8-12 s) and 2 s after; triggered re-solves keep it quick.
    Scenario::paper_with(&["run.duration_s=14".into(), "mpc.resolve=triggered".into()]).unwrap()
}

/// RMS of robot `l`'s consensus error component `i` over steps [160, 240) (8-12 s).
fn window_rmse(out: &RunOutput, l: usize, i: usize) -> f64 {
    let v: Vec<f64> = out
        .records
        .iter()
        .filter(|r| r.robot.index() == l && (160..240).contains(&r.step))
        .map(|r| r.d[i])
        .collect();
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

fn run(s: &Scenario, script: Option<&AttackScript>) -> RunOutput {
    run_in_process(s, script, |_| ControlFlow::Continue(())).unwrap()
}

#[test]
fn every_attack_kind_changes_the_trajectory() {
    let s = scenario();
    let clean = run(&s, None);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../attacks");
    // (script, target robot index): the factor by which the window RMSE of d grows is printed.
    let cases = [
        ("sensor_bias", 1),
        ("sensor_ramp", 1),
        ("sensor_scale", 1),
        ("sensor_noise", 1),
        ("sensor_dos", 2),
        ("actuator_bias", 0),
        ("actuator_sine", 3),
        ("actuator_noise", 0),
        ("combined", 1),
    ];
    for (name, l) in cases {
        let script =
            AttackScript::load(&dir.join(format!("{name}.toml")), s.robots(), s.run.ts_s).unwrap();
        let out = run(&s, Some(&script));
        assert_eq!(out.metrics.non_finite_rows, 0, "{name}: NaN or infinity");
        let growth = [0, 1].map(|i| window_rmse(&out, l, i) / window_rmse(&clean, l, i));
        println!(
            "{name:16} robot {}: window RMSE d1 x{:.1}, d2 x{:.1}",
            l + 1,
            growth[0],
            growth[1]
        );
        assert!(
            growth[0].max(growth[1]) > 3.0,
            "{name}: the attack barely shows ({growth:?})"
        );
        // Before the window nothing differs: attacks start exactly on their step.
        let before = |o: &RunOutput| {
            o.records
                .iter()
                .filter(|r| r.step < 160)
                .map(|r| r.state)
                .collect::<Vec<_>>()
        };
        assert_eq!(
            before(&out),
            before(&clean),
            "{name}: changed the run before its window"
        );
    }
}

#[test]
fn a_small_slow_actuator_sinusoid_is_learned_away() {
    let s = scenario();
    let clean = run(&s, None);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../attacks");
    let script =
        AttackScript::load(&dir.join("actuator_sine_slow.toml"), s.robots(), s.run.ts_s).unwrap();
    let out = run(&s, Some(&script));
    let growth = [0, 1].map(|i| window_rmse(&out, 3, i) / window_rmse(&clean, 3, i));
    println!(
        "actuator_sine_slow robot 4: window RMSE d1 x{:.2}, d2 x{:.2}",
        growth[0], growth[1]
    );
    // 5 sin(3 t) against |v| ~ 60: the fuzzy adaptation absorbs it (DESIGN.md section 9).
    assert!(growth[0] < 1.5 && growth[1] < 1.5, "{growth:?}");
}
