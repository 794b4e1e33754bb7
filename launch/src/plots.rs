//! PNG plots of a run, drawn from its `trajectory.csv` (so in-process and distributed runs, and
//! old run directories, are plotted the same way):
//!
//! - `states.png`: position and velocity of every robot (the paper's Figures 4-5);
//! - `consensus.png`: consensus error `d1`, `d2` (Figure 7);
//! - `inputs.png`: `v1`, `v2` and the applied `v` (Figures 8-9);
//! - `approximation.png`: the learned model's one-step velocity prediction error `xi` (Figure 6);
//! - `attacks.png`, for runs with an attack script (`attack.toml` in the run directory): the
//!   positions and consensus errors with the attack windows shaded, and every defence alarm per
//!   robot and time (the paper's Figures 10-12).
//!
//! Text needs a TrueType font: DejaVu Sans from Debian's `fonts-dejavu-core` (installed by
//! `scripts/setup.sh`). Without it the plots are skipped with a warning, never the run.

use anyhow::{bail, Context, Result};
use common::io::exit::BadInput;
use plotters::prelude::*;
use std::path::Path;

/// Where the font is read from.
pub const FONT_PATH: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// One robot's time series.
#[derive(Debug, Default, Clone)]
struct Series {
    t: Vec<f64>,
    cols: Vec<Vec<f64>>,
}

/// The columns plotted, by CSV name (indices into `Series::cols`).
const COLUMNS: [&str; 10] = [
    "x1", "x2", "d1", "d2", "v1", "v2", "v", "xi", "t_s", "flags",
];

/// The values plotted of one row, in the order of [`COLUMNS`].
fn columns(r: &common::trace::StepRecord) -> [f64; COLUMNS.len()] {
    [
        r.state[0],
        r.state[1],
        r.d[0],
        r.d[1],
        r.v1,
        r.v2,
        r.v,
        r.xi,
        r.t_s,
        r.flags as f64,
    ]
}

fn read(dir: &Path) -> Result<Vec<Series>> {
    let path = dir.join("trajectory.csv");
    // What cannot be read is the input's fault: `launch plot` exits 2 for it.
    let text =
        std::fs::read_to_string(&path).map_err(|e| BadInput(format!("{}: {e}", path.display())))?;
    let rows = common::io::record::read_rows(&text, &path.display().to_string())
        .map_err(|e| BadInput(e.to_string()))?;
    let mut robots: Vec<Series> = Vec::new();
    for r in &rows {
        let l = r.robot.index();
        if l >= 1000 {
            bail!("{}: robot {}", path.display(), r.robot.number());
        }
        if robots.len() <= l {
            robots.resize(
                l + 1,
                Series {
                    t: vec![],
                    cols: vec![vec![]; COLUMNS.len()],
                },
            );
        }
        let s = &mut robots[l];
        for (k, v) in columns(r).into_iter().enumerate() {
            s.cols[k].push(v);
        }
        s.t.push(r.t_s);
    }
    Ok(robots)
}

fn load_font() -> Result<()> {
    use std::sync::OnceLock;
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let bytes = std::fs::read(FONT_PATH).map_err(|e| format!("{FONT_PATH}: {e}"))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| "invalid font".to_string())
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// A panel: one column per robot, with title and y label.
struct Panel<'a> {
    col: usize,
    title: &'a str,
    y_label: &'a str,
}

fn range(robots: &[Series], col: usize) -> (f64, f64) {
    let (lo, hi) = robots
        .iter()
        .flat_map(|s| s.cols[col].iter().copied())
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

/// How a figure's PNG is compressed.
#[derive(Debug, Clone, Copy)]
enum Png {
    /// A run's own figures, drawn after every run: fast deflate (about 30 ms for the four of the
    /// paper run against 40 ms with plotters' writer, files about twice as large).
    Fast,
    /// The experiments' figures, which are kept: best deflate (files a quarter the size of
    /// plotters' writer's, twice the time).
    Small,
}

/// Draws a figure of `size` in memory and writes it as a PNG (the `Sub` row filter; plotters'
/// own writer filters every row adaptively).
fn png_figure(
    path: &Path,
    size: (u32, u32),
    encoding: Png,
    draw: impl FnOnce(Area<'_>) -> Result<()>,
) -> Result<()> {
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    draw(BitMapBackend::with_buffer(&mut buf, size).into_drawing_area())?;
    // Encoded in memory and renamed into place: a full disk leaves no half-written figure.
    let mut file = Vec::new();
    encode_png(&mut file, size, encoding, &buf)?;
    common::io::atomic::write_replacing(path, &file)
        .with_context(|| format!("writing {}", path.display()))
}

/// `rgb` (`size`, 8-bit RGB) as a PNG into `out`.
fn encode_png(out: &mut Vec<u8>, size: (u32, u32), encoding: Png, rgb: &[u8]) -> Result<()> {
    let mut png = png::Encoder::new(out, size.0, size.1);
    png.set_color(png::ColorType::Rgb);
    png.set_depth(png::BitDepth::Eight);
    png.set_compression(match encoding {
        Png::Fast => png::Compression::Fast,
        Png::Small => png::Compression::Default,
    });
    png.set_filter(png::FilterType::Sub);
    png.write_header()?.write_image_data(rgb)?;
    Ok(())
}

fn figure(path: &Path, title: &str, robots: &[Series], panels: &[Panel<'_>]) -> Result<()> {
    png_figure(
        path,
        (1100, 340 * panels.len() as u32 + 40),
        Png::Fast,
        |root| {
            root.fill(&WHITE)?;
            let root = root.titled(title, ("sans-serif", 26))?;
            draw_panels(&root, robots, panels, &[])?;
            root.present()?;
            Ok(())
        },
    )
}

/// A shaded time window with its label.
struct Shade {
    from_s: f64,
    to_s: f64,
    label: String,
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// The last time in the records.
fn t_max(robots: &[Series]) -> f64 {
    robots
        .iter()
        .filter_map(|s| s.t.last().copied())
        .fold(0.0, f64::max)
        .max(1e-9)
}

/// Panels stacked in `area`, one line per robot, with shaded windows.
fn draw_panels(
    area: &Area<'_>,
    robots: &[Series],
    panels: &[Panel<'_>],
    shades: &[Shade],
) -> Result<()> {
    let t_max = t_max(robots);
    for (area, p) in area.split_evenly((panels.len(), 1)).iter().zip(panels) {
        let (lo, hi) = range(robots, p.col);
        let mut chart = ChartBuilder::on(area)
            .caption(p.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_max, lo..hi)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(p.y_label)
            .label_style(("sans-serif", 15))
            .draw()?;
        for (k, w) in shades.iter().enumerate() {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(w.from_s, lo), (w.to_s.min(t_max), hi)],
                RGBAColor(214, 39, 40, 0.10).filled(),
            )))?;
            // Labels of overlapping windows stack downwards.
            chart.draw_series(std::iter::once(Text::new(
                w.label.clone(),
                (w.from_s, hi - (hi - lo) * (0.02 + 0.07 * k as f64)),
                ("sans-serif", 14),
            )))?;
        }
        for (l, s) in robots.iter().enumerate() {
            let c = COLOURS[l % COLOURS.len()];
            let pts =
                s.t.iter()
                    .zip(&s.cols[p.col])
                    .filter(|(_, v)| v.is_finite())
                    .map(|(t, v)| (*t, *v));
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(2)))?
                .label(format!("robot {}", l + 1))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    Ok(())
}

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

/// Draws the run's plots into its directory; returns the files written.
pub fn plot_run(dir: &Path) -> Result<Vec<String>> {
    load_font()?;
    let robots = read(dir)?;
    if robots.is_empty() {
        bail!("trajectory.csv has no rows");
    }
    // One thread per figure: most of the time is rasterising and PNG encoding, each figure's own.
    let attacked = dir.join("attack.toml").exists();
    let robots = &robots;
    std::thread::scope(|scope| {
        let mut jobs: Vec<_> = RUN_FIGURES
            .iter()
            .map(|(file, title, panels)| {
                let job = scope.spawn(move || {
                    figure(&dir.join(file), title, robots, panels)
                        .with_context(|| format!("drawing {file}"))
                });
                (file.to_string(), job)
            })
            .collect();
        if attacked {
            let job = scope.spawn(|| attack_figure(dir, robots).context("drawing attacks.png"));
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
fn attack_figure(dir: &Path, robots: &[Series]) -> Result<()> {
    let shades = attack_shades(dir, robots)?;
    let strip_h = 110 + 50 * robots.len() as u32;
    let path = dir.join("attacks.png");
    png_figure(&path, (1100, 2 * 340 + strip_h + 40), Png::Fast, |root| {
        root.fill(&WHITE)?;
        let root = root.titled("Under attack (shaded: attack windows)", ("sans-serif", 26))?;
        let (top, strip) = root.split_vertically(2 * 340);
        draw_panels(
            &top,
            robots,
            &[
                panel(0, "position a_l1", "position (m)"),
                panel(2, "consensus error d_l1", "error (m)"),
            ],
            &shades,
        )?;
        draw_alarms(&strip, robots, &shades)?;
        root.present()?;
        Ok(())
    })
}

/// A strip with a row per robot marking the steps on which each defence raised an alarm.
fn draw_alarms(strip: &Area<'_>, robots: &[Series], shades: &[Shade]) -> Result<()> {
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
        .y_labels(n)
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

/// One column of several runs overlaid, a panel per robot (e.g. the consensus error for delays
/// of 1, 5 and 10 samples). `runs`: a label and a run directory each.
pub fn compare_runs(
    out: &Path,
    title: &str,
    col: &str,
    y_label: &str,
    runs: &[(String, std::path::PathBuf)],
) -> Result<()> {
    load_font()?;
    let c = COLUMNS
        .iter()
        .position(|x| *x == col)
        .with_context(|| format!("no column {col}"))?;
    let data: Vec<(String, Vec<Series>)> = runs
        .iter()
        .map(|(label, dir)| Ok((label.clone(), read(dir)?)))
        .collect::<Result<_>>()?;
    let robots = data.iter().map(|d| d.1.len()).max().unwrap_or(0);
    if robots == 0 {
        bail!("no rows to compare");
    }
    png_figure(out, (1100, 260 * robots as u32 + 40), Png::Small, |root| {
        root.fill(&WHITE)?;
        let root = root.titled(title, ("sans-serif", 26))?;
        for (l, area) in root.split_evenly((robots, 1)).iter().enumerate() {
            let per_robot: Vec<Series> = data.iter().filter_map(|d| d.1.get(l).cloned()).collect();
            let (lo, hi) = range(&per_robot, c);
            let mut chart = ChartBuilder::on(area)
                .caption(format!("robot {}", l + 1), ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..t_max(&per_robot), lo..hi)?;
            chart
                .configure_mesh()
                .x_desc("time (s)")
                .y_desc(y_label)
                .label_style(("sans-serif", 14))
                .draw()?;
            for (k, (label, series)) in data.iter().enumerate() {
                let Some(s) = series.get(l) else { continue };
                let colour = COLOURS[k % COLOURS.len()];
                let pts =
                    s.t.iter()
                        .zip(&s.cols[c])
                        .filter(|(_, v)| v.is_finite())
                        .map(|(t, v)| (*t, *v));
                chart
                    .draw_series(LineSeries::new(pts, colour.stroke_width(2)))?
                    .label(label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 13))
                .position(SeriesLabelPosition::UpperRight)
                .draw()?;
        }
        root.present()?;
        Ok(())
    })
}

/// Phase portraits of a run: velocity against position, one line per robot (Figure 19).
pub fn phase_portrait(dir: &Path, out: &Path) -> Result<()> {
    load_font()?;
    let robots = read(dir)?;
    let (xl, xh) = range(&robots, 0);
    let (vl, vh) = range(&robots, 1);
    png_figure(out, (900, 800), Png::Small, |root| {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Phase portraits: velocity against position",
                ("sans-serif", 24),
            )
            .margin(14)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(xl..xh, vl..vh)?;
        chart
            .configure_mesh()
            .x_desc("position a_l1 (m)")
            .y_desc("velocity a_l2 (m/s)")
            .label_style(("sans-serif", 15))
            .draw()?;
        for (l, s) in robots.iter().enumerate() {
            let c = COLOURS[l % COLOURS.len()];
            let pts = s.cols[0]
                .iter()
                .zip(&s.cols[1])
                .filter(|(x, v)| x.is_finite() && v.is_finite())
                .map(|(x, v)| (*x, *v));
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(1)))?
                .label(format!("robot {}", l + 1))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
        root.present()?;
        Ok(())
    })
}

/// Lines over time, one per label, in one panel.
pub fn lines(
    out: &Path,
    title: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    load_font()?;
    let pts = || {
        series
            .iter()
            .flat_map(|s| s.1.iter())
            .filter(|p| p.1.is_finite())
    };
    let t_max = pts().map(|p| p.0).fold(1e-9, f64::max);
    let (lo, hi) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    if !lo.is_finite() {
        bail!("nothing to plot");
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    png_figure(out, (1100, 500), Png::Small, |root| {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(y_label)
            .label_style(("sans-serif", 15))
            .draw()?;
        for (k, (label, s)) in series.iter().enumerate() {
            let c = COLOURS[k % COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    s.iter().copied().filter(|p| p.1.is_finite()),
                    c.stroke_width(2),
                ))?
                .label(label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
        root.present()?;
        Ok(())
    })
}

/// Draws the plots; a failure (no font, no rows) is reported, not fatal: the records are what counts.
pub(crate) fn draw_plots(dir: &Path) {
    if !dir.join("trajectory.csv").exists() {
        return;
    }
    if let Err(e) = plot_run(dir) {
        tracing::warn!("no plots: {e:#}");
    }
}
