//! The coordinator owns simulated time and the records.
//!
//! Lockstep (default, deterministic on any number of cores): publish tick `u`, wait until every
//! live participant has acknowledged `u` (its telemetry), record step `u`, tick `u + 1`. Real time
//! (`--realtime`): tick every `Ts` of wall clock; whatever arrives late stays late and is counted.
//!
//! A participant that dies is noticed through iceoryx2's node list (a SIGKILLed process shows as
//! dead at once); one that hangs, by the step deadline. Either way it is recorded, and the run
//! stops cleanly or carries on without it, as the scenario says (`runtime.on_failure`).

mod live;

use anyhow::{bail, Context, Result};
use clap::Parser;
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::io::record::{RunInfo, RunLog, RunMode};
use common::io::scenario::{FailurePolicy, Scenario};
use common::security::auth::{ControlKey, RunKey, Signer};
use common::trace::StepRecord;
use common::RobotId;
use std::cell::Cell;
use wire::{
    self, is_robot, ControlRefusals, Header, Limits, Refusals, Role, Telemetry, Tick, TickCommand,
    ATTACKER, PROTOCOL_VERSION, RECORDER,
};

/// Drives one run.
#[derive(Debug, Clone, PartialEq, Parser)]
#[command(version, about, after_help = common::io::exit::HELP)]
pub struct Args {
    /// The run's iceoryx2 prefix.
    #[arg(long)]
    pub prefix: String,
    /// Scenario file (the run directory's copy).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Run directory for the records.
    #[arg(long)]
    pub out: PathBuf,
    /// Tick every Ts of wall clock instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Override the number of steps (benchmarks).
    #[arg(long, hide = true)]
    pub steps: Option<u64>,
    /// Do not write records (benchmarks).
    #[arg(long, hide = true)]
    pub no_record: bool,
    /// Show a progress bar on stderr.
    #[arg(long)]
    pub progress: bool,
    /// The attack script a registered attacker runs: wait for it to join, wait for its
    /// acknowledgements in lockstep, and assess the attacks in `summary.json`.
    #[arg(long)]
    pub attack: Option<PathBuf>,
    /// The run's secret key (32 bytes): signs the header and ticks, verifies every hello,
    /// acknowledgement and report.
    #[arg(long)]
    pub key_file: PathBuf,
    /// A message recorder records the run: wait for it to join and, in lockstep, for its
    /// acknowledgement of every step (it acknowledges once it has the step's messages).
    #[arg(long)]
    pub recorder: bool,
}

/// Why a participant was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Failure {
    Died,
    Deadline,
}

struct Ports {
    header: wire::PublisherOf<Header>,
    hello: wire::SubscriberOf<wire::Hello>,
    hello_ev: wire::ListenerPort,
    tick: wire::PublisherOf<Tick>,
    tick_ev: wire::NotifierPort,
    telemetry: wire::SubscriberOf<Telemetry>,
    telemetry_ev: wire::ListenerPort,
    report: wire::ReportSubscriber,
    /// The run key, the coordinator's signing key, and each participant's (robots, then the
    /// attacker, then the recorder) to verify theirs.
    run_key: RunKey,
    signing: ControlKey,
    participants: Vec<ControlKey>,
    /// Control messages refused so far.
    refused: Cell<ControlRefusals>,
    /// Authentic reports that came before they were asked for.
    early_reports: std::cell::RefCell<Vec<common::trace::AgentReport>>,
}

impl Ports {
    /// Signs and publishes a tick.
    fn tick(&self, step: u64, command: TickCommand) -> Result<()> {
        let t = wire::sign(Tick::new(step, command), &self.signing);
        Ok(wire::send(&self.tick, Some(&self.tick_ev), t)?)
    }

    /// The signing key of participant `id` (a robot index, [`ATTACKER`] or [`RECORDER`]).
    fn key_of(&self, id: u16) -> Option<&ControlKey> {
        let robots = self.participants.len() - 2;
        if id == ATTACKER.0 {
            self.participants.get(robots)
        } else if id == RECORDER.0 {
            self.participants.get(robots + 1)
        } else {
            self.participants[..robots].get(id as usize)
        }
    }

    /// Keeps the messages signed by the participant they name; counts the rest in the
    /// refusals of their kind (`kind` picks them).
    fn authentic<T: wire::Signed>(
        &self,
        got: Vec<T>,
        id: impl Fn(&T) -> u16,
        kind: impl Fn(&mut ControlRefusals) -> &mut Refusals,
    ) -> Vec<T> {
        let mut refused = self.refused.get();
        let kept = got
            .into_iter()
            .filter(|m| match self.key_of(id(m)) {
                Some(k) if wire::verify(m, k) => true,
                Some(_) => {
                    kind(&mut refused).forged += 1;
                    false
                }
                None => {
                    kind(&mut refused).malformed += 1;
                    false
                }
            })
            .collect();
        self.refused.set(refused);
        kept
    }

    /// Connects the ports of the rounds to every participant that joined (iceoryx2 would do
    /// it at the first tick and the first receive, in the first round).
    fn connect(&self) -> Result<()> {
        wire::update_connections(&self.tick)?;
        wire::update_connections(&self.tick_ev)?;
        wire::update_connections(&self.telemetry)?;
        wire::update_connections(&self.report)?;
        Ok(())
    }

    /// Publishes the run's header (history 1: participants that start later get it too).
    fn announce(&self, s: &Scenario, steps: u64, realtime: bool) -> Result<()> {
        let header = Header {
            protocol: PROTOCOL_VERSION,
            robots: s.robots() as u32,
            steps,
            scenario_hash: s.hash(),
            realtime: realtime as u8,
            pid: std::process::id(),
            tag: [0; common::security::auth::TAG_LEN],
        };
        Ok(wire::send(
            &self.header,
            None,
            wire::sign(header, &self.signing),
        )?)
    }

    /// Counts one refused message (`which` picks the kind and reason).
    fn count(&self, which: impl FnOnce(&mut ControlRefusals) -> &mut u64) {
        let mut refused = self.refused.get();
        *which(&mut refused) += 1;
        self.refused.set(refused);
    }

    /// Hellos and reports that come while the run goes (a forger's; an agent sends its report
    /// only when asked): the authentic ones are ignored (a hello again) or kept for the end (a
    /// report), the rest counted, so that nothing refused goes uncounted.
    fn strays(&self) -> Result<()> {
        let _ = self.authentic(wire::drain(&self.hello)?, |h| h.robot, |r| &mut r.hello);
        let mut refused = self.refused.get();
        let robots = self.participants.len() - 2;
        let got = wire::drain_reports(&self.report, &self.run_key, robots, &mut refused.report)?;
        self.refused.set(refused);
        self.early_reports.borrow_mut().extend(got);
        Ok(())
    }

    /// The authentic acknowledgements waiting.
    fn telemetry(&self) -> Result<Vec<Telemetry>> {
        Ok(self.authentic(
            wire::drain(&self.telemetry)?,
            |t| t.robot,
            |r| &mut r.telemetry,
        ))
    }
}

impl Ports {
    /// Opens every channel the coordinator uses, with the run's keys.
    fn open(node: &wire::IpcNode, limits: &Limits, run_key: RunKey) -> Result<Self> {
        let robots = limits.robots;
        Ok(Ports {
            header: wire::publisher(&wire::header_channel(node, limits)?, "header")?,
            hello: wire::subscriber(&wire::hello_channel(node, limits)?, "hello", 0)?,
            hello_ev: wire::listener(&wire::event_channel(node, limits, "hello.ev")?, "hello.ev")?,
            tick: wire::publisher(&wire::tick_channel(node, limits)?, "tick")?,
            tick_ev: wire::notifier(&wire::event_channel(node, limits, "tick.ev")?, "tick.ev")?,
            telemetry: wire::subscriber(&wire::telemetry_channel(node, limits)?, "telemetry", 0)?,
            telemetry_ev: wire::listener(
                &wire::event_channel(node, limits, "telemetry.ev")?,
                "telemetry.ev",
            )?,
            report: wire::report_subscriber(&wire::report_channel(node, limits)?)?,
            signing: run_key.control_key(Signer::Coordinator),
            participants: (0..robots)
                .map(|l| run_key.control_key(Signer::Robot(RobotId::from_index(l))))
                .chain([
                    run_key.control_key(Signer::Attacker),
                    run_key.control_key(Signer::Recorder),
                ])
                .collect(),
            run_key,
            refused: Cell::new(ControlRefusals::default()),
            early_reports: Default::default(),
        })
    }
}

/// Runs the coordinator to the end of the run, a failure, or a signal.
impl Args {
    /// Its command line: what [`Args::parse_from`] reads back into the same value.
    pub fn to_args(&self) -> Vec<String> {
        wire::ArgList::new()
            .value("--prefix", &self.prefix)
            .path("--scenario", &self.scenario)
            .path("--out", &self.out)
            .switch("--realtime", self.realtime)
            .option("--steps", self.steps)
            .switch("--no-record", self.no_record)
            .switch("--progress", self.progress)
            .path_option("--attack", self.attack.as_deref())
            .path("--key-file", &self.key_file)
            .switch("--recorder", self.recorder)
            .into_vec()
    }
}

pub fn run(args: Args) -> Result<ExitCode> {
    let stop = wire::stop_on_signals()?;
    let s = Scenario::load(&args.scenario, &[])?;
    let graph = s.graph()?;
    let script = args
        .attack
        .as_ref()
        .map(|p| common::security::attack::AttackScript::load(p, &graph, s.run.ts_s, s.steps()))
        .transpose()?;
    let steps = args.steps.unwrap_or_else(|| s.steps());
    let robots = s.robots();
    let run_key = RunKey::from_bytes(common::io::keys::read(&args.key_file)?);
    let node = wire::create_node(&args.prefix, "coordinator")?;
    let limits = Limits {
        robots,
        delay: s.delay.samples,
    };
    let ports = Ports::open(&node, &limits, run_key)?;
    ports.announce(&s, steps, args.realtime)?;

    let t0 = Instant::now();
    let mut failed: BTreeMap<RobotId, (u64, Failure)> = BTreeMap::new();
    let pids = match join(&args, &s, &ports, &stop)? {
        Some(pids) => pids,
        None => {
            let _ = ports.tick(0, TickCommand::Stop);
            return Ok(ExitCode::from(common::io::exit::INTERRUPTED));
        }
    };
    ports.connect()?;
    let join_s = t0.elapsed().as_secs_f64();
    let live: BTreeSet<RobotId> = pids.keys().copied().collect();
    let liveness = Liveness::open(&node, &limits, &s, pids)?;
    let mode = RunMode::over_processes(args.realtime);
    let out = (!args.no_record).then_some(args.out.as_path());
    let mut run_log =
        RunLog::create(out, &s, script.as_ref(), mode, t0).context("creating trajectory.csv")?;
    let mut view = live::LiveView::open(
        &node,
        &limits,
        &ports.run_key,
        script.as_ref(),
        steps,
        args.realtime,
        t0,
    )?;
    let bar = args.progress.then(|| progress_bar(steps));
    let progress = |u: u64| {
        if let Some(b) = &bar {
            b.set_position(u);
        }
    };
    let mut driver = Driver {
        s: &s,
        steps,
        ports: &ports,
        liveness: &liveness,
        failed: &mut failed,
        run_log: &mut run_log,
        view: &mut view,
        stop: &stop,
        progress,
    };
    let mut ending = if args.realtime {
        driver.realtime(live)?
    } else {
        driver.lockstep(live)?
    };
    ending.join_s = join_s;
    view.finish(ending.completed, &failed)?;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    wind_down(&args, &s, &ports, &run_log, &failed, ending, t0)
}

/// How the driving of a run ended.
#[derive(Debug, Clone, Copy)]
struct Ending {
    /// Steps completed (lockstep: every live participant acknowledged; real time: ticked).
    completed: u64,
    /// Stopped by a signal.
    interrupted: bool,
    /// Acknowledgements that came after their step was written (real time only).
    late_acks: u64,
    /// Seconds the participants took to join (set by the caller of the driver).
    join_s: f64,
}

impl Ending {
    /// The driver's end (the joining time is set after).
    fn new(completed: u64, interrupted: bool, late_acks: u64) -> Self {
        Self {
            completed,
            interrupted,
            late_acks,
            join_s: 0.0,
        }
    }
}

/// The end of a run: the agents' reports asked for and collected, everyone told to stop, the
/// final summary written, the benchmark's figures printed; the exit code.
fn wind_down(
    args: &Args,
    s: &Scenario,
    ports: &Ports,
    run_log: &RunLog,
    failed: &BTreeMap<RobotId, (u64, Failure)>,
    ending: Ending,
    t0: Instant,
) -> Result<ExitCode> {
    let Ending {
        completed,
        interrupted,
        late_acks: late,
        join_s,
    } = ending;
    let robots = s.robots();
    if !interrupted {
        ports.tick(completed, TickCommand::Report)?;
    }
    let wall_s = t0.elapsed().as_secs_f64();
    // End-of-run reports from the agents still alive (a dead one sends none).
    let expected = if interrupted {
        0
    } else {
        robots - failed_robots(failed).len()
    };
    ports.strays()?;
    let reports = collect_reports(ports, robots, expected)?;
    warn_operator_injections(&reports, args.attack.is_some());
    let _ = ports.tick(completed, TickCommand::Stop);
    warn_failures(failed, late);
    let info = RunInfo {
        interrupted,
        failed_robots: failed_robots(failed),
        late_acks: late,
        finished: true,
        join_s: Some(join_s),
        ..run_log.info(completed)
    };
    // The run's refusals of every kind: the coordinator's (hellos, acknowledgements, reports)
    // and the agents' (headers, ticks, attack commands).
    let mut control = ports.refused.get();
    for r in &reports {
        control.add(&r.control);
    }
    let summary = run_log.finish(s, &reports, info, Some(control))?;
    if let Some(why) = &summary.run.failure {
        tracing::error!("the run failed: {why}");
    }
    if args.steps.is_some() {
        // The benchmark's figures: rounds per second, and the peak resident memory, which
        // stays flat however long the run (the records are streamed, not kept).
        // Rounds are timed from the end of the join, so that joining and rounds are apart.
        let rounds_s = (wall_s - join_s).max(f64::MIN_POSITIVE);
        println!(
            "{robots} robots joined in {join_s:.3} s; {completed} rounds in {rounds_s:.3} s: \
             {:.0} rounds/s, {:.1} us per round, {:.2} us per robot-round; coordinator peak \
             memory {} kB",
            completed as f64 / rounds_s,
            1e6 * rounds_s / completed.max(1) as f64,
            1e6 * rounds_s / (completed.max(1) * robots as u64) as f64,
            peak_memory_kb().map_or("?".into(), |k| k.to_string())
        );
    }
    Ok(if interrupted {
        ExitCode::from(common::io::exit::INTERRUPTED)
    } else if failed.is_empty() && summary.run.failure.is_none() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// The progress bar of a run of `steps` steps.
fn progress_bar(steps: u64) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(steps);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} steps ({eta})",
        )
        .expect("static template"),
    );
    b
}

/// The end-of-run reports of the `expected` agents still alive, by robot (waits up to 3 s:
/// an agent that sends none is not waited for longer).
fn collect_reports(
    ports: &Ports,
    robots: usize,
    expected: usize,
) -> Result<Vec<common::trace::AgentReport>> {
    let mut reports = ports.early_reports.take();
    let until = Instant::now() + Duration::from_secs(3);
    while reports.len() < expected && Instant::now() < until {
        let mut refused = ports.refused.get();
        let mut got =
            wire::drain_reports(&ports.report, &ports.run_key, robots, &mut refused.report)?;
        ports.refused.set(refused);
        reports.append(&mut got);
        // The reports follow the request within a few milliseconds: a short poll.
        std::thread::sleep(Duration::from_millis(1));
    }
    reports.sort_by_key(|r| r.robot);
    reports.dedup_by_key(|r| r.robot);
    Ok(reports)
}

/// Says which robots applied attack commands in a run without a registered attacker (an
/// operator holding the run's attacker key).
fn warn_operator_injections(reports: &[common::trace::AgentReport], scripted: bool) {
    for r in reports {
        if let (Some(span), false) = (r.injection_steps, scripted) {
            tracing::warn!(
                "robot {} applied {} attack command(s) at steps {}-{} from an operator holding the run's attacker key (summary.json agents[].injections)",
                r.robot as usize + 1,
                r.injections.applied,
                span.first,
                span.last
            );
        }
    }
}

/// Says who failed, when and how, and how many acknowledgements were late.
fn warn_failures(failed: &BTreeMap<RobotId, (u64, Failure)>, late: u64) {
    for (l, (u, why)) in failed {
        let who = if *l == ATTACKER {
            "the attacker".to_string()
        } else if *l == RECORDER {
            "the recorder".to_string()
        } else {
            l.to_string()
        };
        let what = match why {
            Failure::Died => "died",
            Failure::Deadline => "missed its deadline",
        };
        tracing::warn!("{who} {what} at step {u}");
    }
    if late > 0 {
        tracing::warn!("{late} acknowledgements arrived after the next tick");
    }
}

/// This process's peak resident memory (`VmHWM`, kB), where `/proc` tells it.
fn peak_memory_kb() -> Option<u64> {
    std::fs::read_to_string("/proc/self/status")
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
}

/// The failed robots' numbers (the attacker is not a robot).
fn failed_robots(failed: &BTreeMap<RobotId, (u64, Failure)>) -> Vec<usize> {
    failed
        .keys()
        .filter(|l| is_robot(**l))
        .map(|l| l.number())
        .collect()
}

/// Waits for every robot's hello, and the attacker's if a script is given: each participant
/// with the pid it announced. `None` if interrupted.
fn join(
    args: &Args,
    s: &Scenario,
    ports: &Ports,
    stop: &AtomicBool,
) -> Result<Option<BTreeMap<RobotId, u32>>> {
    let mut joined = BTreeMap::new();
    let expected = s.robots() + args.attack.is_some() as usize + args.recorder as usize;
    let t0 = Instant::now();
    while joined.len() < expected {
        // A publisher hands its history to late subscribers only when it updates its
        // connections: keep doing so, or agents that start after the header never see it.
        wire::update_connections(&ports.header).context("updating the header's connections")?;
        wire::wait(&ports.hello_ev, Duration::from_millis(20))?;
        for h in ports.authentic(wire::drain(&ports.hello)?, |h| h.robot, |r| &mut r.hello) {
            let ok = h.protocol == PROTOCOL_VERSION
                && h.scenario_hash == s.hash()
                && (h.robot as usize) < s.robots();
            let same = h.protocol == PROTOCOL_VERSION && h.scenario_hash == s.hash();
            let attacker = matches!(Role::try_from(h.role), Ok(Role::Attacker))
                && h.robot == ATTACKER.0
                && same
                && args.attack.is_some();
            let recorder = matches!(Role::try_from(h.role), Ok(Role::Recorder))
                && h.robot == RECORDER.0
                && same
                && args.recorder;
            if (matches!(Role::try_from(h.role), Ok(Role::Agent)) && ok) || attacker || recorder {
                tracing::debug!(
                    participant = h.robot,
                    pid = h.pid,
                    attacker,
                    recorder,
                    "joined"
                );
                joined.insert(RobotId(h.robot), h.pid);
            } else {
                ports.count(|r| &mut r.hello.malformed);
                tracing::warn!(
                    "refused a participant (pid {}): protocol or scenario mismatch",
                    h.pid
                );
            }
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        if t0.elapsed() > s.join_timeout() {
            let missing: Vec<usize> = (0..s.robots())
                .filter(|&l| !joined.contains_key(&RobotId::from_index(l)))
                .map(|l| l + 1)
                .collect();
            let attacker = if args.attack.is_some() && !joined.contains_key(&ATTACKER) {
                " and the attacker"
            } else {
                ""
            };
            let recorder = if args.recorder && !joined.contains_key(&RECORDER) {
                " and the recorder"
            } else {
                ""
            };
            bail!(
                "robots {missing:?}{attacker}{recorder} did not join within {} s (prefix {})",
                s.runtime.join_timeout_s,
                args.prefix
            );
        }
    }
    Ok(Some(joined))
}

/// Takes the lost participants out of `live`, and records at which step and why (the first
/// failure of each stands).
fn lose(
    live: &mut BTreeSet<RobotId>,
    failed: &mut BTreeMap<RobotId, (u64, Failure)>,
    step: u64,
    lost: impl IntoIterator<Item = (RobotId, Failure)>,
) {
    for (l, why) in lost {
        live.remove(&l);
        failed.entry(l).or_insert((step, why));
    }
}

/// The robots among the live participants.
fn robots_in(live: &BTreeSet<RobotId>) -> usize {
    live.iter().filter(|l| is_robot(**l)).count()
}

/// True if the run stops on its failures: the scenario says so, or no robot is left.
fn must_stop(s: &Scenario, live: &BTreeSet<RobotId>) -> bool {
    s.runtime.on_failure == FailurePolicy::Stop || robots_in(live) == 0
}

/// How the coordinator tells a participant is alive: by the pid of its hello on this host
/// (microseconds per participant, where listing the run's iceoryx2 nodes reads every node's
/// details and took tens of milliseconds at 64 robots, long enough to delay real-time ticks);
/// for a robot of another host, whose pid means nothing here, by host 0's bridge's
/// [`wire::Gone`] notices.
struct Liveness {
    pids: BTreeMap<RobotId, u32>,
    /// Robots on other hosts.
    remote: BTreeSet<RobotId>,
    /// Those found gone so far.
    gone: std::cell::RefCell<BTreeSet<RobotId>>,
    notices: Option<wire::SubscriberOf<wire::Gone>>,
}

impl Liveness {
    /// For the participants that joined with `pids`; the robots of `s` on other hosts are
    /// read through the `gone` notices (subscribed when the run has several hosts).
    fn open(
        node: &wire::IpcNode,
        limits: &Limits,
        s: &Scenario,
        pids: BTreeMap<RobotId, u32>,
    ) -> Result<Self> {
        let notices = match s.hosts.is_single() {
            true => None,
            false => Some(wire::subscriber(
                &wire::gone_channel(node, limits)?,
                "gone",
                s.robots(),
            )?),
        };
        let remote = (0..s.robots())
            .map(RobotId::from_index)
            .filter(|&l| s.hosts.host_of(l) != 0)
            .collect();
        Ok(Self {
            pids,
            remote,
            gone: Default::default(),
            notices,
        })
    }

    /// Participants in `pending` that are gone.
    fn dead_among(&self, pending: &BTreeSet<RobotId>) -> Vec<RobotId> {
        let mut gone = self.gone.borrow_mut();
        if let Some(n) = &self.notices {
            match wire::drain(n) {
                Ok(notices) => gone.extend(notices.into_iter().map(|g| RobotId(g.robot))),
                Err(e) => tracing::warn!("reading the gone notices: {e}"),
            }
        }
        pending
            .iter()
            .copied()
            .filter(|l| match self.remote.contains(l) {
                true => gone.contains(l),
                false => !self
                    .pids
                    .get(l)
                    .is_some_and(|&pid| wire::process_alive(pid)),
            })
            .collect()
    }
}

/// The state both run loops share.
struct Driver<'a, P: Fn(u64)> {
    s: &'a Scenario,
    steps: u64,
    ports: &'a Ports,
    /// Each participant's liveness.
    liveness: &'a Liveness,
    failed: &'a mut BTreeMap<RobotId, (u64, Failure)>,
    run_log: &'a mut RunLog,
    view: &'a mut live::LiveView,
    stop: &'a AtomicBool,
    progress: P,
}

impl<P: Fn(u64)> Driver<'_, P> {
    /// Lockstep: tick, wait for every live participant's acknowledgement, record, next tick.
    fn lockstep(&mut self, mut live: BTreeSet<RobotId>) -> Result<Ending> {
        let Driver {
            s,
            steps,
            ports,
            liveness,
            failed,
            run_log,
            view,
            stop,
            progress,
        } = self;
        let steps = *steps;
        let deadline = s.step_deadline();
        for u in 0..steps {
            ports.tick(u, TickCommand::Step)?;
            let mut pending = live.clone();
            let mut rows = Vec::with_capacity(live.len());
            let started = Instant::now();
            let mut last_check = Instant::now();
            while !pending.is_empty() {
                wire::wait(&ports.telemetry_ev, Duration::from_millis(20))?;
                // Always drain, wake-up or not: events coalesce and can be lost.
                for t in ports.telemetry()? {
                    let l = RobotId(t.robot);
                    if t.step == u && pending.remove(&l) && is_robot(l) {
                        view.observe(&t);
                        rows.push(t.to_record(s.run.ts_s));
                    }
                }
                if pending.is_empty() {
                    break;
                }
                if stop.load(Ordering::Relaxed) {
                    return Ok(Ending::new(u, true, 0));
                }
                let mut lost = Vec::new();
                if last_check.elapsed() >= Duration::from_millis(20) {
                    last_check = Instant::now();
                    lost.extend(
                        liveness
                            .dead_among(&pending)
                            .into_iter()
                            .map(|l| (l, Failure::Died)),
                    );
                }
                if started.elapsed() > deadline {
                    lost.extend(pending.iter().map(|&l| (l, Failure::Deadline)));
                }
                if !lost.is_empty() {
                    for (l, _) in &lost {
                        pending.remove(l);
                    }
                    lose(&mut live, failed, u, lost);
                    if must_stop(s, &live) {
                        // Step u is incomplete: the record stops at u - 1.
                        return Ok(Ending::new(u, false, 0));
                    }
                }
            }
            rows.sort_by_key(|r| r.robot);
            run_log.step(&rows).context("writing trajectory.csv")?;
            tracing::trace!(step = u, "recorded");
            ports.strays()?;
            if run_log.diverged().is_some() {
                // Nothing meaningful follows a non-finite state: the run ends failed.
                return Ok(Ending::new(u + 1, false, 0));
            }
            run_log.checkpoint(u + 1, || failed_robots(failed))?;
            progress(u + 1);
            view.publish_if_due(u + 1, failed)?;
        }
        Ok(Ending::new(steps, false, 0))
    }

    /// Real time: tick every `Ts` of wall clock, record what arrives, count what is late. A
    /// participant that has not acknowledged a step `runtime.step_deadline_s` after its tick
    /// (a hung process) is lost, as one that died.
    fn realtime(&mut self, mut live: BTreeSet<RobotId>) -> Result<Ending> {
        let Driver {
            s,
            steps,
            ports,
            liveness,
            failed,
            run_log,
            view,
            stop,
            progress,
        } = self;
        let steps = *steps;
        let deadline = s.step_deadline();
        let mut books = Books::new(s.sample_period(), &live);
        let mut last_check = Instant::now();
        let mut interrupted = false;
        while books.ticked < steps {
            let due = books.due(books.ticked);
            let now = Instant::now();
            if now >= due {
                ports.tick(books.ticked, TickCommand::Step)?;
                books.ticked += 1;
            } else {
                wire::wait(
                    &ports.telemetry_ev,
                    (due - now).min(Duration::from_millis(5)),
                )?;
            }
            books.take_telemetry(ports, view, s.run.ts_s, &live)?;
            // Steps far behind the clock are written with whatever arrived.
            let behind = books.ticked.saturating_sub(100);
            books.flush(run_log, behind, robots_in(&live), true)?;
            run_log.checkpoint(books.ticked, || failed_robots(failed))?;
            progress(books.written);
            view.publish_if_due(books.written, failed)?;
            if stop.load(Ordering::Relaxed) {
                interrupted = true;
                break;
            }
            if run_log.diverged().is_some() {
                break;
            }
            if last_check.elapsed() >= Duration::from_millis(200) {
                last_check = Instant::now();
                ports.strays()?;
                let dead = liveness.dead_among(&live);
                let mut lost: Vec<(RobotId, u64, Failure)> = dead
                    .iter()
                    .map(|&l| (l, books.ticked, Failure::Died))
                    .collect();
                for (l, u) in books.overdue(last_check, deadline) {
                    if !dead.contains(&l) {
                        lost.push((l, u, Failure::Deadline));
                    }
                }
                if !lost.is_empty() {
                    for &(l, u, why) in &lost {
                        books.unacked.remove(&l);
                        lose(&mut live, failed, u, [(l, why)]);
                    }
                    if must_stop(s, &live) {
                        break;
                    }
                }
            }
        }
        // A run that reached its end waits a moment for the last acknowledgements and writes
        // what came; one stopped early (a failure, a signal, a divergence) keeps its complete
        // steps only, as in lockstep.
        let reached_end = books.ticked == steps && !interrupted && run_log.diverged().is_none();
        if reached_end {
            books.grace_period(ports, run_log, view, &live, s.run.ts_s)?;
        }
        books.flush(run_log, u64::MAX, robots_in(&live), reached_end)?;
        // Steps completed = ticks issued; what was recorded for them is in the records.
        Ok(Ending::new(books.ticked, interrupted, books.late))
    }
}

/// The real-time loop's books: the ticks issued, the steps written, the rows that arrived for
/// steps not yet written, the acknowledgements that came late, and each live participant's
/// first step not yet acknowledged.
struct Books {
    t0: Instant,
    ts: Duration,
    ticked: u64,
    written: u64,
    late: u64,
    pending: BTreeMap<u64, Vec<StepRecord>>,
    unacked: BTreeMap<RobotId, u64>,
}

impl Books {
    /// Nothing ticked yet, for the participants in `live`, a tick every `ts`.
    fn new(ts: Duration, live: &BTreeSet<RobotId>) -> Self {
        Self {
            t0: Instant::now(),
            ts,
            ticked: 0,
            written: 0,
            late: 0,
            pending: BTreeMap::new(),
            unacked: live.iter().map(|&l| (l, 0)).collect(),
        }
    }

    /// When step `u` is due (`u` is at most `limits::MAX_STEPS`, `ts` at most a day: the
    /// product fits a `Duration`).
    fn due(&self, u: u64) -> Instant {
        self.t0 + self.ts * u32::try_from(u).unwrap_or(u32::MAX)
    }

    /// The participants whose first unacknowledged step was ticked more than `deadline`
    /// before `now`, with that step.
    fn overdue(&self, now: Instant, deadline: Duration) -> Vec<(RobotId, u64)> {
        self.unacked
            .iter()
            .filter(|&(_, &u)| u < self.ticked && now > self.due(u) + deadline)
            .map(|(&l, &u)| (l, u))
            .collect()
    }

    /// Drains the telemetry: each acknowledgement moves its sender's first unacknowledged
    /// step on; the rows of live robots for steps not yet written go to `pending`; those that
    /// came after the next tick are counted late.
    fn take_telemetry(
        &mut self,
        ports: &Ports,
        view: &mut live::LiveView,
        ts_s: f64,
        live: &BTreeSet<RobotId>,
    ) -> Result<()> {
        for t in ports.telemetry()? {
            let l = RobotId(t.robot);
            if t.step + 1 < self.ticked {
                self.late += 1;
                view.late(t.robot);
                tracing::debug!(
                    robot = t.robot,
                    step = t.step,
                    ticked = self.ticked,
                    "late acknowledgement"
                );
            }
            if let Some(u) = self.unacked.get_mut(&l) {
                *u = (*u).max(t.step + 1);
            }
            if t.step >= self.written && is_robot(l) && live.contains(&l) {
                view.observe(&t);
                self.pending
                    .entry(t.step)
                    .or_default()
                    .push(t.to_record(ts_s));
            }
        }
        Ok(())
    }

    /// Writes, in order, the pending steps that have all `live` robots' rows, or, with
    /// `force`, every step before `upto` with what arrived.
    fn flush(&mut self, run_log: &mut RunLog, upto: u64, live: usize, force: bool) -> Result<()> {
        while let Some((&k, rows)) = self.pending.first_key_value() {
            if !(rows.len() >= live || (force && k < upto)) {
                break;
            }
            let mut rows = self.pending.pop_first().expect("non-empty").1;
            rows.sort_by_key(|r| r.robot);
            run_log.step(&rows).context("writing trajectory.csv")?;
            self.written += 1;
        }
        Ok(())
    }

    /// The grace period for the last acknowledgements (a second and two steps): records the
    /// steps that complete in it.
    fn grace_period(
        &mut self,
        ports: &Ports,
        run_log: &mut RunLog,
        view: &mut live::LiveView,
        live: &BTreeSet<RobotId>,
        ts_s: f64,
    ) -> Result<()> {
        let end = Instant::now() + Duration::from_secs(1) + 2 * self.ts;
        while Instant::now() < end && self.written + (self.pending.len() as u64) <= self.ticked {
            wire::wait(&ports.telemetry_ev, Duration::from_millis(10))?;
            self.take_telemetry(ports, view, ts_s, live)?;
            self.flush(run_log, 0, robots_in(live), false)?;
            if self.written >= self.ticked {
                break;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn args_round_trip_through_the_command_line() {
        let mut a = Args {
            prefix: "sc_run_7".into(),
            scenario: "runs/a b/scenario.toml".into(),
            out: "runs/a b".into(),
            realtime: false,
            steps: None,
            no_record: false,
            progress: false,
            attack: None,
            key_file: "runs/a b/keys/run.key".into(),
            recorder: false,
        };
        let back =
            |a: &Args| Args::parse_from(std::iter::once("coordinator".into()).chain(a.to_args()));
        assert_eq!(back(&a), a);
        a.realtime = true;
        a.steps = Some(40);
        a.no_record = true;
        a.progress = true;
        a.attack = Some("attacks/spoof.toml".into());
        a.recorder = true;
        assert_eq!(back(&a), a);
    }
}
