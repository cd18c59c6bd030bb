//! Reading and writing pose graphs, tether's timestamped logs (and the
//! MRCLAM and SLAM-course logs they are imported from), TUM trajectories, landmark maps,
//! occupancy-grid maps (ROS `map_server` YAML + PGM) and SVG plots (through plotters).
//! Pose graphs: g2o (`VERTEX_SE2`, `EDGE_SE2`, `VERTEX_SE3:QUAT`,
//! `EDGE_SE3:QUAT`, `FIX`) and TORO/HOG-Man (`VERTEX2`, `EDGE2`, `VERTEX3`, `EDGE3`).
//!
//! [`load`] detects the format from the tags in the content (never from the file name),
//! validates everything, and returns the [`Dataset`] with a [`LoadReport`]. [`save`] writes
//! through a temporary file that is renamed into place, so an output is never half written.

mod atomic;
mod course_log;

mod error;
mod estimates;
mod factor_records;
mod g2o;
mod gtsam_kitti;
mod inertial_log;
mod isam;
mod lexer;
mod log;
mod log_steps;
mod log_writer;
#[cfg(feature = "mcap")]
mod mcap_import;
mod mrclam;
mod occupancy_map;
mod plot;
mod reader;
mod records;
#[cfg(feature = "mcap")]
mod ros_cdr;
mod toro;
mod writer;

pub use crate::dataset::{
    Dataset, Edge, Format, InformationPolicy, LoadOptions, LoadReport, Measurement, SensorOffset,
    Vertex, VertexValue,
};
pub use atomic::{write_atomically, write_json};
pub use course_log::{CourseStep, load_course_log, load_world, parse_course_log};
pub use error::LoadError;
pub use estimates::{
    MapFile, MapRecord, load_map, load_pose_times, load_trajectory, load_tum, parse_tum, tum_text,
    write_map, write_pose_times, write_tum,
};
pub use gtsam_kitti::{KITTI_ORIGIN, KittiImport, load_gtsam_kitti};
pub use inertial_log::{
    GeodeticFix, InertialLog, SampleRate, inertial_log_text, load_inertial_log, parse_inertial_log,
    write_inertial_log,
};
pub use log::{
    ControlRecords, LOG_HEADER, Log, TimedBearing, TimedControl, TimedPose, TimedScan,
    TimedSighting, arc_between, interpolate_pose, is_inertial_log, is_log, load_log, parse_log,
};
pub use log_steps::{DEFAULT_MEASUREMENT_NOISE, DEFAULT_MOTION_NOISE, LogStep, log_steps};
pub use log_writer::{log_text, write_log};
#[cfg(feature = "mcap")]
pub use mcap_import::{ImportedLog, McapReport, McapTopics, import_mcap};
pub use mrclam::{MrclamImport, load_mrclam};
pub use occupancy_map::{load_occupancy_map, write_occupancy_map};
pub use plot::{Chart, SvgPlot, write_chart, write_svg};
pub use reader::{load, parse};
#[cfg(feature = "mcap")]
pub use ros_cdr::{
    CdrError, ImuMessage, NavSatFixMessage, OdometryMessage, decode_imu, decode_nav_sat_fix,
    decode_odometry,
};
pub use writer::{SaveGraphError, graph_dataset, save, save_graph, write_dataset};
