//! A small SVG plotter for trajectories, landmarks and 95 % covariance ellipses.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Matrix2;

use super::atomic::write_atomically;

/// What to draw, in world coordinates (metres, y up).
#[derive(Default)]
pub struct SvgPlot {
    /// The title above the map.
    pub title: String,
    /// Polylines: (label, colour, points).
    pub paths: Vec<(String, String, Vec<[f64; 2]>)>,
    /// Point sets: (label, colour, points), drawn as small crosses.
    pub points: Vec<(String, String, Vec<[f64; 2]>)>,
    /// 95 % ellipses: (centre, covariance, colour).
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
    /// The lines: (label, colour, points).
    pub lines: Vec<(String, String, Vec<[f64; 2]>)>,
}

const CHART_HEIGHT: f64 = 300.0;

/// The SVG elements of `chart` in the band `top .. top + CHART_HEIGHT` of a `SIZE`-wide image.
fn chart_elements(chart: &Chart, top: f64) -> String {
    let tf = |v: f64| {
        if chart.log_log {
            v.max(1e-300).log10()
        } else {
            v
        }
    };
    let pts = || chart.lines.iter().flat_map(|l| l.2.iter());
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in pts() {
        for k in 0..2 {
            lo[k] = lo[k].min(tf(p[k]));
            hi[k] = hi[k].max(tf(p[k]));
        }
    }
    if !lo[0].is_finite() {
        (lo, hi) = ([0.0, 0.0], [1.0, 1.0]);
    }
    if !chart.log_log {
        lo[1] = lo[1].min(0.0);
    }
    let (w, h) = (SIZE - 2.0 * MARGIN - 160.0, CHART_HEIGHT - 2.0 * MARGIN);
    let sx = |x: f64| MARGIN + 20.0 + (tf(x) - lo[0]) / (hi[0] - lo[0]).max(1e-12) * w;
    let sy =
        |y: f64| top + CHART_HEIGHT - MARGIN - (tf(y) - lo[1]) / (hi[1] - lo[1]).max(1e-12) * h;
    let mut s = String::new();
    let (x0, y0) = (MARGIN + 20.0, top + CHART_HEIGHT - MARGIN);
    let _ = writeln!(
        s,
        r#"<text x="{MARGIN}" y="{:.1}" font-family="sans-serif" font-size="15">{}</text>"#,
        top + 20.0,
        chart.title
    );
    let _ = writeln!(
        s,
        r#"<path d="M{x0:.1},{:.1}V{y0:.1}H{:.1}" stroke="black" fill="none"/>"#,
        top + MARGIN,
        x0 + w
    );
    let axis = |v: f64| {
        if chart.log_log {
            format!("{:.3e}", 10f64.powf(v))
        } else {
            format!("{v:.3}")
        }
    };
    for (v, x, y, anchor) in [
        (lo[0], x0, y0 + 16.0, "start"),
        (hi[0], x0 + w, y0 + 16.0, "end"),
    ] {
        let _ = writeln!(
            s,
            r#"<text x="{x:.1}" y="{y:.1}" text-anchor="{anchor}" font-family="sans-serif" font-size="11">{}</text>"#,
            axis(v)
        );
    }
    for (v, y) in [(lo[1], y0), (hi[1], top + MARGIN)] {
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{y:.1}" text-anchor="end" font-family="sans-serif" font-size="11">{}</text>"#,
            x0 - 4.0,
            axis(v)
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-family="sans-serif" font-size="12">{}</text><text x="{x0:.1}" y="{:.1}" font-family="sans-serif" font-size="12">{}</text>"#,
        x0 + w / 2.0,
        y0 + 30.0,
        chart.x_label,
        top + MARGIN - 8.0,
        chart.y_label
    );
    for (k, (label, colour, points)) in chart.lines.iter().enumerate() {
        let d: Vec<String> = points
            .iter()
            .map(|p| format!("{:.2},{:.2}", sx(p[0]), sy(p[1])))
            .collect();
        let ly = top + MARGIN + 18.0 * k as f64;
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{colour}" stroke-width="1.5" points="{}"><title>{label}</title></polyline><rect x="{:.1}" y="{:.1}" width="12" height="12" fill="{colour}"/><text x="{:.1}" y="{ly:.1}" font-family="sans-serif" font-size="13">{label}</text>"#,
            d.join(" "),
            SIZE - 150.0,
            ly - 10.0,
            SIZE - 132.0
        );
    }
    s
}

/// Writes `chart` alone as an SVG to `path` (atomically).
pub fn write_chart(path: &Path, chart: &Chart) -> std::io::Result<()> {
    let s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{SIZE}\" height=\"{CHART_HEIGHT}\" viewBox=\"0 0 {SIZE} {CHART_HEIGHT}\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n{}</svg>\n",
        chart_elements(chart, 0.0)
    );
    write_atomically(path, |w| w.write_all(s.as_bytes()))
}

const SIZE: f64 = 800.0;
const MARGIN: f64 = 40.0;
/// The 95 % quantile of chi-square with 2 degrees of freedom.
const CHI2_95_2DOF: f64 = 5.991;

/// Writes `plot` to `path` (atomically).
pub fn write_svg(path: &Path, plot: &SvgPlot) -> std::io::Result<()> {
    let all = plot
        .paths
        .iter()
        .flat_map(|p| p.2.iter())
        .chain(plot.points.iter().flat_map(|p| p.2.iter()))
        .chain(plot.ellipses.iter().map(|e| &e.0));
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in all {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if !lo[0].is_finite() {
        lo = [0.0, 0.0];
        hi = [1.0, 1.0];
    }
    let scale = (SIZE - 2.0 * MARGIN) / (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-9);
    let sx = |x: f64| MARGIN + (x - lo[0]) * scale;
    let sy = |y: f64| SIZE - MARGIN - (y - lo[1]) * scale;
    let mut s = String::new();
    let height = SIZE + plot.chart.as_ref().map_or(0.0, |_| CHART_HEIGHT);
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{SIZE}" height="{height}" viewBox="0 0 {SIZE} {height}">"#
    );
    let _ = writeln!(
        s,
        r#"<rect width="100%" height="100%" fill="white"/><text x="{MARGIN}" y="24" font-family="sans-serif" font-size="16">{}</text>"#,
        plot.title
    );
    for (e, (centre, cov, colour)) in plot.ellipses.iter().enumerate() {
        let eig = cov.symmetric_eigen();
        let (l0, l1) = (eig.eigenvalues[0].max(0.0), eig.eigenvalues[1].max(0.0));
        let v = eig.eigenvectors.column(0);
        let angle = -v[1].atan2(v[0]).to_degrees();
        let (rx, ry) = (
            (CHI2_95_2DOF * l0).sqrt() * scale,
            (CHI2_95_2DOF * l1).sqrt() * scale,
        );
        let (cx, cy) = (sx(centre[0]), sy(centre[1]));
        let _ = writeln!(
            s,
            r#"<ellipse id="e{e}" cx="{cx:.2}" cy="{cy:.2}" rx="{rx:.2}" ry="{ry:.2}" transform="rotate({angle:.2} {cx:.2} {cy:.2})" fill="none" stroke="{colour}" stroke-width="0.8"/>"#
        );
    }
    for (label, colour, pts) in &plot.paths {
        let d: Vec<String> = pts
            .iter()
            .map(|p| format!("{:.2},{:.2}", sx(p[0]), sy(p[1])))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{colour}" stroke-width="1.5" points="{}"><title>{label}</title></polyline>"#,
            d.join(" ")
        );
    }
    for (label, colour, pts) in &plot.points {
        let _ = writeln!(
            s,
            r#"<g stroke="{colour}" stroke-width="1.5"><title>{label}</title>"#
        );
        for p in pts {
            let (x, y) = (sx(p[0]), sy(p[1]));
            let _ = writeln!(
                s,
                r#"<path d="M{:.2},{:.2}L{:.2},{:.2}M{:.2},{:.2}L{:.2},{:.2}"/>"#,
                x - 4.0,
                y - 4.0,
                x + 4.0,
                y + 4.0,
                x - 4.0,
                y + 4.0,
                x + 4.0,
                y - 4.0
            );
        }
        let _ = writeln!(s, "</g>");
    }
    let legend = plot
        .paths
        .iter()
        .map(|p| (&p.0, &p.1))
        .chain(plot.points.iter().map(|p| (&p.0, &p.1)));
    for (k, (label, colour)) in legend.enumerate() {
        let y = 44.0 + 18.0 * k as f64;
        let _ = writeln!(
            s,
            r#"<rect x="{}" y="{}" width="12" height="12" fill="{colour}"/><text x="{}" y="{}" font-family="sans-serif" font-size="13">{label}</text>"#,
            SIZE - 220.0,
            y - 10.0,
            SIZE - 202.0,
            y
        );
    }
    if let Some(chart) = &plot.chart {
        s.push_str(&chart_elements(chart, SIZE));
    }
    s.push_str("</svg>\n");
    write_atomically(path, |w| w.write_all(s.as_bytes()))
}
