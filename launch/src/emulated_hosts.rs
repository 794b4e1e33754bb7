//! Hosts emulated on one machine: one network namespace per host, joined through a bridge
//! device in a hub namespace (`10.77.0.<k+1>/24`, the bridges' zenoh on port 7447), each host's
//! processes started inside its namespace by `ip netns exec`. Where namespaces cannot be made
//! (not root, no `ip`), the hosts share the loopback, each with its own zenoh port, and the
//! launcher says so; either way each host has its own iceoryx2 prefix
//! ([`wire::host_prefix`]), so no shared memory crosses between hosts.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

/// The zenoh port of a host in its own namespace.
const PORT: u16 = 7447;

/// The emulated network of one run.
#[derive(Debug)]
pub struct Network {
    /// Each host's namespace (empty on the loopback fallback).
    namespaces: Vec<String>,
    /// The hub's namespace.
    hub: Option<String>,
    /// Each host's zenoh endpoint.
    pub endpoints: Vec<String>,
}

impl Network {
    /// A network of `hosts` hosts: namespaces if they can be made, else the loopback.
    pub fn create(hosts: usize) -> Network {
        static RUNS: AtomicU32 = AtomicU32::new(0);
        let tag = format!(
            "sc{}n{}",
            std::process::id(),
            RUNS.fetch_add(1, Ordering::Relaxed)
        );
        match Self::namespaces(hosts, &tag) {
            Ok(n) => n,
            Err(why) => {
                tracing::warn!(
                    "no network namespaces ({why}): the {hosts} hosts share the loopback, each \
                     with its own iceoryx2 prefix and zenoh port"
                );
                Self::loopback(hosts)
            }
        }
    }

    /// True if the hosts are in namespaces of their own.
    pub fn isolated(&self) -> bool {
        !self.namespaces.is_empty()
    }

    fn loopback(hosts: usize) -> Network {
        let endpoints = (0..hosts)
            .map(|_| format!("tcp/127.0.0.1:{}", free_port()))
            .collect();
        Network {
            namespaces: Vec::new(),
            hub: None,
            endpoints,
        }
    }

    fn namespaces(hosts: usize, tag: &str) -> Result<Network, String> {
        let stale = remove_stale_namespaces();
        if stale > 0 {
            tracing::info!("removed {stale} network namespaces of runs whose launcher died");
        }
        let mut n = Network {
            namespaces: Vec::new(),
            hub: None,
            endpoints: Vec::new(),
        };
        let hub = format!("{tag}hub");
        ip(&["netns", "add", &hub])?;
        n.hub = Some(hub.clone());
        ip(&["-n", &hub, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &hub, "link", "set", "br0", "up"])?;
        for k in 0..hosts {
            let ns = format!("{tag}h{k}");
            ip(&["netns", "add", &ns])?;
            n.namespaces.push(ns.clone());
            let port = format!("p{k}");
            let addr = format!("10.77.0.{}", k + 1);
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
            ip(&[
                "link", "add", "eth0", "netns", &ns, "type", "veth", "peer", "name", &port,
                "netns", &hub,
            ])?;
            ip(&["-n", &hub, "link", "set", &port, "master", "br0"])?;
            ip(&["-n", &hub, "link", "set", &port, "up"])?;
            ip(&[
                "-n",
                &ns,
                "addr",
                "add",
                &format!("{addr}/24"),
                "dev",
                "eth0",
            ])?;
            ip(&["-n", &ns, "link", "set", "eth0", "up"])?;
            n.endpoints.push(format!("tcp/{addr}:{PORT}"));
        }
        Ok(n)
    }

    /// `program args` as started on host `k`: inside its namespace, if it has one.
    pub fn command(&self, k: usize, program: &Path, args: Vec<String>) -> (PathBuf, Vec<String>) {
        match self.namespaces.get(k) {
            Some(ns) => {
                let mut a = vec!["netns".into(), "exec".into(), ns.clone()];
                a.push(program.display().to_string());
                a.extend(args);
                (PathBuf::from("ip"), a)
            }
            None => (program.to_path_buf(), args),
        }
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        // Deleting a namespace deletes its end of each veth pair, and so the pair.
        for ns in self.namespaces.iter().chain(self.hub.iter()) {
            if let Err(e) = ip(&["netns", "del", ns]) {
                tracing::warn!("removing network namespace {ns}: {e}");
            }
        }
    }
}

/// Where a run's processes start: on one host as they are, or on their emulated host.
#[derive(Debug)]
pub struct Placement {
    /// The hosts' network (none for one host).
    pub network: Option<Network>,
}

impl Placement {
    /// For the hosts of `s` (its `[hosts]`): a network only if there are several.
    pub fn of(s: &common::io::scenario::Scenario) -> Self {
        Self {
            network: (!s.hosts.is_single()).then(|| Network::create(s.hosts.hosts())),
        }
    }

    /// Spawns `program args` as process `name` on host `k`.
    pub fn spawn(
        &self,
        name: &str,
        k: usize,
        program: &Path,
        args: Vec<String>,
    ) -> anyhow::Result<crate::supervise::Proc> {
        match &self.network {
            Some(n) => {
                let (program, args) = n.command(k, program, args);
                Ok(crate::supervise::spawn(name, &program, &args)?.on_host(k))
            }
            None => crate::supervise::spawn(name, program, &args),
        }
    }
}

/// Removes the namespaces that launchers which have died left (`sc<pid>n<run>h<k>` and
/// `...hub`, made by [`Network::create`]: a launcher killed with SIGKILL cannot remove its own).
/// Returns how many it removed.
pub fn remove_stale_namespaces() -> usize {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else {
        return 0;
    };
    let mut n = 0;
    for name in String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
    {
        let Some(pid) = launcher_of(name) else {
            continue;
        };
        if !Path::new(&format!("/proc/{pid}")).exists() {
            n += usize::from(ip(&["netns", "del", name]).is_ok());
        }
    }
    n
}

/// The pid of the launcher that made namespace `name`, if [`Network::create`] made it.
fn launcher_of(name: &str) -> Option<u32> {
    let rest = name.strip_prefix("sc")?;
    let (pid, rest) = rest.split_once('n')?;
    let (run, host) = rest.split_once('h')?;
    run.parse::<u32>().ok()?;
    (host == "ub" || host.parse::<u32>().is_ok()).then_some(())?;
    pid.parse().ok()
}

/// Runs `ip args`; the error says what failed.
fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// A TCP port free on the loopback now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_or(0, |a| a.port())
}

/// Adds to `dir/summary.json` a `network` section from the bridges' counts
/// (`bridge-<k>.json`): per edge that crossed and host it went to, the samples sent and lost
/// (the sender's bridge) and delivered with their latency median and 99th percentile (the
/// receiver's). Missing files leave the section out (a bridge that died writes none).
pub fn add_network_summary(dir: &Path, hosts: usize, netem: Option<&str>) -> anyhow::Result<()> {
    use serde_json::{json, Value};
    let mut counts = Vec::new();
    for k in 0..hosts {
        let path = dir.join(format!("bridge-{k}.json"));
        match std::fs::read(&path) {
            Ok(b) => counts.push(serde_json::from_slice::<Value>(&b)?),
            Err(_) => counts.push(Value::Null),
        }
    }
    let mut edges: Vec<Value> = Vec::new();
    let key = |e: &Value| (e["from"].clone(), e["to"].clone(), e["host"].clone());
    for (k, c) in counts.iter().enumerate() {
        for e in c["edges"].as_array().into_iter().flatten() {
            // The receiver's entry (delivered, latency) is the one on its own host.
            let receiver = e["host"] == k;
            let slot = match edges.iter().position(|x| key(x) == key(e)) {
                Some(i) => &mut edges[i],
                None => {
                    edges.push(json!({"from": e["from"], "to": e["to"], "host": e["host"]}));
                    edges.last_mut().expect("just pushed")
                }
            };
            let fields: &[&str] = if receiver {
                &["delivered", "latency_median_ms", "latency_p99_ms"]
            } else {
                &["sent", "lost"]
            };
            for f in fields {
                slot[*f] = e[*f].clone();
            }
        }
    }
    let path = dir.join("summary.json");
    let mut summary: Value = serde_json::from_slice(&std::fs::read(&path)?)?;
    summary["network"] = json!({
        "hosts": hosts,
        "netem": netem,
        "bridges_reported": counts.iter().filter(|c| !c.is_null()).count(),
        "edges": edges,
    });
    common::io::atomic::write_replacing(&path, &serde_json::to_vec_pretty(&summary)?)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_namespaces_of_a_launcher_are_recognised_by_name() {
        assert_eq!(launcher_of("sc123n0h1"), Some(123));
        assert_eq!(launcher_of("sc123n4hub"), Some(123));
        for other in [
            "sc123n0",
            "scxn0h1",
            "sc123n0h",
            "sc123nh1",
            "sc123n0hubs",
            "netns1",
        ] {
            assert_eq!(launcher_of(other), None, "{other}");
        }
    }
}
