//! Control-plane tags: which messages are signed, under what key, over which bytes.

use crate::{AttackCommand, Header, Hello, Monitor, Telemetry, Tick, ATTACKER, RECORDER};
use common::security::auth::{ControlKey, RunKey, Signer, TAG_LEN};
use common::RobotId;

/// A control-plane message with a tag over its other fields and its channel's kind.
pub trait Signed: Copy + serde::Serialize {
    /// The channel it travels on (domain separation between message types).
    const KIND: &'static [u8];
    /// Its tag field.
    fn tag_mut(&mut self) -> &mut [u8; TAG_LEN];
}

macro_rules! signed {
    ($t:ty, $kind:literal) => {
        impl Signed for $t {
            const KIND: &'static [u8] = $kind;
            fn tag_mut(&mut self) -> &mut [u8; TAG_LEN] {
                &mut self.tag
            }
        }
    };
}
signed!(Header, b"header");
signed!(Hello, b"hello");
signed!(Tick, b"tick");
signed!(Telemetry, b"telemetry");
signed!(AttackCommand, b"attack");
signed!(Monitor, b"monitor");

/// The bytes a tag covers: the message with a zero tag, postcard-encoded (fixed-size messages,
/// well under 512 bytes; `None` cannot happen for them).
fn covered<T: Signed>(m: &T, buf: &mut [u8; 512]) -> Option<usize> {
    let mut c = *m;
    *c.tag_mut() = [0; TAG_LEN];
    postcard::to_slice(&c, buf).ok().map(|b| b.len())
}

/// `m` with its tag set under `key`.
pub fn sign<T: Signed>(mut m: T, key: &ControlKey) -> T {
    let mut buf = [0u8; 512];
    if let Some(n) = covered(&m, &mut buf) {
        *m.tag_mut() = key.tag(T::KIND, &buf[..n]);
    }
    m
}

/// True if `m`'s tag verifies under `key`.
pub fn verify<T: Signed>(m: &T, key: &ControlKey) -> bool {
    let mut buf = [0u8; 512];
    let mut c = *m;
    let tag = *c.tag_mut();
    covered(m, &mut buf).is_some_and(|n| key.verify(T::KIND, &buf[..n], &tag))
}

/// The key a participant's hello and telemetry are signed with: robot `l`'s, or the
/// attacker's for [`ATTACKER`]; `None` for an id that is neither.
pub fn participant_key(run: &RunKey, robots: usize, id: u16) -> Option<ControlKey> {
    if id == ATTACKER.0 {
        Some(run.control_key(Signer::Attacker))
    } else if id == RECORDER.0 {
        Some(run.control_key(Signer::Recorder))
    } else {
        ((id as usize) < robots).then(|| run.control_key(Signer::Robot(RobotId(id))))
    }
}
