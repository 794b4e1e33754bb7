//! A run's directory and its key files: created owned, stale ones removed, foreign ones refused.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

use common::io::exit::BadInput;

/// The run directory: `out`, or a new `runs/<name>-<unix time>[-k]` that no other run has taken
/// (each candidate is claimed with an atomic `create_dir`, so runs started in the same second,
/// even concurrently, get different directories). An `out` that is not a directory, or cannot
/// be made one, is bad input; keys a killed launcher left in it are removed.
pub(crate) fn run_dir(out: Option<PathBuf>, name: &str) -> Result<PathBuf> {
    if let Some(dir) = out {
        if dir.exists() && !dir.is_dir() {
            anyhow::bail!(BadInput(format!(
                "--out {}: exists and is not a directory",
                dir.display()
            )));
        }
        std::fs::create_dir_all(&dir).map_err(|e| {
            BadInput(format!(
                "--out {}: cannot be created ({e}); give a directory you can write",
                dir.display()
            ))
        })?;
        remove_stale_keys(&dir)?;
        return Ok(dir);
    }
    let root = PathBuf::from("runs");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let base = format!("{}-{secs}", if name.is_empty() { "run" } else { name });
    for k in 0..10_000 {
        let dir = root.join(if k == 0 {
            base.clone()
        } else {
            format!("{base}-{k}")
        });
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("creating {}", dir.display())),
        }
    }
    anyhow::bail!("no free run directory {}/{base}-k", root.display())
}

/// Removes the keys a launcher that died (SIGKILL) left in the run directory `dir`, saying so;
/// every command that touches a run directory calls it.
pub(crate) fn remove_stale_keys(dir: &Path) -> Result<()> {
    if let Some(pid) = common::io::keys::remove_stale(dir)? {
        tracing::warn!(
            "removed the keys left in {} by a launcher (pid {pid}) that died",
            dir.display()
        );
    }
    Ok(())
}

/// A run's keys, in a key directory of its own (`common::io::keys::KeyDir`, `keys/` in the run
/// directory, mode 0700): the run key (`run.key`) for the coordinator, the agents and the
/// recorder, the attacker's derived key (`attacker.key`) and the bridges' (`bridges.key`).
/// All go when it drops, on every way out of a run, except that a recorded run keeps
/// `run.key` beside its recording (a replay checks the recorded tags with it; a per-run
/// random key, worthless once the run is over).
pub(crate) struct RunKeys {
    pub(crate) dir: common::io::keys::KeyDir,
    pub(crate) run: PathBuf,
    pub(crate) keep_run_key: bool,
}

impl RunKeys {
    /// Writes `key` and the keys derived from it into a new key directory of `run_dir`.
    pub(crate) fn write(
        run_dir: &Path,
        key: &common::security::auth::RunKey,
        keep_run_key: bool,
    ) -> Result<Self> {
        use common::security::auth::Signer;
        let (dir, stale) = common::io::keys::KeyDir::create(run_dir)?;
        if let Some(pid) = stale {
            tracing::warn!(
                "removed the keys left in {} by a launcher (pid {pid}) that died",
                run_dir.display()
            );
        }
        let run = dir.write("run.key", key.bytes())?;
        dir.write("attacker.key", key.control_key(Signer::Attacker).bytes())?;
        dir.write("bridges.key", key.control_key(Signer::Bridges).bytes())?;
        Ok(Self {
            dir,
            run,
            keep_run_key,
        })
    }

    /// The run key's file, for the children's `--key-file`.
    pub(crate) fn run_key(&self) -> &Path {
        &self.run
    }
}

impl Drop for RunKeys {
    fn drop(&mut self) {
        if self.keep_run_key {
            if let Some(run_dir) = self.dir.path().parent() {
                if let Err(e) = self.dir.keep("run.key", &run_dir.join("run.key")) {
                    tracing::warn!("the recording's run.key could not be kept: {e}");
                }
            }
        }
    }
}

/// `--hosts N`: the robots in contiguous groups over `hosts` hosts, at most one host per robot.
pub(crate) fn hosts_of(robots: usize, hosts: u64) -> Result<common::io::scenario::HostsSection> {
    if hosts as usize > robots {
        anyhow::bail!(BadInput(format!(
            "--hosts {hosts}: more hosts than the scenario's {robots} robots"
        )));
    }
    Ok(common::io::scenario::HostsSection::even(
        robots,
        hosts as usize,
    ))
}

/// The bridges' key file beside the run key `run_key` (`bridges.key`).
pub(crate) fn bridges_key_of(run_key: &Path) -> PathBuf {
    run_key.with_file_name("bridges.key")
}
