//! Checks that the reference BLAS and LAPACK archives are installed and records their versions
//! for `summary.json`'s `numerics` ([`common::math::numerics`]).
//!
//! `.cargo/config.toml` links them statically in place of `netlib-src`'s own build: clarabel's
//! PSD cones call LAPACK at every interior-point iteration, and OpenBLAS picked its kernels from
//! the CPU, so the same binary gave different trajectories on different machines
//! (docs/NUMERICS.md). The reference implementation has one code path.

use std::path::Path;
use std::process::Command;

const DIRS: [&str; 2] = [
    "/usr/lib/x86_64-linux-gnu/lapack",
    "/usr/lib/x86_64-linux-gnu/blas",
];

fn main() {
    let lapack = Path::new(DIRS[0]).join("liblapack.a");
    let blas = Path::new(DIRS[1]).join("libblas.a");
    for a in [&lapack, &blas] {
        println!("cargo:rerun-if-changed={}", a.display());
        if !a.exists() {
            panic!(
                "{} is missing: run scripts/setup.sh (it installs libblas-dev and liblapack-dev)",
                a.display()
            );
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
    println!(
        "cargo:rustc-env=NUMERICS_BLAS_PACKAGE=libblas-dev {}",
        package_version("libblas-dev")
    );
    println!(
        "cargo:rustc-env=NUMERICS_LAPACK_PACKAGE=liblapack-dev {}",
        package_version("liblapack-dev")
    );
    println!(
        "cargo:rustc-env=NUMERICS_LIBM_CRATE=libm {}",
        libm_version()
    );
    println!(
        "cargo:rustc-env=OFFLINE_CODE_HASH={:016x}",
        offline_code_hash()
    );
}

/// FNV-1a (as `common::io::fnv1a`, which a build script cannot call) over the sources that
/// compute the offline policy's sets and the lock file (the solver's version): the offline
/// cache's key changes whenever they do, so a cache never hands a run sets that this build
/// would not compute.
fn offline_code_hash() -> u64 {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let files = [
        "src/math/ipm.rs",
        "src/math/lmi.rs",
        "src/math/mpc.rs",
        "src/math/offline.rs",
        "src/math/numerics.rs",
        "../Cargo.lock",
    ];
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for f in files {
        let path = root.join(f);
        println!("cargo:rerun-if-changed={}", path.display());
        for b in std::fs::read(&path).unwrap_or_default() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// The installed Debian package's version, or "unknown".
fn package_version(p: &str) -> String {
    Command::new("dpkg-query")
        .args(["-W", "-f=${Version}", p])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .unwrap_or_else(|| "unknown".into())
}

/// The `libm` crate's version from the workspace's Cargo.lock, or "unknown".
fn libm_version() -> String {
    let lock = Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.lock");
    println!("cargo:rerun-if-changed={}", lock.display());
    let text = std::fs::read_to_string(lock).unwrap_or_default();
    let mut lines = text.lines();
    while let Some(l) = lines.next() {
        if l == "name = \"libm\"" {
            if let Some(v) = lines.next().and_then(|v| v.strip_prefix("version = ")) {
                return v.trim_matches('"').to_string();
            }
        }
    }
    "unknown".into()
}
