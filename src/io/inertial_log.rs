//! tether's inertial log: IMU samples and GPS fixes of a vehicle moving in 3D, in the line
//! grammar of every tether log ([`super::log`]). Times in seconds, angles of the fixes in
//! degrees, everything else SI.
//!
//! ```text
//! tether-log 1
//! noise imu SIGMA_A SIGMA_G SIGMA_BA SIGMA_BG   white-noise densities (m/s²/√Hz, rad/s/√Hz)
//!                                             and bias random walks (m/s³/√Hz, rad/s²/√Hz)
//! gravity G                                   a z-up navigation frame with gravity G (default
//!                                             9.81 m/s²)
//! gps-antenna LX LY LZ                        the antenna's lever arm on the body (default 0)
//! gps-origin LAT LON ALT                      the local east-north-up frame's origin (default:
//!                                             the first fix)
//! start T X Y Z QX QY QZ QW VX VY VZ          the navigation state at time T (ENU)
//! imu T AX AY AZ GX GY GZ                     a sample (specific force, rate; IMU frame), held
//!                                             until the next one
//! gps T LAT LON ALT SIGMA                     a fix: WGS-84 degrees, metres, σ per axis (m)
//! truth T X Y Z QX QY QZ QW                   a ground-truth pose (ENU, TUM's order)
//! ```
//!
//! IMU, GPS and truth times must increase strictly; `noise imu` and `start` are required.
//! [`inertial_log_text`] writes what [`parse_inertial_log`] reads, byte for byte.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Vector3, Vector6};

use super::atomic::write_atomically;
use super::error::LoadError;
use super::log::{Fields, LOG_HEADER, check_time, read_records};
use crate::eval::StampedPose;
use crate::factors::inertial::{ImuParams, ImuSample, NavState};
use crate::factors::{GpsFix, LocalTangentPlane};
use crate::geometry::{SE3, so3};

/// A GPS fix as recorded: geodetic coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeodeticFix {
    /// Seconds.
    pub t: f64,
    /// Degrees.
    pub latitude: f64,
    /// Degrees.
    pub longitude: f64,
    /// Height above the WGS-84 ellipsoid (m).
    pub altitude: f64,
    /// Standard deviation per axis (m).
    pub sigma: f64,
}

/// A recorded inertial run.
#[derive(Clone, Debug, PartialEq)]
pub struct InertialLog {
    /// `[σₐ, σ_g, σ_bₐ, σ_b_g]` of `noise imu`.
    pub noise: [f64; 4],
    /// `gravity G`, if given.
    pub gravity: Option<f64>,
    /// `gps-antenna`, if given.
    pub antenna: Option<Vector3<f64>>,
    /// `gps-origin` (degrees, degrees, m), if given.
    pub origin: Option<[f64; 3]>,
    /// The start's time and state.
    pub start: (f64, NavState),
    /// The samples, in time order.
    pub imu: Vec<ImuSample>,
    /// The fixes, in time order.
    pub gps: Vec<GeodeticFix>,
    /// Ground-truth poses, in time order.
    pub truth: Vec<StampedPose>,
}

/// How regular the IMU's sampling is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleRate {
    /// The median time between samples (s).
    pub median_interval: f64,
    /// Intervals more than 10 % away from the median.
    pub irregular: usize,
    /// The longest interval (s).
    pub longest: f64,
}

impl InertialLog {
    /// The IMU's parameters: the noise record's densities, gravity along −z.
    pub fn params(&self) -> ImuParams {
        let [a, g, ba, bg] = self.noise;
        ImuParams::z_up(self.gravity.unwrap_or(9.81), a, g, ba, bg)
    }

    /// The local frame of the fixes: at `gps-origin`, else at the first fix.
    pub fn tangent_plane(&self) -> Option<LocalTangentPlane> {
        match (self.origin, self.gps.first()) {
            (Some([lat, lon, alt]), _) => Some(LocalTangentPlane::new(lat, lon, alt)),
            (None, Some(f)) => Some(LocalTangentPlane::new(f.latitude, f.longitude, f.altitude)),
            (None, None) => None,
        }
    }

    /// The fixes in the local east-north-up frame.
    pub fn local_fixes(&self) -> Vec<GpsFix> {
        let Some(plane) = self.tangent_plane() else {
            return Vec::new();
        };
        self.gps
            .iter()
            .map(|f| GpsFix {
                t: f.t,
                position: plane.enu(f.latitude, f.longitude, f.altitude),
                sigma: f.sigma,
            })
            .collect()
    }

    /// The sampling's regularity (`None` with fewer than two samples).
    pub fn sample_rate(&self) -> Option<SampleRate> {
        let mut intervals: Vec<f64> = self.imu.windows(2).map(|w| w[1].t - w[0].t).collect();
        if intervals.is_empty() {
            return None;
        }
        let longest = intervals.iter().copied().fold(0.0, f64::max);
        let irregular_of = |median: f64, intervals: &[f64]| {
            intervals
                .iter()
                .filter(|&&d| (d - median).abs() > 0.1 * median)
                .count()
        };
        intervals.sort_by(f64::total_cmp);
        let median = intervals[intervals.len() / 2];
        Some(SampleRate {
            median_interval: median,
            irregular: irregular_of(median, &intervals),
            longest,
        })
    }
}

/// Reads an inertial log.
pub fn load_inertial_log(path: &Path) -> Result<InertialLog, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_inertial_log(&text, path)
}

/// The records read so far.
#[derive(Default)]
struct Reader {
    noise: Option<[f64; 4]>,
    gravity: Option<f64>,
    antenna: Option<Vector3<f64>>,
    origin: Option<[f64; 3]>,
    start: Option<(f64, NavState)>,
    imu: Vec<ImuSample>,
    gps: Vec<GeodeticFix>,
    truth: Vec<StampedPose>,
}

/// Sets a header record once.
fn once<T>(slot: &mut Option<T>, value: T, f: &Fields) -> Result<(), LoadError> {
    if slot.replace(value).is_some() {
        return Err(f.error(format!("a second `{}` record", f.fields[0])));
    }
    Ok(())
}

impl Reader {
    fn record(&mut self, f: &Fields) -> Result<(), LoadError> {
        match (f.fields[0], f.fields.get(1).copied()) {
            ("noise", Some("imu")) => {
                f.arity(2, "SIGMA_A SIGMA_G SIGMA_BA SIGMA_BG")?;
                let mut noise = [0.0; 4];
                for (k, n) in noise.iter_mut().enumerate() {
                    *n = f.positive(2 + k, "a noise density")?;
                }
                once(&mut self.noise, noise, f)
            }
            ("gravity", _) => {
                f.arity(1, "G")?;
                once(&mut self.gravity, f.positive(1, "gravity")?, f)
            }
            ("gps-antenna", _) => {
                f.arity(1, "LX LY LZ")?;
                once(&mut self.antenna, vector3(f, 1)?, f)
            }
            ("gps-origin", _) => {
                f.arity(1, "LAT LON ALT")?;
                once(&mut self.origin, geodetic(f, 1)?, f)
            }
            ("start", _) => {
                f.arity(1, "T X Y Z QX QY QZ QW VX VY VZ")?;
                let t = f.number(1, "the time")?;
                let state = NavState::new(pose(f, 2)?, vector3(f, 9)?);
                once(&mut self.start, (t, state), f)
            }
            ("imu", _) => self.imu(f),
            ("gps", _) => self.gps(f),
            ("truth", _) => {
                f.arity(1, "T X Y Z QX QY QZ QW")?;
                let t = f.number(1, "the time")?;
                check_time(f, self.truth.last().map(|p| p.t), t, true, "truth")?;
                self.truth.push(StampedPose { t, pose: pose(f, 2)? });
                Ok(())
            }
            (tag, _) => Err(f.error(format!(
                "expected an inertial record (noise imu, gravity, gps-antenna, gps-origin, start, imu, gps, truth), found `{tag}`"
            ))),
        }
    }

    /// `imu T AX AY AZ GX GY GZ`.
    fn imu(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "T AX AY AZ GX GY GZ")?;
        let t = f.number(1, "the time")?;
        check_time(f, self.imu.last().map(|s| s.t), t, true, "IMU")?;
        let accel = Vector3::new(f.number(2, "AX")?, f.number(3, "AY")?, f.number(4, "AZ")?);
        let gyro = Vector3::new(f.number(5, "GX")?, f.number(6, "GY")?, f.number(7, "GZ")?);
        self.imu.push(ImuSample { t, accel, gyro });
        Ok(())
    }

    /// `gps T LAT LON ALT SIGMA`.
    fn gps(&mut self, f: &Fields) -> Result<(), LoadError> {
        f.arity(1, "T LAT LON ALT SIGMA")?;
        let t = f.number(1, "the time")?;
        check_time(f, self.gps.last().map(|g| g.t), t, true, "GPS")?;
        let [latitude, longitude, altitude] = geodetic(f, 2)?;
        self.gps.push(GeodeticFix {
            t,
            latitude,
            longitude,
            altitude,
            sigma: f.positive(5, "standard deviation SIGMA")?,
        });
        Ok(())
    }

    fn finish(self, path: &Path) -> Result<InertialLog, LoadError> {
        let missing = |what: &str| LoadError::Invalid {
            path: path.to_owned(),
            message: format!("an inertial log needs a `{what}` record, found none"),
        };
        Ok(InertialLog {
            noise: self.noise.ok_or_else(|| missing("noise imu"))?,
            gravity: self.gravity,
            antenna: self.antenna,
            origin: self.origin,
            start: self.start.ok_or_else(|| missing("start"))?,
            imu: self.imu,
            gps: self.gps,
            truth: self.truth,
        })
    }
}

fn vector3(f: &Fields, first: usize) -> Result<Vector3<f64>, LoadError> {
    Ok(Vector3::new(
        f.number(first, "x")?,
        f.number(first + 1, "y")?,
        f.number(first + 2, "z")?,
    ))
}

fn geodetic(f: &Fields, first: usize) -> Result<[f64; 3], LoadError> {
    let latitude = f.number(first, "the latitude")?;
    let longitude = f.number(first + 1, "the longitude")?;
    if latitude.abs() > 90.0 || longitude.abs() > 180.0 {
        return Err(f.error(format!(
            "expected a latitude in [−90, 90] and a longitude in [−180, 180] degrees, found {latitude} {longitude}"
        )));
    }
    Ok([latitude, longitude, f.number(first + 2, "the altitude")?])
}

/// `X Y Z QX QY QZ QW` from field `first`.
fn pose(f: &Fields, first: usize) -> Result<SE3, LoadError> {
    let t = vector3(f, first)?;
    let q: Vec<f64> = (first + 3..first + 7)
        .map(|i| f.number(i, "a quaternion component"))
        .collect::<Result<_, _>>()?;
    let raw = nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]);
    // A quaternion unit to 1e-10 keeps its bits (so that a written log reads back the same:
    // composed rotations drift from unit norm by rounding); any other is normalised.
    let rotation = if (raw.norm() - 1.0).abs() <= 1e-10 {
        nalgebra::UnitQuaternion::new_unchecked(raw)
    } else {
        so3::quaternion_from_xyzw(q[0], q[1], q[2], q[3])
            .ok_or_else(|| f.error("expected a non-zero quaternion".into()))?
    };
    Ok(SE3::new(rotation, t))
}

/// Parses the text of an inertial log; `path` names the file in errors.
pub fn parse_inertial_log(text: &str, path: &Path) -> Result<InertialLog, LoadError> {
    let mut reader = Reader::default();
    read_records(text, path, |f| reader.record(f))?;
    reader.finish(path)
}

/// The text of `log` in the format [`parse_inertial_log`] reads (numbers in Rust's shortest
/// round-trip form). Records in time order; at equal times `imu`, then `gps`, then `truth`.
pub fn inertial_log_text(log: &InertialLog) -> String {
    let mut s = String::new();
    let mut line = |text: String| {
        s.push_str(&text);
        s.push('\n');
    };
    line(LOG_HEADER.to_string());
    let [a, g, ba, bg] = log.noise;
    line(format!("noise imu {a} {g} {ba} {bg}"));
    if let Some(g) = log.gravity {
        line(format!("gravity {g}"));
    }
    if let Some(l) = log.antenna {
        line(format!("gps-antenna {} {} {}", l.x, l.y, l.z));
    }
    if let Some([lat, lon, alt]) = log.origin {
        line(format!("gps-origin {lat} {lon} {alt}"));
    }
    let (t, start) = &log.start;
    let v = start.velocity;
    line(format!(
        "start {t} {} {} {} {}",
        pose_text(&start.pose),
        v.x,
        v.y,
        v.z
    ));
    let mut records: Vec<(f64, u8, String)> = Vec::new();
    records.extend(log.imu.iter().map(|s| {
        let mut r = format!("imu {}", s.t);
        for x in Vector6::new(
            s.accel.x, s.accel.y, s.accel.z, s.gyro.x, s.gyro.y, s.gyro.z,
        )
        .iter()
        {
            write!(r, " {x}").expect("writing to a String");
        }
        (s.t, 0, r)
    }));
    records.extend(log.gps.iter().map(|f| {
        (
            f.t,
            1,
            format!(
                "gps {} {} {} {} {}",
                f.t, f.latitude, f.longitude, f.altitude, f.sigma
            ),
        )
    }));
    records.extend(
        log.truth
            .iter()
            .map(|p| (p.t, 2, format!("truth {} {}", p.t, pose_text(&p.pose)))),
    );
    records.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for (_, _, r) in records {
        line(r);
    }
    s
}

/// `X Y Z QX QY QZ QW`.
fn pose_text(p: &SE3) -> String {
    let (t, q) = (&p.translation, p.rotation.quaternion());
    format!("{} {} {} {} {} {} {}", t.x, t.y, t.z, q.i, q.j, q.k, q.w)
}

/// Writes `log` atomically.
pub fn write_inertial_log(path: &Path, log: &InertialLog) -> std::io::Result<()> {
    let text = inertial_log_text(log);
    write_atomically(path, |w| w.write_all(text.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str =
        "tether-log 1\nnoise imu 0.002 0.0002 0.0003 0.00002\nstart 0 0 0 0 0 0 0 1 8 0 0\n";

    fn error_of(extra: &str) -> String {
        parse_inertial_log(&format!("{GOOD}{extra}"), Path::new("run.log"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_records_name_their_line() {
        let cases = [
            (
                "imu 0.01 0 0 9.8 0 0 0\nimu 0.01 0 0 9.8 0 0 0\n",
                "run.log:5:1: IMU times must increase: 0.01 after 0.01",
            ),
            (
                "imu 0.01 NaN 0 9.8 0 0 0\n",
                "run.log:4:1: expected a finite number for AX, found `NaN`",
            ),
            (
                "gps 1 49 8 100 0\n",
                "run.log:4:1: expected a positive standard deviation SIGMA, found 0",
            ),
            (
                "gps 1 49 8 100 -1\n",
                "run.log:4:1: expected a positive standard deviation SIGMA, found -1",
            ),
            (
                "gps 1 95 8 100 1\n",
                "run.log:4:1: expected a latitude in [−90, 90]",
            ),
            (
                "velocity 0 1 0\n",
                "run.log:4:1: expected an inertial record",
            ),
            (
                "noise imu 1 1 1 1\n",
                "run.log:4:1: a second `noise` record",
            ),
            (
                "imu 0.01 0 0 9.8 0 0\n",
                "run.log:4:1: `imu` expects 7 values (T AX AY AZ GX GY GZ), found 6",
            ),
        ];
        for (extra, expected) in cases {
            let e = error_of(extra);
            assert!(e.starts_with(expected), "{extra:?}: {e}");
        }
        let e = parse_inertial_log(
            "tether-log 1\nstart 0 0 0 0 0 0 0 1 8 0 0\n",
            Path::new("run.log"),
        )
        .unwrap_err();
        assert!(e.to_string().contains("needs a `noise imu` record"), "{e}");
    }

    #[test]
    fn a_planar_log_refuses_inertial_records() {
        let e = super::super::parse_log(
            "tether-log 1\nvelocity 0 1 0\nimu 0.01 0 0 9.8 0 0 0\n",
            Path::new("p.log"),
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("p.log:3:1: `imu` is a record of an inertial log"),
            "{e}"
        );
    }

    #[test]
    fn irregular_sampling_is_counted() {
        let mut text = GOOD.to_string();
        for (k, t) in [0.0, 0.01, 0.02, 0.03, 0.05, 0.06, 0.065]
            .iter()
            .enumerate()
        {
            text.push_str(&format!("imu {t} 0 0 9.8 0 0 {k}\n"));
        }
        let log = parse_inertial_log(&text, Path::new("run.log")).unwrap();
        let rate = log.sample_rate().unwrap();
        assert!((rate.median_interval - 0.01).abs() < 1e-12);
        assert_eq!(rate.irregular, 2);
        assert!((rate.longest - 0.02).abs() < 1e-12);
    }
}
