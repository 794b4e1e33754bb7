//! Joining a run: waiting for the coordinator's header, announcing oneself.

use crate::{
    drain, event_channel, header_channel, hello_channel, notifier, publisher, send, sign,
    subscriber, verify, Header, Hello, Ipc, Limits, NotifierPort, ProtocolError, PublisherOf, Role,
    PROTOCOL_VERSION,
};
use common::security::auth::ControlRefusals;
use common::security::auth::{ControlKey, TAG_LEN};
use common::RobotId;
use iceoryx2::node::Node;

/// What waiting for the coordinator's header gave a participant.
#[derive(Debug, Clone, PartialEq)]
pub enum Joined {
    /// The header, of this protocol and scenario.
    Header(Header),
    /// Refused: another protocol or scenario (the reason, for the user).
    Refused(String),
    /// A signal came first.
    Interrupted,
}

/// Waits for the coordinator's header (history 1) and checks it against this participant's
/// protocol and scenario hash; an error after `timeout_s`. With `coordinator` (the coordinator's
/// key), headers that do not verify are refused, counted in `refused.header`, and waited past.
#[allow(clippy::too_many_arguments)]
pub fn await_header(
    node: &Node<Ipc>,
    limits: &Limits,
    prefix: &str,
    scenario_hash: u64,
    timeout_s: f64,
    coordinator: Option<&ControlKey>,
    refused: &mut ControlRefusals,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Joined, ProtocolError> {
    let sub = subscriber(&header_channel(node, limits)?, "header", 1)?;
    let t0 = std::time::Instant::now();
    let header = loop {
        let (good, forged): (Vec<Header>, Vec<Header>) = drain(&sub)?.into_iter().partition(|h| {
            h.protocol != PROTOCOL_VERSION || coordinator.is_none_or(|k| verify(h, k))
        });
        refused.header.forged += forged.len() as u64;
        if let Some(h) = good.into_iter().next_back() {
            break h;
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(Joined::Interrupted);
        }
        if t0.elapsed().as_secs_f64() > timeout_s {
            return Err(ProtocolError::NoHeader {
                timeout_s,
                prefix: prefix.to_string(),
            });
        }
        // The header has no event; a 1 ms poll while the coordinator starts costs nothing.
        std::thread::sleep(std::time::Duration::from_millis(1));
    };
    Ok(if header.protocol != PROTOCOL_VERSION {
        Joined::Refused(format!(
            "coordinator speaks protocol {}, this process {PROTOCOL_VERSION}",
            header.protocol
        ))
    } else if header.scenario_hash != scenario_hash {
        Joined::Refused(format!(
            "scenario hash mismatch (coordinator {:016x}, this process {scenario_hash:016x}): the processes were started with different scenarios",
            header.scenario_hash
        ))
    } else {
        Joined::Header(header)
    })
}

/// The ports a participant announced itself with; keep it alive for the run (a publisher's
/// samples can go with it).
pub struct Announced {
    publisher: PublisherOf<Hello>,
    _notifier: NotifierPort,
}

impl Announced {
    /// Hands the hello, as history, to the subscribers that joined since it was sent (the
    /// recorder, whose hello comes before the first tick: this at the first tick reaches it).
    pub fn offer_again(&self) -> Result<(), ProtocolError> {
        crate::update_connections(&self.publisher)
    }
}

impl std::fmt::Debug for Announced {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Announced")
    }
}

/// Announces a participant to the coordinator: its role, robot index, and scenario hash.
pub fn announce(
    node: &Node<Ipc>,
    limits: &Limits,
    role: Role,
    robot: RobotId,
    scenario_hash: u64,
    key: &ControlKey,
) -> Result<Announced, ProtocolError> {
    let publisher = publisher(&hello_channel(node, limits)?, "hello")?;
    let notifier = notifier(&event_channel(node, limits, "hello.ev")?, "hello.ev")?;
    let hello = Hello {
        protocol: PROTOCOL_VERSION,
        role: role as u8,
        robot: robot.0,
        scenario_hash,
        pid: std::process::id(),
        tag: [0; TAG_LEN],
    };
    send(&publisher, Some(&notifier), sign(hello, key))?;
    Ok(Announced {
        publisher,
        _notifier: notifier,
    })
}
