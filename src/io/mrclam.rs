//! The UTIAS Multi-Robot Cooperative Localization and Mapping dataset (MRCLAM, Leung et al.
//! 2011) as a tether [`Log`]. A dataset directory holds, for robots N = 1..5,
//! `RobotN_Odometry.dat` (`time v ω`), `RobotN_Measurement.dat` (`time barcode range
//! bearing`: the header says "Subject #", the column holds *barcodes*), `RobotN_Groundtruth.dat`
//! (`time x y θ`), and, shared, `Barcodes.dat` (`subject barcode`) and
//! `Landmark_Groundtruth.dat` (`subject x y σx σy`). Subjects 1–5 are the robots, the others
//! landmarks; landmark ids in the log are the subject numbers.
//!
//! Real recordings have quirks, each skipped with a counted warning rather than refused:
//! odometry or ground-truth records whose time repeats or goes backwards, sightings of other
//! robots (not landmarks), and barcodes that `Barcodes.dat` does not list.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::error::LoadError;
use super::log::{ControlRecords, Log, TimedControl, TimedPose, TimedSighting};
use super::records::{error_at, finite, records};
use crate::geometry::{SE2, wrap_angle};
use crate::models::RangeBearing;

/// Subjects 1..=ROBOTS are robots.
const ROBOTS: u64 = 5;

/// What the import skipped, with the first few lines of each kind.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MrclamImport {
    /// Odometry records read.
    pub odometry_records: usize,
    /// Sightings read.
    pub sightings: usize,
    /// Records whose time repeats or goes backwards (odometry and ground truth).
    pub out_of_order_skipped: usize,
    /// Sightings before the first odometry record.
    pub before_odometry_skipped: usize,
    /// Sightings of other robots.
    pub robot_sightings_skipped: usize,
    /// Sightings of barcodes that `Barcodes.dat` does not list.
    pub unknown_barcodes_skipped: usize,
    /// One message per skip kind and file, naming the first line.
    pub warnings: Vec<String>,
}

/// The numeric rows of a whitespace-separated `.dat` file with `columns` values per row (`#`
/// lines skipped), with their 1-based line numbers.
fn rows(path: &Path, columns: usize) -> Result<Vec<(usize, Vec<f64>)>, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut out = Vec::new();
    for (line, fields) in records(&text) {
        if fields.len() != columns {
            return Err(error_at(
                path,
                line,
                format!("expected {columns} columns, found {}", fields.len()),
            ));
        }
        let values = fields
            .iter()
            .map(|f| finite(path, line, f))
            .collect::<Result<Vec<f64>, _>>()?;
        out.push((line, values));
    }
    Ok(out)
}

fn subject(path: &Path, line: usize, v: f64) -> Result<u64, LoadError> {
    if v >= 0.0 && v.fract() == 0.0 {
        Ok(v as u64)
    } else {
        Err(LoadError::Parse {
            path: path.to_owned(),
            line,
            column: 1,
            message: format!("expected a subject or barcode number, found {v}"),
        })
    }
}

/// Keeps the rows whose time (column 0) increases strictly; counts and reports the others.
fn increasing(
    path: &Path,
    rows: Vec<(usize, Vec<f64>)>,
    report: &mut MrclamImport,
) -> Vec<(usize, Vec<f64>)> {
    let mut out: Vec<(usize, Vec<f64>)> = Vec::with_capacity(rows.len());
    let mut skipped = Vec::new();
    for (line, v) in rows {
        if out.last().is_some_and(|(_, last)| v[0] <= last[0]) {
            skipped.push(line);
            continue;
        }
        out.push((line, v));
    }
    if !skipped.is_empty() {
        report.warnings.push(format!(
            "{}:{}: skipped {} record(s) whose time repeats or goes backwards",
            path.display(),
            skipped[0],
            skipped.len()
        ));
        report.out_of_order_skipped += skipped.len();
    }
    out
}

/// Reads robot `robot`'s part of the dataset in `dir` as a log: its odometry as velocity
/// records, its landmark sightings with subject ids, its ground truth, the landmarks' true
/// positions, and the true pose at the first odometry record as the start. A missing
/// ground-truth file is a warning (the log then starts at the origin), one that does not
/// overlap the odometry in time an error.
pub fn load_mrclam(dir: &Path, robot: u32) -> Result<(Log, MrclamImport), LoadError> {
    let file = |name: String| -> PathBuf { dir.join(name) };
    let mut report = MrclamImport::default();
    let barcodes_path = file("Barcodes.dat".into());
    let mut by_barcode = BTreeMap::new();
    for (line, v) in rows(&barcodes_path, 2)? {
        by_barcode.insert(
            subject(&barcodes_path, line, v[1])?,
            subject(&barcodes_path, line, v[0])?,
        );
    }
    let landmarks_path = file("Landmark_Groundtruth.dat".into());
    let mut landmarks = Vec::new();
    for (line, v) in rows(&landmarks_path, 5)? {
        landmarks.push((subject(&landmarks_path, line, v[0])?, [v[1], v[2]]));
    }
    let odometry_path = file(format!("Robot{robot}_Odometry.dat"));
    let odometry = increasing(&odometry_path, rows(&odometry_path, 3)?, &mut report);
    if odometry.is_empty() {
        return Err(LoadError::Invalid {
            path: odometry_path,
            message: "expected odometry records, found none".into(),
        });
    }
    report.odometry_records = odometry.len();
    let controls: Vec<TimedControl> = odometry
        .iter()
        .map(|(_, v)| TimedControl {
            t: v[0],
            v: v[1],
            omega: v[2],
        })
        .collect();
    let first_time = controls[0].t;
    let truth_path = file(format!("Robot{robot}_Groundtruth.dat"));
    let last_time = controls.last().expect("non-empty").t;
    let truth = read_truth(truth_path, (first_time, last_time), &mut report)?;
    let measurement_path = file(format!("Robot{robot}_Measurement.dat"));
    let sightings = read_sightings(&measurement_path, &by_barcode, first_time, &mut report)?;
    report.sightings = sightings.len();
    let start = super::log::interpolate_pose(&truth, first_time);
    Ok((
        Log {
            motion_noise: None,
            measurement_noise: None,
            start,
            controls: ControlRecords::Velocity(controls),
            sightings,
            bearings: Vec::new(),
            truth,
            landmarks,
            ..Log::default()
        },
        report,
    ))
}

/// The ground truth of `path` (a warning when the file is absent), which must overlap the
/// odometry's time span `(first, last)`.
fn read_truth(
    truth_path: PathBuf,
    (first_time, last_time): (f64, f64),
    report: &mut MrclamImport,
) -> Result<Vec<TimedPose>, LoadError> {
    let truth: Vec<TimedPose> = if truth_path.exists() {
        increasing(&truth_path, rows(&truth_path, 4)?, report)
            .into_iter()
            .map(|(_, v)| TimedPose {
                t: v[0],
                pose: SE2::new(v[1], v[2], wrap_angle(v[3])),
            })
            .collect()
    } else {
        report.warnings.push(format!(
            "{}: absent; the log has no ground-truth poses and starts at the origin",
            truth_path.display()
        ));
        Vec::new()
    };
    let overlaps = truth
        .first()
        .zip(truth.last())
        .is_some_and(|(a, b)| a.t <= last_time && b.t >= first_time);
    if truth_path.exists() && !overlaps {
        return Err(LoadError::Invalid {
            path: truth_path,
            message: format!(
                "the ground truth ({}) does not overlap the odometry in time ({first_time} .. {last_time})",
                truth
                    .first()
                    .zip(truth.last())
                    .map_or("no records".to_string(), |(a, b)| format!(
                        "{} .. {}",
                        a.t, b.t
                    ))
            ),
        });
    }
    Ok(truth)
}

/// The landmark sightings of `measurement_path` with subject ids (from `by_barcode`); other
/// robots, unknown barcodes and sightings before `first_time` are skipped and counted, each
/// kind with a warning naming its first line.
fn read_sightings(
    measurement_path: &Path,
    by_barcode: &BTreeMap<u64, u64>,
    first_time: f64,
    report: &mut MrclamImport,
) -> Result<Vec<TimedSighting>, LoadError> {
    let mut sightings = Vec::new();
    let (mut first_robot, mut first_unknown, mut first_early) = (None, None, None);
    let mut early = 0;
    for (line, v) in rows(measurement_path, 4)? {
        let barcode = subject(measurement_path, line, v[1])?;
        match by_barcode.get(&barcode) {
            None => {
                report.unknown_barcodes_skipped += 1;
                first_unknown.get_or_insert((line, barcode));
            }
            Some(&s) if s <= ROBOTS => {
                report.robot_sightings_skipped += 1;
                first_robot.get_or_insert(line);
            }
            Some(_) if v[0] < first_time => {
                early += 1;
                first_early.get_or_insert(line);
            }
            Some(&s) => {
                if let Some(last) = sightings
                    .last()
                    .map(|x: &TimedSighting| x.t)
                    .filter(|&t| v[0] < t)
                {
                    return Err(LoadError::Parse {
                        path: measurement_path.to_owned(),
                        line,
                        column: 1,
                        message: format!("sighting times must not decrease: {} after {last}", v[0]),
                    });
                }
                sightings.push(TimedSighting {
                    t: v[0],
                    landmark: Some(s),
                    z: RangeBearing {
                        range: v[2],
                        bearing: wrap_angle(v[3]),
                    },
                });
            }
        }
    }
    let m = measurement_path.display();
    if let Some(line) = first_robot {
        report.warnings.push(format!(
            "{m}:{line}: skipped {} sighting(s) of other robots (subjects 1-{ROBOTS})",
            report.robot_sightings_skipped
        ));
    }
    if let Some((line, barcode)) = first_unknown {
        report.warnings.push(format!(
            "{m}:{line}: skipped {} sighting(s) of barcodes not in Barcodes.dat (first: {barcode})",
            report.unknown_barcodes_skipped
        ));
    }
    if let Some(line) = first_early {
        report.warnings.push(format!(
            "{m}:{line}: skipped {early} sighting(s) before the first odometry record"
        ));
        report.before_odometry_skipped = early;
    }
    Ok(sightings)
}
