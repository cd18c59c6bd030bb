//! ROS 2 recordings in MCAP (what `ros2 bag record -s mcap` writes, no ROS install needed) into
//! tether logs (feature `mcap`): `nav_msgs/msg/Odometry` into a planar log's `odometry`
//! records, or `sensor_msgs/msg/Imu` and `sensor_msgs/msg/NavSatFix` into an inertial log.
//!
//! Times are the messages' header stamps. A message whose stamp does not come after its
//! topic's previous one is skipped and counted (bags interleave publishers). Planar odometry
//! keeps `x`, `y` and the yaw of the quaternion; how far the poses leave the plane is
//! reported. A fix without a position fix (`status < 0`) or without a covariance
//! (`position_covariance_type` 0) is skipped and counted; the fix's σ is the root of its
//! covariance's largest diagonal entry. The inertial log's start is the first odometry pose
//! when the odometry topic has one (at rest), else the identity at rest at the first sample.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::error::LoadError;
use super::inertial_log::{GeodeticFix, InertialLog};
use super::log::{ControlRecords, Log, TimedPose};
use super::ros_cdr::{
    CdrError, NavSatFixMessage, OdometryMessage, decode_imu, decode_nav_sat_fix, decode_odometry,
};
use crate::factors::inertial::{ImuSample, NavState};
use crate::geometry::{SE2, SE3};

/// Which topics to read.
#[derive(Clone, Debug, PartialEq)]
pub struct McapTopics {
    /// `nav_msgs/msg/Odometry` (e.g. `/odom`).
    pub odometry: Option<String>,
    /// `sensor_msgs/msg/Imu`.
    pub imu: Option<String>,
    /// `sensor_msgs/msg/NavSatFix`.
    pub gps: Option<String>,
}

/// What the import found and did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct McapReport {
    /// Messages per topic in the file (all topics).
    pub messages: BTreeMap<String, usize>,
    /// Messages skipped because their stamp did not come after the topic's previous one.
    pub out_of_order: usize,
    /// Fixes skipped: no fix, or no covariance.
    pub fixes_skipped: usize,
    /// The largest `|z|` (m) and tilt (rad) of an odometry pose (what the planar log drops).
    pub largest_height: f64,
    /// See [`McapReport::largest_height`].
    pub largest_tilt: f64,
}

/// The two kinds of log an MCAP file becomes.
#[derive(Clone, Debug, PartialEq)]
#[allow(clippy::large_enum_variant)]
pub enum ImportedLog {
    /// Odometry only: a planar robot's log.
    Planar(Log),
    /// IMU (and GPS): an inertial log.
    Inertial(InertialLog),
}

/// Reads `path`'s messages on `topics` (module docs): an inertial log when an IMU topic is
/// given, else a planar log of the odometry.
pub fn import_mcap(
    path: &Path,
    topics: &McapTopics,
    imu_params: [f64; 4],
) -> Result<(ImportedLog, McapReport), LoadError> {
    let bytes = std::fs::read(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    let invalid = |message: String| LoadError::Invalid {
        path: path.to_owned(),
        message,
    };
    let stream = mcap::MessageStream::new(&bytes)
        .map_err(|e| invalid(format!("not a readable MCAP file: {e}")))?;
    let mut c = Collected::default();
    for (index, message) in stream.enumerate() {
        let message = message.map_err(|e| invalid(format!("message {index}: {e}")))?;
        let topic = message.channel.topic.as_str();
        *c.report.messages.entry(topic.to_owned()).or_default() += 1;
        c.message(topics, topic, &message.data)
            .map_err(|e| invalid(format!("message {index} on {topic}: {e}")))?;
    }
    let count = |t: &Option<String>| {
        t.as_ref()
            .map_or(0, |t| c.report.messages.get(t).copied().unwrap_or(0))
    };
    for (what, t) in [
        ("odometry", &topics.odometry),
        ("IMU", &topics.imu),
        ("GPS", &topics.gps),
    ] {
        if let Some(name) = t.as_ref().filter(|_| count(t) == 0) {
            return Err(invalid(format!(
                "no messages on the {what} topic `{name}` (topics: {})",
                c.report
                    .messages
                    .keys()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
    }
    Ok(c.into_log(topics, imu_params))
}

/// The messages read so far.
#[derive(Default)]
struct Collected {
    report: McapReport,
    odometry: Vec<TimedPose>,
    first_pose: Option<(f64, SE3)>,
    imu: Vec<ImuSample>,
    gps: Vec<GeodeticFix>,
}

impl Collected {
    /// One message of `topic`, if it is one of `topics`.
    fn message(&mut self, topics: &McapTopics, topic: &str, data: &[u8]) -> Result<(), CdrError> {
        let is = |wanted: &Option<String>| wanted.as_deref() == Some(topic);
        if is(&topics.odometry) {
            self.odometry(decode_odometry(data)?);
        } else if is(&topics.imu) {
            let m = decode_imu(data)?;
            if self.imu.last().is_some_and(|s| m.t <= s.t) {
                self.report.out_of_order += 1;
            } else {
                self.imu.push(ImuSample {
                    t: m.t,
                    accel: Vector3::from(m.accel),
                    gyro: Vector3::from(m.gyro),
                });
            }
        } else if is(&topics.gps) {
            self.fix(decode_nav_sat_fix(data)?);
        }
        Ok(())
    }

    fn odometry(&mut self, o: OdometryMessage) {
        if self.odometry.last().is_some_and(|p| o.t <= p.t) {
            self.report.out_of_order += 1;
            return;
        }
        let [x, y, z, w] = o.orientation;
        let q = UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z));
        let (roll, pitch, yaw) = q.euler_angles();
        let r = &mut self.report;
        r.largest_height = r.largest_height.max(o.position[2].abs());
        r.largest_tilt = r.largest_tilt.max(roll.abs().max(pitch.abs()));
        self.first_pose
            .get_or_insert((o.t, SE3::new(q, Vector3::from(o.position))));
        self.odometry.push(TimedPose {
            t: o.t,
            pose: SE2::new(o.position[0], o.position[1], yaw),
        });
    }

    fn fix(&mut self, f: NavSatFixMessage) {
        if self.gps.last().is_some_and(|g| f.t <= g.t) {
            self.report.out_of_order += 1;
            return;
        }
        let variance = [0, 4, 8]
            .map(|k| f.position_covariance[k])
            .into_iter()
            .fold(0.0, f64::max);
        if f.status < 0 || f.covariance_type == 0 || variance.is_nan() || variance <= 0.0 {
            self.report.fixes_skipped += 1;
            return;
        }
        self.gps.push(GeodeticFix {
            t: f.t,
            latitude: f.latitude,
            longitude: f.longitude,
            altitude: f.altitude,
            sigma: variance.sqrt(),
        });
    }

    fn into_log(self, topics: &McapTopics, imu_params: [f64; 4]) -> (ImportedLog, McapReport) {
        if topics.imu.is_none() {
            let log = Log {
                controls: ControlRecords::Odometry(self.odometry),
                ..Log::default()
            };
            return (ImportedLog::Planar(log), self.report);
        }
        let start = match self.first_pose {
            Some((t, pose)) => (t, NavState::new(pose, Vector3::zeros())),
            None => (self.imu[0].t, NavState::default()),
        };
        let log = InertialLog {
            noise: imu_params,
            gravity: None,
            antenna: None,
            origin: None,
            start,
            imu: self.imu,
            gps: self.gps,
            truth: Vec::new(),
        };
        (ImportedLog::Inertial(log), self.report)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::io::Cursor;

    use super::super::ros_cdr::encode;
    use super::*;

    /// An MCAP file of `messages` (topic, schema, CDR bytes, log time).
    fn mcap_file(messages: &[(&str, &str, Vec<u8>)]) -> Vec<u8> {
        let mut buffer = Vec::new();
        let mut w = mcap::Writer::new(Cursor::new(&mut buffer)).unwrap();
        let mut channels = BTreeMap::new();
        for (k, (topic, schema, data)) in messages.iter().enumerate() {
            let channel = *channels.entry(*topic).or_insert_with(|| {
                let schema = w.add_schema(schema, "ros2msg", b"").unwrap();
                w.add_channel(schema, topic, "cdr", &BTreeMap::new())
                    .unwrap()
            });
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: k as u32,
                log_time: k as u64,
                publish_time: k as u64,
            };
            w.write_to_known_channel(&header, data).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        buffer
    }

    fn write(name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let path =
            std::env::temp_dir().join(format!("tether-mcap-{name}-{}.mcap", std::process::id()));
        std::fs::write(&path, bytes).unwrap();
        path
    }

    #[test]
    fn odometry_becomes_a_planar_log_with_the_bags_poses() {
        let yaw = |a: f64| [0.0, 0.0, (a / 2.0).sin(), (a / 2.0).cos()];
        let messages = vec![
            (
                "/odom",
                "nav_msgs/msg/Odometry",
                encode::odometry(10, 0, [0.0, 0.0, 0.0], yaw(0.0)),
            ),
            ("/tf", "tf2_msgs/msg/TFMessage", vec![0, 1, 0, 0]),
            (
                "/odom",
                "nav_msgs/msg/Odometry",
                encode::odometry(10, 500_000_000, [0.4, 0.1, 0.0], yaw(0.3)),
            ),
            // A late message: skipped.
            (
                "/odom",
                "nav_msgs/msg/Odometry",
                encode::odometry(10, 200_000_000, [9.0, 9.0, 0.0], yaw(2.0)),
            ),
            (
                "/odom",
                "nav_msgs/msg/Odometry",
                encode::odometry(11, 0, [0.8, 0.3, 0.0], yaw(-3.0)),
            ),
        ];
        let path = write("odom", &mcap_file(&messages));
        let topics = McapTopics {
            odometry: Some("/odom".into()),
            imu: None,
            gps: None,
        };
        let (log, report) = import_mcap(&path, &topics, [0.0; 4]).unwrap();
        let ImportedLog::Planar(log) = log else {
            panic!("a planar log")
        };
        let ControlRecords::Odometry(poses) = &log.controls else {
            panic!("odometry")
        };
        let got: Vec<(f64, f64, f64, f64)> = poses
            .iter()
            .map(|p| (p.t, p.pose.t.x, p.pose.t.y, p.pose.theta))
            .collect();
        let expected = [
            (10.0, 0.0, 0.0, 0.0),
            (10.5, 0.4, 0.1, 0.3),
            (11.0, 0.8, 0.3, -3.0),
        ];
        for (g, e) in got.iter().zip(&expected) {
            assert!(
                (g.0 - e.0).abs() < 1e-12
                    && (g.1 - e.1).abs() < 1e-12
                    && (g.2 - e.2).abs() < 1e-12
                    && (g.3 - e.3).abs() < 1e-12,
                "{g:?} vs {e:?}"
            );
        }
        assert_eq!(
            (
                report.out_of_order,
                report.messages["/odom"],
                report.messages["/tf"]
            ),
            (1, 4, 1)
        );
        // Written and read back as a tether log.
        let text = super::super::log_text(&log);
        assert_eq!(super::super::parse_log(&text, &path).unwrap(), log);
        let missing = McapTopics {
            odometry: Some("/wheel".into()),
            imu: None,
            gps: None,
        };
        let e = import_mcap(&path, &missing, [0.0; 4])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no messages on the odometry topic `/wheel` (topics: /odom, /tf)"),
            "{e}"
        );
        // A truncated file is an error, not a partial log.
        let bytes = std::fs::read(&path).unwrap();
        let cut = write("cut", &bytes[..bytes.len() / 2]);
        assert!(import_mcap(&cut, &topics, [0.0; 4]).is_err());
        std::fs::remove_file(path).ok();
        std::fs::remove_file(cut).ok();
    }

    #[test]
    fn imu_and_fixes_become_an_inertial_log() {
        let mut messages = Vec::new();
        for k in 0..10u32 {
            messages.push((
                "/imu",
                "sensor_msgs/msg/Imu",
                encode::imu(5, k * 10_000_000, [0.0, 0.0, 0.1], [0.2, 0.0, 9.81]),
            ));
        }
        messages.push((
            "/fix",
            "sensor_msgs/msg/NavSatFix",
            encode::fix(5, 49.0, 8.4, 110.0, 0.25),
        ));
        messages.push((
            "/fix",
            "sensor_msgs/msg/NavSatFix",
            encode::fix(6, 49.0, 8.4, 110.0, 0.0),
        ));
        let path = write("imu", &mcap_file(&messages));
        let topics = McapTopics {
            odometry: None,
            imu: Some("/imu".into()),
            gps: Some("/fix".into()),
        };
        let (log, report) = import_mcap(&path, &topics, [0.01, 1e-3, 1e-4, 1e-5]).unwrap();
        let ImportedLog::Inertial(log) = log else {
            panic!("an inertial log")
        };
        assert_eq!(
            (log.imu.len(), log.gps.len(), report.fixes_skipped),
            (10, 1, 1)
        );
        assert!(
            (log.imu[3].t - 5.03).abs() < 1e-12 && log.imu[3].accel == Vector3::new(0.2, 0.0, 9.81)
        );
        assert!((log.gps[0].sigma - 0.5).abs() < 1e-15);
        let text = super::super::inertial_log_text(&log);
        assert_eq!(
            super::super::inertial_log_text(
                &super::super::parse_inertial_log(&text, &path).unwrap()
            ),
            text
        );
        std::fs::remove_file(path).ok();
    }

    /// evo's test bag (a TurtleBot 3 under Nav2), when `TETHER_EVO_MCAP` names it
    /// (`test/data/nav2_turtlebot.mcap` of github.com/MichaelGrupp/evo).
    #[test]
    #[ignore = "needs evo's test/data/nav2_turtlebot.mcap at $TETHER_EVO_MCAP"]
    fn evos_turtlebot_bag() {
        let path =
            std::path::PathBuf::from(std::env::var("TETHER_EVO_MCAP").expect("TETHER_EVO_MCAP"));
        let topics = McapTopics {
            odometry: Some("/odom".into()),
            imu: None,
            gps: None,
        };
        let (log, report) = import_mcap(&path, &topics, [0.0; 4]).unwrap();
        let ImportedLog::Planar(log) = log else {
            panic!("a planar log")
        };
        eprintln!(
            "{report:?}, {} odometry poses",
            log.velocity_controls().len()
        );
        assert!(report.messages["/odom"] > 100 && report.largest_height < 1e-6);
    }
}
