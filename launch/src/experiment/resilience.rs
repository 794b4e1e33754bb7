//! W-MSR at scale: swarms of 16 and 64 robots with `F = 1, 2, 3` Byzantine insiders (offset,
//! random, equivocating), on a graph where W-MSR with `F` is shown to work (`robust:(2F+1)`)
//! and on one where it is not (`robust:(F+1)`, whose last robot hears exactly `F + 1`), with
//! and without the filter, beside the same runs without attack.
//!
//! The two properties of resilient consensus, over the normal robots (all but the insiders):
//! agreement (their final spread: the largest position spread over the last second) and
//! safety (their positions stay in the hull of their own initial positions; the table gives
//! the largest distance outside it and in how many runs it was 0).
//!
//! Only the filter stands between the insiders and the others: the plausibility and
//! consistency guards are off in every case (authentication stays on; insiders tag their lies
//! correctly). In an ensemble, member `k` runs on its own graph (the swarm generator's seed
//! moved by `k`: its own edges, initial states and `x_e`) with its own insiders, drawn from a
//! seed of `(N, F, k)`; members of the same index share both in every case of a cell, so the
//! cases stay paired. On the graph where W-MSR is not shown to work the insiders are also
//! placed where the robustness check's violation of the member's graph puts them (the worst
//! case the theory names). They lie from 2 s to the end.

use anyhow::{Context, Result};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use std::path::Path;

use common::eval::stats::Estimate;
use common::io::scenario::Scenario;
use common::io::swarm::{SwarmSpec, TopologySpec};

use super::verdicts::{Comparison, Family, Side};
use super::{cell, Case, Ctx, Member, MemberVariant, Report};
use common::eval::compare::{Method, DEFAULT_MARGIN};

/// The insider kinds (each an example script's kind, here with `F` robots and a long window).
const KINDS: [&str; 3] = ["insider_offset", "insider_random", "insider_equivocate"];
/// Swarm sizes, unless `--robots` names one.
const SIZES: [usize; 2] = [16, 64];
/// Insiders tolerated by W-MSR (its `F`) and present.
const FAULTS: [usize; 3] = [1, 2, 3];
/// The insiders lie from this time on (s).
const FROM_S: f64 = 2.0;
/// The spread is taken over this last stretch of the run (s).
const TAIL_S: f64 = 1.0;
/// Guards off in every case: only W-MSR filters.
const GUARDS_OFF: [&str; 2] = ["security.plausibility=false", "security.consistency=false"];

/// One `(N, F, topology, placement)` cell of the design, whose cases are the clean run and
/// each kind, each without and with W-MSR.
struct Block {
    robots: usize,
    f: usize,
    topology: TopologySpec,
    /// Member `k`'s graph and insiders (one entry without an ensemble).
    members: Vec<Placement>,
    /// How the insiders were chosen.
    placement: String,
    /// The check's answers on the members' graphs, in a few words.
    shown: String,
}

/// One member's graph and insiders.
#[derive(Debug, Clone)]
struct Placement {
    swarm: SwarmSpec,
    /// 0-based, sorted.
    insiders: Vec<usize>,
}

/// `f` insiders of a swarm of `n` (0-based, sorted), none of `avoid`, drawn from a seed of
/// `(n, f, k)` for member `k`.
fn insiders(n: usize, f: usize, avoid: &[usize], k: usize) -> Vec<usize> {
    let seed = (1000 * n as u64 + f as u64).wrapping_add(1_000_003 * k as u64);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut chosen = Vec::new();
    while chosen.len() < f.min(n.saturating_sub(avoid.len())) {
        let c = rng.random_range(0..n);
        if !chosen.contains(&c) && !avoid.contains(&c) {
            chosen.push(c);
        }
    }
    chosen.sort_unstable();
    chosen
}

/// The attack script of `kind` with every insider lying from [`FROM_S`] to the end.
fn script_text(kind: &str, insiders: &[usize]) -> String {
    let mut text = format!("# {kind}: robots {insiders:?} (0-based) lie from {FROM_S} s on.\n");
    for (i, robot) in insiders.iter().enumerate() {
        text += &format!(
            "[[event]]\nkind = \"{kind}\"\nrobot = {}\nfrom = \"{FROM_S}s\"\n",
            robot + 1
        );
        text += match kind {
            "insider_random" => "std = [1.0, 2.0]\n",
            _ => "offset = [1.5, 0.0]\n",
        };
        if kind == "insider_random" {
            text += &format!("seed = {}\n", 31 + i);
        }
    }
    text
}

/// The normal robots' agreement and safety in one run.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    /// Largest spread of their positions over the last [`TAIL_S`].
    spread: f64,
    /// Largest distance of a position outside the hull of their initial positions.
    excursion: f64,
}

fn outcome(m: &Member, insiders: &[usize]) -> Result<Outcome> {
    let s = Scenario::load(&m.dir.join("scenario.toml"), &[])
        .with_context(|| format!("the scenario of {}", m.dir.display()))?;
    let normal = |robot: usize| !insiders.contains(&robot);
    let (lo, hi) = s
        .run
        .initial_states
        .iter()
        .enumerate()
        .filter(|(l, _)| normal(*l))
        .fold((f64::MAX, f64::MIN), |(lo, hi), (_, x)| {
            (lo.min(x[0]), hi.max(x[0]))
        });
    let last = m.rows.iter().map(|r| r.step).max().unwrap_or(0);
    let tail = last.saturating_sub((TAIL_S / m.ts_s).round() as u64);
    let mut spread = 0.0f64;
    let mut excursion = 0.0f64;
    for step in tail..=last {
        let xs = m
            .rows
            .iter()
            .filter(|r| r.step == step && normal(r.robot))
            .map(|r| r.x[0]);
        let (a, b) = xs.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
        spread = spread.max(b - a);
    }
    for r in m.rows.iter().filter(|r| normal(r.robot)) {
        let x = r.x[0];
        // A NaN position is as far outside as it gets.
        let out = if x.is_finite() {
            (lo - x).max(x - hi).max(0.0)
        } else {
            f64::INFINITY
        };
        excursion = excursion.max(out);
    }
    Ok(Outcome { spread, excursion })
}

/// The design's blocks: every size and `F`, on the graph where W-MSR is shown to work and on
/// the one where it is not, with the insiders drawn at random on both and, on the second, also
/// placed where the check's violation puts them (its faulty robots, then drawn ones outside
/// its first set), each member on its own graph.
fn blocks(ctx: &Ctx<'_>) -> Result<Vec<Block>> {
    use common::math::robustness::Resilience;
    let sizes: Vec<usize> = match ctx.args.swarm.robots {
        Some(n) => vec![n as usize],
        None => SIZES.to_vec(),
    };
    let mut out = Vec::new();
    for &robots in &sizes {
        for f in FAULTS {
            for r in [2 * f + 1, f + 1] {
                let topology = TopologySpec::Robust(r);
                let mut drawn = Vec::new();
                let mut worst = Vec::new();
                let mut answers = Answers::default();
                for k in 0..ctx.n() {
                    let swarm = SwarmSpec {
                        robots,
                        topology,
                        seed: ctx.args.swarm.seed.wrapping_add(k as u64),
                    };
                    let g = ctx.scenario(&swarm.overrides())?.graph()?;
                    let random = insiders(robots, f, &[], k);
                    let at = match g.resilience(f) {
                        Resilience::Robust(_) => {
                            answers.yes += 1;
                            None
                        }
                        Resilience::NotRobust { violation, .. } => {
                            answers.no += 1;
                            let mut at: Vec<usize> =
                                violation.faulty.iter().map(|l| l.index()).collect();
                            let first = violation.first.iter().map(|l| l.index());
                            let avoid: Vec<usize> = at.iter().copied().chain(first).collect();
                            at.extend(insiders(robots, f - at.len(), &avoid, k));
                            at.sort_unstable();
                            Some(at)
                        }
                        Resilience::Unknown { .. } => {
                            answers.unknown += 1;
                            None
                        }
                    };
                    worst.push(at.map(|insiders| Placement { swarm, insiders }));
                    drawn.push(Placement {
                        swarm,
                        insiders: random,
                    });
                }
                let block = |members: Vec<Placement>, placement: String| Block {
                    robots,
                    f,
                    topology,
                    members,
                    placement,
                    shown: answers.words(),
                };
                let at_violation = worst.iter().filter(|p| p.is_some()).count();
                if at_violation > 0 {
                    // A member whose graph shows no violation keeps its drawn insiders.
                    let placement = if at_violation == worst.len() {
                        "at the violation".to_string()
                    } else {
                        format!(
                            "at the violation ({at_violation} of {}; drawn in the others)",
                            worst.len()
                        )
                    };
                    let members = worst
                        .into_iter()
                        .zip(&drawn)
                        .map(|(w, d)| w.unwrap_or_else(|| d.clone()))
                        .collect();
                    out.push(block(drawn, "drawn".into()));
                    out.push(block(members, placement));
                } else {
                    out.push(block(drawn, "drawn".into()));
                }
            }
        }
    }
    Ok(out)
}

/// How many of a block's graphs the robustness check shows W-MSR to work on, and not.
#[derive(Debug, Default, Clone, Copy)]
struct Answers {
    yes: usize,
    no: usize,
    unknown: usize,
}

impl Answers {
    /// "yes", "no" or "unknown" when every graph agrees, else the counts.
    fn words(&self) -> String {
        let n = self.yes + self.no + self.unknown;
        let parts: Vec<String> = [
            ("yes", self.yes),
            ("no", self.no),
            ("unknown", self.unknown),
        ]
        .iter()
        .filter(|(_, c)| *c > 0)
        .map(|(w, c)| {
            if *c == n {
                w.to_string()
            } else {
                format!("{w} in {c} of {n}")
            }
        })
        .collect();
        parts.join(", ")
    }
}

/// The resilience experiment.
pub(super) fn resilience(ctx: &Ctx<'_>) -> Result<bool> {
    let kinds: Vec<String> = if ctx.args.kinds.is_empty() {
        KINDS.iter().map(|k| k.to_string()).collect()
    } else {
        ctx.args.kinds.clone()
    };
    let resolve_given = ctx
        .args
        .overrides
        .iter()
        .any(|o| o.starts_with("mpc.resolve"));
    let scripts = ctx.out.join("scripts");
    std::fs::create_dir_all(&scripts)?;
    let blocks = blocks(ctx)?;
    let mut cases = Vec::new();
    for b in &blocks {
        cases.extend(block_cases(b, &kinds, resolve_given, &scripts)?);
    }
    let Some(done) = ctx.run_cases(&cases)? else {
        return Ok(false);
    };
    let per_block = 2 * (1 + kinds.len());
    let mut cells = Vec::new();
    for (i, block) in blocks.iter().enumerate() {
        let kinds = std::iter::once("none").chain(kinds.iter().map(String::as_str));
        for (j, kind) in kinds.enumerate() {
            cells.push(Cell {
                block,
                kind,
                plain: &done[i * per_block + 2 * j],
                filtered: &done[i * per_block + 2 * j + 1],
            });
        }
    }
    // The final spread is a maximum over the tail: the bootstrap.
    let mut family = Family::new(
        "resilience: W-MSR against no filter (final spread)",
        DEFAULT_MARGIN,
    );
    for c in &cells {
        let b = c.block;
        let spreads = |members: &[Member]| -> Result<Vec<f64>> {
            members
                .iter()
                .map(|m| outcome(m, b.insiders_of(m)).map(|o| o.spread))
                .collect()
        };
        family.push(Comparison::new(
            &format!(
                "{} robots, F = {}, {}, insiders {}, {}",
                b.robots, b.f, b.topology, b.placement, c.kind
            ),
            "final spread",
            Method::Bootstrap,
            Side::from_values("W-MSR", c.filtered, &spreads(c.filtered)?),
            Side::from_values("no filter", c.plain, &spreads(c.plain)?),
        ));
    }
    let decided = family.decide();
    let mut rows = Vec::new();
    for (i, c) in cells.iter().enumerate() {
        rows.push(row(c, decided.words(i))?);
    }
    let header = [
        "robots",
        "F",
        "topology",
        "W-MSR shown to work",
        "insiders placed",
        "insiders",
        "spread, no filter",
        "spread, W-MSR",
        "verdict (spread)",
        "outside hull, no filter",
        "outside hull, W-MSR",
        "runs inside hull (no filter / W-MSR)",
    ];
    let mut report = Report::new(format!(
        "W-MSR with F Byzantine insiders; each run on its own graph of the named topology (the generator's seed moved by the member) with its own insiders. Spread: the largest spread of the normal robots' positions over the last {TAIL_S} s (m); outside hull: the largest distance of a normal robot's position outside the interval of the normal robots' initial positions (m). Insiders lie from {FROM_S} s on; plausibility and consistency guards off, so only the filter acts; insider kind `none` is the same case without attack. {}\n\n",
        ctx.provenance()
    ));
    report.table(&header, &rows);
    report.text("\n");
    report.family(&decided);
    report.members_of(&done);
    ctx.write("resilience", &report)?;
    Ok(true)
}

/// The cases of one block: the clean run and each insider kind, each without and with W-MSR
/// (in that order; the attack scripts are written to `scripts`).
fn block_cases(
    b: &Block,
    kinds: &[String],
    resolve_given: bool,
    scripts: &Path,
) -> Result<Vec<Case>> {
    let mut cases = Vec::new();
    let name = format!(
        "n{}-f{}-{}-{}",
        b.robots,
        b.f,
        b.topology,
        if b.placement == "drawn" {
            "drawn"
        } else {
            "violation"
        }
    )
    .replace(':', "");
    let mut sets = Vec::new();
    if !resolve_given {
        // 64 robots solving every step take minutes; the offline sets are exact too.
        sets.push("mpc.resolve=offline".into());
    }
    sets.extend(GUARDS_OFF.iter().map(|s| s.to_string()));
    sets.push(format!("security.trim={}", b.f));
    sets.push("security.require_robust=false".into());
    for kind in std::iter::once("clean").chain(kinds.iter().map(String::as_str)) {
        let mut per_member = Vec::new();
        for (k, p) in b.members.iter().enumerate() {
            let script = if kind == "clean" {
                None
            } else {
                let path = scripts.join(format!("{name}-{kind}-{k}.toml"));
                std::fs::write(&path, script_text(kind, &p.insiders))?;
                Some(path)
            };
            per_member.push(MemberVariant {
                sets: p.swarm.overrides(),
                script,
            });
        }
        for filter in [false, true] {
            let mut sets = sets.clone();
            sets.push(format!("security.resilient={filter}"));
            cases.push(Case {
                label: format!("{name}-{kind}-{}", if filter { "wmsr" } else { "plain" }),
                sets,
                script: None,
                runtime: Default::default(),
                per_member: per_member.clone(),
            });
        }
    }
    Ok(cases)
}

impl Block {
    /// The insiders of the member `m` ran with.
    fn insiders_of(&self, m: &Member) -> &[usize] {
        &self.members[m.member].insiders
    }
}

/// One row of the table: a block, an insider kind (or none) and its two cases' members.
struct Cell<'a> {
    block: &'a Block,
    kind: &'a str,
    plain: &'a [Member],
    filtered: &'a [Member],
}

/// One row: a block and an insider kind, without and with W-MSR, and the verdict on spread.
fn row(c: &Cell<'_>, verdict: String) -> Result<Vec<String>> {
    let (b, kind, plain, filtered) = (c.block, c.kind, c.plain, c.filtered);
    let outcomes = |members: &[Member]| -> Result<Vec<Outcome>> {
        members
            .iter()
            .map(|m| outcome(m, b.insiders_of(m)))
            .collect()
    };
    let (p, w) = (outcomes(plain)?, outcomes(filtered)?);
    let est =
        |o: &[Outcome], f: fn(&Outcome) -> f64| Estimate::of(&o.iter().map(f).collect::<Vec<_>>());
    let spread = |o: &Outcome| o.spread;
    let excursion = |o: &Outcome| o.excursion;
    let inside = |o: &[Outcome]| o.iter().filter(|o| o.excursion == 0.0).count();
    // One run names its insiders; an ensemble draws them per member.
    let named = match b.members.as_slice() {
        [one] => {
            let numbers: Vec<String> = one.insiders.iter().map(|l| (l + 1).to_string()).collect();
            format!("{kind} ({})", numbers.join(" "))
        }
        _ => format!("{kind} (per run)"),
    };
    Ok(vec![
        b.robots.to_string(),
        b.f.to_string(),
        b.topology.to_string(),
        b.shown.clone(),
        b.placement.clone(),
        if kind == "none" { "none".into() } else { named },
        cell(est(&p, spread), 3),
        cell(est(&w, spread), 3),
        verdict,
        cell(est(&p, excursion), 3),
        cell(est(&w, excursion), 3),
        format!("{} / {} of {}", inside(&p), inside(&w), p.len()),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn insiders_are_seeded_distinct_and_in_range() {
        for (n, f) in [(16, 1), (16, 3), (64, 2)] {
            let a = insiders(n, f, &[], 0);
            assert_eq!(a, insiders(n, f, &[], 0));
            assert_eq!(a.len(), f);
            assert!(a.windows(2).all(|w| w[0] < w[1]) && a.iter().all(|&l| l < n));
            let b = insiders(n, f, &a, 0);
            assert!(b.len() == f && b.iter().all(|l| !a.contains(l)));
        }
    }

    #[test]
    fn the_generated_scripts_load_against_their_swarm() {
        let spec = SwarmSpec {
            robots: 16,
            topology: TopologySpec::Robust(3),
            seed: 1,
        };
        let s = Scenario::paper_with(&spec.overrides()).unwrap();
        let dir = std::env::temp_dir().join(format!("resilience-scripts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for kind in KINDS {
            let path = dir.join(format!("{kind}.toml"));
            std::fs::write(&path, script_text(kind, &insiders(16, 3, &[], 0))).unwrap();
            let script = common::security::attack::AttackScript::load(
                &path,
                &s.graph().unwrap(),
                s.run.ts_s,
                s.steps(),
            )
            .unwrap();
            assert_eq!(script.events.len(), 3, "{kind}");
            assert!(script.events.iter().all(|e| e.window.to.is_none()));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
