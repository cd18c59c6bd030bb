//! The Freiburg SLAM-course EKF data: `sensor_data.dat` (`ODOMETRY rot1 trans rot2` followed by
//! that step's `SENSOR id range bearing` lines; landmark ids from 1) and `world.dat` (`id x y`).

use std::path::Path;

use super::error::LoadError;
use crate::models::{OdometryMotion, RangeBearing};

/// One step: the odometry reading, then the sightings `(landmark id, z)` at the new pose.
#[derive(Clone, Debug, PartialEq)]
pub struct CourseStep {
    /// The odometry reading (rot1, trans, rot2).
    pub odometry: OdometryMotion,
    /// The sightings `(landmark id, z)`.
    pub sightings: Vec<(usize, RangeBearing)>,
}

fn read(path: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })
}

fn numbers(path: &Path, line: usize, fields: &[&str], what: &str) -> Result<Vec<f64>, LoadError> {
    fields
        .iter()
        .map(|f| match f.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(LoadError::Parse {
                path: path.to_owned(),
                line,
                column: 1,
                message: format!("expected a finite number for {what}, found `{f}`"),
            }),
        })
        .collect()
}

fn landmark_id(path: &Path, line: usize, field: &str) -> Result<usize, LoadError> {
    field.parse::<usize>().map_err(|_| LoadError::Parse {
        path: path.to_owned(),
        line,
        column: 1,
        message: format!("expected a landmark id (a non-negative integer), found `{field}`"),
    })
}

/// Reads `sensor_data.dat`. A sighting with a negative range (the published log has one, a
/// noisy reading of a landmark next to the robot) is left out with a warning naming its line.
pub fn load_course_log(path: &Path) -> Result<(Vec<CourseStep>, Vec<String>), LoadError> {
    parse_course_log(&read(path)?, path)
}

/// Parses the text of a `sensor_data.dat`; `path` only names the file in errors and warnings.
pub fn parse_course_log(
    text: &str,
    path: &Path,
) -> Result<(Vec<CourseStep>, Vec<String>), LoadError> {
    let mut steps: Vec<CourseStep> = Vec::new();
    let mut warnings = Vec::new();
    for (idx, raw) in text.lines().enumerate() {
        let line = idx + 1;
        let f: Vec<&str> = raw.split_ascii_whitespace().collect();
        let err = |message: String| LoadError::Parse {
            path: path.to_owned(),
            line,
            column: 1,
            message,
        };
        match f.first().copied() {
            None => continue,
            Some("ODOMETRY") if f.len() == 4 => {
                let v = numbers(path, line, &f[1..], "the odometry reading")?;
                if v[1] < 0.0 {
                    return Err(err(format!(
                        "expected a non-negative translation, found {}",
                        v[1]
                    )));
                }
                steps.push(CourseStep {
                    odometry: OdometryMotion {
                        rot1: v[0],
                        trans: v[1],
                        rot2: v[2],
                    },
                    sightings: Vec::new(),
                });
            }
            Some("SENSOR") if f.len() == 4 => {
                let id = landmark_id(path, line, f[1])?;
                let v = numbers(path, line, &f[2..], "the sighting")?;
                let Some(step) = steps.last_mut() else {
                    return Err(err("a SENSOR line before the first ODOMETRY line".into()));
                };
                if v[0] < 0.0 {
                    warnings.push(format!(
                        "{}:{line}: skipped a sighting of landmark {id} with a negative range ({})",
                        path.display(),
                        v[0]
                    ));
                    continue;
                }
                step.sightings.push((
                    id,
                    RangeBearing {
                        range: v[0],
                        bearing: crate::geometry::wrap_angle(v[1]),
                    },
                ));
            }
            Some(tag @ ("ODOMETRY" | "SENSOR")) => {
                return Err(err(format!(
                    "{tag} expects 3 numbers, found {}",
                    f.len() - 1
                )));
            }
            Some(tag) => return Err(err(format!("expected ODOMETRY or SENSOR, found `{tag}`"))),
        }
    }
    if steps.is_empty() {
        return Err(LoadError::Invalid {
            path: path.to_owned(),
            message: "expected ODOMETRY lines, found none".into(),
        });
    }
    Ok((steps, warnings))
}

/// Reads `world.dat`: `(id, [x, y])` per landmark.
pub fn load_world(path: &Path) -> Result<Vec<(usize, [f64; 2])>, LoadError> {
    let text = read(path)?;
    let mut out = Vec::new();
    for (idx, raw) in text.lines().enumerate() {
        let line = idx + 1;
        let f: Vec<&str> = raw.split_ascii_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        if f.len() != 3 {
            return Err(LoadError::Parse {
                path: path.to_owned(),
                line,
                column: 1,
                message: format!("expected `id x y`, found {} fields", f.len()),
            });
        }
        let v = numbers(path, line, &f[1..], "the landmark position")?;
        out.push((landmark_id(path, line, f[0])?, [v[0], v[1]]));
    }
    Ok(out)
}
