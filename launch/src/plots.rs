//! Plots of a run, drawn from its `trajectory.csv` (so in-process and distributed runs, and
//! old run directories, are plotted the same way), each as PNG and SVG from one drawing, with
//! its caption generated beside it (`<figure>.caption.md`):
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
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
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

/// Twelve colours that stay apart on white (Tableau's ten, navy and black): no two lines of a
/// figure share one below 13 robots; beyond, the robots are drawn as their spread.
const COLOURS: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 128),
    RGBColor(0, 0, 0),
];

/// Line patterns, as (dash, gap) in pixels: solid, dashed, dotted, long dashes.
const DASHES: [Option<(u32, u32)>; 4] = [None, Some((10, 5)), Some((2, 4)), Some((18, 6))];

/// Marker shapes, as polygons in pixels around the point: circle (an octagon), triangle,
/// square, diamond.
const MARKERS: [&[(i32, i32)]; 4] = [
    &[
        (2, -5),
        (5, -2),
        (5, 2),
        (2, 5),
        (-2, 5),
        (-5, 2),
        (-5, -2),
        (-2, -5),
    ],
    &[(0, -6), (5, 4), (-5, 4)],
    &[(-4, -4), (4, -4), (4, 4), (-4, 4)],
    &[(0, -6), (5, 0), (0, 6), (-5, 0)],
];

/// More robots than this are drawn as their mean and the band of their spread.
const MAX_LINES: usize = COLOURS.len();

/// How the `k`-th line of a figure is told apart from the others, in grey print too: its
/// colour, its dash pattern and its marker (every combination differs for `k < 12`).
#[derive(Debug, Clone, Copy)]
struct Look {
    colour: RGBColor,
    dash: Option<(u32, u32)>,
    marker: &'static [(i32, i32)],
}

fn look(k: usize) -> Look {
    Look {
        colour: COLOURS[k % COLOURS.len()],
        dash: DASHES[k % DASHES.len()],
        marker: MARKERS[(k + k / DASHES.len()) % MARKERS.len()],
    }
}

/// A panel: one column per robot, with title and y label.
struct Panel<'a> {
    col: usize,
    title: &'a str,
    y_label: &'a str,
}

/// The finite range of `values`, padded by 5% (`(-1, 1)` without a finite value).
fn padded(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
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

/// The range of column `col` over the robots, from time `from_s` on.
fn range(robots: &[Series], col: usize, from_s: f64) -> (f64, f64) {
    padded(robots.iter().flat_map(|s| {
        s.t.iter()
            .zip(&s.cols[col])
            .filter(move |(t, _)| **t >= from_s)
            .map(|(_, v)| *v)
    }))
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

/// A figure drawn the same on any backend: the PNG and the SVG come from one drawing.
trait Figure: Sync {
    /// Its size in pixels.
    fn size(&self) -> (u32, u32);

    /// Draws it on `root`.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static;

    /// Its caption: what it shows, of which run, and what is left at the end.
    fn caption(&self) -> String;
}

/// Writes `png` (compressed as `encoding`), the same figure as SVG beside it and its caption
/// as `<stem>.caption.md`, each renamed into place (a full disk leaves no half-written file).
fn save(png: &Path, encoding: Png, figure: &impl Figure) -> Result<()> {
    let size = figure.size();
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    figure.draw(&BitMapBackend::with_buffer(&mut buf, size).into_drawing_area())?;
    let mut file = Vec::new();
    encode_png(&mut file, size, encoding, &buf)?;
    common::io::atomic::write_replacing(png, &file)
        .with_context(|| format!("writing {}", png.display()))?;
    let mut svg = String::new();
    figure.draw(&SVGBackend::with_string(&mut svg, size).into_drawing_area())?;
    let svg_path = png.with_extension("svg");
    common::io::atomic::write_replacing(&svg_path, svg.as_bytes())
        .with_context(|| format!("writing {}", svg_path.display()))?;
    let stem = png
        .file_stem()
        .map_or("figure".into(), |s| s.to_string_lossy());
    let caption = png.with_file_name(format!("{stem}.caption.md"));
    let text = format!(
        "![{stem}]({})\n\n{}\n",
        png.file_name().map_or("".into(), |s| s.to_string_lossy()),
        figure.caption()
    );
    common::io::atomic::write_replacing(&caption, text.as_bytes())
        .with_context(|| format!("writing {}", caption.display()))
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

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A chart over `x` and `y` in `area`, with its caption, mesh and axis labels.
fn chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: &str,
    x: (f64, f64),
    y: (f64, f64),
    labels: (&str, &str),
) -> Result<Chart<'a, DB>>
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(38)
        .y_label_area_size(70)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    chart
        .configure_mesh()
        .x_desc(labels.0)
        .y_desc(labels.1)
        .label_style(("sans-serif", 14))
        .draw()?;
    Ok(chart)
}

/// Draws one line in the `k`-th look: its dash pattern, and its marker every twelfth of the
/// points, shifted by `k` so that the markers of coinciding lines fall apart; `label` names it
/// in the legend.
fn draw_line<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    pts: &[(f64, f64)],
    k: usize,
    label: Option<String>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let look = look(k);
    let style = look.colour.stroke_width(2);
    let series = match look.dash {
        None => chart.draw_series(LineSeries::new(pts.iter().copied(), style))?,
        Some((dash, gap)) => {
            chart.draw_series(DashedLineSeries::new(pts.iter().copied(), dash, gap, style))?
        }
    };
    if let Some(label) = label {
        series.label(label).legend(move |(x, y)| {
            EmptyElement::at((x, y))
                + PathElement::new(vec![(0, 0), (22, 0)], look.colour.stroke_width(2))
                + Polygon::new(
                    look.marker
                        .iter()
                        .map(|&(dx, dy)| (dx + 11, dy))
                        .collect::<Vec<_>>(),
                    look.colour.filled(),
                )
        });
    }
    let every = (pts.len() / 12).max(1);
    let shift = (k * every / 7) % every;
    chart.draw_series(pts.iter().skip(shift).step_by(every).map(|&p| {
        EmptyElement::at(p) + Polygon::new(look.marker.to_vec(), look.colour.filled())
    }))?;
    Ok(())
}

/// Draws the legend of the lines drawn so far, in the upper right corner.
fn legend<'a, DB: DrawingBackend + 'a>(chart: &mut Chart<'a, DB>) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// A band between `lower` and `upper` (the same times), filled in `colour`.
fn draw_band<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    lower: &[(f64, f64)],
    upper: &[(f64, f64)],
    colour: RGBColor,
    label: Option<String>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let outline: Vec<(f64, f64)> = upper.iter().chain(lower.iter().rev()).copied().collect();
    let fill = colour.mix(0.22).filled();
    let series = chart.draw_series(std::iter::once(Polygon::new(outline, fill)))?;
    if let Some(label) = label {
        series.label(label).legend(move |(x, y)| {
            Rectangle::new([(x, y - 5), (x + 22, y + 5)], colour.mix(0.22).filled())
        });
    }
    Ok(())
}

/// The points of column `col` of a series, finite ones, from `from_s` on.
fn points(s: &Series, col: usize, from_s: f64) -> Vec<(f64, f64)> {
    s.t.iter()
        .zip(&s.cols[col])
        .filter(|(t, v)| **t >= from_s && v.is_finite())
        .map(|(t, v)| (*t, *v))
        .collect()
}

/// Mean, lowest and highest of column `col` over the robots at each step from `from_s` on
/// (the steps every robot recorded).
fn spread(robots: &[Series], col: usize, from_s: f64) -> [Vec<(f64, f64)>; 3] {
    let steps = robots.iter().map(|s| s.t.len()).min().unwrap_or(0);
    let mut out: [Vec<(f64, f64)>; 3] = Default::default();
    for u in 0..steps {
        let t = robots[0].t[u];
        let values: Vec<f64> = robots
            .iter()
            .map(|s| s.cols[col][u])
            .filter(|v| v.is_finite())
            .collect();
        if t < from_s || values.is_empty() {
            continue;
        }
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        out[0].push((t, mean));
        out[1].push((t, lo));
        out[2].push((t, hi));
    }
    out
}

/// A shaded time window with its label.
struct Shade {
    from_s: f64,
    to_s: f64,
    label: String,
}

/// The last time in the records.
fn t_max(robots: &[Series]) -> f64 {
    robots
        .iter()
        .filter_map(|s| s.t.last().copied())
        .fold(0.0, f64::max)
        .max(1e-9)
}

/// Where the tail window starts in records that end at `t_max` and step by `ts`: the window
/// the summary's tail figures are taken over ([`common::eval::metrics::tail_s`] of the run's
/// duration, `t_max + ts`).
fn tail_from(t_max: f64, ts: f64) -> f64 {
    t_max + ts - common::eval::metrics::tail_s(t_max + ts)
}

/// The sample period of the records (0 with fewer than two rows).
fn sample_period(robots: &[Series]) -> f64 {
    robots
        .first()
        .and_then(|s| Some(s.t.get(1)? - s.t.first()?))
        .unwrap_or(0.0)
}

/// Panels stacked in `area`: each the whole run (two thirds of the width, with the legend) and
/// beside it the tail window on its own scale, so that the steady state is not a flat line
/// under the start-up transient. A line per robot in its look, or beyond [`MAX_LINES`] robots
/// their mean and the band from the lowest to the highest; shaded windows behind.
fn draw_panels<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    robots: &[Series],
    panels: &[Panel<'_>],
    shades: &[Shade],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let t_max = t_max(robots);
    let ts = sample_period(robots);
    let tail = tail_from(t_max, ts);
    for (area, p) in area.split_evenly((panels.len(), 1)).iter().zip(panels) {
        let (whole, steady) = area.split_horizontally(area.dim_in_pixel().0 * 2 / 3);
        for (part, from_s) in [(&whole, 0.0), (&steady, tail)] {
            let title = if from_s > 0.0 {
                format!("last {:.2} s", t_max + ts - tail)
            } else {
                p.title.to_string()
            };
            let (lo, hi) = range(robots, p.col, from_s);
            let mut chart = chart(
                part,
                &title,
                (from_s, t_max),
                (lo, hi),
                ("time (s)", p.y_label),
            )?;
            for (k, w) in shades.iter().enumerate() {
                if w.to_s < from_s {
                    continue;
                }
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(w.from_s.max(from_s), lo), (w.to_s.min(t_max), hi)],
                    RGBAColor(214, 39, 40, 0.10).filled(),
                )))?;
                if from_s == 0.0 {
                    // Labels of overlapping windows stack downwards.
                    chart.draw_series(std::iter::once(Text::new(
                        w.label.clone(),
                        (w.from_s, hi - (hi - lo) * (0.02 + 0.07 * k as f64)),
                        ("sans-serif", 13),
                    )))?;
                }
            }
            let labelled = from_s == 0.0;
            if robots.len() > MAX_LINES {
                let [mean, lower, upper] = spread(robots, p.col, from_s);
                let n = robots.len();
                let label = |s: String| labelled.then_some(s);
                draw_band(
                    &mut chart,
                    &lower,
                    &upper,
                    COLOURS[0],
                    label(format!("lowest to highest of {n} robots")),
                )?;
                draw_line(&mut chart, &mean, 0, label(format!("mean of {n} robots")))?;
            } else {
                for (l, s) in robots.iter().enumerate() {
                    let label = labelled.then(|| format!("robot {}", l + 1));
                    draw_line(&mut chart, &points(s, p.col, from_s), l, label)?;
                }
            }
            if labelled {
                legend(&mut chart)?;
            }
        }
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
}

impl RunContext<'_> {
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

/// Draws the plots; a failure (no font, no rows) is reported, not fatal: the records are what counts.
pub(crate) fn draw_plots(dir: &Path) {
    if !dir.join("trajectory.csv").exists() {
        return;
    }
    if let Err(e) = plot_run(dir) {
        tracing::warn!("no plots: {e:#}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A robot's records: `d1` from `d1(t)`, the other columns 0, at Ts = 0.05 s for 20 s.
    fn robot(d1: impl Fn(f64) -> f64) -> Series {
        let t: Vec<f64> = (0..400).map(|u| u as f64 * 0.05).collect();
        let mut cols = vec![vec![0.0; t.len()]; COLUMNS.len()];
        cols[2] = t.iter().map(|&t| d1(t)).collect();
        cols[8] = t.clone();
        Series { t, cols }
    }

    #[test]
    fn twelve_lines_have_twelve_colours_and_the_first_four_differ_in_pattern_and_marker() {
        let colours: std::collections::BTreeSet<(u8, u8, u8)> = (0..12)
            .map(|k| look(k).colour)
            .map(|c| (c.0, c.1, c.2))
            .collect();
        assert_eq!(colours.len(), 12);
        for a in 0..4 {
            for b in 0..a {
                assert_ne!(look(a).dash, look(b).dash, "{a} {b}");
                assert_ne!(look(a).marker, look(b).marker, "{a} {b}");
            }
        }
    }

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

    #[test]
    fn the_spread_of_many_robots_is_their_mean_lowest_and_highest() {
        let robots: Vec<Series> = (0..3).map(|k| robot(move |_| k as f64)).collect();
        let [mean, lo, hi] = spread(&robots, 2, 19.0);
        assert_eq!(mean.len(), 20);
        assert_eq!((mean[0].1, lo[0].1, hi[0].1), (1.0, 0.0, 2.0));
        assert!((mean[0].0 - 19.0).abs() < 1e-9);
    }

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
