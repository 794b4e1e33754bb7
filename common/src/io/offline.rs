//! The offline policy's nested sets, cached on disk per robot problem, so that a second run of
//! the same scenario (or every agent of a run) loads them instead of solving again.
//!
//! The key is the whole problem as text (vertices, Theorem 5.1's parameters, the design, this
//! crate's version, [`FORMAT`] and a hash of the sources that compute the sets); the file holds the key (a hash collision reads as a miss)
//! and every number as its IEEE-754 bits, so a run that loads the sets is bit-identical to one
//! that computed them. The directory is `$SECURE_CONSENSUS_CACHE`, else
//! `$XDG_CACHE_HOME/secure-consensus`, else `$HOME/.cache/secure-consensus`;
//! `SECURE_CONSENSUS_CACHE=off` turns the cache off. A cache that cannot be read or written is
//! not an error: the sets are computed.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::math::mpc::{ErrorModel, MpcError, TheoremParams};
use crate::math::offline::{OfflineDesign, OfflineSet, OfflineSets, SET_LEN};

/// Changes whenever the file layout or the design's meaning changes.
pub const FORMAT: u32 = 2;

/// The environment variable that names the cache directory (`off`: no cache).
pub const CACHE_ENV: &str = "SECURE_CONSENSUS_CACHE";

#[derive(Serialize, Deserialize)]
struct CacheFile {
    key: String,
    sets: Vec<Vec<u64>>,
    fallback: [u64; 2],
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
    let path = dir.map(|d| {
        d.join(format!(
            "offline-{:016x}.json",
            crate::io::fnv1a(key.as_bytes())
        ))
    });
    // A file that reads but whose sets do not check out (damaged, or written by a defect) is a
    // miss: the sets are computed and the file rewritten.
    if let Some(sets) = path.as_ref().and_then(|f| read(f, &key)) {
        if sets.verify(vertices, p) {
            return Ok(sets);
        }
    }
    let sets = OfflineSets::compute(vertices, p, design)?;
    if let Some(f) = &path {
        // Not cached (a read-only home, a full disk): the next run computes them again.
        let _ = write(f, &key, &sets);
    }
    Ok(sets)
}

fn read(path: &std::path::Path, key: &str) -> Option<OfflineSets> {
    let file: CacheFile = serde_json::from_slice(&std::fs::read(path).ok()?).ok()?;
    if file.key != key {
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

/// Written to a unique temporary name and renamed, so a reader never sees half a file.
fn write(path: &std::path::Path, key: &str, sets: &OfflineSets) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(std::path::Path::new("."));
    std::fs::create_dir_all(dir)?;
    let file = CacheFile {
        key: key.to_string(),
        sets: sets
            .sets
            .iter()
            .map(|s| s.to_array().iter().map(|v| v.to_bits()).collect())
            .collect(),
        fallback: [sets.fallback[0].to_bits(), sets.fallback[1].to_bits()],
    };
    let tmp = dir.join(format!(
        ".offline-{}-{:?}.tmp",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::write(&tmp, serde_json::to_vec(&file)?)?;
    std::fs::rename(&tmp, path)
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

    #[test]
    fn a_cached_design_loads_the_same_bits_and_a_bad_file_is_recomputed() {
        let dir = temp_dir("cache");
        let (v, p, d) = problem(1);
        let fresh = OfflineSets::compute(&v, &p, &d).unwrap();
        let first = load_or_compute_in(Some(&dir), &v, &p, &d).unwrap();
        assert_eq!(first, fresh);
        let files: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
        assert_eq!(files.len(), 1, "one file, no temporary left");
        let path = files[0].path();
        assert!(read(&path, &key(&v, &p, &d)).is_some());
        assert_eq!(load_or_compute_in(Some(&dir), &v, &p, &d).unwrap(), fresh);
        // Another problem (another robot) is another file, not a hit.
        let (v0, p0, d0) = problem(0);
        assert!(read(&path, &key(&v0, &p0, &d0)).is_none());
        // A file whose sets do not check out (here a gain the set does not certify) is a miss.
        let mut file: CacheFile = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        file.sets[0][12] = (f64::from_bits(file.sets[0][12]) * 1.5).to_bits();
        std::fs::write(&path, serde_json::to_vec(&file).unwrap()).unwrap();
        assert!(read(&path, &key(&v, &p, &d)).is_some(), "it still parses");
        assert_eq!(load_or_compute_in(Some(&dir), &v, &p, &d).unwrap(), fresh);
        // A damaged file reads as a miss and is rewritten.
        std::fs::write(&path, b"{not json").unwrap();
        assert_eq!(load_or_compute_in(Some(&dir), &v, &p, &d).unwrap(), fresh);
        assert!(read(&path, &key(&v, &p, &d)).is_some());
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
