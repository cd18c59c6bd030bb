//! Running an estimator over a simulated run, step by step, with the outputs the evaluation
//! needs (pose estimates and covariances after every step, the map, timings).

use std::time::Instant;

use nalgebra::{Matrix3, Vector2};
use serde::{Deserialize, Serialize};

use super::ekf_slam::{
    Association, AssociationStats, Correspondence, EkfSlam, Observation, landmark_labels,
    score_associations,
};
use crate::geometry::SE2;
use crate::models::velocity_motion;
use crate::sim::SimRun;

/// What an online estimator produced over a run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FilterTrace {
    /// Pose estimate after each step, `x₀` first.
    pub poses: Vec<SE2>,
    pub pose_covariances: Vec<Matrix3<f64>>,
    /// Mapped landmarks at the end: (ground-truth label, position, covariance).
    pub landmarks: Vec<(Option<usize>, Vector2<f64>, nalgebra::Matrix2<f64>)>,
    pub stats: AssociationStats,
    /// Seconds per step (motion + correction).
    pub step_times: Vec<f64>,
}

/// Runs EKF-SLAM over `run`. With known correspondences the true landmark ids are given to
/// the filter (clutter carries none and is skipped); otherwise only the measurements are.
pub fn run_ekf(run: &SimRun, correspondence: Correspondence) -> FilterTrace {
    let config = &run.config;
    let mut ekf = EkfSlam::new(
        &run.true_poses[0],
        Matrix3::zeros(),
        config.measurement_noise,
        correspondence,
    );
    let mut poses = vec![ekf.pose()];
    let mut covs = vec![ekf.pose_covariance()];
    let mut step_times = Vec::with_capacity(run.steps.len());
    let known = correspondence == Correspondence::Known;
    let mut scored: Vec<(Option<usize>, Association)> = Vec::new();
    for step in &run.steps {
        let t0 = Instant::now();
        let x = ekf.pose().to_vector();
        let (next, g, _) = velocity_motion(&x, &step.control);
        ekf.predict(&next, &g, &config.motion_covariance(&x, &step.control));
        let observations: Vec<Observation> = step
            .sightings
            .iter()
            .map(|s| Observation {
                z: s.z,
                landmark: if known { s.landmark } else { None },
            })
            .collect();
        let decisions = ekf.correct(&observations);
        scored.extend(step.sightings.iter().map(|s| s.landmark).zip(decisions));
        step_times.push(t0.elapsed().as_secs_f64());
        poses.push(ekf.pose());
        covs.push(ekf.pose_covariance());
    }
    let labels = landmark_labels(&scored);
    let landmarks = (0..ekf.landmarks().len())
        .map(|k| {
            let (m, c) = ekf.landmark(k);
            (labels.get(&ekf.landmarks()[k].id).copied().flatten(), m, c)
        })
        .collect();
    let (created, removed) = ekf.landmark_counts();
    FilterTrace {
        poses,
        pose_covariances: covs,
        landmarks,
        stats: score_associations(&scored, created, removed),
        step_times,
    }
}
