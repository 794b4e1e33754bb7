//! Runs over several hosts: emulated hosts in network namespaces through delay and loss,
//! altered samples on the network, a killed bridge, real time per edge, real machines.

use std::path::Path;
use std::process::{Command, Stdio};

use crate::support::*;
use crate::{without_flags, MIXED_SCRIPT};

/// A bridge's counts (`bridge-<k>.json`).
fn bridge_counts(dir: &Path, k: usize) -> serde_json::Value {
    let path = dir.join(format!("bridge-{k}.json"));
    serde_json::from_slice(&std::fs::read(&path).expect("bridge counts")).unwrap()
}

/// The network namespaces the launcher with process id `pid` made (`sc<pid>n<run>h<k>`, the hub).
fn namespaces_of(pid: u32) -> Vec<String> {
    let out = Command::new("ip").args(["netns", "list"]).output();
    out.map(|o| {
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter_map(|l| l.split_whitespace().next())
            .filter(|n| n.starts_with(&format!("sc{pid}n")))
            .map(str::to_string)
            .collect()
    })
    .unwrap_or_default()
}

/// After a run over `hosts` hosts under `prefix` by launcher `launcher`: none of its
/// processes alive, none of its namespaces there, no shared-memory file of any host left.
fn nothing_left(dir: &Path, launcher: u32, prefix: &str, hosts: usize) {
    for (name, pid) in pids(dir) {
        assert!(!pid_alive(pid), "{prefix}: {name} survived");
    }
    assert!(
        namespaces_of(launcher).is_empty(),
        "{prefix}: namespaces left"
    );
    for k in 0..hosts {
        let p = wire::host_prefix(prefix, k);
        assert!(
            wire::leftovers(&p).is_empty(),
            "{prefix}: host {k}'s files left"
        );
    }
}

/// Lockstep across emulated hosts, whatever the link does: two hosts in network namespaces
/// through 1 ms +- 1 ms and 10% loss, three hosts (so that samples and ticks reach a host on
/// different streams) under the mixed attack script with its recorder, and two hosts on the
/// loopback fallback: every row equals the in-process run's, the crossing messages are all
/// there, and nothing is left behind.
#[test]
fn lockstep_across_emulated_hosts_is_bit_identical_through_delay_and_loss() {
    let mut g = Guard::new("hosts");
    let script = g.out("mixed.toml");
    std::fs::write(&script, MIXED_SCRIPT).unwrap();
    let script_arg = script.display().to_string();
    let sets = [
        "run.duration_s=3".to_string(),
        "security.warmup_s=0.25".into(),
        SLOW_OK.into(),
    ];
    let mut common_args: Vec<&str> = sets.iter().flat_map(|x| ["--set", x.as_str()]).collect();
    common_args.push("--netem");
    let two = [
        &common_args[..],
        &["delay 1ms 1ms loss 10%", "--hosts", "2"],
    ]
    .concat();
    let three = [
        &common_args[..],
        &["delay 1ms loss 5%", "--hosts", "3", "--attack", &script_arg],
    ]
    .concat();
    // What a launcher killed outright left (a hub of a dead pid) goes with the next run.
    let mut dead = Command::new("true").spawn().unwrap();
    let dead_pid = dead.id();
    dead.wait().unwrap();
    let stale = format!("sc{dead_pid}n0hub");
    let made = Command::new("ip")
        .args(["netns", "add", &stale])
        .status()
        .is_ok_and(|s| s.success());
    // Without `ip` on the PATH no namespace can be made: the loopback fallback, said so.
    let no_ip = [("PATH", "/nonexistent")];
    for (run, args, attacked, env) in [
        ("two", two.clone(), false, &[][..]),
        ("three", three, true, &[][..]),
        ("loopback", two, false, &no_ip[..]),
    ] {
        let i = g.launch_with(run, &args, env);
        let launcher = g.children[i].id();
        let (status, err) = g.wait(i);
        assert!(status.success(), "{run}: launch failed: {err}");
        assert_eq!(
            err.contains("share the loopback"),
            run == "loopback",
            "{err}"
        );
        let dir = g.out(run);
        let got = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
        let want = oracle_csv_attacked(&sets, attacked.then_some(script.as_path()));
        assert_eq!(got.lines().count(), 1 + 60 * 4);
        assert!(
            got == want,
            "{run}: the run across hosts differs from in-process"
        );
        let b1 = bridge_counts(&dir, 1);
        if run != "three" {
            // Robots 3 and 4 on host 1: the four edges 3 -> 1, 3 -> 2, 4 -> 1, 4 -> 2 cross
            // (eq. 93), and their acknowledgements; losses were retransmitted, never dropped.
            assert_eq!(b1["sent"]["edge"], 4 * 60, "{b1}");
            assert_eq!(b1["sent"]["telemetry"], 2 * 60, "{b1}");
            assert_eq!(bridge_counts(&dir, 0)["delivered"]["edge"], 4 * 60);
            assert!(b1["lost"].as_u64().unwrap() > 0, "{b1}");
        } else {
            // Hosts 1 and 2 tell each other every tick they see.
            assert_eq!(b1["sent"]["seen"], 60, "{b1}");
            assert_eq!(bridge_counts(&dir, 2)["delivered"]["seen"], 60);
            assert!(dir.join("messages.mcap").exists());
        }
        nothing_left(&dir, launcher, &format!("{}{run}_", g.prefix), 3);
        if made && run == "two" {
            assert!(
                namespaces_of(dead_pid).is_empty(),
                "a dead launcher's namespace"
            );
        }
    }
}

/// A bridge that alters every sample it carries (state + 1, tag kept: the test hook
/// `bridge::FORGE_TEST_ENV`) changes nothing with authentication on: every altered copy is
/// refused as a bad tag by its receiver, and every value of every row is the in-process run's
/// (only the flags say that something was refused).
#[test]
fn samples_altered_on_the_network_are_refused_end_to_end() {
    let mut g = Guard::new("altered");
    let sets = ["run.duration_s=2".to_string(), SLOW_OK.into()];
    let mut args: Vec<&str> = sets.iter().flat_map(|x| ["--set", x.as_str()]).collect();
    args.extend(["--hosts", "2"]);
    let i = g.launch_with("run", &args, &[(bridge::FORGE_TEST_ENV, "1")]);
    let (status, err) = g.wait(i);
    assert!(status.success(), "launch failed: {err}");
    let dir = g.out("run");
    let got = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    assert_eq!(without_flags(&got), without_flags(&oracle_csv(&sets)));
    let forged = bridge_counts(&dir, 1)["sent"]["forged"].as_u64().unwrap();
    assert_eq!(forged, 4 * 40);
    // The gone notice forged for robot 3 is refused by host 0's bridge: no robot was lost.
    assert_eq!(bridge_counts(&dir, 1)["sent"]["forged_gone"], 1);
    assert_eq!(bridge_counts(&dir, 0)["forged"], 1);
    let s = summary(&dir);
    let refused: Vec<u64> = s["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            a["counters"]["samples_rejected"]["bad_tag"]
                .as_u64()
                .unwrap()
        })
        .collect();
    // Robots 1 and 2 hear robots 3 and 4 across the link; the altered copies of the last
    // step's samples are never taken (the run ends first).
    assert_eq!(refused[2..], [0, 0]);
    assert_eq!(refused[0] + refused[1], forged - 4, "{refused:?}");
    let accepted: u64 = s["agents"][0]["counters"]["insider_accepted"]
        .as_u64()
        .unwrap()
        + s["agents"][0]["counters"]["outsider_accepted"]
            .as_u64()
            .unwrap();
    assert_eq!(accepted, 0);
    assert_eq!(s["run"]["failed_robots"], serde_json::json!([]));
}

/// Killing one host's bridge mid-run: its host's robots are cut off and stopped at once; the
/// run stops (`on_failure = "stop"`) or goes on to its end with the robots of host 0
/// (`"continue"`); either way the launcher names the bridge as what failed first, and no
/// process, namespace or shared-memory file is left.
#[test]
fn a_killed_bridge_cuts_its_host_off_and_is_named() {
    for policy in ["stop", "continue"] {
        let mut g = Guard::new(&format!("bk_{policy}"));
        let duration = if policy == "stop" { "500" } else { "8" };
        let sets = [
            format!("run.duration_s={duration}"),
            format!("runtime.on_failure={policy}"),
            "mpc.resolve=triggered".into(),
            SLOW_OK.into(),
        ];
        let mut args: Vec<&str> = sets.iter().flat_map(|x| ["--set", x.as_str()]).collect();
        args.extend(["--hosts", "2"]);
        let i = g.launch("run", &args);
        let launcher = g.children[i].id();
        let dir = g.out("run");
        wait_rows(&dir, 4 * 30);
        let bridge = pids(&dir)
            .into_iter()
            .find(|(n, _)| n == "bridge-1")
            .unwrap()
            .1;
        signal(bridge as u32, 9);
        let (status, err) = g.wait(i);
        assert_eq!(status.code(), Some(1), "{policy}: {err}");
        assert!(err.contains("bridge-1 failed first"), "{policy}: {err}");
        // Stopping, the coordinator records the cut-off robots it found dead when it stopped
        // (the launcher stops both at once; one may be seen first); carrying on, both.
        let s = summary(&dir);
        let failed = s["run"]["failed_robots"].as_array().unwrap().clone();
        if policy == "stop" {
            assert!(
                !failed.is_empty() && failed.iter().all(|r| r == 3 || r == 4),
                "{}",
                s["run"]
            );
        } else {
            assert_eq!(failed, [3, 4], "{}", s["run"]);
        }
        if policy == "continue" {
            assert_eq!(
                s["run"]["steps_completed"], 160,
                "the run went on to the end"
            );
            let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
            let last: Vec<&str> = csv.lines().filter(|l| l.starts_with("159,")).collect();
            assert_eq!(last.len(), 2, "the last step has the robots of host 0");
        }
        nothing_left(&dir, launcher, &format!("{}run_", g.prefix), 2);
    }
}

/// Real time across two emulated hosts through 20 ms +- 5 ms and 5% loss: the summary's
/// `network` section gives each crossing edge's samples sent, lost (dropped: best effort in
/// real time) and delivered, and latencies no shorter than the link's least delay.
#[test]
fn realtime_across_hosts_counts_latency_and_loss_per_edge() {
    let mut g = Guard::new("hosts_rt");
    let i = g.launch(
        "run",
        &[
            "--realtime",
            "--hosts",
            "2",
            "--netem",
            "delay 20ms 5ms loss 5%",
            "--set",
            "run.duration_s=2",
            "--set",
            SLOW_OK,
        ],
    );
    let (status, err) = g.wait(i);
    assert!(status.success(), "launch failed: {err}");
    let net = summary(&g.out("run"))["network"].clone();
    assert_eq!(net["hosts"], 2, "{net}");
    let edges = net["edges"].as_array().unwrap();
    let mut pairs: Vec<(u64, u64)> = edges
        .iter()
        .map(|e| (e["from"].as_u64().unwrap(), e["to"].as_u64().unwrap()))
        .collect();
    pairs.sort();
    assert_eq!(pairs, [(3, 1), (3, 2), (4, 1), (4, 2)], "{net}");
    let mut lost = 0;
    for e in edges {
        let n = |f: &str| e[f].as_u64().unwrap();
        assert!(
            n("sent") > 0 && n("delivered") + n("lost") <= n("sent"),
            "{e}"
        );
        let median = e["latency_median_ms"].as_f64().unwrap();
        assert!(
            median >= 15.0 && e["latency_p99_ms"].as_f64().unwrap() >= median,
            "{e}"
        );
        lost += n("lost");
    }
    assert!(lost > 0, "{net}");
}

/// Two network namespaces joined by a veth pair, standing for two machines (removed on drop);
/// `None` where namespaces cannot be made (no `ip`, no privileges).
struct TwoMachines {
    names: [String; 2],
}

impl TwoMachines {
    /// Machine 0 at 10.79.0.1, machine 1 at 10.79.0.2.
    fn new() -> Option<Self> {
        let pid = std::process::id();
        let names = [format!("sct{pid}a"), format!("sct{pid}b")];
        let (va, vb) = (format!("sct{pid}va"), format!("sct{pid}vb"));
        let m = Self { names };
        let [a, b] = [m.names[0].as_str(), m.names[1].as_str()];
        let steps: [&[&str]; 11] = [
            &["netns", "add", a],
            &["netns", "add", b],
            &["link", "add", &va, "type", "veth", "peer", "name", &vb],
            &["link", "set", &va, "netns", a],
            &["link", "set", &vb, "netns", b],
            &["-n", a, "addr", "add", "10.79.0.1/24", "dev", &va],
            &["-n", b, "addr", "add", "10.79.0.2/24", "dev", &vb],
            &["-n", a, "link", "set", &va, "up"],
            &["-n", b, "link", "set", &vb, "up"],
            &["-n", a, "link", "set", "lo", "up"],
            &["-n", b, "link", "set", "lo", "up"],
        ];
        let ok = steps.iter().all(|args| {
            Command::new("ip")
                .args(*args)
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        });
        ok.then_some(m)
    }

    /// `program` run on machine `k`; on machine 1 also in a pid namespace of its own (as on
    /// another computer, its pids mean nothing to machine 0; its init's death kills the rest).
    fn command(&self, k: usize, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.names[k]]);
        if k == 1 {
            c.args(["unshare", "--pid", "--fork", "--kill-child", "--mount-proc"]);
        }
        c.arg(program);
        c
    }
}

impl Drop for TwoMachines {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}

/// The instructions for real machines, on two namespaces standing for them (machine 1 in its
/// own pid namespace too): `launch host` on one, `launch run --hosts-file` on the other. The
/// run is bit-identical to in-process; a host nobody runs, a host with another secret and a
/// host that dies mid-run each give a clear error, and nothing is left on either machine.
#[test]
fn real_hosts_take_their_part_and_fail_cleanly() {
    let Some(m) = TwoMachines::new() else {
        eprintln!("skipped: no network namespaces here (CI runs this as root)");
        return;
    };
    let mut g = Guard::new("real");
    let key = g.out("hosts.key");
    std::fs::write(&key, [7u8; 32]).unwrap();
    std::fs::write(g.out("other.key"), [8u8; 32]).unwrap();
    std::fs::write(
        g.out("hosts.toml"),
        "secret = \"hosts.key\"\n[[host]]\nlisten = \"tcp/10.79.0.1:7447\"\nrobots = [1, 2]\n\
         [[host]]\nname = \"b\"\nconnect = \"tcp/10.79.0.2:7447\"\nrobots = [3, 4]\n",
    )
    .unwrap();
    let host = |g: &mut Guard, secret: &str, out: &str| {
        let mut c = m.command(1, &bin("launch"));
        c.args([
            "host",
            "--name",
            "b",
            "--listen",
            "tcp/10.79.0.2:7447",
            "--secret",
        ])
        .arg(g.out(secret))
        .arg("--out")
        .arg(g.out(out))
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
        g.children.push(c.spawn().expect("spawning launch host"));
        g.children.len() - 1
    };
    let run = |g: &mut Guard, name: &str, sets: &[&str]| {
        let mut c = m.command(0, &bin("launch"));
        c.args(["run", "--prefix", &format!("{}{name}_", g.prefix), "--out"])
            .arg(g.out(name))
            .arg("--hosts-file")
            .arg(g.out("hosts.toml"))
            .args(sets.iter().flat_map(|s| ["--set", s]))
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        g.children.push(c.spawn().expect("spawning launch run"));
        g.children.len() - 1
    };
    let left = |g: &Guard, name: &str| {
        let prefix = format!("{}{name}_", g.prefix);
        for (what, pid) in pids(&g.out(name)) {
            assert!(!pid_alive(pid), "{name}: {what} survived");
        }
        for k in 0..2 {
            let p = wire::host_prefix(&prefix, k);
            assert!(
                wire::leftovers(&p).is_empty(),
                "{name}: host {k}'s files left"
            );
        }
    };

    // The run: host b takes robots 3 and 4 and both machines end well.
    let sets = ["run.duration_s=3".to_string(), SLOW_OK.into()];
    let set_args: Vec<&str> = sets.iter().map(String::as_str).collect();
    let h = host(&mut g, "hosts.key", "b-ok");
    let r = run(&mut g, "ok", &set_args);
    let (status, err) = g.wait(r);
    assert!(status.success(), "launch run failed: {err}");
    let (hs, herr) = g.wait(h);
    assert!(hs.success(), "launch host failed: {herr}");
    assert!(herr.contains("robots [3, 4]"), "{herr}");
    let got = std::fs::read_to_string(g.out("ok").join("trajectory.csv")).unwrap();
    assert!(
        got == oracle_csv(&sets),
        "the run over two machines differs from in-process"
    );
    assert!(
        !g.out("b-ok").join("keys").exists(),
        "the host keeps no key"
    );
    left(&g, "ok");

    // Nobody waits on machine 1: host 0's bridge names the host within the join timeout.
    let r = run(&mut g, "absent", &["runtime.join_timeout_s=3"]);
    let (status, err) = g.wait(r);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("host 1 `b` at tcp/10.79.0.2:7447 did not answer")
            && err.contains("launch host --name b"),
        "{err}"
    );
    left(&g, "absent");

    // A host with another secret refuses the job, and the launcher says why; the host waits
    // on (a stranger's job is no reason to stop) until its machine goes.
    let h = host(&mut g, "other.key", "b-other");
    let r = run(&mut g, "other", &["runtime.join_timeout_s=6"]);
    let (status, err) = g.wait(r);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("secrets differ"), "{err}");
    assert!(
        g.children[h].try_wait().unwrap().is_none(),
        "the host waits on"
    );
    signal(g.children[h].id(), 9);
    let (_, herr) = g.wait(h);
    assert!(herr.contains("refused a job"), "{herr}");
    left(&g, "other");

    // Machine 1 dies mid-run (its pid namespace with it): its robots are found gone through
    // host 0's bridge, and the run stops, naming them.
    let h = host(&mut g, "hosts.key", "b-dies");
    let r = run(&mut g, "dies", &[SLOW_OK, "run.duration_s=60"]);
    let dies = g.out("dies");
    wait_rows_of(Some(&mut g.children[r]), &dies, 4 * 20);
    signal(g.children[h].id(), 9);
    let (status, err) = g.wait(r);
    assert_eq!(status.code(), Some(1), "{err}");
    let s = summary(&g.out("dies"));
    let failed = s["run"]["failed_robots"].as_array().unwrap().clone();
    assert!(
        !failed.is_empty() && failed.iter().all(|r| r == 3 || r == 4),
        "{}",
        s["run"]
    );
    left(&g, "dies");
}
