//! The README's commands as a new user runs them: every command of its quick start and of its
//! table of what a user can do, each from a fresh working directory outside the repository,
//! failing on a non-zero exit or a missing output. A command the README gains must be added to
//! [`COMMANDS`] (the test fails on one it does not know), with how it runs here.
//!
//! The test runs the binaries this build made where the README says `target/release/`, and
//! `launch run` where it says `./scripts/run.sh` (which sets up, builds in release and then runs
//! exactly that). What it cannot run at the README's size it runs smaller, and says so.

#[path = "support/mod.rs"]
mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use support::{bin, wait_rows, Guard};

/// How the test runs a README command.
#[derive(Debug, Clone, Copy)]
enum How {
    /// As written.
    AsWritten,
    /// With `from` replaced by `to`, because of `why`.
    Smaller {
        from: &'static str,
        to: &'static str,
        why: &'static str,
    },
    /// Not here, because of `why`.
    NotRun { why: &'static str },
}

/// Every command of the README, in its order, with how the test runs it.
const COMMANDS: [(&str, How); 16] = [
    ("./scripts/run.sh", How::AsWritten),
    (
        "./.ci/run",
        How::NotRun {
            why: "it is what runs this test",
        },
    ),
    ("./scripts/run.sh --attack combined", How::AsWritten),
    (
        "target/release/launch run [SCENARIO] --set delay.samples=5 --set fuzzy.kind=t1",
        How::AsWritten,
    ),
    (
        "target/release/launch run --attack attacks/sensor_dos.toml",
        How::AsWritten,
    ),
    (
        "target/release/attacker --run RUN_DIR sensor --robot 2 --bias 2,0 --from 8s --to 12s",
        How::AsWritten,
    ),
    ("target/release/launch top RUN_DIR", How::AsWritten),
    ("target/release/launch run --record", How::AsWritten),
    (
        "target/release/launch replay RUN_DIR --set security.consistency=false",
        How::AsWritten,
    ),
    (
        "target/release/launch run --robots 64 --topology robust:3 --set mpc.resolve=offline",
        How::AsWritten,
    ),
    (
        "target/release/launch run --hosts 2 --netem \"delay 20ms 5ms loss 2%\"",
        How::AsWritten,
    ),
    (
        "target/release/launch check-lmi --set mpc.v_max=30",
        How::AsWritten,
    ),
    (
        "target/release/launch check-graph --robots 16 --topology robust:3 --trim 1",
        How::AsWritten,
    ),
    (
        "target/release/launch experiment delays --ensemble 20",
        How::Smaller {
            from: "--ensemble 20",
            to: "--ensemble 2",
            why: "60 runs over processes are minutes; 6 show the same outputs",
        },
    ),
    (
        "./scripts/results.sh",
        How::NotRun {
            why: "every experiment at 20 runs per case takes hours (each experiment's smoke is in tests/experiments.rs)",
        },
    ),
    (
        "target/release/launch bench",
        How::NotRun {
            why: "a benchmark's figures mean something only in release, and it runs for minutes",
        },
    ),
];

/// The README's commands: the lines of its `sh` blocks (without their comments) and the
/// commands in backticks in the second column of its tables.
fn readme_commands() -> Vec<String> {
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md"))
            .unwrap();
    let mut commands = Vec::new();
    let mut in_sh = false;
    for line in readme.lines() {
        if line.starts_with("```") {
            in_sh = line == "```sh";
            continue;
        }
        if in_sh {
            let command = line.split(" #").next().unwrap().trim();
            if !command.is_empty() {
                commands.push(command.to_string());
            }
        } else if line.starts_with("| ") {
            let cell = line.split(" | ").nth(1).unwrap_or("");
            for part in cell.split('`').skip(1).step_by(2) {
                if part.starts_with("target/") || part.starts_with("./") {
                    commands.push(part.to_string());
                }
            }
        }
    }
    commands
}

/// A command line split into words, double quotes grouping ("delay 20ms 5ms loss 2%").
fn words(command: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (i, part) in command.split('"').enumerate() {
        if i % 2 == 1 {
            out.push(part.to_string());
        } else {
            out.extend(part.split_whitespace().map(String::from));
        }
    }
    out
}

/// Where the test is: a working directory of its own, the run that `RUN_DIR` names.
struct Session {
    cwd: PathBuf,
    cache: PathBuf,
    live: PathBuf,
    recorded: Option<PathBuf>,
}

impl Session {
    /// Runs one README command (its words); its output.
    fn run(&self, words: &[String]) -> Output {
        let (program, args) = words.split_first().unwrap();
        let (program, args): (PathBuf, Vec<String>) = match program.as_str() {
            "./scripts/run.sh" => (
                bin("launch"),
                std::iter::once("run".to_string())
                    .chain(args.iter().cloned())
                    .collect(),
            ),
            p => (
                bin(p.strip_prefix("target/release/").expect("a built binary")),
                args.to_vec(),
            ),
        };
        let live = program.ends_with("attacker") || args.first().is_some_and(|a| a == "top");
        let args: Vec<String> = args
            .into_iter()
            .filter(|a| a != "[SCENARIO]")
            .map(|a| match a.as_str() {
                "RUN_DIR" if live => self.live.display().to_string(),
                "RUN_DIR" => self
                    .recorded
                    .as_ref()
                    .expect("a recorded run before the replay")
                    .display()
                    .to_string(),
                _ => a,
            })
            .collect();
        Command::new(program)
            .args(&args)
            .current_dir(&self.cwd)
            .env(common::io::offline_cache::CACHE_ENV, &self.cache)
            .output()
            .unwrap()
    }

    /// The run directory a `launch run` left: the newest under `runs/`.
    fn newest_run(&self) -> PathBuf {
        std::fs::read_dir(self.cwd.join("runs"))
            .unwrap()
            .flatten()
            .max_by_key(|e| e.metadata().unwrap().modified().unwrap())
            .unwrap()
            .path()
    }
}

/// The outputs a command must leave, checked after it exited 0.
fn check_outputs(s: &mut Session, words: &[String], out: &Output) {
    let has = |dir: &Path, file: &str| {
        assert!(
            dir.join(file).is_file(),
            "{words:?}: no {file} in {}",
            dir.display()
        )
    };
    let launch_run = words[0] == "./scripts/run.sh" || words.get(1).is_some_and(|w| w == "run");
    if launch_run {
        let dir = s.newest_run();
        for file in [
            "summary.json",
            "trajectory.csv",
            "consensus.png",
            "provenance.json",
        ] {
            has(&dir, file);
        }
        if words.iter().any(|w| w == "--attack") {
            has(&dir, "attacks.png");
        }
        if words.iter().any(|w| w == "--record" || w == "--attack") {
            has(&dir, "messages.mcap");
            s.recorded = Some(dir);
        }
    } else if words.get(1).is_some_and(|w| w == "replay") {
        has(s.recorded.as_ref().unwrap(), "replay/replay.csv");
    } else if words.get(1).is_some_and(|w| w == "experiment") {
        has(&s.cwd.join("experiments/delays"), "delays.md");
        has(&s.cwd.join("experiments/delays"), "delays.verdicts.csv");
    } else if words.get(1).is_some_and(|w| w == "top") {
        let frames = String::from_utf8_lossy(&out.stdout);
        assert!(frames.contains("robot"), "no frame: {frames}");
    }
}

#[test]
fn every_readme_command_runs_from_another_directory_and_leaves_its_outputs() {
    let listed: Vec<&str> = COMMANDS.iter().map(|(c, _)| *c).collect();
    assert_eq!(
        readme_commands(),
        listed,
        "the README's commands and this test's list differ"
    );
    let mut guard = Guard::new("readme");
    let cwd = guard.out("user");
    std::fs::create_dir_all(&cwd).unwrap();
    let mut live = None;
    let mut s = Session {
        cwd,
        cache: guard.out("cache"),
        live: guard.out("live"),
        recorded: None,
    };
    for (command, how) in COMMANDS {
        let command = match how {
            How::AsWritten => command.to_string(),
            How::Smaller { from, to, why } => {
                eprintln!("{command}: run with {to} ({why})");
                command.replace(from, to)
            }
            How::NotRun { why } => {
                eprintln!("{command}: not run here ({why})");
                continue;
            }
        };
        let words = words(&command);
        if words[0].ends_with("attacker") {
            // The live run `RUN_DIR` names for the one-shot attacker and then the live view:
            // in real time, started now, so that the attacker's window (8-12 s) is ahead.
            live = Some(guard.launch("live", &["--realtime"]));
            wait_rows(&s.live, 4);
        }
        let t0 = std::time::Instant::now();
        let out = s.run(&words);
        eprintln!("{command}: {:.1} s", t0.elapsed().as_secs_f64());
        assert!(
            out.status.success(),
            "{command}: {}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        check_outputs(&mut s, &words, &out);
    }
    let (status, err) = guard.wait(live.expect("the live run was started"));
    assert!(status.success(), "the live run: {err}");
}
