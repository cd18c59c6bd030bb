//! Built-in factors: relative-pose (between) and prior factors on SE(2)/SE(3), under a
//! selectable residual convention, SE-Sync's chordal relative-pose factors, sightings and motion
//! models, priors on vectors, GPS fixes and (in [`inertial`]) preintegrated IMU factors.

mod between;
mod chordal;
mod convention;
mod gps;
pub mod inertial;
mod models;
mod point;
mod vector;

pub use crate::graph::RobustKernel;
pub use between::{Between, BetweenSE2, BetweenSE3, PoseGroup, Prior, PriorSE2, PriorSE3};
pub use chordal::{ChordalSE2, ChordalSE3, sesync_weights_se2, sesync_weights_se3};
pub use convention::{ResidualConvention, se2_error, se2_residual, se3_error, se3_residual};
pub use gps::{GpsFactor, GpsFix, LocalTangentPlane, ecef_to_geodetic, geodetic_to_ecef};
pub use models::{BearingFactor, OdometryFactor, RangeBearingFactor, VelocityFactor};
pub use point::{PointInPoseSE2, PointInPoseSE3, PositionPriorSE2};
pub use vector::{VectorBetween, VectorPrior};
