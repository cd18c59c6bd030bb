//! Lazy against proactive SLAM from Python: `simulate` a run, then `compare` EKF-SLAM,
//! UKF-SLAM, SEIF, FastSLAM 1.0/2.0 and GraphSLAM (batch and incremental) on its very
//! controls and sightings, scored against its ground truth (tether's `experiments::compare`).

use crate::errors::solve_error;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use tether::experiments::compare::{self, CompareOptions, Method};
use tether::filter::{AssociationOptions, Correspondence};
use tether::geometry::SE2;
use tether::sim::{SimConfig, SimRun, simulate as draw};

/// `(N, 3)` rows `(x, y, θ)`.
fn pose_table<'py>(py: Python<'py>, poses: &[SE2]) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let data: Vec<f64> = poses.iter().flat_map(|p| [p.t.x, p.t.y, p.theta]).collect();
    data.into_pyarray(py).reshape([poses.len(), 3])
}

/// A simulated run: a robot driving among point landmarks, its controls and range-bearing
/// sightings drawn with the configured noise, and the ground truth.
#[pyclass(module = "tether", frozen)]
pub struct Run(pub SimRun);

#[pymethods]
impl Run {
    /// The true poses `x₀ … x_T`, `(T + 1, 3)`.
    fn true_poses<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        pose_table(py, &self.0.true_poses)
    }
    /// The true landmark positions, `(L, 2)`, indexed by landmark id.
    fn landmarks<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let data: Vec<f64> = self.0.landmarks.iter().flatten().copied().collect();
        data.into_pyarray(py).reshape([self.0.landmarks.len(), 2])
    }
    /// The number of controls (steps).
    fn __len__(&self) -> usize {
        self.0.steps.len()
    }
    /// The run as tether's JSON run file (`tether filter RUN.json` reads it).
    fn to_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.0).map_err(|e| PyValueError::new_err(e.to_string()))
    }
    fn __repr__(&self) -> String {
        format!(
            "Run({} steps, {} landmarks, seed {})",
            self.0.steps.len(),
            self.0.landmarks.len(),
            self.0.config.seed
        )
    }
}

/// Draws a run: `landmarks` points, `steps` controls, from `seed` (the CLI's `tether
/// simulate` defaults otherwise); `clutter` false sightings per step, `detection` the
/// probability a landmark in view is seen.
#[pyfunction]
#[pyo3(signature = (landmarks = None, steps = None, seed = None, clutter = None, detection = None))]
pub fn simulate(
    py: Python<'_>,
    landmarks: Option<usize>,
    steps: Option<usize>,
    seed: Option<u64>,
    clutter: Option<f64>,
    detection: Option<f64>,
) -> PyResult<Run> {
    let d = SimConfig::default();
    let config = SimConfig {
        landmarks: landmarks.unwrap_or(d.landmarks),
        steps: steps.unwrap_or(d.steps),
        seed: seed.unwrap_or(d.seed),
        clutter: clutter.unwrap_or(d.clutter),
        detection_probability: detection.unwrap_or(d.detection_probability),
        ..d
    };
    if config.landmarks == 0 || config.steps == 0 {
        return Err(PyValueError::new_err(
            "`landmarks` and `steps` must be at least 1",
        ));
    }
    if !(config.clutter >= 0.0 && (0.0..=1.0).contains(&config.detection_probability)) {
        return Err(PyValueError::new_err(
            "`clutter` must be ≥ 0 and `detection` in [0, 1]",
        ));
    }
    Ok(Run(py.detach(|| draw(&config))))
}

/// One method's estimate and its scores.
#[pyclass(module = "tether", frozen, get_all)]
pub struct MethodResult {
    /// `"ekf"`, `"ukf"`, `"seif"`, `"fastslam1"`, `"fastslam2"`, `"graph"` or `"isam"`.
    pub method: String,
    /// Absolute trajectory error (RMSE of the positions, m).
    pub ate: f64,
    /// RMSE of the mapped landmarks' positions (m).
    pub landmark_rmse: f64,
    /// Distance of the last estimated position from the truth (m).
    pub final_position_error: f64,
    /// Average robot-pose NEES, for the methods with a covariance.
    pub average_nees: Option<f64>,
    /// Seconds of the whole run, and the median and largest step.
    pub total_time: f64,
    pub step_median: f64,
    pub step_max: f64,
    /// The estimated poses, `(T + 1, 3)`.
    pub poses: Py<PyArray2<f64>>,
    /// Per-step position errors (m).
    pub position_errors: Py<PyArray1<f64>>,
}

#[pymethods]
impl MethodResult {
    fn __repr__(&self) -> String {
        format!(
            "MethodResult('{}', ate={:.4}, landmark_rmse={:.4}, total_time={:.4})",
            self.method, self.ate, self.landmark_rmse, self.total_time
        )
    }
}

fn method(name: &str) -> PyResult<Method> {
    Ok(match name {
        "ekf" => Method::Ekf,
        "ukf" => Method::Ukf,
        "seif" => Method::Seif,
        "fastslam1" => Method::FastSlam1,
        "fastslam2" => Method::FastSlam2,
        "graph" => Method::Graph,
        "isam" => Method::Isam,
        other => {
            return Err(PyValueError::new_err(format!(
                "`methods`: no method {other:?} (ekf, ukf, seif, fastslam1, fastslam2, graph, isam)"
            )));
        }
    })
}

/// Runs each of `methods` on `run` with the same motion and measurement models; with
/// `unknown_correspondences` the filters associate sightings by maximum likelihood.
#[pyfunction]
#[pyo3(signature = (run, methods = vec!["ekf".to_string(), "seif".to_string(), "fastslam2".to_string(), "graph".to_string(), "isam".to_string()], unknown_correspondences = false))]
pub fn compare_methods(
    py: Python<'_>,
    run: &Run,
    methods: Vec<String>,
    unknown_correspondences: bool,
) -> PyResult<Vec<MethodResult>> {
    let methods: Vec<Method> = methods.iter().map(|m| method(m)).collect::<PyResult<_>>()?;
    let options = CompareOptions {
        correspondence: if unknown_correspondences {
            Correspondence::MaximumLikelihood(AssociationOptions::default())
        } else {
            Correspondence::Known
        },
        ..Default::default()
    };
    let results = py
        .detach(|| compare::compare(&run.0, &methods, &options))
        .map_err(solve_error)?;
    results
        .into_iter()
        .map(|r| {
            Ok(MethodResult {
                method: r.method.key().to_string(),
                ate: r.accuracy.ate,
                landmark_rmse: r.accuracy.landmark_rmse,
                final_position_error: r.accuracy.final_position_error,
                average_nees: r.average_nees,
                total_time: r.total_s,
                step_median: r.step_median_s,
                step_max: r.step_max_s,
                poses: pose_table(py, &r.poses)?.unbind(),
                position_errors: r.position_errors.into_pyarray(py).unbind(),
            })
        })
        .collect()
}
