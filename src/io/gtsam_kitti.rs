//! The KITTI IMU and GPS data GTSAM ships (`gtsam/Data/KittiEquivBiasedImu.txt`,
//! `KittiGps_converted.txt`, `KittiEquivBiasedImu_metadata.txt`; the data of its
//! `IMUKittiExampleGPS`) as an inertial log.
//!
//! - IMU lines `time dt ax ay az gx gy gz`: sample `j` covers `[time − dt, time]` (GTSAM
//!   integrates it over its `dt`), so it becomes an `imu` record at `time − dt` (held to the
//!   next one). A first line whose `dt` is not a sample period (the file's says the time
//!   itself) is skipped.
//! - GPS lines `time,x,y,z` in a local frame become geodetic fixes about a fixed origin
//!   (KITTI's Karlsruhe), so that [`InertialLog::local_fixes`] gives the file's positions back.
//! - The metadata's noise densities are taken as they are (GTSAM's example sets them as
//!   continuous-time covariances); its bias sigmas are per sample and become random-walk
//!   densities `σ/√Δt` with its average `Δt`. Its integration sigma is 0 and is not modelled.
//! - The start, as in the example, is the fix `first_fix` (its example uses 1): that fix's
//!   position, the heading of the displacement to the next fix with zero roll and pitch (the
//!   example starts at the identity rotation, then waits 20 keyframes for the heading to
//!   become observable), and that displacement's velocity. Earlier fixes and samples that end
//!   before the start are dropped.

use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};

use super::error::LoadError;
use super::inertial_log::{GeodeticFix, InertialLog};
use crate::factors::LocalTangentPlane;
use crate::factors::inertial::{ImuSample, NavState};
use crate::geometry::SE3;

/// Where the local frame of the fixes is put on the ellipsoid.
pub const KITTI_ORIGIN: [f64; 3] = [49.0114, 8.4164, 115.0];

/// What the import did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct KittiImport {
    /// IMU lines skipped: a first line without a sample period, and samples ending before
    /// the start.
    pub samples_skipped: usize,
    /// Fixes before the start.
    pub fixes_skipped: usize,
}

fn read(path: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })
}

/// The numbers of each line after the header, split by `separator` (whitespace: `None`).
fn rows(text: &str, path: &Path, separator: Option<char>, count: usize) -> Result<Rows, LoadError> {
    let mut out = Vec::new();
    for (idx, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = match separator {
            Some(c) => line.split(c).map(str::trim).collect(),
            None => line.split_ascii_whitespace().collect(),
        };
        let error = |column: usize, message: String| LoadError::Parse {
            path: path.to_owned(),
            line: idx + 1,
            column,
            message,
        };
        if fields.len() != count {
            return Err(error(
                1,
                format!("expected {count} numbers, found {}", fields.len()),
            ));
        }
        let numbers = fields
            .iter()
            .enumerate()
            .map(|(k, f)| match f.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(error(
                    k + 1,
                    format!("expected a finite number, found `{f}`"),
                )),
            })
            .collect::<Result<Vec<f64>, LoadError>>()?;
        out.push((idx + 1, numbers));
    }
    Ok(out)
}

/// Rows of numbers with the line each is on.
type Rows = Vec<(usize, Vec<f64>)>;

/// The three files as an inertial log (module docs), with fixes of standard deviation
/// `gps_sigma` (m) and the start at fix `first_fix`.
pub fn load_gtsam_kitti(
    imu_path: &Path,
    gps_path: &Path,
    metadata_path: &Path,
    gps_sigma: f64,
    first_fix: usize,
) -> Result<(InertialLog, KittiImport), LoadError> {
    let noise = read_metadata(metadata_path)?;
    let gps = rows(&read(gps_path)?, gps_path, Some(','), 4)?;
    let (t0, start) = start_at(&gps, gps_path, first_fix)?;
    let mut report = KittiImport {
        fixes_skipped: first_fix,
        ..KittiImport::default()
    };
    let imu = read_samples(imu_path, t0, &mut report)?;
    let fixes = geodetic_fixes(&gps[first_fix..], gps_path, gps_sigma)?;
    let log = InertialLog {
        noise,
        gravity: Some(9.8),
        antenna: None,
        origin: Some(KITTI_ORIGIN),
        start: (t0, start),
        imu,
        gps: fixes,
        truth: Vec::new(),
    };
    Ok((log, report))
}

/// The `noise imu` densities of the metadata file (module docs).
fn read_metadata(path: &Path) -> Result<[f64; 4], LoadError> {
    let metadata = rows(&read(path)?, path, None, 12)?;
    let Some((line, m)) = metadata.first() else {
        return Err(LoadError::Invalid {
            path: path.to_owned(),
            message: "expected a line of 12 numbers after the header, found none".into(),
        });
    };
    let error = |column: usize, message: &str| LoadError::Parse {
        path: path.to_owned(),
        line: *line,
        column,
        message: message.into(),
    };
    if m[..6].iter().any(|&v| v != 0.0) {
        return Err(error(
            1,
            "expected the IMU at the body's origin (the body pose all zeros), as GTSAM's example requires",
        ));
    }
    let (accel, gyro, accel_bias, gyro_bias, average_dt) = (m[6], m[7], m[9], m[10], m[11]);
    if [accel, gyro, accel_bias, gyro_bias, average_dt]
        .iter()
        .any(|&v| v <= 0.0)
    {
        return Err(error(7, "expected positive sigmas and average Δt"));
    }
    Ok([
        accel,
        gyro,
        accel_bias / average_dt.sqrt(),
        gyro_bias / average_dt.sqrt(),
    ])
}

/// The start: fix `first_fix`'s time and position, the heading and velocity of the
/// displacement to the next fix.
fn start_at(gps: &Rows, path: &Path, first_fix: usize) -> Result<(f64, NavState), LoadError> {
    if gps.len() < first_fix + 2 {
        return Err(LoadError::Invalid {
            path: path.to_owned(),
            message: format!(
                "expected at least {} fixes (the start and the next), found {}",
                first_fix + 2,
                gps.len()
            ),
        });
    }
    let position = |k: usize| Vector3::new(gps[k].1[1], gps[k].1[2], gps[k].1[3]);
    let (t0, t1) = (gps[first_fix].1[0], gps[first_fix + 1].1[0]);
    if t1 <= t0 {
        return Err(LoadError::Parse {
            path: path.to_owned(),
            line: gps[first_fix + 1].0,
            column: 1,
            message: format!("fix times must increase: {t1} after {t0}"),
        });
    }
    let displacement = position(first_fix + 1) - position(first_fix);
    let heading = UnitQuaternion::from_euler_angles(0.0, 0.0, displacement.y.atan2(displacement.x));
    let pose = SE3::new(heading, position(first_fix));
    Ok((t0, NavState::new(pose, displacement / (t1 - t0))))
}

/// The samples that end at or after `t0`, each at `time − dt`.
fn read_samples(
    path: &Path,
    t0: f64,
    report: &mut KittiImport,
) -> Result<Vec<ImuSample>, LoadError> {
    let imu_rows = rows(&read(path)?, path, None, 8)?;
    let mut imu: Vec<ImuSample> = Vec::with_capacity(imu_rows.len());
    for (line, r) in &imu_rows {
        let (time, dt) = (r[0], r[1]);
        // Not a sample period (the file's first line), or ending before the start.
        if !(dt > 0.0 && dt < 1.0) || time < t0 {
            report.samples_skipped += 1;
            continue;
        }
        let t = time - dt;
        if let Some(previous) = imu.last().filter(|s| t <= s.t) {
            return Err(LoadError::Parse {
                path: path.to_owned(),
                line: *line,
                column: 1,
                message: format!(
                    "the sample starts at {t} (time − dt), not after the previous one's start {}",
                    previous.t
                ),
            });
        }
        imu.push(ImuSample {
            t,
            accel: Vector3::new(r[2], r[3], r[4]),
            gyro: Vector3::new(r[5], r[6], r[7]),
        });
    }
    Ok(imu)
}

/// The local fixes as geodetic ones about [`KITTI_ORIGIN`].
fn geodetic_fixes(
    gps: &[(usize, Vec<f64>)],
    path: &Path,
    sigma: f64,
) -> Result<Vec<GeodeticFix>, LoadError> {
    let plane = LocalTangentPlane::new(KITTI_ORIGIN[0], KITTI_ORIGIN[1], KITTI_ORIGIN[2]);
    let mut fixes: Vec<GeodeticFix> = Vec::with_capacity(gps.len());
    for (line, r) in gps {
        if let Some(previous) = fixes.last().filter(|f| r[0] <= f.t) {
            return Err(LoadError::Parse {
                path: path.to_owned(),
                line: *line,
                column: 1,
                message: format!("fix times must increase: {} after {}", r[0], previous.t),
            });
        }
        let (latitude, longitude, altitude) = plane.geodetic(&Vector3::new(r[1], r[2], r[3]));
        fixes.push(GeodeticFix {
            t: r[0],
            latitude,
            longitude,
            altitude,
            sigma,
        });
    }
    Ok(fixes)
}
