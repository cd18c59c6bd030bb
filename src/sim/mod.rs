//! Seeded simulators: same seed, bit-identical output; and the simulated runs on disk (JSON,
//! with their export as a graph or a log), which `sim` owns so that `io` does not depend on it.

mod graph;
mod inertial_run;
mod laser_run;
mod outliers;
mod point_tracks;
mod pose_graph;
mod rooms;
mod run_file;
mod slam_run;

pub use graph::{RunGraph, factor_graph_from_run};
pub use inertial_run::{InertialRun, InertialRunConfig, TrueState, simulate_inertial_run};
pub use laser_run::{LaserRun, LaserRunConfig, World, simulate_laser_run};
pub use outliers::add_false_loop_closures;
pub use point_tracks::generate_point_tracks;
pub use pose_graph::{PoseGraphWorld, generate_pose_graph};
pub use rooms::{ScanBeam, office_world, random_rooms_world, rooms_world, simulate_scan};
pub use run_file::{InvalidRun, load_run, run_to_dataset, run_to_log, save_run, validate_run};
pub use slam_run::{
    Kidnap, LandmarkLayout, Sighting, SimConfig, SimRun, Step, TrajectoryShape, simulate,
};
