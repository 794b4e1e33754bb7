//! The participants' side of the clock: how an agent and the attacker follow the coordinator's
//! ticks (one loop for both).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::security::auth::{ControlKey, ControlRefusals};
use common::Step;

use crate::{Announced, ListenerPort, SubscriberOf, Tick, TickCommand};

/// What a participant does when the coordinator asks.
pub trait Participant {
    /// Runs step `u` (steps come in order, each once) and acknowledges it.
    fn step(&mut self, u: Step) -> anyhow::Result<()>;
    /// Sends the end-of-run report (agents; the attacker has none), with the control messages
    /// refused so far (headers and ticks).
    fn report(&mut self, _refused: &ControlRefusals) -> anyhow::Result<()> {
        Ok(())
    }
}

/// How following the ticks ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Followed {
    /// The coordinator said stop.
    Stopped,
    /// A signal arrived.
    Interrupted,
}

/// Where a participant hears the ticks.
#[derive(Debug)]
pub struct TickPorts<'a> {
    /// The run's prefix (for messages).
    pub prefix: &'a str,
    /// The coordinator's process id, from its header (to ask whether it is alive).
    pub coordinator_pid: u32,
    /// The ticks.
    pub ticks: &'a SubscriberOf<Tick>,
    /// Their wake-ups.
    pub wake: &'a ListenerPort,
    /// The coordinator's key, if the participant holds it: ticks that do not verify are
    /// refused and counted in `refused`. Without it, ticks are taken as they come.
    pub coordinator: Option<&'a ControlKey>,
    /// The participant's hello, offered again at the first tick ([`Announced::offer_again`]).
    pub announced: &'a Announced,
}

/// Follows the coordinator's ticks until it says stop or `stop` is raised: every step up to
/// each tick's, in order (real time can run ahead; the participant catches up), and the
/// report when asked. Fails if the coordinator dies (its process, checked after
/// [`crate::LIVENESS_CHECK`] without ticks).
pub fn follow_ticks(
    ports: &TickPorts<'_>,
    refused: &mut ControlRefusals,
    stop: &AtomicBool,
    p: &mut impl Participant,
) -> anyhow::Result<Followed> {
    let mut next = 0u64;
    let mut last_tick = Instant::now();
    loop {
        crate::wait(ports.wake, Duration::from_millis(100))?;
        if stop.load(Ordering::Relaxed) {
            return Ok(Followed::Interrupted);
        }
        // Drain even after a timeout: a wake-up can be lost.
        let mut ticks = crate::drain(ports.ticks)?;
        if let Some(key) = ports.coordinator {
            let before = ticks.len();
            ticks.retain(|t| crate::verify(t, key));
            refused.tick.forged += (before - ticks.len()) as u64;
        }
        if ticks.is_empty() {
            if last_tick.elapsed() > crate::LIVENESS_CHECK {
                last_tick = Instant::now();
                if !crate::process_alive(ports.coordinator_pid) {
                    anyhow::bail!("the coordinator is gone (prefix {})", ports.prefix);
                }
            }
            continue;
        }
        last_tick = Instant::now();
        for t in ticks {
            // A signed tick with a command this version does not know is ignored.
            match TickCommand::try_from(t.command) {
                Ok(TickCommand::Stop) => return Ok(Followed::Stopped),
                Ok(TickCommand::Report) => p.report(refused)?,
                Ok(TickCommand::Step) => {
                    if next == 0 {
                        ports.announced.offer_again()?;
                    }
                    while next <= t.step {
                        p.step(Step(next))?;
                        next += 1;
                    }
                }
                Err(_) => {}
            }
        }
    }
}
