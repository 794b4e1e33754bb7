//! Where `--attack SCRIPT` is found: beside the scenario file, then from the working directory,
//! then among the bundled examples by name ([`common::io::script::BUNDLED`]), so that
//! `--attack attacks/combined.toml` and `--attack combined` work from any directory.

use anyhow::Result;
use std::path::{Path, PathBuf};

use common::io::exit::BadInput;
use common::io::script::{bundled, AttackError, BUNDLED};
use common::io::source;

/// An attack script's text and where it came from (what errors name).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct AttackText {
    /// The file read, or `bundled NAME`.
    pub origin: String,
    /// The script.
    pub text: String,
}

/// The script `given` names: a file beside `scenario_file` (if `given` is relative), else
/// `given` itself, else the bundled script of that name (`combined` or `attacks/combined.toml`).
pub(crate) fn find(given: &Path, scenario_file: Option<&Path>) -> Result<AttackText> {
    let mut looked: Vec<PathBuf> = Vec::new();
    let beside = scenario_file
        .and_then(Path::parent)
        .filter(|d| given.is_relative() && !d.as_os_str().is_empty())
        .map(|d| d.join(given));
    for candidate in beside.into_iter().chain([given.to_path_buf()]) {
        if candidate.is_file() {
            let text = source::read(&candidate).map_err(AttackError::from)?;
            return Ok(AttackText {
                origin: candidate.display().to_string(),
                text,
            });
        }
        looked.push(candidate);
    }
    let name = given
        .file_stem()
        .and_then(|s| s.to_str())
        .filter(|_| given.extension().is_none_or(|e| e == "toml"));
    if let Some((name, text)) = name.and_then(|n| bundled(n).map(|t| (n, t))) {
        return Ok(AttackText {
            origin: format!("bundled {name}"),
            text: text.to_string(),
        });
    }
    let looked: Vec<String> = looked.iter().map(|p| p.display().to_string()).collect();
    let names: Vec<&str> = BUNDLED.iter().map(|(n, _)| *n).collect();
    anyhow::bail!(BadInput(format!(
        "--attack {}: no such file (looked at {}) and no bundled script of that name (bundled: {})",
        given.display(),
        looked.join(", "),
        names.join(", ")
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_script_is_found_beside_the_scenario_then_here_then_bundled() {
        let dir = std::env::temp_dir().join(format!("sc-attack-find-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("attacks")).unwrap();
        let scenario = dir.join("my.toml");
        std::fs::write(dir.join("attacks/combined.toml"), "# mine\n").unwrap();
        // Beside the scenario file wins over the bundled one of the same name.
        let mine = find(Path::new("attacks/combined.toml"), Some(&scenario)).unwrap();
        assert_eq!(mine.text, "# mine\n");
        // Without a file of that name anywhere: the bundled one, by path or by name.
        for given in ["attacks/spoof.toml", "spoof"] {
            let b = find(Path::new(given), Some(&scenario)).unwrap();
            assert_eq!(b.origin, "bundled spoof");
            assert_eq!(b.text, bundled("spoof").unwrap());
        }
        let e = find(Path::new("nothing.toml"), Some(&scenario)).unwrap_err();
        assert_eq!(
            common::io::exit::code_of(e.chain()),
            common::io::exit::BAD_INPUT
        );
        assert!(format!("{e}").contains("bundled: actuator_bias"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
