//! Plots as SVG through plotters (its SVG backend: no system library, no font files): a map in
//! the x-y plane (trajectories, landmarks as crosses, 95 % covariance ellipses) with an
//! optional chart below it, or a chart alone. Every panel has its legend in a column of its
//! own to the right of the data, axes labelled with their units, and integer ticks when the
//! x values are integers (steps).

use std::path::Path;

use nalgebra::Matrix2;
use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;

use super::atomic::write_atomically;

/// What to draw, in world coordinates (metres, y up).
#[derive(Default)]
pub struct SvgPlot {
    /// The title above the map.
    pub title: String,
    /// Polylines: (label, colour `#rrggbb`, points).
    pub paths: Vec<(String, String, Vec<[f64; 2]>)>,
    /// Point sets: (label, colour `#rrggbb`, points), drawn as small crosses.
    pub points: Vec<(String, String, Vec<[f64; 2]>)>,
    /// 95 % ellipses: (centre, covariance, colour `#rrggbb`).
    pub ellipses: Vec<([f64; 2], Matrix2<f64>, String)>,
    /// A chart drawn below the map (for example the error over time).
    pub chart: Option<Chart>,
}

/// A line chart: (label, colour, (x, y) points) per line, on linear or log-log axes.
#[derive(Default)]
pub struct Chart {
    /// The chart's title.
    pub title: String,
    /// The x axis' label, with its unit.
    pub x_label: String,
    /// The y axis' label, with its unit.
    pub y_label: String,
    /// Logarithmic axes.
    pub log_log: bool,
    /// The lines: (label, colour `#rrggbb`, points).
    pub lines: Vec<(String, String, Vec<[f64; 2]>)>,
}

/// Image width, the map's height and a chart's height, in pixels.
const WIDTH: u32 = 800;
const MAP_HEIGHT: u32 = 800;
const CHART_HEIGHT: u32 = 300;
/// The legend column at the right of every panel.
const LEGEND_WIDTH: u32 = 200;
/// Label areas and margin of a panel's axes, in pixels.
const X_LABEL_AREA: u32 = 40;
const Y_LABEL_AREA: u32 = 64;
const MARGIN: u32 = 12;
/// The 95 % quantile of chi-square with 2 degrees of freedom.
const CHI2_95_2DOF: f64 = 5.991;

/// What plotters' errors become.
type PlotResult<T = ()> = Result<T, std::io::Error>;

fn plot_error(e: impl std::fmt::Display) -> std::io::Error {
    std::io::Error::other(format!("plotting failed: {e}"))
}

/// `#rrggbb` as a colour.
fn colour(text: &str) -> PlotResult<RGBColor> {
    let hex = text
        .strip_prefix('#')
        .filter(|h| h.len() == 6)
        .and_then(|h| u32::from_str_radix(h, 16).ok())
        .ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("expected a colour as #rrggbb, found `{text}`"),
            )
        })?;
    Ok(RGBColor((hex >> 16) as u8, (hex >> 8) as u8, hex as u8))
}

/// Writes `plot` to `path` (atomically).
pub fn write_svg(path: &Path, plot: &SvgPlot) -> std::io::Result<()> {
    let height = MAP_HEIGHT + plot.chart.as_ref().map_or(0, |_| CHART_HEIGHT);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let (map, below) = root.split_vertically(MAP_HEIGHT);
        draw_map(&map, plot)?;
        if let Some(chart) = &plot.chart {
            draw_chart(&below, chart)?;
        }
        root.present().map_err(plot_error)?;
    }
    write_atomically(path, |w| w.write_all(svg.as_bytes()))
}

/// Writes `chart` alone as an SVG to `path` (atomically).
pub fn write_chart(path: &Path, chart: &Chart) -> std::io::Result<()> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, CHART_HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        draw_chart(&root, chart)?;
        root.present().map_err(plot_error)?;
    }
    write_atomically(path, |w| w.write_all(svg.as_bytes()))
}

/// The legend column: a colour swatch and a label per entry.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(&str, RGBColor)],
) -> PlotResult {
    for (k, (label, colour)) in entries.iter().enumerate() {
        let y = 48 + 20 * k as i32;
        area.draw(&Rectangle::new([(8, y), (20, y + 12)], colour.filled()))
            .map_err(plot_error)?;
        area.draw(&Text::new(
            label.to_string(),
            (26, y),
            ("sans-serif", 13).into_font(),
        ))
        .map_err(plot_error)?;
    }
    Ok(())
}

/// `[lo, hi]` of the points, or the unit box when there are none.
fn bounds<'a>(points: impl Iterator<Item = &'a [f64; 2]>) -> ([f64; 2], [f64; 2]) {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in points {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if lo[0].is_finite() {
        (lo, hi)
    } else {
        ([0.0; 2], [1.0; 2])
    }
}

/// The 95 % ellipse of `covariance` about `centre` as a closed polygon:
/// `c + √(χ²₀.₉₅ λᵢ) vᵢ` along the eigenvectors.
fn ellipse_outline(centre: &[f64; 2], covariance: &Matrix2<f64>) -> Vec<(f64, f64)> {
    let eig = covariance.symmetric_eigen();
    let axes: Vec<_> = (0..2)
        .map(|i| eig.eigenvectors.column(i) * (CHI2_95_2DOF * eig.eigenvalues[i].max(0.0)).sqrt())
        .collect();
    (0..=48)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / 48.0;
            let p = axes[0] * a.cos() + axes[1] * a.sin();
            (centre[0] + p[0], centre[1] + p[1])
        })
        .collect()
}

/// The map panel: equal scales on both axes, metres.
fn draw_map<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, plot: &SvgPlot) -> PlotResult {
    let (data, legend) = area.split_horizontally(WIDTH - LEGEND_WIDTH);
    let data = data
        .titled(&plot.title, ("sans-serif", 16))
        .map_err(plot_error)?;
    let outlines: Vec<Vec<(f64, f64)>> = plot
        .ellipses
        .iter()
        .map(|(c, cov, _)| ellipse_outline(c, cov))
        .collect();
    let outline_points: Vec<[f64; 2]> = outlines.iter().flatten().map(|&(x, y)| [x, y]).collect();
    let (lo, hi) = bounds(
        plot.paths
            .iter()
            .flat_map(|p| p.2.iter())
            .chain(plot.points.iter().flat_map(|p| p.2.iter()))
            .chain(outline_points.iter()),
    );
    // One metre is as long on both axes: the data range of the longer side sets the scale.
    let (w, h) = data.dim_in_pixel();
    let (pw, ph) = (
        w.saturating_sub(Y_LABEL_AREA + 2 * MARGIN).max(1) as f64,
        h.saturating_sub(X_LABEL_AREA + 2 * MARGIN).max(1) as f64,
    );
    let per_pixel = ((hi[0] - lo[0]) / pw).max((hi[1] - lo[1]) / ph).max(1e-9) * 1.04;
    let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    let (half_x, half_y) = (per_pixel * pw / 2.0, per_pixel * ph / 2.0);
    let mut chart = ChartBuilder::on(&data)
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(
            centre[0] - half_x..centre[0] + half_x,
            centre[1] - half_y..centre[1] + half_y,
        )
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .light_line_style(WHITE)
        .draw()
        .map_err(plot_error)?;
    let mut entries = Vec::new();
    if let Some((_, _, first)) = plot.ellipses.first() {
        entries.push(("95 % covariance ellipses", colour(first)?));
    }
    for ((_, _, c), outline) in plot.ellipses.iter().zip(outlines) {
        let style = colour(c)?.stroke_width(1);
        chart
            .draw_series(std::iter::once(PathElement::new(outline, style)))
            .map_err(plot_error)?;
    }
    for (label, c, points) in &plot.paths {
        let c = colour(c)?;
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p[0], p[1])),
                c.stroke_width(2),
            ))
            .map_err(plot_error)?;
        entries.push((label.as_str(), c));
    }
    for (label, c, points) in &plot.points {
        let c = colour(c)?;
        chart
            .draw_series(
                points
                    .iter()
                    .map(|p| Cross::new((p[0], p[1]), 4, c.stroke_width(2))),
            )
            .map_err(plot_error)?;
        entries.push((label.as_str(), c));
    }
    draw_legend(&legend, &entries)
}

/// The chart panel: log-log or linear axes (y from zero), integer ticks for integer x.
fn draw_chart<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, chart: &Chart) -> PlotResult {
    let (data, legend) = area.split_horizontally(WIDTH - LEGEND_WIDTH);
    let (lo, hi) = bounds(chart.lines.iter().flat_map(|l| l.2.iter()));
    if chart.log_log {
        let positive = |v: f64| v.max(1e-300);
        let (x0, x1) = (positive(lo[0]), positive(hi[0]).max(positive(lo[0]) * 10.0));
        let (y0, y1) = (positive(lo[1]), positive(hi[1]).max(positive(lo[1]) * 10.0));
        draw_lines(
            &data,
            chart,
            (x0..x1).log_scale().with_key_points(log_ticks(x0, x1)),
            (y0..y1).log_scale().with_key_points(log_ticks(y0, y1)),
            Ticks::Logarithmic,
        )?;
    } else {
        let integer_x = chart
            .lines
            .iter()
            .flat_map(|l| l.2.iter())
            .all(|p| p[0].fract() == 0.0);
        let x1 = hi[0].max(lo[0] + 1.0);
        let y1 = hi[1].max(lo[1].min(0.0) + 1e-9) * 1.05;
        // At most one tick per integer, so that no two ticks print the same step.
        let ticks = match integer_x {
            true => Ticks::IntegerX(((x1 - lo[0]) as usize + 1).min(10)),
            false => Ticks::Linear,
        };
        draw_lines(&data, chart, lo[0]..x1, lo[1].min(0.0)..y1, ticks)?;
    }
    let entries: Vec<(&str, RGBColor)> = chart
        .lines
        .iter()
        .map(|(label, c, _)| Ok((label.as_str(), colour(c)?)))
        .collect::<PlotResult<_>>()?;
    draw_legend(&legend, &entries)
}

/// How a chart's tick labels are printed.
#[derive(Clone, Copy)]
enum Ticks {
    /// plotters' own labels.
    Linear,
    /// At most this many x ticks, on integers, printed without decimals (steps).
    IntegerX(usize),
    /// Log axes: values from 1 up with the decimals they need (`200`, `2.5`), below 1 in
    /// exponent form (`1e-4`, `3.2e-3`).
    Logarithmic,
}

/// Most ticks on a log axis.
const MAX_LOG_TICKS: usize = 10;

/// The ticks of a log axis over `lo..=hi`: `m·10ᵏ` for the mantissas 1 to 9, else 1, 2 and 5,
/// else 1 alone on every `s`-th decade — the first that gives at most [`MAX_LOG_TICKS`], each
/// value once. A range that holds no `m·10ᵏ` (2.5 to 2.9) gets the multiples of `10ᵏ⁻¹` in it
/// instead. (plotters' own log ticks end a decade with its next power as a minor tick and
/// then print that power again: `… 900, 1000, 1000, 2000`.)
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let (first, last) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let ticks = |mantissas: &[f64], step: usize| -> Vec<f64> {
        (first..=last)
            .step_by(step)
            .flat_map(|k| mantissas.iter().map(move |&m| times_power_of_ten(m, k)))
            .filter(|v| (lo..=hi).contains(v))
            .collect()
    };
    let all: [f64; 9] = std::array::from_fn(|m| (m + 1) as f64);
    for mantissas in [&all[..], &[1.0, 2.0, 5.0]] {
        let candidate = ticks(mantissas, 1);
        if candidate.len() <= MAX_LOG_TICKS {
            return match candidate.is_empty() {
                true => finer_ticks(lo, hi),
                false => candidate,
            };
        }
    }
    let decades = (last - first + 1) as usize;
    ticks(&[1.0], decades.div_ceil(MAX_LOG_TICKS))
}

/// [`log_ticks`] for a range between two consecutive `m·10ᵏ`: the multiples `i·10ᵏ⁻¹` in it,
/// at most nine.
fn finer_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let k = lo.log10().floor() as i32 - 1;
    // Rounding may put an end just off its integer; the filter keeps exactly lo..=hi.
    let first = (times_power_of_ten(lo, -k) - 1e-9).ceil() as i64;
    let last = (times_power_of_ten(hi, -k) + 1e-9).floor() as i64;
    (first..=last)
        .map(|i| times_power_of_ten(i as f64, k))
        .filter(|v| (lo..=hi).contains(v))
        .collect()
}

/// `x·10ᵏ`, a division for `k < 0`, so that `3·10⁻¹` is the double nearest 0.3 (a tick's label
/// prints it in full).
fn times_power_of_ten(x: f64, k: i32) -> f64 {
    if k < 0 {
        x / 10f64.powi(-k)
    } else {
        x * 10f64.powi(k)
    }
}

/// A label on a log axis: [`Ticks::Logarithmic`]. From 1 up without decimals (`200`) or as few
/// as the value needs (`2.5`), below 1 as `1e-4` or `3.2e-3`.
fn log_label(v: &f64) -> String {
    match *v >= 1.0 {
        true => format!("{v}"),
        false => format!("{v:e}"),
    }
}

/// The chart's axes over `x` and `y` and its lines.
fn draw_lines<DB, X, Y>(
    area: &DrawingArea<DB, Shift>,
    chart: &Chart,
    x: X,
    y: Y,
    ticks: Ticks,
) -> PlotResult
where
    DB: DrawingBackend,
    X: AsRangedCoord<Value = f64>,
    Y: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut context = ChartBuilder::on(area)
        .caption(&chart.title, ("sans-serif", 15))
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x, y)
        .map_err(plot_error)?;
    let integer = |v: &f64| format!("{v:.0}");
    let mut mesh = context.configure_mesh();
    mesh.x_desc(chart.x_label.as_str())
        .y_desc(chart.y_label.as_str())
        .light_line_style(WHITE);
    match ticks {
        Ticks::Linear => {}
        Ticks::IntegerX(count) => {
            mesh.x_labels(count).x_label_formatter(&integer);
        }
        Ticks::Logarithmic => {
            mesh.x_label_formatter(&log_label)
                .y_label_formatter(&log_label);
        }
    }
    mesh.draw().map_err(plot_error)?;
    for (_, c, points) in &chart.lines {
        context
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p[0], p[1])),
                colour(c)?.stroke_width(2),
            ))
            .map_err(plot_error)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The x coordinates of `<text>` elements whose content is `label`.
    fn text_x(svg: &str, label: &str) -> Vec<f64> {
        svg.split("<text")
            .skip(1)
            .filter(|t| t.split('>').nth(1).map(|c| c.trim().starts_with(label)) == Some(true))
            .filter_map(|t| {
                let x = t.split("x=\"").nth(1)?.split('"').next()?;
                x.parse().ok()
            })
            .collect()
    }

    fn text_contents(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| Some(t.split('>').nth(1)?.split('<').next()?.trim().to_owned()))
            .collect()
    }

    #[test]
    fn the_legend_stands_right_of_the_data_and_step_ticks_are_integers() {
        let dir = std::env::temp_dir().join(format!("tether-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("p.svg");
        let plot = SvgPlot {
            title: "test".into(),
            paths: vec![(
                "estimate".into(),
                "#1f77b4".into(),
                vec![[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]],
            )],
            points: vec![("landmarks".into(), "#d62728".into(), vec![[2.0, 3.0]])],
            ellipses: vec![(
                [5.0, 0.0],
                Matrix2::new(0.5, 0.1, 0.1, 0.2),
                "#2ca02c".into(),
            )],
            chart: Some(Chart {
                title: "error over time".into(),
                x_label: "step".into(),
                y_label: "error [m]".into(),
                log_log: false,
                lines: vec![(
                    "ekf".into(),
                    "#ff7f0e".into(),
                    (0..=3).map(|k| [k as f64, 0.1 * k as f64]).collect(),
                )],
            }),
        };
        write_svg(&path, &plot).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        let legend_left = (WIDTH - LEGEND_WIDTH) as f64;
        for label in ["estimate", "landmarks", "95 % covariance ellipses", "ekf"] {
            let xs = text_x(&svg, label);
            assert!(
                !xs.is_empty() && xs.iter().all(|&x| x >= legend_left),
                "{label}: {xs:?}"
            );
        }
        // Every drawn vertex of the data lies left of the legend column.
        for points in svg.split("points=\"").skip(1) {
            for pair in points.split('"').next().unwrap().split_whitespace() {
                let x: f64 = pair.split(',').next().unwrap().parse().unwrap();
                assert!(x < legend_left, "a data vertex at x = {x}");
            }
        }
        let texts = text_contents(&svg);
        for unit in ["x [m]", "y [m]", "error [m]", "step"] {
            assert!(texts.iter().any(|t| t == unit), "no axis label {unit}");
        }
        // The chart's x ticks are the steps 0..3, printed without decimals.
        for step in ["0", "1", "2", "3"] {
            assert!(texts.iter().any(|t| t == step), "no tick {step}: {texts:?}");
        }
        assert!(!texts.iter().any(|t| t == "0.5" || t == "1.5"), "{texts:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn log_axes_print_integers_and_small_powers_without_trailing_decimals() {
        let path = std::env::temp_dir().join(format!("tether-plot-log-{}.svg", std::process::id()));
        let chart = Chart {
            title: "log".into(),
            x_label: "landmarks".into(),
            y_label: "time [s]".into(),
            log_log: true,
            lines: vec![(
                "a".into(),
                "#1f77b4".into(),
                vec![[50.0, 1e-4], [500.0, 1e-2], [2000.0, 0.5]],
            )],
        };
        write_chart(&path, &chart).unwrap();
        let texts = text_contents(&std::fs::read_to_string(&path).unwrap());
        std::fs::remove_file(&path).unwrap();
        assert!(
            texts.iter().any(|t| t == "100") && texts.iter().any(|t| t == "1e-3"),
            "{texts:?}"
        );
        assert!(!texts.iter().any(|t| t.ends_with(".0")), "{texts:?}");
        let mut sorted = texts.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), texts.len(), "a label twice: {texts:?}");
    }

    #[test]
    fn log_ticks_thin_out_by_mantissa_then_by_decade() {
        let labels = |lo, hi| log_ticks(lo, hi).iter().map(log_label).collect::<Vec<_>>();
        assert_eq!(
            labels(50.0, 2000.0),
            ["50", "100", "200", "500", "1000", "2000"]
        );
        assert_eq!(labels(2.0, 9.5), ["2", "3", "4", "5", "6", "7", "8", "9"]);
        assert_eq!(labels(1e-4, 0.5), ["1e-4", "1e-3", "1e-2", "1e-1"]);
        // 300 decades: one power of ten every 31.
        let sparse = log_ticks(1e-300, 1.0);
        assert!((8..=MAX_LOG_TICKS).contains(&sparse.len()), "{sparse:?}");
        // Between two m·10ᵏ: the multiples of 10ᵏ⁻¹.
        assert_eq!(labels(2.5, 2.9), ["2.5", "2.6", "2.7", "2.8", "2.9"]);
        assert_eq!(
            labels(21.0, 29.5),
            ["21", "22", "23", "24", "25", "26", "27", "28", "29"]
        );
        assert_eq!(
            labels(0.0032, 0.0035),
            ["3.2e-3", "3.3e-3", "3.4e-3", "3.5e-3"]
        );
    }

    #[test]
    fn a_colour_that_is_not_hex_is_refused_and_nothing_is_written() {
        let path = std::env::temp_dir().join(format!("tether-plot-bad-{}.svg", std::process::id()));
        let plot = SvgPlot {
            paths: vec![("p".into(), "blue".into(), vec![[0.0, 0.0], [1.0, 1.0]])],
            ..Default::default()
        };
        let e = write_svg(&path, &plot).unwrap_err();
        assert!(
            e.to_string()
                .contains("expected a colour as #rrggbb, found `blue`"),
            "{e}"
        );
        assert!(!path.exists());
    }
}
