//! Robot models, the one place their formulas live: motion models (velocity, odometry,
//! differential drive), the range-bearing measurement model and the range finder's beam model, with analytic Jacobians and
//! noise, and the innovation and Gaussian log-likelihood of a sighting. The graph factors, the
//! SLAM filters and the localisers all call these functions.
//!
//! States are planar poses `x = (x, y, θ)` in world coordinates; Jacobians here are with
//! respect to those coordinates (factors convert to their tangent perturbations).

mod beam;
mod measurement;
mod motion;
mod occupancy;

pub use beam::{BeamModel, BeamModelError, Laser};
pub use measurement::{
    MIN_LINEARISED_RANGE_SIGMAS, RangeBearing, RangeBearingNoise, innovation,
    inverse_range_bearing, log_gaussian2, range_bearing,
};
pub use motion::{
    DifferentialDrive, OdometryMotion, OdometryNoise, VelocityControl, VelocityNoise,
    VelocityNoiseDensity, differential_drive, odometry_motion, state_noise, velocity_motion,
};
pub use occupancy::{LikelihoodField, OccupancyGrid, OccupancyGridError};
