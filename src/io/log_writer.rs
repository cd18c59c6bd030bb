//! Writing tether's timestamped log: what [`super::parse_log`] reads, byte for byte.

use std::fmt::Write as _;
use std::path::Path;

use super::atomic::write_atomically;
use super::log::{ControlRecords, LOG_HEADER, Log};

/// The text of `log` in the format [`parse_log`](super::parse_log) reads (numbers in Rust's shortest round-trip
/// form, so that reading it back gives the same values).
pub fn log_text(log: &Log) -> String {
    let mut s = String::new();
    let mut line = |args: std::fmt::Arguments| {
        s.write_fmt(args).expect("writing to a String");
        s.push('\n');
    };
    line(format_args!("{LOG_HEADER}"));
    if let Some(n) = &log.motion_noise {
        let a = n.alpha;
        line(format_args!(
            "noise velocity {} {} {} {} {}",
            a[0], a[1], a[2], a[3], n.floor
        ));
    }
    if let Some(n) = &log.measurement_noise {
        line(format_args!(
            "noise range-bearing {} {}",
            n.sigma_range, n.sigma_bearing
        ));
    }
    if let Some(p) = &log.start {
        line(format_args!("start {} {} {}", p.t.x, p.t.y, p.theta));
    }
    if let Some(l) = &log.laser {
        line(format_args!(
            "laser {} {} {} {}",
            l.beams, l.angle_min, l.angle_increment, l.max_range
        ));
    }
    for (id, p) in &log.landmarks {
        line(format_args!("landmark {id} {} {}", p[0], p[1]));
    }
    // Records in time order; at equal times controls first, then truth, then sightings, then
    // bearings, then scans (a stable sort keeps each kind's file order).
    let mut records: Vec<(f64, u8, String)> = Vec::new();
    match &log.controls {
        ControlRecords::Velocity(c) => records.extend(
            c.iter()
                .map(|c| (c.t, 0, format!("velocity {} {} {}", c.t, c.v, c.omega))),
        ),
        ControlRecords::Odometry(p) => records.extend(p.iter().map(|p| {
            let q = &p.pose;
            (
                p.t,
                0,
                format!("odometry {} {} {} {}", p.t, q.t.x, q.t.y, q.theta),
            )
        })),
    }
    records.extend(log.truth.iter().map(|p| {
        let q = &p.pose;
        (
            p.t,
            1,
            format!("truth {} {} {} {}", p.t, q.t.x, q.t.y, q.theta),
        )
    }));
    records.extend(log.sightings.iter().map(|s| {
        let id = s
            .landmark
            .map_or_else(|| "?".to_string(), |id| id.to_string());
        (
            s.t,
            2,
            format!("range-bearing {} {id} {} {}", s.t, s.z.range, s.z.bearing),
        )
    }));
    records.extend(log.bearings.iter().map(|b| {
        let id = b
            .landmark
            .map_or_else(|| "?".to_string(), |id| id.to_string());
        (b.t, 3, format!("bearing {} {id} {}", b.t, b.bearing))
    }));
    records.extend(log.scans.iter().map(|scan| {
        let mut r = format!("scan {}", scan.t);
        for range in &scan.ranges {
            write!(r, " {range}").expect("writing to a String");
        }
        (scan.t, 4, r)
    }));
    records.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for (_, _, r) in records {
        line(format_args!("{r}"));
    }
    s
}

/// Writes `log` atomically.
pub fn write_log(path: &Path, log: &Log) -> std::io::Result<()> {
    let text = log_text(log);
    write_atomically(path, |w| w.write_all(text.as_bytes()))
}
