//! Runs over real machines: host 0's bridge offers each waiting host its part of the run
//! ([`job`]), and a waiting host's bridge takes one (`launch host`), over the zenoh session
//! the run then uses. A host answers on `sc/host/<name>/job`.

use anyhow::{anyhow, bail, Context, Result};
use std::io::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use common::io::exit::BadInput;
use common::io::keys;
use common::io::scenario::Scenario;
use common::security::auth::{hosts_run_key, ControlKey};
use zenoh::Wait;

use crate::job::{self, Answer, Job};
use crate::{Offers, Part, Waiting};

/// The key a host named `name` answers jobs on.
fn job_key(name: &str) -> String {
    format!("sc/host/{name}/job")
}

/// The hosts' shared secret from its file (`--hosts-secret`).
fn secret(path: &Path) -> Result<ControlKey> {
    Ok(ControlKey::from_bytes(keys::read(path)?))
}

/// A job accepted: the queryable that keeps answering host 0's retries of it (and refusing
/// other jobs) until the run is over, and the key directory of its files.
pub(crate) struct Accepted {
    _queryable: zenoh::query::Queryable<()>,
    /// The key directory, removed with its keys when the bridge ends.
    _keys: keys::KeyDir,
}

/// What a waiting host decided on the jobs it was offered.
#[derive(Default)]
struct Desk {
    /// The nonce of the job taken.
    taken: Option<[u8; 32]>,
}

/// Waits for a job for the host `waiting` names; writes its scenario and run key into `out`,
/// prints it as one JSON line on standard output, and returns the part of the run it gives
/// this host's bridge (and the job, to keep). `None` if a signal came first.
pub(crate) fn await_job(
    session: &zenoh::Session,
    waiting: &Waiting,
    out: Option<&Path>,
    stop: &AtomicBool,
) -> Result<Option<(Part, Accepted)>> {
    let name = waiting.name.as_str();
    if !common::io::hosts::valid_name(name) {
        bail!(BadInput(format!(
            "await-job `{name}`: a host name is letters, digits, - and _"
        )));
    }
    let key = secret(&waiting.hosts_secret)?;
    let out = out
        .map(Path::to_path_buf)
        .ok_or_else(|| BadInput("await-job needs --out".into()))?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let (key_dir, stale) = keys::KeyDir::create(&out)?;
    if let Some(pid) = stale {
        tracing::info!(
            "removed the keys left in {} by pid {pid}, which died",
            out.display()
        );
    }
    let (tx, rx) = mpsc::channel();
    let desk = Arc::new(Mutex::new(Desk::default()));
    let (me, dir) = (name.to_string(), out.clone());
    let queryable = session
        .declare_queryable(job_key(name))
        .callback(move |query| {
            let bytes = query.payload().map(|p| p.to_bytes().into_owned());
            let (nonce, answer) = consider(&key, &me, &dir, bytes.as_deref(), &desk, &tx);
            let reply = job::seal_answer(&key, &nonce, &answer);
            if let Err(e) = query.reply(query.key_expr().clone(), reply).wait() {
                tracing::warn!("answering a job: {e}");
            }
        })
        .wait()
        .map_err(|e| anyhow!("declaring {}: {e}", job_key(name)))?;
    tracing::info!("host `{name}` waits for its part of a run");
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(job) => {
                let line = serde_json::json!({
                    "host": job.host,
                    "prefix": job.prefix,
                    "scenario": out.join("scenario.toml"),
                    "key_file": key_dir.path().join("run.key"),
                });
                let mut stdout = std::io::stdout().lock();
                writeln!(stdout, "{line}")
                    .and_then(|()| stdout.flush())
                    .context("printing the job")?;
                let part = Part {
                    prefix: job.prefix,
                    host: job.host as usize,
                    scenario: out.join("scenario.toml"),
                    key_file: key_dir.path().join("bridges.key"),
                    attacker: job.attacker,
                    recorder: job.recorder,
                    join_timeout_s: job.join_timeout_s,
                    seed: job.seed,
                };
                return Ok(Some((
                    part,
                    Accepted {
                        _queryable: queryable,
                        _keys: key_dir,
                    },
                )));
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => bail!("the job queryable is gone"),
        }
    }
}

/// What a waiting host answers to an offer (and the nonce the answer is bound to): the first
/// valid job is taken (its files written, sent on `taken`), the same one again is accepted
/// again (host 0 retries), any other is refused.
fn consider(
    key: &ControlKey,
    name: &str,
    dir: &Path,
    bytes: Option<&[u8]>,
    desk: &Mutex<Desk>,
    taken: &mpsc::Sender<Job>,
) -> ([u8; 32], Answer) {
    let refuse = |nonce, why: String| {
        tracing::warn!("refused a job: {why}");
        (nonce, Answer::Refused(why))
    };
    let job = match job::open_job(key, bytes.unwrap_or_default(), name, job::unix_now_s()) {
        Ok(job) => job,
        Err(e) => return refuse([0; 32], format!("the job is refused: {e}")),
    };
    let Ok(mut desk) = desk.lock() else {
        return refuse(job.nonce, "the host is failing".into());
    };
    match desk.taken {
        Some(n) if n == job.nonce => return (job.nonce, Answer::Accepted),
        Some(_) => return refuse(job.nonce, "the host is busy with another run".into()),
        None => {}
    }
    if let Err(e) = take(key, dir, &job) {
        return refuse(job.nonce, format!("{e:#}"));
    }
    desk.taken = Some(job.nonce);
    let _ = taken.send(job.clone());
    (job.nonce, Answer::Accepted)
}

/// Checks a job's scenario and prefix, and writes its scenario and run key into `dir`.
fn take(key: &ControlKey, dir: &Path, job: &Job) -> Result<()> {
    let scenario = dir.join("scenario.toml");
    std::fs::write(&scenario, &job.scenario)
        .with_context(|| format!("writing {}", scenario.display()))?;
    let s = Scenario::load(&scenario, &[]).context("its scenario")?;
    let k = job.host as usize;
    if k == 0 || k >= s.hosts.hosts() {
        bail!(
            "host {k} is not one of the scenario's hosts 1..{}",
            s.hosts.hosts()
        );
    }
    let prefix = wire::host_prefix(&job.prefix, k);
    if !job.prefix.starts_with("sc_") || prefix.len() > wire::MAX_PREFIX {
        bail!(
            "prefix `{prefix}`: not a run's prefix of at most {} characters",
            wire::MAX_PREFIX
        );
    }
    let run = hosts_run_key(key, &job.nonce);
    let bridges = run.control_key(common::security::auth::Signer::Bridges);
    // Into the key directory `launch host` made for them (and removes after the run).
    for (name, bytes) in [("run.key", run.bytes()), ("bridges.key", bridges.bytes())] {
        keys::create(&dir.join(keys::KEY_DIR).join(name), bytes)?;
    }
    Ok(())
}

/// Host 0 (`part.host` of `hosts`): offers each other host its part of the run (`--offer`, in
/// host order; `connect[i]` is where host `i + 1` listens), retrying until it answers or two
/// thirds of the join timeout have passed. Without offers, nothing. `Ok(false)` if a signal
/// came first.
pub(crate) fn offer_jobs(
    session: &zenoh::Session,
    offers: &Offers,
    connect: &[String],
    part: &Part,
    hosts: usize,
    stop: &AtomicBool,
) -> Result<bool> {
    let (prefix, scenario, host) = (&part.prefix, &part.scenario, part.host);
    if offers.offer.is_empty() {
        return Ok(true);
    }
    if host != 0 || offers.offer.len() + 1 != hosts {
        bail!(BadInput(format!(
            "--offer: host 0 offers one job to each of the {} other hosts",
            hosts - 1
        )));
    }
    let secret_file = offers
        .hosts_secret
        .as_deref()
        .ok_or_else(|| BadInput("--offer needs --hosts-secret".into()))?;
    let key = secret(secret_file)?;
    let nonce = parse_nonce(offers.nonce.as_deref().unwrap_or_default())?;
    let text = std::fs::read_to_string(scenario)
        .with_context(|| format!("reading {}", scenario.display()))?;
    let groups = Scenario::load(scenario, &[])?.hosts.groups;
    // Two thirds of the join timeout: the rest is the hosts' to start their robots, and this
    // bridge's error (which names the host) comes before the coordinator's (which cannot).
    let patience = part.join_timeout_s * 2.0 / 3.0;
    let deadline = Instant::now() + common::limits::validated_seconds(patience);
    for (i, name) in offers.offer.iter().enumerate() {
        let k = i + 1;
        let offer = Job {
            name: name.clone(),
            host: k as u16,
            prefix: prefix.to_string(),
            scenario: text.clone(),
            nonce,
            issued_unix_s: job::unix_now_s(),
            attacker: part.attacker,
            recorder: part.recorder,
            join_timeout_s: part.join_timeout_s,
            seed: part.seed ^ k as u64,
        };
        let sealed = job::seal_job(&key, &offer);
        let whom = match connect.get(i) {
            Some(e) => format!("host {k} `{name}` at {e}"),
            None => format!("host {k} `{name}`"),
        };
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            if let Some(answer) =
                ask(session, name, &sealed, &key, &nonce).map_err(|e| anyhow!("{whom}: {e}"))?
            {
                match answer {
                    Answer::Accepted => {
                        tracing::info!("{whom} takes robots {:?}", groups.get(k));
                        break;
                    }
                    Answer::Refused(why) => bail!("{whom} refused its part of the run: {why}"),
                }
            }
            if Instant::now() > deadline {
                bail!(
                    "{whom} did not answer within {patience:.1} s: is `launch host --name {name}` running there, and reachable from here?"
                );
            }
            std::thread::sleep(Duration::from_millis(300));
        }
    }
    Ok(true)
}

/// One offer: the host's answer, or `None` if nobody answered.
fn ask(
    session: &zenoh::Session,
    name: &str,
    sealed: &[u8],
    key: &ControlKey,
    nonce: &[u8; 32],
) -> Result<Option<Answer>> {
    let replies = session
        .get(job_key(name))
        .payload(sealed.to_vec())
        .timeout(Duration::from_secs(2))
        .wait()
        .map_err(|e| anyhow!("asking: {e}"))?;
    while let Ok(reply) = replies.recv() {
        let Ok(sample) = reply.result() else {
            continue;
        };
        let bytes = sample.payload().to_bytes();
        return match job::open_answer(key, nonce, &bytes) {
            Ok(a) => Ok(Some(a)),
            Err(e) => bail!("its answer is refused: {e}"),
        };
    }
    Ok(None)
}

/// 64 hex digits as 32 bytes.
pub fn parse_nonce(hex: &str) -> Result<[u8; 32]> {
    let mut out = [0u8; 32];
    hex::decode_to_slice(hex, &mut out)
        .map_err(|_| BadInput(format!("--nonce `{hex}`: 64 hex digits expected")))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nonces_go_to_hex_and_back() {
        let n: [u8; 32] = std::array::from_fn(|i| (i * 37) as u8);
        let text = "00254a".to_string() + &hex::encode(&n[3..]);
        assert_eq!(parse_nonce(&text).unwrap(), n);
        for bad in ["", "00", &"g".repeat(64), &"0".repeat(63)] {
            assert!(parse_nonce(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_host_takes_one_job_and_refuses_others() {
        let dir = std::env::temp_dir().join(format!("sc-desk-{}", std::process::id()));
        std::fs::create_dir_all(dir.join(keys::KEY_DIR)).unwrap();
        let key = ControlKey::from_bytes([3; 32]);
        let mut s = Scenario::paper_with(&[]).unwrap();
        s.hosts = common::io::scenario::HostsSection::even(4, 2);
        let job = Job {
            name: "b".into(),
            host: 1,
            prefix: "sc_1_2_".into(),
            scenario: s.to_toml(),
            nonce: [9; 32],
            issued_unix_s: job::unix_now_s(),
            attacker: false,
            recorder: false,
            join_timeout_s: 5.0,
            seed: 1,
        };
        let desk = Mutex::new(Desk::default());
        let (tx, rx) = mpsc::channel();
        let offer = |j: &Job| consider(&key, "b", &dir, Some(&job::seal_job(&key, j)), &desk, &tx);
        assert_eq!(offer(&job), ([9; 32], Answer::Accepted));
        assert_eq!(rx.try_recv().unwrap(), job);
        // The same job again (a retry): accepted, not taken twice.
        assert_eq!(offer(&job), ([9; 32], Answer::Accepted));
        assert!(rx.try_recv().is_err());
        let other = Job {
            nonce: [8; 32],
            ..job.clone()
        };
        assert!(matches!(offer(&other).1, Answer::Refused(w) if w.contains("busy")));
        // The run key is the one host 0 derives.
        let written = keys::read(&dir.join(keys::KEY_DIR).join("run.key")).unwrap();
        assert_eq!(&written, hosts_run_key(&key, &[9; 32]).bytes());
        // A job under another secret, or for a host the scenario does not have, is refused.
        let fresh = Mutex::new(Desk::default());
        let stranger = ControlKey::from_bytes([4; 32]);
        let (_, a) = consider(
            &key,
            "b",
            &dir,
            Some(&job::seal_job(&stranger, &job)),
            &fresh,
            &tx,
        );
        assert!(matches!(a, Answer::Refused(w) if w.contains("does not verify")));
        let three = Job {
            host: 2,
            ..job.clone()
        };
        let (_, a) = consider(
            &key,
            "b",
            &dir,
            Some(&job::seal_job(&key, &three)),
            &fresh,
            &tx,
        );
        assert!(
            matches!(&a, Answer::Refused(w) if w.contains("not one of")),
            "{a:?}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
