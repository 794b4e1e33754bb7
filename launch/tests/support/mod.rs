//! Helpers shared by the process-level tests.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Once;

/// The path of a workspace binary, built once per test process (the binaries of other packages
/// are not built for a test target).
pub fn bin(name: &str) -> PathBuf {
    static BUILD: Once = Once::new();
    BUILD.call_once(|| {
        let status = Command::new(env!("CARGO"))
            .args([
                "build",
                "-p",
                "agent",
                "-p",
                "coordinator",
                "-p",
                "launch",
                "-p",
                "attacker",
                "-p",
                "recorder",
                "-p",
                "bridge",
            ])
            .status()
            .expect("running cargo build");
        assert!(status.success(), "building the binaries failed");
    });
    let exe = std::env::current_exe().expect("test executable");
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .join(name)
}
