//! SE(3): rigid motions `T = (R, t)` with `R` a unit quaternion, acting as `T p = R p + t`.
//!
//! Tangent order is `ξ = [ρ, φ]` (translation part, then rotation vector), matching the
//! `(t, q_xyz)` order of g2o's `EDGE_SE3:QUAT` information matrices. GTSAM orders its Pose3
//! tangent `[φ, ρ]`; `io` maps between the two explicitly where it matters.
//! `Exp(ξ) = (Exp(φ), V(φ) ρ)` with `V(φ) = Jl(φ) = I + (1 - cos θ)/θ² [φ]ₓ + (θ - sin θ)/θ³ [φ]ₓ²`.

use nalgebra::{Matrix3, Matrix6, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::so3::{self, hat};

/// A 3D pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SE3 {
    /// Rotation.
    pub rotation: UnitQuaternion<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
}

const SMALL_ANGLE: f64 = 1e-5;

/// Splits a tangent vector into `(ρ, φ)`.
fn split(xi: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (
        xi.fixed_rows::<3>(0).into_owned(),
        xi.fixed_rows::<3>(3).into_owned(),
    )
}

fn join(rho: &Vector3<f64>, phi: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z)
}

/// Barfoot's `Q(ρ, φ)`, the upper-right block of the SE(3) left Jacobian `Jl(ξ)`:
/// `Q = ½[ρ] + c₁([φ][ρ] + [ρ][φ] + [φ][ρ][φ]) + c₂([φ]²[ρ] + [ρ][φ]² − 3[φ][ρ][φ])
///      + c₃([φ][ρ][φ]² + [φ]²[ρ][φ])`,
/// `c₁ = (θ − sin θ)/θ³`, `c₂ = (θ² + 2cos θ − 2)/(2θ⁴)`, `c₃ = (2θ − 3 sin θ + θ cos θ)/(2θ⁵)`.
fn q_block(rho: &Vector3<f64>, phi: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = phi.norm_squared();
    let th = t2.sqrt();
    let (c1, c2, c3) = if th < SMALL_ANGLE {
        (
            1.0 / 6.0 - t2 / 120.0,
            1.0 / 24.0 - t2 / 720.0,
            1.0 / 120.0 - t2 / 2520.0,
        )
    } else {
        let (s, c) = th.sin_cos();
        (
            (th - s) / (t2 * th),
            (t2 + 2.0 * c - 2.0) / (2.0 * t2 * t2),
            (2.0 * th - 3.0 * s + th * c) / (2.0 * t2 * t2 * th),
        )
    };
    let p = hat(phi);
    let r = hat(rho);
    let prp = p * r * p;
    r * 0.5
        + (p * r + r * p + prp) * c1
        + (p * p * r + r * p * p - prp * 3.0) * c2
        + (prp * p + p * prp) * c3
}

impl SE3 {
    /// The pose `(R, t)`.
    pub fn new(rotation: UnitQuaternion<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// The identity pose.
    pub fn identity() -> Self {
        Self::new(UnitQuaternion::identity(), Vector3::zeros())
    }

    /// `R` as a matrix.
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.rotation.to_rotation_matrix().into_inner()
    }

    /// `self · other`.
    pub fn compose(&self, other: &SE3) -> SE3 {
        SE3::new(
            self.rotation * other.rotation,
            self.translation + self.rotation * other.translation,
        )
    }

    /// `self⁻¹ = (Rᵀ, -Rᵀ t)`.
    pub fn inverse(&self) -> SE3 {
        let r = self.rotation.inverse();
        SE3::new(r, -(r * self.translation))
    }

    /// `self⁻¹ · other`.
    pub fn between(&self, other: &SE3) -> SE3 {
        let r = self.rotation.inverse();
        SE3::new(
            r * other.rotation,
            r * (other.translation - self.translation),
        )
    }

    /// `T p = R p + t`.
    pub fn act(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// `Exp(ξ) = (Exp(φ), V(φ) ρ)`.
    pub fn exp(xi: &Vector6<f64>) -> SE3 {
        let (rho, phi) = split(xi);
        // V(φ) = Jl(φ) = Jr(-φ).
        SE3::new(so3::exp(&phi), so3::right_jacobian(&-phi) * rho)
    }

    /// `Log(T) = [V(φ)⁻¹ t, φ]` with `φ = Log(R)`.
    pub fn log(&self) -> Vector6<f64> {
        let phi = so3::log(&self.rotation);
        join(
            &(so3::right_jacobian_inverse(&-phi) * self.translation),
            &phi,
        )
    }

    /// `x ⊞ δ = x · Exp(δ)`.
    pub fn retract(&self, delta: &Vector6<f64>) -> SE3 {
        self.compose(&SE3::exp(delta))
    }

    /// `Ad(T) = [[R, [t]ₓ R], [0, R]]` for the `[ρ, φ]` order.
    pub fn adjoint(&self) -> Matrix6<f64> {
        let r = self.rotation_matrix();
        let mut ad = Matrix6::zeros();
        ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(hat(&self.translation) * r));
        ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        ad
    }

    /// Right Jacobian `Jr(ξ) = Jl(-ξ) = [[Jr(φ), Q(-ρ, -φ)], [0, Jr(φ)]]`.
    pub fn right_jacobian(xi: &Vector6<f64>) -> Matrix6<f64> {
        let (rho, phi) = split(xi);
        let jr = so3::right_jacobian(&phi);
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&jr);
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&q_block(&-rho, &-phi));
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&jr);
        j
    }

    /// `Jr(ξ)⁻¹ = [[Jr⁻¹, -Jr⁻¹ Q Jr⁻¹], [0, Jr⁻¹]]`: `Log(T Exp(δ)) ≈ Log(T) + Jr⁻¹(Log T) δ`.
    pub fn right_jacobian_inverse(xi: &Vector6<f64>) -> Matrix6<f64> {
        let (rho, phi) = split(xi);
        let jr_inv = so3::right_jacobian_inverse(&phi);
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&jr_inv);
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-(jr_inv * q_block(&-rho, &-phi) * jr_inv)));
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&jr_inv);
        j
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{numeric_right_derivative_se3, random_se3};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn exp_log_round_trip(t in random_se3()) {
            prop_assume!(t.rotation.angle() < std::f64::consts::PI - 1e-3);
            let back = SE3::exp(&t.log());
            prop_assert!(back.rotation.angle_to(&t.rotation) < 1e-9);
            prop_assert!((back.translation - t.translation).norm() < 1e-8);
        }

        #[test]
        fn log_jacobian_matches_finite_differences(t in random_se3()) {
            prop_assume!(t.rotation.angle() < std::f64::consts::PI - 1e-3);
            let analytic = SE3::right_jacobian_inverse(&t.log());
            let numeric = numeric_right_derivative_se3(&t, |x| x.log());
            prop_assert!((analytic - numeric).norm() < 1e-5, "{analytic} vs {numeric}");
        }

        #[test]
        fn right_jacobian_matches_exp(x in proptest::array::uniform6(-1.5..1.5f64)) {
            let xi = Vector6::from_row_slice(&x);
            let jr = SE3::right_jacobian(&xi);
            let h = 1e-6;
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = h;
                let plus = SE3::exp(&xi).inverse().compose(&SE3::exp(&(xi + d))).log();
                let minus = SE3::exp(&xi).inverse().compose(&SE3::exp(&(xi - d))).log();
                let col = (plus - minus) / (2.0 * h);
                prop_assert!((col - jr.column(k)).norm() < 1e-6, "column {k}: {col} vs {}", jr.column(k));
            }
        }

        #[test]
        fn adjoint_moves_tangent_across(t in random_se3(), x in proptest::array::uniform6(-0.5..0.5f64)) {
            let xi = Vector6::from_row_slice(&x);
            let lhs = t.compose(&SE3::exp(&xi)).compose(&t.inverse());
            let rhs = SE3::exp(&(t.adjoint() * xi));
            prop_assert!(lhs.rotation.angle_to(&rhs.rotation) < 1e-9);
            prop_assert!((lhs.translation - rhs.translation).norm() < 1e-9);
        }
    }
}
