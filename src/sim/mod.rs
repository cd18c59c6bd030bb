//! Seeded simulators: same seed, bit-identical output.

mod pose_graph;

pub use pose_graph::{PoseGraphWorld, generate_pose_graph};
