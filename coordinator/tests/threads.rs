//! The thread tier: the coordinator and the agents as threads of one test process, over real
//! iceoryx2 services under a unique prefix. Faster to start than processes and easier to debug
//! (one address space), the same code as the binaries (`coordinator::run`, `agent::run`).
//!
//! Nothing waits on a fixed time: results come back on channels, with a failsafe bound only to
//! turn a hang into a failure. A guard removes the run's directory and releases its services on
//! every path.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::time::Duration;

use common::io::keys;
use common::io::record::{csv_row, read_complete_steps};
use common::io::scenario::Scenario;
use common::security::auth::{RunKey, Signer};
use common::sim::runner::run_in_process;
use common::RobotId;
use wire::{ControlRefusals, Joined, Limits, Role};

/// Failsafe for one run: far beyond what it needs on 2 busy cores.
const FAILSAFE: Duration = Duration::from_secs(600);

/// The seed of the test runs' key (written to `run.key`, held by the hung participant).
const KEY_SEED: u64 = 3;

/// A run's prefix and directory (scenario, key, records); both released on drop.
struct Run {
    prefix: String,
    dir: PathBuf,
    scenario: Scenario,
}

impl Run {
    fn new(tag: &str, scenario: Scenario) -> Self {
        let prefix = format!("{}{tag}_", wire::unique_prefix());
        let dir = std::env::temp_dir().join(format!("sc-threads-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("out")).unwrap();
        std::fs::write(dir.join("scenario.toml"), scenario.to_toml()).unwrap();
        keys::create(&dir.join("run.key"), RunKey::from_seed(KEY_SEED).bytes()).unwrap();
        Self {
            prefix,
            dir,
            scenario,
        }
    }

    fn coordinator(&self) -> coordinator::Args {
        coordinator::Args {
            prefix: self.prefix.clone(),
            scenario: self.dir.join("scenario.toml"),
            out: self.dir.join("out"),
            realtime: false,
            steps: None,
            no_record: false,
            progress: false,
            attack: None,
            key_file: self.dir.join("run.key"),
            recorder: false,
        }
    }

    fn agent(&self, number: usize) -> agent::Args {
        agent::Args {
            id: number,
            prefix: self.prefix.clone(),
            scenario: self.dir.join("scenario.toml"),
            join_timeout_s: 600.0,
            key_file: self.dir.join("run.key"),
            echo: false,
            coordinator_pid: None,
        }
    }

    fn summary(&self) -> serde_json::Value {
        let text = std::fs::read_to_string(self.dir.join("out/summary.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        let _ = wire::cleanup_dead_nodes(&self.prefix);
        let _ = wire::remove_leftovers(&self.prefix);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Runs `f` on a thread of its own; its result (or its panic, as an error) arrives on `tx`.
fn spawn<T: Send + 'static>(
    name: String,
    tx: mpsc::Sender<(String, Result<T, String>)>,
    f: impl FnOnce() -> anyhow::Result<T> + Send + 'static,
) {
    std::thread::spawn(move || {
        let out = f().map_err(|e| format!("{e:#}"));
        let _ = tx.send((name, out));
    });
}

/// A short paper scenario (2 s, 40 steps).
fn short_paper() -> Scenario {
    let mut s = Scenario::paper();
    s.run.duration_s = 2.0;
    s
}

#[test]
fn threads_in_lockstep_equal_the_in_process_run_bit_for_bit() {
    let run = Run::new("lockstep", short_paper());
    let (tx, rx) = mpsc::channel();
    let args = run.coordinator();
    spawn("coordinator".into(), tx.clone(), move || {
        coordinator::run(args)
    });
    for l in 1..=4 {
        let args = run.agent(l);
        spawn(format!("agent {l}"), tx.clone(), move || agent::run(args));
    }
    drop(tx);
    for _ in 0..5 {
        let (who, out) = rx.recv_timeout(FAILSAFE).expect("a participant hung");
        assert_eq!(out, Ok(ExitCode::SUCCESS), "{who}");
    }
    let threads = read_complete_steps(&run.dir.join("out/trajectory.csv")).unwrap();
    let params = run.scenario.run_params().unwrap();
    let oracle = run_in_process(&params, None, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(threads.len(), 4 * 40);
    // Every value of every row, as written (floats round-trip exact).
    let rows = |r: &[common::trace::StepRecord]| r.iter().map(csv_row).collect::<Vec<_>>();
    assert_eq!(rows(&threads), rows(&oracle.records));
    assert_eq!(run.summary()["run"]["steps_completed"], 40);
}

/// A participant that joins as robot 4 and then never acknowledges a tick: the coordinator
/// must drop it at the step deadline, stop the run as `runtime.on_failure = "stop"` says,
/// record it, and exit 1; the healthy agents are told to stop and exit 0.
#[test]
fn a_hung_agent_is_dropped_at_the_deadline_and_recorded() {
    let mut s = short_paper();
    s.runtime.step_deadline_s = 2.0;
    let run = Run::new("hung", s);
    let (tx, rx) = mpsc::channel();
    let args = run.coordinator();
    spawn("coordinator".into(), tx.clone(), move || {
        coordinator::run(args)
    });
    for l in 1..=3 {
        let args = run.agent(l);
        spawn(format!("agent {l}"), tx.clone(), move || agent::run(args));
    }
    let (release, hold) = mpsc::channel::<()>();
    let (prefix, hash) = (run.prefix.clone(), run.scenario.hash());
    spawn("hung agent 4".into(), tx.clone(), move || {
        hung_participant(&prefix, hash, hold)
    });
    drop(tx);
    let mut results = Vec::new();
    for _ in 0..4 {
        let (who, out) = rx.recv_timeout(FAILSAFE).expect("a participant hung");
        results.push((who, out));
    }
    release.send(()).unwrap();
    let (who, out) = rx
        .recv_timeout(FAILSAFE)
        .expect("the fixture did not let go");
    assert_eq!(out, Ok(ExitCode::SUCCESS), "{who}");
    for (who, out) in results {
        let expected = if who == "coordinator" {
            ExitCode::FAILURE
        } else {
            ExitCode::SUCCESS
        };
        assert_eq!(out, Ok(expected), "{who}");
    }
    let summary = run.summary();
    assert_eq!(summary["run"]["failed_robots"], serde_json::json!([4]));
    assert_eq!(summary["run"]["finished"], true);
}

/// Joins the run as robot 4 (header checked, hello signed with robot 4's key) and then does
/// nothing but hold its node until `hold` says so.
fn hung_participant(prefix: &str, hash: u64, hold: mpsc::Receiver<()>) -> anyhow::Result<ExitCode> {
    let me = RobotId(3);
    let key = RunKey::from_seed(KEY_SEED);
    let node = wire::create_node(prefix, &wire::agent_node_name(me))?;
    let limits = Limits {
        robots: 4,
        delay: 1,
    };
    let mut refused = ControlRefusals::default();
    let never = AtomicBool::new(false);
    let coordinator = key.control_key(Signer::Coordinator);
    let joined = wire::await_header(
        &node,
        &limits,
        prefix,
        hash,
        600.0,
        Some(&coordinator),
        &mut refused,
        &never,
    )?;
    anyhow::ensure!(matches!(joined, Joined::Header(_)), "{joined:?}");
    let my_key = key.control_key(Signer::Robot(me));
    let _announced = wire::announce(&node, &limits, Role::Agent, me, hash, &my_key)?;
    hold.recv_timeout(FAILSAFE)?;
    Ok(ExitCode::SUCCESS)
}
