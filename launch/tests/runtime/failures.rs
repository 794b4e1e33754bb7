//! Failures of the run's processes: killed, stopped or interrupted children, a process of
//! another scenario, runs side by side; each is detected, recorded and cleaned up.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Instant;

use common::io::scenario::Scenario;

use crate::support::*;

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
