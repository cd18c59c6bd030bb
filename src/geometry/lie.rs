//! The [`LieGroup`] trait: what generic factors need of a group of variables.
//!
//! Perturbations act on the right, `x ⊞ δ = x · Exp(δ)`, and the adjoint moves a tangent
//! vector across: `x · Exp(δ) · x⁻¹ = Exp(Ad(x) δ)`. Implemented for SO(2) ([`SO2`]), SE(2)
//! ([`SE2`]), SO(3) (`UnitQuaternion<f64>`), SE(3) ([`SE3`]) and the vector groups ℝ² and ℝ³
//! (`Vector2<f64>`, `Vector3<f64>`: composition is addition, the adjoint the identity).

use std::fmt::Debug;
use std::ops::{Mul, Neg};

use nalgebra::{
    Matrix1, Matrix2, Matrix3, Matrix6, UnitQuaternion, Vector1, Vector2, Vector3, Vector6,
};

use super::{SE2, SE3, SO2, so3};

/// A matrix Lie group with its exponential map and adjoint.
pub trait LieGroup: Copy + Debug + PartialEq + Send + Sync + 'static {
    /// Dimension of the tangent space.
    const DIM: usize;
    /// A tangent vector (length [`LieGroup::DIM`]).
    type Tangent: Copy + Debug + Send + Sync;
    /// A DIM × DIM matrix (Jacobians, adjoints, information).
    type Matrix: Copy
        + Debug
        + Send
        + Sync
        + Mul<Output = Self::Matrix>
        + Neg<Output = Self::Matrix>;

    /// The identity element.
    fn identity() -> Self;
    /// `self · other`.
    fn compose(&self, other: &Self) -> Self;
    /// `self⁻¹`.
    fn inverse(&self) -> Self;
    /// `Exp(ξ)`.
    fn exp(xi: &Self::Tangent) -> Self;
    /// `Log(self)`.
    fn log(&self) -> Self::Tangent;
    /// `Ad(self)`, with `self · Exp(δ) · self⁻¹ = Exp(Ad(self) δ)`.
    fn adjoint(&self) -> Self::Matrix;
    /// A tangent vector's entries.
    fn tangent_slice(xi: &Self::Tangent) -> &[f64];
    /// A matrix's entries, column-major.
    fn matrix_slice(m: &Self::Matrix) -> &[f64];

    /// `self⁻¹ · other`.
    fn between(&self, other: &Self) -> Self {
        self.inverse().compose(other)
    }

    /// `Ad(self⁻¹)`.
    fn inverse_adjoint(&self) -> Self::Matrix {
        self.inverse().adjoint()
    }
}

impl LieGroup for SO2 {
    const DIM: usize = 1;
    type Tangent = Vector1<f64>;
    type Matrix = Matrix1<f64>;
    fn identity() -> Self {
        SO2::new(0.0)
    }
    fn compose(&self, other: &Self) -> Self {
        SO2::compose(self, other)
    }
    fn inverse(&self) -> Self {
        SO2::inverse(self)
    }
    fn exp(xi: &Vector1<f64>) -> Self {
        SO2::exp(xi.x)
    }
    fn log(&self) -> Vector1<f64> {
        Vector1::new(SO2::log(self))
    }
    fn adjoint(&self) -> Matrix1<f64> {
        Matrix1::identity()
    }
    fn tangent_slice(xi: &Vector1<f64>) -> &[f64] {
        xi.as_slice()
    }
    fn matrix_slice(m: &Matrix1<f64>) -> &[f64] {
        m.as_slice()
    }
}

impl LieGroup for SE2 {
    const DIM: usize = 3;
    type Tangent = Vector3<f64>;
    type Matrix = Matrix3<f64>;
    fn identity() -> Self {
        SE2::identity()
    }
    fn compose(&self, other: &Self) -> Self {
        SE2::compose(self, other)
    }
    fn inverse(&self) -> Self {
        SE2::inverse(self)
    }
    fn exp(xi: &Vector3<f64>) -> Self {
        SE2::exp(xi)
    }
    fn log(&self) -> Vector3<f64> {
        SE2::log(self)
    }
    fn adjoint(&self) -> Matrix3<f64> {
        SE2::adjoint(self)
    }
    fn tangent_slice(xi: &Vector3<f64>) -> &[f64] {
        xi.as_slice()
    }
    fn matrix_slice(m: &Matrix3<f64>) -> &[f64] {
        m.as_slice()
    }
    fn between(&self, other: &Self) -> Self {
        SE2::between(self, other)
    }
    fn inverse_adjoint(&self) -> Matrix3<f64> {
        SE2::inverse_adjoint(self)
    }
}

impl LieGroup for UnitQuaternion<f64> {
    const DIM: usize = 3;
    type Tangent = Vector3<f64>;
    type Matrix = Matrix3<f64>;
    fn identity() -> Self {
        UnitQuaternion::identity()
    }
    fn compose(&self, other: &Self) -> Self {
        self * other
    }
    fn inverse(&self) -> Self {
        UnitQuaternion::inverse(self)
    }
    fn exp(xi: &Vector3<f64>) -> Self {
        so3::exp(xi)
    }
    fn log(&self) -> Vector3<f64> {
        so3::log(self)
    }
    fn adjoint(&self) -> Matrix3<f64> {
        self.to_rotation_matrix().into_inner()
    }
    fn tangent_slice(xi: &Vector3<f64>) -> &[f64] {
        xi.as_slice()
    }
    fn matrix_slice(m: &Matrix3<f64>) -> &[f64] {
        m.as_slice()
    }
}

impl LieGroup for SE3 {
    const DIM: usize = 6;
    type Tangent = Vector6<f64>;
    type Matrix = Matrix6<f64>;
    fn identity() -> Self {
        SE3::identity()
    }
    fn compose(&self, other: &Self) -> Self {
        SE3::compose(self, other)
    }
    fn inverse(&self) -> Self {
        SE3::inverse(self)
    }
    fn exp(xi: &Vector6<f64>) -> Self {
        SE3::exp(xi)
    }
    fn log(&self) -> Vector6<f64> {
        SE3::log(self)
    }
    fn adjoint(&self) -> Matrix6<f64> {
        SE3::adjoint(self)
    }
    fn tangent_slice(xi: &Vector6<f64>) -> &[f64] {
        xi.as_slice()
    }
    fn matrix_slice(m: &Matrix6<f64>) -> &[f64] {
        m.as_slice()
    }
    fn between(&self, other: &Self) -> Self {
        SE3::between(self, other)
    }
}

/// ℝⁿ as a group under addition.
macro_rules! vector_group {
    ($vector:ident, $matrix:ident, $dim:expr) => {
        impl LieGroup for $vector<f64> {
            const DIM: usize = $dim;
            type Tangent = $vector<f64>;
            type Matrix = $matrix<f64>;
            fn identity() -> Self {
                $vector::zeros()
            }
            fn compose(&self, other: &Self) -> Self {
                self + other
            }
            fn inverse(&self) -> Self {
                -self
            }
            fn exp(xi: &Self) -> Self {
                *xi
            }
            fn log(&self) -> Self {
                *self
            }
            fn adjoint(&self) -> $matrix<f64> {
                $matrix::identity()
            }
            fn tangent_slice(xi: &Self) -> &[f64] {
                xi.as_slice()
            }
            fn matrix_slice(m: &$matrix<f64>) -> &[f64] {
                m.as_slice()
            }
        }
    };
}

vector_group!(Vector2, Matrix2, 2);
vector_group!(Vector3, Matrix3, 3);

#[cfg(test)]
mod tests {
    use super::*;

    /// `Exp(Log x) = x`, `x x⁻¹ = e`, and the adjoint's defining identity, by the group's
    /// own operations only.
    fn check<G: LieGroup>(x: G, delta: G::Tangent, close: impl Fn(&G, &G) -> bool) {
        assert!(close(&G::exp(&x.log()), &x), "{x:?}");
        assert!(close(&x.compose(&x.inverse()), &G::identity()));
        assert!(close(
            &x.between(&x.compose(&G::exp(&delta))),
            &G::exp(&delta)
        ));
        // x Exp(δ) x⁻¹ = Exp(Ad(x) δ), with Ad applied through its column-major entries.
        let ad = G::matrix_slice(&x.adjoint()).to_vec();
        let d = G::tangent_slice(&delta);
        let moved: Vec<f64> = (0..G::DIM)
            .map(|r| (0..G::DIM).map(|c| ad[c * G::DIM + r] * d[c]).sum())
            .collect();
        let lhs = x.compose(&G::exp(&delta)).compose(&x.inverse());
        let rhs_log = lhs.log();
        let got = G::tangent_slice(&rhs_log);
        for (a, b) in got.iter().zip(&moved) {
            assert!((a - b).abs() < 1e-9, "{x:?}: {got:?} vs {moved:?}");
        }
    }

    #[test]
    fn every_group_satisfies_the_group_and_adjoint_identities() {
        check(SO2::new(2.5), Vector1::new(0.3), |a, b| {
            (a.angle() - b.angle()).abs() < 1e-12
        });
        check(
            SE2::new(1.0, -2.0, 2.9),
            Vector3::new(0.2, -0.1, 0.4),
            |a, b| (a.to_vector() - b.to_vector()).norm() < 1e-12,
        );
        let q = so3::exp(&Vector3::new(0.3, -1.1, 0.7));
        check(q, Vector3::new(0.1, 0.2, -0.3), |a, b| {
            a.angle_to(b) < 1e-12
        });
        let x = SE3::new(q, Vector3::new(1.0, 2.0, -3.0));
        check(x, Vector6::new(0.1, -0.2, 0.3, 0.05, 0.1, -0.2), |a, b| {
            (a.log() - b.log()).norm() < 1e-9 || a.between(b).log().norm() < 1e-9
        });
        check(Vector2::new(1.0, 2.0), Vector2::new(-0.5, 0.25), |a, b| {
            (a - b).norm() < 1e-12
        });
        check(
            Vector3::new(1.0, 2.0, 3.0),
            Vector3::new(0.5, 0.0, -1.0),
            |a, b| (a - b).norm() < 1e-12,
        );
    }
}
