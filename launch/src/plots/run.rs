//! A run's figures: states, consensus errors, inputs and the approximation error (the paper's
//! Figures 4-9), and under an attack script the attack figure with every alarm (Figures
//! 10-12), each with its caption.

use anyhow::{bail, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

use super::{
    draw_panels, load_font, read, sample_period, save, t_max, tail_from, Figure, Panel, Png,
    Series, Shade, COLOURS, MAX_LINES,
};

/// A panel of a figure: a column of the trajectory, its title and its axis label.
const fn panel(col: usize, title: &'static str, y_label: &'static str) -> Panel<'static> {
    Panel {
        col,
        title,
        y_label,
    }
}

/// The figures of every run: file, title, panels.
const RUN_FIGURES: [(&str, &str, &[Panel<'static>]); 4] = [
    (
        "states.png",
        "Robot states",
        &[
            panel(0, "position a_l1", "position (m)"),
            panel(1, "velocity a_l2", "velocity (m/s)"),
        ],
    ),
    (
        "consensus.png",
        "Consensus error, eq. (10)",
        &[
            panel(2, "d_l1 (position)", "error (m)"),
            panel(3, "d_l2 (velocity)", "error (m/s)"),
        ],
    ),
    (
        "inputs.png",
        "Control inputs, v = v1 + v2 / k_hat",
        &[
            panel(4, "v1: fuzzy feed-forward, eq. (3)", "v1"),
            panel(5, "v2: robust MPC, Theorem 5.1", "v2 (m/s per step)"),
            panel(6, "v: applied command", "v"),
        ],
    ),
    (
        "approximation.png",
        "Approximation error of the learned model",
        &[panel(7, "xi = a2(u) - a2_hat(u), eq. (29)", "error (m/s)")],
    ),
];

/// What a run's figure is drawn from, for its caption: the run directory's name, and the
/// attack windows.
struct RunContext<'a> {
    run: String,
    robots: &'a [Series],
    shades: &'a [Shade],
}

impl RunContext<'_> {
    /// The caption's common part: the run, its robots and time, the panels' layout, the windows,
    /// and what is left at the end in `cols`.
    fn caption(&self, what: &str, cols: &[(usize, &str, &str)]) -> String {
        let t_max = t_max(self.robots);
        let ts = sample_period(self.robots);
        let n = self.robots.len();
        let mut text = format!(
            "{what}, run `{}`: {n} robots, 0 to {t_max:.2} s. Left, the whole run; right, the last {:.2} s (the tail window of summary.json) on its own scale. ",
            self.run,
            t_max + ts - tail_from(t_max, ts)
        );
        text += &if n > MAX_LINES {
            format!("With {n} robots each panel shows their mean (line) and the band from the lowest to the highest. ")
        } else {
            "Each robot has its own colour, line pattern and marker. ".into()
        };
        if !self.shades.is_empty() {
            let windows: Vec<String> = self
                .shades
                .iter()
                .map(|w| format!("{} ({:.2}-{:.2} s)", w.label, w.from_s, w.to_s))
                .collect();
            text += &format!("Shaded, the attack windows: {}. ", windows.join(", "));
        }
        for &(col, name, unit) in cols {
            let last: Vec<(usize, f64)> = self
                .robots
                .iter()
                .enumerate()
                .filter_map(|(l, s)| Some((l + 1, s.cols[col].last()?.abs())))
                .collect();
            if let Some(&(robot, worst)) = last.iter().max_by(|a, b| a.1.total_cmp(&b.1)) {
                let largest = self.robots[robot - 1].cols[col]
                    .iter()
                    .filter(|v| v.is_finite())
                    .fold(0.0f64, |m, v| m.max(v.abs()));
                text += &format!(
                    "At the last step the largest |{name}| is robot {robot}'s, {worst:.4} {unit} ({:.1}% of its largest over the run). ",
                    100.0 * worst / largest.max(1e-300)
                );
            }
        }
        if let Some(unresolved) = self.unresolved(t_max) {
            text += &if unresolved.is_empty() {
                "After the last window every robot's |d1| at the end is within twice its largest in the tail-long span before the first window.".into()
            } else {
                format!(
                    "Left unresolved after the last window (|d1| at the end more than twice its largest in the tail-long span before the first window): {}.",
                    unresolved.join(", ")
                )
            };
        }
        text.trim_end().to_string()
    }

    /// With attack windows that close before the end: the robots whose `|d1|` at the last step
    /// is more than twice its largest over the span before the first window (as long as a tail
    /// window), each with both numbers; `None` without such windows.
    fn unresolved(&self, t_max: f64) -> Option<Vec<String>> {
        let first = self.shades.iter().map(|w| w.from_s).reduce(f64::min)?;
        let last = self.shades.iter().map(|w| w.to_s).reduce(f64::max)?;
        if last >= t_max {
            return None;
        }
        let span = first - common::eval::metrics::tail_s(first)..first;
        let robots = self.robots.iter().enumerate();
        Some(
            robots
                .filter_map(|(l, s)| {
                    let before =
                        s.t.iter()
                            .zip(&s.cols[2])
                            .filter(|(t, _)| span.contains(*t))
                            .fold(0.0f64, |m, (_, v)| m.max(v.abs()));
                    let end = s.cols[2].last()?.abs();
                    (end > 2.0 * before.max(1e-3)).then(|| {
                        format!("robot {} ({end:.3} m against {before:.3} m before)", l + 1)
                    })
                })
                .collect(),
        )
    }
}

/// One of a run's figures ([`RUN_FIGURES`]).
struct RunFigure<'a> {
    title: &'a str,
    panels: &'a [Panel<'a>],
    context: RunContext<'a>,
}

impl Figure for RunFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 340 * self.panels.len() as u32 + 40)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let root = root.titled(self.title, ("sans-serif", 26))?;
        draw_panels(&root, self.context.robots, self.panels, &[])?;
        root.present()?;
        Ok(())
    }

    fn caption(&self) -> String {
        let cols: Vec<(usize, &str, &str)> = self
            .panels
            .iter()
            .filter(|p| p.col == 2 || p.col == 3)
            .map(|p| {
                (
                    p.col,
                    if p.col == 2 { "d1" } else { "d2" },
                    if p.col == 2 { "m" } else { "m/s" },
                )
            })
            .collect();
        let panels: Vec<&str> = self.panels.iter().map(|p| p.title).collect();
        self.context
            .caption(&format!("{} ({})", self.title, panels.join("; ")), &cols)
    }
}

/// Draws the run's plots into its directory; returns the files written.
pub fn plot_run(dir: &Path) -> Result<Vec<String>> {
    load_font()?;
    let robots = read(dir)?;
    if robots.is_empty() {
        bail!("trajectory.csv has no rows");
    }
    let shades = if dir.join("attack.toml").exists() {
        Some(attack_shades(dir, &robots)?)
    } else {
        None
    };
    let run = dir.file_name().map_or(dir.display().to_string(), |n| {
        n.to_string_lossy().into_owned()
    });
    let context = || RunContext {
        run: run.clone(),
        robots: &robots,
        shades: shades.as_deref().unwrap_or(&[]),
    };
    // One thread per figure: most of the time is rasterising and encoding, each figure's own.
    std::thread::scope(|scope| {
        let mut jobs: Vec<_> = RUN_FIGURES
            .iter()
            .map(|(file, title, panels)| {
                let figure = RunFigure {
                    title,
                    panels,
                    context: RunContext {
                        shades: &[],
                        ..context()
                    },
                };
                let job = scope.spawn(move || {
                    save(&dir.join(file), Png::Fast, &figure)
                        .with_context(|| format!("drawing {file}"))
                });
                (file.to_string(), job)
            })
            .collect();
        if shades.is_some() {
            let figure = AttackFigure { context: context() };
            let job = scope.spawn(move || {
                save(&dir.join("attacks.png"), Png::Fast, &figure).context("drawing attacks.png")
            });
            jobs.push(("attacks.png".into(), job));
        }
        let mut written = Vec::new();
        for (file, job) in jobs {
            match job.join() {
                Ok(drawn) => drawn?,
                Err(_) => anyhow::bail!("drawing {file} panicked"),
            }
            written.push(file);
        }
        Ok(written)
    })
}

/// The attack script's windows as shaded spans, from the run's own scenario and script.
fn attack_shades(dir: &Path, robots: &[Series]) -> Result<Vec<Shade>> {
    let s = common::io::scenario::Scenario::load(&dir.join("scenario.toml"), &[])?;
    let script = common::security::attack::AttackScript::load(
        &dir.join("attack.toml"),
        &s.graph()?,
        s.run.ts_s,
        s.steps(),
    )?;
    let t_end = robots
        .iter()
        .filter_map(|r| r.t.last().copied())
        .fold(0.0, f64::max);
    Ok(script
        .events
        .iter()
        .map(|e| Shade {
            from_s: e.window.from as f64 * s.run.ts_s,
            to_s: e.window.to.map_or(t_end, |t| t as f64 * s.run.ts_s),
            label: format!("{} on {}", e.kind(), e.robot.number()),
        })
        .collect())
}

/// `attacks.png`: positions and consensus errors with the script's windows shaded, and the
/// defences' alarms.
struct AttackFigure<'a> {
    context: RunContext<'a>,
}

impl Figure for AttackFigure<'_> {
    fn size(&self) -> (u32, u32) {
        let strip_h = 110 + 50 * self.context.robots.len().min(64) as u32;
        (1400, 2 * 340 + strip_h + 40)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let root = root.titled("Under attack (shaded: attack windows)", ("sans-serif", 26))?;
        let (top, strip) = root.split_vertically(2 * 340);
        draw_panels(
            &top,
            self.context.robots,
            &[
                panel(0, "position a_l1", "position (m)"),
                panel(2, "consensus error d_l1", "error (m)"),
            ],
            self.context.shades,
        )?;
        draw_alarms(&strip, self.context.robots, self.context.shades)?;
        root.present()?;
        Ok(())
    }

    fn caption(&self) -> String {
        self.context.caption(
            "Positions and consensus errors under attack, and below them each robot's alarms (circle: the measurement guard, cross: a sample guard, bar: authentication)",
            &[(2, "d1", "m")],
        )
    }
}

/// A strip with a row per robot marking the steps on which each defence raised an alarm.
fn draw_alarms<DB: DrawingBackend>(
    strip: &DrawingArea<DB, Shift>,
    robots: &[Series],
    shades: &[Shade],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    use common::trace::flags;
    let n = robots.len();
    let mut chart = ChartBuilder::on(strip)
        .caption(
            "Alarms: o measurement guard, x sample guard, | authentication",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max(robots), 0.5..n as f64 + 0.5)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("robot")
        .y_labels(n.min(32))
        .y_label_formatter(&|y| format!("{}", y.round() as i64))
        .label_style(("sans-serif", 15))
        .draw()?;
    for w in shades {
        chart.draw_series(std::iter::once(Rectangle::new(
            [(w.from_s, 0.5), (w.to_s, n as f64 + 0.5)],
            RGBAColor(214, 39, 40, 0.10).filled(),
        )))?;
    }
    for (l, r) in robots.iter().enumerate() {
        let y = (l + 1) as f64;
        let at = |bits: u32| {
            r.t.iter()
                .zip(&r.cols[9])
                .filter(move |(_, f)| (**f as u32) & bits != 0)
                .map(|(t, _)| *t)
        };
        let c = COLOURS[l % COLOURS.len()];
        chart.draw_series(
            at(flags::MEASUREMENT_ALARM).map(|t| Circle::new((t, y + 0.2), 3, c.filled())),
        )?;
        chart.draw_series(
            at(flags::SAMPLE_ALARM).map(|t| Cross::new((t, y), 3, c.stroke_width(1))),
        )?;
        chart
            .draw_series(at(flags::SAMPLE_FORGED).map(|t| {
                PathElement::new(vec![(t, y - 0.32), (t, y - 0.08)], c.stroke_width(1))
            }))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plots::tests::robot;

    #[test]
    fn the_caption_names_a_robot_left_off_after_the_window_and_the_tail_window() {
        // Robot 1 ends 0.5 m off after a window at 8-12 s; robot 2 settles back to 0.01 m.
        let robots = [robot(|t| if t < 8.0 { 0.01 } else { 0.5 }), robot(|_| 0.01)];
        let shades = [Shade {
            from_s: 8.0,
            to_s: 12.0,
            label: "sensor_bias on 1".into(),
        }];
        let context = RunContext {
            run: "r".into(),
            robots: &robots,
            shades: &shades,
        };
        let text = context.caption("Test", &[(2, "d1", "m")]);
        assert!(text.contains("run `r`: 2 robots, 0 to 19.95 s"), "{text}");
        assert!(text.contains("the last 5.00 s"), "{text}");
        assert!(text.contains("sensor_bias on 1 (8.00-12.00 s)"), "{text}");
        assert!(
            text.contains("largest |d1| is robot 1's, 0.5000 m (100.0%"),
            "{text}"
        );
        assert!(
            text.contains("Left unresolved after the last window")
                && text.contains("robot 1 (0.500 m against 0.010 m before)"),
            "{text}"
        );
        assert!(!text.contains("robot 2 ("), "{text}");
        // Both settled: nothing left.
        let settled = [robot(|_| 0.01), robot(|_| 0.01)];
        let context = RunContext {
            robots: &settled,
            ..context
        };
        assert!(context
            .caption("Test", &[])
            .contains("every robot's |d1| at the end is within twice"));
    }
}
