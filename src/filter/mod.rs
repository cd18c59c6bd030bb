//! Online ("proactive") SLAM estimators over the same `models/` as the graph factors.

mod ekf_slam;
mod runner;

pub use ekf_slam::{
    Association, AssociationOptions, AssociationStats, Correspondence, EkfSlam, MapLandmark,
    Observation, landmark_labels, score_associations,
};
pub use runner::{FilterStep, FilterTrace, Motion, run_ekf, run_ekf_steps, simulated_steps};
