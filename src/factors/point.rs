//! A landmark position observed in the robot frame (g2o `EDGE_SE2_XY`):
//! `r = Xᵢ⁻¹ l − z = Rᵀ (l − t) − z`.
//!
//! With `p = Rᵀ(l − t)` and the right perturbation `(ρ, φ)` of the pose,
//! `∂r/∂ρ = −I`, `∂r/∂φ = (p_y, −p_x)`, `∂r/∂l = Rᵀ`.

use nalgebra::{Matrix2, Vector2};

use super::between::expect_pose2;
use crate::graph::{Factor, FactorError, Key, Variable, VariableKind};

#[derive(Clone, Debug)]
pub struct PointInPoseSE2 {
    keys: [Key; 2],
    measurement: Vector2<f64>,
    information: Matrix2<f64>,
}

impl PointInPoseSE2 {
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
    pub fn new(pose: Key, measurement: Vector2<f64>, information: Matrix2<f64>) -> Self {
        Self {
            keys: [pose],
            measurement,
            information,
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::check_jacobians;
    use crate::test_support::random_se2;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn jacobians_match_finite_differences(x in random_se2(), lx in -10.0..10.0f64, ly in -10.0..10.0f64) {
            let f = PointInPoseSE2::new(Key(0), Key(1), Vector2::new(1.0, -2.0), Matrix2::identity());
            prop_assert!(check_jacobians(&f, &[Variable::Pose2(x), Variable::Point2(Vector2::new(lx, ly))]).unwrap().passes(1e-7));
            let prior = PositionPriorSE2::new(Key(0), Vector2::new(lx, ly), Matrix2::identity());
            prop_assert!(check_jacobians(&prior, &[Variable::Pose2(x)]).unwrap().passes(1e-7));
        }
    }
}
