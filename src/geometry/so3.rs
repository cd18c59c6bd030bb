//! SO(3) helpers on nalgebra's `UnitQuaternion`: hat, Exp/Log and their Jacobians.
//!
//! Tangent vectors are rotation vectors `φ = θ a` (axis `a`, angle `θ = |φ|`).

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Below this angle series expansions replace the closed forms.
const SMALL_ANGLE: f64 = 1e-5;

/// `[v]ₓ`, the skew-symmetric matrix with `[v]ₓ w = v × w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// `Exp(φ)`: the rotation by `|φ|` about `φ/|φ|`.
pub fn exp(phi: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*phi)
}

/// `Log(q)`: the rotation vector with angle in [0, π], from either sign of `q`.
pub fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = canonical(q);
    let v = q.imag();
    let n = v.norm();
    let w = q.w;
    // θ = 2 atan2(|v|, w); φ = θ v/|v|.  Near θ = 0, 2 atan2(n, w)/n ≈ (2/w)(1 - n²/(3w²)).
    let scale = if n < SMALL_ANGLE {
        2.0 / w * (1.0 - n * n / (3.0 * w * w))
    } else {
        2.0 * n.atan2(w) / n
    };
    v * scale
}

/// The representative of `±q` with non-negative scalar part (g2o's convention).
pub fn canonical(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        *q
    }
}

/// Right Jacobian `Jr(φ) = I - (1 - cos θ)/θ² [φ]ₓ + (θ - sin θ)/θ³ [φ]ₓ²`.
pub fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = phi.norm_squared();
    let th = t2.sqrt();
    let (a, b) = if th < SMALL_ANGLE {
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        ((1.0 - th.cos()) / t2, (th - th.sin()) / (t2 * th))
    };
    let w = hat(phi);
    Matrix3::identity() - w * a + w * w * b
}

/// `Jr(φ)⁻¹ = I + ½[φ]ₓ + (1/θ² − (1 + cos θ)/(2θ sin θ)) [φ]ₓ²`, evaluated as
/// `1/θ² − 1/(2θ tan(θ/2))`, which stays accurate up to θ = π.
pub fn right_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = phi.norm_squared();
    let th = t2.sqrt();
    let c = if th < SMALL_ANGLE {
        1.0 / 12.0 + t2 / 720.0
    } else {
        1.0 / t2 - 1.0 / (2.0 * th * (th / 2.0).tan())
    };
    let w = hat(phi);
    Matrix3::identity() + w * 0.5 + w * w * c
}

/// A unit quaternion from raw `(qx, qy, qz, qw)`; `None` if the norm is zero or not finite.
pub fn quaternion_from_xyzw(x: f64, y: f64, z: f64, w: f64) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(w, x, y, z);
    let n = q.norm();
    if !n.is_finite() || n < 1e-12 {
        None
    } else {
        Some(UnitQuaternion::new_normalize(q))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{numeric_right_derivative_so3, random_rotation};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn exp_log_round_trip(q in random_rotation()) {
            let back = exp(&log(&q));
            prop_assert!(back.angle_to(&q) < 1e-9);
        }

        #[test]
        fn log_jacobian_matches_finite_differences(q in random_rotation()) {
            prop_assume!(q.angle() < std::f64::consts::PI - 1e-3); // Log is not smooth at θ = π
            let analytic = right_jacobian_inverse(&log(&q));
            let numeric = numeric_right_derivative_so3(&q, log);
            prop_assert!((analytic - numeric).norm() < 1e-6, "{analytic} vs {numeric}");
        }

        #[test]
        fn right_jacobian_is_inverse_of_its_inverse(q in random_rotation()) {
            let phi = log(&q);
            let p = right_jacobian(&phi) * right_jacobian_inverse(&phi);
            prop_assert!((p - Matrix3::identity()).norm() < 1e-9);
        }
    }
}
