use super::*;
use crate::math::fuzzy::FuzzyKind;
use crate::math::graph::Graph;

#[test]
fn bundled_paper_scenario_equals_the_defaults() {
    assert_eq!(
        Scenario::paper(),
        Scenario {
            name: "paper".into(),
            ..Scenario::default()
        }
    );
    let s = Scenario::paper();
    assert_eq!(s.robots(), 4);
    assert_eq!(s.steps(), 400);
    assert_eq!(s.graph().unwrap(), Graph::paper());
}

#[test]
fn hosts_split_evenly_and_their_groups_are_checked() {
    let even = |r, h| HostsSection::even(r, h).groups;
    assert_eq!(even(4, 2), vec![vec![1, 2], vec![3, 4]]);
    assert_eq!(even(5, 3), vec![vec![1, 2], vec![3, 4], vec![5]]);
    // More hosts than robots: one robot each.
    assert_eq!(even(2, 5), vec![vec![1], vec![2]]);
    let h = HostsSection::even(4, 2);
    assert_eq!(h.hosts(), 2);
    assert_eq!(
        (0..4).map(|l| h.host_of(RobotId(l))).collect::<Vec<_>>(),
        [0, 0, 1, 1]
    );
    let mut s = Scenario::paper();
    s.hosts = h;
    // A split scenario keeps its groups through its TOML; one host writes no section.
    let copy = Scenario::from_toml_str(&s.to_toml(), "copy").unwrap();
    assert_eq!(copy.hosts, s.hosts);
    assert!(!Scenario::paper().to_toml().contains("[hosts]"));
    for (groups, says) in [
        (vec![vec![1, 2], vec![2, 3, 4]], "robot 2 is in two groups"),
        (vec![vec![1, 2], vec![3]], "robot 4 is in no group"),
        (vec![vec![1, 2, 3, 4], vec![]], "needs robots"),
        (vec![vec![1, 2], vec![3, 9]], "robot 9 is not in 1..=4"),
    ] {
        let src = format!(
            "{}\n[hosts]\ngroups = {groups:?}\n",
            Scenario::paper().to_toml()
        );
        let e = Scenario::from_toml_str(&src, "s.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("hosts.groups") && e.contains(says), "{e}");
    }
    // The coordinator alone on host 0.
    let src = format!(
        "{}\n[hosts]\ngroups = [[], [1, 2, 3, 4]]\n",
        Scenario::paper().to_toml()
    );
    let s = Scenario::from_toml_str(&src, "s.toml").unwrap();
    assert_eq!(s.hosts.host_of(RobotId(0)), 1);
}

#[test]
fn round_trips_through_toml() {
    let s = Scenario::paper();
    assert_eq!(Scenario::from_toml_str(&s.to_toml(), "copy").unwrap(), s);
}

/// `src` with the required sections it lacks appended (empty: the defaults), so that line
/// numbers stay those of `src`.
fn complete(src: &str) -> String {
    let mut s = src.to_string();
    for section in REQUIRED_SECTIONS {
        if !src.contains(&format!("[{section}]")) {
            s.push_str(&format!("\n[{section}]\n"));
        }
    }
    s
}

fn invalid(src: &str) -> (Option<usize>, String, String) {
    match Scenario::from_toml_str(&complete(src), "bad.toml") {
        Err(ScenarioError::Invalid {
            line,
            field,
            reason,
            ..
        }) => (line, field, reason),
        other => panic!("expected an Invalid error, got {other:?}"),
    }
}

#[test]
fn invalid_values_name_field_and_line() {
    let (line, f, reason) = invalid("[fuzzy]\nkind = \"t3\"\nlevels = [[0.2, 0.7], [0.8, 0.3]]\n");
    assert_eq!(f, "fuzzy.levels[1]");
    assert_eq!(line, Some(3));
    assert!(reason.contains("r_lower"), "{reason}");

    let (line, f, _) = invalid("name = \"x\"\n\n[fuzzy]\nwidth_left = -1.0\n");
    assert_eq!((line, f.as_str()), (Some(4), "fuzzy.width_left"));

    let (line, f, reason) = invalid("[graph]\nadjacency = [[0, 1], [0, 0]]\n");
    assert_eq!((line, f.as_str()), (Some(2), "graph.adjacency"));
    assert!(reason.contains("4 robots"), "{reason}");

    let (_, f, reason) =
        invalid("[graph]\nadjacency = [[0, 1, 1, 1], [0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 0]]\n");
    assert_eq!(f, "graph.adjacency[1]");
    assert!(reason.contains("not square"), "{reason}");

    let (_, f, _) = invalid("[mpc]\nx_e = [0.2, 0.25]\n");
    assert_eq!(f, "mpc.x_e");
    let (_, f, _) = invalid("[run]\nts_s = 0.0\n");
    assert_eq!(f, "run.ts_s");
    let (_, f, _) = invalid("[delay]\nsamples = 0\n");
    assert_eq!(f, "delay.samples");
    let (_, f, _) = invalid(
        "[run]\ninitial_states = [[1.0, nan]]\n[graph]\nadjacency = [[0]]\n[mpc]\nx_e = [0.1]\n",
    );
    assert_eq!(f, "run.initial_states[0]");
}

#[test]
fn unknown_fields_and_wrong_types_name_the_field() {
    let e = Scenario::from_toml_str(&complete("[fuzzy]\nwidht = 1.0\n"), "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("widht") && e.contains("bad.toml") && e.contains("line 2"),
        "{e}"
    );
    let e = Scenario::from_toml_str(&complete("[fuzzy]\nkind = \"t4\"\n"), "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("t4") && e.contains("line 2"), "{e}");
    let e = Scenario::from_toml_str(&complete("[run]\nts_s = \"fast\"\n"), "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("ts_s") || e.contains("line 2"), "{e}");
}

#[test]
fn silent_cases_are_refused() {
    // An empty file, or one without [run] or [graph], is not a scenario.
    for src in ["", "[run]\n", "[graph]\ntopology = \"ring\"\n"] {
        let e = Scenario::from_toml_str(src, "empty.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing section"), "{src:?}: {e}");
    }
    // Pairs take exactly two numbers.
    for src in [
        "[run]\ninitial_states = [[1.0, 0.0, 2.0], [0.0, 0.0]]\n",
        "[run]\ninitial_states = [[1.0], [0.0, 0.0]]\n",
        "[fuzzy]\nlevels = [[0.2, 0.7, 0.9]]\n",
        "[fuzzy]\ninput_scale = [8.0, 8.0, 8.0]\n",
        "[control]\neta = [0.1]\n",
        "[mpc]\ny_d = [0.01, 0.01, 0.01]\n",
        "[security]\nstate_bound = [100.0, 100.0, 1.0]\n",
        "[security]\nrate_bound = [1.0]\n",
        "[plant]\nsensor_noise = [0.1, 0.1, 0.1]\n",
    ] {
        let e = Scenario::from_toml_str(&complete(src), "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("expected 2 numbers") && e.contains("line 2"),
            "{src}: {e}"
        );
    }
    // A finite state beyond the physical bound (1e300 overflowed the records).
    let (_, f, reason) =
        invalid("[run]\ninitial_states = [[1e300, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]\n");
    assert_eq!(f, "run.initial_states[0]");
    assert!(reason.contains("state_bound"), "{reason}");
    // Names that would leave the run root, or hide the run.
    for name in ["../../x", "a/b", ".hidden", "x\\y", "a b"] {
        let src = format!("name = {name:?}\n");
        let (line, f, _) = invalid(&src);
        assert_eq!((line, f.as_str()), (Some(1), "name"), "{name}");
    }
    assert!(Scenario::paper_with(&["name=my-run_2.b".into()]).is_ok());
    // A --set value cannot carry a second TOML line.
    let e = Scenario::paper_with(&["name=x\n[run]\nts_s=1".into()]).unwrap_err();
    assert!(matches!(e, ScenarioError::Override { .. }), "{e}");
}

#[test]
fn overrides_set_any_field() {
    let s = Scenario::paper_with(&[
        "fuzzy.kind=t1".into(),
        "delay.samples=5".into(),
        "mpc.x_e=[0,0,0,0]".into(),
    ])
    .unwrap();
    assert_eq!(s.fuzzy.kind, FuzzyKind::T1);
    assert_eq!(s.delay.samples, 5);
    assert_eq!(s.mpc.x_e, vec![0.0; 4]);
    assert_eq!(s.mpc_history(), 5);
    let e = Scenario::paper_with(&["delay.samples=0".into()])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("--set: delay.samples"), "{e}");
    let e = Scenario::paper_with(&["fuzzy.nope=1".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope"), "{e}");
    assert!(matches!(
        Scenario::paper_with(&["novalue".into()]),
        Err(ScenarioError::Override { .. })
    ));
}
