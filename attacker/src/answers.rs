//! What the robots did with the attacker's commands, as the coordinator's live snapshots tell
//! it: each robot's injection-port counts ([`wire::CommandCounts`], carried by its telemetry)
//! on the `monitor` channel, which the coordinator publishes while a view subscribes. The
//! attacker holds no coordinator key, so it reads the snapshots unchecked: they tell the
//! attacker about its own commands, nothing the run relies on.

use anyhow::Result;
use std::time::{Duration, Instant};

use common::RobotId;
use wire::{CommandCounts, Monitor};

/// The latest counts of each robot, from the snapshots seen so far.
#[derive(Debug, Default)]
pub struct Answers {
    sub: Option<wire::SubscriberOf<Monitor>>,
    /// Per robot index: the snapshot number and its counts.
    latest: Vec<Option<(u64, CommandCounts)>>,
}

/// How a robot answered one command: from its counts before and after.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// Applied to its plant side or an outgoing edge.
    Applied,
    /// Refused: its tag is under another key than the run's attacker key.
    Forged,
    /// Refused: its sequence number did not grow.
    Replayed,
    /// Refused when due (not applicable there), or over the port's queue.
    NotApplied,
}

impl Answer {
    /// What changed from `before` to `after`, if anything did.
    pub fn between(before: &CommandCounts, after: &CommandCounts) -> Option<Self> {
        if after.forged > before.forged {
            Some(Self::Forged)
        } else if after.replayed > before.replayed {
            Some(Self::Replayed)
        } else if after.not_applied > before.not_applied || after.malformed > before.malformed {
            Some(Self::NotApplied)
        } else if after.applied > before.applied {
            Some(Self::Applied)
        } else {
            None
        }
    }
}

impl Answers {
    /// Takes the snapshots waiting (opening the channel once the coordinator has it).
    pub fn poll(&mut self, node: &wire::IpcNode) -> Result<()> {
        if self.sub.is_none() {
            if let Some(f) = wire::open_monitor(node)? {
                self.sub = Some(wire::subscriber(&f, "monitor", 0)?);
            }
        }
        let Some(sub) = &self.sub else {
            return Ok(());
        };
        for m in wire::drain(sub)? {
            let l = usize::from(m.robot);
            if l >= usize::from(m.robots) {
                continue;
            }
            if self.latest.len() < usize::from(m.robots) {
                self.latest.resize(usize::from(m.robots), None);
            }
            if self.latest[l].is_none_or(|(n, _)| m.snapshot >= n) {
                self.latest[l] = Some((m.snapshot, m.commands));
            }
        }
        Ok(())
    }

    /// Robot `l`'s latest counts, if a snapshot of it came.
    pub fn of(&self, l: RobotId) -> Option<CommandCounts> {
        self.latest
            .get(l.index())
            .copied()
            .flatten()
            .map(|(_, c)| c)
    }

    /// Polls for up to `patience` until a snapshot shows robot `l`'s counts (differing from
    /// `before`, if given); its latest counts then, if any came.
    pub fn wait_for(
        &mut self,
        node: &wire::IpcNode,
        l: RobotId,
        before: Option<CommandCounts>,
        patience: Duration,
    ) -> Result<Option<CommandCounts>> {
        let t0 = Instant::now();
        loop {
            self.poll(node)?;
            match (self.of(l), before) {
                (Some(now), Some(b)) if now != b => return Ok(Some(now)),
                (Some(now), None) => return Ok(Some(now)),
                _ => {}
            }
            if t0.elapsed() > patience {
                return Ok(self.of(l));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Every robot's counts, in words, for the end of a script: `None` if no snapshot came.
    pub fn summary(&self) -> Option<Vec<String>> {
        if self.latest.iter().all(Option::is_none) {
            return None;
        }
        Some(
            self.latest
                .iter()
                .enumerate()
                .filter_map(|(l, c)| c.map(|(_, c)| (l, c)))
                .filter(|(_, c)| c.applied > 0 || c.refused() > 0)
                .map(|(l, c)| {
                    format!(
                        "robot {}: {} command(s) applied, {} refused (forged {}, replayed {}, \
                         not applicable {})",
                        l + 1,
                        c.applied,
                        c.refused(),
                        c.forged,
                        c.replayed,
                        c.not_applied + c.malformed
                    )
                })
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_answer_is_what_changed_and_a_refusal_outranks_an_application() {
        let before = CommandCounts {
            applied: 3,
            ..Default::default()
        };
        let with = |f: fn(&mut CommandCounts)| {
            let mut c = before;
            f(&mut c);
            c
        };
        assert_eq!(Answer::between(&before, &before), None);
        assert_eq!(
            Answer::between(&before, &with(|c| c.applied += 1)),
            Some(Answer::Applied)
        );
        assert_eq!(
            Answer::between(&before, &with(|c| c.forged += 1)),
            Some(Answer::Forged)
        );
        assert_eq!(
            Answer::between(&before, &with(|c| c.replayed += 2)),
            Some(Answer::Replayed)
        );
        assert_eq!(
            Answer::between(&before, &with(|c| c.not_applied += 1)),
            Some(Answer::NotApplied)
        );
    }
}
