//! The IMU's noise model and mounting ([`ImuParams`]), its bias ([`ImuBias`]), its samples
//! ([`ImuSample`]) and the errors of preintegration ([`ImuError`]).

use nalgebra::{Vector3, Vector6};
use thiserror::Error;

use crate::geometry::SE3;
use crate::graph::{Variable, VectorValue};

/// Why IMU samples or a preintegrated measurement were refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ImuError {
    /// A sample's time step is zero, negative or not finite.
    #[error("sample {sample}: the time step {dt} s is not positive")]
    NonPositiveStep {
        /// Index of the sample in this preintegration.
        sample: usize,
        /// The step given.
        dt: f64,
    },
    /// A sample's acceleration or angular rate is NaN or infinite.
    #[error("sample {sample}: the {what} is not finite")]
    NonFinite {
        /// Index of the sample in this preintegration.
        sample: usize,
        /// `"acceleration"` or `"angular rate"`.
        what: &'static str,
    },
    /// A factor over a preintegration of no samples (zero time).
    #[error("the preintegration holds no samples (zero time): it measures nothing")]
    Empty,
    /// A noise density is negative or not finite, or the gravity is not finite.
    #[error("invalid IMU parameters: {0}")]
    InvalidParams(String),
    /// The propagated covariance is not positive definite (all noise densities zero).
    #[error(
        "the preintegrated covariance is not positive definite (are the noise densities zero?)"
    )]
    SingularCovariance,
}

/// An IMU's noise densities, the bias random walks, gravity and its mounting on the body.
///
/// Densities are continuous-time (per √Hz), as on data sheets and in GTSAM's
/// `PreintegrationParams`: a sample of length `Δt` carries white noise of variance `σ²/Δt`,
/// a bias wanders by `σ_b² Δt` over it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImuParams {
    /// Gravity in the navigation frame (m/s²): `[0, 0, −9.81]` for a z-up frame
    /// ([`ImuParams::z_up`]).
    pub gravity: Vector3<f64>,
    /// Accelerometer white-noise density σₐ (m/s²/√Hz).
    pub accel_noise_density: f64,
    /// Gyroscope white-noise density σ_g (rad/s/√Hz).
    pub gyro_noise_density: f64,
    /// Accelerometer bias random walk (m/s³/√Hz); used by the combined factor.
    pub accel_bias_random_walk: f64,
    /// Gyroscope bias random walk (rad/s²/√Hz); used by the combined factor.
    pub gyro_bias_random_walk: f64,
    /// The IMU's pose on the body, `body_T_sensor` (`None`: the IMU frame is the body frame).
    /// The samples are turned into the body frame with the lever arm's centripetal
    /// acceleration, `a_b = R a_s − ω_b × (ω_b × t)`, `ω_b = R ω_s`.
    pub body_from_sensor: Option<SE3>,
}

impl ImuParams {
    /// A z-up navigation frame (gravity `[0, 0, −g]`) with the given white-noise densities
    /// and bias random walks.
    pub fn z_up(
        g: f64,
        accel_noise_density: f64,
        gyro_noise_density: f64,
        accel_bias_random_walk: f64,
        gyro_bias_random_walk: f64,
    ) -> Self {
        Self {
            gravity: Vector3::new(0.0, 0.0, -g),
            accel_noise_density,
            gyro_noise_density,
            accel_bias_random_walk,
            gyro_bias_random_walk,
            body_from_sensor: None,
        }
    }

    /// `Err` unless every density is finite and non-negative and gravity finite.
    pub fn validate(&self) -> Result<(), ImuError> {
        let densities = [
            ("accel_noise_density", self.accel_noise_density),
            ("gyro_noise_density", self.gyro_noise_density),
            ("accel_bias_random_walk", self.accel_bias_random_walk),
            ("gyro_bias_random_walk", self.gyro_bias_random_walk),
        ];
        for (name, v) in densities {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ImuError::InvalidParams(format!(
                    "{name} is {v}, expected a finite value ≥ 0"
                )));
            }
        }
        if !self.gravity.iter().all(|g| g.is_finite()) {
            return Err(ImuError::InvalidParams("gravity is not finite".into()));
        }
        Ok(())
    }
}

/// The accelerometer and gyroscope biases, `b = [bₐ, b_g]` (GTSAM's `imuBias::ConstantBias`):
/// the IMU reads `ã = a + bₐ + η`, `ω̃ = ω + b_g + η`. In a graph, a
/// [`Variable::Vector`] of 6 in that order.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImuBias {
    /// Accelerometer bias (m/s²).
    pub accel: Vector3<f64>,
    /// Gyroscope bias (rad/s).
    pub gyro: Vector3<f64>,
}

impl ImuBias {
    /// The bias of the two parts.
    pub fn new(accel: Vector3<f64>, gyro: Vector3<f64>) -> Self {
        Self { accel, gyro }
    }

    /// `[bₐ, b_g]`.
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(
            self.accel.x,
            self.accel.y,
            self.accel.z,
            self.gyro.x,
            self.gyro.y,
            self.gyro.z,
        )
    }

    /// The bias of `[bₐ, b_g]` (6 coordinates).
    pub fn from_slice(b: &[f64]) -> Self {
        Self {
            accel: Vector3::new(b[0], b[1], b[2]),
            gyro: Vector3::new(b[3], b[4], b[5]),
        }
    }

    /// The bias as a graph variable (a 6-vector).
    pub fn variable(&self) -> Variable {
        Variable::Vector(VectorValue::new(self.to_vector().as_slice()).expect("6 coordinates"))
    }
}

/// One IMU sample, held from `t` to the next sample's time.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImuSample {
    /// Seconds.
    pub t: f64,
    /// Specific force (m/s², sensor frame).
    pub accel: Vector3<f64>,
    /// Angular rate (rad/s, sensor frame).
    pub gyro: Vector3<f64>,
}

/// A velocity (or any 3-vector) as a graph variable ([`Variable::Vector`] of 3).
pub fn velocity_variable(v: &Vector3<f64>) -> Variable {
    Variable::Vector(VectorValue::new(v.as_slice()).expect("3 coordinates"))
}
