//! The navigation state: a body's pose and its velocity in the navigation frame.

use nalgebra::Vector3;

use crate::geometry::SE3;

/// A pose (`R`, `p`: the body in the navigation frame) and the velocity `v` of the body in
/// the navigation frame. In a graph, a `Pose3` and a 3-vector variable.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NavState {
    /// `(R, p)`.
    pub pose: SE3,
    /// `v` (m/s, navigation frame).
    pub velocity: Vector3<f64>,
}

impl Default for NavState {
    fn default() -> Self {
        Self {
            pose: SE3::identity(),
            velocity: Vector3::zeros(),
        }
    }
}

impl NavState {
    /// The state of a pose and a velocity.
    pub fn new(pose: SE3, velocity: Vector3<f64>) -> Self {
        Self { pose, velocity }
    }
}
