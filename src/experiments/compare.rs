//! Lazy against proactive SLAM on one simulated run: EKF-SLAM, UKF-SLAM, SEIF, FastSLAM and
//! GraphSLAM get the same controls and sightings and the same models, and are scored against the same ground
//! truth. The filters associate by the known ids or by maximum likelihood; GraphSLAM's graph is
//! built from the known ids.

use nalgebra::{Matrix3, Vector2};
use serde::{Deserialize, Serialize};

use crate::eval::{Accuracy, accuracy, median_and_max, pose_nees_series};
use crate::experiments::graph_slam::{
    GraphSlamOptions, GraphSlamTrace, graph_slam, graph_slam_incremental,
};
use crate::filter::{
    Correspondence, FastSlamError, FastSlamOptions, FastSlamVersion, FilterTrace, SeifOptions,
    UnscentedParams, run_ekf, run_fastslam, run_seif, run_ukf_steps, simulated_steps,
};
use crate::geometry::SE2;
use crate::incremental::{SmootherError, SmootherOptions};
use crate::sim::SimRun;
use crate::solve::SolveError;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
/// A SLAM method of the comparison.
pub enum Method {
    /// EKF-SLAM: dense moment form, every sighting resolved at once.
    Ekf,
    /// UKF-SLAM: the same Gaussian propagated by sigma points (known correspondences; with
    /// unknown ones it is refused).
    Ukf,
    /// SEIF: sparse information form with a bounded active set.
    Seif,
    /// FastSLAM 1.0: particles from the motion model, one EKF per landmark.
    #[cfg_attr(feature = "cli", value(name = "fastslam1"))]
    #[serde(rename = "fastslam1")]
    FastSlam1,
    /// FastSLAM 2.0: particles from the motion model updated by the sightings.
    #[cfg_attr(feature = "cli", value(name = "fastslam2"))]
    #[serde(rename = "fastslam2")]
    FastSlam2,
    /// GraphSLAM: all constraints kept, solved by the pose-graph optimiser.
    Graph,
    /// GraphSLAM online: all constraints kept, the estimate kept current step by step by the
    /// incremental smoother (iSAM2).
    Isam,
}

impl Method {
    /// The name on the command line and in file names (`ekf`, `fastslam2`, `graph`, …).
    pub fn key(self) -> &'static str {
        match self {
            Method::Ekf => "ekf",
            Method::Ukf => "ukf",
            Method::Seif => "seif",
            Method::FastSlam1 => "fastslam1",
            Method::FastSlam2 => "fastslam2",
            Method::Graph => "graph",
            Method::Isam => "isam",
        }
    }

    /// The name the tables print.
    pub fn label(self) -> &'static str {
        match self {
            Method::Ekf => "EKF-SLAM",
            Method::Ukf => "UKF-SLAM",
            Method::Seif => "SEIF",
            Method::FastSlam1 => "FastSLAM 1.0",
            Method::FastSlam2 => "FastSLAM 2.0",
            Method::Graph => "GraphSLAM",
            Method::Isam => "GraphSLAM (iSAM2)",
        }
    }
}

/// One method's scores on the run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MethodResult {
    /// The method.
    pub method: Method,
    /// ATE, RPE and map error against the truth.
    pub accuracy: Accuracy,
    /// Time-averaged robot-pose NEES (filters: online covariance, FastSLAM: the particle
    /// cloud's; GraphSLAM: smoothed marginals).
    pub average_nees: Option<f64>,
    /// Particle filters: the effective sample size averaged over the corrections.
    pub mean_effective_sample_size: Option<f64>,
    /// Seconds over all steps.
    pub total_s: f64,
    /// Median seconds per step.
    pub step_median_s: f64,
    /// Largest seconds per step.
    pub step_max_s: f64,
    /// The largest estimator state over the run (bytes).
    pub peak_state_bytes: usize,
    /// The trajectory scored (filters: online estimates; GraphSLAM: the final smoothed one).
    pub poses: Vec<SE2>,
    /// The mapped landmarks: (id, position).
    pub landmarks: Vec<(usize, Vector2<f64>)>,
    /// Position error of each pose against the truth (same frame: the first pose is known).
    pub position_errors: Vec<f64>,
}

/// What the comparison needs beyond the run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CompareOptions {
    /// SEIF's options.
    pub seif: SeifOptions,
    /// FastSLAM's particles, resampling and seed (the version and the correspondences are
    /// set per method and by `correspondence`).
    pub fastslam: FastSlamOptions,
    /// Batch GraphSLAM's options.
    pub graph: GraphSlamOptions,
    /// The incremental smoother of [`Method::Isam`].
    pub isam: SmootherOptions,
    /// How the filters associate sightings (GraphSLAM's graph always uses the known ids).
    pub correspondence: Correspondence,
}

impl Default for CompareOptions {
    fn default() -> Self {
        Self {
            seif: SeifOptions::default(),
            fastslam: FastSlamOptions::default(),
            graph: GraphSlamOptions::default(),
            isam: SmootherOptions::default(),
            correspondence: Correspondence::Known,
        }
    }
}

/// What every method hands to the scoring.
struct Estimate {
    poses: Vec<SE2>,
    covariances: Vec<Matrix3<f64>>,
    landmarks: Vec<(usize, Vector2<f64>)>,
    step_times: Vec<f64>,
    peak_state_bytes: usize,
    effective_sample_sizes: Vec<f64>,
}

impl From<FilterTrace> for Estimate {
    fn from(trace: FilterTrace) -> Self {
        Self {
            landmarks: trace
                .landmarks
                .iter()
                .filter_map(|(t, m, _)| t.map(|t| (t, *m)))
                .collect(),
            poses: trace.poses,
            covariances: trace.pose_covariances,
            step_times: trace.step_times,
            peak_state_bytes: trace.peak_state_bytes,
            effective_sample_sizes: trace.effective_sample_sizes,
        }
    }
}

impl From<GraphSlamTrace> for Estimate {
    fn from(trace: GraphSlamTrace) -> Self {
        Self {
            poses: trace.poses,
            covariances: trace.pose_covariances,
            landmarks: trace.landmarks,
            step_times: trace.step_times,
            peak_state_bytes: trace.peak_state_bytes,
            effective_sample_sizes: Vec::new(),
        }
    }
}

/// Why a comparison could not run.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// GraphSLAM's batch solve failed.
    #[error(transparent)]
    Solve(#[from] SolveError),
    /// The incremental smoother refused an update.
    #[error(transparent)]
    Smoother(#[from] SmootherError),
    /// The unscented transform could not run.
    #[error("UKF-SLAM: {0}")]
    Unscented(#[from] crate::filter::UnscentedError),
    /// FastSLAM's settings were refused.
    #[error("FastSLAM: {0}")]
    FastSlam(#[from] FastSlamError),
    /// UKF-SLAM runs with known correspondences only.
    #[error("UKF-SLAM runs with known correspondences only (drop --unknown-correspondences)")]
    UkfNeedsKnownCorrespondences,
}

fn score(run: &SimRun, method: Method, e: Estimate) -> MethodResult {
    let nees = pose_nees_series(&e.poses, &e.covariances, &run.true_poses);
    let (step_median_s, step_max_s) = median_and_max(&e.step_times);
    MethodResult {
        method,
        accuracy: accuracy(&e.poses, &run.true_poses, &e.landmarks, &run.landmarks),
        average_nees: (!nees.is_empty()).then(|| nees.iter().sum::<f64>() / nees.len() as f64),
        mean_effective_sample_size: (!e.effective_sample_sizes.is_empty()).then(|| {
            e.effective_sample_sizes.iter().sum::<f64>() / e.effective_sample_sizes.len() as f64
        }),
        total_s: e.step_times.iter().sum(),
        step_median_s,
        step_max_s,
        peak_state_bytes: e.peak_state_bytes,
        position_errors: e
            .poses
            .iter()
            .zip(&run.true_poses)
            .map(|(p, t)| (p.t - t.t).norm())
            .collect(),
        poses: e.poses,
        landmarks: e.landmarks,
    }
}

/// Runs each of `methods` on `run`.
pub fn compare(
    run: &SimRun,
    methods: &[Method],
    options: &CompareOptions,
) -> Result<Vec<MethodResult>, CompareError> {
    methods
        .iter()
        .map(|&method| {
            let estimate = match method {
                Method::Ekf => run_ekf(run, options.correspondence).into(),
                Method::Ukf => {
                    if options.correspondence != Correspondence::Known {
                        return Err(CompareError::UkfNeedsKnownCorrespondences);
                    }
                    run_ukf_steps(
                        &run.true_poses[0],
                        run.config.measurement_noise,
                        UnscentedParams::default(),
                        &simulated_steps(run),
                    )?
                    .into()
                }
                Method::Seif => run_seif(
                    run,
                    SeifOptions {
                        correspondence: options.correspondence,
                        ..options.seif
                    },
                )
                .into(),
                Method::FastSlam1 | Method::FastSlam2 => run_fastslam(
                    run,
                    FastSlamOptions {
                        version: if method == Method::FastSlam1 {
                            FastSlamVersion::MotionProposal
                        } else {
                            FastSlamVersion::MeasurementProposal
                        },
                        correspondence: options.correspondence,
                        ..options.fastslam
                    },
                )?
                .into(),
                Method::Graph => graph_slam(run, &options.graph)?.into(),
                Method::Isam => graph_slam_incremental(run, &options.isam)?.into(),
            };
            Ok(score(run, method, estimate))
        })
        .collect()
}
