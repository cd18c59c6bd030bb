//! Relative-pose ("between") and prior factors on SE(2) and SE(3).
//!
//! Between: `E = Z⁻¹ · (Xᵢ⁻¹ Xⱼ)`, `r = f(E)` for the chosen [`ResidualConvention`].
//! With `T = Xᵢ⁻¹ Xⱼ`, perturbing `Xⱼ ⊞ δⱼ` gives `E Exp(δⱼ)` and perturbing `Xᵢ ⊞ δᵢ` gives
//! `E Exp(−Ad(T⁻¹) δᵢ)`, so `Jⱼ = J_f(E)` and `Jᵢ = −J_f(E) Ad(T⁻¹)`.
//! Prior: `E = Z⁻¹ X`, `J = J_f(E)`.

use nalgebra::{Matrix3, Matrix6, SMatrix};

use super::convention::{ResidualConvention, se2_error, se3_error};
use crate::geometry::{SE2, SE3};
use crate::graph::{Factor, FactorError, Key, Variable, VariableKind};

pub(crate) fn expect_pose2(vars: &[Variable], slot: usize) -> Result<&SE2, FactorError> {
    vars[slot].as_pose2().ok_or(FactorError::WrongVariable {
        slot,
        expected: VariableKind::Pose2,
        found: vars[slot].kind(),
    })
}

pub(crate) fn expect_pose3(vars: &[Variable], slot: usize) -> Result<&SE3, FactorError> {
    vars[slot].as_pose3().ok_or(FactorError::WrongVariable {
        slot,
        expected: VariableKind::Pose3,
        found: vars[slot].kind(),
    })
}

/// Relative SE(2) measurement `Z` between poses `i` and `j` (g2o `EDGE_SE2`).
#[derive(Clone, Debug)]
pub struct BetweenSE2 {
    keys: [Key; 2],
    measurement_inverse: SE2,
    information: Matrix3<f64>,
    convention: ResidualConvention,
}

impl BetweenSE2 {
    pub fn new(
        i: Key,
        j: Key,
        measurement: SE2,
        information: Matrix3<f64>,
        convention: ResidualConvention,
    ) -> Self {
        Self {
            keys: [i, j],
            measurement_inverse: measurement.inverse(),
            information,
            convention,
        }
    }
}

impl Factor for BetweenSE2 {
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
        let e = self
            .measurement_inverse
            .compose(&expect_pose2(vars, 0)?.between(expect_pose2(vars, 1)?));
        r.copy_from_slice(se2_error(self.convention, &e).0.as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let t = expect_pose2(vars, 0)?.between(expect_pose2(vars, 1)?);
        let (err, jf) = se2_error(self.convention, &self.measurement_inverse.compose(&t));
        r.copy_from_slice(err.as_slice());
        let mut j = SMatrix::<f64, 3, 6>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-(jf * t.inverse().adjoint())));
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&jf);
        jacobian.copy_from_slice(j.as_slice());
        Ok(())
    }
}

/// Relative SE(3) measurement `Z` between poses `i` and `j` (g2o `EDGE_SE3:QUAT`).
#[derive(Clone, Debug)]
pub struct BetweenSE3 {
    keys: [Key; 2],
    measurement_inverse: SE3,
    information: Matrix6<f64>,
    convention: ResidualConvention,
}

impl BetweenSE3 {
    /// `information` in the `[t, r]` order of the tangent (g2o's order).
    pub fn new(
        i: Key,
        j: Key,
        measurement: SE3,
        information: Matrix6<f64>,
        convention: ResidualConvention,
    ) -> Self {
        Self {
            keys: [i, j],
            measurement_inverse: measurement.inverse(),
            information,
            convention,
        }
    }
}

impl Factor for BetweenSE3 {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        6
    }
    fn information(&self) -> &[f64] {
        self.information.as_slice()
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let e = self
            .measurement_inverse
            .compose(&expect_pose3(vars, 0)?.between(expect_pose3(vars, 1)?));
        r.copy_from_slice(se3_error(self.convention, &e).0.as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let t = expect_pose3(vars, 0)?.between(expect_pose3(vars, 1)?);
        let (err, jf) = se3_error(self.convention, &self.measurement_inverse.compose(&t));
        r.copy_from_slice(err.as_slice());
        let mut j = SMatrix::<f64, 6, 12>::zeros();
        j.fixed_view_mut::<6, 6>(0, 0)
            .copy_from(&(-(jf * t.inverse().adjoint())));
        j.fixed_view_mut::<6, 6>(0, 6).copy_from(&jf);
        jacobian.copy_from_slice(j.as_slice());
        Ok(())
    }
}

/// Absolute SE(2) measurement `Z` of one pose.
#[derive(Clone, Debug)]
pub struct PriorSE2 {
    keys: [Key; 1],
    measurement_inverse: SE2,
    information: Matrix3<f64>,
    convention: ResidualConvention,
}

impl PriorSE2 {
    pub fn new(
        key: Key,
        measurement: SE2,
        information: Matrix3<f64>,
        convention: ResidualConvention,
    ) -> Self {
        Self {
            keys: [key],
            measurement_inverse: measurement.inverse(),
            information,
            convention,
        }
    }
}

impl Factor for PriorSE2 {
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
        let e = self.measurement_inverse.compose(expect_pose2(vars, 0)?);
        r.copy_from_slice(se2_error(self.convention, &e).0.as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let (err, jf) = se2_error(
            self.convention,
            &self.measurement_inverse.compose(expect_pose2(vars, 0)?),
        );
        r.copy_from_slice(err.as_slice());
        jacobian.copy_from_slice(jf.as_slice());
        Ok(())
    }
}

/// Absolute SE(3) measurement `Z` of one pose, or of a sensor at offset `O` on it (g2o
/// `EDGE_SE3_PRIOR` with `PARAMS_SE3OFFSET`): the error is that of `Z⁻¹ X O`, and since
/// `X Exp(δ) O = X O Exp(Ad(O⁻¹) δ)` its Jacobian is the error's times `Ad(O⁻¹)`.
#[derive(Clone, Debug)]
pub struct PriorSE3 {
    keys: [Key; 1],
    measurement_inverse: SE3,
    offset: SE3,
    offset_adjoint_inverse: Matrix6<f64>,
    information: Matrix6<f64>,
    convention: ResidualConvention,
}

impl PriorSE3 {
    pub fn new(
        key: Key,
        measurement: SE3,
        information: Matrix6<f64>,
        convention: ResidualConvention,
    ) -> Self {
        Self::with_offset(key, measurement, SE3::identity(), information, convention)
    }

    pub fn with_offset(
        key: Key,
        measurement: SE3,
        offset: SE3,
        information: Matrix6<f64>,
        convention: ResidualConvention,
    ) -> Self {
        Self {
            keys: [key],
            measurement_inverse: measurement.inverse(),
            offset_adjoint_inverse: offset.inverse().adjoint(),
            offset,
            information,
            convention,
        }
    }

    fn error_of(&self, vars: &[Variable]) -> Result<SE3, FactorError> {
        Ok(self
            .measurement_inverse
            .compose(&expect_pose3(vars, 0)?.compose(&self.offset)))
    }
}

impl Factor for PriorSE3 {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        6
    }
    fn information(&self) -> &[f64] {
        self.information.as_slice()
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        r.copy_from_slice(
            se3_error(self.convention, &self.error_of(vars)?)
                .0
                .as_slice(),
        );
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let (err, jf) = se3_error(self.convention, &self.error_of(vars)?);
        r.copy_from_slice(err.as_slice());
        jacobian.copy_from_slice((jf * self.offset_adjoint_inverse).as_slice());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::check_jacobians;
    use crate::test_support::{random_se2, random_se3};
    use proptest::prelude::*;

    fn info3() -> Matrix3<f64> {
        Matrix3::new(50.0, 2.0, 1.0, 2.0, 40.0, 0.5, 1.0, 0.5, 100.0)
    }

    proptest! {
        #[test]
        fn between_se2_jacobians(xi in random_se2(), xj in random_se2(), z in random_se2(), lie in any::<bool>()) {
            let conv = if lie { ResidualConvention::Lie } else { ResidualConvention::G2o };
            // Measurements close to the truth, as at a solution; poses anywhere (also near ±π).
            let z = xi.between(&xj).compose(&SE2::new(z.t.x * 0.01, z.t.y * 0.01, z.theta * 0.01));
            let f = BetweenSE2::new(Key(0), Key(1), z, info3(), conv);
            let check = check_jacobians(&f, &[Variable::Pose2(xi), Variable::Pose2(xj)]).unwrap();
            prop_assert!(check.passes(1e-6), "{check:?}");
        }

        #[test]
        fn between_se3_jacobians(xi in random_se3(), xj in random_se3(), lie in any::<bool>(), d in proptest::array::uniform6(-0.3..0.3f64)) {
            let conv = if lie { ResidualConvention::Lie } else { ResidualConvention::G2o };
            let z = xi.between(&xj).compose(&SE3::exp(&nalgebra::Vector6::from_row_slice(&d)));
            let f = BetweenSE3::new(Key(0), Key(1), z, Matrix6::identity() * 10.0, conv);
            let check = check_jacobians(&f, &[Variable::Pose3(xi), Variable::Pose3(xj)]).unwrap();
            prop_assert!(check.passes(1e-6), "{check:?}");
        }

        #[test]
        fn prior_jacobians(x2 in random_se2(), x3 in random_se3(), lie in any::<bool>()) {
            let conv = if lie { ResidualConvention::Lie } else { ResidualConvention::G2o };
            let p2 = PriorSE2::new(Key(0), x2.compose(&SE2::new(0.1, -0.2, 0.05)), info3(), conv);
            prop_assert!(check_jacobians(&p2, &[Variable::Pose2(x2)]).unwrap().passes(1e-6));
            let z3 = x3.compose(&SE3::exp(&nalgebra::Vector6::new(0.1, 0.2, -0.1, 0.05, -0.02, 0.1)));
            let p3 = PriorSE3::new(Key(0), z3, Matrix6::identity(), conv);
            prop_assert!(check_jacobians(&p3, &[Variable::Pose3(x3)]).unwrap().passes(1e-6));
            let offset = SE3::exp(&nalgebra::Vector6::new(0.3, -0.1, 0.2, 0.4, 0.1, -0.3));
            let p3 = PriorSE3::with_offset(Key(0), z3.compose(&offset), offset, Matrix6::identity(), conv);
            prop_assert!(check_jacobians(&p3, &[Variable::Pose3(x3)]).unwrap().passes(1e-6));
        }
    }

    #[test]
    fn wrong_variable_kind_is_an_error() {
        let f = BetweenSE2::new(
            Key(0),
            Key(1),
            SE2::identity(),
            info3(),
            ResidualConvention::G2o,
        );
        let vars = [
            Variable::Pose2(SE2::identity()),
            Variable::Pose3(SE3::identity()),
        ];
        let mut r = [0.0; 3];
        assert!(matches!(
            f.residual(&vars, &mut r),
            Err(FactorError::WrongVariable { slot: 1, .. })
        ));
    }
}
