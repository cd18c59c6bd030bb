//! tether's timestamped log: recorded robot data as text, one record per line. Times are in
//! seconds (any origin), lengths in metres, angles in radians.
//!
//! ```text
//! tether-log 1
//! # comments and blank lines are skipped
//! noise velocity A1 A2 A3 A4 SIGMA    velocity-noise densities (models::VelocityNoiseDensity)
//! noise range-bearing SIGMA_R SIGMA_B measurement noise standard deviations
//! start X Y THETA                     the pose at the first control (default: the origin, or
//!                                     the first odometry pose)
//! velocity T V OMEGA                  a command (v, ω), held until the next one
//! odometry T X Y THETA                a wheel-odometry pose; between two records the robot
//!                                     follows the velocity-model arc that joins them
//! range-bearing T ID RANGE BEARING    a sighting; ID is the landmark's integer id, or `?`
//! bearing T ID BEARING                a bearing-only sighting (a camera without depth)
//! truth T X Y THETA                   a ground-truth pose
//! landmark ID X Y                     a ground-truth landmark position
//! laser BEAMS ANGLE_MIN ANGLE_INCREMENT MAX_RANGE
//!                                     a laser range finder (ROS LaserScan's convention:
//!                                     beam k at ANGLE_MIN + k·ANGLE_INCREMENT in the robot
//!                                     frame; a reading ≥ MAX_RANGE is "no return")
//! scan T R1 … RBEAMS                  one scan of that laser, BEAMS ranges
//! ```
//!
//! A log has velocity records or odometry records, not both. Control, truth and scan times
//! must increase strictly, a scan must have the `laser` record's beam count, sighting times must not decrease, and no sighting may come before the
//! first control. [`write_log`] writes what [`parse_log`] reads, byte for byte.

use std::path::Path;

use super::error::LoadError;
use crate::geometry::{SE2, wrap_angle};
use crate::models::{Laser, RangeBearing, RangeBearingNoise, VelocityNoiseDensity};

/// The first line of every log.
pub const LOG_HEADER: &str = "tether-log 1";

/// A pose at a time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedPose {
    /// Seconds.
    pub t: f64,
    /// The pose.
    pub pose: SE2,
}

/// A control record: `(v, ω)` from time `t` until the next record.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedControl {
    /// Seconds: the command holds from here to the next record.
    pub t: f64,
    /// Forward speed, m/s.
    pub v: f64,
    /// Turn rate, rad/s.
    pub omega: f64,
}

/// A range-bearing sighting at time `t`, of landmark `landmark` when the log knows it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedSighting {
    /// Seconds.
    pub t: f64,
    /// The landmark's id, when the log labels the sighting.
    pub landmark: Option<u64>,
    /// The reading.
    pub z: RangeBearing,
}

/// A bearing-only sighting at time `t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedBearing {
    /// Seconds.
    pub t: f64,
    /// The landmark's id, when the log labels the sighting.
    pub landmark: Option<u64>,
    /// Radians, in the robot frame.
    pub bearing: f64,
}

/// A laser scan at time `t`: one range per beam of the log's [`Laser`].
#[derive(Clone, Debug, PartialEq)]
pub struct TimedScan {
    /// Seconds.
    pub t: f64,
    /// Metres, one per beam, in beam order.
    pub ranges: Vec<f64>,
}

/// How the log records the robot's motion.
#[derive(Clone, Debug, PartialEq)]
pub enum ControlRecords {
    /// `velocity` records.
    Velocity(Vec<TimedControl>),
    /// `odometry` records (wheel-odometry poses).
    Odometry(Vec<TimedPose>),
}

/// A recorded run: noise settings from the header, controls, sightings and ground truth.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Log {
    /// The header's velocity-noise densities, if given.
    pub motion_noise: Option<VelocityNoiseDensity>,
    /// The header's range-bearing noise, if given.
    pub measurement_noise: Option<RangeBearingNoise>,
    /// The pose at the first control, if given.
    pub start: Option<SE2>,
    /// The motion records.
    pub controls: ControlRecords,
    /// Range-bearing sightings, in time order.
    pub sightings: Vec<TimedSighting>,
    /// Bearing-only sightings (the graph uses them; the filters, which need a range, skip them).
    pub bearings: Vec<TimedBearing>,
    /// Ground-truth poses, in time order.
    pub truth: Vec<TimedPose>,
    /// Ground-truth landmarks `(id, [x, y])`, in the file's order.
    pub landmarks: Vec<(u64, [f64; 2])>,
    /// The laser the scans come from.
    pub laser: Option<Laser>,
    /// Laser scans, in time order.
    pub scans: Vec<TimedScan>,
}

impl Default for ControlRecords {
    fn default() -> Self {
        Self::Velocity(Vec::new())
    }
}

impl Log {
    /// The controls as `(v, ω)` segments. Odometry poses become the velocity-model arcs that join
    /// consecutive records ([`arc_between`]), with a stop at the last record.
    pub fn velocity_controls(&self) -> Vec<TimedControl> {
        match &self.controls {
            ControlRecords::Velocity(c) => c.clone(),
            ControlRecords::Odometry(poses) => {
                let mut out: Vec<TimedControl> = poses
                    .windows(2)
                    .map(|w| {
                        let (v, omega) = arc_between(&w[0].pose, &w[1].pose, w[1].t - w[0].t);
                        TimedControl {
                            t: w[0].t,
                            v,
                            omega,
                        }
                    })
                    .collect();
                if let Some(last) = poses.last() {
                    out.push(TimedControl {
                        t: last.t,
                        v: 0.0,
                        omega: 0.0,
                    });
                }
                out
            }
        }
    }

    /// The pose at the first control: the `start` record, else the first odometry pose, else
    /// the origin.
    pub fn start_pose(&self) -> SE2 {
        match (&self.start, &self.controls) {
            (Some(p), _) => *p,
            (None, ControlRecords::Odometry(poses)) if !poses.is_empty() => poses[0].pose,
            _ => SE2::identity(),
        }
    }

    /// The time of the first control record.
    pub fn start_time(&self) -> Option<f64> {
        match &self.controls {
            ControlRecords::Velocity(c) => c.first().map(|c| c.t),
            ControlRecords::Odometry(p) => p.first().map(|p| p.t),
        }
    }
}

/// The pose of a time-sorted `track` at `t`, linearly interpolated between the records around
/// it (the heading along the shorter arc); `None` outside the track's span.
pub fn interpolate_pose(track: &[TimedPose], t: f64) -> Option<SE2> {
    let at = track.partition_point(|p| p.t < t);
    let b = track.get(at)?;
    if b.t == t {
        return Some(b.pose);
    }
    let a = track.get(at.checked_sub(1)?)?;
    let s = (t - a.t) / (b.t - a.t);
    Some(SE2::new(
        a.pose.t.x + s * (b.pose.t.x - a.pose.t.x),
        a.pose.t.y + s * (b.pose.t.y - a.pose.t.y),
        wrap_angle(a.pose.theta + s * wrap_angle(b.pose.theta - a.pose.theta)),
    ))
}

/// The command `(v, ω)` whose velocity-model arc over `dt` goes from `a` to `b`:
/// `ω = Δθ/Δt` and `v = ±‖Δt‖ / (Δt sinc(ωΔt/2))`, negative when the chord points backwards
/// along the arc's mean heading (the arc's model has no sideways motion; a sideways component
/// of the chord is dropped).
pub fn arc_between(a: &SE2, b: &SE2, dt: f64) -> (f64, f64) {
    let rel = a.between(b);
    let omega = rel.theta / dt;
    let h = rel.theta / 2.0;
    let sinc = if h.abs() < 1e-9 { 1.0 } else { h.sin() / h };
    let along = rel.t.x * h.cos() + rel.t.y * h.sin();
    let v = along.signum() * rel.t.norm() / (dt * sinc);
    (if v.is_finite() { v } else { 0.0 }, omega)
}

/// Reads a log file (the format: [`LOG_HEADER`] first, then the records of the README's
/// "Your own robot's log").
pub fn load_log(path: &Path) -> Result<Log, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_log(&text, path)
}

/// Whether `text` is a tether log (its first line is [`LOG_HEADER`]).
pub fn is_log(text: &str) -> bool {
    text.lines().next().map(str::trim) == Some(LOG_HEADER)
}

/// Whether `text` is a tether log of an inertial run (its header, then an `imu` or
/// `noise imu` record: [`parse_inertial_log`](super::parse_inertial_log) reads it).
pub fn is_inertial_log(text: &str) -> bool {
    is_log(text)
        && text.lines().any(|l| {
            let mut fields = l.split_ascii_whitespace();
            matches!(
                (fields.next(), fields.next()),
                (Some("imu"), _) | (Some("noise"), Some("imu"))
            )
        })
}

/// One record's whitespace-separated fields, with where they are for errors.
pub(super) struct Fields<'a> {
    pub(super) path: &'a Path,
    pub(super) line: usize,
    pub(super) fields: Vec<&'a str>,
}

impl Fields<'_> {
    pub(super) fn error(&self, message: String) -> LoadError {
        LoadError::Parse {
            path: self.path.to_owned(),
            line: self.line,
            column: 1,
            message,
        }
    }

    /// Checks that the record has exactly `names.len()` values after the tag.
    pub(super) fn arity(&self, skip: usize, names: &str) -> Result<(), LoadError> {
        let want = names.split_ascii_whitespace().count();
        if self.fields.len() != skip + want {
            return Err(self.error(format!(
                "`{}` expects {want} values ({names}), found {}",
                self.fields[..skip].join(" "),
                self.fields.len().saturating_sub(skip)
            )));
        }
        Ok(())
    }

    pub(super) fn number(&self, i: usize, what: &str) -> Result<f64, LoadError> {
        match self.fields[i].parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.error(format!(
                "expected a finite number for {what}, found `{}`",
                self.fields[i]
            ))),
        }
    }

    pub(super) fn positive(&self, i: usize, what: &str) -> Result<f64, LoadError> {
        let v = self.number(i, what)?;
        if v <= 0.0 {
            return Err(self.error(format!("expected a positive {what}, found {v}")));
        }
        Ok(v)
    }

    fn id(&self, i: usize) -> Result<u64, LoadError> {
        self.fields[i].parse::<u64>().map_err(|_| {
            self.error(format!(
                "expected a landmark id (a non-negative integer or `?`), found `{}`",
                self.fields[i]
            ))
        })
    }

    /// Field `i` as a landmark label: an id, or `?` for an unlabelled sighting.
    fn landmark_label(&self, i: usize) -> Result<Option<u64>, LoadError> {
        match self.fields[i] {
            "?" => Ok(None),
            _ => self.id(i).map(Some),
        }
    }

    fn pose(&self, first: usize) -> Result<SE2, LoadError> {
        Ok(SE2::new(
            self.number(first, "x")?,
            self.number(first + 1, "y")?,
            wrap_angle(self.number(first + 2, "theta")?),
        ))
    }
}

/// Checks that `t` comes after `last` (strictly when `strict`), for the record kind `what`.
pub(super) fn check_time(
    f: &Fields,
    last: Option<f64>,
    t: f64,
    strict: bool,
    what: &str,
) -> Result<(), LoadError> {
    match last {
        Some(prev) if t < prev || (strict && t == prev) => Err(f.error(format!(
            "{what} times must {}: {t} after {prev}",
            if strict { "increase" } else { "not decrease" }
        ))),
        _ => Ok(()),
    }
}

/// The records read so far, and where the first of each kind was (for later messages).
#[derive(Default)]
struct LogReader {
    log: Log,
    velocity: Vec<TimedControl>,
    odometry: Vec<TimedPose>,
    last_control: Option<f64>,
    laser_line: usize,
    first_sighting_line: usize,
    first_bearing_line: usize,
    first_scan_line: usize,
}

impl LogReader {
    /// One record, by its tag.
    fn record(&mut self, f: &Fields) -> Result<(), LoadError> {
        match (f.fields[0], f.fields.get(1).copied()) {
            ("noise", Some("velocity")) => self.noise_velocity(f),
            ("noise", Some("range-bearing")) => self.noise_range_bearing(f),
            ("imu" | "gps" | "gravity" | "gps-antenna" | "gps-origin", _) | ("noise", Some("imu")) => {
                Err(f.error(format!(
                    "`{}` is a record of an inertial log (read by `tether fuse`), not of a planar robot's",
                    if f.fields[0] == "noise" { "noise imu" } else { f.fields[0] }
                )))
            }
            ("noise", _) => Err(f.error(format!(
                "expected `noise velocity` or `noise range-bearing`, found `{}`",
                f.fields[..f.fields.len().min(2)].join(" ")
            ))),
            ("start", _) => self.start(f),
            ("velocity", _) => self.velocity(f),
            ("odometry", _) => self.odometry(f),
            ("range-bearing", _) => self.range_bearing(f),
            ("bearing", _) => self.bearing(f),
            ("truth", _) => self.truth(f),
            ("landmark", _) => self.landmark(f),
            ("laser", _) => self.laser(f),
            ("scan", _) => self.scan(f),
            (tag, _) => Err(f.error(format!(
                "expected a record (noise, start, velocity, odometry, range-bearing, bearing, truth, landmark, laser, scan), found `{tag}`"
            ))),
        }
    }

    /// `noise velocity A1 A2 A3 A4 SIGMA`: the velocity-noise densities.
    fn noise_velocity(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(2, "A1 A2 A3 A4 SIGMA")?;
        let mut alpha = [0.0; 4];
        for (k, a) in alpha.iter_mut().enumerate() {
            *a = f.number(2 + k, "a velocity-noise density")?;
            if *a < 0.0 {
                return Err(f.error(format!("expected non-negative densities, found {a}")));
            }
        }
        let floor = f.positive(6, "floor density SIGMA")?;
        if self
            .log
            .motion_noise
            .replace(VelocityNoiseDensity { alpha, floor })
            .is_some()
        {
            return Err(f.error("a second `noise velocity` record".into()));
        }
        Ok(())
    }

    /// `noise range-bearing SIGMA_R SIGMA_B`.
    fn noise_range_bearing(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(2, "SIGMA_R SIGMA_B")?;
        let noise = RangeBearingNoise {
            sigma_range: f.positive(2, "range standard deviation")?,
            sigma_bearing: f.positive(3, "bearing standard deviation")?,
        };
        if self.log.measurement_noise.replace(noise).is_some() {
            return Err(f.error("a second `noise range-bearing` record".into()));
        }
        Ok(())
    }

    /// `start X Y THETA`: the pose at the first control.
    fn start(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "X Y THETA")?;
        if self.log.start.replace(f.pose(1)?).is_some() {
            return Err(f.error("a second `start` record".into()));
        }
        Ok(())
    }

    /// `velocity T V OMEGA`: a command from `T` to the next control.
    fn velocity(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "T V OMEGA")?;
        if !self.odometry.is_empty() {
            return Err(f.error("a velocity record in a log of odometry records".into()));
        }
        let t = f.number(1, "the time")?;
        check_time(f, self.last_control, t, true, "control")?;
        self.last_control = Some(t);
        self.velocity.push(TimedControl {
            t,
            v: f.number(2, "v")?,
            omega: f.number(3, "omega")?,
        });
        Ok(())
    }

    /// `odometry T X Y THETA`: a wheel-odometry pose.
    fn odometry(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "T X Y THETA")?;
        if !self.velocity.is_empty() {
            return Err(f.error("an odometry record in a log of velocity records".into()));
        }
        let t = f.number(1, "the time")?;
        check_time(f, self.last_control, t, true, "control")?;
        self.last_control = Some(t);
        self.odometry.push(TimedPose {
            t,
            pose: f.pose(2)?,
        });
        Ok(())
    }

    /// `range-bearing T ID RANGE BEARING` (`ID` may be `?`).
    fn range_bearing(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "T ID RANGE BEARING")?;
        let t = f.number(1, "the time")?;
        check_time(
            f,
            self.log.sightings.last().map(|s| s.t),
            t,
            false,
            "sighting",
        )?;
        if self.log.sightings.is_empty() {
            self.first_sighting_line = f.line;
        }
        let landmark = f.landmark_label(2)?;
        let range = f.number(3, "the range")?;
        if range < 0.0 {
            return Err(f.error(format!("expected a non-negative range, found {range}")));
        }
        self.log.sightings.push(TimedSighting {
            t,
            landmark,
            z: RangeBearing {
                range,
                bearing: wrap_angle(f.number(4, "the bearing")?),
            },
        });
        Ok(())
    }

    /// `bearing T ID BEARING` (`ID` may be `?`).
    fn bearing(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "T ID BEARING")?;
        let t = f.number(1, "the time")?;
        check_time(
            f,
            self.log.bearings.last().map(|s| s.t),
            t,
            false,
            "bearing",
        )?;
        if self.log.bearings.is_empty() {
            self.first_bearing_line = f.line;
        }
        let landmark = f.landmark_label(2)?;
        self.log.bearings.push(TimedBearing {
            t,
            landmark,
            bearing: wrap_angle(f.number(3, "the bearing")?),
        });
        Ok(())
    }

    /// `truth T X Y THETA`: a ground-truth pose.
    fn truth(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "T X Y THETA")?;
        let t = f.number(1, "the time")?;
        check_time(f, self.log.truth.last().map(|p| p.t), t, true, "truth")?;
        self.log.truth.push(TimedPose {
            t,
            pose: f.pose(2)?,
        });
        Ok(())
    }

    /// `landmark ID X Y`: a ground-truth landmark.
    fn landmark(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "ID X Y")?;
        let id = f.id(1)?;
        if self.log.landmarks.iter().any(|(i, _)| *i == id) {
            return Err(f.error(format!("landmark {id} is listed twice")));
        }
        self.log
            .landmarks
            .push((id, [f.number(2, "x")?, f.number(3, "y")?]));
        Ok(())
    }

    /// `laser BEAMS ANGLE_MIN ANGLE_INCREMENT MAX_RANGE`: the scans' geometry (ROS `LaserScan`).
    fn laser(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "BEAMS ANGLE_MIN ANGLE_INCREMENT MAX_RANGE")?;
        let beams = f.fields[1].parse::<usize>().ok().filter(|&b| b > 0);
        let beams = beams.ok_or_else(|| {
            f.error(format!(
                "expected a positive beam count, found `{}`",
                f.fields[1]
            ))
        })?;
        let laser = Laser {
            beams,
            angle_min: f.number(2, "ANGLE_MIN")?,
            angle_increment: f.number(3, "ANGLE_INCREMENT")?,
            max_range: f.positive(4, "MAX_RANGE")?,
        };
        if self.log.laser.replace(laser).is_some() {
            return Err(f.error("a second `laser` record".into()));
        }
        self.laser_line = f.line;
        Ok(())
    }

    /// `scan T R1 … R_BEAMS`: one range per beam of the `laser` record.
    fn scan(&mut self, f: &Fields) -> Result<(), LoadError> {
        let Some(laser) = self.log.laser else {
            return Err(f.error("a scan before the `laser` record that declares its beams".into()));
        };
        if f.fields.len() != 2 + laser.beams {
            return Err(f.error(format!(
                "expected `scan T` and {} ranges (the `laser` record on line {} declares {} beams), found {} ranges",
                laser.beams,
                self.laser_line,
                laser.beams,
                f.fields.len().saturating_sub(2)
            )));
        }
        let t = f.number(1, "the time")?;
        check_time(f, self.log.scans.last().map(|s| s.t), t, true, "scan")?;
        if self.log.scans.is_empty() {
            self.first_scan_line = f.line;
        }
        let ranges = (2..f.fields.len())
            .map(|i| {
                let r = f.number(i, "a range")?;
                if r < 0.0 {
                    return Err(f.error(format!("expected a non-negative range, found {r}")));
                }
                Ok(r)
            })
            .collect::<Result<Vec<f64>, LoadError>>()?;
        self.log.scans.push(TimedScan { t, ranges });
        Ok(())
    }

    /// The log, after the checks that need all of it: some control records, and no reading
    /// before the first control.
    fn finish(mut self, path: &Path) -> Result<Log, LoadError> {
        if self.velocity.is_empty() && self.odometry.is_empty() {
            return Err(LoadError::Invalid {
                path: path.to_owned(),
                message: "expected velocity or odometry records, found none".into(),
            });
        }
        let first_control = self
            .velocity
            .first()
            .map_or_else(|| self.odometry[0].t, |c| c.t);
        // Readings need a control in force: the first of each kind, with the line it is on.
        let firsts = [
            (
                "sighting",
                self.log.sightings.first().map(|s| s.t),
                self.first_sighting_line,
            ),
            (
                "sighting",
                self.log.bearings.first().map(|b| b.t),
                self.first_bearing_line,
            ),
            (
                "scan",
                self.log.scans.first().map(|s| s.t),
                self.first_scan_line,
            ),
        ];
        for (what, t, line) in firsts {
            if let Some(t) = t.filter(|&t| t < first_control) {
                return Err(LoadError::Parse {
                    path: path.to_owned(),
                    line,
                    column: 1,
                    message: format!(
                        "a {what} at {t} before the first control record (at {first_control})"
                    ),
                });
            }
        }
        self.log.controls = if self.odometry.is_empty() {
            ControlRecords::Velocity(self.velocity)
        } else {
            ControlRecords::Odometry(self.odometry)
        };
        Ok(self.log)
    }
}

/// Checks the header line and hands each record's fields to `record`, skipping comments
/// (from `#`) and blank lines: the line grammar every tether log shares.
pub(super) fn read_records(
    text: &str,
    path: &Path,
    mut record: impl FnMut(&Fields) -> Result<(), LoadError>,
) -> Result<(), LoadError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, first)) if first.trim() == LOG_HEADER => {}
        other => {
            return Err(LoadError::Parse {
                path: path.to_owned(),
                line: 1,
                column: 1,
                message: format!(
                    "expected the header `{LOG_HEADER}`, found `{}`",
                    other.map_or("", |(_, l)| l.trim())
                ),
            });
        }
    }
    for (idx, raw) in lines {
        let content = raw.split('#').next().unwrap_or("");
        let fields: Vec<&str> = content.split_ascii_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        record(&Fields {
            path,
            line: idx + 1,
            fields,
        })?;
    }
    Ok(())
}

/// Parses the text of a log; `path` names the file in errors.
pub fn parse_log(text: &str, path: &Path) -> Result<Log, LoadError> {
    let mut reader = LogReader::default();
    read_records(text, path, |f| reader.record(f))?;
    reader.finish(path)
}
