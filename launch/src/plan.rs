//! One run to carry out: what `launch run` decided, and what the in-process and the
//! distributed runs read.

use std::path::Path;

use crate::attack_source::AttackText;
use crate::remote;
use common::io::scenario::Scenario;

/// One run to carry out into a directory.
pub(crate) struct Plan<'a> {
    pub s: &'a Scenario,
    pub dir: &'a Path,
    /// The attack script, found and checked.
    pub attack: Option<&'a AttackText>,
    pub realtime: bool,
    /// The run's checked iceoryx2 prefix over processes; none: in this process.
    pub prefix: Option<String>,
    /// Record the messages (over processes).
    pub record: bool,
    /// Print the summary table and where the records are.
    pub verbose: bool,
    /// The emulated link between hosts (runs over several hosts).
    pub netem: Option<String>,
    /// The real machines of a run over several (`--hosts-file`).
    pub remote: Option<&'a remote::Remote>,
}
