//! An emulated network link between two hosts: delay, jitter and loss, as `tc netem` states
//! them (`delay 20ms 5ms loss 2%`), applied to messages by the sending host's bridge.
//!
//! Why in the bridge and not the kernel: the kernels of this project's machines have no
//! `sch_netem` (`tc qdisc add ... netem` says "Specified qdisc kind is unknown"), and a shaper
//! we own works on every machine, without privileges, in the loopback fallback too, and is
//! reproducible from a seed.
//!
//! The model is that of a reliable, ordered stream (TCP, which zenoh runs on here): a message
//! is released `delay + U(-jitter, jitter)` after it was sent, never before the one sent before
//! it (a stream does not reorder), and a lost transmission is sent again after a
//! retransmission timeout ([`MIN_RTO`], Linux TCP's minimum, or two delays plus four jitters
//! if longer), as often as it is lost again. A best-effort message (an edge sample in real
//! time) is instead dropped when lost.

use rand::{RngExt, SeedableRng};
use std::time::Duration;
use thiserror::Error;

/// Linux TCP's minimum retransmission timeout.
pub const MIN_RTO: Duration = Duration::from_millis(200);

/// A malformed link specification.
#[derive(Debug, Error, PartialEq)]
#[error("link `{spec}`: {reason} (expected e.g. `delay 20ms 5ms loss 2%`)")]
pub struct LinkSpecError {
    /// The specification given.
    pub spec: String,
    /// What is wrong.
    pub reason: String,
}

/// What a link does to each message (netem's words: one-way delay, its jitter, loss).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkSpec {
    /// One-way delay.
    pub delay: Duration,
    /// Half-width of the uniform jitter around `delay`.
    pub jitter: Duration,
    /// Probability that one transmission is lost, in `[0, 1)`.
    pub loss: f64,
}

impl LinkSpec {
    /// Parses `delay D [J] [loss P%]` (either part may be missing; units `us`, `ms`, `s`).
    pub fn parse(spec: &str) -> Result<Self, LinkSpecError> {
        let err = |reason: String| LinkSpecError {
            spec: spec.to_string(),
            reason,
        };
        let words: Vec<&str> = spec.split_whitespace().collect();
        let mut out = LinkSpec::default();
        let mut i = 0;
        while i < words.len() {
            match words[i] {
                "delay" => {
                    let d = words
                        .get(i + 1)
                        .ok_or_else(|| err("delay needs a time".into()))?;
                    out.delay = duration(d).map_err(err)?;
                    i += 2;
                    if let Some(j) = words
                        .get(i)
                        .filter(|w| w.starts_with(|c: char| c.is_ascii_digit()))
                    {
                        out.jitter = duration(j).map_err(err)?;
                        i += 1;
                    }
                }
                "loss" => {
                    let p = words
                        .get(i + 1)
                        .ok_or_else(|| err("loss needs a percentage".into()))?;
                    let v: f64 = p
                        .strip_suffix('%')
                        .ok_or_else(|| err(format!("loss `{p}` needs a `%`")))?
                        .parse()
                        .map_err(|_| err(format!("loss `{p}` is not a number")))?;
                    if !(0.0..100.0).contains(&v) {
                        return Err(err(format!("loss {v}% is not in [0, 100)")));
                    }
                    out.loss = v / 100.0;
                    i += 2;
                }
                w => return Err(err(format!("unknown word `{w}`"))),
            }
        }
        if out.jitter > out.delay {
            return Err(err("jitter larger than the delay".into()));
        }
        Ok(out)
    }

    /// True if the link does nothing (messages go at once).
    pub fn is_ideal(&self) -> bool {
        self.delay.is_zero() && self.jitter.is_zero() && self.loss == 0.0
    }

    /// The retransmission timeout of a lost transmission.
    pub fn rto(&self) -> Duration {
        MIN_RTO.max(2 * self.delay + 4 * self.jitter)
    }
}

/// `20ms`, `500us`, `1.5s`, `0` as a duration.
fn duration(s: &str) -> Result<Duration, String> {
    let (num, scale) = if let Some(n) = s.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = s.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = s.strip_suffix('s') {
        (n, 1.0)
    } else if s == "0" {
        (s, 0.0)
    } else {
        return Err(format!("time `{s}` needs a unit (us, ms, s)"));
    };
    let v: f64 = num
        .parse()
        .map_err(|_| format!("time `{s}` is not a number"))?;
    if !(v.is_finite() && (0.0..=60.0).contains(&(v * scale))) {
        return Err(format!("time `{s}` is not in 0..=60 s"));
    }
    Ok(Duration::from_secs_f64(v * scale))
}

/// What the link did to one message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fate {
    /// Delivered this long after it was sent (retransmissions included).
    After(Duration),
    /// Lost (best-effort messages only).
    Lost,
}

/// One direction of an emulated link: the spec, a seeded random source, and when the last
/// message left (so that none overtakes another).
#[derive(Debug)]
pub struct Link {
    spec: LinkSpec,
    rng: rand::rngs::Xoshiro256PlusPlus,
    /// Release time of the last message, as an offset from the link's epoch.
    last: Duration,
    /// Transmissions lost (and sent again, or dropped).
    pub lost: u64,
}

impl Link {
    /// A link with `spec`, its randomness from `seed`.
    pub fn new(spec: LinkSpec, seed: u64) -> Self {
        Self {
            spec,
            rng: rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed),
            last: Duration::ZERO,
            lost: 0,
        }
    }

    /// The spec.
    pub fn spec(&self) -> LinkSpec {
        self.spec
    }

    /// The fate of a message sent at `now` (an offset from the link's epoch, non-decreasing
    /// from call to call); `reliable` ones are sent again until they get through.
    pub fn send(&mut self, now: Duration, reliable: bool) -> Fate {
        let mut extra = Duration::ZERO;
        while self.spec.loss > 0.0 && self.rng.random::<f64>() < self.spec.loss {
            self.lost += 1;
            if !reliable {
                return Fate::Lost;
            }
            extra += self.spec.rto();
        }
        let j = self.spec.jitter.as_secs_f64();
        let wobble = if j > 0.0 {
            self.rng.random_range(-j..=j)
        } else {
            0.0
        };
        let flight = Duration::from_secs_f64((self.spec.delay.as_secs_f64() + wobble).max(0.0));
        let release = (now + flight + extra).max(self.last);
        self.last = release;
        Fate::After(release - now)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn netem_words_parse_and_bad_ones_are_named() {
        let l = LinkSpec::parse("delay 20ms 5ms loss 2%").unwrap();
        assert_eq!((l.delay, l.jitter), (ms(20), ms(5)));
        assert!((l.loss - 0.02).abs() < 1e-15);
        assert_eq!(LinkSpec::parse("loss 5%").unwrap().delay, Duration::ZERO);
        assert_eq!(LinkSpec::parse("delay 1.5s").unwrap().delay, ms(1500));
        assert!(LinkSpec::parse("").unwrap().is_ideal());
        for (bad, says) in [
            ("delay", "needs a time"),
            ("delay 20", "needs a unit"),
            ("delay 20ms loss 2", "needs a `%`"),
            ("loss 100%", "not in [0, 100)"),
            ("delay 5ms 10ms", "jitter larger"),
            ("rate 1mbit", "unknown word `rate`"),
            ("delay 90s", "not in 0..=60 s"),
        ] {
            let e = LinkSpec::parse(bad).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains(bad), "{bad}: {e}");
        }
    }

    /// Without loss or jitter every message takes the delay; with jitter none arrives before
    /// the one sent before it, and each within `delay +- jitter`.
    #[test]
    fn a_link_delays_in_order() {
        let mut l = Link::new(LinkSpec::parse("delay 20ms").unwrap(), 1);
        for k in 0..10 {
            assert_eq!(l.send(ms(k), true), Fate::After(ms(20)));
        }
        let mut l = Link::new(LinkSpec::parse("delay 20ms 10ms").unwrap(), 2);
        let mut last = Duration::ZERO;
        for k in 0..10_000u64 {
            let now = Duration::from_micros(100 * k);
            let Fate::After(d) = l.send(now, true) else {
                panic!("no loss configured")
            };
            let release = now + d;
            assert!(release >= last);
            // Never early; at most held back by a slower predecessor (30 ms at most too,
            // since that one left no later than 30 ms after its own, earlier, sending).
            assert!(
                d >= ms(10) && d <= ms(30) + Duration::from_nanos(1),
                "{d:?}"
            );
            last = release;
        }
    }

    /// Loss: reliable messages come late by whole RTOs, at the configured rate; best-effort
    /// ones are dropped at that rate (10 000 messages, 20%: within 5 sigma).
    #[test]
    fn loss_retransmits_or_drops_at_the_configured_rate() {
        let spec = LinkSpec::parse("delay 10ms loss 20%").unwrap();
        assert_eq!(spec.rto(), MIN_RTO);
        let n = 10_000u64;
        let mut l = Link::new(spec, 3);
        let mut late = 0;
        for k in 0..n {
            // Far apart, so that no message waits for its predecessor.
            let Fate::After(d) = l.send(Duration::from_secs(k), true) else {
                panic!("reliable messages are never lost")
            };
            let rtos = (d - ms(10)).as_millis() / 200;
            assert_eq!(d, ms(10) + MIN_RTO * rtos as u32);
            late += u64::from(rtos > 0);
        }
        let sigma = (n as f64 * 0.2 * 0.8).sqrt();
        assert!((late as f64 - 0.2 * n as f64).abs() < 5.0 * sigma, "{late}");
        let mut l = Link::new(spec, 4);
        let dropped = (0..n)
            .filter(|&k| l.send(Duration::from_secs(k), false) == Fate::Lost)
            .count();
        assert!(
            (dropped as f64 - 0.2 * n as f64).abs() < 5.0 * sigma,
            "{dropped}"
        );
        assert_eq!(l.lost, dropped as u64);
    }
}
