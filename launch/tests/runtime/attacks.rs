//! Attacks on live agents: the injection port, a one-shot attacker, forged samples and
//! control messages, a Byzantine insider against W-MSR in a swarm.

use std::path::Path;
use std::process::Command;

use crate::support::*;
use crate::{without_flags, FLAGS};

#[test]
fn the_injection_port_reaches_the_plant_side_of_a_live_agent() {
    let mut g = Guard::new("inject");
    let i = g.launch("run", &["--set", "run.duration_s=6", "--set", SLOW_OK]);
    let dir = g.out("run");
    wait_rows(&dir, 4 * 10);
    // This test process acts as an operator holding the run's attacker key: a sensor bias of
    // +2 on robot 2.
    let attacker = common::security::auth::ControlKey::from_bytes(
        common::io::keys::read(&dir.join("keys").join("attacker.key")).unwrap(),
    );
    let prefix = format!("{}run_", g.prefix);
    let node = wire::create_node(&prefix, "test-injector").unwrap();
    let limits = wire::Limits {
        robots: 4,
        delay: 1,
    };
    let target = common::RobotId(1);
    let publisher = wire::publisher(
        &wire::attack_channel(&node, &limits, target).unwrap(),
        "attack",
    )
    .unwrap();
    let bias = common::security::attack::PlantEffect {
        sensor_bias: common::State::new(2.0, 0.0),
        ..Default::default()
    };
    // Two malformed commands first: an edge command naming a robot that does not exist (it
    // reached the graph unchecked and panicked the agent) and an unknown target. Refused,
    // counted, the agent carries on.
    let mut bad_receiver = wire::AttackCommand::edge(
        target,
        common::RobotId(0),
        0,
        common::security::attack::Tamper::Jam,
    );
    bad_receiver.receiver = u16::MAX;
    let mut bad_target = wire::AttackCommand::plant(target, 0, &bias);
    bad_target.target = 9;
    for (seq, mut cmd) in (1..).zip([
        bad_receiver,
        bad_target,
        wire::AttackCommand::plant(target, 0, &bias),
    ]) {
        cmd.seq = seq;
        wire::send(&publisher, None, wire::sign(cmd, &attacker)).unwrap();
    }
    let (status, err) = g.wait(i);
    assert!(status.success(), "{err}");
    drop(publisher);
    drop(node);
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|f| f.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    // Columns: step, t_s, robot, x1, x2, y1, y2, ...
    let biased = |r: &Vec<f64>| (r[5] - r[3] - 2.0).abs() < 1e-9;
    let robot2: Vec<&Vec<f64>> = rows.iter().filter(|r| r[2] == 2.0).collect();
    let first = robot2
        .iter()
        .position(|r| biased(r))
        .expect("the bias never reached robot 2's sensor");
    assert!(first >= 10, "landed at step {first}, before it was sent");
    assert!(
        robot2[first..].iter().all(|r| biased(r)),
        "the bias did not persist"
    );
    assert!(
        rows.iter().filter(|r| r[2] != 2.0).all(|r| r[5] == r[3]),
        "another robot's sensor changed"
    );
    assert_eq!(
        summary(&dir)["agents"][1]["injections"],
        serde_json::json!({"applied": 1, "refused": 2})
    );
}

#[test]
fn a_one_shot_attacker_command_takes_effect_on_a_live_run() {
    let mut g = Guard::new("oneshot");
    let i = g.launch("run", &["--set", "run.duration_s=8", "--set", SLOW_OK]);
    let dir = g.out("run");
    wait_rows(&dir, 4 * 10);
    let out = Command::new(bin("attacker"))
        .arg("--run")
        .arg(&dir)
        .args(["sensor", "--robot", "3", "--bias", "0,1.5"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (status, err) = g.wait(i);
    assert!(status.success(), "{err}");
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|f| f.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    // Columns: step, t_s, robot, x1, x2, y1, y2: robot 3's velocity reads 1.5 high from some step on.
    let robot3: Vec<&Vec<f64>> = rows.iter().filter(|r| r[2] == 3.0).collect();
    let first = robot3
        .iter()
        .position(|r| (r[6] - r[4] - 1.5).abs() < 1e-9)
        .expect("the command never took effect");
    assert!(
        first >= 10
            && robot3[first..]
                .iter()
                .all(|r| (r[6] - r[4] - 1.5).abs() < 1e-9)
    );
    assert!(rows.iter().filter(|r| r[2] != 3.0).all(|r| r[6] == r[4]));
    // Malformed commands are refused with a message, not a panic.
    let bad = Command::new(bin("attacker"))
        .arg("--run")
        .arg(&dir)
        .args(["actuator", "--robot", "0", "--bias", "1"])
        .output()
        .unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("--robot 0"));
}

#[test]
fn a_one_shot_window_ahead_lands_on_its_exact_steps_without_waiting_for_it() {
    // Real time (20 steps a second) so that the window, 6 s to 7 s, is still ahead when the
    // attacker has learnt the step (it starts at step 10 or later).
    let mut g = Guard::new("window");
    let i = g.launch(
        "run",
        &["--set", "run.duration_s=9", "--set", SLOW_OK, "--realtime"],
    );
    let dir = g.out("run");
    wait_rows(&dir, 4 * 10);
    let out = Command::new(bin("attacker"))
        .arg("--run")
        .arg(&dir)
        .args([
            "sensor", "--robot", "2", "--bias", "0,1.5", "--from", "6s", "--to", "7s",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // It returned with both commands queued, not after the window.
    assert!(
        err.contains("queued the command: it applies from step 120, cleared at step 140"),
        "{err}"
    );
    let (status, err) = g.wait(i);
    assert!(status.success(), "{err}");
    // Robot 2's velocity reads 1.5 high in steps 120-139 exactly (columns: step, t_s, robot,
    // x1, x2, y1, y2).
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let biased: Vec<u64> = csv
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|f| f.parse().unwrap_or(f64::NAN))
                .collect::<Vec<f64>>()
        })
        .filter(|r| r[2] == 2.0 && (r[6] - r[4] - 1.5).abs() < 1e-9)
        .map(|r| r[0] as u64)
        .collect();
    assert_eq!(biased, (120..140).collect::<Vec<u64>>());
}

/// Forges robot 4's sample to robot 3 for a step ahead of the run, as an outsider without the key.
fn forge_sample_4_to_3(prefix: &str, dir: &Path, step: u64) {
    let node = wire::create_node(prefix, "test-forger").unwrap();
    let limits = wire::Limits {
        robots: 4,
        delay: 1,
    };
    let edge = wire::edge_channel(&node, &limits, common::RobotId(3), common::RobotId(2)).unwrap();
    let publisher = wire::publisher(&edge, "edge").unwrap();
    let forged = wire::WireSample {
        from: 3,
        to: 2,
        // Sequence 0: taken in before the genuine sample of the same step (samples are taken
        // in by sender, step, sequence number), so without authentication it wins.
        seq: 0,
        step,
        state: [5.0, 0.0],
        tag: [0; 32],
        origin: common::security::sample::Origin::Outsider as u8,
    };
    wire::send(&publisher, None, forged).unwrap();
    // Stay until the run is past that step: the sample must not vanish with this publisher.
    wait_rows(dir, 4 * (step as usize + 2));
}

fn current_step(dir: &Path) -> u64 {
    let n = std::fs::read_to_string(dir.join("trajectory.csv"))
        .map_or(0, |s| s.lines().count().saturating_sub(1));
    (n / 4) as u64
}

#[test]
fn forged_samples_are_refused_with_authentication_and_accepted_without() {
    for authenticate in [true, false] {
        let mut g = Guard::new(if authenticate { "auth_on" } else { "auth_off" });
        let set = format!("security.authenticate={authenticate}");
        let i = g.launch(
            "run",
            &[
                "--set",
                "run.duration_s=40",
                "--set",
                &set,
                "--set",
                SLOW_OK,
            ],
        );
        let dir = g.out("run");
        wait_rows(&dir, 4 * 20);
        let target = current_step(&dir) + 150;
        forge_sample_4_to_3(&format!("{}run_", g.prefix), &dir, target);
        let (status, err) = g.wait(i);
        assert!(status.success(), "{err}");
        let got = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
        let oracle = oracle_csv(&["run.duration_s=40".into(), set.clone(), SLOW_OK.into()]);
        let robot3 = &summary(&dir)["agents"][2]["counters"];
        if authenticate {
            assert_eq!(
                robot3["samples_rejected"]["bad_tag"], 1,
                "the forgery was not refused as a bad tag: {robot3}"
            );
            // Nothing changed but the alarm: one row flagged (bit 15: failed authentication).
            assert!(
                without_flags(&got) == without_flags(&oracle),
                "a refused forgery changed the run"
            );
            let flagged = got
                .lines()
                .skip(1)
                .filter(|l| {
                    l.split(',').nth(FLAGS).unwrap().parse::<u32>().unwrap() & (1 << 15) != 0
                })
                .count();
            assert_eq!(flagged, 1);
        } else {
            // Accepted in place of the genuine sample (which then arrives as a duplicate).
            assert_eq!(robot3["samples_rejected"]["duplicate"], 1, "{robot3}");
            assert!(
                got != oracle,
                "without authentication the forgery should have changed the run"
            );
        }
    }
}

#[test]
fn forged_control_messages_are_refused_and_the_run_is_unchanged() {
    let mut g = Guard::new("forge");
    let set = ["--set", "run.duration_s=30", "--set", SLOW_OK];
    let i = g.launch("run", &set);
    let dir = g.out("run");
    wait_rows(&dir, 4 * 10);
    // A process of the same user, without the run's keys: it tries to publish ticks, forges
    // telemetry rows for every robot and steps to come, and an attack command per robot
    // (unsigned, and signed with another run's key).
    let prefix = format!("{}run_", g.prefix);
    let node = wire::create_node(&prefix, "test-forger").unwrap();
    let limits = wire::Limits {
        robots: 4,
        delay: 1,
    };
    // The tick channel admits one publisher, the coordinator's: a second is refused by
    // iceoryx2 itself (forged ticks from a process that got there first fail the tag; the
    // agents' unit of that is `wire::verify`).
    assert!(
        wire::publisher(&wire::tick_channel(&node, &limits).unwrap(), "tick").is_err(),
        "a second tick publisher was admitted"
    );
    let telemetry = wire::publisher(
        &wire::telemetry_channel(&node, &limits).unwrap(),
        "telemetry",
    )
    .unwrap();
    let wrong = common::security::auth::RunKey::from_seed(99);
    let mut forged_rows = 0;
    let mut ports = Vec::new();
    for l in 0..4u16 {
        for u in 0..8u64 {
            let mut t = wire::Telemetry::ack(u + 200, common::RobotId(l));
            t.state = [9.0, 9.0];
            wire::send(&telemetry, None, t).unwrap();
            forged_rows += 1;
        }
        let port = wire::publisher(
            &wire::attack_channel(&node, &limits, common::RobotId(l)).unwrap(),
            "attack",
        )
        .unwrap();
        let bias = common::security::attack::PlantEffect {
            sensor_bias: common::State::new(3.0, 0.0),
            ..Default::default()
        };
        let mut cmd = wire::AttackCommand::plant(common::RobotId(l), 0, &bias);
        cmd.seq = u64::MAX;
        wire::send(&port, None, cmd).unwrap();
        let signed_elsewhere = wire::sign(
            cmd,
            &wrong.control_key(common::security::auth::Signer::Attacker),
        );
        wire::send(&port, None, signed_elsewhere).unwrap();
        // Kept until the agent has drained it (a publisher's samples go with it).
        ports.push(port);
    }
    let (status, err) = g.wait(i);
    drop(ports);
    assert!(status.success(), "{err}");
    let base = vec!["run.duration_s=30".to_string(), SLOW_OK.to_string()];
    assert!(
        std::fs::read_to_string(dir.join("trajectory.csv")).unwrap() == oracle_csv(&base),
        "the forgeries changed the run"
    );
    let s = summary(&dir);
    // By kind: the coordinator's refused acknowledgements, the agents' attack commands.
    assert_eq!(
        s["control"]["telemetry"]["forged"].as_u64().unwrap(),
        forged_rows,
        "coordinator's refusals: {}",
        s["control"]
    );
    assert_eq!(s["control"]["attack"]["forged"], 8, "{}", s["control"]);
    for (l, a) in s["agents"].as_array().unwrap().iter().enumerate() {
        // Both forged commands; nothing applied.
        assert_eq!(a["control"]["attack"]["forged"], 2, "robot {}: {a}", l + 1);
        assert_eq!(
            a["injections"],
            serde_json::json!({"applied": 0, "refused": 0}),
            "robot {}",
            l + 1
        );
    }
}

/// Robot 5 of a 16-robot swarm, a Byzantine insider: adds 1.5 to the position it sends from 1 s.
const INSIDER_5: &str =
    "[[event]]\nkind = \"insider_offset\"\nrobot = 5\nfrom = \"1s\"\noffset = [1.5, 0.0]\n";

/// Agreement and safety of the robots other than `insider` (1-based): the largest spread of
/// their positions over the last 20 steps, and the largest distance of a position outside the
/// interval of their initial positions.
fn agreement_and_safety(csv: &str, insider: u16) -> (f64, f64) {
    let rows = common::io::record::read_rows(csv, "trajectory.csv").unwrap();
    let normal: Vec<_> = rows
        .iter()
        .filter(|r| r.robot.number() != insider as usize)
        .collect();
    let (lo, hi) = normal
        .iter()
        .filter(|r| r.step == 0)
        .fold((f64::MAX, f64::MIN), |(lo, hi), r| {
            (lo.min(r.state[0]), hi.max(r.state[0]))
        });
    let last = rows.iter().map(|r| r.step).max().unwrap();
    let spread = (last - 20..=last)
        .map(|u| {
            let xs = normal.iter().filter(|r| r.step == u).map(|r| r.state[0]);
            let (a, b) = xs.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
            b - a
        })
        .fold(0.0, f64::max);
    let outside = normal
        .iter()
        .map(|r| (lo - r.state[0]).max(r.state[0] - hi).max(0.0))
        .fold(0.0, f64::max);
    (spread, outside)
}

#[test]
fn w_msr_over_processes_keeps_16_robots_together_against_an_insider() {
    let mut g = Guard::new("wmsr16");
    let script = g.out("insider.toml");
    std::fs::write(&script, INSIDER_5).unwrap();
    let script_arg = script.display().to_string();
    // robust:3 is shown to work for F = 1; the guards are off so that only W-MSR filters.
    let sets = [
        "run.duration_s=6",
        "mpc.resolve=offline",
        "security.plausibility=false",
        "security.consistency=false",
        SLOW_OK,
    ];
    let mut results = Vec::new();
    for (run, resilient, attacked) in [
        ("clean", true, false),
        ("plain", false, true),
        ("wmsr", true, true),
    ] {
        let filter = format!("security.resilient={resilient}");
        let mut args = vec!["--robots", "16", "--topology", "robust:3", "--seed", "1"];
        for set in sets.iter().chain([&filter.as_str()]) {
            args.extend(["--set", set]);
        }
        if attacked {
            args.extend(["--attack", &script_arg]);
        }
        let i = g.launch(run, &args);
        let (status, err) = g.wait(i);
        assert!(status.success(), "{run}: launch failed: {err}");
        let csv = std::fs::read_to_string(g.out(run).join("trajectory.csv")).unwrap();
        assert_eq!(csv.lines().count(), 1 + 120 * 16, "{run}");
        if run == "wmsr" {
            // Over processes as in-process, bit for bit.
            let mut overrides = common::io::swarm::SwarmSpec {
                robots: 16,
                topology: common::io::swarm::TopologySpec::Robust(3),
                seed: 1,
            }
            .overrides();
            overrides.extend(sets.iter().chain([&filter.as_str()]).map(|s| s.to_string()));
            assert!(
                csv == oracle_csv_attacked(&overrides, Some(&script)),
                "the W-MSR run over processes differs from in-process"
            );
        }
        results.push(agreement_and_safety(&csv, 5));
    }
    let [(clean, clean_out), (plain, _), (wmsr, wmsr_out)] = results[..] else {
        unreachable!()
    };
    println!("spread: clean {clean:.4}, insider without filter {plain:.4}, with W-MSR {wmsr:.4}");
    // Agreement: with W-MSR as close as without the attack (measured: 0.0265 vs 0.0284) ...
    assert!(
        wmsr <= 1.5 * clean + 0.005,
        "W-MSR spread {wmsr} vs clean {clean}"
    );
    // ... where without it the insider pulls them apart (measured: 0.146).
    assert!(
        plain > 2.0 * wmsr,
        "no filter {plain} vs W-MSR {wmsr}: the attack did nothing"
    );
    // Safety: the normal robots stay within their initial positions' interval.
    assert_eq!(clean_out, 0.0);
    assert_eq!(wmsr_out, 0.0, "a normal robot left the hull by {wmsr_out}");
}
