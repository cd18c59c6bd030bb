//! Inertial navigation in the graph: IMU samples preintegrated between keyframes
//! ([`PreintegratedImu`], exact for zero-order-hold samples, with first-order bias correction
//! and the propagated covariance) and the factors that tie two navigation states
//! ([`NavState`]: a `Pose3` and a velocity) and the IMU bias ([`ImuBias`]) together:
//! [`ImuFactor`] and [`CombinedImuFactor`], after Forster, Carlone, Dellaert and Scaramuzza,
//! "On-Manifold Preintegration for Real-Time Visual-Inertial Odometry" (T-RO 2017) and
//! GTSAM's classes of the same names.
//!
//! In a graph a state is two variables, the pose (`Pose3`) and the velocity (a 3-vector,
//! [`velocity_variable`]), and the bias a 6-vector `[bₐ, b_g]` ([`ImuBias::variable`]).

mod imu_factor;
mod nav_state;
mod params;
mod preintegration;
mod step;

pub use imu_factor::{CombinedImuFactor, ImuFactor};
pub use nav_state::NavState;
pub use params::{ImuBias, ImuError, ImuParams, ImuSample, velocity_variable};
pub use preintegration::{BiasJacobians, Deltas, PreintegratedImu};

#[cfg(test)]
mod tests;
