//! An experiment's outputs: the markdown and CSV of its tables, its verdicts and members as
//! data, its figure, and where they are written.

use anyhow::Result;
use std::fmt::Write as _;
use std::path::PathBuf;

use super::*;

impl Ctx<'_> {
    /// Writes the report's CSV, verdicts and members, then its markdown (last: an experiment
    /// whose `.md` is there is complete), and prints the markdown.
    pub(super) fn write(&self, name: &str, report: &Report) -> Result<()> {
        for (part, csv) in &report.csv {
            let file = match part {
                None => format!("{name}.csv"),
                Some(part) => format!("{name}.{part}.csv"),
            };
            std::fs::write(self.out.join(file), csv)?;
        }
        if !report.verdicts.is_empty() {
            let mut v = String::from(verdicts::VERDICT_HEADER) + "\n";
            for row in &report.verdicts {
                v += row;
                v.push('\n');
            }
            std::fs::write(self.out.join(format!("{name}.verdicts.csv")), v)?;
        }
        if !report.members.is_empty() {
            let mut m = String::from(verdicts::MEMBER_HEADER) + "\n";
            for ((case, metric, member), (seed, value)) in &report.members {
                let seed = seed.map_or(String::new(), |s| s.to_string());
                let _ = writeln!(
                    m,
                    "{},{member},{seed},{},{value:e}",
                    verdicts::quoted(case),
                    verdicts::quoted(metric)
                );
            }
            std::fs::write(self.out.join(format!("{name}.members.csv")), m)?;
        }
        std::fs::write(self.out.join(format!("{name}.md")), &report.md)?;
        print!("{}", report.md);
        println!("tables: {}", self.out.display());
        Ok(())
    }

    /// `OUT/<name>.png` (and `.svg`, with its caption): every robot's `d1`, each case's mean
    /// over its members with the 95% band, overlaid (a figure that cannot be drawn is a
    /// warning, not a failed experiment).
    pub(super) fn d1_figure<'m>(
        &self,
        name: &str,
        what: &str,
        cases: impl Iterator<Item = (String, &'m Vec<Member>)>,
    ) {
        let runs: Vec<(String, Vec<PathBuf>)> = cases
            .map(|(l, m)| (l, m.iter().map(|m| m.dir.clone()).collect()))
            .collect();
        if let Err(e) = crate::plots::compare_runs(
            &self.out.join(format!("{name}.png")),
            &format!("Consensus error d_l1 {what}"),
            "d1",
            "d_l1 (m)",
            &runs,
        ) {
            tracing::warn!("no {name}.png: {e:#}");
        }
    }

    /// The line that says how the numbers were made.
    pub(super) fn provenance(&self) -> String {
        if self.n() > 1 {
            format!(
                "{} runs per case (each robot's initial position and velocity moved by U(-{p}, {p}) m and U(-{v}, {v}) m/s, the same in every case; noise and random attacks reseeded; ensemble seed {}): mean ± half-width of the 95% confidence interval.",
                self.n(),
                self.args.ensemble_seed,
                p = self.args.start_box.position,
                v = self.args.start_box.velocity,
            )
        } else {
            "One run per case (no ensemble: no interval, no difference can be called).".into()
        }
    }
}

/// An experiment's output: the markdown (prose and tables), the CSV of its tables, the rows of
/// its verdict table and the per-member values behind the verdicts.
#[derive(Debug, Default)]
pub(super) struct Report {
    pub(super) md: String,
    /// One CSV file per table, tidy: the experiment's main table (`NAME.csv`, no part name),
    /// then each further one under its part's name (`NAME.<part>.csv`).
    pub(super) csv: Vec<(Option<&'static str>, String)>,
    pub(super) verdicts: Vec<String>,
    /// `(case, metric, member) -> (seed, value)`, sorted.
    pub(super) members: std::collections::BTreeMap<(String, String, usize), (Option<u64>, f64)>,
}

impl Report {
    /// A report that opens with `intro`.
    pub(super) fn new(intro: impl Into<String>) -> Self {
        Self {
            md: intro.into(),
            ..Self::default()
        }
    }

    /// Every member's standard figures into the tidy data: per robot (in runs of at most
    /// [`KEEP_ALL_UP_TO_ROBOTS`] robots) or as the mean over robots (larger swarms), the RMSE of
    /// `d1`, `d2`, the RMS of each state and of the command, the tail's largest `|d1|`, `|d2|`;
    /// and the solves that failed.
    pub(super) fn members_of(&mut self, done: &[Vec<Member>]) {
        for m in done.iter().flatten() {
            let s = &m.summary;
            let robots = s.rmse.consensus.len();
            let mut put = |metric: String, value: f64| {
                self.members
                    .insert((m.case.clone(), metric, m.member), (m.seed, value));
            };
            let at = |v: &[[f64; 2]], l: usize, i: usize| v.get(l).map_or(f64::NAN, |r| r[i]);
            let per_robot: [(&str, &dyn Fn(usize) -> f64); 7] = [
                ("RMSE d1", &|l| at(&s.rmse.consensus, l, 0)),
                ("RMSE d2", &|l| at(&s.rmse.consensus, l, 1)),
                ("RMS a1", &|l| at(&s.rmse.state, l, 0)),
                ("RMS a2", &|l| at(&s.rmse.state, l, 1)),
                ("RMS v", &|l| {
                    s.rms_input.get(l).copied().unwrap_or(f64::NAN)
                }),
                ("tail max abs(d1)", &|l| {
                    at(&s.final_.tail_max_consensus, l, 0)
                }),
                ("tail max abs(d2)", &|l| {
                    at(&s.final_.tail_max_consensus, l, 1)
                }),
            ];
            for (name, f) in per_robot {
                if robots <= KEEP_ALL_UP_TO_ROBOTS {
                    for l in 0..robots {
                        put(format!("{name} (robot {})", l + 1), f(l));
                    }
                } else {
                    let mean = (0..robots).map(f).sum::<f64>() / robots.max(1) as f64;
                    put(format!("{name} (mean over robots)"), mean);
                }
            }
            put("solves failed".into(), s.sdp.infeasible as f64);
        }
    }

    /// A decided family: its table into the markdown, its rows into the verdict data, its
    /// members' values into the tidy data.
    pub(super) fn family(&mut self, d: &Decided) {
        self.md += &d.markdown();
        self.verdicts.extend(d.csv_rows());
        for (case, v, metric) in d.member_values() {
            self.members
                .insert((case, metric, v.member), (v.seed, v.value));
        }
    }

    /// Prose, into the markdown only.
    pub(super) fn text(&mut self, text: &str) {
        self.md += text;
    }

    /// The experiment's main table, into the markdown and `NAME.csv`.
    pub(super) fn table(&mut self, header: &[&str], rows: &[Vec<String>]) {
        debug_assert!(self.csv.is_empty(), "the main table comes first, once");
        self.csv.push((None, csv(header, rows)));
        self.md_table(header, rows);
    }

    /// A further table, into the markdown and a CSV file of its own, `NAME.<part>.csv`.
    pub(super) fn part(&mut self, part: &'static str, header: &[&str], rows: &[Vec<String>]) {
        debug_assert!(
            self.csv.iter().all(|(p, _)| *p != Some(part)),
            "{part} written twice"
        );
        self.csv.push((Some(part), csv(header, rows)));
        self.md_table(header, rows);
    }

    /// A table into the markdown only (the verdicts, which the CSV leaves out).
    pub(super) fn md_table(&mut self, header: &[&str], rows: &[Vec<String>]) {
        self.md += &table(header, rows);
    }

    /// Case `a` against case `b` on the headline metrics (mean RMSE d1 and d2, tail max
    /// `|d1|`), paired, as one family of three.
    pub(super) fn headline_verdicts(
        &mut self,
        a: &[Member],
        b: &[Member],
        a_name: &str,
        b_name: &str,
    ) {
        let mut family = Family::new(
            format!("{a_name} vs {b_name}"),
            common::eval::compare::DEFAULT_MARGIN,
        );
        for (metric, f) in HEADLINE {
            family.push(Comparison::new(
                "",
                metric,
                f.method,
                Side::of(a_name, a, f.f),
                Side::of(b_name, b, f.f),
            ));
        }
        self.family(&family.decide());
    }
}

/// The headline metrics and how each is compared.
pub(super) const HEADLINE: [(&str, Metric); 3] = [
    ("mean RMSE d1", Metric::mean(|m| m.rmse_d(0))),
    ("mean RMSE d2", Metric::mean(|m| m.rmse_d(1))),
    ("tail max abs(d1)", Metric::extreme(Member::tail_d1)),
];

/// A per-member metric and its kind: a mean (Student's t on the differences) or a maximum or
/// count (the bootstrap).
#[derive(Clone, Copy)]
pub(super) struct Metric {
    pub(super) f: fn(&Member) -> f64,
    pub(super) method: common::eval::compare::Method,
}

impl Metric {
    const fn mean(f: fn(&Member) -> f64) -> Self {
        Self {
            f,
            method: common::eval::compare::Method::T,
        }
    }

    const fn extreme(f: fn(&Member) -> f64) -> Self {
        Self {
            f,
            method: common::eval::compare::Method::Bootstrap,
        }
    }
}

/// A markdown table from a header and rows of cells.
pub(super) fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut md = format!(
        "| {} |\n|{}\n",
        header.join(" | "),
        "---|".repeat(header.len())
    );
    for r in rows {
        let _ = writeln!(md, "| {} |", r.join(" | "));
    }
    md
}

/// The same rows as CSV (cells with `±` split into mean and half-width columns by the reader).
pub(super) fn csv(header: &[&str], rows: &[Vec<String>]) -> String {
    let line = |cells: Vec<String>| cells.join(",") + "\n";
    let mut out = line(header.iter().map(|h| verdicts::quoted(h)).collect());
    for r in rows {
        out += &line(
            r.iter()
                .map(|c| verdicts::quoted(&c.replace(" ± ", " +- ")))
                .collect(),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_csv_quotes_what_holds_a_comma_or_a_quote_and_spells_the_interval() {
        let rows = [vec!["0.10 ± 0.02".to_string(), "say \"x\"".to_string()]];
        assert_eq!(
            csv(&["first alarm (s, median)", "plain"], &rows),
            "\"first alarm (s, median)\",plain\n0.10 +- 0.02,\"say \"\"x\"\"\"\n"
        );
    }

    #[test]
    fn each_table_goes_to_a_file_of_its_own() {
        let mut r = Report::new("intro\n");
        r.table(&["a"], &[vec!["1".into()]]);
        r.part("more", &["b", "c"], &[vec!["2".into(), "3".into()]]);
        let files: Vec<(Option<&str>, &str)> =
            r.csv.iter().map(|(p, c)| (*p, c.as_str())).collect();
        assert_eq!(files, [(None, "a\n1\n"), (Some("more"), "b,c\n2,3\n")]);
        assert!(r.md.contains("| a |") && r.md.contains("| b | c |"));
    }
}
