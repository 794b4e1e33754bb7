//! The edges of the library: the scenario file (TOML, with file and line in every error), attack
//! scripts, the records a run writes (trajectory CSV, summary JSON), and exit codes.

pub mod atomic;
pub mod exit;
pub mod fields;
pub mod hosts;
pub mod keys;
pub mod offline_cache;
pub mod provenance;
pub mod record;
pub mod scenario;
pub mod script;
pub mod source;
pub mod suggest;
pub mod swarm;
pub mod tomlspan;

/// FNV-1a, 64 bits: a stable hash of bytes, for names and fingerprints that must not change
/// between builds or machines (the scenario hash of the wire header, the offline cache's file
/// names). `build.rs` has its own copy: a build script cannot call the crate it builds.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}
