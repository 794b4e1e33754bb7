//! Helpers shared by the process-level tests: the binaries, a guard per run (its prefix and
//! directory, cleaned up on every path), waits on conditions (never on a fixed time), the
//! in-process oracle.
//!
//! Every test runs under its own iceoryx2 prefix and run directory, and a guard kills what is
//! left and releases the prefix's resources on every path, pass or fail. Nothing waits on a
//! fixed time: tests wait for conditions (rows written, processes exited), with a failsafe
//! bound only to turn a hang into a failure.

// Each test file uses its own part of these.
#![allow(dead_code)]

use std::io::Read;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Once;
use std::time::{Duration, Instant};

use common::io::record::csv_row;
use common::io::scenario::Scenario;
use common::sim::runner::run_in_process;

/// The path of a workspace binary, built once per test process (the binaries of other packages
/// are not built for a test target). Built as `cargo test --workspace` builds (every package's
/// binaries and tests, so the dev-dependencies' features are on): the same feature set, so the
/// binaries reuse the test build's dependencies instead of compiling zenoh and the rest again
/// with other features (a `cargo build -p ...` of the binaries alone did, for minutes).
pub fn bin(name: &str) -> PathBuf {
    static BUILD: Once = Once::new();
    BUILD.call_once(|| {
        let status = Command::new(env!("CARGO"))
            .args(["build", "--workspace", "--bins", "--tests"])
            .status()
            .expect("running cargo build");
        assert!(status.success(), "building the binaries failed");
    });
    let exe = std::env::current_exe().expect("test executable");
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .join(name)
}

/// Failsafe for any single wait: far beyond what a run needs on 2 busy cores.
pub const FAILSAFE: Duration = Duration::from_secs(600);

/// A run's prefix and directory; cleans both up and kills stragglers on drop.
pub struct Guard {
    pub prefix: String,
    pub dir: PathBuf,
    pub children: Vec<Child>,
}

impl Guard {
    pub fn new(tag: &str) -> Self {
        let prefix = format!("{}{tag}_", wire::unique_prefix());
        let dir = std::env::temp_dir().join(format!("sc-test-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self {
            prefix,
            dir,
            children: Vec::new(),
        }
    }

    pub fn out(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Spawns `launch run` with the given extra arguments; output into `out(run)`.
    pub fn launch(&mut self, run: &str, extra: &[&str]) -> usize {
        self.launch_with(run, extra, &[])
    }

    /// The same, with variables added to the launcher's environment (and so its children's).
    pub fn launch_with(&mut self, run: &str, extra: &[&str], env: &[(&str, &str)]) -> usize {
        let mut cmd = Command::new(bin("launch"));
        cmd.envs(env.iter().copied());
        cmd.args([
            "run",
            "--prefix",
            &format!("{}{run}_", self.prefix),
            "--out",
        ])
        .arg(self.out(run))
        .args(extra)
        // The offline policy's sets go to this test's own cache, not the user's.
        .env(common::io::offline_cache::CACHE_ENV, self.out("cache"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
        self.children.push(cmd.spawn().expect("spawning launch"));
        self.children.len() - 1
    }

    pub fn wait(&mut self, i: usize) -> (ExitStatus, String) {
        let child = &mut self.children[i];
        let t0 = Instant::now();
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                let mut err = String::new();
                child.stderr.take().map(|mut e| e.read_to_string(&mut err));
                return (status, err);
            }
            assert!(t0.elapsed() < FAILSAFE, "process did not exit");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        // Children of the launcher die with it (PR_SET_PDEATHSIG); kill any listed pid anyway.
        for run in std::fs::read_dir(&self.dir).into_iter().flatten().flatten() {
            if let Ok(text) = std::fs::read_to_string(run.path().join("processes.txt")) {
                for pid in text
                    .lines()
                    .filter_map(|l| l.split_whitespace().nth(1)?.parse::<u32>().ok())
                {
                    if pid_alive(pid as i32) {
                        signal(pid, 9);
                    }
                }
            }
        }
        let runs: Vec<String> = std::fs::read_dir(&self.dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| format!("{}{}_", self.prefix, e.file_name().to_string_lossy()))
            .collect();
        for p in runs.iter().chain(std::iter::once(&self.prefix)) {
            let _ = wire::cleanup_dead_nodes(p);
            let _ = wire::remove_leftovers(p);
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

pub fn signal(pid: u32, sig: i32) {
    extern "C" {
        fn kill(pid: i32, sig: i32) -> i32;
    }
    // SAFETY: kill(2) on a process this test started.
    unsafe {
        kill(pid as i32, sig);
    }
}

pub fn pid_alive(pid: i32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| s.contains(") Z "))
}

/// Waits until `trajectory.csv` in `dir` has at least `rows` data rows.
pub fn wait_rows(dir: &Path, rows: usize) {
    wait_rows_of(None, dir, rows);
}

/// The same, failing at once if `launcher` exits first (its error in the message).
pub fn wait_rows_of(mut launcher: Option<&mut Child>, dir: &Path, rows: usize) {
    let t0 = Instant::now();
    loop {
        let n = std::fs::read_to_string(dir.join("trajectory.csv"))
            .map_or(0, |s| s.lines().count().saturating_sub(1));
        if n >= rows {
            return;
        }
        if let Some(c) = launcher.as_deref_mut() {
            if let Some(status) = c.try_wait().unwrap() {
                let mut err = String::new();
                c.stderr.take().map(|mut e| e.read_to_string(&mut err));
                panic!("the launcher exited ({status}) before {rows} rows: {err}");
            }
        }
        assert!(t0.elapsed() < FAILSAFE, "the run made no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).expect("summary.json")).unwrap()
}

pub fn pids(dir: &Path) -> Vec<(String, i32)> {
    std::fs::read_to_string(dir.join("processes.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut it = l.split_whitespace();
            (
                it.next().unwrap().to_string(),
                it.next().unwrap().parse().unwrap(),
            )
        })
        .collect()
}

/// The in-process oracle's trajectory.csv text for a scenario.
pub fn oracle_csv(overrides: &[String]) -> String {
    oracle_csv_attacked(overrides, None)
}

/// The same, under an attack script.
pub fn oracle_csv_attacked(overrides: &[String], script: Option<&Path>) -> String {
    let s = Scenario::paper_with(overrides).unwrap();
    let script = script.map(|p| {
        common::security::attack::AttackScript::load(p, &s.graph().unwrap(), s.run.ts_s, s.steps())
            .unwrap()
    });
    let out = run_in_process(&s.run_params().unwrap(), script.as_ref(), |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let mut text = String::from(common::io::record::CSV_HEADER);
    text.push('\n');
    for r in &out.records {
        text.push_str(&csv_row(r));
        text.push('\n');
    }
    text
}

/// Robust deadlines for busy CI machines: failures are detected through the node list, not the deadline.
pub const SLOW_OK: &str = "runtime.step_deadline_s=300";
