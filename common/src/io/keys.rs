//! Key files: 32 secret bytes each (a run's key, the attacker's and the bridges' derived keys,
//! the hosts' shared secret, the offline cache's key).
//!
//! A key file is created anew, never reused or written through: `O_CREAT | O_EXCL |
//! O_NOFOLLOW`, mode 0600, so a file or a symbolic link planted under its name is refused
//! ([`KeyFileError::Exists`]) instead of receiving the key. A run's keys live in a directory the
//! launcher creates for them, `keys/` in the run directory (mode 0700, [`KeyDir`]), which also
//! names its owner's process id: removed with its keys when the owner ends, on every exit path
//! that runs code; after a SIGKILL, by the next command that touches the run directory
//! ([`remove_stale`]). A key is read only from a regular file of exactly 32 bytes, checked
//! before anything is read (a device or a directory given as a secret is refused by name).

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Bytes in a key.
pub const KEY_LEN: usize = 32;

/// The directory of a run's keys, inside the run directory.
pub const KEY_DIR: &str = "keys";

/// The file in [`KEY_DIR`] that names the process owning the keys.
const OWNER: &str = "owner";

/// A key file that cannot be used.
#[derive(Debug, Error)]
pub enum KeyFileError {
    /// Not a regular file: refused before reading.
    #[error("{path}: {what}, not a key file (a key is a regular file of {KEY_LEN} bytes)")]
    NotAFile {
        /// The path.
        path: String,
        /// What it is: `a directory`, `a character device`, ...
        what: &'static str,
    },
    /// A regular file of another length.
    #[error("{path}: a key is {KEY_LEN} bytes, this file has {len}")]
    Length {
        /// The path.
        path: String,
        /// Its length.
        len: u64,
    },
    /// A key file to create exists already (a file or a link).
    #[error(
        "{path} exists already: a key file is created anew by its run and never written \
         through (remove it, or use another directory)"
    )]
    Exists {
        /// The path.
        path: String,
    },
    /// A run's key directory held by a live process.
    #[error(
        "{dir}: in use by a live run (launcher pid {pid}); give another --out, or wait for it \
         to end"
    )]
    InUse {
        /// The key directory.
        dir: String,
        /// Its owner.
        pid: u32,
    },
    /// Reading or writing failed.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
}

impl KeyFileError {
    /// True if the user gave something wrong (a path, a file), false if the machine failed
    /// (a full disk, an I/O error).
    pub fn is_bad_input(&self) -> bool {
        match self {
            Self::Io { source, .. } => matches!(
                source.kind(),
                std::io::ErrorKind::NotFound | std::io::ErrorKind::PermissionDenied
            ),
            _ => true,
        }
    }
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> KeyFileError + '_ {
    move |source| KeyFileError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// What a file that is not a regular file is, in words.
fn kind_of(t: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// Reads the key at `path`: a regular file (a link to one is followed) of exactly
/// [`KEY_LEN`] bytes, checked before it is read.
pub fn read(path: &Path) -> Result<[u8; KEY_LEN], KeyFileError> {
    let meta = std::fs::metadata(path).map_err(io_error(path))?;
    if !meta.is_file() {
        return Err(KeyFileError::NotAFile {
            path: path.display().to_string(),
            what: kind_of(meta.file_type()),
        });
    }
    let length = |len: u64| KeyFileError::Length {
        path: path.display().to_string(),
        len,
    };
    if meta.len() != KEY_LEN as u64 {
        return Err(length(meta.len()));
    }
    let mut bytes = Vec::with_capacity(KEY_LEN + 1);
    std::fs::File::open(path)
        .and_then(|f| f.take(KEY_LEN as u64 + 1).read_to_end(&mut bytes))
        .map_err(io_error(path))?;
    bytes
        .try_into()
        .map_err(|b: Vec<u8>| length(b.len() as u64))
}

/// Creates the key file `path` (mode 0600), refusing one that exists, even as a link.
pub fn create(path: &Path, key: &[u8; KEY_LEN]) -> Result<(), KeyFileError> {
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .custom_flags(libc::O_NOFOLLOW)
        .mode(0o600)
        .open(path)
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => KeyFileError::Exists {
                path: path.display().to_string(),
            },
            _ => io_error(path)(e),
        })?;
    let written = f.write_all(key);
    if let Err(e) = written {
        drop(f);
        let _ = std::fs::remove_file(path);
        return Err(io_error(path)(e));
    }
    Ok(())
}

/// A run's key directory, created by this process: removed, with every key in it, when
/// dropped (unless [`KeyDir::keep`] moved a key out first).
#[derive(Debug)]
pub struct KeyDir {
    path: PathBuf,
}

impl KeyDir {
    /// Creates `run_dir/keys` (mode 0700) owned by this process. A key directory left by a
    /// process that died is removed first (and said so by the returned pid); one of a live
    /// process is [`KeyFileError::InUse`].
    pub fn create(run_dir: &Path) -> Result<(Self, Option<u32>), KeyFileError> {
        use std::os::unix::fs::DirBuilderExt;
        let stale = remove_stale(run_dir)?;
        let path = run_dir.join(KEY_DIR);
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&path)
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::AlreadyExists => match owner(&path) {
                    Some(pid) => KeyFileError::InUse {
                        dir: path.display().to_string(),
                        pid,
                    },
                    None => KeyFileError::Exists {
                        path: path.display().to_string(),
                    },
                },
                _ => io_error(&path)(e),
            })?;
        let dir = Self { path };
        let pid = std::process::id().to_string();
        let owner = dir.path.join(OWNER);
        std::fs::write(&owner, pid).map_err(io_error(&owner))?;
        Ok((dir, stale))
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Creates the key `name` in the directory; its path.
    pub fn write(&self, name: &str, key: &[u8; KEY_LEN]) -> Result<PathBuf, KeyFileError> {
        let path = self.path.join(name);
        create(&path, key)?;
        Ok(path)
    }

    /// Moves the key `name` out to `to` before the directory goes (a recorded run keeps its
    /// run key beside the recording). A file or link at `to` is replaced, not written through.
    pub fn keep(&self, name: &str, to: &Path) -> Result<(), KeyFileError> {
        std::fs::rename(self.path.join(name), to).map_err(io_error(to))
    }
}

impl Drop for KeyDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// The pid that owns a key directory, if it names one that is alive.
fn owner(dir: &Path) -> Option<u32> {
    let pid: u32 = std::fs::read_to_string(dir.join(OWNER))
        .ok()?
        .trim()
        .parse()
        .ok()?;
    Path::new(&format!("/proc/{pid}")).exists().then_some(pid)
}

/// Removes `run_dir/keys` if the process that made it (named in its `owner` file) has died: a
/// SIGKILLed launcher cannot remove its keys. Returns that process's pid. A key directory of a
/// live process, of another user, or without an owner (not one this testbed made) is left
/// alone, and [`KeyDir::create`] then refuses it. A reused pid only keeps keys that could
/// have gone.
pub fn remove_stale(run_dir: &Path) -> Result<Option<u32>, KeyFileError> {
    use std::os::unix::fs::MetadataExt;
    let dir = run_dir.join(KEY_DIR);
    let Ok(meta) = std::fs::symlink_metadata(&dir) else {
        return Ok(None);
    };
    if !meta.is_dir() {
        return Err(KeyFileError::NotAFile {
            path: dir.display().to_string(),
            what: "not a directory (a link?)",
        });
    }
    // SAFETY: getuid(2) has no preconditions and cannot fail.
    let me = unsafe { libc::getuid() };
    let named: Option<u32> = std::fs::read_to_string(dir.join(OWNER))
        .ok()
        .and_then(|p| p.trim().parse().ok());
    let Some(pid) = named.filter(|_| meta.uid() == me) else {
        return Ok(None);
    };
    if owner(&dir).is_some() {
        return Ok(None);
    }
    std::fs::remove_dir_all(&dir).map_err(io_error(&dir))?;
    Ok(Some(pid))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn temp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sc-keys-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn keys_are_created_private_and_never_through_a_planted_name() {
        let d = temp_dir("create");
        let key = d.join("run.key");
        create(&key, &[7; 32]).unwrap();
        let mode = std::fs::metadata(&key).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        assert_eq!(read(&key).unwrap(), [7; 32]);
        // An existing file keeps its bytes: refused, not replaced.
        assert!(matches!(
            create(&key, &[8; 32]),
            Err(KeyFileError::Exists { .. })
        ));
        assert_eq!(read(&key).unwrap(), [7; 32]);
        // A planted link (dangling or not) is refused, and its target untouched.
        let target = d.join("target");
        std::fs::write(&target, b"mine").unwrap();
        let link = d.join("linked.key");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let e = create(&link, &[9; 32]).unwrap_err();
        assert!(e.to_string().contains("exists already"), "{e}");
        assert_eq!(std::fs::read(&target).unwrap(), b"mine");
        std::os::unix::fs::symlink(d.join("nowhere"), d.join("dangling.key")).unwrap();
        assert!(create(&d.join("dangling.key"), &[9; 32]).is_err());
        assert!(!d.join("nowhere").exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn only_a_regular_file_of_32_bytes_is_read() {
        let d = temp_dir("read");
        for (path, says) in [
            ("/dev/zero", "a character device"),
            ("/dev/urandom", "a character device"),
            ("/tmp", "a directory"),
        ] {
            let e = read(Path::new(path)).unwrap_err();
            assert!(e.to_string().contains(says), "{path}: {e}");
            assert!(e.is_bad_input());
        }
        let short = d.join("short");
        std::fs::write(&short, [1u8; 31]).unwrap();
        assert!(read(&short).unwrap_err().to_string().contains("has 31"));
        let e = read(&d.join("missing")).unwrap_err();
        assert!(e.is_bad_input() && e.to_string().contains("missing"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_key_directory_goes_with_its_owner_and_a_dead_owners_with_the_next_command() {
        let d = temp_dir("dir");
        let (keys, stale) = KeyDir::create(&d).unwrap();
        assert_eq!(stale, None);
        let mode = std::fs::metadata(keys.path()).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        let run = keys.write("run.key", &[3; 32]).unwrap();
        assert_eq!(read(&run).unwrap(), [3; 32]);
        // This process is alive: a second owner is refused, the stale check leaves it.
        assert!(matches!(
            KeyDir::create(&d),
            Err(KeyFileError::InUse { .. })
        ));
        assert_eq!(remove_stale(&d).unwrap(), None);
        keys.write("attacker.key", &[4; 32]).unwrap();
        keys.keep("run.key", &d.join("run.key")).unwrap();
        drop(keys);
        assert!(!d.join(KEY_DIR).exists());
        assert_eq!(read(&d.join("run.key")).unwrap(), [3; 32]);
        // A dead owner's directory (pid 0 is never a process's) is removed and named.
        std::fs::create_dir(d.join(KEY_DIR)).unwrap();
        std::fs::write(d.join(KEY_DIR).join(OWNER), "0").unwrap();
        std::fs::write(d.join(KEY_DIR).join("run.key"), [5; 32]).unwrap();
        let (again, stale) = KeyDir::create(&d).unwrap();
        assert_eq!(stale, Some(0));
        assert!(!again.path().join("run.key").exists());
        drop(again);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
