//! Running an estimator over a sequence of steps (a simulated run or a recorded log), with the
//! outputs the evaluation needs: the pose estimate and covariance after every step, the final
//! map, association scores and timings.

use std::time::Instant;

use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::association::{
    Association, AssociationStats, Observation, landmark_labels, score_associations,
};
use crate::geometry::SE2;
use crate::models::{
    OdometryMotion, OdometryNoise, RangeBearing, VelocityControl, VelocityNoise,
    VelocityNoiseDensity, odometry_motion, state_noise, velocity_motion,
};
use crate::sim::SimRun;

/// One step's motion input and its model.
#[derive(Clone, Copy, Debug)]
pub enum Motion {
    /// Velocity command with `R = V M Vᵀ + floor² I`.
    Velocity {
        /// The command.
        control: VelocityControl,
        /// Table 5.3's α noise.
        noise: VelocityNoise,
        /// A standard deviation added to every state coordinate, so that `R` stays positive definite.
        floor: f64,
    },
    /// Velocity command with noise densities, `R = V (M₁/Δt) Vᵀ + σ² Δt I` (recorded logs).
    VelocityDensity {
        /// The command.
        control: VelocityControl,
        /// Noise densities (per second).
        noise: VelocityNoiseDensity,
    },
    /// Odometry reading with `R = V M Vᵀ + floor² I`.
    Odometry {
        /// The reading (rot1, trans, rot2).
        reading: OdometryMotion,
        /// Table 5.6's α noise.
        noise: OdometryNoise,
        /// A standard deviation added to every state coordinate, so that `R` stays positive definite.
        floor: f64,
    },
}

impl Motion {
    /// `(g(u, x), G, R)`.
    pub fn apply(&self, x: &Vector3<f64>) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
        match self {
            Motion::Velocity {
                control,
                noise,
                floor,
            } => {
                let (next, g, v) = velocity_motion(x, control);
                (next, g, state_noise(&v, &noise.covariance(control), *floor))
            }
            Motion::VelocityDensity { control, noise } => {
                let (next, g, v) = velocity_motion(x, control);
                (next, g, noise.state_noise(&v, control))
            }
            Motion::Odometry {
                reading,
                noise,
                floor,
            } => {
                let (next, g, v) = odometry_motion(x, reading);
                (next, g, state_noise(&v, &noise.covariance(reading), *floor))
            }
        }
    }
}

impl Motion {
    /// The control as a vector `u` with its noise covariance `M`, and the isotropic floor's
    /// variance in state space, so that `R = V M Vᵀ + floor I` — what the augmented unscented
    /// transform of UKF localisation samples. Velocity controls are `(v, ω)`, odometry readings
    /// `(δrot1, δtrans, δrot2)`.
    pub fn control_noise(&self) -> (DVector<f64>, DMatrix<f64>, f64) {
        match self {
            Motion::Velocity {
                control,
                noise,
                floor,
            } => (
                DVector::from_column_slice(&[control.v, control.omega]),
                DMatrix::from_column_slice(2, 2, noise.covariance(control).as_slice()),
                floor * floor,
            ),
            Motion::VelocityDensity { control, noise } => {
                let m = if control.dt > 0.0 {
                    VelocityNoise { alpha: noise.alpha }.covariance(control) / control.dt
                } else {
                    Matrix2::zeros()
                };
                (
                    DVector::from_column_slice(&[control.v, control.omega]),
                    DMatrix::from_column_slice(2, 2, m.as_slice()),
                    noise.floor * noise.floor * control.dt.max(0.0),
                )
            }
            Motion::Odometry {
                reading,
                noise,
                floor,
            } => (
                DVector::from_column_slice(reading.as_vector().as_slice()),
                DMatrix::from_column_slice(3, 3, noise.covariance(reading).as_slice()),
                floor * floor,
            ),
        }
    }

    /// `g(u + δu, x)`: the motion's mean with the control perturbed by `du` (same order as
    /// [`Motion::control_noise`]).
    pub fn apply_perturbed(&self, x: &Vector3<f64>, du: &[f64]) -> Vector3<f64> {
        match self {
            Motion::Velocity { control, .. } | Motion::VelocityDensity { control, .. } => {
                let u = VelocityControl {
                    v: control.v + du[0],
                    omega: control.omega + du[1],
                    dt: control.dt,
                };
                velocity_motion(x, &u).0
            }
            Motion::Odometry { reading, .. } => {
                let u = OdometryMotion {
                    rot1: reading.rot1 + du[0],
                    trans: reading.trans + du[1],
                    rot2: reading.rot2 + du[2],
                };
                odometry_motion(x, &u).0
            }
        }
    }
}

/// One step for the filter: the motion, then the sightings `(true landmark if known, z)`.
pub struct FilterStep {
    /// The step's motion.
    pub motion: Motion,
    /// The sightings: (true landmark when known, reading).
    pub sightings: Vec<(Option<usize>, RangeBearing)>,
    /// Whether the sensor reported at the end of the step. A scan without sightings still
    /// tells the filter that nothing was seen (the existence counters of landmarks in view
    /// drop, and provisional landmarks age); a step that only carries a control record of a
    /// log is no scan, so the association's counters count scans, not control records.
    pub scan: bool,
}

/// What an online estimator produced.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FilterTrace {
    /// Pose estimate after each step, `x₀` first.
    pub poses: Vec<SE2>,
    /// The robot's covariance after each step, `Σ₀` first.
    pub pose_covariances: Vec<Matrix3<f64>>,
    /// Mapped landmarks at the end: (ground-truth label, position, covariance).
    pub landmarks: Vec<(Option<usize>, Vector2<f64>, Matrix2<f64>)>,
    /// How the sightings were associated, against the truth's labels.
    pub stats: AssociationStats,
    /// Normalised innovation squared of every correction.
    pub nis: Vec<f64>,
    /// Seconds per step (motion + correction).
    pub step_times: Vec<f64>,
    /// The largest size of the estimator's state over the run, in bytes.
    pub peak_state_bytes: usize,
    /// Particle filters: the effective sample size `1/Σ wᵢ²` after every correction, before
    /// any resampling (empty for the Gaussian filters).
    #[serde(default)]
    pub effective_sample_sizes: Vec<f64>,
    /// Particle filters: the step and the particles' poses at a few instants of the run.
    #[serde(default)]
    pub particle_clouds: Vec<(usize, Vec<SE2>)>,
    /// What the estimator reports about the run beside the estimate (degenerate weights,
    /// linearised fallbacks), one sentence each.
    #[serde(default)]
    pub warnings: Vec<String>,
}

/// An online SLAM estimator as the runner drives it: a motion update from the model's output,
/// then the corrections of one step.
pub trait OnlineSlam {
    /// The robot's pose estimate.
    fn pose(&self) -> SE2;
    /// The robot's covariance (for NEES; computed outside the timed step).
    fn pose_covariance(&self) -> Matrix3<f64>;
    /// The motion update: EKF-SLAM and SEIF linearise `motion` at their mean
    /// ([`Motion::apply`]); UKF-SLAM pushes sigma points through it.
    fn predict(&mut self, motion: &Motion);
    /// The corrections of one step's sightings; one association per observation.
    fn correct(&mut self, observations: &[Observation]) -> Vec<Association>;
    /// The map: (landmark id, position, covariance).
    fn map(&self) -> Vec<(usize, Vector2<f64>, Matrix2<f64>)>;
    /// Landmarks added to and removed from the map so far.
    fn landmark_counts(&self) -> (usize, usize);
    /// Normalised innovation squared of every correction so far.
    fn nis(&self) -> &[f64];
    /// The size of the estimator's state, in bytes.
    fn state_bytes(&self) -> usize;
    /// A particle filter's particles (for the plots); `None` for a Gaussian filter.
    fn particle_poses(&self) -> Option<Vec<SE2>> {
        None
    }
}

/// How many snapshots of a particle cloud a trace keeps, evenly spaced over the run.
pub const CLOUD_SNAPSHOTS: usize = 4;

/// The sightings of `step` as the estimator gets them: with the labels when correspondences
/// are `known`, without otherwise.
pub fn observations(step: &FilterStep, known: bool) -> Vec<Observation> {
    step.sightings
        .iter()
        .map(|(truth, z)| Observation {
            z: *z,
            landmark: if known { *truth } else { None },
        })
        .collect()
}

/// One step of an online estimator: the motion update, then the corrections.
pub fn advance(
    estimator: &mut dyn OnlineSlam,
    motion: &Motion,
    observations: &[Observation],
) -> Vec<Association> {
    estimator.predict(motion);
    estimator.correct(observations)
}

/// Runs `estimator` over `steps`. With `known` correspondences the landmark labels are given to
/// it (unlabelled sightings, clutter, are skipped); otherwise only the measurements are, and
/// the labels serve to score the associations.
pub fn run_steps(estimator: &mut dyn OnlineSlam, known: bool, steps: &[FilterStep]) -> FilterTrace {
    let mut poses = vec![estimator.pose()];
    let mut covs = vec![estimator.pose_covariance()];
    let mut step_times = Vec::with_capacity(steps.len());
    let mut peak_state_bytes = estimator.state_bytes();
    let mut scored: Vec<(Option<usize>, Association)> = Vec::new();
    let mut particle_clouds = Vec::new();
    let snapshot_every = steps.len().div_ceil(CLOUD_SNAPSHOTS).max(1);
    for (k, step) in steps.iter().enumerate() {
        let observations = observations(step, known);
        let t0 = Instant::now();
        let decisions = if step.scan {
            advance(estimator, &step.motion, &observations)
        } else {
            estimator.predict(&step.motion);
            Vec::new()
        };
        step_times.push(t0.elapsed().as_secs_f64());
        scored.extend(
            step.sightings
                .iter()
                .map(|(truth, _)| *truth)
                .zip(decisions),
        );
        poses.push(estimator.pose());
        covs.push(estimator.pose_covariance());
        peak_state_bytes = peak_state_bytes.max(estimator.state_bytes());
        if ((k + 1) % snapshot_every == 0 || k + 1 == steps.len())
            && let Some(cloud) = estimator.particle_poses()
        {
            particle_clouds.push((k + 1, cloud));
        }
    }
    let labels = landmark_labels(&scored);
    let landmarks = estimator
        .map()
        .into_iter()
        .map(|(id, m, c)| (labels.get(&id).copied().flatten(), m, c))
        .collect();
    let (created, removed) = estimator.landmark_counts();
    FilterTrace {
        poses,
        pose_covariances: covs,
        landmarks,
        stats: score_associations(&scored, created, removed),
        nis: estimator.nis().to_vec(),
        step_times,
        peak_state_bytes,
        effective_sample_sizes: Vec::new(),
        particle_clouds,
        warnings: Vec::new(),
    }
}

/// The steps of a simulated run, with the run's own noise models.
pub fn simulated_steps(run: &SimRun) -> Vec<FilterStep> {
    let c = &run.config;
    run.steps
        .iter()
        .map(|s| FilterStep {
            motion: Motion::Velocity {
                control: s.control,
                noise: c.motion_noise,
                floor: c.motion_floor,
            },
            sightings: s.sightings.iter().map(|x| (x.landmark, x.z)).collect(),
            scan: true,
        })
        .collect()
}
