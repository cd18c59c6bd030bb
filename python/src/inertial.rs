//! Inertial fusion from arrays: `PreintegratedImu`, `fuse_inertial` and `simulate_inertial`
//! (tether's `factors::inertial`, `pipeline::InertialFusion` and `sim::simulate_inertial_run`).

use crate::arrays::{Stack, matrix};
use crate::errors::solve_error;
use crate::geometry::{Pose3, Rot3, quaternion_xyzw};
use nalgebra::{DMatrix, Vector3};
use numpy::{PyArray1, PyArray2, ToPyArray};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use tether::factors::GpsFix;
use tether::factors::inertial::{self, ImuBias, ImuParams, ImuSample, NavState};
use tether::pipeline::{FusionOptions, InertialFusion};
use tether::sim::{InertialRunConfig, simulate_inertial_run};

fn params(
    accel_noise_density: f64,
    gyro_noise_density: f64,
    accel_bias_random_walk: f64,
    gyro_bias_random_walk: f64,
    gravity: f64,
) -> ImuParams {
    ImuParams::z_up(
        gravity,
        accel_noise_density,
        gyro_noise_density,
        accel_bias_random_walk,
        gyro_bias_random_walk,
    )
}

fn bias_of(bias: Option<&Bound<'_, PyAny>>) -> PyResult<ImuBias> {
    Ok(match bias {
        Some(b) => ImuBias::from_slice(matrix::<6, 1>(b, "bias")?.as_slice()),
        None => ImuBias::default(),
    })
}

/// The length of `obj`'s first axis.
fn length(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    use numpy::PyUntypedArrayMethods;
    Ok(crate::arrays::f64_array(obj, name)?
        .shape()
        .first()
        .copied()
        .unwrap_or(0))
}

/// `data` as a C-ordered `(len / width, width)` array.
fn rows<'py>(py: Python<'py>, data: &[f64], width: usize) -> Bound<'py, PyArray2<f64>> {
    numpy::ndarray::Array2::from_shape_vec((data.len() / width, width), data.to_vec())
        .expect("whole rows")
        .to_pyarray(py)
}

/// IMU samples between two keyframes, preintegrated (exact for zero-order-hold samples), with
/// the bias Jacobians and the 9 × 9 (`[δφ, δp, δv]`) and 15 × 15 (with the bias) covariances.
#[pyclass(module = "tether")]
pub struct PreintegratedImu(inertial::PreintegratedImu);

#[pymethods]
impl PreintegratedImu {
    /// Noise densities per √Hz (continuous-time, as GTSAM's `PreintegrationParams`), gravity
    /// along −z, and the bias `[bₐ, b_g]` (6,) the samples are integrated with.
    #[new]
    #[pyo3(signature = (accel_noise_density, gyro_noise_density, accel_bias_random_walk = 0.0, gyro_bias_random_walk = 0.0, gravity = 9.81, bias = None))]
    fn new(
        accel_noise_density: f64,
        gyro_noise_density: f64,
        accel_bias_random_walk: f64,
        gyro_bias_random_walk: f64,
        gravity: f64,
        bias: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let p = params(
            accel_noise_density,
            gyro_noise_density,
            accel_bias_random_walk,
            gyro_bias_random_walk,
            gravity,
        );
        inertial::PreintegratedImu::new(p, bias_of(bias)?)
            .map(Self)
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }

    /// Integrates samples: specific forces `accel` (N, 3), rates `gyro` (N, 3), each held
    /// for `dt` (N,) seconds. A refused sample (its index in the message) changes nothing.
    fn integrate(
        &mut self,
        accel: &Bound<'_, PyAny>,
        gyro: &Bound<'_, PyAny>,
        dt: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let n = length(accel, "accel")?;
        let (a, g) = (
            Stack::new(accel, n, 3, None, false, "accel")?,
            Stack::new(gyro, n, 3, None, false, "gyro")?,
        );
        let d = crate::arrays::f64_array(dt, "dt")?;
        crate::arrays::check_shape(&d, &[Some(n)], "dt")?;
        let d: Vec<f64> = d.as_array().iter().copied().collect();
        let mut next = self.0.clone();
        for (k, dt) in d.iter().enumerate() {
            next.integrate(&a.row::<3, 1>(k), &g.row::<3, 1>(k), *dt)
                .map_err(|e| PyValueError::new_err(format!("sample {k}: {e}")))?;
        }
        self.0 = next;
        Ok(())
    }

    /// Integrated time (s).
    #[getter]
    fn delta_t(&self) -> f64 {
        self.0.delta_t()
    }
    /// `ΔR`.
    #[getter]
    fn delta_rotation(&self) -> Rot3 {
        Rot3(self.0.deltas().rotation)
    }
    /// `Δp` (3,).
    #[getter]
    fn delta_position<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.deltas().position.as_slice().to_pyarray(py)
    }
    /// `Δv` (3,).
    #[getter]
    fn delta_velocity<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.deltas().velocity.as_slice().to_pyarray(py)
    }
    /// `[δφ, δp, δv]` (9, 9), GTSAM's `preintMeasCov` order.
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        DMatrix::from_iterator(9, 9, self.0.covariance().iter().copied()).to_pyarray(py)
    }
    /// `[δφ, δp, δv, δbₐ, δb_g]` (15, 15), with the bias random walk.
    #[getter]
    fn combined_covariance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        DMatrix::from_iterator(15, 15, self.0.combined_covariance().iter().copied()).to_pyarray(py)
    }
    /// The state after the samples from `pose`, `velocity` (3,) and `bias` (6,): `(Pose3,
    /// velocity)`.
    #[pyo3(signature = (pose, velocity, bias = None))]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        pose: Pose3,
        velocity: &Bound<'_, PyAny>,
        bias: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<(Pose3, Bound<'py, PyArray1<f64>>)> {
        let start = NavState::new(pose.0, matrix::<3, 1>(velocity, "velocity")?);
        let end = self.0.predict(&start, &bias_of(bias)?);
        Ok((Pose3(end.pose), end.velocity.as_slice().to_pyarray(py)))
    }
}

/// The keyframes of a fused run, row by row.
#[pyclass(module = "tether", frozen, get_all)]
pub struct FusedRun {
    /// (K,) seconds.
    pub times: Py<PyArray1<f64>>,
    /// (K, 7): `x y z qx qy qz qw`.
    pub poses: Py<PyArray2<f64>>,
    /// (K, 3).
    pub velocities: Py<PyArray2<f64>>,
    /// (K, 6): `[bₐ, b_g]`.
    pub biases: Py<PyArray2<f64>>,
    /// `Σ rᵀ Ω r` of every factor at the estimate.
    pub chi2: f64,
}

/// IMU samples `imu` (N, 7: `t ax ay az gx gy gz`, each held to the next) and GPS fixes `gps`
/// (M, 5: `t x y z σ` in the local frame) into the incremental smoother (tether's
/// `pipeline::InertialFusion`, `tether fuse`'s recipe): keyframe 0 at `t0` at `start_pose`,
/// `start_velocity`, `bias`; a keyframe at each fix and every `keyframe_interval` s; a gap
/// between samples longer than `max_imu_gap` s (below the interval) is refused.
#[pyfunction]
#[pyo3(signature = (imu, gps, start_pose, start_velocity, t0, accel_noise_density, gyro_noise_density, accel_bias_random_walk, gyro_bias_random_walk, gravity = 9.81, bias = None, lever_arm = None, keyframe_interval = 1.0, max_imu_gap = 0.5, prior_rotation_sigma = 0.01, prior_position_sigma = 0.1, prior_velocity_sigma = 0.1))]
#[allow(clippy::too_many_arguments)]
pub fn fuse_inertial(
    py: Python<'_>,
    imu: &Bound<'_, PyAny>,
    gps: &Bound<'_, PyAny>,
    start_pose: Pose3,
    start_velocity: &Bound<'_, PyAny>,
    t0: f64,
    accel_noise_density: f64,
    gyro_noise_density: f64,
    accel_bias_random_walk: f64,
    gyro_bias_random_walk: f64,
    gravity: f64,
    bias: Option<&Bound<'_, PyAny>>,
    lever_arm: Option<&Bound<'_, PyAny>>,
    keyframe_interval: f64,
    max_imu_gap: f64,
    prior_rotation_sigma: f64,
    prior_position_sigma: f64,
    prior_velocity_sigma: f64,
) -> PyResult<FusedRun> {
    let (n, m) = (length(imu, "imu")?, length(gps, "gps")?);
    let (imu, gps) = (
        Stack::new(imu, n, 7, None, false, "imu")?,
        Stack::new(gps, m, 5, None, false, "gps")?,
    );
    let samples: Vec<ImuSample> = (0..n)
        .map(|k| {
            let r = imu.row::<7, 1>(k);
            ImuSample {
                t: r[0],
                accel: Vector3::new(r[1], r[2], r[3]),
                gyro: Vector3::new(r[4], r[5], r[6]),
            }
        })
        .collect();
    let fixes: Vec<GpsFix> = (0..m)
        .map(|k| {
            let r = gps.row::<5, 1>(k);
            GpsFix {
                t: r[0],
                position: Vector3::new(r[1], r[2], r[3]),
                sigma: r[4],
            }
        })
        .collect();
    let options = FusionOptions {
        keyframe_interval,
        max_imu_gap,
        lever_arm: match lever_arm {
            Some(l) => matrix::<3, 1>(l, "lever_arm")?,
            None => Vector3::zeros(),
        },
        prior_rotation_sigma,
        prior_position_sigma,
        prior_velocity_sigma,
        ..FusionOptions::default()
    };
    let p = params(
        accel_noise_density,
        gyro_noise_density,
        accel_bias_random_walk,
        gyro_bias_random_walk,
        gravity,
    );
    let start = NavState::new(
        start_pose.0,
        matrix::<3, 1>(start_velocity, "start_velocity")?,
    );
    let bias = bias_of(bias)?;
    let fusion = py
        .detach(|| {
            let mut fusion = InertialFusion::new(p, start, bias, t0, options)?;
            fusion.fuse(&samples, &fixes)?;
            Ok::<_, tether::pipeline::FusionError>(fusion)
        })
        .map_err(|e| match e {
            tether::pipeline::FusionError::Smoother(_) => solve_error(e),
            _ => PyValueError::new_err(e.to_string()),
        })?;
    let keyframes = fusion.keyframes();
    let (mut times, mut poses, mut velocities, mut biases) = (vec![], vec![], vec![], vec![]);
    for k in &keyframes {
        times.push(k.t);
        poses.extend_from_slice(k.state.pose.translation.as_slice());
        poses.extend_from_slice(&quaternion_xyzw(&k.state.pose.rotation));
        velocities.extend_from_slice(k.state.velocity.as_slice());
        biases.extend_from_slice(k.bias.to_vector().as_slice());
    }
    Ok(FusedRun {
        times: times.to_pyarray(py).unbind(),
        poses: rows(py, &poses, 7).unbind(),
        velocities: rows(py, &velocities, 3).unbind(),
        biases: rows(py, &biases, 6).unbind(),
        chi2: fusion.smoother().chi2().map_err(solve_error)?,
    })
}

/// A simulated inertial run (tether's `sim::simulate_inertial_run`; `tether simulate
/// --inertial`).
#[pyclass(module = "tether", frozen, get_all)]
pub struct InertialRun {
    /// (N, 7): `t ax ay az gx gy gz`.
    pub imu: Py<PyArray2<f64>>,
    /// (M, 5): `t x y z σ` of the antenna.
    pub gps: Py<PyArray2<f64>>,
    /// (N + 1,) seconds.
    pub truth_times: Py<PyArray1<f64>>,
    /// (N + 1, 7): `x y z qx qy qz qw`.
    pub truth_poses: Py<PyArray2<f64>>,
    /// (N + 1, 3).
    pub truth_velocities: Py<PyArray2<f64>>,
    /// (N + 1, 6).
    pub truth_biases: Py<PyArray2<f64>>,
    /// The antenna on the body (3,).
    pub lever_arm: Py<PyArray1<f64>>,
    /// `(σₐ, σ_g, σ_bₐ, σ_b_g)` per √Hz.
    pub noise: (f64, f64, f64, f64),
}

/// Draws an inertial run: `duration` s at `imu_rate` Hz, fixes at `gps_rate` Hz of σ
/// `gps_sigma` m, from `seed`.
#[pyfunction]
#[pyo3(signature = (duration = 120.0, imu_rate = 200.0, gps_rate = 1.0, gps_sigma = 0.5, seed = 1))]
pub fn simulate_inertial(
    py: Python<'_>,
    duration: f64,
    imu_rate: f64,
    gps_rate: f64,
    gps_sigma: f64,
    seed: u64,
) -> PyResult<InertialRun> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(duration)
        && positive(imu_rate)
        && positive(gps_sigma)
        && gps_rate.is_finite()
        && gps_rate >= 0.0)
    {
        return Err(PyValueError::new_err(
            "`duration`, `imu_rate` and `gps_sigma` must be positive and `gps_rate` ≥ 0",
        ));
    }
    let config = InertialRunConfig {
        duration,
        imu_rate,
        gps_rate,
        gps_sigma,
        seed,
        ..InertialRunConfig::default()
    };
    let run = py.detach(|| simulate_inertial_run(&config));
    let imu: Vec<f64> = run
        .imu
        .iter()
        .flat_map(|s| {
            [
                s.t, s.accel.x, s.accel.y, s.accel.z, s.gyro.x, s.gyro.y, s.gyro.z,
            ]
        })
        .collect();
    let gps: Vec<f64> = run
        .gps
        .iter()
        .flat_map(|f| [f.t, f.position.x, f.position.y, f.position.z, f.sigma])
        .collect();
    let (mut poses, mut velocities, mut biases) = (vec![], vec![], vec![]);
    for s in &run.truth {
        poses.extend_from_slice(s.state.pose.translation.as_slice());
        poses.extend_from_slice(&quaternion_xyzw(&s.state.pose.rotation));
        velocities.extend_from_slice(s.state.velocity.as_slice());
        biases.extend_from_slice(s.bias.to_vector().as_slice());
    }
    let p = &run.config.imu;
    Ok(InertialRun {
        imu: rows(py, &imu, 7).unbind(),
        gps: rows(py, &gps, 5).unbind(),
        truth_times: run
            .truth
            .iter()
            .map(|s| s.t)
            .collect::<Vec<_>>()
            .to_pyarray(py)
            .unbind(),
        truth_poses: rows(py, &poses, 7).unbind(),
        truth_velocities: rows(py, &velocities, 3).unbind(),
        truth_biases: rows(py, &biases, 6).unbind(),
        lever_arm: run.config.lever_arm.as_slice().to_pyarray(py).unbind(),
        noise: (
            p.accel_noise_density,
            p.gyro_noise_density,
            p.accel_bias_random_walk,
            p.gyro_bias_random_walk,
        ),
    })
}
