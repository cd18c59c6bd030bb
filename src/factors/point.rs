//! A landmark position observed in the robot frame (g2o `EDGE_SE2_XY`):
//! `r = Xᵢ⁻¹ l − z = Rᵀ (l − t) − z`.
//!
//! With `p = Rᵀ(l − t)` and the right perturbation `(ρ, φ)` of the pose,
//! `∂r/∂ρ = −I`, `∂r/∂φ = (p_y, −p_x)`, `∂r/∂l = Rᵀ`.

use nalgebra::{Matrix2, Matrix3, Matrix3x6, Matrix6, Vector2, Vector3};

use super::between::expect_pose2;
use crate::geometry::{SE3, so3};
use crate::graph::{Factor, FactorError, Key, Variable, VariableKind};

/// A 2D point `p` seen in the frame of an SE(2) pose (g2o `EDGE_SE2_XY`): `r = X⁻¹ p − z`.
#[derive(Clone, Debug)]
pub struct PointInPoseSE2 {
    keys: [Key; 2],
    measurement: Vector2<f64>,
    information: Matrix2<f64>,
}

impl PointInPoseSE2 {
    /// Point `point` measured at `measurement` in the frame of `pose`.
    pub fn new(
        pose: Key,
        point: Key,
        measurement: Vector2<f64>,
        information: Matrix2<f64>,
    ) -> Self {
        Self {
            keys: [pose, point],
            measurement,
            information,
        }
    }

    /// The measured position `z` of the point in the pose's frame.
    pub fn measurement(&self) -> &Vector2<f64> {
        &self.measurement
    }
}

fn point(vars: &[Variable], slot: usize) -> Result<Vector2<f64>, FactorError> {
    vars[slot]
        .as_point2()
        .copied()
        .ok_or(FactorError::WrongVariable {
            slot,
            expected: VariableKind::Point2,
            found: vars[slot].kind(),
        })
}

impl Factor for PointInPoseSE2 {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        2
    }
    fn information(&self) -> &[f64] {
        self.information.as_slice()
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let (x, l) = (expect_pose2(vars, 0)?, point(vars, 1)?);
        let e = x.rotation().transpose() * (l - x.t) - self.measurement;
        r.copy_from_slice(e.as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let (x, l) = (expect_pose2(vars, 0)?, point(vars, 1)?);
        let rt = x.rotation().transpose();
        let p = rt * (l - x.t);
        r.copy_from_slice((p - self.measurement).as_slice());
        // Column-major 2×5: [−I | (p_y, −p_x) | Rᵀ].
        jacobian[..6].copy_from_slice(&[-1.0, 0.0, 0.0, -1.0, p.y, -p.x]);
        jacobian[6..].copy_from_slice(rt.as_slice());
        Ok(())
    }
}

/// A prior on the position of a 2D pose (g2o `EDGE_PRIOR_SE2_XY`): `r = t − z`, so with the
/// right perturbation `∂r/∂ρ = R`, `∂r/∂φ = 0`.
#[derive(Clone, Debug)]
pub struct PositionPriorSE2 {
    keys: [Key; 1],
    measurement: Vector2<f64>,
    information: Matrix2<f64>,
}

impl PositionPriorSE2 {
    /// Pose `pose` measured at world position `measurement` (a GPS-like fix).
    pub fn new(pose: Key, measurement: Vector2<f64>, information: Matrix2<f64>) -> Self {
        Self {
            keys: [pose],
            measurement,
            information,
        }
    }

    /// The measured world position `z`.
    pub fn measurement(&self) -> &Vector2<f64> {
        &self.measurement
    }
}

impl Factor for PositionPriorSE2 {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        2
    }
    fn information(&self) -> &[f64] {
        self.information.as_slice()
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let x = expect_pose2(vars, 0)?;
        r.copy_from_slice((x.t - self.measurement).as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        self.residual(vars, r)?;
        let rot = expect_pose2(vars, 0)?.rotation();
        jacobian[..4].copy_from_slice(rot.as_slice());
        jacobian[4..].fill(0.0);
        Ok(())
    }
}

/// A 3D point observed by a sensor at offset `O` on an SE(3) pose (g2o `EDGE_SE3_TRACKXYZ`
/// with `PARAMS_SE3OFFSET`): `r = (X O)⁻¹ p − z`. With `T = X O`, `q = T⁻¹ p` and the right
/// perturbation `ε = (ρ, φ)` of `T`, `∂q/∂ρ = −I`, `∂q/∂φ = [q]ₓ`; the pose's perturbation
/// maps to `ε = Ad(O⁻¹) δ`, and `∂r/∂p = R_Tᵀ`.
#[derive(Clone, Debug)]
pub struct PointInPoseSE3 {
    keys: [Key; 2],
    measurement: Vector3<f64>,
    /// `O` and `Ad(O⁻¹)`; `None` for the identity offset (the sensor at the pose), where
    /// `T = X` and `ε = δ`.
    offset: Option<(SE3, Matrix6<f64>)>,
    information: Matrix3<f64>,
}

impl PointInPoseSE3 {
    /// Point `point` measured at `measurement` by a sensor at `offset` on `pose`.
    pub fn new(
        pose: Key,
        point: Key,
        measurement: Vector3<f64>,
        offset: SE3,
        information: Matrix3<f64>,
    ) -> Self {
        let identity = offset.translation == Vector3::zeros() && offset.rotation.angle() == 0.0;
        Self {
            keys: [pose, point],
            measurement,
            offset: (!identity).then(|| (offset, offset.inverse().adjoint())),
            information,
        }
    }

    /// `(T = X O, q = T⁻¹ p)`.
    fn local(&self, vars: &[Variable]) -> Result<(SE3, Vector3<f64>), FactorError> {
        let x = vars[0].as_pose3().ok_or(FactorError::WrongVariable {
            slot: 0,
            expected: VariableKind::Pose3,
            found: vars[0].kind(),
        })?;
        let p = vars[1].as_point3().ok_or(FactorError::WrongVariable {
            slot: 1,
            expected: VariableKind::Point3,
            found: vars[1].kind(),
        })?;
        let t = match &self.offset {
            Some((offset, _)) => x.compose(offset),
            None => *x,
        };
        let q = t.rotation.inverse_transform_vector(&(p - t.translation));
        Ok((t, q))
    }
}

impl Factor for PointInPoseSE3 {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        3
    }
    fn information(&self) -> &[f64] {
        self.information.as_slice()
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let (_, q) = self.local(vars)?;
        r.copy_from_slice((q - self.measurement).as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let (t, q) = self.local(vars)?;
        r.copy_from_slice((q - self.measurement).as_slice());
        let mut local = Matrix3x6::zeros();
        local
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-Matrix3::identity()));
        local.fixed_view_mut::<3, 3>(0, 3).copy_from(&so3::hat(&q));
        if let Some((_, adjoint_inverse)) = &self.offset {
            local *= adjoint_inverse;
        }
        jacobian[..18].copy_from_slice(local.as_slice());
        jacobian[18..].copy_from_slice(t.rotation_matrix().transpose().as_slice());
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
        fn jacobians_match_finite_differences(x in random_se2(), lx in -10.0..10.0f64, ly in -10.0..10.0f64) {
            let f = PointInPoseSE2::new(Key(0), Key(1), Vector2::new(1.0, -2.0), Matrix2::identity());
            prop_assert!(check_jacobians(&f, &[Variable::Pose2(x), Variable::Point2(Vector2::new(lx, ly))]).unwrap().passes(1e-7));
            let prior = PositionPriorSE2::new(Key(0), Vector2::new(lx, ly), Matrix2::identity());
            prop_assert!(check_jacobians(&prior, &[Variable::Pose2(x)]).unwrap().passes(1e-7));
        }

        #[test]
        fn point_in_se3_jacobians(x in random_se3(), px in -10.0..10.0f64, py in -10.0..10.0f64, pz in -10.0..10.0f64) {
            let offset = SE3::exp(&nalgebra::Vector6::new(0.3, -0.1, 0.2, 0.4, 0.1, -0.3));
            let f = PointInPoseSE3::new(Key(0), Key(1), Vector3::new(1.0, 2.0, -1.0), offset, Matrix3::identity());
            let vars = [Variable::Pose3(x), Variable::Point3(Vector3::new(px, py, pz))];
            prop_assert!(check_jacobians(&f, &vars).unwrap().passes(1e-6));
            // The sensor at the pose: the identity offset's own path.
            let at_pose = PointInPoseSE3::new(Key(0), Key(1), Vector3::new(1.0, 2.0, -1.0), SE3::identity(), Matrix3::identity());
            prop_assert!(at_pose.offset.is_none());
            prop_assert!(check_jacobians(&at_pose, &vars).unwrap().passes(1e-6));
        }
    }
}
