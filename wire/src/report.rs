//! The agents' end-of-run reports: a postcard codec over a byte channel, signed and checked.

use crate::{
    ipc_err, is_robot, participant_key, service_name, Ipc, Limits, ProtocolError, PubSub,
    ReportPublisher, ReportSubscriber,
};
use common::security::auth::Refusals;
use common::security::auth::{ControlKey, RunKey, TAG_LEN};
use common::RobotId;
use iceoryx2::node::Node;

pub use common::trace::AgentReport;

/// Largest encoded [`AgentReport`] accepted.
pub const MAX_REPORT_BYTES: usize = 4096;

/// The end-of-run report channel (bytes).
pub fn report_channel(node: &Node<Ipc>, l: &Limits) -> Result<PubSub<[u8]>, ProtocolError> {
    node.service_builder(&service_name("report")?)
        .publish_subscribe::<[u8]>()
        .history_size(0)
        .subscriber_max_buffer_size(l.robots * 2)
        .max_publishers(l.nodes())
        .max_subscribers(3)
        .max_nodes(l.nodes())
        .open_or_create()
        .map_err(|e| ipc_err("opening report")(e))
}

/// A report's postcard encoding (positional: field order is the protocol).
pub fn encode_report(report: &AgentReport) -> Vec<u8> {
    postcard::to_stdvec(report).expect("a report always encodes")
}

/// Sends a report as postcard bytes followed by their tag under the robot's `key`.
pub fn send_report(
    p: &ReportPublisher,
    report: &AgentReport,
    key: &ControlKey,
) -> Result<(), ProtocolError> {
    let mut bytes = encode_report(report);
    let tag = key.tag(b"report", &bytes);
    bytes.extend_from_slice(&tag);
    send_bytes(p, &bytes)
}

/// Sends `bytes` on a channel of bytes (a report, as it was: a bridge relays them).
pub fn send_bytes(p: &ReportPublisher, bytes: &[u8]) -> Result<(), ProtocolError> {
    let sample = p
        .loan_slice_uninit(bytes.len())
        .map_err(|e| ipc_err("loan report")(e))?;
    let sample = sample.write_from_slice(bytes);
    sample
        .send()
        .map(|_| ())
        .map_err(|e| ipc_err("send report")(e))
}

/// Receives every waiting message of a channel of bytes, unchecked (a bridge relays them; the
/// receiver checks).
pub fn drain_bytes(s: &ReportSubscriber) -> Result<Vec<Vec<u8>>, ProtocolError> {
    let mut out = Vec::new();
    while let Some(sample) = s.receive().map_err(|e| ipc_err("receive report")(e))? {
        out.push(sample.payload().to_vec());
    }
    Ok(out)
}

/// The publisher of a report (its largest size: [`MAX_REPORT_BYTES`] and the tag).
pub fn report_publisher(f: &PubSub<[u8]>) -> Result<ReportPublisher, ProtocolError> {
    f.publisher_builder()
        .initial_max_slice_len(MAX_REPORT_BYTES + TAG_LEN)
        .create()
        .map_err(|e| ipc_err("creating the report publisher")(e))
}

/// The subscriber of the reports: the coordinator's, or a bridge's that relays them as bytes.
pub fn report_subscriber(f: &PubSub<[u8]>) -> Result<ReportSubscriber, ProtocolError> {
    f.subscriber_builder()
        .create()
        .map_err(|e| ipc_err("creating the report subscriber")(e))
}

/// Receives every waiting report: those whose tag verifies under their robot's key (of `run`
/// with `robots` robots); the others are counted in `refused`.
pub fn drain_reports(
    s: &ReportSubscriber,
    run: &RunKey,
    robots: usize,
    refused: &mut Refusals,
) -> Result<Vec<AgentReport>, ProtocolError> {
    let mut ok = Vec::new();
    while let Some(sample) = s.receive().map_err(|e| ipc_err("receive report")(e))? {
        match open_report(sample.payload(), run, robots) {
            Ok(r) => ok.push(r),
            Err(Refused::Forged) => refused.forged += 1,
            Err(Refused::Malformed) => refused.malformed += 1,
        }
    }
    Ok(ok)
}

/// Why a report was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// The tag does not verify.
    Forged,
    /// Not a report: too long or short, not decodable, no such robot.
    Malformed,
}

/// A report's bytes (postcard, then the tag) checked and decoded.
pub fn open_report(bytes: &[u8], run: &RunKey, robots: usize) -> Result<AgentReport, Refused> {
    if bytes.len() > MAX_REPORT_BYTES + TAG_LEN || bytes.len() < TAG_LEN {
        return Err(Refused::Malformed);
    }
    let (body, tag) = bytes.split_at(bytes.len() - TAG_LEN);
    let tag: &[u8; TAG_LEN] = tag.try_into().map_err(|_| Refused::Malformed)?;
    let report: AgentReport = postcard::from_bytes(body).map_err(|_| Refused::Malformed)?;
    let key = participant_key(run, robots, report.robot)
        .filter(|_| is_robot(RobotId(report.robot)))
        .ok_or(Refused::Malformed)?;
    if key.verify(b"report", body, tag) {
        Ok(report)
    } else {
        Err(Refused::Forged)
    }
}
