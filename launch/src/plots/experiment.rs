//! The experiments' figures: a column of several cases as each case's ensemble mean with its
//! 95% band, phase portraits, and lines over time.

use anyhow::{bail, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

use super::{
    chart, draw_band, draw_line, legend, load_font, look, padded, range, read, sample_period, save,
    t_max, tail_from, Figure, Png, Series, COLUMNS,
};

/// One case of an ensemble figure: its label and its members' records.
struct Case {
    label: String,
    members: Vec<Vec<Series>>,
}

/// Mean over the members of column `col` of robot `l` at each step, with the half-width of its
/// 95% confidence interval (Student t; 0 with one member), from `from_s` on.
fn ensemble(case: &Case, l: usize, col: usize, from_s: f64) -> Vec<(f64, f64, f64)> {
    let robots: Vec<&Series> = case.members.iter().filter_map(|m| m.get(l)).collect();
    let steps = robots.iter().map(|s| s.t.len()).min().unwrap_or(0);
    (0..steps)
        .filter_map(|u| {
            let t = robots[0].t[u];
            let values: Vec<f64> = robots
                .iter()
                .map(|s| s.cols[col][u])
                .filter(|v| v.is_finite())
                .collect();
            let e = common::eval::stats::Estimate::of(&values)?;
            (t >= from_s).then(|| (t, e.mean, e.half_width()))
        })
        .collect()
}

/// One column of several cases, a panel per robot: each case's ensemble mean with its 95% band.
struct CompareFigure<'a> {
    title: &'a str,
    col: usize,
    y_label: &'a str,
    cases: Vec<Case>,
}

impl CompareFigure<'_> {
    fn robots(&self) -> usize {
        self.cases
            .iter()
            .flat_map(|c| c.members.iter().map(Vec::len))
            .max()
            .unwrap_or(0)
    }
}

impl Figure for CompareFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 260 * self.robots() as u32 + 40)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let root = root.titled(self.title, ("sans-serif", 26))?;
        let t_max = self
            .cases
            .iter()
            .flat_map(|c| c.members.iter().map(|m| t_max(m)))
            .fold(1e-9, f64::max);
        let ts = self
            .cases
            .iter()
            .find_map(|c| c.members.first())
            .map_or(0.0, |m| sample_period(m));
        let tail = tail_from(t_max, ts);
        for (l, area) in root.split_evenly((self.robots(), 1)).iter().enumerate() {
            let (whole, steady) = area.split_horizontally(area.dim_in_pixel().0 * 2 / 3);
            for (part, from_s) in [(&whole, 0.0), (&steady, tail)] {
                let curves: Vec<Vec<(f64, f64, f64)>> = self
                    .cases
                    .iter()
                    .map(|c| ensemble(c, l, self.col, from_s))
                    .collect();
                let (lo, hi) = padded(
                    curves
                        .iter()
                        .flatten()
                        .flat_map(|&(_, m, h)| [m - h, m + h]),
                );
                let title = if from_s > 0.0 {
                    format!("robot {}, last {:.2} s", l + 1, t_max + ts - tail)
                } else {
                    format!("robot {}", l + 1)
                };
                let mut chart = chart(
                    part,
                    &title,
                    (from_s, t_max),
                    (lo, hi),
                    ("time (s)", self.y_label),
                )?;
                let labelled = from_s == 0.0;
                for (k, (case, curve)) in self.cases.iter().zip(&curves).enumerate() {
                    let lower: Vec<(f64, f64)> =
                        curve.iter().map(|&(t, m, h)| (t, m - h)).collect();
                    let upper: Vec<(f64, f64)> =
                        curve.iter().map(|&(t, m, h)| (t, m + h)).collect();
                    draw_band(&mut chart, &lower, &upper, look(k).colour, None)?;
                    let mean: Vec<(f64, f64)> = curve.iter().map(|&(t, m, _)| (t, m)).collect();
                    let label =
                        labelled.then(|| format!("{} ({} runs)", case.label, case.members.len()));
                    draw_line(&mut chart, &mean, k, label)?;
                }
                if labelled {
                    legend(&mut chart)?;
                }
            }
        }
        root.present()?;
        Ok(())
    }

    fn caption(&self) -> String {
        let cases: Vec<String> = self
            .cases
            .iter()
            .map(|c| format!("{} ({} runs)", c.label, c.members.len()))
            .collect();
        format!(
            "{}: per robot, each case's mean over its runs (line, in the case's colour, pattern and marker) with the 95% confidence band of the mean (Student t over the runs; no band with one run). Left, the whole run; right, the tail window on its own scale. Cases: {}.",
            self.title,
            cases.join(", ")
        )
    }
}

/// One column of several cases overlaid, a panel per robot (e.g. the consensus error for
/// delays of 1, 5 and 10 samples): each case's ensemble mean with its 95% band. `cases`: a
/// label and the run directories of its members each.
pub fn compare_runs(
    out: &Path,
    title: &str,
    col: &str,
    y_label: &str,
    cases: &[(String, Vec<std::path::PathBuf>)],
) -> Result<()> {
    load_font()?;
    let col = COLUMNS
        .iter()
        .position(|x| *x == col)
        .with_context(|| format!("no column {col}"))?;
    let cases: Vec<Case> = cases
        .iter()
        .map(|(label, dirs)| {
            let members = dirs.iter().map(|d| read(d)).collect::<Result<_>>()?;
            Ok(Case {
                label: label.clone(),
                members,
            })
        })
        .collect::<Result<_>>()?;
    let figure = CompareFigure {
        title,
        col,
        y_label,
        cases,
    };
    if figure.robots() == 0 {
        bail!("no rows to compare");
    }
    save(out, Png::Small, &figure)
}

/// Phase portraits of a run: velocity against position, one line per robot (Figure 19).
struct PhaseFigure {
    run: String,
    robots: Vec<Series>,
}

impl Figure for PhaseFigure {
    fn size(&self) -> (u32, u32) {
        (900, 800)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let x = range(&self.robots, 0, 0.0);
        let v = range(&self.robots, 1, 0.0);
        let mut chart = chart(
            root,
            "Phase portraits: velocity against position",
            x,
            v,
            ("position a_l1 (m)", "velocity a_l2 (m/s)"),
        )?;
        for (l, s) in self.robots.iter().enumerate() {
            let pts: Vec<(f64, f64)> = s.cols[0]
                .iter()
                .zip(&s.cols[1])
                .filter(|(x, v)| x.is_finite() && v.is_finite())
                .map(|(x, v)| (*x, *v))
                .collect();
            draw_line(&mut chart, &pts, l, Some(format!("robot {}", l + 1)))?;
        }
        legend(&mut chart)?;
        root.present()?;
        Ok(())
    }

    fn caption(&self) -> String {
        format!(
            "Phase portraits (the paper's Figure 19): each robot's velocity against its position over run `{}`, from its start to the consensus point; markers every twelfth of the run.",
            self.run
        )
    }
}

/// Phase portraits of the run in `dir`, into `out`.
pub fn phase_portrait(dir: &Path, out: &Path) -> Result<()> {
    load_font()?;
    let run = dir.file_name().map_or(dir.display().to_string(), |n| {
        n.to_string_lossy().into_owned()
    });
    save(
        out,
        Png::Small,
        &PhaseFigure {
            run,
            robots: read(dir)?,
        },
    )
}

/// Lines over time, one per label, in one panel.
struct LinesFigure<'a> {
    title: &'a str,
    y_label: &'a str,
    caption: &'a str,
    series: &'a [(String, Vec<(f64, f64)>)],
}

impl Figure for LinesFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1100, 500)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let all = || self.series.iter().flat_map(|s| s.1.iter());
        let t_max = all().map(|p| p.0).fold(1e-9, f64::max);
        let y = padded(all().map(|p| p.1));
        let mut chart = chart(
            root,
            self.title,
            (0.0, t_max),
            y,
            ("time (s)", self.y_label),
        )?;
        for (k, (label, s)) in self.series.iter().enumerate() {
            let pts: Vec<(f64, f64)> = s.iter().copied().filter(|p| p.1.is_finite()).collect();
            draw_line(&mut chart, &pts, k, Some(label.clone()))?;
        }
        legend(&mut chart)?;
        root.present()?;
        Ok(())
    }

    fn caption(&self) -> String {
        format!("{}: {}", self.title, self.caption)
    }
}

/// Lines over time, one per label, in one panel, into `out`; `caption` says what they are.
pub fn lines(
    out: &Path,
    title: &str,
    y_label: &str,
    caption: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    load_font()?;
    if !series
        .iter()
        .flat_map(|s| s.1.iter())
        .any(|p| p.1.is_finite())
    {
        bail!("nothing to plot");
    }
    save(
        out,
        Png::Small,
        &LinesFigure {
            title,
            y_label,
            caption,
            series,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plots::tests::robot;

    #[test]
    fn an_ensemble_band_is_the_t_interval_of_the_mean_per_step() {
        let case = Case {
            label: "c".into(),
            members: vec![vec![robot(|_| 1.0)], vec![robot(|_| 3.0)]],
        };
        let curve = ensemble(&case, 0, 2, 0.0);
        assert_eq!(curve.len(), 400);
        // Two members at 1 and 3: mean 2, sd sqrt(2), half-width t975(1) sqrt(2) / sqrt(2).
        let (_, mean, half) = curve[0];
        assert_eq!(mean, 2.0);
        assert!((half - 12.706).abs() < 1e-3, "{half}");
    }
}
