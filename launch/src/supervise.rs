//! Spawning and supervising the run's processes.
//!
//! Children get their own process group (a terminal's Ctrl-C reaches only the launcher, which
//! stops them in order: coordinator first, so it records the interruption) and
//! `PR_SET_PDEATHSIG = SIGTERM`, so none outlives a launcher that is killed outright.

use anyhow::{Context, Result};
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A spawned child and its name.
#[derive(Debug)]
pub struct Proc {
    /// `coordinator`, `agent-<n>`, ...
    pub name: String,
    /// The host it runs on (0 unless the run is over several hosts).
    pub host: usize,
    child: Child,
    status: Option<ExitStatus>,
    /// When its exit was noticed.
    exited_at: Option<Instant>,
}

impl Proc {
    /// Its exit status if it has exited (polls without blocking).
    pub fn try_status(&mut self) -> Option<ExitStatus> {
        self.poll()
    }

    /// Sends SIGINT (the child stops cleanly, as on Ctrl-C).
    pub fn interrupt(&self) {
        self.signal(libc::SIGINT);
    }

    /// Waits for it to exit.
    pub fn wait(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.wait().ok();
        }
        self.status
    }

    /// The same, on host `k`.
    pub fn on_host(mut self, k: usize) -> Self {
        self.host = k;
        self
    }

    /// True if it is the bridge of a host other than the coordinator's.
    fn is_remote_bridge(&self) -> bool {
        self.host != 0 && self.name.starts_with("bridge-")
    }

    /// Its piped standard output, once.
    pub fn take_stdout(&mut self) -> Option<std::process::ChildStdout> {
        self.child.stdout.take()
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Exit status once it has exited.
    pub fn status(&self) -> Option<ExitStatus> {
        self.status
    }

    fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
            if self.status.is_some() {
                self.exited_at = Some(Instant::now());
            }
        }
        self.status
    }

    /// Asks it to stop: SIGCONT first, so that a stopped (SIGSTOPped) process can act on the
    /// SIGTERM that follows.
    fn terminate(&self) {
        self.signal(libc::SIGCONT);
        self.signal(libc::SIGTERM);
    }

    fn failed(&self) -> bool {
        self.status.is_some_and(|s| !s.success())
    }

    fn signal(&self, sig: i32) {
        if self.status.is_none() {
            // SAFETY: kill(2) on our own child's pid; the pid cannot have been reused while the
            // child is unreaped (we hold its Child and have not waited on it).
            unsafe {
                libc::kill(self.child.id() as libc::pid_t, sig);
            }
        }
    }
}

/// Directory of the running executable (the sibling binaries live there).
pub fn bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the launcher")?;
    Ok(exe
        .parent()
        .context("launcher has no directory")?
        .to_path_buf())
}

/// Spawns `bin_dir/program args`.
pub fn spawn(name: &str, program: &Path, args: &[String]) -> Result<Proc> {
    spawn_command(name, Command::new(program).args(args))
}

/// Spawns `program args` with its standard output discarded and its standard error in `log`.
pub fn spawn_logged(name: &str, program: &Path, args: &[String], log: &Path) -> Result<Proc> {
    let err = std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    spawn_command(
        name,
        Command::new(program)
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(err),
    )
}

/// Spawns `cmd` as child `name` (its own process group; it gets SIGTERM if the launcher dies).
pub(crate) fn spawn_command(name: &str, cmd: &mut Command) -> Result<Proc> {
    let program = PathBuf::from(cmd.get_program());
    if program.is_absolute() && !program.exists() {
        anyhow::bail!("{}", missing_binary(&program));
    }
    // SAFETY: only async-signal-safe calls between fork and exec (setpgid, prctl).
    unsafe {
        cmd.pre_exec(|| {
            libc::setpgid(0, 0);
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    let child = cmd
        .spawn()
        .with_context(|| format!("starting {}", program.display()))?;
    Ok(Proc {
        name: name.to_string(),
        host: 0,
        child,
        status: None,
        exited_at: None,
    })
}

/// What to say of a sibling binary that is not built: the command that builds it (in the
/// profile of the directory it was looked for in), or the script that builds them all.
fn missing_binary(program: &Path) -> String {
    let crate_name = program
        .file_name()
        .map_or("?".into(), |n| n.to_string_lossy());
    let release = program
        .parent()
        .and_then(Path::file_name)
        .is_some_and(|d| d == "release");
    let profile = if release { " --release" } else { "" };
    format!(
        "{} is not built: `cargo build{profile} -p {crate_name}` builds it \
         (`scripts/run.sh` builds every binary the README uses)",
        program.display()
    )
}

/// Writes `name pid` lines for the run's processes.
pub fn write_pids(path: &Path, procs: &[Proc]) -> Result<()> {
    let mut f = std::fs::File::create(path)?;
    for p in procs {
        writeln!(f, "{} {}", p.name, p.pid())?;
    }
    Ok(())
}

/// Stops the processes of every host whose bridge has failed.
fn stop_cut_off(procs: &[Proc]) {
    for b in procs.iter().filter(|p| p.is_remote_bridge() && p.failed()) {
        for p in procs
            .iter()
            .filter(|p| p.host == b.host && p.status.is_none())
        {
            p.terminate();
        }
    }
}

/// How the supervised run ended.
#[derive(Debug)]
pub struct Outcome {
    /// Ctrl-C or SIGTERM reached the launcher.
    pub interrupted: bool,
    /// The coordinator's exit status.
    pub coordinator: Option<ExitStatus>,
    /// Children that exited with a failure (or were killed), by name, in the order they exited:
    /// the first is where the run broke, the others may have stopped because of it.
    pub failed: Vec<String>,
}

/// After SIGTERM, how long a child has before SIGKILL.
pub const KILL_AFTER: Duration = Duration::from_secs(1);

/// A child's exit status in words: `exit 1`, `killed by signal 9`.
pub fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(sig)) => format!("killed by signal {sig}"),
        _ => status.to_string(),
    }
}

/// Supervises `procs[0]` (the coordinator) and the rest until all have exited.
///
/// - The coordinator ends the run; the others then get `grace` to exit on its stop tick. If it
///   failed (died, was killed), they are stopped at once: they have nobody to run with.
/// - If another child fails, the coordinator is given `failure_grace` to notice and record it
///   (it normally does within milliseconds), then stopped.
/// - If the bridge of a host other than the coordinator's fails, that host's processes are
///   cut off: they are stopped at once (the coordinator then sees its robots die, and stops
///   the run or carries on without them, as `runtime.on_failure` says). If host 0's bridge
///   fails (a host refused or did not answer, or it broke), every process is stopped at once.
/// - On `stop` (a signal to the launcher): SIGINT to the coordinator, SIGTERM to the others.
/// - Stopping is SIGCONT and SIGTERM (so a stopped process acts on it), then SIGKILL after
///   [`KILL_AFTER`]; nothing outlives the launcher's return.
pub fn supervise(
    procs: &mut [Proc],
    stop: &AtomicBool,
    grace: Duration,
    failure_grace: Option<Duration>,
) -> Outcome {
    let mut interrupted = false;
    let mut failed_at: Option<Instant> = None;
    // When the rest were asked to stop (SIGTERM), and when the run's end was noticed.
    let mut terminated_at: Option<Instant> = None;
    let mut stopping_since: Option<Instant> = None;
    loop {
        for p in procs.iter_mut() {
            p.poll();
        }
        if procs.iter().all(|p| p.status.is_some()) {
            break;
        }
        if stop.load(Ordering::Relaxed) && !interrupted {
            interrupted = true;
            stopping_since = Some(Instant::now());
            procs[0].signal(libc::SIGINT);
            for p in &procs[1..] {
                p.signal(libc::SIGTERM);
            }
        }
        if failed_at.is_none() && procs[1..].iter().any(Proc::failed) {
            failed_at = Some(Instant::now());
        }
        stop_cut_off(procs);
        if procs[0].status.is_none() {
            if let (Some(t), Some(g)) = (failed_at, failure_grace) {
                if t.elapsed() > g && stopping_since.is_none() {
                    procs[0].terminate();
                    stopping_since = Some(Instant::now());
                }
            }
        } else if stopping_since.is_none() {
            stopping_since = Some(Instant::now());
        }
        // Without host 0's bridge no other host can take part: the run is over.
        let hub_failed = procs
            .iter()
            .any(|p| p.host == 0 && p.name == "bridge-0" && p.failed());
        let coordinator_died = (procs[0].failed() || hub_failed) && !interrupted;
        if hub_failed && stopping_since.is_none() {
            stopping_since = Some(Instant::now());
        }
        if let Some(t) = stopping_since {
            if terminated_at.is_none() && (coordinator_died || t.elapsed() > grace) {
                for p in procs.iter() {
                    p.terminate();
                }
                terminated_at = Some(Instant::now());
            }
        }
        if terminated_at.is_some_and(|t| t.elapsed() > KILL_AFTER) {
            for p in procs.iter() {
                p.signal(libc::SIGKILL);
            }
        }
        // Short enough that a fast run is not kept waiting for its exit to be noticed.
        std::thread::sleep(Duration::from_millis(2));
    }
    let mut failed: Vec<&Proc> = procs.iter().filter(|p| p.failed()).collect();
    failed.sort_by_key(|p| p.exited_at);
    Outcome {
        interrupted,
        coordinator: procs[0].status,
        failed: failed.iter().map(|p| p.name.clone()).collect(),
    }
}

/// Robot `l`'s agent: its prefix (its host's), scenario and key files and, on a host other
/// than 0, the pid that stands for the coordinator there (its bridge).
pub(crate) fn agent_of(
    l: usize,
    prefix: String,
    scenario: &Path,
    key_file: &Path,
    stand_in: Option<u32>,
) -> agent::Args {
    agent::Args {
        id: l,
        prefix,
        scenario: scenario.to_path_buf(),
        join_timeout_s: 30.0,
        key_file: key_file.to_path_buf(),
        echo: false,
        coordinator_pid: stand_in,
    }
}

/// Says which child broke the run first, and which stopped after it.
pub(crate) fn report_failures(procs: &[Proc], outcome: &Outcome) {
    let Some((first, rest)) = outcome.failed.split_first() else {
        return;
    };
    let status = procs
        .iter()
        .find(|p| &p.name == first)
        .and_then(Proc::status)
        .map(describe)
        .unwrap_or_default();
    tracing::error!("{first} failed first ({status})");
    if !rest.is_empty() {
        tracing::error!("then stopped: {}", rest.join(", "));
    }
}
