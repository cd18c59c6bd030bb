//! Relative-pose ("between") and prior factors, written once over a [`PoseGroup`] (SE(2),
//! SE(3)).
//!
//! Between: `E = Z⁻¹ · (Xᵢ⁻¹ Xⱼ)`, `r = f(E)` for the chosen [`ResidualConvention`].
//! With `T = Xᵢ⁻¹ Xⱼ`, perturbing `Xⱼ ⊞ δⱼ` gives `E Exp(δⱼ)` and perturbing `Xᵢ ⊞ δᵢ` gives
//! `E Exp(−Ad(T⁻¹) δᵢ)`, so `Jⱼ = J_f(E)` and `Jᵢ = −J_f(E) Ad(T⁻¹)`.
//! Prior: `E = Z⁻¹ X O` with a sensor offset `O` (identity unless given); since
//! `X Exp(δ) O = X O Exp(Ad(O⁻¹) δ)`, `J = J_f(E) Ad(O⁻¹)`.

use nalgebra::{Matrix2, Matrix3, Matrix6, Vector3, Vector6};

use super::convention::{ResidualConvention, se2_error, se2_residual, se3_error, se3_residual};
use crate::geometry::{LieGroup, SE2, SE3};
use crate::graph::{Factor, FactorError, Key, Variable, VariableKind};

pub(crate) fn expect_pose2(vars: &[Variable], slot: usize) -> Result<&SE2, FactorError> {
    SE2::expect(vars, slot)
}

pub(crate) fn expect_pose3(vars: &[Variable], slot: usize) -> Result<&SE3, FactorError> {
    SE3::expect(vars, slot)
}

/// A pose group the graph stores as a variable, with its residual conventions.
pub trait PoseGroup: LieGroup {
    /// The variable kind holding it.
    const KIND: VariableKind;
    /// The type names of its factors, as reports and `--robust TYPE=` name them.
    const BETWEEN_NAME: &'static str;
    /// See [`PoseGroup::BETWEEN_NAME`].
    const PRIOR_NAME: &'static str;
    /// The group element a variable holds, if it is of this kind.
    fn of(var: &Variable) -> Option<&Self>;
    /// `f(E)` under `convention`.
    fn residual(convention: ResidualConvention, e: &Self) -> Self::Tangent;
    /// `f(E)` and `∂f(E Exp ξ)/∂ξ` under `convention`.
    fn error(convention: ResidualConvention, e: &Self) -> (Self::Tangent, Self::Matrix);
    /// A fixed element prepared for composing on the left many times, `Z · x` (SE(2): with
    /// its rotation matrix, so that each evaluation saves a sine and cosine).
    type Left: Copy + std::fmt::Debug + Send + Sync;
    /// `z` prepared for [`PoseGroup::compose_left`].
    fn left(z: &Self) -> Self::Left;
    /// `z · x` from `left(z)`: the value of `z.compose(x)`.
    fn compose_left(z: &Self::Left, x: &Self) -> Self;

    /// `vars[slot]` as this group, or the error naming what was found.
    fn expect(vars: &[Variable], slot: usize) -> Result<&Self, FactorError> {
        Self::of(&vars[slot]).ok_or(FactorError::WrongVariable {
            slot,
            expected: Self::KIND,
            found: vars[slot].kind(),
        })
    }
}

impl PoseGroup for SE2 {
    const KIND: VariableKind = VariableKind::Pose2;
    const BETWEEN_NAME: &'static str = "BetweenSE2";
    const PRIOR_NAME: &'static str = "PriorSE2";
    fn of(var: &Variable) -> Option<&Self> {
        var.as_pose2()
    }
    fn residual(convention: ResidualConvention, e: &Self) -> Vector3<f64> {
        se2_residual(convention, e)
    }
    fn error(convention: ResidualConvention, e: &Self) -> (Vector3<f64>, Matrix3<f64>) {
        se2_error(convention, e)
    }
    type Left = (SE2, Matrix2<f64>);
    fn left(z: &Self) -> Self::Left {
        (*z, z.rotation())
    }
    fn compose_left((z, rotation): &Self::Left, x: &Self) -> Self {
        z.compose_rotated(rotation, x)
    }
}

impl PoseGroup for SE3 {
    const KIND: VariableKind = VariableKind::Pose3;
    const BETWEEN_NAME: &'static str = "BetweenSE3";
    const PRIOR_NAME: &'static str = "PriorSE3";
    fn of(var: &Variable) -> Option<&Self> {
        var.as_pose3()
    }
    fn residual(convention: ResidualConvention, e: &Self) -> Vector6<f64> {
        se3_residual(convention, e)
    }
    fn error(convention: ResidualConvention, e: &Self) -> (Vector6<f64>, Matrix6<f64>) {
        se3_error(convention, e)
    }
    type Left = SE3;
    fn left(z: &Self) -> Self {
        *z
    }
    fn compose_left(z: &Self, x: &Self) -> Self {
        z.compose(x)
    }
}

/// Relative measurement `Z` between poses `i` and `j` (g2o `EDGE_SE2`, `EDGE_SE3:QUAT`).
#[derive(Clone, Debug)]
pub struct Between<G: PoseGroup> {
    keys: [Key; 2],
    measurement: G,
    measurement_inverse: G::Left,
    information: G::Matrix,
    convention: ResidualConvention,
}

/// [`Between`] on SE(2) poses.
pub type BetweenSE2 = Between<SE2>;
/// [`Between`] on SE(3) poses (information in the tangent order `[t, r]`, g2o's).
pub type BetweenSE3 = Between<SE3>;

impl<G: PoseGroup> Between<G> {
    /// The factor of measurement `Z` of `j` in the frame of `i`.
    pub fn new(
        i: Key,
        j: Key,
        measurement: G,
        information: G::Matrix,
        convention: ResidualConvention,
    ) -> Self {
        Self {
            keys: [i, j],
            measurement,
            measurement_inverse: G::left(&measurement.inverse()),
            information,
            convention,
        }
    }

    /// The measured relative pose `Z` of `j` in the frame of `i`.
    pub fn measurement(&self) -> &G {
        &self.measurement
    }
}

impl<G: PoseGroup> Factor for Between<G> {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        G::DIM
    }
    fn information(&self) -> &[f64] {
        G::matrix_slice(&self.information)
    }
    fn type_name(&self) -> &'static str {
        G::BETWEEN_NAME
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let t = G::expect(vars, 0)?.between(G::expect(vars, 1)?);
        let e = G::compose_left(&self.measurement_inverse, &t);
        r.copy_from_slice(G::tangent_slice(&G::residual(self.convention, &e)));
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let t = G::expect(vars, 0)?.between(G::expect(vars, 1)?);
        let (err, jf) = G::error(
            self.convention,
            &G::compose_left(&self.measurement_inverse, &t),
        );
        r.copy_from_slice(G::tangent_slice(&err));
        let (ji, jj) = jacobian.split_at_mut(G::DIM * G::DIM);
        ji.copy_from_slice(G::matrix_slice(&(-(jf * t.inverse_adjoint()))));
        jj.copy_from_slice(G::matrix_slice(&jf));
        Ok(())
    }
}

/// Absolute measurement `Z` of one pose, or of a sensor at offset `O` on it (g2o
/// `EDGE_PRIOR_SE2`, `EDGE_SE3_PRIOR` with `PARAMS_SE3OFFSET`).
#[derive(Clone, Debug)]
pub struct Prior<G: PoseGroup> {
    keys: [Key; 1],
    measurement: G,
    measurement_inverse: G::Left,
    offset: G,
    offset_adjoint_inverse: G::Matrix,
    information: G::Matrix,
    convention: ResidualConvention,
}

/// [`Prior`] on an SE(2) pose.
pub type PriorSE2 = Prior<SE2>;
/// [`Prior`] on an SE(3) pose.
pub type PriorSE3 = Prior<SE3>;

impl<G: PoseGroup> Prior<G> {
    /// The prior `Z` on the pose itself.
    pub fn new(
        key: Key,
        measurement: G,
        information: G::Matrix,
        convention: ResidualConvention,
    ) -> Self {
        Self::with_offset(key, measurement, G::identity(), information, convention)
    }

    /// The prior `Z` on a sensor at `offset` from the pose.
    pub fn with_offset(
        key: Key,
        measurement: G,
        offset: G,
        information: G::Matrix,
        convention: ResidualConvention,
    ) -> Self {
        Self {
            keys: [key],
            measurement,
            measurement_inverse: G::left(&measurement.inverse()),
            offset_adjoint_inverse: offset.inverse().adjoint(),
            offset,
            information,
            convention,
        }
    }

    /// The measured pose `Z` (of the sensor at [`offset`](Self::offset) on the pose).
    pub fn measurement(&self) -> &G {
        &self.measurement
    }

    /// The sensor's offset `O` on the pose (the identity for a prior on the pose itself).
    pub fn offset(&self) -> &G {
        &self.offset
    }

    fn error_of(&self, vars: &[Variable]) -> Result<G, FactorError> {
        Ok(G::compose_left(
            &self.measurement_inverse,
            &G::expect(vars, 0)?.compose(&self.offset),
        ))
    }
}

impl<G: PoseGroup> Factor for Prior<G> {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        G::DIM
    }
    fn information(&self) -> &[f64] {
        G::matrix_slice(&self.information)
    }
    fn type_name(&self) -> &'static str {
        G::PRIOR_NAME
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let e = self.error_of(vars)?;
        r.copy_from_slice(G::tangent_slice(&G::residual(self.convention, &e)));
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let (err, jf) = G::error(self.convention, &self.error_of(vars)?);
        r.copy_from_slice(G::tangent_slice(&err));
        jacobian.copy_from_slice(G::matrix_slice(&(jf * self.offset_adjoint_inverse)));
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
