//! Reading and parsing a TOML source, with the file named in every error (shared by scenarios
//! and attack scripts).

use serde::de::DeserializeOwned;
use std::path::Path;
use thiserror::Error;

use crate::limits::MAX_SOURCE_BYTES;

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

/// The text of the file at `path`: at most [`MAX_SOURCE_BYTES`] of UTF-8 (a pipe is read up to
/// one byte more than that, a directory refused), checked before anything is parsed.
pub fn read(path: &Path) -> Result<String, SourceError> {
    use std::io::Read;
    let error = |cause| SourceError::Io {
        path: path.display().to_string(),
        cause,
    };
    let invalid = |what: String| error(std::io::Error::new(std::io::ErrorKind::InvalidData, what));
    let too_large = || {
        invalid(format!(
            "larger than {} MiB, the most a scenario, script or hosts file may be",
            MAX_SOURCE_BYTES >> 20
        ))
    };
    let meta = std::fs::metadata(path).map_err(error)?;
    if meta.is_dir() {
        return Err(invalid("a directory, not a file".into()));
    }
    if meta.len() > MAX_SOURCE_BYTES {
        return Err(too_large());
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_SOURCE_BYTES + 1).read_to_end(&mut bytes))
        .map_err(error)?;
    if bytes.len() as u64 > MAX_SOURCE_BYTES {
        return Err(too_large());
    }
    String::from_utf8(bytes).map_err(|e| {
        invalid(format!(
            "not UTF-8 text (byte {} is not)",
            e.utf8_error().valid_up_to()
        ))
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
        message: crate::io::suggest::amend_serde_message(e.to_string().trim_end()),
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
    fn what_is_not_a_small_text_file_is_refused_before_parsing() {
        let e = read(Path::new("/tmp")).unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        // An endless device is read no further than the limit.
        let e = read(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(e.contains("larger than 4 MiB"), "{e}");
        let dir = std::env::temp_dir().join(format!("sc-source-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let big = dir.join("big.toml");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(MAX_SOURCE_BYTES + 1)
            .unwrap();
        assert!(read(&big).unwrap_err().to_string().contains("larger than"));
        let latin = dir.join("latin.toml");
        std::fs::write(&latin, b"name = \"caf\xe9\"\n").unwrap();
        let e = read(&latin).unwrap_err().to_string();
        assert!(e.contains("not UTF-8") && e.contains("byte 11"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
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
