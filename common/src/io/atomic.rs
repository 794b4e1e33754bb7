//! Files written whole or not at all: a temporary file in the same directory, then a rename,
//! so a reader (or a crash) sees the old content or the new, never half of it.

use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `contents` to `path` atomically (temporary file in the same directory, then rename).
pub fn write_atomic(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    replace(path, contents, true)
}

/// [`write_atomic`] without the `fsync`: for the copies of a run's inputs (its scenario, its
/// prefix), which a crash of the process cannot lose (the kernel holds them) and which a power
/// failure would take with the run anyway. The `fsync` cost 9 ms of a 130 ms run on ext4.
pub fn write_replacing(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    replace(path, contents, false)
}

fn replace(path: &Path, contents: &[u8], durable: bool) -> std::io::Result<()> {
    // A temporary name of this process and call alone: two writers of the same file (two runs
    // given the same --out) never write through one temporary file.
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let k = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{}.{k}.tmp", std::process::id()));
    let tmp: PathBuf = path.with_file_name(name);
    // Created anew (a file or link planted under the temporary name is refused, not written
    // through), and removed if anything fails: a full disk leaves no temporary behind.
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)?;
    let written = f
        .write_all(contents)
        .and_then(|()| if durable { f.sync_all() } else { Ok(()) })
        .and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}
