//! Every example attack script against the paper scenario (in-process), with every defence off
//! and with the defaults on: what each attack does, what the defences give back, and that a
//! run without attack raises no alarm. The table is printed (`--nocapture`).
//!
//! The bounds asserted hold, with a margin, in every run of a 10-run ensemble (initial states
//! jittered, random attacks reseeded: `launch experiment attacks --in-process --ensemble 10
//! --duration-s 14 --set mpc.resolve=triggered`), not only in this one run. Claims that held in
//! most runs but not all are not asserted here; docs/RESULTS.md gives them with their counts
//! (the defences do not reliably help against sensor denial of service or noise, and one
//! run's own velocity burst at 7-9 s trips the velocity test, after which insider attacks
//! are not undone).

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;

use common::eval::assess::{assess, AttackReport};
use common::io::scenario::Scenario;
use common::security::attack::AttackScript;
use common::security::sample::Rejection;
use common::sim::runner::{run_in_process, RunOutput};

/// 14 s covers the scripts' window (8-12 s) and 2 s after; triggered re-solves keep it quick.
fn scenario(extra: &[&str]) -> Scenario {
    let mut sets = vec![
        "run.duration_s=14".to_string(),
        "mpc.resolve=triggered".into(),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    Scenario::paper_with(&sets).unwrap()
}

/// Every defence off, authentication included.
const OFF: [&str; 4] = [
    "security.authenticate=false",
    "security.plausibility=false",
    "security.consistency=false",
    "security.predict_max=0",
];

/// One example script per kind, named as the kind, and the combined one.
fn scripts() -> impl Iterator<Item = &'static str> {
    common::io::script::KINDS.into_iter().chain(["combined"])
}

fn script(s: &Scenario, name: &str) -> AttackScript {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../attacks");
    AttackScript::load(
        &dir.join(format!("{name}.toml")),
        &s.graph().unwrap(),
        s.run.ts_s,
        s.steps(),
    )
    .unwrap()
}

fn run(s: &Scenario, a: Option<&AttackScript>) -> RunOutput {
    run_in_process(&s.run_params().unwrap(), a, |_| ControlFlow::Continue(())).unwrap()
}

struct Case {
    report: AttackReport,
    out: RunOutput,
}

/// Runs every script under `s`, two at a time (the machines have 2 cores).
fn run_all(s: &Scenario) -> BTreeMap<&'static str, Case> {
    let g = s.graph().unwrap();
    let mut cases = BTreeMap::new();
    let names: Vec<&'static str> = scripts().collect();
    for pair in names.chunks(2) {
        let done: Vec<(&str, Case)> = std::thread::scope(|scope| {
            let handles: Vec<_> = pair
                .iter()
                .map(|&name| {
                    let g = &g;
                    scope.spawn(move || {
                        let a = script(s, name);
                        let out = run(s, Some(&a));
                        let report = assess(&out.records, &out.reports, &a, g, s.run.ts_s);
                        (name, Case { report, out })
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        cases.extend(done);
    }
    cases
}

/// Window RMSE of `d1` over all robots, from the report of the first event.
fn rmse(c: &Case) -> f64 {
    c.report.windows[0].rmse_all[0]
}

#[test]
fn attacks_with_and_without_defences() {
    let off = scenario(&OFF);
    let on = scenario(&[]);
    let g = on.graph().unwrap();
    // The same window on the clean run (the clean run does not depend on the defences: they
    // raise no alarm, checked below).
    let clean = run(&on, None);
    let clean_off = run(&off, None);
    // Bit for bit (solve times and the NaN of xi at step 0 aside).
    let path = |o: &RunOutput| -> Vec<[u64; 7]> {
        o.records
            .iter()
            .map(|r| {
                [
                    r.state[0],
                    r.state[1],
                    r.measured[0],
                    r.measured[1],
                    r.d[0],
                    r.d[1],
                    r.v,
                ]
                .map(f64::to_bits)
            })
            .collect()
    };
    assert!(
        path(&clean) == path(&clean_off),
        "defences changed a clean run"
    );
    let none = AttackScript { events: vec![] };
    let quiet = assess(&clean.records, &clean.reports, &none, &g, on.run.ts_s);
    assert_eq!(
        (quiet.measurement.alarms, quiet.samples.alarms),
        (0, 0),
        "false alarms without attack"
    );
    let baseline = |name: &str| {
        let a = script(&on, name);
        assess(&clean.records, &clean.reports, &a, &g, on.run.ts_s).windows[0].rmse_all[0]
    };
    let without = run_all(&off);
    let with = run_all(&on);
    println!(
        "{:20} {:>8} {:>9} {:>9} {:>7} {:>7} {:>6} {:>6} {:>8}",
        "attack", "clean", "off x", "on x", "det", "f.a.", "ttd s", "out.acc", "max|x|"
    );
    for name in scripts() {
        let base = baseline(name);
        let (w, d) = (&without[name], &with[name]);
        let r = &d.report;
        let ttd = r.windows[0].time_to_detect_s;
        println!(
            "{name:20} {base:8.4} {:9.2} {:9.2} {:7} {:7} {:>6} {:>6} {:8.2}",
            rmse(w) / base,
            rmse(d) / base,
            r.measurement.detections + r.samples.detections + r.authentication.detections,
            r.measurement.false_alarms + r.samples.false_alarms + r.authentication.false_alarms,
            ttd.map_or("-".into(), |t| format!("{t:.2}")),
            r.outsider_accepted,
            d.out
                .records
                .iter()
                .map(|x| x.state[0].abs())
                .fold(0.0, f64::max)
        );
        // Every attack changes the run when nothing defends against it.
        let moved = w
            .out
            .records
            .iter()
            .zip(&clean_off.records)
            .map(|(a, b)| (a.state[0] - b.state[0]).abs())
            .fold(0.0, f64::max);
        assert!(moved > 1e-6, "{name}: no effect without defences");
        // No NaN or infinity ever reaches a state, a measurement used, d or a command.
        assert_eq!(w.out.metrics.non_finite_rows, 0, "{name} (off)");
        assert_eq!(d.out.metrics.non_finite_rows, 0, "{name} (on)");
        assert_eq!(
            d.report.outsider_accepted, 0,
            "{name}: an outsider got through"
        );
    }
    let factor = |c: &BTreeMap<&str, Case>, name: &str| rmse(&c[name]) / baseline(name);
    // Strong attacks, visible without defences (smallest factor over the ensemble in brackets).
    for (name, at_least) in [
        ("sensor_bias", 5.0),        // 6.85
        ("sensor_scale", 100.0),     // 587
        ("sensor_noise", 4.0),       // 5.45
        ("sensor_dos", 20.0),        // 101
        ("actuator_sine", 2.0),      // 2.76
        ("actuator_noise", 1.5),     // 1.98
        ("spoof", 3.0),              // 4.57
        ("insider_offset", 1.8),     // 2.31
        ("insider_random", 5.0),     // 8.54
        ("insider_equivocate", 1.8), // 2.26
    ] {
        let f = factor(&without, name);
        assert!(f >= at_least, "{name}: x{f:.2} without defences");
    }
    // With the defences: back to the clean run (within 10%) where they undo the attack in every
    // run of the ensemble (largest factor 1.02, 1.02, 1.00, 1.00) ...
    for name in ["sensor_bias", "sensor_ramp", "spoof", "replay"] {
        let f = factor(&with, name);
        assert!(f <= 1.1, "{name}: x{f:.2} with defences");
    }
    // ... and never worse than without them where that held in every run (largest ratio on/off
    // in brackets). Not listed, because some run was worse with the defences: sensor noise
    // (x2.4), link DoS (x1.08), the insiders' replay, NaN and equivocation (x3.4, x1.5, x1.7).
    for name in [
        "sensor_scale",   // 0.81
        "sensor_dos",     // 0.69
        "actuator_bias",  // 1.00
        "actuator_sine",  // 1.00
        "actuator_noise", // 1.00
        "insider_offset", // 0.97
        "insider_random", // 0.99
        "combined",       // 0.43
    ] {
        let (on_f, off_f) = (factor(&with, name), factor(&without, name));
        assert!(
            on_f <= off_f * 1.05,
            "{name}: x{on_f:.2} on vs x{off_f:.2} off"
        );
    }
    // Each attack the guards can see is detected at once (sensor lies, insiders, NaN).
    for name in [
        "sensor_bias",
        "sensor_ramp",
        "sensor_noise",
        "spoof",
        "replay",
        "insider_offset",
        "insider_nan",
    ] {
        let t = with[name].report.windows[0].time_to_detect_s;
        assert!(t.is_some_and(|t| t <= 0.1), "{name}: detected after {t:?}");
    }
    // Authentication is what stops the outsiders: without it they get through.
    for name in ["spoof", "replay"] {
        assert!(without[name].report.outsider_accepted > 0, "{name}");
        assert!(with[name].report.rejected[Rejection::BadTag] > 0, "{name}");
    }
}

#[test]
fn the_small_slow_actuator_sinusoid_is_learned_away() {
    // 5 sin(3t) on robot 1: the fuzzy adaptation absorbs it as part of the unknown dynamics (its
    // one-step change is small against the forcing's), so it is not
    // among the attacks a reader can see. Checked with every defence off.
    let s = scenario(&OFF);
    let clean = run(&s, None);
    let a = script(&s, "actuator_sine_slow");
    let out = run(&s, Some(&a));
    let g = s.graph().unwrap();
    let w = |o: &RunOutput| assess(&o.records, &o.reports, &a, &g, s.run.ts_s).windows[0].clone();
    let (atk, base) = (w(&out), w(&clean));
    let growth = atk.rmse_target[0] / base.rmse_target[0];
    println!("actuator_sine_slow: window RMSE d1 x{growth:.3}");
    assert!(growth < 1.1, "x{growth}");
    // Nothing changes before the window starts.
    let before = |o: &RunOutput| -> Vec<[f64; 2]> {
        o.records
            .iter()
            .filter(|r| r.step < 160)
            .map(|r| r.state)
            .collect()
    };
    assert_eq!(before(&out), before(&clean));
}

#[test]
fn wmsr_keeps_normal_robots_together_where_the_graph_allows_it() {
    // The paper's graph cannot: robot 3 hears only robot 4. The scenario says so and why.
    let err = Scenario::paper_with(&["security.resilient=true".into()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("security.resilient") && err.contains("robot 3 hears only robots {4}"),
        "{err}"
    );
    // ... unless the scenario asks to run W-MSR where it is not shown to work.
    assert!(Scenario::paper_with(&[
        "security.resilient=true".into(),
        "security.require_robust=false".into()
    ])
    .is_ok());
    // The complete graph on 4 robots can: without any one robot the other three are 2-robust.
    // Guards off, so that only the filter stands between the insider (robot 4) and the others.
    let base = [
        "graph.topology=\"complete\"",
        "security.plausibility=false",
        "security.consistency=false",
    ];
    let with = |resilient: bool| {
        let mut sets = base.to_vec();
        let r = format!("security.resilient={resilient}");
        sets.push(&r);
        scenario(&sets)
    };
    // Normal robots 1-3 over 10-12 s: their spread and their distance from the consensus point.
    let spread = |o: &RunOutput| {
        let (mut dis, mut far) = (0.0f64, 0.0f64);
        for step in 200..240 {
            let xs: Vec<f64> = o
                .records
                .iter()
                .filter(|r| r.step == step && r.robot.0 < 3)
                .map(|r| r.state[0])
                .collect();
            let (lo, hi) = xs
                .iter()
                .fold((f64::MAX, f64::MIN), |(lo, hi), x| (lo.min(*x), hi.max(*x)));
            dis = dis.max(hi - lo);
            far = far.max(xs.iter().fold(0.0, |m, x| m.max(x.abs())));
        }
        (dis, far)
    };
    for name in ["insider_offset", "insider_random", "insider_equivocate"] {
        let (plain, filtered) = (with(false), with(true));
        let a = script(&plain, name);
        let (d0, f0) = spread(&run(&plain, Some(&a)));
        let (d1, f1) = spread(&run(&filtered, Some(&a)));
        let (dc, fc) = spread(&run(&filtered, None));
        println!(
            "{name:20} no filter: spread {d0:.4} |x| {f0:.4}; W-MSR: spread {d1:.4} |x| {f1:.4} (clean {dc:.4} / {fc:.4})"
        );
        // With W-MSR the normal robots stay as close as without the attack.
        assert!(d1 <= dc * 1.2 + 1e-3 && f1 <= fc * 1.2 + 1e-3, "{name}");
        // Without it the insider pulls them apart or away.
        assert!(
            d0 > 2.0 * d1 || f0 > 2.0 * f1,
            "{name}: the attack did nothing"
        );
    }
}

#[test]
fn the_input_bound_limits_what_a_false_measurement_can_command() {
    // Sign-flipped sensor on robot 2, no other defence: with LMI (58) and its clamp, |v2| stays
    // within v_max = 20; without them the MPC follows the lie much further.
    let peak = |bound: bool| {
        let flag = format!("security.input_bound={bound}");
        let mut sets = OFF.to_vec();
        sets.push(&flag);
        let s = scenario(&sets);
        let out = run(&s, Some(&script(&s, "sensor_scale")));
        out.records
            .iter()
            .filter(|r| r.robot.0 == 1)
            .map(|r| r.v2.abs())
            .fold(0.0, f64::max)
    };
    let (with, without) = (peak(true), peak(false));
    println!("sign flip: max |v2| {with:.1} with the input bound, {without:.1} without");
    assert!(with <= 20.0 + 1e-9, "{with}");
    assert!(without > 5.0 * 20.0, "{without}");
}
