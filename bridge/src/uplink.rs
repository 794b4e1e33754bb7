//! The streams to the other hosts, each through its emulated link, and the shaper that releases delayed messages on time.

use anyhow::{anyhow, bail, Result};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::route::{EdgeTraffic, Relayed};
use crate::session::{zerr, Zenoh};
use common::sim::link::{Fate, Link, LinkSpec};
use zenoh::Wait;

/// The streams to the other hosts, each through its emulated link: one lock, so that what the
/// two threads send keeps the order in which they sent it. A message delayed by its link is
/// handed to a shaper thread that puts it at its release time.
pub(crate) struct Uplink {
    inner: Mutex<UplinkState>,
    /// The bridges' key: their own messages are signed and checked with it.
    pub(crate) key: common::security::auth::ControlKey,
}

struct UplinkState {
    epoch: Instant,
    links: Vec<(usize, Link)>,
    pub(crate) publishers: Publishers,
    /// Edge samples sent and lost, per edge (forged copies of the test hook included).
    pub(crate) edges: Vec<EdgeTraffic>,
    shaper: Option<mpsc::Sender<(usize, Instant, Vec<u8>)>>,
}

impl Uplink {
    pub(crate) fn new(
        z: &mut Zenoh,
        me: usize,
        hosts: usize,
        spec: LinkSpec,
        seed: u64,
        key: common::security::auth::ControlKey,
    ) -> Self {
        let links = (0..hosts)
            .filter(|&k| k != me)
            .map(|k| (k, Link::new(spec, seed ^ ((me as u64) << 32) ^ k as u64)))
            .collect();
        let publishers = Arc::new(std::mem::take(&mut z.publishers));
        let shaper = (!spec.is_ideal()).then(|| {
            let (tx, rx) = mpsc::channel();
            let ps = publishers.clone();
            std::thread::spawn(move || shape(rx, ps));
            tx
        });
        Self {
            inner: Mutex::new(UplinkState {
                epoch: Instant::now(),
                links,
                publishers,
                shaper,
                edges: Vec::new(),
            }),
            key,
        }
    }

    /// The edges' traffic as sent (sent and lost per edge).
    pub(crate) fn edges(&self) -> Vec<EdgeTraffic> {
        self.inner
            .lock()
            .map_or_else(|_| Vec::new(), |st| st.edges.clone())
    }

    /// Sends `m` to host `to`; `reliable` messages are never dropped by the link.
    pub(crate) fn send(&self, to: usize, m: &Relayed, reliable: bool) -> Result<()> {
        let bytes = m.encode();
        let mut st = self.inner.lock().map_err(|_| anyhow!("uplink poisoned"))?;
        let now = st.epoch.elapsed();
        let fate = match st.links.iter_mut().find(|(k, _)| *k == to) {
            Some((_, link)) => link.send(now, reliable),
            None => bail!("no link to host {to}"),
        };
        if let Relayed::Edge { from, to: l, .. } = m {
            let (from, l) = (*from as usize + 1, *l as usize + 1);
            let i = match st
                .edges
                .iter()
                .position(|e| (e.from, e.to, e.host) == (from, l, to))
            {
                Some(i) => i,
                None => {
                    st.edges.push(EdgeTraffic {
                        from,
                        to: l,
                        host: to,
                        ..Default::default()
                    });
                    st.edges.len() - 1
                }
            };
            st.edges[i].sent += 1;
            st.edges[i].lost += u64::from(fate == Fate::Lost);
        }
        match (fate, &st.shaper) {
            (Fate::Lost, _) => Ok(()),
            (Fate::After(d), Some(shaper)) => shaper
                .send((to, Instant::now() + d, bytes))
                .map_err(|_| anyhow!("the shaper thread is gone")),
            (Fate::After(_), None) => put(&st.publishers, to, bytes),
        }
    }

    pub(crate) fn lost(&self) -> u64 {
        self.inner
            .lock()
            .map_or(0, |st| st.links.iter().map(|(_, l)| l.lost).sum())
    }
}

/// The zenoh publisher to each other host.
type Publishers = Arc<Vec<(usize, zenoh::pubsub::Publisher<'static>)>>;

fn put(publishers: &Publishers, to: usize, b: Vec<u8>) -> Result<()> {
    let (_, p) = publishers
        .iter()
        .find(|(k, _)| *k == to)
        .ok_or_else(|| anyhow!("no publisher to host {to}"))?;
    p.put(b).wait().map_err(zerr("sending"))
}

/// The shaper thread: puts each message at its release time, in order per destination (the
/// links release in order).
fn shape(rx: mpsc::Receiver<(usize, Instant, Vec<u8>)>, publishers: Publishers) {
    let mut queue: std::collections::VecDeque<(usize, Instant, Vec<u8>)> = Default::default();
    loop {
        let wait = queue
            .iter()
            .map(|(_, at, _)| at.saturating_duration_since(Instant::now()))
            .min()
            .unwrap_or(Duration::from_millis(100));
        match rx.recv_timeout(wait) {
            Ok(m) => queue.push_back(m),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) if queue.is_empty() => return,
            Err(mpsc::RecvTimeoutError::Disconnected) => {}
        }
        let now = Instant::now();
        // Per destination in order: a message waits for the one before it to the same host.
        let mut blocked: Vec<usize> = Vec::new();
        let mut keep = std::collections::VecDeque::new();
        for (to, at, bytes) in queue.drain(..) {
            if at <= now && !blocked.contains(&to) {
                if put(&publishers, to, bytes).is_err() {
                    tracing::warn!("shaper: sending to host {to} failed");
                }
            } else {
                blocked.push(to);
                keep.push_back((to, at, bytes));
            }
        }
        queue = keep;
    }
}
