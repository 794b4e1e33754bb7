//! Process-level tests: the real binaries over real iceoryx2 services (the guards, waits and
//! oracle they share are in `support`).

use std::io::Read;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::io::scenario::Scenario;
use common::sim::runner::run_in_process;

mod support;
use support::*;

#[test]
fn offline_mode_over_processes_is_bit_identical_to_in_process() {
    let mut g = Guard::new("offline");
    let sets = ["--set", SLOW_OK, "--set", "mpc.resolve=offline"];
    let want = oracle_csv(&[SLOW_OK.to_string(), "mpc.resolve=offline".to_string()]);
    // First run: every agent computes its robot's sets and caches them; second: they load.
    for run in ["computed", "cached"] {
        let i = g.launch(run, &sets);
        let (status, err) = g.wait(i);
        assert!(status.success(), "{run}: launch failed: {err}");
        let got = std::fs::read_to_string(g.out(run).join("trajectory.csv")).unwrap();
        assert_eq!(got.lines().count(), 1 + 400 * 4);
        assert!(
            got == want,
            "{run}: offline trajectory differs from the in-process runner"
        );
        let cached = std::fs::read_dir(g.out("cache"))
            .unwrap()
            .filter(|e| !e.as_ref().unwrap().path().ends_with("cache.key"))
            .count();
        assert_eq!(
            cached, 4,
            "{run}: one cache file per robot (beside the cache's key)"
        );
        let s = summary(&g.out(run));
        assert_eq!(
            s["sdp"]["solves"], 0,
            "{run}: the offline policy never solves online"
        );
        let offline = s["sdp"]["offline"].as_u64().unwrap();
        let fallback = s["sdp"]["fallback"].as_u64().unwrap();
        assert_eq!(offline + fallback, 1600 - idle_steps(&got), "{run}");
        assert!(offline > 1500, "{run}: {offline} steps in a set");
    }
}

/// Steps where the MPC had nothing to do (`d = 0`).
fn idle_steps(csv: &str) -> u64 {
    csv.lines().filter(|l| l.contains(",idle,")).count() as u64
}

#[test]
fn lockstep_over_processes_is_bit_identical_to_in_process() {
    let mut g = Guard::new("equiv");
    let i = g.launch("run", &["--set", SLOW_OK]);
    let (status, err) = g.wait(i);
    assert!(status.success(), "launch failed: {err}");
    let got = std::fs::read_to_string(g.out("run").join("trajectory.csv")).unwrap();
    let want = oracle_csv(&[SLOW_OK.to_string()]);
    assert_eq!(got.lines().count(), 1 + 400 * 4);
    // Every state of every robot at every step, bit for bit (floats are written round-trip exact).
    assert!(
        got == want,
        "lockstep trajectory differs from the in-process runner"
    );
    let s = summary(&g.out("run"));
    // The coordinator's summary, accumulated step by step, is the in-process one.
    let sc = Scenario::paper_with(&[SLOW_OK.to_string()]).unwrap();
    let out = run_in_process(&sc.run_params().unwrap(), None, |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let info: common::io::record::RunInfo = serde_json::from_value(s["run"].clone()).unwrap();
    let run = common::io::record::RunOutcome {
        records: &out.records,
        reports: &out.reports,
        script: None,
    };
    let want =
        serde_json::to_value(common::io::record::Summary::of_run(&sc, run, info, 0.0)).unwrap();
    for k in [
        "steps",
        "rmse",
        "final",
        "rms_input",
        "certificate",
        "non_finite_rows",
    ] {
        assert_eq!(s[k], want[k], "{k}");
    }
    assert_eq!(s["sdp"]["solves"], want["sdp"]["solves"]);
    assert_eq!(s["run"]["mode"], "lockstep");
    assert_eq!(s["run"]["interrupted"], false);
    assert_eq!(s["run"]["finished"], true);
    assert_eq!(s["steps"], 400);
    // Every agent sent its end-of-run report (postcard over the report channel).
    let agents = s["agents"].as_array().unwrap();
    assert_eq!(agents.len(), 4);
    for (l, a) in agents.iter().enumerate() {
        assert_eq!(a["robot"], l as u64);
        assert_eq!(
            a["counters"]["samples_rejected"],
            serde_json::json!([0, 0, 0, 0, 0, 0, 0])
        );
        assert_eq!(a["counters"]["samples_missing"], 0);
        assert_eq!(a["counters"]["measurements_rejected"], 0);
    }
    assert!(
        wire::leftovers(&format!("{}run_", g.prefix)).is_empty(),
        "shared memory left behind"
    );
    // The plots (Figures 4-9) were drawn from the records: real PNG files.
    if Path::new(launch::plots::FONT_PATH).exists() {
        for f in [
            "states.png",
            "consensus.png",
            "inputs.png",
            "approximation.png",
        ] {
            let bytes =
                std::fs::read(g.out("run").join(f)).unwrap_or_else(|_| panic!("{f} missing"));
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{f} is not a PNG");
        }
    }
}

#[test]
fn realtime_mode_ticks_on_the_wall_clock_and_records() {
    let mut g = Guard::new("rt");
    // With a scripted attacker acting on the ticks as they come: a bias on robot 2 from step 5.
    let script = g.out("bias.toml");
    std::fs::write(
        &script,
        "[[event]]\nkind = \"sensor_bias\"\nrobot = 2\nfrom = 5\nbias = [0.5, 0.0]\n",
    )
    .unwrap();
    let script = script.display().to_string();
    let i = g.launch(
        "run",
        &[
            "--realtime",
            "--set",
            "run.duration_s=2",
            "--set",
            SLOW_OK,
            "--attack",
            &script,
        ],
    );
    let (status, err) = g.wait(i);
    assert!(status.success(), "{err}");
    let s = summary(&g.out("run"));
    // The attacker's one command reached robot 2's plant side (on whichever step it arrived).
    assert_eq!(s["agents"][1]["injections"], serde_json::json!([1, 0]));
    assert_eq!(s["attacks"]["windows"][0]["kind"], "sensor_bias");
    assert_eq!(s["run"]["mode"], "realtime");
    assert_eq!(s["run"]["interrupted"], false);
    // Every tick went out; what arrived was recorded in step order (late or not).
    assert_eq!(s["run"]["steps_completed"], 40);
    let csv = std::fs::read_to_string(g.out("run").join("trajectory.csv")).unwrap();
    let steps: Vec<u64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(!steps.is_empty() && steps.len() <= 160);
    assert!(steps.windows(2).all(|w| w[0] <= w[1]) && steps.iter().all(|&u| u < 40));
}

#[test]
fn a_killed_agent_is_detected_recorded_and_the_next_run_starts_cleanly() {
    let mut g = Guard::new("kill");
    let i = g.launch(
        "run",
        &[
            "--set",
            "run.duration_s=500",
            "--set",
            "mpc.resolve=triggered",
            "--set",
            SLOW_OK,
        ],
    );
    let dir = g.out("run");
    wait_rows(&dir, 4 * 30);
    let agent2 = pids(&dir)
        .into_iter()
        .find(|(n, _)| n == "agent-2")
        .unwrap()
        .1;
    signal(agent2 as u32, 9);
    let (status, err) = g.wait(i);
    assert!(!status.success(), "launch should fail when an agent dies");
    assert!(err.contains("agent-2"), "{err}");
    let s = summary(&dir);
    assert_eq!(s["run"]["failed_robots"], serde_json::json!([2]));
    let done = s["run"]["steps_completed"].as_u64().unwrap();
    assert!((30..10_000).contains(&done), "steps completed {done}");
    // The record is complete up to the failure: exactly 4 rows for each completed step.
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len() as u64, 4 * done);
    for (k, r) in rows.iter().enumerate() {
        assert!(r.starts_with(&format!("{},", k / 4)), "row {k}: {r}");
    }
    for (name, pid) in pids(&dir) {
        assert!(!pid_alive(pid), "{name} survived");
    }
    // A new run right after starts cleanly.
    // What a SIGKILLed launcher leaves in /dev/shm is removed by the next run; a live
    // process's files are not, nor those of a prefix that extends the dead one's.
    let mut dead = Command::new("true").spawn().unwrap();
    let dead_pid = dead.id();
    dead.wait().unwrap();
    let data = "0354a209029e7d094a819e2d4030ea331e6caaf0_1029966501081917641273265620319.data";
    let stale = format!("/dev/shm/sc_{dead_pid}_42_{data}");
    let live = format!("/dev/shm/sc_{}_42_{data}", std::process::id());
    let longer = format!("/dev/shm/sc_{dead_pid}_42_x_{data}");
    std::fs::write(&stale, b"x").unwrap();
    std::fs::write(&live, b"x").unwrap();
    std::fs::write(&longer, b"x").unwrap();
    let j = g.launch("again", &["--set", "run.duration_s=1", "--set", SLOW_OK]);
    let (status, err) = g.wait(j);
    assert!(status.success(), "second run failed: {err}");
    assert_eq!(summary(&g.out("again"))["steps"], 20);
    assert!(!Path::new(&stale).exists(), "a dead run's file was left");
    assert!(
        Path::new(&live).exists(),
        "a live process's file was removed"
    );
    assert!(
        Path::new(&longer).exists(),
        "another prefix's file was removed"
    );
    let _ = std::fs::remove_file(&live);
    let _ = std::fs::remove_file(&longer);
}

#[test]
fn sigint_stops_every_child_and_marks_the_run_interrupted() {
    let mut g = Guard::new("sigint");
    let i = g.launch(
        "run",
        &[
            "--set",
            "run.duration_s=500",
            "--set",
            "mpc.resolve=triggered",
            "--set",
            SLOW_OK,
        ],
    );
    let dir = g.out("run");
    wait_rows(&dir, 4 * 20);
    signal(g.children[i].id(), 2);
    let (status, err) = g.wait(i);
    assert_eq!(status.code(), Some(130), "{err}");
    let s = summary(&dir);
    assert_eq!(s["run"]["interrupted"], true);
    assert_eq!(s["run"]["failed_robots"], serde_json::json!([]));
    for (name, pid) in pids(&dir) {
        assert!(!pid_alive(pid), "{name} survived the launcher");
    }
    assert!(wire::leftovers(&format!("{}run_", g.prefix)).is_empty());
}

#[test]
fn two_runs_at_once_do_not_interfere() {
    let mut g = Guard::new("pair");
    let set = ["--set", "run.duration_s=2", "--set", SLOW_OK];
    let a = g.launch("a", &set);
    let b = g.launch("b", &[&set[..], &["--set", "delay.samples=3"]].concat());
    let (sa, ea) = g.wait(a);
    let (sb, eb) = g.wait(b);
    assert!(sa.success(), "{ea}");
    assert!(sb.success(), "{eb}");
    for run in ["a", "b"] {
        assert!(
            !g.out(run).join("run.key").exists() && !g.out(run).join("keys").exists(),
            "the run's keys outlived run {run}"
        );
    }
    let base = vec!["run.duration_s=2".to_string(), SLOW_OK.to_string()];
    let with_delay = [base.clone(), vec!["delay.samples=3".to_string()]].concat();
    assert!(
        std::fs::read_to_string(g.out("a").join("trajectory.csv")).unwrap() == oracle_csv(&base)
    );
    assert!(
        std::fs::read_to_string(g.out("b").join("trajectory.csv")).unwrap()
            == oracle_csv(&with_delay)
    );
}

#[test]
fn a_process_with_another_scenario_is_refused() {
    let g = Guard::new("hash");
    let dir = g.out("run");
    std::fs::create_dir_all(&dir).unwrap();
    let a = dir.join("a.toml");
    let b = dir.join("b.toml");
    std::fs::write(&a, Scenario::paper().to_toml()).unwrap();
    std::fs::write(
        &b,
        Scenario::paper_with(&["delay.samples=5".into()])
            .unwrap()
            .to_toml(),
    )
    .unwrap();
    let prefix = format!("{}run_", g.prefix);
    let key = dir.join("run.key");
    common::io::keys::create(&key, &[7; 32]).unwrap();
    let mut coordinator = Command::new(bin("coordinator"))
        .args(["--prefix", &prefix, "--scenario"])
        .arg(&a)
        .arg("--out")
        .arg(&dir)
        .arg("--key-file")
        .arg(&key)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = Command::new(bin("agent"))
        .args(["--id", "1", "--prefix", &prefix, "--scenario"])
        .arg(&b)
        .arg("--key-file")
        .arg(&key)
        .output()
        .unwrap();
    let _ = coordinator.kill();
    let _ = coordinator.wait();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("scenario hash mismatch"), "{err}");
}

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
        serde_json::json!([1, 2])
    );
}

#[test]
fn with_on_failure_continue_the_run_goes_on_without_the_dead_agent() {
    let mut g = Guard::new("cont");
    let i = g.launch(
        "run",
        &[
            "--set",
            "run.duration_s=8",
            "--set",
            "runtime.on_failure=continue",
            "--set",
            "mpc.resolve=triggered",
            "--set",
            SLOW_OK,
        ],
    );
    let dir = g.out("run");
    wait_rows(&dir, 4 * 20);
    let agent2 = pids(&dir)
        .into_iter()
        .find(|(n, _)| n == "agent-2")
        .unwrap()
        .1;
    signal(agent2 as u32, 9);
    let (status, err) = g.wait(i);
    assert!(
        !status.success(),
        "a failed child makes the launcher fail: {err}"
    );
    let s = summary(&dir);
    assert_eq!(s["run"]["failed_robots"], serde_json::json!([2]));
    assert_eq!(
        s["run"]["steps_completed"], 160,
        "the run went on to the end"
    );
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let last: Vec<&str> = csv.lines().filter(|l| l.starts_with("159,")).collect();
    assert_eq!(last.len(), 3, "the last step has the three live robots");
    assert!(last.iter().all(|l| l.split(',').nth(2) != Some("2")));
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

/// Column of the flags in trajectory.csv.
const FLAGS: usize = 16;

/// A trajectory.csv without its flags column.
fn without_flags(csv: &str) -> Vec<String> {
    csv.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != FLAGS)
                .map(|(_, c)| c)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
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
                robot3["samples_rejected"][5], 1,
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
            assert_eq!(robot3["samples_rejected"][2], 1, "{robot3}");
            assert!(
                got != oracle,
                "without authentication the forgery should have changed the run"
            );
        }
    }
}

/// Every attack that acts through the runtime (plant side, sender tampering, outsider forgery,
/// eavesdropped replay, link jamming, a seeded random stream), early so the run is short.
const MIXED_SCRIPT: &str = r#"
[[event]]
kind = "sensor_bias"
robot = 2
from = 10
to = 30
bias = [1.0, 0.0]

[[event]]
kind = "sensor_noise"
robot = 3
from = 12
to = 25
std = [0.05, 0.2]
seed = 4

[[event]]
kind = "actuator_sine"
robot = 1
from = 15
to = 40
amplitude = 40.0
freq_rad_s = 8.0

[[event]]
kind = "insider_offset"
robot = 4
receiver = 1
from = 20
to = 35
offset = [0.5, 0.0]

[[event]]
kind = "spoof"
robot = 4
receiver = 3
from = 10
to = 30
state = [3.0, 0.0]

[[event]]
kind = "replay"
robot = 4
receiver = 2
from = 25
to = 45
lag = 15

[[event]]
kind = "link_dos"
robot = 3
receiver = 1
from = 5
to = 50
probability = 0.5
seed = 8
"#;

/// Every message of `dir/messages.mcap`, decoded: `(topic, JSON)`, after checking that each
/// has its channel's JSON Schema's fields, no more and no fewer.
fn recorded_messages(dir: &Path) -> Vec<(String, serde_json::Value)> {
    let bytes = std::fs::read(dir.join("messages.mcap")).unwrap();
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        let schema: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        let required: Vec<&str> = schema["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| k.as_str().unwrap())
            .collect();
        assert_eq!(keys, required, "{}", m.channel.topic);
        out.push((m.channel.topic.clone(), v));
    }
    out
}

#[test]
fn a_recorded_attacked_run_holds_every_message_and_runs_the_same_bits() {
    let mut g = Guard::new("record");
    let script = g.out("mixed.toml");
    std::fs::write(&script, MIXED_SCRIPT).unwrap();
    let sets = [
        "run.duration_s=3".to_string(),
        "security.warmup_s=0.25".into(),
        SLOW_OK.into(),
    ];
    let mut args: Vec<&str> = sets.iter().flat_map(|x| ["--set", x.as_str()]).collect();
    let script_arg = script.display().to_string();
    args.extend(["--attack", &script_arg, "--record"]);
    let i = g.launch("run", &args);
    let (status, err) = g.wait(i);
    assert!(status.success(), "launch failed: {err}");
    let dir = g.out("run");
    let got = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    assert!(
        got == oracle_csv_attacked(&sets, Some(&script)),
        "the recorded run differs from the in-process one"
    );
    assert!(pids(&dir).iter().any(|(n, _)| n == "recorder"));

    let (steps, robots, delay) = (60u64, 4usize, 1u64);
    let messages = recorded_messages(&dir);
    let count = |f: &dyn Fn(&str, &serde_json::Value) -> bool| {
        messages.iter().filter(|(t, v)| f(t, v)).count() as u64
    };
    // The clock: one step tick per step, and every participant's acknowledgement of each.
    assert_eq!(count(&|t, v| t == "/tick" && v["command"] == 0), steps);
    assert_eq!(count(&|t, _| t == "/header"), 1);
    for (who, n) in [(wire::RECORDER.0, steps), (wire::ATTACKER.0, steps)]
        .into_iter()
        .chain((0..robots as u16).map(|l| (l, steps)))
    {
        assert_eq!(
            count(&|t, v| t == "/telemetry" && v["robot"] == who),
            n,
            "acks of {who}"
        );
    }
    // The robots' rows are the trajectory's: robot, step and state as written.
    let row = |l: u16, u: u64| {
        messages
            .iter()
            .find(|(t, v)| t == "/telemetry" && v["robot"] == l && v["step"] == u)
            .map(|(_, v)| v["state"].clone())
            .unwrap()
    };
    let line = got.lines().nth(1 + 4 * 30 + 2).unwrap();
    let x1: f64 = line.split(',').nth(3).unwrap().parse().unwrap();
    assert_eq!(row(2, 30)[0].as_f64().unwrap(), x1, "{line}");
    // What the sensor read, before any screening: robot 2's carries the script's bias of 1.0
    // on the position in steps 10-30, and nothing after.
    let bias = |steps: std::ops::Range<u64>| {
        let n = steps.end - steps.start;
        steps
            .map(|u| {
                let (_, v) = messages
                    .iter()
                    .find(|(t, v)| t == "/telemetry" && v["robot"] == 1 && v["step"] == u)
                    .unwrap();
                v["sensed"][0].as_f64().unwrap() - v["state"][0].as_f64().unwrap()
            })
            .sum::<f64>()
            / n as f64
    };
    assert!((bias(12..30) - 1.0).abs() < 0.1, "{}", bias(12..30));
    assert!(bias(40..60).abs() < 0.1, "{}", bias(40..60));
    // The edges: every edge of the graph, and what each robot took in is what reached it.
    let s = summary(&dir);
    let graph = Scenario::paper().graph().unwrap();
    for (from, to) in graph.edges() {
        let topic = format!("/edge/{}/{}", from.number(), to.number());
        assert!(count(&|t, _| t == topic) > 0, "{topic} missing");
    }
    for l in 0..robots {
        let counters = &s["agents"][l]["counters"];
        let rejected: u64 = counters["samples_rejected"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap())
            .sum();
        let taken = counters["samples_accepted"].as_u64().unwrap() + rejected;
        let arrived = count(&|t, v| {
            t.starts_with("/edge/")
                && t.ends_with(&format!("/{}", l + 1))
                && v["step"].as_u64().unwrap() + delay < steps
        });
        assert_eq!(arrived, taken, "robot {}: {counters}", l + 1);
        // The last acknowledgement carries the refusals the robot reported at the end, by
        // reason (what `launch top` shows while the run goes on).
        let (_, last) = messages
            .iter()
            .rfind(|(t, v)| t == "/telemetry" && v["robot"] == l as u16)
            .unwrap();
        let mut reported = counters["samples_rejected"].as_array().unwrap().clone();
        reported.push(counters["samples_early"].clone());
        assert_eq!(
            last["refused"].as_array().unwrap(),
            &reported,
            "robot {}",
            l + 1
        );
    }
    let refused = |l: usize| s["agents"][l]["counters"]["samples_rejected"].to_string();
    assert_ne!(
        refused(2),
        "[0,0,0,0,0,0,0]",
        "robot 3 refused the outsider's samples"
    );
    // The attack commands: what the robots applied or refused.
    let injections: u64 = (0..robots)
        .map(|l| {
            let i = &s["agents"][l]["injections"];
            i[0].as_u64().unwrap() + i[1].as_u64().unwrap()
        })
        .sum();
    assert!(injections > 0);
    assert_eq!(count(&|t, _| t.starts_with("/attack/")), injections);

    // Replay: without overrides every robot decides as recorded, bit for bit. With
    // authentication off, robot 3 takes the outsider's spoofed samples (edge 4 -> 3, steps
    // 10-30, due a step later) and robot 2 the replayed ones (4 -> 2, steps 25-45): each departs
    // inside its window; robots 1 and 4, whose attacks are an insider's and a jam, do not.
    let replay = |extra: &[&str]| {
        let o = Command::new(bin("launch"))
            .arg("replay")
            .arg(&dir)
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let same = replay(&[]);
    assert_eq!(
        same.matches("the same decisions as recorded").count(),
        robots,
        "{same}"
    );
    let off = replay(&["--set", "security.authenticate=false"]);
    let departs = |robot: usize| {
        let line = off
            .lines()
            .find(|l| l.starts_with(&format!("robot {robot}:")))
            .unwrap_or_else(|| panic!("{off}"));
        line.split("departs from the recording at step ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse::<u64>().ok())
    };
    assert!(departs(3).is_some_and(|u| (11..=31).contains(&u)), "{off}");
    // The replay's counters: robot 3, its tags no longer checked, refuses no bad tag and
    // takes the spoofed samples in; the run had refused them.
    let replayed: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("replay/summary.json")).unwrap())
            .unwrap();
    let r3 = &replayed["robots"][2];
    assert_eq!(r3["robot"], 3);
    assert_eq!(r3["first_departure"], departs(3).unwrap());
    let bad_tag = |c: &serde_json::Value| {
        c["samples_rejected"][common::security::sample::Rejection::BadTag as usize]
            .as_u64()
            .unwrap()
    };
    assert_eq!(bad_tag(&r3["counters"]), 0);
    assert!(bad_tag(&s["agents"][2]["counters"]) > 0);
    assert!(departs(2).is_some_and(|u| (26..=46).contains(&u)), "{off}");
    assert_eq!((departs(1), departs(4)), (None, None), "{off}");
    assert!(dir.join("replay/replay.csv").exists());
}

#[test]
fn a_scripted_attack_over_processes_equals_the_in_process_run_bit_for_bit() {
    for authenticate in [true, false] {
        let mut g = Guard::new(if authenticate {
            "script_on"
        } else {
            "script_off"
        });
        let script = g.out("mixed.toml");
        std::fs::write(&script, MIXED_SCRIPT).unwrap();
        let sets = [
            "run.duration_s=3".to_string(),
            "security.warmup_s=0.25".into(),
            format!("security.authenticate={authenticate}"),
            SLOW_OK.into(),
        ];
        let mut args: Vec<&str> = sets.iter().flat_map(|x| ["--set", x.as_str()]).collect();
        let script_arg = script.display().to_string();
        args.extend(["--attack", &script_arg]);
        // Attacked runs are recorded unless told not to.
        if !authenticate {
            args.push("--no-record");
        }
        let i = g.launch("run", &args);
        let (status, err) = g.wait(i);
        assert!(status.success(), "launch failed: {err}");
        let dir = g.out("run");
        assert_eq!(dir.join("messages.mcap").exists(), authenticate);
        let got = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
        let want = oracle_csv_attacked(&sets, Some(&script));
        assert_eq!(got.lines().count(), 1 + 60 * 4);
        assert!(
            got == want,
            "the attacked run over processes differs from in-process (authenticate {authenticate})"
        );
        let s = summary(&dir);
        let attacks = &s["attacks"];
        assert_eq!(attacks["windows"].as_array().unwrap().len(), 7, "{attacks}");
        let outsiders = attacks["outsider_accepted"].as_u64().unwrap();
        if authenticate {
            assert_eq!(outsiders, 0, "{attacks}");
            assert!(
                attacks["rejected"]["bad_tag"].as_u64().unwrap() > 0,
                "{attacks}"
            );
        } else {
            assert!(outsiders > 0, "{attacks}");
        }
        // The attacker took part: it appears in the process list and exited cleanly.
        assert!(pids(&dir).iter().any(|(n, _)| n == "attacker"));
        assert!(
            wire::leftovers(&format!("{}run_", g.prefix)).is_empty(),
            "shared memory left behind"
        );
    }
}

#[test]
fn a_killed_coordinator_takes_the_run_down_and_its_summary_is_rebuilt() {
    let mut g = Guard::new("coordkill");
    let i = g.launch(
        "run",
        &[
            "--set",
            "run.duration_s=500",
            "--set",
            "mpc.resolve=triggered",
            "--set",
            SLOW_OK,
        ],
    );
    let dir = g.out("run");
    wait_rows(&dir, 4 * 30);
    let procs = pids(&dir);
    let coordinator = procs.iter().find(|(n, _)| n == "coordinator").unwrap().1;
    signal(coordinator as u32, 9);
    let killed = Instant::now();
    let (status, err) = g.wait(i);
    eprintln!(
        "launcher exited {:.2} s after the coordinator was killed",
        killed.elapsed().as_secs_f64()
    );
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("coordinator failed first (killed by signal 9)"),
        "{err}"
    );
    for (name, pid) in &procs {
        assert!(!pid_alive(*pid), "{name} survived the coordinator");
    }
    // The summary is the records', not a stale checkpoint's: every complete step of the CSV.
    let s = summary(&dir);
    let rows = std::fs::read_to_string(dir.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert_eq!(s["run"]["finished"], true);
    assert!(
        s["run"]["recovered"]
            .as_str()
            .unwrap()
            .contains("killed by signal 9"),
        "{s}"
    );
    let steps = s["steps"].as_u64().unwrap();
    assert!(
        steps >= 30 && (4 * steps as usize..=4 * steps as usize + 3).contains(&rows),
        "steps {steps}, rows {rows}"
    );
    assert!(!dir.join("run.key").exists() && !dir.join("keys").exists());
}

#[test]
fn a_stopped_agent_is_torn_down() {
    let mut g = Guard::new("sigstop");
    let i = g.launch(
        "run",
        &[
            "--set",
            "run.duration_s=500",
            "--set",
            "mpc.resolve=triggered",
            "--set",
            "runtime.step_deadline_s=3",
        ],
    );
    let dir = g.out("run");
    wait_rows(&dir, 4 * 20);
    let procs = pids(&dir);
    let agent3 = procs.iter().find(|(n, _)| n == "agent-3").unwrap().1;
    signal(agent3 as u32, 19); // SIGSTOP: alive, but it will never answer
    let (status, err) = g.wait(i);
    assert_eq!(status.code(), Some(1), "{err}");
    for (name, pid) in &procs {
        assert!(!pid_alive(*pid), "{name} survived");
    }
    assert_eq!(
        summary(&dir)["run"]["failed_robots"],
        serde_json::json!([3])
    );
}

#[test]
fn runs_started_together_without_out_get_their_own_directories() {
    let g = Guard::new("samedir");
    let cwd = g.out("cwd");
    std::fs::create_dir_all(&cwd).unwrap();
    let start = || {
        Command::new(bin("launch"))
            .args(["run", "--in-process", "--set", "run.duration_s=0.5"])
            .current_dir(&cwd)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let children: Vec<Child> = (0..4).map(|_| start()).collect();
    for c in children {
        let out = c.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let dirs: Vec<PathBuf> = std::fs::read_dir(cwd.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(dirs.len(), 4, "{dirs:?}");
    for d in &dirs {
        assert_eq!(summary(d)["steps"], 10, "{}", d.display());
        let names: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(!names.iter().any(|n| n.ends_with(".tmp")), "{names:?}");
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
            serde_json::json!([0, 0]),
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

/// A tmux server of its own (a pseudo-terminal for a full-screen program), killed on drop.
struct Tmux(String);

impl Tmux {
    fn new(tag: &str) -> Self {
        Self(format!("sc-{tag}-{}", std::process::id()))
    }

    fn run(&self, args: &[&str]) -> std::process::Output {
        Command::new("tmux")
            .args(["-L", &self.0])
            .args(args)
            .output()
            .expect("tmux (scripts/setup.sh --test installs it)")
    }

    /// The screen's text.
    fn screen(&self) -> String {
        String::from_utf8_lossy(&self.run(&["capture-pane", "-p"]).stdout).into_owned()
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.run(&["kill-server"]);
    }
}

/// The steps done that a frame of `launch top` shows (`step 12 / 400`).
fn steps_shown(frame: &str) -> Option<u64> {
    let at = frame.find("| step ")? + "| step ".len();
    frame[at..].split(' ').next()?.parse().ok()
}

/// The robots a frame of `launch top` lists: rows whose first field is a robot number.
fn robots_shown(frame: &str) -> Vec<u64> {
    frame
        .lines()
        .skip_while(|l| !l.starts_with("robot"))
        .skip(1)
        .map_while(|l| l.split_whitespace().next()?.parse().ok())
        .collect()
}

/// Waits until `cond` holds for tmux's screen; returns that screen.
fn wait_screen(t: &Tmux, what: &str, cond: impl Fn(&str) -> bool) -> String {
    let t0 = Instant::now();
    loop {
        let screen = t.screen();
        if cond(&screen) {
            return screen;
        }
        assert!(
            t0.elapsed() < FAILSAFE,
            "the view never showed {what}:\n{screen}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_live_view_follows_a_run_and_exits_on_q_and_at_the_run_s_end() {
    let mut g = Guard::new("top");
    let dir = g.out("run");
    let prefix = format!("{}run_", g.prefix);
    // A text view started before its run waits for it and stays to the end.
    let text_view = Command::new(bin("launch"))
        .args(["top", "--prefix", &prefix, "--batch", "--refresh-ms", "100"])
        .args(["--wait-s", "600"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    g.children.push(text_view);
    let text_view = g.children.len() - 1;
    let script = g.out("bias.toml");
    std::fs::write(
        &script,
        "[[event]]\nkind = \"sensor_bias\"\nrobot = 2\nfrom = 0\nbias = [0.5, 0.0]\n",
    )
    .unwrap();
    let script = script.display().to_string();
    let run = g.launch(
        "run",
        &[
            "--realtime",
            "--set",
            "run.duration_s=600",
            "--set",
            SLOW_OK,
            "--attack",
            &script,
        ],
    );
    // The full-screen view in a pseudo-terminal, attached by the run's directory.
    let tmux = Tmux::new("top");
    let rc = g.out("top.rc");
    let view = format!(
        "{} top {} --wait-s 600; echo $? > {}; sleep 600",
        bin("launch").display(),
        dir.display(),
        rc.display()
    );
    let started = tmux.run(&["new-session", "-d", "-x", "120", "-y", "24", &view]);
    assert!(
        started.status.success(),
        "{}",
        String::from_utf8_lossy(&started.stderr)
    );
    let first = wait_screen(&tmux, "the four robots", |s| {
        robots_shown(s) == [1, 2, 3, 4] && steps_shown(s).is_some_and(|u| u > 0)
    });
    assert!(first.contains("snapshots checked"), "{first}");
    assert!(
        first.contains("attacks active: sensor_bias on 2"),
        "{first}"
    );
    let u = steps_shown(&first).unwrap();
    wait_screen(&tmux, "the step advancing", |s| {
        steps_shown(s).is_some_and(|v| v > u)
    });
    let sent = tmux.run(&["send-keys", "q"]);
    assert!(sent.status.success());
    let t0 = Instant::now();
    let code = loop {
        if let Some(c) = std::fs::read_to_string(&rc)
            .ok()
            .filter(|c| c.ends_with('\n'))
        {
            break c;
        }
        assert!(t0.elapsed() < FAILSAFE, "q did not end the view");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(code.trim(), "0", "q ends the view with exit code 0");
    // The run goes on without the view; Ctrl-C ends it, and the text view with it.
    wait_rows(&dir, 4 * (u as usize + 2));
    signal(g.children[run].id(), 2);
    let (status, err) = g.wait(run);
    assert_eq!(status.code(), Some(130), "{err}");
    let (status, err) = g.wait(text_view);
    let mut out = String::new();
    g.children[text_view]
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert!(status.success(), "{err}");
    let frames: Vec<&str> = out
        .split("launch top: ")
        .filter(|f| !f.trim().is_empty())
        .collect();
    let last = frames.last().expect("no frame");
    assert!(last.contains("| run ended"), "{last}");
    assert_eq!(robots_shown(last), [1, 2, 3, 4], "{last}");
    assert_eq!(
        steps_shown(last),
        summary(&dir)["run"]["steps_completed"].as_u64(),
        "{last}"
    );
    let shown: Vec<u64> = frames.iter().filter_map(|f| steps_shown(f)).collect();
    assert!(
        shown.windows(2).all(|w| w[0] <= w[1]) && shown.len() >= 2,
        "{shown:?}"
    );
    assert!(
        wire::leftovers(&prefix).is_empty(),
        "{:?}",
        wire::leftovers(&prefix)
    );
}

/// A bridge's counts (`bridge-<k>.json`).
fn bridge_counts(dir: &Path, k: usize) -> serde_json::Value {
    let path = dir.join(format!("bridge-{k}.json"));
    serde_json::from_slice(&std::fs::read(&path).expect("bridge counts")).unwrap()
}

/// The network namespaces the launcher with process id `pid` made (`sc<pid>n<run>h<k>`, the hub).
fn namespaces_of(pid: u32) -> Vec<String> {
    let out = Command::new("ip").args(["netns", "list"]).output();
    out.map(|o| {
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter_map(|l| l.split_whitespace().next())
            .filter(|n| n.starts_with(&format!("sc{pid}n")))
            .map(str::to_string)
            .collect()
    })
    .unwrap_or_default()
}

/// After a run over `hosts` hosts under `prefix` by launcher `launcher`: none of its
/// processes alive, none of its namespaces there, no shared-memory file of any host left.
fn nothing_left(dir: &Path, launcher: u32, prefix: &str, hosts: usize) {
    for (name, pid) in pids(dir) {
        assert!(!pid_alive(pid), "{prefix}: {name} survived");
    }
    assert!(
        namespaces_of(launcher).is_empty(),
        "{prefix}: namespaces left"
    );
    for k in 0..hosts {
        let p = wire::host_prefix(prefix, k);
        assert!(
            wire::leftovers(&p).is_empty(),
            "{prefix}: host {k}'s files left"
        );
    }
}

/// Lockstep across emulated hosts, whatever the link does: two hosts in network namespaces
/// through 1 ms +- 1 ms and 10% loss, three hosts (so that samples and ticks reach a host on
/// different streams) under the mixed attack script with its recorder, and two hosts on the
/// loopback fallback: every row equals the in-process run's, the crossing messages are all
/// there, and nothing is left behind.
#[test]
fn lockstep_across_emulated_hosts_is_bit_identical_through_delay_and_loss() {
    let mut g = Guard::new("hosts");
    let script = g.out("mixed.toml");
    std::fs::write(&script, MIXED_SCRIPT).unwrap();
    let script_arg = script.display().to_string();
    let sets = [
        "run.duration_s=3".to_string(),
        "security.warmup_s=0.25".into(),
        SLOW_OK.into(),
    ];
    let mut common_args: Vec<&str> = sets.iter().flat_map(|x| ["--set", x.as_str()]).collect();
    common_args.push("--netem");
    let two = [
        &common_args[..],
        &["delay 1ms 1ms loss 10%", "--hosts", "2"],
    ]
    .concat();
    let three = [
        &common_args[..],
        &["delay 1ms loss 5%", "--hosts", "3", "--attack", &script_arg],
    ]
    .concat();
    // What a launcher killed outright left (a hub of a dead pid) goes with the next run.
    let mut dead = Command::new("true").spawn().unwrap();
    let dead_pid = dead.id();
    dead.wait().unwrap();
    let stale = format!("sc{dead_pid}n0hub");
    let made = Command::new("ip")
        .args(["netns", "add", &stale])
        .status()
        .is_ok_and(|s| s.success());
    // Without `ip` on the PATH no namespace can be made: the loopback fallback, said so.
    let no_ip = [("PATH", "/nonexistent")];
    for (run, args, attacked, env) in [
        ("two", two.clone(), false, &[][..]),
        ("three", three, true, &[][..]),
        ("loopback", two, false, &no_ip[..]),
    ] {
        let i = g.launch_with(run, &args, env);
        let launcher = g.children[i].id();
        let (status, err) = g.wait(i);
        assert!(status.success(), "{run}: launch failed: {err}");
        assert_eq!(
            err.contains("share the loopback"),
            run == "loopback",
            "{err}"
        );
        let dir = g.out(run);
        let got = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
        let want = oracle_csv_attacked(&sets, attacked.then_some(script.as_path()));
        assert_eq!(got.lines().count(), 1 + 60 * 4);
        assert!(
            got == want,
            "{run}: the run across hosts differs from in-process"
        );
        let b1 = bridge_counts(&dir, 1);
        if run != "three" {
            // Robots 3 and 4 on host 1: the four edges 3 -> 1, 3 -> 2, 4 -> 1, 4 -> 2 cross
            // (eq. 93), and their acknowledgements; losses were retransmitted, never dropped.
            assert_eq!(b1["sent"]["edge"], 4 * 60, "{b1}");
            assert_eq!(b1["sent"]["telemetry"], 2 * 60, "{b1}");
            assert_eq!(bridge_counts(&dir, 0)["delivered"]["edge"], 4 * 60);
            assert!(b1["lost"].as_u64().unwrap() > 0, "{b1}");
        } else {
            // Hosts 1 and 2 tell each other every tick they see.
            assert_eq!(b1["sent"]["seen"], 60, "{b1}");
            assert_eq!(bridge_counts(&dir, 2)["delivered"]["seen"], 60);
            assert!(dir.join("messages.mcap").exists());
        }
        nothing_left(&dir, launcher, &format!("{}{run}_", g.prefix), 3);
        if made && run == "two" {
            assert!(
                namespaces_of(dead_pid).is_empty(),
                "a dead launcher's namespace"
            );
        }
    }
}

/// A bridge that alters every sample it carries (state + 1, tag kept: the test hook
/// `bridge::FORGE_TEST_ENV`) changes nothing with authentication on: every altered copy is
/// refused as a bad tag by its receiver, and every value of every row is the in-process run's
/// (only the flags say that something was refused).
#[test]
fn samples_altered_on_the_network_are_refused_end_to_end() {
    let mut g = Guard::new("altered");
    let sets = ["run.duration_s=2".to_string(), SLOW_OK.into()];
    let mut args: Vec<&str> = sets.iter().flat_map(|x| ["--set", x.as_str()]).collect();
    args.extend(["--hosts", "2"]);
    let i = g.launch_with("run", &args, &[(bridge::FORGE_TEST_ENV, "1")]);
    let (status, err) = g.wait(i);
    assert!(status.success(), "launch failed: {err}");
    let dir = g.out("run");
    let got = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    assert_eq!(without_flags(&got), without_flags(&oracle_csv(&sets)));
    let forged = bridge_counts(&dir, 1)["sent"]["forged"].as_u64().unwrap();
    assert_eq!(forged, 4 * 40);
    // The gone notice forged for robot 3 is refused by host 0's bridge: no robot was lost.
    assert_eq!(bridge_counts(&dir, 1)["sent"]["forged_gone"], 1);
    assert_eq!(bridge_counts(&dir, 0)["forged"], 1);
    let bad_tag = common::security::sample::Rejection::ALL
        .iter()
        .position(|r| r.name() == "bad_tag")
        .unwrap();
    let s = summary(&dir);
    let refused: Vec<u64> = s["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["counters"]["samples_rejected"][bad_tag].as_u64().unwrap())
        .collect();
    // Robots 1 and 2 hear robots 3 and 4 across the link; the altered copies of the last
    // step's samples are never taken (the run ends first).
    assert_eq!(refused[2..], [0, 0]);
    assert_eq!(refused[0] + refused[1], forged - 4, "{refused:?}");
    let accepted: u64 = s["agents"][0]["counters"]["insider_accepted"]
        .as_u64()
        .unwrap()
        + s["agents"][0]["counters"]["outsider_accepted"]
            .as_u64()
            .unwrap();
    assert_eq!(accepted, 0);
    assert_eq!(s["run"]["failed_robots"], serde_json::json!([]));
}

/// Killing one host's bridge mid-run: its host's robots are cut off and stopped at once; the
/// run stops (`on_failure = "stop"`) or goes on to its end with the robots of host 0
/// (`"continue"`); either way the launcher names the bridge as what failed first, and no
/// process, namespace or shared-memory file is left.
#[test]
fn a_killed_bridge_cuts_its_host_off_and_is_named() {
    for policy in ["stop", "continue"] {
        let mut g = Guard::new(&format!("bk_{policy}"));
        let duration = if policy == "stop" { "500" } else { "8" };
        let sets = [
            format!("run.duration_s={duration}"),
            format!("runtime.on_failure={policy}"),
            "mpc.resolve=triggered".into(),
            SLOW_OK.into(),
        ];
        let mut args: Vec<&str> = sets.iter().flat_map(|x| ["--set", x.as_str()]).collect();
        args.extend(["--hosts", "2"]);
        let i = g.launch("run", &args);
        let launcher = g.children[i].id();
        let dir = g.out("run");
        wait_rows(&dir, 4 * 30);
        let bridge = pids(&dir)
            .into_iter()
            .find(|(n, _)| n == "bridge-1")
            .unwrap()
            .1;
        signal(bridge as u32, 9);
        let (status, err) = g.wait(i);
        assert_eq!(status.code(), Some(1), "{policy}: {err}");
        assert!(err.contains("bridge-1 failed first"), "{policy}: {err}");
        // Stopping, the coordinator records the cut-off robots it found dead when it stopped
        // (the launcher stops both at once; one may be seen first); carrying on, both.
        let s = summary(&dir);
        let failed = s["run"]["failed_robots"].as_array().unwrap().clone();
        if policy == "stop" {
            assert!(
                !failed.is_empty() && failed.iter().all(|r| r == 3 || r == 4),
                "{}",
                s["run"]
            );
        } else {
            assert_eq!(failed, [3, 4], "{}", s["run"]);
        }
        if policy == "continue" {
            assert_eq!(
                s["run"]["steps_completed"], 160,
                "the run went on to the end"
            );
            let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
            let last: Vec<&str> = csv.lines().filter(|l| l.starts_with("159,")).collect();
            assert_eq!(last.len(), 2, "the last step has the robots of host 0");
        }
        nothing_left(&dir, launcher, &format!("{}run_", g.prefix), 2);
    }
}

/// Real time across two emulated hosts through 20 ms +- 5 ms and 5% loss: the summary's
/// `network` section gives each crossing edge's samples sent, lost (dropped: best effort in
/// real time) and delivered, and latencies no shorter than the link's least delay.
#[test]
fn realtime_across_hosts_counts_latency_and_loss_per_edge() {
    let mut g = Guard::new("hosts_rt");
    let i = g.launch(
        "run",
        &[
            "--realtime",
            "--hosts",
            "2",
            "--netem",
            "delay 20ms 5ms loss 5%",
            "--set",
            "run.duration_s=2",
            "--set",
            SLOW_OK,
        ],
    );
    let (status, err) = g.wait(i);
    assert!(status.success(), "launch failed: {err}");
    let net = summary(&g.out("run"))["network"].clone();
    assert_eq!(net["hosts"], 2, "{net}");
    let edges = net["edges"].as_array().unwrap();
    let mut pairs: Vec<(u64, u64)> = edges
        .iter()
        .map(|e| (e["from"].as_u64().unwrap(), e["to"].as_u64().unwrap()))
        .collect();
    pairs.sort();
    assert_eq!(pairs, [(3, 1), (3, 2), (4, 1), (4, 2)], "{net}");
    let mut lost = 0;
    for e in edges {
        let n = |f: &str| e[f].as_u64().unwrap();
        assert!(
            n("sent") > 0 && n("delivered") + n("lost") <= n("sent"),
            "{e}"
        );
        let median = e["latency_median_ms"].as_f64().unwrap();
        assert!(
            median >= 15.0 && e["latency_p99_ms"].as_f64().unwrap() >= median,
            "{e}"
        );
        lost += n("lost");
    }
    assert!(lost > 0, "{net}");
}

/// Two network namespaces joined by a veth pair, standing for two machines (removed on drop);
/// `None` where namespaces cannot be made (no `ip`, no privileges).
struct TwoMachines {
    names: [String; 2],
}

impl TwoMachines {
    /// Machine 0 at 10.79.0.1, machine 1 at 10.79.0.2.
    fn new() -> Option<Self> {
        let pid = std::process::id();
        let names = [format!("sct{pid}a"), format!("sct{pid}b")];
        let (va, vb) = (format!("sct{pid}va"), format!("sct{pid}vb"));
        let m = Self { names };
        let [a, b] = [m.names[0].as_str(), m.names[1].as_str()];
        let steps: [&[&str]; 11] = [
            &["netns", "add", a],
            &["netns", "add", b],
            &["link", "add", &va, "type", "veth", "peer", "name", &vb],
            &["link", "set", &va, "netns", a],
            &["link", "set", &vb, "netns", b],
            &["-n", a, "addr", "add", "10.79.0.1/24", "dev", &va],
            &["-n", b, "addr", "add", "10.79.0.2/24", "dev", &vb],
            &["-n", a, "link", "set", &va, "up"],
            &["-n", b, "link", "set", &vb, "up"],
            &["-n", a, "link", "set", "lo", "up"],
            &["-n", b, "link", "set", "lo", "up"],
        ];
        let ok = steps.iter().all(|args| {
            Command::new("ip")
                .args(*args)
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        });
        ok.then_some(m)
    }

    /// `program` run on machine `k`; on machine 1 also in a pid namespace of its own (as on
    /// another computer, its pids mean nothing to machine 0; its init's death kills the rest).
    fn command(&self, k: usize, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.names[k]]);
        if k == 1 {
            c.args(["unshare", "--pid", "--fork", "--kill-child", "--mount-proc"]);
        }
        c.arg(program);
        c
    }
}

impl Drop for TwoMachines {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}

/// The instructions for real machines, on two namespaces standing for them (machine 1 in its
/// own pid namespace too): `launch host` on one, `launch run --hosts-file` on the other. The
/// run is bit-identical to in-process; a host nobody runs, a host with another secret and a
/// host that dies mid-run each give a clear error, and nothing is left on either machine.
#[test]
fn real_hosts_take_their_part_and_fail_cleanly() {
    let Some(m) = TwoMachines::new() else {
        eprintln!("skipped: no network namespaces here (CI runs this as root)");
        return;
    };
    let mut g = Guard::new("real");
    let key = g.out("hosts.key");
    std::fs::write(&key, [7u8; 32]).unwrap();
    std::fs::write(g.out("other.key"), [8u8; 32]).unwrap();
    std::fs::write(
        g.out("hosts.toml"),
        "secret = \"hosts.key\"\n[[host]]\nlisten = \"tcp/10.79.0.1:7447\"\nrobots = [1, 2]\n\
         [[host]]\nname = \"b\"\nconnect = \"tcp/10.79.0.2:7447\"\nrobots = [3, 4]\n",
    )
    .unwrap();
    let host = |g: &mut Guard, secret: &str, out: &str| {
        let mut c = m.command(1, &bin("launch"));
        c.args([
            "host",
            "--name",
            "b",
            "--listen",
            "tcp/10.79.0.2:7447",
            "--secret",
        ])
        .arg(g.out(secret))
        .arg("--out")
        .arg(g.out(out))
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
        g.children.push(c.spawn().expect("spawning launch host"));
        g.children.len() - 1
    };
    let run = |g: &mut Guard, name: &str, sets: &[&str]| {
        let mut c = m.command(0, &bin("launch"));
        c.args(["run", "--prefix", &format!("{}{name}_", g.prefix), "--out"])
            .arg(g.out(name))
            .arg("--hosts-file")
            .arg(g.out("hosts.toml"))
            .args(sets.iter().flat_map(|s| ["--set", s]))
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        g.children.push(c.spawn().expect("spawning launch run"));
        g.children.len() - 1
    };
    let left = |g: &Guard, name: &str| {
        let prefix = format!("{}{name}_", g.prefix);
        for (what, pid) in pids(&g.out(name)) {
            assert!(!pid_alive(pid), "{name}: {what} survived");
        }
        for k in 0..2 {
            let p = wire::host_prefix(&prefix, k);
            assert!(
                wire::leftovers(&p).is_empty(),
                "{name}: host {k}'s files left"
            );
        }
    };

    // The run: host b takes robots 3 and 4 and both machines end well.
    let sets = ["run.duration_s=3".to_string(), SLOW_OK.into()];
    let set_args: Vec<&str> = sets.iter().map(String::as_str).collect();
    let h = host(&mut g, "hosts.key", "b-ok");
    let r = run(&mut g, "ok", &set_args);
    let (status, err) = g.wait(r);
    assert!(status.success(), "launch run failed: {err}");
    let (hs, herr) = g.wait(h);
    assert!(hs.success(), "launch host failed: {herr}");
    assert!(herr.contains("robots [3, 4]"), "{herr}");
    let got = std::fs::read_to_string(g.out("ok").join("trajectory.csv")).unwrap();
    assert!(
        got == oracle_csv(&sets),
        "the run over two machines differs from in-process"
    );
    assert!(
        !g.out("b-ok").join("keys").exists(),
        "the host keeps no key"
    );
    left(&g, "ok");

    // Nobody waits on machine 1: host 0's bridge names the host within the join timeout.
    let r = run(&mut g, "absent", &["runtime.join_timeout_s=3"]);
    let (status, err) = g.wait(r);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("host 1 `b` at tcp/10.79.0.2:7447 did not answer")
            && err.contains("launch host --name b"),
        "{err}"
    );
    left(&g, "absent");

    // A host with another secret refuses the job, and the launcher says why; the host waits
    // on (a stranger's job is no reason to stop) until its machine goes.
    let h = host(&mut g, "other.key", "b-other");
    let r = run(&mut g, "other", &["runtime.join_timeout_s=6"]);
    let (status, err) = g.wait(r);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("secrets differ"), "{err}");
    assert!(
        g.children[h].try_wait().unwrap().is_none(),
        "the host waits on"
    );
    signal(g.children[h].id(), 9);
    let (_, herr) = g.wait(h);
    assert!(herr.contains("refused a job"), "{herr}");
    left(&g, "other");

    // Machine 1 dies mid-run (its pid namespace with it): its robots are found gone through
    // host 0's bridge, and the run stops, naming them.
    let h = host(&mut g, "hosts.key", "b-dies");
    let r = run(&mut g, "dies", &[SLOW_OK, "run.duration_s=60"]);
    let dies = g.out("dies");
    wait_rows_of(Some(&mut g.children[r]), &dies, 4 * 20);
    signal(g.children[h].id(), 9);
    let (status, err) = g.wait(r);
    assert_eq!(status.code(), Some(1), "{err}");
    let s = summary(&g.out("dies"));
    let failed = s["run"]["failed_robots"].as_array().unwrap().clone();
    assert!(
        !failed.is_empty() && failed.iter().all(|r| r == 3 || r == 4),
        "{}",
        s["run"]
    );
    left(&g, "dies");
}
