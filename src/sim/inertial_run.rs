//! A seeded 3D inertial run: a vehicle driving a winding, climbing road, an IMU sampling its
//! rates and specific force (white noise, wandering biases) and a GPS antenna on a lever arm
//! fixing its position, with the ground truth at every IMU sample.
//!
//! The truth is the exact integration of the noise-free zero-order-hold samples (the
//! preintegration step of [`crate::factors::inertial`]), so that a perfect estimator with
//! perfect samples has no discretisation error to make. The body rates are smooth functions
//! of time; the specific force follows from the speed profile `u(t)` along the body's x axis,
//! `f = ω × v_b + v̇_b − Rᵀ g`, with a feedback that keeps the body velocity along x.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::eval::StampedPose;
use crate::factors::inertial::{ImuBias, ImuParams, ImuSample, NavState, PreintegratedImu};
use crate::factors::{GpsFix, LocalTangentPlane};
use crate::geometry::SE3;
use crate::io::{GeodeticFix, InertialLog};

/// Everything that defines an inertial run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InertialRunConfig {
    /// Seconds of driving.
    pub duration: f64,
    /// IMU samples per second.
    pub imu_rate: f64,
    /// GPS fixes per second (0: none); a fix falls on an IMU sample time.
    pub gps_rate: f64,
    /// Standard deviation of a GPS fix on each axis (m).
    pub gps_sigma: f64,
    /// The antenna on the body (m, body frame).
    pub lever_arm: Vector3<f64>,
    /// The IMU's noise densities, bias random walks and gravity (its mounting is ignored:
    /// the IMU frame is the body frame).
    pub imu: ImuParams,
    /// The biases at the start.
    pub initial_bias: ImuBias,
    /// Mean forward speed (m/s).
    pub speed: f64,
    /// The seed of every random draw.
    pub seed: u64,
}

impl Default for InertialRunConfig {
    /// Two minutes at 200 Hz with 1 Hz GPS (σ 0.5 m), a tactical-grade-like IMU.
    fn default() -> Self {
        Self {
            duration: 120.0,
            imu_rate: 200.0,
            gps_rate: 1.0,
            gps_sigma: 0.5,
            lever_arm: Vector3::new(0.2, 0.0, 1.0),
            imu: ImuParams::z_up(9.81, 2e-3, 2e-4, 3e-4, 2e-5),
            initial_bias: ImuBias::new(
                Vector3::new(0.05, -0.03, 0.08),
                Vector3::new(1e-3, -2e-3, 5e-4),
            ),
            speed: 8.0,
            seed: 1,
        }
    }
}

/// The true state at a time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrueState {
    /// Seconds.
    pub t: f64,
    /// Pose and velocity.
    pub state: NavState,
    /// The biases.
    pub bias: ImuBias,
}

/// A simulated inertial run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InertialRun {
    /// What made it.
    pub config: InertialRunConfig,
    /// The samples, in time order.
    pub imu: Vec<ImuSample>,
    /// The fixes, in time order.
    pub gps: Vec<GpsFix>,
    /// The truth at every sample time and at the end (`imu.len() + 1` entries).
    pub truth: Vec<TrueState>,
}

/// The body rates at time `t`: a slow weave in yaw, gentle pitch and roll.
fn body_rates(t: f64) -> Vector3<f64> {
    Vector3::new(
        0.04 * (0.9 * t).sin(),
        0.03 * (0.37 * t).sin(),
        0.12 * (0.11 * t).sin() + 0.05 * (0.53 * t).cos(),
    )
}

/// The forward speed and its rate at time `t`.
fn speed_profile(mean: f64, t: f64) -> (f64, f64) {
    (
        mean * (1.0 + 0.25 * (0.07 * t).sin()),
        mean * 0.25 * 0.07 * (0.07 * t).cos(),
    )
}

/// The run of `config` (same configuration and seed: the same run, bit for bit).
///
/// # Panics
/// If the rates, the duration or the densities are not positive and finite (a programming
/// error: the CLI validates its arguments).
pub fn simulate_inertial_run(config: &InertialRunConfig) -> InertialRun {
    assert!(config.imu_rate > 0.0 && config.duration > 0.0 && config.gps_sigma > 0.0);
    let dt = 1.0 / config.imu_rate;
    let n = (config.duration * config.imu_rate).round() as usize;
    let gps_every = if config.gps_rate > 0.0 {
        ((config.imu_rate / config.gps_rate).round() as usize).max(1)
    } else {
        usize::MAX
    };
    let mut rng = StdRng::seed_from_u64(config.seed);
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    let mut draw = |sigma: f64| {
        Vector3::new(
            unit.sample(&mut rng),
            unit.sample(&mut rng),
            unit.sample(&mut rng),
        ) * sigma
    };
    let p = &config.imu;
    let noise = (
        p.accel_noise_density / dt.sqrt(),
        p.gyro_noise_density / dt.sqrt(),
    );
    let walk = (
        p.accel_bias_random_walk * dt.sqrt(),
        p.gyro_bias_random_walk * dt.sqrt(),
    );
    let mut params = *p;
    params.body_from_sensor = None;

    let (u0, _) = speed_profile(config.speed, 0.0);
    let mut truth = TrueState {
        t: 0.0,
        state: NavState::new(SE3::identity(), Vector3::new(u0, 0.0, 0.0)),
        bias: config.initial_bias,
    };
    let mut run = InertialRun {
        config: config.clone(),
        imu: Vec::with_capacity(n),
        gps: Vec::new(),
        truth: Vec::with_capacity(n + 1),
    };
    for k in 0..=n {
        let t = k as f64 * dt;
        truth.t = t;
        run.truth.push(truth);
        if k % gps_every == 0 {
            let antenna = truth.state.pose.act(&config.lever_arm);
            run.gps.push(GpsFix {
                t,
                position: antenna + draw(config.gps_sigma),
                sigma: config.gps_sigma,
            });
        }
        if k == n {
            break;
        }
        let r = truth.state.pose.rotation;
        let omega = body_rates(t);
        let v_body = r.inverse() * truth.state.velocity;
        let (u, u_dot) = speed_profile(config.speed, t);
        // Keep the body velocity along x at speed u (time constant 1 s).
        let v_body_dot = Vector3::new(u_dot + (u - v_body.x), -v_body.y, -v_body.z);
        let force = omega.cross(&v_body) + v_body_dot - r.inverse() * p.gravity;
        let mut step = PreintegratedImu::new(params, ImuBias::default()).expect("valid parameters");
        step.integrate(&force, &omega, dt).expect("finite sample");
        let next = step.predict(&truth.state, &ImuBias::default());
        run.imu.push(ImuSample {
            t,
            accel: force + truth.bias.accel + draw(noise.0),
            gyro: omega + truth.bias.gyro + draw(noise.1),
        });
        truth.state = next;
        truth.bias = ImuBias::new(
            truth.bias.accel + draw(walk.0),
            truth.bias.gyro + draw(walk.1),
        );
    }
    run
}

impl InertialRun {
    /// The run as an inertial log: its samples, its fixes as WGS-84 coordinates about
    /// `origin` (latitude, longitude in degrees, altitude in m), the truth at `truth_rate` Hz
    /// (0: none) and the true start.
    pub fn to_log(&self, origin: [f64; 3], truth_rate: f64) -> InertialLog {
        let plane = LocalTangentPlane::new(origin[0], origin[1], origin[2]);
        let p = &self.config.imu;
        let every = if truth_rate > 0.0 {
            ((self.config.imu_rate / truth_rate).round() as usize).max(1)
        } else {
            usize::MAX
        };
        InertialLog {
            noise: [
                p.accel_noise_density,
                p.gyro_noise_density,
                p.accel_bias_random_walk,
                p.gyro_bias_random_walk,
            ],
            gravity: Some(-p.gravity.z),
            antenna: Some(self.config.lever_arm),
            origin: Some(origin),
            start: (self.truth[0].t, self.truth[0].state),
            imu: self.imu.clone(),
            gps: self
                .gps
                .iter()
                .map(|f| {
                    let (latitude, longitude, altitude) = plane.geodetic(&f.position);
                    GeodeticFix {
                        t: f.t,
                        latitude,
                        longitude,
                        altitude,
                        sigma: f.sigma,
                    }
                })
                .collect(),
            truth: self
                .truth
                .iter()
                .step_by(every)
                .map(|s| StampedPose {
                    t: s.t,
                    pose: s.state.pose,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_run_is_seeded_and_its_truth_follows_the_noise_free_samples() {
        let config = InertialRunConfig {
            duration: 10.0,
            ..InertialRunConfig::default()
        };
        let run = simulate_inertial_run(&config);
        assert_eq!(run, simulate_inertial_run(&config));
        assert_eq!(
            (run.imu.len(), run.truth.len(), run.gps.len()),
            (2000, 2001, 11)
        );
        // The vehicle drives at about its speed and keeps its velocity along the body x axis.
        let last = run.truth.last().unwrap().state;
        let v_body = last.pose.rotation.inverse() * last.velocity;
        assert!(
            (v_body.norm() - 8.0).abs() < 2.5 && v_body.y.abs() < 1e-2 && v_body.z.abs() < 1e-2
        );
        assert!(last.pose.translation.norm() > 50.0);
        // As a log: written and read back byte for byte, the fixes back in place to 1e-6 m.
        let log = run.to_log([49.0, 8.4, 110.0], 10.0);
        let text = crate::io::inertial_log_text(&log);
        let back = crate::io::parse_inertial_log(&text, std::path::Path::new("run.log")).unwrap();
        let again = crate::io::inertial_log_text(&back);
        let differs = again.lines().zip(text.lines()).find(|(a, b)| a != b);
        assert!(again == text, "first difference: {differs:?}");
        assert_eq!((back.imu.len(), back.truth.len()), (2000, 101));
        for (fix, local) in run.gps.iter().zip(back.local_fixes()) {
            assert!((fix.position - local.position).norm() < 1e-6);
        }
        let other = simulate_inertial_run(&InertialRunConfig { seed: 2, ..config });
        assert_ne!(run.imu[0].accel, other.imu[0].accel);
    }
}
