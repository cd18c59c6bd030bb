//! Factors built on `models/`: the same formulas the filters use.
//!
//! Model Jacobians are in world coordinates `(x, y, θ)`; a pose's right perturbation
//! `x ⊞ δ` moves them by `blockdiag(R(θ), 1) δ`, so every pose block is multiplied by it.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2};

use super::between::expect_pose2;
use crate::geometry::wrap_angle;
use crate::graph::{Factor, FactorError, Key, Variable, VariableKind};
use crate::models::{
    OdometryMotion, RangeBearing, VelocityControl, range_bearing, velocity_motion,
};

fn expect_point2(vars: &[Variable], slot: usize) -> Result<Vector2<f64>, FactorError> {
    vars[slot]
        .as_point2()
        .copied()
        .ok_or(FactorError::WrongVariable {
            slot,
            expected: VariableKind::Point2,
            found: vars[slot].kind(),
        })
}

/// A velocity command between consecutive poses: `r = T(θᵢ)ᵀ (xⱼ − g(u, xᵢ))` (angle wrapped),
/// the prediction error expressed in the frame of `xᵢ`'s heading (`T(θ) = blockdiag(R(θ), 1)`),
/// with the information `R₀⁻¹` of the motion noise at heading 0 given by the caller.
///
/// The velocity model's `V = ∂g/∂u` rotates with the heading, `V(θ) = T(θ) V(0)`, so the
/// state-space covariance is `R(θ) = T(θ) R₀ T(θ)ᵀ` (an isotropic floor is unchanged) and
/// `rᵀ R₀⁻¹ r = eᵀ R(θᵢ)⁻¹ e`: the EKF's Mahalanobis distance at the current estimate, with an
/// information matrix that does not depend on where the graph was linearised.
#[derive(Clone, Debug)]
pub struct VelocityFactor {
    keys: [Key; 2],
    control: VelocityControl,
    information: Matrix3<f64>,
}

impl VelocityFactor {
    /// The motion from pose `i` to pose `j` under velocity `control`, with information over the pose error.
    pub fn new(i: Key, j: Key, control: VelocityControl, information: Matrix3<f64>) -> Self {
        Self {
            keys: [i, j],
            control,
            information,
        }
    }

    /// `e = xⱼ − g(u, xᵢ)` in world coordinates, and `G`.
    fn prediction_error(
        &self,
        vars: &[Variable],
    ) -> Result<(nalgebra::Vector3<f64>, Matrix3<f64>, f64), FactorError> {
        let (a, b) = (expect_pose2(vars, 0)?, expect_pose2(vars, 1)?);
        let (pred, g, _) = velocity_motion(&a.to_vector(), &self.control);
        let e =
            nalgebra::Vector3::new(b.t.x - pred.x, b.t.y - pred.y, wrap_angle(b.theta - pred.z));
        Ok((e, g, a.theta))
    }
}

/// `T(θ)ᵀ e`.
fn to_heading_frame(theta: f64, e: &nalgebra::Vector3<f64>) -> [f64; 3] {
    let (s, c) = theta.sin_cos();
    [c * e.x + s * e.y, -s * e.x + c * e.y, e.z]
}

impl Factor for VelocityFactor {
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
        let (e, _, theta) = self.prediction_error(vars)?;
        r.copy_from_slice(&to_heading_frame(theta, &e));
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let (e, g, theta) = self.prediction_error(vars)?;
        r.copy_from_slice(&to_heading_frame(theta, &e));
        let (a, b) = (expect_pose2(vars, 0)?, expect_pose2(vars, 1)?);
        let (s, c) = theta.sin_cos();
        let tt = Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0);
        // ∂r/∂xᵢ = −Tᵀ G + (∂Tᵀ/∂θ) e in the θ column; ∂r/∂xⱼ = Tᵀ (world coordinates).
        let mut d_i = -(tt * g);
        d_i[(0, 2)] += -s * e.x + c * e.y;
        d_i[(1, 2)] += -c * e.x - s * e.y;
        let ji = d_i * a.coordinates_jacobian();
        let jj = tt * b.coordinates_jacobian();
        jacobian[..9].copy_from_slice(ji.as_slice());
        jacobian[9..].copy_from_slice(jj.as_slice());
        Ok(())
    }
}

/// An odometry reading between consecutive poses: `r = u(xᵢ, xⱼ) − u` with `u = (δrot1, δtrans,
/// δrot2)` from [`OdometryMotion::between`] (angles wrapped) and information `M⁻¹` given by the
/// caller (the odometry model's noise).
#[derive(Clone, Debug)]
pub struct OdometryFactor {
    keys: [Key; 2],
    reading: OdometryMotion,
    information: Matrix3<f64>,
}

impl OdometryFactor {
    /// The motion from pose `i` to pose `j` read by odometry, with information over the pose error.
    pub fn new(i: Key, j: Key, reading: OdometryMotion, information: Matrix3<f64>) -> Self {
        Self {
            keys: [i, j],
            reading,
            information,
        }
    }
}

impl Factor for OdometryFactor {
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
        let (a, b) = (expect_pose2(vars, 0)?, expect_pose2(vars, 1)?);
        let u = OdometryMotion::between(&a.to_vector(), &b.to_vector());
        r.copy_from_slice(&[
            wrap_angle(u.rot1 - self.reading.rot1),
            u.trans - self.reading.trans,
            wrap_angle(u.rot2 - self.reading.rot2),
        ]);
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        self.residual(vars, r)?;
        let (a, b) = (expect_pose2(vars, 0)?, expect_pose2(vars, 1)?);
        let (j_from, j_to) = OdometryMotion::between_jacobians(&a.to_vector(), &b.to_vector());
        jacobian[..9].copy_from_slice((j_from * a.coordinates_jacobian()).as_slice());
        jacobian[9..].copy_from_slice((j_to * b.coordinates_jacobian()).as_slice());
        Ok(())
    }
}

/// `h(x, m)` of the pose in slot 0 and the point in slot 1, with `∂h/∂δ` for the pose's right
/// perturbation and `∂h/∂m`: the one evaluation the range-bearing and bearing factors share.
fn predicted_sighting(
    vars: &[Variable],
) -> Result<(RangeBearing, Matrix2x3<f64>, Matrix2<f64>), FactorError> {
    let (x, m) = (expect_pose2(vars, 0)?, expect_point2(vars, 1)?);
    let (z, hx, hm) = range_bearing(&x.to_vector(), &m).ok_or(FactorError::NonFinite)?;
    Ok((z, hx * x.coordinates_jacobian(), hm))
}

/// A range-bearing sighting of landmark `m` from pose `x`: `r = h(x, m) − z` (bearing wrapped).
#[derive(Clone, Debug)]
pub struct RangeBearingFactor {
    keys: [Key; 2],
    measurement: RangeBearing,
    information: Matrix2<f64>,
}

impl RangeBearingFactor {
    /// A range-bearing sighting of `landmark` from `pose`, information over `[range, bearing]`.
    pub fn new(
        pose: Key,
        landmark: Key,
        measurement: RangeBearing,
        information: Matrix2<f64>,
    ) -> Self {
        Self {
            keys: [pose, landmark],
            measurement,
            information,
        }
    }

    /// `h − z` with the bearing wrapped.
    fn error(&self, predicted: &RangeBearing) -> [f64; 2] {
        [
            predicted.range - self.measurement.range,
            wrap_angle(predicted.bearing - self.measurement.bearing),
        ]
    }
}

impl Factor for RangeBearingFactor {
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
        let (z, _, _) = predicted_sighting(vars)?;
        r.copy_from_slice(&self.error(&z));
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let (z, jx, hm) = predicted_sighting(vars)?;
        r.copy_from_slice(&self.error(&z));
        jacobian[..6].copy_from_slice(jx.as_slice());
        jacobian[6..].copy_from_slice(hm.as_slice());
        Ok(())
    }
}

/// A bearing-only sighting of landmark `m` from pose `x` (g2o `EDGE_BEARING_SE2_XY`): the
/// bearing row of the range-bearing model, `r = h_φ(x, m) − z` (wrapped), information `1 × 1`.
#[derive(Clone, Debug)]
pub struct BearingFactor {
    keys: [Key; 2],
    bearing: f64,
    information: [f64; 1],
}

impl BearingFactor {
    /// A bearing-only sighting of `landmark` from `pose`, with its scalar information.
    pub fn new(pose: Key, landmark: Key, bearing: f64, information: f64) -> Self {
        Self {
            keys: [pose, landmark],
            bearing,
            information: [information],
        }
    }

    /// The measured bearing (radians, in the pose's frame).
    pub fn bearing(&self) -> f64 {
        self.bearing
    }
}

impl Factor for BearingFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        1
    }
    fn information(&self) -> &[f64] {
        &self.information
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let (z, _, _) = predicted_sighting(vars)?;
        r[0] = wrap_angle(z.bearing - self.bearing);
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let (z, jx, hm) = predicted_sighting(vars)?;
        r[0] = wrap_angle(z.bearing - self.bearing);
        jacobian[..3].copy_from_slice(jx.row(1).transpose().as_slice());
        jacobian[3..].copy_from_slice(hm.row(1).transpose().as_slice());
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
        fn model_factor_jacobians(a in random_se2(), b in random_se2(), mx in -20.0..20.0f64, my in -20.0..20.0f64, v in -1.0..1.0f64, w in -1.0..1.0f64) {
            let f = VelocityFactor::new(Key(0), Key(1), VelocityControl { v, omega: w, dt: 0.5 }, Matrix3::identity());
            prop_assert!(check_jacobians(&f, &[Variable::Pose2(a), Variable::Pose2(b)]).unwrap().passes(1e-6));
            prop_assume!((a.t - b.t).norm() > 0.1);
            let odo = OdometryFactor::new(Key(0), Key(1), OdometryMotion { rot1: 0.1, trans: 1.0, rot2: -0.2 }, Matrix3::identity());
            prop_assert!(check_jacobians(&odo, &[Variable::Pose2(a), Variable::Pose2(b)]).unwrap().passes(1e-6));
            let m = Vector2::new(mx, my);
            prop_assume!((m - a.t).norm() > 0.5);
            let f = RangeBearingFactor::new(Key(0), Key(1), RangeBearing { range: 3.0, bearing: 0.2 }, Matrix2::identity());
            prop_assert!(check_jacobians(&f, &[Variable::Pose2(a), Variable::Point2(m)]).unwrap().passes(1e-6));
            let f = BearingFactor::new(Key(0), Key(1), -0.4, 2.0);
            prop_assert!(check_jacobians(&f, &[Variable::Pose2(a), Variable::Point2(m)]).unwrap().passes(1e-6));
        }
    }
}
