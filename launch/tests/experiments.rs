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

#[test]
fn delays_and_fls_tables_over_processes_and_in_process() {
    let dir = out_dir("delays");
    // Over processes (the default), 1 s.
    let md = experiment("delays", &dir, &["--duration-s", "1"]);
    for l in 1..=4 {
        for i in 1..=2 {
            let r = row(&md, &format!("a{l}{i}"));
            assert_eq!(r.len(), 7, "{r:?}");
            assert!(r[1..4].iter().all(|v| v.parse::<f64>().is_ok()), "{r:?}");
        }
    }
    // The paper's Table 2 beside ours, verbatim.
    assert_eq!(row(&md, "a11")[4..], ["1.2651", "1.2670", "1.3021"]);
    assert!(dir.join("cases/delays-10/trajectory.csv").exists());
    let md = experiment("fls", &dir, &["--duration-s", "1", "--in-process"]);
    assert_eq!(row(&md, "a42")[4..], ["1.0738", "1.7408", "1.9052"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn baselines_attacks_and_lmi_tables() {
    let dir = out_dir("rest");
    let md = experiment("baselines", &dir, &["--duration-s", "1", "--in-process"]);
    for k in ["proposed", "standard_mpc", "lqr", "sliding_mode"] {
        assert_eq!(row(&md, k).len(), 7, "{md}");
    }
    assert_eq!(md.matches("| combined |").count(), 4, "{md}");
    // Attacks: two kinds, 14 s (the windows are 8-12 s).
    let md = experiment(
        "attacks",
        &dir,
        &[
            "--in-process",
            "--duration-s",
            "14",
            "--kinds",
            "sensor_bias,spoof",
        ],
    );
    let factor = |cell: &str| cell.trim_start_matches('x').parse::<f64>().unwrap();
    let bias = row(&md, "sensor_bias");
    assert!(factor(bias[1]) > 3.0 * factor(bias[2]), "{bias:?}");
    let spoof = row(&md, "spoof");
    // Outsider samples accepted: some without defences (no authentication), none with.
    assert!(
        spoof[6].ends_with("/ 0") && !spoof[6].starts_with("0 "),
        "{spoof:?}"
    );
    let md = experiment("lmi", &dir, &[]);
    // v_max 20, e = 1: robots 1-3 feasible at their initial error, robot 4 not (see check-lmi).
    let r = row(&md, "20");
    assert_eq!(r[1], "1");
    assert!(
        r[2..5].iter().all(|v| v.parse::<f64>().is_ok()) && r[5] == "infeasible",
        "{r:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
