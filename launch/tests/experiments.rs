//! Every experiment end to end on a short horizon: it runs, and its table has the rows and
//! columns it promises. One of them runs over processes, the others in-process for speed.

use std::path::{Path, PathBuf};
use std::process::Command;

mod support;
use support::bin;

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sc-exp-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn attacks_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../attacks")
}

/// Runs `launch experiment ARGS... --out DIR`; returns the markdown table.
fn experiment(name: &str, dir: &Path, extra: &[&str]) -> String {
    let out = Command::new(bin("launch"))
        .args(["experiment", name, "--out"])
        .arg(dir)
        .arg("--attacks-dir")
        .arg(attacks_dir())
        .args(extra)
        .output()
        .expect("running launch experiment");
    assert!(
        out.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let md = std::fs::read_to_string(dir.join(format!("{name}.md"))).unwrap();
    assert!(dir.join(format!("{name}.csv")).exists());
    md
}

/// The cells of the table rows that start with `| first |`.
fn row<'a>(md: &'a str, first: &str) -> Vec<&'a str> {
    md.lines()
        .find(|l| l.starts_with(&format!("| {first} |")))
        .unwrap_or_else(|| panic!("no row {first} in\n{md}"))
        .split('|')
        .map(str::trim)
        .filter(|c| !c.is_empty())
        .collect()
}

/// The mean of a `mean ± half-width` cell (or of a plain number).
fn mean(cell: &str) -> f64 {
    cell.split(" ± ")
        .next()
        .and_then(|m| m.trim_start_matches('x').parse().ok())
        .unwrap_or_else(|| panic!("not a number: {cell}"))
}

#[test]
fn delays_and_fls_tables_over_processes_and_in_process() {
    let dir = out_dir("delays");
    // Over processes (the default), an ensemble of 2, 1 s.
    let md = experiment("delays", &dir, &["--duration-s", "1", "--ensemble", "2"]);
    for l in 1..=4 {
        for i in 1..=2 {
            let r = row(&md, &format!("a{l}{i}"));
            assert_eq!(r.len(), 7, "{r:?}");
            assert!(r[1..4].iter().all(|v| v.contains(" ± ")), "{r:?}");
        }
    }
    // The paper's Table 2 beside ours, verbatim.
    assert_eq!(row(&md, "a11")[4..], ["1.2651", "1.2670", "1.3021"]);
    assert!(dir.join("cases/delays-10/1/trajectory.csv").exists());
    // Each later delay against delay 1, paired: mean RMSE d1, d2 and every robot's RMS
    // velocity, one family of 2 x 6.
    let family: Vec<&str> = md.lines().filter(|l| l.starts_with("| - |")).collect();
    assert_eq!(family.len(), 12, "{md}");
    assert!(
        family
            .iter()
            .any(|l| l.contains("| RMS a42 | delay 10 | delay 1 |")),
        "{md}"
    );
    verdicts_are_what_their_numbers_say(&dir.join("delays.verdicts.csv"), 12);
    // The tidy data: every member of every case, the standard figures per robot.
    let tidy = std::fs::read_to_string(dir.join("delays.members.csv")).unwrap();
    assert!(tidy.starts_with("case,member,seed,metric,value\n"));
    for case in ["delays-1", "delays-5", "delays-10"] {
        for k in 0..2 {
            let seed = 1_000_003 + k;
            assert!(
                tidy.contains(&format!("{case},{k},{seed},RMSE d1 (robot 4),")),
                "{case} member {k}"
            );
        }
    }
    // Two runs of one case differ (starts drawn in the box) but share the scenario otherwise.
    let a = std::fs::read(dir.join("cases/delays-1/0/trajectory.csv")).unwrap();
    let b = std::fs::read(dir.join("cases/delays-1/1/trajectory.csv")).unwrap();
    assert_ne!(a, b);
    let md = experiment("fls", &dir, &["--duration-s", "1", "--in-process"]);
    assert_eq!(row(&md, "a42")[4..], ["1.0738", "1.7408", "1.9052"]);
    // Five conditions x three fuzzy systems, and per condition T3 against T2 and T1 on three
    // metrics (the family's rows; one run per case, so no verdict).
    for c in ["paper", "state-0.1", "state-0.3", "state-1", "noise-0.3"] {
        let rows = md
            .lines()
            .filter(|l| l.starts_with(&format!("| {c} |")))
            .count();
        assert_eq!(rows, 3 + 6, "{c}: {md}");
    }
    assert!(md.contains("| no interval at 1 run |"), "{md}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every row of a verdict table says what its numbers say: "a_lower" / "b_lower" only with
/// the Holm-adjusted p below 5% and the difference's sign, "equivalent" only with the 90%
/// interval inside the margin, p_holm never below p; `rows` rows.
fn verdicts_are_what_their_numbers_say(path: &Path, rows: usize) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let mut n = 0;
    for line in lines {
        // Names are quoted only if they hold a comma; the delays' do not.
        let f: Vec<&str> = line.split(',').collect();
        let num = |name: &str| f[col(name)].parse::<f64>().unwrap();
        let (mean, p, holm) = (num("mean_difference"), num("p"), num("p_holm"));
        assert!(holm >= p && holm <= 1.0, "{line}");
        let bound = num("margin") * num("reference_mean").abs();
        match f[col("verdict")] {
            "a_lower" => assert!(holm < 0.05 && mean < 0.0, "{line}"),
            "b_lower" => assert!(holm < 0.05 && mean > 0.0, "{line}"),
            "equivalent" => assert!(
                -bound < num("ci90_low") && num("ci90_high") < bound,
                "{line}"
            ),
            "undecided" => assert!(holm >= 0.05, "{line}"),
            other => panic!("verdict {other}: {line}"),
        }
        n += 1;
    }
    assert_eq!(n, rows, "{text}");
}

#[test]
fn an_ensemble_is_determined_by_its_seed() {
    let run = |tag: &str, seed: &str| {
        let dir = out_dir(tag);
        let md = experiment(
            "delays",
            &dir,
            &[
                "--duration-s",
                "1",
                "--in-process",
                "--ensemble",
                "3",
                "--ensemble-seed",
                seed,
            ],
        );
        let _ = std::fs::remove_dir_all(&dir);
        md
    };
    let (a, b, c) = (run("seed-a", "7"), run("seed-b", "7"), run("seed-c", "8"));
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn baselines_attacks_lmi_resolve_and_certificate_tables() {
    let dir = out_dir("rest");
    let md = experiment("baselines", &dir, &["--duration-s", "1", "--in-process"]);
    // 2 forcings x 3 feed-forwards x 4 feedbacks.
    let pairs = md
        .lines()
        .filter(|l| l.starts_with("| on |") || l.starts_with("| off |"))
        .count();
    assert_eq!(pairs, 24 + 8 + 6, "{md}");
    assert_eq!(row(&md, "on").len(), 8, "{md}");
    // Attacks: two kinds, 14 s (the windows are 8-12 s), an ensemble of 2.
    let md = experiment(
        "attacks",
        &dir,
        &[
            "--in-process",
            "--duration-s",
            "14",
            "--kinds",
            "sensor_bias,spoof",
            "--ensemble",
            "2",
        ],
    );
    let bias = row(&md, "sensor_bias");
    assert!(mean(bias[1]) > 3.0 * mean(bias[2]), "{bias:?}");
    let spoof = row(&md, "spoof");
    // Outsider samples accepted: some without defences (no authentication), none with.
    assert!(
        spoof[7].ends_with("/ 0") && !spoof[7].starts_with("0 "),
        "{spoof:?}"
    );
    clean_alarms_are_the_agents_counts(&md, &dir);
    let md = experiment("lmi", &dir, &[]);
    // v_max 20, e = 1: robots 1-3 feasible at their initial error, robot 4 not (see check-lmi).
    let r = row(&md, "20");
    assert_eq!(r[1], "1");
    assert!(
        r[2..5].iter().all(|v| v.parse::<f64>().is_ok()) && r[5] == "infeasible",
        "{r:?}"
    );
    let md = experiment(
        "resolve",
        &dir,
        &["--duration-s", "2", "--in-process", "--ensemble", "2"],
    );
    // Every step solves 4 x 40 times; the triggered rule fewer.
    assert_eq!(mean(row(&md, "every step")[1]), 160.0);
    assert!(mean(row(&md, "triggered")[1]) < 160.0, "{md}");
    let md = experiment(
        "certificate",
        &dir,
        &["--duration-s", "2", "--in-process", "--ensemble", "2"],
    );
    // The paper's divisor leaves the gain outside the polytope; the certified one inside.
    assert_eq!(mean(row(&md, "k_hat (paper)")[1]), 0.0, "{md}");
    assert!(
        mean(row(&md, "k_hat kept in the certified range")[1]) > 95.0,
        "{md}"
    );
    // The bounded-disturbance certificate: a row per robot and case, none escaping its
    // ellipsoid with the premise held.
    let rpi: Vec<Vec<&str>> = md
        .lines()
        .filter(|l| l.starts_with("| k_hat"))
        .map(|l| l.split('|').map(str::trim).collect::<Vec<_>>())
        .filter(|r| r[2].parse::<usize>().is_ok())
        .collect();
    assert_eq!(rpi.len(), 8, "{md}");
    assert!(rpi.iter().all(|r| r[9] == "0"), "{md}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The attacks experiment's alarms without attack: the per-run rows agree with what the
/// agents counted, each row's total lies between its guards' parts and their sum, and a
/// real sensor's noise raises more alarms than the noiseless one.
fn clean_alarms_are_the_agents_counts(md: &str, dir: &Path) {
    let first = |cell: &str| -> f64 { cell.split(' ').next().unwrap().parse().unwrap() };
    let runs: Vec<Vec<&str>> = md
        .lines()
        .map(|l| {
            l.split('|')
                .map(str::trim)
                .filter(|c| !c.is_empty())
                .collect::<Vec<_>>()
        })
        .filter(|r| r.len() == 6 && r[0].starts_with("clean") && r[1].parse::<usize>().is_ok())
        .collect();
    // With sensor noise every run alarms (the guards' tolerances are set for no noise).
    assert_eq!(
        runs.iter().filter(|r| r[0] == "clean-sensor").count(),
        2,
        "{md}"
    );
    for r in &runs {
        let [any, own, heard]: [u64; 3] = [2, 3, 4].map(|i| r[i].parse().unwrap());
        assert!(any >= own.max(heard) && any <= own + heard, "{r:?}");
        let summary: serde_json::Value = serde_json::from_slice(
            &std::fs::read(dir.join(format!("cases/{}/{}/summary.json", r[0], r[1]))).unwrap(),
        )
        .unwrap();
        let counted = |key: &str| -> u64 {
            summary["agents"]
                .as_array()
                .unwrap()
                .iter()
                .map(|a| {
                    let c = &a["counters"][key];
                    c["implausible"].as_u64().unwrap() + c["inconsistent"].as_u64().unwrap()
                })
                .sum()
        };
        // One measurement per robot-step; a robot-step may hold several sample alarms.
        assert_eq!(own, counted("measurement_alarms"), "{r:?}");
        assert!(heard <= counted("sample_alarms"), "{r:?}");
    }
    let (clean, noisy) = (row(md, "clean"), row(md, "clean-sensor"));
    assert!(first(noisy[2]) > first(clean[2]), "{clean:?} {noisy:?}");
    assert_eq!(noisy[1], "2 of 2", "{noisy:?}");
}

/// The resilience experiment's smoke: 16 robots, 4 s, one insider kind, two members.
const RESILIENCE: [&str; 9] = [
    "--robots",
    "16",
    "--duration-s",
    "4",
    "--in-process",
    "--kinds",
    "insider_offset",
    "--ensemble",
    "2",
];

#[test]
fn resilience_table_and_slim_ensemble_members() {
    let dir = out_dir("resilience");
    let md = experiment("resilience", &dir, &RESILIENCE);
    let rows: Vec<Vec<&str>> = md
        .lines()
        .filter(|l| l.starts_with("| 16 |"))
        .map(|l| {
            l.split('|')
                .map(str::trim)
                .filter(|c| !c.is_empty())
                .collect()
        })
        .collect();
    // F = 1, 2, 3; each on robust:(2F+1) (drawn insiders) and robust:(F+1) (drawn, and at the
    // check's violation); each without attack and with the offset insiders.
    assert_eq!(rows.len(), 3 * 3 * 2, "{md}");
    for f in 1..=3 {
        let shown: Vec<&str> = rows
            .iter()
            .filter(|r| r[1] == f.to_string())
            .map(|r| r[3])
            .collect();
        assert!(
            shown.iter().filter(|s| s.starts_with("yes")).count() == 2,
            "{md}"
        );
        assert!(shown.iter().filter(|s| **s == "no").count() == 4, "{md}");
    }
    // W-MSR cuts every attacked spread.
    for r in rows.iter().filter(|r| r[5] != "none") {
        assert!(mean(r[7]) < mean(r[6]), "{r:?}");
    }
    // The first member of a case keeps its records, the others only scenario and summary.
    let case = dir.join("cases/n16-f1-robust3-drawn-insider_offset-wmsr");
    assert!(case.join("0/trajectory.csv").exists());
    assert!(case.join("1/summary.json").exists() && case.join("1/scenario.toml").exists());
    assert!(!case.join("1/trajectory.csv").exists());
    // Each member on its own graph with its own insiders; the cases of a cell share both.
    // (The generator's seed is the scenario's only `seed =` line: graph.seed.)
    let seed = |case: &str, k: usize| -> String {
        let s = std::fs::read_to_string(dir.join(format!("cases/{case}/{k}/scenario.toml")));
        let s = s.unwrap();
        s.lines()
            .filter(|l| l.starts_with("seed"))
            .collect::<Vec<_>>()
            .join(";")
    };
    let cell = "n16-f3-robust4-violation-insider_offset";
    let wmsr = format!("{cell}-wmsr");
    assert_ne!(seed(&wmsr, 0), seed(&wmsr, 1), "members share a graph");
    assert_eq!(seed(&wmsr, 1), seed(&format!("{cell}-plain"), 1));
    let insiders = |k: usize| {
        let path = format!("scripts/n16-f3-robust4-drawn-insider_offset-{k}.toml");
        std::fs::read_to_string(dir.join(path)).unwrap()
    };
    assert_ne!(insiders(0), insiders(1), "members share their insiders");
    resuming_keeps_what_finished(&dir, &md);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--resume` into the directory of the resilience run above: the members that finished are
/// read back (a slimmed one from its rows), not run again; a member whose run was cut (no
/// summary) or whose summary is a checkpoint runs again; the table is the same bytes.
fn resuming_keeps_what_finished(dir: &Path, md: &str) {
    let member = |case: &str, k: usize| dir.join(format!("cases/n16-f{case}/{k}"));
    let kept = [
        member("1-robust3-drawn-insider_offset-wmsr", 0),
        member("2-robust5-drawn-clean-plain", 1),
    ];
    for m in &kept {
        std::fs::write(m.join("marker"), "kept").unwrap();
    }
    let cut = member("3-robust4-violation-insider_offset-plain", 1);
    std::fs::remove_file(cut.join("summary.json")).unwrap();
    let checkpoint = member("1-robust2-drawn-insider_offset-wmsr", 0);
    let summary = std::fs::read_to_string(checkpoint.join("summary.json")).unwrap();
    assert!(summary.contains("\"finished\": true"), "{summary}");
    let summary = summary.replace("\"finished\": true", "\"finished\": false");
    std::fs::write(checkpoint.join("summary.json"), summary).unwrap();
    std::fs::write(checkpoint.join("marker"), "stale").unwrap();
    let again = experiment(
        "resilience",
        dir,
        &[&RESILIENCE[..], &["--resume"]].concat(),
    );
    assert_eq!(again, md);
    for m in &kept {
        assert!(m.join("marker").exists(), "{} ran again", m.display());
    }
    assert!(kept[1].join("rows.postcard").exists() && !kept[1].join("trajectory.csv").exists());
    assert!(
        cut.join("summary.json").exists(),
        "the cut member did not run again"
    );
    assert!(
        !checkpoint.join("marker").exists(),
        "the checkpoint was kept"
    );
}

/// The network experiment on a short horizon: every link and every modelled delay is a row;
/// the links' delays and losses show in what the bridges measured, and a link slower than a
/// step leaves the receivers holding samples. In-process it is refused (bad input).
#[test]
fn network_table_measures_each_link() {
    let dir = out_dir("network");
    let md = experiment("network", &dir, &["--duration-s", "1"]);
    let cases: Vec<&str> = md
        .lines()
        .filter(|l| l.starts_with("| sample-delay-") || l.starts_with("| link-"))
        .filter(|l| !l.contains(" vs "))
        .collect();
    assert_eq!(cases.len(), 15, "{md}");
    // Columns: case, RMSE d1, d2, tail, lost %, latency median, p99, missing, late.
    let one_host = row(&md, "sample-delay-1");
    assert_eq!(one_host.len(), 9, "{one_host:?}");
    assert_eq!(one_host[4..7], ["-", "-", "-"], "one host: no network");
    let ideal = row(&md, "link-0ms-0pct");
    assert_eq!(mean(ideal[4]), 0.0, "{ideal:?}");
    assert!(mean(ideal[5]) < 50.0, "{ideal:?}");
    let lossy = row(&md, "link-0ms-20pct");
    assert!(mean(lossy[4]) > 0.0, "{lossy:?}");
    let slow = row(&md, "link-100ms-0pct");
    assert!(mean(slow[5]) >= 100.0, "{slow:?}");
    assert!(
        mean(slow[7]) > 0.0,
        "a 100 ms link leaves samples missing: {slow:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(bin("launch"))
        .args(["experiment", "network", "--in-process", "--out"])
        .arg(out_dir("network-ip"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}
