//! The live snapshot for views (`launch top`): each robot's last row and running counts, the
//! run's progress and the attacks active, published on `monitor` at most every [`PERIOD`] of
//! wall clock and once more at the end. The run never waits for it: the channel drops what a
//! slow view has not read, and nothing is signed or sent while no view listens.

use anyhow::Result;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use common::security::attack::{AttackScript, Window};
use common::security::auth::{ControlKey, RunKey, Signer};
use common::RobotId;
use wire::{Limits, Monitor, Telemetry};

/// Time between snapshots.
pub const PERIOD: Duration = Duration::from_millis(200);

/// The coordinator's end of the monitor channel, and what it has counted so far.
pub struct LiveView {
    channel: wire::PubSub<Monitor>,
    port: wire::PublisherOf<Monitor>,
    signing: ControlKey,
    /// Each robot's entry, by index.
    robots: Vec<Monitor>,
    /// The script's events: target robot, window, kind bit.
    events: Vec<(RobotId, Window, u32)>,
    t0: Instant,
    last: Option<Instant>,
    snapshot: u64,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("robots", &self.robots.len())
            .field("snapshot", &self.snapshot)
            .finish_non_exhaustive()
    }
}

impl LiveView {
    /// Opens the channel for a run of `limits.robots` robots (`steps` steps, under `script`)
    /// signed under `run_key`'s coordinator key; `t0` is when the coordinator started.
    pub fn open(
        node: &wire::IpcNode,
        limits: &Limits,
        run_key: &RunKey,
        script: Option<&AttackScript>,
        steps: u64,
        realtime: bool,
        t0: Instant,
    ) -> Result<Self> {
        let channel = wire::monitor_channel(node, limits)?;
        let port = wire::publisher(&channel, "monitor")?;
        let kinds = common::io::script::KINDS;
        let events = script
            .map(|sc| {
                sc.events
                    .iter()
                    .map(|e| {
                        let kind = e.kind();
                        let bit = kinds.iter().position(|k| *k == kind).unwrap_or(31);
                        (e.robot, e.window, 1u32 << bit.min(31))
                    })
                    .collect()
            })
            .unwrap_or_default();
        Ok(Self {
            channel,
            port,
            signing: run_key.control_key(Signer::Coordinator),
            robots: (0..limits.robots)
                .map(|l| Monitor::new(RobotId::from_index(l), limits.robots, steps, realtime))
                .collect(),
            events,
            t0,
            last: None,
            snapshot: 0,
        })
    }

    /// Takes a live robot's authentic acknowledgement.
    pub fn observe(&mut self, t: &Telemetry) {
        if let Some(m) = self.robots.get_mut(t.robot as usize) {
            m.observe(t);
        }
    }

    /// Counts a late acknowledgement of participant `id` (robots only).
    pub fn late(&mut self, id: u16) {
        if let Some(m) = self.robots.get_mut(id as usize) {
            m.late_acks = m.late_acks.saturating_add(1);
        }
    }

    /// Publishes a snapshot `steps_done` steps in if the last one is [`PERIOD`] old and a view
    /// listens.
    pub fn publish_if_due<F>(
        &mut self,
        steps_done: u64,
        failed: &BTreeMap<RobotId, F>,
    ) -> Result<()> {
        if self.last.is_some_and(|t| t.elapsed() < PERIOD) {
            return Ok(());
        }
        self.last = Some(Instant::now());
        self.publish(steps_done, failed, false)
    }

    /// Publishes the run's last snapshot.
    pub fn finish<F>(&mut self, steps_done: u64, failed: &BTreeMap<RobotId, F>) -> Result<()> {
        self.publish(steps_done, failed, true)
    }

    fn publish<F>(
        &mut self,
        steps_done: u64,
        failed: &BTreeMap<RobotId, F>,
        ended: bool,
    ) -> Result<()> {
        if wire::subscriber_count(&self.channel) == 0 {
            return Ok(());
        }
        self.snapshot += 1;
        let elapsed_us = u64::try_from(self.t0.elapsed().as_micros()).unwrap_or(u64::MAX);
        let now = steps_done.saturating_sub(1);
        for m in &mut self.robots {
            let me = RobotId(m.robot);
            m.snapshot = self.snapshot;
            m.steps_done = steps_done;
            m.elapsed_us = elapsed_us;
            m.ended = ended as u8;
            m.live = (!failed.contains_key(&me)) as u8;
            m.attacks = self
                .events
                .iter()
                .filter(|(r, w, _)| *r == me && w.contains(now))
                .fold(0, |acc, e| acc | e.2);
            wire::send(&self.port, None, wire::sign(*m, &self.signing))?;
        }
        Ok(())
    }
}
