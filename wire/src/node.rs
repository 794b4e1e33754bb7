//! iceoryx2 nodes under a run's prefix: configuration, creation, liveness, and the clean-up of a run's own files.

use crate::{ipc_err, ProtocolError, ATTACKER};
use common::RobotId;
use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeState, NodeView};
use iceoryx2::prelude::*;

/// The iceoryx2 service type used everywhere (inter-process).
pub type Ipc = ipc::Service;
/// A process's iceoryx2 node.
pub type IpcNode = Node<Ipc>;

/// Node names: `coordinator`, `agent-<number>`, `attacker`, `launcher`.
pub fn agent_node_name(l: RobotId) -> String {
    if l == ATTACKER {
        return "attacker".into();
    }
    format!("agent-{}", l.number())
}

/// Silences iceoryx2's own logging (it warns about the missing config file otherwise).
pub fn quiet_logging() {
    set_log_level(LogLevel::Error);
}

/// Where iceoryx2 keeps its node and service files: on tmpfs, next to the shared memory
/// (its default, `/tmp/iceoryx2/`, is often a disk; creating the ~12 services of each agent
/// there made joining about 15% slower, measured end to end).
pub const ROOT_PATH: &str = "/dev/shm/iceoryx2/";

/// The longest prefix a run's services can have (a host's included, [`host_prefix`]): the
/// event channels are Unix sockets under [`ROOT_PATH`], whose paths (108 bytes at most) hold
/// the prefix; measured: 53 characters work, 54 do not.
pub const MAX_PREFIX: usize = 53;

/// iceoryx2 configuration for a run prefix.
///
/// iceoryx2's own scans for dead nodes are off: by default every node creation, every service
/// opened and every node dropped lists the nodes (reading each one's details file), which makes
/// joining and leaving quadratic in the number of robots (64 echo agents on a ring joined in
/// 4.6 s). Each run has its own prefix, into which nodes join once, so there is nothing of
/// another run to clean; the launcher removes a run's dead nodes and files after it, and those
/// of runs whose launcher died before the next ([`remove_stale_runs`]).
pub fn config_for(prefix: &str) -> Result<Config, ProtocolError> {
    valid_prefix(prefix).map_err(ProtocolError::Name)?;
    let mut config = Config::default();
    let root = iceoryx2::prelude::Path::new(ROOT_PATH.as_bytes())
        .map_err(|_| ProtocolError::Name(ROOT_PATH.to_string()))?;
    config.global.set_root_path(&root);
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| ProtocolError::Name(prefix.to_string()))?;
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
    Ok(config)
}

/// A node in the run, with iceoryx2's signal handling off (each process handles SIGINT/SIGTERM
/// itself).
pub fn create_node(prefix: &str, name: &str) -> Result<Node<Ipc>, ProtocolError> {
    create_node_with(config_for(prefix)?, name)
}

/// A node that joins a run already under way (a one-shot attacker): it first removes what
/// dead nodes of the run left (a crashed earlier joiner would otherwise hold a node slot and
/// its ports for the rest of the run).
pub fn create_late_node(prefix: &str, name: &str) -> Result<Node<Ipc>, ProtocolError> {
    let mut config = config_for(prefix)?;
    config.global.node.cleanup_dead_nodes_on_creation = true;
    config.global.service.cleanup_dead_nodes_on_open = true;
    create_node_with(config, name)
}

fn create_node_with(config: Config, name: &str) -> Result<Node<Ipc>, ProtocolError> {
    quiet_logging();
    let node_name = NodeName::new(name).map_err(|_| ProtocolError::Name(name.to_string()))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| ipc_err(format!("creating node {name}"))(e))?;
    tighten_global_segment(config.global.prefix.as_str());
    Ok(node)
}

/// State of the named nodes of a run: `(name, alive)` for every node the listing shows.
pub fn list_nodes(prefix: &str) -> Result<Vec<(String, bool)>, ProtocolError> {
    let config = config_for(prefix)?;
    let mut out = Vec::new();
    Node::<Ipc>::list(&config, |state| {
        match &state {
            NodeState::Alive(v) => {
                if let Some(d) = v.details() {
                    out.push((d.name().to_string(), true));
                }
            }
            NodeState::Dead(v) => {
                if let Some(d) = v.details() {
                    out.push((d.name().to_string(), false));
                }
            }
            _ => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ipc_err("listing nodes")(e))?;
    Ok(out)
}

/// Removes the resources of dead nodes of a run (after a crash); returns how many were cleaned.
pub fn cleanup_dead_nodes(prefix: &str) -> Result<usize, ProtocolError> {
    let config = config_for(prefix)?;
    let mut dead = Vec::new();
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(v) = state {
            dead.push(v);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ipc_err("listing nodes")(e))?;
    let n = dead.len();
    for v in dead {
        // Best effort: another process may be cleaning the same node.
        let _ = v.try_remove_stale_resources();
    }
    Ok(n)
}

/// Checks a run's prefix: 1 to [`MAX_PREFIX`] letters, digits, `-`, `.` and `_`, ending with
/// `_`. It names files under `/dev/shm`; the final `_` is what tells a run's own files from
/// those of a run whose prefix extends it (see [`is_own_file`]).
pub fn valid_prefix(prefix: &str) -> Result<(), String> {
    let chars_ok = prefix
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"-._".contains(&b));
    if prefix.is_empty() || !chars_ok || !prefix.ends_with('_') || prefix.len() > MAX_PREFIX {
        return Err(format!(
            "prefix `{prefix}` ({} characters): a run's prefix is 1 to {MAX_PREFIX} letters, \
             digits, '-', '.' or '_', ending with '_' (it names the run's files under /dev/shm, \
             and iceoryx2's event sockets hold at most {MAX_PREFIX})",
            prefix.len()
        ));
    }
    Ok(())
}

/// True if `name`, a file name under `/dev/shm` or [`ROOT_PATH`] (its `services` and `nodes`
/// directories included), is one iceoryx2 0.10 makes for a node or service of exactly
/// `prefix`: the prefix, then one of the shapes below, with a fixed number of `_` for each
/// suffix (`H` a 40-digit hex service id, `N` a decimal id):
///
/// | shape | where |
/// |---|---|
/// | `H_N.data`, `H_N.dynamic`, `H_N.event_mgmt`, `H_N_N.connection` | `/dev/shm` |
/// | `H_node.<version>.global_mgmt` | `/dev/shm` |
/// | `N.event` | `ROOT_PATH` |
/// | `H.service` | `services/` |
/// | `N.node_monitor`, `N.node_monitor_context`, `N.node_monitor_owner_lock` | `nodes/` |
/// | `H.service_tag`, `N.port_tag`, `node.details` | `nodes/<N>/` |
///
/// A run whose prefix extends `prefix` (prefixes end with `_`, [`valid_prefix`]) adds at
/// least one `_` before any of these shapes, so none of its files is taken for this run's.
pub fn is_own_file(prefix: &str, name: &str) -> bool {
    let Some(rest) = name.strip_prefix(prefix) else {
        return false;
    };
    if rest == "node.details" {
        return true;
    }
    if let Some((service, tail)) = rest.split_once("_node.") {
        return is_hex_id(service)
            && tail.strip_suffix(".global_mgmt").is_some_and(|v| {
                !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit() || b == b'_')
            });
    }
    let Some((head, suffix)) = rest.split_once('.') else {
        return false;
    };
    let parts: Vec<&str> = head.split('_').collect();
    let decimal = |p: &str| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit());
    match (suffix, parts.as_slice()) {
        ("data" | "dynamic" | "event_mgmt", [h, n]) => is_hex_id(h) && decimal(n),
        ("connection", [h, a, b]) => is_hex_id(h) && decimal(a) && decimal(b),
        ("service" | "service_tag", [h]) => is_hex_id(h),
        (
            "event"
            | "node_monitor"
            | "node_monitor_context"
            | "node_monitor_owner_lock"
            | "port_tag",
            [n],
        ) => decimal(n),
        _ => false,
    }
}

/// A 40-digit lower-case hex id (iceoryx2's service hash).
fn is_hex_id(s: &str) -> bool {
    s.len() == 40
        && s.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// The directories a run's files are in, below the node directories: `/dev/shm`,
/// [`ROOT_PATH`] and its `services` directory.
fn run_file_dirs() -> [std::path::PathBuf; 3] {
    let root = std::path::Path::new(ROOT_PATH);
    [
        std::path::PathBuf::from("/dev/shm"),
        root.to_path_buf(),
        root.join("services"),
    ]
}

/// Removes what a finished run of exactly `prefix` leaves in shared memory ([`is_own_file`]),
/// once no node of the run is alive: never a file of another run, not even one whose prefix
/// extends this one. Returns the number of files removed.
pub fn remove_leftovers(prefix: &str) -> Result<usize, ProtocolError> {
    if list_nodes(prefix)?.iter().any(|(_, alive)| *alive) {
        return Ok(0);
    }
    let mut n = 0;
    for dir in run_file_dirs() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            if is_own_file(prefix, &e.file_name().to_string_lossy())
                && std::fs::remove_file(e.path()).is_ok()
            {
                n += 1;
            }
        }
    }
    Ok(n)
}

/// Removes what runs whose creator has died left in shared memory: the files of a prefix made
/// by [`unique_prefix`] (`sc_<pid>_<nanos>_`, or one of its hosts', [`host_prefix`]) whose
/// process no longer exists here and none of whose nodes is alive (a launcher killed with
/// SIGKILL cannot clean up after itself; on another host of a run the launcher's pid means
/// nothing, and the nodes tell). Returns the number removed. A reused pid only makes it keep
/// files it could have removed.
pub fn remove_stale_runs() -> usize {
    let mut runs: std::collections::BTreeMap<String, (u32, Vec<std::path::PathBuf>)> =
        Default::default();
    for dir in run_file_dirs() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            if let Some((pid, prefix)) = creator_of(&e.file_name().to_string_lossy()) {
                runs.entry(prefix)
                    .or_insert((pid, Vec::new()))
                    .1
                    .push(e.path());
            }
        }
    }
    let mut n = 0;
    for (prefix, (pid, files)) in runs {
        let alive = std::path::Path::new(&format!("/proc/{pid}")).exists()
            || list_nodes(&prefix).is_ok_and(|nodes| nodes.iter().any(|(_, alive)| *alive));
        if alive {
            continue;
        }
        let _ = cleanup_dead_nodes(&prefix);
        n += files
            .iter()
            .filter(|f| std::fs::remove_file(f).is_ok())
            .count();
    }
    n
}

/// The creating pid and the exact prefix of a file of a [`unique_prefix`] run (or of one of
/// its hosts' prefixes); `None` for any other file.
fn creator_of(name: &str) -> Option<(u32, String)> {
    let rest = name.strip_prefix("sc_")?;
    let (pid, rest) = rest.split_once('_')?;
    let (nanos, rest) = rest.split_once('_')?;
    let pid: u32 = pid.parse().ok()?;
    nanos.parse::<u128>().ok()?;
    let run = format!("sc_{pid}_{nanos}_");
    let host = rest
        .strip_prefix('h')
        .and_then(|r| r.split_once('_'))
        .filter(|(k, _)| k.parse::<usize>().is_ok())
        .map(|(k, _)| host_prefix(&run, k.parse().unwrap_or(0)));
    [Some(run), host]
        .into_iter()
        .flatten()
        .find(|p| is_own_file(p, name))
        .map(|p| (pid, p))
}

/// Files a run of exactly `prefix` left in shared memory ([`is_own_file`]), in `/dev/shm`,
/// [`ROOT_PATH`] and its `services` directory.
pub fn leftovers(prefix: &str) -> Vec<String> {
    run_file_dirs()
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flat_map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| is_own_file(prefix, n))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// iceoryx2 creates a prefix's global management segment (`<prefix>H_node.<version>.global_mgmt`
/// in `/dev/shm`) readable and writable by everyone (mode 0666): any local user could corrupt
/// the run's node ids. This process's nodes need it only for themselves and their user, so it
/// is made 0600 once the node exists (every process of the run does so; the same user keeps
/// access).
fn tighten_global_segment(prefix: &str) {
    use std::os::unix::fs::PermissionsExt;
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".global_mgmt") && is_own_file(prefix, &name) {
            let _ = std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(0o600));
        }
    }
}

/// How long a participant waits without ticks before it asks whether the coordinator is still
/// alive (through iceoryx2's node list; cheap): a dead coordinator is noticed within about this
/// plus one wait (100 ms), well inside the 1 s the launcher allows.
pub const LIVENESS_CHECK: std::time::Duration = std::time::Duration::from_millis(250);

/// True while the run's coordinator is alive.
pub fn coordinator_alive(prefix: &str) -> Result<bool, ProtocolError> {
    Ok(list_nodes(prefix)?
        .iter()
        .any(|(n, alive)| n == "coordinator" && *alive))
}

/// True while process `pid` of this host runs (exists and is not a zombie waiting for its
/// parent): a participant's liveness, from the pid its hello announced. Reading
/// `/proc/<pid>/stat` costs microseconds; listing the run's nodes ([`list_nodes`]) reads every
/// node's details file. A pid reused after a death reads as alive.
pub fn process_alive(pid: u32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // `pid (comm) state ...`: the command may hold spaces and parentheses, the state follows
    // the last `)`.
    stat.rsplit_once(')')
        .and_then(|(_, rest)| rest.trim_start().chars().next())
        .is_some_and(|state| state != 'Z' && state != 'X')
}

/// The prefix of host `host`'s services in a run split over hosts: the coordinator's host (0)
/// keeps the run's prefix, so that `launch top --prefix` and the attacker find it; host `k`
/// adds `h<k>_`. No service, node or shared-memory segment of one host is visible from
/// another.
pub fn host_prefix(prefix: &str, host: usize) -> String {
    if host == 0 {
        prefix.to_string()
    } else {
        format!("{prefix}h{host}_")
    }
}

/// A unique run prefix: `sc_<pid>_<nanoseconds>_`.
pub fn unique_prefix() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    format!("sc_{}_{}_", std::process::id(), nanos)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefixes_too_long_for_the_event_sockets_are_refused_by_name() {
        let longest = format!("sc_{}_", "x".repeat(MAX_PREFIX - 4));
        assert_eq!(longest.len(), MAX_PREFIX);
        assert!(config_for(&longest).is_ok());
        let e = config_for(&format!("{longest}h1_"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("56 characters") && e.contains("at most 53"),
            "{e}"
        );
        assert_eq!(host_prefix("sc_1_", 0), "sc_1_");
        assert_eq!(host_prefix("sc_1_", 2), "sc_1_h2_");
    }

    /// A service id as iceoryx2 writes it.
    const H: &str = "0354a209029e7d094a819e2d4030ea331e6caaf0";

    /// One file of each of iceoryx2's shapes for `prefix` (as seen in a live run).
    fn files_of(prefix: &str) -> Vec<String> {
        [
            format!("{H}_1029966501081917641273265620319.data"),
            format!("{H}_1029966501067410160183184196958.dynamic"),
            format!("{H}_396141200986044805286985729375.event_mgmt"),
            format!("{H}_633825688496082587358649648478_871510176053379547265847264607.connection"),
            "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt".to_string(),
            "237684875939039668657840981343.event".to_string(),
            format!("{H}.service"),
            "79228550951578982520402740574.node_monitor".to_string(),
            "79228550951578982520402740574.node_monitor_owner_lock".to_string(),
            format!("{H}.service_tag"),
            "1029966666368314607896962795914.port_tag".to_string(),
            "node.details".to_string(),
        ]
        .iter()
        .map(|rest| format!("{prefix}{rest}"))
        .collect()
    }

    #[test]
    fn a_run_owns_its_files_and_none_of_a_run_whose_prefix_extends_its_own() {
        for own in files_of("run_") {
            assert!(is_own_file("run_", &own), "{own}");
        }
        // Prefixes that extend `run_`: another run's, a host's of this run, one that adds
        // digits or a whole service id; none of their files is `run_`'s.
        for longer in [
            "run_x_",
            "run_h1_",
            "run_123_",
            &format!("run_{H}_"),
            "run_7_9_",
        ] {
            for theirs in files_of(longer) {
                assert!(is_own_file(longer, &theirs), "{theirs}");
                assert!(!is_own_file("run_", &theirs), "{theirs} taken for run_'s");
            }
        }
        for other in [
            "run_tick",
            "run_.data",
            "run_12.data",
            "run_abc.event",
            "other_node.details",
        ] {
            assert!(!is_own_file("run_", other), "{other}");
        }
    }

    #[test]
    fn stale_run_files_are_recognised_by_their_exact_prefix() {
        let run = "sc_123_456789_";
        for f in files_of(run) {
            assert_eq!(creator_of(&f), Some((123, run.to_string())), "{f}");
        }
        for f in files_of(&host_prefix(run, 2)) {
            assert_eq!(
                creator_of(&f),
                Some((123, "sc_123_456789_h2_".to_string())),
                "{f}"
            );
        }
        let mine = format!("{}{H}.service", unique_prefix());
        assert_eq!(creator_of(&mine).map(|c| c.0), Some(std::process::id()));
        // A prefix that extends a run's (but is no host's) is not that run's.
        for other in files_of("sc_123_456789_x_").into_iter().chain([
            "sc_abc_1_x".to_string(),
            "sc_1_x".into(),
            "iox2_1_2_x".into(),
            "sc_1_2".into(),
        ]) {
            assert_eq!(creator_of(&other), None, "{other}");
        }
    }

    #[test]
    fn prefixes_are_checked_by_name() {
        assert!(valid_prefix("sc_1_2_").is_ok());
        for bad in ["", "a/b_", "no_end", "sp ace_", "x\\y_"] {
            let e = valid_prefix(bad).unwrap_err();
            assert!(e.contains("ending with '_'"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_process_is_alive_until_it_exits_even_unreaped() {
        assert!(process_alive(std::process::id()));
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let pid = child.id();
        assert!(process_alive(pid));
        child.kill().unwrap();
        // Killed but not yet waited for: a zombie, which is not alive.
        let t0 = std::time::Instant::now();
        while process_alive(pid) {
            assert!(t0.elapsed().as_secs() < 30, "pid {pid} still alive");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(
            std::fs::metadata(format!("/proc/{pid}")).is_ok(),
            "reaped too early"
        );
        child.wait().unwrap();
        assert!(!process_alive(pid));
        assert!(!process_alive(u32::MAX));
    }
}
