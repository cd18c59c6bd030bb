//! SE(2): planar rigid motions `T = (R(θ), t)`, acting as `T p = R p + t`.
//!
//! Tangent vectors are `ξ = [ρx, ρy, θ]`, `Exp(ξ) = (R(θ), V(θ) ρ)` with
//! `V(θ) = [[sin θ/θ, -(1 - cos θ)/θ], [(1 - cos θ)/θ, sin θ/θ]]`.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::wrap_angle;

/// A planar pose: translation `t` and heading `theta` ∈ (-π, π].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SE2 {
    /// Translation.
    pub t: Vector2<f64>,
    /// Heading in (-π, π].
    pub theta: f64,
}

/// Below this angle the series expansions of `V(θ)` and friends are used.
const SMALL_ANGLE: f64 = 1e-5;

/// `(sin θ/θ, (1 - cos θ)/θ)`, the two entries of `V(θ)`, stable near θ = 0.
fn v_coefficients(theta: f64) -> (f64, f64) {
    if theta.abs() < SMALL_ANGLE {
        let t2 = theta * theta;
        (1.0 - t2 / 6.0, theta / 2.0 - theta * t2 / 24.0)
    } else {
        (theta.sin() / theta, (1.0 - theta.cos()) / theta)
    }
}

/// `Ad(T) = [[R, (ty, -tx)ᵀ], [0, 1]]` of the pose with rotation matrix `r` and translation `t`.
fn adjoint_of(r: &Matrix2<f64>, t: &Vector2<f64>) -> Matrix3<f64> {
    Matrix3::new(
        r[(0, 0)],
        r[(0, 1)],
        t.y,
        r[(1, 0)],
        r[(1, 1)],
        -t.x,
        0.0,
        0.0,
        1.0,
    )
}

impl SE2 {
    /// The pose `(x, y, θ)`, θ wrapped.
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Self {
            t: Vector2::new(x, y),
            theta: wrap_angle(theta),
        }
    }

    /// The identity pose.
    pub fn identity() -> Self {
        Self::new(0.0, 0.0, 0.0)
    }

    /// `[x, y, θ]`, g2o's `toVector()`.
    pub fn to_vector(&self) -> Vector3<f64> {
        Vector3::new(self.t.x, self.t.y, self.theta)
    }

    /// The pose `[x, y, θ]`.
    pub fn from_vector(v: &Vector3<f64>) -> Self {
        Self::new(v.x, v.y, v.z)
    }

    /// `R(θ)`.
    pub fn rotation(&self) -> Matrix2<f64> {
        let (s, c) = self.theta.sin_cos();
        Matrix2::new(c, -s, s, c)
    }

    /// `self · other`.
    pub fn compose(&self, other: &SE2) -> SE2 {
        self.compose_rotated(&self.rotation(), other)
    }

    /// `self⁻¹ = (Rᵀ, -Rᵀ t)`.
    pub fn inverse(&self) -> SE2 {
        let rt = self.rotation().transpose();
        SE2 {
            t: -(rt * self.t),
            theta: wrap_angle(-self.theta),
        }
    }

    /// `self · other` with `rotation = R(θ)` of `self` given (computed once for a `self` that
    /// composes many times, such as a measurement): the value of [`SE2::compose`].
    pub fn compose_rotated(&self, rotation: &Matrix2<f64>, other: &SE2) -> SE2 {
        SE2 {
            t: self.t + rotation * other.t,
            theta: wrap_angle(self.theta + other.theta),
        }
    }

    /// `Ad(self⁻¹) = [[Rᵀ, J(−Rᵀt)], [0, 1]]` (with `J(v) = (v_y, −v_x)`): the value of
    /// `inverse().adjoint()` from one sine and cosine instead of two, as `R(−θ) = R(θ)ᵀ`.
    pub fn inverse_adjoint(&self) -> Matrix3<f64> {
        let rt = self.rotation().transpose();
        adjoint_of(&rt, &-(rt * self.t))
    }

    /// `self⁻¹ · other`: `other` expressed in the frame of `self`.
    pub fn between(&self, other: &SE2) -> SE2 {
        let rt = self.rotation().transpose();
        SE2 {
            t: rt * (other.t - self.t),
            theta: wrap_angle(other.theta - self.theta),
        }
    }

    /// `T p = R p + t`.
    pub fn act(&self, p: &Vector2<f64>) -> Vector2<f64> {
        self.rotation() * p + self.t
    }

    /// `Exp(ξ)` for `ξ = [ρx, ρy, θ]`.
    pub fn exp(xi: &Vector3<f64>) -> SE2 {
        let (a, b) = v_coefficients(xi.z);
        let v = Matrix2::new(a, -b, b, a);
        SE2 {
            t: v * xi.xy(),
            theta: wrap_angle(xi.z),
        }
    }

    /// `Log(T) = [V(θ)⁻¹ t, θ]`.
    pub fn log(&self) -> Vector3<f64> {
        let (a, b) = v_coefficients(self.theta);
        // V = [[a, -b], [b, a]] is a scaled rotation: V⁻¹ = [[a, b], [-b, a]] / (a² + b²).
        let det = a * a + b * b;
        let rho = Vector2::new(a * self.t.x + b * self.t.y, -b * self.t.x + a * self.t.y) / det;
        Vector3::new(rho.x, rho.y, self.theta)
    }

    /// `x ⊞ δ = x · Exp(δ)`.
    pub fn retract(&self, delta: &Vector3<f64>) -> SE2 {
        self.compose(&SE2::exp(delta))
    }

    /// `∂(x, y, θ)/∂δ` of `T ⊞ δ` at δ = 0: `blockdiag(R(θ), 1)` — how a tangent perturbation
    /// moves the pose's coordinates.
    pub fn coordinates_jacobian(&self) -> Matrix3<f64> {
        let r = self.rotation();
        Matrix3::new(
            r[(0, 0)],
            r[(0, 1)],
            0.0,
            r[(1, 0)],
            r[(1, 1)],
            0.0,
            0.0,
            0.0,
            1.0,
        )
    }

    /// The adjoint `Ad(T)`, with `T Exp(ξ) T⁻¹ = Exp(Ad(T) ξ)`: `[[R, (ty, -tx)ᵀ], [0, 1]]`.
    pub fn adjoint(&self) -> Matrix3<f64> {
        adjoint_of(&self.rotation(), &self.t)
    }

    /// Right Jacobian `Jr(ξ)`: `Exp(ξ + δ) ≈ Exp(ξ) Exp(Jr(ξ) δ)`.
    pub fn right_jacobian(xi: &Vector3<f64>) -> Matrix3<f64> {
        let (r1, r2, th) = (xi.x, xi.y, xi.z);
        let (a, b) = v_coefficients(th);
        // Third column: ((θ ρ1 − ρ2 + ρ2 cos θ − ρ1 sin θ)/θ², (ρ1 + θ ρ2 − ρ1 cos θ − ρ2 sin θ)/θ²).
        let (c1, c2) = if th.abs() < SMALL_ANGLE {
            (
                r1 * th / 6.0 - r2 / 2.0 + r2 * th * th / 24.0,
                r1 / 2.0 - r1 * th * th / 24.0 + r2 * th / 6.0,
            )
        } else {
            let (s, c) = th.sin_cos();
            (
                (th * r1 - r2 + r2 * c - r1 * s) / (th * th),
                (r1 + th * r2 - r1 * c - r2 * s) / (th * th),
            )
        };
        Matrix3::new(a, b, c1, -b, a, c2, 0.0, 0.0, 1.0)
    }

    /// `Jr(ξ)⁻¹`, the Jacobian of `Log` on the right: `Log(T Exp(δ)) ≈ Log(T) + Jr⁻¹(Log T) δ`.
    pub fn right_jacobian_inverse(xi: &Vector3<f64>) -> Matrix3<f64> {
        // Jr = [[A, c], [0, 1]] with A a scaled rotation: invert blockwise.
        let jr = Self::right_jacobian(xi);
        let a = jr.fixed_view::<2, 2>(0, 0).into_owned();
        let det = a[(0, 0)] * a[(0, 0)] + a[(0, 1)] * a[(0, 1)];
        let a_inv = a.transpose() / det;
        let c = a_inv * jr.fixed_view::<2, 1>(0, 2);
        Matrix3::new(
            a_inv[(0, 0)],
            a_inv[(0, 1)],
            -c.x,
            a_inv[(1, 0)],
            a_inv[(1, 1)],
            -c.y,
            0.0,
            0.0,
            1.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{numeric_right_derivative_se2, random_se2};
    use proptest::prelude::*;

    #[test]
    fn exp_log_round_trip_and_inverse() {
        for xi in [
            Vector3::new(1.0, -2.0, 0.3),
            Vector3::new(0.1, 0.2, 1e-9),
            Vector3::new(-3.0, 1.0, 3.1),
        ] {
            let t = SE2::exp(&xi);
            assert!((t.log() - xi).norm() < 1e-12, "{xi:?}");
            let id = t.compose(&t.inverse());
            assert!(id.to_vector().norm() < 1e-12);
        }
    }

    proptest! {
        #[test]
        fn log_jacobian_matches_finite_differences(t in random_se2()) {
            prop_assume!(t.theta.abs() < std::f64::consts::PI - 1e-3); // Log jumps where θ wraps
            let analytic = SE2::right_jacobian_inverse(&t.log());
            let numeric = numeric_right_derivative_se2(&t, |x| x.log());
            prop_assert!((analytic - numeric).norm() < 1e-6, "{analytic} vs {numeric}");
        }

        #[test]
        fn inverse_adjoint_is_the_adjoint_of_the_inverse(t in random_se2()) {
            prop_assert_eq!(t.inverse_adjoint(), t.inverse().adjoint());
            let r = t.rotation();
            let other = SE2::new(0.3, -1.2, 2.5);
            prop_assert_eq!(t.compose_rotated(&r, &other), t.compose(&other));
        }

        #[test]
        fn adjoint_moves_tangent_across(t in random_se2(), x in -1.0..1.0f64, y in -1.0..1.0f64, th in -1.0..1.0f64) {
            let xi = Vector3::new(x, y, th);
            let lhs = t.compose(&SE2::exp(&xi)).compose(&t.inverse());
            let rhs = SE2::exp(&(t.adjoint() * xi));
            prop_assert!((lhs.to_vector() - rhs.to_vector()).norm() < 1e-9);
        }
    }
}
