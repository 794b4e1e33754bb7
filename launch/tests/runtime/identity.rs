//! Runs over processes and the in-process run are the same bits: lockstep, offline, a
//! scripted attack, a recorded attacked run; real time ticks on the wall clock.

use std::ops::ControlFlow;
use std::path::Path;
use std::process::Command;

use common::io::scenario::Scenario;
use common::sim::runner::run_in_process;

use crate::support::*;
use crate::MIXED_SCRIPT;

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
        assert_eq!(a["robot"], l as u64 + 1, "robots are numbered from 1");
        let rejected = a["counters"]["samples_rejected"].as_object().unwrap();
        // Every reason by name (serde_json's map lists them sorted).
        let mut reasons = common::security::sample::Rejection::ALL.map(|r| r.name());
        reasons.sort_unstable();
        assert_eq!(
            rejected.keys().collect::<Vec<_>>(),
            reasons.iter().collect::<Vec<_>>()
        );
        assert!(rejected.values().all(|n| n == 0), "{rejected:?}");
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
            // The same figure as SVG, and its caption naming the run.
            let svg =
                std::fs::read_to_string(g.out("run").join(f.replace(".png", ".svg"))).unwrap();
            assert!(svg.starts_with("<svg"), "{f}: no SVG");
            let caption =
                std::fs::read_to_string(g.out("run").join(f.replace(".png", ".caption.md")))
                    .unwrap();
            assert!(caption.contains("run `run`: 4 robots"), "{caption}");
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
    assert_eq!(
        s["agents"][1]["injections"],
        serde_json::json!({"applied": 1, "refused": 0})
    );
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

/// Every message of `dir/messages.mcap`, decoded: `(topic, JSON)`, after checking that each
/// field is one its channel's JSON Schema describes, that every field the schema requires is
/// there, and that log and publish time agree and never go back on a channel.
fn recorded_messages(dir: &Path) -> Vec<(String, serde_json::Value)> {
    let bytes = std::fs::read(dir.join("messages.mcap")).unwrap();
    let mut out = Vec::new();
    let mut latest = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        let schema: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        let topic = &m.channel.topic;
        for k in v.as_object().unwrap().keys() {
            let p = &schema["properties"][k];
            assert!(p["description"].is_string(), "{topic}: {k} undescribed");
        }
        for k in schema["required"].as_array().unwrap() {
            assert!(v.get(k.as_str().unwrap()).is_some(), "{topic}: {k} missing");
        }
        assert_eq!(m.publish_time, m.log_time, "{topic}");
        let before = latest.insert(topic.clone(), m.log_time).unwrap_or(0);
        assert!(m.log_time >= before, "{topic}: log time goes back");
        out.push((topic.clone(), v));
    }
    out
}

/// The `run` metadata record of `dir/messages.mcap`.
fn recorded_metadata(dir: &Path) -> std::collections::BTreeMap<String, String> {
    let bytes = std::fs::read(dir.join("messages.mcap")).unwrap();
    let mut found = Vec::new();
    let mut chunks = 0;
    for r in mcap::read::LinearReader::new(&bytes).unwrap() {
        match r.unwrap() {
            mcap::records::Record::Metadata(m) if m.name == "run" => found.push(m.metadata),
            mcap::records::Record::Chunk { header, .. } => {
                assert_eq!(header.compression, "zstd");
                chunks += 1;
            }
            _ => {}
        }
    }
    assert!(chunks > 0);
    assert_eq!(found.len(), 1, "one run metadata record");
    found.pop().unwrap()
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
    let telemetry = |l: usize| format!("/robot/{l}/telemetry");
    // The clock: one step tick per step, and every participant's acknowledgement of each, on
    // its own channel; the header and every participant's hello.
    assert_eq!(count(&|t, v| t == "/tick" && v["command"] == "step"), steps);
    assert_eq!(count(&|t, _| t == "/header"), 1);
    assert_eq!(count(&|t, _| t == "/hello"), robots as u64 + 2);
    for l in 1..=robots {
        let hello = |t: &str, v: &serde_json::Value| t == "/hello" && v["robot"] == l;
        assert_eq!(count(&hello), 1, "robot {l}'s hello");
    }
    for topic in ["/recorder/ack", "/attacker/ack"]
        .into_iter()
        .map(String::from)
        .chain((1..=robots).map(telemetry))
    {
        assert_eq!(count(&|t, _| t == topic), steps, "{topic}");
    }
    assert_eq!(count(&|t, _| t == "/telemetry/other"), 0);
    // The Foxglove layout under docs/ plots what is there: each of its message paths names a
    // recorded topic and a field that every message of it holds (a number for plots, a name
    // for the state transitions).
    let layout: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/foxglove/paper-layout.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let mut paths = 0;
    for (panel, config) in layout["configById"].as_object().unwrap() {
        for p in config["paths"].as_array().unwrap() {
            let path = p["value"].as_str().unwrap();
            let (topic, field) = path.split_once('.').unwrap();
            let on_topic: Vec<&serde_json::Value> = messages
                .iter()
                .filter(|(t, _)| t == topic)
                .map(|(_, v)| v)
                .collect();
            assert!(!on_topic.is_empty(), "{panel}: {path}: no such topic");
            for v in on_topic {
                let x = field.split('.').fold(v, |v, k| &v[k]);
                let fits = match panel.starts_with("Plot") {
                    true => x.is_number(),
                    false => x.is_string(),
                };
                assert!(fits, "{panel}: {path} is {x}");
            }
            paths += 1;
        }
    }
    assert_eq!(paths, 6 * robots);
    let meta = recorded_metadata(&dir);
    assert_eq!(meta["scenario_hash"].len(), 16);
    assert!(meta["scenario"].contains("[run]"), "{meta:?}");
    assert!(meta["command_line"].contains("--record"), "{meta:?}");
    assert_eq!(meta["version"], env!("CARGO_PKG_VERSION"));
    assert!(meta.contains_key("commit") && meta.contains_key("dirty"));
    // The robots' rows are the trajectory's: robot, step and state as written.
    let row = |l: usize, u: u64| {
        messages
            .iter()
            .find(|(t, v)| *t == telemetry(l) && v["robot"] == l && v["step"] == u)
            .map(|(_, v)| v["state"].clone())
            .unwrap()
    };
    let line = got.lines().nth(1 + 4 * 30 + 2).unwrap();
    let x1: f64 = line.split(',').nth(3).unwrap().parse().unwrap();
    assert_eq!(row(3, 30)["position"].as_f64().unwrap(), x1, "{line}");
    // What the sensor read, before any screening: robot 2's carries the script's bias of 1.0
    // on the position in steps 10-30, and nothing after.
    let bias = |steps: std::ops::Range<u64>| {
        let n = steps.end - steps.start;
        steps
            .map(|u| {
                let (_, v) = messages
                    .iter()
                    .find(|(t, v)| *t == telemetry(2) && v["step"] == u)
                    .unwrap();
                v["sensed"]["position"].as_f64().unwrap() - v["state"]["position"].as_f64().unwrap()
            })
            .sum::<f64>()
            / n as f64
    };
    assert!((bias(12..30) - 1.0).abs() < 0.1, "{}", bias(12..30));
    assert!(bias(40..60).abs() < 0.1, "{}", bias(40..60));
    // The edges: every edge of the graph, and what each robot took in is what reached it.
    let s = summary(&dir);
    // The summary's provenance is the recording's.
    let p = &s["provenance"];
    assert_eq!(p["version"], meta["version"].as_str());
    assert_eq!(p["commit"], meta["commit"].as_str());
    assert_eq!(p["command_line"].to_string(), meta["command_line"]);
    let graph = Scenario::paper().graph().unwrap();
    for (from, to) in graph.edges() {
        let topic = format!("/edge/{}/{}", from.number(), to.number());
        assert!(count(&|t, _| t == topic) > 0, "{topic} missing");
    }
    for l in 0..robots {
        let counters = &s["agents"][l]["counters"];
        let rejected: u64 = counters["samples_rejected"]
            .as_object()
            .unwrap()
            .values()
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
            .rfind(|(t, _)| *t == telemetry(l + 1))
            .unwrap();
        let mut reported: Vec<serde_json::Value> = common::security::sample::Rejection::ALL
            .iter()
            .map(|r| counters["samples_rejected"][r.name()].clone())
            .collect();
        reported.push(counters["samples_early"].clone());
        let recorded: Vec<serde_json::Value> = wire::refusal_names()
            .iter()
            .map(|name| last["refused"][name].clone())
            .collect();
        assert_eq!(recorded, reported, "robot {}", l + 1);
    }
    let refused = |l: usize| -> u64 {
        let counts = s["agents"][l]["counters"]["samples_rejected"]
            .as_object()
            .unwrap();
        counts.values().map(|n| n.as_u64().unwrap()).sum()
    };
    assert_ne!(refused(2), 0, "robot 3 refused the outsider's samples");
    // The attack commands: what the robots applied or refused.
    let injections: u64 = (0..robots)
        .map(|l| {
            let i = &s["agents"][l]["injections"];
            i["applied"].as_u64().unwrap() + i["refused"].as_u64().unwrap()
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
    let bad_tag = |c: &serde_json::Value| c["samples_rejected"]["bad_tag"].as_u64().unwrap();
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
fn every_recorded_run_holds_the_header_and_every_hello() {
    // The recorder starts beside the agents and may join after they announced themselves and
    // after the coordinator sent its header: the header it records is the one it verified, and
    // the hellos come again at the first tick as their publishers' history.
    let mut g = Guard::new("hellos");
    let runs = 20;
    let mut held = 0;
    for k in 0..runs {
        let name = format!("rec{k}");
        let i = g.launch(
            &name,
            &["--set", "run.duration_s=0.25", "--set", SLOW_OK, "--record"],
        );
        let (status, err) = g.wait(i);
        assert!(status.success(), "run {k}: {err}");
        let messages = recorded_messages(&g.out(&name));
        let on = |topic: &str| messages.iter().filter(|(t, _)| t == topic).count();
        let roles: Vec<&str> = messages
            .iter()
            .filter(|(t, _)| t == "/hello")
            .map(|(_, v)| v["role"].as_str().unwrap())
            .collect();
        if on("/header") == 1 && roles.len() == 5 {
            assert_eq!(roles.iter().filter(|r| **r == "agent").count(), 4);
            assert!(roles.contains(&"recorder"));
            held += 1;
        }
    }
    assert_eq!(
        held, runs,
        "the header and 5 hellos in {held} of {runs} recordings"
    );
}
