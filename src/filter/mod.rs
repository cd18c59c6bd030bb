//! Online ("proactive") SLAM estimators over the same `models/` as the graph factors.

mod association;
mod ekf_slam;
mod runner;
mod seif;
mod unscented;

pub use ekf_slam::{
    Association, AssociationOptions, AssociationStats, Correspondence, EkfSlam, MapLandmark,
    Observation, landmark_labels, score_associations,
};
pub use runner::{
    FilterStep, FilterTrace, Motion, OnlineSlam, SEIF_INITIAL_VARIANCE, advance, observations,
    predict, run_ekf, run_ekf_steps, run_seif, run_seif_steps, run_steps, simulated_steps,
};
pub use seif::{MeanRecovery, Seif, SeifOptions};
pub use unscented::{
    SigmaPoints, Transformed, UnscentedError, UnscentedParams, sigma_points, unscented_transform,
};
