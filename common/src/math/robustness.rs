//! Can W-MSR keep the normal robots together on a graph? A ladder of methods that scales.
//!
//! Under the F-total Byzantine model (LeBlanc, Zhang, Koutsoukos and Sundaram, "Resilient
//! asymptotic consensus in robust networks", IEEE JSAC 2013), W-MSR with parameter `F` reaches
//! resilient consensus when the graph of the normal robots is `(F + 1)`-robust. Which robots are
//! Byzantine is not known, so the condition must hold for every set `B` of at most `F` robots:
//! the graph without `B` is `(F + 1)`-robust. `r`-robust: of any two disjoint non-empty sets of
//! robots, one holds a robot with at least `r` in-neighbours outside its set.
//!
//! The condition fails exactly when there are disjoint `B`, `S1`, `S2` with `|B| <= F`, `S1` and
//! `S2` non-empty, and every robot of `S1` (of `S2`) hearing at most `F` robots outside
//! `S1 ∪ B` (`S2 ∪ B`): a [`Violation`]. [`Graph::resilience`] decides it with, in order:
//! 1. a degree condition (sufficient): a graph whose minimum in-degree is at least
//!    `floor(n/2) + r - 1` is `r`-robust (LeBlanc et al. 2013);
//! 2. robustness by construction (sufficient): the robots can be ordered so that the first
//!    `2r - 1` hear each other and every later one hears at least `r` before it; the graph is
//!    then `r`-robust (LeBlanc et al. 2013, the preferential-attachment construction of
//!    [`Graph::robust`]), and an `r`-robust graph without `s` robots is `(r - s)`-robust, so
//!    `r = 2F + 1` suffices;
//! 3. a seeded search for a violation (finds, never proves);
//! 4. the exhaustive check (exact), when its enumeration is small enough;
//! 5. a mixed-integer feasibility problem (exact; after Usevitch and Panagou, "Determining
//!    r-robustness of digraphs using mixed integer linear programming", 2018, extended by the
//!    faulty set), solved by branch and bound with a fixed node budget, so the answer is the
//!    same on every machine.
//!
//! Any violation found is checked by [`Violation::holds`] before it is reported.

use std::panic::AssertUnwindSafe;

use rand::{RngExt, SeedableRng};

use super::graph::Graph;
use crate::RobotId;

/// Masks enumerated by the exhaustive check at most (sum over the faulty sets of `2^(n - |B|)`).
pub const EXHAUSTIVE_MASKS: u64 = 1 << 22;
/// Branch-and-bound nodes the mixed-integer check may use.
pub const MILP_NODES: u64 = 3000;
/// The mixed-integer check is tried up to this many robots (at 32 its node budget takes about
/// a second; at 64 about 17 s, and it does not decide).
pub const MILP_ROBOTS: usize = 32;
/// Random rounds of the violation search (after one deterministic pass over the robots).
pub const SEARCH_ROUNDS: usize = 400;
/// The search's seed: fixed, so that an answer is the same every time.
const SEARCH_SEED: u64 = 0x005e_ed0f_b12a;

/// Robots that turn Byzantine and two sets that W-MSR cannot pull together.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Violation {
    /// `B`: at most `F` robots.
    pub faulty: Vec<RobotId>,
    /// `S1`: every robot of it hears at most `F` normal robots outside it.
    pub first: Vec<RobotId>,
    /// `S2`: likewise, disjoint from `S1`.
    pub second: Vec<RobotId>,
}

/// How an answer was reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// `F = 0`: no robot is faulty, nothing to check.
    Trivial,
    /// The minimum in-degree condition.
    DegreeCondition,
    /// An ordering that builds the graph from a complete core.
    Construction,
    /// The seeded search for a violation.
    Search,
    /// Every faulty set and every pair of sets.
    Exhaustive,
    /// The mixed-integer feasibility problem.
    Milp,
}

/// The answer of [`Graph::resilience`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Resilience {
    /// W-MSR with this `F` works whichever `F` robots turn Byzantine.
    Robust(Method),
    /// It does not: the violation shows why.
    NotRobust {
        violation: Violation,
        found_by: Method,
    },
    /// Neither could be shown; what was tried, one entry per method.
    Unknown { tried: Vec<String> },
}

/// One method of the ladder.
type Check = fn(&Graph, usize) -> Verdict;

/// What one method says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// Robust, proved.
    Robust,
    /// A checked violation.
    Violated(Violation),
    /// Undecided, and why.
    Undecided(String),
}

impl Method {
    /// A short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            Method::Trivial => "F = 0",
            Method::DegreeCondition => "minimum in-degree condition",
            Method::Construction => "robust by construction",
            Method::Search => "seeded search",
            Method::Exhaustive => "exhaustive check",
            Method::Milp => "mixed-integer check",
        }
    }
}

/// In-neighbour lists by index.
fn in_lists(g: &Graph) -> Vec<Vec<usize>> {
    (0..g.robots())
        .map(|l| {
            g.in_neighbours(RobotId::from_index(l))
                .iter()
                .map(|m| m.index())
                .collect()
        })
        .collect()
}

/// In-neighbours of `i` neither in `set` nor in `faulty`.
fn outside(ins: &[usize], set: &[bool], faulty: &[bool]) -> usize {
    ins.iter().filter(|&&m| !set[m] && !faulty[m]).count()
}

/// The largest subset of `start` whose every robot hears at most `f` robots outside it and
/// `faulty` (such subsets are closed under union, so peeling finds the largest).
fn closure(lists: &[Vec<usize>], mut set: Vec<bool>, faulty: &[bool], f: usize) -> Vec<bool> {
    loop {
        let drop: Vec<usize> = (0..set.len())
            .filter(|&i| set[i] && outside(&lists[i], &set, faulty) > f)
            .collect();
        if drop.is_empty() {
            return set;
        }
        for i in drop {
            set[i] = false;
        }
    }
}

fn ids(mask: &[bool]) -> Vec<RobotId> {
    (0..mask.len())
        .filter(|&i| mask[i])
        .map(RobotId::from_index)
        .collect()
}

impl Violation {
    /// Whether this is a violation of the condition for `f` on `g` (checked from the
    /// definition, whatever method found it).
    pub fn holds(&self, g: &Graph, f: usize) -> bool {
        let n = g.robots();
        let mask = |set: &[RobotId]| {
            let mut m = vec![false; n];
            set.iter()
                .all(|r| {
                    let fresh = r.index() < n && !m[r.index()];
                    if fresh {
                        m[r.index()] = true;
                    }
                    fresh
                })
                .then_some(m)
        };
        let (Some(b), Some(s1), Some(s2)) =
            (mask(&self.faulty), mask(&self.first), mask(&self.second))
        else {
            return false;
        };
        let lists = in_lists(g);
        let stuck = |s: &[bool]| (0..n).all(|i| !s[i] || outside(&lists[i], s, &b) <= f);
        self.faulty.len() <= f
            && !self.first.is_empty()
            && !self.second.is_empty()
            && (0..n).all(|i| u8::from(b[i]) + u8::from(s1[i]) + u8::from(s2[i]) <= 1)
            && stuck(&s1)
            && stuck(&s2)
    }
}

impl Graph {
    /// Whether W-MSR with parameter `f` can keep the normal robots together whatever `f` robots
    /// turn Byzantine: the methods of the [module](self) in order, the first that decides.
    pub fn resilience(&self, f: usize) -> Resilience {
        if f == 0 {
            return Resilience::Robust(Method::Trivial);
        }
        let mut tried = Vec::new();
        let methods: [(Method, Check); 5] = [
            (Method::DegreeCondition, by_degree),
            (Method::Construction, by_construction),
            (Method::Search, by_search),
            (Method::Exhaustive, exhaustive),
            (Method::Milp, milp),
        ];
        for (method, check) in methods {
            match check(self, f) {
                Verdict::Robust => return Resilience::Robust(method),
                Verdict::Violated(violation) => {
                    return Resilience::NotRobust {
                        violation,
                        found_by: method,
                    }
                }
                Verdict::Undecided(why) => tried.push(format!("{}: {why}", method.name())),
            }
        }
        Resilience::Unknown { tried }
    }
}

/// Method 1: for every `k <= f`, the graph without `k` robots has minimum in-degree at least
/// `delta - k >= floor((n - k)/2) + f`, so it is `(f + 1)`-robust.
pub fn by_degree(g: &Graph, f: usize) -> Verdict {
    let n = g.robots();
    let delta = in_lists(g).iter().map(Vec::len).min().unwrap_or(0);
    let holds = (0..=f.min(n)).all(|k| delta >= k + (n - k) / 2 + f);
    if holds {
        Verdict::Robust
    } else {
        Verdict::Undecided(format!(
            "minimum in-degree {delta} is below floor((n - k)/2) + F + k for some k <= {f}"
        ))
    }
}

/// Method 2: peel robots that hear at least `r = 2f + 1` of the remaining ones (the one that
/// hears fewest first, ties to the highest index) until the rest hear each other and number at
/// least `2r - 1`. Success is an ordering of [`Graph::robust`]'s kind, so `g` is `r`-robust.
pub fn by_construction(g: &Graph, f: usize) -> Verdict {
    let r = 2 * f + 1;
    let lists = in_lists(g);
    let n = g.robots();
    let mut alive = vec![true; n];
    let hears_alive = |i: usize, alive: &[bool]| lists[i].iter().filter(|&&m| alive[m]).count();
    loop {
        let left: Vec<usize> = (0..n).filter(|&i| alive[i]).collect();
        if left
            .iter()
            .all(|&i| hears_alive(i, &alive) == left.len() - 1)
        {
            return if left.len() >= 2 * r - 1 {
                Verdict::Robust
            } else {
                Verdict::Undecided(format!(
                    "peeling left a complete core of {} robots, {r}-robustness needs {}",
                    left.len(),
                    2 * r - 1
                ))
            };
        }
        let next = left
            .iter()
            .copied()
            .filter(|&i| hears_alive(i, &alive) >= r)
            .min_by_key(|&i| (hears_alive(i, &alive), std::cmp::Reverse(i)));
        match next {
            Some(i) => alive[i] = false,
            None => {
                return Verdict::Undecided(format!(
                    "{} robots left, none of which hears {r} of the others, and they are not \
                     complete",
                    left.len()
                ))
            }
        }
    }
}

/// Method 3: try faulty sets and seeds for `S1`, take `S2` as the largest stuck set of the rest.
/// First each robot with its first `f` in-neighbours faulty, then [`SEARCH_ROUNDS`] seeded
/// random faulty sets and balls of radius 0 to 2.
pub fn by_search(g: &Graph, f: usize) -> Verdict {
    let n = g.robots();
    let lists = in_lists(g);
    let attempt = |faulty: &[usize], seed: &[usize]| -> Option<Violation> {
        let mut b = vec![false; n];
        faulty.iter().for_each(|&i| b[i] = true);
        let mut start = vec![false; n];
        seed.iter()
            .filter(|&&i| !b[i])
            .for_each(|&i| start[i] = true);
        let s1 = closure(&lists, start, &b, f);
        if !s1.contains(&true) {
            return None;
        }
        let rest: Vec<bool> = (0..n).map(|i| !s1[i] && !b[i]).collect();
        let s2 = closure(&lists, rest, &b, f);
        s2.contains(&true).then(|| Violation {
            faulty: ids(&b),
            first: ids(&s1),
            second: ids(&s2),
        })
    };
    for (v, heard) in lists.iter().enumerate() {
        let faulty: Vec<usize> = heard.iter().copied().take(f).collect();
        if let Some(found) = attempt(&faulty, &[v]) {
            return checked(g, f, found);
        }
    }
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(SEARCH_SEED);
    for _ in 0..SEARCH_ROUNDS {
        let mut faulty = Vec::new();
        while faulty.len() < f.min(n.saturating_sub(2)) {
            let c = rng.random_range(0..n);
            if !faulty.contains(&c) {
                faulty.push(c);
            }
        }
        let mut ball = vec![rng.random_range(0..n)];
        for _ in 0..rng.random_range(0..3) {
            let grown: Vec<usize> = ball
                .iter()
                .flat_map(|&i| lists[i].iter().copied())
                .collect();
            ball.extend(grown);
            ball.sort_unstable();
            ball.dedup();
        }
        if let Some(found) = attempt(&faulty, &ball) {
            return checked(g, f, found);
        }
    }
    Verdict::Undecided(format!(
        "no violation in {n} robot seeds and {SEARCH_ROUNDS} random rounds"
    ))
}

fn checked(g: &Graph, f: usize, v: Violation) -> Verdict {
    if v.holds(g, f) {
        Verdict::Violated(v)
    } else {
        Verdict::Undecided("a candidate violation did not check out".into())
    }
}

/// Faulty sets of at most `f` of `n` robots, as bit masks.
fn faulty_masks(n: usize, f: usize) -> Vec<u64> {
    let mut out = vec![0u64];
    let mut frontier = vec![0u64];
    for _ in 0..f.min(n) {
        let mut next = Vec::new();
        for &m in &frontier {
            let top = 64 - m.leading_zeros() as usize; // add only above the highest member
            next.extend((top..n).map(|i| m | (1 << i)));
        }
        out.extend(&next);
        frontier = next;
    }
    out
}

/// Method 4: every faulty set `B`, every non-empty `S1` of the rest; `S2` is the largest stuck
/// set outside `S1 ∪ B` (a violation with this `S1` exists iff it is non-empty). Runs when the
/// masks to enumerate number at most [`EXHAUSTIVE_MASKS`].
pub fn exhaustive(g: &Graph, f: usize) -> Verdict {
    enumerate(g, f, f)
}

/// Plain `r`-robustness of the whole graph (no robot faulty), by enumeration: `None` when it
/// is too large for [`EXHAUSTIVE_MASKS`].
pub fn is_r_robust(g: &Graph, r: usize) -> Option<bool> {
    match enumerate(g, r.saturating_sub(1), 0) {
        Verdict::Robust => Some(true),
        Verdict::Violated(_) => Some(false),
        Verdict::Undecided(_) => None,
    }
}

/// Violations with at most `faulty` faulty robots and stuck sets hearing at most `f` outside.
fn enumerate(g: &Graph, f: usize, faulty: usize) -> Verdict {
    let n = g.robots();
    // sum over k <= faulty of C(n, k) 2^(n - k), saturating.
    let masks = if n < 40 {
        let mut choose = 1u64;
        let mut total = 0u64;
        for k in 0..=faulty.min(n) {
            total = total.saturating_add(choose.saturating_mul(1 << (n - k)));
            choose = choose.saturating_mul((n - k) as u64) / (k as u64 + 1);
        }
        total
    } else {
        u64::MAX
    };
    if masks > EXHAUSTIVE_MASKS {
        return Verdict::Undecided(format!(
            "{n} robots: {} sets to enumerate, more than {EXHAUSTIVE_MASKS}",
            if masks == u64::MAX {
                "too many".to_string()
            } else {
                masks.to_string()
            }
        ));
    }
    let ins: Vec<u64> = in_lists(g)
        .iter()
        .map(|l| l.iter().fold(0, |acc, &m| acc | 1 << m))
        .collect();
    // Every robot of `s` hears at most `f` of `alive` outside `s`.
    let stuck = |s: u64, alive: u64| {
        (0..n).all(|i| s & (1 << i) == 0 || (ins[i] & alive & !s).count_ones() as usize <= f)
    };
    let largest = |mut s: u64, alive: u64| loop {
        let drop = (0..n)
            .filter(|&i| s & (1 << i) != 0 && (ins[i] & alive & !s).count_ones() as usize > f)
            .fold(0u64, |acc, i| acc | 1 << i);
        if drop == 0 {
            return s;
        }
        s &= !drop;
    };
    let everyone = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
    for b in faulty_masks(n, faulty) {
        let alive = everyone & !b;
        // Sub-masks of `alive`, each once.
        let mut s1 = alive;
        while s1 != 0 {
            if stuck(s1, alive) {
                let s2 = largest(alive & !s1, alive);
                if s2 != 0 {
                    let bits = |m: u64| (0..n).map(|i| m & (1 << i) != 0).collect::<Vec<_>>();
                    let found = Violation {
                        faulty: ids(&bits(b)),
                        first: ids(&bits(s1)),
                        second: ids(&bits(s2)),
                    };
                    return if faulty == f {
                        checked(g, f, found)
                    } else {
                        Verdict::Violated(found)
                    };
                }
            }
            s1 = (s1 - 1) & alive;
        }
    }
    Verdict::Robust
}

/// Method 5: the violation as a 0/1 feasibility problem in `b1` (S1), `b2` (S2), `bf` (B):
/// `b1_i + b2_i + bf_i <= 1`, `sum b1 >= 1`, `sum b2 >= 1`, `sum bf <= f`, and for every robot
/// and each set `s`: `deg_i s_i - sum_(m heard) (s_m + bf_m) <= f` (for a member, the robots it
/// hears outside `S ∪ B`; for a non-member the left side is <= 0). Infeasible means robust.
/// Swapping S1 and S2 gives another violation, so only those whose lowest robot is in S1 are
/// searched. Tried up to [`MILP_ROBOTS`] robots; the node budget can run out (undecided).
pub fn milp(g: &Graph, f: usize) -> Verdict {
    milp_within(g, f, MILP_NODES)
}

/// [`milp`] with a node budget.
fn milp_within(g: &Graph, f: usize, nodes: u64) -> Verdict {
    use microlp::{
        ComparisonOp, Error, OptimizationDirection, Problem, SolveOptions, SolveOutcome,
    };
    let n = g.robots();
    if n > MILP_ROBOTS {
        return Verdict::Undecided(format!("not tried above {MILP_ROBOTS} robots"));
    }
    let lists = in_lists(g);
    let mut p = Problem::new(OptimizationDirection::Minimize);
    let b1: Vec<_> = (0..n).map(|_| p.add_binary_var(0.0)).collect();
    let b2: Vec<_> = (0..n).map(|_| p.add_binary_var(0.0)).collect();
    let bf: Vec<_> = (0..n).map(|_| p.add_binary_var(0.0)).collect();
    for i in 0..n {
        p.add_constraint(
            [(b1[i], 1.0), (b2[i], 1.0), (bf[i], 1.0)],
            ComparisonOp::Le,
            1.0,
        );
        for s in [&b1, &b2] {
            let mut row = vec![(s[i], lists[i].len() as f64)];
            for &m in &lists[i] {
                row.extend([(s[m], -1.0), (bf[m], -1.0)]);
            }
            p.add_constraint(row.as_slice(), ComparisonOp::Le, f as f64);
        }
    }
    let sum = |v: &[microlp::Variable]| v.iter().map(|&x| (x, 1.0)).collect::<Vec<_>>();
    p.add_constraint(sum(&b1).as_slice(), ComparisonOp::Ge, 1.0);
    p.add_constraint(sum(&b2).as_slice(), ComparisonOp::Ge, 1.0);
    p.add_constraint(sum(&bf).as_slice(), ComparisonOp::Le, f as f64);
    // S1 and S2 swap: keep the half where the lowest robot of the two is in S1.
    for i in 0..n {
        let mut row = vec![(b2[i], 1.0)];
        row.extend(b1[..i].iter().map(|&x| (x, -1.0)));
        p.add_constraint(row.as_slice(), ComparisonOp::Le, 0.0);
    }
    let mut options = SolveOptions::default();
    options.node_limit = Some(nodes);
    // The solver is young and documents that it may panic on hard problems: a panic is an
    // undecided answer, not a crashed process.
    let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| p.solve_with(options)));
    match outcome {
        Err(_) => Verdict::Undecided("the solver panicked".into()),
        Ok(Err(Error::Infeasible)) => Verdict::Robust,
        Ok(Err(e)) => Verdict::Undecided(format!("the solver failed: {e}")),
        Ok(Ok(SolveOutcome::Interrupted(_))) => {
            Verdict::Undecided(format!("undecided after {nodes} branch-and-bound nodes"))
        }
        Ok(Ok(SolveOutcome::Solution(s))) => {
            let pick = |v: &[microlp::Variable]| {
                (0..n).map(|i| s.var_value(v[i]) > 0.5).collect::<Vec<_>>()
            };
            let found = Violation {
                faulty: ids(&pick(&bf)),
                first: ids(&pick(&b1)),
                second: ids(&pick(&b2)),
            };
            checked(g, f, found)
        }
    }
}

/// Robot numbers (1-based) as `{1, 2}`.
fn names(set: &[RobotId]) -> String {
    let numbers: Vec<String> = set.iter().map(|r| r.number().to_string()).collect();
    format!("{{{}}}", numbers.join(", "))
}

/// Robots named at most in the hint of [`Resilience::explain`].
const HINTS: usize = 5;

impl Resilience {
    /// Whether W-MSR is known to work.
    pub fn is_robust(&self) -> bool {
        matches!(self, Resilience::Robust(_))
    }

    /// One paragraph for a person: the answer, how it was reached, and for a violation the
    /// sets and the robots that hear too few others.
    pub fn explain(&self, g: &Graph, f: usize) -> String {
        match self {
            Resilience::Robust(m) => format!(
                "W-MSR with F = {f}: the normal robots stay together whichever {f} turn \
                 Byzantine ({})",
                m.name()
            ),
            Resilience::Unknown { tried } => format!(
                "W-MSR with F = {f}: could not decide whether it works on this graph of {} \
                 robots; tried {}",
                g.robots(),
                tried.join("; ")
            ),
            Resilience::NotRobust {
                violation: v,
                found_by,
            } => {
                let when = if v.faulty.is_empty() {
                    "even with no robot faulty".to_string()
                } else {
                    format!("with robots {} faulty", names(&v.faulty))
                };
                let mut why = format!(
                    "W-MSR with F = {f} cannot work on this graph: {when}, robots {} and {} both \
                     have fewer than {} in-neighbours outside their own set ({})",
                    names(&v.first),
                    names(&v.second),
                    f + 1,
                    found_by.name()
                );
                // The usual culprit: robots that hear too few others to out-vote f liars.
                let few = (0..g.robots()).map(RobotId::from_index).filter_map(|l| {
                    let hears = g.in_neighbours(l);
                    (!hears.is_empty() && hears.len() < 2 * f + 1).then_some((l, hears))
                });
                for (l, hears) in few.take(HINTS) {
                    why += &format!(
                        "; robot {} hears only robots {}, fewer than 2F + 1 = {}, so {f} \
                         faulty among them cannot be out-voted",
                        l.number(),
                        names(&hears),
                        2 * f + 1
                    );
                }
                why
            }
        }
    }
}

impl Graph {
    /// [`Graph::resilience`] as a result: the method that proved it, or the explanation of a
    /// refusal (not robust, or undecided).
    pub fn resilience_check(&self, f: usize) -> Result<Method, String> {
        match self.resilience(f) {
            Resilience::Robust(m) => Ok(m),
            other => Err(other.explain(self, f)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn r(numbers: &[usize]) -> Vec<RobotId> {
        numbers
            .iter()
            .map(|&k| RobotId::from_index(k - 1))
            .collect()
    }

    #[test]
    fn small_graphs_by_hand() {
        // The paper's graph: robot 3 hears only robot 4, so a faulty robot 4 cannot be out-voted.
        let why = Graph::paper().resilience_check(1).unwrap_err();
        assert!(why.contains("robot 3 hears only robots {4}"), "{why}");
        // Complete graph on 4: without any one robot the other three (K3) are 2-robust.
        assert!(Graph::complete(4).unwrap().resilience_check(1).is_ok());
        // ... but not against 2 faulty robots (2 left cannot be 3-robust).
        assert!(Graph::complete(4).unwrap().resilience_check(2).is_err());
        // A ring: without one robot the rest is a path, whose two ends hear 1 robot each.
        assert!(Graph::ring(4).unwrap().resilience_check(1).is_err());
        assert_eq!(Graph::paper().resilience_check(0), Ok(Method::Trivial));
    }

    #[test]
    fn a_hand_made_violation_checks_out_and_a_wrong_one_does_not() {
        // Ring of 5 with robot 1 faulty: the path 2-3-4-5; {2} hears only 3 outside itself and
        // {5} only 4, each at most F = 1.
        let g = Graph::ring(5).unwrap();
        let v = Violation {
            faulty: r(&[1]),
            first: r(&[2]),
            second: r(&[5]),
        };
        assert!(v.holds(&g, 1));
        // {3} hears 2 and 4 outside it: 2 > F.
        let wrong = Violation {
            first: r(&[3]),
            ..v.clone()
        };
        assert!(!wrong.holds(&g, 1));
        // Overlapping sets, an empty set, too many faulty, a robot that does not exist.
        let overlap = Violation {
            second: r(&[2]),
            ..v.clone()
        };
        assert!(!overlap.holds(&g, 1));
        assert!(!Violation {
            second: vec![],
            ..v.clone()
        }
        .holds(&g, 1));
        assert!(!Violation {
            faulty: r(&[1, 3]),
            ..v.clone()
        }
        .holds(&g, 1));
        assert!(!Violation {
            second: r(&[9]),
            ..v
        }
        .holds(&g, 1));
    }

    #[test]
    fn a_known_non_robust_graph_returns_its_violating_sets() {
        // robust:2 on 20 robots: the last robot hears exactly 2; with one of them faulty it
        // hears 1 <= F = 1, and so W-MSR with F = 1 is not guaranteed (it needs robust:3).
        let g = Graph::robust(20, 2, 7).unwrap();
        match g.resilience(1) {
            Resilience::NotRobust { violation, .. } => assert!(violation.holds(&g, 1)),
            other => panic!("{other:?}"),
        }
        // The exact methods agree, each with sets that check out.
        for method in [exhaustive, milp] {
            match method(&g, 1) {
                Verdict::Violated(v) => assert!(v.holds(&g, 1)),
                Verdict::Robust => panic!("robust:2 cannot be robust for F = 1"),
                Verdict::Undecided(why) => assert!(why.contains("more than"), "{why}"),
            }
        }
    }

    #[test]
    fn large_graphs_are_decided_by_the_sufficient_conditions() {
        // K_64 after removing 3 robots is K_61, 31-robust: the degree condition says so.
        let k = Graph::complete(64).unwrap();
        assert_eq!(k.resilience(3), Resilience::Robust(Method::DegreeCondition));
        // robust:(2F + 1) by construction, for F = 1, 2, 3.
        for f in 1..=3 {
            let g = Graph::robust(64, 2 * f + 1, 3).unwrap();
            assert_eq!(
                g.resilience(f),
                Resilience::Robust(Method::Construction),
                "F = {f}"
            );
        }
        // A ring of 64 is found out by the search.
        let ring = Graph::ring(64).unwrap();
        assert!(matches!(
            ring.resilience(1),
            Resilience::NotRobust {
                found_by: Method::Search,
                ..
            }
        ));
    }

    #[test]
    fn the_degree_bound_is_tight_on_complete_graphs() {
        // K_n without F robots is K_(n-F), ceil((n-F)/2)-robust; it must be (F+1)-robust, so
        // K_n works for F exactly when n >= 3F + 1. The degree condition and the exact check
        // must both find that line.
        for n in 2..=10 {
            let g = Graph::complete(n).unwrap();
            for f in 1..=3 {
                let expect = n > 3 * f;
                assert_eq!(
                    by_degree(&g, f) == Verdict::Robust,
                    expect,
                    "n = {n}, F = {f}"
                );
                assert_eq!(
                    exhaustive(&g, f) == Verdict::Robust,
                    expect,
                    "n = {n}, F = {f}"
                );
            }
        }
    }

    /// An Erdos-Renyi graph of `n` robots with edge probability `p`, then each direction dropped
    /// with probability `drop`, deterministically from `seed`: digraphs too.
    fn sample_graph(n: usize, p: f64, seed: u64, drop: f64) -> Graph {
        let g = Graph::random(n, p, seed).unwrap();
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed ^ 1);
        let rows: Vec<Vec<i64>> = (0..n)
            .map(|l| {
                (0..n)
                    .map(|m| {
                        let kept = rng.random::<f64>() >= drop;
                        i64::from(kept && g.hears(RobotId::from_index(l), RobotId::from_index(m)))
                    })
                    .collect()
            })
            .collect();
        Graph::from_adjacency(&rows).unwrap()
    }

    /// Graphs of up to 12 robots: Erdos-Renyi (some directed edges dropped) and robust ones.
    fn small_graph() -> impl Strategy<Value = (Graph, usize)> {
        (
            3usize..=12,
            0.2f64..1.0,
            any::<u64>(),
            0.0f64..0.3,
            1usize..=2,
        )
            .prop_map(|(n, p, seed, drop, f)| (sample_graph(n, p, seed, drop), f))
    }

    #[test]
    fn the_mixed_integer_check_decides_almost_every_small_graph() {
        // Its node budget can run out where proving infeasibility takes many nodes. On 1000
        // graphs drawn as here (release build) 9 stayed undecided without the S1/S2 symmetry
        // cut and 5 with it, all robust ones of 12 robots. Seeded, so the count is fixed; where
        // it answers, it must agree with the exhaustive check.
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(2026);
        let (mut undecided, tried) = (0, 150);
        for _ in 0..tried {
            let n = rng.random_range(8..=12);
            let g = sample_graph(n, rng.random_range(0.5..1.0), rng.random(), 0.15);
            let truth = exhaustive(&g, 2);
            match milp(&g, 2) {
                Verdict::Undecided(_) => undecided += 1,
                exact => assert_eq!(exact == Verdict::Robust, truth == Verdict::Robust),
            }
        }
        assert!(undecided * 50 <= tried, "{undecided} of {tried} undecided");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(96))]

        /// Every method agrees with the exhaustive check where it answers, and the exhaustive
        /// check always answers on these sizes (how often the node-limited mixed-integer check
        /// does is the test above).
        #[test]
        fn every_method_agrees_with_the_exhaustive_check((g, f) in small_graph()) {
            let truth = exhaustive(&g, f);
            prop_assert!(!matches!(truth, Verdict::Undecided(_)));
            let robust = truth == Verdict::Robust;
            let exact = milp(&g, f);
            if !matches!(exact, Verdict::Undecided(_)) {
                prop_assert_eq!(exact == Verdict::Robust, robust);
            }
            for sufficient in [by_degree(&g, f), by_construction(&g, f)] {
                prop_assert!(sufficient != Verdict::Robust || robust);
            }
            if let Verdict::Violated(v) = by_search(&g, f) {
                prop_assert!(!robust && v.holds(&g, f));
            }
            prop_assert_eq!(g.resilience(f).is_robust(), robust);
        }
    }
}
