//! A host's part of a run over real machines, offered by host 0's bridge to a bridge that waits
//! for one (`launch host`): sealed with the secret the hosts share (HMAC-SHA256), so that only a
//! holder of the secret can make a host start robots, and answered under the same secret. The
//! run key is derived on each side from the secret and the job's nonce
//! ([`common::security::auth::hosts_run_key`]): it never crosses the network.
//!
//! A job names its host and carries the time it was issued: a host refuses one for another
//! name, and one older than [`MAX_AGE_S`] (a recorded job replayed later).

use common::security::auth::{ControlKey, TAG_LEN};
use serde::{Deserialize, Serialize};

/// Oldest job a host accepts (seconds; the machines' clocks must agree to within this).
pub const MAX_AGE_S: u64 = 300;

/// What a waiting host is asked to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// The host's name (`launch host --name`).
    pub name: String,
    /// Its number in the run (1 or more).
    pub host: u16,
    /// The run's iceoryx2 prefix (host 0's; the host's own is `<prefix>h<host>_`).
    pub prefix: String,
    /// The scenario, as TOML (its `[hosts]` groups say which robots are the host's).
    pub scenario: String,
    /// The run's nonce (its key's derivation).
    pub nonce: [u8; 32],
    /// When host 0 issued it (seconds of the Unix epoch).
    pub issued_unix_s: u64,
    /// The run has an attacker (on host 0).
    pub attacker: bool,
    /// The run has a recorder (on host 0).
    pub recorder: bool,
    /// How long the bridges wait for each other.
    pub join_timeout_s: f64,
    /// The seed of the host's emulated links (none on real hosts, kept for the bridge's args).
    pub seed: u64,
}

/// A host's answer to a job.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Answer {
    /// It runs its part.
    Accepted,
    /// It does not, and why.
    Refused(String),
}

/// Why a job or an answer was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Unsealed {
    /// Not a job (or answer) at all.
    Malformed,
    /// The tag does not verify: another secret, or altered.
    BadTag,
    /// For another host.
    NotMine(String),
    /// Issued too long ago, or in the future (by so many seconds).
    Stale(i64),
}

impl std::fmt::Display for Unsealed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Unsealed::Malformed => write!(f, "malformed"),
            Unsealed::BadTag => write!(
                f,
                "its tag does not verify (the hosts' secrets differ, or it was altered)"
            ),
            Unsealed::NotMine(n) => write!(f, "it is for host `{n}`"),
            Unsealed::Stale(s) => write!(
                f,
                "it was issued {s} s from now (more than {MAX_AGE_S} s: replayed, or the clocks disagree)"
            ),
        }
    }
}

fn seal(key: &ControlKey, kind: &[u8], context: &[u8], body: &[u8]) -> Vec<u8> {
    let mut covered = context.to_vec();
    covered.extend_from_slice(body);
    let mut out = body.to_vec();
    out.extend_from_slice(&key.tag(kind, &covered));
    out
}

fn open<'a>(
    key: &ControlKey,
    kind: &[u8],
    context: &[u8],
    sealed: &'a [u8],
) -> Result<&'a [u8], Unsealed> {
    let Some(split) = sealed.len().checked_sub(TAG_LEN) else {
        return Err(Unsealed::Malformed);
    };
    let (body, tag) = sealed.split_at(split);
    let tag: &[u8; TAG_LEN] = tag.try_into().map_err(|_| Unsealed::Malformed)?;
    let mut covered = context.to_vec();
    covered.extend_from_slice(body);
    if !key.verify(kind, &covered, tag) {
        return Err(Unsealed::BadTag);
    }
    Ok(body)
}

/// The job's bytes with its tag.
pub fn seal_job(key: &ControlKey, job: &Job) -> Vec<u8> {
    let body = postcard::to_allocvec(job).expect("a job serialises");
    seal(key, b"job", &[], &body)
}

/// The job in `sealed`, if its tag verifies, it is for host `name`, and it was issued within
/// [`MAX_AGE_S`] of `now_unix_s`.
pub fn open_job(
    key: &ControlKey,
    sealed: &[u8],
    name: &str,
    now_unix_s: u64,
) -> Result<Job, Unsealed> {
    let body = open(key, b"job", &[], sealed)?;
    let job: Job = match postcard::take_from_bytes(body) {
        Ok((job, [])) => job,
        _ => return Err(Unsealed::Malformed),
    };
    if job.name != name {
        return Err(Unsealed::NotMine(job.name));
    }
    let age = now_unix_s as i64 - job.issued_unix_s as i64;
    if age.unsigned_abs() > MAX_AGE_S {
        return Err(Unsealed::Stale(-age));
    }
    Ok(job)
}

/// The answer to the job of `nonce`, with its tag.
pub fn seal_answer(key: &ControlKey, nonce: &[u8; 32], a: &Answer) -> Vec<u8> {
    let body = postcard::to_allocvec(a).expect("an answer serialises");
    seal(key, b"answer", nonce, &body)
}

/// The answer in `sealed` to the job of `nonce`, if its tag verifies.
pub fn open_answer(key: &ControlKey, nonce: &[u8; 32], sealed: &[u8]) -> Result<Answer, Unsealed> {
    let body = open(key, b"answer", nonce, sealed)?;
    match postcard::take_from_bytes(body) {
        Ok((a, [])) => Ok(a),
        _ => Err(Unsealed::Malformed),
    }
}

/// Seconds of the Unix epoch now.
pub fn unix_now_s() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job() -> Job {
        Job {
            name: "b".into(),
            host: 1,
            prefix: "sc_1_2_".into(),
            scenario: "name = \"x\"\n".into(),
            nonce: [7; 32],
            issued_unix_s: 1_000_000,
            attacker: false,
            recorder: true,
            join_timeout_s: 30.0,
            seed: 3,
        }
    }

    #[test]
    fn a_sealed_job_opens_with_the_same_secret_only() {
        let key = ControlKey::from_bytes([1; 32]);
        let sealed = seal_job(&key, &job());
        assert_eq!(open_job(&key, &sealed, "b", 1_000_010), Ok(job()));
        let other = ControlKey::from_bytes([2; 32]);
        assert_eq!(
            open_job(&other, &sealed, "b", 1_000_010),
            Err(Unsealed::BadTag)
        );
        // Any byte altered, the tag's included, is refused.
        for i in 0..sealed.len() {
            let mut s = sealed.clone();
            s[i] ^= 1;
            assert_eq!(
                open_job(&key, &s, "b", 1_000_010),
                Err(Unsealed::BadTag),
                "byte {i}"
            );
        }
        // Cut short: a tag over other bytes, or not even a tag.
        assert_eq!(open_job(&key, &sealed[..40], "b", 0), Err(Unsealed::BadTag));
        assert_eq!(
            open_job(&key, &sealed[..10], "b", 0),
            Err(Unsealed::Malformed)
        );
    }

    #[test]
    fn a_job_for_another_host_or_too_old_is_refused() {
        let key = ControlKey::from_bytes([1; 32]);
        let sealed = seal_job(&key, &job());
        assert_eq!(
            open_job(&key, &sealed, "c", 1_000_000),
            Err(Unsealed::NotMine("b".into()))
        );
        let late = 1_000_000 + MAX_AGE_S + 1;
        assert_eq!(
            open_job(&key, &sealed, "b", late),
            Err(Unsealed::Stale(-(MAX_AGE_S as i64) - 1))
        );
        assert!(open_job(&key, &sealed, "b", 1_000_000 + MAX_AGE_S).is_ok());
        assert!(open_job(&key, &sealed, "b", 1_000_000 - MAX_AGE_S - 1).is_err());
    }

    #[test]
    fn an_answer_is_bound_to_its_job() {
        let key = ControlKey::from_bytes([1; 32]);
        let a = Answer::Refused("busy".into());
        let sealed = seal_answer(&key, &[7; 32], &a);
        assert_eq!(open_answer(&key, &[7; 32], &sealed), Ok(a));
        assert_eq!(open_answer(&key, &[8; 32], &sealed), Err(Unsealed::BadTag));
    }
}
