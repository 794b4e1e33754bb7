//! The offline policy's nested sets, cached on disk per robot problem, so that a second run of
//! the same scenario (or every agent of a run) loads them instead of solving again.
//!
//! The key is the whole problem as text (vertices, Theorem 5.1's parameters, the design, this
//! crate's version, [`FORMAT`] and a hash of the sources that compute the sets); the file holds
//! the key (a hash collision reads as a miss) and every number as its IEEE-754 bits, so a run
//! that loads the sets is bit-identical to one that computed them. The directory is
//! `$SECURE_CONSENSUS_CACHE`, else `$XDG_CACHE_HOME/secure-consensus`, else
//! `$HOME/.cache/secure-consensus`; `SECURE_CONSENSUS_CACHE=off` turns the cache off. A cache
//! that cannot be read or written is not an error: the sets are computed.
//!
//! Nothing read back is trusted: each file carries an HMAC-SHA256 tag under the cache's own
//! key (`cache.key` in the directory, 32 random bytes made on first use, mode 0600,
//! [`crate::io::keys`]), and its sets are checked on their numbers and its fallback gain
//! computed again ([`OfflineSets::verify`]). A file that fails either is a miss: the sets are
//! computed and the file written anew.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::math::offline::{OfflineDesign, OfflineSet, OfflineSets, SET_LEN};
use crate::math::theorem::{ErrorModel, MpcError, TheoremParams};
use crate::security::auth::ControlKey;

/// Changes whenever the file layout or the design's meaning changes.
pub const FORMAT: u32 = 3;

/// The cache's key file, in the cache directory.
pub const KEY_FILE: &str = "cache.key";

/// The environment variable that names the cache directory (`off`: no cache).
pub const CACHE_ENV: &str = "SECURE_CONSENSUS_CACHE";

/// What a cache file holds, and what its tag covers.
#[derive(Serialize, Deserialize)]
struct CacheBody {
    key: String,
    sets: Vec<Vec<u64>>,
    fallback: [u64; 2],
}

/// A cache file: its body and the body's tag (hex) under the cache's key.
#[derive(Serialize, Deserialize)]
struct CacheFile {
    #[serde(flatten)]
    body: CacheBody,
    tag: String,
}

impl CacheBody {
    /// The tag of the body's canonical JSON under `key`, in hex.
    fn tag(&self, key: &ControlKey) -> String {
        let bytes = serde_json::to_vec(self).unwrap_or_default();
        key.tag(b"offline cache", &bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

/// The cache's key in `dir`, made (mode 0600) if there is none yet; `None` if it can be
/// neither read nor made (the cache is then not used).
fn cache_key(dir: &std::path::Path) -> Option<ControlKey> {
    let path = dir.join(KEY_FILE);
    if let Ok(k) = crate::io::keys::read(&path) {
        return Some(ControlKey::from_bytes(k));
    }
    std::fs::create_dir_all(dir).ok()?;
    let fresh = crate::security::auth::RunKey::random().ok()?;
    match crate::io::keys::create(&path, fresh.bytes()) {
        Ok(()) => Some(ControlKey::from_bytes(*fresh.bytes())),
        // Another process made it first: use that one.
        Err(_) => crate::io::keys::read(&path)
            .ok()
            .map(ControlKey::from_bytes),
    }
}

/// The cache directory, or `None` when turned off or no home is known.
pub fn cache_dir() -> Option<PathBuf> {
    let var = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
    match var(CACHE_ENV) {
        Some(v) if v == "off" => None,
        Some(v) => Some(PathBuf::from(v)),
        None => var("XDG_CACHE_HOME")
            .map(PathBuf::from)
            .or_else(|| var("HOME").map(|h| PathBuf::from(h).join(".cache")))
            .map(|d| d.join("secure-consensus")),
    }
}

/// The problem as text: every number in its shortest round-trip form.
fn key(vertices: &[ErrorModel], p: &TheoremParams, design: &OfflineDesign) -> String {
    format!(
        "format {FORMAT} common {} code {} | {vertices:?} | {p:?} | {design:?}",
        env!("CARGO_PKG_VERSION"),
        env!("OFFLINE_CODE_HASH")
    )
}

/// The sets of one robot's problem: from the cache when it holds them, else computed (and
/// stored when the cache is writable).
pub fn load_or_compute(
    vertices: &[ErrorModel],
    p: &TheoremParams,
    design: &OfflineDesign,
) -> Result<OfflineSets, MpcError> {
    load_or_compute_in(cache_dir().as_deref(), vertices, p, design)
}

/// [`load_or_compute`] with the cache in `dir` (`None`: no cache).
pub fn load_or_compute_in(
    dir: Option<&std::path::Path>,
    vertices: &[ErrorModel],
    p: &TheoremParams,
    design: &OfflineDesign,
) -> Result<OfflineSets, MpcError> {
    let key = key(vertices, p, design);
    let cache = dir.and_then(|d| Some((d, cache_key(d)?)));
    let path = cache.as_ref().map(|(d, _)| {
        d.join(format!(
            "offline-{:016x}.json",
            crate::io::fnv1a(key.as_bytes())
        ))
    });
    // A file whose tag or sets do not check out (damaged, tampered with, or written by a
    // defect) is a miss: the sets are computed and the file rewritten.
    if let (Some(f), Some((_, tag_key))) = (&path, &cache) {
        if let Some(sets) = read(f, &key, tag_key) {
            if sets.verify(vertices, p) {
                return Ok(sets);
            }
        }
    }
    let sets = OfflineSets::compute(vertices, p, design)?;
    if let (Some(f), Some((_, tag_key))) = (&path, &cache) {
        // Not cached (a read-only home, a full disk): the next run computes them again.
        let _ = write(f, &key, &sets, tag_key);
    }
    Ok(sets)
}

/// The sets of the file at `path` if it is the problem `key`'s and its tag verifies.
fn read(path: &std::path::Path, key: &str, tag_key: &ControlKey) -> Option<OfflineSets> {
    let bytes = std::fs::read(path).ok()?;
    let CacheFile { body: file, tag } = serde_json::from_slice(&bytes).ok()?;
    if file.key != key || file.tag(tag_key) != tag {
        return None;
    }
    let sets = file
        .sets
        .iter()
        .map(|bits| {
            let v: [u64; SET_LEN] = bits.as_slice().try_into().ok()?;
            Some(OfflineSet::from_array(&v.map(f64::from_bits)))
        })
        .collect::<Option<Vec<_>>>()?;
    let [f0, f1] = file.fallback.map(f64::from_bits);
    Some(OfflineSets {
        sets,
        fallback: nalgebra::RowVector2::new(f0, f1),
    })
}

/// Written with its tag under `tag_key`, to a temporary name and renamed, so a reader never
/// sees half a file (and a failed write leaves no temporary).
fn write(
    path: &std::path::Path,
    key: &str,
    sets: &OfflineSets,
    tag_key: &ControlKey,
) -> std::io::Result<()> {
    let body = CacheBody {
        key: key.to_string(),
        sets: sets
            .sets
            .iter()
            .map(|s| s.to_array().iter().map(|v| v.to_bits()).collect())
            .collect(),
        fallback: [sets.fallback[0].to_bits(), sets.fallback[1].to_bits()],
    };
    let tag = body.tag(tag_key);
    let file = serde_json::to_vec(&CacheFile { body, tag })?;
    crate::io::atomic::write_replacing(path, &file)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::scenario::Scenario;
    use crate::RobotId;

    fn problem(l: u16) -> (Vec<ErrorModel>, TheoremParams, OfflineDesign) {
        let s = Scenario::paper_with(&["mpc.resolve=offline".into()]).unwrap();
        let crate::math::mpc::ResolvePolicy::Offline(design) = s.resolve_policy() else {
            panic!("offline policy expected");
        };
        (s.vertices(RobotId(l)), s.theorem_params(), design)
    }

    fn temp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sc-offline-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    /// The cache file of `dir` (not its key).
    fn the_file(dir: &std::path::Path) -> PathBuf {
        let files: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| !p.ends_with(KEY_FILE))
            .collect();
        assert_eq!(files.len(), 1, "one file, no temporary left: {files:?}");
        files[0].clone()
    }

    /// Rewrites the cache file at `path` through `change`, signed again with `tag_key` if given.
    fn tamper(
        path: &std::path::Path,
        tag_key: Option<&ControlKey>,
        change: impl FnOnce(&mut CacheBody),
    ) {
        let mut file: CacheFile = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
        change(&mut file.body);
        if let Some(k) = tag_key {
            file.tag = file.body.tag(k);
        }
        std::fs::write(path, serde_json::to_vec(&file).unwrap()).unwrap();
    }

    #[test]
    fn a_cached_design_loads_the_same_bits_and_a_bad_file_is_recomputed() {
        use std::os::unix::fs::PermissionsExt;
        let dir = temp_dir("cache");
        let (v, p, d) = problem(1);
        let fresh = OfflineSets::compute(&v, &p, &d).unwrap();
        let first = load_or_compute_in(Some(&dir), &v, &p, &d).unwrap();
        assert_eq!(first, fresh);
        let path = the_file(&dir);
        let mode = std::fs::metadata(dir.join(KEY_FILE))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600, "the cache's key is its owner's");
        let tag_key = cache_key(&dir).unwrap();
        assert!(read(&path, &key(&v, &p, &d), &tag_key).is_some());
        assert_eq!(load_or_compute_in(Some(&dir), &v, &p, &d).unwrap(), fresh);
        // Another problem (another robot) is another file, not a hit.
        let (v0, p0, d0) = problem(0);
        assert!(read(&path, &key(&v0, &p0, &d0), &tag_key).is_none());
        // Altered without the key (no sets at all, or one number): the tag refuses it.
        tamper(&path, None, |b| b.sets.clear());
        assert!(read(&path, &key(&v, &p, &d), &tag_key).is_none());
        assert_eq!(load_or_compute_in(Some(&dir), &v, &p, &d).unwrap(), fresh);
        tamper(&path, None, |b| b.fallback[0] = 2.5f64.to_bits());
        assert!(read(&path, &key(&v, &p, &d), &tag_key).is_none());
        assert_eq!(load_or_compute_in(Some(&dir), &v, &p, &d).unwrap(), fresh);
        // Signed, but whose sets do not check out (a gain the set does not certify), or whose
        // fallback gain is not the MPC's own (finite, so only its value betrays it): a miss.
        tamper(&path, Some(&tag_key), |b| {
            b.sets[0][12] = (f64::from_bits(b.sets[0][12]) * 1.5).to_bits();
        });
        assert!(
            read(&path, &key(&v, &p, &d), &tag_key).is_some(),
            "it reads"
        );
        assert_eq!(load_or_compute_in(Some(&dir), &v, &p, &d).unwrap(), fresh);
        tamper(&path, Some(&tag_key), |b| {
            b.fallback[0] = (-3.0f64).to_bits()
        });
        let loaded = read(&path, &key(&v, &p, &d), &tag_key).unwrap();
        assert!(!loaded.verify(&v, &p), "a fallback gain not the MPC's own");
        assert_eq!(load_or_compute_in(Some(&dir), &v, &p, &d).unwrap(), fresh);
        // A damaged file reads as a miss and is rewritten.
        std::fs::write(&path, b"{not json").unwrap();
        assert_eq!(load_or_compute_in(Some(&dir), &v, &p, &d).unwrap(), fresh);
        assert!(read(&path, &key(&v, &p, &d), &tag_key).is_some());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_unwritable_cache_still_gives_the_sets() {
        let (v, p, d) = problem(2);
        let file = temp_dir("file");
        std::fs::write(&file, b"a file, not a directory").unwrap();
        let sets = load_or_compute_in(Some(&file.join("sub")), &v, &p, &d).unwrap();
        assert_eq!(sets, OfflineSets::compute(&v, &p, &d).unwrap());
        std::fs::remove_file(&file).unwrap();
    }

    #[test]
    fn the_key_names_every_input() {
        let (v, p, d) = problem(0);
        let k = key(&v, &p, &d);
        let moved = OfflineDesign { ratio: 0.75, ..d };
        assert_ne!(k, key(&v, &p, &moved));
        let mut p2 = p;
        p2.v_max = 19.0;
        assert_ne!(k, key(&v, &p2, &d));
        assert_eq!(
            crate::io::fnv1a(b"a"),
            0xaf63_dc4c_8601_ec8c,
            "FNV-1a of 'a'"
        );
    }
}
