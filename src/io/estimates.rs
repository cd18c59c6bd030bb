//! Estimates out and ground truth in: trajectories in the TUM format (`t x y z qx qy qz qw`,
//! what evo reads) and landmark maps as JSON (`{"landmarks": [{id, position, covariance,
//! label}]}`); ground-truth maps are also read from tether logs (`landmark` records) and from
//! `id x y …` text (the SLAM course's `world.dat`, MRCLAM's `Landmark_Groundtruth.dat`).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::atomic::{write_atomically, write_json};
use super::error::LoadError;
use super::inertial_log::parse_inertial_log;
use super::log::{is_inertial_log, is_log, parse_log};
use super::records::{error_at, finite, records};
use crate::eval::StampedPose;
use crate::geometry::SE3;

fn read(path: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })
}

/// The TUM text of a trajectory: one `t x y z qx qy qz qw` line per pose.
pub fn tum_text(trajectory: &[StampedPose]) -> String {
    let mut s = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for p in trajectory {
        let (t, q) = (&p.pose.translation, p.pose.rotation.quaternion());
        writeln!(
            s,
            "{} {} {} {} {} {} {} {}",
            p.t, t.x, t.y, t.z, q.i, q.j, q.k, q.w
        )
        .expect("writing to a String");
    }
    s
}

/// Writes a trajectory in the TUM format, atomically.
pub fn write_tum(path: &Path, trajectory: &[StampedPose]) -> std::io::Result<()> {
    let text = tum_text(trajectory);
    write_atomically(path, |w| w.write_all(text.as_bytes()))
}

/// Reads a TUM trajectory: `#` comments and blank lines skipped; every other line has eight
/// finite numbers, a non-zero quaternion, and a timestamp after the previous one.
pub fn load_tum(path: &Path) -> Result<Vec<StampedPose>, LoadError> {
    parse_tum(&read(path)?, path)
}

/// Reads a trajectory: a TUM file, or a tether log's `truth` records (planar or, in an
/// inertial log, 3D; an error when it has none).
pub fn load_trajectory(path: &Path) -> Result<Vec<StampedPose>, LoadError> {
    let text = read(path)?;
    if !is_log(&text) {
        return parse_tum(&text, path);
    }
    let no_truth = || LoadError::Invalid {
        path: path.to_owned(),
        message: "the log has no `truth` records to evaluate against".into(),
    };
    if is_inertial_log(&text) {
        let log = parse_inertial_log(&text, path)?;
        return if log.truth.is_empty() {
            Err(no_truth())
        } else {
            Ok(log.truth)
        };
    }
    let log = parse_log(&text, path)?;
    if log.truth.is_empty() {
        return Err(no_truth());
    }
    Ok(log
        .truth
        .iter()
        .map(|p| StampedPose {
            t: p.t,
            pose: crate::eval::planar_pose(p.pose.t.x, p.pose.t.y, p.pose.theta),
        })
        .collect())
}

/// Parses TUM text; `path` names the file in errors.
pub fn parse_tum(text: &str, path: &Path) -> Result<Vec<StampedPose>, LoadError> {
    let mut out: Vec<StampedPose> = Vec::new();
    for (line, fields) in records(text) {
        let err = |message: String| error_at(path, line, message);
        if fields.len() != 8 {
            return Err(err(format!(
                "expected 8 values (timestamp tx ty tz qx qy qz qw), found {}",
                fields.len()
            )));
        }
        let mut v = [0.0; 8];
        for (k, f) in fields.iter().enumerate() {
            v[k] = finite(path, line, f)?;
        }
        let q = Quaternion::new(v[7], v[4], v[5], v[6]);
        if q.norm() < 1e-9 {
            return Err(err("expected a non-zero quaternion".into()));
        }
        if let Some(prev) = out.last().filter(|p| v[0] <= p.t) {
            return Err(err(format!(
                "timestamps must increase: {} after {}",
                v[0], prev.t
            )));
        }
        out.push(StampedPose {
            t: v[0],
            pose: SE3::new(
                // A quaternion written as a unit one keeps its bits (a round trip is exact).
                if (q.norm() - 1.0).abs() < 1e-12 {
                    UnitQuaternion::new_unchecked(q)
                } else {
                    UnitQuaternion::from_quaternion(q)
                },
                Vector3::new(v[1], v[2], v[3]),
            ),
        });
    }
    Ok(out)
}

/// One landmark of an exported map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapRecord {
    /// The estimator's id: the log's landmark id with known correspondences.
    pub id: u64,
    /// `[x, y]` (or `[x, y, z]`).
    pub position: Vec<f64>,
    /// The marginal covariance, row by row, when the estimator has it.
    pub covariance: Option<Vec<Vec<f64>>>,
    /// The log's landmark id that the sightings associated with this landmark carry most
    /// often (unknown correspondences), when the log labels them.
    pub label: Option<u64>,
}

/// An exported landmark map.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MapFile {
    /// The landmarks, in the file's order.
    pub landmarks: Vec<MapRecord>,
}

/// Writes a map as JSON, atomically.
pub fn write_map(path: &Path, map: &MapFile) -> std::io::Result<()> {
    write_json(path, map)
}

/// Reads a landmark map as `id → position` (z = 0 for planar maps): a JSON [`MapFile`]
/// (matched by `label` when it has one, else by `id`), a tether log's `landmark` records, or
/// text lines `id x y …` (further columns, such as MRCLAM's standard deviations, are
/// ignored; `#` comments skipped).
pub fn load_map(path: &Path) -> Result<BTreeMap<u64, Vector3<f64>>, LoadError> {
    let text = read(path)?;
    let point = |p: &[f64]| Vector3::new(p[0], p[1], p.get(2).copied().unwrap_or(0.0));
    let mut out = BTreeMap::new();
    if is_log(&text) {
        for (id, p) in parse_log(&text, path)?.landmarks {
            out.insert(id, point(&p));
        }
    } else if text.trim_start().starts_with('{') {
        let map: MapFile = serde_json::from_str(&text).map_err(|e| LoadError::Parse {
            path: path.to_owned(),
            line: e.line(),
            column: e.column(),
            message: format!("expected a tether map (JSON with a `landmarks` list): {e}"),
        })?;
        for r in map.landmarks {
            if !(2..=3).contains(&r.position.len()) {
                return Err(LoadError::Invalid {
                    path: path.to_owned(),
                    message: format!(
                        "landmark {}: expected a position of 2 or 3 numbers, found {}",
                        r.id,
                        r.position.len()
                    ),
                });
            }
            let id = r.label.unwrap_or(r.id);
            if out.insert(id, point(&r.position)).is_some() {
                return Err(LoadError::Invalid {
                    path: path.to_owned(),
                    message: format!("landmark {id} appears twice"),
                });
            }
        }
    } else {
        for (line, f) in records(&text) {
            if f.len() < 3 {
                return Err(error_at(
                    path,
                    line,
                    format!("expected `id x y`, found {} fields", f.len()),
                ));
            }
            let id = f[0].parse::<u64>().map_err(|_| {
                error_at(
                    path,
                    line,
                    format!("expected a landmark id, found `{}`", f[0]),
                )
            })?;
            let p = [finite(path, line, f[1])?, finite(path, line, f[2])?];
            if out.insert(id, point(&p)).is_some() {
                return Err(error_at(path, line, format!("landmark {id} appears twice")));
            }
        }
    }
    Ok(out)
}

/// The times of a graph's poses beside the graph (`tether graph` writes `G.g2o.times`): one
/// `id t` line per pose.
pub fn write_pose_times(path: &Path, times: &[(u64, f64)]) -> std::io::Result<()> {
    let mut s = String::from("# pose-id time\n");
    for (id, t) in times {
        writeln!(s, "{id} {t}").expect("writing to a String");
    }
    write_atomically(path, |w| w.write_all(s.as_bytes()))
}

/// Reads the `id t` lines of [`write_pose_times`].
pub fn load_pose_times(path: &Path) -> Result<BTreeMap<u64, f64>, LoadError> {
    let text = read(path)?;
    let mut out = BTreeMap::new();
    for (line, f) in records(&text) {
        let err = |message: String| error_at(path, line, message);
        let (Some(id), Some(t), 2) = (
            f.first().and_then(|v| v.parse::<u64>().ok()),
            f.get(1)
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|t| t.is_finite()),
            f.len(),
        ) else {
            return Err(err(format!(
                "expected `pose-id time`, found `{}`",
                f.join(" ")
            )));
        };
        if out.insert(id, t).is_some() {
            return Err(err(format!("pose {id} has two times")));
        }
    }
    Ok(out)
}
