//! The samples' vocabulary: what a neighbour sample is as the controller side receives it,
//! who really made it (ground truth, for the counters only), why one is refused, and the
//! refusals counted by reason. The robots, the traces, the evaluation and the wire all speak it.

use serde::de::{Deserializer, Error as _, MapAccess, SeqAccess, Visitor};
use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};
use std::ops::{AddAssign, Index, IndexMut};

use crate::{RobotId, State, Step};

/// Who made a sample: ground truth for the testbed's counters, set by whoever builds the sample
/// and never read by any decision of the controller side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum Origin {
    /// The sender, honest.
    #[default]
    Genuine = 0,
    /// The sender, compromised (a Byzantine insider: correctly tagged, wrong content).
    Insider = 1,
    /// Someone else under the sender's identity (forged or replayed).
    Outsider = 2,
}

impl Origin {
    /// From its wire value (unknown values read as outsider).
    pub fn from_u8(v: u8) -> Self {
        match v {
            0 => Origin::Genuine,
            1 => Origin::Insider,
            _ => Origin::Outsider,
        }
    }
}

/// A state sample from a neighbour, as the controller side receives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeighbourSample {
    /// Sender.
    pub from: RobotId,
    /// Step at which the sender measured it.
    pub step: Step,
    /// The sender's measured state.
    pub state: State,
    /// Sequence number on its edge (starts at 1).
    pub seq: u64,
    /// Authentication tag ([`crate::security::auth`]); zero when authentication is off.
    pub tag: [u8; crate::security::auth::TAG_LEN],
    /// Ground truth for the counters only.
    pub origin: Origin,
}

impl NeighbourSample {
    /// The order in which samples are taken in (nothing in it is ground truth).
    pub(crate) fn order_key(
        &self,
    ) -> (
        u16,
        u64,
        u64,
        [u8; crate::security::auth::TAG_LEN],
        [u64; 2],
    ) {
        (
            self.from.0,
            self.step.0,
            self.seq,
            self.tag,
            [self.state[0].to_bits(), self.state[1].to_bits()],
        )
    }
}

/// Why a neighbour sample was refused. The declaration order is [`Rejection::ALL`]'s: the
/// index of its count in [`RejectionCounts`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// The sender is not an in-neighbour.
    NotANeighbour,
    /// NaN or infinite values.
    NonFinite,
    /// A sample for this step from this sender is already held.
    Duplicate,
    /// Older than every sample still needed.
    Stale,
    /// Its payload names another sender or receiver than the channel it came on.
    Misrouted,
    /// Its authentication tag does not verify (forged or altered).
    BadTag,
    /// Its sequence number is not newer than one already accepted (a replay).
    Replayed,
}

impl Rejection {
    /// How many reasons there are.
    pub const COUNT: usize = 7;

    /// Every reason, in the order of their counts ([`RejectionCounts`]).
    pub const ALL: [Rejection; Rejection::COUNT] = [
        Rejection::NotANeighbour,
        Rejection::NonFinite,
        Rejection::Duplicate,
        Rejection::Stale,
        Rejection::Misrouted,
        Rejection::BadTag,
        Rejection::Replayed,
    ];

    /// Its name in reports (`bad_tag`).
    pub fn name(self) -> &'static str {
        match self {
            Rejection::NotANeighbour => "not_a_neighbour",
            Rejection::NonFinite => "non_finite",
            Rejection::Duplicate => "duplicate",
            Rejection::Stale => "stale",
            Rejection::Misrouted => "misrouted",
            Rejection::BadTag => "bad_tag",
            Rejection::Replayed => "replayed",
        }
    }
}

/// Samples refused, one count per [`Rejection`]. Written by name where people read it
/// (`{"not_a_neighbour": 0, ..., "replayed": 2}` in JSON, in [`Rejection::ALL`]'s order; a name
/// that is not a reason is refused, a reason left out is 0; the array of an older summary
/// still reads) and as the array of the counts on the wire (postcard).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectionCounts([u64; Rejection::COUNT]);

impl RejectionCounts {
    /// Each reason with its count, in [`Rejection::ALL`]'s order.
    pub fn iter(&self) -> impl Iterator<Item = (Rejection, u64)> + '_ {
        Rejection::ALL.into_iter().map(|r| (r, self[r]))
    }

    /// Every refusal, whatever the reason.
    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }
}

impl Index<Rejection> for RejectionCounts {
    type Output = u64;

    fn index(&self, r: Rejection) -> &u64 {
        &self.0[r as usize]
    }
}

impl IndexMut<Rejection> for RejectionCounts {
    fn index_mut(&mut self, r: Rejection) -> &mut u64 {
        &mut self.0[r as usize]
    }
}

impl AddAssign for RejectionCounts {
    fn add_assign(&mut self, other: Self) {
        for r in Rejection::ALL {
            self[r] += other[r];
        }
    }
}

impl From<[u64; Rejection::COUNT]> for RejectionCounts {
    fn from(counts: [u64; Rejection::COUNT]) -> Self {
        Self(counts)
    }
}

impl Serialize for RejectionCounts {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if !s.is_human_readable() {
            return self.0.serialize(s);
        }
        let mut map = s.serialize_map(Some(Rejection::COUNT))?;
        for (r, n) in self.iter() {
            map.serialize_entry(r.name(), &n)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for RejectionCounts {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Counts;
        impl<'de> Visitor<'de> for Counts {
            type Value = RejectionCounts;

            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("counts of refused samples by reason")
            }

            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Self::Value, A::Error> {
                let mut counts = RejectionCounts::default();
                while let Some((name, n)) = m.next_entry::<String, u64>()? {
                    let r = Rejection::ALL
                        .into_iter()
                        .find(|r| r.name() == name)
                        .ok_or_else(|| A::Error::custom(format!("no refusal reason {name:?}")))?;
                    counts[r] = n;
                }
                Ok(counts)
            }

            fn visit_seq<A: SeqAccess<'de>>(self, mut q: A) -> Result<Self::Value, A::Error> {
                let mut counts = RejectionCounts::default();
                for (i, r) in Rejection::ALL.into_iter().enumerate() {
                    counts[r] = q
                        .next_element()?
                        .ok_or_else(|| A::Error::invalid_length(i, &self))?;
                }
                if q.next_element::<u64>()?.is_some() {
                    return Err(A::Error::invalid_length(Rejection::COUNT + 1, &self));
                }
                Ok(counts)
            }
        }
        if d.is_human_readable() {
            d.deserialize_any(Counts)
        } else {
            <[u64; Rejection::COUNT]>::deserialize(d).map(RejectionCounts)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_order_of_the_reasons_is_their_declaration() {
        for (i, r) in Rejection::ALL.into_iter().enumerate() {
            assert_eq!(r as usize, i, "{r:?}");
        }
    }

    #[test]
    fn counts_are_written_by_name_for_people_and_as_the_array_on_the_wire() {
        let mut c = RejectionCounts::default();
        c[Rejection::NonFinite] = 2;
        c[Rejection::Replayed] = 5;
        let named = serde_json::to_string(&c).unwrap();
        assert_eq!(
            named,
            r#"{"not_a_neighbour":0,"non_finite":2,"duplicate":0,"stale":0,"misrouted":0,"bad_tag":0,"replayed":5}"#
        );
        let back: RejectionCounts = serde_json::from_str(&named).unwrap();
        assert_eq!((back, c.total()), (c, 7));
        assert!(serde_json::from_str::<RejectionCounts>(r#"{"forged":1}"#).is_err());
        // An older summary's array reads, of exactly seven counts.
        let old: RejectionCounts = serde_json::from_str("[0,2,0,0,0,0,5]").unwrap();
        assert_eq!(old, c);
        assert!(serde_json::from_str::<RejectionCounts>("[0,2,0,0,0,0]").is_err());
        assert!(serde_json::from_str::<RejectionCounts>("[0,2,0,0,0,0,5,1]").is_err());
        // On the wire: seven varints, no names.
        let wire = postcard::to_allocvec(&c).unwrap();
        assert_eq!(wire, [0, 2, 0, 0, 0, 0, 5]);
        assert_eq!(postcard::from_bytes::<RejectionCounts>(&wire).unwrap(), c);
        let mut sum = c;
        sum += c;
        assert_eq!(sum[Rejection::Replayed], 10);
    }
}
