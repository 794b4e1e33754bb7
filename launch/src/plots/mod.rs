//! Figures. A run's are drawn from its `trajectory.csv` (so in-process and distributed runs, and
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
//! This module holds what every figure shares (reading the records, the lines' looks, the
//! charts, bands and panels, and writing PNG, SVG and caption); `run` draws a run's figures,
//! `experiment` the experiments' (ensemble means with their bands, phase portraits, lines).
//!
//! Text needs a TrueType font: DejaVu Sans from Debian's `fonts-dejavu-core` (installed by
//! `scripts/setup.sh`). Without it the plots are skipped with a warning, never the run.

use anyhow::{bail, Context, Result};
use common::io::exit::BadInput;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

mod experiment;
mod run;

pub use experiment::{compare_runs, lines, phase_portrait};
pub use run::plot_run;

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
pub(super) mod tests {
    use super::*;

    /// A robot's records: `d1` from `d1(t)`, the other columns 0, at Ts = 0.05 s for 20 s.
    pub(super) fn robot(d1: impl Fn(f64) -> f64) -> Series {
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
    fn the_spread_of_many_robots_is_their_mean_lowest_and_highest() {
        let robots: Vec<Series> = (0..3).map(|k| robot(move |_| k as f64)).collect();
        let [mean, lo, hi] = spread(&robots, 2, 19.0);
        assert_eq!(mean.len(), 20);
        assert_eq!((mean[0].1, lo[0].1, hi[0].1), (1.0, 0.0, 2.0));
        assert!((mean[0].0 - 19.0).abs() < 1e-9);
    }
}
