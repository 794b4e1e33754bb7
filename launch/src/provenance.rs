//! This run's provenance ([`common::io::provenance`]): the build's commit and dirty flag (from
//! `build.rs`), the version, the command line, the host and the start time.

use std::path::Path;
use std::time::SystemTime;

use common::io::provenance::{Provenance, FILE};

/// The provenance of a run started now by this process.
pub(crate) fn now() -> Provenance {
    Provenance {
        commit: env!("SC_COMMIT").to_string(),
        dirty: env!("SC_DIRTY") == "true",
        version: env!("CARGO_PKG_VERSION").to_string(),
        command_line: std::env::args().collect(),
        hostname: hostname(),
        started_utc: humantime::format_rfc3339_seconds(SystemTime::now()).to_string(),
    }
}

/// Writes [`now`] into run directory `dir`.
pub(crate) fn write(dir: &Path) -> std::io::Result<()> {
    let json = serde_json::to_vec_pretty(&now()).expect("strings and a bool encode");
    common::io::atomic::write_replacing(&dir.join(FILE), &json)
}

/// The machine's host name (`unknown` if the system does not say).
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is writable for its length; gethostname writes at most that much.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    match rc {
        0 if end > 0 => String::from_utf8_lossy(&buf[..end]).into_owned(),
        _ => "unknown".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_provenance_reads_back() {
        let dir = std::env::temp_dir().join(format!("sc_provenance_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        write(&dir).unwrap();
        let p = Provenance::read(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(p.version, env!("CARGO_PKG_VERSION"));
        assert!(
            p.commit == "unknown" || p.commit.len() == 40,
            "{}",
            p.commit
        );
        assert!(!p.command_line.is_empty() && !p.hostname.is_empty());
        // 2026-12-25T09:30:00Z
        assert_eq!(p.started_utc.len(), 20, "{}", p.started_utc);
        assert!(p.started_utc.ends_with('Z'));
    }
}
