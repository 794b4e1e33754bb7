//! An experiment's verdicts: two cases compared member by member (member `k` of every case
//! shares its start and seeds, so the comparison is the interval of the per-member difference,
//! [`common::eval::compare::Paired`]), the comparisons of one claim corrected together (Holm)
//! as a named [`Family`], each called "A lower", "B lower", "equivalent within M" (two
//! one-sided tests against the family's margin, fixed here before the runs) or "undecided at N
//! runs". A [`Decided`] family renders as a markdown table and as rows of the experiment's
//! `<name>.verdicts.csv`; the per-member values behind it go to `<name>.members.csv`.

use common::eval::compare::{holm, Method, Paired, Verdict};

use super::Member;

/// One case's per-member values of a metric.
#[derive(Debug, Clone)]
pub(super) struct Side {
    /// The name the verdict uses ("learned", "T3").
    pub name: String,
    /// The case's label (as under `OUT/cases/`).
    pub case: String,
    /// `(member index, seed, value)`, in member order.
    pub values: Vec<MemberValue>,
}

/// One member's value.
#[derive(Debug, Clone, Copy)]
pub(super) struct MemberValue {
    /// Member index `k`.
    pub member: usize,
    /// The member's start-offset seed (`None` without an ensemble).
    pub seed: Option<u64>,
    /// The metric's value.
    pub value: f64,
}

impl Side {
    /// `f` of every member of a case.
    pub fn of(name: &str, members: &[Member], f: impl Fn(&Member) -> f64) -> Self {
        Self {
            name: name.into(),
            case: members.first().map_or_else(String::new, |m| m.case.clone()),
            values: members
                .iter()
                .map(|m| MemberValue {
                    member: m.member,
                    seed: m.seed,
                    value: f(m),
                })
                .collect(),
        }
    }

    /// Values computed outside the members (one per member, in member order).
    pub fn from_values(name: &str, members: &[Member], values: &[f64]) -> Self {
        Self {
            name: name.into(),
            case: members.first().map_or_else(String::new, |m| m.case.clone()),
            values: members
                .iter()
                .zip(values)
                .map(|(m, v)| MemberValue {
                    member: m.member,
                    seed: m.seed,
                    value: *v,
                })
                .collect(),
        }
    }

    fn raw(&self) -> Vec<f64> {
        self.values.iter().map(|v| v.value).collect()
    }
}

/// A comparison of A with B on one metric.
#[derive(Debug, Clone)]
pub(super) struct Comparison {
    /// Where in the experiment (a table row: "on / theorem51"; empty if none).
    pub context: String,
    /// The metric ("mean RMSE d1").
    pub metric: String,
    /// Case A.
    pub a: Side,
    /// Case B (the reference of the relative form and the margin).
    pub b: Side,
    /// Student's t for means (RMSEs); the bootstrap for maxima and counts.
    pub method: Method,
}

impl Comparison {
    /// `metric` of A against B at `context`, by `method`.
    pub fn new(context: &str, metric: &str, method: Method, a: Side, b: Side) -> Self {
        Self {
            context: context.into(),
            metric: metric.into(),
            a,
            b,
            method,
        }
    }
}

/// The comparisons of one claim, corrected together.
#[derive(Debug)]
pub(super) struct Family {
    name: String,
    margin: f64,
    comparisons: Vec<Comparison>,
}

/// One comparison decided.
#[derive(Debug, Clone)]
pub(super) struct Decision {
    /// What was compared.
    pub comparison: Comparison,
    /// The paired difference; `None` with fewer than two members or a non-finite value.
    pub paired: Option<Paired>,
    /// Holm's adjusted p-value within the family (NaN without `paired`).
    pub adjusted: f64,
    /// The verdict; `None` without `paired`.
    pub verdict: Option<Verdict>,
}

/// A family with its decisions.
#[derive(Debug)]
pub(super) struct Decided {
    /// The family's name, as the tables show it.
    pub name: String,
    /// Its equivalence margin (relative to B's mean).
    pub margin: f64,
    /// In the order pushed.
    pub decisions: Vec<Decision>,
}

impl Family {
    /// A family of comparisons with its equivalence margin.
    pub fn new(name: impl Into<String>, margin: f64) -> Self {
        Self {
            name: name.into(),
            margin,
            comparisons: Vec::new(),
        }
    }

    /// Adds a comparison; returns its index in [`Decided::decisions`].
    pub fn push(&mut self, c: Comparison) -> usize {
        self.comparisons.push(c);
        self.comparisons.len() - 1
    }

    /// The paired differences, Holm's correction over those that have one, and the verdicts.
    pub fn decide(self) -> Decided {
        let paired: Vec<Option<Paired>> = self
            .comparisons
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let (a, b) = (c.a.raw(), c.b.raw());
                match c.method {
                    Method::T => Paired::t(&a, &b),
                    Method::Bootstrap => Paired::bootstrap(&a, &b, seed_of(&self.name, i)),
                }
            })
            .collect();
        let present: Vec<f64> = paired.iter().flatten().map(|p| p.p).collect();
        let mut adjusted = holm(&present).into_iter();
        let decisions = self
            .comparisons
            .into_iter()
            .zip(paired)
            .map(|(comparison, paired)| {
                let adj = paired.map_or(f64::NAN, |_| adjusted.next().unwrap_or(f64::NAN));
                Decision {
                    verdict: paired.map(|p| Verdict::of(&p, adj, self.margin)),
                    comparison,
                    paired,
                    adjusted: adj,
                }
            })
            .collect();
        Decided {
            name: self.name,
            margin: self.margin,
            decisions,
        }
    }
}

/// A bootstrap seed from the family's name and the comparison's index (FNV-1a): the same
/// tables every time they are made.
fn seed_of(family: &str, i: usize) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in family.bytes().chain(i.to_le_bytes()) {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

impl Decision {
    /// The verdict in words, or why there is none.
    pub fn words(&self) -> String {
        let c = &self.comparison;
        match &self.verdict {
            Some(v) => v.words(&c.a.name, &c.b.name),
            None if c.a.values.len() < 2 => "no interval at 1 run".into(),
            None => "-".into(),
        }
    }
}

impl Decided {
    /// The verdict of comparison `i` in words.
    pub fn words(&self, i: usize) -> String {
        self.decisions.get(i).map_or("-".into(), Decision::words)
    }

    /// The family's markdown table: every comparison's difference, intervals and verdict.
    pub fn markdown(&self) -> String {
        let mut md = format!(
            "Family \"{}\" ({} comparisons, Holm-corrected together; equivalence margin ±{:.0}% of B):\n\n",
            self.name,
            self.decisions.len(),
            100.0 * self.margin
        );
        md += "| where | metric | A | B | A - B (95% CI) | relative (95% CI) | p (Holm) | verdict |\n";
        md += "|---|---|---|---|---|---|---|---|\n";
        for d in &self.decisions {
            let c = &d.comparison;
            let (diff, rel, p) = match &d.paired {
                Some(p) => {
                    let r = p.relative();
                    (
                        format!("{} [{}, {}]", num(p.mean), num(p.ci95[0]), num(p.ci95[1])),
                        if r[0].is_nan() {
                            "- (B near 0)".to_string()
                        } else {
                            format!(
                                "{:+.1}% [{:+.1}, {:+.1}]",
                                100.0 * r[0],
                                100.0 * r[1],
                                100.0 * r[2]
                            )
                        },
                        format!("{} ({})", pval(p.p), pval(d.adjusted)),
                    )
                }
                None => ("-".into(), "-".into(), "-".into()),
            };
            md += &format!(
                "| {} | {} | {} | {} | {diff} | {rel} | {p} | {} |\n",
                if c.context.is_empty() {
                    "-"
                } else {
                    &c.context
                },
                c.metric,
                c.a.name,
                c.b.name,
                d.words()
            );
        }
        md
    }

    /// The family's rows of `<name>.verdicts.csv` (see [`VERDICT_HEADER`]).
    pub fn csv_rows(&self) -> Vec<String> {
        self.decisions
            .iter()
            .map(|d| {
                let c = &d.comparison;
                let p = d.paired;
                let f = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:e}"));
                let verdict = match &d.verdict {
                    Some(Verdict::ALower) => "a_lower",
                    Some(Verdict::BLower) => "b_lower",
                    Some(Verdict::Equivalent { .. }) => "equivalent",
                    Some(Verdict::Undecided { .. }) => "undecided",
                    None => "none",
                };
                [
                    quoted(&self.name),
                    quoted(&c.context),
                    quoted(&c.metric),
                    quoted(&c.a.case),
                    quoted(&c.b.case),
                    c.a.values.len().min(c.b.values.len()).to_string(),
                    match c.method {
                        Method::T => "t".into(),
                        Method::Bootstrap => "bootstrap".into(),
                    },
                    f(p.map(|p| p.mean)),
                    f(p.map(|p| p.ci95[0])),
                    f(p.map(|p| p.ci95[1])),
                    f(p.map(|p| p.ci90[0])),
                    f(p.map(|p| p.ci90[1])),
                    f(p.map(|p| p.reference)),
                    f(p.map(|p| p.p)),
                    f(p.map(|_| d.adjusted)),
                    format!("{}", self.margin),
                    verdict.into(),
                ]
                .join(",")
            })
            .collect()
    }

    /// Every per-member value behind the family: `(case, member, seed, metric, value)`.
    pub fn member_values(&self) -> impl Iterator<Item = (String, MemberValue, String)> + '_ {
        self.decisions.iter().flat_map(|d| {
            let c = &d.comparison;
            [&c.a, &c.b].into_iter().flat_map(move |side| {
                let metric = if c.context.is_empty() {
                    c.metric.clone()
                } else {
                    format!("{} ({})", c.metric, c.context)
                };
                side.values
                    .iter()
                    .map(move |v| (side.case.clone(), *v, metric.clone()))
            })
        })
    }
}

/// The header of `<name>.verdicts.csv`.
pub(super) const VERDICT_HEADER: &str = "family,where,metric,case_a,case_b,n,method,mean_difference,ci95_low,ci95_high,ci90_low,ci90_high,reference_mean,p,p_holm,margin,verdict";

/// The header of `<name>.members.csv`.
pub(super) const MEMBER_HEADER: &str = "case,member,seed,metric,value";

/// A difference for the tables: 4 decimals, or 3 significant digits below 0.01.
fn num(v: f64) -> String {
    if v != 0.0 && v.abs() < 0.01 {
        format!("{v:.2e}")
    } else {
        format!("{v:.4}")
    }
}

/// A p-value for the tables: 3 decimals, or 2 significant digits below 0.001.
fn pval(v: f64) -> String {
    if v != 0.0 && v < 1e-3 {
        format!("{v:.1e}")
    } else {
        format!("{v:.3}")
    }
}

/// A CSV field, quoted if it holds a comma or a quote.
pub(super) fn quoted(s: &str) -> String {
    if s.contains([',', '"']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}
