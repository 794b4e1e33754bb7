//! Every service of the runtime, opened with the same limits by every process, and the ports' send and drain.

use crate::{
    config_for, ipc_err, AttackCommand, Gone, Header, Hello, Ipc, Monitor, ProtocolError,
    Telemetry, Tick, WireSample, MAX_VIEWS,
};
use common::RobotId;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::node::Node;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::prelude::*;

pub(crate) fn service_name(s: &str) -> Result<ServiceName, ProtocolError> {
    ServiceName::new(s).map_err(|_| ProtocolError::Name(s.to_string()))
}

/// Limits shared by every channel, from the run's size.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Robots in the run.
    pub robots: usize,
    /// Delay in samples (sizes the edge buffers).
    pub delay: usize,
}

impl Limits {
    pub(crate) fn nodes(&self) -> usize {
        // Agents, coordinator, attacker, and slack for a one-shot attacker command.
        self.robots + 8
    }
}

/// A publisher of `T`.
pub type PublisherOf<T> = Publisher<Ipc, T, ()>;
/// A subscriber of `T`.
pub type SubscriberOf<T> = Subscriber<Ipc, T, ()>;
/// A listener port.
pub type ListenerPort = Listener<Ipc>;
/// The coordinator's end of the `report` channel (bytes).
pub type ReportSubscriber = Subscriber<Ipc, [u8], ()>;
/// An agent's end of the `report` channel (bytes).
pub type ReportPublisher = Publisher<Ipc, [u8], ()>;
/// A notifier port.
pub type NotifierPort = Notifier<Ipc>;

/// A publish-subscribe service of `T` (opens publishers and subscribers, counts them).
pub type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;
/// An event channel's ports.
pub(crate) type Event = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

/// The header channel.
pub fn header_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Header>, ProtocolError> {
    node.service_builder(&service_name("header")?)
        .publish_subscribe::<Header>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .max_publishers(1)
        .max_subscribers(l.nodes())
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening header")(e))
}

/// The hello channel. Each participant's publisher keeps its hello as history (1), handed to a
/// subscriber that joins later (the recorder) when the publisher next updates its connections:
/// [`crate::Announced::offer_again`], at the first tick.
pub fn hello_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Hello>, ProtocolError> {
    node.service_builder(&service_name("hello")?)
        .publish_subscribe::<Hello>()
        .history_size(1)
        .subscriber_max_buffer_size(l.nodes() * 2)
        .enable_safe_overflow(true)
        .max_publishers(l.nodes())
        .max_subscribers(3)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening hello")(e))
}

/// The tick channel.
pub fn tick_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Tick>, ProtocolError> {
    node.service_builder(&service_name("tick")?)
        .publish_subscribe::<Tick>()
        .history_size(0)
        // Real-time mode may run ahead of a slow agent: it catches up in order.
        .subscriber_max_buffer_size(256)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(l.nodes())
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening tick")(e))
}

/// The channel of edge `from -> to`.
pub fn edge_channel(
    node: &Node<Ipc>,
    l: &Limits,
    from: RobotId,
    to: RobotId,
) -> Result<PubSub<WireSample>, ProtocolError> {
    node.service_builder(&service_name(&format!(
        "edge.{}.{}",
        from.number(),
        to.number()
    ))?)
    .publish_subscribe::<WireSample>()
    .history_size(0)
    .subscriber_max_buffer_size(l.delay + 8)
    .enable_safe_overflow(true)
    // The robot itself, an attacker forging samples under its identity, and a host's bridge.
    .max_publishers(4)
    // The receiver, an attacker overhearing for replays, the recorder, and a host's bridge.
    .max_subscribers(4)
    .max_nodes(l.nodes())
    .open_or_create()
    .map_err(|e| ipc_err(format!("opening edge {from} -> {to}"))(e))
}

/// The telemetry channel.
pub fn telemetry_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Telemetry>, ProtocolError> {
    node.service_builder(&service_name("telemetry")?)
        .publish_subscribe::<Telemetry>()
        .history_size(0)
        // Each agent may be a few steps ahead in real-time mode.
        .subscriber_max_buffer_size(l.robots * 64)
        .enable_safe_overflow(false)
        .max_publishers(l.nodes())
        .max_subscribers(3)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening telemetry")(e))
}

/// The channel of [`Gone`] notices (host 0 only; kept, so a late subscriber reads them).
pub fn gone_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Gone>, ProtocolError> {
    node.service_builder(&service_name("gone")?)
        .publish_subscribe::<Gone>()
        .history_size(l.robots)
        .subscriber_max_buffer_size(l.robots)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(2)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening gone")(e))
}

/// The monitor channel, on the coordinator's side (it creates it).
pub fn monitor_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<Monitor>, ProtocolError> {
    node.service_builder(&service_name("monitor")?)
        .publish_subscribe::<Monitor>()
        .history_size(0)
        // Two snapshots; a view that falls behind loses the oldest, the coordinator never waits.
        .subscriber_max_buffer_size(l.robots * 2)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(MAX_VIEWS)
        .max_nodes(1 + MAX_VIEWS)
        .open_or_create()
        .map_err(|e| ipc_err("opening monitor")(e))
}

/// True if the run under `prefix` has its monitor channel (its coordinator is up). Asks
/// without a node, so a view that waits for a run leaves nothing in shared memory.
pub fn monitor_exists(prefix: &str) -> Result<bool, ProtocolError> {
    use iceoryx2::service::messaging_pattern::MessagingPattern;
    use iceoryx2::service::Service as _;
    iceoryx2::service::ipc::Service::does_exist(
        &service_name("monitor")?,
        &config_for(prefix)?,
        MessagingPattern::PublishSubscribe,
    )
    .map_err(|e| ipc_err("looking for the monitor channel")(e))
}

/// The monitor channel, on a view's side: opens it as the coordinator made it (a view does not
/// know the run's size), and never creates it. `Ok(None)` while it does not exist.
pub fn open_monitor(node: &Node<Ipc>) -> Result<Option<PubSub<Monitor>>, ProtocolError> {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as E;
    match node
        .service_builder(&service_name("monitor")?)
        .publish_subscribe::<Monitor>()
        .open()
    {
        Ok(f) => Ok(Some(f)),
        Err(E::DoesNotExist) => Ok(None),
        Err(e) => Err(ipc_err("opening monitor")(e)),
    }
}

/// The attack-injection channel of robot `l`.
pub fn attack_channel(
    node: &Node<Ipc>,
    l: &Limits,
    robot: RobotId,
) -> Result<PubSub<AttackCommand>, ProtocolError> {
    node.service_builder(&service_name(&format!("attack.{}", robot.number()))?)
        .publish_subscribe::<AttackCommand>()
        .history_size(0)
        .subscriber_max_buffer_size(l.robots + 16)
        .enable_safe_overflow(true)
        .max_publishers(4)
        .max_subscribers(3)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err(format!("opening attack.{}", robot.number()))(e))
}

/// Connects a port to the other ends that appeared since it last looked. iceoryx2 does so
/// lazily, at a publisher's next send or a subscriber's next receive: a publisher hands its
/// history to late subscribers only then (so late joiners would miss the header), and the
/// first round of a run would open every connection of every robot at once. Participants
/// connect their ports before they announce themselves, the coordinator before its first tick,
/// so that this cost is part of joining.
pub fn update_connections(
    p: &impl iceoryx2::port::update_connections::UpdateConnections,
) -> Result<(), ProtocolError> {
    p.update_connections()
        .map_err(|e| ipc_err("updating connections")(e))
}

/// A publisher's unique id (a bridge skips what its own publishers sent).
pub fn publisher_id<T: std::fmt::Debug + ZeroCopySend + 'static>(
    p: &Publisher<Ipc, T, ()>,
) -> UniquePublisherId {
    p.id()
}

/// An event channel (`hello.ev`, `tick.ev`, `telemetry.ev`).
pub fn event_channel(node: &Node<Ipc>, l: &Limits, name: &str) -> Result<Event, ProtocolError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(l.nodes())
        .max_listeners(l.nodes())
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err(format!("opening {name}"))(e))
}

/// A publisher.
pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    f: &PubSub<T>,
    what: &str,
) -> Result<Publisher<Ipc, T, ()>, ProtocolError> {
    f.publisher_builder()
        .create()
        .map_err(|e| ipc_err(format!("publisher on {what}"))(e))
}

/// How many publishers a channel has now (to wait until a sender is there).
pub fn publisher_count<T: std::fmt::Debug + ZeroCopySend + 'static>(f: &PubSub<T>) -> usize {
    f.dynamic_config().number_of_publishers()
}

/// How many subscribers a channel has now (to wait until a receiver listens).
pub fn subscriber_count<T: std::fmt::Debug + ZeroCopySend + 'static>(f: &PubSub<T>) -> usize {
    f.dynamic_config().number_of_subscribers()
}

/// A subscriber (with the header's history for `history = 1`).
pub fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    f: &PubSub<T>,
    what: &str,
    history: usize,
) -> Result<Subscriber<Ipc, T, ()>, ProtocolError> {
    let b = f.subscriber_builder();
    let b = if history > 0 {
        b.history_request(history)
    } else {
        b
    };
    b.create()
        .map_err(|e| ipc_err(format!("subscriber on {what}"))(e))
}

/// A notifier.
pub fn notifier(f: &Event, what: &str) -> Result<Notifier<Ipc>, ProtocolError> {
    f.notifier_builder()
        .create()
        .map_err(|e| ipc_err(format!("notifier on {what}"))(e))
}

/// A listener.
pub fn listener(f: &Event, what: &str) -> Result<Listener<Ipc>, ProtocolError> {
    f.listener_builder()
        .create()
        .map_err(|e| ipc_err(format!("listener on {what}"))(e))
}

/// Sends one value and wakes the listeners.
pub fn send<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    p: &Publisher<Ipc, T, ()>,
    n: Option<&Notifier<Ipc>>,
    value: T,
) -> Result<(), ProtocolError> {
    p.send_copy(value).map_err(|e| ipc_err("send")(e))?;
    if let Some(n) = n {
        n.notify().map_err(|e| ipc_err("notify")(e))?;
    }
    Ok(())
}

/// Drains every sample waiting on a subscriber.
pub fn drain<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    s: &Subscriber<Ipc, T, ()>,
) -> Result<Vec<T>, ProtocolError> {
    let mut out = Vec::new();
    while let Some(sample) = s.receive().map_err(|e| ipc_err("receive")(e))? {
        out.push(*sample.payload());
    }
    Ok(out)
}

/// Drains every sample waiting on a subscriber, except those sent by `skip` (a bridge's own
/// publishers, so that it never relays back what it relayed in).
pub fn drain_except<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    s: &Subscriber<Ipc, T, ()>,
    skip: &[UniquePublisherId],
) -> Result<Vec<T>, ProtocolError> {
    let mut out = Vec::new();
    while let Some(sample) = s.receive().map_err(|e| ipc_err("receive")(e))? {
        if !skip.contains(&sample.header().publisher_id()) {
            out.push(*sample.payload());
        }
    }
    Ok(out)
}

/// The shortest wait [`wait`] asks the socket for.
const MIN_WAIT: std::time::Duration = std::time::Duration::from_micros(1);

/// Waits up to `timeout` for a wake-up on `l` (events are consumed; the caller then drains).
/// A signal arriving during the wait is a wake-up too: the caller checks its stop flag next.
///
/// A timeout under a microsecond is waited as one microsecond: iceoryx2 0.10 hands the timeout
/// to the socket as a `timeval` of whole microseconds, and a zero `SO_RCVTIMEO` means "no
/// timeout", so a wait of a few hundred nanoseconds (the real-time loop's rest of a period)
/// blocked until the next event, which in a run whose ticks come from the waiter is never.
pub fn wait(l: &Listener<Ipc>, timeout: std::time::Duration) -> Result<(), ProtocolError> {
    let timeout = timeout.max(MIN_WAIT);
    match l.timed_wait(|_| {}, timeout) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(ipc_err("wait")(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wait shorter than a microsecond returns (it blocked until the next event, which here
    /// never comes); the failsafe only turns a hang into a failure.
    #[test]
    fn a_sub_microsecond_wait_returns() {
        let prefix = format!("{}waitns_", crate::unique_prefix());
        let (tx, rx) = std::sync::mpsc::channel();
        let p = prefix.clone();
        std::thread::spawn(move || {
            let node = crate::create_node(&p, "waiter").unwrap();
            let limits = Limits {
                robots: 1,
                delay: 1,
            };
            let ev = event_channel(&node, &limits, "wait.ev").unwrap();
            let l = listener(&ev, "wait.ev").unwrap();
            for ns in [0, 1, 300, 999] {
                wait(&l, std::time::Duration::from_nanos(ns)).unwrap();
            }
            let _ = tx.send(());
        });
        let returned = rx.recv_timeout(std::time::Duration::from_secs(120)).is_ok();
        let _ = crate::remove_leftovers(&prefix);
        assert!(returned, "a wait of under a microsecond did not return");
    }
}
