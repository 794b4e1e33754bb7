//! The same trajectory on every x86-64 CPU (docs/NUMERICS.md).
//!
//! The paper scenario runs natively, natively with glibc told to hide AVX2 and FMA (its libm
//! would then take other code paths, if the process used it), and under `qemu-x86_64` emulating
//! a Nehalem (no AVX, no FMA) and a Haswell (AVX2 and FMA, no AVX-512): OpenBLAS, glibc and
//! `matrixmultiply` would each choose other kernels there. The trajectories must be the same
//! bytes. With the OpenBLAS build this project had before, all four differed within 2 s.

use std::path::{Path, PathBuf};
use std::process::Command;

mod support;
use support::bin;

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sc-numerics-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Removes the test's run directories, even when an assertion fails.
struct Cleanup(Vec<PathBuf>);

impl Drop for Cleanup {
    fn drop(&mut self) {
        for d in &self.0 {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

/// Runs the paper scenario in-process for 2 s through `wrapper` (e.g. qemu), with `env`.
fn paper_run(dir: &Path, wrapper: &[&str], env: &[(&str, &str)]) -> Vec<u8> {
    let launch = bin("launch");
    let mut cmd = match wrapper.split_first() {
        Some((first, rest)) => {
            let mut c = Command::new(first);
            c.args(rest).arg(&launch);
            c
        }
        None => Command::new(&launch),
    };
    let out = cmd
        .args(["run", "--in-process", "--set", "run.duration_s=2", "--out"])
        .arg(dir)
        .envs(env.iter().copied())
        .output()
        .unwrap_or_else(|e| panic!("running {wrapper:?} launch: {e}"));
    assert!(
        out.status.success(),
        "{wrapper:?} {env:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::read(dir.join("trajectory.csv")).expect("trajectory.csv")
}

/// A name, a wrapper command and environment variables.
type Case = (
    &'static str,
    &'static [&'static str],
    &'static [(&'static str, &'static str)],
);

#[test]
fn the_paper_trajectory_is_the_same_bytes_on_every_cpu() {
    let qemu = Command::new("qemu-x86_64").arg("-version").output();
    assert!(
        qemu.is_ok_and(|o| o.status.success()),
        "qemu-x86_64 is missing: scripts/setup.sh installs it (package qemu-user)"
    );
    let cases: [Case; 4] = [
        ("native", &[], &[]),
        (
            "no-fma",
            &[],
            &[
                ("GLIBC_TUNABLES", "glibc.cpu.hwcaps=-AVX2,-FMA,-FMA4"),
                ("OPENBLAS_CORETYPE", "Prescott"),
            ],
        ),
        ("nehalem", &["qemu-x86_64", "-cpu", "Nehalem"], &[]),
        ("haswell", &["qemu-x86_64", "-cpu", "Haswell"], &[]),
    ];
    let dirs: Vec<PathBuf> = cases.iter().map(|c| out_dir(c.0)).collect();
    let _cleanup = Cleanup(dirs.clone());
    let reference = paper_run(&dirs[0], cases[0].1, cases[0].2);
    assert!(reference.len() > 10_000, "a 2 s run has 160 rows");
    for (case, dir) in cases.iter().zip(&dirs).skip(1) {
        let other = paper_run(dir, case.1, case.2);
        let first_diff = reference
            .iter()
            .zip(&other)
            .position(|(a, b)| a != b)
            .or((reference.len() != other.len()).then_some(reference.len().min(other.len())));
        if let Some(at) = first_diff {
            let line = reference[..at].iter().filter(|&&b| b == b'\n').count() + 1;
            panic!(
                "{}: trajectory.csv differs from native at line {line}",
                case.0
            );
        }
    }
}

#[test]
fn the_binaries_import_no_cpu_dependent_numerics() {
    for name in ["launch", "agent", "coordinator", "attacker"] {
        let out = Command::new("nm")
            .args(["-D", "--undefined-only"])
            .arg(bin(name))
            .output()
            .expect("running nm (binutils)");
        assert!(out.status.success(), "nm {name}");
        let text = String::from_utf8_lossy(&out.stdout);
        for sym in text
            .lines()
            .filter_map(|l| l.split_whitespace().last())
            .map(|s| s.split('@').next().unwrap_or(s))
        {
            assert!(
                !common::math::numerics::DEFINED.contains(&sym),
                "{name} takes `{sym}` from a shared library (glibc's libm chooses it by CPU)"
            );
            assert!(
                !sym.contains("blas") && !sym.starts_with("lapack"),
                "{name} imports `{sym}`"
            );
            // Fortran BLAS/LAPACK names: lower case with a trailing underscore (dgemm_, dsyevr_).
            assert!(
                !(sym.ends_with('_') && sym.starts_with('d') && !sym.starts_with("__")),
                "{name} takes `{sym}` from a shared BLAS/LAPACK"
            );
        }
    }
}
