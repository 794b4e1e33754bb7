//! Process-level tests: the real binaries over real iceoryx2 services (the guards, waits and
//! oracle they share are in `support`), by theme:
//!
//! | module | holds |
//! |---|---|
//! | `identity` | over processes equals in-process, bit for bit (lockstep, offline, attacks, recording); real time |
//! | `failures` | killed, stopped and interrupted children; runs side by side |
//! | `attacks` | the injection port, one-shot commands, forgeries, an insider against W-MSR |
//! | `live_view` | `launch top` in a pseudo-terminal |
//! | `hosts` | several hosts: emulated links, a killed bridge, real machines |

#[path = "../support/mod.rs"]
mod support;

mod attacks;
mod failures;
mod hosts;
mod identity;
mod live_view;

/// Column of the flags in trajectory.csv.
const FLAGS: usize = 16;

/// A trajectory.csv without its flags column.
fn without_flags(csv: &str) -> Vec<String> {
    csv.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != FLAGS)
                .map(|(_, c)| c)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// Every attack that acts through the runtime (plant side, sender tampering, outsider forgery,
/// eavesdropped replay, link jamming, a seeded random stream), early so the run is short.
const MIXED_SCRIPT: &str = r#"
[[event]]
kind = "sensor_bias"
robot = 2
from = 10
to = 30
bias = [1.0, 0.0]

[[event]]
kind = "sensor_noise"
robot = 3
from = 12
to = 25
std = [0.05, 0.2]
seed = 4

[[event]]
kind = "actuator_sine"
robot = 1
from = 15
to = 40
amplitude = 40.0
freq_rad_s = 8.0

[[event]]
kind = "insider_offset"
robot = 4
receiver = 1
from = 20
to = 35
offset = [0.5, 0.0]

[[event]]
kind = "spoof"
robot = 4
receiver = 3
from = 10
to = 30
state = [3.0, 0.0]

[[event]]
kind = "replay"
robot = 4
receiver = 2
from = 25
to = 45
lag = 15

[[event]]
kind = "link_dos"
robot = 3
receiver = 1
from = 5
to = 50
probability = 0.5
seed = 8
"#;
