//! SE-Sync's chordal relative-pose cost, as a factor with identity information:
//! `F = κ‖Rⱼ − Rᵢ R̃‖²_F + τ‖tⱼ − tᵢ − Rᵢ t̃‖²` (no ½), residual
//! `r = [√κ vec(Rⱼ − Rᵢ R̃); √τ (tⱼ − tᵢ − Rᵢ t̃)]` (vec is column-major).
//!
//! Weights from a g2o information matrix, as SE-Sync's reader computes them:
//! 2D `κ = Ω_θθ`, `τ = 2 / tr(Ω_tt⁻¹)`; 3D `κ = 3 / (2 tr(Ω_rr⁻¹))`, `τ = 3 / tr(Ω_tt⁻¹)`.
//! Jacobians (right perturbations): `∂(Rᵢ R̃)/∂φᵢₖ = Rᵢ Gₖ R̃`, `∂tᵢ/∂ρᵢ = Rᵢ`,
//! `∂(Rᵢ t̃)/∂φᵢₖ = Rᵢ Gₖ t̃`, with `Gₖ` the k-th generator of so(d).

use nalgebra::{Matrix2, Matrix3, Matrix6, SMatrix, Vector2, Vector3};

use super::between::{expect_pose2, expect_pose3};
use crate::geometry::{SE2, SE3, so2, so3};
use crate::graph::{Factor, FactorError, Key, Variable};

/// `(κ, τ)` from a 2D information matrix `[x, y, θ]`; `None` if `Ω_tt` is singular.
pub fn sesync_weights_se2(information: &Matrix3<f64>) -> Option<(f64, f64)> {
    let tt = information
        .fixed_view::<2, 2>(0, 0)
        .into_owned()
        .try_inverse()?;
    Some((information[(2, 2)], 2.0 / tt.trace()))
}

/// `(κ, τ)` from a 3D information matrix `[t, r]`; `None` if a diagonal block is singular.
pub fn sesync_weights_se3(information: &Matrix6<f64>) -> Option<(f64, f64)> {
    let tt = information
        .fixed_view::<3, 3>(0, 0)
        .into_owned()
        .try_inverse()?;
    let rr = information
        .fixed_view::<3, 3>(3, 3)
        .into_owned()
        .try_inverse()?;
    Some((3.0 / (2.0 * rr.trace()), 3.0 / tt.trace()))
}

static IDENTITY_12: [f64; 144] = {
    let mut m = [0.0; 144];
    let mut k = 0;
    while k < 12 {
        m[k * 12 + k] = 1.0;
        k += 1;
    }
    m
};

static IDENTITY_6: [f64; 36] = {
    let mut m = [0.0; 36];
    let mut k = 0;
    while k < 6 {
        m[k * 6 + k] = 1.0;
        k += 1;
    }
    m
};

/// Chordal SE(2) relative-pose factor (6 residual rows).
#[derive(Clone, Debug)]
pub struct ChordalSE2 {
    keys: [Key; 2],
    rotation: Matrix2<f64>,
    translation: Vector2<f64>,
    sqrt_kappa: f64,
    sqrt_tau: f64,
}

impl ChordalSE2 {
    /// The chordal term of measurement `Z = (R̃, t̃)` between `i` and `j`, with SE-Sync's rotational weight `κ` and translational weight `τ`.
    pub fn new(i: Key, j: Key, measurement: SE2, kappa: f64, tau: f64) -> Self {
        Self {
            keys: [i, j],
            rotation: measurement.rotation(),
            translation: measurement.t,
            sqrt_kappa: kappa.sqrt(),
            sqrt_tau: tau.sqrt(),
        }
    }
}

impl Factor for ChordalSE2 {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        6
    }
    fn information(&self) -> &[f64] {
        &IDENTITY_6
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let (xi, xj) = (expect_pose2(vars, 0)?, expect_pose2(vars, 1)?);
        let ri = xi.rotation();
        let dr = (xj.rotation() - ri * self.rotation) * self.sqrt_kappa;
        let dt = (xj.t - xi.t - ri * self.translation) * self.sqrt_tau;
        r[..4].copy_from_slice(dr.as_slice());
        r[4..].copy_from_slice(dt.as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        self.residual(vars, r)?;
        let (xi, xj) = (expect_pose2(vars, 0)?, expect_pose2(vars, 1)?);
        let (ri, rj, g) = (xi.rotation(), xj.rotation(), so2::generator());
        let mut j = SMatrix::<f64, 6, 6>::zeros();
        let d_rot_i = -(ri * g * self.rotation) * self.sqrt_kappa;
        let d_rot_j = rj * g * self.sqrt_kappa;
        j.fixed_view_mut::<4, 1>(0, 2)
            .copy_from_slice(d_rot_i.as_slice());
        j.fixed_view_mut::<4, 1>(0, 5)
            .copy_from_slice(d_rot_j.as_slice());
        j.fixed_view_mut::<2, 2>(4, 0)
            .copy_from(&(-ri * self.sqrt_tau));
        j.fixed_view_mut::<2, 1>(4, 2)
            .copy_from(&(-(ri * g * self.translation) * self.sqrt_tau));
        j.fixed_view_mut::<2, 2>(4, 3)
            .copy_from(&(rj * self.sqrt_tau));
        jacobian.copy_from_slice(j.as_slice());
        Ok(())
    }
}

/// Chordal SE(3) relative-pose factor (12 residual rows).
#[derive(Clone, Debug)]
pub struct ChordalSE3 {
    keys: [Key; 2],
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    sqrt_kappa: f64,
    sqrt_tau: f64,
}

impl ChordalSE3 {
    /// The chordal term of measurement `Z = (R̃, t̃)` between `i` and `j`, with SE-Sync's rotational weight `κ` and translational weight `τ`.
    pub fn new(i: Key, j: Key, measurement: SE3, kappa: f64, tau: f64) -> Self {
        Self {
            keys: [i, j],
            rotation: measurement.rotation_matrix(),
            translation: measurement.translation,
            sqrt_kappa: kappa.sqrt(),
            sqrt_tau: tau.sqrt(),
        }
    }
}

impl Factor for ChordalSE3 {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        12
    }
    fn information(&self) -> &[f64] {
        &IDENTITY_12
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let (xi, xj) = (expect_pose3(vars, 0)?, expect_pose3(vars, 1)?);
        let ri = xi.rotation_matrix();
        let dr = (xj.rotation_matrix() - ri * self.rotation) * self.sqrt_kappa;
        let dt = (xj.translation - xi.translation - ri * self.translation) * self.sqrt_tau;
        r[..9].copy_from_slice(dr.as_slice());
        r[9..].copy_from_slice(dt.as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        self.residual(vars, r)?;
        let (xi, xj) = (expect_pose3(vars, 0)?, expect_pose3(vars, 1)?);
        let (ri, rj) = (xi.rotation_matrix(), xj.rotation_matrix());
        let mut j = SMatrix::<f64, 12, 12>::zeros();
        for k in 0..3 {
            let gk = so3::hat(&Vector3::ith(k, 1.0));
            let d_rot_i = -(ri * gk * self.rotation) * self.sqrt_kappa;
            let d_rot_j = rj * gk * self.sqrt_kappa;
            j.fixed_view_mut::<9, 1>(0, 3 + k)
                .copy_from_slice(d_rot_i.as_slice());
            j.fixed_view_mut::<9, 1>(0, 9 + k)
                .copy_from_slice(d_rot_j.as_slice());
            j.fixed_view_mut::<3, 1>(9, 3 + k)
                .copy_from(&(-(ri * gk * self.translation) * self.sqrt_tau));
        }
        j.fixed_view_mut::<3, 3>(9, 0)
            .copy_from(&(-ri * self.sqrt_tau));
        j.fixed_view_mut::<3, 3>(9, 6)
            .copy_from(&(rj * self.sqrt_tau));
        jacobian.copy_from_slice(j.as_slice());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::check_jacobians;
    use crate::test_support::{random_se2, random_se3};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn chordal_se2_jacobians(xi in random_se2(), xj in random_se2(), z in random_se2()) {
            let f = ChordalSE2::new(Key(0), Key(1), z, 3.0, 7.0);
            prop_assert!(check_jacobians(&f, &[Variable::Pose2(xi), Variable::Pose2(xj)]).unwrap().passes(1e-6));
        }

        #[test]
        fn chordal_se3_jacobians(xi in random_se3(), xj in random_se3(), z in random_se3()) {
            let f = ChordalSE3::new(Key(0), Key(1), z, 3.0, 7.0);
            prop_assert!(check_jacobians(&f, &[Variable::Pose3(xi), Variable::Pose3(xj)]).unwrap().passes(1e-6));
        }
    }

    #[test]
    fn weights_follow_sesync() {
        let info = Matrix3::new(4.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 9.0);
        let (k, t) = sesync_weights_se2(&info).unwrap();
        assert_eq!(k, 9.0);
        assert!((t - 2.0 / 1.25).abs() < 1e-15);
    }
}
