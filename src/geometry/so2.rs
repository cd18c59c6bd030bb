//! SO(2): planar rotations, stored as an angle.

use nalgebra::{Matrix2, Vector2};

use super::wrap_angle;

/// A planar rotation `R(θ) = [[cos θ, -sin θ], [sin θ, cos θ]]`, θ kept in (-π, π].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SO2 {
    angle: f64,
}

impl SO2 {
    /// Rotation by `angle` radians (wrapped).
    pub fn new(angle: f64) -> Self {
        Self {
            angle: wrap_angle(angle),
        }
    }

    /// `Exp(θ)`: the same as [`SO2::new`]; the tangent space is the angle itself.
    pub fn exp(theta: f64) -> Self {
        Self::new(theta)
    }

    /// `Log(R) = θ ∈ (-π, π]`.
    pub fn log(&self) -> f64 {
        self.angle
    }

    /// θ in (-π, π].
    pub fn angle(&self) -> f64 {
        self.angle
    }

    /// `R(θ)`.
    pub fn matrix(&self) -> Matrix2<f64> {
        let (s, c) = self.angle.sin_cos();
        Matrix2::new(c, -s, s, c)
    }

    /// `self · other`.
    pub fn compose(&self, other: &SO2) -> SO2 {
        SO2::new(self.angle + other.angle)
    }

    /// `self⁻¹`.
    pub fn inverse(&self) -> SO2 {
        SO2::new(-self.angle)
    }

    /// `R p`.
    pub fn act(&self, p: &Vector2<f64>) -> Vector2<f64> {
        self.matrix() * p
    }
}

/// The generator `[1]ₓ = [[0, -1], [1, 0]]`, so that `d R(θ)/dθ = R(θ) [1]ₓ`.
pub fn generator() -> Matrix2<f64> {
    Matrix2::new(0.0, -1.0, 1.0, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_adds_angles_and_matrix_is_orthonormal() {
        let a = SO2::new(3.0);
        let b = SO2::new(0.5);
        let ab = a.compose(&b);
        assert!((ab.matrix() - a.matrix() * b.matrix()).norm() < 1e-14);
        assert!((a.matrix().transpose() * a.matrix() - Matrix2::identity()).norm() < 1e-14);
        assert!((a.compose(&a.inverse()).angle()).abs() < 1e-15);
    }
}
