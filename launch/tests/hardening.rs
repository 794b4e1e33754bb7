//! The second round of fault and bad-input trials, one test per class: values the validator
//! once accepted and then panicked on, inputs accepted silently, exit codes, key files,
//! nested prefixes, a hung robot in real time, tampered files, uncounted forgeries, a
//! diverging plant, a full disk. Each of them failed at ca35415.

use std::path::Path;
use std::process::{Command, Stdio};

use common::io::fields::{float_fields, HOSTILE};
use common::io::scenario::Scenario;

mod support;
use support::*;

/// Runs a binary to its end: exit code, standard output, standard error.
fn exec(name: &str, args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(bin(name))
        .args(args)
        .env(common::io::offline_cache::CACHE_ENV, "off")
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A path's text for an argument.
fn arg(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn every_float_field_through_set_exits_2_naming_it_or_runs_without_a_panic() {
    let g = Guard::new("floats");
    let paper = Scenario::paper();
    let (mut refused, mut accepted, mut ran) = (0, 0, 0);
    for f in float_fields(&paper) {
        let leaf = f.key.rsplit('.').next().unwrap().to_string();
        for v in HOSTILE {
            let set = f.set(&paper, v);
            let (code, _, err) = exec("launch", &["scenario", "--set", &set]);
            match Scenario::paper_with(std::slice::from_ref(&set)) {
                Err(_) => {
                    assert_eq!(code, Some(2), "{}={v}: {err}", f.name());
                    assert!(err.contains(&leaf), "{}={v}: {err}", f.name());
                    refused += 1;
                }
                Ok(_) => {
                    assert_eq!(code, Some(0), "{}={v}: {err}", f.name());
                    accepted += 1;
                }
            }
            // What the launcher itself turns into durations and steps: accepted values run.
            let launcher_side = f.key.starts_with("run.") || f.key.starts_with("runtime.");
            if code == Some(0) && launcher_side {
                let out = arg(&g.out(&format!("run{ran}")));
                let (code, _, err) = exec(
                    "launch",
                    &[
                        "run",
                        "--in-process",
                        "--out",
                        &out,
                        "--set",
                        &set,
                        "--set",
                        "run.duration_s=0.15",
                    ],
                );
                assert!(
                    matches!(code, Some(0 | 1)),
                    "{}={v}: {code:?} {err}",
                    f.name()
                );
                ran += 1;
            }
        }
    }
    println!("{refused} refused with the field named, {accepted} accepted, {ran} run");
    // Over processes too: a deadline too long for a Duration is refused before anything runs.
    let out = g.out("deadline");
    let (code, _, err) = exec(
        "launch",
        &[
            "run",
            "--out",
            &arg(&out),
            "--set",
            "runtime.step_deadline_s=1e20",
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("runtime.step_deadline_s"), "{err}");
    assert!(
        !out.join("processes.txt").exists(),
        "processes were spawned"
    );
    // Flags in seconds.
    for v in ["nan", "inf", "1e300", "-1"] {
        let wait = format!("--wait-s={v}");
        let (code, _, err) = exec("launch", &["top", "--prefix", "sc_none_", &wait]);
        assert_eq!(code, Some(2), "top {wait}: {err}");
        assert!(err.contains("--wait-s") && err.contains("seconds"), "{err}");
        let join = format!("--join-timeout-s={v}");
        let (code, _, err) = exec("bridge", &[&join, "--prefix", "sc_none_"]);
        assert_eq!(code, Some(2), "bridge {join}: {err}");
        let (code, _, err) = exec(
            "attacker",
            &[
                &join,
                "--prefix",
                "sc_none_",
                "--scenario",
                "x",
                "clear",
                "--robot",
                "1",
            ],
        );
        assert_eq!(code, Some(2), "attacker {join}: {err}");
    }
}

#[test]
fn what_was_accepted_silently_is_refused() {
    let g = Guard::new("silent");
    for v in ["nan", "inf", "-inf", "1.5"] {
        let (code, _, err) = exec(
            "launch",
            &[
                "run",
                "--in-process",
                "--out",
                &arg(&g.out("p")),
                "--set",
                &format!("graph.p={v}"),
            ],
        );
        assert_eq!(code, Some(2), "graph.p={v}: {err}");
        assert!(
            err.contains("graph.p") && err.contains("probability"),
            "{err}"
        );
    }
    let (code, _, err) = exec(
        "launch",
        &["run", "--hosts", "5", "--out", &arg(&g.out("h"))],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--hosts 5") && err.contains("4 robots"),
        "{err}"
    );
    // A hosts file that places robot 5 in a 4-robot run (refused at ca35415 already).
    std::fs::write(g.out("hosts.key"), [7u8; 32]).unwrap();
    let hosts =
        "secret = \"hosts.key\"\n[[host]]\nlisten = \"tcp/127.0.0.1:7447\"\nrobots = [1, 2]\n\
                 [[host]]\nname = \"b\"\nconnect = \"tcp/127.0.0.1:7448\"\nrobots = [3, 4, 5]\n";
    std::fs::write(g.out("hosts.toml"), hosts).unwrap();
    let (code, _, err) = exec(
        "launch",
        &[
            "run",
            "--hosts-file",
            &arg(&g.out("hosts.toml")),
            "--out",
            &arg(&g.out("hf")),
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("hosts.toml:8") && err.contains("robot 5"),
        "{err}"
    );
}

#[test]
fn inputs_a_user_got_wrong_exit_2_and_say_what_would_be_right() {
    let g = Guard::new("exits");
    let file = g.out("a-file");
    std::fs::write(&file, b"x").unwrap();
    let quick = ["--set", "run.duration_s=0.1"];
    let run = |extra: &[&str]| {
        let mut args = vec!["run"];
        args.extend_from_slice(extra);
        args.extend_from_slice(&quick);
        exec("launch", &args)
    };
    for (out, says) in [
        (arg(&file), "exists and is not a directory"),
        ("/proc/self/no/such".to_string(), "cannot be created"),
    ] {
        let (code, _, err) = run(&["--in-process", "--out", &out]);
        assert_eq!(code, Some(2), "--out {out}: {err}");
        assert!(err.contains(says) && err.contains(&out), "{err}");
    }
    for prefix in ["", "a/b_", "no_end", "sp ace_"] {
        let out = g.out("prefix");
        let (code, _, err) = run(&["--prefix", prefix, "--out", &arg(&out)]);
        assert_eq!(code, Some(2), "--prefix {prefix:?}: {err}");
        assert!(
            err.contains("--prefix") && err.contains("ending with '_'"),
            "{err}"
        );
        assert!(
            !out.join("processes.txt").exists(),
            "--prefix {prefix:?} spawned"
        );
    }
    // The attacker on a directory that is no run, and on a run that is over.
    let empty = g.out("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let (code, _, err) = exec(
        "attacker",
        &["--run", &arg(&empty), "clear", "--robot", "1"],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("not a run directory"), "{err}");
    let over = g.out("over");
    std::fs::create_dir_all(&over).unwrap();
    std::fs::write(over.join("prefix"), "sc_1_2_over_").unwrap();
    std::fs::write(over.join("scenario.toml"), Scenario::paper().to_toml()).unwrap();
    let (code, _, err) = exec("attacker", &["--run", &arg(&over), "clear", "--robot", "1"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("not a live run"), "{err}");
    // A value that is not finite names its flag, NaN spelled NaN.
    let (code, _, err) = exec(
        "attacker",
        &[
            "--run",
            &arg(&over),
            "sensor",
            "--robot",
            "1",
            "--bias",
            "nan,0",
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--bias: must be finite, got NaN"), "{err}");
    let (code, _, err) = exec("launch", &["scenario", "--set", "fuzzy.rate=NaN"]);
    assert_eq!(code, Some(2));
    assert!(
        err.contains("fuzzy.rate") && err.contains("got NaN") && !err.contains("string"),
        "{err}"
    );
    // Plots of what is no trajectory.
    let (code, _, err) = exec("launch", &["plot", &arg(&g.out("missing"))]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("trajectory.csv"), "{err}");
    let latin = g.out("latin");
    std::fs::create_dir_all(&latin).unwrap();
    std::fs::write(latin.join("trajectory.csv"), b"step,t_s\n\xe9\n").unwrap();
    let (code, _, err) = exec("launch", &["plot", &arg(&latin)]);
    assert_eq!(code, Some(2), "{err}");
    // Devices and directories are no secrets, and the hint to make one is not written into them.
    for secret in ["/dev/zero", "/dev/urandom", "/tmp"] {
        let (code, _, err) = exec(
            "launch",
            &[
                "host",
                "--name",
                "b",
                "--listen",
                "tcp/127.0.0.1:0",
                "--secret",
                secret,
            ],
        );
        assert_eq!(code, Some(2), "{secret}: {err}");
        assert!(
            err.contains("not a key file") && !err.contains("head -c"),
            "{err}"
        );
    }
    // Files too large to be a scenario, or endless, are refused before they are parsed.
    let big = g.out("big.toml");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(50 << 20)
        .unwrap();
    for path in [arg(&big), "/dev/zero".into()] {
        let (code, _, err) = exec("launch", &["scenario", &path]);
        assert_eq!(code, Some(2), "{path}: {err}");
        assert!(err.contains("larger than 4 MiB"), "{err}");
    }
}

/// Mode bits of a path.
fn mode(p: &Path) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    std::fs::symlink_metadata(p).unwrap().permissions().mode() & 0o777
}

#[test]
fn key_files_cannot_be_planted_or_outlive_their_launcher() {
    let mut g = Guard::new("keys");
    let target = g.out("target");
    std::fs::create_dir_all(&target).unwrap();
    // A `keys` link planted in the run directory: refused, its target untouched.
    let planted = g.out("planted");
    std::fs::create_dir_all(&planted).unwrap();
    std::os::unix::fs::symlink(&target, planted.join("keys")).unwrap();
    let i = g.launch("planted", &["--set", "run.duration_s=0.2"]);
    let (status, err) = g.wait(i);
    assert_eq!(status.code(), Some(2), "{err}");
    assert_eq!(
        std::fs::read_dir(&target).unwrap().count(),
        0,
        "written through the link"
    );
    // A key directory someone else made (with a readable key in it): refused, not reused.
    let made = g.out("made");
    std::fs::create_dir_all(made.join("keys")).unwrap();
    std::fs::write(made.join("keys").join("run.key"), [1u8; 32]).unwrap();
    let i = g.launch("made", &["--set", "run.duration_s=0.2"]);
    let (status, err) = g.wait(i);
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("exists already"), "{err}");
    // A recorded run keeps its run key beside the recording: a link planted there is replaced
    // by the key itself (0600), the link's target untouched.
    let rec = g.out("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let victim = target.join("victim");
    std::fs::write(&victim, b"mine").unwrap();
    std::os::unix::fs::symlink(&victim, rec.join("run.key")).unwrap();
    let i = g.launch(
        "rec",
        &["--set", "run.duration_s=0.5", "--set", SLOW_OK, "--record"],
    );
    let (status, err) = g.wait(i);
    assert!(status.success(), "{err}");
    assert_eq!(std::fs::read(&victim).unwrap(), b"mine");
    assert!(std::fs::symlink_metadata(rec.join("run.key"))
        .unwrap()
        .is_file());
    assert_eq!(mode(&rec.join("run.key")), 0o600);
    assert!(!rec.join("keys").exists());
    // While a run goes: its keys private, its shared global segment too; a SIGKILLed launcher
    // leaves them, and the next command on the directory removes them and says so.
    let i = g.launch("killed", &["--set", "run.duration_s=600", "--set", SLOW_OK]);
    let dir = g.out("killed");
    wait_rows(&dir, 4 * 5);
    let keys = dir.join("keys");
    assert_eq!(mode(&keys), 0o700);
    for k in ["run.key", "attacker.key", "bridges.key"] {
        assert_eq!(mode(&keys.join(k)), 0o600, "{k}");
    }
    let prefix = format!("{}killed_", g.prefix);
    let global: Vec<String> = wire::leftovers(&prefix)
        .into_iter()
        .filter(|f| f.ends_with(".global_mgmt"))
        .collect();
    assert_eq!(global.len(), 1, "{global:?}");
    assert_eq!(mode(&Path::new("/dev/shm").join(&global[0])), 0o600);
    signal(g.children[i].id(), 9);
    let _ = g.wait(i);
    assert!(
        keys.join("run.key").exists(),
        "a SIGKILLed launcher cannot remove its keys"
    );
    let (code, _, err) = exec("launch", &["plot", &arg(&dir)]);
    assert!(matches!(code, Some(0 | 2)), "{err}");
    assert!(err.contains("removed the keys left in"), "{err}");
    assert!(!keys.exists());
}

#[test]
fn ending_a_run_leaves_a_live_run_whose_prefix_extends_its_own_alone() {
    let mut g = Guard::new("nested");
    // `outer_` is a prefix of `outer_inner_`: the inner run starts first and outlives the outer.
    let inner = g.launch(
        "outer_inner",
        &["--set", "run.duration_s=600", "--set", SLOW_OK],
    );
    let inner_dir = g.out("outer_inner");
    wait_rows(&inner_dir, 4 * 5);
    let inner_prefix = format!("{}outer_inner_", g.prefix);
    let before = wire::leftovers(&inner_prefix);
    assert!(before.len() > 20, "{before:?}");
    let outer = g.launch("outer", &["--set", "run.duration_s=0.5", "--set", SLOW_OK]);
    let (status, err) = g.wait(outer);
    assert!(status.success(), "{err}");
    let after = wire::leftovers(&inner_prefix);
    let lost: Vec<&String> = before.iter().filter(|f| !after.contains(f)).collect();
    assert!(
        lost.is_empty(),
        "the outer run removed the inner run's {lost:?}"
    );
    assert!(wire::leftovers(&format!("{}outer_", g.prefix)).is_empty());
    // The inner run can still be joined: an operator's command takes, and says so.
    let (code, _, err) = exec(
        "attacker",
        &[
            "--run",
            &arg(&inner_dir),
            "sensor",
            "--robot",
            "2",
            "--bias",
            "0.5,0",
        ],
    );
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("robot 2 applied the command"), "{err}");
    signal(g.children[inner].id(), 2);
    let (status, err) = g.wait(inner);
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(
        wire::leftovers(&inner_prefix).is_empty(),
        "{:?}",
        wire::leftovers(&inner_prefix)
    );
}

#[test]
fn a_robot_hung_in_real_time_is_failed_at_its_deadline_and_marked_incomplete() {
    let mut g = Guard::new("hung");
    // Stop: the run ends at the deadline, with the complete steps. Continue: it goes on to its
    // end without robot 2, whose tail then has no row (not a perfect 0).
    for (policy, duration) in [("stop", "120"), ("continue", "10")] {
        let sets = [
            "--set".to_string(),
            format!("run.duration_s={duration}"),
            "--set".into(),
            format!("runtime.on_failure={policy}"),
            "--set".into(),
            "runtime.step_deadline_s=1".into(),
            "--realtime".into(),
        ];
        let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
        let i = g.launch(policy, &sets);
        let dir = g.out(policy);
        wait_rows(&dir, 4 * 5);
        let agent2 = pids(&dir)
            .into_iter()
            .find(|(n, _)| n == "agent-2")
            .unwrap()
            .1;
        signal(agent2 as u32, 19); // SIGSTOP
        let (status, err) = g.wait(i);
        assert_eq!(status.code(), Some(1), "{policy}: {err}");
        let s = summary(&dir);
        assert_eq!(
            s["run"]["failed_robots"],
            serde_json::json!([2]),
            "{policy}: {}",
            s["run"]
        );
        assert_eq!(s["incomplete"], serde_json::json!([2]), "{policy}: {s}");
        let steps = s["steps"].as_u64().unwrap();
        if policy == "stop" {
            assert!(
                steps < 2400,
                "the run stopped at the failure ({steps} steps)"
            );
        } else {
            assert_eq!(steps, 200, "the run went on to its end");
            assert!(
                s["final"]["tail_max_consensus"][1][0].is_null(),
                "{}",
                s["final"]
            );
            assert!(
                s["final"]["tail_max_consensus"][0][0].is_number(),
                "{}",
                s["final"]
            );
        }
    }
}

#[test]
fn a_diverging_plant_ends_the_run_failed_with_its_summary() {
    let mut g = Guard::new("diverge");
    let i = g.launch(
        "run",
        &["--set", "plant.forcing_amplitude=1e300", "--set", SLOW_OK],
    );
    let (status, err) = g.wait(i);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("state is not finite at step"), "{err}");
    let s = summary(&g.out("run"));
    let why = s["run"]["failure"].as_str().unwrap();
    assert!(why.contains("robot") && why.contains("step"), "{why}");
    assert!(
        s["run"]["recovered"].is_null(),
        "the coordinator's own summary was replaced"
    );
    assert_eq!(
        s["agents"].as_array().unwrap().len(),
        4,
        "the agents' reports were dropped"
    );
    assert!(!err.contains("wrote no final summary"), "{err}");
}

/// Rewrites `mcap` with robot `robot`'s telemetry of `step` changed by `edit`, every other
/// record as it was (an MCAP writer of its own: what someone altering a file would do).
fn alter_telemetry(mcap: &Path, robot: usize, step: u64, edit: impl Fn(&mut serde_json::Value)) {
    let bytes = std::fs::read(mcap).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = mcap::Writer::new(&mut out).unwrap();
    let topic = format!("/robot/{robot}/telemetry");
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        if m.channel.topic == topic {
            let mut v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            if v["step"] == step {
                edit(&mut v);
                m.data = serde_json::to_vec(&v).unwrap().into();
            }
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    std::fs::write(mcap, out.into_inner()).unwrap();
}

#[test]
fn altered_recordings_and_wrong_keys_are_refused() {
    let mut g = Guard::new("tamper");
    let i = g.launch(
        "rec",
        &["--set", "run.duration_s=1", "--set", SLOW_OK, "--record"],
    );
    let (status, err) = g.wait(i);
    assert!(status.success(), "{err}");
    let dir = g.out("rec");
    let (code, out, err) = exec("launch", &["replay", &arg(&dir)]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("bit for bit"), "{out}");
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("replay").join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(s["robots"][2]["telemetry_tags"]["verified"], 20, "{s}");
    // What robot 3's sensor read at step 10, edited: the replay would answer for a run that
    // never happened.
    alter_telemetry(&dir.join("messages.mcap"), 3, 10, |v| {
        v["sensed"]["position"] = 0.5.into()
    });
    let (code, _, err) = exec("launch", &["replay", &arg(&dir)]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("robot 3's telemetry does not verify") && err.contains("the first 10"),
        "{err}"
    );
    // A live view given a key that is not the run's says so instead of waiting.
    let j = g.launch("live", &["--set", "run.duration_s=60", "--realtime"]);
    let live = g.out("live");
    wait_rows(&live, 4 * 3);
    let wrong = g.out("wrong.key");
    std::fs::write(&wrong, [9u8; 32]).unwrap();
    let prefix = format!("{}live_", g.prefix);
    let (code, _, err) = exec(
        "launch",
        &[
            "top",
            "--prefix",
            &prefix,
            "--key-file",
            &arg(&wrong),
            "--batch",
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("not this run's key"), "{err}");
    signal(g.children[j].id(), 2);
    let _ = g.wait(j);
}

#[test]
fn forged_hellos_reports_and_commands_are_counted_and_the_attacker_says_what_took() {
    let mut g = Guard::new("counted");
    // Long enough for what follows; it must end by itself, for the agents' reports.
    let i = g.launch("run", &["--set", "run.duration_s=15", "--realtime"]);
    let dir = g.out("run");
    wait_rows(&dir, 4 * 3);
    let prefix = format!("{}run_", g.prefix);
    let node = wire::create_node(&prefix, "test-forger").unwrap();
    let limits = wire::Limits {
        robots: 4,
        delay: 1,
    };
    let hello = wire::publisher(&wire::hello_channel(&node, &limits).unwrap(), "hello").unwrap();
    let forged = wire::Hello {
        protocol: wire::PROTOCOL_VERSION,
        robot: 1,
        role: wire::Role::Agent as u8,
        scenario_hash: 0,
        pid: 1,
        tag: [5; common::security::auth::TAG_LEN],
    };
    wire::send(&hello, None, forged).unwrap();
    let report = wire::report_publisher(&wire::report_channel(&node, &limits).unwrap()).unwrap();
    wire::send_bytes(&report, &[3u8; 64]).unwrap();
    // An operator with a key that is not the run's attacker key: refused, and told so.
    let wrong = g.out("wrong.key");
    std::fs::write(&wrong, [9u8; 32]).unwrap();
    let (code, _, err) = exec(
        "attacker",
        &[
            "--run",
            &arg(&dir),
            "--key-file",
            &arg(&wrong),
            "actuator",
            "--robot",
            "3",
            "--bias",
            "5",
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("robot 3 refused the command") && err.contains("not this run's attacker key"),
        "{err}"
    );
    assert!(!err.contains("applied"), "{err}");
    let (status, err) = g.wait(i);
    assert!(status.success(), "{err}");
    drop((hello, report));
    let s = summary(&dir);
    let c = &s["control"];
    assert_eq!(c["hello"]["forged"], 1, "{c}");
    assert_eq!(
        c["report"]["malformed"].as_u64().unwrap() + c["report"]["forged"].as_u64().unwrap(),
        1,
        "{c}"
    );
    assert_eq!(c["attack"]["forged"], 1, "{c}");
    assert_eq!(
        s["agents"][2]["control"]["attack"]["forged"], 1,
        "{}",
        s["agents"][2]
    );
}

#[test]
fn a_full_disk_leaves_nothing_half_written() {
    let g = Guard::new("full");
    let mnt = g.out("tmpfs");
    std::fs::create_dir_all(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=4m", "tmpfs"])
        .arg(&mnt)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("skipped: cannot mount a tmpfs here (needs root)");
        return;
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(self.0).status();
        }
    }
    let _unmount = Unmount(&mnt);
    // Room left for: part of the trajectory; the trajectory but not the summary; the summary
    // but not every figure.
    for room_kb in [20u64, 90, 110, 200, 400] {
        let filler = mnt.join("filler");
        let _ = std::fs::remove_file(&filler);
        let out = mnt.join("run");
        let _ = std::fs::remove_dir_all(&out);
        let free = 4096 - 16 - room_kb;
        std::fs::write(&filler, vec![0u8; (free as usize) << 10]).unwrap();
        let (code, _, err) = exec(
            "launch",
            &[
                "run",
                "--in-process",
                "--out",
                &arg(&out),
                "--set",
                "run.duration_s=5",
            ],
        );
        println!("{room_kb} kB free: exit {code:?}");
        assert!(matches!(code, Some(0 | 1)), "{room_kb} kB: {code:?} {err}");
        let names: Vec<String> = std::fs::read_dir(&out)
            .map(|d| {
                d.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        assert!(
            !names.iter().any(|n| n.contains(".tmp")),
            "{room_kb} kB: {names:?}"
        );
        for n in names.iter().filter(|n| n.ends_with(".png")) {
            let png = std::fs::read(out.join(n)).unwrap();
            assert!(
                png.starts_with(b"\x89PNG") && png.ends_with(&[0xae, 0x42, 0x60, 0x82]),
                "{room_kb} kB: {n} is not a whole PNG ({} bytes)",
                png.len()
            );
        }
        for n in names.iter().filter(|n| n.ends_with(".svg")) {
            let svg = std::fs::read_to_string(out.join(n)).unwrap();
            assert!(
                svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
                "{room_kb} kB: {n} is not a whole SVG ({} bytes)",
                svg.len()
            );
        }
        if let Ok(text) = std::fs::read(out.join("summary.json")) {
            serde_json::from_slice::<serde_json::Value>(&text)
                .unwrap_or_else(|e| panic!("{room_kb} kB: summary.json half written: {e}"));
        }
        if code == Some(1) {
            assert!(err.contains("No space left"), "{room_kb} kB: {err}");
        }
    }
}
