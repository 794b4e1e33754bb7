//! The hosts file of a run over real machines (`launch run --hosts-file hosts.toml`): which
//! robots run on which machine, where each machine's bridge is reached, and the secret they
//! share. Host 0 is the machine the launcher runs on (with the coordinator); every other host
//! runs `launch host --name NAME` and waits for its part of the run.
//!
//! ```toml
//! secret = "hosts.key"              # 32 bytes every host holds (relative to this file)
//! [[host]]                          # host 0: this machine
//! listen = "tcp/0.0.0.0:7447"
//! robots = [1, 2]
//! [[host]]
//! name = "b"                        # its `launch host --name`
//! connect = "tcp/192.168.1.12:7447" # where its bridge listens
//! robots = [3, 4]
//! ```

use serde::Deserialize;
use std::path::{Path, PathBuf};

use crate::io::source::{self, SourceError};
use crate::io::tomlspan::{line_of, Seg};

/// A hosts file that cannot be used: the file, the line when known, the field and why.
#[derive(Debug, thiserror::Error)]
pub enum HostsFileError {
    /// The file could not be read, or is not TOML of the right shape.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// A field's value is wrong.
    #[error("{origin}{}: {field}: {reason}", .line.map_or(String::new(), |l| format!(":{l}")))]
    Invalid {
        /// The file.
        origin: String,
        /// 1-based line of the field, when known.
        line: Option<usize>,
        /// The field, e.g. `host[1].connect`.
        field: String,
        /// What is wrong.
        reason: String,
    },
}

/// One machine of the run.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostEntry {
    /// Its name (`launch host --name`); hosts other than 0 need one.
    #[serde(default)]
    pub name: Option<String>,
    /// Where its bridge listens (host 0: this machine's bridge, e.g. `tcp/0.0.0.0:7447`).
    #[serde(default)]
    pub listen: Option<String>,
    /// Where this machine reaches its bridge (hosts other than 0).
    #[serde(default)]
    pub connect: Option<String>,
    /// Its robots (1-based).
    pub robots: Vec<usize>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    secret: PathBuf,
    host: Vec<HostEntry>,
}

/// A checked hosts file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostsFile {
    /// The shared secret's file (resolved against the hosts file's directory).
    pub secret: PathBuf,
    /// The hosts, host 0 first.
    pub hosts: Vec<HostEntry>,
}

impl HostsFile {
    /// Reads and checks `path` for a scenario of `robots` robots.
    pub fn load(path: &Path, robots: usize) -> Result<Self, HostsFileError> {
        let src = source::read(path)?;
        let mut f = Self::parse(&src, &path.display().to_string(), robots)?;
        if f.secret.is_relative() {
            f.secret = path.parent().unwrap_or(Path::new(".")).join(&f.secret);
        }
        Ok(f)
    }

    /// Parses and checks `src` (named `origin` in errors).
    pub fn parse(src: &str, origin: &str, robots: usize) -> Result<Self, HostsFileError> {
        let raw: Raw = source::parse_toml(src, origin)?;
        let bad = |k: Option<usize>, key: &str, reason: String| {
            let mut path = vec![Seg::Key("host")];
            let field = match k {
                Some(k) => {
                    path.extend([Seg::Index(k), Seg::Key(key)]);
                    format!("host[{k}].{key}")
                }
                None => "host".to_string(),
            };
            HostsFileError::Invalid {
                origin: origin.to_string(),
                line: line_of(src, &path),
                field,
                reason,
            }
        };
        if raw.host.len() < 2 {
            return Err(bad(
                None,
                "",
                "a run over hosts needs two [[host]]s or more".into(),
            ));
        }
        let mut seen = vec![false; robots];
        for (k, h) in raw.host.iter().enumerate() {
            check_host(k, h, &raw.host[..k], &mut seen)
                .map_err(|(key, why)| bad(Some(k), key, why))?;
        }
        if let Some(r) = seen.iter().position(|s| !s) {
            return Err(bad(None, "", format!("robot {} is on no host", r + 1)));
        }
        Ok(Self {
            secret: raw.secret,
            hosts: raw.host,
        })
    }

    /// The robots of each host, as the scenario's `[hosts] groups`.
    pub fn groups(&self) -> Vec<Vec<usize>> {
        self.hosts.iter().map(|h| h.robots.clone()).collect()
    }
}

/// Checks host `k` (after the hosts `before` it), marking its robots in `seen`; the field
/// and the reason if it is wrong.
fn check_host(
    k: usize,
    h: &HostEntry,
    before: &[HostEntry],
    seen: &mut [bool],
) -> Result<(), (&'static str, String)> {
    if k == 0 && h.listen.is_none() {
        return Err(("listen", "host 0 (this machine) needs `listen`".into()));
    }
    if k > 0 {
        let name = h.name.as_deref().unwrap_or_default();
        if !valid_name(name) {
            return Err((
                "name",
                format!("`{name}`: a host needs a name of letters, digits, - and _"),
            ));
        }
        if before[1..].iter().any(|o| o.name == h.name) {
            return Err(("name", format!("`{name}` names two hosts")));
        }
        if h.connect.is_none() {
            return Err((
                "connect",
                "where is its bridge? (`tcp/ADDRESS:PORT`)".into(),
            ));
        }
        if h.robots.is_empty() {
            return Err(("robots", "a host other than 0 needs robots".into()));
        }
    }
    for (key, ep) in [("listen", &h.listen), ("connect", &h.connect)] {
        if let Some(ep) = ep.as_deref().filter(|e| !valid_endpoint(e)) {
            return Err((key, format!("`{ep}` is not `tcp/ADDRESS:PORT`")));
        }
    }
    let robots = seen.len();
    for &r in &h.robots {
        if !(1..=robots).contains(&r) {
            return Err(("robots", format!("robot {r} is not in 1..={robots}")));
        }
        if std::mem::replace(&mut seen[r - 1], true) {
            return Err(("robots", format!("robot {r} is on two hosts")));
        }
    }
    Ok(())
}

/// A host's name: what `launch host --name` accepts (it goes into a zenoh key).
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// `tcp/ADDRESS:PORT` with a port number.
fn valid_endpoint(e: &str) -> bool {
    e.strip_prefix("tcp/")
        .and_then(|a| a.rsplit_once(':'))
        .is_some_and(|(addr, port)| !addr.is_empty() && port.parse::<u16>().is_ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"secret = "hosts.key"
[[host]]
listen = "tcp/0.0.0.0:7447"
robots = [1, 2]
[[host]]
name = "b"
connect = "tcp/10.0.0.2:7447"
robots = [3, 4]
"#;

    #[test]
    fn a_good_file_gives_the_groups() {
        let f = HostsFile::parse(GOOD, "h.toml", 4).unwrap();
        assert_eq!(f.groups(), vec![vec![1, 2], vec![3, 4]]);
        assert_eq!(f.hosts[1].name.as_deref(), Some("b"));
        assert_eq!(f.secret, PathBuf::from("hosts.key"));
    }

    #[test]
    fn errors_name_the_file_line_and_field() {
        let cases = [
            (
                GOOD.replace("[3, 4]", "[3]"),
                "h.toml:2: host: robot 4 is on no host",
            ),
            (
                GOOD.replace("[3, 4]", "[2, 3, 4]"),
                "h.toml:8: host[1].robots: robot 2 is on two hosts",
            ),
            (
                GOOD.replace("[3, 4]", "[3, 4, 5]"),
                "h.toml:8: host[1].robots: robot 5 is not in 1..=4",
            ),
            (
                GOOD.replace("name = \"b\"", "name = \"b c\""),
                "h.toml:6: host[1].name: `b c`: a host needs a name",
            ),
            (
                GOOD.replace("tcp/10.0.0.2:7447", "10.0.0.2"),
                "h.toml:7: host[1].connect: `10.0.0.2` is not `tcp/ADDRESS:PORT`",
            ),
            (
                GOOD.replace("listen = \"tcp/0.0.0.0:7447\"\n", ""),
                "h.toml:2: host[0].listen: host 0 (this machine) needs `listen`",
            ),
            (
                GOOD.replace("connect = \"tcp/10.0.0.2:7447\"\n", ""),
                "h.toml:5: host[1].connect: where is its bridge?",
            ),
        ];
        for (src, want) in cases {
            let e = HostsFile::parse(&src, "h.toml", 4).unwrap_err().to_string();
            assert!(e.starts_with(want), "{e}\n  wanted {want}");
        }
        let e = HostsFile::parse(
            &GOOD.replace("robots = [1, 2]", "robot = [1, 2]"),
            "h.toml",
            4,
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("h.toml: ") && e.contains("line 4"), "{e}");
    }

    #[test]
    fn names_and_endpoints() {
        assert!(valid_name("robots-b_2"));
        assert!(!valid_name("") && !valid_name("a/b") && !valid_name("a*"));
        assert!(valid_endpoint("tcp/10.0.0.2:7447"));
        assert!(valid_endpoint("tcp/[::1]:7447"));
        for bad in ["tcp/10.0.0.2", "udp/1.2.3.4:5", "tcp/:7447", "tcp/a:99999"] {
            assert!(!valid_endpoint(bad), "{bad}");
        }
    }
}
