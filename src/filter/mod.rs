//! Online ("proactive") SLAM estimators over the same `models/` as the graph factors.
//!
//! Layers, without cycles: `association` (the shared vocabulary and the maximum-likelihood
//! matching) ← `online` (the `OnlineSlam` interface, steps, traces, the runner loop) ←
//! `ekf_slam`, `seif`, `ukf_slam`, `fastslam` (on `landmark_tree`) ← `runner` (the estimators set up from a known start).

mod association;
mod ekf_slam;
mod fastslam;
mod landmark_tree;
mod online;
mod runner;
mod sampling;
mod seif;
mod ukf_slam;
mod unscented;

pub use association::{
    Association, AssociationOptions, AssociationStats, Correspondence, Observation,
    landmark_labels, score_associations,
};
pub use ekf_slam::{EkfSlam, MapLandmark};
pub use fastslam::{Degeneracy, FastSlam, FastSlamError, FastSlamOptions, FastSlamVersion};
pub use landmark_tree::LandmarkTree;
pub use online::{
    FilterStep, FilterTrace, Motion, OnlineSlam, advance, observations, run_steps, simulated_steps,
};
pub use runner::{
    SEIF_INITIAL_VARIANCE, run_ekf, run_ekf_steps, run_fastslam, run_fastslam_steps, run_seif,
    run_seif_steps, run_ukf_steps,
};
pub use sampling::{
    effective_sample_size, low_variance_indices, mixture, normalised_weights, sample_gaussian,
};
pub use seif::{MeanRecovery, Seif, SeifOptions};
pub use ukf_slam::UkfSlam;
pub use unscented::{
    SigmaPoints, Transformed, UnscentedError, UnscentedParams, sigma_points, unscented_transform,
};
