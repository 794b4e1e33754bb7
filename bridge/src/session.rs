//! The zenoh session of a run: its keys, one publisher per other host, and the bridges' liveliness.

use anyhow::{anyhow, bail, Result};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::io::exit::BadInput;
use zenoh::Wait;

/// What the inbound thread hears: a message from a host, or a bridge coming or going.
pub(crate) enum Inbound {
    Message { from: usize, bytes: Vec<u8> },
    Peer { host: usize, alive: bool },
}

/// The zenoh side: the session, one publisher per other host, and the liveliness of the
/// bridges.
pub(crate) struct Zenoh {
    _session: zenoh::Session,
    pub(crate) publishers: Vec<(usize, zenoh::pubsub::Publisher<'static>)>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
    _peers: zenoh::pubsub::Subscriber<()>,
    pub(crate) hosts: usize,
}

pub(crate) fn zerr(what: &'static str) -> impl FnOnce(zenoh::Error) -> anyhow::Error {
    move |e| anyhow!("{what}: {e}")
}

/// Opens the zenoh session: peer mode, no multicast scouting (only the endpoints given).
pub(crate) fn open_session(listen: &str, connect: &[String]) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("listen/endpoints", json(&[listen.to_string()])),
        ("connect/endpoints", json(connect)),
        ("scouting/multicast/enabled", "false".into()),
    ] {
        c.insert_json5(key, &value)
            .map_err(|e| BadInput(format!("zenoh configuration {key} = {value}: {e}")))?;
    }
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow!("opening zenoh (listening on {listen}): {e}"))
}

impl Zenoh {
    /// Declares on `session`, in this order, the subscriber to this host's streams, the
    /// publishers and the liveliness token: a peer that sees the token can send at once.
    pub(crate) fn declare(
        session: zenoh::Session,
        prefix: &str,
        me: usize,
        hosts: usize,
        tx: mpsc::Sender<Inbound>,
    ) -> Result<Self> {
        let run = zenoh_run_key(prefix);
        let data = tx.clone();
        let subscriber = session
            .declare_subscriber(format!("{run}/*/{me}"))
            .callback(move |sample| {
                let from = source_host(sample.key_expr().as_str());
                let bytes = sample.payload().to_bytes().into_owned();
                if let Some(from) = from {
                    let _ = data.send(Inbound::Message { from, bytes });
                }
            })
            .wait()
            .map_err(zerr("declaring the subscriber"))?;
        let mut publishers = Vec::new();
        for k in (0..hosts).filter(|&k| k != me) {
            let p = session
                .declare_publisher(format!("{run}/{me}/{k}"))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .express(true)
                .wait()
                .map_err(zerr("declaring a publisher"))?;
            publishers.push((k, p));
        }
        let peers = session
            .liveliness()
            .declare_subscriber(format!("{run}/bridge/*"))
            .history(true)
            .callback(move |sample| {
                let alive = sample.kind() == zenoh::sample::SampleKind::Put;
                if let Some(host) = last_number(sample.key_expr().as_str()) {
                    let _ = tx.send(Inbound::Peer { host, alive });
                }
            })
            .wait()
            .map_err(zerr("watching the other bridges"))?;
        let token = session
            .liveliness()
            .declare_token(format!("{run}/bridge/{me}"))
            .wait()
            .map_err(zerr("declaring this bridge"))?;
        Ok(Self {
            _session: session,
            publishers,
            _subscriber: subscriber,
            _token: token,
            _peers: peers,
            hosts,
        })
    }

    /// Waits until every host's bridge is up; what arrives meanwhile goes to `early`.
    /// `Ok(false)` if a signal came first.
    pub(crate) fn await_peers(
        &self,
        rx: &mpsc::Receiver<Inbound>,
        early: &mut Vec<(usize, Vec<u8>)>,
        timeout_s: f64,
        stop: &AtomicBool,
    ) -> Result<bool> {
        let t0 = Instant::now();
        let mut up = vec![false; self.hosts];
        while !up.iter().all(|u| *u) {
            if stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            if t0.elapsed().as_secs_f64() > timeout_s {
                let missing: Vec<String> = (0..self.hosts)
                    .filter(|&k| !up[k])
                    .map(|k| k.to_string())
                    .collect();
                bail!(
                    "the bridges of hosts {} did not join within {timeout_s} s",
                    missing.join(", ")
                );
            }
            match rx.recv_timeout(Duration::from_millis(50)) {
                Ok(Inbound::Peer { host, alive }) if host < self.hosts => up[host] = alive,
                Ok(Inbound::Message { from, bytes }) => early.push((from, bytes)),
                _ => {}
            }
        }
        Ok(true)
    }
}

/// The zenoh key of a run (its iceoryx2 prefix without the trailing `_`).
fn zenoh_run_key(prefix: &str) -> String {
    format!("sc/{}", prefix.trim_end_matches('_'))
}

/// `<from>` of `.../<from>/<to>`.
fn source_host(key: &str) -> Option<usize> {
    let mut parts = key.rsplit('/');
    parts.next()?;
    parts.next()?.parse().ok()
}

/// The number that ends `.../<k>`.
fn last_number(key: &str) -> Option<usize> {
    key.rsplit('/').next()?.parse().ok()
}
