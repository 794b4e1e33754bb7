//! Bad input, at the command line of every binary: refused before anything runs, with exit
//! code 2 and a message naming the file, line and field; a check that fails exits 1.

use std::path::PathBuf;
use std::process::Command;

mod support;
use support::bin;

/// A scratch directory for this test process, removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        let d = std::env::temp_dir().join(format!("sc-inputs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }

    fn file(&self, name: &str, text: &str) -> String {
        let p = self.0.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs a binary; its exit code and standard error.
fn run(name: &str, args: &[&str], cwd: &std::path::Path) -> (Option<i32>, String) {
    let out = Command::new(bin(name))
        .args(args)
        .current_dir(cwd)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const PAPER: &str = include_str!("../../scenarios/paper.toml");

#[test]
fn bad_scenarios_and_overrides_exit_2_naming_the_field() {
    let d = Scratch::new("scenario");
    let three = PAPER.replacen("[1.0, 0.0]", "[1.0, 0.0, 2.0]", 1);
    assert_ne!(
        three, PAPER,
        "the paper scenario's first initial state moved"
    );
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec![d.file("empty.toml", "")], "missing section [run]"),
        (
            vec![d.file("three.toml", &three)],
            "invalid length 3, expected 2 numbers",
        ),
        (
            vec![d.file(
                "huge.toml",
                &PAPER.replacen("[1.0, 0.0]", "[1e300, 0.0]", 1),
            )],
            "run.initial_states[0]",
        ),
        (
            vec![d.file(
                "typo.toml",
                &PAPER.replacen("[fuzzy]", "[fuzzy]\nwidht = 1", 1),
            )],
            "unknown field `widht`",
        ),
        (
            vec!["--set".into(), "run.duraton_s=1".into()],
            "(did you mean `duration_s`?)",
        ),
        (
            vec!["--set".into(), "mpc.resolve=ofline".into()],
            "(did you mean `offline`?)",
        ),
        (vec!["missing.toml".into()], "missing.toml"),
        (vec!["--set".into(), "name=../../escape".into()], "name"),
        (
            vec!["--set".into(), "name=x\n[run]\nts_s = 1".into()],
            "line break",
        ),
        (
            vec!["--set".into(), "delay.samples=0".into()],
            "delay.samples",
        ),
        (vec!["--set".into(), "mpc".into()], "KEY=VALUE"),
    ];
    for (args, expect) in cases {
        let mut argv = vec!["run", "--in-process"];
        argv.extend(args.iter().map(String::as_str));
        let (code, err) = run("launch", &argv, &d.0);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(
            err.contains(expect),
            "{args:?}: expected {expect:?} in {err}"
        );
    }
    // Nothing ran: no run directory was made.
    assert!(!d.0.join("runs").exists());
}

#[test]
fn bad_attack_scripts_exit_2_naming_event_and_field() {
    let d = Scratch::new("script");
    for (text, expect) in [
        (
            "[[event]]\nkind = \"sensor_ramp\"\nrobot = 2\nslope = [nan, 0.0]\n",
            "event[0].slope: must be finite",
        ),
        (
            "[[event]]\nkind = \"sensor_bias\"\nrobot = 2\nbias = [2.0, 0.0, 1.0]\n",
            "event[0].bias",
        ),
        (
            "[[event]]\nkind = \"sensor_bias\"\nrobot = 2\nbias = [2.0, 0.0]\nfrom = \"30s\"\n",
            "event[0].from: the window starts at step 600",
        ),
        (
            "[[event]]\nkind = \"spoof\"\nrobot = 4\nstate = [1.0, 0.0, 2.0]\n",
            "event[0].state",
        ),
        // Mistyped names: the closest known one is suggested.
        (
            "[[event]]\nkind = \"sensor_bais\"\nrobot = 2\n",
            "unknown kind `sensor_bais` (did you mean `sensor_bias`?)",
        ),
        (
            "[[event]]\nkind = \"link_dos\"\nrobot = 4\nprobability = 0.5\nrecevier = 2\n",
            "`link_dos` does not use `recevier` (did you mean `receiver`?)",
        ),
        (
            "[[event]]\nkind = \"sensor_bias\"\nrobot = 2\nbais = [1.0, 0.0]\n",
            "`sensor_bias` needs `bias` (`bais` given: a typo?)",
        ),
    ] {
        let script = d.file("a.toml", text);
        let (code, err) = run(
            "launch",
            &["run", "--in-process", "--attack", &script],
            &d.0,
        );
        assert_eq!(code, Some(2), "{text}: {err}");
        assert!(
            err.contains(expect) && err.contains("a.toml:"),
            "{text}: {err}"
        );
    }
    // A script that is nowhere: exit 2, naming the bundled ones.
    let (code, err) = run(
        "launch",
        &["run", "--in-process", "--attack", "missing.toml"],
        &d.0,
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("bundled: actuator_bias"), "{err}");
    // Refused runs leave no run directory behind.
    assert!(!d.0.join("runs").exists(), "a refused run left runs/");
    // The bundled examples by name or by their path in the repository, from any directory.
    let out = d.0.join("bundled");
    let (code, err) = run(
        "launch",
        &[
            "run",
            "--in-process",
            "--attack",
            "attacks/spoof.toml",
            "--out",
        ]
        .into_iter()
        .chain([out.to_str().unwrap()])
        .collect::<Vec<_>>(),
        &d.0,
    );
    assert_eq!(code, Some(0), "{err}");
    let copied = std::fs::read_to_string(out.join("attack.toml")).unwrap();
    assert_eq!(copied, common::io::script::bundled("spoof").unwrap());
}

#[test]
fn the_other_binaries_exit_2_on_bad_input() {
    let d = Scratch::new("bins");
    let paper = d.file("paper.toml", PAPER);
    let key = d.0.join("run.key");
    common::io::keys::create(&key, &[1; 32]).unwrap();
    let key = key.display().to_string();
    let (code, err) = run(
        "agent",
        &[
            "--id",
            "9",
            "--prefix",
            "sc_inputs_none_",
            "--scenario",
            &paper,
            "--key-file",
            &key,
        ],
        &d.0,
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--id 9"), "{err}");
    let (code, err) = run(
        "coordinator",
        &[
            "--prefix",
            "sc_inputs_none_",
            "--scenario",
            &d.file("e.toml", ""),
            "--out",
            &d.0.join("out").display().to_string(),
            "--key-file",
            &key,
        ],
        &d.0,
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("missing section"), "{err}");
    let (code, err) = run(
        "attacker",
        &[
            "--prefix",
            "sc_inputs_none_",
            "--scenario",
            &paper,
            "--key-file",
            &key,
            "sensor",
            "--robot",
            "7",
            "--bias",
            "1,0",
        ],
        &d.0,
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--robot 7"), "{err}");
    // Without the attacker key nothing can be sent: bad input too.
    let (code, err) = run(
        "attacker",
        &[
            "--prefix",
            "sc_inputs_none_",
            "--scenario",
            &paper,
            "sensor",
            "--robot",
            "1",
        ],
        &d.0,
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--key-file"), "{err}");
    // Every binary documents its exit codes.
    for b in ["launch", "agent", "coordinator", "attacker"] {
        let out = Command::new(bin(b)).arg("--help").output().unwrap();
        let help = String::from_utf8_lossy(&out.stdout);
        assert!(
            help.contains("2 bad input or usage") && help.contains("130 interrupted"),
            "{b}: {help}"
        );
    }
    // Usage errors are clap's: 2 as well.
    assert_eq!(run("launch", &["run", "--no-such-flag"], &d.0).0, Some(2));
}

#[test]
fn a_failed_check_exits_1() {
    let d = Scratch::new("check");
    // With v_max = 5 no robot is feasible at its initial error (docs/RESULTS.md): a check that
    // did not pass, not bad input.
    let (code, err) = run("launch", &["check-lmi", "--set", "mpc.v_max=5"], &d.0);
    assert_eq!(code, Some(1), "{err}");
    assert_eq!(run("launch", &["check-lmi"], &d.0).0, Some(1));
    let (code, _) = run(
        "launch",
        &["check-lmi", "--set", "mpc.v_max=100", "--e-max", "5"],
        &d.0,
    );
    assert_eq!(code, Some(0));
}

/// A 3-robot graph: robot 1 hears 2 and 3, robot 2 hears 1, robot 3 hears 1 and 2.
const ADJ3: &str = "graph.adjacency=[[0, 1, 1], [1, 0, 0], [1, 1, 0]]";

/// `launch scenario --robots N ...` prints a scenario that loads back as the same swarm, the same
/// for the same seed; a topology it does not know, or one the robots cannot hold, exits 2.
#[test]
fn generated_scenarios_print_load_back_and_refuse_bad_topologies() {
    let d = Scratch::new("swarm");
    let print = |args: &[&str]| {
        let out = Command::new(bin("launch"))
            .arg("scenario")
            .args(args)
            .current_dir(&d.0)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    };
    let args = ["--robots", "16", "--topology", "circulant:2", "--seed", "3"];
    let (code, text) = print(&args);
    assert_eq!(code, Some(0));
    assert_eq!(
        print(&args).1,
        text,
        "the same seed gives the same scenario"
    );
    assert_ne!(
        print(&["--robots", "16", "--topology", "circulant:2", "--seed", "4"]).1,
        text
    );
    let s = common::io::scenario::Scenario::from_toml_str(&text, "printed").unwrap();
    assert_eq!(s.robots(), 16);
    // custom: the generated states with the given graph.
    let (code, custom) = print(&["--robots", "3", "--topology", "custom", "--set", ADJ3]);
    assert_eq!(code, Some(0));
    let c = common::io::scenario::Scenario::from_toml_str(&custom, "printed").unwrap();
    let r = common::RobotId::from_index;
    assert_eq!(c.robots(), 3);
    assert_eq!(c.graph().unwrap().in_neighbours(r(1)), vec![r(0)]);
    let g = s.graph().unwrap();
    for l in 0..16 {
        assert_eq!(g.in_neighbours(common::RobotId::from_index(l)).len(), 4);
    }
    for (bad, says) in [
        (
            vec!["--robots", "8", "--topology", "star"],
            "unknown topology",
        ),
        (
            vec!["--robots", "6", "--topology", "circulant:3"],
            "2K < robots",
        ),
        (vec!["--topology", "ring"], "--robots"),
        // custom keeps the scenario's adjacency, which must then fit the robots.
        (
            vec!["--robots", "4", "--topology", "custom", "--set", ADJ3],
            "graph.adjacency",
        ),
    ] {
        let (code, err) = run("launch", &[&["scenario"], &bad[..]].concat(), &d.0);
        assert_eq!(code, Some(2), "{bad:?}: {err}");
        assert!(err.contains(says), "{bad:?}: {err}");
    }
}
