//! `launch top`: a live view of a running run. It attaches read-only to the coordinator's
//! `monitor` channel (a few snapshots a second, lossy: the run never waits for a view) and
//! shows per robot its step, consensus error, the MPC's last status and solve, alarms,
//! refused samples by reason and late acknowledgements; for the run, the steps done, rounds per
//! second and the attacks active. Full screen on a terminal (ratatui), text frames otherwise.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::collections::VecDeque;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::io::exit::BadInput;
use common::security::auth::{ControlKey, RunKey, Signer};
use common::trace::flags;
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Cell, Paragraph, Row, Table};
use ratatui::Frame;
use wire::{Monitor, NO_STEP};

/// Arguments of `launch top`.
#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("run").required(true).args(["dir", "prefix"])))]
pub struct TopArgs {
    /// The directory of a run going on (`launch run --out DIR`): its `prefix` names the run's
    /// services, its `keys/run.key` (there while the run lasts) lets the view check the
    /// snapshots.
    dir: Option<PathBuf>,
    /// The run's iceoryx2 prefix instead (`launch run --prefix P`); the snapshots are shown
    /// unchecked unless `--key-file` gives the run's key.
    #[arg(long)]
    prefix: Option<String>,
    /// The run's key (32 bytes) to check the snapshots with, instead of the run directory's.
    #[arg(long, value_name = "FILE")]
    key_file: Option<PathBuf>,
    /// Refresh period in milliseconds.
    #[arg(long, default_value_t = 250, value_parser = clap::value_parser!(u64).range(20..=10_000))]
    refresh_ms: u64,
    /// How long to wait for the run to start (seconds, at most a day).
    #[arg(long, default_value = "30", value_parser = common::limits::parse_seconds)]
    wait_s: Duration,
    /// Print text frames on stdout, one per new snapshot, instead of the full-screen view (the
    /// default when stdout is not a terminal).
    #[arg(long)]
    batch: bool,
}

/// Where the run is, and the key that checks its snapshots.
struct Target {
    prefix: String,
    key: Option<ControlKey>,
    label: String,
}

impl Target {
    fn of(a: &TopArgs) -> Result<Self> {
        let given_key = a.key_file.as_deref().map(coordinator_key).transpose()?;
        let Some(dir) = &a.dir else {
            let prefix = a.prefix.clone().expect("clap: dir or prefix");
            wire::valid_prefix(&prefix).map_err(|e| BadInput(format!("--prefix: {e}")))?;
            return Ok(Self {
                label: format!("prefix {prefix}"),
                prefix,
                key: given_key,
            });
        };
        crate::rundir::remove_stale_keys(dir)?;
        // A view started with (or before) its run waits for the launcher to write the prefix
        // and the keys.
        let path = dir.join("prefix");
        let key_path = dir.join(common::io::keys::KEY_DIR).join("run.key");
        let t0 = Instant::now();
        let prefix = loop {
            match std::fs::read_to_string(&path) {
                Ok(p) if given_key.is_some() || key_path.exists() => break p,
                Err(e) if t0.elapsed() > a.wait_s => bail!(BadInput(format!(
                    "{}: {e}: no run over processes appeared in {} within {} s",
                    path.display(),
                    dir.display(),
                    a.wait_s.as_secs_f64()
                ))),
                _ if t0.elapsed() > a.wait_s => bail!(BadInput(format!(
                    "{}: no key: the run in {} is not going on",
                    key_path.display(),
                    dir.display()
                ))),
                _ => std::thread::sleep(Duration::from_millis(20)),
            }
        };
        if finished(dir) {
            bail!(BadInput(format!(
                "the run in {} has ended (summary.json says finished)",
                dir.display()
            )));
        }
        let prefix = prefix.trim().to_string();
        wire::valid_prefix(&prefix).map_err(|e| BadInput(format!("{}: {e}", path.display())))?;
        let key = match given_key {
            Some(k) => k,
            None => coordinator_key(&key_path)?,
        };
        Ok(Self {
            prefix,
            key: Some(key),
            label: dir.display().to_string(),
        })
    }
}

/// The coordinator's key, derived from the run key in `path`.
fn coordinator_key(path: &Path) -> Result<ControlKey> {
    let run = RunKey::from_bytes(common::io::keys::read(path)?);
    Ok(run.control_key(Signer::Coordinator))
}

/// True if `dir/summary.json` is a finished run's.
fn finished(dir: &Path) -> bool {
    std::fs::read(dir.join("summary.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|s| s["run"]["finished"] == true)
}

/// What the view knows of the run: each robot's last entry, recent progress, and what it
/// refused.
#[derive(Debug)]
pub struct RunView {
    label: String,
    checked: bool,
    robots: Vec<Option<Monitor>>,
    /// `(elapsed_us, steps_done)` of the snapshots of the last [`RATE_WINDOW_US`].
    recent: VecDeque<(u64, u64)>,
    /// Snapshots whose tag did not verify.
    refused: u64,
    /// When the first snapshot was refused, as long as none has verified: a view whose every
    /// snapshot is refused holds the wrong key.
    refused_since: Option<Instant>,
    /// A snapshot has verified.
    verified: bool,
}

/// The span over which rounds per second are measured (us of the coordinator's clock).
const RATE_WINDOW_US: u64 = 2_000_000;

impl RunView {
    /// An empty view of the run `label`; `checked` if its snapshots' tags are verified.
    pub fn new(label: &str, checked: bool) -> Self {
        Self {
            label: label.to_string(),
            checked,
            robots: Vec::new(),
            recent: VecDeque::new(),
            refused: 0,
            refused_since: None,
            verified: false,
        }
    }

    /// Takes one robot's entry of a snapshot.
    pub fn take(&mut self, m: Monitor) {
        let l = m.robot as usize;
        if l >= m.robots as usize {
            self.refused += 1;
            return;
        }
        self.robots.resize(m.robots as usize, None);
        if self.recent.back().is_none_or(|&(t, _)| m.elapsed_us > t) {
            self.recent.push_back((m.elapsed_us, m.steps_done));
            // Keep the window's span, and always two snapshots to measure between.
            while self.recent.len() > 2 && self.recent[1].0 + RATE_WINDOW_US < m.elapsed_us {
                self.recent.pop_front();
            }
        }
        self.robots[l] = Some(m);
        self.verified = true;
    }

    /// Counts a snapshot refused (its tag did not verify).
    pub fn refuse(&mut self) {
        self.refused += 1;
        if !self.verified {
            self.refused_since.get_or_insert_with(Instant::now);
        }
    }

    /// True if every snapshot for `patience` (and at least one) was refused: the key is not
    /// the run's.
    fn wrong_key(&self, patience: Duration) -> bool {
        !self.verified && self.refused_since.is_some_and(|t| t.elapsed() >= patience)
    }

    /// The newest entry of any robot (the run's progress).
    fn latest(&self) -> Option<&Monitor> {
        self.robots.iter().flatten().max_by_key(|m| m.snapshot)
    }

    /// Steps per second over the last snapshots, by the coordinator's clock.
    pub fn rounds_per_s(&self) -> Option<f64> {
        let (&(t0, s0), &(t1, s1)) = (self.recent.front()?, self.recent.back()?);
        (t1 > t0).then(|| s1.saturating_sub(s0) as f64 / ((t1 - t0) as f64 * 1e-6))
    }

    /// True once any entry of the run's last snapshot arrived.
    pub fn ended(&self) -> bool {
        self.robots.iter().flatten().any(|m| m.ended == 1)
    }

    /// The coordinator's pid, once a snapshot arrived.
    fn coordinator(&self) -> Option<u32> {
        self.latest().map(|m| m.coordinator_pid)
    }

    /// The attacks active now: `kind on robot`.
    pub fn attacks(&self) -> Vec<String> {
        let kinds = common::io::script::KINDS;
        self.robots
            .iter()
            .flatten()
            .flat_map(|m| {
                (0..32)
                    .filter(move |b| m.attacks >> b & 1 == 1)
                    .map(move |b| {
                        let kind = kinds.get(b).copied().unwrap_or("?");
                        format!("{kind} on {}", m.robot + 1)
                    })
            })
            .collect()
    }

    /// The run's lines above the table.
    fn heading(&self) -> Vec<Line<'static>> {
        let check = if self.checked {
            "snapshots checked"
        } else {
            "snapshots unchecked"
        };
        let refused = if self.refused > 0 {
            format!(", {} refused", self.refused)
        } else {
            String::new()
        };
        let mut lines = vec![
            Line::from(format!("launch top: {} ({check}{refused})", self.label))
                .style(Style::new().add_modifier(Modifier::BOLD)),
        ];
        let Some(m) = self.latest() else {
            lines.push(Line::from("waiting for the run's first snapshot"));
            return lines;
        };
        let mode = if m.realtime == 1 {
            "real time"
        } else {
            "lockstep"
        };
        let rate = self
            .rounds_per_s()
            .map_or("-".to_string(), |r| format!("{r:.0}"));
        let state = if self.ended() { " | run ended" } else { "" };
        lines.push(Line::from(format!(
            "{mode} | step {} / {} ({:.0}%) | {rate} rounds/s | {:.1} s{state}",
            m.steps_done,
            m.steps,
            100.0 * m.steps_done as f64 / m.steps.max(1) as f64,
            m.elapsed_us as f64 * 1e-6,
        )));
        let attacks = self.attacks();
        lines.push(Line::from(if attacks.is_empty() {
            "attacks active: none".to_string()
        } else {
            format!("attacks active: {}", attacks.join(", "))
        }));
        lines
    }
}

/// Column titles of the robots' table.
const COLUMNS: [&str; 11] = [
    "robot",
    "step",
    "d1",
    "d2",
    "MPC",
    "solve ms",
    "solves",
    "alarms",
    "denied",
    "late",
    "refused by reason",
];

/// One robot's row of the table.
fn robot_row(m: &Monitor) -> Row<'static> {
    let num = |x: f64| {
        if x.is_finite() {
            format!("{x:+.4}")
        } else {
            "-".into()
        }
    };
    let (step, d) = if m.step == NO_STEP {
        ("-".to_string(), [f64::NAN; 2])
    } else {
        (m.step.to_string(), m.d)
    };
    let solve = if m.solves > 0 {
        format!("{:.2}", m.solve_us as f64 / 1000.0)
    } else {
        "-".into()
    };
    let refused: Vec<String> = wire::refusal_names()
        .iter()
        .zip(m.refused)
        .filter(|(_, n)| *n > 0)
        .map(|(name, n)| format!("{name} {n}"))
        .collect();
    let alarms = format!(
        "{}/{}",
        m.flagged(flags::MEASUREMENT_ALARM),
        m.flagged(flags::SAMPLE_ALARM)
    );
    let warn = Style::new().fg(Color::Yellow);
    let alarm_style = if alarms == "0/0" { Style::new() } else { warn };
    let robot = if m.live == 1 {
        Cell::from((m.robot + 1).to_string())
    } else {
        Cell::from(format!("{} failed", m.robot + 1)).style(Style::new().fg(Color::Red))
    };
    Row::new(vec![
        robot,
        Cell::from(step),
        Cell::from(num(d[0])),
        Cell::from(num(d[1])),
        Cell::from(format!("{:?}", m.status())),
        Cell::from(solve),
        Cell::from(format!("{}/{}", m.solves, m.solve_failures)),
        Cell::from(alarms).style(alarm_style),
        Cell::from(m.flagged(flags::MEASUREMENT_MISSING).to_string()),
        Cell::from(m.late_acks.to_string()),
        Cell::from(refused.join(" ")).style(if refused.is_empty() {
            Style::new()
        } else {
            warn
        }),
    ])
}

/// Draws the view: the run's lines, the robots' table, the keys.
pub fn draw(f: &mut Frame, v: &RunView) {
    let heading = v.heading();
    let [top, table, keys] = Layout::vertical([
        Constraint::Length(heading.len() as u16 + 1),
        Constraint::Min(2),
        Constraint::Length(2),
    ])
    .areas(f.area());
    f.render_widget(Paragraph::new(heading), top);
    let widths = [8, 6, 8, 8, 8, 8, 7, 7, 6, 5, 30].map(Constraint::Length);
    let mut widths = widths.to_vec();
    widths[10] = Constraint::Min(17);
    let rows: Vec<Row> = v.robots.iter().flatten().map(robot_row).collect();
    let t = Table::new(rows, widths)
        .header(Row::new(COLUMNS).style(Style::new().add_modifier(Modifier::REVERSED)))
        .column_spacing(1);
    f.render_widget(t, table);
    let note = "alarms: measurement/sample steps | denied: steps without a measurement | \
                solves: attempted/failed\nq: quit";
    f.render_widget(Paragraph::new(note), keys);
}

/// The view as text, `width` columns wide and as tall as it needs.
pub fn frame_text(v: &RunView, width: u16) -> String {
    let height = v.heading().len() as u16 + 1 + 1 + v.robots.len().max(1) as u16 + 2;
    let mut t = ratatui::Terminal::new(ratatui::backend::TestBackend::new(width, height))
        .expect("a test backend never fails");
    t.draw(|f| draw(f, v)).expect("a test backend never fails");
    let buf = t.backend().buffer();
    let w = buf.area.width as usize;
    buf.content()
        .chunks(w)
        .map(|row| {
            let line: String = row.iter().map(|c| c.symbol()).collect();
            line.trim_end().to_string()
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The monitor channel's subscriber, once the run is there.
struct Attached {
    _node: wire::IpcNode,
    sub: wire::SubscriberOf<Monitor>,
    /// The coordinator's key, to check the snapshots with.
    key: Option<ControlKey>,
}

/// Waits up to `wait` for the run's monitor channel and subscribes.
fn attach(t: Target, wait: Duration, stop: &AtomicBool) -> Result<Option<Attached>> {
    let prefix = &t.prefix;
    wire::quiet_logging();
    let t0 = Instant::now();
    loop {
        if wire::monitor_exists(prefix)? {
            let node = wire::create_node(prefix, &format!("top-{}", std::process::id()))?;
            // Gone again between the two looks: the run has just ended.
            let Some(f) = wire::open_monitor(&node)? else {
                bail!("the run with prefix {prefix} ended as the view attached");
            };
            let sub = wire::subscriber(&f, "monitor", 0)?;
            return Ok(Some(Attached {
                _node: node,
                sub,
                key: t.key,
            }));
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        if t0.elapsed() > wait {
            bail!(BadInput(format!(
                "no run with prefix {prefix} started within {} s",
                wait.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// How a view ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ending {
    /// The run's last snapshot arrived.
    RunEnded,
    /// The coordinator is gone without one.
    CoordinatorGone,
    /// `q` pressed.
    Quit,
    /// Ctrl-C or a signal.
    Interrupted,
}

impl Ending {
    fn code(self) -> ExitCode {
        match self {
            Ending::RunEnded | Ending::Quit => ExitCode::SUCCESS,
            Ending::CoordinatorGone => ExitCode::FAILURE,
            Ending::Interrupted => ExitCode::from(common::io::exit::INTERRUPTED),
        }
    }
}

impl Attached {
    /// Takes the snapshots waiting; true if any arrived.
    fn poll(&self, v: &mut RunView) -> Result<bool> {
        let got = wire::drain(&self.sub)?;
        let any = !got.is_empty();
        for m in got {
            if self.key.as_ref().is_none_or(|k| wire::verify(&m, k)) {
                v.take(m);
            } else {
                v.refuse();
            }
        }
        // Snapshots come five times a second: a second of refusals is no accident.
        if v.wrong_key(Duration::from_secs(1)) {
            bail!(BadInput(format!(
                "{}: {} snapshots, none of which verifies under the key given: it is not this \
                 run's key",
                v.label, v.refused
            )));
        }
        Ok(any)
    }
}

/// Why the view should stop now, if it should: the run ended or its coordinator is gone.
fn run_over(v: &RunView) -> Option<Ending> {
    if v.ended() {
        Some(Ending::RunEnded)
    } else if v.coordinator().is_some_and(|pid| !wire::process_alive(pid)) {
        Some(Ending::CoordinatorGone)
    } else {
        None
    }
}

/// Runs `launch top`.
pub fn run(a: TopArgs) -> Result<ExitCode> {
    let stop = wire::stop_on_signals()?;
    let target = Target::of(&a)?;
    let refresh = Duration::from_millis(a.refresh_ms);
    let mut v = RunView::new(&target.label, target.key.is_some());
    let prefix = target.prefix.clone();
    let Some(at) = attach(target, a.wait_s, &stop)? else {
        return Ok(Ending::Interrupted.code());
    };
    let ending = if a.batch || !std::io::stdout().is_terminal() {
        batch(&at, &mut v, refresh, &stop)
    } else {
        interactive(&at, &mut v, refresh, &stop)
    };
    drop(at);
    // A launcher that ended its run while this view was attached left the run's shared memory
    // to the last node; with none of the run's nodes alive, that is this view.
    let _ = wire::remove_leftovers(&prefix);
    let ending = ending?;
    if ending == Ending::CoordinatorGone {
        eprintln!("launch top: the run's coordinator is gone without a last snapshot");
    }
    Ok(ending.code())
}

/// Text frames on stdout, one per refresh that brought a snapshot.
fn batch(at: &Attached, v: &mut RunView, refresh: Duration, stop: &AtomicBool) -> Result<Ending> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    loop {
        if at.poll(v)? {
            // A reader that went away (`| head`) ends the view, not in a panic.
            if writeln!(out, "{}\n", frame_text(v, 120)).is_err() {
                return Ok(Ending::Quit);
            }
            let _ = out.flush();
        }
        if let Some(e) = run_over(v) {
            return Ok(e);
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(Ending::Interrupted);
        }
        std::thread::sleep(refresh);
    }
}

/// The full-screen view until the run ends, `q` or Ctrl-C; the last frame stays on the
/// terminal after.
fn interactive(
    at: &Attached,
    v: &mut RunView,
    refresh: Duration,
    stop: &AtomicBool,
) -> Result<Ending> {
    let mut terminal = ratatui::try_init().context("opening the terminal")?;
    let outcome = (|| -> Result<Ending> {
        loop {
            at.poll(v)?;
            terminal.draw(|f| draw(f, v)).context("drawing")?;
            if let Some(e) = run_over(v) {
                return Ok(e);
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(Ending::Interrupted);
            }
            if let Some(e) = key_pressed(refresh)? {
                return Ok(e);
            }
        }
    })();
    ratatui::restore();
    println!(
        "{}",
        frame_text(v, terminal.size().map_or(120, |s| s.width))
    );
    outcome
}

/// Waits up to `timeout` for a key: `q` or Esc quits, Ctrl-C interrupts.
fn key_pressed(timeout: Duration) -> Result<Option<Ending>> {
    use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
    let t0 = Instant::now();
    while let Some(left) = timeout.checked_sub(t0.elapsed()) {
        if !event::poll(left).context("reading the terminal")? {
            break;
        }
        if let Event::Key(k) = event::read().context("reading the terminal")? {
            if k.kind != KeyEventKind::Press {
                continue;
            }
            match k.code {
                KeyCode::Char('q') | KeyCode::Esc => return Ok(Some(Ending::Quit)),
                KeyCode::Char('c') if k.modifiers.contains(KeyModifiers::CONTROL) => {
                    return Ok(Some(Ending::Interrupted))
                }
                _ => {}
            }
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::RobotId;

    /// Snapshot `n` of a 4-robot, 100-step run at `elapsed_s`, `done` steps in.
    fn snapshot(n: u64, elapsed_s: f64, done: u64) -> Vec<Monitor> {
        (0..4)
            .map(|l| Monitor {
                snapshot: n,
                steps_done: done,
                elapsed_us: (elapsed_s * 1e6) as u64,
                ..Monitor::new(RobotId(l), 4, 100, false)
            })
            .collect()
    }

    #[test]
    fn a_view_shows_every_robot_the_progress_the_rate_and_the_attacks() {
        let mut v = RunView::new("runs/x", true);
        assert!(frame_text(&v, 100).contains("waiting for the run's first snapshot"));
        for m in snapshot(1, 1.0, 30) {
            v.take(m);
        }
        assert_eq!(v.rounds_per_s(), None, "one snapshot: nothing to measure");
        let bias = common::io::script::KINDS
            .iter()
            .position(|k| *k == "sensor_bias")
            .unwrap();
        let mut s2 = snapshot(2, 1.5, 40);
        s2[0].step = 39;
        s2[0].d = [0.25, -1.5];
        s2[1].attacks = 1 << bias;
        s2[2].refused[common::security::sample::Rejection::BadTag as usize] = 3;
        s2[2].flag_steps[flags::SAMPLE_IMPLAUSIBLE.trailing_zeros() as usize] = 2;
        s2[3].live = 0;
        for m in s2 {
            v.take(m);
        }
        // (40 - 30) steps in 0.5 s.
        assert_eq!(v.rounds_per_s(), Some(20.0));
        assert_eq!(v.attacks(), ["sensor_bias on 2"]);
        let text = frame_text(&v, 110);
        assert!(
            text.contains("lockstep | step 40 / 100 (40%) | 20 rounds/s | 1.5 s"),
            "{text}"
        );
        assert!(text.contains("attacks active: sensor_bias on 2"), "{text}");
        let row = |n: &str| {
            text.lines()
                .find(|l| l.split_whitespace().next() == Some(n))
                .unwrap_or_else(|| panic!("no row {n} in\n{text}"))
                .to_string()
        };
        assert!(
            row("1").contains("39") && row("1").contains("+0.2500") && row("1").contains("-1.5000")
        );
        assert!(
            row("2").starts_with("2        -"),
            "no row yet: {}",
            row("2")
        );
        assert!(
            row("3").contains("0/2") && row("3").ends_with("bad_tag 3"),
            "{}",
            row("3")
        );
        assert!(row("4").starts_with("4 failed"));
        assert!(!v.ended());
        // Sparse snapshots: the rate is measured between the last two at least.
        for m in snapshot(3, 4.0, 90) {
            v.take(m);
        }
        assert_eq!(v.rounds_per_s(), Some(20.0), "(90 - 40) steps in 2.5 s");
        let mut last = snapshot(4, 4.5, 100);
        last[0].ended = 1;
        for m in last {
            v.take(m);
        }
        assert!(v.ended() && frame_text(&v, 110).contains("| run ended"));
    }

    #[test]
    fn a_view_refuses_entries_it_cannot_place() {
        let mut v = RunView::new("p", false);
        let mut m = snapshot(1, 1.0, 1)[0];
        m.robot = 4;
        v.take(m);
        v.refuse();
        assert_eq!(v.refused, 2);
        let text = frame_text(&v, 100);
        assert!(text.contains("snapshots unchecked, 2 refused"), "{text}");
    }
}
