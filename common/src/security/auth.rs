//! Authenticated samples: a keyed MAC (HMAC-SHA256) on every state sample.
//!
//! A run has one secret run key; each graph edge `m -> l` has its own key derived from it,
//! `k_ml = HMAC(run key, "edge" || m || l)`, known only to the two ends (the launcher hands the
//! run key to the agents, not to the attacker). The tag covers sender, receiver, sequence
//! number, step and state, so a forged sample (an outsider without the key) or a sample moved
//! to another edge fails verification; the receiver's sequence check refuses replays.
//! Verification is constant-time (`Mac::verify_slice`).
//!
//! The control plane (header, ticks, hellos, telemetry, reports, attack commands) is signed the
//! same way, with one key per signer derived from the run key, `HMAC(run key, "control" ||
//! signer)`: the coordinator, each robot, the registered attacker. The coordinator and the agents
//! hold the run key; the attacker process only its own derived key (so it can command the
//! injection ports but cannot forge a robot's samples or telemetry, nor a tick).

use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;

use crate::{RobotId, State, Step};

type HmacSha256 = Hmac<Sha256>;

/// Length of a tag.
pub const TAG_LEN: usize = 32;

/// The run's secret.
#[derive(Clone, PartialEq, Eq)]
pub struct RunKey([u8; 32]);

impl std::fmt::Debug for RunKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RunKey(..)")
    }
}

impl RunKey {
    /// From raw bytes.
    pub fn from_bytes(b: [u8; 32]) -> Self {
        Self(b)
    }

    /// The raw bytes (to hand to the agents).
    pub fn bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// A fresh random key from the operating system.
    pub fn random() -> std::io::Result<Self> {
        use std::io::Read;
        let mut b = [0u8; 32];
        std::fs::File::open("/dev/urandom")?.read_exact(&mut b)?;
        Ok(Self(b))
    }

    /// A key fixed by a seed (the in-process runner: no secret to keep from anyone there).
    pub fn from_seed(seed: u64) -> Self {
        let mut mac = HmacSha256::new_from_slice(b"secure-consensus in-process run key")
            .expect("any key length");
        mac.update(&seed.to_le_bytes());
        Self(mac.finalize().into_bytes().into())
    }

    /// The key of edge `from -> to`.
    pub fn edge_key(&self, from: RobotId, to: RobotId) -> EdgeKey {
        let mut mac = HmacSha256::new_from_slice(&self.0).expect("any key length");
        mac.update(b"edge");
        mac.update(&from.0.to_le_bytes());
        mac.update(&to.0.to_le_bytes());
        EdgeKey(mac.finalize().into_bytes().into())
    }
}

impl RunKey {
    /// The control-plane key of a signer.
    pub fn control_key(&self, who: Signer) -> ControlKey {
        let mut mac = HmacSha256::new_from_slice(&self.0).expect("any key length");
        mac.update(b"control");
        match who {
            Signer::Coordinator => mac.update(b"coordinator"),
            Signer::Robot(l) => {
                mac.update(b"robot");
                mac.update(&l.0.to_le_bytes());
            }
            Signer::Attacker => mac.update(b"attacker"),
            Signer::Recorder => mac.update(b"recorder"),
            Signer::Bridges => mac.update(b"bridges"),
        }
        ControlKey(mac.finalize().into_bytes().into())
    }
}

/// The run key of a run over real hosts: derived from the secret the hosts share and the run's
/// fresh nonce, by host 0's launcher and by each host from the job it accepts (the run key
/// itself never crosses the network).
pub fn hosts_run_key(secret: &ControlKey, nonce: &[u8; 32]) -> RunKey {
    RunKey(secret.tag(b"run key", nonce))
}

/// Who signs a control-plane message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signer {
    /// Header and ticks.
    Coordinator,
    /// A robot's hello, telemetry and report.
    Robot(RobotId),
    /// The attacker's hello, acknowledgements and attack commands.
    Attacker,
    /// The message recorder's hello and acknowledgements.
    Recorder,
    /// The hosts' bridges, for their own messages (a host has seen a tick, a robot is gone):
    /// they hold this key, not the run key, so they cannot forge what they relay.
    Bridges,
}

/// One signer's control-plane key.
#[derive(Clone, PartialEq, Eq)]
pub struct ControlKey([u8; 32]);

impl std::fmt::Debug for ControlKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ControlKey(..)")
    }
}

impl ControlKey {
    /// From raw bytes (the attacker's key file).
    pub fn from_bytes(b: [u8; 32]) -> Self {
        Self(b)
    }

    /// The raw bytes (to hand to the attacker).
    pub fn bytes(&self) -> &[u8; 32] {
        &self.0
    }

    fn mac(&self, kind: &[u8], payload: &[u8]) -> HmacSha256 {
        let mut m = HmacSha256::new_from_slice(&self.0).expect("any key length");
        // Length-prefixed kind: no payload of one kind is the payload of another.
        m.update(&(kind.len() as u32).to_le_bytes());
        m.update(kind);
        m.update(payload);
        m
    }

    /// The tag of a message of `kind` (its channel) with these bytes.
    pub fn tag(&self, kind: &[u8], payload: &[u8]) -> [u8; TAG_LEN] {
        self.mac(kind, payload).finalize().into_bytes().into()
    }

    /// True if `tag` is the message's tag (constant-time comparison).
    pub fn verify(&self, kind: &[u8], payload: &[u8], tag: &[u8; TAG_LEN]) -> bool {
        self.mac(kind, payload).verify_slice(tag).is_ok()
    }
}

/// The key of one edge.
#[derive(Clone, PartialEq, Eq)]
pub struct EdgeKey([u8; 32]);

impl std::fmt::Debug for EdgeKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("EdgeKey(..)")
    }
}

fn mac(
    key: &EdgeKey,
    from: RobotId,
    to: RobotId,
    seq: u64,
    step: Step,
    state: &State,
) -> HmacSha256 {
    let mut m = HmacSha256::new_from_slice(&key.0).expect("any key length");
    m.update(&from.0.to_le_bytes());
    m.update(&to.0.to_le_bytes());
    m.update(&seq.to_le_bytes());
    m.update(&step.0.to_le_bytes());
    m.update(&state[0].to_bits().to_le_bytes());
    m.update(&state[1].to_bits().to_le_bytes());
    m
}

/// The tag of a sample.
pub fn tag(
    key: &EdgeKey,
    from: RobotId,
    to: RobotId,
    seq: u64,
    step: Step,
    state: &State,
) -> [u8; TAG_LEN] {
    mac(key, from, to, seq, step, state)
        .finalize()
        .into_bytes()
        .into()
}

/// True if `tag` is the sample's tag (constant-time comparison).
pub fn verify(
    key: &EdgeKey,
    from: RobotId,
    to: RobotId,
    seq: u64,
    step: Step,
    state: &State,
    tag: &[u8; TAG_LEN],
) -> bool {
    mac(key, from, to, seq, step, state)
        .verify_slice(tag)
        .is_ok()
}

/// Control messages of one kind refused by a receiver, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Refusals {
    /// Tag missing or wrong: forged, altered, or signed with another run's key.
    pub forged: u64,
    /// Authentic but old (an attack command whose sequence number did not grow).
    pub replayed: u64,
    /// Not well-formed (a field out of range, a sender that is no participant, a protocol or
    /// scenario that is not the run's).
    pub malformed: u64,
}

impl Refusals {
    /// All refused.
    pub fn total(&self) -> u64 {
        self.forged + self.replayed + self.malformed
    }

    /// Adds `other`'s counts.
    pub fn add(&mut self, other: &Refusals) {
        self.forged += other.forged;
        self.replayed += other.replayed;
        self.malformed += other.malformed;
    }
}

/// Control messages refused, by kind and reason: the coordinator counts hellos,
/// acknowledgements (telemetry) and reports; an agent headers, ticks and attack commands.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ControlRefusals {
    /// The coordinator's header.
    pub header: Refusals,
    /// Participants' hellos.
    pub hello: Refusals,
    /// The coordinator's ticks.
    pub tick: Refusals,
    /// Acknowledgements with their rows.
    pub telemetry: Refusals,
    /// End-of-run reports.
    pub report: Refusals,
    /// Attack commands at the injection ports.
    pub attack: Refusals,
}

impl ControlRefusals {
    /// All refused, of every kind.
    pub fn total(&self) -> u64 {
        self.kinds().iter().map(|(_, r)| r.total()).sum()
    }

    /// Adds `other`'s counts, kind by kind.
    pub fn add(&mut self, other: &ControlRefusals) {
        self.header.add(&other.header);
        self.hello.add(&other.hello);
        self.tick.add(&other.tick);
        self.telemetry.add(&other.telemetry);
        self.report.add(&other.report);
        self.attack.add(&other.attack);
    }

    /// Each kind by its name, in the order of the fields.
    pub fn kinds(&self) -> [(&'static str, Refusals); 6] {
        [
            ("header", self.header),
            ("hello", self.hello),
            ("tick", self.tick),
            ("telemetry", self.telemetry),
            ("report", self.report),
            ("attack", self.attack),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_verify_and_any_change_breaks_them() {
        let run = RunKey::from_seed(1);
        let (m, l) = (RobotId(3), RobotId(2));
        let k = run.edge_key(m, l);
        let s = State::new(0.5, -1.25);
        let t = tag(&k, m, l, 7, Step(40), &s);
        assert!(verify(&k, m, l, 7, Step(40), &s, &t));
        assert!(!verify(&k, m, l, 8, Step(40), &s, &t), "sequence");
        assert!(!verify(&k, m, l, 7, Step(41), &s, &t), "step");
        assert!(
            !verify(&k, m, l, 7, Step(40), &State::new(0.5, -1.0), &t),
            "state"
        );
        assert!(!verify(&k, RobotId(1), l, 7, Step(40), &s, &t), "sender");
        // Another edge's key, or another run's, does not verify.
        assert!(!verify(
            &run.edge_key(m, RobotId(0)),
            m,
            l,
            7,
            Step(40),
            &s,
            &t
        ));
        assert!(!verify(
            &RunKey::from_seed(2).edge_key(m, l),
            m,
            l,
            7,
            Step(40),
            &s,
            &t
        ));
        assert!(!verify(&k, m, l, 7, Step(40), &s, &[0; TAG_LEN]));
        assert_ne!(run.edge_key(m, l), run.edge_key(l, m));
    }

    #[test]
    fn control_keys_are_per_signer_and_per_kind() {
        let run = RunKey::from_seed(1);
        let c = run.control_key(Signer::Coordinator);
        let t = c.tag(b"tick", &[1, 2, 3]);
        assert!(c.verify(b"tick", &[1, 2, 3], &t));
        assert!(!c.verify(b"tick", &[1, 2, 4], &t), "payload");
        assert!(!c.verify(b"header", &[1, 2, 3], &t), "kind");
        assert!(!c.verify(b"tic", &[b'k', 1, 2, 3], &t), "kind boundary");
        for other in [
            Signer::Attacker,
            Signer::Recorder,
            Signer::Bridges,
            Signer::Robot(RobotId(0)),
            Signer::Robot(RobotId(1)),
        ] {
            assert!(
                !run.control_key(other).verify(b"tick", &[1, 2, 3], &t),
                "{other:?}"
            );
        }
        assert_ne!(
            run.control_key(Signer::Robot(RobotId(0))),
            run.control_key(Signer::Robot(RobotId(1)))
        );
        assert!(!RunKey::from_seed(2)
            .control_key(Signer::Coordinator)
            .verify(b"tick", &[1, 2, 3], &t));
        // Control keys are not edge keys.
        assert_ne!(
            run.control_key(Signer::Robot(RobotId(3))).bytes(),
            &run.edge_key(RobotId(3), RobotId(2)).0
        );
    }
}
