//! EKF-SLAM, SEIF, UKF-SLAM and FastSLAM set up from a known start and run over steps or a simulated run.

use nalgebra::Matrix3;

use super::association::Correspondence;
use super::ekf_slam::EkfSlam;
use super::fastslam::{FastSlam, FastSlamError, FastSlamOptions};
use super::online::{FilterStep, FilterTrace, run_steps, simulated_steps};
use super::seif::{Seif, SeifOptions};
use super::ukf_slam::UkfSlam;
use super::unscented::{UnscentedError, UnscentedParams};
use crate::geometry::SE2;
use crate::models::RangeBearingNoise;
use crate::sim::SimRun;

/// Runs EKF-SLAM from `initial` (known exactly) over `steps`.
pub fn run_ekf_steps(
    initial: &SE2,
    noise: RangeBearingNoise,
    correspondence: Correspondence,
    steps: &[FilterStep],
) -> FilterTrace {
    let mut ekf = EkfSlam::new(initial, Matrix3::zeros(), noise, correspondence);
    run_steps(&mut ekf, correspondence == Correspondence::Known, steps)
}

/// The prior of SEIF's first pose: the information form cannot hold the EKF's exact zero
/// covariance, so the known start gets a standard deviation of 1 µm / 1 µrad.
pub const SEIF_INITIAL_VARIANCE: f64 = 1e-12;

/// Runs SEIF from `initial` over `steps`.
pub fn run_seif_steps(
    initial: &SE2,
    noise: RangeBearingNoise,
    options: SeifOptions,
    steps: &[FilterStep],
) -> FilterTrace {
    let prior = Matrix3::identity() * SEIF_INITIAL_VARIANCE;
    let mut seif = Seif::new(initial, &prior, noise, options).expect("the prior is invertible");
    run_steps(
        &mut seif,
        options.correspondence == Correspondence::Known,
        steps,
    )
}

/// Runs SEIF over a simulated run.
pub fn run_seif(run: &SimRun, options: SeifOptions) -> FilterTrace {
    run_seif_steps(
        &run.true_poses[0],
        run.config.measurement_noise,
        options,
        &simulated_steps(run),
    )
}

/// Runs EKF-SLAM over a simulated run.
pub fn run_ekf(run: &SimRun, correspondence: Correspondence) -> FilterTrace {
    run_ekf_steps(
        &run.true_poses[0],
        run.config.measurement_noise,
        correspondence,
        &simulated_steps(run),
    )
}

/// Runs UKF-SLAM (known correspondences) from `initial` (known exactly) over `steps`.
pub fn run_ukf_steps(
    initial: &SE2,
    noise: RangeBearingNoise,
    params: UnscentedParams,
    steps: &[FilterStep],
) -> Result<FilterTrace, UnscentedError> {
    let mut ukf = UkfSlam::new(initial, Matrix3::zeros(), noise, params)?;
    let mut trace = run_steps(&mut ukf, true, steps);
    if ukf.linearised_steps() > 0 {
        trace.warnings.push(format!(
            "{} of {} steps had no sigma points (the covariance lost positive definiteness numerically) and were linearised as in EKF-SLAM",
            ukf.linearised_steps(),
            steps.len()
        ));
    }
    Ok(trace)
}

/// Runs FastSLAM from `initial` (every particle there) over `steps`; the trace carries the
/// effective sample sizes, particle clouds and any degenerate step.
pub fn run_fastslam_steps(
    initial: &SE2,
    noise: RangeBearingNoise,
    options: FastSlamOptions,
    steps: &[FilterStep],
) -> Result<FilterTrace, FastSlamError> {
    let mut fastslam = FastSlam::new(initial, noise, options)?;
    let mut trace = run_steps(
        &mut fastslam,
        options.correspondence == Correspondence::Known,
        steps,
    );
    trace.effective_sample_sizes = fastslam.effective_sample_sizes().to_vec();
    trace.warnings = fastslam
        .degeneracies()
        .iter()
        .map(|d| {
            if d.reset {
                format!(
                    "step {}: no particle explains the sightings (largest log-likelihood {:.3e}); weights reset to uniform",
                    d.step, d.max_log_likelihood
                )
            } else {
                format!(
                    "step {}: every particle's weight would underflow (largest log-likelihood {:.3e}); kept by the log-weights",
                    d.step, d.max_log_likelihood
                )
            }
        })
        .collect();
    Ok(trace)
}

/// Runs FastSLAM over a simulated run.
pub fn run_fastslam(run: &SimRun, options: FastSlamOptions) -> Result<FilterTrace, FastSlamError> {
    run_fastslam_steps(
        &run.true_poses[0],
        run.config.measurement_noise,
        options,
        &simulated_steps(run),
    )
}
