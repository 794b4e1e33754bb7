//! The edges of the library: the scenario file (TOML, with file and line in every error), attack
//! scripts, the records a run writes (trajectory CSV, summary JSON), and exit codes.

pub mod exit;
pub mod offline;
pub mod record;
pub mod scenario;
pub mod script;
pub mod source;
pub mod swarm;
pub mod tomlspan;
