//! Reading and parsing a TOML source, with the file named in every error (shared by scenarios
//! and attack scripts).

use serde::de::DeserializeOwned;
use std::path::Path;
use thiserror::Error;

/// A TOML source that could not be read or parsed.
#[derive(Debug, Error)]
pub enum SourceError {
    /// The file could not be read.
    #[error("{path}: {cause}")]
    Io {
        /// File.
        path: String,
        /// Cause (in the message, so not repeated as the error's source).
        cause: std::io::Error,
    },
    /// TOML syntax, unknown field or wrong type (toml's message names line and field).
    #[error("{origin}: {message}")]
    Parse {
        /// File name, or what the source is.
        origin: String,
        /// toml's message.
        message: String,
    },
}

/// The text of the file at `path`.
pub fn read(path: &Path) -> Result<String, SourceError> {
    std::fs::read_to_string(path).map_err(|cause| SourceError::Io {
        path: path.display().to_string(),
        cause,
    })
}

/// `src` parsed as TOML into `T`; `origin` names the source in the error.
pub fn parse_toml<T: DeserializeOwned>(src: &str, origin: &str) -> Result<T, SourceError> {
    toml::from_str(src).map_err(|e| parse_error(origin, &e))
}

/// An already parsed TOML table (a file with overrides applied) into `T`.
pub fn from_table<T: DeserializeOwned>(table: toml::Table, origin: &str) -> Result<T, SourceError> {
    table.try_into().map_err(|e| parse_error(origin, &e))
}

fn parse_error(origin: &str, e: &toml::de::Error) -> SourceError {
    SourceError::Parse {
        origin: origin.to_string(),
        message: e.to_string().trim_end().to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_names_its_path() {
        let e = read(Path::new("/no/such/dir/x.toml")).unwrap_err();
        assert!(matches!(e, SourceError::Io { .. }));
        assert!(e.to_string().starts_with("/no/such/dir/x.toml: "), "{e}");
    }

    #[test]
    fn a_syntax_error_names_the_origin_and_line() {
        let e = parse_toml::<toml::Table>("a = 1\nb = = 2\n", "f.toml").unwrap_err();
        let text = e.to_string();
        assert!(text.starts_with("f.toml: "), "{text}");
        assert!(text.contains("line 2"), "{text}");
        assert!(!text.ends_with('\n'));
    }
}
