//! Where a run's outputs came from: the build, the command and the machine. The entry point
//! (`launch`) writes it into the run directory before anything runs ([`FILE`]); the recorder
//! copies it into the recording's metadata.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// The file a run directory keeps it in.
pub const FILE: &str = "provenance.json";

/// The build, the command and the machine of one run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// The commit the binaries were built from (`unknown` outside a git checkout).
    pub commit: String,
    /// Whether the tracked files that make a run (all but the docs) differed from that commit
    /// when the binaries were built.
    pub dirty: bool,
    /// The crates' version.
    pub version: String,
    /// The command line, word by word.
    pub command_line: Vec<String>,
    /// The machine's host name.
    pub hostname: String,
    /// When the run started (UTC, RFC 3339, seconds).
    pub started_utc: String,
}

impl Provenance {
    /// The provenance kept in run directory `dir`, if it has one that reads.
    pub fn read(dir: &Path) -> Option<Self> {
        let text = std::fs::read(dir.join(FILE)).ok()?;
        serde_json::from_slice(&text).ok()
    }

    /// Its fields as strings by name (the recording's metadata record).
    pub fn entries(&self) -> Vec<(String, String)> {
        vec![
            ("commit".into(), self.commit.clone()),
            ("dirty".into(), self.dirty.to_string()),
            ("version".into(), self.version.clone()),
            (
                "command_line".into(),
                serde_json::to_string(&self.command_line).expect("strings encode"),
            ),
            ("hostname".into(), self.hostname.clone()),
            ("started_utc".into(), self.started_utc.clone()),
        ]
    }
}
