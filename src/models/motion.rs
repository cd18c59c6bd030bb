//! Motion models (Probabilistic Robotics ch. 5): `x' = g(u, x)` with `G = ∂g/∂x`, the control
//! Jacobian and the control noise.

use nalgebra::{Matrix2, Matrix3, Matrix3x2, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::wrap_angle;

/// A velocity command `u = (v, ω)` held for `dt` seconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VelocityControl {
    /// Forward velocity (m/s).
    pub v: f64,
    /// Angular velocity (rad/s).
    pub omega: f64,
    /// Duration of the step (s).
    pub dt: f64,
}

/// Velocity-model noise `M = diag((α₁|v| + α₂|ω|)², (α₃|v| + α₄|ω|)²)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VelocityNoise {
    /// `α₁..α₄` of the formula above.
    pub alpha: [f64; 4],
}

impl VelocityNoise {
    /// `M` for control `u`.
    pub fn covariance(&self, u: &VelocityControl) -> Matrix2<f64> {
        let a = self.alpha;
        let sv = a[0] * u.v.abs() + a[1] * u.omega.abs();
        let sw = a[2] * u.v.abs() + a[3] * u.omega.abs();
        Matrix2::new(sv * sv, 0.0, 0.0, sw * sw)
    }
}

/// Velocity noise as white-noise densities, so that the answer does not depend on how time is
/// sliced: over a step of `Δt` seconds the average control's covariance is `M₁ / Δt` (with `M₁`
/// from [`VelocityNoise::covariance`] with these `α`, the variance of a one-second average) and
/// the floor adds `σ² Δt I`. Since the control Jacobian `V` is proportional to `Δt`,
/// `R = V (M₁/Δt) Vᵀ + σ² Δt I` grows linearly with `Δt`: k steps of `Δt/k` add up to one of `Δt`.
///
/// Units: `α₁`, `α₃` in √s, `α₂`, `α₄` in m·√s/rad and √s, `σ` in m/√s (and rad/√s).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VelocityNoiseDensity {
    /// `α₁..α₄` of the one-second covariance `M₁`.
    pub alpha: [f64; 4],
    /// The floor density `σ`.
    pub floor: f64,
}

impl VelocityNoiseDensity {
    /// The densities equivalent to per-step noise `noise` with floor `floor` at steps of `dt`:
    /// `α √dt` and `σ / √dt`.
    pub fn from_per_step(noise: &VelocityNoise, floor: f64, dt: f64) -> Self {
        let s = dt.sqrt();
        VelocityNoiseDensity {
            alpha: noise.alpha.map(|a| a * s),
            floor: floor / s,
        }
    }

    /// `R = V (M₁/Δt) Vᵀ + σ² Δt I` for control `u` with control Jacobian `v`.
    /// A step of zero duration has no noise.
    pub fn state_noise(&self, v: &Matrix3x2<f64>, u: &VelocityControl) -> Matrix3<f64> {
        if u.dt <= 0.0 {
            return Matrix3::zeros();
        }
        let m = VelocityNoise { alpha: self.alpha }.covariance(u) / u.dt;
        state_noise(v, &m, self.floor * u.dt.sqrt())
    }
}

/// Motion noise in state space, `R = V M Vᵀ + σ² I`: the control noise `M` mapped through the
/// control Jacobian `V`, plus an isotropic floor `σ` that keeps `R` positive definite.
pub fn state_noise<const C: usize>(
    v: &nalgebra::SMatrix<f64, 3, C>,
    m: &nalgebra::SMatrix<f64, C, C>,
    floor: f64,
) -> Matrix3<f64> {
    v * m * v.transpose() + Matrix3::identity() * (floor * floor)
}

/// `sin(h)/h` and its derivative, stable at h = 0.
fn sinc(h: f64) -> (f64, f64) {
    if h.abs() < 1e-4 {
        let h2 = h * h;
        (1.0 - h2 / 6.0 + h2 * h2 / 120.0, -h / 3.0 + h * h2 / 30.0)
    } else {
        let (s, c) = h.sin_cos();
        (s / h, (h * c - s) / (h * h))
    }
}

/// The velocity motion model (`sample_motion_model_velocity` without noise, Table 5.3):
/// `x' = x + v/ω (sin(θ + ωΔt) − sin θ)`, `y' = y + v/ω (cos θ − cos(θ + ωΔt))`, `θ' = θ + ωΔt`,
/// written as `Δx = vΔt cos(θ + ωΔt/2) sinc(ωΔt/2)` (and `sin` for Δy), which is exact and
/// has the straight-line limit `ω → 0` without a division by zero.
/// Returns `(x', G = ∂x'/∂x, V = ∂x'/∂(v, ω))`.
pub fn velocity_motion(
    x: &Vector3<f64>,
    u: &VelocityControl,
) -> (Vector3<f64>, Matrix3<f64>, Matrix3x2<f64>) {
    let h = u.omega * u.dt / 2.0;
    let (s, ds) = sinc(h);
    let (sn, c) = (x.z + h).sin_cos();
    let d = u.v * u.dt;
    let (dx, dy) = (d * c * s, d * sn * s);
    let next = Vector3::new(x.x + dx, x.y + dy, wrap_angle(x.z + u.omega * u.dt));
    let g = Matrix3::new(1.0, 0.0, -dy, 0.0, 1.0, dx, 0.0, 0.0, 1.0);
    // ∂/∂ω: h' = Δt/2 moves both the angle θ + h and sinc(h).
    let half = u.dt / 2.0;
    let v = Matrix3x2::new(
        u.dt * c * s,
        d * (-sn * half * s + c * ds * half),
        u.dt * sn * s,
        d * (c * half * s + sn * ds * half),
        0.0,
        u.dt,
    );
    (next, g, v)
}

/// An odometry reading `u = (δrot1, δtrans, δrot2)` (Table 5.5).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OdometryMotion {
    /// The rotation towards the direction of travel (rad).
    pub rot1: f64,
    /// The distance travelled (m).
    pub trans: f64,
    /// The rotation after the translation (rad).
    pub rot2: f64,
}

/// Odometry noise parameters α₁..α₄ (variances as in the EKF form of the model).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OdometryNoise {
    /// `α₁..α₄`.
    pub alpha: [f64; 4],
}

/// Below this translation the heading of the motion is undefined and δrot1 is taken as 0.
const MIN_TRANSLATION: f64 = 1e-9;

impl OdometryMotion {
    /// The reading that moves `from` to `to`: `δtrans = ‖t' − t‖`,
    /// `δrot1 = atan2(y' − y, x' − x) − θ`, `δrot2 = θ' − θ − δrot1`.
    pub fn between(from: &Vector3<f64>, to: &Vector3<f64>) -> Self {
        let (dx, dy) = (to.x - from.x, to.y - from.y);
        let trans = (dx * dx + dy * dy).sqrt();
        let rot1 = if trans < MIN_TRANSLATION {
            0.0
        } else {
            wrap_angle(dy.atan2(dx) - from.z)
        };
        OdometryMotion {
            rot1,
            trans,
            rot2: wrap_angle(to.z - from.z - rot1),
        }
    }

    /// Jacobians of [`OdometryMotion::between`] with respect to `from` and `to` (rows: rot1,
    /// trans, rot2). At zero translation the rot1 row is zero, like the value.
    pub fn between_jacobians(
        from: &Vector3<f64>,
        to: &Vector3<f64>,
    ) -> (Matrix3<f64>, Matrix3<f64>) {
        let (dx, dy) = (to.x - from.x, to.y - from.y);
        let q = dx * dx + dy * dy;
        let r = q.sqrt();
        if r < MIN_TRANSLATION {
            return (
                Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0),
                Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
            );
        }
        let j_from = Matrix3::new(
            dy / q,
            -dx / q,
            -1.0,
            -dx / r,
            -dy / r,
            0.0,
            -dy / q,
            dx / q,
            0.0,
        );
        let j_to = Matrix3::new(
            -dy / q,
            dx / q,
            0.0,
            dx / r,
            dy / r,
            0.0,
            dy / q,
            -dx / q,
            1.0,
        );
        (j_from, j_to)
    }

    /// `[δrot1, δtrans, δrot2]`.
    pub fn as_vector(&self) -> Vector3<f64> {
        Vector3::new(self.rot1, self.trans, self.rot2)
    }
}

impl OdometryNoise {
    /// `M = diag(α₁δr1² + α₂δt², α₃δt² + α₄(δr1² + δr2²), α₁δr2² + α₂δt²)`.
    pub fn covariance(&self, u: &OdometryMotion) -> Matrix3<f64> {
        let a = self.alpha;
        let (r1, t, r2) = (u.rot1 * u.rot1, u.trans * u.trans, u.rot2 * u.rot2);
        Matrix3::from_diagonal(&Vector3::new(
            a[0] * r1 + a[1] * t,
            a[2] * t + a[3] * (r1 + r2),
            a[0] * r2 + a[1] * t,
        ))
    }
}

/// The odometry motion model: `x' = x + δtrans cos(θ + δrot1)`, `y' = y + δtrans sin(θ + δrot1)`,
/// `θ' = θ + δrot1 + δrot2`. Returns `(x', G = ∂x'/∂x, V = ∂x'/∂u)`.
pub fn odometry_motion(
    x: &Vector3<f64>,
    u: &OdometryMotion,
) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let (s, c) = (x.z + u.rot1).sin_cos();
    let next = Vector3::new(
        x.x + u.trans * c,
        x.y + u.trans * s,
        wrap_angle(x.z + u.rot1 + u.rot2),
    );
    let g = Matrix3::new(1.0, 0.0, -u.trans * s, 0.0, 1.0, u.trans * c, 0.0, 0.0, 1.0);
    let v = Matrix3::new(-u.trans * s, c, 0.0, u.trans * c, s, 0.0, 1.0, 0.0, 1.0);
    (next, g, v)
}

/// A differential-drive robot: wheel base `b` and the wheel-travel noise factors `k_r`, `k_l`
/// (Siegwart & Nourbakhsh, *Introduction to Autonomous Mobile Robots*, §5.2.4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DifferentialDrive {
    /// Wheel base `b` (m).
    pub wheel_base: f64,
    /// Right wheel's noise factor `k_r`.
    pub k_right: f64,
    /// Left wheel's noise factor `k_l`.
    pub k_left: f64,
}

/// Dead reckoning from wheel travels `(Δs_r, Δs_l)`: `Δs = (Δs_r + Δs_l)/2`,
/// `Δθ = (Δs_r − Δs_l)/b`, `x' = x + Δs cos(θ + Δθ/2)`, `y' = y + Δs sin(θ + Δθ/2)`, `θ' = θ + Δθ`,
/// and the covariance by the error propagation law
/// `Σ' = F_p Σ F_pᵀ + F_Δ diag(k_r|Δs_r|, k_l|Δs_l|) F_Δᵀ`.
pub fn differential_drive(
    robot: &DifferentialDrive,
    x: &Vector3<f64>,
    covariance: &Matrix3<f64>,
    ds_right: f64,
    ds_left: f64,
) -> (Vector3<f64>, Matrix3<f64>) {
    let b = robot.wheel_base;
    let ds = (ds_right + ds_left) / 2.0;
    let dth = (ds_right - ds_left) / b;
    let (s, c) = (x.z + dth / 2.0).sin_cos();
    let next = Vector3::new(x.x + ds * c, x.y + ds * s, wrap_angle(x.z + dth));
    let f_p = Matrix3::new(1.0, 0.0, -ds * s, 0.0, 1.0, ds * c, 0.0, 0.0, 1.0);
    let k = ds / (2.0 * b);
    let f_d = Matrix3x2::new(
        0.5 * c - k * s,
        0.5 * c + k * s,
        0.5 * s + k * c,
        0.5 * s - k * c,
        1.0 / b,
        -1.0 / b,
    );
    let wheel = Matrix2::new(
        robot.k_right * ds_right.abs(),
        0.0,
        0.0,
        robot.k_left * ds_left.abs(),
    );
    (
        next,
        f_p * covariance * f_p.transpose() + f_d * wheel * f_d.transpose(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const H: f64 = 1e-6;

    fn fd_columns<const C: usize>(
        f: impl Fn(&nalgebra::SVector<f64, C>) -> Vector3<f64>,
        at: &nalgebra::SVector<f64, C>,
    ) -> nalgebra::SMatrix<f64, 3, C> {
        let mut j = nalgebra::SMatrix::<f64, 3, C>::zeros();
        for k in 0..C {
            let mut d = nalgebra::SVector::<f64, C>::zeros();
            d[k] = H;
            let mut col = (f(&(at + d)) - f(&(at - d))) / (2.0 * H);
            col.z = wrap_angle(col.z * 2.0 * H) / (2.0 * H);
            j.set_column(k, &col);
        }
        j
    }

    proptest! {
        #[test]
        fn velocity_jacobians_match_finite_differences(x in -5.0..5.0f64, y in -5.0..5.0f64, th in -3.0..3.0f64, v in -2.0..2.0f64,
                                                       w in prop_oneof![-2.0..2.0f64, -1e-7..1e-7f64]) {
            let s = Vector3::new(x, y, th);
            let u = VelocityControl { v, omega: w, dt: 0.1 };
            let (_, g, vj) = velocity_motion(&s, &u);
            let g_num = fd_columns(|p: &Vector3<f64>| velocity_motion(p, &u).0, &s);
            let v_num = fd_columns(|c: &nalgebra::Vector2<f64>| velocity_motion(&s, &VelocityControl { v: c.x, omega: c.y, dt: 0.1 }).0, &nalgebra::Vector2::new(v, w));
            prop_assert!((g - g_num).norm() < 1e-7, "{g} {g_num}");
            prop_assert!((vj - v_num).norm() < 1e-7, "{vj} {v_num}");
        }

        #[test]
        fn odometry_jacobians_match_finite_differences(x in -5.0..5.0f64, th in -3.0..3.0f64, r1 in -1.0..1.0f64, t in 0.1..2.0f64, r2 in -1.0..1.0f64) {
            let s = Vector3::new(x, 0.5, th);
            let u = OdometryMotion { rot1: r1, trans: t, rot2: r2 };
            let (next, g, vj) = odometry_motion(&s, &u);
            prop_assert!((g - fd_columns(|p: &Vector3<f64>| odometry_motion(p, &u).0, &s)).norm() < 1e-7);
            let v_num = fd_columns(|c: &Vector3<f64>| odometry_motion(&s, &OdometryMotion { rot1: c.x, trans: c.y, rot2: c.z }).0, &u.as_vector());
            prop_assert!((vj - v_num).norm() < 1e-7);
            // between() inverts the model, and its Jacobians match too.
            let back = OdometryMotion::between(&s, &next);
            prop_assert!((back.as_vector() - u.as_vector()).norm() < 1e-9);
            let (jf, jt) = OdometryMotion::between_jacobians(&s, &next);
            prop_assert!((jf - fd_columns(|p: &Vector3<f64>| OdometryMotion::between(p, &next).as_vector(), &s)).norm() < 1e-6);
            prop_assert!((jt - fd_columns(|p: &Vector3<f64>| OdometryMotion::between(&s, p).as_vector(), &next)).norm() < 1e-6);
        }
    }

    #[test]
    fn straight_line_limit_and_full_circle() {
        let (p, _, _) = velocity_motion(
            &Vector3::zeros(),
            &VelocityControl {
                v: 1.0,
                omega: 0.0,
                dt: 2.0,
            },
        );
        assert!((p - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-15);
        // Quarter circle of radius 1: v = 1, ω = 1, t = π/2 ends at (1, 1, π/2).
        let (p, _, _) = velocity_motion(
            &Vector3::zeros(),
            &VelocityControl {
                v: 1.0,
                omega: 1.0,
                dt: std::f64::consts::FRAC_PI_2,
            },
        );
        assert!((p - Vector3::new(1.0, 1.0, std::f64::consts::FRAC_PI_2)).norm() < 1e-12);
    }

    #[test]
    fn differential_drive_propagates_wheel_noise() {
        let robot = DifferentialDrive {
            wheel_base: 0.5,
            k_right: 0.01,
            k_left: 0.01,
        };
        let (p, cov) = differential_drive(&robot, &Vector3::zeros(), &Matrix3::zeros(), 1.0, 1.0);
        assert!((p - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
        // Equal wheel noise on a straight line: along-track variance (k/4)(|Δs_r|+|Δs_l|) = 0.005,
        // heading variance (k_r + k_l)/b² = 0.08.
        assert!(
            (cov[(0, 0)] - 0.005).abs() < 1e-15 && (cov[(2, 2)] - 0.08).abs() < 1e-12,
            "{cov}"
        );
        assert!(cov.symmetric_eigenvalues().iter().all(|&l| l >= -1e-15));
    }
}
